/* Float helpers for the hot paths (internal). */
#ifndef BRDFD_CORE_FMATH_H
#define BRDFD_CORE_FMATH_H

#include <xmmintrin.h>

/* The correctly rounded square root (same value as sqrtf), without the
 * errno check GCC wraps around sqrtf unless -fno-math-errno: one branch
 * less per ray. NaN for x < 0, as sqrtf. */
static inline float sqrt_f(float x)
{
        return _mm_cvtss_f32(_mm_sqrt_ss(_mm_set_ss(x)));
}

#endif
