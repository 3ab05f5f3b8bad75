/* render-bench --section opacity: the two Embree mechanisms for
 * translucent surfaces, side by side on the same scene and rays (issue
 * 15.1 asks which is faster):
 *
 *  relaunch  closest-hit queries re-launched from the same origin with
 *            tnear just past each translucent hit (what the renderer does,
 *            render_opacity.c / render_direct.c);
 *  filter    one query per ray with an Embree context filter function:
 *            camera rays: rtcIntersect16 whose filter records every
 *            translucent hit and rejects it (opaque hits are accepted and
 *            shorten the ray), then the recorded hits in front of the final
 *            hit sorted by t and composited; shadow rays: rtcOccluded16
 *            whose filter multiplies the transmittance by (1 - a) and
 *            rejects translucent hits, an opaque one ends the ray.
 *
 * The filter needs RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION, so its scene
 * is a second Embree scene of the same geometry with that flag. Both
 * compute the transmittance left after the camera ray's translucent
 * layers and the shadow transmittance from the first hit towards the
 * light; the figures are checked to agree. Only Embree work is timed
 * (no shading), 4x4 blocks, one thread. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "camera.h"
#include "floor.h"
#include "scene_priv.h"

#define MAXH 64

struct filt_ctx {
        struct RTCIntersectContext ic; /* first member */
        const float *opacity;          /* by geomID */
        unsigned n[16];
        float t[16][MAXH], a[16][MAXH];
        float T[16];
};

static void intersect_filter(const struct RTCFilterFunctionNArguments *args)
{
        struct filt_ctx *fc = (struct filt_ctx *)(void *)args->context;
        const float *ray = (const float *)(const void *)args->ray;
        const unsigned *rayu = (const unsigned *)(const void *)args->ray;
        const unsigned *hit = (const unsigned *)(const void *)args->hit;
        unsigned N = args->N;

        for (unsigned i = 0; i < N; i++) {
                unsigned id;
                float a;

                if (args->valid[i] != -1)
                        continue;
                id = rayu[10 * N + i];
                a = fc->opacity[hit[6 * N + i]];
                if (a >= 1.0f)
                        continue; /* accepted: shortens the ray */
                if (fc->n[id] < MAXH) {
                        fc->t[id][fc->n[id]] = ray[8 * N + i]; /* tfar = the candidate's distance */
                        fc->a[id][fc->n[id]] = a;
                        fc->n[id]++;
                }
                args->valid[i] = 0;
        }
}

static void occluded_filter(const struct RTCFilterFunctionNArguments *args)
{
        struct filt_ctx *fc = (struct filt_ctx *)(void *)args->context;
        const unsigned *rayu = (const unsigned *)(const void *)args->ray;
        const unsigned *hit = (const unsigned *)(const void *)args->hit;
        unsigned N = args->N;

        for (unsigned i = 0; i < N; i++) {
                unsigned id;
                float a;

                if (args->valid[i] != -1)
                        continue;
                id = rayu[10 * N + i];
                a = fc->opacity[hit[6 * N + i]];
                if (a >= 1.0f) {
                        fc->T[id] = 0.0f;
                        continue; /* accepted: occluded */
                }
                fc->T[id] *= 1.0f - a;
                args->valid[i] = 0;
        }
}

static double now(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void fill16(struct RTCRayHit16 *rh, float o[3][16], float d[3][16], const float *tnear,
                   const float *tfar)
{
        for (unsigned i = 0; i < 16; i++) {
                rh->ray.org_x[i] = o[0][i];
                rh->ray.org_y[i] = o[1][i];
                rh->ray.org_z[i] = o[2][i];
                rh->ray.dir_x[i] = d[0][i];
                rh->ray.dir_y[i] = d[1][i];
                rh->ray.dir_z[i] = d[2][i];
                rh->ray.tnear[i] = tnear[i];
                rh->ray.tfar[i] = tfar[i];
                rh->ray.time[i] = 0;
                rh->ray.mask[i] = 0xffffffffu;
                rh->ray.id[i] = i;
                rh->ray.flags[i] = 0;
                rh->hit.geomID[i] = RTC_INVALID_GEOMETRY_ID;
                rh->hit.instID[0][i] = RTC_INVALID_GEOMETRY_ID;
        }
}

/* One block, relaunch: camera transmittance Tc (to the first opaque hit or
 * the background), first-hit point P, shadow transmittance Ts. */
static unsigned block_relaunch(RTCScene sc, const float *op, float eps, const int valid0[16], float o[3][16],
                               float d[3][16], const float L[3], float Tc[16], float Ts[16])
{
        int act[16] __attribute__((aligned(64)));
        float tnear[16], tfar[16], P[3][16], pd[3][16], first[16];
        unsigned queries = 0, n = 0;
        struct RTCIntersectContext ic;

        rtcInitIntersectContext(&ic);
        for (unsigned i = 0; i < 16; i++) {
                act[i] = valid0[i];
                tnear[i] = 0;
                tfar[i] = INFINITY;
                Tc[i] = 1;
                Ts[i] = 0;
                first[i] = -1;
                n += act[i] != 0;
        }
        while (n) {
                struct RTCRayHit16 rh __attribute__((aligned(64)));

                fill16(&rh, o, d, tnear, tfar);
                rtcIntersect16(act, sc, &ic, &rh);
                queries++;
                n = 0;
                for (unsigned i = 0; i < 16; i++) {
                        float a;

                        if (!act[i])
                                continue;
                        act[i] = 0;
                        if (rh.hit.geomID[i] == RTC_INVALID_GEOMETRY_ID)
                                continue;
                        if (first[i] < 0)
                                first[i] = rh.ray.tfar[i];
                        a = op[rh.hit.geomID[i]];
                        Tc[i] = a >= 1 ? 0 : Tc[i] * (1 - a);
                        if (a < 1 && Tc[i] > 0) {
                                tnear[i] = rh.ray.tfar[i] + eps;
                                act[i] = -1;
                                n++;
                        }
                }
        }
        /* shadow rays from the first hit, towards L */
        for (unsigned i = 0; i < 16; i++) {
                act[i] = first[i] >= 0 ? -1 : 0;
                for (unsigned k = 0; k < 3; k++) {
                        P[k][i] = o[k][i] + first[i] * d[k][i] - 4 * eps * d[k][i];
                        pd[k][i] = L[k];
                }
                tnear[i] = 0;
                tfar[i] = INFINITY;
                Ts[i] = act[i] ? 1 : 0;
                n += act[i] != 0;
        }
        while (n) {
                struct RTCRayHit16 rh __attribute__((aligned(64)));

                fill16(&rh, P, pd, tnear, tfar);
                rtcIntersect16(act, sc, &ic, &rh);
                queries++;
                n = 0;
                for (unsigned i = 0; i < 16; i++) {
                        float a;

                        if (!act[i])
                                continue;
                        act[i] = 0;
                        if (rh.hit.geomID[i] == RTC_INVALID_GEOMETRY_ID)
                                continue;
                        a = op[rh.hit.geomID[i]];
                        Ts[i] = a >= 1 ? 0 : Ts[i] * (1 - a);
                        if (a < 1 && Ts[i] > 0) {
                                tnear[i] = rh.ray.tfar[i] + eps;
                                act[i] = -1;
                                n++;
                        }
                }
        }
        return queries;
}

static int by_t(const void *x, const void *y)
{
        float a = *(const float *)x, b = *(const float *)y;

        return a < b ? -1 : a > b;
}

static void block_filter(RTCScene sc, const float *op, float eps, const int valid0[16], float o[3][16],
                         float d[3][16], const float L[3], float Tc[16], float Ts[16])
{
        static struct filt_ctx fc; /* one thread */
        int act[16] __attribute__((aligned(64)));
        float z[16] = { 0 }, inf[16], P[3][16];
        struct RTCRayHit16 rh __attribute__((aligned(64)));
        struct RTCRay16 r __attribute__((aligned(64)));

        rtcInitIntersectContext(&fc.ic);
        fc.ic.filter = intersect_filter;
        fc.opacity = op;
        for (unsigned i = 0; i < 16; i++) {
                act[i] = valid0[i];
                inf[i] = INFINITY;
                fc.n[i] = 0;
        }
        fill16(&rh, o, d, z, inf);
        rtcIntersect16(act, sc, &fc.ic, &rh);
        for (unsigned i = 0; i < 16; i++) {
                float tend = rh.hit.geomID[i] != RTC_INVALID_GEOMETRY_ID ? rh.ray.tfar[i] : INFINITY, first = tend;
                float pairs[MAXH][2];
                unsigned m = 0;

                Tc[i] = 1;
                Ts[i] = 0;
                act[i] = 0;
                if (!valid0[i])
                        continue;
                for (unsigned k = 0; k < fc.n[i]; k++) {
                        if (fc.t[i][k] < tend) {
                                pairs[m][0] = fc.t[i][k];
                                pairs[m][1] = fc.a[i][k];
                                m++;
                        }
                }
                qsort(pairs, m, sizeof(pairs[0]), by_t);
                for (unsigned k = 0; k < m; k++) {
                        if (k > 0 && pairs[k][0] <= pairs[k - 1][0] + eps)
                                continue; /* the same surface reported twice */
                        Tc[i] *= 1 - pairs[k][1];
                }
                if (m)
                        first = fminf(first, pairs[0][0]);
                if (rh.hit.geomID[i] != RTC_INVALID_GEOMETRY_ID)
                        Tc[i] = 0;
                if (isfinite(first)) {
                        act[i] = -1;
                        for (unsigned k = 0; k < 3; k++)
                                P[k][i] = o[k][i] + first * d[k][i] - 4 * eps * d[k][i];
                }
        }
        fc.ic.filter = occluded_filter;
        for (unsigned i = 0; i < 16; i++) {
                fc.T[i] = 1;
                r.org_x[i] = act[i] ? P[0][i] : 0;
                r.org_y[i] = act[i] ? P[1][i] : 0;
                r.org_z[i] = act[i] ? P[2][i] : 0;
                r.dir_x[i] = L[0];
                r.dir_y[i] = L[1];
                r.dir_z[i] = L[2];
                r.tnear[i] = 0;
                r.tfar[i] = INFINITY;
                r.time[i] = 0;
                r.mask[i] = 0xffffffffu;
                r.id[i] = i;
                r.flags[i] = 0;
        }
        rtcOccluded16(act, sc, &fc.ic, &r);
        for (unsigned i = 0; i < 16; i++)
                Ts[i] = act[i] ? (r.tfar[i] < 0 ? 0 : fc.T[i]) : 0;
}

int opacity_mech_compare(const struct scene *s, const float *opacity_by_geom, const struct camera_desc *cd,
                         const float light_dir[3], unsigned rounds, struct opacity_mech *ret)
{
        struct render_limits lim;
        struct camera cam;
        struct core_error err;
        RTCScene fs = rtcNewScene(s->dev->rtc);
        double best_r = INFINITY, best_f = INFINITY;
        float L[3] = { -light_dir[0], -light_dir[1], -light_dir[2] }, len;
        uint64_t queries = 0, blocks = 0;
        double maxdiff = 0;

        render_limits_default(&lim);
        if (camera_init(cd, &lim, &cam, &err) < 0)
                return -1;
        len = sqrtf(L[0] * L[0] + L[1] * L[1] + L[2] * L[2]);
        for (unsigned k = 0; k < 3; k++)
                L[k] /= len;
        /* the same geometry, flagged for context filters */
        for (uint32_t g = 0; g < s->geom_count; g++) {
                const struct scene_geom *sg = &s->geoms[g];
                RTCGeometry geo = rtcNewGeometry(s->dev->rtc, RTC_GEOMETRY_TYPE_TRIANGLE);

                rtcSetSharedGeometryBuffer(geo, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, sg->positions, 0,
                                           12, sg->vertex_count);
                rtcSetSharedGeometryBuffer(geo, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, sg->indices, 0, 12,
                                           sg->prim_count);
                rtcCommitGeometry(geo);
                rtcAttachGeometryByID(fs, geo, g);
                rtcReleaseGeometry(geo);
        }
        rtcSetSceneFlags(fs, RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
        rtcCommitScene(fs);
        for (unsigned round = 0; round < 2 * rounds; round++) {
                bool filt = round & 1;
                double t0 = now();

                for (uint32_t by = 0; by < cd->height; by += 4) {
                        for (uint32_t bx = 0; bx < cd->width; bx += 4) {
                                int valid[16] __attribute__((aligned(64)));
                                float o[3][16], d[3][16], Tc[16], Ts[16];

                                for (unsigned i = 0; i < 16; i++) {
                                        float oo[3], dd[3];
                                        uint32_t x = bx + (i & 3), y = by + (i >> 2);

                                        valid[i] = x < cd->width && y < cd->height ? -1 : 0;
                                        camera_ray(&cam, (float)x + 0.5f, (float)y + 0.5f, oo, dd);
                                        for (unsigned k = 0; k < 3; k++) {
                                                o[k][i] = oo[k];
                                                d[k][i] = dd[k];
                                        }
                                }
                                if (filt) {
                                        float Tc2[16], Ts2[16];

                                        block_filter(fs, opacity_by_geom, s->ray_eps, valid, o, d, L, Tc, Ts);
                                        if (round == 1) {
                                                blocks++;
                                                queries += block_relaunch(s->rtc, opacity_by_geom, s->ray_eps, valid,
                                                                          o, d, L, Tc2, Ts2);
                                                for (unsigned i = 0; i < 16; i++) {
                                                        if (!valid[i])
                                                                continue;
                                                        maxdiff = fmax(maxdiff, fabs((double)Tc[i] - Tc2[i]));
                                                        maxdiff = fmax(maxdiff, fabs((double)Ts[i] - Ts2[i]));
                                                }
                                        }
                                } else {
                                        block_relaunch(s->rtc, opacity_by_geom, s->ray_eps, valid, o, d, L, Tc, Ts);
                                }
                        }
                }
                if (filt && round == 1)
                        continue; /* the checking round is not timed */
                if (filt)
                        best_f = fmin(best_f, now() - t0);
                else
                        best_r = fmin(best_r, now() - t0);
        }
        rtcReleaseScene(fs);
        ret->relaunch_s = best_r;
        ret->filter_s = best_f;
        ret->max_diff = maxdiff;
        ret->queries_per_block = blocks ? (double)queries / (double)blocks : 0;
        return 0;
}
