/* The bounded render queue with per-client fairness, dispatch to the
 * worker pool, and the loop-side end of every job: replies, image
 * streaming with backpressure, pins released.
 *
 * Fairness: each connection keeps its own FIFO; connections with queued
 * jobs form a ring, and dispatch takes one job from the head connection
 * and moves it to the tail, so N clients get turns in rotation however
 * many jobs each has queued. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "job.h"
#include "audit.h"
#include "log.h"
#include "server.h"
#include "upload.h"

struct job *job_new(struct server *s, struct conn *c, enum job_kind kind, uint64_t request_id)
{
        struct job *j = calloc(1, sizeof(*j));

        if (!j)
                return NULL;
        j->srv = s;
        j->conn = c;
        j->kind = kind;
        j->request_id = request_id;
        j->t_accept = loop_now_usec();
        atomic_init(&j->cancel, 0);
        atomic_init(&j->tiles_done, 0);
        atomic_init(&j->tiles_total, 0);
        atomic_init(&j->progress_usec, 0);
        pthread_mutex_init(&j->preview_lock, NULL);
        j->conn_next = c->jobs;
        if (c->jobs)
                c->jobs->conn_prev = j;
        c->jobs = j;
        return j;
}

/* The metrics' request kind of a job's answer. */
static enum stats_kind job_stats_kind(const struct job *j)
{
        switch (j->kind) {
        case JOB_BUILD:
                return STATS_KIND_UPLOAD;
        case JOB_RENDER:
                return STATS_KIND_RENDER;
        case JOB_COMPARE:
                return STATS_KIND_COMPARE;
        }
        return STATS_KIND_OTHER;
}

/* conn_send_error for job j's request, counted under the job's kind. */
#define job_send_error(c, j, ...) \
        ((c)->req_kind = job_stats_kind(j), conn_send_error((c), (j)->request_id, __VA_ARGS__))

static void job_unlink_conn(struct job *j)
{
        struct conn *c = j->conn;

        if (!c)
                return;
        if (j->conn_prev)
                j->conn_prev->conn_next = j->conn_next;
        else
                c->jobs = j->conn_next;
        if (j->conn_next)
                j->conn_next->conn_prev = j->conn_prev;
        j->conn_prev = j->conn_next = NULL;
        j->conn = NULL;
}

/* Gives the shared buffer a job was lent back to its connection (held:
 * the client may now read the image in it), or frees it when the
 * connection is gone. */
static void job_return_shm(struct job *j, bool held)
{
        struct conn *c = j->conn;

        if (!j->shm_claim)
                return;
        j->shm_claim = false;
        if (c && c->shm_lent && !c->shm) {
                c->shm = j->shm;
                c->shm_lent = false;
                c->shm_held = held && j->shm != NULL;
        } else {
                if (c)
                        c->shm_lent = false;
                shm_image_free(j->srv, j->shm);
        }
        j->shm = NULL;
}

void job_free(struct job *j)
{
        if (!j)
                return;
        /* Its image may still be going out by reference (conn_send_ext),
         * from the encoder's buffer or from the shared one (shm_chunks),
         * which must not be reused under it. */
        if (j->conn && j->res.image)
                conn_ext_release(j->conn, j->res.image, j->res.image_len);
        if (j->conn && j->shm)
                conn_ext_release(j->conn, j->shm->map, j->shm->size);
        job_return_shm(j, false);
        job_unlink_conn(j);
        if (j->pin)
                cache_unpin(&j->srv->cache, j->pin);
        if (j->scene)
                scene_free(j->scene);
        if (j->res.scene)
                scene_free(j->res.scene);
        upload_free(j->upload);
        job_render_free(&j->r);
        {
                /* the encoder's buffer: kept for the next image of its size */
                struct exr_buffer b = { .data = j->res.image, .len = j->res.image_len, .cap = j->res.image_cap };

                exr_buffer_release(&b);
        }
        preview_frame_free(j->preview);
        pthread_mutex_destroy(&j->preview_lock);
        free(j);
}

struct job *conn_find_job(struct conn *c, uint64_t request_id)
{
        for (struct job *j = c->jobs; j; j = j->conn_next)
                if (j->request_id == request_id)
                        return j;
        return NULL;
}

void server_update_stats(struct server *s)
{
        enum brdfd_status st = s->draining ? BRDFD_STATUS_DRAINING : BRDFD_STATUS_SERVING;

        /* active_renders counts render jobs (proto/MODBUS.md): a scene
         * build also holds a worker, but a monitor or a test waiting for
         * "the render runs" must not see an upload as one. */
        stats_set_queue(&s->stats, s->queued_total, s->running - s->running_builds);
        stats_set_cache(&s->stats, s->cache.bytes, s->cache.count);
        stats_set_uploads(&s->stats, s->upload_bytes);
        if (!s->draining && (s->queued_total >= s->cfg.max_queue || s->cache.bytes > s->cache.budget ||
                             conn_degraded_reason(s)))
                st = BRDFD_STATUS_DEGRADED;
        stats_set_status(&s->stats, st);
}

static void rr_add(struct server *s, struct conn *c)
{
        if (c->in_rr)
                return;
        c->rr_next = NULL;
        if (s->rr_tail)
                s->rr_tail->rr_next = c;
        else
                s->rr_head = c;
        s->rr_tail = c;
        c->in_rr = true;
}

static void rr_remove(struct server *s, struct conn *c);

/* A job that supersedes a running one of its connection takes that one's
 * turn: its connection goes to the head of the ring, so the worker the
 * cancelled render frees goes to it, not to whoever is next. */
static void rr_add_front(struct server *s, struct conn *c)
{
        rr_remove(s, c);
        c->rr_next = s->rr_head;
        s->rr_head = c;
        if (!s->rr_tail)
                s->rr_tail = c;
        c->in_rr = true;
}

static void rr_remove(struct server *s, struct conn *c)
{
        struct conn **pp = &s->rr_head, *prev = NULL;

        if (!c->in_rr)
                return;
        while (*pp && *pp != c) {
                prev = *pp;
                pp = &(*pp)->rr_next;
        }
        if (*pp)
                *pp = c->rr_next;
        if (s->rr_tail == c)
                s->rr_tail = prev;
        c->in_rr = false;
        c->rr_next = NULL;
}

static void send_progress(struct conn *c, struct job *j, unsigned queue_pos)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Progress p = BRDFD__V1__PROGRESS__INIT;
        unsigned done = atomic_load(&j->tiles_done), total = atomic_load(&j->tiles_total);

        p.tiles_done = done;
        p.tiles_total = total;
        p.fraction = total ? (double)done / total : 0;
        p.queue_position = queue_pos;
        env.request_id = j->request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_PROGRESS;
        env.progress = &p;
        conn_send(c, &env);
}

/* The connection's requests waiting or running (not the ones whose image
 * is being sent): what max_queue_per_client bounds. */
static unsigned conn_in_flight(const struct conn *c, const struct job *except)
{
        unsigned n = 0;

        /* A running job already cancelled (superseded) only waits for its
         * next tile to stop: it does not count. */
        for (const struct job *j = c->jobs; j; j = j->conn_next)
                if (j != except && (j->state == JOB_QUEUED || (j->state == JOB_RUNNING && !atomic_load(&j->cancel))))
                        n++;
        return n;
}

/* 1 + the number of queued requests that dispatch takes before j if
 * nothing else arrives: one per connection per turn of the ring, starting
 * at its head (PROTOCOL.md "queue_position"). */
static unsigned queue_position(const struct server *s, const struct job *j)
{
        const struct conn *c = j->conn;
        unsigned idx = 0, ahead;
        bool before = true;

        for (const struct job *q = c->q_head; q && q != j; q = q->q_next)
                idx++;
        ahead = idx;
        for (const struct conn *d = s->rr_head; d; d = d->rr_next) {
                unsigned turns = idx + (before ? 1 : 0);

                if (d == c) {
                        before = false;
                        continue;
                }
                ahead += d->queued < turns ? d->queued : turns;
        }
        return ahead + 1;
}

/* What queue_supersede(c, by) cancels: every other Render/Compare of the
 * connection not cancelled already (uploads are never superseded). */
static bool supersedable(const struct job *j, const struct job *by)
{
        return j != by && j->kind != JOB_BUILD && !atomic_load(&j->cancel);
}

int queue_admit(struct server *s, const struct job *j, bool superseding)
{
        struct conn *c = j->conn;
        unsigned mine = conn_in_flight(c, j), total = s->queued_total;

        /* A superseding request is admitted as if what it cancels were gone
         * already, and refused before it cancels anything: a viewer whose
         * new camera is refused keeps the render it has. */
        for (const struct job *o = c->jobs; superseding && o; o = o->conn_next) {
                if (!supersedable(o, j))
                        continue;
                if (o->state == JOB_QUEUED) {
                        total--;
                        mine--;
                } else if (o->state == JOB_RUNNING) {
                        mine--;
                }
        }
        if (total >= s->cfg.max_queue)
                return job_send_error(c, j, BRDFD__V1__ERROR_CODE__ERROR_BUSY,
                                       "max_queue", "queue: %u requests queued, max_queue = %u",
                                       total, s->cfg.max_queue),
                       -EBUSY;
        if (mine >= s->cfg.max_queue_per_client)
                return job_send_error(c, j, BRDFD__V1__ERROR_CODE__ERROR_BUSY,
                                       "max_queue_per_client",
                                       "queue: this connection has %u requests queued or running, max_queue_per_client = %u",
                                       mine, s->cfg.max_queue_per_client),
                       -EBUSY;
        return 0;
}

int queue_push(struct server *s, struct job *j)
{
        struct conn *c = j->conn;

        if (queue_admit(s, j, false) < 0)
                return -EBUSY;
        j->state = JOB_QUEUED;
        j->q_next = NULL;
        if (c->q_tail)
                c->q_tail->q_next = j;
        else
                c->q_head = j;
        c->q_tail = j;
        c->queued++;
        s->queued_total++;
        if (j->run_first)
                rr_add_front(s, c);
        else
                rr_add(s, c);
        queue_dispatch(s);
        /* Still waiting: say where (a render that started at once got
         * queue_position 0 from dispatch, and nothing before it). */
        if (j->state == JOB_QUEUED && j->kind != JOB_BUILD)
                send_progress(c, j, queue_position(s, j));
        server_update_stats(s);
        return 0;
}

static struct job *conn_pop(struct conn *c)
{
        struct job *j = c->q_head;

        c->q_head = j->q_next;
        if (!c->q_head)
                c->q_tail = NULL;
        j->q_next = NULL;
        c->queued--;
        c->srv->queued_total--;
        return j;
}

/* A connection whose replies pile up unread is skipped (its jobs stay
 * queued): rendering more for a client that does not read would only move
 * the memory from the output buffer into finished images. */
static bool conn_can_run(const struct conn *c)
{
        return !c->send_head && !c->write_failed && conn_out_pending(c) < c->srv->cfg.max_output_bytes / 2;
}

void queue_dispatch(struct server *s)
{
        unsigned skipped = 0;

        while (s->running < s->sched.n_threads && s->rr_head) {
                struct conn *c = s->rr_head;
                struct job *j;

                s->rr_head = c->rr_next;
                if (!s->rr_head)
                        s->rr_tail = NULL;
                c->in_rr = false;
                if (!conn_can_run(c)) {
                        rr_add(s, c);
                        if (++skipped > s->n_conns)
                                break;
                        continue;
                }
                j = conn_pop(c);
                if (c->q_head)
                        rr_add(s, c);
                j->state = JOB_RUNNING;
                j->run_next = s->running_jobs;
                j->run_prev = NULL;
                if (s->running_jobs)
                        s->running_jobs->run_prev = j;
                s->running_jobs = j;
                s->running++;
                if (j->kind == JOB_BUILD)
                        s->running_builds++;
                /* v1.4: the connection's shared buffer, lent to the job
                 * when the client asked for it and does not hold it. */
                if (j->kind == JOB_RENDER && j->r.shared_image && !j->r.no_image && c->shared_ok &&
                    !c->shm_lent && !c->shm_held) {
                        j->shm_claim = true;
                        j->shm_may_create = c->shm_passes < SHM_MAX_PASSES;
                        j->shm = c->shm;
                        c->shm = NULL;
                        c->shm_lent = true;
                }
                /* "Started": queue_position 0 before the first tile is done. */
                if (j->kind != JOB_BUILD)
                        send_progress(c, j, 0);
                sched_submit(&s->sched, j);
        }
        server_update_stats(s);
}

static void fill_report(Brdfd__V1__RenderReport *rep, const struct job *j,
                        const struct render_report *rr)
{
        rep->queue_usec = j->t_start - j->t_accept;
        rep->scene_usec = j->res.scene_usec;
        rep->render_usec = j->res.render_usec;
        rep->encode_usec = j->res.encode_usec;
        rep->total_usec = loop_now_usec() - j->t_accept;
        rep->rays = rr->rays_total;
        rep->samples = rr->samples;
        rep->nonfinite_samples = rr->nonfinite_samples;
        rep->layers_truncated = rr->layers_truncated;
        rep->image_bytes = j->res.image_len;
        rep->half_clamped_values = j->res.half_clamped;
        rep->frames_sent = j->frames_sent;
        rep->frames_dropped = j->frames_dropped;
}

static void finish_build(struct server *s, struct conn *c, struct job *j)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneReply rep = BRDFD__V1__UPLOAD_SCENE_REPLY__INIT;
        struct cache_client who;
        struct cache_entry *e;
        bool existed, seen;
        uint64_t bytes = scene_memory_bytes(j->res.scene);

        if (bytes > s->cache.budget) {
                job_send_error(c, j, BRDFD__V1__ERROR_CODE__ERROR_LIMIT, "cache_budget_mb",
                                "upload_end: scene needs %llu bytes, more than cache_budget_mb = %llu",
                                (unsigned long long)bytes, (unsigned long long)s->cfg.cache_budget_mb);
                audit_job(j, BRDFD__V1__ERROR_CODE__ERROR_LIMIT);
                return;
        }
        /* already_present tells the caller about its own scenes only. */
        conn_cache_client(c, &who);
        seen = cache_lookup(&s->cache, j->upload->id, &who) != NULL;
        if (cache_insert(&s->cache, j->upload->id, j->res.scene, &who, &e, &existed) < 0) {
                job_send_error(c, j, BRDFD__V1__ERROR_CODE__ERROR_INTERNAL, "",
                                "upload_end: out of memory");
                audit_job(j, BRDFD__V1__ERROR_CODE__ERROR_INTERNAL);
                return;
        }
        j->res.scene = NULL; /* the cache owns it now */
        if (!existed)
                upload_header_digest(j->upload, e->header_digest);
        rep.scene_id = e->hex;
        rep.already_present = seen;
        rep.triangles = e->triangles;
        rep.bytes = e->bytes;
        rep.build_usec = (uint32_t)(j->res.build_usec > UINT32_MAX ? UINT32_MAX : j->res.build_usec);
        env.request_id = j->request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_UPLOAD_REPLY;
        env.upload_reply = &rep;
        conn_send(c, &env);
        stats_request_done(&s->stats, job_stats_kind(j), true);
        audit_job(j, 0);
        log_info("scene %s: %llu triangles, %llu bytes, built in %llu us%s", e->hex,
                 (unsigned long long)e->triangles, (unsigned long long)e->bytes,
                 (unsigned long long)j->res.build_usec,
                 existed ? " (already cached: one more owner reference)" : "");
}

static void finish_compare(struct server *s, struct conn *c, struct job *j)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__CompareReply rep = BRDFD__V1__COMPARE_REPLY__INIT;
        Brdfd__V1__RenderReport ra = BRDFD__V1__RENDER_REPORT__INIT, rb = BRDFD__V1__RENDER_REPORT__INIT;

        rep.usec_a = j->res.usec_a;
        rep.usec_b = j->res.usec_b;
        rep.rmse = j->res.rmse;
        rep.max_abs = j->res.max_abs;
        rep.psnr_db = j->res.psnr_db;
        j->res.render_usec = j->res.usec_a;
        fill_report(&ra, j, &j->res.report);
        j->res.render_usec = j->res.usec_b;
        fill_report(&rb, j, &j->res.report_b);
        rep.report_a = &ra;
        rep.report_b = &rb;
        env.request_id = j->request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_COMPARE_REPLY;
        env.compare_reply = &rep;
        conn_send(c, &env);
        stats_request_done(&s->stats, job_stats_kind(j), true);
        audit_job(j, 0);
        stats_render_done(&s->stats, j->res.usec_a + j->res.usec_b);
}

static int send_render_done(struct conn *c, struct job *j)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__RenderDone done = BRDFD__V1__RENDER_DONE__INIT;
        Brdfd__V1__RenderReport rep = BRDFD__V1__RENDER_REPORT__INIT;
        int r;

        fill_report(&rep, j, &j->res.report);
        log_debug("request %llu: queue %llu us, scene %llu us, render %llu us, encode %llu us, total %llu us",
                  (unsigned long long)j->request_id, (unsigned long long)rep.queue_usec,
                  (unsigned long long)rep.scene_usec, (unsigned long long)rep.render_usec,
                  (unsigned long long)rep.encode_usec, (unsigned long long)rep.total_usec);
        done.report = &rep;
        env.request_id = j->request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_RENDER_DONE;
        env.render_done = &done;
        r = conn_send(c, &env);
        if (r < 0)
                return r; /* the pump ends the render with an Error instead */
        stats_request_done(&c->srv->stats, job_stats_kind(j), true);
        audit_job(j, 0);
        return 0;
}

/* The ImageHeader of an image in the shared buffer (v1.4): the buffer's
 * descriptor rides with it when the client does not have it yet; then the
 * buffer goes back to the connection, held until the client hands it back
 * (RenderRequest.shared_image). -EBUSY when a descriptor is still waiting
 * to go (conn_flush sends it, then pumps again); another error when the
 * header could not be queued (conn_send's: out of memory for the output
 * buffer, or a frame that cannot be encoded). */
static int send_shared_header(struct conn *c, struct job *j)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__ImageHeader h = BRDFD__V1__IMAGE_HEADER__INIT;
        int r;

        h.content_type = "image/x-exr";
        h.total_bytes = j->res.image_len;
        h.width = j->res.width;
        h.height = j->res.height;
        h.chunk_count = 0;
        h.shared = true;
        env.request_id = j->request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_IMAGE_HEADER;
        env.image_header = &h;
        if (!j->shm->sent) {
                if (c->pass_fd >= 0)
                        return -EBUSY;
                h.shared_buffer_bytes = j->shm->size;
                r = conn_send_fd(c, &env, j->shm->pass_fd);
                if (r == 0) {
                        j->shm->pass_fd = -1; /* the connection's to send and close */
                        j->shm->sent = true;
                        c->shm_passes++;
                }
        } else {
                r = conn_send(c, &env);
        }
        if (r < 0)
                return r;
        j->header_sent = true;
        j->image_sent = j->res.image_len; /* no chunks */
        job_return_shm(j, true);
        return 0;
}

/* The bytes of j's image: the encoder's buffer, or the shared buffer when
 * a shared image's header could not be queued and the image goes in
 * chunks from there (shm_chunks). */
static const uint8_t *job_image_data(const struct job *j)
{
        return j->shm_chunks ? j->shm->map : j->res.image;
}

static int send_image_header(struct conn *c, struct job *j)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__ImageHeader h = BRDFD__V1__IMAGE_HEADER__INIT;
        size_t chunk = c->srv->cfg.image_chunk_bytes;
        int r;

        h.content_type = "image/x-exr";
        h.total_bytes = j->res.image_len;
        h.width = j->res.width;
        h.height = j->res.height;
        h.chunk_count = (uint32_t)((j->res.image_len + chunk - 1) / chunk);
        env.request_id = j->request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_IMAGE_HEADER;
        env.image_header = &h;
        r = conn_send(c, &env);
        if (r < 0)
                return r;
        j->header_sent = true;
        return 0;
}

/* Sends j's pending preview, if any. */
static void send_preview(struct conn *c, struct job *j)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__PreviewFrame pf = BRDFD__V1__PREVIEW_FRAME__INIT;
        struct preview_frame *f;

        pthread_mutex_lock(&j->preview_lock);
        f = j->preview;
        j->preview = NULL;
        pthread_mutex_unlock(&j->preview_lock);
        if (!f)
                return;
        pf.sequence = f->sequence;
        pf.spp = f->spp;
        pf.width = f->width;
        pf.height = f->height;
        pf.format = "image/png";
        pf.data.data = f->data;
        pf.data.len = f->len;
        pf.final = f->final;
        pf.scale = f->scale;
        pf.render_usec = f->render_usec;
        env.request_id = j->request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_PREVIEW;
        env.preview = &pf;
        if (conn_send(c, &env) == 0)
                j->frames_sent++;
        preview_frame_free(f);
}

void queue_pump_previews(struct conn *c)
{
        for (struct job *j = c->jobs; j; j = j->conn_next) {
                if (j->state != JOB_RUNNING || !j->r.prog.on)
                        continue;
                if (conn_out_pending(c) >= c->srv->cfg.image_chunk_bytes)
                        return;
                /* A cancelled (superseded) render's frames are stale. */
                if (!atomic_load(&j->cancel))
                        send_preview(c, j);
        }
}

bool queue_supersede(struct conn *c, const struct job *by)
{
        struct job *j = c->jobs;
        bool running = false;

        while (j) {
                struct job *next = j->conn_next;

                if (supersedable(j, by)) {
                        snprintf(j->cancel_msg, sizeof(j->cancel_msg),
                                 "render cancelled: superseded by request %llu (render.supersede)",
                                 (unsigned long long)by->request_id);
                        if (j->state == JOB_RUNNING)
                                running = true;
                        job_cancel(j, BRDFD__V1__ERROR_CODE__ERROR_CANCELLED);
                }
                j = next;
        }
        return running;
}

/* A reply of j's image stream could not be queued now (r). With output
 * still pending, an -ENOMEM is tried again as it drains (conn_flush pumps
 * again), as is a descriptor waiting to go (-EBUSY): true, the pump stops
 * for now. Otherwise no event would ever retry it and the render would
 * wait for ever: false, the caller ends it (stream_failed). */
static bool stream_retry_later(const struct conn *c, int r)
{
        return r == -EBUSY || (r == -ENOMEM && conn_out_pending(c) > 0);
}

/* Ends j, the head of c's sending list, whose `what` could not be queued
 * (r): an Error naming it instead of the rest of its replies (after
 * an ImageHeader and some chunks, as a Cancel mid-stream ends), and j's
 * resources go back (its shared buffer to the connection, its image; the
 * worker slot was freed when it finished). When not even the Error can
 * be queued the connection is closed (write_failed: conn_flush or the
 * tick closes it), so the client sees the end rather than waiting. */
static void stream_failed(struct conn *c, struct job *j, const char *what, int r)
{
        struct server *s = c->srv;
        int e;

        log_warning("conn %llu: request %llu: its %s could not be queued (%s) after %zu of %zu image bytes: the render ends with an error",
                    (unsigned long long)c->id, (unsigned long long)j->request_id, what, strerror(-r),
                    j->image_sent, j->res.image_len);
        c->send_head = j->q_next;
        if (!c->send_head)
                c->send_tail = NULL;
        e = job_send_error(c, j, BRDFD__V1__ERROR_CODE__ERROR_INTERNAL, "",
                           "render: its %s could not be queued for sending (%s) after %zu of %zu image bytes; the render ends here",
                           what, strerror(-r), j->image_sent, j->res.image_len);
        if (e < 0) {
                log_warning("conn %llu: request %llu: nor could its Error be queued (%s): closing the connection",
                            (unsigned long long)c->id, (unsigned long long)j->request_id, strerror(-e));
                c->write_failed = true;
                conn_update_mask(c);
        }
        audit_job(j, BRDFD__V1__ERROR_CODE__ERROR_INTERNAL);
        job_free(j);
        queue_dispatch(s);
}

/* Frames image chunks while the output buffer has room: at most one chunk
 * beyond the low-water mark is buffered per connection. A chunk's data is
 * not copied into the output buffer: it is sent from the job's image
 * (conn_send_ext), so the next chunk is framed, and the job freed, only
 * once the previous chunk's data is in the socket. Every reply that
 * cannot be queued either waits for the output to drain or ends the render
 * with an Error (stream_retry_later, stream_failed); a shared image whose
 * header cannot be queued goes in chunks from the shared buffer. */
void queue_pump_images(struct conn *c)
{
        size_t chunk = c->srv->cfg.image_chunk_bytes;

        queue_pump_previews(c);
        while (c->send_head && !c->write_failed && conn_out_pending(c) < 2 * chunk) {
                struct job *j = c->send_head;
                int r;

                if (conn_ext_pending(c))
                        break; /* conn_flush sends it and pumps again */
                if (!j->header_sent && !j->r.no_image && j->res.shared && !j->shm_chunks) {
                        r = send_shared_header(c, j);
                        if (r < 0 && stream_retry_later(c, r))
                                break;
                        if (r < 0) {
                                /* The file is in the shared buffer, still
                                 * lent to j: its chunks go from there. */
                                log_warning("conn %llu: request %llu: shared ImageHeader could not be queued (%s): the image goes in chunks",
                                            (unsigned long long)c->id, (unsigned long long)j->request_id,
                                            strerror(-r));
                                j->shm_chunks = true;
                        }
                        continue;
                }
                if (!j->header_sent && !j->r.no_image) {
                        r = send_image_header(c, j);
                        if (r < 0 && stream_retry_later(c, r))
                                break;
                        if (r < 0) {
                                stream_failed(c, j, "ImageHeader", r);
                                continue;
                        }
                }
                if (!j->r.no_image && j->image_sent < j->res.image_len) {
                        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
                        Brdfd__V1__ImageChunk ch = BRDFD__V1__IMAGE_CHUNK__INIT;
                        size_t n = j->res.image_len - j->image_sent;

                        if (n > chunk)
                                n = chunk;
                        ch.offset = j->image_sent;
                        ch.data.data = (uint8_t *)(uintptr_t)(job_image_data(j) + j->image_sent);
                        ch.data.len = n;
                        env.request_id = j->request_id;
                        env.body_case = BRDFD__V1__ENVELOPE__BODY_IMAGE_CHUNK;
                        env.image_chunk = &ch;
                        r = conn_send_ext(c, &env, ch.data.data, n);
                        if (r < 0 && stream_retry_later(c, r))
                                break;
                        if (r < 0) {
                                stream_failed(c, j, "ImageChunk", r);
                                continue;
                        }
                        j->image_sent += n;
                        continue;
                }
                r = send_render_done(c, j);
                if (r < 0 && stream_retry_later(c, r))
                        break;
                if (r < 0) {
                        stream_failed(c, j, "RenderDone", r);
                        continue;
                }
                c->send_head = j->q_next;
                if (!c->send_head)
                        c->send_tail = NULL;
                job_free(j);
                /* This connection may run again. */
                queue_dispatch(c->srv);
        }
}

static void finish_render(struct server *s, struct conn *c, struct job *j)
{
        stats_render_done(&s->stats, j->res.render_usec);
        /* The final preview goes before the image, whatever the backlog
         * (one frame; the image's chunks wait for the client to read). */
        if (j->r.prog.on)
                send_preview(c, j);
        /* An image that did not go into the shared buffer: the buffer is
         * free again for the connection's next one. */
        if (!j->res.shared)
                job_return_shm(j, false);
        j->state = JOB_SENDING;
        j->q_next = NULL;
        if (c->send_tail)
                c->send_tail->q_next = j;
        else
                c->send_head = j;
        c->send_tail = j;
        queue_pump_images(c);
}

static void job_done(struct server *s, struct job *j)
{
        struct conn *c = j->conn;

        if (j->run_prev)
                j->run_prev->run_next = j->run_next;
        else
                s->running_jobs = j->run_next;
        if (j->run_next)
                j->run_next->run_prev = j->run_prev;
        s->running--;
        if (j->kind == JOB_BUILD)
                s->running_builds--;
        if (!c) {
                job_free(j); /* its connection is gone: nothing to reply */
                return;
        }
        if (atomic_load(&j->cancel) && j->res.ret == 0 && j->kind != JOB_BUILD) {
                /* Finished before it saw the cancel flag: still cancelled. */
                j->res.ret = -ECANCELED;
                j->res.code = j->cancel_code;
                snprintf(j->res.field, sizeof(j->res.field), "request_id");
                snprintf(j->res.err.msg, sizeof(j->res.err.msg), "render cancelled");
        }
        if (j->res.ret == -ECANCELED && j->cancel_msg[0])
                snprintf(j->res.err.msg, sizeof(j->res.err.msg), "%s", j->cancel_msg);
        if (j->res.ret < 0) {
                job_send_error(c, j, j->res.code, j->res.field, "%s", j->res.err.msg);
                audit_job(j, j->res.code);
        } else if (j->kind == JOB_BUILD) {
                finish_build(s, c, j);
        } else if (j->kind == JOB_COMPARE) {
                finish_compare(s, c, j);
        } else {
                finish_render(s, c, j);
                return;
        }
        job_free(j);
}

void queue_on_done(struct server *s)
{
        struct job *j = sched_take_done(&s->sched);

        while (j) {
                struct job *next = j->done_next;

                job_done(s, j);
                j = next;
        }
        queue_progress(s);
        queue_dispatch(s);
}

void queue_progress(struct server *s)
{
        for (struct job *j = s->running_jobs; j; j = j->run_next)
                if (j->conn && j->r.prog.on)
                        queue_pump_previews(j->conn);
        for (struct job *j = s->running_jobs; j; j = j->run_next) {
                unsigned done = atomic_load(&j->tiles_done);

                if (j->conn && j->kind != JOB_BUILD && done != j->sent_tiles) {
                        j->sent_tiles = done;
                        send_progress(j->conn, j, 0);
                }
        }
}

/* Cancels one job of its connection: queued -> removed and answered now,
 * running -> flag set (answered when the worker returns), sending ->
 * stream stopped and answered. */
void job_cancel(struct job *j, int code)
{
        struct conn *c = j->conn;
        struct server *s = j->srv;

        j->cancel_code = code;
        if (j->state == JOB_RUNNING) {
                atomic_store(&j->cancel, 1);
                return;
        }
        if (j->state == JOB_QUEUED) {
                struct job **pp = &c->q_head, *prev = NULL;

                while (*pp && *pp != j) {
                        prev = *pp;
                        pp = &(*pp)->q_next;
                }
                if (*pp)
                        *pp = j->q_next;
                if (c->q_tail == j)
                        c->q_tail = prev;
                c->queued--;
                s->queued_total--;
                if (!c->q_head)
                        rr_remove(s, c);
        } else {
                struct job **pp = &c->send_head, *prev = NULL;

                while (*pp && *pp != j) {
                        prev = *pp;
                        pp = &(*pp)->q_next;
                }
                if (*pp)
                        *pp = j->q_next;
                if (c->send_tail == j)
                        c->send_tail = prev;
        }
        job_send_error(c, j, code, "request_id", "%s",
                        code == BRDFD__V1__ERROR_CODE__ERROR_SHUTTING_DOWN
                                ? "cancelled: the daemon is shutting down"
                                : j->cancel_msg[0] ? j->cancel_msg : "cancelled");
        audit_job(j, code);
        job_free(j);
        server_update_stats(s);
}

/* The connection is going away: queued and sending jobs are freed now,
 * running ones are cancelled and orphaned (freed when the worker returns). */
static void drop_jobs(struct conn *c, int audit_code)
{
        struct server *s = c->srv;
        struct job *j = c->jobs;

        while (j) {
                struct job *next = j->conn_next;

                audit_job(j, audit_code);
                if (j->state == JOB_RUNNING) {
                        atomic_store(&j->cancel, 1);
                        job_unlink_conn(j);
                } else {
                        if (j->state == JOB_QUEUED)
                                s->queued_total--;
                        job_free(j);
                }
                j = next;
        }
        c->q_head = c->q_tail = c->send_head = c->send_tail = NULL;
        c->queued = 0;
        rr_remove(s, c);
}

void conn_drop_jobs(struct conn *c)
{
        drop_jobs(c, AUDIT_DISCONNECTED);
}

unsigned conn_fail_jobs(struct conn *c, int code, const char *field, const char *msg)
{
        unsigned n = 0;

        for (struct job *j = c->jobs; j; j = j->conn_next, n++)
                job_send_error(c, j, code, field, "%s", msg);
        drop_jobs(c, code);
        server_update_stats(c->srv);
        return n;
}
