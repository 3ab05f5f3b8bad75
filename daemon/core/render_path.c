/* The `path` integrator: unidirectional path tracing with next-event
 * estimation at every vertex (every light sampled) and multiple importance
 * sampling (power heuristic, Veach 1997) between light sampling and the
 * BRDF core's sampler for area and environment lights; delta lights use
 * light sampling alone. Lights that cast no shadows are reached by light
 * sampling only (their unoccluded contribution), so the two strategies
 * never double count. Russian roulette after the third bounce.
 *
 * Layers: at the first vertex, direct light is split into its diffuse and
 * specular parts; everything found later is credited to the lobe the
 * first bounce sampled. */
#include <emmintrin.h>
#include <string.h>

#include "render_priv.h"

enum { P_BEAUTY = 0, P_DIFFUSE = 4, P_SPECULAR = 7, P_ALBEDO = 10, P_NORMAL = 13, P_DEPTH = 16, P_N = 17 };

struct path {
        struct rng rng;
        float org[3], dir[3];
        float thr[3];          /* throughput */
        enum brdf_lobe first;  /* lobe sampled at the first vertex */
        float prev_pdf;        /* BRDF pdf of the current direction */
        float prev_N[3];
        float tnear;           /* > 0 past translucent surfaces the ray went through */
        uint32_t layers;       /* translucent surfaces passed since the last vertex */
        uint32_t layers_step;  /* 0 after passing one (same segment), else 1 */
        float first_t;         /* distance to the first surface the camera ray met */
        bool skip;             /* the current ray skips primitive (skip_geom, skip_prim) */
        unsigned skip_geom, skip_prim;
        uint32_t depth;
        /* spp 1: the camera ray draws no jitter, so the generator is
         * seeded only once the camera ray hits (a miss draws nothing); the
         * numbers drawn are the same as when seeded up front. */
        bool rng_ready;
        uint32_t sample;
        uint64_t pixel;
        double out[P_N];
};

static float power_heuristic(float a, float b)
{
        float a2 = a * a, b2 = b * b;

        return a2 + b2 > 0.0f ? a2 / (a2 + b2) : 0.0f;
}

/* Adds radiance (already weighted) found after the first vertex, or the
 * split direct light at it. */
static void add_indirect(struct path *p, const float rgb[3])
{
        unsigned base = p->first == BRDF_LOBE_SPECULAR ? P_SPECULAR : P_DIFFUSE;

        for (unsigned k = 0; k < 3; k++) {
                p->out[P_BEAUTY + k] += rgb[k];
                p->out[base + k] += rgb[k];
        }
}

/* Context for one ray (id 0); with skip, it ignores hits on that primitive
 * (a ray leaving a smooth mesh's terminator origin, render_priv.h). */
static void single_context(struct skip_context *sc, bool skip, unsigned geom, unsigned prim)
{
        rtcInitIntersectContext(&sc->ic);
        if (!skip)
                return;
        sc->geom[0] = geom;
        sc->prim[0] = prim;
        sc->ic.filter = skip_context_filter;
}

/* The same for a ray leaving h towards w. */
static void leaving_context(struct skip_context *sc, const struct hit_point *h, const float w[3])
{
        if (offset_skips(h, w))
                single_context(sc, true, h->geom, h->prim);
        else
                single_context(sc, false, 0, 0);
}

static bool intersect(const struct render_ctx *ctx, struct skip_context *sc, const float org[3],
                      const float dir[3], float tnear, struct RTCRayHit *rh, struct clip_hit *cap)
{
        const struct scene *s = ctx->scene;

        rh->ray.org_x = org[0];
        rh->ray.org_y = org[1];
        rh->ray.org_z = org[2];
        rh->ray.dir_x = dir[0];
        rh->ray.dir_y = dir[1];
        rh->ray.dir_z = dir[2];
        rh->ray.tnear = tnear;
        rh->ray.tfar = INFINITY;
        rh->ray.time = 0.0f;
        rh->ray.mask = 0xffffffffu;
        rh->ray.id = 0;
        rh->ray.flags = 0;
        rh->hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rh->hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        if (ctx->plan.clip)
                return clip_intersect1(ctx, &sc->ic, rh, cap);
        rtcIntersect1(s->rtc, &sc->ic, rh);
        return rh->hit.geomID != RTC_INVALID_GEOMETRY_ID;
}

static bool occluded(const struct render_ctx *ctx, struct skip_context *sc, const float org[3],
                     const float dir[3], float tfar)
{
        const struct scene *s = ctx->scene;
        struct RTCRay r;

        shadow_ray1(&r, org, dir, tfar);
        if (ctx->plan.clip)
                return clip_occluded1(ctx, &sc->ic, &r);
        rtcOccluded1(s->rtc, &sc->ic, &r);
        return r.tfar < 0.0f;
}

/* Emission of lights the current ray reaches between p->tnear and t_hit
 * (rect lights crossed on the way, the environment on a miss). */
static void add_emission(const struct render_ctx *ctx, struct path *p, float t_hit)
{
        for (uint32_t l = 0; l < ctx->plan.light_count; l++) {
                const struct light *lt = &ctx->lights[l];
                float w = 1.0f, pdf_l, t = INFINITY, rgb[3];

                if (lt->type == LIGHT_RECT) {
                        t = light_rect_hit(lt, p->org, p->dir);
                        /* a segment past a translucent surface: lights before it were counted */
                        if (!(t < t_hit) || !(t >= p->tnear))
                                continue;
                } else if (lt->type != LIGHT_ENVIRONMENT || isfinite(t_hit)) {
                        continue;
                }
                if (p->depth == 0) {
                        for (unsigned k = 0; k < 3; k++)
                                p->out[P_BEAUTY + k] += lt->rgb[k];
                        continue;
                }
                if (!ctx->plan.lights[l].shadow_rays)
                        continue; /* reached by light sampling only */
                if (lt->type == LIGHT_RECT)
                        pdf_l = t * t / (lt->area * fmaxf(-dot3f(p->dir, lt->normal), 1e-12f));
                else
                        pdf_l = fmaxf(0.0f, dot3f(p->prev_N, p->dir)) * (float)M_1_PI;
                w = power_heuristic(p->prev_pdf, pdf_l);
                for (unsigned k = 0; k < 3; k++)
                        rgb[k] = p->thr[k] * lt->rgb[k] * w;
                add_indirect(p, rgb);
        }
}

static void next_event(const struct render_ctx *ctx, struct path *p, const struct hit_point *h,
                       const struct brdf_material *m, const float V[3], struct render_counters *c)
{
        for (uint32_t l = 0; l < ctx->plan.light_count; l++) {
                const struct render_plan_light *pl = &ctx->plan.lights[l];
                struct light_sample ls;
                float fd, fs, w = 1.0f, o[3], u1 = 0.5f, u2 = 0.5f, rgb[3];

                if (!pl->delta) {
                        u1 = rng_next(&p->rng);
                        u2 = rng_next(&p->rng);
                }
                if (!light_sample(&ctx->lights[l], h->P, h->N, u1, u2, &ls) || !(dot3f(ls.wi, h->N) > 0.0f))
                        continue;
                brdf_eval_cos(m, h->N, V, ls.wi, &fd, &fs);
                if (!m->has_specular)
                        fs = 0.0f;
                if (!(fd > 0.0f) && !(fs > 0.0f))
                        continue;
                if (pl->shadow_rays) {
                        struct skip_context sc;
                        float tfar;

                        offset_origin(ctx->scene, h, ls.wi, o);
                        leaving_context(&sc, h, ls.wi);
                        c->shadow++;
                        tfar = shadow_tfar(h, o, ls.wi, ls.dist);
                        if (ctx->opacity) {
                                float T = opacity_transmit1(ctx, &sc, o, ls.wi, tfar, c);

                                if (!(T > 0.0f))
                                        continue;
                                for (unsigned k = 0; k < 3; k++)
                                        ls.li[k] *= T;
                        } else if (occluded(ctx, &sc, o, ls.wi, tfar)) {
                                continue;
                        }
                        if (!ls.delta)
                                w = power_heuristic(ls.pdf, brdf_pdf(m, h->N, V, ls.wi));
                }
                if (p->depth == 0) {
                        for (unsigned k = 0; k < 3; k++) {
                                float d = m->p.kd[k] * fd * ls.li[k] * w, s = m->p.ks[k] * fs * ls.li[k] * w;

                                p->out[P_DIFFUSE + k] += d;
                                p->out[P_SPECULAR + k] += s;
                                p->out[P_BEAUTY + k] += d + s;
                        }
                        continue;
                }
                for (unsigned k = 0; k < 3; k++)
                        rgb[k] = p->thr[k] * (m->p.kd[k] * fd + m->p.ks[k] * fs) * ls.li[k] * w;
                add_indirect(p, rgb);
        }
}

/* col: the hit's vertex colour, NULL off coloured meshes. */
static void first_hit_layers(const struct render_ctx *ctx, struct path *p, const struct hit_point *h,
                             float t, const float V[3], const float *col)
{
        p->out[P_BEAUTY + 3] = 1.0;
        p->out[P_DEPTH] = p->layers ? p->first_t : t;
        for (unsigned k = 0; k < 3; k++)
                p->out[P_NORMAL + k] = h->N[k];
        if (ctx->plan.layers & IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)) {
                float a[3];

                render_albedo_lookup(ctx, h->material, dot3f(h->N, V), a);
                /* kd + ks A tabulated: kd c + ks A = that + kd (c - 1) */
                for (unsigned k = 0; col && k < 3; k++)
                        a[k] += ctx->mats[h->material].p.kd[k] * (col[k] - 1.0f);
                for (unsigned k = 0; k < 3; k++)
                        p->out[P_ALBEDO + k] = a[k];
        }
}

/* Samples the BRDF for the next direction; false ends the path. */
static bool bounce(const struct render_ctx *ctx, struct path *p, const struct hit_point *h,
                   const struct brdf_material *m, const float V[3])
{
        struct brdf_sample bs;
        float u1 = rng_next(&p->rng), u2 = rng_next(&p->rng), u3 = rng_next(&p->rng), q;

        if (brdf_sample(m, h->N, V, u1, u2, u3, &bs) < 0 || !(bs.pdf > 0.0f))
                return false;
        if (!(bs.weight[0] > 0.0f) && !(bs.weight[1] > 0.0f) && !(bs.weight[2] > 0.0f))
                return false;
        for (unsigned k = 0; k < 3; k++)
                p->thr[k] *= bs.weight[k];
        if (p->depth == 0)
                p->first = bs.lobe;
        p->prev_pdf = bs.pdf;
        memcpy(p->prev_N, h->N, sizeof(p->prev_N));
        if (ctx->plan.russian_roulette && p->depth >= 2) {
                q = fminf(0.95f, fmaxf(p->thr[0], fmaxf(p->thr[1], p->thr[2])));
                if (rng_next(&p->rng) >= q)
                        return false;
                for (unsigned k = 0; k < 3; k++)
                        p->thr[k] /= q;
        }
        offset_origin(ctx->scene, h, bs.L, p->org);
        p->tnear = 0.0f;
        p->layers = 0;
        p->skip = offset_skips(h, bs.L);
        if (p->skip) {
                p->skip_geom = h->geom;
                p->skip_prim = h->prim;
        }
        memcpy(p->dir, bs.L, sizeof(p->dir));
        return true;
}

/* Translucent renders: whether the ray goes on through the surface it hit
 * (material opacity a: with probability 1 - a, an unbiased choice between
 * the surface's light and what lies behind it), the ray then re-launched
 * from the same origin past the hit. Opaque surfaces draw no number. */
static bool pass_through(const struct render_ctx *ctx, struct path *p, unsigned geom, float t,
                         struct render_counters *c)
{
        float a = ctx->opacity[ctx->scene->geoms[geom].material];

        if (a >= 1.0f)
                return false;
        if (p->layers >= ctx->plan.max_layers) {
                c->truncated++;
                return false; /* documented truncation: shaded as opaque */
        }
        if (rng_next(&p->rng) < a)
                return false;
        p->layers++;
        p->layers_step = 0;
        p->tnear = t + ctx->scene->ray_eps;
        return true;
}

/* The hit fields trace() reads. */
struct ray_hit {
        float t, ng[3], u, v;
        unsigned geom, prim;
};

/* first: the camera ray's hit when it was traced in a packet (then
 * p->org, p->dir are that ray's), else NULL. */
static void trace(const struct render_ctx *ctx, struct path *p, const struct ray_hit *first,
                  struct render_counters *c)
{
        const struct scene *s = ctx->scene;

        for (p->depth = 0;; p->depth += p->layers_step) {
                struct RTCRayHit rh;
                struct ray_hit rr;
                struct skip_context sc;
                struct hit_point h;
                struct clip_hit cap = { .on = false };
                const struct brdf_material *m;
                struct brdf_material mc;
                const float *col;
                float V[3], ng[3], cv[3];
                bool hit;

                p->layers_step = 1;
                if (first) {
                        rr = *first;
                        hit = rr.geom != RTC_INVALID_GEOMETRY_ID;
                        first = NULL;
                } else {
                        single_context(&sc, p->skip, p->skip_geom, p->skip_prim);
                        hit = intersect(ctx, &sc, p->org, p->dir, p->tnear, &rh, &cap);
                        rr.t = rh.ray.tfar;
                        rr.ng[0] = rh.hit.Ng_x;
                        rr.ng[1] = rh.hit.Ng_y;
                        rr.ng[2] = rh.hit.Ng_z;
                        rr.u = rh.hit.u;
                        rr.v = rh.hit.v;
                        rr.geom = rh.hit.geomID;
                        rr.prim = rh.hit.primID;
                }

                if (p->depth == 0 && p->layers == 0) {
                        c->primary++;
                        if (hit && !p->rng_ready) {
                                p->rng = rng_for(ctx->req->seed, p->pixel, p->sample);
                                p->rng_ready = true;
                        }
                } else {
                        c->secondary++;
                }
                add_emission(ctx, p, hit ? rr.t : INFINITY);
                if (hit && p->depth == 0 && p->layers == 0)
                        p->first_t = rr.t; /* Z: the first surface, passed or not */
                /* (before max_depth: a ray that went through goes on, it is not a bounce) */
                if (hit && ctx->opacity && pass_through(ctx, p, rr.geom, rr.t, c))
                        continue;
                /* At max_depth the last BRDF-sampled ray is still traced: the
                 * light it reaches is that strategy's share of the MIS
                 * estimate of the previous vertex (without it, lights seen
                 * through MIS would lose their BRDF-sampled part). */
                if (!hit || p->depth >= ctx->plan.max_depth)
                        return;
                ng[0] = rr.ng[0];
                ng[1] = rr.ng[1];
                ng[2] = rr.ng[2];
                hit_point_make(s, p->org, p->dir, rr.t, ng, rr.geom, rr.prim, rr.u,
                               rr.v, &h);
                if (cap.on)
                        clip_cap_point(&h, cap.material);
                for (unsigned k = 0; k < 3; k++)
                        V[k] = -p->dir[k];
                m = &ctx->mats[h.material];
                col = NULL;
                if (ctx->plan.vertex_colors && !cap.on && s->geoms[rr.geom].colors) {
                        /* this hit's material: kd times the vertex colour
                         * (the lobe choice keeps the material's weights:
                         * any fixed mixture is unbiased) */
                        vertex_color(&s->geoms[rr.geom], rr.prim, rr.u, rr.v, cv);
                        mc = *m;
                        for (unsigned k = 0; k < 3; k++)
                                mc.p.kd[k] *= cv[k];
                        m = &mc;
                        col = cv;
                }
                if (p->depth == 0)
                        first_hit_layers(ctx, p, &h, rr.t, V, col);
                next_event(ctx, p, &h, m, V, c);
                if (p->depth + 1 >= ctx->plan.max_depth && !ctx->plan.mis_lights)
                        return; /* nothing a last ray could find */
                if (!bounce(ctx, p, &h, m, V))
                        return;
        }
}

/* Zeroes n doubles with vector stores (GCC expands a 136- or 232-byte
 * aggregate zeroing into `rep stos`, which cost a quarter of a mostly-miss
 * frame on this VM's AMD cores). */
static inline void zero_doubles(double *d, unsigned n)
{
        unsigned i = 0;

        for (; i + 2 <= n; i += 2)
                _mm_storeu_pd(d + i, _mm_setzero_pd());
        for (; i < n; i++)
                d[i] = 0.0;
}

static const unsigned layer_base[IMAGE_LAYER_COUNT] = {
        P_BEAUTY, P_DIFFUSE, P_SPECULAR, P_ALBEDO, P_NORMAL, P_DEPTH,
};
static const unsigned layer_nch[IMAGE_LAYER_COUNT] = { 4, 3, 3, 3, 3, 1 };

struct pixel_acc {
        double acc[P_N];
        uint64_t samples, nonfinite;
};

/* The path fields trace() reads before writing them, for sample s of
 * pixel (x, y): the generator is seeded now (jittered camera rays) or
 * at the camera ray's hit (spp 1: nothing is drawn before it). */
static void path_start(const struct render_ctx *ctx, struct path *p, uint32_t x, uint32_t y, uint32_t s,
                       float *jx, float *jy)
{
        p->thr[0] = p->thr[1] = p->thr[2] = 1.0f;
        p->first = BRDF_LOBE_DIFFUSE;
        p->prev_pdf = 0.0f;
        p->prev_N[0] = p->prev_N[1] = p->prev_N[2] = 0.0f;
        p->tnear = 0.0f;
        p->layers = 0;
        p->layers_step = 0;
        p->first_t = 0.0f;
        p->skip = false;
        p->skip_geom = p->skip_prim = 0;
        p->pixel = (uint64_t)y * ctx->plan.full_width + x;
        p->sample = s;
        p->rng_ready = ctx->plan.spp > 1;
        *jx = *jy = 0.5f;
        if (ctx->plan.spp > 1) {
                p->rng = rng_for(ctx->req->seed, p->pixel, s);
                *jx = rng_next(&p->rng);
                *jy = rng_next(&p->rng);
        }
}

/* Traces p (from first when the camera ray was in a packet) and adds the
 * sample to a unless it is not finite. */
static void path_finish(const struct render_ctx *ctx, struct path *p, const struct ray_hit *first,
                        struct pixel_acc *a, struct render_counters *c)
{
        bool ok = true;

        zero_doubles(p->out, P_N);
        trace(ctx, p, first, c);
        a->samples++;
        for (unsigned k = 0; k < P_N; k++)
                ok = ok && isfinite(p->out[k]);
        if (!ok) {
                a->nonfinite++;
                return;
        }
        for (unsigned k = 0; k < P_N; k++)
                a->acc[k] += p->out[k];
}

/* The pixel's layers from l0 on (1: all but beauty, which store_block
 * may have streamed). */
static void store_pixel_from(const struct render_ctx *ctx, uint32_t x, uint32_t y, const double acc[P_N], double inv,
                             unsigned l0)
{
        const struct image *img = ctx->img;
        size_t at = (size_t)(y - img->y0) * img->width + (x - img->x0);

        for (unsigned l = l0; l < IMAGE_LAYER_COUNT; l++) {
                float *px = img->layers[l];

                if (!px)
                        continue;
                px += at * layer_nch[l];
                for (unsigned k = 0; k < layer_nch[l]; k++)
                        px[k] = (float)(acc[layer_base[l] + k] * inv);
        }
}

static void store_pixel(const struct render_ctx *ctx, uint32_t x, uint32_t y, const double acc[P_N], double inv)
{
        store_pixel_from(ctx, x, y, acc, inv, 0);
}

/* Frames of at least this many pixels get their beauty rows streamed
 * (as render_direct.c's STREAM_MIN_PIXELS): with ordinary stores a worker
 * first reads each line, from the other core when the other worker wrote
 * it in the previous frame, which on a 2-vCPU VM cost the direct
 * integrator 1.8x at 2 threads (docs/render.md "The fourth pass"). */
#define PATH_STREAM_MIN_PIXELS (512u * 512u)

/* The block's pixels: a full row of 4 pixels (with the frame's rows
 * 16-byte aligned) has its beauty streamed, one 64-byte line, and its
 * other layers stored as store_pixel stores them; other rows through
 * store_pixel. The same values either way. */
static void store_block(const struct render_ctx *ctx, uint32_t bx, uint32_t by, const int valid[16],
                        const struct pixel_acc a[16], double inv, bool stream)
{
        const struct image *img = ctx->img;
        float *beauty = img->layers[IMAGE_LAYER_BEAUTY];

        for (unsigned r = 0; r < 4; r++) {
                const unsigned i0 = 4 * r;
                float *row;

                if (stream && beauty && valid[i0] && valid[i0 + 3] &&
                    !((uintptr_t)(row = beauty + ((size_t)(by + r - img->y0) * img->width + (bx - img->x0)) * 4) & 15)) {
                        for (unsigned k = 0; k < 4; k++) {
                                const double *acc = a[i0 + k].acc + layer_base[IMAGE_LAYER_BEAUTY];

                                _mm_stream_ps(row + 4 * k, _mm_setr_ps((float)(acc[0] * inv), (float)(acc[1] * inv),
                                                                       (float)(acc[2] * inv), (float)(acc[3] * inv)));
                        }
                        for (unsigned k = 0; k < 4; k++)
                                store_pixel_from(ctx, bx + k, by + r, a[i0 + k].acc, inv, IMAGE_LAYER_BEAUTY + 1);
                        continue;
                }
                for (unsigned k = 0; k < 4; k++)
                        if (valid[i0 + k])
                                store_pixel(ctx, bx + k, by + r, a[i0 + k].acc, inv);
        }
}

/* What a camera ray that misses everything adds to its pixel, when that
 * is the same for every such ray: without rect lights it is the sum of
 * the environment lights, added in light order as add_emission does (the
 * same bits), and nothing else (alpha, depth, the other layers 0). */
struct miss_sample {
        bool fast;
        double rgb[3];
};

static void miss_sample_init(const struct render_ctx *ctx, struct miss_sample *m)
{
        m->fast = true;
        m->rgb[0] = m->rgb[1] = m->rgb[2] = 0.0;
        for (uint32_t l = 0; l < ctx->plan.light_count; l++) {
                const struct light *lt = &ctx->lights[l];

                if (lt->type == LIGHT_RECT)
                        m->fast = false;
                if (lt->type != LIGHT_ENVIRONMENT)
                        continue;
                for (unsigned k = 0; k < 3; k++)
                        m->rgb[k] += lt->rgb[k];
        }
        for (unsigned k = 0; k < 3; k++)
                m->fast = m->fast && isfinite(m->rgb[k]);
}

/* Camera rays of a 4x4 block as one coherent rtcIntersect16 (as the direct
 * integrator's), then each path goes on alone from its hit. The packet
 * gives the same hits as rtcIntersect1 rays, so the same pixels. */
static void render_block_path(struct render_ctx *ctx, const struct tile_rect *t, uint32_t bx, uint32_t by,
                              const struct miss_sample *miss, struct pixel_acc a[16], struct render_counters *c)
{
        const uint32_t spp = ctx->plan.spp;
        double inv = 1.0 / spp;
        int valid[16] __attribute__((aligned(64)));
        struct path p[16];

        for (unsigned i = 0; i < 16; i++) {
                valid[i] = bx + (i & 3) < t->x1 && by + (i >> 2) < t->y1 ? -1 : 0;
                zero_doubles(a[i].acc, P_N);
        }
        for (uint32_t s = 0; s < spp; s++) {
                struct RTCRayHit16 rh __attribute__((aligned(64)));
                struct RTCIntersectContext ic;
                float fx[16] __attribute__((aligned(16))), fy[16] __attribute__((aligned(16)));
                const bool pinhole = ctx->cam.projection == CAMERA_PINHOLE;

                /* Jittered samples draw their film point first; at 1 spp a
                 * path is started only once its camera ray hit (below). */
                for (unsigned i = 0; i < 16; i++) {
                        float jx = 0.5f, jy = 0.5f;

                        if (valid[i] && spp > 1)
                                path_start(ctx, &p[i], bx + (i & 3), by + (i >> 2), s, &jx, &jy);
                        fx[i] = (float)(bx + (i & 3)) + jx;
                        fy[i] = (float)(by + (i >> 2)) + jy;
                }
                /* the fields that are the same for every lane, four at a time */
                for (unsigned q = 0; q < 16; q += 4) {
                        const __m128 zero = _mm_setzero_ps();
                        const __m128i invalid = _mm_set1_epi32((int)RTC_INVALID_GEOMETRY_ID);

                        _mm_store_ps(rh.ray.tnear + q, zero);
                        _mm_store_ps(rh.ray.tfar + q, _mm_set1_ps(INFINITY));
                        _mm_store_ps(rh.ray.time + q, zero);
                        _mm_store_si128((__m128i *)(void *)(rh.ray.mask + q), _mm_set1_epi32(-1));
                        _mm_store_si128((__m128i *)(void *)(rh.ray.id + q),
                                        _mm_setr_epi32((int)q, (int)q + 1, (int)q + 2, (int)q + 3));
                        _mm_store_si128((__m128i *)(void *)(rh.ray.flags + q), _mm_setzero_si128());
                        _mm_store_si128((__m128i *)(void *)(rh.hit.geomID + q), invalid);
                        _mm_store_si128((__m128i *)(void *)(rh.hit.instID[0] + q), invalid);
                        _mm_store_si128((__m128i *)(void *)(rh.hit.primID + q), _mm_setzero_si128());
                        _mm_store_ps(rh.hit.Ng_x + q, zero);
                        _mm_store_ps(rh.hit.Ng_y + q, zero);
                        _mm_store_ps(rh.hit.Ng_z + q, zero);
                        _mm_store_ps(rh.hit.u + q, zero);
                        _mm_store_ps(rh.hit.v + q, zero);
                }
                if (pinhole) {
                        for (unsigned q = 0; q < 16; q += 4) {
                                camera_pinhole_dirs4(&ctx->cam, _mm_load_ps(fx + q), _mm_load_ps(fy + q),
                                                     rh.ray.dir_x + q, rh.ray.dir_y + q, rh.ray.dir_z + q);
                                _mm_store_ps(rh.ray.org_x + q, _mm_set1_ps(ctx->cam.eye[0]));
                                _mm_store_ps(rh.ray.org_y + q, _mm_set1_ps(ctx->cam.eye[1]));
                                _mm_store_ps(rh.ray.org_z + q, _mm_set1_ps(ctx->cam.eye[2]));
                        }
                } else {
                        for (unsigned i = 0; i < 16; i++) {
                                float o[3] = { 0.0f, 0.0f, 0.0f }, d[3] = { 0.0f, 0.0f, 1.0f };

                                if (valid[i])
                                        camera_ray(&ctx->cam, fx[i], fy[i], o, d);
                                rh.ray.org_x[i] = o[0];
                                rh.ray.org_y[i] = o[1];
                                rh.ray.org_z[i] = o[2];
                                rh.ray.dir_x[i] = d[0];
                                rh.ray.dir_y[i] = d[1];
                                rh.ray.dir_z[i] = d[2];
                        }
                }
                rtcInitIntersectContext(&ic);
                ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
                rtcIntersect16(valid, ctx->scene->rtc, &ic, &rh);
                for (unsigned i = 0; i < 16; i++) {
                        struct ray_hit h1;

                        if (!valid[i])
                                continue;
                        if (miss->fast && rh.hit.geomID[i] == RTC_INVALID_GEOMETRY_ID) {
                                /* what trace() would add, without it */
                                c->primary++;
                                a[i].samples++;
                                for (unsigned k = 0; k < 3; k++)
                                        a[i].acc[P_BEAUTY + k] += miss->rgb[k];
                                continue;
                        }
                        if (spp == 1) {
                                float jx, jy;

                                path_start(ctx, &p[i], bx + (i & 3), by + (i >> 2), s, &jx, &jy);
                        }
                        p[i].org[0] = rh.ray.org_x[i];
                        p[i].org[1] = rh.ray.org_y[i];
                        p[i].org[2] = rh.ray.org_z[i];
                        p[i].dir[0] = rh.ray.dir_x[i];
                        p[i].dir[1] = rh.ray.dir_y[i];
                        p[i].dir[2] = rh.ray.dir_z[i];
                        h1.t = rh.ray.tfar[i];
                        h1.ng[0] = rh.hit.Ng_x[i];
                        h1.ng[1] = rh.hit.Ng_y[i];
                        h1.ng[2] = rh.hit.Ng_z[i];
                        h1.u = rh.hit.u[i];
                        h1.v = rh.hit.v[i];
                        h1.geom = rh.hit.geomID[i];
                        h1.prim = rh.hit.primID[i];
                        path_finish(ctx, &p[i], &h1, &a[i], c);
                }
        }
        store_block(ctx, bx, by, valid, a, inv,
                    (size_t)ctx->img->width * ctx->img->height >= PATH_STREAM_MIN_PIXELS);
}

void render_tile_path(struct render_ctx *ctx, const struct tile_rect *t, struct render_counters *c)
{
        const uint32_t spp = ctx->plan.spp;
        double inv = 1.0 / spp;
        struct pixel_acc a[16];
        uint64_t samples = 0, nonfinite = 0;

        if (ctx->plan.packets && !ctx->plan.clip) {
                struct miss_sample miss;

                miss_sample_init(ctx, &miss);
                for (uint32_t by = t->y0; by < t->y1; by += 4) {
                        for (uint32_t bx = t->x0; bx < t->x1; bx += 4) {
                                for (unsigned i = 0; i < 16; i++)
                                        a[i].samples = a[i].nonfinite = 0;
                                render_block_path(ctx, t, bx, by, &miss, a, c);
                                for (unsigned i = 0; i < 16; i++) {
                                        samples += a[i].samples;
                                        nonfinite += a[i].nonfinite;
                                }
                        }
                }
                c->samples += samples;
                c->nonfinite += nonfinite;
                _mm_sfence(); /* the streamed beauty (store_block) before the tile is reported done */
                return;
        }
        a[0].samples = a[0].nonfinite = 0;
        for (uint32_t y = t->y0; y < t->y1; y++) {
                for (uint32_t x = t->x0; x < t->x1; x++) {
                        zero_doubles(a[0].acc, P_N);
                        for (uint32_t s = 0; s < spp; s++) {
                                struct path p;
                                float jx, jy;

                                path_start(ctx, &p, x, y, s, &jx, &jy);
                                camera_ray(&ctx->cam, (float)x + jx, (float)y + jy, p.org, p.dir);
                                path_finish(ctx, &p, NULL, &a[0], c);
                        }
                        store_pixel(ctx, x, y, a[0].acc, inv);
                }
        }
        c->samples += a[0].samples;
        c->nonfinite += a[0].nonfinite;
}
