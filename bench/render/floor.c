/* The floor: what Embree alone costs for the rays a render traces.
 *
 * Same scene, camera, window, tiles (atomic tile counter, the calling
 * thread is worker 0) and thread count as render_run with the same
 * request (taken from render_plan_build), but nothing besides the
 * traversal: rays are built, traced, and only t is written to a float
 * buffer of width x height.
 *
 *   FLOOR_PRIMARY  camera rays as rtcIntersect16 on 4x4 blocks (COHERENT)
 *   FLOOR_SHADOW   the same, then for every light with shadow rays one
 *                  rtcOccluded16 from the hits that face it (the render
 *                  sends a shadow ray only where N.L > 0)
 *   FLOOR_PATH     per pixel sample a random walk: the camera rays of a
 *                  4x4 block as one rtcIntersect16 (COHERENT, as the
 *                  render traces them), then rtcIntersect1 rays:
 *                  cosine-distributed bounces up to
 *                  max_depth vertices, one rtcOccluded1 per shadowed light
 *                  per vertex (environment: a cosine direction), and the
 *                  last bounce ray when area/environment lights need it
 *                  (as the path integrator's MIS does); no roulette.
 *
 * Pinhole camera directions are computed four at a time in SSE, and on
 * AVX-512 CPUs the primary and shadow floors' packets sixteen at a time,
 * one block ahead (camera_pinhole_packet16), as the render's. Rays are counted like render_report counts them, so a render
 * and its floor compare as rays per second. */
#include "floor.h"

#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <sys/mman.h>
#include <emmintrin.h>
#include <pmmintrin.h>
#include <xmmintrin.h>

#include "camera.h"
#include "rng.h"
#include "scene_priv.h"

struct floor_ctx {
        const struct scene *s;
        const struct render_request *req;
        struct render_plan plan;
        struct camera cam;
        enum floor_kind kind;
        float *t;
        uint32_t tiles_x;
        bool packet16; /* camera packets from camera_pinhole_packet16 (primary, shadow) */
        atomic_uint next;
};

/* A camera packet and its valid mask (block_primary builds them one block
 * ahead). */
struct floor_packet {
        struct RTCRayHit16 rh;
        int valid[16];
} __attribute__((aligned(64)));

/* Each worker on cache lines of its own: the ray counter of one is never
 * in a line another writes (path walks count every ray). */
struct floor_worker {
        struct floor_ctx *ctx;
        uint64_t rays;
        pthread_t th;
        bool started;
        unsigned npk;               /* blocks traced in this tile (block_primary) */
        struct floor_packet pk[2];  /* this block's camera packet and the next one's */
} __attribute__((aligned(64)));

static double now_s(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Unit wi towards light l from P, its distance; false for rect lights
 * (not used by the benchmarks). */
static bool light_dir(const struct light_desc *l, const float P[3], const float N[3], struct rng *rng, float wi[3],
                      float *dist)
{
        float len;

        switch (l->type) {
        case LIGHT_DIRECTIONAL:
                len = sqrtf(l->direction[0] * l->direction[0] + l->direction[1] * l->direction[1] +
                            l->direction[2] * l->direction[2]);
                for (int k = 0; k < 3; k++)
                        wi[k] = -l->direction[k] / len;
                *dist = INFINITY;
                return true;
        case LIGHT_POINT:
        case LIGHT_SPOT:
                for (int k = 0; k < 3; k++)
                        wi[k] = l->position[k] - P[k];
                len = sqrtf(wi[0] * wi[0] + wi[1] * wi[1] + wi[2] * wi[2]);
                for (int k = 0; k < 3; k++)
                        wi[k] /= len;
                *dist = len * (1.0f - 1e-4f);
                return true;
        case LIGHT_ENVIRONMENT: {
                float u1 = rng ? rng_next(rng) : 0.5f, u2 = rng ? rng_next(rng) : 0.5f;
                float r = sqrtf(u1), phi = 6.2831853f * u2, a[3], b[3], x = r * cosf(phi), y = r * sinf(phi);
                float z = sqrtf(fmaxf(0.0f, 1.0f - u1)), sgn = N[2] >= 0 ? 1.0f : -1.0f;
                float aa = -1.0f / (sgn + N[2]), bb = N[0] * N[1] * aa;

                a[0] = 1.0f + sgn * N[0] * N[0] * aa;
                a[1] = sgn * bb;
                a[2] = -sgn * N[0];
                b[0] = bb;
                b[1] = sgn + N[1] * N[1] * aa;
                b[2] = -N[1];
                for (int k = 0; k < 3; k++)
                        wi[k] = x * a[k] + y * b[k] + z * N[k];
                *dist = INFINITY;
                return true;
        }
        default:
                return false;
        }
}

static void cosine_dir(const float N[3], struct rng *rng, float w[3])
{
        struct light_desc env = { .type = LIGHT_ENVIRONMENT };
        float d;

        light_dir(&env, NULL, N, rng, w, &d);
}

/* Unit geometric normal faced against dir. */
static void face_normal(const float ng[3], const float dir[3], float n[3])
{
        float len = sqrtf(ng[0] * ng[0] + ng[1] * ng[1] + ng[2] * ng[2]);
        float side = ng[0] * dir[0] + ng[1] * dir[1] + ng[2] * dir[2] > 0.0f ? -1.0f : 1.0f;

        for (int k = 0; k < 3; k++)
                n[k] = len > 0 ? ng[k] * side / len : 0.0f;
}

/* Camera rays of the 4x4 block at (bx, by) into r (origins and
 * directions), film points at the pixel centres or (jx, jy) per lane:
 * pinhole directions four at a time in SSE, as the render computes them. */
static void camera_block(const struct camera *cam, uint32_t bx, uint32_t by, const float *jx, const float *jy,
                         struct RTCRay16 *r)
{
        float fx[16] __attribute__((aligned(16))), fy[16] __attribute__((aligned(16)));

        if (!jx && cam->projection == CAMERA_PINHOLE) {
                /* pixel centres straight in registers, as the render's
                 * camera_rays (no store-forwarding stall per vector load) */
                const __m128 half = _mm_set1_ps(0.5f);
                const __m128 x = _mm_add_ps(_mm_cvtepi32_ps(_mm_add_epi32(_mm_set1_epi32((int32_t)bx),
                                                                          _mm_setr_epi32(0, 1, 2, 3))),
                                            half);

                for (unsigned q = 0; q < 4; q++)
                        camera_pinhole_dirs4(cam, x, _mm_add_ps(_mm_set1_ps((float)(int32_t)(by + q)), half),
                                             r->dir_x + 4 * q, r->dir_y + 4 * q, r->dir_z + 4 * q);
                for (unsigned i = 0; i < 16; i++) {
                        r->org_x[i] = cam->eye[0];
                        r->org_y[i] = cam->eye[1];
                        r->org_z[i] = cam->eye[2];
                }
                return;
        }
        for (unsigned i = 0; i < 16; i++) {
                fx[i] = (float)(bx + (i & 3)) + (jx ? jx[i] : 0.5f);
                fy[i] = (float)(by + (i >> 2)) + (jy ? jy[i] : 0.5f);
        }
        if (cam->projection == CAMERA_PINHOLE) {
                for (unsigned q = 0; q < 4; q++)
                        camera_pinhole_dirs4(cam, _mm_load_ps(fx + 4 * q), _mm_load_ps(fy + 4 * q), r->dir_x + 4 * q,
                                             r->dir_y + 4 * q, r->dir_z + 4 * q);
                for (unsigned i = 0; i < 16; i++) {
                        r->org_x[i] = cam->eye[0];
                        r->org_y[i] = cam->eye[1];
                        r->org_z[i] = cam->eye[2];
                }
                return;
        }
        for (unsigned i = 0; i < 16; i++) {
                float o[3], d[3];

                camera_ray(cam, fx[i], fy[i], o, d);
                r->org_x[i] = o[0];
                r->org_y[i] = o[1];
                r->org_z[i] = o[2];
                r->dir_x[i] = d[0];
                r->dir_y[i] = d[1];
                r->dir_z[i] = d[2];
        }
}

/* The t of a 4x4 block into the frame: a row of 4 valid lanes as one
 * streaming store (the render streams its frames of 512^2 and more,
 * render_direct.c store_beauty4; with ordinary stores the floor's t
 * buffer, like the render's beauty, took reads of lines the other worker
 * had written in the previous frame: at 2 threads the floor scaled
 * x1.36-1.42 at the femur views against the render's x1.92, and the
 * render with ordinary beauty stores took 8.35 ms against 4.53 ms
 * streamed); partial rows lane by lane. The worker fences once at the
 * end (floor_worker_main). */
static void store_t_block(const struct floor_ctx *c, uint32_t bx, uint32_t by, const int valid[16], const float t[16])
{
        const struct render_plan *p = &c->plan;

        for (unsigned r = 0; r < 4; r++) {
                float *row;

                if (!valid[4 * r])
                        continue;
                row = c->t + (size_t)(by + r - p->y0) * p->width + (bx - p->x0);
                if (valid[4 * r + 3] && !((uintptr_t)row & 15)) {
                        _mm_stream_ps(row, _mm_loadu_ps(t + 4 * r));
                        continue;
                }
                for (unsigned k = 0; k < 4; k++)
                        if (valid[4 * r + k])
                                row[k] = t[4 * r + k];
        }
}

/* Lane i of a camera packet: tnear 0, tfar infinity, no hit yet. */
static inline void lane_defaults(struct RTCRayHit16 *rh, unsigned i)
{
        rh->ray.tnear[i] = 0.0f;
        rh->ray.tfar[i] = INFINITY;
        rh->ray.time[i] = 0.0f;
        rh->ray.mask[i] = 0xffffffffu;
        rh->ray.id[i] = i;
        rh->ray.flags[i] = 0;
        rh->hit.geomID[i] = RTC_INVALID_GEOMETRY_ID;
}

/* The block at (bx, by) of the tile [x0, x1) x [.., y1): primary rays
 * (and shadow rays). With packet16 the camera packets are built one block
 * ahead, as the render builds them (render_direct.c struct packet16: the
 * next block's packet before this block's trace, so its arithmetic and
 * stores overlap the traversal), each field in one 64-byte store
 * (camera.h: a packet of narrower stores stalls Embree's first loads). */
static void block_primary(struct floor_worker *w, uint32_t bx, uint32_t by, uint32_t x0, const uint32_t x1,
                          const uint32_t y1)
{
        const struct floor_ctx *c = w->ctx;
        const struct render_plan *p = &c->plan;
        struct RTCRayHit16 own __attribute__((aligned(64)));
        int own_valid[16] __attribute__((aligned(64)));
        struct RTCRayHit16 *rh = &own;
        int *valid = own_valid;
        struct RTCIntersectContext ic;
        unsigned n = 0;

        rtcInitIntersectContext(&ic);
        ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
#ifdef CAMERA_HAVE_PACKET16
        if (c->packet16) {
                struct floor_packet *next = &w->pk[(w->npk + 1) & 1];
                uint32_t nbx = bx + 4, nby = by;

                rh = &w->pk[w->npk & 1].rh;
                valid = w->pk[w->npk & 1].valid;
                w->npk++;
                if (nbx >= x1) {
                        nbx = x0;
                        nby += 4;
                }
                if (nby < y1)
                        camera_pinhole_packet16(&c->cam, nbx, nby, x1, y1, &next->rh, next->valid, NULL);
                n = (x1 - bx < 4 ? x1 - bx : 4) * (y1 - by < 4 ? y1 - by : 4);
        } else
#endif
        {
                camera_block(&c->cam, bx, by, NULL, NULL, &rh->ray);
                for (unsigned i = 0; i < 16; i++) {
                        uint32_t x = bx + (i & 3), y = by + (i >> 2);

                        valid[i] = x < x1 && y < y1 ? -1 : 0;
                        n += valid[i] != 0;
                        lane_defaults(rh, i);
                }
        }
        rtcIntersect16(valid, c->s->rtc, &ic, rh);
        w->rays += n;
        if (c->kind == FLOOR_SHADOW) {
                for (uint32_t l = 0; l < c->req->light_count; l++) {
                        struct RTCRay16 sr __attribute__((aligned(64)));
                        int sv[16] __attribute__((aligned(64)));
                        struct RTCIntersectContext sic;
                        unsigned ns = 0;

                        if (!p->lights[l].shadow_rays)
                                continue;
                        for (unsigned i = 0; i < 16; i++) {
                                float d[3] = { rh->ray.dir_x[i], rh->ray.dir_y[i], rh->ray.dir_z[i] };
                                float ng[3] = { rh->hit.Ng_x[i], rh->hit.Ng_y[i], rh->hit.Ng_z[i] }, N[3], P[3], wi[3];
                                float dist, tt = rh->ray.tfar[i];

                                sv[i] = 0;
                                if (!valid[i] || rh->hit.geomID[i] == RTC_INVALID_GEOMETRY_ID)
                                        continue;
                                face_normal(ng, d, N);
                                P[0] = rh->ray.org_x[i] + tt * d[0];
                                P[1] = rh->ray.org_y[i] + tt * d[1];
                                P[2] = rh->ray.org_z[i] + tt * d[2];
                                if (!light_dir(&c->req->lights[l], P, N, NULL, wi, &dist) ||
                                    !(wi[0] * N[0] + wi[1] * N[1] + wi[2] * N[2] > 0.0f))
                                        continue;
                                sv[i] = -1;
                                ns++;
                                sr.org_x[i] = P[0] + c->s->ray_eps * N[0];
                                sr.org_y[i] = P[1] + c->s->ray_eps * N[1];
                                sr.org_z[i] = P[2] + c->s->ray_eps * N[2];
                                sr.dir_x[i] = wi[0];
                                sr.dir_y[i] = wi[1];
                                sr.dir_z[i] = wi[2];
                                sr.tnear[i] = 0.0f;
                                sr.tfar[i] = dist;
                                sr.time[i] = 0.0f;
                                sr.mask[i] = 0xffffffffu;
                                sr.id[i] = i;
                                sr.flags[i] = 0;
                        }
                        if (!ns)
                                continue;
                        rtcInitIntersectContext(&sic);
                        rtcOccluded16(sv, c->s->rtc, &sic, &sr);
                        w->rays += ns;
                        for (unsigned i = 0; i < 16; i++)
                                if (sv[i] && sr.tfar[i] < 0)
                                        rh->ray.tfar[i] = -rh->ray.tfar[i];
                }
        }
        store_t_block(c, bx, by, valid, rh->ray.tfar);
}

static bool trace1(const struct scene *s, const float o[3], const float d[3], float *t, float ng[3])
{
        struct RTCIntersectContext ic;
        struct RTCRayHit rh;

        rtcInitIntersectContext(&ic);
        rh.ray.org_x = o[0];
        rh.ray.org_y = o[1];
        rh.ray.org_z = o[2];
        rh.ray.dir_x = d[0];
        rh.ray.dir_y = d[1];
        rh.ray.dir_z = d[2];
        rh.ray.tnear = 0.0f;
        rh.ray.tfar = INFINITY;
        rh.ray.time = 0.0f;
        rh.ray.mask = 0xffffffffu;
        rh.ray.id = 0;
        rh.ray.flags = 0;
        rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        rtcIntersect1(s->rtc, &ic, &rh);
        *t = rh.ray.tfar;
        ng[0] = rh.hit.Ng_x;
        ng[1] = rh.hit.Ng_y;
        ng[2] = rh.hit.Ng_z;
        return rh.hit.geomID != RTC_INVALID_GEOMETRY_ID;
}

static bool occluded1(const struct scene *s, const float o[3], const float d[3], float tfar)
{
        struct RTCIntersectContext ic;
        struct RTCRay r;

        rtcInitIntersectContext(&ic);
        r.org_x = o[0];
        r.org_y = o[1];
        r.org_z = o[2];
        r.dir_x = d[0];
        r.dir_y = d[1];
        r.dir_z = d[2];
        r.tnear = 0.0f;
        r.tfar = tfar;
        r.time = 0.0f;
        r.mask = 0xffffffffu;
        r.id = 0;
        r.flags = 0;
        rtcOccluded1(s->rtc, &ic, &r);
        return r.tfar < 0.0f;
}

/* One walk from a camera ray's first hit (hit, t, ng: from the packet);
 * rng seeded here when nothing was drawn before the hit (spp 1), as the
 * render does. */
static void walk(struct floor_worker *w, struct rng *rng, bool seeded, uint64_t pixel, uint32_t s, float o[3],
                 float d[3], bool hit, float t, const float ng0[3], float *first_t, uint64_t *rays)
{
        const struct floor_ctx *c = w->ctx;
        const struct render_plan *p = &c->plan;
        float ng[3] = { ng0[0], ng0[1], ng0[2] };

        for (uint32_t depth = 0; depth < p->max_depth; depth++) {
                float N[3], P[3], wi[3], dist;

                if (depth > 0) {
                        (*rays)++;
                        hit = trace1(c->s, o, d, &t, ng);
                }
                if (!hit)
                        break;
                if (depth == 0) {
                        if (s == 0)
                                *first_t = t;
                        if (!seeded)
                                *rng = rng_for(c->req->seed, pixel, s);
                }
                face_normal(ng, d, N);
                for (int k = 0; k < 3; k++) {
                        P[k] = o[k] + t * d[k];
                        o[k] = P[k] + c->s->ray_eps * N[k];
                }
                for (uint32_t l = 0; l < c->req->light_count; l++) {
                        if (!p->lights[l].shadow_rays ||
                            !light_dir(&c->req->lights[l], P, N, rng, wi, &dist) ||
                            !(wi[0] * N[0] + wi[1] * N[1] + wi[2] * N[2] > 0.0f))
                                continue;
                        (*rays)++;
                        *first_t += occluded1(c->s, o, wi, dist) ? 0.0f : 1e-30f;
                }
                cosine_dir(N, rng, d);
                if (depth + 1 == p->max_depth && p->mis_lights) {
                        (*rays)++;
                        *first_t += trace1(c->s, o, d, &t, ng) ? 1e-30f : 0.0f;
                }
        }
}

/* Path walks of a 4x4 block: the camera rays of each sample as one
 * coherent rtcIntersect16 (as the render traces them), then every walk
 * goes on with single rays. */
static void block_path(struct floor_worker *w, uint32_t bx, uint32_t by, uint32_t x1, uint32_t y1)
{
        const struct floor_ctx *c = w->ctx;
        const struct render_plan *p = &c->plan;
        float first_t[16] = { 0 };
        int valid[16] __attribute__((aligned(64)));
        uint64_t rays = 0;

        for (unsigned i = 0; i < 16; i++)
                valid[i] = bx + (i & 3) < x1 && by + (i >> 2) < y1 ? -1 : 0;
        for (uint32_t s = 0; s < p->spp; s++) {
                struct RTCRayHit16 rh __attribute__((aligned(64)));
                struct RTCIntersectContext ic;
                struct rng rng[16];
                float jx[16], jy[16];

                for (unsigned i = 0; i < 16; i++) {
                        uint32_t x = bx + (i & 3), y = by + (i >> 2);

                        jx[i] = jy[i] = 0.5f;
                        if (valid[i] && p->spp > 1) {
                                rng[i] = rng_for(c->req->seed, (uint64_t)y * p->full_width + x, s);
                                jx[i] = rng_next(&rng[i]);
                                jy[i] = rng_next(&rng[i]);
                        }
                }
                camera_block(&c->cam, bx, by, jx, jy, &rh.ray);
                for (unsigned i = 0; i < 16; i++) {
                        lane_defaults(&rh, i);
                        rays += valid[i] != 0;
                }
                rtcInitIntersectContext(&ic);
                ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
                rtcIntersect16(valid, c->s->rtc, &ic, &rh);
                for (unsigned i = 0; i < 16; i++) {
                        uint32_t x = bx + (i & 3), y = by + (i >> 2);
                        float o[3] = { rh.ray.org_x[i], rh.ray.org_y[i], rh.ray.org_z[i] };
                        float d[3] = { rh.ray.dir_x[i], rh.ray.dir_y[i], rh.ray.dir_z[i] };
                        float ng[3] = { rh.hit.Ng_x[i], rh.hit.Ng_y[i], rh.hit.Ng_z[i] };
                        bool hit = rh.hit.geomID[i] != RTC_INVALID_GEOMETRY_ID;

                        if (!valid[i])
                                continue;
                        walk(w, &rng[i], p->spp > 1, (uint64_t)y * p->full_width + x, s, o, d, hit,
                             hit ? rh.ray.tfar[i] : 0.0f, ng, &first_t[i], &rays);
                }
        }
        store_t_block(c, bx, by, valid, first_t);
        w->rays += rays;
}

#ifdef CAMERA_HAVE_PACKET16
/* The primary floor's tile with packet16: block_primary's work for
 * FLOOR_PRIMARY (the next block's packet ahead, the trace, the ray count,
 * t streamed) in one loop compiled for AVX-512, the packets on the stack,
 * as render_direct.c's tile_primary16 runs the render's tiles: with the
 * render's loop made so, block_primary's calls and loads through w cost
 * more than the render's whole per-block bookkeeping (perf, femur docs
 * view: docs/render.md "The sixth pass"), and a floor must not be the
 * weaker loop. */
__attribute__((target("avx512f"))) static void tile_primary16(struct floor_worker *w, uint32_t x0, uint32_t y0,
                                                              uint32_t x1, uint32_t y1)
{
        const struct floor_ctx *c = w->ctx;
        RTCScene scene = c->s->rtc;
        struct floor_packet pk[2];
        unsigned npk = 0;
        uint64_t rays = 0;

        camera_pinhole_packet16(&c->cam, x0, y0, x1, y1, &pk[0].rh, pk[0].valid, NULL);
        for (uint32_t by = y0; by < y1; by += 4) {
                const uint32_t ny = y1 - by < 4 ? y1 - by : 4;

                for (uint32_t bx = x0; bx < x1; bx += 4) {
                        struct floor_packet *cur = &pk[npk & 1], *next = &pk[(npk + 1) & 1];
                        struct RTCIntersectContext ic;
                        uint32_t nbx = bx + 4, nby = by;

                        npk++;
                        if (nbx >= x1) {
                                nbx = x0;
                                nby += 4;
                        }
                        if (nby < y1)
                                camera_pinhole_packet16(&c->cam, nbx, nby, x1, y1, &next->rh, next->valid, NULL);
                        rtcInitIntersectContext(&ic);
                        ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
                        rtcIntersect16(cur->valid, scene, &ic, &cur->rh);
                        rays += (x1 - bx < 4 ? x1 - bx : 4) * ny;
                        store_t_block(c, bx, by, cur->valid, cur->rh.ray.tfar);
                }
        }
        w->rays += rays;
}
#endif

static void *floor_worker_main(void *arg)
{
        struct floor_worker *w = arg;
        struct floor_ctx *c = w->ctx;
        const struct render_plan *p = &c->plan;
        unsigned int csr = _mm_getcsr();

        _MM_SET_FLUSH_ZERO_MODE(_MM_FLUSH_ZERO_ON);
        _MM_SET_DENORMALS_ZERO_MODE(_MM_DENORMALS_ZERO_ON);
        for (;;) {
                uint32_t i = atomic_fetch_add(&c->next, 1), x0, y0, x1, y1;

                if (i >= p->tiles)
                        break;
                x0 = p->x0 + i % c->tiles_x * p->tile_size;
                y0 = p->y0 + i / c->tiles_x * p->tile_size;
                x1 = x0 + p->tile_size < p->x0 + p->width ? x0 + p->tile_size : p->x0 + p->width;
                y1 = y0 + p->tile_size < p->y0 + p->height ? y0 + p->tile_size : p->y0 + p->height;
#ifdef CAMERA_HAVE_PACKET16
                if (c->kind == FLOOR_PRIMARY && c->packet16) {
                        tile_primary16(w, x0, y0, x1, y1);
                        continue;
                }
                if (c->kind != FLOOR_PATH && c->packet16) /* the tile's first packet (block_primary) */
                        camera_pinhole_packet16(&c->cam, x0, y0, x1, y1, &w->pk[0].rh, w->pk[0].valid, NULL);
                w->npk = 0;
#endif
                for (uint32_t by = y0; by < y1; by += 4)
                        for (uint32_t bx = x0; bx < x1; bx += 4) {
                                if (c->kind != FLOOR_PATH) {
                                        block_primary(w, bx, by, x0, x1, y1);
                                        continue;
                                }
                                block_path(w, bx, by, x1, y1);
                        }
        }
        _mm_sfence(); /* the streamed t (store_t_block) before the join */
        _mm_setcsr(csr);
        return NULL;
}

static float *t_buffer(size_t n)
{
        static float *buf;
        static size_t len;

        if (n > len) {
                free(buf);
                len = 0;
                size_t bytes = (n * sizeof(float) + (2u << 20) - 1) / (2u << 20) * (2u << 20);
                void *p = NULL;
                if (posix_memalign(&p, 2u << 20, bytes) != 0)
                        return NULL;
                madvise(p, bytes, MADV_HUGEPAGE);
                buf = p;
                len = n;
        }
        return buf;
}

int floor_run(const struct scene *s, const struct render_request *req, enum floor_kind kind,
              struct floor_result *ret)
{
        struct floor_ctx *c = calloc(1, sizeof(*c));
        struct floor_worker *w;
        struct core_error err;
        double t0, t1;
        int r = -1;

        if (!c)
                return -1;
        if (render_plan_build(s, req, &c->plan, &err) < 0 || camera_init(&req->camera, &req->limits, &c->cam, &err) < 0)
                goto out;
        c->s = s;
        c->req = req;
        c->kind = kind;
#ifdef CAMERA_HAVE_PACKET16
        c->packet16 = camera_have_packet16(&c->cam);
#endif
        c->tiles_x = (c->plan.width + c->plan.tile_size - 1) / c->plan.tile_size;
        atomic_init(&c->next, 0);
        w = aligned_alloc(64, c->plan.threads * sizeof(*w));
        if (!w)
                goto out;
        memset(w, 0, c->plan.threads * sizeof(*w));
        t0 = now_s();
        /* The t buffer is kept from frame to frame (as render_run's image
         * layers are, image.c): the floor pays no page faults the render
         * does not pay. Every pixel of it is written. */
        c->t = t_buffer((size_t)c->plan.width * c->plan.height);
        if (!c->t) {
                free(w);
                goto out;
        }
        for (uint32_t i = 0; i < c->plan.threads; i++)
                w[i].ctx = c;
        for (uint32_t i = 1; i < c->plan.threads; i++)
                w[i].started = pthread_create(&w[i].th, NULL, floor_worker_main, &w[i]) == 0;
        floor_worker_main(&w[0]);
        ret->rays = w[0].rays;
        for (uint32_t i = 1; i < c->plan.threads; i++) {
                if (w[i].started)
                        pthread_join(w[i].th, NULL);
                ret->rays += w[i].rays;
        }
        t1 = now_s();
        ret->seconds = t1 - t0;
        ret->threads = c->plan.threads;
        free(w);
        r = 0;
out:
        free(c);
        return r;
}
