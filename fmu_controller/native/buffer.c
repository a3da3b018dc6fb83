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

/* A buffer's arrays and constants for sdmrac_buffer_merge_nearest (one pointer per call:
 * ctypes converts every argument at every call). */
typedef struct {
    const double *points;                     /* stored points (rows, 2) */
    double *data_x, *targets, *counts, *out;  /* data points (rows, 2), targets, counts, row */
    double neg_inv_2w2, diag, eps_tol;
    int merge_mean;
} BufferArrays;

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
sdmrac_buffer_merge_nearest(const BufferArrays *b, int m, double x0, double x1, double y) {
    double *out = b->out;
    sdmrac_rbf_row(b->points, m, x0, x1, b->neg_inv_2w2, out);
    int j = 0;
    for (int i = 1; i < m; i++)
        if (out[i] > out[j])
            j = i;
    const double k = out[j], diag = b->diag;
    if (!(diag - k * k / diag <= b->eps_tol))
        return -1;
    if (b->merge_mean) {
        double *xd = b->data_x + 2 * j;
        const double n = b->counts[j] + 1.0;
        b->counts[j] = n;
        xd[0] = xd[0] + (x0 - xd[0]) / n;
        xd[1] = xd[1] + (x1 - xd[1]) / n;
        b->targets[j] = b->targets[j] + (y - b->targets[j]) / n;
    }
    return j;
}
