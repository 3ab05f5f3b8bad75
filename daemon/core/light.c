#include "light.h"

#include <errno.h>

#include "fmath.h"
#include "validate.h"

static const char *const type_names[LIGHT_TYPE_COUNT] = {
        "point", "directional", "spot", "rect", "environment",
};

const char *light_type_name(enum light_type t)
{
        return (unsigned)t < LIGHT_TYPE_COUNT ? type_names[t] : "unknown";
}

static bool finite3(const float v[3])
{
        return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]);
}

static void cross3f(const float a[3], const float b[3], float r[3])
{
        r[0] = a[1] * b[2] - a[2] * b[1];
        r[1] = a[2] * b[0] - a[0] * b[2];
        r[2] = a[0] * b[1] - a[1] * b[0];
}

static void to_double3(const float in[3], double out[3])
{
        for (unsigned k = 0; k < 3; k++)
                out[k] = in[k];
}

static int unit_dir(const float in[3], float out[3], const char *field, struct core_error *err)
{
        double len, v[3];
        char why[160];

        if (!finite3(in))
                return core_error_set(err, -EINVAL, "%s: not finite", field);
        /* The rule brdfctl applies before upload (proto/validate.c). */
        to_double3(in, v);
        if (lim_check_direction(v, why, sizeof(why)) < 0)
                return core_error_set(err, -EINVAL, "%s: %s", field, why);
        len = sqrt((double)in[0] * in[0] + (double)in[1] * in[1] + (double)in[2] * in[2]);
        for (unsigned k = 0; k < 3; k++)
                out[k] = (float)(in[k] / len);
        return 0;
}

static int init_spot(const struct light_desc *d, struct light *l, struct core_error *err)
{
        const char *field = "";
        char why[160];

        if (lim_check_spot(d->spot_inner_deg, d->spot_outer_deg, &field, why, sizeof(why)) < 0)
                return core_error_set(err, -EINVAL, "spot_%s_deg: %s", field, why);
        l->cos_inner = cosf(d->spot_inner_deg * (float)M_PI / 180.0f);
        l->cos_outer = cosf(d->spot_outer_deg * (float)M_PI / 180.0f);
        return 0;
}

static int init_rect(const struct light_desc *d, struct light *l, struct core_error *err)
{
        double len, u[3], v[3];
        const char *field = "";
        char why[160];

        if (!finite3(d->rect_u) || !finite3(d->rect_v))
                return core_error_set(err, -EINVAL, "rect_%s: not finite", finite3(d->rect_u) ? "v" : "u");
        to_double3(d->rect_u, u);
        to_double3(d->rect_v, v);
        if (lim_check_rect(u, v, &field, why, sizeof(why)) < 0)
                return core_error_set(err, -EINVAL, "rect_%s: %s", field, why);
        for (unsigned k = 0; k < 3; k++) {
                l->u[k] = d->rect_u[k];
                l->v[k] = d->rect_v[k];
        }
        cross3f(l->u, l->v, l->normal);
        len = sqrt(dot3f(l->normal, l->normal));
        if (!(len > 0))
                return core_error_set(err, -EINVAL, "rect_u, rect_v: zero area");
        l->area = (float)len;
        for (unsigned k = 0; k < 3; k++)
                l->normal[k] = (float)(l->normal[k] / len);
        return 0;
}

int light_init(const struct light_desc *d, struct light *ret, struct core_error *err)
{
        struct light l = { .type = d->type, .shadows = d->casts_shadows };
        int r = 0;

        if ((unsigned)d->type >= LIGHT_TYPE_COUNT)
                return core_error_set(err, -EINVAL, "type: unknown value %d", (int)d->type);
        if (!finite3(d->color) || d->color[0] < 0 || d->color[1] < 0 || d->color[2] < 0)
                return core_error_set(err, -EINVAL, "color: must be finite and >= 0");
        if (!isfinite(d->intensity) || d->intensity < 0 || d->intensity > 1e12f)
                return core_error_set(err, -EINVAL, "intensity: must be in [0, 1e12], got %g", (double)d->intensity);
        for (unsigned k = 0; k < 3; k++) {
                l.rgb[k] = d->color[k] * d->intensity;
                l.pos[k] = d->position[k];
        }
        if (d->type == LIGHT_POINT || d->type == LIGHT_SPOT || d->type == LIGHT_RECT) {
                if (!finite3(d->position))
                        return core_error_set(err, -EINVAL, "position: not finite");
        }
        if (d->type == LIGHT_DIRECTIONAL || d->type == LIGHT_SPOT)
                r = unit_dir(d->direction, l.dir, "direction", err);
        if (r == 0 && d->type == LIGHT_SPOT)
                r = init_spot(d, &l, err);
        if (r == 0 && d->type == LIGHT_RECT)
                r = init_rect(d, &l, err);
        if (r < 0)
                return r;
        *ret = l;
        return 0;
}

/* Hermite smoothstep between the outer (0) and inner (1) cone. */
static float spot_falloff(const struct light *l, float cos_a)
{
        float t;

        if (cos_a <= l->cos_outer)
                return 0.0f;
        if (cos_a >= l->cos_inner || l->cos_inner <= l->cos_outer)
                return 1.0f;
        t = (cos_a - l->cos_outer) / (l->cos_inner - l->cos_outer);
        return t * t * (3.0f - 2.0f * t);
}

static bool sample_point_like(const struct light *l, const float P[3], struct light_sample *s)
{
        float d[3], d2, inv, fall = 1.0f;

        for (unsigned k = 0; k < 3; k++)
                d[k] = l->pos[k] - P[k];
        d2 = dot3f(d, d);
        if (!(d2 > 0.0f))
                return false;
        inv = 1.0f / sqrt_f(d2);
        for (unsigned k = 0; k < 3; k++)
                s->wi[k] = d[k] * inv;
        if (l->type == LIGHT_SPOT)
                fall = spot_falloff(l, -dot3f(s->wi, l->dir));
        if (fall == 0.0f)
                return false;
        s->dist = d2 * inv;
        for (unsigned k = 0; k < 3; k++)
                s->li[k] = l->rgb[k] * fall / d2;
        s->pdf = 0.0f;
        s->delta = true;
        return true;
}

/* Orthonormal basis around n (Duff et al. 2017, "Building an orthonormal
 * basis, revisited"). */
static void basis(const float n[3], float t[3], float b[3])
{
        float sign = copysignf(1.0f, n[2]);
        float a = -1.0f / (sign + n[2]);
        float c = n[0] * n[1] * a;

        t[0] = 1.0f + sign * n[0] * n[0] * a;
        t[1] = sign * c;
        t[2] = -sign * n[0];
        b[0] = c;
        b[1] = sign + n[1] * n[1] * a;
        b[2] = -n[1];
}

static bool sample_environment(const struct light *l, const float N[3], float u1, float u2,
                               struct light_sample *s)
{
        float t[3], b[3], r = sqrtf(u1), phi = 2.0f * (float)M_PI * u2;
        float x = r * cosf(phi), y = r * sinf(phi), z = sqrtf(fmaxf(0.0f, 1.0f - u1));

        if (!(z > 0.0f))
                return false;
        basis(N, t, b);
        for (unsigned k = 0; k < 3; k++)
                s->wi[k] = x * t[k] + y * b[k] + z * N[k];
        s->pdf = z * (float)M_1_PI;
        s->dist = INFINITY;
        for (unsigned k = 0; k < 3; k++)
                s->li[k] = l->rgb[k] / s->pdf;
        s->delta = false;
        return true;
}

static bool sample_rect(const struct light *l, const float P[3], float u1, float u2,
                        struct light_sample *s)
{
        float d[3], d2, dist, cos_l;

        for (unsigned k = 0; k < 3; k++)
                d[k] = l->pos[k] + u1 * l->u[k] + u2 * l->v[k] - P[k];
        d2 = dot3f(d, d);
        if (!(d2 > 0.0f))
                return false;
        dist = sqrtf(d2);
        for (unsigned k = 0; k < 3; k++)
                s->wi[k] = d[k] / dist;
        cos_l = -dot3f(s->wi, l->normal);
        if (!(cos_l > 0.0f))
                return false;
        s->dist = dist;
        s->pdf = d2 / (l->area * cos_l);
        for (unsigned k = 0; k < 3; k++)
                s->li[k] = l->rgb[k] / s->pdf;
        s->delta = false;
        return true;
}

bool light_sample(const struct light *l, const float P[3], const float N[3], float u1, float u2,
                  struct light_sample *s)
{
        switch (l->type) {
        case LIGHT_POINT:
        case LIGHT_SPOT:
                return sample_point_like(l, P, s);
        case LIGHT_DIRECTIONAL:
                for (unsigned k = 0; k < 3; k++) {
                        s->wi[k] = -l->dir[k];
                        s->li[k] = l->rgb[k];
                }
                s->dist = INFINITY;
                s->pdf = 0.0f;
                s->delta = true;
                return true;
        case LIGHT_RECT:
                return sample_rect(l, P, u1, u2, s);
        case LIGHT_ENVIRONMENT:
                return sample_environment(l, N, u1, u2, s);
        default:
                return false;
        }
}

float light_rect_hit(const struct light *l, const float org[3], const float dir[3])
{
        float denom = dot3f(dir, l->normal), w[3], t, a, b, p[3];

        /* Emits towards +normal only: a ray must travel against it. */
        if (!(denom < 0.0f))
                return INFINITY;
        for (unsigned k = 0; k < 3; k++)
                w[k] = l->pos[k] - org[k];
        t = dot3f(w, l->normal) / denom;
        if (!(t > 0.0f))
                return INFINITY;
        for (unsigned k = 0; k < 3; k++)
                p[k] = org[k] + t * dir[k] - l->pos[k];
        a = dot3f(p, l->u) / dot3f(l->u, l->u);
        b = dot3f(p, l->v) / dot3f(l->v, l->v);
        /* u and v need not be orthogonal: solve the 2x2 system when not. */
        if (fabsf(dot3f(l->u, l->v)) > 1e-6f * sqrtf(dot3f(l->u, l->u) * dot3f(l->v, l->v))) {
                float uu = dot3f(l->u, l->u), vv = dot3f(l->v, l->v), uv = dot3f(l->u, l->v);
                float pu = dot3f(p, l->u), pv = dot3f(p, l->v), det = uu * vv - uv * uv;

                a = (pu * vv - pv * uv) / det;
                b = (pv * uu - pu * uv) / det;
        }
        return a >= 0.0f && a <= 1.0f && b >= 0.0f && b <= 1.0f ? t : INFINITY;
}

float light_pdf(const struct light *l, const float P[3], const float N[3], const float wi[3],
                float *ret_t)
{
        *ret_t = INFINITY;
        if (l->type == LIGHT_ENVIRONMENT)
                return fmaxf(0.0f, dot3f(N, wi)) * (float)M_1_PI;
        if (l->type == LIGHT_RECT) {
                float t = light_rect_hit(l, P, wi), cos_l = -dot3f(wi, l->normal);

                if (!isfinite(t) || !(cos_l > 0.0f))
                        return 0.0f;
                *ret_t = t;
                return t * t / (l->area * cos_l);
        }
        return 0.0f;
}
