/* The Modbus TCP status server, standalone: started on an ephemeral port
 * with a stats struct whose values the test sets, read with Debian's
 * mbpoll (an independent Modbus master: its decoding, 1-based references
 * and exception messages are the expectation) and with raw sockets for
 * what mbpoll cannot do (half frames, pipelining, garbage, many clients).
 *
 * usage: test_modbus_server /path/to/mbpoll */
#include "modbus.h"

#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <spawn.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include "check.h"

extern char **environ;

#define FRAME_TIMEOUT_MS 4000
#define IDLE_TIMEOUT_MS 6000
#define MAX_CLIENTS 4

static const char *mbpoll;
static uint16_t port;

/* Runs mbpoll with args (NULL-terminated, after the program name), output
 * (stdout and stderr) into out. Returns its exit status, -1 on failure. */
static int run_mbpoll(char *out, size_t outsz, const char *const *args)
{
        char portarg[16];
        const char *argv[32] = { mbpoll, "-m", "tcp", "-1", "-p" };
        int argc = 5, fds[2], status;
        posix_spawn_file_actions_t fa;
        size_t len = 0;
        ssize_t n;
        pid_t pid;

        snprintf(portarg, sizeof(portarg), "%u", port);
        argv[argc++] = portarg;
        for (; *args && argc < 30; args++)
                argv[argc++] = *args;
        argv[argc] = NULL;
        if (pipe(fds) < 0)
                return -1;
        posix_spawn_file_actions_init(&fa);
        posix_spawn_file_actions_adddup2(&fa, fds[1], 1);
        posix_spawn_file_actions_adddup2(&fa, fds[1], 2);
        posix_spawn_file_actions_addclose(&fa, fds[0]);
        if (posix_spawn(&pid, mbpoll, &fa, NULL, (char *const *)argv, environ) != 0) {
                posix_spawn_file_actions_destroy(&fa);
                close(fds[0]);
                close(fds[1]);
                return -1;
        }
        posix_spawn_file_actions_destroy(&fa);
        close(fds[1]);
        while ((n = read(fds[0], out + len, outsz - 1 - len)) > 0)
                len += (size_t)n;
        out[len] = '\0';
        close(fds[0]);
        if (waitpid(pid, &status, 0) < 0 || !WIFEXITED(status))
                return -1;
        return WEXITSTATUS(status);
}

/* Value mbpoll printed for reference ref ("[ref]: \tvalue"), or LLONG_MIN. */
static long long mbpoll_value(const char *out, int ref)
{
        char key[16];
        const char *p;

        snprintf(key, sizeof(key), "[%d]:", ref);
        p = strstr(out, key);
        if (!p)
                return -(1LL << 62);
        return strtoll(p + strlen(key), NULL, 10);
}

/* A connection from source address 127.0.0.src (another "peer" on
 * loopback; 1 is the usual one). */
static int raw_connect_from(unsigned src)
{
        struct sockaddr_in a = { .sin_family = AF_INET, .sin_port = htons(port) };
        struct sockaddr_in me = { .sin_family = AF_INET };
        struct timeval tv = { .tv_sec = 20 };
        int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);

        a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        me.sin_addr.s_addr = htonl(0x7F000000u | src);
        if (fd >= 0 && src != 1 && bind(fd, (struct sockaddr *)&me, sizeof(me)) < 0) {
                perror("bind");
                exit(2);
        }
        if (fd < 0 || connect(fd, (struct sockaddr *)&a, sizeof(a)) < 0) {
                perror("connect");
                exit(2);
        }
        setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
        return fd;
}

static int raw_connect(void)
{
        return raw_connect_from(1);
}

/* Milliseconds until the server closed fd (EOF, or a reset when it was
 * closed still unaccepted in the backlog), -1 if data came or nothing
 * happened within limit_ms. */
static long wait_eof(int fd, int limit_ms)
{
        uint64_t t0 = stats_now_usec();
        struct pollfd p = { .fd = fd, .events = POLLIN };
        ssize_t r;
        char c;

        if (poll(&p, 1, limit_ms) != 1)
                return -1;
        r = recv(fd, &c, 1, 0);
        if (r > 0 || (r < 0 && errno != ECONNRESET))
                return -1;
        return (long)((stats_now_usec() - t0) / 1000);
}

static size_t read_req(uint8_t *b, uint16_t tid, uint8_t unit, uint8_t fn, uint16_t addr,
                       uint16_t count)
{
        const uint8_t f[12] = { (uint8_t)(tid >> 8), (uint8_t)tid, 0, 0, 0, 6, unit, fn,
                                (uint8_t)(addr >> 8), (uint8_t)addr, (uint8_t)(count >> 8),
                                (uint8_t)count };
        memcpy(b, f, sizeof(f));
        return sizeof(f);
}

static int recv_all(int fd, uint8_t *b, size_t n)
{
        size_t got = 0;

        while (got < n) {
                ssize_t r = recv(fd, b + got, n - got, 0);
                if (r <= 0)
                        return -1;
                got += (size_t)r;
        }
        return 0;
}

/* Reads one 0x04 reply of count registers; checks its header. */
static int read_reply(int fd, uint16_t tid, uint16_t count, uint16_t *regs)
{
        uint8_t b[MODBUS_TCP_ADU_MAX];

        if (recv_all(fd, b, 9) < 0)
                return -1;
        CHECK_EQ((b[0] << 8) | b[1], tid);
        CHECK_EQ((b[2] << 8) | b[3], 0);
        CHECK_EQ((b[4] << 8) | b[5], 3 + 2 * count);
        CHECK_EQ(b[7], 0x04);
        CHECK_EQ(b[8], 2 * count);
        if (b[7] != 0x04 || b[8] != 2 * count || recv_all(fd, b + 9, 2u * count) < 0)
                return -1;
        for (unsigned i = 0; i < count; i++)
                regs[i] = (uint16_t)((b[9 + 2 * i] << 8) | b[10 + 2 * i]);
        return 0;
}

static void set_stats(struct brdfd_stats *s)
{
        stats_init(s);
        stats_set_status(s, BRDFD_STATUS_SERVING);
        atomic_store(&s->requests_served, 0x100020003ull); /* wraps to 0x00020003 */
        atomic_store(&s->requests_failed, 123456789);
        stats_set_queue(s, 17, 2);
        stats_set_clients(s, 5);
        stats_set_cache(s, 0x123456789ull, 9);
        stats_render_done(s, 1500000); /* 1500 ms */
        stats_render_done(s, 500000);  /* last 500 ms, mean 1000 ms */
}

/* Stands in for the daemon's event loop, which stamps every iteration:
 * without it the map would report a stalled loop after 5 s. */
static atomic_bool ticker_stop;

static void *ticker(void *arg)
{
        while (!atomic_load(&ticker_stop)) {
                stats_loop_tick(arg, stats_now_usec());
                usleep(100000);
        }
        return NULL;
}

static void test_mbpoll_reads(struct brdfd_stats *s)
{
        static char out[16384];
        const char *all[] = { "-a", "1", "-t", "3", "-r", "1", "-c", "28", "-o", "5", "127.0.0.1", NULL };
        const char *i32[] = { "-a", "1", "-t", "3:int", "-B", "-r", "2", "-c", "6", "-o", "5", "127.0.0.1", NULL };
        const char *ms[] = { "-a", "1", "-t", "3:int", "-B", "-r", "16", "-c", "3", "-o", "5", "127.0.0.1", NULL };
        const char *pdu0[] = { "-a", "1", "-t", "3", "-0", "-r", "21", "-c", "6", "-o", "5", "127.0.0.1", NULL };
        int rc;

        rc = run_mbpoll(out, sizeof(out), all);
        CHECK_EQ(rc, 0);
        /* mbpoll references are 1-based: [k] is protocol address k-1. */
        CHECK_EQ(mbpoll_value(out, 1), 1);          /* serving */
        CHECK_EQ(mbpoll_value(out, 28), 0);         /* loop age: the ticker runs */
        CHECK_EQ(mbpoll_value(out, 2), 0);          /* uptime high word */
        CHECK(mbpoll_value(out, 3) >= 0 && mbpoll_value(out, 3) < 600);
        CHECK_EQ(mbpoll_value(out, 4), 0x0002);     /* served, wrapped */
        CHECK_EQ(mbpoll_value(out, 5), 0x0003);
        CHECK_EQ(mbpoll_value(out, 8), 17);         /* queue */
        CHECK_EQ(mbpoll_value(out, 9), 2);          /* active renders */
        CHECK_EQ(mbpoll_value(out, 10), 5);         /* clients */
        CHECK_EQ(mbpoll_value(out, 11), 0x0000);    /* cache bytes, 64-bit */
        CHECK_EQ(mbpoll_value(out, 12), 0x0001);
        CHECK_EQ(mbpoll_value(out, 13), 0x2345);
        CHECK_EQ(mbpoll_value(out, 14), 0x6789);
        CHECK_EQ(mbpoll_value(out, 15), 9);         /* scenes */
        CHECK_EQ(mbpoll_value(out, 20), 0);         /* renders done */
        CHECK_EQ(mbpoll_value(out, 21), 2);
        CHECK_EQ(mbpoll_value(out, 22), 0);         /* protocol version (config) */
        CHECK_EQ(mbpoll_value(out, 23), EXPECT_MAJOR);
        CHECK_EQ(mbpoll_value(out, 24), EXPECT_MINOR);
        CHECK_EQ(mbpoll_value(out, 25), EXPECT_PATCH);
        CHECK_EQ(mbpoll_value(out, 26), MODBUS_MAP_VERSION);
        CHECK_EQ(mbpoll_value(out, 27), 1);         /* this very connection */
        if (failures)
                fprintf(stderr, "mbpoll said:\n%s\n", out);

        /* mbpoll decodes the 32-bit pairs itself (-B: big-endian words). */
        rc = run_mbpoll(out, sizeof(out), i32);
        CHECK_EQ(rc, 0);
        CHECK(mbpoll_value(out, 2) >= 0 && mbpoll_value(out, 2) < 600); /* uptime s */
        CHECK_EQ(mbpoll_value(out, 4), 0x00020003);
        CHECK_EQ(mbpoll_value(out, 6), 123456789);
        rc = run_mbpoll(out, sizeof(out), ms);
        CHECK_EQ(rc, 0);
        CHECK_EQ(mbpoll_value(out, 16), 500);  /* last render ms */
        CHECK_EQ(mbpoll_value(out, 18), 1000); /* mean render ms */

        /* -0: PDU (0-based) addressing reads the same map. */
        rc = run_mbpoll(out, sizeof(out), pdu0);
        CHECK_EQ(rc, 0);
        CHECK_EQ(mbpoll_value(out, 22), EXPECT_MAJOR);
        CHECK_EQ(mbpoll_value(out, 25), MODBUS_MAP_VERSION);

        /* Registers follow the stats live. */
        stats_set_status(s, BRDFD_STATUS_DRAINING);
        rc = run_mbpoll(out, sizeof(out), all);
        CHECK_EQ(rc, 0);
        CHECK_EQ(mbpoll_value(out, 1), 3);
        stats_set_status(s, BRDFD_STATUS_SERVING);
}

static void expect_exception(const char *const *args, const char *message)
{
        static char out[16384];
        int rc = run_mbpoll(out, sizeof(out), args);

        CHECK(rc != 0);
        if (!strstr(out, message)) {
                fprintf(stderr, "expected \"%s\" from mbpoll, got:\n%s\n", message, out);
                failures++;
        }
}

static void test_mbpoll_exceptions(void)
{
        const char *w_hold[] = { "-a", "1", "-t", "4", "-r", "1", "-o", "5", "127.0.0.1", "5", NULL };
        const char *w_holds[] = { "-a", "1", "-t", "4", "-r", "1", "-o", "5", "127.0.0.1", "5", "6", NULL };
        const char *w_coil[] = { "-a", "1", "-t", "0", "-r", "1", "-o", "5", "127.0.0.1", "1", NULL };
        const char *r_hold[] = { "-a", "1", "-t", "4", "-r", "1", "-o", "5", "127.0.0.1", NULL };
        const char *r_coil[] = { "-a", "1", "-t", "0", "-r", "1", "-o", "5", "127.0.0.1", NULL };
        const char *past[] = { "-a", "1", "-t", "3", "-r", "34", "-c", "2", "-o", "5", "127.0.0.1", NULL }; /* 33..34 */
        const char *unit[] = { "-a", "9", "-t", "3", "-r", "1", "-o", "5", "127.0.0.1", NULL };

        /* Writes: 0x06, 0x10, 0x05. */
        expect_exception(w_hold, "Illegal function");
        expect_exception(w_holds, "Illegal function");
        expect_exception(w_coil, "Illegal function");
        /* Reads of tables the map does not have, and past its end. */
        expect_exception(r_hold, "Illegal data address");
        expect_exception(r_coil, "Illegal data address");
        expect_exception(past, "Illegal data address");
        expect_exception(unit, "Target device failed to respond");
}

/* One request in three pieces, then two pipelined in one write. */
static void test_raw_framing(void)
{
        uint8_t b[64];
        uint16_t regs[27];
        size_t n;
        int fd = raw_connect();

        n = read_req(b, 0xA1B2, 1, 0x04, 0, 1);
        CHECK(send(fd, b, 3, 0) == 3);
        usleep(50000);
        CHECK(send(fd, b + 3, 5, 0) == 5);
        usleep(50000);
        CHECK(send(fd, b + 8, n - 8, 0) == (ssize_t)(n - 8));
        CHECK_EQ(read_reply(fd, 0xA1B2, 1, regs), 0);
        CHECK_EQ(regs[0], 1);

        n = read_req(b, 7, 0xFF, 0x04, 7, 3);
        n += read_req(b + n, 8, 0, 0x04, MODBUS_REG_VERSION_MINOR, 3);
        CHECK(send(fd, b, n, 0) == (ssize_t)n);
        CHECK_EQ(read_reply(fd, 7, 3, regs), 0);
        CHECK_EQ(regs[0], 17);
        CHECK_EQ(regs[1], 2);
        CHECK_EQ(regs[2], 5);
        CHECK_EQ(read_reply(fd, 8, 3, regs), 0);
        CHECK_EQ(regs[0], EXPECT_MINOR);
        CHECK_EQ(regs[1], EXPECT_PATCH);
        CHECK_EQ(regs[2], MODBUS_MAP_VERSION);

        /* An exception keeps the connection; its reply is fn|0x80, code. */
        n = read_req(b, 9, 1, 0x06, 0, 5);
        CHECK(send(fd, b, n, 0) == (ssize_t)n);
        CHECK_EQ(recv_all(fd, b, 9), 0);
        CHECK_EQ((b[0] << 8) | b[1], 9);
        CHECK_EQ(b[5], 3);
        CHECK_EQ(b[7], 0x86);
        CHECK_EQ(b[8], MODBUS_EXC_ILLEGAL_FUNCTION);

        /* A bad MBAP header cannot be re-synchronised: closed. */
        n = read_req(b, 10, 1, 0x04, 0, 1);
        b[3] = 1; /* protocol id 1 */
        CHECK(send(fd, b, n, 0) == (ssize_t)n);
        CHECK(wait_eof(fd, 10000) >= 0);
        close(fd);
}

/* Silent and half-frame clients: mbpoll is answered at once meanwhile
 * (its 2 s time-out is half the frame deadline, so a server blocked on
 * either would fail it) and they are closed at their deadlines. */
static void test_stalls_and_limits(void)
{
        static char out[16384];
        const char *quick[] = { "-a", "1", "-t", "3", "-r", "1", "-c", "1", "-o", "2", "127.0.0.1", NULL };
        const char half[5] = { 0, 1, 0, 0, 0 };
        int silent, partial;
        uint64_t t0 = stats_now_usec();
        long t_half, t_silent;

        silent = raw_connect();
        partial = raw_connect();
        CHECK(send(partial, half, sizeof(half), 0) == (ssize_t)sizeof(half));
        usleep(100000);
        CHECK_EQ(run_mbpoll(out, sizeof(out), quick), 0);
        CHECK_EQ(mbpoll_value(out, 1), 1);


        /* The half frame is closed at its frame deadline, the silent client
         * at the idle deadline; neither earlier (5% slack for clocks). */
        t_half = wait_eof(partial, FRAME_TIMEOUT_MS + 10000);
        CHECK(t_half >= 0);
        t_half = (long)((stats_now_usec() - t0) / 1000);
        CHECK(t_half >= FRAME_TIMEOUT_MS * 95 / 100);
        CHECK(t_half < IDLE_TIMEOUT_MS);
        t_silent = wait_eof(silent, IDLE_TIMEOUT_MS + 10000);
        CHECK(t_silent >= 0);
        t_silent = (long)((stats_now_usec() - t0) / 1000);
        CHECK(t_silent >= IDLE_TIMEOUT_MS * 95 / 100);
        fprintf(stderr, "half frame closed after %ld ms, silent after %ld ms\n", t_half, t_silent);
        close(partial);
        close(silent);
}

/* One read on fd, answered (true) within 10 s. */
static bool raw_read_ok(int fd)
{
        uint8_t b[260];
        size_t n = read_req(b, 7, 1, 0x04, 0, 1);

        if (send(fd, b, n, MSG_NOSIGNAL) != (ssize_t)n)
                return false;
        return recv(fd, b, sizeof(b), 0) == 11 && b[7] == 0x04;
}

static bool still_open(int fd)
{
        struct pollfd p = { .fd = fd, .events = POLLIN };

        return poll(&p, 1, 200) == 0;
}

/* #12.4: a full server makes room for a newcomer instead of refusing it,
 * evicting the least recently answered connection; a peer over its
 * per-address share evicts its own oldest; new limits apply to the
 * running server. MAX_CLIENTS = 4 slots, all from 127.0.0.1 first. */
static void test_eviction(struct modbus_server *srv, const struct modbus_config *base)
{
        static char out[16384];
        const char *quick[] = { "-a", "1", "-t", "3", "-r", "1", "-c", "1", "-o", "2", "127.0.0.1", NULL };
        struct modbus_config cfg = *base;
        struct core_error err = { 0 };
        int a1, a2, a3, b, n1, q1, q2, p1, p2, p3;

        a1 = raw_connect();
        usleep(20000);
        a2 = raw_connect();
        usleep(20000);
        a3 = raw_connect();
        usleep(20000);
        b = raw_connect();
        CHECK(raw_read_ok(b));
        CHECK(raw_read_ok(a1)); /* a1 is now the most recently answered */
        /* Full (4). A newcomer is admitted; a2, the least recently
         * answered (never, and accepted before a3), makes room. */
        n1 = raw_connect();
        CHECK(raw_read_ok(n1));
        CHECK(wait_eof(a2, 10000) >= 0);
        CHECK(still_open(a1) && still_open(a3) && still_open(b));
        /* mbpoll too, however often: it never finds the server full. */
        for (int i = 0; i < 3; i++)
                CHECK_EQ(run_mbpoll(out, sizeof(out), quick), 0);
        CHECK(wait_eof(a3, 10000) >= 0); /* the next least recently answered */
        close(a1);
        close(a2);
        close(a3);
        close(b);
        close(n1);
        usleep(200000);

        /* Per peer: at most 2 from one address. q1, q2 from 127.0.0.1 are
         * older than p1, p2 from 127.0.0.2, yet p3 evicts p1, its own
         * address's oldest: one host cannot push another's pollers out. */
        cfg.max_clients_per_peer = 2;
        CHECK_EQ(modbus_server_set_limits(srv, &cfg, &err), 0);
        usleep(100000);
        q1 = raw_connect();
        q2 = raw_connect();
        CHECK(raw_read_ok(q1) && raw_read_ok(q2));
        usleep(20000);
        p1 = raw_connect_from(2);
        usleep(20000);
        p2 = raw_connect_from(2);
        CHECK(raw_read_ok(p2));
        p3 = raw_connect_from(2);
        CHECK(raw_read_ok(p3));
        CHECK(wait_eof(p1, 10000) >= 0);
        CHECK(still_open(q1) && still_open(q2) && still_open(p2));

        /* Fewer slots on the fly: the surplus, least recently answered
         * first, is closed. */
        cfg.max_clients = 2;
        CHECK_EQ(modbus_server_set_limits(srv, &cfg, &err), 0);
        CHECK(wait_eof(q1, 10000) >= 0);
        CHECK(wait_eof(q2, 10000) >= 0);
        CHECK(raw_read_ok(p2) && raw_read_ok(p3));
        /* A new address needs a new server: refused, naming the key. */
        snprintf(cfg.listen, sizeof(cfg.listen), "127.0.0.1:1");
        CHECK_EQ(modbus_server_set_limits(srv, &cfg, &err), -EINVAL);
        CHECK(strncmp(err.msg, "modbus_listen", 13) == 0);
        close(q1);
        close(q2);
        close(p1);
        close(p2);
        close(p3);
        CHECK_EQ(modbus_server_set_limits(srv, base, &err), 0);
        usleep(100000);
}

/* #12.4: requests beyond max_requests_per_s wait (answered later, in
 * order, none lost), and another connection is answered meanwhile. The
 * check is a lower bound on time, which a slow machine cannot break. */
static void test_rate_limit(struct modbus_server *srv, const struct modbus_config *base)
{
        static char out[16384];
        const char *quick[] = { "-a", "1", "-t", "3", "-r", "1", "-c", "1", "-o", "2", "127.0.0.1", NULL };
        struct modbus_config cfg = *base;
        struct core_error err = { 0 };
        uint8_t req[12 * 41], rep[11 * 41];
        size_t n = 0, got = 0;
        uint64_t t0;
        double secs;
        int fd;

        cfg.max_requests_per_s = 10;
        CHECK_EQ(modbus_server_set_limits(srv, &cfg, &err), 0);
        usleep(100000);
        fd = raw_connect();
        for (unsigned i = 0; i < 41; i++)
                n += read_req(req + n, (uint16_t)i, 1, 0x04, 0, 1);
        t0 = stats_now_usec();
        CHECK(send(fd, req, n, 0) == (ssize_t)n);
        /* While fd waits for tokens, mbpoll is answered at once. */
        CHECK_EQ(run_mbpoll(out, sizeof(out), quick), 0);
        while (got < sizeof(rep)) {
                ssize_t r = recv(fd, rep + got, sizeof(rep) - got, 0);

                if (r <= 0)
                        break;
                got += (size_t)r;
        }
        secs = (double)(stats_now_usec() - t0) / 1e6;
        CHECK_EQ(got, sizeof(rep));
        for (unsigned i = 0; i < 41 && got == sizeof(rep); i++)
                CHECK_EQ((rep[11 * i] << 8) | rep[11 * i + 1], i); /* in order */
        /* One token at connect, then 10 a second: 40 more take >= 4 s. */
        fprintf(stderr, "41 pipelined requests at 10/s answered in %.2f s\n", secs);
        CHECK(secs >= 3.9);
        close(fd);
        CHECK_EQ(modbus_server_set_limits(srv, base, &err), 0);
        usleep(100000);
}

/* A client that sends requests and never reads the replies: the server
 * never blocks on it (once its send buffer to it is full it drops the
 * client; before that the rate limit holds it back), and mbpoll is
 * answered meanwhile. At the rate limit's ceiling (1000/s) filling an
 * autotuned send buffer takes longer than this test waits, so being
 * dropped is reported, not required. */
static void test_reader_that_never_reads(struct modbus_server *srv, const struct modbus_config *base)
{
        static char out[16384];
        const char *quick[] = { "-a", "1", "-t", "3", "-r", "1", "-c", "27", "-o", "2", "127.0.0.1", NULL };
        uint8_t req[12 * 64];
        int fd = raw_connect(), small = 4096;
        size_t sent = 0, n = 0;
        uint64_t t0 = stats_now_usec();
        bool closed = false;

        struct modbus_config fast = *base;
        struct core_error err = { 0 };

        /* At the highest rate, so the server's send buffer fills soon. */
        fast.max_requests_per_s = MODBUS_MAX_REQUESTS_PER_S_LIMIT;
        CHECK_EQ(modbus_server_set_limits(srv, &fast, &err), 0);
        setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &small, sizeof(small));
        for (unsigned i = 0; i < 64; i++)
                n += read_req(req + n, (uint16_t)i, 1, 0x04, 0, MODBUS_REG_COUNT);
        /* Each 12-byte request asks for a 63-byte reply: the replies fill
         * the server's send buffer long before our requests fill ours. */
        while (!closed && stats_now_usec() - t0 < 3000000u) {
                ssize_t r = send(fd, req, n, MSG_DONTWAIT | MSG_NOSIGNAL);

                if (r > 0) {
                        sent += (size_t)r;
                } else if (r < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
                        struct pollfd p = { .fd = fd, .events = POLLOUT | POLLRDHUP };
                        /* Either our buffer drains (the server reads on) or
                         * the server closes us: a reset (POLLERR/POLLHUP),
                         * or a FIN (POLLRDHUP) when it had read everything
                         * we sent; our unread replies keep POLLIN set, so
                         * POLLIN says nothing. */
                        if (poll(&p, 1, 1000) == 1 && (p.revents & (POLLHUP | POLLERR | POLLRDHUP)))
                                closed = true;
                } else {
                        closed = true; /* EPIPE/ECONNRESET: dropped */
                }
        }
        fprintf(stderr, "non-reading client %s after %zu request bytes, %.2f s\n",
                closed ? "dropped" : "still held back", sent, (double)(stats_now_usec() - t0) / 1e6);
        CHECK(sent > 0);
        CHECK_EQ(run_mbpoll(out, sizeof(out), quick), 0);
        CHECK_EQ(mbpoll_value(out, 1), 1);
        close(fd);
        CHECK_EQ(modbus_server_set_limits(srv, base, &err), 0);
}

static void test_start_errors(struct brdfd_stats *s)
{
        struct modbus_server *srv = (struct modbus_server *)0x1, *v6;
        struct modbus_config c;
        struct core_error err = { 0 };

        modbus_config_init(&c);
        snprintf(c.listen, sizeof(c.listen), "127.0.0.1:%u", port);
        CHECK_EQ(modbus_server_start(&c, s, &srv, &err), -EADDRINUSE);
        CHECK(srv == (struct modbus_server *)0x1);
        CHECK(strncmp(err.msg, "modbus_listen", 13) == 0);
        c.max_clients = 0;
        CHECK_EQ(modbus_server_start(&c, s, &srv, &err), -EINVAL);
        CHECK(strncmp(err.msg, "modbus_max_clients", 18) == 0);

        /* IPv6 loopback, where the kernel has it. */
        modbus_config_init(&c);
        snprintf(c.listen, sizeof(c.listen), "[::1]:0");
        if (modbus_server_start(&c, s, &v6, &err) == 0) {
                CHECK(modbus_server_port(v6) != 0);
                modbus_server_stop(v6);
        }
        modbus_server_stop(NULL);
}

int main(int argc, char **argv)
{
        struct brdfd_stats stats;
        struct modbus_server *srv;
        struct modbus_config cfg;
        struct core_error err = { 0 };
        pthread_t tick_thread;
        int held;

        if (argc != 2) {
                fprintf(stderr, "usage: %s MBPOLL\n", argv[0]);
                return 2;
        }
        mbpoll = argv[1];
        set_stats(&stats);
        atomic_init(&ticker_stop, false);
        if (pthread_create(&tick_thread, NULL, ticker, &stats) != 0)
                return 1;
        modbus_config_init(&cfg);
        snprintf(cfg.listen, sizeof(cfg.listen), "127.0.0.1:0");
        cfg.max_clients = MAX_CLIENTS;
        cfg.frame_timeout_ms = FRAME_TIMEOUT_MS;
        cfg.idle_timeout_ms = IDLE_TIMEOUT_MS;
        if (modbus_server_start(&cfg, &stats, &srv, &err) < 0) {
                fprintf(stderr, "modbus_server_start: %s\n", err.msg);
                return 1;
        }
        port = modbus_server_port(srv);
        CHECK(port != 0);

        test_mbpoll_reads(&stats);
        test_mbpoll_exceptions();
        test_raw_framing();
        test_stalls_and_limits();
        test_eviction(srv, &cfg);
        test_rate_limit(srv, &cfg);
        test_reader_that_never_reads(srv, &cfg);
        test_start_errors(&stats);

        /* Stopping with a client still connected frees everything. */
        held = raw_connect();
        modbus_server_stop(srv);
        CHECK(wait_eof(held, 10000) >= 0);
        close(held);
        atomic_store(&ticker_stop, true);
        pthread_join(tick_thread, NULL);
        return check_report();
}
