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

/* A block of C = A B + bias: RB rows by CV vectors of columns, C[r][c] = C[r * ldc + c],
 * B[k][c] = B[k * ldb + c], A[r][k] = A[r * ar + k * ac], bias NULL or CV vectors.  The
 * RB * CV accumulators stay in registers over all of K (RB * CV <= 12, AVX's 16 registers
 * hold them, CV vectors of B and one broadcast of A). */
static inline __attribute__((always_inline)) void NAME(mm_block)(
    const int RB, const int CV, int K, const R *A, long ar, long ac, const R *B, long ldb,
    const R *bias, R *C, long ldc)
{
    VEC acc[6][4];
    #pragma GCC unroll 16
    for (int c = 0; c < CV; c++) {
        VEC b0 = bias ? NAME(load)(bias + c * VL) : NAME(splat)(0);
        #pragma GCC unroll 16
        for (int r = 0; r < RB; r++) acc[r][c] = b0;
    }
    for (int k = 0; k < K; k++) {
        VEC v[4];
        #pragma GCC unroll 16
        for (int c = 0; c < CV; c++) v[c] = NAME(load)(B + (long)k * ldb + c * VL);
        #pragma GCC unroll 16
        for (int r = 0; r < RB; r++) {
            R a = A[(long)r * ar + (long)k * ac];
            #pragma GCC unroll 16
            for (int c = 0; c < CV; c++) acc[r][c] += a * v[c];
        }
    }
    #pragma GCC unroll 16
    for (int r = 0; r < RB; r++) {
        #pragma GCC unroll 16
        for (int c = 0; c < CV; c++) NAME(store)(C + (long)r * ldc + c * VL, acc[r][c]);
    }
}

/* Rows i .. i + RB of C = A B + bias (C is M x N, B is K x N): blocks of CV vectors of
 * columns; the last, narrower one from a copy of B's last columns padded with zeros to CV
 * vectors (pad, K x CV VL) into a block on the stack. */
static inline __attribute__((always_inline)) void NAME(mm_strip)(
    const int RB, const int CV, int i, int K, int N, const R *A, long ar, long ac, const R *B,
    const R *bias, R *C, R *pad, int *padded_cv)
{
    const int W = CV * VL;
    const R *a = A + (long)i * ar;
    int j = 0;
    for (; j + W <= N; j += W)
        NAME(mm_block)(RB, CV, K, a, ar, ac, B + j, N, bias ? bias + j : NULL,
                       C + (long)i * N + j, N);
    if (j == N) return;
    const int rest = N - j;
    if (rest % VL == 0) {  /* whole vectors: a narrower block in place */
        const R *bj = bias ? bias + j : NULL;
        R *cj = C + (long)i * N + j;
        switch (rest / VL) {
        case 1: NAME(mm_block)(RB, 1, K, a, ar, ac, B + j, N, bj, cj, N); break;
        case 2: NAME(mm_block)(RB, 2 < CV ? 2 : 1, K, a, ar, ac, B + j, N, bj, cj, N); break;
        default: NAME(mm_block)(RB, 3 < CV ? 3 : 1, K, a, ar, ac, B + j, N, bj, cj, N); break;
        }
        return;
    }
    if (*padded_cv != CV) {  /* one copy per block width, not per strip */
        for (int k = 0; k < K; k++) {
            for (int c = 0; c < rest; c++) pad[(long)k * W + c] = B[(long)k * N + j + c];
            for (int c = rest; c < W; c++) pad[(long)k * W + c] = 0;
        }
        *padded_cv = CV;
    }
    R pb[4 * VL], out[6 * 4 * VL];
    for (int c = 0; c < W; c++) pb[c] = bias && c < rest ? bias[j + c] : 0;
    NAME(mm_block)(RB, CV, K, a, ar, ac, pad, W, pb, out, W);
    for (int r = 0; r < RB; r++)
        for (int c = 0; c < rest; c++) C[(long)(i + r) * N + j + c] = out[r * W + c];
}

/* C = A B + bias: C is M x N, B is K x N (row-major, contiguous), A[i][k] = A[i * ar + k * ac]
 * (so A or its transpose), bias NULL or N.  Strips of 6 rows by 2 vectors; the remaining
 * 1 to 5 rows as one strip of wider blocks (5 x 2, 4 x 3, 3 x 4, 2 x 4, 1 x 4 vectors), so
 * that a few rows (a small batch) still keep 8 to 12 accumulators busy.  pad: K x 4 VL. */
static KERNEL_CLONES void NAME(mm)(int M, int K, int N, const R *A, long ar, long ac, const R *B,
                     const R *bias, R *C, R *pad)
{
    int padded_cv = 0;
    int i = 0;
    for (; i + 6 <= M; i += 6) NAME(mm_strip)(6, 2, i, K, N, A, ar, ac, B, bias, C, pad, &padded_cv);
    switch (M - i) {
    case 5: NAME(mm_strip)(5, 2, i, K, N, A, ar, ac, B, bias, C, pad, &padded_cv); break;
    case 4: NAME(mm_strip)(4, 3, i, K, N, A, ar, ac, B, bias, C, pad, &padded_cv); break;
    case 3: NAME(mm_strip)(3, 4, i, K, N, A, ar, ac, B, bias, C, pad, &padded_cv); break;
    case 2: NAME(mm_strip)(2, 4, i, K, N, A, ar, ac, B, bias, C, pad, &padded_cv); break;
    case 1: NAME(mm_strip)(1, 4, i, K, N, A, ar, ac, B, bias, C, pad, &padded_cv); break;
    default: break;
    }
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
 * a dot product of two contiguous rows; register tiles of 3 rows of A and 4 of B (12
 * accumulators; the last tile of a short edge repeats a row and drops its results).  For short
 * rows (K < 4 VL) B is transposed into bt (K x N) and C = A bt by mm instead (pad as mm's). */
static KERNEL_CLONES void NAME(mm_nt)(int M, int K, int N, const R *A, const R *B, R *bt, R *C, R *pad)
{
    if (K < 4 * VL) {
        for (int j = 0; j < N; j++)
            for (int k = 0; k < K; k++) bt[(long)k * N + j] = B[(long)j * K + k];
        NAME(mm)(M, K, N, A, K, 1, bt, NULL, C, pad);
        return;
    }
    int kv = K - K % VL;
    for (int i = 0; i < M; i += 3) {
        int rows = M - i < 3 ? M - i : 3;
        const R *a[3];
        #pragma GCC unroll 16
        for (int r = 0; r < 3; r++) a[r] = A + (long)(i + (r < rows ? r : rows - 1)) * K;
        for (int j = 0; j < N; j += 4) {
            int cols = N - j < 4 ? N - j : 4;
            const R *b[4];
            #pragma GCC unroll 16
            for (int c = 0; c < 4; c++) b[c] = B + (long)(j + (c < cols ? c : cols - 1)) * K;
            VEC acc[3][4];
            #pragma GCC unroll 16
            for (int r = 0; r < 3; r++)
                #pragma GCC unroll 16
                for (int c = 0; c < 4; c++) acc[r][c] = NAME(splat)(0);
            for (int k = 0; k < kv; k += VL) {
                VEC x[3];
                #pragma GCC unroll 16
                for (int r = 0; r < 3; r++) x[r] = NAME(load)(a[r] + k);
                #pragma GCC unroll 16
                for (int c = 0; c < 4; c++) {
                    VEC y = NAME(load)(b[c] + k);
                    #pragma GCC unroll 16
                    for (int r = 0; r < 3; r++) acc[r][c] += x[r] * y;
                }
            }
            for (int r = 0; r < rows; r++) {
                VEC sums = NAME(sum4)(acc[r][0], acc[r][1], acc[r][2], acc[r][3]);
                for (int c = 0; c < cols; c++) {
                    R t = sums[c];
                    for (int k = kv; k < K; k++) t += a[r][k] * b[c][k];
                    C[(long)(i + r) * N + j + c] = t;
                }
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
    R *var, *chain_p, *chain_q, *residual, *pad;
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
        TAKE(w->var, n_means);
        TAKE(w->chain_p, n_means);
        TAKE(w->chain_q, n_means);
    }
    TAKE(w->residual, batch);
    long longest = batch;  /* the K of the products: a layer's width or the batch */
    for (int l = 0; l <= n_layers; l++) if (widths[l] > longest) longest = widths[l];
    TAKE(w->pad, longest * 32);  /* 4 VL elements a row in either precision (the count is shared) */
#undef TAKE
    return used;
}

/* One pass over rho and the means: sigma = softplus(rho) = max(rho, 0) + log1p(e),
 * e = exp(-|rho|) in (0, 1], with log1p(e) = 2 atanh(s) = 2 (s + s^3/3 + s^5/5 + ...),
 * s = e / (2 + e) <= 1/3 (LOG1P_TERMS terms), and slope = dsigma/drho = sigmoid(rho) =
 * (rho >= 0 ? 1 : e) / (1 + e).  Stores var = sigma^2 (the forward pass's) and the two
 * coefficients of the chain from dL/dvar to dL/drho with the KL term's gradient,
 *   dL/drho = (dL/dvar 2 sigma + c sigma - ks / sigma) slope = dL/dvar p + q,
 *   p = 2 sigma slope,  q = (c sigma - ks / sigma) slope,
 * (c = kl_scale / prior_sigma^2, ks = kl_scale); sums sigma^2 and mu^2 (in R over blocks of
 * 32 vectors, in double across blocks) and log sigma (sum of the exponents plus the logarithms
 * of products of 8 mantissas, each below 256).  Returns 1 if some rho is below RHO_MIN or not
 * a number (the sums and arrays are then not to be used). */
struct NAME(kl_sums) { double var, mu2, log_sigma; };

/* (sum of the lanes of exps) ln 2 */
static inline __attribute__((always_inline)) double NAME(exponent_sum)(IVEC exps)
{
    RI e = 0;
    #pragma GCC unroll 16
    for (int k = 0; k < VL; k++) e += exps[k];
    return (double)e * 0.6931471805599453;
}

static inline __attribute__((always_inline)) VEC NAME(softplus_chain)(
    VEC x, R c, R ks, VEC *var, VEC *p, VEC *q, IVEC *outside)
{
    IVEC sign_bit = (IVEC)NAME(splat)(-1) ^ (IVEC)NAME(splat)(1);  /* bits of -1 and 1 */
    IVEC negative = x < (R)0;
    VEC e = NAME(exp_v)((VEC)((IVEC)x | sign_bit));
    VEC e1 = e + (R)1;
    VEC s = e / (e + (R)2);
    VEC s2 = s * s;
    VEC poly = NAME(splat)((R)1 / (R)(2 * LOG1P_TERMS - 1));
    #pragma GCC unroll 16
    for (int k = LOG1P_TERMS - 2; k >= 0; k--) poly = poly * s2 + (R)1 / (R)(2 * k + 1);
    VEC zero = NAME(splat)(0);
    VEC sg = NAME(blend)(negative, zero, x) + (R)2 * s * poly;
    VEC top = NAME(blend)(negative, e, NAME(splat)(1));     /* slope = top / e1 */
    VEC inv = (R)1 / (e1 * sg);                             /* 1 / (e1 sigma) */
    VEC slope = top * sg * inv;
    *var = sg * sg;
    *p = (R)2 * sg * slope;
    *q = c * sg * slope - ks * (top * inv);
    *outside |= ~(x >= (R)RHO_MIN);
    return sg;
}

static inline __attribute__((always_inline)) int NAME(softplus_kl)(
    long n, const R *rho, const R *mu, R c, R ks, R *var, R *p, R *q, struct NAME(kl_sums) *sums)
{
    const RI mant_mask = ((RI)1 << MANT) - 1;
    const IVEC one = (IVEC){0} + ((RI)EXP_BIAS << MANT);
    IVEC outside = (IVEC){0};
    double sum_var = 0, sum_mu2 = 0, sum_log = 0;
    VEC logs = NAME(splat)(0);
    IVEC exps = (IVEC){0};
    int groups = 0;
    long i = 0;
    while (i + VL <= n) {
        VEC acc_var = NAME(splat)(0), acc_mu2 = NAME(splat)(0);
        for (int b = 0; b < 4 && i + VL <= n; b++) {       /* 4 groups of 8 vectors */
            VEC prod = NAME(splat)(1);
            for (int m = 0; m < 8 && i + VL <= n; m++, i += VL) {
                VEC v, pv, qv;
                VEC sg = NAME(softplus_chain)(NAME(load)(rho + i), c, ks, &v, &pv, &qv, &outside);
                NAME(store)(var + i, v);
                NAME(store)(p + i, pv);
                NAME(store)(q + i, qv);
                VEC mv = NAME(load)(mu + i);
                acc_var += v;
                acc_mu2 += mv * mv;
                IVEC bits = (IVEC)sg;
                exps += (bits >> MANT) - EXP_BIAS;
                prod *= (VEC)((bits & mant_mask) | one);
            }
            logs += NAME(log_v)(prod);
            if (++groups == 64) {
                sum_log += NAME(hsum)(logs) + NAME(exponent_sum)(exps);
                logs = NAME(splat)(0);
                exps = (IVEC){0};
                groups = 0;
            }
        }
        sum_var += NAME(hsum)(acc_var);
        sum_mu2 += NAME(hsum)(acc_mu2);
    }
    sum_log += NAME(hsum)(logs) + NAME(exponent_sum)(exps);
    if (i < n) {  /* the tail through a padded vector */
        R r[VL], v[VL], pv[VL], qv[VL], sg[VL];
        #pragma GCC unroll 16
        for (int k = 0; k < VL; k++) r[k] = i + k < n ? rho[i + k] : 0;
        VEC vv, pp, qq;
        NAME(store)(sg, NAME(softplus_chain)(NAME(load)(r), c, ks, &vv, &pp, &qq, &outside));
        NAME(store)(v, vv);
        NAME(store)(pv, pp);
        NAME(store)(qv, qq);
        for (int k = 0; i + k < n; k++) {
            var[i + k] = v[k];
            p[i + k] = pv[k];
            q[i + k] = qv[k];
            sum_var += v[k];
            sum_mu2 += (double)mu[i + k] * mu[i + k];
            sum_log += log(sg[k]);
        }
    }
    sums->var = sum_var;
    sums->mu2 = sum_mu2;
    sums->log_sigma = sum_log;
    RI any = 0;
    #pragma GCC unroll 16
    for (int k = 0; k < VL; k++) any |= outside[k];
    return any != 0;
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

    /* KL term: n (log ps - 1/2) - sum log sigma + (sum sigma^2 + sum mu^2) / (2 ps^2) */
    double kl = 0;
    if (bayesian) {
        const R c = (R)(kl_scale / (prior_sigma * prior_sigma)), ks = (R)kl_scale;
        struct NAME(kl_sums) sums;
        if (NAME(softplus_kl)(n_means, rho, means, c, ks, w.var, w.chain_p, w.chain_q, &sums))
            return 1;
        kl = n_means * (log(prior_sigma) - 0.5) - sums.log_sigma
             + (sums.var + sums.mu2) * (0.5 / (prior_sigma * prior_sigma));
    }

    /* forward */
    const R *h = x;
    const R *eps = noise;
    long offset = 0;
    for (int l = 0; l < n_layers; l++) {
        const int in = widths[l], out = widths[l + 1];
        struct NAME(layer_work) *lw = &w.layer[l];
        const R *mu_w = means + offset, *mu_b = mu_w + (long)in * out;
        NAME(mm)(batch, in, out, h, in, 1, mu_w, mu_b, lw->h, w.pad);        /* the mean */
        if (bayesian) {
            const R *var_w = w.var + offset, *var_b = var_w + (long)in * out;
            for (long i = 0; i < (long)batch * in; i++) lw->sq[i] = h[i] * h[i];
            NAME(mm)(batch, in, out, lw->sq, in, 1, var_w, var_b, lw->sd, w.pad);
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
        NAME(mm)(in, batch, out, xin, 1, in, lw->ga, NULL, gw, w.pad);     /* x^T g_a */
        NAME(column_sums)(batch, out, lw->ga, gb);
        if (bayesian) {
            const R *eps_l = noise;
            for (int j = 0; j < l; j++) eps_l += (long)batch * widths[j + 1];
            for (long i = 0; i < n; i++) lw->gv[i] = (R)0.5 * (lw->ga[i] * eps_l[i] / lw->sd[i]);
            R *gvw = g_rho + offset, *gvb = gvw + (long)in * out;  /* dL/dsigma^2 for now */
            NAME(mm)(in, batch, out, lw->sq, 1, in, lw->gv, NULL, gvw, w.pad);
            NAME(column_sums)(batch, out, lw->gv, gvb);
        }
        if (l > 0) {
            R *gx = w.layer[l - 1].ga;
            NAME(mm_nt)(batch, out, in, lw->ga, means + offset, lw->bt, gx, w.pad);   /* g_a mu^T */
            if (bayesian) {
                NAME(mm_nt)(batch, out, in, lw->gv, w.var + offset, lw->bt, lw->t1, w.pad);
                for (long i = 0; i < (long)batch * in; i++) gx[i] += (R)2 * xin[i] * lw->t1[i];
            }
        }
    }

    if (bayesian) {
        value += kl_scale * kl;
        const R c = (R)(kl_scale / (prior_sigma * prior_sigma));
        for (long i = 0; i < n_means; i++) {
            g_means[i] += c * means[i];
            g_rho[i] = g_rho[i] * w.chain_p[i] + w.chain_q[i];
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
    /* step m / (sqrt(v) / root + eps) = (step root) m / (sqrt(v) + eps root): one division */
    const double root = sqrt(1.0 - pow(b2, (double)t));
    const R step_root = (R)(lr / (1.0 - pow(b1, (double)t)) * root);
    const R eps_root = (R)(1e-8 * root);
    for (long i = 0; i < n; i++) {
        R g = grad[i];
        R mi = m[i] * rb1 + g * c1;
        R vi = v[i] * rb2 + (g * g) * c2;
        m[i] = mi;
        v[i] = vi;
        theta[i] -= step_root * mi / (SQRT(vi) + eps_root);
    }
}

#undef VEC
#undef IVEC
#undef APPLY
