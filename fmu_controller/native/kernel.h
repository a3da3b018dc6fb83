/* Shared definitions of the compiled kernels (every *.c of this folder goes into one library).
 *
 * KERNEL_API marks an exported function (the library is built with -fvisibility=hidden).
 * KERNEL_CLONES compiles a function twice, for baseline x86-64 and for x86-64-v3 (AVX2, FMA),
 * and lets the dynamic loader pick the variant the machine runs (GCC's target_clones): the
 * library never needs -march=native and runs on any x86-64 machine.
 */
#ifndef SDMRAC_KERNEL_H
#define SDMRAC_KERNEL_H

#define KERNEL_API __attribute__((visibility("default")))
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define KERNEL_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define KERNEL_CLONES
#endif

/* Eight float32 lanes (one AVX register; two SSE registers in the baseline clone). */
typedef float v8f __attribute__((vector_size(32)));

/* numpy's bit generator interface (numpy/random/bitgen.h): Generator.bit_generator.ctypes.
 * bit_generator points at one. */
#include <stdint.h>
typedef struct {
    void *state;
    uint64_t (*next_uint64)(void *);
    uint32_t (*next_uint32)(void *);
    double (*next_double)(void *);
    uint64_t (*next_raw)(void *);
} bitgen_t;

/* n standard normals from g by Box-Muller (normals.c). */
void sdmrac_normals_f32(const bitgen_t *g, float *out, long n);
void sdmrac_normals_f64(const bitgen_t *g, double *out, long n);

#endif
