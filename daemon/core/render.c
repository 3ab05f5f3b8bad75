/* render_run: the worker pool. Workers take tiles from an atomic counter
 * (Redis ae.c-style simplicity: no queues, no work stealing), check the
 * cancel flag and the deadline before each tile, and write their pixels
 * straight into the image (tiles never overlap). */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <xmmintrin.h>
#include <pmmintrin.h>

#include "render_priv.h"

static double now_s(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* One worker's counters, in cache lines no other worker writes. */
struct worker {
        struct render_ctx *ctx;
        struct render_counters counters;
        uint32_t tiles;         /* tiles done, when no progress callback counts them */
        pthread_t thread;
        bool started;
} __attribute__((aligned(64)));

static bool should_stop(struct render_ctx *ctx)
{
        const struct render_hooks *h = ctx->hooks;

        if (atomic_load_explicit(&ctx->stop, memory_order_relaxed))
                return true;
        if (h && h->cancel && atomic_load(h->cancel)) {
                atomic_store(&ctx->stop, -ECANCELED);
                return true;
        }
        if (ctx->deadline > 0 && now_s() > ctx->deadline) {
                int expected = 0;

                atomic_compare_exchange_strong(&ctx->stop, &expected, -ETIMEDOUT);
                return true;
        }
        return false;
}

static void tile_rect_of(const struct render_ctx *ctx, uint32_t i, struct tile_rect *t)
{
        const struct render_plan *p = &ctx->plan;
        uint32_t tx = i % ctx->tiles_x, ty = i / ctx->tiles_x;

        t->x0 = p->x0 + tx * p->tile_size;
        t->y0 = p->y0 + ty * p->tile_size;
        t->x1 = t->x0 + p->tile_size < p->x0 + p->width ? t->x0 + p->tile_size : p->x0 + p->width;
        t->y1 = t->y0 + p->tile_size < p->y0 + p->height ? t->y0 + p->tile_size : p->y0 + p->height;
}

/* Without a progress callback a worker counts its tiles itself (summed
 * after the join): no second shared atomic per tile beside next_tile. */
static void report_progress(struct render_ctx *ctx, struct worker *w)
{
        const struct render_hooks *h = ctx->hooks;
        unsigned done;

        if (!h || !h->progress) {
                w->tiles++;
                return;
        }
        /* Counted under the lock: counted before it, two workers could
         * report 4 before 3 (render_pipeline's "progress monotonic"
         * failed 1 run in 40). */
        pthread_mutex_lock(&ctx->progress_lock);
        done = atomic_fetch_add(&ctx->tiles_done, 1) + 1;
        h->progress(h->userdata, done, ctx->plan.tiles);
        pthread_mutex_unlock(&ctx->progress_lock);
}

static void *worker_main(void *arg)
{
        struct worker *w = arg;
        struct render_ctx *ctx = w->ctx;
        unsigned int csr = _mm_getcsr();
        struct render_scratch scratch = { NULL, NULL, 0 };

        /* Denormals in shading and traversal cost 100x; flush them (the
         * caller's thread gets its MXCSR back afterwards). */
        _MM_SET_FLUSH_ZERO_MODE(_MM_FLUSH_ZERO_ON);
        _MM_SET_DENORMALS_ZERO_MODE(_MM_DENORMALS_ZERO_ON);
        for (;;) {
                struct tile_rect t;
                uint32_t i;

                if (should_stop(ctx))
                        break;
                i = atomic_fetch_add(&ctx->next_tile, 1);
                if (i >= ctx->plan.tiles)
                        break;
                tile_rect_of(ctx, i, &t);
                if (ctx->plan.integrator == RENDER_INTEGRATOR_PATH)
                        render_tile_path(ctx, &t, &w->counters);
                else
                        render_tile_direct(ctx, &t, &w->counters, &scratch);
                report_progress(ctx, w);
        }
        render_scratch_free(&scratch);
        _mm_setcsr(csr);
        return NULL;
}

static int run_workers(struct render_ctx *ctx, struct render_counters *total, struct core_error *err)
{
        uint32_t n = ctx->plan.threads;
        struct worker *w = aligned_alloc(64, n * sizeof(*w));
        int r = 0;

        if (!w)
                return core_error_set(err, -ENOMEM, "render: out of memory for %u workers", n);
        memset(w, 0, n * sizeof(*w));
        for (uint32_t i = 0; i < n; i++)
                w[i].ctx = ctx;
        /* The calling thread is worker 0. */
        for (uint32_t i = 1; i < n; i++) {
                if (pthread_create(&w[i].thread, NULL, worker_main, &w[i]) != 0) {
                        ctx->plan.threads = i; /* fewer workers, same result */
                        break;
                }
                w[i].started = true;
        }
        worker_main(&w[0]);
        for (uint32_t i = 1; i < n; i++) {
                if (w[i].started)
                        pthread_join(w[i].thread, NULL);
        }
        for (uint32_t i = 0; i < n; i++) {
                total->primary += w[i].counters.primary;
                total->shadow += w[i].counters.shadow;
                total->secondary += w[i].counters.secondary;
                total->samples += w[i].counters.samples;
                total->nonfinite += w[i].counters.nonfinite;
                total->truncated += w[i].counters.truncated;
                atomic_fetch_add(&ctx->tiles_done, w[i].tiles);
        }
        free(w);
        r = atomic_load(&ctx->stop);
        if (r == -ECANCELED)
                return core_error_set(err, r, "render: cancelled after %u of %u tiles",
                                      atomic_load(&ctx->tiles_done), ctx->plan.tiles);
        if (r == -ETIMEDOUT)
                return core_error_set(err, r, "render: time budget exceeded after %u of %u tiles",
                                      atomic_load(&ctx->tiles_done), ctx->plan.tiles);
        return 0;
}

static double effective_budget(const struct render_request *req, const struct render_hooks *h)
{
        double b = h ? h->time_budget_s : 0, m = req->limits.max_time_budget_s;

        if (m > 0 && (b <= 0 || b > m))
                b = m;
        return b > 0 ? b : 0;
}

static void fill_report(struct render_report *rep, const struct render_ctx *ctx,
                        const struct render_counters *c, double t0, double t1, double t2)
{
        memset(rep, 0, sizeof(*rep));
        render_plan_format(&ctx->plan, rep->plan_text, sizeof(rep->plan_text));
        rep->plan_seconds = t1 - t0;
        rep->trace_seconds = t2 > t1 ? t2 - t1 : 0;
        rep->total_seconds = (t2 > t1 ? t2 : t1) - t0;
        rep->primary_rays = c->primary;
        rep->shadow_rays = c->shadow;
        rep->secondary_rays = c->secondary;
        rep->rays_total = c->primary + c->shadow + c->secondary;
        rep->samples = c->samples;
        rep->nonfinite_samples = c->nonfinite;
        rep->layers_truncated = c->truncated;
        rep->memory_bytes = ctx->img ? image_memory_bytes(ctx->img) + ctx->plan.threads * 64ull * 1024 : 0;
        rep->threads = ctx->plan.threads;
        rep->tiles = atomic_load(&ctx->tiles_done);
}

int render_run(const struct scene *scene, const struct render_request *req,
               const struct render_hooks *hooks, struct image **ret_image,
               struct render_report *ret_report, struct core_error *err)
{
        struct render_counters counters = { 0 };
        struct render_ctx *ctx = malloc(sizeof(*ctx));
        double t0 = now_s(), t1, t2 = 0, budget;
        int r;

        if (!ctx)
                return core_error_set(err, -ENOMEM, "render: out of memory");
        r = render_ctx_init(ctx, scene, req, err);
        if (r == 0)
                r = render_clip_variant(ctx, effective_budget(req, hooks), err);
        t1 = now_s();
        if (r == 0)
                /* every pixel of every layer is written by its tile */
                r = image_new_unzeroed(ctx->plan.width, ctx->plan.height, ctx->plan.layers, &ctx->img, err);
        if (r == 0) {
                ctx->img->x0 = ctx->plan.x0;
                ctx->img->y0 = ctx->plan.y0;
                ctx->img->full_width = ctx->plan.full_width;
                ctx->img->full_height = ctx->plan.full_height;
                ctx->hooks = hooks;
                budget = effective_budget(req, hooks);
                ctx->deadline = budget > 0 ? t0 + budget : 0;
                atomic_init(&ctx->next_tile, 0);
                atomic_init(&ctx->tiles_done, 0);
                atomic_init(&ctx->stop, 0);
                pthread_mutex_init(&ctx->progress_lock, NULL);
                r = run_workers(ctx, &counters, err);
                pthread_mutex_destroy(&ctx->progress_lock);
                t2 = now_s();
        }
        if (ret_report)
                fill_report(ret_report, ctx, &counters, t0, t1, t2);
        if (r == 0)
                *ret_image = ctx->img;
        else
                image_free(ctx->img);
        render_ctx_release(ctx);
        free(ctx);
        return r;
}
