/* Instruction-set questions, answered once (see cpu.h). */
#include "cpu.h"

#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>

#if defined(__x86_64__) && defined(__GNUC__)
#include <cpuid.h>
#define CPU_X86 1
#endif

/* -1: not asked yet; else a bit set: 1 avx512f, 2 avx512bw with ZMM state,
 * 4 f16c with AVX state. */
static atomic_int cpu_bits = -1;
static atomic_bool forced_baseline;

static int probe(void)
{
        int bits = 0;
        const char *env = getenv("BRDFD_CPU_BASELINE");

        if (env && *env && strcmp(env, "0") != 0)
                return 0;
#ifdef CPU_X86
        /* cpuid rather than __builtin_cpu_supports: clang 14's runtime (the
         * fuzzing build) lacks some of the latter's features (f16c among
         * them), and valgrind's CPU reports none of these (the baseline
         * paths). Each needs the OS to save its register state too (OSXSAVE,
         * then XCR0: bits 1-2 SSE and AVX, 5-7 the AVX-512 state). */
        unsigned a, b, c, d, lo = 0, hi = 0;

        if (!__get_cpuid(1, &a, &b, &c, &d) || !(c & bit_OSXSAVE))
                return 0;
        __asm__ volatile("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
        (void)hi;
        if ((c & bit_AVX) && (c & bit_F16C) && (lo & 0x6) == 0x6)
                bits |= 4;
        if (__get_cpuid_count(7, 0, &a, &b, &c, &d) && (b & bit_AVX512F) && (lo & 0xe6) == 0xe6)
                bits |= 1 | ((b & bit_AVX512BW) ? 2 : 0) | ((b & bit_AVX512BW) && (c & bit_AVX512VBMI) ? 8 : 0);
#endif
        return bits;
}

static int cpu_has(int bit)
{
        int bits = atomic_load_explicit(&cpu_bits, memory_order_relaxed);

        if (atomic_load_explicit(&forced_baseline, memory_order_relaxed))
                return 0;
        if (bits < 0) {
                bits = probe(); /* two threads may both probe: the same answer */
                atomic_store_explicit(&cpu_bits, bits, memory_order_relaxed);
        }
        return bits & bit;
}

bool cpu_avx512f(void)
{
        return cpu_has(1);
}

bool cpu_avx512bw(void)
{
        return cpu_has(2);
}

bool cpu_f16c(void)
{
        return cpu_has(4);
}

bool cpu_avx512vbmi(void)
{
        return cpu_has(8);
}

void cpu_force_baseline(bool baseline)
{
        atomic_store(&forced_baseline, baseline);
}
