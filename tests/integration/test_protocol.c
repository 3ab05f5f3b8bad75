/* Integration: framing, handshake and protocol errors against the real
 * daemon. Every bad input gets an Error naming the field; the connection
 * stays usable while the framing is intact; an oversized length closes it;
 * a stalled half frame is timed out; peers are checked with SO_PEERCRED. */
#include <errno.h>
#include <pwd.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x

static void send_body(int fd, uint64_t id, int body_case, void *msg)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = body_case;
        /* Every body member is a pointer in the same union. */
        env.hello = msg;
        CHECK(tc_send(fd, &env) == 0, "send %s", frame_body_name(body_case));
}

static void test_handshake(struct daemon_proc *d)
{
        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        int fd = tc_connect(d->sock);
        Env *r;

        CHECK(fd >= 0, "connect: %s", strerror(-fd));
        /* A request before Hello. */
        send_body(fd, 7, BRDFD__V1__ENVELOPE__BODY_STATS, &st);
        CHECK(tc_expect_error(fd, 7, EC(HANDSHAKE), "hello"), "stats before hello");
        /* A wrong version, then the right one on the same connection. */
        h.protocol_version = 99;
        send_body(fd, 8, BRDFD__V1__ENVELOPE__BODY_HELLO, &h);
        CHECK(tc_expect_error(fd, 8, EC(VERSION), "hello.protocol_version"), "version 99");
        h.protocol_version = 1;
        send_body(fd, 9, BRDFD__V1__ENVELOPE__BODY_HELLO, &h);
        r = tc_expect(fd, 9, BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY);
        CHECK(r != NULL, "hello reply");
        if (r) {
                Brdfd__V1__HelloReply *hr = r->hello_reply;
                bool phong = false, exact = false;

                CHECK(hr->protocol_version == 1, "version %u", hr->protocol_version);
                CHECK(hr->limits && hr->limits->max_frame_bytes == 65536,
                      "max_frame_bytes from the config: %u", hr->limits ? hr->limits->max_frame_bytes : 0);
                CHECK(hr->limits && hr->limits->max_spp == 64, "max_spp %u",
                      hr->limits ? hr->limits->max_spp : 0);
                for (size_t i = 0; i < hr->n_models; i++)
                        phong |= strcmp(hr->models[i], "phong") == 0;
                for (size_t i = 0; i < hr->n_evaluators; i++)
                        exact |= strcmp(hr->evaluators[i], "exact") == 0;
                CHECK(phong && hr->n_models == 6, "models: %zu, phong %d", hr->n_models, phong);
                CHECK(exact, "evaluator exact listed");
                CHECK(hr->n_integrators == 2 && hr->n_layers >= 1 && hr->n_compressions >= 2,
                      "capabilities");
                CHECK(hr->server_version && strcmp(hr->server_version, "0.1.0") == 0, "server version");
        }
        frame_envelope_free(r);
        send_body(fd, 10, BRDFD__V1__ENVELOPE__BODY_STATS, &st);
        r = tc_expect(fd, 10, BRDFD__V1__ENVELOPE__BODY_STATS_REPLY);
        CHECK(r && r->stats_reply->clients >= 1, "stats clients");
        frame_envelope_free(r);
        close(fd);
}

static void test_malformed(struct daemon_proc *d)
{
        int fd = tc_connect(d->sock);
        uint8_t buf[64];
        Env *r;

        CHECK(fd >= 0 && tc_hello(fd), "hello");
        /* Not protobuf: a field with wire type 7 (invalid). */
        frame_put_header(buf, 3);
        buf[4] = 0x0f, buf[5] = 0xff, buf[6] = 0xff;
        tc_send_raw(fd, buf, 7);
        CHECK(tc_expect_error(fd, 0, EC(MALFORMED), "Envelope"), "garbage payload");
        /* Empty envelope (length 0). */
        frame_put_header(buf, 0);
        tc_send_raw(fd, buf, 4);
        CHECK(tc_expect_error(fd, 0, EC(UNKNOWN_TYPE), "body"), "empty envelope");
        /* A body field number this daemon does not know (field 200, varint). */
        frame_put_header(buf, 5);
        buf[4] = 0x08, buf[5] = 0x05;           /* request_id = 5 */
        buf[6] = 0xc0, buf[7] = 0x0c, buf[8] = 0x01; /* field 200, varint 1 */
        tc_send_raw(fd, buf, 9);
        CHECK(tc_expect_error(fd, 5, EC(UNKNOWN_TYPE), "body"), "unknown body");
        /* A reply type sent to the daemon. */
        {
                Brdfd__V1__HealthReply hr = BRDFD__V1__HEALTH_REPLY__INIT;

                send_body(fd, 6, BRDFD__V1__ENVELOPE__BODY_HEALTH_REPLY, &hr);
                CHECK(tc_expect_error(fd, 6, EC(UNKNOWN_TYPE), "health_reply"), "reply type");
        }
        /* Still usable. */
        {
                Brdfd__V1__HealthRequest h = BRDFD__V1__HEALTH_REQUEST__INIT;

                send_body(fd, 11, BRDFD__V1__ENVELOPE__BODY_HEALTH, &h);
                r = tc_expect(fd, 11, BRDFD__V1__ENVELOPE__BODY_HEALTH_REPLY);
                CHECK(r && strcmp(r->health_reply->status, "serving") == 0, "health after errors: %s",
                      r ? r->health_reply->status : "none");
                frame_envelope_free(r);
        }
        close(fd);
}

static void test_oversized(struct daemon_proc *d)
{
        int fd = tc_connect(d->sock);
        uint8_t hdr[4];

        CHECK(fd >= 0 && tc_hello(fd), "hello");
        /* 4 GiB - 1: must be refused from the header alone, before allocation. */
        frame_put_header(hdr, 0xffffffffu);
        tc_send_raw(fd, hdr, 4);
        CHECK(tc_expect_error(fd, 0, EC(FRAME_TOO_LARGE), "max_frame_bytes"), "oversized");
        CHECK(tc_wait_closed(fd, 20000), "connection closed after oversized frame");
        close(fd);
        /* Just over the configured 64 KiB. */
        fd = tc_connect(d->sock);
        frame_put_header(hdr, 65537);
        tc_send_raw(fd, hdr, 4);
        CHECK(tc_expect_error(fd, 0, EC(FRAME_TOO_LARGE), "65536"), "65537 > 65536");
        CHECK(tc_wait_closed(fd, 20000), "closed");
        close(fd);
}

static void test_truncated(struct daemon_proc *d)
{
        int fd = tc_connect(d->sock), fd2;
        uint8_t buf[16];
        uint64_t t0;

        CHECK(fd >= 0 && tc_hello(fd), "hello");
        /* Half a frame, then silence: closed after read_timeout_ms (1000). */
        frame_put_header(buf, 10);
        buf[4] = 0x08;
        tc_send_raw(fd, buf, 5);
        t0 = tc_now_usec();
        /* Meanwhile another client is served normally. */
        fd2 = tc_connect(d->sock);
        CHECK(fd2 >= 0 && tc_hello(fd2), "second client served while the first stalls");
        close(fd2);
        CHECK(tc_wait_closed(fd, 30000), "slow-loris connection closed");
        CHECK(tc_now_usec() - t0 >= 900000, "not before read_timeout_ms: %llu us",
              (unsigned long long)(tc_now_usec() - t0));
        close(fd);
        /* A header cut in the middle, then disconnect: the daemon survives. */
        fd = tc_connect(d->sock);
        tc_send_raw(fd, buf, 2);
        close(fd);
        fd = tc_connect(d->sock);
        CHECK(fd >= 0 && tc_hello(fd), "daemon alive after truncated frames");
        close(fd);
}

/* Frames split at every byte boundary still parse. */
static void test_byte_by_byte(struct daemon_proc *d)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        uint8_t *buf;
        size_t len;
        int fd = tc_connect(d->sock);
        Env *r;

        h.protocol_version = 1;
        env.request_id = 42;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HELLO;
        env.hello = &h;
        CHECK(frame_encode(&env, FRAME_MAX_DEFAULT, &buf, &len) == 0, "encode");
        for (size_t i = 0; i < len; i++)
                tc_send_raw(fd, buf + i, 1);
        /* Two frames in one write. */
        uint8_t two[64];

        memcpy(two, buf, len);
        memcpy(two + len, buf, len);
        two[len + 5] = 43; /* second request id */
        tc_send_raw(fd, two, 2 * len);
        r = tc_expect(fd, 42, BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY);
        CHECK(r, "hello sent byte by byte");
        frame_envelope_free(r);
        r = tc_expect(fd, 43, BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY);
        CHECK(r, "second of two frames in one write");
        frame_envelope_free(r);
        free(buf);
        close(fd);
}

/* Many clients at once, each pipelining requests. */
static void test_many_clients(struct daemon_proc *d)
{
        enum { N = 40, REQ = 25 };
        int fds[N];

        for (int i = 0; i < N; i++) {
                fds[i] = tc_connect(d->sock);
                CHECK(fds[i] >= 0 && tc_hello(fds[i]), "client %d", i);
        }
        for (int i = 0; i < N; i++)
                for (int k = 0; k < REQ; k++) {
                        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;

                        send_body(fds[i], 100 + k, BRDFD__V1__ENVELOPE__BODY_STATS, &st);
                }
        for (int i = 0; i < N; i++) {
                int got = 0;

                for (int k = 0; k < REQ; k++) {
                        Env *r = tc_expect(fds[i], 100 + k, BRDFD__V1__ENVELOPE__BODY_STATS_REPLY);

                        got += r != NULL;
                        if (r && k == REQ - 1)
                                CHECK(r->stats_reply->clients >= N, "clients %u", r->stats_reply->clients);
                        frame_envelope_free(r);
                }
                CHECK(got == REQ, "client %d got %d replies in order", i, got);
        }
        for (int i = 0; i < N; i++)
                close(fds[i]);
}

/* The socket is 0660 root: another user cannot even connect; with mode
 * 0666 it connects and SO_PEERCRED refuses it unless allowed. */
static int as_nobody(const char *sock, int expect_code)
{
        struct passwd *pw = getpwnam("nobody");
        pid_t pid;
        int status;

        if (!pw || getuid() != 0)
                return -1;
        pid = fork();
        if (pid == 0) {
                int fd, ok;

                if (setgid(pw->pw_gid) < 0 || setuid(pw->pw_uid) < 0)
                        _exit(3);
                fd = tc_connect(sock);
                if (expect_code < 0)
                        _exit(fd == -EACCES ? 0 : 4);
                if (fd < 0)
                        _exit(5);
                if (expect_code == 0)
                        _exit(tc_hello(fd) ? 0 : 6);
                ok = tc_expect_error(fd, 0, expect_code, "allow_users") && tc_wait_closed(fd, 10000);
                _exit(ok ? 0 : 7);
        }
        waitpid(pid, &status, 0);
        return WIFEXITED(status) ? WEXITSTATUS(status) : 99;
}

static void test_peercred(void)
{
        struct daemon_proc d;
        int r;

        if (getuid() != 0 || !getpwnam("nobody")) {
                fprintf(stderr, "SKIP peercred: needs root and user nobody\n");
                return;
        }
        CHECK(daemon_start(&d, "socket_mode = 0666\n", NULL) == 0, "start");
        r = as_nobody(d.sock, EC(PERMISSION));
        CHECK(r == 0, "nobody refused by SO_PEERCRED (child status %d)", r);
        daemon_cleanup(&d);

        CHECK(daemon_start(&d, "socket_mode = 0666\nallow_users = nobody\n", NULL) == 0, "start");
        r = as_nobody(d.sock, 0);
        CHECK(r == 0, "nobody allowed by allow_users (child status %d)", r);
        daemon_cleanup(&d);

        CHECK(daemon_start(&d, NULL, NULL) == 0, "start");
        r = as_nobody(d.sock, -1);
        CHECK(r == 0, "socket mode 0660: nobody gets EACCES (child status %d)", r);
        daemon_cleanup(&d);
}

/* max_clients, idle_timeout_ms and the socket's mode, on a daemon of
 * their own. */
static void test_connection_limits(void)
{
        struct daemon_proc d;
        struct stat st;
        int fds[3], extra;
        uint64_t t0;

        CHECK(daemon_start(&d, "max_clients = 3\nidle_timeout_ms = 700\n", NULL) == 0, "start");
        CHECK(stat(d.sock, &st) == 0 && (st.st_mode & 0777) == 0660 && S_ISSOCK(st.st_mode),
              "socket mode %o", (unsigned)(st.st_mode & 0777));
        for (int i = 0; i < 3; i++) {
                fds[i] = tc_connect(d.sock);
                CHECK(fds[i] >= 0 && tc_hello(fds[i]), "client %d", i);
        }
        t0 = tc_now_usec(); /* the last byte from client 2 was just before */
        extra = tc_connect(d.sock);
        CHECK(extra >= 0 && tc_expect_error(extra, 0, EC(BUSY), "max_clients"), "4th client refused");
        CHECK(tc_wait_closed(extra, 10000), "4th client closed");
        close(extra);
        /* Idle connections are closed after idle_timeout_ms, not before. */
        for (int i = 0; i < 3; i++) {
                CHECK(tc_wait_closed(fds[i], 30000), "idle client %d closed", i);
                close(fds[i]);
        }
        CHECK(tc_now_usec() - t0 >= 600000, "idle close after %llu us",
              (unsigned long long)(tc_now_usec() - t0));
        /* Room again. */
        fds[0] = tc_connect(d.sock);
        CHECK(fds[0] >= 0 && tc_hello(fds[0]), "new client after idle ones left");
        close(fds[0]);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

int main(int argc, char **argv)
{
        struct daemon_proc d;

        tc_init(argc, argv);
        if (daemon_start(&d, "max_frame_bytes = 65536\nimage_chunk_bytes = 16384\n"
                             "max_output_bytes = 262144\nmax_spp = 64\nread_timeout_ms = 1000\n"
                             "max_chunk_elements = 4096\n",
                         NULL) < 0) {
                daemon_cleanup(&d);
                return 1;
        }
        test_handshake(&d);
        test_malformed(&d);
        test_oversized(&d);
        test_truncated(&d);
        test_byte_by_byte(&d);
        test_many_clients(&d);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "clean exit on SIGTERM");
        daemon_cleanup(&d);
        test_peercred();
        test_connection_limits();
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
