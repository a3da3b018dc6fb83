/* The kernel vector of the training buffer's independence test (fmu_controller/buffer.py,
 * KernelBuffer._kx, its numpy reference):
 *
 *     k_j = exp(-|x_j - x|^2 / (2 w^2)),   j < m,   x_j the stored points (m, 2) row-major,
 *
 * in the operations numpy performs (differences, squares, their sum, times -1 / (2 w^2), exp),
 * each rounded to float64, no fused multiply-add, and libm's exp, which is what numpy's
 * float64 exp calls on machines without AVX-512: bit for bit the reference there. */
#include <math.h>

#include "kernel.h"

KERNEL_API __attribute__((optimize("fp-contract=off"))) void
sdmrac_rbf_row(const double *points, int m, double x0, double x1, double neg_inv_2w2,
               double *out) {
    for (int j = 0; j < m; j++) {
        const double d0 = points[2 * j] - x0, d1 = points[2 * j + 1] - x1;
        const double s0 = d0 * d0, s1 = d1 * d1;
        out[j] = exp((s0 + s1) * neg_inv_2w2);
    }
}

/* The common case of KernelBuffer.offer (fmu_controller/buffer.py, its reference): the sample
 * (x, y) is explained by its nearest stored point alone,
 *
 *     j = argmax_i k_i  (the first of equal ones),   diag - k_j k_j / diag <= eps_tol,
 *
 * and is folded into point j's data: n_j += 1, xd_j += (x - xd_j) / n_j, y_j += (y - y_j) / n_j
 * (with merge_mean; otherwise it is dropped).  Returns j then; -1 if the sample is not
 * explained by one point (out holds the kernel row k_i, i < m, for the full test).  The same
 * float64 operations as the reference, no fused multiply-add. */
KERNEL_API __attribute__((optimize("fp-contract=off"))) int
sdmrac_buffer_merge_nearest(const double *points, int m, double x0, double x1,
                            double neg_inv_2w2, double diag, double eps_tol, int merge_mean,
                            double y, double *data_x, double *targets, double *counts,
                            double *out) {
    sdmrac_rbf_row(points, m, x0, x1, neg_inv_2w2, out);
    int j = 0;
    for (int i = 1; i < m; i++)
        if (out[i] > out[j])
            j = i;
    const double k = out[j];
    if (!(diag - k * k / diag <= eps_tol))
        return -1;
    if (merge_mean) {
        const double n = counts[j] + 1.0;
        counts[j] = n;
        data_x[2 * j] = data_x[2 * j] + (x0 - data_x[2 * j]) / n;
        data_x[2 * j + 1] = data_x[2 * j + 1] + (x1 - data_x[2 * j + 1]) / n;
        targets[j] = targets[j] + (y - targets[j]) / n;
    }
    return j;
}
