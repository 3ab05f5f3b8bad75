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

        r.org_x = org[0];
        r.org_y = org[1];
        r.org_z = org[2];
        r.dir_x = dir[0];
        r.dir_y = dir[1];
        r.dir_z = dir[2];
        r.tnear = 0.0f;
        r.tfar = tfar;
        r.time = 0.0f;
        r.mask = 0xffffffffu;
        r.id = 0;
        r.flags = 0;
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
                                float T = opacity_transmit1(ctx, &sc.ic, o, ls.wi, tfar, c);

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

static void first_hit_layers(const struct render_ctx *ctx, struct path *p, const struct hit_point *h,
                             float t, const float V[3])
{
        p->out[P_BEAUTY + 3] = 1.0;
        p->out[P_DEPTH] = p->layers ? p->first_t : t;
        for (unsigned k = 0; k < 3; k++)
                p->out[P_NORMAL + k] = h->N[k];
        if (ctx->plan.layers & IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)) {
                float a[3];

                render_albedo_lookup(ctx, h->material, dot3f(h->N, V), a);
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

static void trace(const struct render_ctx *ctx, struct path *p, struct render_counters *c)
{
        const struct scene *s = ctx->scene;

        for (p->depth = 0;; p->depth += p->layers_step) {
                struct RTCRayHit rh;
                struct skip_context sc;
                struct hit_point h;
                struct clip_hit cap = { .on = false };
                float V[3], ng[3];
                bool hit;

                p->layers_step = 1;
                single_context(&sc, p->skip, p->skip_geom, p->skip_prim);
                hit = intersect(ctx, &sc, p->org, p->dir, p->tnear, &rh, &cap);

                if (p->depth == 0 && p->layers == 0)
                        c->primary++;
                else
                        c->secondary++;
                add_emission(ctx, p, hit ? rh.ray.tfar : INFINITY);
                if (hit && p->depth == 0 && p->layers == 0)
                        p->first_t = rh.ray.tfar; /* Z: the first surface, passed or not */
                /* (before max_depth: a ray that went through goes on, it is not a bounce) */
                if (hit && ctx->opacity && pass_through(ctx, p, rh.hit.geomID, rh.ray.tfar, c))
                        continue;
                /* At max_depth the last BRDF-sampled ray is still traced: the
                 * light it reaches is that strategy's share of the MIS
                 * estimate of the previous vertex (without it, lights seen
                 * through MIS would lose their BRDF-sampled part). */
                if (!hit || p->depth >= ctx->plan.max_depth)
                        return;
                ng[0] = rh.hit.Ng_x;
                ng[1] = rh.hit.Ng_y;
                ng[2] = rh.hit.Ng_z;
                hit_point_make(s, p->org, p->dir, rh.ray.tfar, ng, rh.hit.geomID, rh.hit.primID, rh.hit.u,
                               rh.hit.v, &h);
                if (cap.on)
                        clip_cap_point(&h, cap.material);
                for (unsigned k = 0; k < 3; k++)
                        V[k] = -p->dir[k];
                if (p->depth == 0)
                        first_hit_layers(ctx, p, &h, rh.ray.tfar, V);
                next_event(ctx, p, &h, &ctx->mats[h.material], V, c);
                if (p->depth + 1 >= ctx->plan.max_depth && !ctx->plan.mis_lights)
                        return; /* nothing a last ray could find */
                if (!bounce(ctx, p, &h, &ctx->mats[h.material], V))
                        return;
        }
}

void render_tile_path(struct render_ctx *ctx, const struct tile_rect *t, struct render_counters *c)
{
        struct image *img = ctx->img;
        static const unsigned base[IMAGE_LAYER_COUNT] = {
                P_BEAUTY, P_DIFFUSE, P_SPECULAR, P_ALBEDO, P_NORMAL, P_DEPTH,
        };
        double inv = 1.0 / ctx->plan.spp;

        for (uint32_t y = t->y0; y < t->y1; y++) {
                for (uint32_t x = t->x0; x < t->x1; x++) {
                        double acc[P_N] = { 0 };

                        for (uint32_t s = 0; s < ctx->plan.spp; s++) {
                                struct path p = { .thr = { 1.0f, 1.0f, 1.0f }, .first = BRDF_LOBE_DIFFUSE };
                                float jx = 0.5f, jy = 0.5f;
                                bool ok = true;

                                p.rng = rng_for(ctx->req->seed, (uint64_t)y * ctx->plan.full_width + x, s);
                                if (ctx->plan.spp > 1) {
                                        jx = rng_next(&p.rng);
                                        jy = rng_next(&p.rng);
                                }
                                camera_ray(&ctx->cam, (float)x + jx, (float)y + jy, p.org, p.dir);
                                trace(ctx, &p, c);
                                c->samples++;
                                for (unsigned k = 0; k < P_N; k++)
                                        ok = ok && isfinite(p.out[k]);
                                if (!ok) {
                                        c->nonfinite++;
                                        continue;
                                }
                                for (unsigned k = 0; k < P_N; k++)
                                        acc[k] += p.out[k];
                        }
                        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                                float *px = image_pixel(img, (enum image_layer)l, x - img->x0, y - img->y0);

                                if (!px)
                                        continue;
                                for (unsigned k = 0; k < image_layer_channels((enum image_layer)l); k++)
                                        px[k] = (float)(acc[base[l] + k] * inv);
                        }
                }
        }
}
