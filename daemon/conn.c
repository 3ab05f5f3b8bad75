/* Connections: accept with SO_PEERCRED check, non-blocking frame reading,
 * an output buffer with backpressure, slow-loris and idle timeouts. */
#include <errno.h>
#include <fcntl.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <unistd.h>

#include "audit.h"
#include "log.h"
#include "server.h"
#include "upload.h"

static void conn_io(struct loop *l, int fd, unsigned events, void *data);
static void accept_resume(struct server *s);

size_t conn_out_pending(const struct conn *c)
{
        return c->out_len - c->out_off + c->ext_len;
}

bool conn_ext_pending(const struct conn *c)
{
        return c->ext != NULL;
}

/* Sends what the socket takes of out + ext in one sendmsg (three pieces:
 * out before ext, ext, out after) and accounts for it. Returns send's
 * result. */
static ssize_t out_send(struct conn *c)
{
        struct iovec iov[3];
        union {
                struct cmsghdr h;
                char buf[CMSG_SPACE(sizeof(int))];
        } cm;
        struct msghdr msg = { .msg_iov = iov };
        int n = 0;
        ssize_t w;
        size_t left;

        if (c->ext) {
                if (c->ext_at > c->out_off)
                        iov[n++] = (struct iovec){ c->out + c->out_off, c->ext_at - c->out_off };
                iov[n++] = (struct iovec){ (void *)(uintptr_t)c->ext, c->ext_len };
                if (c->out_len > c->ext_at)
                        iov[n++] = (struct iovec){ c->out + c->ext_at, c->out_len - c->ext_at };
        } else {
                iov[n++] = (struct iovec){ c->out + c->out_off, c->out_len - c->out_off };
        }
        msg.msg_iovlen = (size_t)n;
        if (c->pass_fd >= 0) {
                /* A new shared buffer: it rides on the first bytes that go
                 * out after its ImageHeader was queued, which are that
                 * frame's or earlier ones (the client keeps it until the
                 * header comes). */
                memset(&cm, 0, sizeof(cm));
                msg.msg_control = cm.buf;
                msg.msg_controllen = sizeof(cm.buf);
                cm.h.cmsg_level = SOL_SOCKET;
                cm.h.cmsg_type = SCM_RIGHTS;
                cm.h.cmsg_len = CMSG_LEN(sizeof(int));
                memcpy(CMSG_DATA(&cm.h), &c->pass_fd, sizeof(int));
        }
        w = sendmsg(c->fd, &msg, MSG_NOSIGNAL | MSG_DONTWAIT);
        if (w <= 0)
                return w;
        if (c->pass_fd >= 0) {
                close(c->pass_fd); /* the client has its own reference now */
                c->pass_fd = -1;
        }
        left = (size_t)w;
        if (c->ext) {
                size_t a = c->ext_at - c->out_off < left ? c->ext_at - c->out_off : left;

                c->out_off += a;
                left -= a;
                a = c->ext_len < left ? c->ext_len : left;
                c->ext += a;
                c->ext_len -= a;
                left -= a;
                if (c->ext_len == 0)
                        c->ext = NULL;
        }
        c->out_off += left;
        return w;
}

void conn_ext_release(struct conn *c, const uint8_t *p, size_t len)
{
        size_t tail;
        uint8_t *nb;

        if (!c->ext || c->ext < p || c->ext >= p + len)
                return;
        tail = c->out_len - c->ext_at;
        if (c->out_len + c->ext_len > c->out_cap) {
                nb = realloc(c->out, c->out_len + c->ext_len);
                if (!nb) {
                        /* Cannot keep the frame whole: the stream is lost. */
                        c->write_failed = true;
                        c->ext = NULL;
                        c->ext_len = 0;
                        return;
                }
                c->out = nb;
                c->out_cap = c->out_len + c->ext_len;
        }
        memmove(c->out + c->ext_at + c->ext_len, c->out + c->ext_at, tail);
        memcpy(c->out + c->ext_at, c->ext, c->ext_len);
        c->out_len += c->ext_len;
        c->ext = NULL;
        c->ext_len = 0;
}

/* groups: the primary gid and the supplementary groups, so membership of
 * an allowed group counts however the user got it (usermod -aG). */
static bool peer_allowed(const struct brdfd_config *cfg, uid_t uid, const gid_t *groups,
                         uint32_t n_groups)
{
        for (unsigned i = 0; i < cfg->n_uids; i++)
                if (cfg->uids[i] == uid)
                        return true;
        for (unsigned i = 0; i < cfg->n_gids; i++)
                for (uint32_t k = 0; k < n_groups; k++)
                        if (cfg->gids[i] == groups[k])
                                return true;
        return false;
}

/* The peer's groups as the kernel recorded them at connect():
 * SO_PEERGROUPS (Linux 4.13) for the supplementary ones, stored after the
 * primary gid. A kernel without it leaves the primary gid alone (logged
 * once). -ENOMEM, or the getsockopt error. */
static int peer_groups(int fd, gid_t primary, gid_t **ret, uint32_t *ret_n)
{
        static bool warned;
        socklen_t cap = 16 * sizeof(gid_t);
        gid_t *g = NULL;
        uint32_t n;

        for (;;) {
                gid_t *ng = realloc(g, cap + sizeof(gid_t));
                socklen_t len = cap;

                if (!ng) {
                        free(g);
                        return -ENOMEM;
                }
                g = ng;
                if (getsockopt(fd, SOL_SOCKET, SO_PEERGROUPS, g + 1, &len) == 0) {
                        n = (uint32_t)(len / sizeof(gid_t));
                        break;
                }
                if (errno == ERANGE && len > cap) {
                        cap = len; /* the kernel said how much it needs */
                        continue;
                }
                if (errno == ENOPROTOOPT) {
                        if (!warned)
                                log_warning("SO_PEERGROUPS not supported by this kernel: "
                                            "allow_groups and scene_share_groups see primary groups only");
                        warned = true;
                        n = 0;
                        break;
                }
                free(g);
                return -errno;
        }
        g[0] = primary;
        *ret = g;
        *ret_n = n + 1;
        return 0;
}

void conn_cache_client(const struct conn *c, struct cache_client *ret)
{
        ret->uid = c->uid;
        ret->groups = c->groups;
        ret->n_groups = c->n_groups;
        ret->share_gids = c->srv->cfg.share_gids;
        ret->n_share_gids = c->srv->cfg.n_share_gids;
}

/* Lingering (struct linger_fd): at most this many at once, each for at
 * most LINGER_MS and LINGER_MAX_BYTES of discarded input. Beyond the count
 * a refused connection is closed at once (its peer may then see
 * ECONNRESET instead of the reason; the client library still reads the
 * reason, see client/client.c). */
#define LINGER_MAX 64
#define LINGER_MS 2000
#define LINGER_MAX_BYTES (256u << 10)
/* After EMFILE/ENFILE the listening socket is polled again when a
 * descriptor is freed, or after this long at the latest. */
#define ACCEPT_RETRY_MS 1000
#define ACCEPT_LOG_INTERVAL_MS 10000

static void linger_free(struct server *s, struct linger_fd *g, const char *why)
{
        log_debug("lingering fd %d closed (%s, %zu bytes discarded)", g->fd, why, g->drained);
        loop_del(s->loop, g->fd);
        close(g->fd);
        if (g->prev)
                g->prev->next = g->next;
        else
                s->lingering = g->next;
        if (g->next)
                g->next->prev = g->prev;
        s->n_lingering--;
        free(g);
        accept_resume(s);
}

/* Reads and discards; closes at EOF, on an error or past the byte cap. A
 * few reads per wakeup at most: lingering never costs the loop more than a
 * live connection does. */
static void linger_io(struct loop *l, int fd, unsigned events, void *data)
{
        struct linger_fd *g = data;
        char buf[16384];

        for (int i = 0; i < 4; i++) {
                ssize_t n = recv(fd, buf, sizeof(buf), MSG_DONTWAIT);

                if (n < 0 && errno == EINTR)
                        continue;
                if (n < 0 && errno == EAGAIN)
                        return;
                if (n <= 0) {
                        linger_free(g->srv, g, n == 0 ? "peer closed" : strerror(errno));
                        return;
                }
                g->drained += (size_t)n;
                if (g->drained > LINGER_MAX_BYTES) {
                        linger_free(g->srv, g, "discard limit");
                        return;
                }
        }
}

/* Takes over fd, whose last reply has been written: shuts down the write
 * side (the peer reads the reply, then EOF) and drains the input briefly
 * before closing, so the close does not reset the connection. */
void conn_linger(struct server *s, int fd)
{
        struct linger_fd *g = NULL;

        shutdown(fd, SHUT_WR);
        if (s->n_lingering < LINGER_MAX)
                g = calloc(1, sizeof(*g));
        if (!g || loop_add(s->loop, fd, LOOP_READ, linger_io, g) < 0) {
                free(g);
                close(fd);
                return;
        }
        g->fd = fd;
        g->srv = s;
        g->deadline_usec = loop_now_usec() + LINGER_MS * 1000u;
        g->next = s->lingering;
        if (s->lingering)
                s->lingering->prev = g;
        s->lingering = g;
        s->n_lingering++;
}

void conns_free_lingering(struct server *s)
{
        while (s->lingering)
                linger_free(s, s->lingering, "shutdown");
}

static void linger_tick(struct server *s, uint64_t now)
{
        struct linger_fd *g = s->lingering;

        while (g) {
                struct linger_fd *next = g->next;

                if (now >= g->deadline_usec)
                        linger_free(s, g, "linger time over");
                g = next;
        }
}

/* Refuses a connection we have not taken on: one error frame (the socket
 * buffer of a fresh connection is empty, so it fits), then lingering. */
static void reject(struct server *s, int fd, int code, const char *field, const char *msg)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Error e = BRDFD__V1__ERROR__INIT;
        uint8_t buf[512];
        long n;

        e.code = code;
        e.message = (char *)msg;
        e.field = (char *)field;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_ERROR;
        env.error = &e;
        n = frame_encode_into(&env, sizeof(buf), buf, sizeof(buf));
        if (n > 0 && send(fd, buf, (size_t)n, MSG_NOSIGNAL | MSG_DONTWAIT) < 0)
                log_debug("reject: %s", strerror(errno));
        conn_linger(s, fd);
}

static unsigned conns_of_uid(const struct server *s, uid_t uid)
{
        unsigned n = 0;

        for (const struct conn *c = s->conns; c; c = c->next)
                n += c->uid == uid;
        return n;
}

/* A send buffer of about two image chunks: a large image then moves in
 * a few wakeups of each side instead of one per default-sized buffer
 * (~200 KiB), which matters on a busy machine where every wakeup waits for
 * the scheduler. Capped by net.core.wmem_max for unprivileged daemons. */
static void set_sndbuf(int fd, uint32_t chunk)
{
        int want = (int)(chunk > (8u << 20) ? (16u << 20) : 2 * chunk);

        if (setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &want, sizeof(want)) < 0)
                log_debug("SO_SNDBUF: %s", strerror(errno));
}

/* A refused peer is counted (Stats, Health, Modbus) and audited. */
static void refused(struct server *s, const struct ucred *cred, int code, const char *reason)
{
        stats_peer_refused(&s->stats);
        audit_peer(AUDIT_PEER_REFUSED, 0, cred->pid, cred->uid, cred->gid, code, reason);
}

static void accept_one(struct server *s, int fd)
{
        struct ucred cred;
        socklen_t len = sizeof(cred);
        struct conn *c;
        gid_t *groups = NULL;
        uint32_t n_groups = 0;
        int r;

        if (getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) < 0) {
                log_warning("accept: SO_PEERCRED: %s", strerror(errno));
                close(fd);
                return;
        }
        r = peer_groups(fd, cred.gid, &groups, &n_groups);
        if (r < 0) {
                log_warning("accept: SO_PEERGROUPS: %s", strerror(-r));
                close(fd);
                return;
        }
        if (!peer_allowed(&s->cfg, cred.uid, groups, n_groups)) {
                log_notice("refusing pid %d uid %u gid %u (+%u supplementary groups): not in allow_users/allow_groups",
                           (int)cred.pid, (unsigned)cred.uid, (unsigned)cred.gid,
                           (unsigned)(n_groups - 1));
                reject(s, fd, BRDFD__V1__ERROR_CODE__ERROR_PERMISSION, "allow_users",
                       "peer uid/gid not in allow_users / allow_groups");
                refused(s, &cred, BRDFD__V1__ERROR_CODE__ERROR_PERMISSION, "allow_users");
                free(groups);
                return;
        }
        /* Also while draining: Health must answer "draining" (main.c,
         * start_drain); requests for work get ERROR_SHUTTING_DOWN. */
        if (s->n_conns >= s->cfg.max_clients) {
                reject(s, fd, BRDFD__V1__ERROR_CODE__ERROR_BUSY, "max_clients",
                       "max_clients: too many connections");
                refused(s, &cred, BRDFD__V1__ERROR_CODE__ERROR_BUSY, "max_clients");
                free(groups);
                return;
        }
        if (conns_of_uid(s, cred.uid) >= s->cfg.max_clients_per_uid) {
                char msg[128];

                log_notice("refusing pid %d uid %u: max_clients_per_uid = %u connections open",
                           (int)cred.pid, (unsigned)cred.uid, s->cfg.max_clients_per_uid);
                snprintf(msg, sizeof(msg),
                         "max_clients_per_uid: uid %u already has %u connections open",
                         (unsigned)cred.uid, s->cfg.max_clients_per_uid);
                reject(s, fd, BRDFD__V1__ERROR_CODE__ERROR_BUSY, "max_clients_per_uid", msg);
                refused(s, &cred, BRDFD__V1__ERROR_CODE__ERROR_BUSY, "max_clients_per_uid");
                free(groups);
                return;
        }
        c = calloc(1, sizeof(*c));
        if (!c) {
                free(groups);
                close(fd);
                return;
        }
        set_sndbuf(fd, s->cfg.image_chunk_bytes);
        c->fd = fd;
        c->pass_fd = -1;
        c->srv = s;
        c->id = ++s->next_conn_id;
        c->pid = cred.pid;
        c->uid = cred.uid;
        c->gid = cred.gid;
        c->groups = groups;
        c->n_groups = n_groups;
        audit_read_comm(c->pid, c->comm, sizeof(c->comm));
        c->accepted_usec = c->last_rx_usec = loop_now_usec();
        frame_reader_init(&c->rd, s->cfg.max_frame_bytes);
        if (loop_add(s->loop, fd, LOOP_READ, conn_io, c) < 0) {
                frame_reader_free(&c->rd);
                free(c->groups);
                free(c);
                close(fd);
                return;
        }
        c->loop_mask = LOOP_READ;
        c->next = s->conns;
        if (s->conns)
                s->conns->prev = c;
        s->conns = c;
        s->n_conns++;
        stats_set_clients(&s->stats, s->n_conns);
        log_debug("conn %llu: pid %d uid %u", (unsigned long long)c->id, (int)c->pid,
                  (unsigned)c->uid);
}

static void accept_pause(struct server *s, int e)
{
        uint64_t now = loop_now_usec();

        s->accept_fail_count++;
        if (!s->accept_log_usec || now - s->accept_log_usec >= ACCEPT_LOG_INTERVAL_MS * 1000u) {
                log_warning("accept: %s (%llu times since the last message); not accepting until a descriptor is freed (%u connections, %u lingering)",
                            strerror(e), (unsigned long long)s->accept_fail_count, s->n_conns,
                            s->n_lingering);
                s->accept_log_usec = now;
                s->accept_fail_count = 0;
        }
        if (!s->accept_paused) {
                loop_del(s->loop, s->listen_fd);
                s->accept_paused = true;
                server_update_stats(s);
        }
        s->accept_errno = e;
        s->accept_retry_usec = now + ACCEPT_RETRY_MS * 1000u;
}

/* Polls the listening socket again (a descriptor was freed, or the retry
 * time came); the next accept() tells whether there is room now. */
static void accept_resume(struct server *s)
{
        if (!s->accept_paused || s->listen_fd < 0)
                return;
        if (loop_add(s->loop, s->listen_fd, LOOP_READ, conn_listen_event, s) < 0) {
                s->accept_retry_usec = loop_now_usec() + ACCEPT_RETRY_MS * 1000u;
                return;
        }
        s->accept_paused = false; /* the next accept() tells whether there is room */
}

void conn_listen_event(struct loop *l, int fd, unsigned events, void *data)
{
        conn_accept(data);
}

const char *conn_degraded_reason(const struct server *s)
{
        switch (s->accept_errno) {
        case 0:
                return NULL;
        case EMFILE:
                return "out of file descriptors (EMFILE, RLIMIT_NOFILE): not accepting connections";
        case ENFILE:
                return "out of file descriptors (ENFILE, system-wide): not accepting connections";
        default:
                return "out of kernel memory for sockets: not accepting connections";
        }
}

void conn_accept(struct server *s)
{
        /* A bounded batch so a connection storm cannot starve the loop. */
        for (int i = 0; i < 64 && !s->accept_paused; i++) {
                int fd = accept4(s->listen_fd, NULL, NULL, SOCK_NONBLOCK | SOCK_CLOEXEC);

                if (fd < 0) {
                        int e = errno;

                        /* Out of descriptors, the pending connection stays
                         * queued and the socket stays readable: polling it
                         * again at once would spin. */
                        if (e == EMFILE || e == ENFILE || e == ENOBUFS || e == ENOMEM) {
                                accept_pause(s, e);
                                return;
                        }
                        if (e != EAGAIN && e != EINTR && e != ECONNABORTED)
                                log_warning("accept: %s", strerror(e));
                        break;
                }
                accept_one(s, fd);
        }
        if (s->accept_errno && !s->accept_paused) {
                /* Accepting again: the condition is over. */
                log_notice("accept: descriptors available again");
                s->accept_errno = 0;
                s->accept_log_usec = 0;
                server_update_stats(s);
        }
}

static void conn_free(struct conn *c, const char *why, bool linger)
{
        struct server *s = c->srv;

        log_debug("conn %llu: closed (%s)", (unsigned long long)c->id, why);
        c->ext = NULL; /* nothing more is sent: the jobs may go */
        c->ext_len = 0;
        conn_drop_jobs(c);
        /* after the jobs: one that held the shared buffer gave it back */
        shm_image_free(s, c->shm);
        c->shm = NULL;
        if (c->pass_fd >= 0)
                close(c->pass_fd);
        if (c->upload)
                audit_request(c, AUDIT_UPLOAD, c->upload_id, NULL, AUDIT_DISCONNECTED,
                              loop_now_usec() - c->upload_started_usec);
        upload_free(c->upload);
        loop_del(s->loop, c->fd);
        if (linger)
                conn_linger(s, c->fd);
        else
                close(c->fd);
        frame_reader_free(&c->rd);
        free(c->out);
        free(c->groups);
        if (c->prev)
                c->prev->next = c->next;
        else
                s->conns = c->next;
        if (c->next)
                c->next->prev = c->prev;
        s->n_conns--;
        stats_set_clients(&s->stats, s->n_conns);
        free(c);
        server_update_stats(s);
        if (!linger)
                accept_resume(s); /* a descriptor was freed */
}

void conn_close(struct conn *c, const char *why)
{
        conn_free(c, why, false);
}

/* Reading pauses while the client has more than max_output_bytes of
 * replies unread (a client that pipelines requests without reading cannot
 * grow our memory); writing is armed while output is pending. */
void conn_update_mask(struct conn *c)
{
        unsigned mask = 0;

        if (!c->close_after_flush && conn_out_pending(c) < c->srv->cfg.max_output_bytes)
                mask |= LOOP_READ;
        if (conn_out_pending(c) > 0 || c->write_failed ||
            (c->close_after_flush && conn_out_pending(c) == 0))
                mask |= LOOP_WRITE; /* conn_flush then sends, or closes */
        if (mask == c->loop_mask)
                return;
        if (mask == 0)
                mask = LOOP_READ; /* keep seeing hangups */
        if (loop_mod(c->srv->loop, c->fd, mask, conn_io, c) == 0)
                c->loop_mask = mask;
}

static int out_reserve(struct conn *c, size_t extra)
{
        size_t need, cap;
        uint8_t *nb;

        if (c->out_off > 0 && c->out_off == c->out_len) {
                if (c->ext)
                        c->ext_at = 0; /* it was at out_off == out_len */
                c->out_off = c->out_len = 0;
        }
        if (c->out_off > 0 && c->out_len + extra > c->out_cap) {
                memmove(c->out, c->out + c->out_off, c->out_len - c->out_off);
                c->out_len -= c->out_off;
                c->ext_at -= c->ext ? c->out_off : 0;
                c->out_off = 0;
        }
        need = c->out_len + extra;
        if (need <= c->out_cap)
                return 0;
        cap = c->out_cap ? c->out_cap : 4096;
        while (cap < need)
                cap *= 2;
        nb = realloc(c->out, cap);
        if (!nb)
                return -ENOMEM;
        c->out = nb;
        c->out_cap = cap;
        return 0;
}

/* Writes what the socket takes now, without waiting for EPOLLOUT: a
 * small reply then costs one send(2) and no epoll_ctl (the Redis way:
 * write first, arm the write event only for what is left). Never closes
 * the connection; an error is left for conn_flush to find and act on. */
static void conn_try_write(struct conn *c)
{
        while (conn_out_pending(c) > 0 && !c->write_failed) {
                ssize_t n = out_send(c);

                if (n < 0) {
                        if (errno == EINTR)
                                continue;
                        if (errno != EAGAIN)
                                c->write_failed = true;
                        break;
                }
        }
        if (conn_out_pending(c) == 0)
                c->out_off = c->out_len = c->ext_at = 0;
}

#ifdef BRDFD_FAULTS
/* Test builds only: this is compiled into brdfd-faults (daemon/meson.build,
 * never installed), not into brdfd. BRDFD_FAULT_SEND="body:count,..."
 * (body as frame_body_name spells it: image_header, image_chunk,
 * render_done, error, ...) makes the first `count` frames of that body
 * fail to be queued with -ENOMEM, as when the output buffer cannot grow,
 * so that tests/integration/test_sendfail.c can drive through the real
 * socket the paths that end a render whose replies cannot be queued.
 * "pump:count": the first `count` write events that drain the output of
 * a connection with an image to send do not pump it and disarm the write
 * event instead, as a reply sent from outside the write path does when
 * it drains the output (conn_send -> conn_update_mask): conns_tick's
 * backstop must then pump it. */
#define FAULT_MAX 8
static struct {
        char body[24];
        unsigned left;
} faults[FAULT_MAX];
static int n_faults = -1;

/* Whether the fault `name` fires now (and counts it). */
static bool fault_hit(const char *name)
{
        if (n_faults < 0) {
                const char *spec = getenv("BRDFD_FAULT_SEND");
                char buf[256], *save = NULL, *tok;

                n_faults = 0;
                snprintf(buf, sizeof(buf), "%s", spec ? spec : "");
                for (tok = strtok_r(buf, ",", &save); tok && n_faults < FAULT_MAX; tok = strtok_r(NULL, ",", &save)) {
                        char *colon = strchr(tok, ':');

                        if (!colon)
                                continue;
                        *colon = '\0';
                        snprintf(faults[n_faults].body, sizeof(faults[n_faults].body), "%s", tok);
                        faults[n_faults].left = (unsigned)strtoul(colon + 1, NULL, 10);
                        log_notice("test build: the first %u %s frames will fail to be queued (BRDFD_FAULT_SEND)",
                                   faults[n_faults].left, faults[n_faults].body);
                        n_faults++;
                }
        }
        for (int i = 0; i < n_faults; i++)
                if (faults[i].left > 0 && strcmp(faults[i].body, name) == 0) {
                        faults[i].left--;
                        log_notice("test build: fault %s (BRDFD_FAULT_SEND)", name);
                        return true;
                }
        return false;
}

static int fault_send(const BrdfEnvelope *env)
{
        return fault_hit(frame_body_name(env->body_case)) ? -ENOMEM : 0;
}
#else
#define fault_hit(name) false
#define fault_send(env) 0
#endif

int conn_send_fd(struct conn *c, const BrdfEnvelope *env, int fd)
{
        int r;

        if (c->pass_fd >= 0)
                return -EBUSY;
        c->pass_fd = fd; /* before the send: conn_send writes at once */
        r = conn_send(c, env);
        if (r < 0 && c->pass_fd == fd)
                c->pass_fd = -1; /* not sent: still the caller's */
        return r;
}

int conn_send(struct conn *c, const BrdfEnvelope *env)
{
        size_t n = frame_size(env);
        long w;
        int r;

        r = fault_send(env);
        if (r == 0)
                r = out_reserve(c, n);
        if (r < 0)
                return r;
        w = frame_encode_into(env, c->srv->cfg.max_frame_bytes, c->out + c->out_len,
                              c->out_cap - c->out_len);
        if (w < 0) {
                log_err("conn %llu: reply %s does not fit a frame", (unsigned long long)c->id,
                        frame_body_name(env->body_case));
                return (int)w;
        }
        c->out_len += (size_t)w;
        conn_try_write(c);
        conn_update_mask(c);
        return 0;
}

/* A ProtobufCBuffer that appends to the output buffer (reserved by the
 * caller) and takes the one piece that is the ext data by reference. */
struct ext_buffer {
        ProtobufCBuffer base;
        struct conn *c;
        const uint8_t *data;
        size_t len;
        bool seen;
};

static void ext_append(ProtobufCBuffer *b, size_t len, const uint8_t *data)
{
        struct ext_buffer *e = (struct ext_buffer *)(void *)b;
        struct conn *c = e->c;

        if (!e->seen && data == e->data && len == e->len) {
                e->seen = true;
                c->ext_at = c->out_len;
                return;
        }
        if (len)
                memcpy(c->out + c->out_len, data, len);
        c->out_len += len;
}

int conn_send_ext(struct conn *c, const BrdfEnvelope *env, const uint8_t *data, size_t len)
{
        size_t payload = brdfd__v1__envelope__get_packed_size(env), start;
        struct ext_buffer eb = { .base = { .append = ext_append }, .c = c, .data = data, .len = len };
        int r;

        if (c->ext)
                return -EBUSY;
        if (payload > c->srv->cfg.max_frame_bytes || payload > FRAME_MAX_CEILING || payload < len) {
                log_err("conn %llu: reply %s does not fit a frame", (unsigned long long)c->id,
                        frame_body_name(env->body_case));
                return -EMSGSIZE;
        }
        r = fault_send(env);
        if (r == 0)
                r = out_reserve(c, FRAME_HEADER_BYTES + payload - len);
        if (r < 0)
                return r;
        start = c->out_len;
        frame_put_header(c->out + c->out_len, (uint32_t)payload);
        c->out_len += FRAME_HEADER_BYTES;
        brdfd__v1__envelope__pack_to_buffer(env, &eb.base);
        if (!eb.seen) { /* the data was not a field of env: nothing queued */
                c->out_len = start;
                return -EINVAL;
        }
        c->ext = data;
        c->ext_len = len;
        conn_try_write(c);
        conn_update_mask(c);
        return 0;
}

int conn_send_error(struct conn *c, uint64_t request_id, int code, const char *field,
                    const char *fmt, ...)
{
        Brdfd__V1__Envelope env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Error e = BRDFD__V1__ERROR__INIT;
        char msg[512];
        va_list ap;

        va_start(ap, fmt);
        vsnprintf(msg, sizeof(msg), fmt, ap);
        va_end(ap);
        e.code = code;
        e.message = msg;
        e.field = (char *)(field ? field : "");
        env.request_id = request_id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_ERROR;
        env.error = &e;
        stats_request_done(&c->srv->stats, c->req_kind, false);
        log_debug("conn %llu: request %llu: error %d: %s", (unsigned long long)c->id,
                  (unsigned long long)request_id, code, msg);
        return conn_send(c, &env);
}

/* Returns false when the connection was closed. */
static bool conn_flush(struct conn *c)
{
        if (c->write_failed) {
                conn_close(c, "write failed");
                return false;
        }
        while (conn_out_pending(c) > 0) {
                ssize_t n = out_send(c);

                if (n < 0) {
                        if (errno == EINTR)
                                continue;
                        if (errno == EAGAIN)
                                break;
                        conn_close(c, strerror(errno));
                        return false;
                }
        }
        if (conn_out_pending(c) == 0) {
                c->out_off = c->out_len = c->ext_at = 0;
                if (c->close_after_flush) {
                        /* The error is written: let the peer read it. */
                        conn_free(c, "closed after error", true);
                        return false;
                }
        }
        return true;
}

/* Handles every complete frame buffered. Returns false when closed. */
static bool conn_process(struct conn *c)
{
        const uint8_t *p;
        uint32_t len;
        int r = 1;

        while (!c->close_after_flush && conn_out_pending(c) < c->srv->cfg.max_output_bytes &&
               (r = frame_reader_next(&c->rd, &p, &len)) != 0) {
                BrdfEnvelope *env;

                if (r < 0) {
                        c->req_kind = STATS_KIND_OTHER;
                        conn_send_error(c, 0, BRDFD__V1__ERROR_CODE__ERROR_FRAME_TOO_LARGE,
                                        "max_frame_bytes",
                                        "frame: length %u exceeds max_frame_bytes = %u; closing",
                                        frame_get_header(c->rd.buf + c->rd.consumed),
                                        c->rd.max_payload);
                        c->close_after_flush = true;
                        break;
                }
                c->partial_since_usec = 0;
                env = frame_decode(p, len);
                if (!env) {
                        c->req_kind = STATS_KIND_OTHER;
                        conn_send_error(c, 0, BRDFD__V1__ERROR_CODE__ERROR_MALFORMED, "frame",
                                        "frame: %u-byte payload is not a valid brdfd.v1.Envelope",
                                        len);
                        continue;
                }
                handle_envelope(c, env);
                frame_envelope_free(env);
        }
        /* Slow-loris clock: runs only while we wait for the rest of a
         * frame, not while we hold complete frames because the client is
         * not reading its replies. */
        if (r == 0 && frame_reader_partial(&c->rd)) {
                if (!c->partial_since_usec)
                        c->partial_since_usec = loop_now_usec();
        } else {
                c->partial_since_usec = 0;
        }
        conn_update_mask(c);
        return true;
}

static void conn_io(struct loop *l, int fd, unsigned events, void *data)
{
        struct conn *c = data;

        if (events & LOOP_WRITE) {
                if (!conn_flush(c))
                        return;
                if (c->send_head && conn_out_pending(c) == 0 && fault_hit("pump"))
                        conn_update_mask(c); /* test build: the pump missed */
                else
                        conn_pump(c);
        }
        /* One read per wakeup (fairness between busy connections), and
         * none while reading is paused: a readable event fetched in the
         * same batch as the pause is stale, and a hangup shows up again
         * once reading resumes. */
        if ((events & LOOP_READ) && !c->close_after_flush &&
            ((c->loop_mask & LOOP_READ) || conn_out_pending(c) == 0)) {
                int fds[1] = { -1 }, nfds = 0;
                long n = frame_reader_fill_fds(&c->rd, fd, fds, 1, &nfds);

                /* Descriptors: the daemon asks for none but the Hello's
                 * probe, and keeps none: closed at once, whatever came
                 * (-1: the kernel dropped them, EMFILE; the probe still
                 * counts, the channel passes descriptors). */
                if (nfds > 0) {
                        if (fds[0] >= 0)
                                close(fds[0]);
                        c->fd_probe_seen = true; /* the next Hello's probe */
                        log_debug("conn %llu: %d descriptor(s) received and closed", (unsigned long long)c->id,
                                  nfds);
                }
                if (n == 0) {
                        conn_close(c, "peer closed");
                        return;
                }
                if (n < 0 && n != -EAGAIN) {
                        conn_close(c, strerror((int)-n));
                        return;
                }
                if (n > 0)
                        c->last_rx_usec = loop_now_usec();
                conn_process(c);
        }
        if (conn_out_pending(c) > 0)
                conn_flush(c);
}

/* Streams finished images as the output buffer drains, so an image is
 * framed only when the client keeps up (backpressure). */
void conn_pump(struct conn *c)
{
        queue_pump_images(c);
        /* Requests that arrived while reading was paused. */
        if (!c->close_after_flush && conn_out_pending(c) < c->srv->cfg.max_output_bytes &&
            c->rd.len > c->rd.consumed)
                conn_process(c);
}

/* Ends the connection after one error that says which limit ran out. */
static void conn_expire(struct conn *c, const char *field, const char *what, uint32_t ms)
{
        log_notice("conn %llu: %s for more than %s = %u ms; closing", (unsigned long long)c->id,
                   what, field, ms);
        c->req_kind = STATS_KIND_OTHER;
        conn_send_error(c, 0, BRDFD__V1__ERROR_CODE__ERROR_TIMEOUT, field,
                        "%s: %s for more than %u ms; closing the connection", field, what, ms);
        c->close_after_flush = true;
        conn_update_mask(c);
        conn_flush(c);
}

/* An upload whose End does not come within upload_timeout_ms of its Begin
 * is aborted (its arrays freed); the connection stays open and the rest
 * of that upload's chunks are dropped quietly, as after any upload error. */
static void upload_expire(struct conn *c)
{
        uint64_t id = c->upload_id;

        log_notice("conn %llu: upload %llu not finished within upload_timeout_ms = %u; aborted",
                   (unsigned long long)c->id, (unsigned long long)id, c->srv->cfg.upload_timeout_ms);
        audit_request(c, AUDIT_UPLOAD, id, NULL, BRDFD__V1__ERROR_CODE__ERROR_TIMEOUT,
                      loop_now_usec() - c->upload_started_usec);
        upload_free(c->upload);
        c->upload = NULL;
        c->upload_aborted = true;
        c->aborted_upload_id = id;
        server_update_stats(c->srv);
        c->req_kind = STATS_KIND_UPLOAD;
        conn_send_error(c, id, BRDFD__V1__ERROR_CODE__ERROR_TIMEOUT, "upload_timeout_ms",
                        "upload: UploadSceneEnd did not come within upload_timeout_ms = %u ms of UploadSceneBegin; upload aborted",
                        c->srv->cfg.upload_timeout_ms);
}

static bool past(uint64_t now, uint64_t since, uint32_t ms)
{
        return now - since > (uint64_t)ms * 1000u;
}

/* Idle: nothing in flight (no job queued, running or sending, no upload,
 * no reply unread) and nothing received for idle_timeout_ms. */
static bool conn_idle(const struct conn *c, uint64_t now)
{
        const struct brdfd_config *cfg = &c->srv->cfg;

        return cfg->idle_timeout_ms && !c->jobs && !c->upload && conn_out_pending(c) == 0 &&
               past(now, c->last_rx_usec, cfg->idle_timeout_ms);
}

void conns_tick(struct server *s)
{
        const struct brdfd_config *cfg = &s->cfg;
        uint64_t now = loop_now_usec();
        struct conn *c = s->conns;

        linger_tick(s, now);
        stats_set_uploads(&s->stats, s->upload_bytes); /* for Modbus, as chunks arrive */
        if (s->accept_paused && now >= s->accept_retry_usec)
                accept_resume(s);
        else if (s->accept_errno && !s->accept_paused && s->listen_fd >= 0)
                conn_accept(s); /* resumed with nobody waiting: clears the condition */
        while (c) {
                struct conn *next = c->next;

                if (c->write_failed) {
                        /* A reply could not be sent or queued (not even
                         * the Error ending a render: queue.c): conn_flush
                         * closes it at its next write event; this is the
                         * backstop should that event not come. */
                        conn_close(c, "write failed");
                } else if (c->close_after_flush) {
                        /* Ending: conn_flush closes it once its last reply
                         * is out; a peer that never reads it does not keep
                         * the connection for ever. */
                        if (!c->closing_since_usec)
                                c->closing_since_usec = now;
                        else if (past(now, c->closing_since_usec, cfg->read_timeout_ms))
                                conn_close(c, "last reply not read");
                } else if (c->partial_since_usec && past(now, c->partial_since_usec, cfg->read_timeout_ms)) {
                        log_notice("conn %llu: partial frame held for more than read_timeout_ms = %u; closing",
                                   (unsigned long long)c->id, cfg->read_timeout_ms);
                        conn_close(c, "read timeout");
                } else if (c->revoked_usec &&
                           now - c->revoked_usec > (uint64_t)s->cfg.read_timeout_ms * 1000u) {
                        /* Revoked and not reading its error: no reason to wait longer. */
                        conn_close(c, "access revoked, reason not read");
                } else if (!c->hello_done && past(now, c->accepted_usec, cfg->hello_timeout_ms)) {
                        conn_expire(c, "hello_timeout_ms", "no Hello", cfg->hello_timeout_ms);
                } else if (c->upload && past(now, c->upload_started_usec, cfg->upload_timeout_ms)) {
                        upload_expire(c);
                } else if (conn_idle(c, now)) {
                        conn_expire(c, "idle_timeout_ms", "idle (nothing in flight)",
                                    cfg->idle_timeout_ms);
                } else if (c->send_head && conn_out_pending(c) == 0) {
                        /* An image waiting with nothing left to flush: its
                         * pump was missed. A reply sent from outside the
                         * write path (a Stats answer, another render's
                         * Progress) can drain the output the pump was
                         * waiting on and disarm the write event (no
                         * output pending), so no event would ever pump
                         * it again. With nothing pending the pump always
                         * gets on (or ends the render: queue.c). */
                        queue_pump_images(c);
                }
                c = next;
        }
}

/* A peer allowed at accept may be removed from the allow-lists by a
 * reload: its requests end now with an error that names the reason, then
 * one connection-level error (request id 0), then the close. Everything is
 * written before the close, so the client can read why. */
unsigned conns_revoke_disallowed(struct server *s)
{
        static const char why[] =
                "access revoked by a configuration reload: peer uid/gid no longer in allow_users / allow_groups";
        struct conn *c = s->conns;
        unsigned n = 0;

        while (c) {
                struct conn *next = c->next;

                if (!c->close_after_flush &&
                    !peer_allowed(&s->cfg, c->uid, c->groups, c->n_groups)) {
                        unsigned ended = c->upload ? 1 : 0;

                        stats_peer_refused(&s->stats);
                        audit_peer(AUDIT_PEER_REVOKED, c->id, c->pid, c->uid, c->gid,
                                   BRDFD__V1__ERROR_CODE__ERROR_PERMISSION, "allow_users");
                        if (c->upload) {
                                audit_request(c, AUDIT_UPLOAD, c->upload_id, NULL,
                                              BRDFD__V1__ERROR_CODE__ERROR_PERMISSION,
                                              loop_now_usec() - c->upload_started_usec);
                                c->req_kind = STATS_KIND_UPLOAD;
                                conn_send_error(c, c->upload_id, BRDFD__V1__ERROR_CODE__ERROR_PERMISSION,
                                                "allow_users", "upload: %s", why);
                                upload_free(c->upload);
                                c->upload = NULL;
                        }
                        ended += conn_fail_jobs(c, BRDFD__V1__ERROR_CODE__ERROR_PERMISSION,
                                                "allow_users", why);
                        log_notice("conn %llu: pid %d uid %u no longer in allow_users/allow_groups: %u requests ended, closing",
                                   (unsigned long long)c->id, (int)c->pid, (unsigned)c->uid, ended);
                        c->req_kind = STATS_KIND_OTHER;
                        conn_send_error(c, 0, BRDFD__V1__ERROR_CODE__ERROR_PERMISSION, "allow_users",
                                        "%s", why);
                        c->close_after_flush = true;
                        c->revoked_usec = loop_now_usec();
                        conn_update_mask(c);
                        n++;
                        if (conn_out_pending(c) == 0)
                                conn_free(c, "access revoked by reload", true); /* readable */
                }
                c = next;
        }
        return n;
}
