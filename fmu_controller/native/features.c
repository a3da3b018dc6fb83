/* The N feature draws of the control step, and the step's noise transform.
 *
 * sdmrac_feature_draws evaluates the feature layers at one state x = (phi, p) for N draws of
 * the local-reparameterisation noise (fmu_controller/bayes_layers.py, local_reparameterisation),
 * per Bayesian layer
 *
 *     a = (h mu + mu_b) + sqrt(h^2 sigma^2 + sigma_b^2) * eps,   h' = act(a),
 *
 * per deterministic layer h' = act(h W + b), in float32, and writes [h_{L+1}, 1] as float64,
 * (N, k + 1) row-major.  The first layer has one input row, x, broadcast against the N noise
 * rows; the later layers multiply N rows, two draws at a time against 16 outputs, so the
 * 16 accumulators of a block stay in registers and every loaded weight is used twice.  Weights
 * are stored (in, pad) with the outputs padded to a multiple of 16 by zeros.
 *
 * sdmrac_noise_step makes the next step's noise from fresh standard normals in the same
 * float32 operations as fmu_controller/learner.py (DeepFeatures.resample), so it equals the
 * numpy code bit for bit.
 */
#include <math.h>
#include <string.h>

#include "kernel.h"

#define MAX_LAYERS 8
#define BLOCK 16

/* A frozen network, laid out by fmu_controller/kernel.py (FeatureKernel). */
typedef struct {
    int n_layers;
    int bayesian;              /* 1: every layer Gaussian (sdmrac); 0: affine (dmrac) */
    int activation;            /* 0: tanh, 1: relu */
    int n_in[MAX_LAYERS];
    int n_out[MAX_LAYERS];
    int pad[MAX_LAYERS];       /* n_out rounded up to a multiple of BLOCK */
    const float *mu[MAX_LAYERS];     /* (n_in, pad) */
    const float *mu_b[MAX_LAYERS];   /* (pad) */
    const float *var[MAX_LAYERS];    /* (n_in, pad): sigma^2 */
    const float *var_b[MAX_LAYERS];  /* (pad) */
} FeatureNet;

typedef float v8u __attribute__((vector_size(32), aligned(4)));  /* unaligned load/store */

/* tanh in float32 from a rational approximation (Eigen's ptanh_float: degree 13 over 6 on
 * [-7.9, 7.9], where float32 tanh reaches +-1), within a few ulp of tanhf. */
static inline float tanh32(float x) {
    const float limit = 7.90531110763549805f;
    x = x > limit ? limit : (x < -limit ? -limit : x);
    if (fabsf(x) < 0.0004f) return x;
    const float x2 = x * x;
    float p = -2.76076847742355e-16f;
    p = p * x2 + 2.00018790482477e-13f;
    p = p * x2 + -8.60467152213735e-11f;
    p = p * x2 + 5.12229709037114e-08f;
    p = p * x2 + 1.48572235717979e-05f;
    p = p * x2 + 6.37261928875436e-04f;
    p = p * x2 + 4.89352455891786e-03f;
    p = p * x;
    float q = 1.19825839466702e-06f;
    q = q * x2 + 1.18534705686654e-04f;
    q = q * x2 + 2.26843463243900e-03f;
    q = q * x2 + 4.89352518554385e-03f;
    return p / q;
}

static inline float activate(float a, int activation) {
    return activation == 0 ? tanh32(a) : (a > 0.0f ? a : 0.0f);
}

/* a = mean + sd * eps for outputs j0 <= j < j1 of one row, activated into h; padding to 0. */
static inline void activate_row(float *restrict h, const float *restrict mean,
                                const float *restrict sd, const float *restrict eps,
                                int j0, int j1, int jpad, int activation) {
    for (int j = j0; j < j1; j++)
        h[j] = activate(sd ? mean[j - j0] + sd[j - j0] * eps[j] : mean[j - j0], activation);
    for (int j = j1 > j0 ? j1 : j0; j < jpad; j++) h[j] = 0.0f;
}

/* One layer on `rows` (1 or 2) input rows of h_in (row stride `stride`) for the outputs of
 * block jb: the products of BLOCK outputs, then bias, noise and activation into h_out. */
static inline __attribute__((always_inline)) void
layer_block(const FeatureNet *net, int l, int rows, int bayes, const float *restrict h_in,
            float *restrict h_out, int stride, const float *const *eps, int jb) {
    const int n_in = net->n_in[l], pad = net->pad[l];
    const float *mu = net->mu[l] + jb, *var = bayes ? net->var[l] + jb : NULL;
    v8u m0a = {0}, m0b = {0}, m1a = {0}, m1b = {0};
    v8u v0a = {0}, v0b = {0}, v1a = {0}, v1b = {0};
    for (int i = 0; i < n_in; i++) {
        const v8u ma = *(const v8u *)(mu + (long)i * pad), mb = *(const v8u *)(mu + (long)i * pad + 8);
        const float x0 = h_in[i];
        m0a += x0 * ma;
        m0b += x0 * mb;
        if (rows == 2) {
            const float x1 = h_in[stride + i];
            m1a += x1 * ma;
            m1b += x1 * mb;
        }
        if (bayes) {
            const v8u va = *(const v8u *)(var + (long)i * pad),
                      vb = *(const v8u *)(var + (long)i * pad + 8);
            const float q0 = x0 * x0;
            v0a += q0 * va;
            v0b += q0 * vb;
            if (rows == 2) {
                const float x1 = h_in[stride + i], q1 = x1 * x1;
                v1a += q1 * va;
                v1b += q1 * vb;
            }
        }
    }
    const int j1 = net->n_out[l] < jb + BLOCK ? net->n_out[l] : jb + BLOCK;
    for (int r = 0; r < rows; r++) {
        float mean[BLOCK], sd[BLOCK];
        const v8u ma = r ? m1a : m0a, mb = r ? m1b : m0b;
        memcpy(mean, &ma, sizeof ma);
        memcpy(mean + 8, &mb, sizeof mb);
        for (int j = 0; j < BLOCK; j++) mean[j] += net->mu_b[l][jb + j];
        if (bayes) {
            const v8u va = r ? v1a : v0a, vb = r ? v1b : v0b;
            memcpy(sd, &va, sizeof va);
            memcpy(sd + 8, &vb, sizeof vb);
            for (int j = 0; j < BLOCK; j++) sd[j] = sqrtf(sd[j] + net->var_b[l][jb + j]);
        }
        activate_row(h_out + (long)r * stride, mean, bayes ? sd : NULL, bayes ? eps[r] : NULL,
                     jb, j1, jb + BLOCK, net->activation);
    }
}

/* The first layer: one input row x (n_in values), then one activated row per draw. */
static void first_layer(const FeatureNet *net, const float *x, int draws, const float *const *noise,
                        const long *noise_stride, float *h, int stride, float *mean, float *sd) {
    const int n_in = net->n_in[0], n_out = net->n_out[0], pad = net->pad[0];
    for (int j = 0; j < pad; j++) {
        float m = 0.0f, v = 0.0f;
        for (int i = 0; i < n_in; i++) {
            m += x[i] * net->mu[0][(long)i * pad + j];
            if (net->bayesian) v += (x[i] * x[i]) * net->var[0][(long)i * pad + j];
        }
        mean[j] = m + net->mu_b[0][j];
        if (net->bayesian) sd[j] = sqrtf(v + net->var_b[0][j]);
    }
    for (int r = 0; r < draws; r++)
        activate_row(h + (long)r * stride, mean, net->bayesian ? sd : NULL,
                     net->bayesian ? noise[0] + r * noise_stride[0] : NULL, 0, n_out, pad,
                     net->activation);
}

/* The features of `draws` noise rows at x = (phi, p) into out, (draws, k + 1) float64.
 * noise[l] points at draw 0's noise of layer l, draw r's at noise[l] + r * noise_stride[l]
 * (unused for deterministic layers, where draws must be 1).  work holds
 * 2 * draws * max(pad) + 2 * max(pad) floats.  Returns 0, or -1 for a bad layout. */
KERNEL_API KERNEL_CLONES int
sdmrac_feature_draws(const FeatureNet *net, double phi, double p, int draws,
                     const float *const *noise, const long *noise_stride, double *out,
                     float *work) {
    if (net->n_layers < 1 || net->n_layers > MAX_LAYERS || net->n_in[0] != 2 || draws < 1
        || (!net->bayesian && draws != 1))
        return -1;
    int stride = 0;
    for (int l = 0; l < net->n_layers; l++) {
        if (net->pad[l] % BLOCK || net->pad[l] < net->n_out[l]) return -1;
        if (net->pad[l] > stride) stride = net->pad[l];
    }
    float *h = work, *h_next = work + (long)draws * stride;
    float *mean = h_next + (long)draws * stride, *sd = mean + stride;
    const float x[2] = {(float)phi, (float)p};
    first_layer(net, x, draws, noise, noise_stride, h, stride, mean, sd);
    for (int l = 1; l < net->n_layers; l++) {
        const int bayes = net->bayesian;
        for (int r = 0; r < draws; r += 2) {
            const float *eps[2] = {NULL, NULL};
            if (bayes) {
                eps[0] = noise[l] + r * noise_stride[l];
                eps[1] = eps[0] + noise_stride[l];
            }
            const float *in = h + (long)r * stride;
            float *o = h_next + (long)r * stride;
            if (r + 1 < draws) {
                for (int jb = 0; jb < net->pad[l]; jb += BLOCK)
                    layer_block(net, l, 2, bayes, in, o, stride, eps, jb);
            } else if (bayes) {
                for (int jb = 0; jb < net->pad[l]; jb += BLOCK)
                    layer_block(net, l, 1, 1, in, o, stride, eps, jb);
            } else {
                for (int jb = 0; jb < net->pad[l]; jb += BLOCK)
                    layer_block(net, l, 1, 0, in, o, stride, eps, jb);
            }
        }
        float *t = h; h = h_next; h_next = t;
    }
    const int k = net->n_out[net->n_layers - 1];
    for (int r = 0; r < draws; r++) {
        for (int j = 0; j < k; j++) out[(long)r * (k + 1) + j] = h[(long)r * stride + j];
        out[(long)r * (k + 1) + k] = 1.0;
    }
    return 0;
}

/* The next step's noise (draws, width) in place, from `fresh` standard normals: rows
 * 0 .. draws/2 - 1 of fresh and, for an odd number of draws, one more row (the last draw's).
 * Draw draws/2 + i is the negation of draw i (antithetic pairs).  With correlated != 0 the
 * result is c * new + rho * old (Ornstein-Uhlenbeck step, c = sqrt(1 - rho^2)), each product
 * rounded to float32 before the sum, as numpy computes it: no fused multiply-add. */
KERNEL_API __attribute__((optimize("fp-contract=off"))) void
sdmrac_noise_step(float *noise, const float *fresh, int draws, int width, int correlated,
                  float c, float rho) {
    const int half = draws / 2;
    for (int r = 0; r < draws; r++) {
        const int from = r < half ? r : (r < 2 * half ? r - half : half);
        const float sign = (r >= half && r < 2 * half) ? -1.0f : 1.0f;
        float *row = noise + (long)r * width;
        const float *z = fresh + (long)from * width;
        if (correlated) {
            for (int j = 0; j < width; j++) {
                const float scaled = (sign * z[j]) * c, kept = rho * row[j];
                row[j] = scaled + kept;
            }
        } else {
            for (int j = 0; j < width; j++) row[j] = sign * z[j];
        }
    }
}
