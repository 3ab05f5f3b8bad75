/* The daemon's shared state: server, connections, jobs.
 *
 * Threading: the event loop thread owns every struct conn, the queue, the
 * scene cache and every field of struct job except those marked (worker),
 * which the worker running the job writes before handing it back through
 * the done list (sched.c), and the atomics (progress, cancel). */
#ifndef BRDFD_SERVER_H
#define BRDFD_SERVER_H

#include <pthread.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>
#include <sys/types.h>

#include "cache.h"
#include "config.h"
#include "error.h"
#include "frame.h"
#include "loop.h"
#include "exr.h"
#include "render.h"
#include "pool.h"
#include "stats.h"
#include "notify.h"

struct conn;
struct upload;

enum job_kind { JOB_BUILD, JOB_RENDER, JOB_COMPARE };
enum job_state { JOB_QUEUED, JOB_RUNNING, JOB_SENDING };

/* A progressive render's passes (PROTOCOL.md "Progressive frames"): a
 * first pass at 1/scale of the size, then full-size passes at spp
 * every_spp, 2 every_spp, 4 every_spp ... and the requested spp last. */
#define JOB_MAX_PASSES 40
struct job_pass {
        uint32_t spp;
        uint32_t scale;       /* 1: full size */
};

struct job_progressive {
        bool on;
        uint32_t every_ms;    /* 0: every pass */
        uint32_t n_passes;
        struct job_pass passes[JOB_MAX_PASSES];
};

/* One encoded preview, handed from the worker to the loop. */
struct preview_frame {
        uint32_t sequence, spp, width, height, scale;
        bool final;
        uint64_t render_usec;
        uint8_t *data;        /* PNG */
        size_t len;
};

/* What a worker needs to render: the converted request. Arrays are owned. */
struct job_render {
        struct render_request req;
        struct light_desc *lights;
        struct brdf_params *materials;
        float *opacity;                      /* per material, NULL when all opaque */
        /* v1.2 clipping (render_request points here) */
        struct render_clip_plane clip_planes[RENDER_MAX_CLIP_PLANES];
        struct render_clip_box clip_box;
        float cap_colors[3 * RENDER_MAX_MATERIALS];
        /* The request's points in world coordinates, in double: job_rebase
         * turns them into the render core's floats relative to the scene's
         * origin once the scene is known (camera eye and look_at, light
         * positions / rect corners, clip plane points, clip box). */
        double eye[3], look_at[3];
        double (*light_pos)[3];              /* one per light */
        double clip_point[RENDER_MAX_CLIP_PLANES][3];
        double box_min[3], box_max[3];
        struct exr_write_options exr;
        int evaluator_b, normalization_b;    /* compare: second shading */
        bool no_image;
        bool shared_image;                   /* v1.4 RenderRequest.shared_image */
        double time_budget_s;
        struct job_progressive prog;
        bool supersede;
        /* inline scene: the request itself, kept for the worker to build */
        BrdfEnvelope *inline_env;
};

/* A connection's shared image buffer (v1.4, PROTOCOL.md "Shared
 * images"): a memfd sealed against shrinking and growing (so the client
 * that maps it can never make the daemon's writes fault), mapped here for
 * as long as it lives, passed to the client once (sent) and reused for
 * every image that fits, so neither side maps or faults in fresh pages
 * per image. Owned by one connection, or lent to one job. */
struct shm_image {
        int fd;
        /* A dup of fd made with the buffer, for the client: the SCM_RIGHTS
         * pass closes its copy once sent, and a dup made only when the
         * header goes out could fail (EMFILE) after the image is in the
         * buffer, with no way left to send it. -1 once handed over. */
        int pass_fd;
        uint8_t *map;
        size_t size;
        bool sent;                /* the client has it (SCM_RIGHTS with an ImageHeader) */
};

/* Shared buffers one connection is ever passed: the first and one larger
 * replacement. A descriptor sent and not yet read counts against the
 * daemon user's RLIMIT_NOFILE (the kernel's in-flight limit), so a client
 * that asks for ever larger images without reading must not be able to
 * pile them up: at most 2 x max_clients are in flight. */
#define SHM_MAX_PASSES 2

struct job_result {
        int ret;                  /* 0 or negative errno */
        int code;                 /* Brdfd__V1__ErrorCode when ret < 0 */
        char field[64];
        struct core_error err;
        uint8_t *image;           /* EXR file (NULL when shared) */
        size_t image_len;
        bool shared;              /* the file is in job->shm->map[0 .. image_len) */
        size_t image_cap;         /* exr_buffer.cap: given back by exr_buffer_release */
        uint32_t width, height;
        uint64_t scene_usec, render_usec, encode_usec;
        uint64_t half_clamped;    /* values beyond +-65504 in half output */
        struct render_report report;
        /* compare */
        uint64_t usec_a, usec_b;
        double rmse, max_abs, psnr_db;
        struct render_report report_b;
        /* build */
        struct scene *scene;
        uint64_t build_usec;
};

struct job {
        uint64_t request_id;
        enum job_kind kind;
        enum job_state state;
        struct server *srv;
        struct conn *conn;            /* NULL once the connection is gone */
        struct job *conn_prev, *conn_next; /* all jobs of conn */
        struct job *q_next;           /* conn's FIFO of queued jobs / sending list */
        struct job *run_prev, *run_next;   /* server's running list */
        struct job *done_next;        /* sched done list */

        struct cache_entry *pin;      /* cached scene this job uses */
        struct scene *scene;          /* reference for the worker (or NULL: inline) */
        struct upload *upload;        /* JOB_BUILD */
        struct job_render r;

        atomic_int cancel;            /* read by render_run before every tile */
        int cancel_code;              /* error code to reply when cancelled */
        atomic_uint tiles_done, tiles_total;
        atomic_uint_fast64_t progress_usec; /* last progress wakeup (worker) */
        unsigned sent_tiles;          /* last Progress sent (loop) */

        uint64_t t_accept, t_start, t_end;
        struct job_result res;        /* (worker) */

        size_t image_sent;            /* JOB_SENDING: bytes framed so far */
        bool header_sent;
        /* Shared images: set at dispatch when the job may encode into the
         * connection's shared buffer; shm is that buffer, lent (NULL: the
         * worker creates one), given back once the header is sent. */
        bool shm_claim;
        bool shm_may_create;          /* the connection may pass another buffer */
        struct shm_image *shm;
        /* loop: the image is in shm but its shared ImageHeader could not be
         * queued (conn_send failed): it goes in chunks from shm->map, and
         * shm stays lent to the job until the job is freed. */
        bool shm_chunks;

        /* Progressive: the newest frame the worker encoded and the loop
         * has not sent yet (one at most: a newer one replaces it, counted
         * in frames_dropped), under preview_lock. */
        pthread_mutex_t preview_lock;
        struct preview_frame *preview;
        uint64_t frames_dropped;      /* under preview_lock */
        uint64_t frames_sent;         /* loop */
        char cancel_msg[96];          /* loop: the message of a superseded job's error */
        bool run_first;               /* loop: supersedes a running job, dispatched first */
};

struct conn {
        int fd;
        uint64_t id;
        struct server *srv;
        struct conn *prev, *next;     /* server's list */
        struct frame_reader rd;
        uint8_t *out;
        size_t out_len, out_off, out_cap;
        /* The data of one image chunk, sent from the job's image buffer
         * instead of being copied into out (conn_send_ext): on the wire
         * it comes after out[out_off .. ext_at) and before out[ext_at ..
         * out_len). NULL when none is pending. */
        const uint8_t *ext;
        size_t ext_len, ext_at;
        unsigned loop_mask;
        bool hello_done;
        /* v1.4 shared images: a descriptor came since the last Hello (the
         * next Hello's probe; closed at once, as every descriptor a client
         * sends), the handshake offered shared images, the buffer (NULL
         * when none yet or lent to a job: shm_lent), and whether the
         * client may still be reading the last image put there (until a
         * RenderRequest with shared_image hands it back). pass_fd: a dup of
         * a new buffer's fd, sent with the next sendmsg (-1: none). */
        bool fd_probe_seen, shared_ok, shm_lent, shm_held;
        unsigned shm_passes;          /* buffers passed so far (at most SHM_MAX_PASSES) */
        struct shm_image *shm;
        int pass_fd;
        /* The kind of request the next answer ends (stats_request_done):
         * set by handle_envelope for the request in hand and by the queue
         * for a job's answer; the event loop is one thread. */
        enum stats_kind req_kind;
        bool close_after_flush;
        uint64_t closing_since_usec;  /* close_after_flush seen by the tick */
        bool write_failed;            /* a send failed: close at the next flush */
        pid_t pid;
        uid_t uid;
        gid_t gid;
        char comm[32];                /* /proc/<pid>/comm at accept (audit) */
        gid_t *groups;                /* primary gid first, then SO_PEERGROUPS */
        uint32_t n_groups;
        uint64_t accepted_usec;       /* hello_timeout_ms runs from here */
        uint64_t last_rx_usec;        /* last byte received */
        uint64_t partial_since_usec;  /* 0: no partial frame buffered */
        uint64_t revoked_usec;        /* access revoked by a reload: closing */

        struct upload *upload;        /* the one upload in progress */
        uint64_t upload_id;
        uint64_t upload_started_usec; /* upload_timeout_ms runs from here */
        bool upload_aborted;          /* chunks until End get ERROR_PROTOCOL */
        uint64_t aborted_upload_id;

        struct job *jobs;             /* every job of this connection */
        struct job *q_head, *q_tail;  /* queued, FIFO */
        unsigned queued;
        struct job *send_head, *send_tail; /* finished renders streaming their image */
        struct conn *rr_next;         /* round-robin ring of conns with queued jobs */
        bool in_rr;
};

/* A refused or finished connection whose last reply is written and whose
 * write side is shut down: its input is read and discarded until the peer
 * closes or a short deadline passes, so that closing it never resets a
 * connection with unread input (the peer would get ECONNRESET instead of
 * the reply). */
struct linger_fd {
        int fd;
        struct server *srv;
        uint64_t deadline_usec;
        size_t drained;
        struct linger_fd *prev, *next;
};

struct server {
        struct brdfd_config cfg;
        const char *config_path;
        char **overrides;
        int n_overrides;
        bool config_required;

        struct loop *loop;
        int listen_fd;
        bool listen_activated;        /* from systemd: never unlink */
        int sig_fd;
        struct render_device *dev;
        struct sched sched;
        struct scene_cache cache;
        struct brdfd_stats stats;
        struct notify_watchdog wd;
        void *modbus;                 /* struct modbus_server */
        void *metrics;                /* struct metrics_server */

        struct conn *conns;
        unsigned n_conns;
        struct linger_fd *lingering;
        unsigned n_lingering;
        uint64_t upload_bytes;        /* in-flight uploads, all connections */
        atomic_uint_fast64_t shm_bytes; /* shared image buffers, all connections (shared_image_budget_mb) */
        /* accept() ran out of descriptors (EMFILE/ENFILE): the listening
         * socket is not polled until a descriptor is freed or the retry
         * time comes; Health says degraded meanwhile. */
        bool accept_paused;
        int accept_errno;
        uint64_t accept_retry_usec;
        uint64_t accept_fail_count;   /* failures since the last log line */
        uint64_t accept_log_usec;     /* last log line about it */
        uint64_t next_conn_id;
        struct conn *rr_head, *rr_tail;
        unsigned queued_total;
        unsigned running;
        unsigned running_builds; /* of running: uploads' scene builds, not renders */
        struct job *running_jobs;

        bool draining;
        uint64_t drain_deadline_usec;
        bool drain_cancelled;
        uint64_t exit_deadline_usec;
        int exit_code;
        unsigned ticks;
        char status_last[384];        /* last STATUS= sent */
        char status_note[240];        /* appended to STATUS=: the last reload's failure */
};

/* conn.c */
void conn_accept(struct server *s);
void conn_close(struct conn *c, const char *why);
int conn_send(struct conn *c, const BrdfEnvelope *env);
/* conn_send, with fd passed (SCM_RIGHTS) in the next sendmsg, which
 * carries bytes at or before this frame's first byte. On success the
 * connection owns fd (closes it once sent, or on close); on failure it
 * stays the caller's. -EBUSY when a descriptor is still waiting to go. */
int conn_send_fd(struct conn *c, const BrdfEnvelope *env, int fd);
/* conn_send for an envelope one of whose bytes fields is data[0 .. len)
 * (an ImageChunk): that field's bytes are not copied but sent from data,
 * which must stay valid until conn_ext_pending() is false or
 * conn_ext_release() copied them. -EBUSY while another is pending. */
int conn_send_ext(struct conn *c, const BrdfEnvelope *env, const uint8_t *data, size_t len);
bool conn_ext_pending(const struct conn *c);
/* Before freeing p[0 .. len): pending bytes of the connection's ext that
 * lie in it are copied into the output buffer (the frame stays whole). */
void conn_ext_release(struct conn *c, const uint8_t *p, size_t len);
int conn_send_error(struct conn *c, uint64_t request_id, int code, const char *field,
                    const char *fmt, ...) __attribute__((format(printf, 5, 6)));
void conn_update_mask(struct conn *c);
void conn_pump(struct conn *c);
void conns_tick(struct server *s);
void conn_linger(struct server *s, int fd);
void conn_listen_event(struct loop *l, int fd, unsigned events, void *data);
void conns_free_lingering(struct server *s);
/* Reason Health gives for "degraded" on the connection side, or NULL. */
const char *conn_degraded_reason(const struct server *s);
size_t conn_out_pending(const struct conn *c);
/* The connection as the scene cache sees it (uid, groups, share groups). */
void conn_cache_client(const struct conn *c, struct cache_client *ret);
/* After a reload: connections whose peer no longer passes allow_users /
 * allow_groups get an error for each request in flight, one for the
 * connection, and are closed. Returns how many. */
unsigned conns_revoke_disallowed(struct server *s);

/* handlers.c */
void handle_envelope(struct conn *c, BrdfEnvelope *env);

/* queue.c: fairness, dispatch, completion */
/* The queue limits for j (max_queue, max_queue_per_client): 0, or
 * -EBUSY after sending j its ERROR_BUSY. With superseding, counted as if
 * what queue_supersede(j->conn, j) would cancel were gone. */
int queue_admit(struct server *s, const struct job *j, bool superseding);
int queue_push(struct server *s, struct job *j);
void queue_dispatch(struct server *s);
void queue_on_done(struct server *s);
void queue_progress(struct server *s);
void queue_pump_images(struct conn *c);
/* Sends the previews the workers have ready for c while its output buffer
 * has room (below image_chunk_bytes). */
void queue_pump_previews(struct conn *c);
/* RenderRequest.supersede: cancels every other Render/Compare of c for
 * request `by`. Returns whether one of them was running. */
bool queue_supersede(struct conn *c, const struct job *by);
void preview_frame_free(struct preview_frame *f);
struct job *job_new(struct server *s, struct conn *c, enum job_kind kind, uint64_t request_id);
void job_free(struct job *j);
void job_cancel(struct job *j, int code);
struct job *conn_find_job(struct conn *c, uint64_t request_id);
void conn_drop_jobs(struct conn *c);
/* Ends every request of c now with Error{code, field, msg} (running
 * renders are cancelled and orphaned), as conn_drop_jobs does, but replying.
 * Returns how many requests it ended. */
unsigned conn_fail_jobs(struct conn *c, int code, const char *field, const char *msg);
void server_update_stats(struct server *s);

/* shmimage.c: a shared image buffer of size bytes (memfd, sealed against
 * shrinking and growing, mapped read-write and populated, with the dup
 * to pass), counted in s->shm_bytes; -ENOSPC when it would pass
 * shared_image_budget_mb, -EMFILE when the daemon is out of descriptors
 * (the image then goes in chunks). Any thread. */
int shm_image_new(struct server *s, size_t size, struct shm_image **ret);
void shm_image_free(struct server *s, struct shm_image *b);

#endif
