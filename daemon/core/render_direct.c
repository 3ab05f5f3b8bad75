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
#include <stddef.h>
#include <stdlib.h>
#include <string.h>
#include <emmintrin.h>
#include <immintrin.h>
#include <xmmintrin.h>

#include "render_priv.h"

#define LANES 16
#if defined(__x86_64__) && defined(__GNUC__)
#define STREAM_WIDE 1 /* 64-byte streaming stores where the CPU has AVX-512F */
#endif
_Static_assert(LANES <= SKIP_RAYS, "one skip entry per shadow ray of a block");

/* Accumulated channels of one lane: beauty RGBA, diffuse, specular,
 * albedo, normal, depth. */
enum { ACC_BEAUTY = 0, ACC_DIFFUSE = 4, ACC_SPECULAR = 7, ACC_ALBEDO = 10, ACC_NORMAL = 13,
       ACC_DEPTH = 16, ACC_N = 17 };

/* Everything per lane is stored channel-major (SoA: [channel][lane]), so
 * the per-block loops over the 16 lanes are plain vector loops. */
struct block {
        int valid[LANES] __attribute__((aligned(64)));
        uint32_t px[LANES], py[LANES];
        struct rng rng[LANES];
        float org[3][LANES], dir[3][LANES];
        float tnear[LANES];       /* 0, except past translucent layers */
        float t[LANES], ng[3][LANES], u[LANES], v[LANES];
        unsigned geom[LANES], prim[LANES];
        int has_hit[LANES];       /* -1 / 0 */
        uint32_t cap[LANES];      /* plan.clip: cap material slot of a lane that sees a cap, else 0 */
        /* The hit, SoA: position, shading and geometric normal (faced
         * towards the camera), V = -dir, material slot. */
        float P[3][LANES], N[3][LANES], Ng[3][LANES], V[3][LANES];
        uint32_t mat[LANES];
        /* Scenes with vertex colours only (plan.vertex_colors): the hit's
         * colour, 1 on uncoloured geometry and caps; multiplies kd. */
        float col[3][LANES];
        bool one_mat;             /* every hit of the block has material mat[first hit] */
        unsigned hits;
        /* Smooth scenes only: the full hit points (terminator origin, skip). */
        struct hit_point hit[LANES];
        unsigned nacc;            /* channels in use: ACC_ALBEDO without AOVs, else ACC_N */
        bool need_rng;            /* jittered samples or area/environment lights */
        float cur[ACC_N][LANES] __attribute__((aligned(64)));  /* this sample */
        double acc[ACC_N][LANES]; /* sum over samples (spp > 1) */
};

/* Per-light scratch in SoA for the batched BRDF call. */
struct light_lanes {
        int lit[LANES];
        unsigned nlit;
        float wi[3][LANES];
        float li[3][LANES];
        float dist[LANES];
};

/* Pinhole rays of a block, four lanes per SSE operation: the same
 * operations in the same order as camera_ray() (so the same bits), without
 * a scalar sqrt and division per ray. */
/* fx, fy: film positions (pixel + jitter) of the 16 lanes, 4 per vector. */
static void pinhole_rays_sse(const struct camera *c, const __m128 fx[LANES / 4], const __m128 fy[LANES / 4],
                             struct block *b)
{
        const __m128 hw = _mm_set1_ps(c->half_w), hh = _mm_set1_ps(c->half_h), one = _mm_set1_ps(1.0f);
        const __m128 two = _mm_set1_ps(2.0f), iw = _mm_set1_ps(c->inv_w), ih = _mm_set1_ps(c->inv_h);
        __m128 eye[3], fw[3], rt[3], up[3];

        /* The camera's vectors in registers once: the stores to the block
         * below may alias *c for the compiler (-fno-strict-aliasing), so
         * read in the loop they were loaded and broadcast again for every
         * four lanes. */
        for (unsigned k = 0; k < 3; k++) {
                eye[k] = _mm_set1_ps(c->eye[k]);
                fw[k] = _mm_set1_ps(c->forward[k]);
                rt[k] = _mm_set1_ps(c->right[k]);
                up[k] = _mm_set1_ps(c->up[k]);
        }
        for (unsigned i = 0; i < LANES; i += 4) {
                __m128 sx = _mm_mul_ps(_mm_sub_ps(_mm_mul_ps(_mm_mul_ps(two, fx[i / 4]), iw), one), hw);
                __m128 sy = _mm_mul_ps(_mm_sub_ps(one, _mm_mul_ps(_mm_mul_ps(two, fy[i / 4]), ih)), hh);
                __m128 d[3], len2 = _mm_setzero_ps(), inv;

                for (unsigned k = 0; k < 3; k++) {
                        d[k] = _mm_add_ps(_mm_add_ps(fw[k], _mm_mul_ps(sx, rt[k])), _mm_mul_ps(sy, up[k]));
                        len2 = _mm_add_ps(len2, _mm_mul_ps(d[k], d[k]));
                }
                inv = _mm_div_ps(one, _mm_sqrt_ps(len2));
                for (unsigned k = 0; k < 3; k++) {
                        _mm_storeu_ps(&b->org[k][i], eye[k]);
                        _mm_storeu_ps(&b->dir[k][i], _mm_mul_ps(d[k], inv));
                }
        }
}

/* Each valid lane's random stream for sample s (jitter, area lights). */
static void seed_rngs(const struct render_ctx *ctx, struct block *b, uint32_t s)
{
        for (unsigned i = 0; i < LANES; i++)
                if (b->valid[i])
                        b->rng[i] = rng_for(ctx->req->seed, (uint64_t)b->py[i] * ctx->plan.full_width + b->px[i], s);
}

static void camera_rays(const struct render_ctx *ctx, struct block *b, uint32_t s)
{
        bool center = ctx->plan.spp == 1;
        float fx[LANES], fy[LANES];

        if (b->need_rng)
                seed_rngs(ctx, b, s);
        for (unsigned i = 0; i < LANES && !(center && ctx->cam.projection == CAMERA_PINHOLE); i++) {
                float jx = 0.5f, jy = 0.5f;

                if (b->valid[i] && !center) {
                        jx = rng_next(&b->rng[i]);
                        jy = rng_next(&b->rng[i]);
                }
                /* (pixel coordinates fit int32: signed conversion is one instruction) */
                fx[i] = (float)(int32_t)b->px[i] + jx;
                fy[i] = (float)(int32_t)b->py[i] + jy;
        }
        if (ctx->cam.projection == CAMERA_PINHOLE) {
                __m128 vx[LANES / 4], vy[LANES / 4];

                if (center) {
                        /* pixel centres straight in registers (the same
                         * values: x + 0.5f of exact integers), not
                         * through the scalar array (a store-forwarding
                         * stall per vector load) */
                        const __m128 half = _mm_set1_ps(0.5f);
                        const __m128 x = _mm_add_ps(_mm_cvtepi32_ps(_mm_add_epi32(_mm_set1_epi32((int32_t)b->px[0]),
                                                                                  _mm_setr_epi32(0, 1, 2, 3))),
                                                    half);

                        for (unsigned r = 0; r < LANES / 4; r++) {
                                vx[r] = x;
                                vy[r] = _mm_add_ps(_mm_set1_ps((float)(int32_t)b->py[4 * r]), half);
                        }
                } else {
                        for (unsigned r = 0; r < LANES / 4; r++) {
                                vx[r] = _mm_loadu_ps(fx + 4 * r);
                                vy[r] = _mm_loadu_ps(fy + 4 * r);
                        }
                }
                pinhole_rays_sse(&ctx->cam, vx, vy, b);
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

/* Embree writes the hit fields only for lanes that hit. A miss lane's
 * Ng, u, v and primID are copied into the block all the same and go
 * through the 16-lane BRDF kernels before being masked out, so they must
 * hold defined values (memcheck: "uninitialised value created by a stack
 * allocation in intersect_single"). The hits' bits are unchanged. */
static inline void hit16_clear(struct RTCHit16 *h, unsigned i)
{
        h->Ng_x[i] = 0.0f;
        h->Ng_y[i] = 0.0f;
        h->Ng_z[i] = 0.0f;
        h->u[i] = 0.0f;
        h->v[i] = 0.0f;
        h->primID[i] = 0;
}

static inline void hit1_clear(struct RTCHit *h)
{
        h->Ng_x = 0.0f;
        h->Ng_y = 0.0f;
        h->Ng_z = 0.0f;
        h->u = 0.0f;
        h->v = 0.0f;
        h->primID = 0;
}

/* Lane i of b as one closest-hit query over [tnear, tfar], id i, its hit
 * cleared (the single-ray paths of intersect_single, trace_lanes_in and
 * trace_subs). */
static inline void rayhit1_of_lane(const struct block *b, unsigned i, float tnear, float tfar, struct RTCRayHit *r1)
{
        r1->ray.org_x = b->org[0][i];
        r1->ray.org_y = b->org[1][i];
        r1->ray.org_z = b->org[2][i];
        r1->ray.dir_x = b->dir[0][i];
        r1->ray.dir_y = b->dir[1][i];
        r1->ray.dir_z = b->dir[2][i];
        r1->ray.tnear = tnear;
        r1->ray.tfar = tfar;
        r1->ray.time = 0.0f;
        r1->ray.mask = 0xffffffffu;
        r1->ray.id = i;
        r1->ray.flags = 0;
        r1->hit.geomID = RTC_INVALID_GEOMETRY_ID;
        r1->hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        hit1_clear(&r1->hit);
}

/* The block's rays into an Embree packet, four lanes per SSE load and
 * store: tnear from tn, tfar from tf (NULL: infinity); with clear_hit the
 * hit fields a miss leaves unwritten are zeroed as hit16_clear does. A
 * scalar loop here (sixteen lanes of fourteen fields) was 15-20 % of a
 * beauty frame's samples, its loads of the block waiting on its stores
 * to the packet (they may alias for the compiler: -fno-strict-aliasing);
 * the values are the same. */
static inline void ray16_fill(struct RTCRayHit16 *rh, const struct block *b, const float *tn, const float *tf,
                              bool clear_hit)
{
        const __m128 inf = _mm_set1_ps(INFINITY), zero = _mm_setzero_ps();
        const __m128i ones = _mm_set1_epi32(-1), izero = _mm_setzero_si128();

        for (unsigned i = 0; i < LANES; i += 4) {
                _mm_store_ps(&rh->ray.org_x[i], _mm_loadu_ps(&b->org[0][i]));
                _mm_store_ps(&rh->ray.org_y[i], _mm_loadu_ps(&b->org[1][i]));
                _mm_store_ps(&rh->ray.org_z[i], _mm_loadu_ps(&b->org[2][i]));
                _mm_store_ps(&rh->ray.dir_x[i], _mm_loadu_ps(&b->dir[0][i]));
                _mm_store_ps(&rh->ray.dir_y[i], _mm_loadu_ps(&b->dir[1][i]));
                _mm_store_ps(&rh->ray.dir_z[i], _mm_loadu_ps(&b->dir[2][i]));
                _mm_store_ps(&rh->ray.tnear[i], _mm_loadu_ps(&tn[i]));
                _mm_store_ps(&rh->ray.tfar[i], tf ? _mm_loadu_ps(&tf[i]) : inf);
                _mm_store_ps(&rh->ray.time[i], zero);
                _mm_store_si128((__m128i *)&rh->ray.mask[i], ones);
                _mm_store_si128((__m128i *)&rh->ray.id[i], _mm_setr_epi32((int)i, (int)i + 1, (int)i + 2, (int)i + 3));
                _mm_store_si128((__m128i *)&rh->ray.flags[i], izero);
                _mm_store_si128((__m128i *)&rh->hit.geomID[i], ones);
                _mm_store_si128((__m128i *)&rh->hit.instID[0][i], ones);
                if (clear_hit) {
                        _mm_store_ps(&rh->hit.Ng_x[i], zero);
                        _mm_store_ps(&rh->hit.Ng_y[i], zero);
                        _mm_store_ps(&rh->hit.Ng_z[i], zero);
                        _mm_store_ps(&rh->hit.u[i], zero);
                        _mm_store_ps(&rh->hit.v[i], zero);
                        _mm_store_si128((__m128i *)&rh->hit.primID[i], izero);
                }
        }
}

#ifdef CAMERA_HAVE_PACKET16
/* ray16_fill where the CPU has AVX-512F: the same values, each field in
 * one 64-byte store (camera.h camera_pinhole_packet16: Embree's 16-wide
 * kernel loads each field in one 64-byte load, which narrower stores
 * just made cannot forward). Used by trace_lanes (clipping, layers);
 * render_tile_direct (rays16) writes those blocks' camera rays with
 * 64-byte stores too, so these loads forward from them. */
__attribute__((target("avx512f"))) static void ray16_fill16(struct RTCRayHit16 *rh, const struct block *b, const float *tn,
                                                            const float *tf, bool clear_hit)
{
        _mm512_store_ps(rh->ray.org_x, _mm512_loadu_ps(b->org[0]));
        _mm512_store_ps(rh->ray.org_y, _mm512_loadu_ps(b->org[1]));
        _mm512_store_ps(rh->ray.org_z, _mm512_loadu_ps(b->org[2]));
        _mm512_store_ps(rh->ray.dir_x, _mm512_loadu_ps(b->dir[0]));
        _mm512_store_ps(rh->ray.dir_y, _mm512_loadu_ps(b->dir[1]));
        _mm512_store_ps(rh->ray.dir_z, _mm512_loadu_ps(b->dir[2]));
        _mm512_store_ps(rh->ray.tnear, _mm512_loadu_ps(tn));
        _mm512_store_ps(rh->ray.tfar, tf ? _mm512_loadu_ps(tf) : _mm512_set1_ps(INFINITY));
        _mm512_store_ps(rh->ray.time, _mm512_setzero_ps());
        _mm512_store_si512(rh->ray.mask, _mm512_set1_epi32(-1));
        _mm512_store_si512(rh->ray.id, _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15));
        _mm512_store_si512(rh->ray.flags, _mm512_setzero_si512());
        _mm512_store_si512(rh->hit.geomID, _mm512_set1_epi32(-1));
        _mm512_store_si512(rh->hit.instID[0], _mm512_set1_epi32(-1));
        if (clear_hit) {
                _mm512_store_ps(rh->hit.Ng_x, _mm512_setzero_ps());
                _mm512_store_ps(rh->hit.Ng_y, _mm512_setzero_ps());
                _mm512_store_ps(rh->hit.Ng_z, _mm512_setzero_ps());
                _mm512_store_ps(rh->hit.u, _mm512_setzero_ps());
                _mm512_store_ps(rh->hit.v, _mm512_setzero_ps());
                _mm512_store_si512(rh->hit.primID, _mm512_setzero_si512());
        }
}
#endif

/* The block's hits from its traced camera packet rh (intersect_packet). */
static unsigned packet_hits(struct block *b, const struct RTCRayHit16 *rh, bool all)
{
        unsigned hits = 0;

        for (unsigned i = 0; i < LANES; i += 4) {
                const __m128i inv = _mm_set1_epi32((int)RTC_INVALID_GEOMETRY_ID);
                const __m128i g = _mm_load_si128((const __m128i *)&rh->hit.geomID[i]);
                const __m128i v = _mm_loadu_si128((const __m128i *)&b->valid[i]);
                /* has_hit = valid != 0 && geomID != invalid, as -1 / 0 */
                const __m128i h = _mm_xor_si128(_mm_or_si128(_mm_cmpeq_epi32(g, inv), _mm_cmpeq_epi32(v, _mm_setzero_si128())),
                                                _mm_set1_epi32(-1));

                _mm_storeu_si128((__m128i *)&b->has_hit[i], h);
                /* popcount of the 4-bit mask from a nibble table (no
                 * POPCNT in the baseline ISA: __builtin_popcount is a
                 * libgcc call there) */
                hits += (unsigned)(0x4332322132212110ull >> (4 * _mm_movemask_ps(_mm_castsi128_ps(h))) & 0xf);
        }
        if (!hits && !all)
                return 0;
        for (unsigned i = 0; i < LANES; i += 4) {
                const __m128 m = _mm_castsi128_ps(_mm_loadu_si128((const __m128i *)&b->has_hit[i]));

                _mm_storeu_ps(&b->t[i], _mm_loadu_ps(&rh->ray.tfar[i]));
                _mm_storeu_ps(&b->ng[0][i], _mm_and_ps(m, _mm_load_ps(&rh->hit.Ng_x[i])));
                _mm_storeu_ps(&b->ng[1][i], _mm_and_ps(m, _mm_load_ps(&rh->hit.Ng_y[i])));
                _mm_storeu_ps(&b->ng[2][i], _mm_and_ps(m, _mm_load_ps(&rh->hit.Ng_z[i])));
                _mm_storeu_ps(&b->u[i], _mm_and_ps(m, _mm_load_ps(&rh->hit.u[i])));
                _mm_storeu_ps(&b->v[i], _mm_and_ps(m, _mm_load_ps(&rh->hit.v[i])));
                _mm_storeu_si128((__m128i *)&b->geom[i], _mm_load_si128((const __m128i *)&rh->hit.geomID[i]));
                _mm_storeu_si128((__m128i *)&b->prim[i],
                                 _mm_and_si128(_mm_castps_si128(m), _mm_load_si128((const __m128i *)&rh->hit.primID[i])));
        }
        return hits;
}

/* Camera rays of the block as one packet. Returns the lanes that hit.
 * With no hit and !all, only has_hit is written (the caller sets the
 * block to the background: nothing reads the other hit fields). The hit
 * fields of lanes that missed are set to 0 by a mask (Embree writes them
 * only for hits; the miss lanes go through the 16-lane kernels, so they
 * must be defined): the same values hit16_clear gave them. */
static unsigned intersect_packet(const struct render_ctx *ctx, struct block *b, bool all)
{
        struct RTCRayHit16 rh __attribute__((aligned(64)));
        struct RTCIntersectContext ic;

        rtcInitIntersectContext(&ic);
        ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
        ray16_fill(&rh, b, b->tnear, NULL, false);
        rtcIntersect16(b->valid, ctx->scene->rtc, &ic, &rh);
        return packet_hits(b, &rh, all);
}

#ifdef CAMERA_HAVE_PACKET16
/* The AVX-512 path of a pixel-centred pinhole block (render_tile_direct's
 * primary16): the block's lanes, its camera packet and its hits as
 * block_lanes, camera_rays + intersect_packet do them (the same bits),
 * but every 16-lane field in one 64-byte store. Besides Embree's entry
 * (camera_pinhole_packet16), the four-lane stores of the per-block
 * bookkeeping kept the store buffer full: measured at the femur view of
 * docs/render.md (1 thread), writing the block's copy of the rays four
 * lanes at a time cost 4 % of the frame against one store per field. */
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
__attribute__((target("avx512f"))) static unsigned block_lanes16(struct block *b, uint32_t bx, uint32_t by,
                                                                 uint32_t x1, uint32_t y1)
{
        const __m512i px = _mm512_add_epi32(_mm512_set1_epi32((int32_t)bx),
                                            _mm512_setr_epi32(0, 1, 2, 3, 0, 1, 2, 3, 0, 1, 2, 3, 0, 1, 2, 3));
        const __m512i py = _mm512_add_epi32(_mm512_set1_epi32((int32_t)by),
                                            _mm512_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3));
        const __mmask16 in = _mm512_cmplt_epi32_mask(px, _mm512_set1_epi32((int32_t)x1)) &
                             _mm512_cmplt_epi32_mask(py, _mm512_set1_epi32((int32_t)y1));
        const uint32_t nx = x1 - bx < 4 ? x1 - bx : 4, ny = y1 - by < 4 ? y1 - by : 4;

        _mm512_storeu_si512(b->px, px);
        _mm512_storeu_si512(b->py, py);
        _mm512_storeu_si512(b->valid, _mm512_maskz_mov_epi32(in, _mm512_set1_epi32(-1)));
        return nx * ny;
}

/* A camera packet built ahead (render_tile_direct builds block k + 1's
 * before tracing block k: the divisions and square roots of the rays and
 * the 64-byte stores then overlap the traversal instead of preceding it;
 * measured on the floor, whose loop is nothing else: 1.80 -> 1.61 ms a
 * frame at the femur docs view, 1 thread). */
struct packet16 {
        struct RTCRayHit16 rh;
        int valid[LANES];
} __attribute__((aligned(64)));

/* The camera packet of the block after (bx, by) in a tile whose rows of
 * blocks start at x0 and end at x1, y1, into next: one block ahead, so its
 * stores overlap this block's traversal. Nothing after the last block. */
static inline void packet16_ahead(const struct render_ctx *ctx, uint32_t x0, uint32_t bx, uint32_t by, uint32_t x1,
                                  uint32_t y1, struct packet16 *next)
{
        uint32_t nbx = bx + 4, nby = by;

        if (nbx >= x1) {
                nbx = x0;
                nby += 4;
        }
        if (nby < y1)
                camera_pinhole_packet16(&ctx->cam, nbx, nby, x1, y1, &next->rh, next->valid, NULL);
}

/* Traces block b's camera packet pk (built by camera_pinhole_packet16 for
 * b's lanes, block_lanes16 done) and takes the hits as packet_hits does,
 * with the block's own copy of the rays (shading reads them). Returns the
 * lanes that hit. */
__attribute__((target("avx512f,popcnt"))) static unsigned trace_primary16(const struct render_ctx *ctx, struct block *b,
                                                                         struct packet16 *pk, bool all)
{
        struct RTCRayHit16 *rh = &pk->rh;
        float *const org[3] = { rh->ray.org_x, rh->ray.org_y, rh->ray.org_z };
        float *const dir[3] = { rh->ray.dir_x, rh->ray.dir_y, rh->ray.dir_z };
        struct RTCIntersectContext ic;
        __mmask16 hit;
        unsigned hits;

        rtcInitIntersectContext(&ic);
        ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
        rtcIntersect16(pk->valid, ctx->scene->rtc, &ic, rh);
        hit = _mm512_test_epi32_mask(_mm512_load_si512(pk->valid), _mm512_load_si512(pk->valid)) &
              _mm512_cmpneq_epi32_mask(_mm512_load_si512(rh->hit.geomID), _mm512_set1_epi32((int)RTC_INVALID_GEOMETRY_ID));
        _mm512_storeu_si512(b->has_hit, _mm512_maskz_mov_epi32(hit, _mm512_set1_epi32(-1)));
        hits = (unsigned)__builtin_popcount((unsigned)hit); /* (every AVX-512 CPU has POPCNT) */
        if (!hits && !all)
                return 0;
        for (unsigned k = 0; k < 3; k++) {
                _mm512_storeu_ps(b->org[k], _mm512_load_ps(org[k]));
                _mm512_storeu_ps(b->dir[k], _mm512_load_ps(dir[k]));
        }
        _mm512_storeu_ps(b->t, _mm512_load_ps(rh->ray.tfar));
        _mm512_storeu_ps(b->ng[0], _mm512_maskz_mov_ps(hit, _mm512_load_ps(rh->hit.Ng_x)));
        _mm512_storeu_ps(b->ng[1], _mm512_maskz_mov_ps(hit, _mm512_load_ps(rh->hit.Ng_y)));
        _mm512_storeu_ps(b->ng[2], _mm512_maskz_mov_ps(hit, _mm512_load_ps(rh->hit.Ng_z)));
        _mm512_storeu_ps(b->u, _mm512_maskz_mov_ps(hit, _mm512_load_ps(rh->hit.u)));
        _mm512_storeu_ps(b->v, _mm512_maskz_mov_ps(hit, _mm512_load_ps(rh->hit.v)));
        _mm512_storeu_si512(b->geom, _mm512_load_si512(rh->hit.geomID));
        _mm512_storeu_si512(b->prim, _mm512_maskz_mov_epi32(hit, _mm512_load_si512(rh->hit.primID)));
        return hits;
}
#pragma GCC pop_options
#endif

static void intersect_single(const struct render_ctx *ctx, struct block *b)
{
        struct RTCIntersectContext ic;

        rtcInitIntersectContext(&ic);
        for (unsigned i = 0; i < LANES; i++) {
                struct RTCRayHit rh;

                b->has_hit[i] = 0;
                if (!b->valid[i])
                        continue;
                rayhit1_of_lane(b, i, b->tnear[i], INFINITY, &rh);
                rtcIntersect1(ctx->scene->rtc, &ic, &rh);
                b->has_hit[i] = rh.hit.geomID != RTC_INVALID_GEOMETRY_ID ? -1 : 0;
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

/* Rays of the lanes in `live` with their own [tn, tf], as one packet or
 * single rays; the hits are left in rh. */
static void trace_lanes_in(const struct render_ctx *ctx, RTCScene scene, struct RTCIntersectContext *ic,
                           const struct block *b, const int live[LANES], const float tn[LANES],
                           const float tf[LANES], struct RTCRayHit16 *rh)
{
#ifdef CAMERA_HAVE_PACKET16
        if (ctx->plan.packets && ctx->avx512)
                ray16_fill16(rh, b, tn, tf, true);
        else
#endif
                ray16_fill(rh, b, tn, tf, true);
        if (ctx->plan.packets) {
                rtcIntersect16(live, scene, ic, rh);
                return;
        }
        for (unsigned i = 0; i < LANES; i++) {
                struct RTCRayHit r1;

                if (!live[i])
                        continue;
                rayhit1_of_lane(b, i, tn[i], tf[i], &r1); /* the packet's rays are b's */
                rtcIntersect1(scene, ic, &r1);
                rh->ray.tfar[i] = r1.ray.tfar;
                rh->hit.Ng_x[i] = r1.hit.Ng_x;
                rh->hit.Ng_y[i] = r1.hit.Ng_y;
                rh->hit.Ng_z[i] = r1.hit.Ng_z;
                rh->hit.u[i] = r1.hit.u;
                rh->hit.v[i] = r1.hit.v;
                rh->hit.geomID[i] = r1.hit.geomID;
                rh->hit.primID[i] = r1.hit.primID;
        }
}

static inline void trace_lanes(const struct render_ctx *ctx, struct RTCIntersectContext *ic, const struct block *b,
                               const int live[LANES], const float tn[LANES], const float tf[LANES],
                               struct RTCRayHit16 *rh)
{
        trace_lanes_in(ctx, ctx->scene->rtc, ic, b, live, tn, tf, rh);
}

/* Lane i's clip_ray, computed on first use (bit i of *ready). */
static inline const struct clip_ray *lane_clip_ray(const struct render_ctx *ctx, const struct block *b, unsigned i,
                                                   struct clip_ray *cr, uint32_t *ready)
{
        if (!(*ready >> i & 1u)) {
                const float o[3] = { b->org[0][i], b->org[1][i], b->org[2][i] };
                const float w[3] = { b->dir[0][i], b->dir[1][i], b->dir[2][i] };

                clip_ray_init(&ctx->clip, o, w, &cr[i]);
                *ready |= 1u << i;
        }
        return &cr[i];
}

/* Per-material sets, opaque packets, through the scene's material
 * sub-scenes (ctx->subs): each material's geometry traced alone within
 * its kept interval [lo, hi] (widened by a few ulps: render_clip.h
 * clip_interval_wide), nearest first, so the cut-away surfaces are not
 * traversed and no filter runs; a hit of the widened interval that the
 * per-hit test (clip_kept) does not keep, at its very edge, is stepped
 * past by re-launching that ray alone. The nearest kept hit over all
 * materials is the one the full scene's filtered query returns. */
static void trace_subs(const struct render_ctx *ctx, struct block *b, struct clip_ray cr[LANES], uint32_t *ready)
{
        const struct clip_set *cs = &ctx->clip;
        const struct scene_subscenes *ss = ctx->subs;
        struct RTCRayHit16 rh __attribute__((aligned(64)));
        int live[LANES] __attribute__((aligned(64)));
        struct RTCIntersectContext ic;
        float s0[CLIP_MAX][LANES], dn[CLIP_MAX][LANES];
        float best[LANES], tn[LANES], tf[LANES], key[SCENE_SUBSCENES_MAX];
        float wlo[SCENE_SUBSCENES_MAX][LANES], whi[SCENE_SUBSCENES_MAX][LANES];
        unsigned sel[SCENE_SUBSCENES_MAX], nsel = 0;
        const float bx = (float)b->px[0], by = (float)b->py[0];

        for (uint32_t k = 0; k < ss->count; k++) {
                const float *rc = ctx->sub_rect[k];

                if (bx + 4.0f >= rc[0] && bx <= rc[2] && by + 4.0f >= rc[1] && by <= rc[3])
                        sel[nsel++] = k;
        }
        if (nsel == 0)
                return;
        {
                const float *const o[3] = { b->org[0], b->org[1], b->org[2] };
                const float *const w[3] = { b->dir[0], b->dir[1], b->dir[2] };

#ifdef CAMERA_HAVE_PACKET16
                if (ctx->avx512)
                        clip_rays16_avx512(cs, o, w, s0, dn);
                else
#endif
                        clip_rays16(cs, o, w, s0, dn);
        }
        for (unsigned j = 0; j < nsel; j++) {
                const uint16_t mask = cs->mask[ss->s[sel[j]].material];
                unsigned q;
                float kmin;

                /* the same mask as an earlier sub-scene's: its intervals */
                for (q = 0; q < j && cs->mask[ss->s[sel[q]].material] != mask; q++)
                        ;
                if (q < j) {
                        memcpy(wlo[j], wlo[q], sizeof(wlo[j]));
                        memcpy(whi[j], whi[q], sizeof(whi[j]));
                        kmin = key[q];
                } else {
#ifdef CAMERA_HAVE_PACKET16
                        if (ctx->avx512)
                                kmin = clip_wide_ranges16_avx512((const float(*)[LANES])s0, (const float(*)[LANES])dn,
                                                                 mask, b->tnear, b->valid, wlo[j], whi[j]);
                        else
#endif
                                kmin = clip_wide_ranges16((const float(*)[LANES])s0, (const float(*)[LANES])dn, mask,
                                                          b->tnear, b->valid, wlo[j], whi[j]);
                }
                key[j] = kmin;
        }
        for (unsigned j = 0; j < nsel; j++) {
                sel[j] |= j << 8; /* sub-scene | its interval row */
                if (key[j] < ctx->sub_dist[sel[j] & 0xff])
                        key[j] = ctx->sub_dist[sel[j] & 0xff];
        }
        /* nearest first (insertion sort of at most 16) */
        for (unsigned j = 1; j < nsel; j++) {
                for (unsigned q = j; q > 0 && key[q] < key[q - 1]; q--) {
                        float tk = key[q];
                        unsigned ts = sel[q];

                        key[q] = key[q - 1];
                        key[q - 1] = tk;
                        sel[q] = sel[q - 1];
                        sel[q - 1] = ts;
                }
        }
        for (unsigned i = 0; i < LANES; i++)
                best[i] = INFINITY;
        rtcInitIntersectContext(&ic);
        ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
        for (unsigned j = 0; j < nsel; j++) {
                const struct scene_subscene *sb = &ss->s[sel[j] & 0xff];
                const unsigned row = sel[j] >> 8;
                const uint16_t mask = cs->mask[sb->material];
                unsigned n = 0, redo = 0;

                for (unsigned i = 0; i < LANES; i += 4) {
                        const __m128 lo = _mm_loadu_ps(&wlo[row][i]);
                        const __m128 hi = _mm_min_ps(_mm_loadu_ps(&whi[row][i]), _mm_loadu_ps(&best[i]));
                        const __m128 ok = _mm_and_ps(_mm_castsi128_ps(_mm_load_si128((const __m128i *)(const void *)&b->valid[i])),
                                                     _mm_cmple_ps(lo, hi));

                        _mm_storeu_ps(&tn[i], lo);
                        _mm_storeu_ps(&tf[i], hi);
                        _mm_store_si128((__m128i *)(void *)&live[i], _mm_castps_si128(ok));
                        n |= (unsigned)_mm_movemask_ps(ok);
                }
                if (n == 0)
                        continue;
                trace_lanes_in(ctx, sb->rtc, &ic, b, live, tn, tf, &rh);
                /* the lanes with a hit; of a clipped material, those the
                 * per-hit test keeps (clip_kept, the same operations per
                 * lane) */
                for (unsigned i = 0; i < LANES; i += 4) {
                        const __m128i inv = _mm_set1_epi32(-1);
                        __m128 hit = _mm_andnot_ps(
                                _mm_castsi128_ps(_mm_cmpeq_epi32(_mm_load_si128((const __m128i *)(const void *)&rh.hit.geomID[i]), inv)),
                                _mm_castsi128_ps(_mm_load_si128((const __m128i *)(const void *)&live[i])));
                        const __m128 t = _mm_load_ps(&rh.ray.tfar[i]);
                        __m128 kept = hit;

                        if (!_mm_movemask_ps(hit))
                                continue;

                        for (unsigned p = 0, mk = mask; mk; p++, mk >>= 1) {
                                if (mk & 1u)
                                        kept = _mm_and_ps(kept, _mm_cmple_ps(_mm_add_ps(_mm_loadu_ps(&s0[p][i]),
                                                                                        _mm_mul_ps(t, _mm_loadu_ps(&dn[p][i]))),
                                                                             _mm_setzero_ps()));
                        }
                        redo |= (unsigned)_mm_movemask_ps(_mm_andnot_ps(kept, hit)) << i;
#define BLEND_STORE(dst, src) _mm_storeu_ps(dst, _mm_or_ps(_mm_and_ps(kept, src), _mm_andnot_ps(kept, _mm_loadu_ps(dst))))
                        BLEND_STORE(&best[i], t);
                        BLEND_STORE(&b->t[i], t);
                        BLEND_STORE(&b->ng[0][i], _mm_load_ps(&rh.hit.Ng_x[i]));
                        BLEND_STORE(&b->ng[1][i], _mm_load_ps(&rh.hit.Ng_y[i]));
                        BLEND_STORE(&b->ng[2][i], _mm_load_ps(&rh.hit.Ng_z[i]));
                        BLEND_STORE(&b->u[i], _mm_load_ps(&rh.hit.u[i]));
                        BLEND_STORE(&b->v[i], _mm_load_ps(&rh.hit.v[i]));
                        BLEND_STORE((float *)(void *)&b->geom[i], _mm_load_ps((const float *)(const void *)&rh.hit.geomID[i]));
                        BLEND_STORE((float *)(void *)&b->prim[i], _mm_load_ps((const float *)(const void *)&rh.hit.primID[i]));
                        BLEND_STORE((float *)(void *)&b->has_hit[i], _mm_castsi128_ps(inv));
#undef BLEND_STORE
                }
                for (unsigned i = 0; redo; i++, redo >>= 1) {
                        /* at the widened interval's edge, not kept: this
                         * ray alone, past it */
                        struct RTCRayHit r1;
                        float t_last = rh.ray.tfar[i];
                        bool kept = false;

                        if (!(redo & 1u))
                                continue;
                        if (!(*ready >> i & 1u)) {
                                for (uint32_t p = 0; p < cs->count; p++) {
                                        cr[i].s0[p] = s0[p][i];
                                        cr[i].dn[p] = dn[p][i];
                                }
                                *ready |= 1u << i;
                        }
                        for (unsigned it = 1; it < CLIP_RELAUNCH_MAX && !kept; it++) {
                                rayhit1_of_lane(b, i, clip_relaunch_tnear(t_last), tf[i], &r1);
                                if (!(r1.ray.tnear <= r1.ray.tfar))
                                        break;
                                rtcIntersect1(sb->rtc, &ic, &r1);
                                if (r1.hit.geomID == RTC_INVALID_GEOMETRY_ID)
                                        break;
                                t_last = r1.ray.tfar;
                                kept = clip_kept(&cr[i], mask, t_last);
                        }
                        if (!kept)
                                continue;
                        best[i] = r1.ray.tfar;
                        b->has_hit[i] = -1;
                        b->t[i] = r1.ray.tfar;
                        b->ng[0][i] = r1.hit.Ng_x;
                        b->ng[1][i] = r1.hit.Ng_y;
                        b->ng[2][i] = r1.hit.Ng_z;
                        b->u[i] = r1.hit.u;
                        b->v[i] = r1.hit.v;
                        b->geom[i] = r1.hit.geomID;
                        b->prim[i] = r1.hit.primID;
                }
        }
        /* caps (intersect_clip's test, clip_cap), for the lanes whose hit
         * is on a clipped material and faces away from the ray */
        for (unsigned i = 0; i < LANES; i++) {
                const float w[3] = { b->dir[0][i], b->dir[1][i], b->dir[2][i] };
                float ng[3] = { b->ng[0][i], b->ng[1][i], b->ng[2][i] }, t, nn[3];
                uint32_t m;

                if (!b->has_hit[i])
                        continue;
                m = ctx->scene->geoms[b->geom[i]].material;
                if (cs->mask[m] == 0 || !(ng[0] * w[0] + ng[1] * w[1] + ng[2] * w[2] > 0.0f))
                        continue;
                if (!(*ready >> i & 1u)) {
                        for (uint32_t p = 0; p < cs->count; p++) {
                                cr[i].s0[p] = s0[p][i];
                                cr[i].dn[p] = dn[p][i];
                        }
                        *ready |= 1u << i;
                }
                if (!clip_cap(cs, &cr[i], m, ng, w, b->tnear[i], &t, nn))
                        continue;
                b->t[i] = t;
                for (unsigned k = 0; k < 3; k++)
                        b->ng[k][i] = nn[k];
                b->cap[i] = cs->cap_base + m;
        }
}

/* Camera rays with clipping (render_clip.h): each lane to its first kept
 * hit (ray interval clipped to the one clip set, or re-launched past cut
 * hits), then the caps in front of back faces. */
static void intersect_clip(const struct render_ctx *ctx, struct block *b)
{
        const struct clip_set *cs = &ctx->clip;
        const bool uni = ctx->plan.clip_uniform;
        struct RTCRayHit16 rh __attribute__((aligned(64)));
        int live[LANES] __attribute__((aligned(64)));
        struct RTCIntersectContext ic, *icp = &ic;
        struct isect_filter xf;
        struct clip_ray cr[LANES];
        float tn[LANES], tf[LANES];
        unsigned n_live = 0;
        uint32_t ready = 0;

        rtcInitIntersectContext(&ic);
        ic.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
        memset(b->has_hit, 0, sizeof(b->has_hit));
        memset(b->cap, 0, sizeof(b->cap));
        if (ctx->subs) {
                trace_subs(ctx, b, cr, &ready); /* caps included */
                return;
        }
        if (uni) {
                const float *const o[3] = { b->org[0], b->org[1], b->org[2] };
                const float *const w[3] = { b->dir[0], b->dir[1], b->dir[2] };

                n_live = clip_uniform_ranges16(cs, o, w, b->tnear, b->valid, live, tn, tf);
        } else {
                for (unsigned i = 0; i < LANES; i++) {
                        live[i] = b->valid[i];
                        tn[i] = b->tnear[i]; /* 0, or past a translucent layer */
                        tf[i] = INFINITY;
                        n_live += live[i] != 0;
                }
        }
        /* Per-material sets: the context filter rejects the hits that are
         * cut away, so one traversal finds the first kept hit (the loop
         * below then ends after one pass). */
        if (!uni && n_live) {
                isect_filter_arm(&xf, ctx, cr, &ready, NULL);
                icp = &xf.ic;
        }
        for (unsigned it = 0; n_live && it < CLIP_RELAUNCH_MAX; it++) {
                trace_lanes(ctx, icp, b, live, tn, tf, &rh);
                n_live = 0;
                for (unsigned i = 0; i < LANES; i++) {
                        uint32_t m;

                        if (!live[i])
                                continue;
                        if (rh.hit.geomID[i] == RTC_INVALID_GEOMETRY_ID) {
                                live[i] = 0;
                                continue;
                        }
                        m = ctx->scene->geoms[rh.hit.geomID[i]].material;
                        if (icp == &ic && !clip_hit_kept(cs, uni, &cr[i], m, rh.ray.tfar[i])) {
                                tn[i] = clip_relaunch_tnear(rh.ray.tfar[i]);
                                n_live++;
                                continue;
                        }
                        live[i] = 0;
                        b->has_hit[i] = -1;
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
        for (unsigned i = 0; i < LANES; i++) {
                const float w[3] = { b->dir[0][i], b->dir[1][i], b->dir[2][i] };
                float ng[3] = { b->ng[0][i], b->ng[1][i], b->ng[2][i] }, t, n[3];
                uint32_t m;

                if (!b->has_hit[i])
                        continue;
                m = ctx->scene->geoms[b->geom[i]].material;
                if (!clip_cap(cs, lane_clip_ray(ctx, b, i, cr, &ready), m, ng, w, b->tnear[i], &t, n))
                        continue;
                b->t[i] = t;
                for (unsigned k = 0; k < 3; k++)
                        b->ng[k][i] = n[k];
                b->cap[i] = cs->cap_base + m;
        }
}

/* Hit points of the block, SoA. Flat geometry (every scene without
 * vertex normals): one vector loop, the same arithmetic as
 * hit_point_make. Smooth scenes: hit_point_make per hit (interpolated
 * normal, terminator origin), copied into the SoA arrays. */
static void make_hits_rest(const struct render_ctx *ctx, struct block *b);

static void make_hits(const struct render_ctx *ctx, struct block *b)
{
        const struct scene *s = ctx->scene;
        uint32_t m0 = UINT32_MAX;

        /* Four lanes per SSE operation (the scalar sqrt of sqrt_f would
         * keep the compiler from vectorizing): the same operations as
         * hit_point_make, so the same bits. */
        for (unsigned i = 0; i < LANES; i += 4) {
                __m128 ng[3], d[3], len2, dot, side, len, inv, t = _mm_loadu_ps(b->t + i);
                const __m128 zero = _mm_setzero_ps(), one = _mm_set1_ps(1.0f), sign = _mm_set1_ps(-0.0f);

                for (unsigned k = 0; k < 3; k++) {
                        ng[k] = _mm_loadu_ps(b->ng[k] + i);
                        d[k] = _mm_loadu_ps(b->dir[k] + i);
                }
                len2 = _mm_add_ps(_mm_add_ps(_mm_mul_ps(ng[0], ng[0]), _mm_mul_ps(ng[1], ng[1])), _mm_mul_ps(ng[2], ng[2]));
                dot = _mm_add_ps(_mm_add_ps(_mm_mul_ps(ng[0], d[0]), _mm_mul_ps(ng[1], d[1])), _mm_mul_ps(ng[2], d[2]));
                /* side = dot > 0 ? -1 : 1 */
                side = _mm_or_ps(one, _mm_and_ps(_mm_cmpgt_ps(dot, zero), sign));
                len = _mm_sqrt_ps(len2);
                inv = _mm_and_ps(_mm_cmpgt_ps(len, zero), _mm_div_ps(side, len));
                for (unsigned k = 0; k < 3; k++) {
                        __m128 g = _mm_mul_ps(ng[k], inv);

                        _mm_storeu_ps(b->P[k] + i, _mm_add_ps(_mm_loadu_ps(b->org[k] + i), _mm_mul_ps(t, d[k])));
                        _mm_storeu_ps(b->Ng[k] + i, g);
                        _mm_storeu_ps(b->N[k] + i, g);
                        _mm_storeu_ps(b->V[k] + i, _mm_xor_ps(d[k], sign));
                }
        }
        {
                /* in locals: the stores to b->mat would otherwise reload
                 * s->geoms and b's fields every lane (-fno-strict-aliasing) */
                const struct scene_geom *geoms = s->geoms;
                bool one = true;
                unsigned hits = 0;

                for (unsigned i = 0; i < LANES; i++) {
                        uint32_t m;

                        if (!b->has_hit[i])
                                continue;
                        m = geoms[b->geom[i]].material;
                        b->mat[i] = m;
                        if (m0 == UINT32_MAX)
                                m0 = m;
                        one = one && m == m0;
                        hits++;
                }
                b->one_mat = one;
                b->hits = hits;
        }
        make_hits_rest(ctx, b);
}

/* make_hits after the hit points and materials: caps, vertex colours and
 * smooth normals (baseline code, also for make_hits16). */
static void make_hits_rest(const struct render_ctx *ctx, struct block *b)
{
        const struct scene *s = ctx->scene;
        uint32_t m0;

        if (ctx->plan.clip) {
                /* Lanes that see a cap take its material (flat: N = Ng, the plane's). */
                m0 = UINT32_MAX;
                b->one_mat = true;
                for (unsigned i = 0; i < LANES; i++) {
                        if (!b->has_hit[i])
                                continue;
                        if (b->cap[i])
                                b->mat[i] = b->cap[i];
                        if (m0 == UINT32_MAX)
                                m0 = b->mat[i];
                        b->one_mat = b->one_mat && b->mat[i] == m0;
                }
        }
        if (ctx->plan.vertex_colors) {
                for (unsigned i = 0; i < LANES; i++) {
                        const struct scene_geom *g = b->has_hit[i] ? &s->geoms[b->geom[i]] : NULL;
                        float c[3] = { 1.0f, 1.0f, 1.0f };

                        if (g && g->colors && !(ctx->plan.clip && b->cap[i]))
                                vertex_color(g, b->prim[i], b->u[i], b->v[i], c);
                        for (unsigned k = 0; k < 3; k++)
                                b->col[k][i] = c[k];
                }
        }
        if (!ctx->plan.smooth_normals)
                return;
        for (unsigned i = 0; i < LANES; i++) {
                float o[3], d[3], ng[3];

                if (!b->has_hit[i])
                        continue;
                for (unsigned k = 0; k < 3; k++) {
                        o[k] = b->org[k][i];
                        d[k] = b->dir[k][i];
                        ng[k] = b->ng[k][i];
                }
                hit_point_make(s, o, d, b->t[i], ng, b->geom[i], b->prim[i], b->u[i], b->v[i], &b->hit[i]);
                if (ctx->plan.clip && b->cap[i])
                        clip_cap_point(&b->hit[i], b->cap[i]);
                for (unsigned k = 0; k < 3; k++) {
                        b->N[k][i] = b->hit[i].N[k];
                        b->Ng[k][i] = b->hit[i].Ng[k];
                }
        }
}

/* Translucent renders: the light of each lit lane scaled by the
 * transmittance of its shadow ray (render_opacity.c); lanes that get none
 * are unlit. */
static void shadow_transmit(const struct render_ctx *ctx, const int valid[LANES], struct RTCRay16 *r,
                            struct skip_context *sc, struct light_lanes *ll, struct render_counters *c)
{
        float T[LANES];

        if (ctx->plan.packets) {
                opacity_transmit16(ctx, valid, r, sc, T, c);
        } else {
                for (unsigned i = 0; i < LANES; i++) {
                        float o[3] = { r->org_x[i], r->org_y[i], r->org_z[i] };
                        float d[3] = { r->dir_x[i], r->dir_y[i], r->dir_z[i] };

                        T[i] = valid[i] ? opacity_transmit1(ctx, sc, o, d, r->tfar[i], c) : 1.0f;
                }
        }
        /* li *= T on every lane (T is 1 off the lit lanes: x * 1 is x;
         * a blocked lane's li is not read once it is unlit), four lanes
         * per SSE operation */
        for (unsigned i = 0; i < LANES; i += 4) {
                const __m128 t = _mm_loadu_ps(T + i);

                for (unsigned k = 0; k < 3; k++)
                        _mm_storeu_ps(ll->li[k] + i, _mm_mul_ps(_mm_loadu_ps(ll->li[k] + i), t));
        }
        for (unsigned i = 0; i < LANES; i++) {
                if (valid[i] && !(T[i] > 0.0f)) {
                        ll->lit[i] = 0;
                        ll->nlit--;
                }
        }
}

/* Shadow rays with clipping (render_clip.h): cut-away geometry never
 * blocks. One clip set: each ray's interval clipped, one rtcOccluded16;
 * per-material sets, packets: one rtcOccluded16 whose occlusion filter
 * (render_opacity.c, here with every surface opaque) rejects the hits
 * that are cut away and accepts any kept one; single rays: the nearest
 * kept hit decides. Blocked rays get tfar = -inf, as Embree marks them. */
static void shadow_clip(const struct render_ctx *ctx, struct skip_context *sc, int valid[LANES],
                        struct RTCRay16 *r, struct render_counters *c)
{
        struct RTCIntersectContext *ic = &sc->ic;

        if (ctx->plan.clip_uniform && ctx->plan.packets) {
                for (unsigned i = 0; i < LANES; i++) {
                        const float o[3] = { r->org_x[i], r->org_y[i], r->org_z[i] };
                        const float w[3] = { r->dir_x[i], r->dir_y[i], r->dir_z[i] };
                        struct clip_ray cr;

                        if (!valid[i])
                                continue;
                        clip_ray_init(&ctx->clip, o, w, &cr);
                        if (!clip_uniform_range(&ctx->clip, &cr, &r->tnear[i], &r->tfar[i]))
                                valid[i] = 0; /* nothing kept on the way: not blocked */
                }
                rtcOccluded16(valid, ctx->scene->rtc, ic, r);
                return;
        }
        (void)c;
        if (ctx->plan.packets) {
                clip_occluded16(ctx, valid, r, sc);
                return;
        }
        for (unsigned i = 0; i < LANES; i++) {
                struct RTCRay r1;

                if (!valid[i])
                        continue;
                ray16_lane(r, i, &r1); /* shadow_rays set time 0, mask all */
                if (clip_occluded1(ctx, ic, &r1))
                        r->tfar[i] = -INFINITY;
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

        if (ll->nlit == 0)
                return;
        skip_context_init(&sc, ctx->plan.smooth_normals);
        if (!ctx->plan.smooth_normals) {
                /* Scenes without smooth meshes keep the plain offset
                 * (offset_origin_flat), no per-lane smooth checks: on every
                 * lane, four per SSE operation, o = P + (side eps) Ng with
                 * side = Ng.w >= 0 ? 1 : -1 and tfar = shadow_tfar_flat,
                 * the same operations per lane as one lane at a time; the
                 * lanes that are not lit are not traced (valid 0). */
                const __m128 eps = _mm_set1_ps(s->ray_eps), one = _mm_set1_ps(1.0f), mone = _mm_set1_ps(-1.0f);
                const __m128 inf = _mm_set1_ps(INFINITY), shorter = _mm_set1_ps(1.0f - 1e-4f);
                const __m128 absm = _mm_castsi128_ps(_mm_set1_epi32(0x7fffffff));

                for (unsigned i = 0; i < LANES; i += 4) {
                        const __m128i lit = _mm_loadu_si128((const __m128i *)(const void *)&ll->lit[i]);
                        const __m128 w0 = _mm_loadu_ps(&ll->wi[0][i]), w1 = _mm_loadu_ps(&ll->wi[1][i]),
                                     w2 = _mm_loadu_ps(&ll->wi[2][i]);
                        const __m128 g0 = _mm_loadu_ps(&b->Ng[0][i]), g1 = _mm_loadu_ps(&b->Ng[1][i]),
                                     g2 = _mm_loadu_ps(&b->Ng[2][i]);
                        const __m128 dot = _mm_add_ps(_mm_add_ps(_mm_mul_ps(g0, w0), _mm_mul_ps(g1, w1)), _mm_mul_ps(g2, w2));
                        const __m128 ge = _mm_cmpge_ps(dot, _mm_setzero_ps());
                        const __m128 se = _mm_mul_ps(_mm_or_ps(_mm_and_ps(ge, one), _mm_andnot_ps(ge, mone)), eps);
                        const __m128 dist = _mm_loadu_ps(&ll->dist[i]);
                        const __m128 fin = _mm_cmplt_ps(_mm_and_ps(dist, absm), inf); /* isfinite */

                        _mm_store_ps(&r.org_x[i], _mm_add_ps(_mm_loadu_ps(&b->P[0][i]), _mm_mul_ps(se, g0)));
                        _mm_store_ps(&r.org_y[i], _mm_add_ps(_mm_loadu_ps(&b->P[1][i]), _mm_mul_ps(se, g1)));
                        _mm_store_ps(&r.org_z[i], _mm_add_ps(_mm_loadu_ps(&b->P[2][i]), _mm_mul_ps(se, g2)));
                        _mm_store_ps(&r.dir_x[i], w0);
                        _mm_store_ps(&r.dir_y[i], w1);
                        _mm_store_ps(&r.dir_z[i], w2);
                        _mm_store_ps(&r.tfar[i], _mm_or_ps(_mm_and_ps(fin, _mm_mul_ps(dist, shorter)), _mm_andnot_ps(fin, inf)));
                        _mm_store_ps(&r.tnear[i], _mm_setzero_ps());
                        _mm_store_ps(&r.time[i], _mm_setzero_ps());
                        _mm_store_si128((__m128i *)(void *)&r.mask[i], _mm_set1_epi32(-1));
                        _mm_store_si128((__m128i *)(void *)&r.id[i], _mm_setr_epi32((int)i, (int)i + 1, (int)i + 2, (int)i + 3));
                        _mm_store_si128((__m128i *)(void *)&r.flags[i], _mm_setzero_si128());
                        _mm_store_si128((__m128i *)(void *)&valid[i], lit);
                        n += (unsigned)(0x4332322132212110ull >> (4 * _mm_movemask_ps(_mm_castsi128_ps(lit))) & 0xf);
                }
        }
        for (unsigned i = 0; i < LANES && ctx->plan.smooth_normals; i++) {
                float o[3], w[3] = { ll->wi[0][i], ll->wi[1][i], ll->wi[2][i] };

                valid[i] = ll->lit[i];
                if (!ll->lit[i])
                        continue;
                offset_origin(s, &b->hit[i], w, o);
                skip_context_set(&sc, i, &b->hit[i], w);
                r.tfar[i] = shadow_tfar(&b->hit[i], o, w, ll->dist[i]);
                r.org_x[i] = o[0];
                r.org_y[i] = o[1];
                r.org_z[i] = o[2];
                r.dir_x[i] = w[0];
                r.dir_y[i] = w[1];
                r.dir_z[i] = w[2];
                r.tnear[i] = 0.0f;
                r.time[i] = 0.0f;
                r.mask[i] = 0xffffffffu;
                r.id[i] = i;
                r.flags[i] = 0;
                n++;
        }
        c->shadow += n;
        if (ctx->opacity) {
                shadow_transmit(ctx, valid, &r, &sc, ll, c);
                return;
        }
        if (ctx->plan.clip) {
                shadow_clip(ctx, &sc, valid, &r, c);
        } else if (ctx->plan.packets) {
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
                if (valid[i] && r.tfar[i] < 0.0f) {
                        ll->lit[i] = 0;
                        ll->nlit--;
                }
        }
}

/* Lanes that light l reaches above the shading horizon (fcos is 0 below
 * it: no BRDF, no shadow ray) with non-zero radiance. Directional lights
 * are one vector loop; the others go through light_sample per lane. */
static void sample_light(const struct render_ctx *ctx, uint32_t li, struct block *b, struct light_lanes *ll)
{
        const struct light *l = &ctx->lights[li];

        ll->nlit = 0;
        if (l->type == LIGHT_DIRECTIONAL) {
                float w[3] = { -l->dir[0], -l->dir[1], -l->dir[2] };
                const float rgb[3] = { l->rgb[0], l->rgb[1], l->rgb[2] }; /* (not re-read after each store) */
                const __m128i bright = _mm_set1_epi32(rgb[0] > 0 || rgb[1] > 0 || rgb[2] > 0 ? -1 : 0);
                unsigned nlit = 0;

                /* four lanes per SSE operation, the same products and sums
                 * as w[0] N[0] + w[1] N[1] + w[2] N[2] per lane */
                for (unsigned i = 0; i < LANES; i += 4) {
                        const __m128 nl = _mm_add_ps(_mm_add_ps(_mm_mul_ps(_mm_set1_ps(w[0]), _mm_loadu_ps(&b->N[0][i])),
                                                                _mm_mul_ps(_mm_set1_ps(w[1]), _mm_loadu_ps(&b->N[1][i]))),
                                                     _mm_mul_ps(_mm_set1_ps(w[2]), _mm_loadu_ps(&b->N[2][i])));
                        const __m128i lit = _mm_and_si128(
                                _mm_and_si128(_mm_loadu_si128((const __m128i *)(const void *)&b->has_hit[i]), bright),
                                _mm_castps_si128(_mm_cmpgt_ps(nl, _mm_setzero_ps())));

                        _mm_storeu_si128((__m128i *)(void *)&ll->lit[i], lit);
                        nlit += (unsigned)(0x4332322132212110ull >> (4 * _mm_movemask_ps(_mm_castsi128_ps(lit))) & 0xf);
                        for (unsigned k = 0; k < 3; k++) {
                                _mm_storeu_ps(&ll->wi[k][i], _mm_set1_ps(w[k]));
                                _mm_storeu_ps(&ll->li[k][i], _mm_set1_ps(rgb[k]));
                        }
                        _mm_storeu_ps(&ll->dist[i], _mm_set1_ps(INFINITY));
                }
                ll->nlit = nlit;
                return;
        }
        if (l->type == LIGHT_POINT) {
                /* light.c sample_point_like, four lanes per SSE operation:
                 * d = pos - P, d2 = d.d, inv = 1 / sqrt(d2), wi = d inv,
                 * dist = d2 inv, li = rgb * 1 / d2 (fall is 1: rgb * 1 is
                 * rgb), the same correctly rounded operations in the same
                 * order per lane; lit where d2 > 0, wi.N > 0 and li > 0 in
                 * some channel, as the loop below. Unlit lanes get wi = li
                 * = 0 (the BRDF kernels see every lane). A point light is
                 * a delta light: no random numbers. */
                const float pos[3] = { l->pos[0], l->pos[1], l->pos[2] }, rgb[3] = { l->rgb[0], l->rgb[1], l->rgb[2] };
                const __m128 zero = _mm_setzero_ps(), one = _mm_set1_ps(1.0f);
                unsigned nlit = 0;

                for (unsigned i = 0; i < LANES; i += 4) {
                        __m128 d[3], wi[3], lv[3], d2, inv, nl, lit, bright = zero;

                        for (unsigned k = 0; k < 3; k++)
                                d[k] = _mm_sub_ps(_mm_set1_ps(pos[k]), _mm_loadu_ps(&b->P[k][i]));
                        d2 = _mm_add_ps(_mm_add_ps(_mm_mul_ps(d[0], d[0]), _mm_mul_ps(d[1], d[1])), _mm_mul_ps(d[2], d[2]));
                        inv = _mm_div_ps(one, _mm_sqrt_ps(d2));
                        for (unsigned k = 0; k < 3; k++) {
                                wi[k] = _mm_mul_ps(d[k], inv);
                                lv[k] = _mm_div_ps(_mm_mul_ps(_mm_set1_ps(rgb[k]), one), d2);
                                bright = _mm_or_ps(bright, _mm_cmpgt_ps(lv[k], zero));
                        }
                        nl = _mm_add_ps(_mm_add_ps(_mm_mul_ps(wi[0], _mm_loadu_ps(&b->N[0][i])),
                                                   _mm_mul_ps(wi[1], _mm_loadu_ps(&b->N[1][i]))),
                                        _mm_mul_ps(wi[2], _mm_loadu_ps(&b->N[2][i])));
                        lit = _mm_and_ps(_mm_and_ps(_mm_castsi128_ps(_mm_loadu_si128((const __m128i *)(const void *)&b->has_hit[i])),
                                                    _mm_cmpgt_ps(d2, zero)),
                                         _mm_and_ps(_mm_cmpgt_ps(nl, zero), bright));
                        _mm_storeu_si128((__m128i *)(void *)&ll->lit[i], _mm_castps_si128(lit));
                        nlit += (unsigned)(0x4332322132212110ull >> (4 * _mm_movemask_ps(lit)) & 0xf);
                        for (unsigned k = 0; k < 3; k++) {
                                _mm_storeu_ps(&ll->wi[k][i], _mm_and_ps(lit, wi[k]));
                                _mm_storeu_ps(&ll->li[k][i], _mm_and_ps(lit, lv[k]));
                        }
                        _mm_storeu_ps(&ll->dist[i], _mm_mul_ps(d2, inv));
                }
                ll->nlit = nlit;
                return;
        }
        for (unsigned i = 0; i < LANES; i++) {
                struct light_sample ls;
                float u1 = 0.5f, u2 = 0.5f, P[3], N[3];

                ll->lit[i] = 0;
                for (unsigned k = 0; k < 3; k++) {
                        ll->wi[k][i] = 0.0f;
                        ll->li[k][i] = 0.0f;
                }
                if (!b->has_hit[i])
                        continue;
                if (!ctx->plan.lights[li].delta) {
                        u1 = rng_next(&b->rng[i]);
                        u2 = rng_next(&b->rng[i]);
                }
                for (unsigned k = 0; k < 3; k++) {
                        P[k] = b->P[k][i];
                        N[k] = b->N[k][i];
                }
                if (!light_sample(l, P, N, u1, u2, &ls))
                        continue;
                if (!(dot3f(ls.wi, N) > 0.0f) || !(ls.li[0] > 0 || ls.li[1] > 0 || ls.li[2] > 0))
                        continue;
                ll->lit[i] = -1;
                ll->nlit++;
                for (unsigned k = 0; k < 3; k++) {
                        ll->wi[k][i] = ls.wi[k];
                        ll->li[k][i] = ls.li[k];
                }
                ll->dist[i] = ls.dist;
        }
}

/* One batched BRDF call per material present among the lit lanes, each
 * on all 16 lanes in place (the kernel gives finite >= 0 values for any
 * input), the lanes of other materials and the unlit ones masked out.
 * Every lane is thus evaluated at its own position by the same vector
 * code whatever the other lanes hold, so a pixel gets the same bits in a
 * crop, another tile size or another block mix (a gather of n lanes would
 * put it in the kernel's vector body or its scalar tail depending on n). */
static void shade_light(const struct render_ctx *ctx, struct block *b, const struct light_lanes *ll)
{
        const float *N[3] = { b->N[0], b->N[1], b->N[2] }, *V[3] = { b->V[0], b->V[1], b->V[2] };
        const float *L[3] = { ll->wi[0], ll->wi[1], ll->wi[2] };
        float fd[LANES] __attribute__((aligned(64))), fs[LANES] __attribute__((aligned(64)));
        uint32_t done = 0;

        if (ll->nlit == 0)
                return;
        for (unsigned i = 0; i < LANES; i++) {
                const struct brdf_material *bm;
                uint32_t m;
                int sel[LANES] __attribute__((aligned(16)));

                if (!ll->lit[i] || (done & (1u << i)))
                        continue;
                m = b->mat[i];
                bm = &ctx->mats[m];
                for (unsigned j = 0; j < LANES; j++) {
                        sel[j] = ll->lit[j] && (b->one_mat || b->mat[j] == m) ? -1 : 0;
                        done |= sel[j] ? 1u << j : 0;
                }
                brdf_eval_cos_batch(bm, LANES, N, V, L, fd, fs);
                if (ctx->plan.vertex_colors) {
                        /* kd * colour (1 off coloured meshes: kd * 1 is kd,
                         * the same bits as the loop below) */
                        for (unsigned j = 0; j < LANES; j++) {
                                for (unsigned k = 0; k < 3; k++) {
                                        float d = bm->p.kd[k] * b->col[k][j] * fd[j] * ll->li[k][j];
                                        float sp = bm->p.ks[k] * fs[j] * ll->li[k][j];

                                        b->cur[ACC_DIFFUSE + k][j] += sel[j] ? d : 0.0f;
                                        if (bm->has_specular)
                                                b->cur[ACC_SPECULAR + k][j] += sel[j] ? sp : 0.0f;
                                }
                        }
                        continue;
                }
                /* cur += sel ? kd fd li : 0 (and ks fs li), four lanes per
                 * SSE operation: the same products and sums per lane (the
                 * mask gives +0 where sel does); the material's
                 * coefficients in registers, not re-read after each store */
                for (unsigned k = 0; k < 3; k++) {
                        const __m128 kd = _mm_set1_ps(bm->p.kd[k]), ks = _mm_set1_ps(bm->p.ks[k]);
                        const bool spec = bm->has_specular;
                        float *cd = b->cur[ACC_DIFFUSE + k], *cs = b->cur[ACC_SPECULAR + k];
                        const float *lk = ll->li[k];

                        for (unsigned j = 0; j < LANES; j += 4) {
                                const __m128 msk = _mm_castsi128_ps(_mm_load_si128((const __m128i *)&sel[j]));
                                const __m128 lj = _mm_loadu_ps(lk + j);

                                _mm_store_ps(cd + j, _mm_add_ps(_mm_load_ps(cd + j),
                                                                _mm_and_ps(msk, _mm_mul_ps(_mm_mul_ps(kd, _mm_load_ps(fd + j)), lj))));
                                if (spec)
                                        _mm_store_ps(cs + j,
                                                     _mm_add_ps(_mm_load_ps(cs + j),
                                                                _mm_and_ps(msk, _mm_mul_ps(_mm_mul_ps(ks, _mm_load_ps(fs + j)), lj))));
                        }
                }
        }
}

/* Checks this sample of every lane and, with several samples, adds it to
 * the sums. Non-finite samples (a NaN from degenerate input) are counted
 * and dropped, never stored. */
static void finish_sample(const struct render_ctx *ctx, struct block *b, struct render_counters *c)
{
        float z[LANES] = { 0 };
        uint64_t samples = 0, nonfinite = 0;

        /* x - x is 0 for finite x and NaN for NaN/Inf: one branch-free
         * pass instead of isfinite() per channel. */
        for (unsigned k = 0; k < b->nacc; k++)
                for (unsigned i = 0; i < LANES; i++)
                        z[i] += b->cur[k][i] - b->cur[k][i];
        /* (counted in locals: c could alias the block for the compiler) */
        for (unsigned i = 0; i < LANES; i++) {
                samples += b->valid[i] != 0;
                if (b->valid[i] && z[i] != 0.0f) {
                        nonfinite++;
                        for (unsigned k = 0; k < ACC_N; k++)
                                b->cur[k][i] = 0.0f;
                }
        }
        c->samples += samples;
        c->nonfinite += nonfinite;
        if (ctx->plan.spp == 1)
                return; /* stored straight from cur */
        for (unsigned k = 0; k < b->nacc; k++)
                for (unsigned i = 0; i < LANES; i++)
                        b->acc[k][i] += b->cur[k][i];
}

/* The albedo layer of the block's lanes without vertex colours:
 * render_albedo_lookup four lanes per SSE operation (cos_o = 0 - N.dir
 * term by term, the clamp, the table index and fraction, the
 * interpolation: the same operations in the same order per lane, so the
 * same bits); the table rows are read per lane. Lanes without a hit get
 * 0 (their material and index are set to 0 before the reads, so every
 * read is inside the table). */
static void albedo_lanes(const struct render_ctx *ctx, struct block *b)
{
        const __m128 zero = _mm_setzero_ps(), one = _mm_set1_ps(1.0f), nm1 = _mm_set1_ps((float)(ALBEDO_TABLE_N - 1));
        const __m128i last = _mm_set1_epi32(ALBEDO_TABLE_N - 2);
        const float *tab = ctx->albedo;

        for (unsigned i = 0; i < LANES; i += 4) {
                const __m128i hi = _mm_loadu_si128((const __m128i *)(const void *)&b->has_hit[i]);
                const __m128 h = _mm_castsi128_ps(hi);
                __m128 cos_o = zero, c, x, f, a[6];
                __m128i ix;
                uint32_t idx[4] __attribute__((aligned(16))), mat[4] __attribute__((aligned(16)));
                float row[6][4] __attribute__((aligned(16)));

                for (unsigned k = 0; k < 3; k++)
                        cos_o = _mm_sub_ps(cos_o, _mm_mul_ps(_mm_loadu_ps(&b->N[k][i]), _mm_loadu_ps(&b->dir[k][i])));
                c = _mm_and_ps(_mm_cmpgt_ps(cos_o, zero), cos_o);   /* c > 0 ? c : 0 (NaN -> 0) */
                c = _mm_and_ps(h, c);                               /* (no hit: 0) */
                x = _mm_mul_ps(_mm_min_ps(c, one), nm1);            /* (c < 1 ? c : 1) * (N - 1) */
                ix = _mm_cvttps_epi32(x);                           /* (unsigned)x: x in [0, N - 1] */
                {
                        /* i >= N - 1 ? N - 2 : i */
                        const __m128i big = _mm_cmpgt_epi32(ix, last);

                        ix = _mm_or_si128(_mm_and_si128(big, last), _mm_andnot_si128(big, ix));
                }
                f = _mm_sub_ps(x, _mm_cvtepi32_ps(ix));
                _mm_store_si128((__m128i *)(void *)idx, ix);
                _mm_store_si128((__m128i *)(void *)mat,
                                _mm_and_si128(hi, _mm_loadu_si128((const __m128i *)(const void *)&b->mat[i])));
                for (unsigned j = 0; j < 4; j++) {
                        const float *r = tab + ((size_t)mat[j] * ALBEDO_TABLE_N + idx[j]) * 3;

                        for (unsigned k = 0; k < 6; k++)
                                row[k][j] = r[k];
                }
                for (unsigned k = 0; k < 6; k++)
                        a[k] = _mm_load_ps(row[k]);
                for (unsigned k = 0; k < 3; k++)
                        _mm_store_ps(&b->cur[ACC_ALBEDO + k][i],
                                     _mm_and_ps(h, _mm_add_ps(a[k], _mm_mul_ps(f, _mm_sub_ps(a[k + 3], a[k])))));
        }
}

/* Geometry-only terms: alpha, depth, normal, ambient, albedo; a miss sees
 * the environment. */
static void shade_surface(const struct render_ctx *ctx, struct block *b)
{
        const struct render_plan *p = &ctx->plan;
        const float env[3] = { ctx->env[0], ctx->env[1], ctx->env[2] }; /* (not re-read after each store) */

        /* four lanes per SSE operation, by the has_hit masks (-1 / 0):
         * the values of the per-lane selections */
        for (unsigned i = 0; i < LANES; i += 4) {
                const __m128 h = _mm_castsi128_ps(_mm_loadu_si128((const __m128i *)(const void *)&b->has_hit[i]));

                _mm_store_ps(&b->cur[ACC_BEAUTY + 3][i], _mm_and_ps(h, _mm_set1_ps(1.0f)));
                for (unsigned k = 0; k < 3; k++)
                        _mm_store_ps(&b->cur[ACC_BEAUTY + k][i], _mm_andnot_ps(h, _mm_set1_ps(env[k])));
        }
        if (p->ambient) {
                for (unsigned i = 0; i < LANES; i++) {
                        if (!b->has_hit[i])
                                continue;
                        for (unsigned k = 0; k < 3; k++)
                                b->cur[ACC_BEAUTY + k][i] = ctx->req->ambient[k] *
                                                            (p->vertex_colors ? ctx->mats[b->mat[i]].p.kd[k] * b->col[k][i]
                                                                              : ctx->mats[b->mat[i]].p.kd[k]);
                }
        }
        if (b->nacc == ACC_ALBEDO)
                return;
        for (unsigned i = 0; i < LANES; i += 4) {
                const __m128 h = _mm_castsi128_ps(_mm_loadu_si128((const __m128i *)(const void *)&b->has_hit[i]));

                _mm_store_ps(&b->cur[ACC_DEPTH][i], _mm_and_ps(h, _mm_loadu_ps(&b->t[i])));
                for (unsigned k = 0; k < 3; k++)
                        _mm_store_ps(&b->cur[ACC_NORMAL + k][i], _mm_and_ps(h, _mm_loadu_ps(&b->N[k][i])));
        }
        if ((p->layers & IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)) && !p->vertex_colors) {
                albedo_lanes(ctx, b);
        } else if (p->layers & IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO)) {
                for (unsigned i = 0; i < LANES; i++) {
                        float a[3] = { 0, 0, 0 }, cos_o = 0.0f;

                        if (b->has_hit[i]) {
                                for (unsigned k = 0; k < 3; k++)
                                        cos_o -= b->N[k][i] * b->dir[k][i];
                                render_albedo_lookup(ctx, b->mat[i], cos_o, a);
                                /* kd + ks A tabulated: kd c + ks A = that + kd (c - 1) */
                                for (unsigned k = 0; p->vertex_colors && k < 3; k++)
                                        a[k] += ctx->mats[b->mat[i]].p.kd[k] * (b->col[k][i] - 1.0f);
                        }
                        for (unsigned k = 0; k < 3; k++)
                                b->cur[ACC_ALBEDO + k][i] = a[k];
                }
        }
}

static void shade_block(const struct render_ctx *ctx, struct block *b, struct render_counters *c)
{
        const struct render_plan *p = &ctx->plan;

        memset(b->cur, 0, sizeof(b->cur[0]) * b->nacc);
        shade_surface(ctx, b);
        if (b->hits) {
                for (uint32_t l = 0; l < p->light_count; l++) {
                        struct light_lanes ll;

                        sample_light(ctx, l, b, &ll);
                        if (p->lights[l].shadow_rays)
                                shadow_rays(ctx, b, &ll, c);
                        shade_light(ctx, b, &ll);
                }
        }
        for (unsigned k = 0; k < 3; k++)
                for (unsigned i = 0; i < LANES; i++)
                        b->cur[ACC_BEAUTY + k][i] += b->cur[ACC_DIFFUSE + k][i] + b->cur[ACC_SPECULAR + k][i];
}

static void shade_sample(const struct render_ctx *ctx, struct block *b, struct render_counters *c)
{
        shade_block(ctx, b, c);
        finish_sample(ctx, b, c);
}

/* A block no camera ray of which hit anything, at 1 spp: every lane's
 * sample is what shade_block makes of a miss (the environment, alpha,
 * depth, normal, albedo, diffuse and specular 0, beauty = env + (0 + 0)),
 * set without the hit-point, lighting and finiteness passes (env is
 * finite: checked per tile). Only the channels store_block reads are set:
 * the first nch (4 for a beauty-only image). */
static bool block_hit(const struct block *b)
{
        for (unsigned i = 0; i < LANES; i++)
                if (b->has_hit[i])
                        return true;
        return false;
}

static void miss_block(struct block *b, const float env[3], unsigned nch)
{
        for (unsigned k = 0; k < nch; k++)
                for (unsigned i = 0; i < LANES; i++)
                        b->cur[k][i] = k < 3 ? env[k] : 0.0f;
}

/* The lanes of the 4x4 block at (bx, by) inside a tile ending at (x1,
 * y1): pixel coordinates and valid masks, four lanes per SSE operation
 * (pixel coordinates fit int32). Returns the number of valid lanes. */
static unsigned block_lanes(struct block *b, uint32_t bx, uint32_t by, uint32_t x1, uint32_t y1)
{
        const __m128i px = _mm_add_epi32(_mm_set1_epi32((int32_t)bx), _mm_setr_epi32(0, 1, 2, 3));
        const __m128i vx = _mm_cmplt_epi32(px, _mm_set1_epi32((int32_t)x1));
        const uint32_t nx = x1 - bx < 4 ? x1 - bx : 4, ny = y1 - by < 4 ? y1 - by : 4;

        for (unsigned r = 0; r < 4; r++) {
                _mm_storeu_si128((__m128i *)&b->px[4 * r], px);
                _mm_storeu_si128((__m128i *)&b->py[4 * r], _mm_set1_epi32((int32_t)(by + r)));
                _mm_storeu_si128((__m128i *)&b->valid[4 * r], r < ny ? vx : _mm_setzero_si128());
        }
        return nx * ny;
}

/* One layer of a translucent render into the composite: the surface each
 * active lane hit, shaded as if opaque (cur), enters with weight w * a
 * (a its opacity; the background a miss sees with weight w, alpha 0),
 * and the ray goes on with w * (1 - a). N and Z are those of the first
 * surface. Returns the lanes that go on (valid). */
static unsigned composite_layer(const struct render_ctx *ctx, struct block *b, float comp[ACC_N][LANES],
                                float w[LANES], uint32_t layer, struct render_counters *c)
{
        float av[LANES] __attribute__((aligned(16)));
        const unsigned nacc = b->nacc, nlin = nacc < ACC_NORMAL ? nacc : ACC_NORMAL;
        const __m128 eps = _mm_set1_ps(ctx->scene->ray_eps), one = _mm_set1_ps(1.0f), zero = _mm_setzero_ps();
        unsigned more = 0;

        /* each lane's opacity (1 for a miss and off the active lanes) */
        for (unsigned i = 0; i < LANES; i++) {
                float a = 1.0f;

                if (b->valid[i] && b->has_hit[i]) {
                        a = ctx->opacity[render_material_slot(ctx, b->mat[i])];
                        if (a < 1.0f && layer >= ctx->plan.max_layers) {
                                c->truncated++;
                                a = 1.0f; /* documented truncation: the last one takes the rest */
                        }
                }
                av[i] = a;
        }
        /* Four lanes per SSE operation: the same products and sums per
         * lane as one lane at a time; the lanes that are not active keep
         * their values (a blend, not + 0, which would turn -0 into +0). */
        for (unsigned i = 0; i < LANES; i += 4) {
                const __m128 act = _mm_castsi128_ps(
                        _mm_xor_si128(_mm_cmpeq_epi32(_mm_loadu_si128((const __m128i *)(const void *)&b->valid[i]),
                                                      _mm_setzero_si128()),
                                      _mm_set1_epi32(-1)));
                const __m128 hit = _mm_castsi128_ps(_mm_loadu_si128((const __m128i *)(const void *)&b->has_hit[i]));
                const __m128 a = _mm_load_ps(&av[i]), wi = _mm_loadu_ps(&w[i]), wa = _mm_mul_ps(wi, a);
                __m128 wn, go;
                int gm;

                if (!_mm_movemask_ps(act))
                        continue;
                for (unsigned k = 0; k < 3; k++) {
                        const __m128 old = _mm_load_ps(&comp[ACC_BEAUTY + k][i]);
                        const __m128 nv = _mm_add_ps(old, _mm_mul_ps(wa, _mm_load_ps(&b->cur[ACC_BEAUTY + k][i])));

                        _mm_store_ps(&comp[ACC_BEAUTY + k][i], _mm_or_ps(_mm_and_ps(act, nv), _mm_andnot_ps(act, old)));
                }
                {
                        const __m128 old = _mm_load_ps(&comp[ACC_BEAUTY + 3][i]);
                        const __m128 nv = _mm_add_ps(old, _mm_and_ps(hit, wa));

                        _mm_store_ps(&comp[ACC_BEAUTY + 3][i], _mm_or_ps(_mm_and_ps(act, nv), _mm_andnot_ps(act, old)));
                }
                for (unsigned k = ACC_DIFFUSE; k < nlin; k++) {
                        const __m128 old = _mm_load_ps(&comp[k][i]);
                        const __m128 nv = _mm_add_ps(old, _mm_mul_ps(wa, _mm_load_ps(&b->cur[k][i])));

                        _mm_store_ps(&comp[k][i], _mm_or_ps(_mm_and_ps(act, nv), _mm_andnot_ps(act, old)));
                }
                if (layer == 0) {
                        for (unsigned k = ACC_NORMAL; k < nacc; k++)
                                _mm_store_ps(&comp[k][i], _mm_or_ps(_mm_and_ps(act, _mm_load_ps(&b->cur[k][i])),
                                                                    _mm_andnot_ps(act, _mm_load_ps(&comp[k][i]))));
                }
                wn = _mm_sub_ps(wi, wa);
                _mm_storeu_ps(&w[i], _mm_or_ps(_mm_and_ps(act, wn), _mm_andnot_ps(act, wi)));
                /* goes on: active, hit, a < 1 and w > 0 */
                go = _mm_and_ps(_mm_and_ps(act, hit), _mm_and_ps(_mm_cmplt_ps(a, one), _mm_cmpgt_ps(wn, zero)));
                gm = _mm_movemask_ps(go);
                _mm_storeu_si128((__m128i *)(void *)&b->valid[i],
                                 _mm_andnot_si128(_mm_castps_si128(act), _mm_loadu_si128((const __m128i *)(const void *)&b->valid[i])));
                if (gm) {
                        const __m128 tn = _mm_add_ps(_mm_loadu_ps(&b->t[i]), eps);

                        _mm_storeu_si128((__m128i *)(void *)&b->valid[i], _mm_castps_si128(go));
                        _mm_storeu_ps(&b->tnear[i], _mm_or_ps(_mm_and_ps(go, tn), _mm_andnot_ps(go, _mm_loadu_ps(&b->tnear[i]))));
                        more += (unsigned)(0x4332322132212110ull >> (4 * gm) & 0xf);
                }
        }
        return more;
}

/* Layered camera rays (render_priv.h isect_filter): per lane, the
 * translucent hits of its last traversal (lb), the kept opaque hit that
 * ended it (end, geom invalid: none) and where it started (from). */
struct layer_state {
        struct layer_buf lb;
        struct layer_hit end[LANES];
        float from[LANES];
        float ulo[LANES], uhi[LANES]; /* plan.clip_uniform: the kept interval */
        struct clip_ray cr[LANES];    /* plan.clip: lane i's when bit i of cr_ready is set */
        uint32_t cr_ready;
};

enum { PICK_MISS, PICK_HIT, PICK_TRACE };

/* Lane i's surface of the layer launched from T, as a closest-hit query
 * from T would find it: PICK_HIT with the hit, PICK_MISS, or PICK_TRACE
 * when the lane's record does not tell (trace again from T).
 *
 * Traced from T itself (fresh): the record is that query's own, so its
 * answer is the nearer of the first recorded hit and end (end on equal
 * distances). Traced from an earlier point: the first recorded hit at
 * t >= T, or end when that comes first and no dropped hit precedes it
 * (recorded hits precede every dropped one: the buffer keeps the
 * nearest); nothing past end was seen, so an end that T has passed (an
 * opaque surface within ray_eps behind the last layer, which the
 * closest-hit query steps over) means tracing again. */
static int layer_pick(const struct layer_state *ls, unsigned i, float T, struct layer_hit *out)
{
        const struct layer_hit *c = NULL, *e = &ls->end[i];
        const bool fresh = ls->from[i] == T, has_end = e->geom != RTC_INVALID_GEOMETRY_ID;
        const float lim = ls->lb.lim[i];

        if (ls->from[i] != ls->from[i])
                return PICK_TRACE; /* not traced yet */
        if (fresh) {
                c = ls->lb.n[i] ? &ls->lb.h[i][0] : NULL;
        } else {
                if (has_end && !(e->t >= T))
                        return PICK_TRACE;
                for (unsigned k = 0; k < ls->lb.n[i]; k++) {
                        if (ls->lb.h[i][k].t >= T) {
                                c = &ls->lb.h[i][k];
                                break;
                        }
                }
        }
        if (has_end && (!c || e->t <= c->t)) {
                if (!fresh && !(e->t <= lim))
                        return PICK_TRACE;
                *out = *e;
                return PICK_HIT;
        }
        if (c) {
                *out = *c;
                return PICK_HIT;
        }
        return lim == INFINITY || fresh ? PICK_MISS : PICK_TRACE;
}

/* The surfaces of this layer (b->tnear: where each lane's ray goes on)
 * into the block, as intersect_packet / intersect_clip would give them;
 * lanes whose record does not tell are traced again from there, all in
 * one query. Returns the number of rays traced. With miss_only (the
 * first layer of a block that miss_block will fill when nothing is hit)
 * and a query that met nothing on any lane, only has_hit is written (0),
 * as intersect_packet does: the caller reads nothing else. */
static unsigned layer_hits(const struct render_ctx *ctx, struct block *b, struct layer_state *ls, bool miss_only)
{
        const struct clip_set *cs = &ctx->clip;
        const bool clip = ctx->plan.clip, uni = ctx->plan.clip_uniform;
        struct RTCRayHit16 rh __attribute__((aligned(64)));
        int trace[LANES] __attribute__((aligned(64)));
        int res[LANES];
        struct layer_hit h[LANES];
        float tn[LANES], tf[LANES];
        unsigned ntrace = 0;

        for (unsigned i = 0; i < LANES; i++) {
                tn[i] = 0.0f; /* lanes not traced: defined values all the same */
                tf[i] = INFINITY;
        }
        for (unsigned pass = 0; pass < 2; pass++) {
                for (unsigned i = 0; i < LANES; i++) {
                        float T = b->tnear[i];

                        trace[i] = 0;
                        if (pass && res[i] != PICK_TRACE)
                                continue;
                        res[i] = PICK_MISS;
                        if (!b->valid[i])
                                continue;
                        tf[i] = INFINITY;
                        if (clip && uni) {
                                /* clip_uniform_range of [T, inf) */
                                if (ls->ulo[i] > T)
                                        T = ls->ulo[i];
                                if (ls->uhi[i] < tf[i])
                                        tf[i] = ls->uhi[i];
                                if (!(T <= tf[i]))
                                        continue;
                        }
                        res[i] = layer_pick(ls, i, T, &h[i]);
                        if (res[i] == PICK_TRACE) {
                                trace[i] = -1;
                                tn[i] = T;
                                ntrace++;
                        }
                }
                if (!ntrace || pass)
                        break;
                {
                        struct isect_filter xf;

                        isect_filter_arm(&xf, ctx, clip && !uni ? ls->cr : NULL, &ls->cr_ready, &ls->lb);
                        for (unsigned i = 0; i < LANES; i++) {
                                if (!trace[i])
                                        continue;
                                ls->lb.n[i] = 0;
                                ls->lb.lim[i] = INFINITY;
                                ls->from[i] = tn[i];
                        }
                        trace_lanes(ctx, &xf.ic, b, trace, tn, tf, &rh);
                        if (miss_only) {
                                /* No lane met anything: no opaque end
                                 * (ray16_fill leaves geomID invalid on
                                 * the lanes not traced) and nothing
                                 * recorded (n is 0 on every lane before
                                 * the first query). The picks below would
                                 * give PICK_MISS on every lane. */
                                const __m128i inv = _mm_set1_epi32((int)RTC_INVALID_GEOMETRY_ID);
                                __m128i any = _mm_loadu_si128((const __m128i *)(const void *)ls->lb.n);

                                for (unsigned i = 0; i < LANES; i += 4)
                                        any = _mm_or_si128(
                                                any, _mm_xor_si128(_mm_load_si128((const __m128i *)&rh.hit.geomID[i]), inv));
                                if (_mm_movemask_epi8(_mm_cmpeq_epi8(any, _mm_setzero_si128())) == 0xffff) {
                                        _mm_storeu_si128((__m128i *)(void *)&b->has_hit[0], _mm_setzero_si128());
                                        _mm_storeu_si128((__m128i *)(void *)&b->has_hit[4], _mm_setzero_si128());
                                        _mm_storeu_si128((__m128i *)(void *)&b->has_hit[8], _mm_setzero_si128());
                                        _mm_storeu_si128((__m128i *)(void *)&b->has_hit[12], _mm_setzero_si128());
                                        return ntrace;
                                }
                        }
                        for (unsigned i = 0; i < LANES; i++) {
                                struct layer_hit *e = &ls->end[i];

                                if (!trace[i])
                                        continue;
                                e->geom = rh.hit.geomID[i];
                                e->t = rh.ray.tfar[i];
                                e->u = rh.hit.u[i];
                                e->v = rh.hit.v[i];
                                e->ng[0] = rh.hit.Ng_x[i];
                                e->ng[1] = rh.hit.Ng_y[i];
                                e->ng[2] = rh.hit.Ng_z[i];
                                e->prim = rh.hit.primID[i];
                        }
                }
        }
        for (unsigned i = 0; i < LANES; i++) {
                bool hit = res[i] == PICK_HIT;

                b->has_hit[i] = hit ? -1 : 0;
                b->cap[i] = 0;
                b->t[i] = hit ? h[i].t : INFINITY;
                for (unsigned k = 0; k < 3; k++)
                        b->ng[k][i] = hit ? h[i].ng[k] : 0.0f;
                b->u[i] = hit ? h[i].u : 0.0f;
                b->v[i] = hit ? h[i].v : 0.0f;
                b->geom[i] = hit ? h[i].geom : RTC_INVALID_GEOMETRY_ID;
                b->prim[i] = hit ? h[i].prim : 0;
                if (hit && clip) {
                        const float w[3] = { b->dir[0][i], b->dir[1][i], b->dir[2][i] };
                        float ng[3] = { h[i].ng[0], h[i].ng[1], h[i].ng[2] }, t, n[3];
                        uint32_t m = ctx->scene->geoms[h[i].geom].material;

                        if (clip_cap(cs, lane_clip_ray(ctx, b, i, ls->cr, &ls->cr_ready), m, ng, w, b->tnear[i], &t,
                                     n)) {
                                b->t[i] = t;
                                for (unsigned k = 0; k < 3; k++)
                                        b->ng[k][i] = n[k];
                                b->cap[i] = cs->cap_base + m;
                        }
                }
        }
        return ntrace;
}

/* A sample of a render with translucent materials: each lane's surfaces
 * front to back, composited in that order (so no triangle order, tile or
 * thread count changes a bit). The camera ray is traced once through its
 * translucent layers (layer_hits: the context filter writes them down,
 * the first opaque surface ends the query) and traced again only past
 * what its record holds; each surface is then shaded as before. At 1 spp
 * a block whose rays all miss is what miss_block makes of it (the same
 * bits as compositing the background with weight 1); returns true then. */
#ifdef CAMERA_HAVE_PACKET16
__attribute__((target("avx512f,popcnt"))) static void shade_layer16(const struct render_ctx *ctx, struct block *b,
                                                                    struct render_counters *c);
__attribute__((target("avx512f,popcnt"))) static void finish_sample16(const struct render_ctx *ctx, struct block *b,
                                                                      struct render_counters *c);
#endif

/* wide: shade_layer16 and finish_sample16 instead of make_hits,
 * shade_block and finish_sample (the same bits): only on AVX-512 CPUs
 * (cpu_avx512f) and for scenes without vertex colours. */
static bool layered_sample(const struct render_ctx *ctx, struct block *b, bool miss_fast, const float env[3],
                           unsigned miss_ch, struct render_counters *c, struct layer_state *pre, bool wide)
{
        float comp[ACC_N][LANES] __attribute__((aligned(64)));
        struct layer_state own, *const ls = pre ? pre : &own;
        float w[LANES];
        int valid[LANES];

        memset(comp, 0, sizeof(comp[0]) * b->nacc); /* the channels composite_layer and the copy below use */
        if (!pre) {
                ls->cr_ready = 0;
                memset(ls->lb.n, 0, sizeof(ls->lb.n));
        }
        /* four lanes per SSE store (this runs for every block, background
         * ones included; scalar, each store reloaded b's fields:
         * -fno-strict-aliasing) */
        for (unsigned i = 0; i < LANES; i += 4) {
                _mm_storeu_si128((__m128i *)(void *)&valid[i], _mm_loadu_si128((const __m128i *)(const void *)&b->valid[i]));
                _mm_storeu_ps(&w[i], _mm_set1_ps(1.0f));
                _mm_storeu_ps(&b->tnear[i], _mm_setzero_ps());
                if (!pre) {
                        _mm_storeu_ps(&ls->from[i], _mm_set1_ps(NAN)); /* nothing traced yet */
                        _mm_storeu_ps(&ls->lb.lim[i], _mm_set1_ps(INFINITY));
                }
        }
        for (unsigned i = 0; i < LANES && !pre; i++)
                ls->end[i].geom = RTC_INVALID_GEOMETRY_ID;
        if (ctx->plan.clip_uniform) {
                for (unsigned i = 0; i < LANES; i++) {
                        int e;

                        if (valid[i])
                                clip_interval(lane_clip_ray(ctx, b, i, ls->cr, &ls->cr_ready), ctx->clip.uniform_mask,
                                              &ls->ulo[i], &ls->uhi[i], &e);
                }
        }
        for (uint32_t layer = 0;; layer++) {
                unsigned traced = layer_hits(ctx, b, ls, layer == 0 && miss_fast);

                for (unsigned i = 0; i < LANES; i++) {
                        if (layer == 0)
                                c->primary += b->valid[i] != 0;
                }
                if (layer)
                        c->secondary += traced;
                if (layer == 0 && miss_fast && !block_hit(b)) {
                        for (unsigned i = 0; i < LANES; i++)
                                c->samples += b->valid[i] != 0;
                        miss_block(b, env, miss_ch);
                        return true;
                }
#ifdef CAMERA_HAVE_PACKET16
                if (wide) {
                        shade_layer16(ctx, b, c);
                } else
#endif
                {
                        make_hits(ctx, b);
                        shade_block(ctx, b, c);
                }
                if (!composite_layer(ctx, b, comp, w, layer, c))
                        break;
        }
        for (unsigned i = 0; i < LANES; i++) {
                b->valid[i] = valid[i];
                b->tnear[i] = 0.0f;
        }
        memcpy(b->cur, comp, sizeof(comp[0]) * b->nacc);
#ifdef CAMERA_HAVE_PACKET16
        if (wide)
                finish_sample16(ctx, b, c);
        else
#endif
                finish_sample(ctx, b, c);
        (void)wide;
        return false;
}

/* Four pixels of a three-channel layer from SoA lanes x, y, z:
 * x0 y0 z0 x1 | y1 z1 x2 y2 | z2 x3 y3 z3. */
static inline void store_row3(float *px, const float *x, const float *y, const float *z)
{
        __m128 r = _mm_load_ps(x), g = _mm_load_ps(y), bl = _mm_load_ps(z);
        __m128 lo = _mm_unpacklo_ps(r, g), hi = _mm_unpackhi_ps(r, g); /* x0 y0 x1 y1, x2 y2 x3 y3 */
        __m128 t0 = _mm_shuffle_ps(bl, lo, _MM_SHUFFLE(3, 2, 0, 0));   /* z0 z0 x1 y1 */
        __m128 t1 = _mm_shuffle_ps(lo, bl, _MM_SHUFFLE(1, 1, 3, 3));   /* y1 y1 z1 z1 */
        __m128 t2 = _mm_shuffle_ps(bl, hi, _MM_SHUFFLE(2, 2, 2, 2));   /* z2 z2 x3 x3 */
        __m128 t3 = _mm_shuffle_ps(hi, bl, _MM_SHUFFLE(3, 3, 3, 3));   /* y3 y3 z3 z3 */

        _mm_storeu_ps(px, _mm_shuffle_ps(lo, t0, _MM_SHUFFLE(2, 0, 1, 0)));
        _mm_storeu_ps(px + 4, _mm_shuffle_ps(t1, hi, _MM_SHUFFLE(1, 0, 2, 0)));
        _mm_storeu_ps(px + 8, _mm_shuffle_ps(t2, t3, _MM_SHUFFLE(2, 0, 2, 0)));
}

/* Where store_block writes layer l: pixel (x, y) of the full frame at
 * base[l] + (y - y_ref) * stride[l] + (x - x_ref) * channels. Large
 * images: the layers other than beauty go to a strip of the tile (4 rows,
 * in cache) that is copied out with streaming stores once its blocks are
 * done (flush_strip): full lines, written without first reading them from
 * memory. The beauty layer of such images is streamed a block row at a
 * time (a row is one 64-byte line of 4 RGBA pixels; beauty64: in one
 * 64-byte store, store_beauty_rows64), smaller images' beauty with
 * ordinary stores. */
struct store_dst {
        float *base[IMAGE_LAYER_COUNT];
        size_t stride[IMAGE_LAYER_COUNT];
        uint32_t x_ref[IMAGE_LAYER_COUNT], y_ref[IMAGE_LAYER_COUNT];
        bool stream_beauty;
        bool beauty64;  /* stream_beauty, AVX-512F, rows 64-byte aligned: store_beauty_rows64 */
};

static const unsigned layer_base[IMAGE_LAYER_COUNT] = {
        ACC_BEAUTY, ACC_DIFFUSE, ACC_SPECULAR, ACC_ALBEDO, ACC_NORMAL, ACC_DEPTH,
};
static const unsigned layer_nch[IMAGE_LAYER_COUNT] = { 4, 3, 3, 3, 3, 1 };

/* Images of at least this many pixels use streaming stores (smaller ones
 * are better left in the caches for the encoder). */
#define STREAM_MIN_PIXELS (512u * 512u)

/* Four beauty pixels (one 64-byte line when px is aligned): streamed
 * where d asks for it, else ordinary stores. */
static inline void store_beauty4(const struct store_dst *d, float *px, __m128 p0, __m128 p1, __m128 p2, __m128 p3)
{
        if (d->stream_beauty && !((uintptr_t)px & 63)) {
                _mm_stream_ps(px, p0);
                _mm_stream_ps(px + 4, p1);
                _mm_stream_ps(px + 8, p2);
                _mm_stream_ps(px + 12, p3);
                return;
        }
        _mm_storeu_ps(px, p0);
        _mm_storeu_ps(px + 4, p1);
        _mm_storeu_ps(px + 8, p2);
        _mm_storeu_ps(px + 12, p3);
}

#ifdef STREAM_WIDE
/* The 4 beauty rows of a full block at px (64-byte aligned, rows stride
 * floats apart, stride a multiple of 16), one 64-byte streaming store a
 * row: the pixels store_beauty4 would stream four at a time from the
 * same transposes (cur: the block's beauty channels; NULL: every pixel
 * bg). One store-buffer entry a line instead of four: the lines wait for
 * memory in the store buffer, and the next block's camera packet and
 * Embree's own stores queue behind them (measured in docs/render.md,
 * "Against the floor"). */
__attribute__((target("avx512f"))) static void store_beauty_rows64(float *px, size_t stride, const float (*cur)[LANES],
                                                                   __m128 bg)
{
        if (!cur) {
                const __m512 v = _mm512_broadcast_f32x4(bg);

                for (unsigned r = 0; r < 4; r++)
                        _mm512_stream_ps(px + r * stride, v);
                return;
        }
        for (unsigned r = 0; r < LANES; r += 4, px += stride) {
                __m128 cr = _mm_load_ps(&cur[ACC_BEAUTY][r]), cg = _mm_load_ps(&cur[ACC_BEAUTY + 1][r]);
                __m128 cb = _mm_load_ps(&cur[ACC_BEAUTY + 2][r]), ca = _mm_load_ps(&cur[ACC_BEAUTY + 3][r]);
                __m512 v;

                _MM_TRANSPOSE4_PS(cr, cg, cb, ca);
                v = _mm512_castps128_ps512(cr);
                v = _mm512_insertf32x4(v, cg, 1);
                v = _mm512_insertf32x4(v, cb, 2);
                v = _mm512_insertf32x4(v, ca, 3);
                _mm512_stream_ps(px, v);
        }
}
#endif

/* Writes the block's pixels: straight from the sample with spp 1, else
 * the mean; only the layers the request has. */
static void store_block(const struct render_ctx *ctx, const struct block *b, const struct store_dst *d)
{
        double inv = 1.0 / ctx->plan.spp;

        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                float *layer = d->base[l];
                const unsigned nc = layer_nch[l], b0 = layer_base[l];
                const size_t stride = d->stride[l];
                const uint32_t xr = d->x_ref[l], yr = d->y_ref[l];
                unsigned first = 0;

                if (!layer)
                        continue;
                /* Beauty at 1 spp, rows of the block inside the tile: a 4x4
                 * transpose turns 4 lanes x RGBA into 4 pixels (one
                 * store each). */
                if (l == IMAGE_LAYER_BEAUTY && ctx->plan.spp == 1) {
                        for (; first < LANES && b->valid[first + 3]; first += 4) {
                                __m128 r = _mm_load_ps(&b->cur[ACC_BEAUTY][first]);
                                __m128 g = _mm_load_ps(&b->cur[ACC_BEAUTY + 1][first]);
                                __m128 bl = _mm_load_ps(&b->cur[ACC_BEAUTY + 2][first]);
                                __m128 a = _mm_load_ps(&b->cur[ACC_BEAUTY + 3][first]);
                                float *px = layer + (size_t)(b->py[first] - yr) * stride + (size_t)(b->px[first] - xr) * 4;

                                _MM_TRANSPOSE4_PS(r, g, bl, a);
                                store_beauty4(d, px, r, g, bl, a);
                        }
                }
                /* Other layers at 1 spp: a full row of the block is 4
                 * consecutive pixels, one pointer for all of them; three
                 * channels are interleaved in registers (3 stores of 4
                 * floats), depth is one store. */
                if (ctx->plan.spp == 1 && l != IMAGE_LAYER_BEAUTY) {
                        for (; first < LANES && b->valid[first + 3]; first += 4) {
                                float *px = layer + (size_t)(b->py[first] - yr) * stride + (size_t)(b->px[first] - xr) * nc;

                                if (nc == 3)
                                        store_row3(px, &b->cur[b0][first], &b->cur[b0 + 1][first],
                                                   &b->cur[b0 + 2][first]);
                                else
                                        _mm_storeu_ps(px, _mm_load_ps(&b->cur[b0][first]));
                        }
                }
                for (unsigned i = first; i < LANES; i++) {
                        float *px;

                        if (!b->valid[i])
                                continue;
                        px = layer + (size_t)(b->py[i] - yr) * stride + (size_t)(b->px[i] - xr) * nc;
                        if (ctx->plan.spp == 1) {
                                for (unsigned k = 0; k < nc; k++)
                                        px[k] = b->cur[b0 + k][i];
                                continue;
                        }
                        for (unsigned k = 0; k < nc; k++)
                                px[k] = (float)(b->acc[b0 + k][i] * inv);
                }
        }
}

/* A block with all 16 lanes valid at 1 spp: the stores store_block makes
 * of it, with each layer's row pointer computed once. */
static void store_block1(const struct block *b, const struct store_dst *d)
{
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                const unsigned nc = layer_nch[l], b0 = layer_base[l];
                const size_t stride = d->stride[l];
                float *px;

                if (!d->base[l])
                        continue;
                px = d->base[l] + (size_t)(b->py[0] - d->y_ref[l]) * stride + (size_t)(b->px[0] - d->x_ref[l]) * nc;
#ifdef STREAM_WIDE
                if (l == IMAGE_LAYER_BEAUTY && d->beauty64 && !((uintptr_t)px & 63)) {
                        store_beauty_rows64(px, stride, (const float (*)[LANES])b->cur, _mm_setzero_ps());
                        continue;
                }
#endif
                for (unsigned r = 0; r < LANES; r += 4, px += stride) {
                        if (l == IMAGE_LAYER_BEAUTY) {
                                __m128 cr = _mm_load_ps(&b->cur[ACC_BEAUTY][r]);
                                __m128 cg = _mm_load_ps(&b->cur[ACC_BEAUTY + 1][r]);
                                __m128 cb = _mm_load_ps(&b->cur[ACC_BEAUTY + 2][r]);
                                __m128 ca = _mm_load_ps(&b->cur[ACC_BEAUTY + 3][r]);

                                _MM_TRANSPOSE4_PS(cr, cg, cb, ca);
                                store_beauty4(d, px, cr, cg, cb, ca);
                        } else if (nc == 3) {
                                store_row3(px, &b->cur[b0][r], &b->cur[b0 + 1][r], &b->cur[b0 + 2][r]);
                        } else {
                                _mm_storeu_ps(px, _mm_load_ps(&b->cur[b0][r]));
                        }
                }
        }
}

/* A full block (16 valid lanes) at 1 spp that no camera ray hit: what
 * miss_block and store_block1 would store, without the block's channels
 * (beauty: the pixel bg = env + (0 + 0), alpha 0; every other layer 0).
 * With a strip (in_strip), only beauty: flush_strip writes the zeros of
 * the other layers (the caller marks the block in its miss mask). */
static void store_miss_block(const struct block *b, const struct store_dst *d, __m128 bg, bool in_strip)
{
        const __m128 zero = _mm_setzero_ps();

        for (unsigned l = 0; l < (in_strip ? 1u : IMAGE_LAYER_COUNT); l++) {
                const unsigned nc = layer_nch[l];
                const size_t stride = d->stride[l];
                float *px;

                if (!d->base[l])
                        continue;
                px = d->base[l] + (size_t)(b->py[0] - d->y_ref[l]) * stride + (size_t)(b->px[0] - d->x_ref[l]) * nc;
#ifdef STREAM_WIDE
                if (l == IMAGE_LAYER_BEAUTY && d->beauty64 && !((uintptr_t)px & 63)) {
                        store_beauty_rows64(px, stride, NULL, bg);
                        continue;
                }
#endif
                for (unsigned r = 0; r < 4; r++, px += stride) {
                        if (l == IMAGE_LAYER_BEAUTY) {
                                store_beauty4(d, px, bg, bg, bg, bg);
                                continue;
                        }
                        for (unsigned k = 0; k < 4 * nc; k += 4) /* 4 pixels of nc channels */
                                _mm_storeu_ps(px + k, zero);
                }
        }
}

#ifdef STREAM_WIDE
/* n16 lines of 16 floats from src to a 64-byte aligned dst, one 64-byte
 * streaming store per line (used where the CPU has AVX-512F: measured on
 * the development machine, 1.5-1.8x the rate of 16-byte streaming stores,
 * 76-78 GB/s against 42-50 GB/s, one thread). */
__attribute__((target("avx512f"))) static void stream_lines64(float *dst, const float *src, size_t n16)
{
        for (size_t i = 0; i < n16; i++)
                _mm512_stream_ps(dst + 16 * i, _mm512_loadu_ps(src + 16 * i));
}
#endif

/* n floats from src to dst, streaming stores where dst is 16-byte aligned
 * (64-byte lines with one store each where the CPU can). */
static void stream_copy(float *dst, const float *src, size_t n)
{
        size_t i = 0;

        for (; i < n && ((uintptr_t)(dst + i) & 15); i++)
                dst[i] = src[i];
#ifdef STREAM_WIDE
        if (cpu_avx512f()) {
                size_t m;

                for (; i + 4 <= n && ((uintptr_t)(dst + i) & 63); i += 4)
                        _mm_stream_ps(dst + i, _mm_loadu_ps(src + i));
                m = (n - i) / 16;
                stream_lines64(dst + i, src + i, m);
                i += 16 * m;
        }
#endif
        for (; i + 4 <= n; i += 4)
                _mm_stream_ps(dst + i, _mm_loadu_ps(src + i));
        for (; i < n; i++)
                dst[i] = src[i];
}

#ifdef STREAM_WIDE
__attribute__((target("avx512f"))) static void stream_zero64(float *dst, size_t n16)
{
        for (size_t i = 0; i < n16; i++)
                _mm512_stream_ps(dst + 16 * i, _mm512_setzero_ps());
}
#endif

/* n zero floats to dst, as stream_copy would copy them. */
static void stream_zero(float *dst, size_t n)
{
        size_t i = 0;

        for (; i < n && ((uintptr_t)(dst + i) & 15); i++)
                dst[i] = 0.0f;
#ifdef STREAM_WIDE
        if (cpu_avx512f()) {
                size_t m;

                for (; i + 4 <= n && ((uintptr_t)(dst + i) & 63); i += 4)
                        _mm_stream_ps(dst + i, _mm_setzero_ps());
                m = (n - i) / 16;
                stream_zero64(dst + i, m);
                i += 16 * m;
        }
#endif
        for (; i + 4 <= n; i += 4)
                _mm_stream_ps(dst + i, _mm_setzero_ps());
        for (; i < n; i++)
                dst[i] = 0.0f;
}

#ifdef STREAM_WIDE
/* flush_strip's stores where every row of every layer is whole 64-byte
 * lines at 64-byte aligned addresses: layer by layer, rows streamed from
 * the strip (or zeros), one 64-byte store a line (what stream_copy and
 * stream_zero store there, without their per-row alignment loops and
 * calls). */
__attribute__((target("avx512f"))) static void strip_out64(float *const dst[IMAGE_LAYER_COUNT],
                                                           const float *const src[IMAGE_LAYER_COUNT],
                                                           const size_t dstride[IMAGE_LAYER_COUNT],
                                                           const size_t sstride[IMAGE_LAYER_COUNT],
                                                           const size_t n16[IMAGE_LAYER_COUNT], unsigned rows, bool zero)
{
        for (unsigned l = 1; l < IMAGE_LAYER_COUNT; l++) {
                float *d = dst[l];
                const float *sp = src[l];

                if (!d)
                        continue;
                for (unsigned r = 0; r < rows; r++, d += dstride[l], sp += sstride[l])
                        for (size_t i = 0; i < n16[l]; i++)
                                _mm512_stream_ps(d + 16 * i, zero ? _mm512_setzero_ps() : _mm512_loadu_ps(sp + 16 * i));
        }
}
#endif

/* Copies the strip of rows [by, by + 4) of tile t into the image. Bit j
 * of missed: the full block in columns [4j, 4j + 4) of the tile saw only
 * the background (store_miss_block left its strip pixels unwritten): its
 * layers other than beauty are 0 there; a row whose blocks all missed is
 * streamed as zeros without reading the strip. Layer by layer, the 4 rows
 * of a layer one after the other: measured on this machine's AVX-512
 * streaming stores, 13 floats a pixel of a 1024^2 frame in 64x64 tiles
 * went out at 62-64 GB/s in this order against 44-47 GB/s row by row
 * with the 5 layers of each row in turn (docs/render.md, "Against the
 * floor"). */
static void flush_strip(const struct render_ctx *ctx, const struct tile_rect *t, uint32_t by,
                        const struct store_dst *d, uint64_t missed)
{
        const struct image *img = ctx->img;
        const uint32_t tw = t->x1 - t->x0, cols = (tw + 3) / 4;
        const unsigned rows = t->y1 - by < 4 ? t->y1 - by : 4;
        const bool all = tw % 4 == 0 && missed == (cols == 64 ? ~0ull : (1ull << cols) - 1);
        float *dst[IMAGE_LAYER_COUNT] = { NULL };
        const float *src[IMAGE_LAYER_COUNT] = { NULL };
        size_t dstride[IMAGE_LAYER_COUNT] = { 0 }, sstride[IMAGE_LAYER_COUNT] = { 0 }, n16[IMAGE_LAYER_COUNT] = { 0 };
        bool wide = ctx->avx512;

        for (unsigned l = 1; l < IMAGE_LAYER_COUNT; l++) {
                const unsigned nc = layer_nch[l];
                const size_t n = (size_t)tw * nc;

                if (!img->layers[l])
                        continue;
                dst[l] = img->layers[l] + ((size_t)(by - img->y0) * img->width + (t->x0 - img->x0)) * nc;
                src[l] = d->base[l];
                dstride[l] = (size_t)img->width * nc;
                sstride[l] = d->stride[l];
                n16[l] = n / 16;
                wide = wide && n % 16 == 0 && dstride[l] % 16 == 0 && !((uintptr_t)dst[l] & 63);
                if (all)
                        continue;
                for (unsigned r = 0; r < rows; r++)
                        for (uint64_t m = missed; m; m &= m - 1)
                                memset((float *)src[l] + r * sstride[l] + (size_t)__builtin_ctzll(m) * 4 * nc, 0,
                                       4 * nc * sizeof(float));
        }
#ifdef STREAM_WIDE
        if (wide) {
                strip_out64(dst, src, dstride, sstride, n16, rows, all);
                return;
        }
#endif
        for (unsigned l = 1; l < IMAGE_LAYER_COUNT; l++) {
                if (!dst[l])
                        continue;
                for (unsigned r = 0; r < rows; r++) {
                        if (all)
                                stream_zero(dst[l] + r * dstride[l], (size_t)tw * layer_nch[l]);
                        else
                                stream_copy(dst[l] + r * dstride[l], src[l] + r * sstride[l], (size_t)tw * layer_nch[l]);
                }
        }
}

/* The parts of a block that tile_primary16 leaves to code compiled for
 * the baseline ISA (noinline: inlined into an AVX-512 function, their
 * float arithmetic could be contracted into FMAs, other bits). */
static __attribute__((noinline)) void shade_hits(const struct render_ctx *ctx, struct block *b, struct render_counters *c)
{
        make_hits(ctx, b);
        shade_sample(ctx, b, c);
}

static __attribute__((noinline)) void store_other(const struct render_ctx *ctx, struct block *b, const struct store_dst *d,
                                                  bool miss, unsigned nvalid, __m128 bg, bool strip)
{
        if (miss)
                store_miss_block(b, d, bg, strip);
        else if (nvalid == LANES)
                store_block1(b, d);
        else
                store_block(ctx, b, d);
}

#ifdef CAMERA_HAVE_PACKET16
/* shade_hits for tile_primary16's blocks on scenes without vertex colours
 * (clipping and translucency never get there): make_hits, shade_block and
 * finish_sample with their per-lane passes sixteen lanes per AVX-512
 * operation instead of four per SSE one or one per scalar one, the same
 * operations in the same order per lane (fp-contract=off, the same
 * correctly rounded division and square root; masked moves give the +0
 * the SSE and-masks give), so the same bits (render_pipeline's
 * test_baseline_isa: the SSE / scalar code of shade_hits against this).
 * Lights other than directional and point, shadow rays, the ambient term,
 * the albedo layer and make_hits_rest (caps, smooth normals) run the
 * baseline helpers. perf at the bunny docs view (docs/render.md "The
 * seventh pass"): these passes were most of what the render spends above
 * the floor besides the BRDF kernel itself. */
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
__attribute__((target("avx512f"))) static inline uint32_t lane16(__m512i v, unsigned i)
{
        return (uint32_t)_mm_cvtsi128_si32(_mm512_castsi512_si128(_mm512_permutexvar_epi32(_mm512_set1_epi32((int)i), v)));
}

/* Returns the hit lanes' materials (0 elsewhere), as stored in b->mat:
 * the later passes take them from here, not from the masked store. */
__attribute__((target("avx512f,popcnt"))) static __m512i make_hits16(const struct render_ctx *ctx, struct block *b,
                                                                    __mmask16 hit)
{
        const __m512 zero = _mm512_setzero_ps(), one = _mm512_set1_ps(1.0f), mone = _mm512_set1_ps(-1.0f);
        const __m512i sign = _mm512_set1_epi32(INT32_MIN);
        const __m512 t = _mm512_loadu_ps(b->t);
        __m512 ng[3], d[3], len2, dot, side, len, inv;

        _Static_assert(sizeof(struct scene_geom) % 4 == 0 && offsetof(struct scene_geom, material) % 4 == 0,
                       "the material gather indexes scene_geom in 4-byte words");
        for (unsigned k = 0; k < 3; k++) {
                ng[k] = _mm512_loadu_ps(b->ng[k]);
                d[k] = _mm512_loadu_ps(b->dir[k]);
        }
        len2 = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(ng[0], ng[0]), _mm512_mul_ps(ng[1], ng[1])),
                             _mm512_mul_ps(ng[2], ng[2]));
        dot = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(ng[0], d[0]), _mm512_mul_ps(ng[1], d[1])),
                            _mm512_mul_ps(ng[2], d[2]));
        side = _mm512_mask_mov_ps(one, _mm512_cmp_ps_mask(dot, zero, _CMP_GT_OS), mone); /* dot > 0 ? -1 : 1 */
        len = _mm512_sqrt_ps(len2);
        inv = _mm512_maskz_div_ps(_mm512_cmp_ps_mask(len, zero, _CMP_GT_OS), side, len);
        for (unsigned k = 0; k < 3; k++) {
                const __m512 g = _mm512_mul_ps(ng[k], inv);

                _mm512_storeu_ps(b->P[k], _mm512_add_ps(_mm512_loadu_ps(b->org[k]), _mm512_mul_ps(t, d[k])));
                _mm512_storeu_ps(b->Ng[k], g);
                _mm512_storeu_ps(b->N[k], g);
                _mm512_storeu_ps(b->V[k], _mm512_castsi512_ps(_mm512_xor_si512(_mm512_castps_si512(d[k]), sign)));
        }
        /* geoms[geom].material of the hit lanes, one gather */
        {
                const __m512i w = _mm512_add_epi32(
                        _mm512_mullo_epi32(_mm512_loadu_si512(b->geom), _mm512_set1_epi32((int)(sizeof(struct scene_geom) / 4))),
                        _mm512_set1_epi32((int)(offsetof(struct scene_geom, material) / 4)));
                const __m512i mat = _mm512_mask_i32gather_epi32(_mm512_setzero_si512(), hit, w,
                                                                (const void *)ctx->scene->geoms, 4);

                _mm512_mask_storeu_epi32(b->mat, hit, mat);
                b->hits = (unsigned)__builtin_popcount((unsigned)hit);
                b->one_mat = !hit || !_mm512_mask_cmpneq_epi32_mask(
                                             hit, mat, _mm512_set1_epi32((int)lane16(mat, (unsigned)__builtin_ctz((unsigned)hit))));
                make_hits_rest(ctx, b);
                /* caps (clipping) change b->mat in make_hits_rest */
                return ctx->plan.clip ? _mm512_maskz_loadu_epi32(hit, b->mat) : mat;
        }
}

/* sample_light of a directional or point light (the SSE code of each,
 * sixteen lanes at a time). */
__attribute__((target("avx512f,popcnt"))) static void sample_light16(const struct light *l, const struct block *b,
                                                                     __mmask16 hit, struct light_lanes *ll)
{
        const __m512 zero = _mm512_setzero_ps();
        __mmask16 lit;

        if (l->type == LIGHT_DIRECTIONAL) {
                const __m512 w[3] = { _mm512_set1_ps(-l->dir[0]), _mm512_set1_ps(-l->dir[1]), _mm512_set1_ps(-l->dir[2]) };
                const bool bright = l->rgb[0] > 0 || l->rgb[1] > 0 || l->rgb[2] > 0;
                const __m512 nl = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(w[0], _mm512_loadu_ps(b->N[0])),
                                                              _mm512_mul_ps(w[1], _mm512_loadu_ps(b->N[1]))),
                                                _mm512_mul_ps(w[2], _mm512_loadu_ps(b->N[2])));

                lit = bright ? hit & _mm512_cmp_ps_mask(nl, zero, _CMP_GT_OS) : 0;
                for (unsigned k = 0; k < 3; k++) {
                        _mm512_storeu_ps(ll->wi[k], w[k]);
                        _mm512_storeu_ps(ll->li[k], _mm512_set1_ps(l->rgb[k]));
                }
                _mm512_storeu_ps(ll->dist, _mm512_set1_ps(INFINITY));
        } else {
                const __m512 one = _mm512_set1_ps(1.0f);
                __m512 d[3], wi[3], lv[3], d2, inv, nl;
                __mmask16 bright = 0;

                for (unsigned k = 0; k < 3; k++)
                        d[k] = _mm512_sub_ps(_mm512_set1_ps(l->pos[k]), _mm512_loadu_ps(b->P[k]));
                d2 = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(d[0], d[0]), _mm512_mul_ps(d[1], d[1])),
                                   _mm512_mul_ps(d[2], d[2]));
                inv = _mm512_div_ps(one, _mm512_sqrt_ps(d2));
                for (unsigned k = 0; k < 3; k++) {
                        wi[k] = _mm512_mul_ps(d[k], inv);
                        lv[k] = _mm512_div_ps(_mm512_mul_ps(_mm512_set1_ps(l->rgb[k]), one), d2);
                        bright |= _mm512_cmp_ps_mask(lv[k], zero, _CMP_GT_OS);
                }
                nl = _mm512_add_ps(_mm512_add_ps(_mm512_mul_ps(wi[0], _mm512_loadu_ps(b->N[0])),
                                                 _mm512_mul_ps(wi[1], _mm512_loadu_ps(b->N[1]))),
                                   _mm512_mul_ps(wi[2], _mm512_loadu_ps(b->N[2])));
                lit = hit & _mm512_cmp_ps_mask(d2, zero, _CMP_GT_OS) & _mm512_cmp_ps_mask(nl, zero, _CMP_GT_OS) & bright;
                for (unsigned k = 0; k < 3; k++) {
                        _mm512_storeu_ps(ll->wi[k], _mm512_maskz_mov_ps(lit, wi[k]));
                        _mm512_storeu_ps(ll->li[k], _mm512_maskz_mov_ps(lit, lv[k]));
                }
                _mm512_storeu_ps(ll->dist, _mm512_mul_ps(d2, inv));
        }
        _mm512_storeu_si512(ll->lit, _mm512_maskz_mov_epi32(lit, _mm512_set1_epi32(-1)));
        ll->nlit = (unsigned)__builtin_popcount((unsigned)lit);
}

/* shade_light without vertex colours: one batched BRDF call per material
 * among the lit lanes, in the same order (by first lit lane), the same
 * masked sums. */
__attribute__((target("avx512f,popcnt"))) static void shade_light16(const struct render_ctx *ctx, struct block *b,
                                                                    const struct light_lanes *ll, __m512i mat)
{
        const float *N[3] = { b->N[0], b->N[1], b->N[2] }, *V[3] = { b->V[0], b->V[1], b->V[2] };
        const float *L[3] = { ll->wi[0], ll->wi[1], ll->wi[2] };
        float fd[LANES] __attribute__((aligned(64))), fs[LANES] __attribute__((aligned(64)));
        const __m512i il = _mm512_loadu_si512(ll->lit);
        const __mmask16 lit = _mm512_test_epi32_mask(il, il);
        __mmask16 done = 0;

        while (lit & ~done) {
                const uint32_t m = lane16(mat, (unsigned)__builtin_ctz((unsigned)(lit & ~done)));
                const struct brdf_material *bm = &ctx->mats[m];
                const __mmask16 sel = b->one_mat ? lit : lit & _mm512_cmpeq_epi32_mask(mat, _mm512_set1_epi32((int)m));

                done |= sel;
                brdf_eval_cos_batch(bm, LANES, N, V, L, fd, fs);
                for (unsigned k = 0; k < 3; k++) {
                        const __m512 lk = _mm512_loadu_ps(ll->li[k]);
                        float *cd = b->cur[ACC_DIFFUSE + k], *cs = b->cur[ACC_SPECULAR + k];

                        _mm512_store_ps(cd, _mm512_add_ps(_mm512_load_ps(cd),
                                                          _mm512_maskz_mov_ps(sel, _mm512_mul_ps(_mm512_mul_ps(
                                                                  _mm512_set1_ps(bm->p.kd[k]), _mm512_load_ps(fd)), lk))));
                        if (bm->has_specular)
                                _mm512_store_ps(cs, _mm512_add_ps(_mm512_load_ps(cs),
                                                                  _mm512_maskz_mov_ps(sel, _mm512_mul_ps(_mm512_mul_ps(
                                                                          _mm512_set1_ps(bm->p.ks[k]), _mm512_load_ps(fs)), lk))));
                }
        }
}

/* albedo_lanes without vertex colours, sixteen lanes at a time (the
 * same operations per lane; the table rows by six gathers). */
__attribute__((target("avx512f"))) static void albedo_lanes16(const struct render_ctx *ctx, struct block *b,
                                                              __mmask16 hit, __m512i mat)
{
        const __m512 zero = _mm512_setzero_ps(), one = _mm512_set1_ps(1.0f);
        const __m512 nm1 = _mm512_set1_ps((float)(ALBEDO_TABLE_N - 1));
        __m512 cos_o = zero, c, x, f, a[6];
        __m512i ix, w;

        for (unsigned k = 0; k < 3; k++)
                cos_o = _mm512_sub_ps(cos_o, _mm512_mul_ps(_mm512_loadu_ps(b->N[k]), _mm512_loadu_ps(b->dir[k])));
        c = _mm512_maskz_mov_ps(hit & _mm512_cmp_ps_mask(cos_o, zero, _CMP_GT_OS), cos_o); /* c > 0 ? c : 0, no hit 0 */
        x = _mm512_mul_ps(_mm512_min_ps(c, one), nm1);
        ix = _mm512_min_epi32(_mm512_cvttps_epi32(x), _mm512_set1_epi32(ALBEDO_TABLE_N - 2));
        f = _mm512_sub_ps(x, _mm512_cvtepi32_ps(ix));
        /* (mat * N + idx) * 3: the row's first float; lanes without a hit read material 0's */
        w = _mm512_mullo_epi32(_mm512_add_epi32(_mm512_mullo_epi32(mat,
                                                                  _mm512_set1_epi32(ALBEDO_TABLE_N)),
                                                ix),
                               _mm512_set1_epi32(3));
        for (unsigned k = 0; k < 6; k++)
                a[k] = _mm512_i32gather_ps(_mm512_add_epi32(w, _mm512_set1_epi32((int)k)), ctx->albedo, 4);
        for (unsigned k = 0; k < 3; k++)
                _mm512_store_ps(b->cur[ACC_ALBEDO + k],
                                _mm512_maskz_mov_ps(hit, _mm512_add_ps(a[k], _mm512_mul_ps(f, _mm512_sub_ps(a[k + 3], a[k])))));
}

/* make_hits and shade_block for these blocks (also a translucent
 * layer's, from layered_sample under tile_layered16). */
__attribute__((target("avx512f,popcnt"))) static void shade_layer16(const struct render_ctx *ctx, struct block *b,
                                                                    struct render_counters *c)
{
        const struct render_plan *p = &ctx->plan;
        const __m512i hi = _mm512_loadu_si512(b->has_hit);
        const __mmask16 hit = _mm512_test_epi32_mask(hi, hi);
        const __m512 zero = _mm512_setzero_ps();

        const __m512i mat = make_hits16(ctx, b, hit);
        /* shade_block: shade_surface, then the lights */
        _mm512_store_ps(b->cur[ACC_BEAUTY + 3], _mm512_maskz_mov_ps(hit, _mm512_set1_ps(1.0f)));
        for (unsigned k = 0; k < 3; k++)
                _mm512_store_ps(b->cur[ACC_BEAUTY + k], _mm512_mask_mov_ps(_mm512_set1_ps(ctx->env[k]), hit, zero));
        for (unsigned k = ACC_BEAUTY + 4; k < b->nacc; k++)
                _mm512_store_ps(b->cur[k], zero);
        if (p->ambient) {
                for (unsigned i = 0; i < LANES; i++) {
                        if (!b->has_hit[i])
                                continue;
                        for (unsigned k = 0; k < 3; k++)
                                b->cur[ACC_BEAUTY + k][i] = ctx->req->ambient[k] * ctx->mats[b->mat[i]].p.kd[k];
                }
        }
        if (b->nacc != ACC_ALBEDO) {
                _mm512_store_ps(b->cur[ACC_DEPTH], _mm512_maskz_mov_ps(hit, _mm512_loadu_ps(b->t)));
                for (unsigned k = 0; k < 3; k++)
                        _mm512_store_ps(b->cur[ACC_NORMAL + k], _mm512_maskz_mov_ps(hit, _mm512_loadu_ps(b->N[k])));
                if (p->layers & IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO))
                        albedo_lanes16(ctx, b, hit, mat);
        }
        if (b->hits) {
                for (uint32_t l = 0; l < p->light_count; l++) {
                        const struct light *lt = &ctx->lights[l];
                        struct light_lanes ll;

                        if (lt->type == LIGHT_DIRECTIONAL || lt->type == LIGHT_POINT)
                                sample_light16(lt, b, hit, &ll);
                        else
                                sample_light(ctx, l, b, &ll);
                        if (p->lights[l].shadow_rays)
                                shadow_rays(ctx, b, &ll, c);
                        if (ll.nlit)
                                shade_light16(ctx, b, &ll, mat);
                }
        }
        for (unsigned k = 0; k < 3; k++)
                _mm512_store_ps(b->cur[ACC_BEAUTY + k],
                                _mm512_add_ps(_mm512_load_ps(b->cur[ACC_BEAUTY + k]),
                                              _mm512_add_ps(_mm512_load_ps(b->cur[ACC_DIFFUSE + k]),
                                                            _mm512_load_ps(b->cur[ACC_SPECULAR + k]))));
}

/* finish_sample for these blocks. */
__attribute__((target("avx512f,popcnt"))) static void finish_sample16(const struct render_ctx *ctx, struct block *b,
                                                                      struct render_counters *c)
{
        const struct render_plan *p = &ctx->plan;
        const __m512 zero = _mm512_setzero_ps();
        const __m512i iv = _mm512_loadu_si512(b->valid);
        const __mmask16 valid = _mm512_test_epi32_mask(iv, iv);
        __mmask16 bad;

        /* finish_sample: its sum of x - x over the channels is not 0 where
         * a term is NaN (x - x is +0 for finite x, NaN for NaN and Inf);
         * the same test channel by channel, without the chain of adds */
        bad = 0;
        for (unsigned k = 0; k < b->nacc; k++) {
                const __m512 x = _mm512_load_ps(b->cur[k]);

                bad |= _mm512_cmp_ps_mask(_mm512_sub_ps(x, x), zero, _CMP_NEQ_UQ);
        }
        bad &= valid;
        c->samples += (unsigned)__builtin_popcount((unsigned)valid);
        if (bad) {
                c->nonfinite += (unsigned)__builtin_popcount((unsigned)bad);
                for (unsigned k = 0; k < ACC_N; k++)
                        _mm512_store_ps(b->cur[k], _mm512_mask_mov_ps(_mm512_load_ps(b->cur[k]), bad, zero));
        }
        if (p->spp == 1)
                return;
        for (unsigned k = 0; k < b->nacc; k++)
                for (unsigned i = 0; i < LANES; i++)
                        b->acc[k][i] += b->cur[k][i];
}

/* shade_hits (make_hits, shade_block, finish_sample) for these blocks. */
__attribute__((target("avx512f,popcnt"))) static void shade_hits16(const struct render_ctx *ctx, struct block *b,
                                                                   struct render_counters *c)
{
        shade_layer16(ctx, b, c);
        finish_sample16(ctx, b, c);
}
#pragma GCC pop_options
#endif

#ifdef CAMERA_HAVE_PACKET16
/* render_tile_direct's loop for its primary16 tiles with miss_fast (1 spp,
 * pixel-centred pinhole, finite environment): the same calls with the
 * same arguments in the same order (so the same bits and counts), in a
 * function of its own compiled for AVX-512, where the block set-up, the
 * trace, the next block's packet and the beauty stores of a beauty-only
 * frame inline; in the general loop they were calls between which the
 * loop's state was spilled to the stack and reloaded (measured in
 * docs/render.md, "Against the floor"). Shading and the other stores
 * stay baseline code (shade_hits, store_other). */
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
__attribute__((target("avx512f,popcnt"))) static void tile_primary16(struct render_ctx *ctx, const struct tile_rect *t,
                                                                    struct render_counters *c, struct block *b,
                                                                    struct store_dst *d, bool strip, bool beauty_only64,
                                                                    const float env[3], unsigned miss_ch, __m128 bg)
{
        const uint32_t x1 = t->x1, y1 = t->y1;
        float *const beauty = d->base[IMAGE_LAYER_BEAUTY];
        const size_t bstride = d->stride[IMAGE_LAYER_BEAUTY];
        const uint32_t bxr = d->x_ref[IMAGE_LAYER_BEAUTY], byr = d->y_ref[IMAGE_LAYER_BEAUTY];
        const bool need_rng = b->need_rng;
        const bool wide_shade = !ctx->plan.vertex_colors; /* shade_hits16 */
        struct packet16 pk[2];
        unsigned npk = 0;

        camera_pinhole_packet16(&ctx->cam, t->x0, t->y0, x1, y1, &pk[0].rh, pk[0].valid, NULL);
        for (uint32_t by = t->y0; by < y1; by += 4) {
                uint64_t missed = 0; /* full blocks of this strip that saw only the background */

                for (unsigned l = 1; l < IMAGE_LAYER_COUNT && strip; l++)
                        d->y_ref[l] = by;
                for (uint32_t bx = t->x0; bx < x1; bx += 4) {
                        const unsigned nvalid = block_lanes16(b, bx, by, x1, y1);
                        bool miss = false;

                        packet16_ahead(ctx, t->x0, bx, by, x1, y1, &pk[(npk + 1) & 1]);
                        if (need_rng)
                                seed_rngs(ctx, b, 0);
                        const bool any = trace_primary16(ctx, b, &pk[npk & 1], false) != 0;

                        npk++;
                        c->primary += nvalid;
                        if (!any) {
                                c->samples += nvalid;
                                miss = nvalid == LANES; /* (spp 1: the only sample) */
                                if (!miss)
                                        miss_block(b, env, miss_ch);
                        } else if (wide_shade) {
                                shade_hits16(ctx, b, c);
                        } else {
                                shade_hits(ctx, b, c);
                        }
                        if (beauty_only64 && (miss || nvalid == LANES)) {
                                /* store_miss_block / store_block1 of a beauty-only frame */
                                float *px = beauty + (size_t)(by - byr) * bstride + (size_t)(bx - bxr) * 4;

                                if (!((uintptr_t)px & 63)) {
                                        store_beauty_rows64(px, bstride, miss ? NULL : (const float (*)[LANES])b->cur, bg);
                                        continue;
                                }
                        }
                        store_other(ctx, b, d, miss, nvalid, bg, strip);
                        if (miss && strip)
                                missed |= 1ull << ((bx - t->x0) / 4);
                }
                if (strip)
                        flush_strip(ctx, t, by, d, missed);
        }
}
#pragma GCC pop_options
#endif

#ifdef CAMERA_HAVE_PACKET16
/* The first layer of a translucent render's block from its camera packet
 * pk (built ahead, as tile_primary16's): the query layer_hits makes for
 * the first layer (every valid lane traced from 0 to inf with the context
 * filter writing into ls's record; the packet camera_pinhole_packet16
 * builds is the one ray16_fill16 makes of the block's rays, lanes, tnear
 * 0 and tfar inf), with ls left as layer_hits leaves it after that query.
 * Returns false when no lane met anything (has_hit cleared, the block's
 * rays not copied: nothing reads them); otherwise the block's rays are
 * copied in and layered_sample goes on from ls, whose picks for the first
 * layer then need no query (each lane's record is fresh). */
static bool layer0_trace16(const struct render_ctx *ctx, struct block *b, struct packet16 *pk, struct layer_state *ls)
{
        struct RTCRayHit16 *rh = &pk->rh;
        const __m128i inv = _mm_set1_epi32((int)RTC_INVALID_GEOMETRY_ID);
        struct isect_filter xf;
        __m128i any;

        ls->cr_ready = 0;
        memset(ls->lb.n, 0, sizeof(ls->lb.n));
        for (unsigned i = 0; i < LANES; i += 4) {
                const __m128 v = _mm_castsi128_ps(_mm_load_si128((const __m128i *)(const void *)&pk->valid[i]));

                _mm_storeu_ps(&ls->lb.lim[i], _mm_set1_ps(INFINITY));
                /* from: where each traced lane's record starts (0); the
                 * others were never traced (NaN) */
                _mm_storeu_ps(&ls->from[i], _mm_or_ps(_mm_andnot_ps(v, _mm_set1_ps(NAN)), _mm_and_ps(v, _mm_setzero_ps())));
        }
        isect_filter_arm(&xf, ctx, NULL, &ls->cr_ready, &ls->lb);
        rtcIntersect16(pk->valid, ctx->scene->rtc, &xf.ic, rh);
        /* layer_hits' miss_only test: no opaque end, nothing recorded */
        any = _mm_loadu_si128((const __m128i *)(const void *)ls->lb.n);
        for (unsigned i = 0; i < LANES; i += 4)
                any = _mm_or_si128(any, _mm_xor_si128(_mm_load_si128((const __m128i *)&rh->hit.geomID[i]), inv));
        if (_mm_movemask_epi8(_mm_cmpeq_epi8(any, _mm_setzero_si128())) == 0xffff) {
                for (unsigned i = 0; i < LANES; i += 4)
                        _mm_storeu_si128((__m128i *)(void *)&b->has_hit[i], _mm_setzero_si128());
                return false;
        }
        for (unsigned k = 0; k < 3; k++) {
                memcpy(b->org[k], k == 0 ? rh->ray.org_x : k == 1 ? rh->ray.org_y : rh->ray.org_z, sizeof(b->org[k]));
                memcpy(b->dir[k], k == 0 ? rh->ray.dir_x : k == 1 ? rh->ray.dir_y : rh->ray.dir_z, sizeof(b->dir[k]));
        }
        for (unsigned i = 0; i < LANES; i++) {
                struct layer_hit *e = &ls->end[i];

                e->geom = pk->valid[i] ? rh->hit.geomID[i] : RTC_INVALID_GEOMETRY_ID;
                if (e->geom == RTC_INVALID_GEOMETRY_ID)
                        continue; /* (layer_pick reads the rest only for an end) */
                e->t = rh->ray.tfar[i];
                e->u = rh->hit.u[i];
                e->v = rh->hit.v[i];
                e->ng[0] = rh->hit.Ng_x[i];
                e->ng[1] = rh->hit.Ng_y[i];
                e->ng[2] = rh->hit.Ng_z[i];
                e->prim = rh->hit.primID[i];
        }
        return true;
}

/* render_tile_direct's loop for translucent renders without clipping at
 * 1 spp with a pixel-centred pinhole camera and AVX-512 (its rays16 case
 * with miss_fast): the camera packet of the next block built ahead and
 * the first layer's query on it (layer0_trace16), so a block that sees
 * only the background costs what it costs in tile_primary16 (one query,
 * no block set-up, no copies of the rays) instead of layered_sample's
 * set-up, the rays' copy into the block and their copy into a packet;
 * every other block goes on in layered_sample. The same calls on the
 * same values as the general loop otherwise (the same bits and counts). */
static void tile_layered16(struct render_ctx *ctx, const struct tile_rect *t, struct render_counters *c, struct block *b,
                           struct store_dst *d, float *strip, bool beauty_only64, const float env[3], unsigned miss_ch,
                           __m128 bg)
{
        const uint32_t x1 = t->x1, y1 = t->y1;
        const bool wide_shade = !ctx->plan.vertex_colors; /* shade_layer16, finish_sample16 */
        struct packet16 pk[2];
        struct layer_state ls;
        unsigned npk = 0;

        camera_pinhole_packet16(&ctx->cam, t->x0, t->y0, x1, y1, &pk[0].rh, pk[0].valid, NULL);
        for (uint32_t by = t->y0; by < y1; by += 4) {
                uint64_t missed = 0; /* full blocks of this strip that saw only the background */

                for (unsigned l = 1; l < IMAGE_LAYER_COUNT && strip; l++)
                        d->y_ref[l] = by;
                for (uint32_t bx = t->x0; bx < x1; bx += 4) {
                        const unsigned nvalid = block_lanes16(b, bx, by, x1, y1);
                        struct packet16 *p = &pk[npk & 1];
                        bool miss = false;

                        packet16_ahead(ctx, t->x0, bx, by, x1, y1, &pk[(npk + 1) & 1]);
                        npk++;
                        if (b->need_rng)
                                seed_rngs(ctx, b, 0);
                        if (!layer0_trace16(ctx, b, p, &ls)) {
                                /* layered_sample's miss: the same counts and
                                 * values; a full block is stored as the
                                 * opaque path stores one */
                                c->primary += nvalid;
                                c->samples += nvalid;
                                miss = nvalid == LANES;
                                if (!miss)
                                        miss_block(b, env, miss_ch);
                        } else {
                                layered_sample(ctx, b, true, env, miss_ch, c, &ls, wide_shade);
                        }
#ifdef STREAM_WIDE
                        if (beauty_only64 && (miss || nvalid == LANES)) {
                                float *px = d->base[IMAGE_LAYER_BEAUTY] +
                                            (size_t)(by - d->y_ref[IMAGE_LAYER_BEAUTY]) * d->stride[IMAGE_LAYER_BEAUTY] +
                                            (size_t)(bx - d->x_ref[IMAGE_LAYER_BEAUTY]) * 4;

                                if (!((uintptr_t)px & 63)) {
                                        store_beauty_rows64(px, d->stride[IMAGE_LAYER_BEAUTY],
                                                            miss ? NULL : (const float(*)[LANES])b->cur, bg);
                                        continue;
                                }
                        }
#else
                        (void)beauty_only64;
#endif
                        if (miss) {
                                store_miss_block(b, d, bg, strip != NULL);
                                missed |= strip ? 1ull << ((bx - t->x0) / 4) : 0;
                        } else if (nvalid == LANES) {
                                store_block1(b, d);
                        } else {
                                store_block(ctx, b, d);
                        }
                }
                if (strip)
                        flush_strip(ctx, t, by, d, missed);
        }
}
#endif


/* render_tile_direct's general loop (every tile tile_primary16 does not
 * take), a function of its own: inlined, the clip, layer and shadow
 * helpers it calls gave render_tile_direct a 15 KB stack frame, which put
 * tile_primary16 and Embree's traversal below the 16 KB under the exit
 * frame that glibc keeps of a finished thread's stack; it drops the rest
 * (madvise MADV_DONTNEED) when each frame's second worker exits, so every
 * 2-thread frame zapped and faulted those pages again (docs/render.md
 * "The seventh pass": from the last tile to the join 50-109 us against
 * the floor's 15-59 us, 43-44 us since). tile_layered16 and this keep
 * large frames of their own. */
static __attribute__((noinline)) void tile_general(struct render_ctx *ctx, const struct tile_rect *t,
                                                   struct render_counters *c, struct block *b,
                                                   const struct store_dst *dp, float *strip, const float env[3],
                                                   unsigned miss_ch, bool miss_fast, __m128 bg, bool primary16,
                                                   bool rays16, bool beauty_only64)
{
        const uint32_t x1 = t->x1, y1 = t->y1;
        struct store_dst d = *dp;
#ifdef CAMERA_HAVE_PACKET16
        /* translucent layers shaded by shade_layer16 (layered_sample) */
        const bool wide_layers = !ctx->plan.vertex_colors && cpu_avx512f();
        struct packet16 pk[2];
        unsigned npk = 0;

        if (primary16) /* the tile's first block; each block builds the next one's */
                camera_pinhole_packet16(&ctx->cam, t->x0, t->y0, x1, y1, &pk[0].rh, pk[0].valid, NULL);
#else
        const bool wide_layers = false;

        (void)primary16;
        (void)rays16;
#endif
#ifndef STREAM_WIDE
        (void)beauty_only64;
#endif
        for (uint32_t by = t->y0; by < t->y1; by += 4) {
                uint64_t missed = 0; /* full blocks of this strip that saw only the background */

                for (unsigned l = 1; l < IMAGE_LAYER_COUNT && strip; l++)
                        d.y_ref[l] = by;
                for (uint32_t bx = t->x0; bx < t->x1; bx += 4) {
#ifdef CAMERA_HAVE_PACKET16
                        const unsigned nvalid = primary16 ? block_lanes16(b, bx, by, x1, y1)
                                                          : block_lanes(b, bx, by, x1, y1);
#else
                        const unsigned nvalid = block_lanes(b, bx, by, x1, y1);
#endif

                        if (ctx->plan.spp > 1)
                                memset(b->acc, 0, sizeof(b->acc));
                        bool miss = false;

                        for (uint32_t s = 0; s < ctx->plan.spp; s++) {
                                bool any;

#ifdef CAMERA_HAVE_PACKET16
                                if (primary16) {
                                        packet16_ahead(ctx, t->x0, bx, by, x1, y1, &pk[(npk + 1) & 1]);
                                        if (b->need_rng)
                                                seed_rngs(ctx, b, s);
                                        any = trace_primary16(ctx, b, &pk[npk & 1], !miss_fast) != 0;
                                        npk++;
                                        goto traced;
                                }
#endif
#ifdef CAMERA_HAVE_PACKET16
                                if (rays16) {
                                        /* the block's rays in 64-byte stores, which the
                                         * packet fills of trace_lanes (ray16_fill16)
                                         * forward from; the same values as camera_rays */
                                        float *const copy[6] = { b->org[0], b->org[1], b->org[2],
                                                                 b->dir[0], b->dir[1], b->dir[2] };

                                        if (b->need_rng)
                                                seed_rngs(ctx, b, s);
                                        camera_pinhole_packet16(&ctx->cam, bx, by, x1, y1, NULL, NULL, copy);
                                } else
#endif
                                camera_rays(ctx, b, s);
                                if (ctx->opacity) {
                                        /* a full block that saw only the background: stored as
                                         * the opaque path stores one (the same values) */
                                        miss = layered_sample(ctx, b, miss_fast, env, miss_ch, c, NULL, wide_layers) && nvalid == LANES;
                                        continue;
                                }
                                if (ctx->plan.clip) {
                                        intersect_clip(ctx, b);
                                        any = block_hit(b);
                                } else if (ctx->plan.packets) {
                                        any = intersect_packet(ctx, b, !miss_fast) != 0;
                                } else {
                                        intersect_single(ctx, b);
                                        any = block_hit(b);
                                }
#ifdef CAMERA_HAVE_PACKET16
                        traced:
#endif
                                c->primary += nvalid;
                                if (miss_fast && !any) {
                                        c->samples += nvalid;
                                        miss = nvalid == LANES; /* (spp 1: the only sample) */
                                        if (!miss)
                                                miss_block(b, env, miss_ch);
                                        continue;
                                }
                                make_hits(ctx, b);
                                shade_sample(ctx, b, c);
                        }
#ifdef STREAM_WIDE
                        if (beauty_only64 && (miss || nvalid == LANES)) {
                                /* store_miss_block / store_block1 of a beauty-only frame */
                                float *px = d.base[IMAGE_LAYER_BEAUTY] + (size_t)(by - d.y_ref[IMAGE_LAYER_BEAUTY]) * d.stride[IMAGE_LAYER_BEAUTY] +
                                            (size_t)(bx - d.x_ref[IMAGE_LAYER_BEAUTY]) * 4;

                                if (!((uintptr_t)px & 63)) {
                                        store_beauty_rows64(px, d.stride[IMAGE_LAYER_BEAUTY], miss ? NULL : (const float (*)[LANES])b->cur, bg);
                                        continue;
                                }
                        }
#endif
                        if (miss) {
                                store_miss_block(b, &d, bg, strip != NULL);
                                missed |= strip ? 1ull << ((bx - t->x0) / 4) : 0;
                        } else if (ctx->plan.spp == 1 && nvalid == LANES) {
                                store_block1(b, &d);
                        } else {
                                store_block(ctx, b, &d);
                        }
                }
                if (strip)
                        flush_strip(ctx, t, by, &d, missed);
        }
}

void render_tile_direct(struct render_ctx *ctx, const struct tile_rect *t, struct render_counters *c,
                        struct render_scratch *scratch)
{
        struct block *b = scratch->block;
        const struct image *img = ctx->img;
        const bool stream = (size_t)img->width * img->height >= STREAM_MIN_PIXELS;
        struct store_dst d;
        float *strip = NULL, env[3];
        unsigned miss_ch;
        bool miss_fast;
        __m128 bg;

        if (!b) {
                b = aligned_alloc(64, (sizeof(*b) + 63) / 64 * 64);
                if (!b) {
                        atomic_store(&ctx->stop, -ENOMEM);
                        return;
                }
                /* Lanes a block does not use (misses, lanes outside the
                 * window) go through the 16-lane BRDF kernels too and are
                 * masked afterwards: they must hold defined values
                 * (memcheck flagged the branches in finite_pos on them).
                 * Once per worker; later blocks and tiles reuse what the
                 * previous one left, which is defined. */
                memset(b, 0, sizeof(*b));
                scratch->block = b;
        }
        memset(&d, 0, sizeof(d));
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                d.base[l] = img->layers[l];
                d.stride[l] = (size_t)img->width * layer_nch[l];
                d.x_ref[l] = img->x0;
                d.y_ref[l] = img->y0;
        }
        d.stream_beauty = stream;
#ifdef STREAM_WIDE
        d.beauty64 = stream && ctx->avx512 && d.stride[IMAGE_LAYER_BEAUTY] % 16 == 0;
        /* a full block of a beauty-only frame at 1 spp: its 4 lines in one call */
        const bool beauty_only64 = d.beauty64 && ctx->plan.spp == 1 &&
                                   ctx->plan.layers == IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY);
#endif
        if (stream && ctx->plan.layers != IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY)) {
                size_t tw = t->x1 - t->x0, off = 0, need = 4 * (size_t)ctx->plan.tile_size * 13;

                if (scratch->strip_floats < need) {
                        free(scratch->strip);
                        scratch->strip_floats = 0;
                        scratch->strip = aligned_alloc(64, (need * sizeof(float) + 63) / 64 * 64);
                        if (!scratch->strip) {
                                atomic_store(&ctx->stop, -ENOMEM);
                                return;
                        }
                        scratch->strip_floats = need;
                }
                strip = scratch->strip;
                for (unsigned l = 1; l < IMAGE_LAYER_COUNT; l++) {
                        if (!img->layers[l])
                                continue;
                        d.base[l] = strip + off;
                        d.stride[l] = tw * layer_nch[l];
                        d.x_ref[l] = t->x0;
                        off += 4 * tw * layer_nch[l];
                }
        }
        b->nacc = ctx->plan.layers & (IMAGE_LAYER_BIT(IMAGE_LAYER_ALBEDO) | IMAGE_LAYER_BIT(IMAGE_LAYER_NORMAL) |
                                      IMAGE_LAYER_BIT(IMAGE_LAYER_DEPTH)) ? ACC_N : ACC_ALBEDO;
        b->need_rng = ctx->plan.spp > 1;
        for (uint32_t l = 0; l < ctx->plan.light_count; l++)
                b->need_rng = b->need_rng || !ctx->plan.lights[l].delta;
        /* blocks that see only the background, at 1 spp (miss_block) */
        for (unsigned k = 0; k < 3; k++)
                env[k] = ctx->env[k] + (0.0f + 0.0f); /* beauty = env + diffuse + specular */
        miss_fast = ctx->plan.spp == 1 && isfinite(env[0]) && isfinite(env[1]) && isfinite(env[2]);
        miss_ch = ctx->plan.layers == IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY) ? 4 : b->nacc;
        bg = _mm_setr_ps(env[0], env[1], env[2], 0.0f);
#ifdef CAMERA_HAVE_PACKET16
        /* pixel-centred pinhole packets without clipping or layers: the
         * AVX-512 camera packet (camera_pinhole_packet16) */
        const bool primary16 = ctx->plan.spp == 1 && ctx->plan.packets && !ctx->plan.clip && !ctx->opacity &&
                               ctx->avx512 && ctx->cam.projection == CAMERA_PINHOLE;
        /* clipping or layers, pixel-centred pinhole at 1 spp: the camera
         * rays by camera_pinhole_packet16 (rays only: trace_lanes builds
         * the packet with each lane's interval) */
        const bool rays16 = !primary16 && ctx->plan.spp == 1 && ctx->plan.packets && ctx->avx512 &&
                            ctx->cam.projection == CAMERA_PINHOLE;

#else
        const bool primary16 = false, rays16 = false;
#endif
#ifndef STREAM_WIDE
        const bool beauty_only64 = false;
#endif

#ifdef CAMERA_HAVE_PACKET16
        if (primary16 && miss_fast)
                tile_primary16(ctx, t, c, b, &d, strip != NULL, beauty_only64, env, miss_ch, bg);
        else if (rays16 && miss_fast && ctx->opacity && !ctx->plan.clip)
                tile_layered16(ctx, t, c, b, &d, strip, beauty_only64, env, miss_ch, bg);
        else
#endif
                tile_general(ctx, t, c, b, &d, strip, env, miss_ch, miss_fast, bg, primary16, rays16, beauty_only64);
        if (strip || d.stream_beauty)
                _mm_sfence(); /* the streaming stores are visible before the tile is reported done */
}
