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
