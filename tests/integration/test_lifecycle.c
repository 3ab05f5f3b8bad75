/* Integration: the daemon's life cycle. SIGTERM drains (in-flight renders
 * finish within the grace period, later ones are cancelled with
 * ERROR_SHUTTING_DOWN), SIGHUP reloads the configuration (a bad file keeps
 * the old one), stale socket files are replaced but live ones and
 * non-sockets are not, and socket activation through systemd-socket-activate. */
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

static char *upload_scene(int fd)
{
        struct tc_mesh m;
        Env *r;
        char *id = NULL;

        tc_mesh_sphere(&m, 800, 1.0f);
        r = tc_upload(fd, 2, &m, 4096);
        if (r)
                id = strdup(r->upload_reply->scene_id);
        frame_envelope_free(r);
        tc_mesh_free(&m);
        return id;
}

static void heavy(struct tc_render *t, const char *id, unsigned spp)
{
        tc_render_init(t, id, "phong", 40, 128, 128);
        t->integ.name = "path";
        t->integ.spp = spp;
        t->integ.max_depth = 3;
        t->rr.no_image = true;
}

/* Waits for the render to be running (a Progress with queue_position 0). */
static bool wait_running(int fd, uint64_t id)
{
        for (;;) {
                Env *e = tc_recv(fd);
                bool running;

                if (!e)
                        return false;
                running = e->request_id == id && e->body_case == B(PROGRESS) &&
                          e->progress->queue_position == 0;
                frame_envelope_free(e);
                if (running)
                        return true;
        }
}

static void test_drain_completes(void)
{
        struct daemon_proc d;
        struct tc_render t;
        int fd, st;
        char *id;
        Env *r;

        CHECK(daemon_start(&d, "workers = 1\ndrain_grace_ms = 60000\n", NULL) == 0, "start");
        fd = tc_connect(d.sock);
        CHECK(fd >= 0 && tc_hello(fd), "hello");
        id = upload_scene(fd);
        CHECK(id, "upload");
        heavy(&t, id, 16);
        tc_send_render(fd, 10, &t);
        CHECK(wait_running(fd, 10), "running");
        kill(d.pid, SIGTERM);
        CHECK(daemon_wait_notify(&d, "STOPPING=1", 30000) == 0, "STOPPING=1 sent");
        /* Still accepting, so a monitor can tell "stopping" from "dead":
         * a new connection gets Hello and Health says "draining", while
         * work on it is refused. */
        {
                int fd2 = tc_connect(d.sock);
                Env env = BRDFD__V1__ENVELOPE__INIT, *h;
                Brdfd__V1__HealthRequest hr = BRDFD__V1__HEALTH_REQUEST__INIT;

                CHECK(fd2 >= 0 && tc_hello(fd2), "connect and hello while draining: %d", fd2);
                env.request_id = 30;
                env.body_case = B(HEALTH);
                env.health = &hr;
                tc_send(fd2, &env);
                h = tc_expect(fd2, 30, B(HEALTH_REPLY));
                CHECK(h && strcmp(h->health_reply->status, "draining") == 0,
                      "health on a new connection while draining: %s",
                      h ? h->health_reply->status : "no reply");
                frame_envelope_free(h);
                tc_send_render(fd2, 31, &t);
                CHECK(tc_expect_error(fd2, 31, EC(SHUTTING_DOWN), "shutting down"),
                      "render on a new connection while draining refused");
                if (fd2 >= 0)
                        close(fd2);
        }
        /* New work on an existing connection is refused... */
        tc_send_render(fd, 11, &t);
        CHECK(tc_expect_error(fd, 11, EC(SHUTTING_DOWN), "shutting down"), "new render refused");
        /* ...but the in-flight one completes. */
        r = tc_expect(fd, 10, B(RENDER_DONE));
        CHECK(r != NULL, "in-flight render finished during the drain");
        frame_envelope_free(r);
        close(fd);
        st = daemon_stop(&d, 0, 60000); /* it is exiting already; a second TERM is harmless */
        CHECK(st == 0, "exit status %d", st);
        CHECK(access(d.sock, F_OK) != 0, "socket file removed on exit");
        free(id);
        daemon_cleanup(&d);
}

static void test_drain_grace_expires(void)
{
        struct daemon_proc d;
        struct tc_render t;
        int fd, st, status;
        char *id;
        uint64_t t0;

        CHECK(daemon_start(&d, "workers = 1\ndrain_grace_ms = 300\n", NULL) == 0, "start");
        fd = tc_connect(d.sock);
        CHECK(fd >= 0 && tc_hello(fd), "hello");
        id = upload_scene(fd);
        heavy(&t, id, 2048);
        tc_send_render(fd, 20, &t);
        tc_send_render(fd, 21, &t); /* queued behind it */
        CHECK(wait_running(fd, 20), "running");
        t0 = tc_now_usec();
        kill(d.pid, SIGTERM);
        CHECK(tc_expect_error(fd, 20, EC(SHUTTING_DOWN), NULL), "running render cancelled after grace");
        CHECK(tc_now_usec() - t0 >= 250000, "not before the grace period");
        close(fd);
        /* Exits by itself. */
        st = 0;
        for (int i = 0; i < 6000 && st == 0; i++) {
                st = waitpid(d.pid, &status, WNOHANG);
                if (st == 0)
                        usleep(10000);
        }
        CHECK(st == d.pid && WIFEXITED(status) && WEXITSTATUS(status) == 0,
              "daemon exits 0 by itself after the drain (waitpid %d)", st);
        if (st == d.pid)
                d.pid = 0;
        free(id);
        daemon_cleanup(&d);
}

static unsigned hello_max_spp(int fd)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        unsigned v = 0;
        Env *r;

        h.protocol_version = 1;
        env.request_id = 5;
        env.body_case = B(HELLO);
        env.hello = &h;
        tc_send(fd, &env);
        r = tc_expect(fd, 5, B(HELLO_REPLY));
        if (r && r->hello_reply->limits)
                v = r->hello_reply->limits->max_spp;
        frame_envelope_free(r);
        return v;
}

static void test_reload(void)
{
        struct daemon_proc d;
        struct tc_render t;
        int fd;
        char *id;

        CHECK(daemon_start(&d, "max_spp = 64\nlog_level = info\n", NULL) == 0, "start");
        fd = tc_connect(d.sock);
        CHECK(hello_max_spp(fd) == 64, "max_spp 64");
        id = upload_scene(fd);
        daemon_write_conf(&d, "max_spp = 128\nlog_level = debug\n");
        kill(d.pid, SIGHUP);
        CHECK(daemon_wait_notify(&d, "RELOADING=1", 30000) == 0, "RELOADING=1");
        CHECK(daemon_wait_notify(&d, "READY=1", 30000) == 0, "READY=1 after reload");
        CHECK(hello_max_spp(fd) == 128, "max_spp 128 after SIGHUP on the same connection");
        /* The new limit applies to requests. */
        tc_render_init(&t, id, "phong", 10, 8, 8);
        t.integ.spp = 100;
        t.rr.no_image = true;
        tc_send_render(fd, 30, &t);
        {
                Env *r = tc_expect(fd, 30, B(RENDER_DONE));

                CHECK(r != NULL, "spp 100 allowed after reload");
                frame_envelope_free(r);
        }
        /* A broken file: the old configuration stays. */
        daemon_write_conf(&d, "max_spp = -5\n");
        kill(d.pid, SIGHUP);
        CHECK(daemon_wait_notify(&d, "READY=1", 30000) == 0, "READY=1 after failed reload");
        CHECK(hello_max_spp(fd) == 128, "max_spp still 128 after a bad reload");
        close(fd);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        {
                /* The log says why the reload failed, naming the key. */
                char cmd[300];

                snprintf(cmd, sizeof(cmd), "grep -q 'max_spp' '%s'", d.log);
                CHECK(system(cmd) == 0, "reload error names max_spp");
        }
        free(id);
        daemon_cleanup(&d);
}

static int bind_stale(const char *path)
{
        struct sockaddr_un sa = { .sun_family = AF_UNIX };
        int fd = socket(AF_UNIX, SOCK_STREAM, 0);

        snprintf(sa.sun_path, sizeof(sa.sun_path), "%.100s", path);
        if (bind(fd, (struct sockaddr *)&sa, sizeof(sa)) < 0)
                return -errno;
        close(fd); /* the file stays, nobody listens: stale */
        return 0;
}

/* Runs brdfd in the foreground expecting it to fail; returns its status. */
static int run_expect_fail(const char *sock, const char *log)
{
        pid_t pid = fork();
        int status;

        if (pid == 0) {
                int lfd = open(log, O_WRONLY | O_CREAT | O_TRUNC, 0644);

                dup2(lfd, 2);
                execl(tc_brdfd_path(), tc_brdfd_path(), "--socket", sock, "--config", "/dev/null",
                      (char *)NULL);
                _exit(127);
        }
        waitpid(pid, &status, 0);
        return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

static void test_stale_socket(void)
{
        struct daemon_proc d;
        char log[256], path[256];
        int fd;

        /* A live daemon at the path: a second one refuses to start and
         * leaves the first one serving; a regular file is never removed. */
        CHECK(daemon_start(&d, NULL, NULL) == 0, "start");
        snprintf(log, sizeof(log), "%s/second.log", d.dir);
        CHECK(run_expect_fail(d.sock, log) != 0, "second daemon on a live socket fails");
        fd = tc_connect(d.sock);
        CHECK(fd >= 0 && tc_hello(fd), "first daemon still serving");
        if (fd >= 0)
                close(fd);
        snprintf(path, sizeof(path), "%s/regular", d.dir);
        close(open(path, O_WRONLY | O_CREAT, 0644));
        CHECK(run_expect_fail(path, log) != 0, "regular file refused");
        CHECK(access(path, F_OK) == 0, "regular file kept");
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);

        /* The stale socket path itself: the daemon replaces it. */
        CHECK(daemon_start(&d, NULL, NULL) == 0, "start");
        daemon_stop(&d, 0, 60000);
        CHECK(bind_stale(d.sock) == 0, "stale");
        {
                struct stat st;

                CHECK(stat(d.sock, &st) == 0 && S_ISSOCK(st.st_mode), "stale socket present");
        }
        {
                pid_t pid = fork();

                if (pid == 0) {
                        int lfd = open(d.log, O_WRONLY | O_CREAT | O_TRUNC, 0644);
                        char nsock[300];

                        dup2(lfd, 2);
                        snprintf(nsock, sizeof(nsock), "%s/notify", d.dir);
                        setenv("NOTIFY_SOCKET", nsock, 1);
                        execl(tc_brdfd_path(), tc_brdfd_path(), "--socket", d.sock, "--config",
                              d.conf, (char *)NULL);
                        _exit(127);
                }
                d.pid = pid;
                CHECK(daemon_wait_notify(&d, "READY=1", 60000) == 0, "started over a stale socket");
                fd = tc_connect(d.sock);
                CHECK(fd >= 0 && tc_hello(fd), "serving on the replaced socket");
                if (fd >= 0)
                        close(fd);
                CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        }
        daemon_cleanup(&d);
}

static void test_socket_activation(void)
{
        struct daemon_proc d;
        char nsock[300], env[320];
        pid_t pid;
        int fd, st;

        if (access("/usr/bin/systemd-socket-activate", X_OK) != 0) {
                fprintf(stderr, "SKIP socket activation: no systemd-socket-activate\n");
                return;
        }
        /* Reuse daemon_start's directory and notify socket, then stop that
         * daemon and run one through systemd-socket-activate instead. */
        CHECK(daemon_start(&d, NULL, NULL) == 0, "start");
        daemon_stop(&d, 0, 60000);
        unlink(d.sock);
        snprintf(nsock, sizeof(nsock), "%s/notify", d.dir);
        snprintf(env, sizeof(env), "NOTIFY_SOCKET=%s", nsock);
        pid = fork();
        if (pid == 0) {
                int lfd = open(d.log, O_WRONLY | O_CREAT | O_TRUNC, 0644);

                dup2(lfd, 2);
                /* --socket names a path the daemon must NOT bind: the
                 * activated socket wins. */
                execl("/usr/bin/systemd-socket-activate", "systemd-socket-activate", "-l", d.sock,
                      "-E", env, "-E", "ASAN_OPTIONS", "-E", "UBSAN_OPTIONS", "-E", "LSAN_OPTIONS",
                      tc_brdfd_path(), "--config", d.conf, "--socket", "/nonexistent/dir/x.sock",
                      (char *)NULL);
                _exit(127);
        }
        d.pid = pid;
        /* systemd-socket-activate listens at once and starts brdfd on the
         * first connection: connect (it queues in the backlog), then talk. */
        for (int i = 0; i < 500; i++) {
                struct stat sst;

                if (stat(d.sock, &sst) == 0)
                        break;
                usleep(10000);
        }
        fd = tc_connect(d.sock);
        CHECK(fd >= 0, "connect to the activation socket: %s", strerror(-fd));
        CHECK(fd >= 0 && tc_hello(fd), "hello through the activated daemon");
        CHECK(daemon_wait_notify(&d, "READY=1", 60000) == 0, "READY=1 from the activated daemon");
        if (fd >= 0)
                close(fd);
        {
                char cmd[300];

                snprintf(cmd, sizeof(cmd), "grep -q 'passed by systemd' '%s'", d.log);
                CHECK(system(cmd) == 0, "daemon used the inherited socket");
        }
        st = daemon_stop(&d, 0, 60000);
        CHECK(st == 0, "activated daemon exits 0 on SIGTERM: %d", st);
        daemon_cleanup(&d);
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        test_drain_completes();
        test_drain_grace_expires();
        test_reload();
        test_stale_socket();
        test_socket_activation();
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
