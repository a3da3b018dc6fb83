/* One precision of the training kernel (training.c includes this once per precision).
 *
 * Before inclusion: R (float or double), NAME(x) (x with the precision's suffix),
 * VL (lanes of a 32-byte vector of R), RI (the signed integer type of R's size),
 * MANT (mantissa bits), EXP_BIAS, EXP_LO (smallest argument of exp_v with a normal result),
 * RHO_MIN (smallest rho the kernel takes), EXP_TERMS, LOG_TERMS and LOG1P_TERMS (series
 * lengths for R's precision), SQRT (R's square root), EVEN_LANES and ODD_LANES (shuffle masks).
 *
 * The equations are those of fmu_controller/network.py (FeatureNetwork.loss_and_gradient),
 * fmu_controller/bayes_layers.py and fmu_controller/training_round.py (Adam); see training.c.
 */

typedef R NAME(vec) __attribute__((vector_size(32)));
typedef R NAME(vecu) __attribute__((vector_size(32), aligned(sizeof(R))));
typedef RI NAME(ivec) __attribute__((vector_size(32)));
#define VEC NAME(vec)
#define IVEC NAME(ivec)

static inline __attribute__((always_inline)) VEC NAME(load)(const R *p) { return *(const NAME(vecu) *)p; }
static inline __attribute__((always_inline)) void NAME(store)(R *p, VEC v) { *(NAME(vecu) *)p = v; }
static inline __attribute__((always_inline)) VEC NAME(splat)(R a) { VEC v = {0}; return v + a; }
static inline __attribute__((always_inline)) VEC NAME(blend)(IVEC mask, VEC yes, VEC no)
{
    return (VEC)(((IVEC)yes & mask) | ((IVEC)no & ~mask));
}

/* ---------------------------------------------------------------- elementwise functions */

/* x = n ln2 + r with |r| <= ln2 / 2 (Cody-Waite, ln2 split in two), 2^n as R: shared by exp
 * and expm1.  Valid for EXP_LO <= x <= 0 (the callers clamp). */
static inline __attribute__((always_inline)) VEC NAME(reduce)(VEC x, VEC *scale)
{
    const R magic = (R)1.5 * (R)((RI)1 << MANT);   /* adding it rounds to an integer */
    VEC t = x * (R)1.4426950408889634 + magic;
    VEC n = t - magic;
    IVEC ni = (IVEC)t - (IVEC)NAME(splat)(magic);  /* n as an integer */
    *scale = (VEC)((ni + EXP_BIAS) << MANT);
    return (x - n * (R)0.693145751953125) - n * (R)1.4286068203094172e-06;
}

/* e^r - 1 for |r| <= ln2 / 2: Taylor polynomial r + r^2/2! + ... (EXP_TERMS terms). */
static inline __attribute__((always_inline)) VEC NAME(expm1_reduced)(VEC r)
{
    VEC p = NAME(splat)((R)INVERSE_FACTORIAL[EXP_TERMS]);
    #pragma GCC unroll 16
    for (int k = EXP_TERMS - 1; k >= 1; k--) p = p * r + (R)INVERSE_FACTORIAL[k];
    return p * r;
}

/* exp(x) for x <= 0, relative error a few ulp; arguments below EXP_LO give exp(EXP_LO). */
static inline __attribute__((always_inline)) VEC NAME(exp_v)(VEC x)
{
    VEC lo = NAME(splat)((R)EXP_LO);
    x = NAME(blend)(x < lo, lo, x);
    VEC scale;
    VEC r = NAME(reduce)(x, &scale);
    return scale + scale * NAME(expm1_reduced)(r);
}

/* expm1(x) = 2^n (e^r - 1) + (2^n - 1) for x <= 0, without the cancellation of exp(x) - 1. */
static inline __attribute__((always_inline)) VEC NAME(expm1_v)(VEC x)
{
    VEC lo = NAME(splat)((R)EXP_LO);
    x = NAME(blend)(x < lo, lo, x);
    VEC scale;
    VEC r = NAME(reduce)(x, &scale);
    return scale * NAME(expm1_reduced)(r) + (scale - (R)1);
}

/* log(x) for normal positive x: x = 2^e m with m in [sqrt(1/2), sqrt(2)),
 * log m = 2 atanh(s) = 2 (s + s^3/3 + s^5/5 + ...), s = (m - 1) / (m + 1), |s| <= 0.172. */
static inline __attribute__((always_inline)) VEC NAME(log_v)(VEC x)
{
    const RI mant_mask = ((RI)1 << MANT) - 1;
    IVEC bits = (IVEC)x;
    IVEC e = (bits >> MANT) - EXP_BIAS;               /* x > 0: the sign bit is clear */
    VEC m = (VEC)((bits & mant_mask) | ((IVEC){0} + ((RI)EXP_BIAS << MANT)));  /* [1, 2) */
    IVEC big = m > (R)1.4142135623730951;
    m = NAME(blend)(big, m * (R)0.5, m);
    e -= big;                                          /* true is -1 */
    const R magic = (R)((RI)1 << MANT);               /* small integers as R, exactly */
    VEC ef = (VEC)((IVEC)NAME(splat)(magic) + e + (1 << 20)) - (magic + (R)(1 << 20));
    VEC s = (m - (R)1) / (m + (R)1);
    VEC s2 = s * s;
    VEC p = NAME(splat)((R)1 / (R)(2 * LOG_TERMS - 1));
    #pragma GCC unroll 16
    for (int k = LOG_TERMS - 2; k >= 0; k--) p = p * s2 + (R)1 / (R)(2 * k + 1);
    return ef * (R)0.6931471805599453 + (R)2 * s * p;
}

/* tanh(a) = -expm1(-2|a|) / (2 + expm1(-2|a|)) with a's sign. */
static inline __attribute__((always_inline)) VEC NAME(tanh_v)(VEC a)
{
    IVEC sign_bit = (IVEC)NAME(splat)(-1) ^ (IVEC)NAME(splat)(1);  /* bits of -1 and 1 */
    IVEC sign = (IVEC)a & sign_bit;
    VEC abs_a = (VEC)((IVEC)a & ~sign_bit);
    VEC em = NAME(expm1_v)(abs_a * (R)-2);
    VEC t = -em / (em + (R)2);
    return (VEC)((IVEC)t | sign);
}

/* Apply f elementwise to n elements of p in place, the tail through a padded vector. */
#define APPLY(f, p, n, pad)                                                     \
    do {                                                                        \
        long i_ = 0;                                                            \
        for (; i_ + VL <= (n); i_ += VL) NAME(store)((p) + i_, f(NAME(load)((p) + i_))); \
        if (i_ < (n)) {                                                         \
            R tail_[VL];                                                        \
                        for (int k_ = 0; k_ < VL; k_++) tail_[k_] = i_ + k_ < (n) ? (p)[i_ + k_] : (pad); \
            NAME(store)(tail_, f(NAME(load)(tail_)));                           \
            for (int k_ = 0; i_ + k_ < (n); k_++) (p)[i_ + k_] = tail_[k_];     \
        }                                                                       \
    } while (0)

/* ---------------------------------------------------------------- matrix products */

/* Rows i .. i + RB of C = A B + bias (bias may be NULL): C is M x N, B is K x N (row-major,
 * contiguous), A[i][k] = A[i * ar + k * ac] (so A or its transpose).  Register tiles of RB rows
 * and two vectors of columns. */
static inline __attribute__((always_inline)) void NAME(mm_rows)(
    const int RB, int i, int K, int N, const R *A, long ar, long ac, const R *B,
    const R *bias, R *C)
{
    int j = 0;
    for (; j + 2 * VL <= N; j += 2 * VL) {
        VEC acc[6][2];
        VEC b0 = bias ? NAME(load)(bias + j) : NAME(splat)(0);
        VEC b1 = bias ? NAME(load)(bias + j + VL) : NAME(splat)(0);
        #pragma GCC unroll 16
        for (int r = 0; r < RB; r++) { acc[r][0] = b0; acc[r][1] = b1; }
        for (int k = 0; k < K; k++) {
            VEC v0 = NAME(load)(B + (long)k * N + j), v1 = NAME(load)(B + (long)k * N + j + VL);
            #pragma GCC unroll 16
            for (int r = 0; r < RB; r++) {
                R a = A[(long)(i + r) * ar + (long)k * ac];
                acc[r][0] += a * v0;
                acc[r][1] += a * v1;
            }
        }
        #pragma GCC unroll 16
        for (int r = 0; r < RB; r++) {
            NAME(store)(C + (long)(i + r) * N + j, acc[r][0]);
            NAME(store)(C + (long)(i + r) * N + j + VL, acc[r][1]);
        }
    }
    for (; j + VL <= N; j += VL) {
        VEC acc[6];
        VEC b0 = bias ? NAME(load)(bias + j) : NAME(splat)(0);
        #pragma GCC unroll 16
        for (int r = 0; r < RB; r++) acc[r] = b0;
        for (int k = 0; k < K; k++) {
            VEC v0 = NAME(load)(B + (long)k * N + j);
            #pragma GCC unroll 16
            for (int r = 0; r < RB; r++) acc[r] += A[(long)(i + r) * ar + (long)k * ac] * v0;
        }
        #pragma GCC unroll 16
        for (int r = 0; r < RB; r++) NAME(store)(C + (long)(i + r) * N + j, acc[r]);
    }
    for (; j < N; j++) {
        #pragma GCC unroll 16
        for (int r = 0; r < RB; r++) {
            R s = bias ? bias[j] : 0;
            for (int k = 0; k < K; k++) s += A[(long)(i + r) * ar + (long)k * ac] * B[(long)k * N + j];
            C[(long)(i + r) * N + j] = s;
        }
    }
}

static inline __attribute__((always_inline)) void NAME(mm)(int M, int K, int N, const R *A, long ar, long ac, const R *B,
                     const R *bias, R *C)
{
    int i = 0;
    for (; i + 6 <= M; i += 6) NAME(mm_rows)(6, i, K, N, A, ar, ac, B, bias, C);
    for (; i + 4 <= M; i += 4) NAME(mm_rows)(4, i, K, N, A, ar, ac, B, bias, C);
    for (; i < M; i++) NAME(mm_rows)(1, i, K, N, A, ar, ac, B, bias, C);
}

static inline __attribute__((always_inline)) R NAME(hsum)(VEC v)
{
    R s = 0;
    #pragma GCC unroll 16
    for (int k = 0; k < VL; k++) s += v[k];
    return s;
}

/* Pairwise sums of two vectors' neighbouring lanes: (a0 + a1, a2 + a3, ..., b0 + b1, ...). */
static inline __attribute__((always_inline)) VEC NAME(pair_sums)(VEC a, VEC b)
{
    const IVEC even = EVEN_LANES, odd = ODD_LANES;
    return __builtin_shuffle(a, b, even) + __builtin_shuffle(a, b, odd);
}

/* The sums of the lanes of v0 .. v3 in the first four lanes. */
static inline __attribute__((always_inline)) VEC NAME(sum4)(VEC v0, VEC v1, VEC v2, VEC v3)
{
    VEC s = NAME(pair_sums)(NAME(pair_sums)(v0, v1), NAME(pair_sums)(v2, v3));
#if VL == 8
    s = NAME(pair_sums)(s, s);
#endif
    return s;
}

/* C = A B^T: C is M x N, A is M x K and B is N x K (row-major, contiguous), so every entry is
 * a dot product of two contiguous rows; register tiles of 2 rows of A and 4 of B.  For short
 * rows (K < 4 VL) B is transposed into bt (K x N) and C = A bt by mm instead. */
static inline __attribute__((always_inline)) void NAME(mm_nt)(int M, int K, int N, const R *A,
                                                               const R *B, R *bt, R *C)
{
    if (K < 4 * VL) {
        for (int j = 0; j < N; j++)
            for (int k = 0; k < K; k++) bt[(long)k * N + j] = B[(long)j * K + k];
        NAME(mm)(M, K, N, A, K, 1, bt, NULL, C);
        return;
    }
    int kv = K - K % VL;
    for (int i = 0; i < M; i += 2) {
        int rows = M - i < 2 ? 1 : 2;
        const R *a0 = A + (long)i * K, *a1 = A + (long)(i + rows - 1) * K;
        for (int j = 0; j < N; j += 4) {
            int cols = N - j < 4 ? N - j : 4;
            const R *b[4];
            #pragma GCC unroll 16
            for (int c = 0; c < 4; c++) b[c] = B + (long)(j + (c < cols ? c : cols - 1)) * K;
            VEC acc0[4], acc1[4];
            #pragma GCC unroll 16
            for (int c = 0; c < 4; c++) acc0[c] = acc1[c] = NAME(splat)(0);
            for (int k = 0; k < kv; k += VL) {
                VEC x0 = NAME(load)(a0 + k), x1 = NAME(load)(a1 + k);
                #pragma GCC unroll 16
                for (int c = 0; c < 4; c++) {
                    VEC y = NAME(load)(b[c] + k);
                    acc0[c] += x0 * y;
                    acc1[c] += x1 * y;
                }
            }
            VEC s0 = NAME(sum4)(acc0[0], acc0[1], acc0[2], acc0[3]);
            VEC s1 = NAME(sum4)(acc1[0], acc1[1], acc1[2], acc1[3]);
            for (int c = 0; c < cols; c++) {
                R t0 = s0[c], t1 = s1[c];
                for (int k = kv; k < K; k++) { t0 += a0[k] * b[c][k]; t1 += a1[k] * b[c][k]; }
                C[(long)i * N + j + c] = t0;
                if (rows == 2) C[(long)(i + 1) * N + j + c] = t1;
            }
        }
    }
}

static inline __attribute__((always_inline)) void NAME(column_sums)(int rows, int cols, const R *a, R *out)
{
    for (int j = 0; j < cols; j++) out[j] = 0;
    for (int i = 0; i < rows; i++)
        for (int j = 0; j < cols; j++) out[j] += a[(long)i * cols + j];
}

/* ---------------------------------------------------------------- the training step */

/* Work arrays of one step, carved from one block (layout shared with train_work_size). */
struct NAME(layer_work) { R *sq, *sd, *h, *ga, *gv, *t1, *bt; };
struct NAME(work) {
    struct NAME(layer_work) layer[TRAIN_MAX_LAYERS];
    R *sigma, *slope, *var, *residual;
};

static inline __attribute__((always_inline)) long NAME(carve)(const int *widths, int n_layers, int bayesian, int batch, R *base,
                        struct NAME(work) *w)
{
    long used = 0;
#define TAKE(ptr, count) do { if (base) (ptr) = base + used; used += (count); } while (0)
    long n_means = 0;
    for (int l = 0; l < n_layers; l++) {
        long in = widths[l], out = widths[l + 1];
        struct NAME(layer_work) *lw = &w->layer[l];
        n_means += in * out + out;
        TAKE(lw->h, batch * out);
        TAKE(lw->ga, batch * out);
        if (l > 0) TAKE(lw->bt, in * out);
        if (bayesian) {
            TAKE(lw->sq, batch * in);
            TAKE(lw->sd, batch * out);
            TAKE(lw->gv, batch * out);
            if (l > 0) TAKE(lw->t1, batch * in);
        }
    }
    if (bayesian) {
        TAKE(w->sigma, n_means);
        TAKE(w->slope, n_means);
        TAKE(w->var, n_means);
    }
    TAKE(w->residual, batch);
#undef TAKE
    return used;
}

/* sigma = softplus(rho) = max(rho, 0) + log1p(e), e = exp(-|rho|) in (0, 1], with
 * log1p(e) = 2 atanh(s) = 2 (s + s^3/3 + s^5/5 + ...), s = e / (2 + e) <= 1/3 (LOG1P_TERMS
 * terms); slope = sigmoid(rho) = (rho >= 0 ? 1 : e) / (1 + e) (both quotients from the one
 * reciprocal of (1 + e)(2 + e)); var = sigma^2.  Returns the lanes with rho below RHO_MIN or
 * not a number. */
static inline __attribute__((always_inline)) IVEC NAME(softplus_block)(
    const R *rho, R *sigma, R *slope, R *var)
{
    VEC x = NAME(load)(rho);
    IVEC sign_bit = (IVEC)NAME(splat)(-1) ^ (IVEC)NAME(splat)(1);  /* bits of -1 and 1 */
    IVEC negative = x < (R)0;
    VEC e = NAME(exp_v)((VEC)((IVEC)x | sign_bit));
    VEC e1 = e + (R)1, e2 = e + (R)2;
    VEC r = (R)1 / (e1 * e2);
    VEC s = e * e1 * r;
    VEC s2 = s * s;
    VEC p = NAME(splat)((R)1 / (R)(2 * LOG1P_TERMS - 1));
    #pragma GCC unroll 16
    for (int k = LOG1P_TERMS - 2; k >= 0; k--) p = p * s2 + (R)1 / (R)(2 * k + 1);
    VEC zero = NAME(splat)(0);
    VEC sg = NAME(blend)(negative, zero, x) + (R)2 * s * p;
    NAME(store)(sigma, sg);
    NAME(store)(var, sg * sg);
    NAME(store)(slope, NAME(blend)(negative, e, NAME(splat)(1)) * e2 * r);
    return ~(x >= (R)RHO_MIN);
}

/* softplus_block over n elements; returns 1 if some rho is below RHO_MIN or not a number. */
static inline __attribute__((always_inline)) int NAME(softplus_all)(long n, const R *rho, R *sigma,
                                                                     R *slope, R *var)
{
    IVEC outside = (IVEC){0};
    long i = 0;
    for (; i + VL <= n; i += VL) outside |= NAME(softplus_block)(rho + i, sigma + i, slope + i, var + i);
    if (i < n) {
        R r[VL], s[VL], d[VL], v[VL];
        #pragma GCC unroll 16
        for (int k = 0; k < VL; k++) r[k] = i + k < n ? rho[i + k] : 0;
        outside |= NAME(softplus_block)(r, s, d, v);
        for (int k = 0; i + k < n; k++) { sigma[i + k] = s[k]; slope[i + k] = d[k]; var[i + k] = v[k]; }
    }
    RI any = 0;
    #pragma GCC unroll 16
    for (int k = 0; k < VL; k++) any |= outside[k];
    return any != 0;
}

/* sum log(p[i]) over n positive normal numbers: with p = 2^e m, m in [1, 2), the sum of the
 * exponents plus the logarithms of products of 8 mantissas (below 256, rounded 8 times). */
static inline __attribute__((always_inline)) double NAME(sum_log)(long n, const R *p)
{
    const RI mant_mask = ((RI)1 << MANT) - 1;
    const IVEC one = (IVEC){0} + ((RI)EXP_BIAS << MANT);
    double s = 0;
    long i = 0;
    while (i + VL <= n) {
        VEC logs = NAME(splat)(0);
        IVEC exps = (IVEC){0};
        for (int b = 0; b < 64 && i + VL <= n; b++) {
            VEC prod = NAME(splat)(1);
            for (int m = 0; m < 8 && i + VL <= n; m++, i += VL) {
                IVEC bits = (IVEC)NAME(load)(p + i);
                exps += (bits >> MANT) - EXP_BIAS;
                prod *= (VEC)((bits & mant_mask) | one);
            }
            logs += NAME(log_v)(prod);
        }
        s += NAME(hsum)(logs);
        RI e = 0;
        #pragma GCC unroll 16
        for (int k = 0; k < VL; k++) e += exps[k];
        s += (double)e * 0.6931471805599453;
    }
    for (; i < n; i++) s += log(p[i]);
    return s;
}

/* sum a[i] b[i]: in R over blocks of 32 vectors, in double across blocks */
static inline __attribute__((always_inline)) double NAME(dot)(long n, const R *a, const R *b)
{
    double s = 0;
    long i = 0;
    while (i + VL <= n) {
        VEC acc = NAME(splat)(0);
        for (int k = 0; k < 32 && i + VL <= n; k++, i += VL) acc += NAME(load)(a + i) * NAME(load)(b + i);
        s += NAME(hsum)(acc);
    }
    for (; i < n; i++) s += (double)a[i] * b[i];
    return s;
}

static inline __attribute__((always_inline)) VEC NAME(relu_v)(VEC a)
{
    VEC zero = NAME(splat)(0);
    return NAME(blend)(a > zero, a, zero);
}

KERNEL_API KERNEL_CLONES int NAME(sdmrac_train_gradient)(const int *widths, int n_layers, int bayesian, int relu,
                                const R *theta, R *grad, int batch, const R *x, const R *y,
                                const R *noise, const double *weights, R *work, double *loss)
{
    const double nll_scale = weights[0], kl_scale = weights[1], l2_weight = weights[2];
    const double prior_sigma = weights[3];
    if (n_layers < 1 || n_layers > TRAIN_MAX_LAYERS) return 2;
    struct NAME(work) w;
    NAME(carve)(widths, n_layers, bayesian, batch, work, &w);
    long n_means = 0;
    for (int l = 0; l < n_layers; l++) n_means += (long)widths[l] * widths[l + 1] + widths[l + 1];
    const int k = widths[n_layers];
    const long size = n_means * (bayesian ? 2 : 1) + k + 1;
    const R *means = theta, *rho = theta + n_means, *head = theta + size - k - 1;
    R *g_means = grad, *g_rho = grad + n_means, *g_head = grad + size - k - 1;

    if (bayesian) {
        if (NAME(softplus_all)(n_means, rho, w.sigma, w.slope, w.var)) return 1;
    }

    /* forward */
    const R *h = x;
    const R *eps = noise;
    long offset = 0;
    for (int l = 0; l < n_layers; l++) {
        const int in = widths[l], out = widths[l + 1];
        struct NAME(layer_work) *lw = &w.layer[l];
        const R *mu_w = means + offset, *mu_b = mu_w + (long)in * out;
        NAME(mm)(batch, in, out, h, in, 1, mu_w, mu_b, lw->h);        /* the mean */
        if (bayesian) {
            const R *var_w = w.var + offset, *var_b = var_w + (long)in * out;
            for (long i = 0; i < (long)batch * in; i++) lw->sq[i] = h[i] * h[i];
            NAME(mm)(batch, in, out, lw->sq, in, 1, var_w, var_b, lw->sd);
            for (long i = 0; i < (long)batch * out; i++) {
                lw->sd[i] = SQRT(lw->sd[i]);
                lw->h[i] += lw->sd[i] * eps[i];
            }
            eps += (long)batch * out;
        }
        if (relu) APPLY(NAME(relu_v), lw->h, (long)batch * out, 0);
        else APPLY(NAME(tanh_v), lw->h, (long)batch * out, 0);
        h = lw->h;
        offset += (long)in * out + out;
    }

    /* head: residual r = h w + b - y, loss nll_scale mean r^2 */
    double value = 0;
    for (int b = 0; b < batch; b++) {
        R r = head[k];
        for (int j = 0; j < k; j++) r += h[(long)b * k + j] * head[j];
        r -= y[b];
        w.residual[b] = r;
        value += (double)r * r;
    }
    value *= nll_scale / batch;
    const R gscale = (R)(2.0 * nll_scale / batch);
    struct NAME(layer_work) *top = &w.layer[n_layers - 1];
    for (int j = 0; j <= k; j++) g_head[j] = 0;
    for (int b = 0; b < batch; b++) {
        R gf = w.residual[b] * gscale;
        for (int j = 0; j < k; j++) {
            g_head[j] += gf * h[(long)b * k + j];
            top->ga[(long)b * k + j] = gf * head[j];  /* dL/dh of the feature layer */
        }
        g_head[k] += gf;
    }

    /* backward */
    for (int l = n_layers - 1; l >= 0; l--) {
        const int in = widths[l], out = widths[l + 1];
        struct NAME(layer_work) *lw = &w.layer[l];
        offset -= (long)in * out + out;
        const R *xin = l > 0 ? w.layer[l - 1].h : x;
        const long n = (long)batch * out;
        for (long i = 0; i < n; i++) {
            R hv = lw->h[i];
            lw->ga[i] *= relu ? (R)(hv > 0) : (R)1 - hv * hv;
        }
        R *gw = g_means + offset, *gb = gw + (long)in * out;
        NAME(mm)(in, batch, out, xin, 1, in, lw->ga, NULL, gw);     /* x^T g_a */
        NAME(column_sums)(batch, out, lw->ga, gb);
        if (bayesian) {
            const R *eps_l = noise;
            for (int j = 0; j < l; j++) eps_l += (long)batch * widths[j + 1];
            for (long i = 0; i < n; i++) lw->gv[i] = (R)0.5 * (lw->ga[i] * eps_l[i] / lw->sd[i]);
            R *gvw = g_rho + offset, *gvb = gvw + (long)in * out;  /* dL/dsigma^2 for now */
            NAME(mm)(in, batch, out, lw->sq, 1, in, lw->gv, NULL, gvw);
            NAME(column_sums)(batch, out, lw->gv, gvb);
        }
        if (l > 0) {
            R *gx = w.layer[l - 1].ga;
            NAME(mm_nt)(batch, out, in, lw->ga, means + offset, lw->bt, gx);   /* g_a mu^T */
            if (bayesian) {
                NAME(mm_nt)(batch, out, in, lw->gv, w.var + offset, lw->bt, lw->t1);
                for (long i = 0; i < (long)batch * in; i++) gx[i] += (R)2 * xin[i] * lw->t1[i];
            }
        }
    }

    if (bayesian) {
        /* KL term: n (log ps - 1/2) - sum log sigma + (sum sigma^2 + sum mu^2) / (2 ps^2) */
        double sum_var = NAME(dot)(n_means, w.sigma, w.sigma);  /* sum sigma^2 */
        double sum_mu2 = NAME(dot)(n_means, means, means);
        double kl = n_means * (log(prior_sigma) - 0.5) - NAME(sum_log)(n_means, w.sigma)
                    + (sum_var + sum_mu2) * (0.5 / (prior_sigma * prior_sigma));
        value += kl_scale * kl;
        const R c = (R)(kl_scale / (prior_sigma * prior_sigma)), ks = (R)kl_scale;
        for (long i = 0; i < n_means; i++) {
            R s = w.sigma[i];
            g_means[i] += c * means[i];
            g_rho[i] = (g_rho[i] * s * (R)2 + c * s - ks / s) * w.slope[i];
        }
    }
    if (l2_weight != 0) {
        value += l2_weight * NAME(dot)(size, theta, theta);
        const R c = (R)(2.0 * l2_weight);
        for (long i = 0; i < size; i++) grad[i] += c * theta[i];
    }
    *loss = value;
    return 0;
}

/* Adam (training_round.Adam) with t the step count after this step. */
KERNEL_API KERNEL_CLONES void NAME(sdmrac_adam_step)(long n, R *theta, const R *grad, R *m, R *v, long t, double lr)
{
    const double b1 = 0.9, b2 = 0.999;
    const R c1 = (R)(1.0 - b1), c2 = (R)(1.0 - b2), rb1 = (R)b1, rb2 = (R)b2;
    const R root = (R)sqrt(1.0 - pow(b2, (double)t));
    const R step = (R)(lr / (1.0 - pow(b1, (double)t)));
    const R eps = (R)1e-8;
    for (long i = 0; i < n; i++) {
        R g = grad[i];
        R mi = m[i] * rb1 + g * c1;
        R vi = v[i] * rb2 + (g * g) * c2;
        m[i] = mi;
        v[i] = vi;
        theta[i] -= mi / (SQRT(vi) / root + eps) * step;
    }
}

#undef VEC
#undef IVEC
#undef APPLY
