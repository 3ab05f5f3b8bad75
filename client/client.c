/* libbrdfclient: one blocking connection to brdfd (see brdfclient.h).
 *
 * The connection runs one request at a time, so replies are matched by
 * request id and anything else (a late CancelReply, a reply type this
 * version does not know) is skipped, as PROTOCOL.md asks of clients. Reads
 * go through the framing library's incremental reader behind poll(2), which
 * gives every wait a timeout and lets a render loop notice a cancel flag. */
#include "brdfclient.h"

#include <errno.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <fcntl.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <time.h>
#include <unistd.h>

#include "frame.h"

#define DEFAULT_TIMEOUT_MS 60000
/* How long a failed send waits for the daemon's reason (pending_error). */
#define PENDING_ERROR_MS 1000
/* The render loop wakes this often to look at the cancel flag. */
#define CANCEL_POLL_MS 100
/* An image larger than this is not an image we asked for. */
#define MAX_IMAGE_BYTES (2ull << 30)

struct brdfc_conn {
        int fd;
        struct frame_reader rd;
        uint32_t max_frame;
        uint64_t next_id;
        int timeout_ms;
        atomic_int cancel;
        struct brdfc_caps caps;
        struct brdfc_error err;
        /* brdfc_export: fd is a file or pipe that only takes the frames (no
         * replies to read, write(2) rather than send(2)). */
        bool export_only;
        /* The ImageChunk of the envelope conn_recv returned last, when it
         * was decoded here (chunk_decode): its data is not copied but left
         * in the frame reader's buffer, at chunk_data, until the next
         * conn_recv. NULL otherwise. */
        const Brdfd__V1__ImageChunk *chunk;
        const uint8_t *chunk_data;
        /* v1.4 shared images (brdfc_set_shared_images): on, descriptors
         * received and not used yet (oldest first), the buffer mapped. */
        bool shared;
        int fdq[4];
        int nfdq;
        const uint8_t *shm_map;
        size_t shm_size;
};

const char *brdfc_version(void)
{
        return BRDFC_VERSION;
}

__attribute__((format(printf, 5, 6))) static int set_error(struct brdfc_error *e, int code,
                                                           int daemon_code, const char *field,
                                                           const char *fmt, ...)
{
        va_list ap;

        if (!e)
                return code;
        e->code = code;
        e->daemon_code = daemon_code;
        snprintf(e->field, sizeof(e->field), "%s", field ? field : "");
        va_start(ap, fmt);
        vsnprintf(e->msg, sizeof(e->msg), fmt, ap);
        va_end(ap);
        return code;
}

#define conn_error(c, code, ...) set_error(&(c)->err, (code), 0, NULL, __VA_ARGS__)

const struct brdfc_error *brdfc_last_error(const struct brdfc_conn *c)
{
        return &c->err;
}

void brdfc_set_timeout(struct brdfc_conn *c, int timeout_ms)
{
        struct timeval tv = { .tv_sec = timeout_ms / 1000, .tv_usec = (timeout_ms % 1000) * 1000 };

        c->timeout_ms = timeout_ms > 0 ? timeout_ms : DEFAULT_TIMEOUT_MS;
        if (timeout_ms > 0)
                (void)setsockopt(c->fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof(tv));
}

static int errno_of_daemon(int code)
{
        switch (code) {
        case BRDFD__V1__ERROR_CODE__ERROR_LIMIT:
        case BRDFD__V1__ERROR_CODE__ERROR_FRAME_TOO_LARGE:
                return -E2BIG;
        case BRDFD__V1__ERROR_CODE__ERROR_INVALID_ARGUMENT:
                return -EINVAL;
        case BRDFD__V1__ERROR_CODE__ERROR_NOT_FOUND:
                return -ESRCH;
        case BRDFD__V1__ERROR_CODE__ERROR_BUSY:
                return -EBUSY;
        case BRDFD__V1__ERROR_CODE__ERROR_CANCELLED:
                return -ECANCELED;
        case BRDFD__V1__ERROR_CODE__ERROR_TIMEOUT:
                return -ETIME;
        case BRDFD__V1__ERROR_CODE__ERROR_PERMISSION:
                return -EACCES;
        case BRDFD__V1__ERROR_CODE__ERROR_SHUTTING_DOWN:
                return -ESHUTDOWN;
        case BRDFD__V1__ERROR_CODE__ERROR_VERSION:
                return -EPROTONOSUPPORT;
        case BRDFD__V1__ERROR_CODE__ERROR_INTERNAL:
                return -EIO;
        default:
                return -EPROTO;
        }
}

static int daemon_error(struct brdfc_conn *c, const Brdfd__V1__Error *e)
{
        int code = errno_of_daemon(e->code);

        return set_error(&c->err, code, e->code, e->field, "%s",
                         e->message && e->message[0] ? e->message : strerror(-code));
}

/* send(2) with MSG_NOSIGNAL: a daemon that went away must give -EPIPE, not
 * kill the application with SIGPIPE. */
static int send_all(struct brdfc_conn *c, const uint8_t *p, size_t len)
{
        while (len > 0) {
                ssize_t n = c->export_only ? write(c->fd, p, len) : send(c->fd, p, len, MSG_NOSIGNAL);

                if (n < 0) {
                        if (errno == EINTR)
                                continue;
                        if (errno == EAGAIN)
                                return conn_error(c, -ETIMEDOUT, "sending to brdfd: timed out");
                        return conn_error(c, -errno, "%s: %s",
                                          c->export_only ? "writing the export" : "sending to brdfd",
                                          strerror(errno));
                }
                p += n;
                len -= (size_t)n;
        }
        return 0;
}

static int conn_recv(struct brdfc_conn *c, int timeout_ms, BrdfEnvelope **ret);

/* A daemon that refuses a connection (allow_users, max_clients, a
 * timeout) writes one Error and closes; a request sent meanwhile fails
 * with EPIPE or ECONNRESET although the reason is waiting in our receive
 * buffer. Reads it, briefly, so the caller reports the daemon's reason
 * rather than "Broken pipe". Returns the daemon's error, or send_r. */
static int pending_error(struct brdfc_conn *c, int send_r)
{
        struct brdfc_error send_err = c->err;
        int wait = c->timeout_ms < PENDING_ERROR_MS ? c->timeout_ms : PENDING_ERROR_MS;

        for (;;) {
                BrdfEnvelope *env;
                int r = conn_recv(c, wait, &env);

                if (r <= 0)
                        break;
                if (env->body_case == BRDFD__V1__ENVELOPE__BODY_ERROR) {
                        r = daemon_error(c, env->error);
                        frame_envelope_free(env);
                        return r;
                }
                frame_envelope_free(env);
        }
        c->err = send_err;
        return send_r;
}

static int conn_send(struct brdfc_conn *c, const BrdfEnvelope *env)
{
        uint8_t *buf;
        size_t len;
        int r;

        r = frame_encode(env, c->max_frame, &buf, &len);
        if (r == -EMSGSIZE)
                return conn_error(c, -E2BIG, "%s request: larger than the daemon's frame limit of %u bytes",
                                  frame_body_name(env->body_case), c->max_frame);
        if (r < 0)
                return conn_error(c, r, "encoding %s request: %s", frame_body_name(env->body_case),
                                  strerror(-r));
        r = send_all(c, buf, len);
        free(buf);
        if ((r == -EPIPE || r == -ECONNRESET) && !c->export_only)
                r = pending_error(c, r);
        return r;
}

static int64_t now_ms(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* A protobuf varint at *p (before end), at most 9 bytes (63 bits): false
 * when it is longer or cut off (then protobuf-c decides). */
static bool get_varint(const uint8_t **p, const uint8_t *end, uint64_t *ret)
{
        uint64_t v = 0;

        for (unsigned i = 0; i < 9 && *p < end; i++) {
                uint8_t b = *(*p)++;

                v |= (uint64_t)(b & 0x7f) << (7 * i);
                if (!(b & 0x80)) {
                        *ret = v;
                        return true;
                }
        }
        return false;
}

#define PB_TAG(field, wire) ((uint64_t)(field) << 3 | (wire))

/* An image chunk without protobuf-c's copy of its data (the image, most of
 * a render's bytes: copying it touches as many fresh pages again, which on
 * a VM costs more than the copy). payload must be exactly an Envelope of
 * request_id (1) and image_chunk (44) holding offset (1) and data (2), each
 * field at most once, as brdfd writes it; anything else (other fields, a
 * repeated one, a malformed one) returns NULL and is left to protobuf-c.
 * The envelope returned has image_chunk->data.len set and data.data NULL;
 * c->chunk_data points to the bytes, in the reader's buffer. */
static BrdfEnvelope *chunk_decode(struct brdfc_conn *c, const uint8_t *payload, size_t len)
{
        const uint8_t *p = payload, *end = payload + len, *data = NULL;
        bool have_id = false, have_chunk = false, have_off = false;
        uint64_t tag, n, id = 0, off = 0, dlen = 0;
        Brdfd__V1__ImageChunk *ch;
        BrdfEnvelope *env;

        while (p < end) {
                if (!get_varint(&p, end, &tag))
                        return NULL;
                if (tag == PB_TAG(1, 0) && !have_id) {
                        if (!get_varint(&p, end, &id))
                                return NULL;
                        have_id = true;
                } else if (tag == PB_TAG(BRDFD__V1__ENVELOPE__BODY_IMAGE_CHUNK, 2) && !have_chunk) {
                        const uint8_t *q, *qend;

                        if (!get_varint(&p, end, &n) || n > (uint64_t)(end - p))
                                return NULL;
                        q = p;
                        qend = p + n;
                        p = qend;
                        have_chunk = true;
                        while (q < qend) {
                                if (!get_varint(&q, qend, &tag))
                                        return NULL;
                                if (tag == PB_TAG(1, 0) && !have_off) {
                                        if (!get_varint(&q, qend, &off))
                                                return NULL;
                                        have_off = true;
                                } else if (tag == PB_TAG(2, 2) && !data) {
                                        if (!get_varint(&q, qend, &n) || n == 0 || n > (uint64_t)(qend - q))
                                                return NULL;
                                        data = q;
                                        dlen = n;
                                        q += n;
                                } else {
                                        return NULL;
                                }
                        }
                } else {
                        return NULL;
                }
        }
        if (!data)
                return NULL;
        env = malloc(sizeof(*env));
        ch = malloc(sizeof(*ch));
        if (!env || !ch) {
                free(env);
                free(ch);
                return NULL;
        }
        brdfd__v1__envelope__init(env);
        brdfd__v1__image_chunk__init(ch);
        ch->offset = off;
        ch->data.len = (size_t)dlen;
        env->request_id = id;
        env->body_case = BRDFD__V1__ENVELOPE__BODY_IMAGE_CHUNK;
        env->image_chunk = ch;
        c->chunk = ch;
        c->chunk_data = data;
        return env;
}

/* Receives one envelope, waiting at most timeout_ms (< 0: forever). Returns
 * 1 with *ret set, 0 on timeout, or a negative errno. */
static int conn_recv(struct brdfc_conn *c, int timeout_ms, BrdfEnvelope **ret)
{
        int64_t deadline = timeout_ms < 0 ? -1 : now_ms() + timeout_ms;

        /* The last chunk's bytes are gone with the next frame. */
        c->chunk = NULL;
        c->chunk_data = NULL;
        for (;;) {
                const uint8_t *payload;
                uint32_t len;
                int r = frame_reader_next(&c->rd, &payload, &len);

                if (r == -EMSGSIZE)
                        return conn_error(c, -EPROTO, "brdfd sent a frame over the %u byte limit",
                                          c->max_frame);
                if (r < 0)
                        return conn_error(c, r, "reading from brdfd: %s", strerror(-r));
                if (r == 1) {
                        BrdfEnvelope *env = chunk_decode(c, payload, len);

                        if (!env)
                                env = frame_decode(payload, len);

                        if (!env)
                                return conn_error(c, -EPROTO, "brdfd sent a malformed frame");
                        *ret = env;
                        return 1;
                }
                int wait = -1;
                if (deadline >= 0) {
                        int64_t left = deadline - now_ms();

                        if (left <= 0)
                                return 0;
                        wait = left > 1000000 ? 1000000 : (int)left;
                }
                struct pollfd pfd = { .fd = c->fd, .events = POLLIN };
                r = poll(&pfd, 1, wait);
                if (r < 0 && errno == EINTR)
                        continue;
                if (r < 0)
                        return conn_error(c, -errno, "poll: %s", strerror(errno));
                if (r == 0)
                        continue;
                long n;

                if (c->shared) {
                        int fds[4], nfds = 0;

                        n = frame_reader_fill_fds(&c->rd, c->fd, fds, 4, &nfds);
                        for (int i = 0; i < nfds && i < 4; i++) {
                                if (fds[i] < 0) /* dropped by the kernel (EMFILE): none to keep */
                                        continue;
                                if (c->nfdq < 4)
                                        c->fdq[c->nfdq++] = fds[i];
                                else
                                        close(fds[i]);
                        }
                } else {
                        n = frame_reader_fill(&c->rd, c->fd);
                }
                if (n == 0)
                        return conn_error(c, -ECONNRESET, "brdfd closed the connection");
                if (n == -EAGAIN || n == -EINTR)
                        continue;
                if (n < 0)
                        return conn_error(c, (int)n, "reading from brdfd: %s", strerror((int)-n));
        }
}

/* Waits for the reply to request id of type want. Error replies to id end
 * the wait with the daemon's code; other frames are skipped. */
static int wait_reply(struct brdfc_conn *c, uint64_t id, int want, BrdfEnvelope **ret)
{
        int64_t deadline = now_ms() + c->timeout_ms;

        for (;;) {
                BrdfEnvelope *env;
                int64_t left = deadline - now_ms();
                int r = conn_recv(c, left > 0 ? (int)left : 0, &env);

                if (r < 0)
                        return r;
                if (r == 0)
                        return conn_error(c, -ETIMEDOUT,
                                          "no %s from brdfd within %d ms (daemon stopped, hung or overloaded?)",
                                          frame_body_name(want), c->timeout_ms);
                if (env->body_case == BRDFD__V1__ENVELOPE__BODY_ERROR &&
                    (env->request_id == id || env->request_id == 0)) {
                        r = daemon_error(c, env->error);
                        frame_envelope_free(env);
                        return r;
                }
                if (env->request_id == id && (int)env->body_case == want) {
                        *ret = env;
                        return 0;
                }
                frame_envelope_free(env);
        }
}

static int call(struct brdfc_conn *c, BrdfEnvelope *req, int want, BrdfEnvelope **ret)
{
        int r;

        req->request_id = c->next_id++;
        r = conn_send(c, req);
        if (r < 0)
                return r;
        return wait_reply(c, req->request_id, want, ret);
}

#define COPY_NAME(dst, src) snprintf((dst), sizeof(dst), "%s", (src) ? (src) : "")

static void copy_names(char dst[][BRDFC_NAME_MAX], uint32_t *n, char **src, size_t count)
{
        *n = 0;
        for (size_t i = 0; i < count && i < BRDFC_CAPS_MAX; i++)
                COPY_NAME(dst[(*n)++], src[i]);
}

static void copy_caps(struct brdfc_caps *caps, const Brdfd__V1__HelloReply *h)
{
        const Brdfd__V1__Limits *l = h->limits;

        memset(caps, 0, sizeof(*caps));
        caps->protocol_version = h->protocol_version;
        COPY_NAME(caps->server_version, h->server_version);
        copy_names(caps->models, &caps->n_models, h->models, h->n_models);
        copy_names(caps->evaluators, &caps->n_evaluators, h->evaluators, h->n_evaluators);
        copy_names(caps->normalizations, &caps->n_normalizations, h->normalizations,
                   h->n_normalizations);
        copy_names(caps->integrators, &caps->n_integrators, h->integrators, h->n_integrators);
        copy_names(caps->layers, &caps->n_layers, h->layers, h->n_layers);
        copy_names(caps->compressions, &caps->n_compressions, h->compressions, h->n_compressions);
        if (!l)
                return;
        caps->limits = (struct brdfc_limits){
                .max_frame_bytes = l->max_frame_bytes,
                .max_triangles = l->max_triangles,
                .max_vertices = l->max_vertices,
                .max_meshes = l->max_meshes,
                .max_spheres = l->max_spheres,
                .max_width = l->max_width,
                .max_height = l->max_height,
                .max_spp = l->max_spp,
                .max_depth = l->max_depth,
                .max_time_budget_ms = l->max_time_budget_ms,
                .max_materials = l->max_materials,
                .max_lights = l->max_lights,
                .max_queue = l->max_queue,
                .max_queue_per_client = l->max_queue_per_client,
                .max_chunk_elements = l->max_chunk_elements,
                .image_chunk_bytes = l->image_chunk_bytes,
                .cache_budget_mb = l->cache_budget_mb,
                .max_output_bytes = l->max_output_bytes,
                .read_timeout_ms = l->read_timeout_ms,
                .idle_timeout_ms = l->idle_timeout_ms,
                .max_clients = l->max_clients,
                .drain_grace_ms = l->drain_grace_ms,
                .max_abs_coordinate = l->max_abs_coordinate,
                .max_fov_deg = l->max_fov_deg,
                .max_exponent = l->max_exponent,
                .max_spot_deg = l->max_spot_deg,
                .max_clients_per_uid = l->max_clients_per_uid,
                .hello_timeout_ms = l->hello_timeout_ms,
                .upload_timeout_ms = l->upload_timeout_ms,
                .max_upload_mb = l->max_upload_mb,
                .upload_budget_mb = l->upload_budget_mb,
                .max_layers = l->max_layers,
                .max_clip_planes = l->max_clip_planes,
                .mesh_origin = l->mesh_origin,
        };
}

static int say_hello(struct brdfc_conn *c, const char *client_name)
{
        Brdfd__V1__Hello hello = BRDFD__V1__HELLO__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *rep;
        int r;

        hello.protocol_version = BRDFD_PROTOCOL_VERSION;
        hello.client_name = (char *)(client_name ? client_name : "libbrdfclient");
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HELLO;
        env.hello = &hello;
        r = call(c, &env, BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY, &rep);
        if (r < 0)
                return r;
        copy_caps(&c->caps, rep->hello_reply);
        frame_envelope_free(rep);
        /* Frames we send must fit the daemon's limit, frames we accept ours. */
        if (c->caps.limits.max_frame_bytes >= 1024 && c->caps.limits.max_frame_bytes < c->max_frame)
                c->max_frame = c->caps.limits.max_frame_bytes;
        return 0;
}

/* connect(2) on a Unix socket blocks while the daemon's listen backlog is
 * full (a stopped or hung daemon); SO_SNDTIMEO bounds that wait (the
 * kernel's unix_stream_connect uses the send timeout) and every later send. */
static int open_socket(const char *path, int timeout_ms, struct brdfc_error *err)
{
        struct sockaddr_un sa = { .sun_family = AF_UNIX };
        struct timeval tv = { .tv_sec = timeout_ms / 1000, .tv_usec = (timeout_ms % 1000) * 1000 };
        int fd;

        if (strlen(path) >= sizeof(sa.sun_path))
                return set_error(err, -ENAMETOOLONG, 0, "socket",
                                 "socket path %s: longer than %zu bytes", path, sizeof(sa.sun_path) - 1);
        memcpy(sa.sun_path, path, strlen(path) + 1);
        fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
        if (fd < 0)
                return set_error(err, -errno, 0, "socket", "socket: %s", strerror(errno));
        (void)setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof(tv));
        while (connect(fd, (struct sockaddr *)&sa, sizeof(sa)) < 0) {
                int e = errno;

                if (e == EINTR)
                        continue;
                close(fd);
                if (e == EAGAIN)
                        return set_error(err, -ETIMEDOUT, 0, "socket",
                                         "cannot connect to brdfd at %s: not accepted within %d ms (daemon stopped, hung or overloaded?)",
                                         path, timeout_ms);
                return set_error(err, -e, 0, "socket", "cannot connect to brdfd at %s: %s", path,
                                 strerror(e));
        }
        return fd;
}

int brdfc_connect(const char *socket_path, const char *client_name, struct brdfc_conn **ret,
                  struct brdfc_error *err)
{
        return brdfc_connect_timeout(socket_path, client_name, 0, ret, err);
}

int brdfc_connect_timeout(const char *socket_path, const char *client_name, int timeout_ms,
                          struct brdfc_conn **ret, struct brdfc_error *err)
{
        struct brdfc_conn *c;
        int fd, r;

        if (timeout_ms <= 0)
                timeout_ms = DEFAULT_TIMEOUT_MS;
        if (!socket_path || !socket_path[0])
                socket_path = getenv("BRDFD_SOCKET");
        if (!socket_path || !socket_path[0])
                socket_path = BRDFC_DEFAULT_SOCKET;
        fd = open_socket(socket_path, timeout_ms, err);
        if (fd < 0)
                return fd;
        c = calloc(1, sizeof(*c));
        if (!c) {
                close(fd);
                return set_error(err, -ENOMEM, 0, NULL, "out of memory");
        }
        c->fd = fd;
        c->max_frame = FRAME_MAX_DEFAULT;
        c->next_id = 1;
        brdfc_set_timeout(c, timeout_ms);
        /* Replies may be as large as the ceiling; requests are bounded by
         * the daemon's announced limit (say_hello). */
        frame_reader_init(&c->rd, FRAME_MAX_CEILING);
        r = say_hello(c, client_name);
        if (r < 0) {
                /* The socket accepted us, then closed without a word from
                 * brdfd (no Error frame): not what brdfd does, but what an
                 * SSH-forwarded socket does when its far end cannot reach
                 * the daemon. Say so, so "tunnel down" (connect fails) and
                 * "daemon behind the tunnel down" read differently. */
                if ((r == -ECONNRESET || r == -EPIPE) && c->err.daemon_code == 0) {
                        char why[BRDFC_MSG_MAX];

                        memcpy(why, c->err.msg, sizeof(why));
                        set_error(&c->err, r, 0, "socket",
                                  "%s accepted the connection but closed it before brdfd answered (%.60s): "
                                  "through an SSH tunnel, the far end could not reach the daemon",
                                  socket_path, why);
                }
                if (err)
                        *err = c->err;
                brdfc_close(c);
                return r;
        }
        *ret = c;
        return 0;
}

void brdfc_close(struct brdfc_conn *c)
{
        if (!c)
                return;
        for (int i = 0; i < c->nfdq; i++)
                close(c->fdq[i]);
        if (c->shm_map)
                munmap((void *)(uintptr_t)c->shm_map, c->shm_size);
        frame_reader_free(&c->rd);
        if (c->fd >= 0)
                close(c->fd);
        free(c);
}

int brdfc_set_shared_images(struct brdfc_conn *c, int on)
{
        Brdfd__V1__Hello hello = BRDFD__V1__HELLO__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *rep;
        union {
                struct cmsghdr h;
                char buf[CMSG_SPACE(sizeof(int))];
        } cm;
        struct iovec iov;
        struct msghdr msg = { .msg_iov = &iov, .msg_iovlen = 1, .msg_control = cm.buf,
                              .msg_controllen = sizeof(cm.buf) };
        uint8_t *buf;
        size_t len;
        ssize_t w;
        int probe, r;

        if (!on) {
                c->shared = false; /* the buffer stays mapped until close */
                return 0;
        }
        if (c->export_only)
                return 0;
        /* A second Hello with the probe: one descriptor (/dev/null) with
         * its bytes; the daemon closes it and says whether it came. */
        hello.protocol_version = BRDFD_PROTOCOL_VERSION;
        hello.client_name = "libbrdfclient";
        hello.fd_probe = true;
        env.request_id = c->next_id++;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HELLO;
        env.hello = &hello;
        r = frame_encode(&env, c->max_frame, &buf, &len);
        if (r < 0)
                return conn_error(c, r, "encoding hello: %s", strerror(-r));
        probe = open("/dev/null", O_RDONLY | O_CLOEXEC);
        if (probe < 0) {
                free(buf);
                return conn_error(c, -errno, "/dev/null: %s", strerror(errno));
        }
        memset(&cm, 0, sizeof(cm));
        cm.h.cmsg_level = SOL_SOCKET;
        cm.h.cmsg_type = SCM_RIGHTS;
        cm.h.cmsg_len = CMSG_LEN(sizeof(int));
        memcpy(CMSG_DATA(&cm.h), &probe, sizeof(int));
        iov.iov_base = buf;
        iov.iov_len = len;
        do
                w = sendmsg(c->fd, &msg, MSG_NOSIGNAL);
        while (w < 0 && errno == EINTR);
        r = w < 0 ? -errno : 0;
        close(probe);
        if (r == 0 && (size_t)w < len) /* the descriptor went with the first bytes */
                r = send_all(c, buf + w, len - (size_t)w);
        else if (r < 0)
                r = conn_error(c, r, "sending to brdfd: %s", strerror(-r));
        free(buf);
        if (r < 0)
                return r;
        r = wait_reply(c, env.request_id, BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY, &rep);
        if (r < 0)
                return r;
        c->shared = rep->hello_reply->shared_images;
        frame_envelope_free(rep);
        return c->shared ? 1 : 0;
}

const struct brdfc_caps *brdfc_capabilities(const struct brdfc_conn *c)
{
        return &c->caps;
}

int brdfc_health(struct brdfc_conn *c, struct brdfc_health *ret)
{
        Brdfd__V1__HealthRequest req = BRDFD__V1__HEALTH_REQUEST__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *rep;
        int r;

        env.body_case = BRDFD__V1__ENVELOPE__BODY_HEALTH;
        env.health = &req;
        r = call(c, &env, BRDFD__V1__ENVELOPE__BODY_HEALTH_REPLY, &rep);
        if (r < 0)
                return r;
        memset(ret, 0, sizeof(*ret));
        COPY_NAME(ret->status, rep->health_reply->status);
        COPY_NAME(ret->detail, rep->health_reply->detail);
        ret->uptime_sec = rep->health_reply->uptime_sec;
        frame_envelope_free(rep);
        return 0;
}

int brdfc_stats(struct brdfc_conn *c, struct brdfc_stats *ret)
{
        Brdfd__V1__StatsRequest req = BRDFD__V1__STATS_REQUEST__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *rep;
        const Brdfd__V1__StatsReply *s;
        int r;

        env.body_case = BRDFD__V1__ENVELOPE__BODY_STATS;
        env.stats = &req;
        r = call(c, &env, BRDFD__V1__ENVELOPE__BODY_STATS_REPLY, &rep);
        if (r < 0)
                return r;
        s = rep->stats_reply;
        *ret = (struct brdfc_stats){
                .uptime_sec = s->uptime_sec,
                .requests_served = s->requests_served,
                .requests_failed = s->requests_failed,
                .queue_depth = s->queue_depth,
                .active_renders = s->active_renders,
                .clients = s->clients,
                .cache_bytes = s->cache_bytes,
                .cache_budget_bytes = s->cache_budget_bytes,
                .cache_evictions = s->cache_evictions,
                .upload_bytes = s->upload_bytes,
                .upload_budget_bytes = s->upload_budget_bytes,
                .cache_scenes = s->cache_scenes,
                .renders_done = s->renders_done,
                .last_render_usec = s->last_render_usec,
                .mean_render_usec = s->mean_render_usec,
                .peers_refused = s->peers_refused,
        };
        frame_envelope_free(rep);
        return 0;
}

int brdfc_cancel(struct brdfc_conn *c, uint64_t request_id, int *ret_found)
{
        Brdfd__V1__Cancel req = BRDFD__V1__CANCEL__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *rep;
        int r;

        req.target_request_id = request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_CANCEL;
        env.cancel = &req;
        r = call(c, &env, BRDFD__V1__ENVELOPE__BODY_CANCEL_REPLY, &rep);
        if (r < 0)
                return r;
        *ret_found = rep->cancel_reply->found;
        frame_envelope_free(rep);
        return 0;
}

int brdfc_drop_scene(struct brdfc_conn *c, const char *scene_id, int *ret_dropped)
{
        Brdfd__V1__DropScene req = BRDFD__V1__DROP_SCENE__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *rep;
        int r;

        req.scene_id = (char *)scene_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_DROP_SCENE;
        env.drop_scene = &req;
        r = call(c, &env, BRDFD__V1__ENVELOPE__BODY_DROP_SCENE_REPLY, &rep);
        if (r < 0)
                return r;
        *ret_dropped = rep->drop_scene_reply->dropped;
        frame_envelope_free(rep);
        return 0;
}

void brdfc_request_cancel(struct brdfc_conn *c)
{
        atomic_store(&c->cancel, 1);
}

void brdfc_result_free(struct brdfc_result *r)
{
        if (!r)
                return;
        free(r->exr);
        r->exr = NULL;
        r->exr_size = 0;
}

/* --- upload ----------------------------------------------------------------- */

/* Elements per chunk: the daemon's limit, and what fits in a frame (packed
 * uint32 varints take up to 5 bytes, floats 4; 256 bytes for the rest). */
static size_t chunk_elements(const struct brdfc_conn *c)
{
        size_t n = (c->max_frame - 256) / 5;

        if (c->caps.limits.max_chunk_elements && c->caps.limits.max_chunk_elements < n)
                n = c->caps.limits.max_chunk_elements;
        return n ? n : 1;
}

/* An Error the daemon sent while we were still streaming chunks. */
static int check_early_error(struct brdfc_conn *c, uint64_t id)
{
        if (c->export_only)
                return 0;
        for (;;) {
                BrdfEnvelope *env;
                int r = conn_recv(c, 0, &env);

                if (r <= 0)
                        return r;
                if (env->body_case == BRDFD__V1__ENVELOPE__BODY_ERROR && env->request_id == id) {
                        r = daemon_error(c, env->error);
                        frame_envelope_free(env);
                        return r;
                }
                frame_envelope_free(env);
        }
}

static int send_array(struct brdfc_conn *c, uint64_t id, uint32_t mesh, Brdfd__V1__ArrayKind kind,
                      const void *data, size_t count)
{
        size_t step = chunk_elements(c);

        for (size_t off = 0; off < count; off += step) {
                Brdfd__V1__UploadSceneChunk ch = BRDFD__V1__UPLOAD_SCENE_CHUNK__INIT;
                BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT;
                size_t n = count - off < step ? count - off : step;
                int r;

                ch.mesh = mesh;
                ch.kind = kind;
                ch.offset = off;
                if (kind == BRDFD__V1__ARRAY_KIND__ARRAY_INDICES) {
                        ch.indices = (uint32_t *)data + off;
                        ch.n_indices = n;
                } else {
                        ch.floats = (float *)data + off;
                        ch.n_floats = n;
                }
                env.request_id = id;
                env.body_case = BRDFD__V1__ENVELOPE__BODY_UPLOAD_CHUNK;
                env.upload_chunk = &ch;
                r = conn_send(c, &env);
                if (r < 0)
                        return r;
                r = check_early_error(c, id);
                if (r < 0)
                        return r;
        }
        return 0;
}

static int send_begin(struct brdfc_conn *c, uint64_t id, const struct brdfc_scene *s, const char *sid)
{
        Brdfd__V1__MeshHeader *mh = calloc(s->n_meshes + 1, sizeof(*mh));
        Brdfd__V1__MeshHeader **mhp = calloc(s->n_meshes + 1, sizeof(*mhp));
        Brdfd__V1__Sphere *sp = calloc(s->n_spheres + 1, sizeof(*sp));
        Brdfd__V1__Sphere **spp = calloc(s->n_spheres + 1, sizeof(*spp));
        Brdfd__V1__Vec3 *ctr = calloc(s->n_spheres + 1, sizeof(*ctr));
        Brdfd__V1__Vec3 *org = calloc(s->n_meshes + 1, sizeof(*org));
        Brdfd__V1__UploadSceneBegin b = BRDFD__V1__UPLOAD_SCENE_BEGIN__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT;
        int r = -ENOMEM;

        if (!mh || !mhp || !sp || !spp || !ctr || !org) {
                conn_error(c, r, "out of memory");
                goto out;
        }
        for (uint32_t i = 0; i < s->n_meshes; i++) {
                const double *o = s->meshes[i].origin;

                brdfd__v1__mesh_header__init(&mh[i]);
                mh[i].vertex_count = s->meshes[i].n_vertices;
                mh[i].triangle_count = s->meshes[i].n_triangles;
                mh[i].has_normals = s->meshes[i].normals != NULL;
                mh[i].has_colors = s->meshes[i].colors != NULL;
                mh[i].material = s->meshes[i].material;
                if (brdfc_mesh_has_origin(&s->meshes[i])) {
                        /* An older daemon would ignore the field and put
                         * the mesh at its relative positions. */
                        if (!c->export_only && !c->caps.limits.mesh_origin) {
                                r = set_error(&c->err, -ENOTSUP, 0, "meshes.origin",
                                              "meshes[%u].origin: this brdfd predates mesh origins (protocol v1.3, HelloReply.limits.mesh_origin)",
                                              i);
                                goto out;
                        }
                        brdfd__v1__vec3__init(&org[i]);
                        org[i].x = o[0], org[i].y = o[1], org[i].z = o[2];
                        mh[i].origin = &org[i];
                }
                mhp[i] = &mh[i];
        }
        for (uint32_t i = 0; i < s->n_spheres; i++) {
                brdfd__v1__sphere__init(&sp[i]);
                brdfd__v1__vec3__init(&ctr[i]);
                ctr[i].x = s->spheres[i].center[0];
                ctr[i].y = s->spheres[i].center[1];
                ctr[i].z = s->spheres[i].center[2];
                sp[i].center = &ctr[i];
                sp[i].radius = s->spheres[i].radius;
                sp[i].material = s->spheres[i].material;
                spp[i] = &sp[i];
        }
        b.n_meshes = s->n_meshes;
        b.meshes = mhp;
        b.n_spheres = s->n_spheres;
        b.spheres = spp;
        b.expected_scene_id = (char *)sid;
        env.request_id = id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_UPLOAD_BEGIN;
        env.upload_begin = &b;
        r = conn_send(c, &env);
out:
        free(mh);
        free(mhp);
        free(sp);
        free(spp);
        free(ctr);
        free(org);
        return r;
}

static void copy_upload_reply(struct brdfc_upload_info *ret, const Brdfd__V1__UploadSceneReply *u)
{
        memset(ret, 0, sizeof(*ret));
        COPY_NAME(ret->scene_id, u->scene_id);
        ret->already_present = u->already_present;
        ret->triangles = u->triangles;
        ret->bytes = u->bytes;
        ret->build_usec = u->build_usec;
}

/* After a Begin with expected_scene_id, a cached scene is answered at once.
 * A Health request right behind the Begin tells when "at once" is over: the
 * daemon handles a connection's frames in order, so an early reply comes
 * before the HealthReply. Returns 1 with *ret set when it came, 0 when the
 * geometry must be sent (should the reply come later after all, the chunks
 * are dropped by the daemon and wait_reply still finds it). */
static int probe_cached(struct brdfc_conn *c, uint64_t id, BrdfEnvelope **ret)
{
        Brdfd__V1__HealthRequest hr = BRDFD__V1__HEALTH_REQUEST__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *early = NULL;
        uint64_t hid = c->next_id++;
        int64_t deadline = now_ms() + c->timeout_ms;
        int r;

        env.request_id = hid;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HEALTH;
        env.health = &hr;
        r = conn_send(c, &env);
        while (r == 0) {
                BrdfEnvelope *e;
                int64_t left = deadline - now_ms();

                r = conn_recv(c, left > 0 ? (int)left : 0, &e);
                if (r == 0) {
                        r = conn_error(c, -ETIMEDOUT, "no reply from brdfd within %d ms", c->timeout_ms);
                        break;
                }
                if (r < 0)
                        break;
                r = 0;
                if (e->request_id == id && e->body_case == BRDFD__V1__ENVELOPE__BODY_UPLOAD_REPLY && !early) {
                        early = e;
                        continue;
                }
                if (e->request_id == id && e->body_case == BRDFD__V1__ENVELOPE__BODY_ERROR)
                        r = daemon_error(c, e->error);
                bool done = e->request_id == hid;
                frame_envelope_free(e);
                if (done || r < 0)
                        break;
        }
        if (r < 0) {
                frame_envelope_free(early);
                return r;
        }
        *ret = early;
        return early ? 1 : 0;
}

/* Every mesh's arrays in the order the protocol wants them: the one
 * place that knows which arrays a mesh has (the upload and brdfc_export
 * both send through it, so they cannot drift apart). */
static int send_meshes(struct brdfc_conn *c, uint64_t id, const struct brdfc_scene *scene)
{
        int r = 0;

        for (uint32_t i = 0; r == 0 && i < scene->n_meshes; i++) {
                const struct brdfc_mesh *m = &scene->meshes[i];

                r = send_array(c, id, i, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, m->positions,
                               3 * (size_t)m->n_vertices);
                if (r == 0 && m->normals)
                        r = send_array(c, id, i, BRDFD__V1__ARRAY_KIND__ARRAY_NORMALS, m->normals,
                                       3 * (size_t)m->n_vertices);
                if (r == 0 && m->colors)
                        r = send_array(c, id, i, BRDFD__V1__ARRAY_KIND__ARRAY_COLORS, m->colors,
                                       3 * (size_t)m->n_vertices);
                if (r == 0)
                        r = send_array(c, id, i, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, m->indices,
                                       3 * (size_t)m->n_triangles);
        }
        return r;
}

/* Vertex colours are checked before anything is sent, as the daemon
 * checks them (each in [0, 1], NaN refused): the error names the value. */
static int check_colors(struct brdfc_conn *c, const struct brdfc_scene *scene)
{
        for (uint32_t i = 0; i < scene->n_meshes; i++) {
                const struct brdfc_mesh *m = &scene->meshes[i];

                for (size_t k = 0; m->colors && k < 3 * (size_t)m->n_vertices; k++)
                        if (!(m->colors[k] >= 0.0f && m->colors[k] <= 1.0f))
                                return conn_error(c, -EINVAL, "meshes[%u].colors[%zu]: %g is not in [0, 1]", i, k,
                                                  (double)m->colors[k]);
        }
        return 0;
}

static int send_end(struct brdfc_conn *c, uint64_t id)
{
        Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_UPLOAD_END;
        env.upload_end = &end;
        return conn_send(c, &env);
}

int brdfc_upload(struct brdfc_conn *c, const struct brdfc_scene *scene,
                 struct brdfc_upload_info *ret)
{
        BrdfEnvelope *rep = NULL;
        uint64_t id = c->next_id++;
        char sid[65];
        int r;

        r = check_colors(c, scene);
        if (r < 0)
                return r;
        brdfc_scene_id(scene, sid);
        r = send_begin(c, id, scene, sid);
        if (r == 0)
                r = probe_cached(c, id, &rep);
        if (r == 1) {
                /* Cached: End closes the skipped upload, no reply to it. */
                r = send_end(c, id);
                if (r == 0) {
                        copy_upload_reply(ret, rep->upload_reply);
                        ret->skipped_transfer = 1;
                }
                frame_envelope_free(rep);
                return r;
        }
        if (r == 0)
                r = send_meshes(c, id, scene);
        if (r == 0)
                r = send_end(c, id);
        if (r == 0)
                r = wait_reply(c, id, BRDFD__V1__ENVELOPE__BODY_UPLOAD_REPLY, &rep);
        if (r < 0)
                return r;
        copy_upload_reply(ret, rep->upload_reply);
        frame_envelope_free(rep);
        return 0;
}

/* --- render ----------------------------------------------------------------- */

/* The protobuf form of a view; every pointer points into this struct or
 * into the view, so nothing needs freeing but the arrays. */
struct pb_view {
        Brdfd__V1__RenderRequest rr;
        Brdfd__V1__Camera cam;
        Brdfd__V1__Vec3 eye, look_at, up;
        Brdfd__V1__Integrator integ;
        Brdfd__V1__Shading shading;
        Brdfd__V1__Output out;
        Brdfd__V1__Color ambient;
        char *layers[BRDFC_MAX_LAYERS];
        Brdfd__V1__Material *mats, **matp;
        Brdfd__V1__Color *colors;
        Brdfd__V1__Light *lights, **lightp;
        Brdfd__V1__Vec3 *vecs;
        /* v1.2 clipping */
        Brdfd__V1__ClipPlane planes[BRDFC_MAX_CLIP_PLANES], *planep[BRDFC_MAX_CLIP_PLANES];
        Brdfd__V1__ClipBox box;
        Brdfd__V1__Vec3 clip_vecs[2 * BRDFC_MAX_CLIP_PLANES + 2];
};

static void vec3(Brdfd__V1__Vec3 *v, const double d[3])
{
        brdfd__v1__vec3__init(v);
        v->x = d[0], v->y = d[1], v->z = d[2];
}

static void color(Brdfd__V1__Color *c, const double d[3])
{
        brdfd__v1__color__init(c);
        c->r = d[0], c->g = d[1], c->b = d[2];
}

/* An unknown type goes out as is: the daemon refuses it, naming
 * lights[i].kind (the library does not second-guess a newer daemon). */
static Brdfd__V1__LightKind light_kind(enum brdfc_light_type t)
{
        switch (t) {
        case BRDFC_LIGHT_POINT:
                return BRDFD__V1__LIGHT_KIND__LIGHT_POINT;
        case BRDFC_LIGHT_DIRECTIONAL:
                return BRDFD__V1__LIGHT_KIND__LIGHT_DIRECTIONAL;
        case BRDFC_LIGHT_SPOT:
                return BRDFD__V1__LIGHT_KIND__LIGHT_SPOT;
        case BRDFC_LIGHT_RECT:
                return BRDFD__V1__LIGHT_KIND__LIGHT_RECT;
        case BRDFC_LIGHT_ENVIRONMENT:
                return BRDFD__V1__LIGHT_KIND__LIGHT_ENVIRONMENT;
        }
        return (Brdfd__V1__LightKind)t;
}

static void pb_view_free(struct pb_view *p)
{
        free(p->mats);
        free(p->matp);
        free(p->colors);
        free(p->lights);
        free(p->lightp);
        free(p->vecs);
}

/* Clip planes and box (v1.2): only sent when there are some, so a render
 * without them is byte-identical to what an older client sent. */
static void pb_view_clip(struct pb_view *p, const struct brdfc_view *v)
{
        size_t n = v->n_clip_planes < BRDFC_MAX_CLIP_PLANES ? v->n_clip_planes : BRDFC_MAX_CLIP_PLANES;

        for (size_t i = 0; v->clip_planes && i < n; i++) {
                const struct brdfc_clip_plane *cp = &v->clip_planes[i];

                brdfd__v1__clip_plane__init(&p->planes[i]);
                vec3(&p->clip_vecs[2 * i], cp->point);
                vec3(&p->clip_vecs[2 * i + 1], cp->normal);
                p->planes[i].point = &p->clip_vecs[2 * i];
                p->planes[i].normal = &p->clip_vecs[2 * i + 1];
                p->planes[i].n_materials = cp->n_materials;
                p->planes[i].materials = (uint32_t *)cp->materials;
                p->planep[i] = &p->planes[i];
        }
        p->rr.n_clip_planes = v->clip_planes ? n : 0;
        p->rr.clip_planes = p->planep;
        if (v->clip_box) {
                brdfd__v1__clip_box__init(&p->box);
                vec3(&p->clip_vecs[2 * BRDFC_MAX_CLIP_PLANES], v->clip_box->min);
                vec3(&p->clip_vecs[2 * BRDFC_MAX_CLIP_PLANES + 1], v->clip_box->max);
                p->box.min = &p->clip_vecs[2 * BRDFC_MAX_CLIP_PLANES];
                p->box.max = &p->clip_vecs[2 * BRDFC_MAX_CLIP_PLANES + 1];
                p->box.n_materials = v->clip_box->n_materials;
                p->box.materials = (uint32_t *)v->clip_box->materials;
                p->rr.clip_box = &p->box;
        }
}

static int pb_view_lists(struct pb_view *p, const struct brdfc_view *v)
{
        size_t nm = v->n_materials, nl = v->n_lights;

        p->mats = calloc(nm + 1, sizeof(*p->mats));
        p->matp = calloc(nm + 1, sizeof(*p->matp));
        p->colors = calloc(4 * nm + nl + 1, sizeof(*p->colors));
        p->lights = calloc(nl + 1, sizeof(*p->lights));
        p->lightp = calloc(nl + 1, sizeof(*p->lightp));
        p->vecs = calloc(4 * nl + 1, sizeof(*p->vecs));
        if (!p->mats || !p->matp || !p->colors || !p->lights || !p->lightp || !p->vecs)
                return -ENOMEM;
        for (size_t i = 0; i < nm; i++) {
                const struct brdfc_material *m = &v->materials[i];

                brdfd__v1__material__init(&p->mats[i]);
                p->mats[i].model = (char *)m->model;
                p->mats[i].n = m->n;
                color(&p->colors[3 * i], m->kd);
                color(&p->colors[3 * i + 1], m->ks);
                color(&p->colors[3 * i + 2], m->ka);
                p->mats[i].transparency = m->transparency;
                p->mats[i].kd = &p->colors[3 * i];
                p->mats[i].ks = &p->colors[3 * i + 1];
                /* ka is not part of the model: sent only when set, so that
                 * the daemon's refusal names it. */
                if (m->ka[0] != 0 || m->ka[1] != 0 || m->ka[2] != 0)
                        p->mats[i].ka = &p->colors[3 * i + 2];
                if (m->has_cap_color) {
                        color(&p->colors[3 * nm + nl + i], m->cap_color);
                        p->mats[i].cap_color = &p->colors[3 * nm + nl + i];
                }
                p->matp[i] = &p->mats[i];
        }
        for (size_t i = 0; i < nl; i++) {
                const struct brdfc_light *l = &v->lights[i];

                Brdfd__V1__Light *pl = &p->lights[i];
                Brdfd__V1__Vec3 *pv = &p->vecs[4 * i];

                brdfd__v1__light__init(pl);
                pl->kind = light_kind(l->type);
                vec3(&pv[0], l->position);
                vec3(&pv[1], l->direction);
                color(&p->colors[3 * nm + i], l->intensity);
                pl->position = &pv[0];
                pl->direction = &pv[1];
                pl->intensity = &p->colors[3 * nm + i];
                /* Only the kinds that use them carry the v1.1 fields: a
                 * point or directional light stays byte-identical on the
                 * wire to what an older client sent. */
                if (l->type == BRDFC_LIGHT_SPOT) {
                        pl->spot_inner_deg = l->spot_inner_deg;
                        pl->spot_outer_deg = l->spot_outer_deg;
                } else if (l->type == BRDFC_LIGHT_RECT) {
                        vec3(&pv[2], l->rect_u);
                        vec3(&pv[3], l->rect_v);
                        pl->rect_u = &pv[2];
                        pl->rect_v = &pv[3];
                }
                pl->no_shadows = l->no_shadows != 0;
                p->lightp[i] = pl;
        }
        pb_view_clip(p, v);
        p->rr.n_materials = nm;
        p->rr.materials = p->matp;
        p->rr.n_lights = nl;
        p->rr.lights = p->lightp;
        return 0;
}

static int pb_view_init(struct pb_view *p, const char *scene_id, const struct brdfc_view *v)
{
        memset(p, 0, sizeof(*p));
        brdfd__v1__render_request__init(&p->rr);
        brdfd__v1__camera__init(&p->cam);
        vec3(&p->eye, v->camera.eye);
        vec3(&p->look_at, v->camera.look_at);
        vec3(&p->up, v->camera.up);
        p->cam.eye = &p->eye;
        p->cam.look_at = &p->look_at;
        p->cam.up = &p->up;
        p->cam.fov_deg = v->camera.fov_deg;
        p->cam.width = v->camera.width;
        p->cam.height = v->camera.height;
        brdfd__v1__integrator__init(&p->integ);
        p->integ.name = (char *)v->integrator;
        p->integ.spp = v->spp;
        p->integ.max_depth = v->max_depth;
        p->integ.seed = v->seed;
        brdfd__v1__shading__init(&p->shading);
        p->shading.evaluator = (char *)v->evaluator;
        p->shading.normalization = (char *)v->normalization;
        brdfd__v1__output__init(&p->out);
        for (size_t i = 0; i < BRDFC_MAX_LAYERS && v->layers[i][0]; i++)
                p->layers[p->out.n_layers++] = (char *)v->layers[i];
        p->out.layers = p->layers;
        p->out.format = v->pixel_float ? BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT
                                       : BRDFD__V1__PIXEL_FORMAT__PIXEL_HALF;
        p->out.compression = (char *)v->compression;
        color(&p->ambient, v->ambient);
        p->rr.camera = &p->cam;
        p->rr.integrator = &p->integ;
        p->rr.shading = &p->shading;
        p->rr.output = &p->out;
        p->rr.ambient = &p->ambient;
        p->rr.time_budget_ms = v->time_budget_ms;
        p->rr.scene_case = BRDFD__V1__RENDER_REQUEST__SCENE_SCENE_ID;
        p->rr.scene_id = (char *)scene_id;
        return pb_view_lists(p, v);
}

static void copy_report(struct brdfc_report *d, const Brdfd__V1__RenderReport *s)
{
        memset(d, 0, sizeof(*d));
        if (!s)
                return;
        *d = (struct brdfc_report){
                .queue_usec = s->queue_usec,
                .scene_usec = s->scene_usec,
                .render_usec = s->render_usec,
                .encode_usec = s->encode_usec,
                .total_usec = s->total_usec,
                .rays = s->rays,
                .samples = s->samples,
                .nonfinite_samples = s->nonfinite_samples,
                .image_bytes = s->image_bytes,
                .half_clamped_values = s->half_clamped_values,
                .layers_truncated = s->layers_truncated,
                .frames_sent = s->frames_sent,
                .frames_dropped = s->frames_dropped,
        };
}

/* State of one streaming request (Render or Compare). */
struct stream {
        uint64_t id;
        brdfc_progress_fn progress;
        void *userdata;
        bool cancel_sent;
        struct brdfc_result img; /* Render: the image as it arrives */
        size_t got;
        bool have_header;
        brdfc_preview_fn on_frame; /* progressive: PreviewFrames */
        uint32_t last_seq;
};

static int on_preview(struct brdfc_conn *c, struct stream *s, const Brdfd__V1__PreviewFrame *f)
{
        struct brdfc_preview p = {
                .sequence = f->sequence,
                .spp = f->spp,
                .width = f->width,
                .height = f->height,
                .scale = f->scale,
                .final = f->final,
                .render_usec = f->render_usec,
                .png = f->data.data,
                .png_size = f->data.len,
        };

        if (!s->on_frame)
                return 0; /* a client ignores reply types it did not ask for */
        if (f->sequence <= s->last_seq)
                return conn_error(c, -EPROTO, "brdfd sent preview %u after %u", f->sequence, s->last_seq);
        s->last_seq = f->sequence;
        if (s->on_frame(&p, s->userdata) && !s->cancel_sent)
                atomic_store(&c->cancel, 1);
        return 0;
}

static int stream_cancel(struct brdfc_conn *c, struct stream *s)
{
        Brdfd__V1__Cancel req = BRDFD__V1__CANCEL__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT;

        if (s->cancel_sent)
                return 0;
        s->cancel_sent = true;
        req.target_request_id = s->id;
        env.request_id = c->next_id++;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_CANCEL;
        env.cancel = &req;
        return conn_send(c, &env);
}

/* v1.4: the image is in the connection's shared buffer (a new one comes
 * as the oldest descriptor received, checked before it is mapped: sealed
 * against shrinking and growing, exactly the announced size, the image
 * inside it). The result gets a copy: brdfc_result owns its file. */
static int on_shared_image(struct brdfc_conn *c, struct stream *s, const Brdfd__V1__ImageHeader *h)
{
        if (!c->shared)
                return conn_error(c, -EPROTO, "brdfd sent a shared image that was not asked for");
        if (h->shared_buffer_bytes) {
                struct stat st;
                int d, seals;
                void *m;

                if (c->nfdq == 0)
                        return conn_error(c, -EPROTO, "brdfd announced a shared buffer without its descriptor");
                d = c->fdq[0];
                memmove(c->fdq, c->fdq + 1, (size_t)--c->nfdq * sizeof(int));
                seals = fcntl(d, F_GET_SEALS);
                if (seals < 0 || (seals & (F_SEAL_SHRINK | F_SEAL_GROW)) != (F_SEAL_SHRINK | F_SEAL_GROW) ||
                    fstat(d, &st) < 0 || (uint64_t)st.st_size != h->shared_buffer_bytes ||
                    h->total_bytes > h->shared_buffer_bytes || h->shared_buffer_bytes > MAX_IMAGE_BYTES) {
                        close(d);
                        return conn_error(c, -EPROTO,
                                          "brdfd's shared buffer refused: not sealed against resizing, or not %llu bytes",
                                          (unsigned long long)h->shared_buffer_bytes);
                }
                m = mmap(NULL, (size_t)st.st_size, PROT_READ, MAP_SHARED, d, 0);
                close(d);
                if (m == MAP_FAILED)
                        return conn_error(c, -errno, "mapping the shared buffer: %s", strerror(errno));
                if (c->shm_map)
                        munmap((void *)(uintptr_t)c->shm_map, c->shm_size);
                c->shm_map = m;
                c->shm_size = (size_t)st.st_size;
        }
        if (!c->shm_map || h->total_bytes > c->shm_size)
                return conn_error(c, -EPROTO, "brdfd sent a shared image without a buffer that holds it");
        s->img.exr = malloc(s->img.exr_size);
        if (!s->img.exr)
                return conn_error(c, -ENOMEM, "out of memory for a %zu byte image", s->img.exr_size);
        memcpy(s->img.exr, c->shm_map, s->img.exr_size);
        s->got = s->img.exr_size;
        return 0;
}

static int on_image_header(struct brdfc_conn *c, struct stream *s, const Brdfd__V1__ImageHeader *h)
{
        if (s->have_header)
                return conn_error(c, -EPROTO, "brdfd sent a second image header");
        if (h->total_bytes == 0 || h->total_bytes > MAX_IMAGE_BYTES)
                return conn_error(c, -EPROTO, "brdfd announced an image of %llu bytes",
                                  (unsigned long long)h->total_bytes);
        /* The image's buffer is allocated by its first chunk, and only
         * when that chunk is not the whole image (on_image_chunk): a
         * whole one keeps the buffer it was read into, and a buffer
         * reserved here would only push that one further up the heap. */
        s->img.exr = NULL;
        s->img.exr_size = h->total_bytes;
        s->img.width = h->width;
        s->img.height = h->height;
        s->have_header = true;
        if (h->shared)
                return on_shared_image(c, s, h);
        return 0;
}

static int on_image_chunk(struct brdfc_conn *c, struct stream *s, Brdfd__V1__ImageChunk *ch)
{
        if (!s->have_header)
                return conn_error(c, -EPROTO, "brdfd sent an image chunk before the header");
        if (ch->offset != s->got || ch->data.len > s->img.exr_size - s->got)
                return conn_error(c, -EPROTO, "brdfd sent an image chunk at %llu+%zu, expected offset %zu of %zu",
                                  (unsigned long long)ch->offset, ch->data.len, s->got, s->img.exr_size);
        const uint8_t *data = ch == c->chunk ? c->chunk_data : ch->data.data;

        if (!data)
                return ch->data.len ? conn_error(c, -EPROTO, "image chunk without its data") : 0;
        /* The whole image in one chunk (the common case: it fits a frame):
         * the result takes the frame reader's buffer (chunk_decode left
         * the bytes there) or the buffer protobuf-c unpacked them into
         * (malloc'ed by the default allocator, which frame_decode uses;
         * the envelope's free skips a NULL data) instead of a copy, which
         * would touch as many fresh pages again. */
        if (s->got == 0 && ch->data.len == s->img.exr_size) {
                void *buf = NULL;

                if (ch == c->chunk) {
                        buf = frame_reader_take(&c->rd, data, ch->data.len);
                        if (buf)
                                c->chunk = NULL, c->chunk_data = NULL;
                } else {
                        buf = ch->data.data;
                        ch->data.data = NULL;
                        ch->data.len = 0;
                }
                if (buf) {
                        free(s->img.exr);
                        s->img.exr = buf;
                        s->got = s->img.exr_size;
                        return 0;
                }
        }
        if (!s->img.exr) {
                s->img.exr = malloc(s->img.exr_size);
                if (!s->img.exr)
                        return conn_error(c, -ENOMEM, "out of memory for a %zu byte image", s->img.exr_size);
        }
        memcpy((uint8_t *)s->img.exr + s->got, data, ch->data.len);
        s->got += ch->data.len;
        return 0;
}

/* Handles one frame of stream s. Returns 1 when the stream ended well
 * (*done_env keeps the final envelope), 0 to go on, < 0 on error. */
static int stream_frame(struct brdfc_conn *c, struct stream *s, BrdfEnvelope *env, int final_case)
{
        const Brdfd__V1__Progress *p;

        if (env->request_id != s->id)
                return 0;
        switch (env->body_case) {
        case BRDFD__V1__ENVELOPE__BODY_ERROR:
                return daemon_error(c, env->error);
        case BRDFD__V1__ENVELOPE__BODY_PROGRESS:
                p = env->progress;
                if (s->progress && !s->cancel_sent &&
                    s->progress(p->fraction, p->tiles_done, p->tiles_total, p->queue_position, s->userdata))
                        atomic_store(&c->cancel, 1);
                return 0;
        case BRDFD__V1__ENVELOPE__BODY_IMAGE_HEADER:
                return on_image_header(c, s, env->image_header);
        case BRDFD__V1__ENVELOPE__BODY_IMAGE_CHUNK:
                return on_image_chunk(c, s, env->image_chunk);
        case BRDFD__V1__ENVELOPE__BODY_PREVIEW:
                return on_preview(c, s, env->preview);
        default:
                return (int)env->body_case == final_case ? 1 : 0;
        }
}

/* A stream may be silent for long (a queued render, a slow tile), so
 * silence alone is no error; but a stopped or hung daemon must not hang the
 * client. After timeout_ms without a frame the stream asks Health (the
 * event loop answers it while workers render); no answer within another
 * timeout_ms is -ETIMEDOUT. Returns 1 when r was the probe's reply. */
struct probe {
        uint64_t id;       /* request id of the last probe, until its reply */
        bool waiting;      /* sent, and nothing received since */
        int64_t last_ms;   /* last frame received */
        int64_t sent_ms;
};

static int probe_check(struct brdfc_conn *c, struct probe *p)
{
        Brdfd__V1__HealthRequest req = BRDFD__V1__HEALTH_REQUEST__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT;
        int64_t now = now_ms();

        if (p->waiting && now - p->sent_ms >= c->timeout_ms)
                return conn_error(c, -ETIMEDOUT,
                                  "brdfd sent nothing for %d ms and did not answer a Health probe within %d ms (daemon stopped or hung?)",
                                  (int)(now - p->last_ms), c->timeout_ms);
        if (p->id || now - p->last_ms < c->timeout_ms)
                return 0;
        env.request_id = p->id = c->next_id++;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HEALTH;
        env.health = &req;
        p->sent_ms = now;
        p->waiting = true;
        return conn_send(c, &env);
}

/* Runs the stream until its final frame (returned in *ret) or an error.
 * No deadline for the whole render (a queued render may wait long, the
 * daemon's time budget bounds a running one), but a daemon that stops
 * answering is detected (struct probe); a dead daemon shows as end of
 * file. */
static int stream_run(struct brdfc_conn *c, struct stream *s, int final_case, BrdfEnvelope **ret)
{
        struct probe pr = { .last_ms = now_ms() };

        for (;;) {
                BrdfEnvelope *env;
                int r;

                if (atomic_load(&c->cancel)) {
                        r = stream_cancel(c, s);
                        if (r < 0)
                                return r;
                }
                r = conn_recv(c, CANCEL_POLL_MS, &env);
                if (r < 0)
                        return r;
                if (r == 0) {
                        r = probe_check(c, &pr);
                        if (r < 0)
                                return r;
                        continue;
                }
                pr.last_ms = now_ms();
                pr.waiting = false; /* any frame: the daemon is alive */
                if (pr.id && env->request_id == pr.id) {
                        pr.id = 0; /* alive: the HealthReply (or an Error) */
                        frame_envelope_free(env);
                        continue;
                }
                r = stream_frame(c, s, env, final_case);
                if (r == 1) {
                        *ret = env;
                        return 0;
                }
                frame_envelope_free(env);
                if (r < 0)
                        return r;
        }
}

static int stream_start(struct brdfc_conn *c, struct stream *s, BrdfEnvelope *env,
                        brdfc_progress_fn progress, void *userdata)
{
        memset(s, 0, sizeof(*s));
        s->id = c->next_id++;
        s->progress = progress;
        s->userdata = userdata;
        env->request_id = s->id;
        atomic_store(&c->cancel, 0);
        return conn_send(c, env);
}

static int render_stream(struct brdfc_conn *c, const char *scene_id, const struct brdfc_view *view,
                         const struct brdfc_progressive *prog, brdfc_preview_fn on_frame,
                         brdfc_progress_fn progress, void *userdata, struct brdfc_result *ret)
{
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *done = NULL;
        Brdfd__V1__Progressive pp = BRDFD__V1__PROGRESSIVE__INIT;
        bool no_image = prog && prog->previews_only;
        struct pb_view pv;
        struct stream s;
        int r;

        if (view->n_clip_planes > BRDFC_MAX_CLIP_PLANES)
                return conn_error(c, -E2BIG, "clip_planes: %u planes, at most %d", view->n_clip_planes,
                                  BRDFC_MAX_CLIP_PLANES);
        r = pb_view_init(&pv, scene_id, view);
        if (r < 0) {
                pb_view_free(&pv);
                return conn_error(c, r, "out of memory");
        }
        if (prog) {
                pp.every_spp = prog->every_spp;
                pp.every_ms = prog->every_ms;
                pp.first_pass_scale = prog->first_pass_scale;
                pp.format = "png";
                pv.rr.progressive = &pp;
                pv.rr.supersede = prog->supersede != 0;
                pv.rr.no_image = no_image;
        }
        pv.rr.shared_image = c->shared;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_RENDER;
        env.render = &pv.rr;
        r = stream_start(c, &s, &env, progress, userdata);
        s.on_frame = on_frame;
        pb_view_free(&pv);
        if (r == 0)
                r = stream_run(c, &s, BRDFD__V1__ENVELOPE__BODY_RENDER_DONE, &done);
        if (r == 0 && !no_image && (!s.have_header || s.got != s.img.exr_size))
                r = conn_error(c, -EPROTO, "render ended after %zu of %zu image bytes", s.got,
                               s.img.exr_size);
        if (r < 0) {
                frame_envelope_free(done);
                brdfc_result_free(&s.img);
                return r;
        }
        copy_report(&s.img.report, done->render_done->report);
        frame_envelope_free(done);
        *ret = s.img;
        return 0;
}

int brdfc_render(struct brdfc_conn *c, const char *scene_id, const struct brdfc_view *view,
                 brdfc_progress_fn progress, void *userdata, struct brdfc_result *ret)
{
        return render_stream(c, scene_id, view, NULL, NULL, progress, userdata, ret);
}

int brdfc_render_progressive(struct brdfc_conn *c, const char *scene_id, const struct brdfc_view *view,
                             const struct brdfc_progressive *prog, brdfc_preview_fn on_frame,
                             brdfc_progress_fn progress, void *userdata, struct brdfc_result *ret)
{
        static const struct brdfc_progressive defaults;

        if (!on_frame)
                return conn_error(c, -EINVAL, "brdfc_render_progressive: on_frame is required");
        return render_stream(c, scene_id, view, prog ? prog : &defaults, on_frame, progress, userdata, ret);
}

int brdfc_compare(struct brdfc_conn *c, const char *scene_id, const struct brdfc_view *view,
                  const char *evaluator_a, const char *normalization_a,
                  const char *evaluator_b, const char *normalization_b,
                  brdfc_progress_fn progress, void *userdata, struct brdfc_compare *ret)
{
        Brdfd__V1__CompareRequest cr = BRDFD__V1__COMPARE_REQUEST__INIT;
        Brdfd__V1__Shading a = BRDFD__V1__SHADING__INIT, b = BRDFD__V1__SHADING__INIT;
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT, *done = NULL;
        const Brdfd__V1__CompareReply *rep;
        struct pb_view pv;
        struct stream s;
        int r;

        if (view->n_clip_planes > BRDFC_MAX_CLIP_PLANES)
                return conn_error(c, -E2BIG, "clip_planes: %u planes, at most %d", view->n_clip_planes,
                                  BRDFC_MAX_CLIP_PLANES);
        r = pb_view_init(&pv, scene_id, view);
        if (r < 0) {
                pb_view_free(&pv);
                return conn_error(c, r, "out of memory");
        }
        a.evaluator = (char *)(evaluator_a ? evaluator_a : "");
        a.normalization = (char *)(normalization_a ? normalization_a : "");
        b.evaluator = (char *)(evaluator_b ? evaluator_b : "");
        b.normalization = (char *)(normalization_b ? normalization_b : "");
        cr.render = &pv.rr;
        cr.a = &a;
        cr.b = &b;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_COMPARE;
        env.compare = &cr;
        r = stream_start(c, &s, &env, progress, userdata);
        pb_view_free(&pv);
        if (r == 0)
                r = stream_run(c, &s, BRDFD__V1__ENVELOPE__BODY_COMPARE_REPLY, &done);
        brdfc_result_free(&s.img);
        if (r < 0)
                return r;
        rep = done->compare_reply;
        memset(ret, 0, sizeof(*ret));
        ret->usec_a = rep->usec_a;
        ret->usec_b = rep->usec_b;
        ret->rmse = rep->rmse;
        ret->max_abs = rep->max_abs;
        ret->psnr_db = rep->psnr_db;
        copy_report(&ret->report_a, rep->report_a);
        copy_report(&ret->report_b, rep->report_b);
        frame_envelope_free(done);
        return 0;
}

/* --- defaults (docs/scene-format.md) ---------------------------------------- */

void brdfc_material_defaults(struct brdfc_material *m)
{
        memset(m, 0, sizeof(*m));
        COPY_NAME(m->model, "phong-modified");
        m->n = 32.0;
        for (int k = 0; k < 3; k++) {
                m->kd[k] = 0.5;
                m->ks[k] = 0.4;
                m->ka[k] = 0.0;
        }
}

void brdfc_view_defaults(struct brdfc_view *v)
{
        memset(v, 0, sizeof(*v));
        v->camera = (struct brdfc_camera){
                .eye = { 0, 0, 5 },
                .look_at = { 0, 0, 0 },
                .up = { 0, 1, 0 },
                .fov_deg = 40.0,
                .width = 640,
                .height = 480,
        };
        COPY_NAME(v->integrator, "direct");
        v->spp = 16;
        v->max_depth = 4;
        v->seed = 1;
}

/* --- export ------------------------------------------------------------------ */

/* The geometry's frames exactly as brdfc_upload sends them when the
 * daemon has the scene nowhere (no early reply), then the render's. */
static int export_frames(struct brdfc_conn *c, const struct brdfc_scene *scene,
                         const struct brdfc_view *view)
{
        BrdfEnvelope env = BRDFD__V1__ENVELOPE__INIT;
        struct pb_view pv;
        uint64_t id = c->next_id++;
        char sid[65];
        int r;

        r = check_colors(c, scene);
        if (r < 0)
                return r;
        brdfc_scene_id(scene, sid);
        r = send_begin(c, id, scene, sid);
        if (r == 0)
                r = send_meshes(c, id, scene);
        if (r == 0)
                r = send_end(c, id);
        if (r < 0 || !view)
                return r;
        r = pb_view_init(&pv, sid, view);
        if (r < 0) {
                pb_view_free(&pv);
                return conn_error(c, r, "out of memory");
        }
        env.request_id = c->next_id++;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_RENDER;
        env.render = &pv.rr;
        r = conn_send(c, &env);
        pb_view_free(&pv);
        return r;
}

int brdfc_export(int fd, const struct brdfc_scene *scene, const struct brdfc_view *view,
                 struct brdfc_error *err)
{
        struct brdfc_conn c = {
                .fd = fd,
                .max_frame = FRAME_MAX_DEFAULT,
                .next_id = 1,
                .timeout_ms = DEFAULT_TIMEOUT_MS,
                .export_only = true,
        };
        int r = export_frames(&c, scene, view);

        if (r < 0 && err)
                *err = c.err;
        return r;
}
