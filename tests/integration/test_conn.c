/* Integration (issue 12): connections under careless and hostile peers.
 *   test_conn BRDFD BRDFCTL
 * - hello_timeout_ms: a connection that never says Hello gets a named
 *   error and is closed; the default idle_timeout_ms is not 0;
 * - max_clients_per_uid: one uid holding its share of idle connections
 *   does not lock out another uid; the refused connection reads BUSY;
 * - refusals are readable: a refused client that writes after the refusal
 *   still can, and reads the reason (20 of 20), and `brdfctl health` as a
 *   refused user prints "not in allow_users" 20 times of 20;
 * - uploads: max_upload_mb and upload_budget_mb refuse by name, the
 *   in-flight bytes show in Stats, Health and the Modbus register, and an
 *   upload without End is aborted after upload_timeout_ms (bytes back to 0);
 * - out of descriptors: with RLIMIT_NOFILE lowered under it, the daemon
 *   neither spins nor floods its log, Health says degraded (with the
 *   reason) while it lasts and serving after;
 * - brdfctl --timeout bounds connect and Hello against a SIGSTOPped daemon,
 *   and a render whose daemon is stopped midway (Health probe). */
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <pwd.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x
/* proto/MODBUS.md: upload_bytes, u64 in 4 registers */
#define MODBUS_UPLOAD_REG 28

static const char *brdfctl_path;

static Env *request(int fd, uint64_t id, int body, int reply)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
        Brdfd__V1__HealthRequest he = BRDFD__V1__HEALTH_REQUEST__INIT;

        env.request_id = id;
        env.body_case = body;
        if (body == B(STATS))
                env.stats = &st;
        else
                env.health = &he;
        if (tc_send(fd, &env) < 0)
                return NULL;
        return tc_expect(fd, id, reply);
}

static Env *stats(int fd)
{
        return request(fd, 900, B(STATS), B(STATS_REPLY));
}

static Env *health(int fd)
{
        return request(fd, 901, B(HEALTH), B(HEALTH_REPLY));
}

static int send_hello_raw(int fd)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;

        h.protocol_version = BRDFD_PROTOCOL_VERSION;
        env.request_id = 1;
        env.body_case = B(HELLO);
        env.hello = &h;
        return tc_send(fd, &env);
}

/* Runs fn(arg) in a child as user nobody; returns its exit status. */
static int as_nobody(int (*fn)(void *), void *arg)
{
        struct passwd *pw = getpwnam("nobody");
        pid_t pid;
        int status;

        if (!pw)
                return -1;
        pid = fork();
        if (pid == 0) {
                if (setgid(pw->pw_gid) < 0 || setuid(pw->pw_uid) < 0)
                        _exit(90);
                _exit(fn(arg));
        }
        if (pid < 0 || waitpid(pid, &status, 0) < 0)
                return -1;
        return WIFEXITED(status) ? WEXITSTATUS(status) : 99;
}

/* scripts/valgrind.sh runs the daemon under memcheck (--trace-children):
 * its CPU time then says nothing about spinning. */
static bool under_valgrind(pid_t pid)
{
        char path[64], exe[256];
        ssize_t n;

        snprintf(path, sizeof(path), "/proc/%d/exe", (int)pid);
        n = readlink(path, exe, sizeof(exe) - 1);
        if (n <= 0)
                return false;
        exe[n] = '\0';
        return strstr(exe, "memcheck") || strstr(exe, "valgrind");
}

static bool have_nobody(void)
{
        if (getuid() == 0 && getpwnam("nobody"))
                return true;
        fprintf(stderr, "SKIP: needs root and user nobody\n");
        return false;
}

/* ---- 12.1 ---- */

static void test_hello_deadline(void)
{
        struct daemon_proc d;
        uint64_t t0;
        int fd;

        CHECK(daemon_start(&d, "hello_timeout_ms = 1000\n", NULL) == 0, "start");
        fd = tc_connect(d.sock);
        t0 = tc_now_usec();
        CHECK(fd >= 0 && tc_expect_error(fd, 0, EC(TIMEOUT), "hello_timeout_ms"),
              "silent connection told about hello_timeout_ms");
        CHECK(tc_now_usec() - t0 >= 900000, "not before the deadline (%llu us)",
              (unsigned long long)(tc_now_usec() - t0));
        CHECK(fd >= 0 && tc_wait_closed(fd, 10000), "then closed");
        close(fd);
        /* A client that said Hello in time is not affected. */
        fd = tc_connect(d.sock);
        CHECK(fd >= 0 && tc_hello(fd), "hello");
        usleep(1500000);
        CHECK(fd >= 0 && !tc_wait_closed(fd, 200), "open past hello_timeout_ms after Hello");
        close(fd);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

/* The shipped default must bound idle connections. */
static void test_idle_default(void)
{
        char cmd[512], line[256];
        unsigned long v = 0;
        bool found = false;
        FILE *p;

        snprintf(cmd, sizeof(cmd), "'%s' --config /dev/null --print-config", tc_brdfd_path());
        p = popen(cmd, "r");
        CHECK(p != NULL, "popen");
        while (p && fgets(line, sizeof(line), p))
                if (sscanf(line, "idle_timeout_ms = %lu", &v) == 1)
                        found = true;
        if (p)
                pclose(p);
        CHECK(found && v > 0, "default idle_timeout_ms %lu (found %d)", v, found);
}

/* Each of n connections as nobody says Hello, then the child holds them
 * until killed. Writes 'k' per connection established to the pipe. */
struct hold {
        const char *sock;
        int n, pipe_fd;
};

static int hold_conns(void *arg)
{
        struct hold *h = arg;

        for (int i = 0; i < h->n; i++) {
                int fd = tc_connect(h->sock);

                if (fd < 0 || !tc_hello(fd))
                        return 2;
                if (write(h->pipe_fd, "k", 1) != 1)
                        return 3;
        }
        pause();
        return 0;
}

static void test_per_uid_limit(void)
{
        struct daemon_proc d;
        struct hold h;
        int pfd[2], fds[4], got = 0, refused = 0;
        pid_t pid;
        char c;

        if (!have_nobody())
                return;
        CHECK(daemon_start(&d, "socket_mode = 0666\nallow_users = nobody\nmax_clients = 16\n"
                               "max_clients_per_uid = 4\nidle_timeout_ms = 0\n", NULL) == 0,
              "start");
        /* nobody takes its 4 slots and holds them idle. */
        CHECK(pipe(pfd) == 0, "pipe");
        h = (struct hold){ .sock = d.sock, .n = 4, .pipe_fd = pfd[1] };
        pid = fork();
        if (pid == 0) {
                struct passwd *pw = getpwnam("nobody");

                close(pfd[0]);
                if (!pw || setgid(pw->pw_gid) < 0 || setuid(pw->pw_uid) < 0)
                        _exit(90);
                _exit(hold_conns(&h)); /* killed below */
        }
        close(pfd[1]);
        while (got < 4 && read(pfd[0], &c, 1) == 1)
                got++;
        CHECK(got == 4, "nobody holds %d connections", got);
        /* A fifth connection of ours (root) is still served... */
        for (int i = 0; i < 4; i++) {
                fds[i] = tc_connect(d.sock);
                CHECK(fds[i] >= 0 && tc_hello(fds[i]), "root's connection %d served", i);
                if (i < 3)
                        continue;
                /* ... up to root's own share; the next one is refused
                 * readably, even when it sends its Hello at once. */
                int extra = tc_connect(d.sock);

                CHECK(extra >= 0 && send_hello_raw(extra) == 0, "send after refusal");
                CHECK(extra >= 0 && tc_expect_error(extra, 0, EC(BUSY), "max_clients_per_uid"),
                      "5th connection of one uid gets BUSY max_clients_per_uid");
                CHECK(extra >= 0 && tc_wait_closed(extra, 10000), "and is closed");
                close(extra);
        }
        /* Refusals are readable every time, also when the client writes
         * after the daemon has refused it. */
        for (int i = 0; i < 20; i++) {
                int x = tc_connect(d.sock);

                usleep(50000);
                if (x >= 0 && send_hello_raw(x) == 0 &&
                    tc_expect_error(x, 0, EC(BUSY), "max_clients_per_uid"))
                        refused++;
                if (x >= 0)
                        close(x);
        }
        CHECK(refused == 20, "%d of 20 refusals read", refused);
        for (int i = 0; i < 4; i++)
                if (fds[i] >= 0)
                        close(fds[i]);
        kill(pid, SIGKILL);
        waitpid(pid, NULL, 0);
        close(pfd[0]);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

/* ---- 12.8 ---- */

static int refused_raw(void *arg)
{
        const char *sock = arg;
        int ok = 0;

        for (int i = 0; i < 20; i++) {
                int fd = tc_connect(sock);

                usleep(50000); /* the daemon has refused by now, mostly */
                if (fd >= 0 && send_hello_raw(fd) == 0 &&
                    tc_expect_error(fd, 0, EC(PERMISSION), "allow_users"))
                        ok++;
                if (fd >= 0)
                        close(fd);
        }
        return ok == 20 ? 0 : 100 + ok;
}

#define NOBODY_CANNOT_RUN 97 /* not 90 (setuid failed) nor 99 (killed): as_nobody's */

static int refused_brdfctl(void *arg)
{
        const char *sock = arg;
        int ok = 0;

        for (int i = 0, retries = 0; i < 20; i++) {
                char cmd[512], out[1024];
                size_t n;
                FILE *p;
                int st;

                /* "spawned" first: under scripts/valgrind.sh this process
                 * is memcheck's, and its popen() from this setuid child
                 * sometimes ended with status 1 and no output at all
                 * before the shell ran (1 run in 3-4: no trace of the
                 * command under strace either). That is not brdfctl's
                 * doing (it always prints why it exits), so such a spawn
                 * is retried; a brdfctl that ran is judged as always. */
                snprintf(cmd, sizeof(cmd), "echo spawned; '%s' --socket '%s' health 2>&1", brdfctl_path, sock);
                p = popen(cmd, "r");
                if (!p)
                        return 2;
                n = fread(out, 1, sizeof(out) - 1, p);
                out[n] = '\0';
                st = pclose(p);
                if (!strstr(out, "spawned") && retries++ < 10) {
                        fprintf(stderr, "refused brdfctl: the shell did not run (status %d), again\n", st);
                        i--;
                        continue;
                }
                /* The build tree's brdfctl finds libbrdfclient by an
                 * absolute RUNPATH, which nobody cannot traverse when the
                 * checkout lies under a private (0700) directory, e.g.
                 * mktemp -d: that says nothing about the daemon. */
                if (strstr(out, "error while loading shared libraries"))
                        return NOBODY_CANNOT_RUN;
                if (strstr(out, "not in allow_users") && WIFEXITED(st) && WEXITSTATUS(st) == 3)
                        ok++;
                else
                        fprintf(stderr, "refused brdfctl health said (status %d): %s", st, out);
        }
        return ok == 20 ? 0 : 100 + ok;
}

static void test_refusal_readable(void)
{
        struct daemon_proc d;
        int r;

        if (!have_nobody())
                return;
        CHECK(daemon_start(&d, "socket_mode = 0666\n", NULL) == 0, "start");
        r = as_nobody(refused_raw, d.sock);
        CHECK(r == 0, "raw refused client read the reason 20/20 (status %d: %d read)", r, r - 100);
        r = as_nobody(refused_brdfctl, d.sock);
        if (r == NOBODY_CANNOT_RUN)
                fprintf(stderr, "skipped: brdfctl as nobody (the build tree's libraries are not reachable for nobody: "
                                "checkout under a private directory)\n");
        else
                CHECK(r == 0, "brdfctl health printed not in allow_users 20/20 (status %d: %d)", r, r - 100);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

/* ---- 12.2 ---- */

/* Reads input registers [addr, addr + n) over Modbus TCP; 0 or -1. */
static int modbus_read(unsigned port, unsigned addr, unsigned n, uint16_t *regs)
{
        struct sockaddr_in sa = { .sin_family = AF_INET, .sin_port = htons((uint16_t)port) };
        struct timeval tv = { .tv_sec = 10 };
        uint8_t q[12] = { 0, 7, 0, 0, 0, 6, 1, 0x04, (uint8_t)(addr >> 8), (uint8_t)addr, 0,
                          (uint8_t)n };
        uint8_t b[300];
        size_t got = 0, want = 9 + 2 * n;
        int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);

        sa.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        if (fd < 0)
                return -1;
        setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
        if (connect(fd, (struct sockaddr *)&sa, sizeof(sa)) < 0 || send(fd, q, 12, 0) != 12) {
                close(fd);
                return -1;
        }
        while (got < want) {
                ssize_t k = recv(fd, b + got, want - got, 0);

                if (k <= 0)
                        break;
                got += (size_t)k;
        }
        close(fd);
        if (got != want || b[7] != 0x04)
                return -1;
        for (unsigned i = 0; i < n; i++)
                regs[i] = (uint16_t)(b[9 + 2 * i] << 8 | b[10 + 2 * i]);
        return 0;
}

static uint64_t modbus_upload_bytes(unsigned port)
{
        uint16_t r[4];

        if (modbus_read(port, MODBUS_UPLOAD_REG, 4, r) < 0)
                return UINT64_MAX;
        return (uint64_t)r[0] << 48 | (uint64_t)r[1] << 32 | (uint64_t)r[2] << 16 | r[3];
}

/* Sends every position of m (all chunks but no indices, no End). */
static bool send_positions(int fd, uint64_t id, const struct tc_mesh *m)
{
        uint64_t np = 3ull * m->nv;

        if (tc_upload_begin(fd, id, m) < 0)
                return false;
        for (uint64_t o = 0; o < np; o += 65536)
                if (tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, o, m->pos + o,
                                    np - o < 65536 ? np - o : 65536) < 0)
                        return false;
        return true;
}

static void test_upload_budget(void)
{
        struct daemon_proc d;
        struct tc_mesh big, mid, small;
        char conf[512];
        unsigned port = 20000 + (unsigned)getpid() % 20000;
        uint64_t bytes_a, t0;
        int a, b, m;
        Env *s;

        /* positions of a 300x300 grid: 90601 vertices, 1087212 bytes. */
        tc_mesh_grid(&mid, 300, 0);
        /* 400x400: 160801 vertices: positions 1.93 MB (fit 2 MiB alone, not
         * beside mid's), indices 3.84 MB (do not fit). */
        tc_mesh_grid(&big, 400, 0);
        snprintf(conf, sizeof(conf),
                 "max_upload_mb = 2\nupload_budget_mb = 2\nupload_timeout_ms = 8000\n"
                 "max_chunk_elements = 65536\nmodbus_enabled = true\nmodbus_listen = 127.0.0.1:%u\n",
                 port);
        CHECK(daemon_start(&d, conf, NULL) == 0, "start");
        a = tc_connect(d.sock);
        b = tc_connect(d.sock);
        m = tc_connect(d.sock);
        CHECK(a >= 0 && b >= 0 && m >= 0 && tc_hello(a) && tc_hello(b) && tc_hello(m), "hello");

        /* One upload over max_upload_mb is refused by name. */
        CHECK(send_positions(b, 10, &big), "big positions");
        for (uint64_t o = 0; o < 3ull * big.nt; o += 65536)
                tc_upload_chunk(b, 10, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, o, big.idx + o,
                                3ull * big.nt - o < 65536 ? 3ull * big.nt - o : 65536);
        CHECK(tc_expect_error(b, 10, EC(LIMIT), "max_upload_mb"), "one upload over max_upload_mb");

        /* A holds its positions without End: counted. */
        CHECK(send_positions(a, 20, &mid), "a positions");
        t0 = tc_now_usec();
        s = stats(m);
        bytes_a = s ? s->stats_reply->upload_bytes : 0;
        CHECK(bytes_a >= 3ull * mid.nv * 4 && bytes_a < (2u << 20), "Stats upload_bytes %llu",
              (unsigned long long)bytes_a);
        CHECK(s && s->stats_reply->upload_budget_bytes == (2u << 20), "Stats upload_budget_bytes");
        frame_envelope_free(s);
        s = health(m);
        CHECK(s && strstr(s->health_reply->detail, "uploads "), "Health detail: %s",
              s ? s->health_reply->detail : "");
        frame_envelope_free(s);
        /* The register follows within a tick or two. */
        uint64_t mb = UINT64_MAX;

        for (int i = 0; i < 50 && mb != bytes_a; i++) {
                mb = modbus_upload_bytes(port);
                if (mb != bytes_a)
                        usleep(100000);
        }
        CHECK(mb == bytes_a, "Modbus upload_bytes %llu, Stats %llu", (unsigned long long)mb,
              (unsigned long long)bytes_a);

        /* B's second upload does not fit beside A's: upload_budget_mb. */
        CHECK(send_positions(b, 11, &big), "b positions");
        CHECK(tc_expect_error(b, 11, EC(LIMIT), "upload_budget_mb"), "all uploads over upload_budget_mb");

        /* A's End never comes: aborted after upload_timeout_ms, by name. */
        CHECK(tc_expect_error(a, 20, EC(TIMEOUT), "upload_timeout_ms"), "upload deadline");
        CHECK(tc_now_usec() - t0 >= 6000000, "not long before upload_timeout_ms");
        s = stats(m);
        CHECK(s && s->stats_reply->upload_bytes == 0, "upload bytes back to 0: %llu",
              s ? (unsigned long long)s->stats_reply->upload_bytes : 0ull);
        frame_envelope_free(s);
        /* The connection stays usable; a complete upload still works. */
        tc_mesh_grid(&small, 60, 0);
        s = tc_upload(a, 30, &small, 65536);
        tc_mesh_free(&small);
        CHECK(s != NULL, "upload after the timeout");
        frame_envelope_free(s);
        s = stats(m);
        CHECK(s && s->stats_reply->upload_bytes == 0, "0 after a finished upload");
        frame_envelope_free(s);
        close(a);
        close(b);
        close(m);
        tc_mesh_free(&big);
        tc_mesh_free(&mid);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

/* ---- 12.3 ---- */

static unsigned count_fds(pid_t pid)
{
        char cmd[128], line[64];
        unsigned n = 0;
        FILE *p;

        snprintf(cmd, sizeof(cmd), "ls /proc/%d/fd | wc -l", (int)pid);
        p = popen(cmd, "r");
        if (p && fgets(line, sizeof(line), p))
                n = (unsigned)strtoul(line, NULL, 10);
        if (p)
                pclose(p);
        return n;
}

/* utime + stime of pid in seconds. */
static double cpu_seconds(pid_t pid)
{
        char path[64], buf[1024], *p;
        unsigned long ut = 0, st = 0;
        FILE *f;

        snprintf(path, sizeof(path), "/proc/%d/stat", (int)pid);
        f = fopen(path, "r");
        if (!f)
                return -1;
        if (!fgets(buf, sizeof(buf), f))
                buf[0] = '\0';
        fclose(f);
        p = strrchr(buf, ')');
        if (!p || sscanf(p + 2, "%*c %*d %*d %*d %*d %*d %*u %*u %*u %*u %*u %lu %lu", &ut, &st) != 2)
                return -1;
        return (double)(ut + st) / (double)sysconf(_SC_CLK_TCK);
}

static unsigned count_lines(const char *path, const char *needle)
{
        char line[1024];
        unsigned n = 0;
        FILE *f = fopen(path, "r");

        while (f && fgets(line, sizeof(line), f))
                n += strstr(line, needle) != NULL;
        if (f)
                fclose(f);
        return n;
}

static void test_out_of_fds(void)
{
        struct daemon_proc d;
        struct rlimit rl;
        rlim_t saved;
        int probe, extra[24], n_extra = 0;
        unsigned fds;
        double cpu0, cpu1;
        uint64_t t0, t1;
        Env *h;

        CHECK(daemon_start(&d, "max_clients = 256\nidle_timeout_ms = 0\n", NULL) == 0, "start");
        probe = tc_connect(d.sock);
        CHECK(probe >= 0 && tc_hello(probe), "probe");
        /* Lower the running daemon's soft limit to what it uses plus 2:
         * the third connection below finds no descriptor. */
        fds = count_fds(d.pid);
        CHECK(prlimit(d.pid, RLIMIT_NOFILE, NULL, &rl) == 0, "prlimit get");
        saved = rl.rlim_cur;
        rl.rlim_cur = fds + 2;
        CHECK(fds > 0 && prlimit(d.pid, RLIMIT_NOFILE, &rl, NULL) == 0, "prlimit to %u: %s",
              fds + 2, strerror(errno));
        for (int i = 0; i < 24; i++) {
                int fd = tc_connect(d.sock);

                if (fd >= 0)
                        extra[n_extra++] = fd;
        }
        CHECK(n_extra >= 10, "%d connections queued", n_extra);
        usleep(500000);
        /* While it lasts: no spinning, no flood in the log, degraded. */
        cpu0 = cpu_seconds(d.pid);
        t0 = tc_now_usec();
        sleep(3);
        cpu1 = cpu_seconds(d.pid);
        t1 = tc_now_usec();
        if (under_valgrind(d.pid))
                fprintf(stderr, "under valgrind: CPU check skipped (%.2f s in %.2f s)\n",
                        cpu1 - cpu0, (double)(t1 - t0) / 1e6);
        else
                CHECK(cpu0 >= 0 && cpu1 - cpu0 < 0.4 * (double)(t1 - t0) / 1e6,
                      "daemon CPU %.2f s in %.2f s while out of descriptors", cpu1 - cpu0,
                      (double)(t1 - t0) / 1e6);
        CHECK(count_lines(d.log, "accept") <= 5, "%u log lines about accept",
              count_lines(d.log, "accept"));
        fprintf(stderr, "out of descriptors: daemon CPU %.2f s in %.2f s, %u log lines about accept\n",
                cpu1 - cpu0, (double)(t1 - t0) / 1e6, count_lines(d.log, "accept"));
        h = health(probe);
        CHECK(h && strcmp(h->health_reply->status, "degraded") == 0 &&
              strstr(h->health_reply->detail, "file descriptors"),
              "Health while out of descriptors: %s (%s)", h ? h->health_reply->status : "-",
              h ? h->health_reply->detail : "-");
        frame_envelope_free(h);
        /* Give descriptors back: every queued client is served in turn. */
        rl.rlim_cur = saved;
        CHECK(prlimit(d.pid, RLIMIT_NOFILE, &rl, NULL) == 0, "prlimit back: %s", strerror(errno));
        for (int i = 0; i < n_extra; i++) {
                CHECK(tc_hello(extra[i]), "queued client %d served after the limit rose", i);
                close(extra[i]);
        }
        h = health(probe);
        CHECK(h && strcmp(h->health_reply->status, "serving") == 0, "Health after: %s (%s)",
              h ? h->health_reply->status : "-", h ? h->health_reply->detail : "-");
        frame_envelope_free(h);
        close(probe);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

/* "serving at most N clients" from the daemon's warning, or 0. */
static unsigned clamped_to(const char *path)
{
        char line[1024];
        unsigned n = 0;
        FILE *f = fopen(path, "r");

        while (f && fgets(line, sizeof(line), f)) {
                const char *p = strstr(line, "serving at most ");

                if (p)
                        n = (unsigned)strtoul(p + 16, NULL, 10);
        }
        if (f)
                fclose(f);
        return n;
}

/* The descriptor estimate as docs/daemon.md states it ("max_clients
 * against RLIMIT_NOFILE"): 32 for the daemon, one per client and two per
 * shared image buffer, of which there are at most max_clients + workers
 * and at most shared_image_budget_mb. The most clients under `limit`. */
static unsigned nofile_fit(unsigned limit, unsigned workers, unsigned budget_mb)
{
        unsigned m = 0;

        for (;;) {
                unsigned buffers = m + 1 + workers < budget_mb ? m + 1 + workers : budget_mb;

                if (32 + (m + 1) + 2 * buffers > limit)
                        return m;
                m++;
        }
}

/* max_clients is checked against RLIMIT_NOFILE at start: under a hard
 * limit of 64 it is lowered (logged) to what fits, and enforced. At that
 * clamp every client renders a shared image at once (each holding its
 * buffer, one worker) and none hangs: all get shared images while the
 * buffer budget lasts (shared_image_budget_mb = budget_mb, each buffer
 * 1 MiB here), chunks after it, as documented. Before review28 the
 * estimate counted one descriptor per client whatever the buffers, and
 * the clamp was 32. */
static void nofile_clamp(unsigned budget_mb)
{
        char dir[] = "/tmp/brdfd-clamp-XXXXXX", sock[128], log[128], budget[64];
        int fds[40], n = 0;
        unsigned max = 0, want = nofile_fit(64, 1, budget_mb), shared = 0, done = 0;
        char scene_id[65] = "";
        struct tc_mesh mesh;
        pid_t pid;
        Env *r;

        CHECK(mkdtemp(dir) != NULL, "mkdtemp");
        snprintf(sock, sizeof(sock), "%s/brdfd.sock", dir);
        snprintf(log, sizeof(log), "%s/brdfd.log", dir);
        snprintf(budget, sizeof(budget), "shared_image_budget_mb=%u", budget_mb);
        pid = fork();
        if (pid == 0) {
                struct rlimit low = { 64, 64 };
                int lfd = open(log, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);

                if (lfd >= 0)
                        dup2(lfd, 2);
                if (setrlimit(RLIMIT_NOFILE, &low) < 0)
                        _exit(91);
                execl(tc_brdfd_path(), tc_brdfd_path(), "--config", "/dev/null", "--socket", sock,
                      "--set", "max_clients=1000", "--set", "idle_timeout_ms=0", "--set", "workers=1",
                      "--set", budget, (char *)NULL);
                _exit(127);
        }
        for (int i = 0; i < 600 && n == 0; i++) {
                int fd = tc_connect(sock);

                if (fd >= 0 && tc_hello_shared(fd, true))
                        fds[n++] = fd;
                else if (fd >= 0)
                        close(fd);
                else
                        usleep(100000);
        }
        CHECK(n == 1, "daemon up under 64 descriptors");
        max = clamped_to(log);
        CHECK(max == want, "budget %u MiB: clamped to %u clients, %u expected", budget_mb, max, want);
        while (n > 0 && n < (int)max && n < 39) {
                fds[n] = tc_connect(sock);
                if (fds[n] < 0 || !tc_hello_shared(fds[n], true))
                        break;
                n++;
        }
        CHECK(n == (int)max, "%d clients served (%u expected)", n, max);
        fds[n] = tc_connect(sock);
        CHECK(fds[n] >= 0 && tc_expect_error(fds[n], 0, EC(BUSY), "max_clients"),
              "the next one is refused: max_clients clamped");
        if (fds[n] >= 0)
                close(fds[n]);
        tc_mesh_sphere(&mesh, 500, 1.0f);
        r = n > 0 ? tc_upload(fds[0], 1, &mesh, 100000) : NULL;
        CHECK(r != NULL, "upload");
        if (r)
                snprintf(scene_id, sizeof(scene_id), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        tc_mesh_free(&mesh);
        /* every client at once: the renders queue for the one worker */
        for (int i = 0; i < n && scene_id[0]; i++) {
                struct tc_render t;

                tc_render_init(&t, scene_id, "blinn", 40, 64, 48);
                t.out.format = BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT;
                t.out.compression = "none";
                t.rr.shared_image = true;
                CHECK(tc_send_render(fds[i], 10, &t) == 0, "send render %d", i);
        }
        for (int i = 0; i < n && scene_id[0]; i++) {
                Brdfd__V1__RenderReport rep = BRDFD__V1__RENDER_REPORT__INIT;
                struct tc_image_info info;
                uint8_t *owned = NULL;
                size_t len = 0;

                if (tc_collect_image_view(fds[i], 10, &len, &rep, &info, &owned)) {
                        done++;
                        shared += info.shared;
                }
                free(owned);
        }
        CHECK(done == (unsigned)n, "budget %u MiB: %u of %d renders ended with their image", budget_mb, done, n);
        CHECK(shared == ((unsigned)n < budget_mb ? (unsigned)n : budget_mb),
              "budget %u MiB: %u shared images, the rest (%u) in chunks", budget_mb, shared, done - shared);
        for (int i = 0; i < n; i++)
                tc_close(fds[i]);
        CHECK(count_lines(log, "max_clients = 1000") == 1 && count_lines(log, "RLIMIT_NOFILE is") == 1 &&
                      count_lines(log, "two per shared image buffer") == 1,
              "clamp logged with its reason");
        kill(pid, SIGTERM);
        waitpid(pid, NULL, 0);
        if (tc_failures) {
                char cmd[200];

                snprintf(cmd, sizeof(cmd), "cat '%s' >&2", log);
                if (system(cmd) != 0)
                        fprintf(stderr, "no log\n");
        }
        unlink(log);
        unlink(sock);
        rmdir(dir);
}

static void test_nofile_clamp(void)
{
        /* Under memcheck (scripts/valgrind.sh) valgrind keeps descriptors of
         * its own below a 64-descriptor limit, so too few are left for the
         * daemon to start at all; the clamp is checked in the ASan run. */
        const char *pre = getenv("LD_PRELOAD"); /* valgrind fakes our /proc/self/exe */

        if (pre && strstr(pre, "vgpreload")) {
                fprintf(stderr, "under valgrind: clamp test skipped\n");
                return;
        }
        /* the default budget (256 MiB): buffers for every client, 10 fit */
        CHECK(nofile_fit(64, 1, 256) == 10, "estimate: %u", nofile_fit(64, 1, 256));
        nofile_clamp(256);
        /* 4 MiB: 4 buffers at most, 24 clients fit, 20 of them get chunks */
        CHECK(nofile_fit(64, 1, 4) == 24, "estimate: %u", nofile_fit(64, 1, 4));
        nofile_clamp(4);
}

/* ---- 12.12 ---- */

static void test_timeout_stopped(void)
{
        struct daemon_proc d;
        char cmd[512], out[2048];
        uint64_t t0, dt;
        size_t n;
        FILE *p;
        int st;

        CHECK(daemon_start(&d, NULL, NULL) == 0, "start");
        kill(d.pid, SIGSTOP);
        snprintf(cmd, sizeof(cmd), "'%s' --socket '%s' --timeout 2000 health 2>&1", brdfctl_path,
                 d.sock);
        t0 = tc_now_usec();
        p = popen(cmd, "r");
        n = p ? fread(out, 1, sizeof(out) - 1, p) : 0;
        out[n] = '\0';
        st = p ? pclose(p) : -1;
        dt = tc_now_usec() - t0;
        fprintf(stderr, "brdfctl --timeout 2000 health vs SIGSTOP: %.2f s\n", (double)dt / 1e6);
        /* 2 s for the Hello, plus the client's start on a loaded machine. */
        CHECK(dt < 15000000, "brdfctl --timeout 2000 health took %.1f s", (double)dt / 1e6);
        CHECK(dt >= 1900000, "returned before the timeout: %.1f s", (double)dt / 1e6);
        CHECK(WIFEXITED(st) && WEXITSTATUS(st) == 3, "exit 3 (unreachable), status %d", st);
        CHECK(strstr(out, "within 2000 ms"), "message names the timeout: %s", out);
        kill(d.pid, SIGCONT);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

/* A daemon stopped in the middle of a render: brdfctl --timeout notices
 * (a Health probe after MS of silence) instead of waiting for ever. */
static void test_timeout_render(void)
{
        struct daemon_proc d;
        char scene[256], out[256], cmd[1024], msg[2048];
        uint64_t t0, dt;
        size_t n = 0;
        FILE *f, *p;
        int st, m;

        CHECK(daemon_start(&d, "drain_grace_ms = 0\nrender_threads = 1\n", NULL) == 0, "start");
        snprintf(scene, sizeof(scene), "%s/slow.json", d.dir);
        snprintf(out, sizeof(out), "%s/slow.exr", d.dir);
        f = fopen(scene, "w");
        CHECK(f != NULL, "scene file");
        if (f) {
                fputs("{\"version\": 1,\n"
                      " \"materials\": [{\"model\": \"blinn\", \"n\": 40, \"kd\": [0.5, 0.4, 0.3], \"ks\": 0.4}],\n"
                      " \"spheres\": [{\"center\": [0, 0, 0], \"radius\": 1}],\n"
                      " \"camera\": {\"eye\": [0, 0.5, 4], \"look_at\": [0, 0, 0], \"width\": 256, \"height\": 256},\n"
                      " \"integrator\": {\"name\": \"path\", \"spp\": 4096, \"max_depth\": 8}}\n", f);
                fclose(f);
        }
        /* `timeout 60`: without the probe brdfctl would wait for ever. */
        snprintf(cmd, sizeof(cmd), "timeout -k 5 60 '%s' --socket '%s' --timeout 2000 --no-progress render '%s' --out '%s' 2>&1",
                 brdfctl_path, d.sock, scene, out);
        p = popen(cmd, "r");
        CHECK(p != NULL, "popen");
        m = tc_connect(d.sock);
        CHECK(m >= 0 && tc_hello(m), "monitor");
        /* Wait until the render runs, then stop the daemon. */
        for (int i = 0; i < 600; i++) {
                Env *s = stats(m);
                /* the scene is built and cached, and a job runs: the render */
                bool running = s && s->stats_reply->cache_scenes > 0 &&
                               s->stats_reply->active_renders > 0;

                frame_envelope_free(s);
                if (running)
                        break;
                usleep(100000);
        }
        kill(d.pid, SIGSTOP);
        t0 = tc_now_usec();
        if (p)
                n = fread(msg, 1, sizeof(msg) - 1, p);
        msg[n] = '\0';
        st = p ? pclose(p) : -1;
        dt = tc_now_usec() - t0;
        fprintf(stderr, "brdfctl --timeout 2000 render, daemon stopped mid-render: %.2f s\n",
                (double)dt / 1e6);
        CHECK(WIFEXITED(st) && WEXITSTATUS(st) == 3, "exit 3 (unreachable), status %d: %s", st, msg);
        CHECK(dt < 20000000, "render against a stopped daemon returned after %.1f s", (double)dt / 1e6);
        CHECK(strstr(msg, "Health probe"), "message says why: %s", msg);
        kill(d.pid, SIGCONT);
        close(m);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        if (argc < 3) {
                fprintf(stderr, "usage: test_conn BRDFD BRDFCTL [TEST...]\n");
                return 2;
        }
        brdfctl_path = argv[2];
        signal(SIGPIPE, SIG_IGN);
        static const struct {
                const char *name;
                void (*fn)(void);
        } tests[] = {
                { "hello", test_hello_deadline },     { "idle", test_idle_default },
                { "uid", test_per_uid_limit },        { "refusal", test_refusal_readable },
                { "upload", test_upload_budget },     { "fds", test_out_of_fds },
                { "clamp", test_nofile_clamp },       { "timeout", test_timeout_stopped },
                { "render-timeout", test_timeout_render },
        };
        for (size_t i = 0; i < sizeof(tests) / sizeof(tests[0]); i++) {
                bool run = argc == 3;

                for (int k = 3; k < argc; k++)
                        run |= strcmp(argv[k], tests[i].name) == 0;
                if (!run)
                        continue;
                fprintf(stderr, "== %s\n", tests[i].name);
                tests[i].fn();
        }
        if (tc_failures)
                fprintf(stderr, "%d check(s) failed\n", tc_failures);
        return tc_failures ? 1 : 0;
}
