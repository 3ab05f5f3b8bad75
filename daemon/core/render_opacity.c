/* Translucent surfaces (material opacity < 1): transmittance of shadow
 * rays.
 *
 * A shadow ray that meets a surface of opacity a goes on with weight
 * 1 - a; an opaque surface (a = 1) blocks it. The ray is traced once, by
 * rtcOccluded, with an occlusion filter on every geometry
 * (scene_occluded_filter, set by scene.c): for the rays of a
 * transmit_ctx it rejects every kept translucent hit after writing down
 * its distance and opacity, and accepts an opaque one (the ray is
 * blocked, traversal stops). Then, per ray, the hits are sorted by
 * distance (ties: smaller opacity first) and walked front to back exactly
 * as the re-launch below does: a surface is taken, every hit closer than
 * its distance + ray_eps is passed over (the same surface met twice on a
 * spatial-split BVH, or its neighbour across an edge the ray grazes), and
 * the product of (1 - a) is formed in that order. So the bits do not
 * depend on the BVH's traversal order, the packet's other lanes or the
 * thread count.
 *
 * The re-launch (closest-hit queries from the same origin with tnear just
 * past the last hit) is kept for a ray whose hits do not fit in
 * TRANSMIT_HITS: such a ray is accepted (blocked) by the filter at its
 * first surplus hit and then traced again this way.
 *
 * Only renders with a translucent material get here: the opaque path
 * keeps its single rtcOccluded query, and the filter accepts every hit of
 * a ray that is not traced with a transmit_ctx (one comparison).
 *
 * Camera rays (render_priv.h isect_filter, below the occlusion filter):
 * a context filter, set in the RTCIntersectContext of the direct
 * integrator's camera queries of translucent or per-material clipped
 * renders only, so no other query calls it. */
#include <string.h>
#include <emmintrin.h>

#include "render_priv.h"

/* Past a hit at t: the scene's offset scale (render_priv.h ray_eps), so
 * the same surface (or its neighbour across an edge the ray grazes) is
 * not met twice. */
static inline float past(const struct render_ctx *ctx, float t)
{
        return t + ctx->scene->ray_eps;
}

static float relaunch_transmit1(const struct render_ctx *ctx, struct RTCIntersectContext *ic, unsigned id,
                                const float o[3], const float d[3], float tfar, struct render_counters *c)
{
        float T = 1.0f, tnear = 0.0f;
        struct clip_ray cr;
        unsigned skipped = 0;

        if (ctx->plan.clip)
                clip_ray_init(&ctx->clip, o, d, &cr);
        for (uint32_t layers = 0;; layers++) {
                struct RTCRayHit rh;
                uint32_t m;
                float a;

                rh.ray.org_x = o[0];
                rh.ray.org_y = o[1];
                rh.ray.org_z = o[2];
                rh.ray.dir_x = d[0];
                rh.ray.dir_y = d[1];
                rh.ray.dir_z = d[2];
                rh.ray.tnear = tnear;
                rh.ray.tfar = tfar;
                rh.ray.time = 0.0f;
                rh.ray.mask = 0xffffffffu;
                rh.ray.id = id;
                rh.ray.flags = 0;
                rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
                rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
                if (layers)
                        c->shadow++;
                rtcIntersect1(ctx->scene->rtc, ic, &rh);
                if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID)
                        return T;
                m = ctx->scene->geoms[rh.hit.geomID].material;
                /* Clipping first: a cut-away surface neither blocks nor
                 * attenuates (render_clip.h). */
                if (ctx->plan.clip && !clip_hit_kept(&ctx->clip, false, &cr, m, rh.ray.tfar)) {
                        layers--;
                        tnear = clip_relaunch_tnear(rh.ray.tfar);
                        if (!(tnear < tfar) || ++skipped >= CLIP_RELAUNCH_MAX)
                                return T;
                        continue;
                }
                a = ctx->opacity[m];
                if (a >= 1.0f)
                        return 0.0f;
                if (layers >= ctx->plan.max_layers) {
                        c->truncated++;
                        return 0.0f;
                }
                T *= 1.0f - a;
                if (!(T > 0.0f))
                        return 0.0f;
                tnear = past(ctx, rh.ray.tfar);
                if (!(tnear < tfar))
                        return T;
        }
}

/* --- the occlusion filter ------------------------------------------------------------ */

#define TRANSMIT_HITS 32

struct transmit_ctx {
        struct RTCIntersectContext ic; /* first member: the filter finds the rest behind it */
        const struct render_ctx *ctx;
        const struct skip_context *sc; /* sc->geom/prim: each ray's own primitive, when skip */
        const struct clip_ray *cr;     /* per ray id, when ctx->plan.clip (and s0 is NULL) */
        const float (*s0)[16], (*dn)[16]; /* or clip_rays16's SoA values, per ray id */
        bool skip;
        uint8_t n[16], overflow[16];
        float t[16][TRANSMIT_HITS], a[16][TRANSMIT_HITS];
};

/* The transmit context of the rtcOccluded query this thread is in, or
 * NULL. Embree calls filter functions on the thread that traces, so this
 * tells the filter which rays are ours without touching
 * RTCIntersectContext's own fields (this is each geometry's occlusion
 * filter, set by scene.c before any request says what is translucent, so
 * it must tell its rays from every other query's). Thread-local: it lives
 * only for the duration of one query, no state is shared between threads
 * or renders. */
static _Thread_local struct transmit_ctx *transmit_current;

/* The lanes [base, base + 32) of a filter call with a->valid[i] == -1, as
 * a bit mask (N is 1, 4, 8 or 16 for the queries here: one SSE compare
 * per four lanes). */
static inline uint32_t filter_valid_mask(const struct RTCFilterFunctionNArguments *a, unsigned base)
{
        const unsigned n = a->N - base < 32 ? a->N - base : 32;
        const int *valid = a->valid + base;
        uint32_t m = 0;
        unsigned i = 0;

        for (; i + 4 <= n; i += 4) {
                __m128i v = _mm_loadu_si128((const __m128i *)(const void *)(valid + i));

                m |= (uint32_t)_mm_movemask_ps(_mm_castsi128_ps(_mm_cmpeq_epi32(v, _mm_set1_epi32(-1)))) << i;
        }
        for (; i < n; i++)
                m |= valid[i] == -1 ? 1u << i : 0u;
        return m;
}

void scene_occluded_filter(const struct RTCFilterFunctionNArguments *a)
{
        struct transmit_ctx *tc = (struct transmit_ctx *)(void *)a->context;
        const unsigned *ray = (const unsigned *)(const void *)a->ray;
        const float *rayf = (const float *)(const void *)a->ray;
        const unsigned *hit = (const unsigned *)(const void *)a->hit;
        const struct render_ctx *ctx;
        const struct scene_geom *geoms;
        const float *opacity;
        unsigned n = a->N;
        uint32_t live;
        bool clip, skip;

        /* Any other ray (opaque renders, the floor benchmark): accepted. */
        if (!tc || tc != transmit_current)
                return;
        ctx = tc->ctx;
        geoms = ctx->scene->geoms;
        opacity = ctx->opacity;
        clip = ctx->plan.clip;
        skip = tc->skip;
        /* only the lanes Embree asks about (a packet's hits come with its
         * other lanes invalid) */
        for (unsigned base = 0; base < n; base += 32) {
                for (live = filter_valid_mask(a, base); live; live &= live - 1) {
                        const unsigned i = base + (unsigned)__builtin_ctz(live);
                        unsigned id, geom, k;
                        uint32_t m;
                        float t, op;

                        /* Embree's RTCRayN/RTCHitN SoA offsets (rtcore_ray.h):
                         * tfar (the hit's distance here) at 8 N, id at 10 N,
                         * primID at 5 N, geomID at 6 N. */
                        id = ray[10 * n + i];
                        if (id >= 16)
                                continue;
                        geom = hit[6 * n + i];
                        if (skip && geom == tc->sc->geom[id] && hit[5 * n + i] == tc->sc->prim[id]) {
                                a->valid[i] = 0;
                                continue;
                        }
                        m = geoms[geom].material;
                        t = rayf[8 * n + i];
                        /* cut away: neither blocks nor attenuates (render_clip.h) */
                        if (clip && tc->s0) {
                                /* clip_kept on clip_rays16's values: the same
                                 * operations, the same bits */
                                bool kept = true;

                                for (unsigned p = 0, mk = ctx->clip.mask[m]; mk && kept; p++, mk >>= 1)
                                        kept = !(mk & 1u) || tc->s0[p][id] + t * tc->dn[p][id] <= 0.0f;
                                if (!kept) {
                                        a->valid[i] = 0;
                                        continue;
                                }
                        } else if (clip && !clip_hit_kept(&ctx->clip, false, &tc->cr[id], m, t)) {
                                a->valid[i] = 0;
                                continue;
                        }
                        op = opacity ? opacity[m] : 1.0f;
                        if (op >= 1.0f)
                                continue; /* opaque: blocked */
                        k = tc->n[id];
                        if (k >= TRANSMIT_HITS) {
                                tc->overflow[id] = 1; /* blocked here, re-launched after */
                                continue;
                        }
                        tc->t[id][k] = t;
                        tc->a[id][k] = op;
                        tc->n[id] = (uint8_t)(k + 1);
                        a->valid[i] = 0;
                }
        }
}

/* --- camera rays: the context filter (render_priv.h isect_filter) -------------------- */

static void isect_context_filter(const struct RTCFilterFunctionNArguments *a);

void isect_filter_arm(struct isect_filter *f, const struct render_ctx *ctx, struct clip_ray *cr, uint32_t *cr_ready,
                      struct layer_buf *lb)
{
        rtcInitIntersectContext(&f->ic);
        f->ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
        f->ic.filter = isect_context_filter;
        f->ctx = ctx;
        f->cr = cr;
        f->cr_ready = cr_ready;
        f->lb = lb;
}

/* Hit h before hit g: by distance, then geometry and primitive (an order
 * that does not depend on the traversal). */
static inline bool layer_hit_before(const struct layer_hit *h, const struct layer_hit *g)
{
        if (h->t != g->t)
                return h->t < g->t;
        if (h->geom != g->geom)
                return h->geom < g->geom;
        return h->prim < g->prim;
}

/* Keeps the LAYER_HITS nearest hits of ray id, sorted; lim: the nearest
 * one dropped. */
static void layer_record(struct layer_buf *lb, unsigned id, const struct layer_hit *h)
{
        struct layer_hit *row = lb->h[id];
        unsigned n = lb->n[id], j;

        if (n == LAYER_HITS) {
                if (!layer_hit_before(h, &row[n - 1])) {
                        lb->lim[id] = h->t < lb->lim[id] ? h->t : lb->lim[id];
                        return;
                }
                n--;
                lb->lim[id] = row[n].t < lb->lim[id] ? row[n].t : lb->lim[id];
        }
        for (j = n; j > 0 && layer_hit_before(h, &row[j - 1]); j--)
                row[j] = row[j - 1];
        row[j] = *h;
        lb->n[id] = (uint8_t)(n + 1);
}

static void isect_context_filter(const struct RTCFilterFunctionNArguments *a)
{
        struct isect_filter *f = (struct isect_filter *)(void *)a->context;
        const unsigned *ray = (const unsigned *)(const void *)a->ray;
        const float *rayf = (const float *)(const void *)a->ray;
        const unsigned *hit = (const unsigned *)(const void *)a->hit;
        const float *hitf = (const float *)(const void *)a->hit;
        const struct render_ctx *ctx;
        unsigned n = a->N;

        ctx = f->ctx;
        for (unsigned base = 0; base < n; base += 32) {
                for (uint32_t live = filter_valid_mask(a, base); live; live &= live - 1) {
                        const unsigned i = base + (unsigned)__builtin_ctz(live);
                        struct layer_hit h;
                        unsigned id;
                        uint32_t m;

                        /* RTCRayN / RTCHitN SoA offsets (rtcore_ray.h): ray tfar
                         * (the candidate's distance) 8 N, id 10 N; hit Ng 0-2 N,
                         * u 3 N, v 4 N, primID 5 N, geomID 6 N. */
                        id = ray[10 * n + i];
                        if (id >= 16)
                                continue;
                        h.geom = hit[6 * n + i];
                        h.t = rayf[8 * n + i];
                        m = ctx->scene->geoms[h.geom].material;
                        if (f->cr && !(*f->cr_ready >> id & 1u)) {
                                /* RTCRayN: org 0-2 N, dir 4-6 N (the caller's floats) */
                                const float o[3] = { rayf[i], rayf[n + i], rayf[2 * n + i] };
                                const float d[3] = { rayf[4 * n + i], rayf[5 * n + i], rayf[6 * n + i] };

                                clip_ray_init(&ctx->clip, o, d, &f->cr[id]);
                                *f->cr_ready |= 1u << id;
                        }
                        if (f->cr && !clip_hit_kept(&ctx->clip, false, &f->cr[id], m, h.t)) {
                                a->valid[i] = 0; /* cut away: not met */
                                continue;
                        }
                        if (!f->lb || !(ctx->opacity[m] < 1.0f))
                                continue; /* kept and opaque: the ray ends here */
                        h.prim = hit[5 * n + i];
                        h.u = hitf[3 * n + i];
                        h.v = hitf[4 * n + i];
                        for (unsigned k = 0; k < 3; k++)
                                h.ng[k] = hitf[k * n + i];
                        layer_record(f->lb, id, &h);
                        a->valid[i] = 0;
                }
        }
}

static void transmit_ctx_init(struct transmit_ctx *tc, const struct render_ctx *ctx, const struct skip_context *sc,
                              const struct clip_ray *cr)
{
        tc->ic = sc->ic; /* flags */
        tc->ctx = ctx;
        tc->sc = sc;
        tc->cr = cr;
        tc->s0 = NULL;
        tc->dn = NULL;
        /* skip_context_set arms the context's filter when a ray skips;
         * here the occlusion filter skips each ray's own primitive
         * (tc->sc), and the context filter must not run: Embree would
         * hand skip_context_filter this context, whose fields behind ic
         * are not a skip_context's arrays (it read pointers and the hit
         * record as geometry and primitive ids, and could reject a hit
         * the geometry filter had accepted as blocking). */
        tc->skip = ctx->plan.smooth_normals && sc->ic.filter != NULL;
        tc->ic.filter = NULL;
        memset(tc->n, 0, sizeof(tc->n));
        memset(tc->overflow, 0, sizeof(tc->overflow));
}

/* Transmittance of ray id from its recorded hits: sorted by distance
 * (ties: smaller opacity first), taken front to back with everything
 * closer than the last taken distance + ray_eps passed over, as the
 * re-launch meets them; past plan.max_layers surfaces the ray is
 * blocked (counted). */
static float transmit_walk(const struct render_ctx *ctx, struct transmit_ctx *tc, unsigned id,
                           struct render_counters *c)
{
        float *t = tc->t[id], *a = tc->a[id], T = 1.0f, tnear = -INFINITY;
        unsigned n = tc->n[id];
        uint32_t layers = 0;

        for (unsigned i = 1; i < n; i++) {
                float ti = t[i], ai = a[i];
                unsigned j = i;

                for (; j > 0 && (t[j - 1] > ti || (t[j - 1] == ti && a[j - 1] > ai)); j--) {
                        t[j] = t[j - 1];
                        a[j] = a[j - 1];
                }
                t[j] = ti;
                a[j] = ai;
        }
        for (unsigned i = 0; i < n; i++) {
                if (t[i] < tnear)
                        continue;
                if (layers >= ctx->plan.max_layers) {
                        c->truncated++;
                        return 0.0f;
                }
                layers++;
                T *= 1.0f - a[i];
                if (!(T > 0.0f))
                        return 0.0f;
                tnear = t[i] + ctx->scene->ray_eps;
        }
        return T;
}

float opacity_transmit1(const struct render_ctx *ctx, const struct skip_context *sc, const float o[3],
                        const float d[3], float tfar, struct render_counters *c)
{
        struct transmit_ctx tc;
        struct clip_ray cr;
        struct RTCRay r;

        if (ctx->plan.clip)
                clip_ray_init(&ctx->clip, o, d, &cr);
        transmit_ctx_init(&tc, ctx, sc, &cr);
        shadow_ray1(&r, o, d, tfar);
        transmit_current = &tc;
        rtcOccluded1(ctx->scene->rtc, &tc.ic, &r);
        transmit_current = NULL;
        if (tc.overflow[0])
                return relaunch_transmit1(ctx, (struct RTCIntersectContext *)&sc->ic, 0, o, d, tfar, c);
        if (r.tfar < 0.0f)
                return 0.0f;
        return transmit_walk(ctx, &tc, 0, c);
}

/* Packets with at most this many rays are traced as single rays
 * (render-bench --section opacity: the deeper layers of a block light few
 * lanes, and a sparse 16-lane packet costs more than its rays one by
 * one). */
#define TRANSMIT_SINGLE_MAX 6

void opacity_transmit16(const struct render_ctx *ctx, const int valid[16], struct RTCRay16 *r,
                        const struct skip_context *sc, float T[16], struct render_counters *c)
{
        float tfar[16] __attribute__((aligned(16)));
        struct clip_ray cr[16];
        struct transmit_ctx tc;
        uint32_t live = 0, left;
        unsigned nact;

        /* the lit lanes as a bit mask, and each ray's tfar (Embree sets
         * it to -inf where the ray is blocked; a re-launch needs it) */
        for (unsigned i = 0; i < 16; i += 4) {
                const __m128i v = _mm_loadu_si128((const __m128i *)(const void *)&valid[i]);

                live |= (uint32_t)_mm_movemask_ps(_mm_castsi128_ps(_mm_xor_si128(_mm_cmpeq_epi32(v, _mm_setzero_si128()),
                                                                                  _mm_set1_epi32(-1))))
                        << i;
                _mm_store_ps(&tfar[i], _mm_load_ps(&r->tfar[i]));
        }
        nact = (unsigned)__builtin_popcount(live);
        if (ctx->plan.clip) {
                for (left = live; left; left &= left - 1) {
                        const unsigned i = (unsigned)__builtin_ctz(left);
                        const float o[3] = { r->org_x[i], r->org_y[i], r->org_z[i] };
                        const float d[3] = { r->dir_x[i], r->dir_y[i], r->dir_z[i] };

                        clip_ray_init(&ctx->clip, o, d, &cr[i]);
                }
        }
        transmit_ctx_init(&tc, ctx, sc, ctx->plan.clip ? cr : NULL); /* (read only with clipping) */
        transmit_current = &tc;
        if (nact <= TRANSMIT_SINGLE_MAX) {
                /* Each ray alone (id: its lane, so the filter writes to
                 * the same record), incoherent: a handful of rays do not
                 * make a packet. The same hits as in a packet. */
                tc.ic.flags = RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT;
                for (left = live; left; left &= left - 1) {
                        const unsigned i = (unsigned)__builtin_ctz(left);
                        struct RTCRay r1;

                        ray16_lane(r, i, &r1);
                        rtcOccluded1(ctx->scene->rtc, &tc.ic, &r1);
                        r->tfar[i] = r1.tfar;
                }
        } else {
                /* The block's shadow rays towards one light: coherent (one
                 * direction or one point, neighbouring origins); Embree's
                 * coherent packet traversal is 4-5 % faster here
                 * (render-bench --section opacity, 1 thread), the same
                 * hits. Traced in place: shadow_rays gave each lane its
                 * index as ray id, which the filter's record is kept by. */
                tc.ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
                rtcOccluded16(valid, ctx->scene->rtc, &tc.ic, r);
        }
        transmit_current = NULL;
        for (unsigned i = 0; i < 16; i += 4)
                _mm_storeu_ps(&T[i], _mm_set1_ps(1.0f));
        for (left = live; left; left &= left - 1) {
                const unsigned i = (unsigned)__builtin_ctz(left);

                if (tc.overflow[i]) {
                        const float o[3] = { r->org_x[i], r->org_y[i], r->org_z[i] };
                        const float d[3] = { r->dir_x[i], r->dir_y[i], r->dir_z[i] };

                        T[i] = relaunch_transmit1(ctx, (struct RTCIntersectContext *)&sc->ic, i, o, d, tfar[i], c);
                } else if (r->tfar[i] < 0.0f) {
                        T[i] = 0.0f; /* blocked */
                } else if (tc.n[i] <= 1) {
                        /* what transmit_walk makes of no hit or one
                         * (max_layers >= 1; 1 - a > 0 for a < 1) */
                        T[i] = tc.n[i] ? 1.0f * (1.0f - tc.a[i][0]) : 1.0f;
                } else {
                        T[i] = transmit_walk(ctx, &tc, i, c);
                }
        }
}

/* render_priv.h clip_occluded16: shadow packets of opaque renders with
 * per-material clip sets, through the occlusion filter (a cut-away hit
 * is rejected, any kept one blocks), whatever the number of lanes (as an
 * opaque render traces its shadow packets), with the half-space values
 * of clip_rays16 instead of a clip_ray_init per lane. With the material
 * sub-scenes (ctx->subs) one rtcOccluded16 per material in its widened
 * kept interval (clip_wide_ranges16), for the lanes no earlier material
 * blocked: the filter then meets almost only kept hits, and the first
 * one ends the query. Otherwise one rtcOccluded16 on the scene. Either
 * way a lane is blocked exactly when a kept hit lies on it: the rays
 * opacity_transmit16 (which accepts the same hits) finds blocked. */
void clip_occluded16(const struct render_ctx *ctx, const int valid[16], struct RTCRay16 *r,
                     const struct skip_context *sc)
{
        float s0[CLIP_MAX][16], dn[CLIP_MAX][16];
        const float *const o[3] = { r->org_x, r->org_y, r->org_z };
        const float *const w[3] = { r->dir_x, r->dir_y, r->dir_z };
        struct transmit_ctx tc;

#ifdef CAMERA_HAVE_PACKET16
        if (ctx->avx512)
                clip_rays16_avx512(&ctx->clip, o, w, s0, dn);
        else
#endif
                clip_rays16(&ctx->clip, o, w, s0, dn);
        transmit_ctx_init(&tc, ctx, sc, NULL);
        tc.s0 = (const float(*)[16])s0;
        tc.dn = (const float(*)[16])dn;
        tc.ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
        transmit_current = &tc;
        if (ctx->subs) {
                const struct scene_subscenes *ss = ctx->subs;
                struct RTCRay16 q __attribute__((aligned(64)));
                int cur[16] __attribute__((aligned(64))), act[16] __attribute__((aligned(64)));
                float hi[16] __attribute__((aligned(64)));
                unsigned blocked = 0;

                memcpy(&q, r, sizeof(q));
                for (unsigned i = 0; i < 16; i++)
                        cur[i] = valid[i] ? -1 : 0; /* valid and not blocked yet */
                for (uint32_t k = 0; k < ss->count; k++) {
                        const uint16_t mask = ctx->clip.mask[ss->s[k].material];
                        unsigned n = 0;

#ifdef CAMERA_HAVE_PACKET16
                        if (ctx->avx512)
                                clip_wide_ranges16_avx512((const float(*)[16])s0, (const float(*)[16])dn, mask, r->tnear,
                                                          cur, q.tnear, hi);
                        else
#endif
                                clip_wide_ranges16((const float(*)[16])s0, (const float(*)[16])dn, mask, r->tnear, cur,
                                                   q.tnear, hi);
                        for (unsigned i = 0; i < 16; i += 4) {
                                const __m128 tf = _mm_min_ps(_mm_load_ps(&hi[i]), _mm_load_ps(&r->tfar[i]));
                                const __m128 ok = _mm_and_ps(_mm_castsi128_ps(_mm_load_si128((const __m128i *)(const void *)&cur[i])),
                                                             _mm_cmple_ps(_mm_load_ps(&q.tnear[i]), tf));

                                _mm_store_ps(&q.tfar[i], tf);
                                _mm_store_si128((__m128i *)(void *)&act[i], _mm_castps_si128(ok));
                                n |= (unsigned)_mm_movemask_ps(ok) << i;
                        }
                        if (!n)
                                continue;
                        rtcOccluded16(act, ss->s[k].rtc, &tc.ic, &q);
                        for (unsigned i = 0; i < 16; i += 4) {
                                const __m128 hit = _mm_and_ps(_mm_castsi128_ps(_mm_load_si128((const __m128i *)(const void *)&act[i])),
                                                              _mm_cmplt_ps(_mm_load_ps(&q.tfar[i]), _mm_setzero_ps()));

                                blocked |= (unsigned)_mm_movemask_ps(hit) << i;
                                _mm_store_si128((__m128i *)(void *)&cur[i],
                                                _mm_andnot_si128(_mm_castps_si128(hit),
                                                                 _mm_load_si128((const __m128i *)(const void *)&cur[i])));
                        }
                }
                for (unsigned i = 0; blocked; i++, blocked >>= 1)
                        if (blocked & 1u)
                                r->tfar[i] = -INFINITY;
        } else {
                rtcOccluded16(valid, ctx->scene->rtc, &tc.ic, r);
        }
        transmit_current = NULL;
}
