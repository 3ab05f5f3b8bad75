/* Renderer internals shared by render*.c. */
#ifndef BRDFD_CORE_RENDER_PRIV_H
#define BRDFD_CORE_RENDER_PRIV_H

#include <math.h>
#include <pthread.h>
#include <stdatomic.h>

#include "brdf.h"
#include "camera.h"
#include "fmath.h"
#include "image.h"
#include "light.h"
#include "render.h"
#include "rng.h"
#include "scene_priv.h"

/* Directional albedo of a material tabulated over cos(theta_o), for the
 * albedo AOV (only built when that layer is asked for). */
#define ALBEDO_TABLE_N 65

/* Everything a render needs, compiled from the request by the plan. */
struct render_ctx {
        const struct scene *scene;
        const struct render_request *req;
        struct render_plan plan;
        struct camera cam;
        struct light lights[RENDER_MAX_LIGHTS];
        struct brdf_material *mats;
        float *albedo;          /* material_count * ALBEDO_TABLE_N * 3, or NULL */
        struct image *img;
        float env[3];           /* sum of environment lights' radiance (miss rays) */
        bool has_env;
        uint32_t tiles_x, tiles_y;
        atomic_uint next_tile, tiles_done;
        atomic_int stop;        /* 0, or -ECANCELED / -ETIMEDOUT */
        const struct render_hooks *hooks;
        double deadline;        /* monotonic seconds, 0 = none */
        pthread_mutex_t progress_lock;
};

struct render_counters {
        uint64_t primary, shadow, secondary, samples, nonfinite;
};

struct tile_rect {
        uint32_t x0, y0, x1, y1; /* full-frame pixels, half-open */
};

void render_tile_direct(struct render_ctx *ctx, const struct tile_rect *t, struct render_counters *c);
void render_tile_path(struct render_ctx *ctx, const struct tile_rect *t, struct render_counters *c);

/* Plan building with the compiled materials and lights (render_plan.c). */
int render_ctx_init(struct render_ctx *ctx, const struct scene *scene, const struct render_request *req,
                    struct core_error *err);
void render_ctx_release(struct render_ctx *ctx);

/* --- shading helpers ----------------------------------------------------------- */

struct hit_point {
        float P[3];
        float N[3];   /* shading normal, on the side the ray came from */
        float Ng[3];  /* geometric normal, same side (for ray offsets) */
        uint32_t material;
};

/* From an Embree hit: position, normals faced towards -dir. */
static inline void hit_point_make(const struct scene *s, const float org[3], const float dir[3],
                                  float t, const float ng[3], unsigned geom, unsigned prim,
                                  float u, float v, struct hit_point *h)
{
        const struct scene_geom *g = &s->geoms[geom];
        float len = sqrt_f(ng[0] * ng[0] + ng[1] * ng[1] + ng[2] * ng[2]), side;

        side = ng[0] * dir[0] + ng[1] * dir[1] + ng[2] * dir[2] > 0.0f ? -1.0f : 1.0f;
        len = len > 0.0f ? side / len : 0.0f;
        for (unsigned k = 0; k < 3; k++) {
                h->P[k] = org[k] + t * dir[k];
                h->Ng[k] = ng[k] * len;
                h->N[k] = h->Ng[k];
        }
        h->material = g->material;
        if (g->normals) {
                const uint32_t *tri = g->indices + 3 * (size_t)prim;
                const float *n0 = g->normals + 3 * (size_t)tri[0];
                const float *n1 = g->normals + 3 * (size_t)tri[1];
                const float *n2 = g->normals + 3 * (size_t)tri[2];
                float w = 1.0f - u - v, n[3], l2, d;

                for (unsigned k = 0; k < 3; k++)
                        n[k] = w * n0[k] + u * n1[k] + v * n2[k];
                l2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
                if (l2 > 1e-12f) {
                        /* Interpolated normals keep to the geometric side. */
                        d = n[0] * h->Ng[0] + n[1] * h->Ng[1] + n[2] * h->Ng[2];
                        l2 = (d < 0.0f ? -1.0f : 1.0f) / sqrt_f(l2);
                        for (unsigned k = 0; k < 3; k++)
                                h->N[k] = n[k] * l2;
                }
        }
}

/* Offset origin for rays leaving the surface towards w. */
static inline void offset_origin(const struct scene *s, const struct hit_point *h, const float w[3],
                                 float o[3])
{
        float side = h->Ng[0] * w[0] + h->Ng[1] * w[1] + h->Ng[2] * w[2] >= 0.0f ? 1.0f : -1.0f;
        float eps = s->ray_eps;

        for (unsigned k = 0; k < 3; k++)
                o[k] = h->P[k] + side * eps * h->Ng[k];
}

static inline bool finite3f(const float v[3])
{
        return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]);
}

/* Albedo AOV value of material m at cos_o. */
void render_albedo_lookup(const struct render_ctx *ctx, uint32_t m, float cos_o, float out[3]);

#endif
