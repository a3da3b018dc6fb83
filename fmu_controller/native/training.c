/* The training step of the feature network in C: loss and gradient of Bayes by Backprop
 * (sdmrac) or of the L2-regularised mean squared error (dmrac), and the Adam update.
 *
 * The equations of the numpy reference implementation (which stays the reference the tests
 * compare against):
 *   - the network, its flat parameter layout theta = [means | rho | head] and the loss
 *     nll_scale mean_b (y_b - f(x_b))^2 + kl_scale KL(q || p) + l2_weight |theta|^2:
 *     fmu_controller/network.py (FeatureNetwork.loss_and_gradient, Objective);
 *   - the local reparameterisation a = x mu + mu_b + sqrt(x^2 sigma^2 + sigma_b^2) eps, its
 *     backward pass, sigma = softplus(rho) and the closed-form KL term:
 *     fmu_controller/bayes_layers.py;
 *   - Adam with torch's defaults: fmu_controller/training_round.py.
 * The noise eps is passed in (numpy draws it), so a seed fixes the result.  Arithmetic is in
 * the network's precision (float32 or float64), loss sums in double.  exp, expm1, log and tanh
 * are evaluated here with polynomials on vectors (a few ulp of R) so that they vectorise
 * without libm's scalar calls.
 *
 * Entry points, per precision (suffix _f32 / _f64):
 *   int sdmrac_train_gradient_*(widths, n_layers, bayesian, relu, theta, grad, batch, x, y,
 *                               noise, weights, work, &loss)
 *       weights = {nll_scale, kl_scale, l2_weight, prior_sigma}; work has
 *       sdmrac_train_work_size(widths, n_layers, bayesian, batch) elements of R.  Returns 0,
 *       1 if some rho is below the range of this kernel (exp(rho) not a normal number) or
 *       not a number: the caller then computes the step with the reference implementation,
 *       2 for more than TRAIN_MAX_LAYERS layers.  Matrix products in register blocks of 6 rows
 *       by two vectors of outputs (a remainder of 1 to 5 rows, a small batch, in wider blocks;
 *       a last partial vector of columns from a zero-padded copy); dL/dx = g_a mu^T +
 *       2 x (g_v (sigma^2)^T) as dot products of rows in tiles of 3 x 4, so no wide weight
 *       matrix is transposed.  The elementwise work on the parameters is one pass over rho
 *       (sigma, sigma^2, the KL sums and the chain dL/dvar -> dL/drho) and one at the end.
 *   void sdmrac_adam_step_*(n, theta, grad, exp_avg, exp_avg_sq, t, learning_rate)
 */
#include <math.h>
#include <stddef.h>

#include "kernel.h"

/* The vector helpers are always inlined: no vector crosses a call, whatever the clone. */
#pragma GCC diagnostic ignored "-Wpsabi"

#define TRAIN_MAX_LAYERS 16

static const double INVERSE_FACTORIAL[] = {
    1.0, 1.0, 0.5, 0.16666666666666666, 0.041666666666666664, 0.008333333333333333,
    0.001388888888888889, 0.0001984126984126984, 2.48015873015873e-05, 2.7557319223985893e-06,
    2.755731922398589e-07, 2.505210838544172e-08, 2.08767569878681e-09, 1.6059043836821613e-10};

#define R float
#define RI int
#define NAME(x) x##_f32
#define VL 8
#define MANT 23
#define EXP_BIAS 127
#define EXP_LO -87.0
#define RHO_MIN -87.0
#define EXP_TERMS 7
#define LOG_TERMS 5
#define LOG1P_TERMS 8
#define SQRT sqrtf
#define EVEN_LANES {0, 2, 4, 6, 8, 10, 12, 14}
#define ODD_LANES {1, 3, 5, 7, 9, 11, 13, 15}
#include "training_body.h"
#undef R
#undef RI
#undef NAME
#undef VL
#undef MANT
#undef EXP_BIAS
#undef EXP_LO
#undef RHO_MIN
#undef EXP_TERMS
#undef LOG_TERMS
#undef LOG1P_TERMS
#undef SQRT
#undef EVEN_LANES
#undef ODD_LANES

#define R double
#define RI long long
#define NAME(x) x##_f64
#define VL 4
#define MANT 52
#define EXP_BIAS 1023
#define EXP_LO -708.0
#define RHO_MIN -708.0
#define EXP_TERMS 13
#define LOG_TERMS 11
#define LOG1P_TERMS 17
#define SQRT sqrt
#define EVEN_LANES {0, 2, 4, 6}
#define ODD_LANES {1, 3, 5, 7}
#include "training_body.h"

KERNEL_API long sdmrac_train_work_size(const int *widths, int n_layers, int bayesian, int batch)
{
    struct work_f64 w;
    if (n_layers < 1 || n_layers > TRAIN_MAX_LAYERS) return -1;
    return carve_f64(widths, n_layers, bayesian, batch, 0, &w);
}
