/* Clip planes, clip box and caps: validation and the compiled half-spaces
 * (render_clip.h says how the integrators use them). */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <emmintrin.h>
#include <immintrin.h>
#include <xmmintrin.h>

#include "render_priv.h"

static bool finite3(const float v[3])
{
        return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]);
}

/* Material bits -> mask bit `bit` in every named slot; errors name a slot
 * the request has no material for, or an empty list. */
static int clip_materials(struct render_ctx *ctx, const uint64_t words[RENDER_MATERIAL_WORDS], unsigned first,
                          unsigned count, const char *what, struct core_error *err)
{
        uint32_t n = ctx->req->material_count;
        bool any = false;

        for (uint32_t m = 0; m < RENDER_MAX_MATERIALS; m++) {
                if (!(words[m / 64] >> (m % 64) & 1u))
                        continue;
                if (m >= n)
                        return core_error_set(err, -EINVAL, "%s.materials: slot %u but %u materials", what, m, n);
                any = true;
                for (unsigned i = first; i < first + count; i++)
                        ctx->clip.mask[m] |= (uint16_t)(1u << i);
        }
        if (!any)
                return core_error_set(err, -EINVAL, "%s.materials: names no material", what);
        return 0;
}

static int clip_planes(struct render_ctx *ctx, struct core_error *err)
{
        const struct render_request *r = ctx->req;
        struct clip_set *c = &ctx->clip;
        uint32_t max = r->limits.max_clip_planes < RENDER_MAX_CLIP_PLANES ? r->limits.max_clip_planes
                                                                         : RENDER_MAX_CLIP_PLANES;

        if (r->clip_plane_count > max)
                return core_error_set(err, -E2BIG, "clip_planes: %u exceed max_clip_planes %u", r->clip_plane_count,
                                      max);
        if (r->clip_plane_count && !r->clip_planes)
                return core_error_set(err, -EINVAL, "clip_planes: NULL with clip_plane_count %u",
                                      r->clip_plane_count);
        for (uint32_t i = 0; i < r->clip_plane_count; i++) {
                const struct render_clip_plane *p = &r->clip_planes[i];
                double len2 = 0.0, len;
                char what[32];
                int ret;

                snprintf(what, sizeof(what), "clip_planes[%u]", i);
                if (!finite3(p->point))
                        return core_error_set(err, -EINVAL, "%s.point: not finite", what);
                if (!finite3(p->normal))
                        return core_error_set(err, -EINVAL, "%s.normal: not finite", what);
                for (unsigned k = 0; k < 3; k++)
                        len2 += (double)p->normal[k] * p->normal[k];
                len = sqrt(len2);
                if (!(len > 0.0))
                        return core_error_set(err, -EINVAL, "%s.normal: zero length", what);
                c->d[c->count] = 0.0f;
                for (unsigned k = 0; k < 3; k++) {
                        c->n[c->count][k] = (float)(p->normal[k] / len);
                        c->d[c->count] += c->n[c->count][k] * p->point[k];
                }
                ret = clip_materials(ctx, p->materials, c->count, 1, what, err);
                if (ret < 0)
                        return ret;
                c->count++;
        }
        return 0;
}

/* The box as six half-spaces: x < min (normal -e_k, d = -min) and
 * x > max (normal +e_k, d = max) are cut away. */
static int clip_box(struct render_ctx *ctx, struct core_error *err)
{
        const struct render_clip_box *b = ctx->req->clip_box;
        struct clip_set *c = &ctx->clip;

        if (!b)
                return 0;
        if (!finite3(b->min))
                return core_error_set(err, -EINVAL, "clip_box.min: not finite");
        if (!finite3(b->max))
                return core_error_set(err, -EINVAL, "clip_box.max: not finite");
        for (unsigned k = 0; k < 3; k++) {
                if (b->min[k] > b->max[k])
                        return core_error_set(err, -EINVAL, "clip_box.min[%u]: %g > clip_box.max[%u] %g", k,
                                              (double)b->min[k], k, (double)b->max[k]);
        }
        for (unsigned k = 0; k < 3; k++) {
                memset(c->n[c->count], 0, sizeof(c->n[0]));
                c->n[c->count][k] = -1.0f;
                c->d[c->count] = -b->min[k];
                memset(c->n[c->count + 1], 0, sizeof(c->n[0]));
                c->n[c->count + 1][k] = 1.0f;
                c->d[c->count + 1] = b->max[k];
                c->count += 2;
        }
        return clip_materials(ctx, b->materials, c->count - 6, 6, "clip_box", err);
}

/* Cap material of slot m: the material's own model and normalization with
 * kd = cap colour and no specular lobe (a cut face is matte). */
static int cap_materials(struct render_ctx *ctx, struct core_error *err)
{
        const struct render_request *r = ctx->req;

        ctx->clip.cap_base = r->material_count;
        for (uint32_t m = 0; m < r->material_count; m++) {
                struct brdf_params bp = r->materials[m];

                for (unsigned k = 0; k < 3; k++) {
                        if (r->cap_colors) {
                                float v = r->cap_colors[3 * m + k];

                                if (!(v >= 0.0f && v <= 1.0f))
                                        return core_error_set(err, -EINVAL,
                                                              "materials[%u].cap_color[%u]: must be in [0, 1], got %g",
                                                              m, k, (double)v);
                                bp.kd[k] = v;
                        }
                        bp.ks[k] = 0.0f;
                }
                if (brdf_material_init(&ctx->mats[r->material_count + m], &bp, err) < 0)
                        return core_error_prefix(err, "materials[%u].cap_color", m);
        }
        return 0;
}

int render_clip_plan(struct render_ctx *ctx, struct core_error *err)
{
        const struct render_request *r = ctx->req;
        struct render_plan *p = &ctx->plan;
        struct clip_set *c = &ctx->clip;
        bool first = true;
        int ret;

        memset(c, 0, sizeof(*c));
        if (!r->clip_plane_count && !r->clip_box)
                return 0;
        ret = clip_planes(ctx, err);
        if (ret == 0)
                ret = clip_box(ctx, err);
        if (ret == 0)
                ret = cap_materials(ctx, err);
        if (ret < 0)
                return ret;
        p->clip_planes = c->count;
        p->clip_uniform = true;
        for (uint32_t m = 0; m < r->material_count; m++) {
                if (!p->materials[m].used)
                        continue;
                p->clip = p->clip || c->mask[m] != 0;
                if (first)
                        c->uniform_mask = c->mask[m];
                p->clip_uniform = p->clip_uniform && c->mask[m] == c->uniform_mask;
                first = false;
        }
        if (!p->clip)
                p->clip_uniform = false;
        return 0;
}

/* Film coordinates (pixels of the full frame) of world point p, false
 * when it is not in front of a pinhole camera. */
static bool film_point(const struct camera *c, const double p[3], double *x, double *y)
{
        double v[3], z = 0, sx = 0, sy = 0;

        for (unsigned k = 0; k < 3; k++)
                v[k] = p[k] - c->eye[k];
        for (unsigned k = 0; k < 3; k++) {
                z += v[k] * c->forward[k];
                sx += v[k] * c->right[k];
                sy += v[k] * c->up[k];
        }
        if (c->projection != CAMERA_ORTHOGRAPHIC) {
                if (!(z > 1e-6 * sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])))
                        return false;
                sx /= z;
                sy /= z;
        }
        *x = (sx / c->half_w + 1.0) / (2.0 * c->inv_w);
        *y = (1.0 - sy / c->half_h) / (2.0 * c->inv_h);
        return isfinite(*x) && isfinite(*y);
}

/* Per-material sets on opaque direct renders with packets: the scene's
 * material sub-scenes for this request's clip masks (one per group of
 * material slots with the same mask), and the film rectangle of each
 * one's bounds
 * (the whole film when a corner is not in front of the camera), padded
 * by 2 pixels, so render_direct.c traces a block's rays in a sub-scene
 * only where its bounds can be seen. */
static int clip_subscenes(struct render_ctx *ctx, double budget_s, struct core_error *err)
{
        const struct scene_stats *st = &ctx->scene->stats;
        struct scene_subscenes *ss;
        int r;

        if (ctx->plan.integrator != RENDER_INTEGRATOR_DIRECT || !ctx->plan.packets || ctx->opacity)
                return 0;
        /* Their build (about one of the scene's BVH) cannot be cancelled
         * either: under a budget, as the variant's (render_clip_variant) */
        r = scene_material_subscenes(ctx->scene, ctx->clip.mask,
                                     !(budget_s > 0 && CLIP_VARIANT_BUILD_S_PER_PRIM * (double)(st->triangles + st->spheres) >
                                                           0.1 * budget_s),
                                     &ss, err);
        if (r < 0 || !ss)
                return r;
        for (uint32_t k = 0; k < ss->count; k++) {
                const struct scene_subscene *sb = &ss->s[k];
                double pad = 8.0 * ctx->scene->ray_eps, x0 = INFINITY, y0 = INFINITY, x1 = -INFINITY, y1 = -INFINITY;
                bool all = false;

                for (unsigned corner = 0; corner < 8 && !all; corner++) {
                        double p[3], x, y;

                        for (unsigned a = 0; a < 3; a++)
                                p[a] = corner >> a & 1u ? (double)sb->hi[a] + pad : (double)sb->lo[a] - pad;
                        if (!film_point(&ctx->cam, p, &x, &y)) {
                                all = true;
                                break;
                        }
                        x0 = fmin(x0, x);
                        y0 = fmin(y0, y);
                        x1 = fmax(x1, x);
                        y1 = fmax(y1, y);
                }
                if (all || !(x1 - x0 < 1e9 && y1 - y0 < 1e9)) {
                        x0 = y0 = -1e30;
                        x1 = y1 = 1e30;
                }
                {
                        double d2 = 0;

                        for (unsigned a = 0; a < 3; a++) {
                                double e = ctx->cam.eye[a], g = e < sb->lo[a] ? sb->lo[a] - e : e > sb->hi[a] ? e - sb->hi[a] : 0;

                                d2 += g * g;
                        }
                        /* a lower bound of any t in the bounds (unit camera
                         * directions; orthographic: 0) */
                        ctx->sub_dist[k] = ctx->cam.projection == CAMERA_ORTHOGRAPHIC ? 0.0f : (float)(0.999 * sqrt(d2));
                }
                ctx->sub_rect[k][0] = (float)(x0 - 2.0);
                ctx->sub_rect[k][1] = (float)(y0 - 2.0);
                ctx->sub_rect[k][2] = (float)(x1 + 2.0);
                ctx->sub_rect[k][3] = (float)(y1 + 2.0);
        }
        ctx->subs = ss;
        ctx->plan.clip_subscenes = ss->count;
        return 0;
}

int render_clip_variant(struct render_ctx *ctx, double budget_s, struct core_error *err)
{
        const struct clip_set *c = &ctx->clip;
        const struct scene_stats *st = &ctx->scene->stats;
        enum scene_variant_build mode = SCENE_VARIANT_LAZY;
        int r;

        if (!ctx->plan.clip || ctx->plan.clip_uniform)
                return 0;
        r = clip_subscenes(ctx, budget_s, err);
        if (r < 0)
                return r;
        /* Through at most CLIP_SUBS_ALONE sub-scenes a render costs less
         * than on a variant: none is built or used (render_clip.h). */
        if (ctx->subs && ctx->subs->count <= CLIP_SUBS_ALONE)
                return 0;
        /* The build cannot be cancelled and counts towards the budget:
         * only when it should take at most a tenth of it. */
        if (budget_s > 0 && CLIP_VARIANT_BUILD_S_PER_PRIM * (double)(st->triangles + st->spheres) > 0.1 * budget_s)
                mode = SCENE_VARIANT_CACHED;
        /* Through more sub-scenes a render costs a little more than on
         * a variant: built late (render_clip.h CLIP_VARIANT_SUBS_RENDER) */
        r = scene_clip_variant(ctx->scene, c->count, (const float(*)[3])c->n, c->d, c->mask, mode,
                               ctx->subs ? CLIP_VARIANT_SUBS_RENDER - 1 : 1, &ctx->variant, err);
        if (r < 0)
                return r;
        if (!ctx->variant)
                return 0;
        ctx->scene = ctx->variant;
        scene_subscenes_free(ctx->subs); /* the variant is traced as one scene */
        ctx->subs = NULL;
        ctx->plan.clip_subscenes = 0;
        ctx->plan.clip_variant = true;
        ctx->plan.clip_culled = ctx->variant->variant_culled;
        ctx->plan.clip_triangles = ctx->variant->variant_culled + ctx->variant->variant_kept;
        return 0;
}

bool clip_intersect1(const struct render_ctx *ctx, struct RTCIntersectContext *ic, struct RTCRayHit *rh,
                     struct clip_hit *ret_cap)
{
        const struct clip_set *c = &ctx->clip;
        bool uniform = ctx->plan.clip_uniform;
        const float o[3] = { rh->ray.org_x, rh->ray.org_y, rh->ray.org_z };
        const float w[3] = { rh->ray.dir_x, rh->ray.dir_y, rh->ray.dir_z };
        float tnear0 = rh->ray.tnear, tnear = tnear0, tfar = rh->ray.tfar, ng[3];
        struct clip_ray cr;
        uint32_t m;

        ret_cap->on = false;
        clip_ray_init(c, o, w, &cr);
        if (uniform && !clip_uniform_range(c, &cr, &tnear, &tfar))
                return false;
        for (unsigned it = 0;; it++) {
                if (it == CLIP_RELAUNCH_MAX || !(tnear <= tfar))
                        return false;
                rh->ray.tnear = tnear;
                rh->ray.tfar = tfar;
                rh->ray.flags = 0;
                rh->hit.geomID = RTC_INVALID_GEOMETRY_ID;
                rh->hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
                rtcIntersect1(ctx->scene->rtc, ic, rh);
                if (rh->hit.geomID == RTC_INVALID_GEOMETRY_ID)
                        return false;
                m = ctx->scene->geoms[rh->hit.geomID].material;
                if (clip_hit_kept(c, uniform, &cr, m, rh->ray.tfar))
                        break;
                tnear = clip_relaunch_tnear(rh->ray.tfar);
        }
        ng[0] = rh->hit.Ng_x;
        ng[1] = rh->hit.Ng_y;
        ng[2] = rh->hit.Ng_z;
        if (clip_cap(c, &cr, m, ng, w, tnear0, &ret_cap->t, ret_cap->n)) {
                ret_cap->on = true;
                ret_cap->material = c->cap_base + m;
                rh->ray.tfar = ret_cap->t;
                rh->hit.Ng_x = ret_cap->n[0];
                rh->hit.Ng_y = ret_cap->n[1];
                rh->hit.Ng_z = ret_cap->n[2];
        }
        return true;
}

bool clip_occluded1(const struct render_ctx *ctx, struct RTCIntersectContext *ic, const struct RTCRay *r)
{
        const struct clip_set *c = &ctx->clip;
        struct RTCRayHit rh;
        struct RTCRay r1 = *r;
        const float o[3] = { r->org_x, r->org_y, r->org_z }, w[3] = { r->dir_x, r->dir_y, r->dir_z };
        float tnear = r->tnear, tfar = r->tfar;
        struct clip_ray cr;

        clip_ray_init(c, o, w, &cr);
        if (ctx->plan.clip_uniform) {
                /* One convex kept region: occlusion inside its interval. */
                if (!clip_uniform_range(c, &cr, &tnear, &tfar))
                        return false;
                r1.tnear = tnear;
                r1.tfar = tfar;
                rtcOccluded1(ctx->scene->rtc, ic, &r1);
                return r1.tfar < 0.0f;
        }
        /* Per-material sets: the nearest hit decides, re-launched past
         * the ones that are cut away. */
        rh.ray = *r;
        for (unsigned it = 0; it < CLIP_RELAUNCH_MAX && tnear <= tfar; it++) {
                uint32_t m;

                rh.ray.tnear = tnear;
                rh.ray.tfar = tfar;
                rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
                rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
                rtcIntersect1(ctx->scene->rtc, ic, &rh);
                if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID)
                        return false;
                m = ctx->scene->geoms[rh.hit.geomID].material;
                if (clip_hit_kept(c, false, &cr, m, rh.ray.tfar))
                        return true;
                tnear = clip_relaunch_tnear(rh.ray.tfar);
        }
        return false;
}

/* render_clip.h clip_uniform_ranges16: for each lane what
 * clip_uniform_range(clip_ray_init(...)) gives, four
 * lanes per SSE operation, the same operations in the same order per
 * lane (s0 = n.o - d, dn = n.w, t = -s0 / dn; a ray parallel to a plane
 * on its removed side keeps nothing; _mm_min_ps / _mm_max_ps are the
 * scalar code's t < b ? t : b and t > a ? t : a), so the same bits.
 * Scalar, this set-up was about a tenth of a clipped frame's own code. */
unsigned clip_uniform_ranges16(const struct clip_set *cs, const float *const org[3], const float *const dir[3],
                               const float tnear[16], const int valid[16], int live[16], float tn[16], float tf[16])
{
        const __m128 inf = _mm_set1_ps(INFINITY), ninf = _mm_set1_ps(-INFINITY), zero = _mm_setzero_ps();
        const __m128 sign = _mm_set1_ps(-0.0f);
        unsigned n = 0;

        for (unsigned i = 0; i < 16; i += 4) {
                const __m128 o0 = _mm_loadu_ps(&org[0][i]), o1 = _mm_loadu_ps(&org[1][i]),
                             o2 = _mm_loadu_ps(&org[2][i]);
                const __m128 w0 = _mm_loadu_ps(&dir[0][i]), w1 = _mm_loadu_ps(&dir[1][i]),
                             w2 = _mm_loadu_ps(&dir[2][i]);
                __m128 lo = ninf, hi = inf, n0, n1;
                __m128i ok;

                for (unsigned p = 0, mask = cs->uniform_mask; mask; p++, mask >>= 1) {
                        __m128 s0, dn, par, t, pos;

                        if (!(mask & 1u))
                                continue;
                        s0 = _mm_sub_ps(_mm_add_ps(_mm_add_ps(_mm_mul_ps(_mm_set1_ps(cs->n[p][0]), o0),
                                                              _mm_mul_ps(_mm_set1_ps(cs->n[p][1]), o1)),
                                                   _mm_mul_ps(_mm_set1_ps(cs->n[p][2]), o2)),
                                        _mm_set1_ps(cs->d[p]));
                        dn = _mm_add_ps(_mm_add_ps(_mm_mul_ps(_mm_set1_ps(cs->n[p][0]), w0),
                                                   _mm_mul_ps(_mm_set1_ps(cs->n[p][1]), w1)),
                                        _mm_mul_ps(_mm_set1_ps(cs->n[p][2]), w2));
                        par = _mm_cmpeq_ps(dn, zero);
                        /* parallel on the removed side: hi = -inf */
                        hi = _mm_or_ps(_mm_andnot_ps(_mm_andnot_ps(_mm_cmple_ps(s0, zero), par), hi),
                                       _mm_and_ps(_mm_andnot_ps(_mm_cmple_ps(s0, zero), par), ninf));
                        t = _mm_div_ps(_mm_xor_ps(s0, sign), dn);
                        pos = _mm_andnot_ps(par, _mm_cmpgt_ps(dn, zero));
                        hi = _mm_or_ps(_mm_and_ps(pos, _mm_min_ps(t, hi)), _mm_andnot_ps(pos, hi));
                        n0 = _mm_andnot_ps(_mm_or_ps(par, _mm_cmpgt_ps(dn, zero)), _mm_castsi128_ps(_mm_set1_epi32(-1)));
                        lo = _mm_or_ps(_mm_and_ps(n0, _mm_max_ps(t, lo)), _mm_andnot_ps(n0, lo));
                }
                n0 = _mm_max_ps(lo, _mm_loadu_ps(&tnear[i])); /* lo > tnear ? lo : tnear */
                n1 = _mm_min_ps(hi, inf);                        /* hi < inf ? hi : inf */
                ok = _mm_and_si128(_mm_loadu_si128((const __m128i *)(const void *)&valid[i]),
                                   _mm_castps_si128(_mm_cmple_ps(n0, n1)));
                _mm_storeu_ps(&tn[i], n0);
                _mm_storeu_ps(&tf[i], n1);
                _mm_storeu_si128((__m128i *)(void *)&live[i], ok);
                n += (unsigned)(0x4332322132212110ull >> (4 * _mm_movemask_ps(_mm_castsi128_ps(ok))) & 0xf);
        }
        return n;
}

void clip_rays16(const struct clip_set *cs, const float *const org[3], const float *const dir[3],
                 float s0[CLIP_MAX][16], float dn[CLIP_MAX][16])
{
        for (unsigned i = 0; i < 16; i += 4) {
                const __m128 o0 = _mm_loadu_ps(&org[0][i]), o1 = _mm_loadu_ps(&org[1][i]),
                             o2 = _mm_loadu_ps(&org[2][i]);
                const __m128 w0 = _mm_loadu_ps(&dir[0][i]), w1 = _mm_loadu_ps(&dir[1][i]),
                             w2 = _mm_loadu_ps(&dir[2][i]);

                for (uint32_t p = 0; p < cs->count; p++) {
                        const __m128 n0 = _mm_set1_ps(cs->n[p][0]), n1 = _mm_set1_ps(cs->n[p][1]),
                                     n2 = _mm_set1_ps(cs->n[p][2]);

                        _mm_storeu_ps(&s0[p][i], _mm_sub_ps(_mm_add_ps(_mm_add_ps(_mm_mul_ps(n0, o0), _mm_mul_ps(n1, o1)),
                                                                       _mm_mul_ps(n2, o2)),
                                                            _mm_set1_ps(cs->d[p])));
                        _mm_storeu_ps(&dn[p][i],
                                      _mm_add_ps(_mm_add_ps(_mm_mul_ps(n0, w0), _mm_mul_ps(n1, w1)), _mm_mul_ps(n2, w2)));
                }
        }
}

/* render_clip.h clip_interval_wide, four lanes per SSE operation (its t
 * is always finite here: |dn| >= 2^-60 and |s0| below 2^26, since
 * coordinates are at most 1e7). */
float clip_wide_ranges16(const float s0[CLIP_MAX][16], const float dn[CLIP_MAX][16], uint16_t mask,
                         const float tnear[16], const int valid[16], float lo[16], float hi[16])
{
        const __m128 inf = _mm_set1_ps(INFINITY), ninf = _mm_set1_ps(-INFINITY), zero = _mm_setzero_ps();
        const __m128 sign = _mm_set1_ps(-0.0f), rel = _mm_set1_ps(0x1p-20f), abs_ = _mm_set1_ps(0x1p-80f);
        const __m128 tiny = _mm_set1_ps(0x1p-60f);
        __m128 kmin = inf;

        for (unsigned i = 0; i < 16; i += 4) {
                __m128 a = ninf, b = inf, ok;

                for (unsigned p = 0, m = mask; m; p++, m >>= 1) {
                        __m128 s, d, ad, t, w, up, down, par;

                        if (!(m & 1u))
                                continue;
                        s = _mm_loadu_ps(&s0[p][i]);
                        d = _mm_loadu_ps(&dn[p][i]);
                        ad = _mm_andnot_ps(sign, d);
                        /* parallel on the removed side: nothing kept */
                        par = _mm_and_ps(_mm_cmpeq_ps(d, zero), _mm_cmpnle_ps(s, zero));
                        b = _mm_or_ps(_mm_andnot_ps(par, b), _mm_and_ps(par, ninf));
                        t = _mm_div_ps(_mm_xor_ps(s, sign), d);
                        w = _mm_add_ps(_mm_mul_ps(_mm_andnot_ps(sign, t), rel), abs_);
                        up = _mm_and_ps(_mm_cmpge_ps(ad, tiny), _mm_cmpgt_ps(d, zero));
                        down = _mm_and_ps(_mm_cmpge_ps(ad, tiny), _mm_cmplt_ps(d, zero));
                        b = _mm_or_ps(_mm_andnot_ps(up, b), _mm_and_ps(up, _mm_min_ps(b, _mm_add_ps(t, w))));
                        a = _mm_or_ps(_mm_andnot_ps(down, a), _mm_and_ps(down, _mm_max_ps(a, _mm_sub_ps(t, w))));
                }
                a = _mm_max_ps(a, _mm_loadu_ps(&tnear[i]));
                ok = _mm_and_ps(_mm_castsi128_ps(_mm_loadu_si128((const __m128i *)(const void *)&valid[i])),
                                _mm_cmple_ps(a, b));
                _mm_storeu_ps(&lo[i], a);
                _mm_storeu_ps(&hi[i], b);
                kmin = _mm_min_ps(kmin, _mm_or_ps(_mm_and_ps(ok, a), _mm_andnot_ps(ok, inf)));
        }
        kmin = _mm_min_ps(kmin, _mm_shuffle_ps(kmin, kmin, _MM_SHUFFLE(1, 0, 3, 2)));
        kmin = _mm_min_ps(kmin, _mm_shuffle_ps(kmin, kmin, _MM_SHUFFLE(2, 3, 0, 1)));
        return _mm_cvtss_f32(kmin);
}

#ifdef CAMERA_HAVE_PACKET16
/* clip_rays16 and clip_wide_ranges16 sixteen lanes per AVX-512
 * operation: the same operations per lane (no contraction into FMA), so
 * the same bits. */
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
__attribute__((target("avx512f"))) void clip_rays16_avx512(const struct clip_set *cs, const float *const org[3],
                                                           const float *const dir[3], float s0[CLIP_MAX][16],
                                                           float dn[CLIP_MAX][16])
{
        const __m512 o0 = _mm512_loadu_ps(org[0]), o1 = _mm512_loadu_ps(org[1]), o2 = _mm512_loadu_ps(org[2]);
        const __m512 w0 = _mm512_loadu_ps(dir[0]), w1 = _mm512_loadu_ps(dir[1]), w2 = _mm512_loadu_ps(dir[2]);

        for (uint32_t p = 0; p < cs->count; p++) {
                const __m512 n0 = _mm512_set1_ps(cs->n[p][0]), n1 = _mm512_set1_ps(cs->n[p][1]),
                             n2 = _mm512_set1_ps(cs->n[p][2]);

                _mm512_storeu_ps(s0[p], _mm512_sub_ps(_mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(n0, o0), _mm512_mul_ps(n1, o1)),
                                                                    _mm512_mul_ps(n2, o2)),
                                                      _mm512_set1_ps(cs->d[p])));
                _mm512_storeu_ps(dn[p], _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(n0, w0), _mm512_mul_ps(n1, w1)),
                                                      _mm512_mul_ps(n2, w2)));
        }
}

__attribute__((target("avx512f"))) float clip_wide_ranges16_avx512(const float s0[CLIP_MAX][16],
                                                                   const float dn[CLIP_MAX][16], uint16_t mask,
                                                                   const float tnear[16], const int valid[16],
                                                                   float lo[16], float hi[16])
{
        const __m512 zero = _mm512_setzero_ps(), rel = _mm512_set1_ps(0x1p-20f), abs_ = _mm512_set1_ps(0x1p-80f);
        const __m512 tiny = _mm512_set1_ps(0x1p-60f);
        __m512 a = _mm512_set1_ps(-INFINITY), b = _mm512_set1_ps(INFINITY);
        __mmask16 ok;

        for (unsigned p = 0, m = mask; m; p++, m >>= 1) {
                __m512 sv, d, ad, t, w;
                __mmask16 big, par;

                if (!(m & 1u))
                        continue;
                sv = _mm512_loadu_ps(s0[p]);
                d = _mm512_loadu_ps(dn[p]);
                ad = _mm512_abs_ps(d);
                par = _mm512_cmp_ps_mask(d, zero, _CMP_EQ_OQ) & _mm512_cmp_ps_mask(sv, zero, _CMP_NLE_UQ);
                b = _mm512_mask_mov_ps(b, par, _mm512_set1_ps(-INFINITY));
                t = _mm512_div_ps(_mm512_sub_ps(zero, sv), d);
                w = _mm512_add_ps(_mm512_mul_ps(_mm512_abs_ps(t), rel), abs_);
                big = _mm512_cmp_ps_mask(ad, tiny, _CMP_GE_OQ);
                b = _mm512_mask_min_ps(b, big & _mm512_cmp_ps_mask(d, zero, _CMP_GT_OQ), b, _mm512_add_ps(t, w));
                a = _mm512_mask_max_ps(a, big & _mm512_cmp_ps_mask(d, zero, _CMP_LT_OQ), a, _mm512_sub_ps(t, w));
        }
        a = _mm512_max_ps(a, _mm512_loadu_ps(tnear));
        ok = _mm512_test_epi32_mask(_mm512_loadu_si512(valid), _mm512_loadu_si512(valid)) &
             _mm512_cmp_ps_mask(a, b, _CMP_LE_OQ);
        _mm512_storeu_ps(lo, a);
        _mm512_storeu_ps(hi, b);
        return _mm512_mask_reduce_min_ps(ok, a);
}
#pragma GCC pop_options
#endif
