/* One handler per request type. Each either replies at once or creates a
 * job; every failure is one Error reply naming the field or limit. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "brdf.h"
#include "exr.h"
#include "job.h"
#include "audit.h"
#include "log.h"
#include "server.h"
#include "upload.h"
#include "validate.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x

#ifndef BRDFD_VERSION
#define BRDFD_VERSION "unknown"
#endif

/* The error is also the request's audit record (ev: upload, render or
 * compare; the scene is not known yet when a request is refused here). */
static void send_upload_error(struct conn *c, enum audit_event ev, uint64_t id, int r,
                              const struct upload_error *ue)
{
        int code = r == -ENOMEM ? EC(INTERNAL) : ue->code;

        if (r == -ENOMEM)
                conn_send_error(c, id, code, "", "out of memory");
        else
                conn_send_error(c, id, code, ue->field, "%s", ue->msg);
        audit_request(c, ev, id, NULL, code, 0);
}

/* An upload that ended before becoming a job: its audit record. */
static void audit_upload(struct conn *c, uint64_t id, const char *scene, int code)
{
        uint64_t now = loop_now_usec();

        audit_request(c, AUDIT_UPLOAD, id, scene, code,
                      c->upload_started_usec && now > c->upload_started_usec ? now - c->upload_started_usec : 0);
}

static void reply(struct conn *c, uint64_t id, BrdfEnvelope *env)
{
        env->request_id = id;
        conn_send(c, env);
        stats_request_done(&c->srv->stats, c->req_kind, true);
}

/* Capability lists: names from the render core, NULL-terminated. */
static size_t count_names(const char *const *names)
{
        size_t n = 0;

        while (names && names[n])
                n++;
        return n;
}

static void handle_hello(struct conn *c, uint64_t id, const Brdfd__V1__Hello *h)
{
        const struct brdfd_config *cfg = &c->srv->cfg;
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__HelloReply r = BRDFD__V1__HELLO_REPLY__INIT;
        Brdfd__V1__Limits lim = BRDFD__V1__LIMITS__INIT;
        char *integrators[2], *layers[IMAGE_LAYER_COUNT], *comps[EXR_OUT_COMPRESSION_COUNT];
        struct scene_limits sl;

        if (h->protocol_version != BRDFD_PROTOCOL_VERSION) {
                conn_send_error(c, id, EC(VERSION), "hello.protocol_version",
                                "hello.protocol_version: %u not supported (this daemon speaks %u)",
                                h->protocol_version, BRDFD_PROTOCOL_VERSION);
                return;
        }
        c->hello_done = true;
        r.protocol_version = BRDFD_PROTOCOL_VERSION;
        r.server_version = BRDFD_VERSION;
        r.models = (char **)brdf_model_names();
        r.n_models = count_names(brdf_model_names());
        r.evaluators = (char **)brdf_evaluator_names();
        r.n_evaluators = count_names(brdf_evaluator_names());
        r.normalizations = (char **)brdf_normalization_names();
        r.n_normalizations = count_names(brdf_normalization_names());
        integrators[0] = (char *)render_integrator_name(RENDER_INTEGRATOR_DIRECT);
        integrators[1] = (char *)render_integrator_name(RENDER_INTEGRATOR_PATH);
        r.integrators = integrators;
        r.n_integrators = 2;
        for (int i = 0; i < IMAGE_LAYER_COUNT; i++)
                layers[i] = (char *)image_layer_name((enum image_layer)i);
        r.layers = layers;
        r.n_layers = IMAGE_LAYER_COUNT;
        /* Only what this OpenEXRCore can write (no DWA in 3.1): a client
         * checks a scene's compression against this list before upload. */
        r.n_compressions = 0;
        for (int i = 0; i < EXR_OUT_COMPRESSION_COUNT; i++)
                if (exr_out_compression_supported((enum exr_out_compression)i))
                        comps[r.n_compressions++] = (char *)exr_out_compression_name((enum exr_out_compression)i);
        r.compressions = comps;
        lim.max_frame_bytes = cfg->max_frame_bytes;
        lim.max_triangles = cfg->max_triangles;
        lim.max_vertices = cfg->max_vertices;
        lim.max_meshes = cfg->max_meshes;
        lim.max_spheres = cfg->max_spheres;
        lim.max_width = cfg->max_width;
        lim.max_height = cfg->max_height;
        lim.max_spp = cfg->max_spp;
        lim.max_time_budget_ms = cfg->max_time_budget_ms;
        lim.max_materials = cfg->max_materials;
        lim.max_lights = cfg->max_lights;
        lim.max_clip_planes = cfg->max_clip_planes;
        lim.mesh_origin = true; /* v1.3: MeshHeader.origin / InlineMesh.origin honoured */
        lim.max_queue = cfg->max_queue;
        lim.max_queue_per_client = cfg->max_queue_per_client;
        lim.max_chunk_elements = cfg->max_chunk_elements;
        lim.image_chunk_bytes = cfg->image_chunk_bytes;
        lim.max_depth = cfg->max_depth;
        lim.max_layers = cfg->max_layers;
        lim.cache_budget_mb = cfg->cache_budget_mb;
        lim.max_output_bytes = cfg->max_output_bytes;
        lim.read_timeout_ms = cfg->read_timeout_ms;
        lim.idle_timeout_ms = cfg->idle_timeout_ms;
        lim.max_clients = cfg->max_clients;
        lim.drain_grace_ms = cfg->drain_grace_ms;
        scene_limits_default(&sl);
        lim.max_abs_coordinate = sl.max_abs_coordinate;
        lim.max_fov_deg = LIM_FOV_MAX_DEG;
        lim.max_exponent = BRDF_N_MAX;
        lim.max_spot_deg = LIM_SPOT_MAX_DEG;
        lim.max_clients_per_uid = cfg->max_clients_per_uid;
        lim.hello_timeout_ms = cfg->hello_timeout_ms;
        lim.upload_timeout_ms = cfg->upload_timeout_ms;
        lim.max_upload_mb = cfg->max_upload_mb;
        lim.upload_budget_mb = cfg->upload_budget_mb;
        r.limits = &lim;
        /* v1.4: shared images only where a descriptor can come through
         * (one arrived since the previous Hello: this one's probe), and
         * only once asked for. A later Hello may turn them on or off. */
        c->shared_ok = h->fd_probe && c->fd_probe_seen && cfg->shared_image_budget_mb > 0;
        c->fd_probe_seen = false; /* a later Hello needs a probe of its own */
        r.shared_images = c->shared_ok;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY;
        env.hello_reply = &r;
        log_debug("conn %llu: hello from \"%s\"", (unsigned long long)c->id,
                  h->client_name ? h->client_name : "");
        reply(c, id, &env);
}

static void handle_stats(struct conn *c, uint64_t id)
{
        struct server *s = c->srv;
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__StatsReply r = BRDFD__V1__STATS_REPLY__INIT;
        struct brdfd_stats_snapshot snap;

        server_update_stats(s);
        stats_snapshot(&s->stats, &snap);
        r.uptime_sec = snap.uptime_sec;
        r.requests_served = snap.requests_served;
        r.requests_failed = snap.requests_failed;
        r.queue_depth = snap.queue_depth;
        r.active_renders = snap.active_renders;
        r.clients = snap.clients;
        r.cache_bytes = snap.cache_bytes;
        r.cache_scenes = snap.cache_scenes;
        r.cache_budget_bytes = s->cache.budget;
        r.renders_done = snap.renders_done;
        r.last_render_usec = snap.last_render_usec;
        r.mean_render_usec = snap.mean_render_usec;
        r.cache_evictions = s->cache.evictions;
        r.upload_bytes = snap.upload_bytes;
        r.upload_budget_bytes = s->cfg.upload_budget_mb << 20;
        r.peers_refused = snap.peers_refused;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_STATS_REPLY;
        env.stats_reply = &r;
        reply(c, id, &env);
}

static void handle_health(struct conn *c, uint64_t id)
{
        struct server *s = c->srv;
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__HealthReply r = BRDFD__V1__HEALTH_REPLY__INIT;
        struct brdfd_stats_snapshot snap;
        const char *why = conn_degraded_reason(s);
        char detail[320];

        server_update_stats(s);
        stats_snapshot(&s->stats, &snap);
        snprintf(detail, sizeof(detail),
                 "%s%squeue %u/%u, running %u/%u, cache %llu/%llu bytes, uploads %llu/%llu bytes",
                 why ? why : "", why ? "; " : "", snap.queue_depth, s->cfg.max_queue,
                 snap.active_renders, s->sched.n_threads, (unsigned long long)s->cache.bytes,
                 (unsigned long long)s->cache.budget, (unsigned long long)snap.upload_bytes,
                 (unsigned long long)(s->cfg.upload_budget_mb << 20));
        r.status = (char *)stats_status_name(snap.status);
        r.uptime_sec = snap.uptime_sec;
        r.detail = detail;
        r.peers_refused = snap.peers_refused;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HEALTH_REPLY;
        env.health_reply = &r;
        reply(c, id, &env);
}

static void handle_cancel(struct conn *c, uint64_t id, const Brdfd__V1__Cancel *m)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__CancelReply r = BRDFD__V1__CANCEL_REPLY__INIT;
        struct job *j = conn_find_job(c, m->target_request_id);
        bool upload = c->upload && c->upload_id == m->target_request_id;

        r.found = j != NULL || upload;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_CANCEL_REPLY;
        env.cancel_reply = &r;
        reply(c, id, &env);
        /* The record names the request cancelled; that request gets its
         * own record with ERROR_CANCELLED. */
        audit_request(c, AUDIT_CANCEL, m->target_request_id, NULL, r.found ? 0 : AUDIT_NOT_FOUND, 0);
        if (upload) {
                audit_upload(c, m->target_request_id, NULL, EC(CANCELLED));
                upload_free(c->upload);
                c->upload = NULL;
                c->upload_aborted = true;
                c->aborted_upload_id = m->target_request_id;
                conn_send_error(c, m->target_request_id, EC(CANCELLED), "request_id",
                                "upload cancelled");
        }
        if (j)
                job_cancel(j, EC(CANCELLED));
}

static void handle_drop(struct conn *c, uint64_t id, const Brdfd__V1__DropScene *m)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__DropSceneReply r = BRDFD__V1__DROP_SCENE_REPLY__INIT;
        uint8_t sid[SCENE_ID_BYTES];
        struct cache_client who;
        struct cache_entry *e;

        conn_cache_client(c, &who);
        if (!m->scene_id || cache_parse_id(m->scene_id, sid) < 0) {
                conn_send_error(c, id, EC(INVALID_ARGUMENT), "drop_scene.scene_id",
                                "drop_scene.scene_id: not 64 hex digits");
                audit_request(c, AUDIT_DROP, id, NULL, EC(INVALID_ARGUMENT), 0);
                return;
        }
        /* Only the caller's own reference goes. A scene it does not own is
         * answered like one that is not cached, so a probe learns nothing. */
        e = cache_lookup(&c->srv->cache, sid, &who);
        r.dropped = e && cache_unref(&c->srv->cache, e, c->uid);
        server_update_stats(c->srv);
        env.body_case = BRDFD__V1__ENVELOPE__BODY_DROP_SCENE_REPLY;
        env.drop_scene_reply = &r;
        reply(c, id, &env);
        audit_request(c, AUDIT_DROP, id, m->scene_id, r.dropped ? 0 : AUDIT_NOT_FOUND, 0);
}

static void send_upload_reply(struct conn *c, uint64_t id, const struct cache_entry *e)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneReply r = BRDFD__V1__UPLOAD_SCENE_REPLY__INIT;

        r.scene_id = (char *)e->hex;
        r.already_present = true;
        r.triangles = e->triangles;
        r.bytes = e->bytes;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_UPLOAD_REPLY;
        env.upload_reply = &r;
        reply(c, id, &env);
        audit_upload(c, id, e->hex, 0);
}

static void abort_upload(struct conn *c, uint64_t id)
{
        upload_free(c->upload);
        c->upload = NULL;
        c->upload_aborted = true;
        c->aborted_upload_id = id;
}

static void handle_upload_begin(struct conn *c, uint64_t id, const Brdfd__V1__UploadSceneBegin *b)
{
        struct upload_error ue = { 0 };
        struct upload *u = NULL;
        int r;

        if (c->upload) {
                conn_send_error(c, id, EC(BUSY), "upload_begin",
                                "upload_begin: upload %llu is still in progress on this connection (one at a time)",
                                (unsigned long long)c->upload_id);
                audit_request(c, AUDIT_UPLOAD, id, NULL, EC(BUSY), 0);
                return;
        }
        c->upload_aborted = false;
        r = upload_begin(b, &c->srv->cfg, &u, &ue);
        if (r < 0) {
                send_upload_error(c, AUDIT_UPLOAD, id, r, &ue);
                c->upload_aborted = true;
                c->aborted_upload_id = id;
                return;
        }
        upload_account(u, &c->srv->upload_bytes);
        c->upload = u;
        c->upload_id = id;
        c->upload_started_usec = loop_now_usec();
        if (u->expected[0]) {
                uint8_t sid[SCENE_ID_BYTES], hd[SCENE_ID_BYTES];
                struct cache_client who;
                struct cache_entry *e;

                /* Only a scene the caller may see short-cuts the upload:
                 * claiming another uid's id proves nothing, so it uploads. */
                conn_cache_client(c, &who);
                cache_parse_id(u->expected, sid);
                e = cache_lookup(&c->srv->cache, sid, &who);
                if (!e)
                        return; /* checked against the computed id at End */
                /* A claim is trusted only as far as it can be checked now:
                 * the header must be the cached scene's. */
                upload_header_digest(u, hd);
                if (memcmp(hd, e->header_digest, sizeof(hd)) != 0) {
                        conn_send_error(c, id, EC(INVALID_ARGUMENT), "upload_begin.expected_scene_id",
                                        "upload_begin.expected_scene_id: %s is cached with a different header (%llu triangles; this Begin: %u meshes, %u spheres)",
                                        e->hex, (unsigned long long)e->triangles, u->n_meshes,
                                        u->n_spheres);
                        audit_upload(c, id, NULL, EC(INVALID_ARGUMENT));
                        abort_upload(c, id);
                        return;
                }
                /* Cached: answer now; the chunks that follow (and End,
                 * which is then optional) are dropped quietly. */
                send_upload_reply(c, id, e);
                abort_upload(c, id);
        }
}

/* Chunks/End of an upload that failed or was answered early are dropped
 * quietly (failure already reported) until the next Begin. */
static bool upload_skipped(struct conn *c, uint64_t id)
{
        return !c->upload && c->upload_aborted && c->aborted_upload_id == id;
}

static void handle_upload_chunk(struct conn *c, uint64_t id, const Brdfd__V1__UploadSceneChunk *ch)
{
        struct upload_error ue = { 0 };
        int r;

        if (!c->upload || c->upload_id != id) {
                if (!upload_skipped(c, id))
                        conn_send_error(c, id, EC(PROTOCOL), "upload_chunk",
                                        "upload_chunk: no upload in progress with request_id %llu",
                                        (unsigned long long)id);
                return;
        }
        r = upload_chunk(c->upload, ch, &c->srv->cfg, &ue);
        if (r < 0) {
                send_upload_error(c, AUDIT_UPLOAD, id, r, &ue);
                abort_upload(c, id);
        }
}

static void handle_upload_end(struct conn *c, uint64_t id)
{
        struct server *s = c->srv;
        struct upload_error ue = { 0 };
        struct cache_client who;
        struct cache_entry *e;
        struct job *j;
        int r;

        conn_cache_client(c, &who);
        if (!c->upload || c->upload_id != id) {
                if (!upload_skipped(c, id))
                        conn_send_error(c, id, EC(PROTOCOL), "upload_end",
                                        "upload_end: no upload in progress with request_id %llu",
                                        (unsigned long long)id);
                c->upload_aborted = false;
                return;
        }
        r = upload_finish(c->upload, &ue);
        if (r == 0 && c->upload->expected[0]) {
                uint8_t claim[SCENE_ID_BYTES];
                char hex[SCENE_ID_HEX];

                cache_parse_id(c->upload->expected, claim);
                if (memcmp(claim, c->upload->id, SCENE_ID_BYTES) != 0) {
                        cache_format_id(c->upload->id, hex);
                        r = upload_error_set(&ue, EC(INVALID_ARGUMENT), "upload_begin.expected_scene_id",
                                             "upload_begin.expected_scene_id: claimed %.64s, the geometry sent has id %s (not cached)",
                                             c->upload->expected, hex);
                }
        }
        if (r < 0) {
                send_upload_error(c, AUDIT_UPLOAD, id, r, &ue);
                abort_upload(c, id);
                c->upload_aborted = false;
                return;
        }
        /* A scene the caller may already see is answered at once (and the
         * caller, who sent the whole geometry, gets its own reference).
         * One it may not see is built as if new, even when another uid
         * cached the same content: neither the reply nor its timing may
         * tell that someone else holds it. The build then only adds a
         * reference to the stored copy (finish_build). */
        e = cache_lookup(&s->cache, c->upload->id, &who);
        if (e) {
                if (cache_ref(e, &who) < 0) {
                        conn_send_error(c, id, EC(INTERNAL), "", "out of memory");
                        audit_upload(c, id, NULL, EC(INTERNAL));
                } else
                        send_upload_reply(c, id, e);
                abort_upload(c, id);
                c->upload_aborted = false;
                return;
        }
        j = job_new(s, c, JOB_BUILD, id);
        if (!j) {
                conn_send_error(c, id, EC(INTERNAL), "", "out of memory");
                audit_upload(c, id, NULL, EC(INTERNAL));
                abort_upload(c, id);
                return;
        }
        j->upload = c->upload;
        c->upload = NULL;
        if (queue_push(s, j) < 0) {
                audit_job(j, EC(BUSY));
                job_free(j);
        }
}

/* Common to Render and Compare: validate, resolve and pin the scene, queue. */
static void submit_render(struct conn *c, uint64_t id, enum job_kind kind,
                          const Brdfd__V1__RenderRequest *rr, const char *prefix,
                          const Brdfd__V1__CompareRequest *cmp)
{
        enum audit_event ev = kind == JOB_COMPARE ? AUDIT_COMPARE : AUDIT_RENDER;
        struct server *s = c->srv;
        struct upload_error ue = { 0 };
        struct job *j;
        int r;

        if (!rr) {
                conn_send_error(c, id, EC(INVALID_ARGUMENT), prefix, "%s: required", prefix);
                audit_request(c, ev, id, NULL, EC(INVALID_ARGUMENT), 0);
                return;
        }
        if (conn_find_job(c, id)) {
                conn_send_error(c, id, EC(INVALID_ARGUMENT), "request_id",
                                "request_id: %llu is already in flight on this connection",
                                (unsigned long long)id);
                audit_request(c, ev, id, NULL, EC(INVALID_ARGUMENT), 0);
                return;
        }
        if (rr->scene_case == BRDFD__V1__RENDER_REQUEST__SCENE__NOT_SET) {
                conn_send_error(c, id, EC(INVALID_ARGUMENT), "render.scene_id",
                                "%s: scene_id or inline_scene is required", prefix);
                audit_request(c, ev, id, NULL, EC(INVALID_ARGUMENT), 0);
                return;
        }
        /* v1.4: a shared_image request hands the shared buffer back: the
         * client no longer reads the image an earlier ImageHeader put
         * there (one whose header is not sent yet is still lent). */
        if (rr->shared_image && c->shared_ok && !c->shm_lent)
                c->shm_held = false;
        j = job_new(s, c, kind, id);
        if (!j) {
                conn_send_error(c, id, EC(INTERNAL), "", "out of memory");
                audit_request(c, ev, id, NULL, EC(INTERNAL), 0);
                return;
        }
        r = job_prepare_render(j, rr, prefix, &s->cfg, &ue);
        if (r == 0 && cmp) {
                int ea, na;

                r = job_prepare_shading(cmp->a, "compare.a", &s->cfg, &ea, &na, &ue);
                if (r == 0)
                        r = job_prepare_shading(cmp->b, "compare.b", &s->cfg, &j->r.evaluator_b,
                                                &j->r.normalization_b, &ue);
                if (r == 0)
                        for (uint32_t i = 0; i < j->r.req.material_count; i++) {
                                j->r.materials[i].evaluator = ea;
                                j->r.materials[i].normalization = na;
                        }
        }
        if (r == 0 && rr->scene_case == BRDFD__V1__RENDER_REQUEST__SCENE_SCENE_ID) {
                uint8_t sid[SCENE_ID_BYTES];
                struct cache_client who;
                struct cache_entry *e = NULL;

                /* Another uid's scene is "not cached" for this caller. */
                conn_cache_client(c, &who);
                if (cache_parse_id(rr->scene_id, sid) == 0)
                        e = cache_lookup(&s->cache, sid, &who);
                if (!e) {
                        ue.code = EC(NOT_FOUND);
                        snprintf(ue.field, sizeof(ue.field), "render.scene_id");
                        snprintf(ue.msg, sizeof(ue.msg),
                                 "%s.scene_id: \"%.64s\" is not cached (upload it again)", prefix,
                                 rr->scene_id);
                        r = -ENOENT;
                } else {
                        cache_pin(e);
                        j->pin = e;
                        j->scene = scene_ref(e->scene);
                }
        }
        if (r < 0) {
                send_upload_error(c, ev, id, r, &ue);
                job_free(j);
                return;
        }
        /* Supersede only once the new request is valid and the queue will
         * take it: a mistake in it, or a full queue, leaves the render in
         * flight alone. */
        if (j->r.supersede) {
                if (queue_admit(s, j, true) < 0) {
                        audit_job(j, EC(BUSY));
                        job_free(j);
                        return;
                }
                j->run_first = queue_supersede(c, j);
        }
        if (queue_push(s, j) < 0) {
                audit_job(j, EC(BUSY));
                job_free(j);
        }
}

/* The metrics' request kind of an envelope body. */
static enum stats_kind kind_of_body(int bc)
{
        switch (bc) {
        case BRDFD__V1__ENVELOPE__BODY_HELLO:
                return STATS_KIND_HELLO;
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_BEGIN:
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_CHUNK:
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_END:
                return STATS_KIND_UPLOAD;
        case BRDFD__V1__ENVELOPE__BODY_RENDER:
                return STATS_KIND_RENDER;
        case BRDFD__V1__ENVELOPE__BODY_COMPARE:
                return STATS_KIND_COMPARE;
        case BRDFD__V1__ENVELOPE__BODY_CANCEL:
                return STATS_KIND_CANCEL;
        case BRDFD__V1__ENVELOPE__BODY_STATS:
                return STATS_KIND_STATS;
        case BRDFD__V1__ENVELOPE__BODY_HEALTH:
                return STATS_KIND_HEALTH;
        case BRDFD__V1__ENVELOPE__BODY_DROP_SCENE:
                return STATS_KIND_DROP;
        default:
                return STATS_KIND_OTHER;
        }
}

void handle_envelope(struct conn *c, BrdfEnvelope *env)
{
        uint64_t id = env->request_id;
        int bc = env->body_case;

        c->req_kind = kind_of_body(bc);

        /* The handshake comes first: before Hello, anything else (an empty
         * envelope or an unknown body too) is a handshake error. */
        if (!c->hello_done && bc != BRDFD__V1__ENVELOPE__BODY_HELLO) {
                conn_send_error(c, id, EC(HANDSHAKE), "hello",
                                "%s before hello: the first request must be Hello",
                                bc == BRDFD__V1__ENVELOPE__BODY__NOT_SET ? "an envelope with no (or an unknown) body"
                                                                         : frame_body_name(bc));
                return;
        }
        if (bc == BRDFD__V1__ENVELOPE__BODY__NOT_SET) {
                conn_send_error(c, id, EC(UNKNOWN_TYPE), "body",
                                "envelope: no body, or a message type this daemon does not know");
                return;
        }
        if (c->srv->draining && (bc == BRDFD__V1__ENVELOPE__BODY_UPLOAD_CHUNK ||
                                 bc == BRDFD__V1__ENVELOPE__BODY_UPLOAD_END)) {
                /* One error ends an upload caught by the drain; the rest of
                 * its chunks are dropped quietly. */
                if (upload_skipped(c, id))
                        return;
                if (c->upload && c->upload_id == id)
                        abort_upload(c, id);
        }
        if (c->srv->draining && bc != BRDFD__V1__ENVELOPE__BODY_HELLO &&
            bc != BRDFD__V1__ENVELOPE__BODY_STATS && bc != BRDFD__V1__ENVELOPE__BODY_HEALTH &&
            bc != BRDFD__V1__ENVELOPE__BODY_CANCEL) {
                conn_send_error(c, id, EC(SHUTTING_DOWN), "", "%s: the daemon is shutting down",
                                frame_body_name(bc));
                return;
        }
        switch (bc) {
        case BRDFD__V1__ENVELOPE__BODY_HELLO:
                handle_hello(c, id, env->hello);
                break;
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_BEGIN:
                handle_upload_begin(c, id, env->upload_begin);
                break;
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_CHUNK:
                handle_upload_chunk(c, id, env->upload_chunk);
                break;
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_END:
                handle_upload_end(c, id);
                break;
        case BRDFD__V1__ENVELOPE__BODY_RENDER:
                submit_render(c, id, JOB_RENDER, env->render, "render", NULL);
                break;
        case BRDFD__V1__ENVELOPE__BODY_COMPARE:
                submit_render(c, id, JOB_COMPARE, env->compare->render, "compare.render",
                              env->compare);
                break;
        case BRDFD__V1__ENVELOPE__BODY_CANCEL:
                handle_cancel(c, id, env->cancel);
                break;
        case BRDFD__V1__ENVELOPE__BODY_STATS:
                handle_stats(c, id);
                break;
        case BRDFD__V1__ENVELOPE__BODY_HEALTH:
                handle_health(c, id);
                break;
        case BRDFD__V1__ENVELOPE__BODY_DROP_SCENE:
                handle_drop(c, id, env->drop_scene);
                break;
        default:
                conn_send_error(c, id, EC(UNKNOWN_TYPE), "body",
                                "%s: not a request (a reply type sent to the daemon)",
                                frame_body_name(bc));
        }
}
