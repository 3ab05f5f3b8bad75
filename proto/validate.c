/* The shared checks (validate.h). Each mirrors, in the same float
 * arithmetic, what the render core does with the value, so that a value
 * passing here cannot fail there. */
#include "validate.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

__attribute__((format(printf, 3, 4))) static int why_set(char *why, size_t n, const char *fmt, ...)
{
        va_list ap;

        if (why && n) {
                va_start(ap, fmt);
                vsnprintf(why, n, fmt, ap);
                va_end(ap);
        }
        return -EINVAL;
}

struct lim_num lim_num(double d)
{
        struct lim_num r;

        /* Integers print as integers (not 1e+07), up to where doubles
         * stop being exact. */
        if (d == floor(d) && fabs(d) < 1e15) {
                snprintf(r.s, sizeof(r.s), "%.0f", d);
                return r;
        }
        for (int prec = 1; prec <= 17; prec++) {
                snprintf(r.s, sizeof(r.s), "%.*g", prec, d);
                if (strtod(r.s, NULL) == d)
                        break;
        }
        return r;
}

#define num lim_num

static bool to_float3(const double in[3], float out[3])
{
        for (int k = 0; k < 3; k++) {
                out[k] = (float)in[k];
                if (!isfinite(out[k]))
                        return false;
        }
        return true;
}

static double len3f(const float v[3])
{
        return sqrt((double)v[0] * v[0] + (double)v[1] * v[1] + (double)v[2] * v[2]);
}

/* Scaled, so that the length of [1e-300, 0, 0] is 1e-300, not 0. */
static double len3(const double v[3])
{
        double m = fmax(fabs(v[0]), fmax(fabs(v[1]), fabs(v[2])));

        if (!(m > 0) || !isfinite(m))
                return m;
        return m * sqrt((v[0] / m) * (v[0] / m) + (v[1] / m) * (v[1] / m) + (v[2] / m) * (v[2] / m));
}

static void cross3(const double a[3], const double b[3], double r[3])
{
        r[0] = a[1] * b[2] - a[2] * b[1];
        r[1] = a[2] * b[0] - a[0] * b[2];
        r[2] = a[0] * b[1] - a[1] * b[0];
}

int lim_check_fov(double deg, char *why, size_t n)
{
        float f = (float)deg;

        if (!(f > 0.0f && f <= (float)LIM_FOV_MAX_DEG))
                return why_set(why, n, "must be in (0, %s], got %s%s", num(LIM_FOV_MAX_DEG).s, num(deg).s,
                               deg > 0 && f == 0.0f ? " (0 in single precision)" : "");
        return 0;
}

int lim_check_coordinate(double v, char *why, size_t n)
{
        float f = (float)v;

        if (!isfinite(f))
                return why_set(why, n, "%s is not finite in single precision", num(v).s);
        if (fabs((double)f) > LIM_MAX_ABS_COORDINATE)
                return why_set(why, n, "|%s| exceeds max_abs_coordinate %s", num(v).s,
                               num(LIM_MAX_ABS_COORDINATE).s);
        return 0;
}

int lim_check_radius(double r, char *why, size_t n)
{
        int ret = lim_check_coordinate(r, why, n);

        if (ret == 0 && !((float)r > 0.0f))
                return why_set(why, n, "must be > 0, got %s%s", num(r).s,
                               r > 0 ? " (0 in single precision, which brdfd computes in)" : "");
        return ret;
}

int lim_check_direction(const double v[3], char *why, size_t n)
{
        float f[3];

        if (!to_float3(v, f))
                return why_set(why, n, "not finite in single precision");
        if (v[0] == 0 && v[1] == 0 && v[2] == 0)
                return why_set(why, n, "must not be the zero vector");
        /* The core divides by this length (light.c unit_dir). */
        if (!(len3f(f) > 0))
                return why_set(why, n,
                               "length %s is 0 in single precision, which brdfd computes in: it cannot be normalized (scale it up)",
                               num(len3(v)).s);
        return 0;
}

int lim_check_camera(const double eye[3], const double look_at[3], const double up[3],
                     const char **ret_field, char *why, size_t n)
{
        float e[3], t[3], u[3];
        double fwd[3], upd[3], right[3], len;

        if (!to_float3(eye, e) || !to_float3(look_at, t) || !to_float3(up, u)) {
                *ret_field = !to_float3(eye, e) ? "eye" : !to_float3(look_at, t) ? "look_at" : "up";
                return why_set(why, n, "not finite in single precision");
        }
        /* camera.c camera_init, step by step. */
        for (int k = 0; k < 3; k++) {
                fwd[k] = (double)t[k] - e[k];
                upd[k] = u[k];
        }
        len = len3(fwd);
        if (!(len > 0)) {
                *ret_field = "look_at";
                return why_set(why, n, "must differ from eye%s",
                               eye[0] == look_at[0] && eye[1] == look_at[1] && eye[2] == look_at[2]
                                       ? ""
                                       : " (they are equal in single precision)");
        }
        for (int k = 0; k < 3; k++)
                fwd[k] /= len;
        cross3(fwd, upd, right);
        if (!(len3(upd) > 0)) {
                *ret_field = "up";
                return why_set(why, n, "must not be the zero vector");
        }
        if (!(len3(right) > 1e-9 * len3(upd))) {
                *ret_field = "up";
                return why_set(why, n,
                               "[%s, %s, %s] is parallel to the view direction (look_at - eye): give an up vector across it",
                               num(up[0]).s, num(up[1]).s, num(up[2]).s);
        }
        return 0;
}

int lim_check_spot(double inner_deg, double outer_deg, const char **ret_field, char *why, size_t n)
{
        float in = (float)inner_deg, out = (float)outer_deg, max = (float)LIM_SPOT_MAX_DEG;

        /* outer first: inner defaults to outer in a scene file. */
        if (!(out < max)) {
                *ret_field = "outer";
                return why_set(why, n, "must be in [inner_deg, %s), got %s%s", num(LIM_SPOT_MAX_DEG).s,
                               num(outer_deg).s,
                               outer_deg < LIM_SPOT_MAX_DEG && out == max ? " (90 in single precision)" : "");
        }
        if (!(in >= 0.0f && in < max)) {
                *ret_field = "inner";
                return why_set(why, n, "must be in [0, %s), got %s%s", num(LIM_SPOT_MAX_DEG).s, num(inner_deg).s,
                               inner_deg < LIM_SPOT_MAX_DEG && in == max ? " (90 in single precision)" : "");
        }
        if (!(out >= in && out < max)) {
                *ret_field = "outer";
                return why_set(why, n, "must be in [inner_deg, %s), got %s (inner_deg %s)%s",
                               num(LIM_SPOT_MAX_DEG).s, num(outer_deg).s, num(inner_deg).s,
                               outer_deg < LIM_SPOT_MAX_DEG && out == max ? " (90 in single precision)" : "");
        }
        return 0;
}

int lim_check_rect(const double u[3], const double v[3], const char **ret_field, char *why, size_t n)
{
        float uf[3], vf[3], c[3];
        double cd[3], lu, lv, sine;

        if (!to_float3(u, uf) || !to_float3(v, vf)) {
                *ret_field = to_float3(u, uf) ? "v" : "u";
                return why_set(why, n, "not finite in single precision");
        }
        /* light.c init_rect: the cross product and its length in float. */
        c[0] = uf[1] * vf[2] - uf[2] * vf[1];
        c[1] = uf[2] * vf[0] - uf[0] * vf[2];
        c[2] = uf[0] * vf[1] - uf[1] * vf[0];
        float area = sqrtf(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        if (area > 0.0f && isfinite(area))
                return 0;
        lu = len3(u);
        lv = len3(v);
        if (!(lu > 0) || !(lv > 0)) {
                *ret_field = lu > 0 ? "v" : "u";
                return why_set(why, n, "must not be the zero vector");
        }
        *ret_field = "v";
        if (!isfinite(area))
                return why_set(why, n, "the area |u x v| overflows single precision (edges too long)");
        cross3(u, v, cd);
        sine = len3(cd) / (lu * lv);
        if (!(sine > 1e-6))
                return why_set(why, n, "parallel to u (the rectangle has no area)");
        return why_set(why, n,
                       "the area |u x v| = %.3g is 0 in single precision, which brdfd computes in: make the edges longer",
                       lu * lv * sine);
}

bool lim_triangle_degenerate(const float *pos, const uint32_t *t)
{
        const float *a = pos + 3 * (size_t)t[0], *b = pos + 3 * (size_t)t[1], *c = pos + 3 * (size_t)t[2];
        double e1[3], e2[3], e3[3], nrm[3], area2, longest;

        if (t[0] == t[1] || t[1] == t[2] || t[0] == t[2])
                return true;
        for (unsigned k = 0; k < 3; k++) {
                e1[k] = (double)b[k] - a[k];
                e2[k] = (double)c[k] - a[k];
                e3[k] = (double)c[k] - b[k];
        }
        cross3(e1, e2, nrm);
        area2 = nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2];
        longest = fmax(fmax(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2],
                            e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2]),
                       e3[0] * e3[0] + e3[1] * e3[1] + e3[2] * e3[2]);
        /* |e1 x e2|^2 <= eps^2 |longest|^4: sine of the smallest angle ~ 0 */
        return !(area2 > 1e-24 * longest * longest);
}
