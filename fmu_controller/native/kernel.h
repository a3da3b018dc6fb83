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

#endif
