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
