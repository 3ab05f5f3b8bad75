#include "tclient.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <grp.h>
#include <math.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

int tc_failures;
static const char *brdfd_path = "brdfd";

/* Replies can take long under ASan on a loaded 2-core machine. */
#define RECV_TIMEOUT_S 120

/* Every wait of these helpers is multiplied by BRDFD_TEST_TIME_SCALE
 * (1..50, default 1): scripts/valgrind.sh sets it, since memcheck runs the
 * daemon 20-50x slower and a CI machine may be loaded besides. A wait
 * returns as soon as its event comes; only failures take longer. */
unsigned tc_time_scale(void)
{
        const char *s = getenv("BRDFD_TEST_TIME_SCALE");
        char *end;
        unsigned long v;

        if (!s || !*s)
                return 1;
        v = strtoul(s, &end, 10);
        return *end == '\0' && v >= 1 && v <= 50 ? (unsigned)v : 1;
}

static uint64_t scaled_usec(int timeout_ms)
{
        return (uint64_t)(timeout_ms > 0 ? timeout_ms : 0) * 1000u * tc_time_scale();
}

void tc_init(int argc, char **argv)
{
        if (argc > 1)
                brdfd_path = argv[1];
        signal(SIGPIPE, SIG_IGN);
}

const char *tc_brdfd_path(void)
{
        return brdfd_path;
}

uint64_t tc_now_usec(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

int daemon_write_conf(struct daemon_proc *d, const char *conf_text)
{
        FILE *f = fopen(d->conf, "w");

        if (!f)
                return -errno;
        if (conf_text)
                fputs(conf_text, f);
        fclose(f);
        return 0;
}

static int notify_open(struct daemon_proc *d, char *path, size_t len)
{
        struct sockaddr_un sa = { .sun_family = AF_UNIX };
        int fd = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);

        snprintf(path, len, "%s/notify", d->dir);
        snprintf(sa.sun_path, sizeof(sa.sun_path), "%.100s", path);
        if (fd < 0 || bind(fd, (struct sockaddr *)&sa, sizeof(sa)) < 0)
                return -errno;
        return fd;
}

/* The notify socket is read all the time by a thread, as systemd would:
 * a unix datagram socket holds only a few unread messages, and a full one
 * blocks the daemon's sd_notify(). Messages are kept for
 * daemon_wait_notify(), which consumes them in order. */
struct notify_log {
        pthread_mutex_t lock;
        pthread_cond_t cond;
        pthread_t thread;
        int fd;
        bool stop;
        char **msgs;
        size_t n, cap, next;
};

static void *notify_drain(void *arg)
{
        struct notify_log *nl = arg;
        char buf[4096];

        for (;;) {
                struct pollfd p = { .fd = nl->fd, .events = POLLIN };
                bool stop;
                ssize_t n;

                pthread_mutex_lock(&nl->lock);
                stop = nl->stop;
                pthread_mutex_unlock(&nl->lock);
                if (stop)
                        return NULL;
                if (poll(&p, 1, 100) <= 0)
                        continue;
                n = recv(nl->fd, buf, sizeof(buf) - 1, MSG_DONTWAIT);
                if (n <= 0)
                        continue;
                buf[n] = '\0';
                pthread_mutex_lock(&nl->lock);
                if (nl->n == nl->cap) {
                        size_t cap = nl->cap ? 2 * nl->cap : 64;
                        char **m = realloc(nl->msgs, cap * sizeof(*m));

                        if (m) {
                                nl->msgs = m;
                                nl->cap = cap;
                        }
                }
                if (nl->n < nl->cap)
                        nl->msgs[nl->n++] = strdup(buf);
                pthread_cond_broadcast(&nl->cond);
                pthread_mutex_unlock(&nl->lock);
        }
}

static struct notify_log *notify_log_start(int fd)
{
        struct notify_log *nl = calloc(1, sizeof(*nl));

        pthread_mutex_init(&nl->lock, NULL);
        pthread_cond_init(&nl->cond, NULL);
        nl->fd = fd;
        pthread_create(&nl->thread, NULL, notify_drain, nl);
        return nl;
}

static void notify_log_stop(struct notify_log *nl)
{
        if (!nl)
                return;
        pthread_mutex_lock(&nl->lock);
        nl->stop = true;
        pthread_mutex_unlock(&nl->lock);
        pthread_join(nl->thread, NULL);
        for (size_t i = 0; i < nl->n; i++)
                free(nl->msgs[i]);
        free(nl->msgs);
        pthread_cond_destroy(&nl->cond);
        pthread_mutex_destroy(&nl->lock);
        free(nl);
}

int daemon_wait_notify(struct daemon_proc *d, const char *what, int timeout_ms)
{
        uint64_t end = tc_now_usec() + scaled_usec(timeout_ms);
        struct notify_log *nl = d->nlog;

        for (;;) {
                struct timespec ts;
                int status;

                pthread_mutex_lock(&nl->lock);
                while (nl->next < nl->n) {
                        if (strstr(nl->msgs[nl->next++], what)) {
                                pthread_mutex_unlock(&nl->lock);
                                return 0;
                        }
                }
                /* 200 ms slices only to notice a daemon that died. */
                clock_gettime(CLOCK_REALTIME, &ts);
                ts.tv_nsec += 200000000;
                if (ts.tv_nsec >= 1000000000) {
                        ts.tv_sec++;
                        ts.tv_nsec -= 1000000000;
                }
                pthread_cond_timedwait(&nl->cond, &nl->lock, &ts);
                pthread_mutex_unlock(&nl->lock);
                if (tc_now_usec() >= end)
                        return -ETIMEDOUT;
                if (d->pid > 0 && waitpid(d->pid, &status, WNOHANG) == d->pid) {
                        d->pid = 0;
                        return -ECHILD;
                }
        }
}

int daemon_start(struct daemon_proc *d, const char *conf_text, const char *const *extra)
{
        char notify_path[256];
        const char *argv[32];
        int n = 0, r;

        memset(d, 0, sizeof(*d));
        snprintf(d->dir, sizeof(d->dir), "/tmp/brdfd-it-XXXXXX");
        if (!mkdtemp(d->dir))
                return -errno;
        /* Searchable by others: the peer-credential tests connect as nobody. */
        chmod(d->dir, 0711);
        snprintf(d->sock, sizeof(d->sock), "%s/brdfd.sock", d->dir);
        snprintf(d->conf, sizeof(d->conf), "%s/brdfd.conf", d->dir);
        snprintf(d->log, sizeof(d->log), "%s/brdfd.log", d->dir);
        r = daemon_write_conf(d, conf_text);
        if (r < 0)
                return r;
        d->notify_fd = notify_open(d, notify_path, sizeof(notify_path));
        if (d->notify_fd < 0)
                return d->notify_fd;
        d->nlog = notify_log_start(d->notify_fd);
        argv[n++] = brdfd_path;
        argv[n++] = "--socket";
        argv[n++] = d->sock;
        argv[n++] = "--config";
        argv[n++] = d->conf;
        for (int i = 0; extra && extra[i] && n < 30; i++)
                argv[n++] = extra[i];
        argv[n] = NULL;
        d->pid = fork();
        if (d->pid < 0)
                return -errno;
        if (d->pid == 0) {
                int lfd = open(d->log, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);

                if (lfd >= 0)
                        dup2(lfd, 2);
                setenv("NOTIFY_SOCKET", notify_path, 1);
                unsetenv("LISTEN_FDS");
                unsetenv("LISTEN_PID");
                execv(argv[0], (char *const *)argv);
                _exit(127);
        }
        r = daemon_wait_notify(d, "READY=1", 60000);
        if (r < 0) {
                fprintf(stderr, "daemon did not become ready: %s\n", strerror(-r));
                daemon_dump_log(d);
        }
        return r;
}

int daemon_stop(struct daemon_proc *d, int sig, int timeout_ms)
{
        uint64_t end = tc_now_usec() + scaled_usec(timeout_ms);
        int status;

        if (d->pid <= 0)
                return -ECHILD;
        kill(d->pid, sig ? sig : SIGTERM);
        /* waitpid has no timeout; poll it (test-side only). */
        while (tc_now_usec() < end) {
                pid_t p = waitpid(d->pid, &status, WNOHANG);

                if (p == d->pid) {
                        d->pid = 0;
                        if (WIFEXITED(status))
                                return WEXITSTATUS(status);
                        return 128 + WTERMSIG(status);
                }
                usleep(20000);
        }
        kill(d->pid, SIGKILL);
        waitpid(d->pid, &status, 0);
        d->pid = 0;
        return -ETIMEDOUT;
}

int daemon_fd_count(const struct daemon_proc *d)
{
        char path[64];
        struct dirent *e;
        int n = 0;
        DIR *dir;

        snprintf(path, sizeof(path), "/proc/%d/fd", (int)d->pid);
        dir = opendir(path);
        if (!dir)
                return -1;
        while ((e = readdir(dir)))
                n += e->d_name[0] != '.';
        closedir(dir);
        return n;
}

void daemon_dump_log(const struct daemon_proc *d)
{
        char line[1024];
        FILE *f = fopen(d->log, "r");

        if (!f)
                return;
        fprintf(stderr, "---- %s ----\n", d->log);
        while (fgets(line, sizeof(line), f))
                fputs(line, stderr);
        fprintf(stderr, "----\n");
        fclose(f);
}

void daemon_cleanup(struct daemon_proc *d)
{
        char cmd[300];

        if (d->pid > 0)
                daemon_stop(d, SIGKILL, 10000);
        if (tc_failures)
                daemon_dump_log(d);
        notify_log_stop(d->nlog);
        d->nlog = NULL;
        if (d->notify_fd > 0)
                close(d->notify_fd);
        /* TC_KEEP=1 keeps the directory (daemon log) for debugging. */
        if (d->dir[0] && !getenv("TC_KEEP")) {
                snprintf(cmd, sizeof(cmd), "rm -rf '%s'", d->dir);
                if (system(cmd) != 0)
                        fprintf(stderr, "cleanup of %s failed\n", d->dir);
        }
}

int tc_connect(const char *path)
{
        struct sockaddr_un sa = { .sun_family = AF_UNIX };
        struct timeval tv = { .tv_sec = (time_t)RECV_TIMEOUT_S * tc_time_scale() };
        int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);

        snprintf(sa.sun_path, sizeof(sa.sun_path), "%.100s", path);
        if (fd < 0)
                return -errno;
        if (connect(fd, (struct sockaddr *)&sa, sizeof(sa)) < 0) {
                int r = -errno;

                close(fd);
                return r;
        }
        setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
        setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof(tv));
        return fd;
}

/* Child side of tc_connect_as: never returns. */
static void connect_as_child(int chan, const char *path, uid_t uid, gid_t gid,
                             const gid_t *groups, int n_groups)
{
        char cbuf[CMSG_SPACE(sizeof(int))] = { 0 };
        struct msghdr msg = { 0 };
        struct iovec iov;
        int res = 0, fd = -1;

        if (setgroups((size_t)n_groups, groups) < 0 || setgid(gid) < 0 || setuid(uid) < 0)
                res = -errno;
        else if ((fd = tc_connect(path)) < 0)
                res = fd;
        iov.iov_base = &res;
        iov.iov_len = sizeof(res);
        msg.msg_iov = &iov;
        msg.msg_iovlen = 1;
        if (fd >= 0) {
                struct cmsghdr *cm;

                msg.msg_control = cbuf;
                msg.msg_controllen = sizeof(cbuf);
                cm = CMSG_FIRSTHDR(&msg);
                cm->cmsg_level = SOL_SOCKET;
                cm->cmsg_type = SCM_RIGHTS;
                cm->cmsg_len = CMSG_LEN(sizeof(int));
                memcpy(CMSG_DATA(cm), &fd, sizeof(int));
        }
        _exit(sendmsg(chan, &msg, 0) < 0 ? 1 : 0);
}

int tc_connect_as(const char *path, uid_t uid, gid_t gid, const gid_t *groups, int n_groups)
{
        char cbuf[CMSG_SPACE(sizeof(int))];
        struct msghdr msg = { 0 };
        struct cmsghdr *cm;
        struct iovec iov;
        int sp[2], res = -EIO, fd = -EIO, status;
        pid_t pid;

        if (socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, sp) < 0)
                return -errno;
        pid = fork();
        if (pid < 0) {
                close(sp[0]);
                close(sp[1]);
                return -errno;
        }
        if (pid == 0) {
                close(sp[0]);
                connect_as_child(sp[1], path, uid, gid, groups, n_groups);
        }
        close(sp[1]);
        iov.iov_base = &res;
        iov.iov_len = sizeof(res);
        msg.msg_iov = &iov;
        msg.msg_iovlen = 1;
        msg.msg_control = cbuf;
        msg.msg_controllen = sizeof(cbuf);
        if (recvmsg(sp[0], &msg, MSG_CMSG_CLOEXEC) == (ssize_t)sizeof(res)) {
                cm = CMSG_FIRSTHDR(&msg);
                if (res == 0 && cm && cm->cmsg_type == SCM_RIGHTS)
                        memcpy(&fd, CMSG_DATA(cm), sizeof(int));
                else if (res < 0)
                        fd = res;
        }
        close(sp[0]);
        waitpid(pid, &status, 0);
        return fd;
}

int tc_send(int fd, const Env *env)
{
        return frame_send(fd, env, FRAME_MAX_CEILING);
}

int tc_send_raw(int fd, const void *buf, size_t len)
{
        return frame_write_all(fd, buf, len);
}

/* Per socket: descriptors the daemon passed (SCM_RIGHTS), oldest first,
 * and the shared image buffer mapped (v1.4 shared images). */
#define TC_SOCKS 16
#define TC_FDQ 4
static struct tc_sock {
        int sock1; /* the socket + 1; 0: a free slot */
        int fds[TC_FDQ];
        int nfds;
        int dropped; /* descriptors beyond TC_FDQ (closed) */
        const uint8_t *map;
        size_t map_size;
} tc_socks[TC_SOCKS];

static struct tc_sock *tc_sock_of(int sock, bool create)
{
        struct tc_sock *free_slot = NULL;

        for (int i = 0; i < TC_SOCKS; i++) {
                if (tc_socks[i].sock1 == sock + 1)
                        return &tc_socks[i];
                if (tc_socks[i].sock1 == 0 && !free_slot)
                        free_slot = &tc_socks[i];
        }
        if (create && free_slot) {
                memset(free_slot, 0, sizeof(*free_slot));
                free_slot->sock1 = sock + 1;
        }
        return create ? free_slot : NULL;
}

void tc_close(int fd)
{
        struct tc_sock *t = tc_sock_of(fd, false);

        if (t) {
                for (int i = 0; i < t->nfds; i++)
                        close(t->fds[i]);
                if (t->map)
                        munmap((void *)(uintptr_t)t->map, t->map_size);
                t->sock1 = 0;
        }
        close(fd);
}

int tc_pending_fds(int fd)
{
        struct tc_sock *t = tc_sock_of(fd, false);

        return t ? t->nfds + t->dropped : 0;
}

/* read_exact with recvmsg: descriptors that come are queued for fd. */
static int recv_exact(int fd, uint8_t *p, size_t len)
{
        while (len > 0) {
                union {
                        struct cmsghdr h;
                        char buf[CMSG_SPACE(TC_FDQ * sizeof(int))];
                } cm;
                struct iovec iov = { p, len };
                struct msghdr msg = { .msg_iov = &iov, .msg_iovlen = 1, .msg_control = cm.buf,
                                      .msg_controllen = sizeof(cm.buf) };
                ssize_t n = recvmsg(fd, &msg, MSG_CMSG_CLOEXEC);

                if (n < 0 && errno == EINTR)
                        continue;
                if (n <= 0)
                        return n == 0 ? -ECONNRESET : -errno;
                for (struct cmsghdr *h = CMSG_FIRSTHDR(&msg); h; h = CMSG_NXTHDR(&msg, h)) {
                        if (h->cmsg_level != SOL_SOCKET || h->cmsg_type != SCM_RIGHTS)
                                continue;
                        for (size_t i = 0; i < (h->cmsg_len - CMSG_LEN(0)) / sizeof(int); i++) {
                                struct tc_sock *t = tc_sock_of(fd, true);
                                int d;

                                memcpy(&d, CMSG_DATA(h) + i * sizeof(int), sizeof(d));
                                if (t && t->nfds < TC_FDQ) {
                                        t->fds[t->nfds++] = d;
                                } else {
                                        close(d);
                                        if (t)
                                                t->dropped++;
                                }
                        }
                }
                p += n;
                len -= (size_t)n;
        }
        return 0;
}

Env *tc_recv(int fd)
{
        uint8_t hdr[FRAME_HEADER_BYTES], *payload;
        uint32_t plen;
        Env *e;

        if (recv_exact(fd, hdr, sizeof(hdr)) < 0)
                return NULL;
        plen = frame_get_header(hdr);
        if (plen > FRAME_MAX_CEILING)
                return NULL;
        payload = malloc(plen ? plen : 1);
        if (!payload)
                return NULL;
        if (recv_exact(fd, payload, plen) < 0) {
                free(payload);
                return NULL;
        }
        e = frame_decode(payload, plen);
        free(payload);
        return e;
}

/* A new shared buffer of an ImageHeader (shared_buffer_bytes > 0): the
 * oldest descriptor received, checked before it is mapped (a memfd of
 * exactly that size, sealed against shrinking and growing, at least the
 * image's size), replacing the socket's previous mapping. */
static const uint8_t *tc_map_shared(int fd, const Brdfd__V1__ImageHeader *h)
{
        struct tc_sock *t = tc_sock_of(fd, false);
        struct stat st;
        int d, seals;
        void *m;

        if (!t || t->nfds == 0) {
                fprintf(stderr, "shared image header without a descriptor\n");
                return NULL;
        }
        d = t->fds[0];
        memmove(t->fds, t->fds + 1, (size_t)--t->nfds * sizeof(int));
        seals = fcntl(d, F_GET_SEALS);
        if (seals < 0 || (seals & (F_SEAL_SHRINK | F_SEAL_GROW)) != (F_SEAL_SHRINK | F_SEAL_GROW) ||
            fstat(d, &st) < 0 || (uint64_t)st.st_size != h->shared_buffer_bytes ||
            h->total_bytes > h->shared_buffer_bytes) {
                fprintf(stderr, "shared buffer refused: seals %#x, size %lld, announced %llu, image %llu\n", seals,
                        (long long)st.st_size, (unsigned long long)h->shared_buffer_bytes,
                        (unsigned long long)h->total_bytes);
                close(d);
                return NULL;
        }
        m = mmap(NULL, (size_t)st.st_size, PROT_READ, MAP_SHARED, d, 0);
        close(d);
        if (m == MAP_FAILED)
                return NULL;
        if (t->map)
                munmap((void *)(uintptr_t)t->map, t->map_size);
        t->map = m;
        t->map_size = (size_t)st.st_size;
        return t->map;
}

bool tc_hello_shared(int fd, bool probe)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        union {
                struct cmsghdr h;
                char buf[CMSG_SPACE(sizeof(int))];
        } cm;
        struct iovec iov;
        struct msghdr msg = { .msg_iov = &iov, .msg_iovlen = 1 };
        uint8_t *buf;
        size_t len;
        int probe_fd = -1;
        bool ok;
        Env *r;

        h.protocol_version = BRDFD_PROTOCOL_VERSION;
        h.client_name = "integration-test";
        h.fd_probe = probe;
        env.request_id = 1;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HELLO;
        env.hello = &h;
        if (frame_encode(&env, FRAME_MAX_CEILING, &buf, &len) < 0)
                return false;
        iov.iov_base = buf;
        iov.iov_len = len;
        if (probe) {
                probe_fd = open("/dev/null", O_RDONLY | O_CLOEXEC);
                memset(&cm, 0, sizeof(cm));
                msg.msg_control = cm.buf;
                msg.msg_controllen = sizeof(cm.buf);
                cm.h.cmsg_level = SOL_SOCKET;
                cm.h.cmsg_type = SCM_RIGHTS;
                cm.h.cmsg_len = CMSG_LEN(sizeof(int));
                memcpy(CMSG_DATA(&cm.h), &probe_fd, sizeof(int));
        }
        ok = sendmsg(fd, &msg, MSG_NOSIGNAL) == (ssize_t)len;
        free(buf);
        if (probe_fd >= 0)
                close(probe_fd);
        if (!ok)
                return false;
        r = tc_expect(fd, 1, BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY);
        ok = r && r->hello_reply->shared_images;
        frame_envelope_free(r);
        return ok;
}

Env *tc_expect(int fd, uint64_t id, int body_case)
{
        for (;;) {
                Env *e = tc_recv(fd);

                if (!e) {
                        fprintf(stderr, "expected %s for request %llu: connection closed/timeout\n",
                                frame_body_name(body_case), (unsigned long long)id);
                        return NULL;
                }
                if (e->request_id == id && (int)e->body_case == body_case)
                        return e;
                if (e->request_id == id && e->body_case == BRDFD__V1__ENVELOPE__BODY_ERROR) {
                        fprintf(stderr, "expected %s for request %llu, got error %d: %s\n",
                                frame_body_name(body_case), (unsigned long long)id, e->error->code,
                                e->error->message);
                        frame_envelope_free(e);
                        return NULL;
                }
                frame_envelope_free(e);
        }
}

bool tc_expect_error(int fd, uint64_t id, int code, const char *needle)
{
        for (;;) {
                Env *e = tc_recv(fd);
                bool ok;

                if (!e) {
                        fprintf(stderr, "expected error %d for request %llu: closed/timeout\n", code,
                                (unsigned long long)id);
                        return false;
                }
                if (e->request_id != id || e->body_case != BRDFD__V1__ENVELOPE__BODY_ERROR) {
                        bool other = e->request_id != id || e->body_case == BRDFD__V1__ENVELOPE__BODY_PROGRESS;

                        if (!other)
                                fprintf(stderr, "expected error %d for request %llu, got %s\n", code,
                                        (unsigned long long)id, frame_body_name(e->body_case));
                        frame_envelope_free(e);
                        if (!other)
                                return false;
                        continue;
                }
                ok = (int)e->error->code == code &&
                     (!needle || strstr(e->error->message, needle) || strstr(e->error->field, needle));
                if (!ok)
                        fprintf(stderr, "request %llu: expected error %d containing \"%s\", got %d \"%s\" (field \"%s\")\n",
                                (unsigned long long)id, code, needle ? needle : "", e->error->code,
                                e->error->message, e->error->field);
                frame_envelope_free(e);
                return ok;
        }
}

bool tc_hello(int fd)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        Env *r;
        bool ok;

        h.protocol_version = BRDFD_PROTOCOL_VERSION;
        h.client_name = "integration-test";
        env.request_id = 1;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HELLO;
        env.hello = &h;
        if (tc_send(fd, &env) < 0)
                return false;
        r = tc_expect(fd, 1, BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY);
        ok = r && r->hello_reply->protocol_version == BRDFD_PROTOCOL_VERSION;
        frame_envelope_free(r);
        return ok;
}

bool tc_wait_closed(int fd, int timeout_ms)
{
        uint64_t end = tc_now_usec() + scaled_usec(timeout_ms);
        char buf[4096];

        while (tc_now_usec() < end) {
                struct pollfd p = { .fd = fd, .events = POLLIN };
                ssize_t n;

                if (poll(&p, 1, (int)((end - tc_now_usec()) / 1000) + 1) <= 0)
                        continue;
                n = recv(fd, buf, sizeof(buf), MSG_DONTWAIT);
                if (n == 0 || (n < 0 && errno != EAGAIN && errno != EINTR))
                        return true;
        }
        return false;
}

void tc_mesh_grid(struct tc_mesh *m, unsigned n, float z)
{
        unsigned nv = (n + 1) * (n + 1), k = 0;

        m->nv = nv;
        m->nt = 2 * n * n;
        m->pos = malloc(3 * sizeof(float) * nv);
        m->idx = malloc(3 * sizeof(uint32_t) * m->nt);
        for (unsigned y = 0; y <= n; y++)
                for (unsigned x = 0; x <= n; x++) {
                        float *p = &m->pos[3 * (y * (n + 1) + x)];

                        p[0] = -1.0f + 2.0f * (float)x / (float)n;
                        p[1] = -1.0f + 2.0f * (float)y / (float)n;
                        p[2] = z;
                }
        for (unsigned y = 0; y < n; y++)
                for (unsigned x = 0; x < n; x++) {
                        uint32_t a = y * (n + 1) + x, b = a + 1, c = a + n + 1, d = c + 1;

                        m->idx[k++] = a, m->idx[k++] = b, m->idx[k++] = d;
                        m->idx[k++] = a, m->idx[k++] = d, m->idx[k++] = c;
                }
}

void tc_mesh_sphere(struct tc_mesh *m, unsigned tris, float r)
{
        unsigned stacks = 2, slices;
        unsigned k = 0;

        while (2u * stacks * stacks * 2u < tris)
                stacks++;
        slices = 2 * stacks;
        m->nv = (stacks + 1) * (slices + 1);
        m->nt = 2 * stacks * slices;
        m->pos = malloc(3 * sizeof(float) * m->nv);
        m->idx = malloc(3 * sizeof(uint32_t) * m->nt);
        for (unsigned i = 0; i <= stacks; i++) {
                double th = M_PI * i / stacks;

                for (unsigned j = 0; j <= slices; j++) {
                        double ph = 2 * M_PI * j / slices;
                        float *p = &m->pos[3 * (i * (slices + 1) + j)];

                        p[0] = (float)(r * sin(th) * cos(ph));
                        p[1] = (float)(r * cos(th));
                        p[2] = (float)(r * sin(th) * sin(ph));
                }
        }
        for (unsigned i = 0; i < stacks; i++)
                for (unsigned j = 0; j < slices; j++) {
                        uint32_t a = i * (slices + 1) + j, b = a + 1, c = a + slices + 1, d = c + 1;

                        m->idx[k++] = a, m->idx[k++] = c, m->idx[k++] = b;
                        m->idx[k++] = b, m->idx[k++] = c, m->idx[k++] = d;
                }
}

void tc_mesh_free(struct tc_mesh *m)
{
        free(m->pos);
        free(m->idx);
        m->pos = NULL;
        m->idx = NULL;
}

int tc_upload_begin(int fd, uint64_t id, const struct tc_mesh *m)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneBegin b = BRDFD__V1__UPLOAD_SCENE_BEGIN__INIT;
        Brdfd__V1__MeshHeader h = BRDFD__V1__MESH_HEADER__INIT, *hp = &h;

        h.vertex_count = m->nv;
        h.triangle_count = m->nt;
        b.n_meshes = 1;
        b.meshes = &hp;
        env.request_id = id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_UPLOAD_BEGIN;
        env.upload_begin = &b;
        return tc_send(fd, &env);
}

int tc_upload_chunk(int fd, uint64_t id, int kind, uint64_t offset, const void *data, size_t n)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneChunk ch = BRDFD__V1__UPLOAD_SCENE_CHUNK__INIT;

        ch.mesh = 0;
        ch.kind = kind;
        ch.offset = offset;
        if (kind == BRDFD__V1__ARRAY_KIND__ARRAY_INDICES) {
                ch.indices = (uint32_t *)data;
                ch.n_indices = n;
        } else {
                ch.floats = (float *)data;
                ch.n_floats = n;
        }
        env.request_id = id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_UPLOAD_CHUNK;
        env.upload_chunk = &ch;
        return tc_send(fd, &env);
}

Env *tc_upload(int fd, uint64_t id, const struct tc_mesh *m, unsigned chunk)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;
        uint64_t np = 3ull * m->nv, ni = 3ull * m->nt;

        if (tc_upload_begin(fd, id, m) < 0)
                return NULL;
        for (uint64_t o = 0; o < np; o += chunk)
                if (tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, o, m->pos + o,
                                    np - o < chunk ? np - o : chunk) < 0)
                        return NULL;
        for (uint64_t o = 0; o < ni; o += chunk)
                if (tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, o, m->idx + o,
                                    ni - o < chunk ? ni - o : chunk) < 0)
                        return NULL;
        env.request_id = id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_UPLOAD_END;
        env.upload_end = &end;
        if (tc_send(fd, &env) < 0)
                return NULL;
        return tc_expect(fd, id, BRDFD__V1__ENVELOPE__BODY_UPLOAD_REPLY);
}

void tc_render_init(struct tc_render *t, const char *scene_id, const char *model, double n,
                    unsigned w, unsigned h)
{
        memset(t, 0, sizeof(*t));
        brdfd__v1__render_request__init(&t->rr);
        brdfd__v1__material__init(&t->mat);
        brdfd__v1__color__init(&t->kd);
        brdfd__v1__color__init(&t->ks);
        brdfd__v1__color__init(&t->amb);
        brdfd__v1__color__init(&t->inten);
        brdfd__v1__light__init(&t->light);
        brdfd__v1__vec3__init(&t->lpos);
        brdfd__v1__vec3__init(&t->eye);
        brdfd__v1__vec3__init(&t->at);
        brdfd__v1__vec3__init(&t->up);
        brdfd__v1__camera__init(&t->cam);
        brdfd__v1__integrator__init(&t->integ);
        brdfd__v1__shading__init(&t->shading);
        brdfd__v1__output__init(&t->out);
        t->rr.scene_case = BRDFD__V1__RENDER_REQUEST__SCENE_SCENE_ID;
        t->rr.scene_id = (char *)scene_id;
        t->mat.model = (char *)model;
        t->mat.n = n;
        t->kd.r = t->kd.g = t->kd.b = 0.5;
        t->ks.r = t->ks.g = t->ks.b = 0.4;
        t->mat.kd = &t->kd;
        t->mat.ks = &t->ks;
        t->matp = &t->mat;
        t->rr.materials = &t->matp;
        t->rr.n_materials = 1;
        t->light.kind = BRDFD__V1__LIGHT_KIND__LIGHT_POINT;
        t->lpos.x = 0.5, t->lpos.y = 0.5, t->lpos.z = 3;
        t->light.position = &t->lpos;
        t->inten.r = t->inten.g = t->inten.b = 10;
        t->light.intensity = &t->inten;
        t->lightp = &t->light;
        t->rr.lights = &t->lightp;
        t->rr.n_lights = 1;
        t->eye.z = 4;
        t->up.y = 1;
        t->cam.eye = &t->eye;
        t->cam.look_at = &t->at;
        t->cam.up = &t->up;
        t->cam.fov_deg = 40;
        t->cam.width = w;
        t->cam.height = h;
        t->rr.camera = &t->cam;
        t->integ.name = "direct";
        t->integ.spp = 1;
        t->rr.integrator = &t->integ;
        t->rr.shading = &t->shading;
        t->out.format = BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT;
        t->out.compression = "none";
        t->rr.output = &t->out;
        t->amb.r = t->amb.g = t->amb.b = 0.05;
        t->rr.ambient = &t->amb;
}

void tc_render_inline(struct tc_render *t, const struct tc_mesh *m)
{
        brdfd__v1__inline_scene__init(&t->is);
        brdfd__v1__inline_mesh__init(&t->im);
        t->im.positions = m->pos;
        t->im.n_positions = 3 * m->nv;
        t->im.indices = m->idx;
        t->im.n_indices = 3 * m->nt;
        t->imp = &t->im;
        t->is.meshes = &t->imp;
        t->is.n_meshes = 1;
        t->rr.scene_case = BRDFD__V1__RENDER_REQUEST__SCENE_INLINE_SCENE;
        t->rr.inline_scene = &t->is;
}

int tc_send_render(int fd, uint64_t id, struct tc_render *t)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_RENDER;
        env.render = &t->rr;
        return tc_send(fd, &env);
}

uint8_t *tc_collect_image(int fd, uint64_t id, size_t *ret_len, unsigned *ret_progress)
{
        return tc_collect_image_report(fd, id, ret_len, ret_progress, NULL);
}

uint8_t *tc_collect_image_report(int fd, uint64_t id, size_t *ret_len, unsigned *ret_progress,
                                 Brdfd__V1__RenderReport *ret_report)
{
        struct tc_image_info info;
        uint8_t *owned = NULL;
        const uint8_t *v = tc_collect_image_view(fd, id, ret_len, ret_report, &info, &owned);

        if (ret_progress)
                *ret_progress = info.progress;
        if (v && !owned) { /* shared: a copy the caller owns */
                owned = malloc(*ret_len ? *ret_len : 1);
                if (owned)
                        memcpy(owned, v, *ret_len);
        }
        return v ? owned : NULL;
}

const uint8_t *tc_collect_image_view(int fd, uint64_t id, size_t *ret_len, Brdfd__V1__RenderReport *ret_report,
                                     struct tc_image_info *info, uint8_t **ret_owned)
{
        uint8_t *img = NULL;
        const uint8_t *view = NULL;
        size_t total = 0, have = 0;
        unsigned progress = 0;

        memset(info, 0, sizeof(*info));
        *ret_owned = NULL;

        for (;;) {
                Env *e = tc_recv(fd);

                if (!e) {
                        fprintf(stderr, "render %llu: connection closed/timeout\n", (unsigned long long)id);
                        free(img);
                        return NULL;
                }
                if (e->request_id != id) {
                        frame_envelope_free(e);
                        continue;
                }
                switch (e->body_case) {
                case BRDFD__V1__ENVELOPE__BODY_PROGRESS:
                        progress++;
                        break;
                case BRDFD__V1__ENVELOPE__BODY_IMAGE_HEADER:
                        total = e->image_header->total_bytes;
                        free(img);
                        img = NULL;
                        info->header_seen = true;
                        if (e->image_header->shared) {
                                struct tc_sock *t = tc_sock_of(fd, false);

                                info->shared = true;
                                info->new_buffer_bytes = e->image_header->shared_buffer_bytes;
                                view = e->image_header->shared_buffer_bytes ? tc_map_shared(fd, e->image_header)
                                       : t && t->map && total <= t->map_size ? t->map : NULL;
                                if (!view) {
                                        fprintf(stderr, "render %llu: shared image without a usable buffer\n",
                                                (unsigned long long)id);
                                        frame_envelope_free(e);
                                        return NULL;
                                }
                                have = total;
                                break;
                        }
                        img = malloc(total ? total : 1);
                        break;
                case BRDFD__V1__ENVELOPE__BODY_IMAGE_CHUNK:
                        info->chunks++;
                        if (!img || e->image_chunk->offset != have ||
                            have + e->image_chunk->data.len > total) {
                                fprintf(stderr, "render %llu: chunk out of order\n", (unsigned long long)id);
                                frame_envelope_free(e);
                                free(img);
                                return NULL;
                        }
                        memcpy(img + have, e->image_chunk->data.data, e->image_chunk->data.len);
                        have += e->image_chunk->data.len;
                        break;
                case BRDFD__V1__ENVELOPE__BODY_RENDER_DONE:
                        if (ret_report && e->render_done->report) {
                                *ret_report = *e->render_done->report;
                                ret_report->base.unknown_fields = NULL;
                                ret_report->base.n_unknown_fields = 0;
                        }
                        frame_envelope_free(e);
                        info->progress = progress;
                        if (have != total) {
                                free(img);
                                return NULL;
                        }
                        *ret_len = have;
                        if (view)
                                return view;
                        *ret_owned = img ? img : malloc(1);
                        return *ret_owned;
                case BRDFD__V1__ENVELOPE__BODY_ERROR:
                        fprintf(stderr, "render %llu: error %d: %s\n", (unsigned long long)id,
                                e->error->code, e->error->message);
                        frame_envelope_free(e);
                        free(img);
                        return NULL;
                default:
                        break;
                }
                frame_envelope_free(e);
        }
}
