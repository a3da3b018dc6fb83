/* Standard normals from numpy's bit generator, by Box-Muller (fmu_controller/normals.py).
 *
 * One 64-bit word w of the generator's next_uint64 makes one pair: with hi = w >> 32 and
 * lo = w mod 2^32 (both exact in double),
 *
 *     u1 = (hi + 1) 2^-32 in (0, 1],   u2 = lo 2^-32 in [0, 1),
 *     r = sqrt(-2 ln u1),   a = (2 pi) u2,   z0 = r cos a,   z1 = r sin a,
 *
 * in double, z0 then z1 written to the output (rounded to float32 by the f32 variant).  An odd
 * count takes z0 of one more word.  The tail is truncated where u1 is smallest, 2^-32:
 * |z| <= r_max = sqrt(64 ln 2) = 6.66, the mass P(|Z| > 6.66) = 2.7e-11 of the normal; near
 * r_max the radius takes coarse steps (u1 = 2^-32, 2^-31, ... give r = 6.66, 6.56, ...).  The
 * angle's resolution is 2 pi 2^-32 = 1.5e-9 rad.
 *
 * log and sincos are glibc's vector functions (libmvec, glibc >= 2.22, a few double ulp):
 * four lanes (AVX2) where the CPU has x86-64-v3, two (SSE2) otherwise, chosen at run time.
 * sincos, one call for both, costs half of sin and cos called apart.
 * numpy's float64 log/sin/cos of the same arguments (the reference) agree to a few ulp, so
 * the float32 results are the same but for the rare ones within that distance of a rounding
 * boundary (tests/test_normals.py).
 */
#include <immintrin.h>
#include <math.h>
#include <stdint.h>

#include "kernel.h"

/* Words per pass: their pairs are computed into a buffer of doubles, then written out. */
#define CHUNK 128

/* glibc's vector functions (libmvec): log, and sincos, whose pointer arguments hold one
 * address per lane, where that lane's sine and cosine go. */
typedef uint64_t v2u64 __attribute__((vector_size(16)));
typedef double v2d __attribute__((vector_size(16)));
v2d _ZGVbN2v_log(v2d);
void _ZGVbN2vvv_sincos(v2d, v2u64, v2u64);

#pragma GCC push_options
#pragma GCC target("arch=x86-64-v3")  /* the 256-bit arguments need AVX */
typedef uint64_t v4u64 __attribute__((vector_size(32)));
typedef double v4d __attribute__((vector_size(32)));
v4d _ZGVdN4v_log(v4d);
void _ZGVdN4vvv_sincos(v4d, v4u64, v4u64);
#pragma GCC pop_options

/* 2^52 as a double and its bits: (2^52 bits | x) read as a double is 2^52 + x for x < 2^32. */
#define EXP52 0x4330000000000000ULL
#define TWO52 4503599627370496.0
#define TWO_PI 6.283185307179586  /* 2 * np.pi */

/* The pairs of `words` words (a multiple of the lane count) into z[2 i], z[2 i + 1], in the
 * double operations of fmu_controller/normals.py (box_muller): no fused multiply-add. */
#define PAIRS(name, vu, vd, lanes, vlog, vsincos, vsqrt, attr)                                \
    static attr __attribute__((optimize("fp-contract=off"))) void                              \
    name(const uint64_t *restrict w, int words, double *restrict z) {                         \
        double sin_a[lanes], cos_a[lanes];                                                     \
        vu to_sin, to_cos;                                                                     \
        for (int k = 0; k < lanes; k++)                                                        \
            to_sin[k] = (uintptr_t)(sin_a + k), to_cos[k] = (uintptr_t)(cos_a + k);            \
        for (int i = 0; i < words; i += lanes) {                                               \
            vu x;                                                                              \
            __builtin_memcpy(&x, w + i, sizeof x);                                             \
            const vd hi = (vd)((x >> 32) | EXP52) - TWO52;                                     \
            const vd lo = (vd)((x & 0xFFFFFFFFULL) | EXP52) - TWO52;                           \
            const vd r = vsqrt(-2.0 * vlog((hi + 1.0) * 0x1p-32));                             \
            vsincos((lo * 0x1p-32) * TWO_PI, to_sin, to_cos);                                  \
            for (int k = 0; k < lanes; k++)                                                    \
                z[2 * (i + k)] = r[k] * cos_a[k], z[2 * (i + k) + 1] = r[k] * sin_a[k];        \
        }                                                                                      \
    }

PAIRS(pairs_sse2, v2u64, v2d, 2, _ZGVbN2v_log, _ZGVbN2vvv_sincos, _mm_sqrt_pd, )
PAIRS(pairs_avx2, v4u64, v4d, 4, _ZGVdN4v_log, _ZGVdN4vvv_sincos, _mm256_sqrt_pd,
      __attribute__((target("arch=x86-64-v3"))))

/* Whether this CPU runs the x86-64-v3 code (checked once). */
static int use_avx2(void) {
    static int answer = -1;
    if (answer < 0) {
        __builtin_cpu_init();
        answer = __builtin_cpu_supports("x86-64-v3") ? 1 : 0;
    }
    return answer;
}

/* n normals from g into out (float32 if f32, else float64), CHUNK words at a time, by the
 * x86-64-v3 code if avx2, else by the baseline code. */
static void normals(const bitgen_t *g, void *out, long n, int f32, int avx2) {
    uint64_t w[CHUNK];
    double z[2 * CHUNK];
    for (long done = 0; done < n;) {
        const long left = n - done;
        const int words = left >= 2 * CHUNK ? CHUNK : (int)((left + 1) / 2);
        const int count = left >= 2 * CHUNK ? 2 * CHUNK : (int)left;
        for (int i = 0; i < words; i++) w[i] = g->next_uint64(g->state);
        const int padded = (words + 3) & ~3;  /* whole vectors; the padding is not written */
        for (int i = words; i < padded; i++) w[i] = 0;
        if (avx2)
            pairs_avx2(w, padded, z);
        else
            pairs_sse2(w, padded, z);
        if (f32) {
            float *o = (float *)out + done;
            for (int i = 0; i < count; i++) o[i] = (float)z[i];
        } else {
            double *o = (double *)out + done;
            for (int i = 0; i < count; i++) o[i] = z[i];
        }
        done += count;
    }
}

/* n float32 standard normals from numpy's bit generator g (see the top of this file). */
KERNEL_API void sdmrac_normals_f32(const bitgen_t *g, float *out, long n) {
    normals(g, out, n, 1, use_avx2());
}

/* n float64 standard normals from numpy's bit generator g (see the top of this file). */
KERNEL_API void sdmrac_normals_f64(const bitgen_t *g, double *out, long n) {
    normals(g, out, n, 0, use_avx2());
}

/* sdmrac_normals_f64 by the baseline (SSE2) code whatever the CPU, for the tests. */
KERNEL_API void sdmrac_normals_baseline_f64(const bitgen_t *g, double *out, long n) {
    normals(g, out, n, 0, 0);
}

/* The raw words of g (next_uint64), for the tests: numpy's random_raw gives the same. */
KERNEL_API void sdmrac_raw_words(const bitgen_t *g, uint64_t *out, long n) {
    for (long i = 0; i < n; i++) out[i] = g->next_uint64(g->state);
}
