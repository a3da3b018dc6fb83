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
 * rows; the later layers multiply N rows, up to five draws at a time against 16 outputs,
 * so the 10 vector accumulators of a block stay in registers and every loaded weight is used
 * five times.  Weights
 * are stored (in, pad) with the outputs padded to a multiple of 16 by zeros.
 *
 * sdmrac_noise_step draws the next step's standard normals (normals.c) and makes the step's
 * noise from them in the same float32 operations as fmu_controller/learner.py
 * (DeepFeatures.resample): from the same normals it equals the numpy code bit for bit.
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

typedef int v8i __attribute__((vector_size(32), aligned(4)));

#define LOAD(p) (*(const v8u *)(p))
#define STORE(p, v) (*(v8u *)(p) = (v))

/* The lanes of a where mask is set, else those of b (comparisons give all-ones lanes). */
static inline v8u select8(v8i mask, v8u a, v8u b) {
    return (v8u)(((v8i)a & mask) | ((v8i)b & ~mask));
}

/* tanh in float32 from a rational approximation (Eigen's ptanh_float: degree 13 over 6 on
 * [-7.9, 7.9], where float32 tanh reaches +-1), within a few ulp of tanhf, eight lanes at once. */
static inline v8u tanh8(v8u x) {
    const float limit = 7.90531110763549805f;
    const v8u zero = {0};
    x = select8(x > limit, zero + limit, x);  /* comparisons with NaN are false: NaN stays */
    x = select8(x < -limit, zero - limit, x);
    const v8u x2 = x * x;
    v8u p = x2 * -2.76076847742355e-16f + 2.00018790482477e-13f;
    p = p * x2 + -8.60467152213735e-11f;
    p = p * x2 + 5.12229709037114e-08f;
    p = p * x2 + 1.48572235717979e-05f;
    p = p * x2 + 6.37261928875436e-04f;
    p = p * x2 + 4.89352455891786e-03f;
    p = p * x;
    v8u q = x2 * 1.19825839466702e-06f + 1.18534705686654e-04f;
    q = q * x2 + 2.26843463243900e-03f;
    q = q * x2 + 4.89352518554385e-03f;
    return p / q;
}

/* h[j] = act(mean[j] + sd[j] * eps[j]) for j < n <= BLOCK (sd NULL: act(mean[j])), h[j] = 0
 * for n <= j < BLOCK: whole blocks of vectors. */
static inline __attribute__((always_inline)) void
activate_block(float *restrict h, const float *restrict mean, const float *restrict sd,
               const float *restrict eps, int n, int activation) {
    float e[BLOCK] = {0};
    if (sd) memcpy(e, eps, (size_t)n * sizeof *e);
    const v8i lane = {0, 1, 2, 3, 4, 5, 6, 7};
    const v8u zero = {0};
    for (int half = 0; half < BLOCK; half += 8) {
        v8u a = LOAD(mean + half);
        if (sd) a += LOAD(sd + half) * LOAD(e + half);
        a = activation == 0 ? tanh8(a) : select8(a < 0.0f, zero, a);  /* relu(NaN) = NaN */
        STORE(h + half, select8(lane + half < n, a, zero));
    }
}


/* acc[r][0..BLOCK) = sum_i x[r][i] w[i][jb..jb+BLOCK) for RB <= 5 rows of x (row stride
 * `stride`): the 2 RB vector accumulators stay in registers and each loaded weight is used RB
 * times; five rows (10 accumulators) keep both FMA units busy through their latency.  RB is a
 * constant at every call (products_rows), so each row count compiles to its own loop. */
static inline __attribute__((always_inline)) void
products(const int RB, const float *restrict w, int n_in, int pad, const float *restrict x,
         int stride, float *restrict acc) {
    v8u a[5], b[5];
    #pragma GCC unroll 5
    for (int r = 0; r < RB; r++) a[r] = b[r] = (v8u){0};
    for (int i = 0; i < n_in; i++) {
        const v8u w0 = LOAD(w + (long)i * pad), w1 = LOAD(w + (long)i * pad + 8);
        #pragma GCC unroll 5
        for (int r = 0; r < RB; r++) {
            const float xr = x[(long)r * stride + i];
            a[r] += xr * w0, b[r] += xr * w1;
        }
    }
    #pragma GCC unroll 5
    for (int r = 0; r < RB; r++) STORE(acc + r * BLOCK, a[r]), STORE(acc + r * BLOCK + 8, b[r]);
}

/* products for `rows` rows, 1 <= rows <= 5. */
static inline __attribute__((always_inline)) void
products_rows(int rows, const float *restrict w, int n_in, int pad, const float *restrict x,
              int stride, float *restrict acc) {
    switch (rows) {
    case 5: products(5, w, n_in, pad, x, stride, acc); break;
    case 4: products(4, w, n_in, pad, x, stride, acc); break;
    case 3: products(3, w, n_in, pad, x, stride, acc); break;
    case 2: products(2, w, n_in, pad, x, stride, acc); break;
    default: products(1, w, n_in, pad, x, stride, acc); break;
    }
}

/* Layer l (l >= 1) on `rows` input rows h_in (squares in sq, row stride `stride`) into h_out. */
static inline __attribute__((always_inline)) void
hidden_layer(const FeatureNet *net, int l, int rows, const float *restrict h_in,
             const float *restrict sq, float *restrict h_out, int stride,
             const float *const *noise, const long *noise_stride) {
    const int n_in = net->n_in[l], n_out = net->n_out[l], pad = net->pad[l];
    const int bayes = net->bayesian;
    float mean[5 * BLOCK], var[5 * BLOCK];
    for (int r0 = 0; r0 < rows;) {
        const int block_rows = rows - r0 < 5 ? rows - r0 : 5;
        for (int jb = 0; jb < pad; jb += BLOCK) {
            const float *x = h_in + (long)r0 * stride, *x2 = sq + (long)r0 * stride;
            products_rows(block_rows, net->mu[l] + jb, n_in, pad, x, stride, mean);
            if (bayes) products_rows(block_rows, net->var[l] + jb, n_in, pad, x2, stride, var);
            const int n = n_out - jb < BLOCK ? n_out - jb : BLOCK;
            for (int r = 0; r < block_rows; r++) {
                float *m = mean + r * BLOCK, *s = var + r * BLOCK;
                for (int j = 0; j < BLOCK; j++) m[j] += net->mu_b[l][jb + j];
                if (bayes)
                    for (int j = 0; j < BLOCK; j++) s[j] = sqrtf(s[j] + net->var_b[l][jb + j]);
                const float *eps = bayes ? noise[l] + (r0 + r) * noise_stride[l] + jb : NULL;
                activate_block(h_out + (long)(r0 + r) * stride + jb, m, bayes ? s : NULL, eps,
                               n > 0 ? n : 0, net->activation);
            }
        }
        r0 += block_rows;
    }
}

/* The first layer: one input row x (n_in values), then one activated row per draw. */
static inline __attribute__((always_inline)) void
first_layer(const FeatureNet *net, const float *x, int draws, const float *const *noise,
            const long *noise_stride, float *h, int stride, float *mean, float *sd) {
    const int n_in = net->n_in[0], n_out = net->n_out[0], pad = net->pad[0];
    for (int j = 0; j < pad; j++) mean[j] = 0.0f, sd[j] = 0.0f;
    for (int i = 0; i < n_in; i++) {
        const float xi = x[i], qi = xi * xi;
        for (int j = 0; j < pad; j++) mean[j] += xi * net->mu[0][(long)i * pad + j];
        if (net->bayesian)
            for (int j = 0; j < pad; j++) sd[j] += qi * net->var[0][(long)i * pad + j];
    }
    for (int j = 0; j < pad; j++) mean[j] += net->mu_b[0][j];
    if (net->bayesian)
        for (int j = 0; j < pad; j++) sd[j] = sqrtf(sd[j] + net->var_b[0][j]);
    for (int r = 0; r < draws; r++)
        for (int jb = 0; jb < pad; jb += BLOCK) {
            const int n = n_out - jb < BLOCK ? n_out - jb : BLOCK;
            activate_block(h + (long)r * stride + jb, mean + jb, net->bayesian ? sd + jb : NULL,
                           net->bayesian ? noise[0] + r * noise_stride[0] + jb : NULL, n,
                           net->activation);
        }
}

/* The adaptive element of the MRAC law from the draws (draws, m) and the weights W (m):
 * u_ad = W^T Phi_0, phi_mean = mean_i Phi_i, u_ad_mean = W^T phi_mean and the sample standard
 * deviation of W^T Phi_i (N - 1; 0 for one draw), in float64 (fmu_controller/controller.py,
 * AdaptiveController.evaluate, is the reference). */
static void law(const double *out, int draws, int m, const double *W, double *phi_mean,
                double *element) {
    double values[draws];
    for (int j = 0; j < m; j++) phi_mean[j] = out[j];
    for (int r = 1; r < draws; r++)
        for (int j = 0; j < m; j++) phi_mean[j] += out[(long)r * m + j];
    double mean = 0.0;
    for (int j = 0; j < m; j++) {
        phi_mean[j] /= draws;
        mean += phi_mean[j] * W[j];
    }
    for (int r = 0; r < draws; r++) {
        double v = 0.0;
        for (int j = 0; j < m; j++) v += out[(long)r * m + j] * W[j];
        values[r] = v;
    }
    double ss = 0.0;
    for (int r = 0; r < draws; r++) ss += (values[r] - mean) * (values[r] - mean);
    element[0] = values[0];
    element[1] = draws > 1 ? mean : values[0];
    element[2] = draws > 1 ? sqrt(ss / (draws - 1)) : 0.0;
}

/* The features of `draws` noise rows at x = (phi, p) into out, (draws, k + 1) float64.
 * noise[l] points at draw 0's noise of layer l, draw r's at noise[l] + r * noise_stride[l]
 * (unused for deterministic layers, where draws must be 1).  work holds
 * 3 * draws * max(pad) + 2 * max(pad) floats.  With W (k + 1 weights) also the law's
 * phi_mean (k + 1) and element = (u_ad, u_ad_mean, u_ad_std) (see law()).
 * Returns 0, or -1 for a bad layout. */
KERNEL_API KERNEL_CLONES int
sdmrac_feature_draws(const FeatureNet *net, double phi, double p, int draws,
                     const float *const *noise, const long *noise_stride, double *out,
                     float *work, const double *W, double *phi_mean, double *element) {
    if (net->n_layers < 1 || net->n_layers > MAX_LAYERS || net->n_in[0] != 2 || draws < 1
        || (!net->bayesian && draws != 1))
        return -1;
    int stride = 0;
    for (int l = 0; l < net->n_layers; l++) {
        if (net->pad[l] % BLOCK || net->pad[l] < net->n_out[l]) return -1;
        if (net->pad[l] > stride) stride = net->pad[l];
    }
    float *h = work, *h_next = work + (long)draws * stride, *sq = h_next + (long)draws * stride;
    float *mean = sq + (long)draws * stride, *sd = mean + stride;
    const float x[2] = {(float)phi, (float)p};
    first_layer(net, x, draws, noise, noise_stride, h, stride, mean, sd);
    for (int l = 1; l < net->n_layers; l++) {
        if (net->bayesian)
            for (long i = 0; i < (long)draws * stride; i++) sq[i] = h[i] * h[i];
        hidden_layer(net, l, draws, h, sq, h_next, stride, noise, noise_stride);
        float *t = h; h = h_next; h_next = t;
    }
    const int k = net->n_out[net->n_layers - 1];
    for (int r = 0; r < draws; r++) {
        for (int j = 0; j < k; j++) out[(long)r * (k + 1) + j] = h[(long)r * stride + j];
        out[(long)r * (k + 1) + k] = 1.0;
    }
    if (W) law(out, draws, k + 1, W, phi_mean, element);
    return 0;
}

/* The next step's noise (draws, width) in place: first the fresh standard normals from
 * numpy's bit generator rng (normals.c) into `fresh`, (draws/2 + draws % 2) rows, then
 * draw i < draws/2 from row i of fresh, draw draws/2 + i its negation (antithetic pairs) and,
 * for an odd number of draws, the last draw from the last row.  With correlated != 0 the
 * result is c * new + rho * old (Ornstein-Uhlenbeck step, c = sqrt(1 - rho^2)), each product
 * rounded to float32 before the sum, as numpy computes it: no fused multiply-add. */
KERNEL_API __attribute__((optimize("fp-contract=off"))) void
sdmrac_noise_step(const bitgen_t *rng, float *noise, float *fresh, int draws, int width,
                  int correlated, float c, float rho) {
    const int half = draws / 2;
    sdmrac_normals_f32(rng, fresh, (long)(half + draws % 2) * width);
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
