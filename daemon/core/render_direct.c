/* The `direct` integrator: the classic lighting model render,
 *
 *   L = ambient * kd + sum over lights of  Li * (kd * diffuse + ks * specular)
 *
 * with diffuse/specular the BRDF core's fcos factors and Li the light's
 * incident radiance (divided by its pdf for area and environment lights),
 * zero where a shadow ray is blocked.
 *
 * Pixels go in 4x4 blocks of 16 lanes: primary rays as one rtcIntersect16
 * packet (coherent, the benchmark's hot path), shadow rays of a light as
 * one rtcOccluded16, and the BRDF for all lanes of one material in one
 * batched kernel call. */
#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <xmmintrin.h>

#include "render_priv.h"

#define LANES 16
_Static_assert(LANES <= SKIP_RAYS, "one skip entry per shadow ray of a block");

/* Accumulated channels of one lane: beauty RGBA, diffuse, specular,
 * albedo, normal, depth. */
enum { ACC_BEAUTY = 0, ACC_DIFFUSE = 4, ACC_SPECULAR = 7, ACC_ALBEDO = 10, ACC_NORMAL = 13,
       ACC_DEPTH = 16, ACC_N = 17 };

struct block {
        int valid[LANES] __attribute__((aligned(64)));
        uint32_t px[LANES], py[LANES];
        struct rng rng[LANES];
        float org[3][LANES], dir[3][LANES];
        float t[LANES], ng[3][LANES], u[LANES], v[LANES];
        unsigned geom[LANES], prim[LANES];
        struct hit_point hit[LANES];
        bool has_hit[LANES];
        unsigned nacc;            /* channels in use: ACC_ALBEDO without AOVs, else ACC_N */
        bool need_rng;            /* jittered samples or area/environment lights */
        float cur[LANES][ACC_N];  /* this sample */
        double acc[LANES][ACC_N]; /* sum over samples (spp > 1) */
};

/* Per-light scratch in SoA for the batched BRDF call. */
struct light_lanes {
        bool lit[LANES];
        float wi[LANES][3];
        float li[LANES][3];
        float dist[LANES];
};

/* Pinhole rays of a block, four lanes per SSE operation: the same
 * operations in the same order as camera_ray() (so the same bits), without
 * a scalar sqrt and division per ray. */
static void pinhole_rays_sse(const struct camera *c, const float fx[LANES], const float fy[LANES], struct block *b)
{
        const __m128 hw = _mm_set1_ps(c->half_w), hh = _mm_set1_ps(c->half_h), one = _mm_set1_ps(1.0f);
        const __m128 two = _mm_set1_ps(2.0f), iw = _mm_set1_ps(c->inv_w), ih = _mm_set1_ps(c->inv_h);

        for (unsigned i = 0; i < LANES; i += 4) {
                __m128 sx = _mm_mul_ps(_mm_sub_ps(_mm_mul_ps(_mm_mul_ps(two, _mm_loadu_ps(fx + i)), iw), one), hw);
                __m128 sy = _mm_mul_ps(_mm_sub_ps(one, _mm_mul_ps(_mm_mul_ps(two, _mm_loadu_ps(fy + i)), ih)), hh);
                __m128 d[3], len2 = _mm_setzero_ps(), inv;

                for (unsigned k = 0; k < 3; k++) {
                        d[k] = _mm_add_ps(_mm_add_ps(_mm_set1_ps(c->forward[k]), _mm_mul_ps(sx, _mm_set1_ps(c->right[k]))),
                                          _mm_mul_ps(sy, _mm_set1_ps(c->up[k])));
                        len2 = _mm_add_ps(len2, _mm_mul_ps(d[k], d[k]));
                }
                inv = _mm_div_ps(one, _mm_sqrt_ps(len2));
                for (unsigned k = 0; k < 3; k++) {
                        _mm_storeu_ps(&b->org[k][i], _mm_set1_ps(c->eye[k]));
                        _mm_storeu_ps(&b->dir[k][i], _mm_mul_ps(d[k], inv));
                }
        }
}

static void camera_rays(const struct render_ctx *ctx, struct block *b, uint32_t s)
{
        bool center = ctx->plan.spp == 1;
        float fx[LANES], fy[LANES];

        for (unsigned i = 0; i < LANES; i++) {
                float jx = 0.5f, jy = 0.5f;

                if (b->valid[i] && b->need_rng)
                        b->rng[i] = rng_for(ctx->req->seed, (uint64_t)b->py[i] * ctx->plan.full_width + b->px[i], s);
                if (b->valid[i] && !center) {
                        jx = rng_next(&b->rng[i]);
                        jy = rng_next(&b->rng[i]);
                }
                fx[i] = (float)b->px[i] + jx;
                fy[i] = (float)b->py[i] + jy;
        }
        if (ctx->cam.projection == CAMERA_PINHOLE) {
                pinhole_rays_sse(&ctx->cam, fx, fy, b);
                return;
        }
        for (unsigned i = 0; i < LANES; i++) {
                float o[3], d[3];

                camera_ray(&ctx->cam, fx[i], fy[i], o, d);
                for (unsigned k = 0; k < 3; k++) {
                        b->org[k][i] = o[k];
                        b->dir[k][i] = d[k];
                }
        }
}

static void intersect_packet(const struct render_ctx *ctx, struct block *b)
{
        struct RTCRayHit16 rh __attribute__((aligned(64)));
        struct RTCIntersectContext ic;

        rtcInitIntersectContext(&ic);
        ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
        for (unsigned i = 0; i < LANES; i++) {
                rh.ray.org_x[i] = b->org[0][i];
                rh.ray.org_y[i] = b->org[1][i];
                rh.ray.org_z[i] = b->org[2][i];
                rh.ray.dir_x[i] = b->dir[0][i];
                rh.ray.dir_y[i] = b->dir[1][i];
                rh.ray.dir_z[i] = b->dir[2][i];
                rh.ray.tnear[i] = 0.0f;
                rh.ray.tfar[i] = INFINITY;
                rh.ray.time[i] = 0.0f;
                rh.ray.mask[i] = 0xffffffffu;
                rh.ray.id[i] = i;
                rh.ray.flags[i] = 0;
                rh.hit.geomID[i] = RTC_INVALID_GEOMETRY_ID;
                rh.hit.instID[0][i] = RTC_INVALID_GEOMETRY_ID;
        }
        rtcIntersect16(b->valid, ctx->scene->rtc, &ic, &rh);
        for (unsigned i = 0; i < LANES; i++) {
                b->has_hit[i] = b->valid[i] && rh.hit.geomID[i] != RTC_INVALID_GEOMETRY_ID;
                b->t[i] = rh.ray.tfar[i];
                b->ng[0][i] = rh.hit.Ng_x[i];
                b->ng[1][i] = rh.hit.Ng_y[i];
                b->ng[2][i] = rh.hit.Ng_z[i];
                b->u[i] = rh.hit.u[i];
                b->v[i] = rh.hit.v[i];
                b->geom[i] = rh.hit.geomID[i];
                b->prim[i] = rh.hit.primID[i];
        }
}

static void intersect_single(const struct render_ctx *ctx, struct block *b)
{
        struct RTCIntersectContext ic;

        rtcInitIntersectContext(&ic);
        for (unsigned i = 0; i < LANES; i++) {
                struct RTCRayHit rh;

                b->has_hit[i] = false;
                if (!b->valid[i])
                        continue;
                rh.ray.org_x = b->org[0][i];
                rh.ray.org_y = b->org[1][i];
                rh.ray.org_z = b->org[2][i];
                rh.ray.dir_x = b->dir[0][i];
                rh.ray.dir_y = b->dir[1][i];
                rh.ray.dir_z = b->dir[2][i];
                rh.ray.tnear = 0.0f;
                rh.ray.tfar = INFINITY;
                rh.ray.time = 0.0f;
                rh.ray.mask = 0xffffffffu;
                rh.ray.id = i;
                rh.ray.flags = 0;
                rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
                rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
                rtcIntersect1(ctx->scene->rtc, &ic, &rh);
                b->has_hit[i] = rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
                b->t[i] = rh.ray.tfar;
                b->ng[0][i] = rh.hit.Ng_x;
                b->ng[1][i] = rh.hit.Ng_y;
                b->ng[2][i] = rh.hit.Ng_z;
                b->u[i] = rh.hit.u;
                b->v[i] = rh.hit.v;
                b->geom[i] = rh.hit.geomID;
                b->prim[i] = rh.hit.primID;
        }
}

static void make_hits(const struct render_ctx *ctx, struct block *b)
{
        for (unsigned i = 0; i < LANES; i++) {
                float o[3], d[3], ng[3];

                if (!b->has_hit[i])
                        continue;
                for (unsigned k = 0; k < 3; k++) {
                        o[k] = b->org[k][i];
                        d[k] = b->dir[k][i];
                        ng[k] = b->ng[k][i];
                }
                hit_point_make(ctx->scene, o, d, b->t[i], ng, b->geom[i], b->prim[i], b->u[i], b->v[i],
                               &b->hit[i]);
        }
}

/* Shadow rays of one light for the lit lanes; clears lit where blocked. */
static void shadow_rays(const struct render_ctx *ctx, const struct block *b, struct light_lanes *ll,
                        struct render_counters *c)
{
        const struct scene *s = ctx->scene;
        struct RTCRay16 r __attribute__((aligned(64)));
        int valid[LANES] __attribute__((aligned(64)));
        struct skip_context sc;
        unsigned n = 0;

        skip_context_init(&sc, ctx->plan.smooth_normals);
        for (unsigned i = 0; i < LANES; i++) {
                float o[3];

                valid[i] = ll->lit[i] ? -1 : 0;
                if (!ll->lit[i])
                        continue;
                /* Scenes without smooth meshes keep the plain offset, no
                 * per-lane smooth checks. */
                if (ctx->plan.smooth_normals) {
                        offset_origin(s, &b->hit[i], ll->wi[i], o);
                        skip_context_set(&sc, i, &b->hit[i], ll->wi[i]);
                        r.tfar[i] = shadow_tfar(&b->hit[i], o, ll->wi[i], ll->dist[i]);
                } else {
                        offset_origin_flat(s, &b->hit[i], ll->wi[i], o);
                        r.tfar[i] = shadow_tfar_flat(ll->dist[i]);
                }
                r.org_x[i] = o[0];
                r.org_y[i] = o[1];
                r.org_z[i] = o[2];
                r.dir_x[i] = ll->wi[i][0];
                r.dir_y[i] = ll->wi[i][1];
                r.dir_z[i] = ll->wi[i][2];
                r.tnear[i] = 0.0f;
                r.time[i] = 0.0f;
                r.mask[i] = 0xffffffffu;
                r.id[i] = i;
                r.flags[i] = 0;
                n++;
        }
        if (n == 0)
                return;
        c->shadow += n;
        if (ctx->plan.packets) {
                rtcOccluded16(valid, s->rtc, &sc.ic, &r);
        } else {
                for (unsigned i = 0; i < LANES; i++) {
                        struct RTCRay r1;

                        if (!valid[i])
                                continue;
                        r1.org_x = r.org_x[i];
                        r1.org_y = r.org_y[i];
                        r1.org_z = r.org_z[i];
                        r1.dir_x = r.dir_x[i];
                        r1.dir_y = r.dir_y[i];
                        r1.dir_z = r.dir_z[i];
                        r1.tnear = 0.0f;
                        r1.tfar = r.tfar[i];
                        r1.time = 0.0f;
                        r1.mask = 0xffffffffu;
                        r1.id = i;
                        r1.flags = 0;
                        rtcOccluded1(s->rtc, &sc.ic, &r1);
                        r.tfar[i] = r1.tfar;
                }
        }
        for (unsigned i = 0; i < LANES; i++) {
                /* Embree sets tfar to -inf for occluded rays. */
                if (valid[i] && r.tfar[i] < 0.0f)
                        ll->lit[i] = false;
        }
}

static void sample_light(const struct render_ctx *ctx, uint32_t li, struct block *b, struct light_lanes *ll)
{
        const struct light *l = &ctx->lights[li];

        for (unsigned i = 0; i < LANES; i++) {
                struct light_sample ls;
                float u1 = 0.5f, u2 = 0.5f;

                ll->lit[i] = false;
                if (!b->has_hit[i])
                        continue;
                if (!ctx->plan.lights[li].delta) {
                        u1 = rng_next(&b->rng[i]);
                        u2 = rng_next(&b->rng[i]);
                }
                if (!light_sample(l, b->hit[i].P, b->hit[i].N, u1, u2, &ls))
                        continue;
                /* Below the shading horizon fcos is 0: skip it (and its shadow ray). */
                if (!(dot3f(ls.wi, b->hit[i].N) > 0.0f) || !(ls.li[0] > 0 || ls.li[1] > 0 || ls.li[2] > 0))
                        continue;
                ll->lit[i] = true;
                memcpy(ll->wi[i], ls.wi, sizeof(ls.wi));
                memcpy(ll->li[i], ls.li, sizeof(ls.li));
                ll->dist[i] = ls.dist;
        }
}

/* One batched BRDF call per material present among the lit lanes. */
static void shade_light(const struct render_ctx *ctx, struct block *b, const struct light_lanes *ll)
{
        uint32_t done = 0;

        for (unsigned i = 0; i < LANES; i++) {
                float nb[3][LANES], vb[3][LANES], lb[3][LANES], fd[LANES], fs[LANES];
                const float *N[3] = { nb[0], nb[1], nb[2] }, *V[3] = { vb[0], vb[1], vb[2] };
                const float *L[3] = { lb[0], lb[1], lb[2] };
                unsigned idx[LANES], n = 0;
                uint32_t m;
                const struct brdf_material *bm;

                if (!ll->lit[i] || (done & (1u << i)))
                        continue;
                m = b->hit[i].material;
                for (unsigned j = i; j < LANES; j++) {
                        if (!ll->lit[j] || b->hit[j].material != m)
                                continue;
                        done |= 1u << j;
                        for (unsigned k = 0; k < 3; k++) {
                                nb[k][n] = b->hit[j].N[k];
                                vb[k][n] = -b->dir[k][j];
                                lb[k][n] = ll->wi[j][k];
                        }
                        idx[n++] = j;
                }
                bm = &ctx->mats[m];
                brdf_eval_cos_batch(bm, n, N, V, L, fd, fs);
                for (unsigned q = 0; q < n; q++) {
                        float *acc = b->cur[idx[q]];
                        const float *li = ll->li[idx[q]];

                        for (unsigned k = 0; k < 3; k++) {
                                float d = bm->p.kd[k] * fd[q] * li[k];
                                float s = bm->has_specular ? bm->p.ks[k] * fs[q] * li[k] : 0.0f;

                                acc[ACC_DIFFUSE + k] += d;
                                acc[ACC_SPECULAR + k] += s;
                        }
                }
        }
}

/* Checks this sample of every lane and, with several samples, adds it to
 * the sums. Non-finite samples (a NaN from degenerate input) are counted
 * and dropped, never stored. */
static void finish_sample(const struct render_ctx *ctx, struct block *b, struct render_counters *c)
{
        for (unsigned i = 0; i < LANES; i++) {
                float z = 0.0f;

                if (!b->valid[i])
                        continue;
                c->samples++;
                /* x - x is 0 for finite x and NaN for NaN/Inf: one
                 * branch-free pass instead of isfinite() per channel. */
                for (unsigned k = 0; k < b->nacc; k++)
                        z += b->cur[i][k] - b->cur[i][k];
                if (z != 0.0f) {
                        c->nonfinite++;
                        memset(b->cur[i], 0, sizeof(b->cur[i]));
                }
                if (ctx->plan.spp == 1)
                        continue; /* stored straight from cur */
                for (unsigned k = 0; k < b->nacc; k++)
                        b->acc[i][k] += b->cur[i][k];
        }
}

/* Geometry-only terms of a lane: alpha, depth, normal, ambient, albedo;
 * a miss sees the environment. */
static void shade_surface(const struct render_ctx *ctx, struct block *b, unsigned i)
{
        const struct render_plan *p = &ctx->plan;
        float *cur = b->cur[i];

        if (!b->has_hit[i]) {
                for (unsigned k = 0; k < 3; k++)
                        cur[ACC_BEAUTY + k] = ctx->env[k];
                return;
        }
        cur[ACC_BEAUTY + 3] = 1.0f;
        if (p->ambient) {
                for (unsigned k = 0; k < 3; k++)
                        cur[ACC_BEAUTY + k] = ctx->req->ambient[k] * ctx->mats[b->hit[i].material].p.kd[k];
        }
        if (b->nacc == ACC_ALBEDO)
                return;
        cur[ACC_DEPTH] = b->t[i];
        for (unsigned k = 0; k < 3; k++)
                cur[ACC_NORMAL + k] = b->hit[i].N[k];
        if (p->layers & IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)) {
                float a[3], cos_o = 0.0f;

                for (unsigned k = 0; k < 3; k++)
                        cos_o -= b->hit[i].N[k] * b->dir[k][i];
                render_albedo_lookup(ctx, b->hit[i].material, cos_o, a);
                for (unsigned k = 0; k < 3; k++)
                        cur[ACC_ALBEDO + k] = a[k];
        }
}

static void shade_sample(const struct render_ctx *ctx, struct block *b, struct render_counters *c)
{
        const struct render_plan *p = &ctx->plan;

        for (unsigned i = 0; i < LANES; i++) {
                memset(b->cur[i], 0, b->nacc * sizeof(float));
                if (b->valid[i])
                        shade_surface(ctx, b, i);
        }
        for (uint32_t l = 0; l < p->light_count; l++) {
                struct light_lanes ll;

                sample_light(ctx, l, b, &ll);
                if (p->lights[l].shadow_rays)
                        shadow_rays(ctx, b, &ll, c);
                shade_light(ctx, b, &ll);
        }
        for (unsigned i = 0; i < LANES; i++) {
                for (unsigned k = 0; k < 3; k++)
                        b->cur[i][ACC_BEAUTY + k] += b->cur[i][ACC_DIFFUSE + k] + b->cur[i][ACC_SPECULAR + k];
        }
        finish_sample(ctx, b, c);
}

/* Writes the block's pixels: straight from the sample with spp 1, else
 * the mean. Layer pointers are computed once per row of the block. */
static void store_block(const struct render_ctx *ctx, const struct block *b)
{
        struct image *img = ctx->img;
        double inv = 1.0 / ctx->plan.spp;
        static const unsigned base[IMAGE_LAYER_COUNT] = {
                ACC_BEAUTY, ACC_DIFFUSE, ACC_SPECULAR, ACC_ALBEDO, ACC_NORMAL, ACC_DEPTH,
        };
        static const unsigned nch[IMAGE_LAYER_COUNT] = { 4, 3, 3, 3, 3, 1 };

        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                float *layer = img->layers[l];

                if (!layer)
                        continue;
                for (unsigned i = 0; i < LANES; i++) {
                        float *px;

                        if (!b->valid[i])
                                continue;
                        px = layer + ((size_t)(b->py[i] - img->y0) * img->width + (b->px[i] - img->x0)) * nch[l];
                        if (ctx->plan.spp == 1) {
                                for (unsigned k = 0; k < nch[l]; k++)
                                        px[k] = b->cur[i][base[l] + k];
                                continue;
                        }
                        for (unsigned k = 0; k < nch[l]; k++)
                                px[k] = (float)(b->acc[i][base[l] + k] * inv);
                }
        }
}

void render_tile_direct(struct render_ctx *ctx, const struct tile_rect *t, struct render_counters *c)
{
        struct block *b = aligned_alloc(64, (sizeof(*b) + 63) / 64 * 64);

        if (!b) {
                atomic_store(&ctx->stop, -ENOMEM);
                return;
        }
        b->nacc = ctx->plan.layers & (IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO) | IMAGE_LAYER_BIT(IMAGE_LAYER_NORMAL) |
                                      IMAGE_LAYER_BIT(IMAGE_LAYER_DEPTH)) ? ACC_N : ACC_ALBEDO;
        b->need_rng = ctx->plan.spp > 1;
        for (uint32_t l = 0; l < ctx->plan.light_count; l++)
                b->need_rng = b->need_rng || !ctx->plan.lights[l].delta;
        for (uint32_t by = t->y0; by < t->y1; by += 4) {
                for (uint32_t bx = t->x0; bx < t->x1; bx += 4) {
                        if (ctx->plan.spp > 1)
                                memset(b->acc, 0, sizeof(b->acc));
                        for (unsigned i = 0; i < LANES; i++) {
                                b->px[i] = bx + (i & 3);
                                b->py[i] = by + (i >> 2);
                                b->valid[i] = b->px[i] < t->x1 && b->py[i] < t->y1 ? -1 : 0;
                        }
                        for (uint32_t s = 0; s < ctx->plan.spp; s++) {
                                camera_rays(ctx, b, s);
                                if (ctx->plan.packets)
                                        intersect_packet(ctx, b);
                                else
                                        intersect_single(ctx, b);
                                for (unsigned i = 0; i < LANES; i++)
                                        c->primary += b->valid[i] != 0;
                                make_hits(ctx, b);
                                shade_sample(ctx, b, c);
                        }
                        store_block(ctx, b);
                }
        }
        free(b);
}
