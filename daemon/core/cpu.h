/* Which wide instruction sets the render core's own code may use.
 *
 * Every dispatch point of ours (render_direct's AVX-512 tile loop and
 * stores, the packet camera, exr_deflate's match masks and literal
 * writer, exr.c's F16C half conversion and ZIP reorder) asks here, so one
 * switch runs the baseline (SSE2) paths on a machine that has AVX-512:
 * BRDFD_CPU_BASELINE=1 in the environment (read once, at the first
 * question), or cpu_force_baseline() from a test. That is how the tests
 * show both paths give the same bits on the machines we have, which all
 * have AVX-512, for the machines our users have, many of which do not
 * (docs/render.md "Instruction sets"). Not covered: Embree's own kernels
 * (Embree picks them itself) and brdf_batch's target_clones (resolved by
 * the loader before main). */
#ifndef BRDFD_CPU_H
#define BRDFD_CPU_H

#include <stdbool.h>

/* AVX-512F (our target("avx512f") code). */
bool cpu_avx512f(void);
/* AVX-512F and BW, with the OS saving ZMM state (cpuid and xgetbv). */
bool cpu_avx512bw(void);
/* F16C (and AVX, whose state it needs): exr.c's 8-wide half conversion. */
bool cpu_f16c(void);
/* AVX-512BW and VBMI, with ZMM state (exr.c's ZIP reorder, exr_deflate's
 * literal writer: vpermt2b). */
bool cpu_avx512vbmi(void);
/* true: all four answer false from now on, whatever the CPU has; false: the
 * CPU's answers again. Call it while no render or encode runs. */
void cpu_force_baseline(bool baseline);

#endif
