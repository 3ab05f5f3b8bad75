#include "camera.h"

#include <errno.h>
#include <math.h>
#include <string.h>

#include "validate.h"

static bool finite3(const float v[3])
{
        return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]);
}

static double norm3(const double v[3])
{
        return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
}

static void cross3(const double a[3], const double b[3], double r[3])
{
        r[0] = a[1] * b[2] - a[2] * b[1];
        r[1] = a[2] * b[0] - a[0] * b[2];
        r[2] = a[0] * b[1] - a[1] * b[0];
}

static int check_size(const struct camera_desc *d, const struct render_limits *l,
                      struct core_error *err)
{
        if (d->width == 0 || d->height == 0)
                return core_error_set(err, -EINVAL, "camera.%s: must be > 0", d->width ? "height" : "width");
        if (d->width > l->max_width)
                return core_error_set(err, -E2BIG, "camera.width: %u exceeds max_width %u", d->width, l->max_width);
        if (d->height > l->max_height)
                return core_error_set(err, -E2BIG, "camera.height: %u exceeds max_height %u", d->height, l->max_height);
        if ((uint64_t)d->width * d->height > l->max_pixels)
                return core_error_set(err, -E2BIG, "camera: %ux%u exceeds max_pixels %llu", d->width, d->height,
                                      (unsigned long long)l->max_pixels);
        if (d->crop && (d->crop_x0 >= d->crop_x1 || d->crop_y0 >= d->crop_y1 ||
                        d->crop_x1 > d->width || d->crop_y1 > d->height))
                return core_error_set(err, -EINVAL, "camera.crop: [%u,%u)x[%u,%u) empty or outside %ux%u",
                                      d->crop_x0, d->crop_x1, d->crop_y0, d->crop_y1, d->width, d->height);
        return 0;
}

int camera_init(const struct camera_desc *d, const struct render_limits *l, struct camera *ret,
                struct core_error *err)
{
        double eye[3], tgt[3], fwd[3], up[3], right[3], u[3], len;
        const char *field = "";
        char why[160];
        float aspect;
        int r = check_size(d, l, err);

        if (r < 0)
                return r;
        if (d->projection != CAMERA_PINHOLE && d->projection != CAMERA_ORTHOGRAPHIC)
                return core_error_set(err, -EINVAL, "camera.projection: unknown value %d", (int)d->projection);
        if (!finite3(d->eye) || !finite3(d->target) || !finite3(d->up))
                return core_error_set(err, -EINVAL, "camera.%s: not finite",
                                      !finite3(d->eye) ? "eye" : !finite3(d->target) ? "target" : "up");
        for (unsigned k = 0; k < 3; k++) {
                eye[k] = d->eye[k];
                tgt[k] = d->target[k];
                fwd[k] = (double)d->target[k] - d->eye[k];
                up[k] = d->up[k];
        }
        /* The rule brdfctl applies before upload (proto/validate.c). */
        r = lim_check_camera(eye, tgt, up, &field, why, sizeof(why));
        if (r < 0)
                return core_error_set(err, r, "camera.%s: %s",
                                      strcmp(field, "look_at") == 0 ? "target" : field, why);
        len = norm3(fwd);
        for (unsigned k = 0; k < 3; k++)
                fwd[k] /= len;
        cross3(fwd, up, right);
        len = norm3(right);
        for (unsigned k = 0; k < 3; k++)
                right[k] /= len;
        cross3(right, fwd, u);
        aspect = (float)d->width / (float)d->height;
        if (d->projection == CAMERA_PINHOLE) {
                r = lim_check_fov(d->fov_y_deg, why, sizeof(why));
                if (r < 0)
                        return core_error_set(err, r, "camera.fov_y_deg: %s", why);
                ret->half_h = (float)tan(0.5 * d->fov_y_deg * M_PI / 180.0);
        } else {
                if (!(d->ortho_height > 0.0f) || !isfinite(d->ortho_height))
                        return core_error_set(err, -EINVAL, "camera.ortho_height: must be > 0, got %g",
                                              (double)d->ortho_height);
                ret->half_h = 0.5f * d->ortho_height;
        }
        ret->half_w = ret->half_h * aspect;
        ret->projection = d->projection;
        for (unsigned k = 0; k < 3; k++) {
                ret->eye[k] = (float)eye[k];
                ret->forward[k] = (float)fwd[k];
                ret->right[k] = (float)right[k];
                ret->up[k] = (float)u[k];
        }
        ret->inv_w = 1.0f / (float)d->width;
        ret->inv_h = 1.0f / (float)d->height;
        return 0;
}

#ifdef CAMERA_HAVE_PACKET16
#include <immintrin.h>
#include <embree3/rtcore.h>

/* (no contraction of a * b + c into FMA, which AVX-512F offers: the same
 * roundings as camera_pinhole_dirs4 and camera_ray) */
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
__attribute__((target("avx512f"))) void camera_pinhole_packet16(const struct camera *c, uint32_t bx, uint32_t by,
                                                                uint32_t x1, uint32_t y1, struct RTCRayHit16 *rh,
                                                                int valid[16], float *const copy[6])
{
        const __m512i lane = _mm512_setr_epi32(0, 1, 2, 3, 0, 1, 2, 3, 0, 1, 2, 3, 0, 1, 2, 3);
        const __m512i row = _mm512_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3);
        const __m512i px = _mm512_add_epi32(_mm512_set1_epi32((int32_t)bx), lane);
        const __m512i py = _mm512_add_epi32(_mm512_set1_epi32((int32_t)by), row);
        const __mmask16 in = _mm512_cmplt_epi32_mask(px, _mm512_set1_epi32((int32_t)x1)) &
                             _mm512_cmplt_epi32_mask(py, _mm512_set1_epi32((int32_t)y1));
        const __m512 half = _mm512_set1_ps(0.5f), one = _mm512_set1_ps(1.0f), two = _mm512_set1_ps(2.0f);
        /* film points at the pixel centres (pixel coordinates fit int32) */
        const __m512 fx = _mm512_add_ps(_mm512_cvtepi32_ps(px), half);
        const __m512 fy = _mm512_add_ps(_mm512_cvtepi32_ps(py), half);
        const __m512 sx = _mm512_mul_ps(_mm512_sub_ps(_mm512_mul_ps(_mm512_mul_ps(two, fx), _mm512_set1_ps(c->inv_w)), one),
                                        _mm512_set1_ps(c->half_w));
        const __m512 sy = _mm512_mul_ps(_mm512_sub_ps(one, _mm512_mul_ps(_mm512_mul_ps(two, fy), _mm512_set1_ps(c->inv_h))),
                                        _mm512_set1_ps(c->half_h));
        float *const org[3] = { rh ? rh->ray.org_x : NULL, rh ? rh->ray.org_y : NULL, rh ? rh->ray.org_z : NULL };
        float *const dir[3] = { rh ? rh->ray.dir_x : NULL, rh ? rh->ray.dir_y : NULL, rh ? rh->ray.dir_z : NULL };
        __m512 d[3], len2 = _mm512_setzero_ps(), inv;

        for (unsigned k = 0; k < 3; k++) {
                d[k] = _mm512_add_ps(_mm512_add_ps(_mm512_set1_ps(c->forward[k]), _mm512_mul_ps(sx, _mm512_set1_ps(c->right[k]))),
                                     _mm512_mul_ps(sy, _mm512_set1_ps(c->up[k])));
                len2 = _mm512_add_ps(len2, _mm512_mul_ps(d[k], d[k]));
        }
        inv = _mm512_div_ps(one, _mm512_sqrt_ps(len2));
        for (unsigned k = 0; k < 3; k++) {
                const __m512 e = _mm512_set1_ps(c->eye[k]), dk = _mm512_mul_ps(d[k], inv);

                if (rh) {
                        _mm512_store_ps(org[k], e);
                        _mm512_store_ps(dir[k], dk);
                }
                if (copy) {
                        _mm512_storeu_ps(copy[k], e);
                        _mm512_storeu_ps(copy[3 + k], dk);
                }
        }
        if (!rh)
                return;
        _mm512_store_ps(rh->ray.tnear, _mm512_setzero_ps());
        _mm512_store_ps(rh->ray.tfar, _mm512_set1_ps(INFINITY));
        _mm512_store_ps(rh->ray.time, _mm512_setzero_ps());
        _mm512_store_si512(rh->ray.mask, _mm512_set1_epi32(-1));
        _mm512_store_si512(rh->ray.id, _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15));
        _mm512_store_si512(rh->ray.flags, _mm512_setzero_si512());
        _mm512_store_si512(rh->hit.geomID, _mm512_set1_epi32((int)RTC_INVALID_GEOMETRY_ID));
        _mm512_store_si512(rh->hit.instID[0], _mm512_set1_epi32((int)RTC_INVALID_GEOMETRY_ID));
        _mm512_store_si512(valid, _mm512_maskz_mov_epi32(in, _mm512_set1_epi32(-1)));
}
#pragma GCC pop_options
#endif
