/* Renderer internals shared by render*.c. */
#ifndef BRDFD_CORE_RENDER_PRIV_H
#define BRDFD_CORE_RENDER_PRIV_H

#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>

#include "brdf.h"
#include "camera.h"
#include "fmath.h"
#include "image.h"
#include "light.h"
#include "render.h"
#include "render_clip.h"
#include "rng.h"
#include "scene_priv.h"

/* Directional albedo of a material tabulated over cos(theta_o), for the
 * albedo AOV (only built when that layer is asked for). */
#define ALBEDO_TABLE_N 65

/* Everything a render needs, compiled from the request by the plan. */
struct render_ctx {
        const struct scene *scene; /* the request's scene, or its clip variant (below) */
        struct scene *variant;     /* per-material clip sets: the culled scene traced (scene_clip_variant), or NULL */
        const struct render_request *req;
        struct render_plan plan;
        struct camera cam;
        struct light lights[RENDER_MAX_LIGHTS];
        struct brdf_material *mats;
        float *opacity;         /* material_count values, NULL when all used slots are opaque */
        float *albedo;          /* material_count * ALBEDO_TABLE_N * 3, or NULL */
        struct image *img;
        float env[3];           /* sum of environment lights' radiance (miss rays) */
        bool has_env;
        bool avx512;            /* the CPU has AVX-512F (the 64-byte packet fills: camera.h camera_pinhole_packet16) */
        struct clip_set clip;   /* plan.clip: half-spaces, masks, cap materials */
        /* Per-material sets, opaque direct packets without a clip
         * variant: the scene's material sub-scenes (render_clip.c
         * render_clip_variant; a reference, released with the context)
         * and each sub-scene's film rectangle (x0, y0, x1, y1: pixels its
         * bounds can cover, padded); NULL when not used. */
        struct scene_subscenes *subs;
        float sub_rect[SCENE_SUBSCENES_MAX][4];
        float sub_dist[SCENE_SUBSCENES_MAX]; /* from the eye to each sub-scene's bounds (0 inside): trace order */
        uint32_t tiles_x, tiles_y;
        atomic_uint next_tile, tiles_done;
        atomic_int stop;        /* 0, or -ECANCELED / -ETIMEDOUT */
        const struct render_hooks *hooks;
        double deadline;        /* monotonic seconds, 0 = none */
        pthread_mutex_t progress_lock;
};

struct render_counters {
        uint64_t primary, shadow, secondary, samples, nonfinite, truncated;
};

struct tile_rect {
        uint32_t x0, y0, x1, y1; /* full-frame pixels, half-open */
};

/* A worker's scratch memory, allocated by the first tile that needs it and
 * kept for the worker's later tiles (freed by render_scratch_free). */
struct render_scratch {
        void *block;            /* render_direct.c's block state */
        float *strip;           /* render_direct.c's layer strip */
        size_t strip_floats;
};

static inline void render_scratch_free(struct render_scratch *s)
{
        free(s->block);
        free(s->strip);
        s->block = NULL;
        s->strip = NULL;
        s->strip_floats = 0;
}

void render_tile_direct(struct render_ctx *ctx, const struct tile_rect *t, struct render_counters *c,
                        struct render_scratch *scratch);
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
        /* Smooth meshes only: the shadow-terminator origin P' (Hanika
         * 2021, below) and the primitive that rays leaving P' skip. */
        float Ps[3];
        bool smooth;
        unsigned geom, prim;
        uint32_t material;
};

/* Shadow terminator (Hanika, "Hacking the Shadow Terminator", Ray Tracing
 * Gems II, 2021). On a coarse mesh with interpolated normals, N can face
 * the light while the flat facet (Ng) does not; a ray started just off the
 * facet then runs into the mesh and the lit side gets black, facet-shaped
 * patches. P' lifts P onto the smooth surface the normals describe: for
 * each vertex p_i with normal n_i (oriented like N), P is projected onto
 * the tangent plane at p_i if it lies below it, and the projections are
 * blended with the barycentrics b_i:
 *
 *   P' = P + sum_i b_i (t_i - min(0, t_i . n_i) n_i),  t_i = P - p_i
 *
 * (sum_i b_i t_i = 0 since P = sum_i b_i p_i, so only the lift remains;
 * it is 0 where the surface is flat or concave). The ray still may cross
 * the hit facet's own plane, so rays leaving P' skip that one primitive
 * (skip_context): a planar facet cannot shadow a point of itself, while
 * every other facet, of this mesh or another, still occludes. */
static inline void terminator_origin(const struct scene_geom *g, unsigned prim, float u, float v, float side,
                                     struct hit_point *h)
{
        const uint32_t *tri = g->indices + 3 * (size_t)prim;
        const float b[3] = { 1.0f - u - v, u, v };

        for (unsigned k = 0; k < 3; k++)
                h->Ps[k] = h->P[k];
        for (unsigned i = 0; i < 3; i++) {
                const float *p = g->positions + 3 * (size_t)tri[i];
                const float *n = g->normals + 3 * (size_t)tri[i];
                float d = side * ((h->P[0] - p[0]) * n[0] + (h->P[1] - p[1]) * n[1] + (h->P[2] - p[2]) * n[2]);

                if (d < 0.0f) {
                        for (unsigned k = 0; k < 3; k++)
                                h->Ps[k] -= b[i] * d * side * n[k];
                }
        }
}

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
        h->smooth = false;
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
                        side = d < 0.0f ? -1.0f : 1.0f;
                        l2 = side / sqrt_f(l2);
                        for (unsigned k = 0; k < 3; k++)
                                h->N[k] = n[k] * l2;
                        h->smooth = true;
                        h->geom = geom;
                        h->prim = prim;
                        terminator_origin(g, prim, u, v, side, h);
                }
        }
}

/* Per-vertex colour of a hit on a coloured mesh (g->colors set): the
 * vertices' colours blended with the hit's barycentrics, in float (the
 * colours and Embree's u, v are floats; the blend's rounding, a few 1e-8,
 * is far below any output's resolution, and float keeps the 16-lane path
 * free of conversions), clamped to [0, 1] against that rounding so that
 * kd * colour + ks stays within the kd + ks <= 1 bound. Written as
 * c0 + u (c1 - c0) + v (c2 - c0), not (1 - u - v) c0 + u c1 + v c2: a
 * triangle of one colour gets exactly that colour (1 - u - v + u + v is
 * not always 1 in float), so colours of 1 leave kd's bits alone. */
static inline void vertex_color(const struct scene_geom *g, unsigned prim, float u, float v, float out[3])
{
        const uint32_t *tri = g->indices + 3 * (size_t)prim;
        const float *c0 = g->colors + 3 * (size_t)tri[0];
        const float *c1 = g->colors + 3 * (size_t)tri[1];
        const float *c2 = g->colors + 3 * (size_t)tri[2];

        for (unsigned k = 0; k < 3; k++) {
                float x = c0[k] + u * (c1[k] - c0[k]) + v * (c2[k] - c0[k]);

                out[k] = x > 0.0f ? (x < 1.0f ? x : 1.0f) : 0.0f;
        }
}

/* The request's material slot of a compiled material: caps
 * (render_clip.h) are slots cap_base + m and take m's opacity. */
static inline uint32_t render_material_slot(const struct render_ctx *ctx, uint32_t m)
{
        return ctx->plan.clip && m >= ctx->clip.cap_base ? m - ctx->clip.cap_base : m;
}

/* A cap's hit point: hit_point_make of the cap's distance and normal
 * (clip_intersect1 put them in the hit) is flat, whatever mesh was cut,
 * with the cap's material. */
static inline void clip_cap_point(struct hit_point *h, uint32_t cap_material)
{
        for (unsigned k = 0; k < 3; k++)
                h->N[k] = h->Ng[k];
        h->smooth = false;
        h->material = cap_material;
}

/* Offset origin for rays leaving a flat surface (N = Ng) towards w: P
 * pushed off the facet along Ng to w's side. */
static inline void offset_origin_flat(const struct scene *s, const struct hit_point *h, const float w[3],
                                      float o[3])
{
        float side = h->Ng[0] * w[0] + h->Ng[1] * w[1] + h->Ng[2] * w[2] >= 0.0f ? 1.0f : -1.0f;
        float eps = s->ray_eps;

        for (unsigned k = 0; k < 3; k++)
                o[k] = h->P[k] + side * eps * h->Ng[k];
}

/* Offset origin for rays leaving the surface towards w. Smooth surfaces:
 * P' pushed along N to w's side of the shading hemisphere (the ray then
 * skips the hit primitive, see terminator_origin); a ray into the back
 * side (w below N) leaves from P through the facet as on a flat surface. */
static inline void offset_origin(const struct scene *s, const struct hit_point *h, const float w[3],
                                 float o[3])
{
        if (h->smooth && h->N[0] * w[0] + h->N[1] * w[1] + h->N[2] * w[2] > 0.0f) {
                for (unsigned k = 0; k < 3; k++)
                        o[k] = h->Ps[k] + s->ray_eps * h->N[k];
                return;
        }
        offset_origin_flat(s, h, w, o);
}

/* One occlusion ray from o along d, up to tfar (every field Embree reads
 * set: tnear 0, all masks, no time). */
static inline void shadow_ray1(struct RTCRay *r, const float o[3], const float d[3], float tfar)
{
        r->org_x = o[0];
        r->org_y = o[1];
        r->org_z = o[2];
        r->dir_x = d[0];
        r->dir_y = d[1];
        r->dir_z = d[2];
        r->tnear = 0.0f;
        r->tfar = tfar;
        r->time = 0.0f;
        r->mask = 0xffffffffu;
        r->id = 0;
        r->flags = 0;
}

/* Length of a shadow ray from a flat surface to a light at distance dist,
 * stopping just short of it (point lights may sit on a surface). */
/* Lane i of a packet as a single ray (its id: the lane, so a filter
 * that records per lane writes the same record; flags 0). */
static inline void ray16_lane(const struct RTCRay16 *r, unsigned i, struct RTCRay *r1)
{
        r1->org_x = r->org_x[i];
        r1->org_y = r->org_y[i];
        r1->org_z = r->org_z[i];
        r1->dir_x = r->dir_x[i];
        r1->dir_y = r->dir_y[i];
        r1->dir_z = r->dir_z[i];
        r1->tnear = r->tnear[i];
        r1->tfar = r->tfar[i];
        r1->time = r->time[i];
        r1->mask = r->mask[i];
        r1->id = i;
        r1->flags = 0;
}

static inline float shadow_tfar_flat(float dist)
{
        return isfinite(dist) ? dist * (1.0f - 1e-4f) : INFINITY;
}

/* Length of a shadow ray from o (offset_origin of h towards w) to a light
 * at distance dist from P along w, stopping just short of it (point lights
 * may sit on a surface). A smooth-mesh origin can be lifted towards the
 * light by a fraction of an edge; the ray is shortened by that much, so it
 * never reaches past the light. */
static inline float shadow_tfar(const struct hit_point *h, const float o[3], const float w[3], float dist)
{
        if (h->smooth && isfinite(dist))
                dist = fmaxf(dist - ((o[0] - h->P[0]) * w[0] + (o[1] - h->P[1]) * w[1] + (o[2] - h->P[2]) * w[2]),
                             0.0f);
        return shadow_tfar_flat(dist);
}

/* Whether a ray leaving h towards w must skip h's primitive. */
static inline bool offset_skips(const struct hit_point *h, const float w[3])
{
        return h->smooth && h->N[0] * w[0] + h->N[1] * w[1] + h->N[2] * w[2] > 0.0f;
}

/* An intersect context that makes each ray (by ray id) ignore hits on the
 * one primitive it leaves. Embree hands the context pointer to the context
 * filter function, which finds the rest of the struct behind it; the
 * filter only runs for rays traced with skip_context_arm()'ed contexts, so
 * camera rays and flat scenes pay nothing. Needs the scene flag
 * RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION (scene.c sets it on every
 * scene). */
#define SKIP_RAYS 16

struct skip_context {
        struct RTCIntersectContext ic; /* first member: &ic is the struct */
        unsigned geom[SKIP_RAYS], prim[SKIP_RAYS];
};

/* Embree's RTCRayN_id / RTCHitN_* accessors are C++ only; these are the
 * same SoA offsets (rtcore_ray.h): ray id at 10 N, hit primID at 5 N,
 * geomID at 6 N (in 4-byte words). */
static inline void skip_context_filter(const struct RTCFilterFunctionNArguments *a)
{
        const struct skip_context *sc = (const struct skip_context *)(const void *)a->context;
        const unsigned *ray = (const unsigned *)(const void *)a->ray;
        const unsigned *hit = (const unsigned *)(const void *)a->hit;
        unsigned n = a->N;

        for (unsigned i = 0; i < n; i++) {
                unsigned id;

                if (a->valid[i] != -1)
                        continue;
                id = ray[10 * n + i];
                if (id < SKIP_RAYS && hit[6 * n + i] == sc->geom[id] && hit[5 * n + i] == sc->prim[id])
                        a->valid[i] = 0;
        }
}

/* No ray skips anything (yet); the filter is off. Without smooth meshes
 * in the scene no ray ever skips, and the arrays are never read. */
static inline void skip_context_init(struct skip_context *sc, bool smooth_scene)
{
        rtcInitIntersectContext(&sc->ic);
        if (!smooth_scene)
                return;
        for (unsigned i = 0; i < SKIP_RAYS; i++) {
                sc->geom[i] = RTC_INVALID_GEOMETRY_ID;
                sc->prim[i] = RTC_INVALID_GEOMETRY_ID;
        }
}

/* Ray `id` leaving h towards w skips h's primitive where it must. */
static inline void skip_context_set(struct skip_context *sc, unsigned id, const struct hit_point *h,
                                    const float w[3])
{
        if (!offset_skips(h, w))
                return;
        sc->geom[id] = h->geom;
        sc->prim[id] = h->prim;
        sc->ic.filter = skip_context_filter;
}

/* Translucent renders only (ctx->opacity set; render_opacity.c):
 * transmittance of a shadow ray from o along d up to tfar, the product of
 * (1 - opacity) of the surfaces it passes, 0 at an opaque one or past
 * plan.max_layers (counted in c->truncated). One rtcOccluded query with
 * the occlusion filter (scene_occluded_filter). sc: the ray's skip
 * context (ray id 0 for the single ray, the lane for the 16-wide form,
 * which takes the rays of an rtcOccluded16 packet: org, dir, tfar of the
 * valid lanes, each lane's id its index, valid -1 or 0; the packet is
 * traced in place, so the tfar of a blocked lane becomes -inf). */
float opacity_transmit1(const struct render_ctx *ctx, const struct skip_context *sc, const float o[3],
                        const float d[3], float tfar, struct render_counters *c);
/* Shadow packets of opaque renders with per-material clip sets: blocked
 * lanes get tfar = -inf (render_opacity.c). */
void clip_occluded16(const struct render_ctx *ctx, const int valid[16], struct RTCRay16 *r,
                     const struct skip_context *sc);
void opacity_transmit16(const struct render_ctx *ctx, const int valid[16], struct RTCRay16 *r,
                        const struct skip_context *sc, float T[16], struct render_counters *c);

/* Camera rays through translucent surfaces and past surfaces that a
 * per-material clip set cuts away, in one traversal (render_opacity.c):
 * rays traced with an isect_filter's context (ic first: Embree hands its
 * address to the context filter, which finds the rest behind it) have
 * their hits that are cut away rejected, their kept translucent hits
 * written down and rejected (lb set: the LAYER_HITS nearest per ray,
 * sorted by distance, then geometry and primitive; lim = the distance of
 * the nearest one that had to be dropped), and their kept opaque hits
 * accepted, so the query ends at the first kept opaque surface. Rays are
 * told apart by id (0..15). Every other query has no context filter and
 * traces as before. */
#define LAYER_HITS 8

struct layer_hit {
        float t, u, v, ng[3];
        unsigned geom, prim;
};

struct layer_buf {
        struct layer_hit h[16][LAYER_HITS];
        float lim[16];
        uint8_t n[16];
};

struct isect_filter {
        struct RTCIntersectContext ic;  /* first member; traced with &ic */
        const struct render_ctx *ctx;
        /* Per ray id, or NULL: every hit is kept. Ray id's entry is valid
         * when bit id of *cr_ready is set; the filter fills it from the
         * ray's origin and direction at its first hit otherwise (rays that
         * hit nothing never pay for it). */
        struct clip_ray *cr;
        uint32_t *cr_ready;
        struct layer_buf *lb;           /* NULL: every kept hit is accepted (opaque) */
};

void isect_filter_arm(struct isect_filter *f, const struct render_ctx *ctx, struct clip_ray *cr, uint32_t *cr_ready,
                      struct layer_buf *lb);

static inline bool finite3f(const float v[3])
{
        return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]);
}

/* Albedo AOV value of material m at cos_o: linear interpolation in the
 * table (inline: it runs per pixel when the albedo layer is asked for). */
static inline void render_albedo_lookup(const struct render_ctx *ctx, uint32_t m, float cos_o, float out[3])
{
        /* clamp to [0, 1] (NaN -> 0) without fminf/fmaxf calls */
        float c = cos_o > 0.0f ? cos_o : 0.0f, x = (c < 1.0f ? c : 1.0f) * (ALBEDO_TABLE_N - 1);
        unsigned i = (unsigned)x;
        float f;
        const float *a;

        if (i >= ALBEDO_TABLE_N - 1)
                i = ALBEDO_TABLE_N - 2;
        f = x - (float)i;
        a = ctx->albedo + ((size_t)m * ALBEDO_TABLE_N + i) * 3;
        for (unsigned k = 0; k < 3; k++)
                out[k] = a[k] + f * (a[k + 3] - a[k]);
}

#endif
