/* Clip planes, the clip box and caps: what the integrators share.
 *
 * Compiled form: every plane and every face of the box is one half-space
 * n . x > d that is cut away (n unit). Material slot m is clipped by the
 * half-spaces whose bit is set in mask[m]. The kept region of a material
 * is thus convex (an intersection of half-spaces), and along a ray o + t w
 * it is one interval [lo, hi]: half-space i keeps s0_i + t dn_i <= 0 with
 * s0_i = n_i . o - d_i and dn_i = n_i . w.
 *
 * Mechanism (requests without clipping trace exactly as before): when
 * every used material has the same mask the ray's [tnear, tfar] is clipped
 * to [lo, hi] before tracing (one traversal, exact); otherwise a hit of a
 * clipped material outside its interval is rejected by a filter function
 * during the one traversal (camera rays of the direct integrator: the
 * context filter render_priv.h isect_filter; shadow packets: the
 * occlusion filter) or, for single rays (the path integrator, the direct
 * integrator's single-ray shadow queries), skipped
 * by re-launching the ray from just past it (tnear), at most
 * CLIP_RELAUNCH_MAX times. Shadow rays are clipped the same way, so
 * geometry that is cut away never blocks light. Opaque direct renders
 * with packets trace per-material sets through the scene's material
 * sub-scenes instead (scene_priv.h scene_material_subscenes; camera
 * packets: render_direct.c trace_subs, shadow packets: render_opacity.c
 * clip_occluded16): each material's geometry alone, within its kept
 * interval widened by a few ulps (clip_interval_wide), the per-hit test
 * still deciding at the interval's edges; the same hits.
 *
 * Caps, decided per ray: the first kept hit is on material m and faces
 * away from the ray (back face: the ray is inside m's solid there), and
 * the ray entered m's kept region through half-space e at t = lo > 0 (it
 * started on the removed side): then the ray sees m's cross-section at
 * t = lo, shaded with normal n_e (towards the removed side, where the ray
 * comes from) as a Lambertian surface of m's cap colour. On a closed,
 * consistently oriented mesh that is exactly the cut face. On a mesh with
 * holes a ray through the hole that reaches the inside of the far wall
 * gets a cap there as well (the cut is drawn as if the hole were closed);
 * a ray that sees an outside face gets none: always a finite, bounded
 * surface value, never NaN (tests/render/test_clip.c). Caps cast no
 * shadows: a shadow ray that crosses a plane leaves the kept region and
 * is not blocked beyond it. */
#ifndef BRDFD_CORE_RENDER_CLIP_H
#define BRDFD_CORE_RENDER_CLIP_H

#include <math.h>
#include <stdbool.h>
#include <stdint.h>

#include "render.h"

#define CLIP_MAX (RENDER_MAX_CLIP_PLANES + 6)
#define CLIP_RELAUNCH_MAX 64

struct clip_set {
        uint32_t count;                      /* half-spaces */
        float n[CLIP_MAX][3], d[CLIP_MAX];
        uint16_t mask[RENDER_MAX_MATERIALS]; /* per material slot */
        uint16_t uniform_mask;               /* plan.clip_uniform: the mask of every used material */
        uint32_t cap_base;                   /* cap material of slot m: ctx->mats[cap_base + m] */
};

/* One ray against every half-space. */
struct clip_ray {
        float s0[CLIP_MAX], dn[CLIP_MAX];
};

static inline void clip_ray_init(const struct clip_set *c, const float o[3], const float w[3], struct clip_ray *r)
{
        for (uint32_t i = 0; i < c->count; i++) {
                r->s0[i] = c->n[i][0] * o[0] + c->n[i][1] * o[1] + c->n[i][2] * o[2] - c->d[i];
                r->dn[i] = c->n[i][0] * w[0] + c->n[i][1] * w[1] + c->n[i][2] * w[2];
        }
}

/* Whether the point at t is kept for a material of this mask. */
static inline bool clip_kept(const struct clip_ray *r, uint16_t mask, float t)
{
        for (unsigned i = 0; mask; i++, mask >>= 1) {
                if ((mask & 1u) && !(r->s0[i] + t * r->dn[i] <= 0.0f))
                        return false;
        }
        return true;
}

/* The kept interval [*lo, *hi] of a mask along the ray (empty when
 * *lo > *hi) and the half-space the ray enters it by at *lo (-1: it
 * starts inside, *lo = -inf). */
static inline void clip_interval(const struct clip_ray *r, uint16_t mask, float *lo, float *hi, int *entry)
{
        float a = -INFINITY, b = INFINITY;
        int e = -1;

        for (unsigned i = 0; mask; i++, mask >>= 1) {
                float t;

                if (!(mask & 1u))
                        continue;
                if (r->dn[i] == 0.0f) {
                        if (!(r->s0[i] <= 0.0f))
                                b = -INFINITY; /* parallel, on the removed side */
                        continue;
                }
                t = -r->s0[i] / r->dn[i];
                if (r->dn[i] > 0.0f) {
                        b = t < b ? t : b;
                } else if (t > a) {
                        a = t;
                        e = (int)i;
                }
        }
        *lo = a;
        *hi = b;
        *entry = e;
}

/* The kept interval of clip_interval widened so that it holds every t
 * that clip_kept keeps (its s0 + t dn <= 0 rounds t dn once, or not at
 * all when contracted: a relative error below 2^-23 of t, or, where
 * t dn is subnormal, an absolute one below 2^-150 / |dn|): each finite
 * end moves out by 2^-20 of itself plus 2^-80, and a half-space with
 * |dn| < 2^-60 (nearly parallel: its t is not bounded that way) is left
 * out. A superset: the per-hit test still decides. */
static inline void clip_interval_wide(const struct clip_ray *r, uint16_t mask, float *lo, float *hi)
{
        float a = -INFINITY, b = INFINITY;

        for (unsigned i = 0; mask; i++, mask >>= 1) {
                float t;

                if (!(mask & 1u))
                        continue;
                if (r->dn[i] == 0.0f) {
                        if (!(r->s0[i] <= 0.0f))
                                b = -INFINITY; /* parallel, on the removed side: clip_kept keeps nothing */
                        continue;
                }
                if (fabsf(r->dn[i]) < 0x1p-60f)
                        continue;
                t = -r->s0[i] / r->dn[i];
                if (r->dn[i] > 0.0f) {
                        if (isfinite(t))
                                t += fabsf(t) * 0x1p-20f + 0x1p-80f;
                        b = t < b ? t : b;
                } else {
                        if (isfinite(t))
                                t -= fabsf(t) * 0x1p-20f + 0x1p-80f;
                        a = t > a ? t : a;
                }
        }
        *lo = a;
        *hi = b;
}

/* The ray's [tnear, tfar] clipped to the uniform mask's interval; false
 * when nothing of it is kept (the ray then misses everything). */
static inline bool clip_uniform_range(const struct clip_set *c, const struct clip_ray *r, float *tnear,
                                      float *tfar)
{
        float lo, hi;
        int e;

        clip_interval(r, c->uniform_mask, &lo, &hi, &e);
        if (lo > *tnear)
                *tnear = lo;
        if (hi < *tfar)
                *tfar = hi;
        return *tnear <= *tfar;
}

/* Whether a hit of material m at t is kept (always with a uniform mask:
 * the interval was clipped before tracing). */
static inline bool clip_hit_kept(const struct clip_set *c, bool uniform, const struct clip_ray *r, uint32_t m,
                                 float t)
{
        return uniform || c->mask[m] == 0 || clip_kept(r, c->mask[m], t);
}

/* Where a re-launched ray starts after a skipped hit at t: the next float,
 * so the same primitive (same t) is never reported again. */
static inline float clip_relaunch_tnear(float t)
{
        return nextafterf(t, INFINITY);
}

/* Cap test of the first kept hit (material m, raw Embree Ng, at t_hit) of
 * a ray launched from tnear:
 * true with the cap's distance and its normal (towards the ray's side). */
static inline bool clip_cap(const struct clip_set *c, const struct clip_ray *r, uint32_t m, const float ng[3],
                            const float w[3], float tnear, float *ret_t, float ret_n[3])
{
        float lo, hi;
        int e;

        if (c->mask[m] == 0 || !(ng[0] * w[0] + ng[1] * w[1] + ng[2] * w[2] > 0.0f))
                return false;
        clip_interval(r, c->mask[m], &lo, &hi, &e);
        /* A ray re-launched past a translucent layer (tnear > 0) gets the
         * cap only when it lies past that layer: caps are decided at the
         * first kept hit behind the plane. */
        if (e < 0 || !(lo > 0.0f) || !(lo >= tnear) || !(lo <= hi))
                return false;
        *ret_t = lo;
        for (unsigned k = 0; k < 3; k++)
                ret_n[k] = c->n[e][k];
        return true;
}

/* A cap seen by a ray: its distance, normal and material slot. */
struct clip_hit {
        bool on;
        float t, n[3];
        uint32_t material; /* cap_base + the cut material's slot */
};

/* Plan step (render_clip.c): validates the request's planes, box and cap
 * colours against the scene's material slots, compiles the half-spaces
 * and fills the cap materials (ctx->mats[cap_base + m]). */
struct render_ctx;
struct core_error;
/* The 16 camera rays of a block (org[axis], dir[axis]: 16 lanes each) clipped to the
 * uniform mask's interval, four lanes per SSE operation with the same
 * bits as clip_uniform_range of clip_ray_init per lane: tn = that
 * interval's start or tnear, tf its end, live = valid and something kept.
 * Returns the live lanes. */
unsigned clip_uniform_ranges16(const struct clip_set *cs, const float *const org[3], const float *const dir[3],
                               const float tnear[16], const int valid[16], int live[16], float tn[16], float tf[16]);

/* Every half-space's s0 and dn (struct clip_ray, SoA: [half-space][lane])
 * of 16 rays, four lanes per SSE operation, the same operations in the
 * same order as clip_ray_init (so the same bits). */
void clip_rays16(const struct clip_set *cs, const float *const org[3], const float *const dir[3],
                 float s0[CLIP_MAX][16], float dn[CLIP_MAX][16]);

/* From clip_rays16's values: each lane's clip_interval_wide of mask,
 * its start raised to tnear: [lo, hi] (empty when lo > hi or the lane
 * is not valid). Returns the smallest lo of a valid lane with lo <= hi
 * (inf when none). */
float clip_wide_ranges16(const float s0[CLIP_MAX][16], const float dn[CLIP_MAX][16], uint16_t mask,
                         const float tnear[16], const int valid[16], float lo[16], float hi[16]);

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
/* The same on AVX-512F CPUs (render_ctx.avx512), the same bits. */
void clip_rays16_avx512(const struct clip_set *cs, const float *const org[3], const float *const dir[3],
                        float s0[CLIP_MAX][16], float dn[CLIP_MAX][16]);
float clip_wide_ranges16_avx512(const float s0[CLIP_MAX][16], const float dn[CLIP_MAX][16], uint16_t mask,
                                const float tnear[16], const int valid[16], float lo[16], float hi[16]);
#endif

int render_clip_plan(struct render_ctx *ctx, struct core_error *err);

/* Per-material sets (plan.clip, not clip_uniform): ctx->scene becomes the
 * scene's clip variant (scene_priv.h scene_clip_variant: the triangles
 * wholly on a removed side left out of the BVH, built on a clip state's
 * second render and cached on the scene), which every query of the
 * render traces; a state's first render traces the full scene. The
 * per-hit tests below stay as they are: they decide what is kept, the
 * variant only spares the traversal what they would reject anyway. */
int render_clip_variant(struct render_ctx *ctx, double budget_s, struct core_error *err);

/* Renders that trace the material sub-scenes (opaque, direct, packets;
 * one sub-scene per group of material slots with the same clip mask):
 * with at most CLIP_SUBS_ALONE of them no variant is built or used;
 * with more, a state's variant is built on its 8th render, not its 2nd.
 * Measured on render-bench's clip scene (docs/render.md): through 2
 * sub-scenes (femur; the three shells, one mask) a render costs
 * 0.94-0.98x an unclipped frame, on the variant 1.02-1.07x; through 4
 * (BENCH_CLIP_SPLIT=1: each shell a mask of its own) 1.10-1.19x, on
 * the variant 1.00-1.09x, and the build costs about one frame more,
 * so the variant pays for itself after about eight renders of the
 * state (an orbit, a sheet of views); a plane that is dragged, or held
 * still for a frame, never pays for a build. Other renders: on the
 * 2nd. */
#define CLIP_SUBS_ALONE 2
#define CLIP_VARIANT_SUBS_RENDER 8

/* A render with a time budget (budget_s > 0) builds a clip variant only
 * when this many seconds per primitive of the scene come to at most a
 * tenth of the budget (measured: 5.7-25 ms wall for render-bench's
 * 31 192-triangle clip scene on the 2-vCPU development machine, 0.2-0.8
 * us per triangle); otherwise it uses a cached one or traces the full
 * scene. */
#define CLIP_VARIANT_BUILD_S_PER_PRIM 2e-6

/* Single rays with clipping (plan.clip; render_clip.c). clip_intersect1:
 * rh prepared by the caller (origin, direction, tnear, tfar); on return
 * the first kept hit, or with ret_cap->on the cap in front of it
 * (rh->ray.tfar and rh->hit.Ng are then the cap's). clip_occluded1:
 * whether kept geometry blocks r. */
struct RTCIntersectContext;
struct RTCRayHit;
struct RTCRay;
bool clip_intersect1(const struct render_ctx *ctx, struct RTCIntersectContext *ic, struct RTCRayHit *rh,
                     struct clip_hit *ret_cap);
bool clip_occluded1(const struct render_ctx *ctx, struct RTCIntersectContext *ic, const struct RTCRay *r);

#endif
