/* Translucent surfaces (material opacity < 1): transmittance of shadow
 * rays, by re-launching the ray past each hit.
 *
 * A shadow ray that meets a surface of opacity a goes on with weight
 * 1 - a; an opaque surface (a = 1) blocks it. Each step is a closest-hit
 * query (rtcIntersect) from the same origin with tnear moved just past
 * the last hit, so the surfaces are met front to back, each exactly once,
 * and the product of the (1 - a) is formed in that order: the same bits
 * whatever the BVH's traversal order, the packet's other lanes or the
 * thread count. (An occlusion filter function sees the hits in traversal
 * order and, on a spatial-split BVH, may see one twice; it also needs a
 * scene flag on every scene, opaque ones included. docs/render.md,
 * "Opacity", has the measurement that decided it.)
 *
 * Only renders with a translucent material get here: the opaque path
 * keeps its single rtcOccluded query. */
#include "render_priv.h"

/* Past a hit at t: the scene's offset scale (render_priv.h ray_eps), so
 * the same surface (or its neighbour across an edge the ray grazes) is
 * not met twice. */
static inline float past(const struct render_ctx *ctx, float t)
{
        return t + ctx->scene->ray_eps;
}

float opacity_transmit1(const struct render_ctx *ctx, struct RTCIntersectContext *ic, const float o[3],
                        const float d[3], float tfar, struct render_counters *c)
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
                rh.ray.id = 0;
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

void opacity_transmit16(const struct render_ctx *ctx, const int valid[16], const struct RTCRay16 *r,
                        struct RTCIntersectContext *ic, float T[16], struct render_counters *c)
{
        int act[16] __attribute__((aligned(64)));
        float tnear[16];
        struct clip_ray cr[16];
        unsigned n = 0, skipped[16] = { 0 };

        for (unsigned i = 0; i < 16; i++) {
                act[i] = valid[i] ? -1 : 0;
                T[i] = 1.0f;
                tnear[i] = 0.0f;
                n += act[i] != 0;
                if (ctx->plan.clip && act[i]) {
                        const float o[3] = { r->org_x[i], r->org_y[i], r->org_z[i] };
                        const float d[3] = { r->dir_x[i], r->dir_y[i], r->dir_z[i] };

                        clip_ray_init(&ctx->clip, o, d, &cr[i]);
                }
        }
        for (uint32_t layers = 0; n; layers++) {
                struct RTCRayHit16 rh __attribute__((aligned(64)));

                for (unsigned i = 0; i < 16; i++) {
                        rh.ray.org_x[i] = r->org_x[i];
                        rh.ray.org_y[i] = r->org_y[i];
                        rh.ray.org_z[i] = r->org_z[i];
                        rh.ray.dir_x[i] = r->dir_x[i];
                        rh.ray.dir_y[i] = r->dir_y[i];
                        rh.ray.dir_z[i] = r->dir_z[i];
                        rh.ray.tnear[i] = tnear[i];
                        rh.ray.tfar[i] = r->tfar[i];
                        rh.ray.time[i] = 0.0f;
                        rh.ray.mask[i] = 0xffffffffu;
                        rh.ray.id[i] = i;
                        rh.ray.flags[i] = 0;
                        rh.hit.geomID[i] = RTC_INVALID_GEOMETRY_ID;
                        rh.hit.instID[0][i] = RTC_INVALID_GEOMETRY_ID;
                }
                if (layers)
                        c->shadow += n;
                rtcIntersect16(act, ctx->scene->rtc, ic, &rh);
                n = 0;
                for (unsigned i = 0; i < 16; i++) {
                        uint32_t m;
                        float a;

                        if (!act[i])
                                continue;
                        act[i] = 0;
                        if (rh.hit.geomID[i] == RTC_INVALID_GEOMETRY_ID)
                                continue;
                        m = ctx->scene->geoms[rh.hit.geomID[i]].material;
                        if (ctx->plan.clip && !clip_hit_kept(&ctx->clip, false, &cr[i], m, rh.ray.tfar[i])) {
                                /* cut away: skipped, not a layer (render_clip.h) */
                                tnear[i] = clip_relaunch_tnear(rh.ray.tfar[i]);
                                if (tnear[i] < r->tfar[i] && ++skipped[i] < CLIP_RELAUNCH_MAX) {
                                        act[i] = -1;
                                        n++;
                                }
                                continue;
                        }
                        a = ctx->opacity[m];
                        if (a < 1.0f && layers >= ctx->plan.max_layers) {
                                c->truncated++;
                                a = 1.0f;
                        }
                        T[i] = a >= 1.0f ? 0.0f : T[i] * (1.0f - a);
                        tnear[i] = past(ctx, rh.ray.tfar[i]);
                        if (T[i] > 0.0f && tnear[i] < r->tfar[i]) {
                                act[i] = -1;
                                n++;
                        }
                }
        }
}
