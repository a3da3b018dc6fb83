/* The MRAC law's update of W over one step inside the projection's inner ball
 * (fmu_controller/controller.py, AdaptiveController.advance, and
 * fmu_controller/projection.py, integrate_projected: the numpy reference):
 *
 *     y = (Gamma s) (d o Phibar),   W' = W + h y,                          [d: the gain scale D]
 *
 * exact when |W|^2 <= inner and |W'|^2 <= inner (inner = W_max^2 / (1 + eps): the law is
 * unprojected there and the flow is the straight line); otherwise nothing is written and the
 * caller integrates the projected law.  Also returns |W'|^2 (the W_norm output's square and
 * the finiteness check) and the MRGeN target Phibar^T W'.  Sums run in index order, in float64
 * without fused multiply-add, so the result is that of the same formula in scalar code. */
#include "kernel.h"

typedef struct {
    const double *W, *phi_mean, *d;  /* (m) each: the weights, the mean features, D's diagonal */
    double *W_new, *out;             /* (m) the new weights; (2): |W'|^2 and Phibar^T W' */
    int m;
} LawArrays;

/* 1 if W' was written (both ends in the inner ball, or a non-finite W': the caller refuses
 * it), 0 if the projection is needed. */
KERNEL_API __attribute__((optimize("fp-contract=off"))) int
sdmrac_law_step(const LawArrays *a, double gamma_s, double h, double inner) {
    const int m = a->m;
    double w2 = 0.0, end2 = 0.0, target = 0.0;
    for (int i = 0; i < m; i++) {
        const double w = a->W[i], end = w + h * (gamma_s * (a->d[i] * a->phi_mean[i]));
        a->W_new[i] = end;
        w2 += w * w;
        end2 += end * end;
        target += a->phi_mean[i] * end;
    }
    if (!(w2 <= inner && end2 <= inner) && end2 == end2 && end2 - end2 == 0.0)
        return 0;  /* finite, outside the inner ball: projected by the caller */
    a->out[0] = end2;
    a->out[1] = target;
    return 1;
}
