/* Camera rays (internal). */
#ifndef BRDFD_CORE_CAMERA_H
#define BRDFD_CORE_CAMERA_H

#include <math.h>
#include <xmmintrin.h>

#include "cpu.h"
#include "error.h"
#include "fmath.h"
#include "render.h"

struct camera {
        enum camera_projection projection;
        float eye[3];
        float right[3], up[3], forward[3]; /* orthonormal, right-handed */
        float half_w, half_h;  /* pinhole: tan(fov/2) * aspect, tan(fov/2); ortho: world half sizes */
        float inv_w, inv_h;    /* 1 / full width, height */
};

/* Validates desc (errors prefixed "camera.") and builds the camera. */
int camera_init(const struct camera_desc *desc, const struct render_limits *limits,
                struct camera *ret, struct core_error *err);

/* Ray through the film point (x, y) in pixels of the full frame (pixel
 * (i, j) spans [i, i+1) x [j, j+1), row 0 at the top). dir is unit. */
static inline void camera_ray(const struct camera *c, float x, float y, float org[3], float dir[3])
{
        float sx = (2.0f * x * c->inv_w - 1.0f) * c->half_w;
        float sy = (1.0f - 2.0f * y * c->inv_h) * c->half_h;

        if (c->projection == CAMERA_ORTHOGRAPHIC) {
                for (unsigned k = 0; k < 3; k++) {
                        org[k] = c->eye[k] + sx * c->right[k] + sy * c->up[k];
                        dir[k] = c->forward[k];
                }
                return;
        }
        float d[3], len2 = 0.0f, inv;

        for (unsigned k = 0; k < 3; k++) {
                d[k] = c->forward[k] + sx * c->right[k] + sy * c->up[k];
                len2 += d[k] * d[k];
        }
        inv = 1.0f / sqrt_f(len2);
        for (unsigned k = 0; k < 3; k++) {
                org[k] = c->eye[k];
                dir[k] = d[k] * inv;
        }
}

/* camera_ray's directions for 4 pinhole film points at once, one SSE
 * operation per scalar one, in the same order (so the same bits), into
 * dir[k][0..3] (the origin is eye). */
static inline void camera_pinhole_dirs4(const struct camera *c, __m128 fx, __m128 fy, float *dx, float *dy,
                                        float *dz)
{
        const __m128 one = _mm_set1_ps(1.0f), two = _mm_set1_ps(2.0f);
        __m128 sx = _mm_mul_ps(_mm_sub_ps(_mm_mul_ps(_mm_mul_ps(two, fx), _mm_set1_ps(c->inv_w)), one),
                               _mm_set1_ps(c->half_w));
        __m128 sy = _mm_mul_ps(_mm_sub_ps(one, _mm_mul_ps(_mm_mul_ps(two, fy), _mm_set1_ps(c->inv_h))),
                               _mm_set1_ps(c->half_h));
        __m128 d[3], len2 = _mm_setzero_ps(), inv;
        float *out[3] = { dx, dy, dz };

        for (unsigned k = 0; k < 3; k++) {
                d[k] = _mm_add_ps(_mm_add_ps(_mm_set1_ps(c->forward[k]), _mm_mul_ps(sx, _mm_set1_ps(c->right[k]))),
                                  _mm_mul_ps(sy, _mm_set1_ps(c->up[k])));
                len2 = _mm_add_ps(len2, _mm_mul_ps(d[k], d[k]));
        }
        inv = _mm_div_ps(one, _mm_sqrt_ps(len2));
        for (unsigned k = 0; k < 3; k++)
                _mm_storeu_ps(out[k], _mm_mul_ps(d[k], inv));
}

/* The camera packet of the pixel-centred pinhole 4x4 block at (bx, by)
 * (lanes row-major; lanes at x >= x1 or y >= y1 invalid), for Embree's
 * 16-wide kernels, on CPUs with AVX-512F only (the caller checks
 * camera_have_packet16()): directions as camera_pinhole_dirs4 computes
 * them (the same operations in the same order, no FMA: the same bits),
 * origin eye, tnear 0, tfar infinity, time 0, mask ~0, id = lane, flags
 * 0, geomID and instID[0] invalid, and valid (-1 / 0); with copy, the
 * origins and directions also into copy[0..2] and copy[3..5] (16 floats
 * each, any alignment). With rh NULL only copy is written (the rays of a
 * packet another function builds) and valid may be NULL.
 *
 * Why a function of its own: Embree's AVX-512 kernel reads each field
 * of the packet, and the valid mask, with one 64-byte load. A load that
 * spans several smaller stores still in the store buffer cannot be
 * forwarded from them and waits until they reach L1, so a packet filled
 * four lanes per SSE store stalled at the kernel's first loads: under
 * perf, about 10 % of a beauty frame's Embree time at the femur view of
 * docs/render.md. Here each field is one 64-byte store. */
struct RTCRayHit16;
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define CAMERA_HAVE_PACKET16 1
void camera_pinhole_packet16(const struct camera *c, uint32_t bx, uint32_t by, uint32_t x1, uint32_t y1,
                             struct RTCRayHit16 *rh, int valid[16], float *const copy[6]);
static inline bool camera_have_packet16(const struct camera *c)
{
        return c->projection == CAMERA_PINHOLE && cpu_avx512f();
}
#endif

#endif
