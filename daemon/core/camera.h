/* Camera rays (internal). */
#ifndef BRDFD_CORE_CAMERA_H
#define BRDFD_CORE_CAMERA_H

#include <math.h>
#include <xmmintrin.h>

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

#endif
