/* Load (issue 8): LOAD_CLIENTS (default 32) clients, each on its own
 * connection and thread through libbrdfclient, render concurrently for
 * LOAD_SECONDS (default 60) through one daemon.
 *
 * Asserted:
 *   - zero failures (every upload and render succeeds, every image is a
 *     complete OpenEXR file: magic number and the size the header said);
 *   - the daemon's peak RSS (VmHWM of /proc/PID/status) stays under the
 *     memory the configuration allows: the resident size at READY, plus the
 *     scene cache budget, plus per connection one maximal frame in and the
 *     output queue it may hold, plus per worker its image and encode
 *     buffers, plus ASan's quarantine when the daemon carries ASan;
 *   - fairness: every client completes renders; the slowest client's
 *     median latency is within 4x of the fastest one's, and the fewest
 *     renders within 1/4 of the most (the daemon serves round-robin).
 * Printed: clients, renders, failures, peak RSS and its budget, p50/p99
 * per client and their spread. Loops are bounded in time and count. */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "brdfclient.h"

/* libbrdfclient carries its own copy of the framing library, so this test
 * does not link tests/integration's tclient (two copies of the protobuf
 * descriptors are an ODR violation under ASan): it starts the daemon and
 * builds its mesh itself. */
static int tc_failures;

#define CHECK(cond, ...)                                                                   \
        do {                                                                               \
                if (!(cond)) {                                                             \
                        tc_failures++;                                                     \
                        fprintf(stderr, "%s:%d: CHECK(%s) failed: ", __FILE__, __LINE__, #cond); \
                        fprintf(stderr, __VA_ARGS__);                                      \
                        fputc('\n', stderr);                                               \
                }                                                                          \
        } while (0)

static uint64_t tc_now_usec(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

struct daemon_proc {
        pid_t pid;
        char dir[64], sock[128], conf[128], log[128];
};

/* Starts brdfd in a fresh directory; ready when a client can say Hello
 * (polled every 50 ms, at most 90 s: ASan on two loaded cores). */
static int daemon_start(struct daemon_proc *d, const char *brdfd, const char *conf_text)
{
        struct brdfc_error err;
        struct brdfc_conn *c;
        FILE *f;

        memset(d, 0, sizeof(*d));
        snprintf(d->dir, sizeof(d->dir), "/tmp/brdfd-load-XXXXXX");
        if (!mkdtemp(d->dir))
                return -errno;
        snprintf(d->sock, sizeof(d->sock), "%s/brdfd.sock", d->dir);
        snprintf(d->conf, sizeof(d->conf), "%s/brdfd.conf", d->dir);
        snprintf(d->log, sizeof(d->log), "%s/brdfd.log", d->dir);
        f = fopen(d->conf, "w");
        if (!f || fputs(conf_text, f) < 0 || fclose(f) != 0)
                return -EIO;
        d->pid = fork();
        if (d->pid < 0)
                return -errno;
        if (d->pid == 0) {
                int lfd = open(d->log, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);

                if (lfd >= 0)
                        dup2(lfd, 2);
                unsetenv("NOTIFY_SOCKET");
                unsetenv("LISTEN_FDS");
                execl(brdfd, brdfd, "--socket", d->sock, "--config", d->conf, (char *)NULL);
                _exit(127);
        }
        for (int i = 0; i < 1800; i++) {
                int status;

                if (brdfc_connect(d->sock, "load-probe", &c, &err) == 0) {
                        brdfc_close(c);
                        return 0;
                }
                if (waitpid(d->pid, &status, WNOHANG) == d->pid) {
                        d->pid = 0;
                        return -ECHILD;
                }
                usleep(50000);
        }
        return -ETIMEDOUT;
}

/* SIGTERM, then the exit status (polled, at most timeout_ms; SIGKILL after). */
static int daemon_stop(struct daemon_proc *d, int timeout_ms)
{
        uint64_t end = tc_now_usec() + (uint64_t)timeout_ms * 1000u;
        int status;

        if (d->pid <= 0)
                return -ECHILD;
        kill(d->pid, SIGTERM);
        while (tc_now_usec() < end) {
                if (waitpid(d->pid, &status, WNOHANG) == d->pid) {
                        d->pid = 0;
                        return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
                }
                usleep(20000);
        }
        kill(d->pid, SIGKILL);
        waitpid(d->pid, &status, 0);
        d->pid = 0;
        return -ETIMEDOUT;
}

static void daemon_cleanup(struct daemon_proc *d)
{
        char line[512];
        FILE *f;

        if (d->pid > 0)
                daemon_stop(d, 10000);
        if (tc_failures && (f = fopen(d->log, "r"))) {
                while (fgets(line, sizeof(line), f))
                        fputs(line, stderr);
                fclose(f);
        }
        unlink(d->log);
        unlink(d->conf);
        unlink(d->sock);
        rmdir(d->dir);
}

#define MAX_CLIENTS 128
#define MAX_RENDERS_PER_CLIENT 20000
#define IMG_W 64
#define IMG_H 48

/* The configuration the budget is computed from. */
#define CONF_WORKERS 2
#define CONF_CACHE_MB 64
#define CONF_MAX_FRAME (1u << 20)
#define CONF_MAX_OUTPUT (2u << 20)

static const char conf[] = "workers = 2\n"
                           "render_threads = 1\n"
                           "max_clients = 160\n"
                           "max_clients_per_uid = 160\n" /* every client is our uid */
                           "max_queue = 256\n"
                           "max_queue_per_client = 4\n"
                           "cache_budget_mb = 64\n"
                           "max_frame_bytes = 1048576\n"
                           "image_chunk_bytes = 262144\n"
                           "max_output_bytes = 2097152\n"
                           "max_chunk_elements = 200000\n";

static struct daemon_proc D;
static char scene_id[BRDFC_SCENE_ID_MAX];
static struct brdfc_mesh mesh;
static uint64_t deadline_usec;
static atomic_int failures;
static atomic_bool stop_sampler;

struct client {
        pthread_t th;
        int index;
        uint64_t *lat; /* usec per render */
        unsigned n;
        int fails;
        char first_error[BRDFC_MSG_MAX];
};

static void client_fail(struct client *c, const char *what, const struct brdfc_error *e)
{
        if (!c->fails)
                snprintf(c->first_error, sizeof(c->first_error), "%.32s: %.200s", what,
                         e ? e->msg : "?");
        c->fails++;
        atomic_fetch_add(&failures, 1);
}

static bool exr_complete(const struct brdfc_result *r)
{
        static const unsigned char magic[4] = { 0x76, 0x2f, 0x31, 0x01 };

        return r->exr && r->exr_size > 4 && memcmp(r->exr, magic, 4) == 0 && r->width == IMG_W &&
               r->height == IMG_H;
}

static void *client_main(void *arg)
{
        struct client *c = arg;
        struct brdfc_scene sc = { .meshes = &mesh, .n_meshes = 1 };
        struct brdfc_material mat;
        struct brdfc_light light = { .type = BRDFC_LIGHT_POINT,
                                     .position = { 2, 3, 4 },
                                     .intensity = { 20, 20, 20 } };
        struct brdfc_upload_info up;
        struct brdfc_error err = { 0 };
        struct brdfc_view v;
        struct brdfc_conn *conn;
        char name[32];

        snprintf(name, sizeof(name), "load-%d", c->index);
        if (brdfc_connect(D.sock, name, &conn, &err) < 0) {
                client_fail(c, "connect", &err);
                return NULL;
        }
        brdfc_set_timeout(conn, 120000);
        /* Every client uploads the same geometry: stored once. */
        if (brdfc_upload(conn, &sc, &up) < 0 || strcmp(up.scene_id, scene_id) != 0) {
                client_fail(c, "upload", brdfc_last_error(conn));
                brdfc_close(conn);
                return NULL;
        }
        brdfc_view_defaults(&v);
        brdfc_material_defaults(&mat);
        snprintf(mat.model, sizeof(mat.model), "%s", c->index % 2 ? "blinn" : "phong");
        v.materials = &mat;
        v.n_materials = 1;
        v.lights = &light;
        v.n_lights = 1;
        v.camera.width = IMG_W;
        v.camera.height = IMG_H;
        v.camera.eye[2] = 3;
        v.spp = 2;
        while (tc_now_usec() < deadline_usec && c->n < MAX_RENDERS_PER_CLIENT) {
                struct brdfc_result res = { 0 };
                uint64_t t0 = tc_now_usec();

                v.seed = (uint64_t)c->index << 32 | c->n;
                if (brdfc_render(conn, scene_id, &v, NULL, NULL, &res) < 0) {
                        client_fail(c, "render", brdfc_last_error(conn));
                        if (c->fails > 3)
                                break;
                        continue;
                }
                c->lat[c->n++] = tc_now_usec() - t0;
                if (!exr_complete(&res))
                        client_fail(c, "incomplete image", NULL);
                brdfc_result_free(&res);
        }
        brdfc_close(conn);
        return NULL;
}

/* A field of /proc/PID/status in kB (VmRSS, VmHWM), 0 when unreadable. */
static unsigned long proc_kb(pid_t pid, const char *key)
{
        char path[64], line[256];
        unsigned long v = 0;
        size_t kl = strlen(key);
        FILE *f;

        snprintf(path, sizeof(path), "/proc/%d/status", (int)pid);
        f = fopen(path, "r");
        if (!f)
                return 0;
        while (fgets(line, sizeof(line), f))
                if (strncmp(line, key, kl) == 0 && line[kl] == ':')
                        v = strtoul(line + kl + 1, NULL, 10);
        fclose(f);
        return v;
}

static bool has_asan(pid_t pid)
{
        char path[64], line[512];
        bool found = false;
        FILE *f;

        snprintf(path, sizeof(path), "/proc/%d/maps", (int)pid);
        f = fopen(path, "r");
        if (!f)
                return false;
        while (!found && fgets(line, sizeof(line), f))
                found = strstr(line, "libasan") != NULL;
        fclose(f);
        return found;
}

static unsigned long peak_rss_kb;

static void *sampler_main(void *arg)
{
        /* VmHWM is the kernel's own peak; sampling VmRSS too shows the
         * curve in the log when the test fails. */
        while (!atomic_load(&stop_sampler)) {
                unsigned long rss = proc_kb(D.pid, "VmRSS");

                if (rss > peak_rss_kb)
                        peak_rss_kb = rss;
                usleep(100000);
        }
        return NULL;
}

static int cmp_u64(const void *a, const void *b)
{
        uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;

        return x < y ? -1 : x > y;
}

static uint64_t pct(const uint64_t *sorted, unsigned n, double p)
{
        unsigned i;

        if (n == 0)
                return 0;
        i = (unsigned)(p * (n - 1) + 0.5);
        return sorted[i < n ? i : n - 1];
}

/* A UV sphere of radius 1: (rings + 1) x (segs + 1) vertices,
 * 2 x rings x segs triangles (1920 here), with unit normals. */
static int make_mesh(void)
{
        const unsigned rings = 24, segs = 40, nv = (rings + 1) * (segs + 1);
        unsigned t = 0;

        mesh.positions = malloc(3 * nv * sizeof(float));
        mesh.normals = malloc(3 * nv * sizeof(float));
        mesh.indices = malloc(6 * rings * segs * sizeof(uint32_t));
        if (!mesh.positions || !mesh.normals || !mesh.indices)
                return -ENOMEM;
        for (unsigned i = 0; i <= rings; i++)
                for (unsigned j = 0; j <= segs; j++) {
                        double th = M_PI * i / rings, ph = 2 * M_PI * j / segs;
                        float *p = mesh.positions + 3 * (i * (segs + 1) + j);
                        float *n = mesh.normals + 3 * (i * (segs + 1) + j);

                        n[0] = p[0] = (float)(sin(th) * cos(ph));
                        n[1] = p[1] = (float)cos(th);
                        n[2] = p[2] = (float)(sin(th) * sin(ph));
                }
        for (unsigned i = 0; i < rings; i++)
                for (unsigned j = 0; j < segs; j++) {
                        uint32_t a = i * (segs + 1) + j, b = a + segs + 1;
                        uint32_t *q = mesh.indices + 6 * t++;

                        q[0] = a, q[1] = b, q[2] = a + 1;
                        q[3] = a + 1, q[4] = b, q[5] = b + 1;
                }
        mesh.n_vertices = nv;
        mesh.n_triangles = 2 * rings * segs;
        mesh.material = 0;
        return 0;
}

int main(int argc, char **argv)
{
        const char *s_env = getenv("LOAD_SECONDS"), *c_env = getenv("LOAD_CLIENTS");
        unsigned seconds = s_env ? (unsigned)atoi(s_env) : 60;
        int nclients = c_env ? atoi(c_env) : 32;
        static struct client clients[MAX_CLIENTS];
        struct brdfc_scene sc = { .meshes = &mesh, .n_meshes = 1 };
        struct brdfc_upload_info up;
        struct brdfc_error err = { 0 };
        struct brdfc_conn *conn;
        unsigned long ready_kb, hwm_kb, budget_kb, min_n = ~0ul, max_n = 0, total = 0;
        uint64_t min_p50 = UINT64_MAX, max_p50 = 0, t0;
        pthread_t sampler;
        bool asan;

        if (argc < 2) {
                fprintf(stderr, "usage: %s BRDFD\n", argv[0]);
                return 2;
        }
        signal(SIGPIPE, SIG_IGN);
        if (seconds < 1 || seconds > 3600 || nclients < 1 || nclients > MAX_CLIENTS) {
                fprintf(stderr, "LOAD_SECONDS 1..3600, LOAD_CLIENTS 1..%d\n", MAX_CLIENTS);
                return 2;
        }
        if (daemon_start(&D, argv[1], conf) < 0 || make_mesh() < 0) {
                fprintf(stderr, "daemon did not start\n");
                daemon_cleanup(&D);
                return 1;
        }
        if (brdfc_connect(D.sock, "load-main", &conn, &err) < 0 ||
            brdfc_upload(conn, &sc, &up) < 0) {
                fprintf(stderr, "setup upload failed: %s\n", err.msg);
                daemon_cleanup(&D);
                return 1;
        }
        snprintf(scene_id, sizeof(scene_id), "%s", up.scene_id);
        ready_kb = proc_kb(D.pid, "VmHWM");
        asan = has_asan(D.pid);

        pthread_create(&sampler, NULL, sampler_main, NULL);
        t0 = tc_now_usec();
        deadline_usec = t0 + (uint64_t)seconds * 1000000u;
        for (int i = 0; i < nclients; i++) {
                clients[i].index = i;
                clients[i].lat = calloc(MAX_RENDERS_PER_CLIENT, sizeof(uint64_t));
                if (!clients[i].lat || pthread_create(&clients[i].th, NULL, client_main, &clients[i]))
                        return 1;
        }
        for (int i = 0; i < nclients; i++)
                pthread_join(clients[i].th, NULL);
        atomic_store(&stop_sampler, true);
        pthread_join(sampler, NULL);
        hwm_kb = proc_kb(D.pid, "VmHWM");

        /* What the configuration allows the daemon to hold at once. */
        {
                unsigned long image = (unsigned long)IMG_W * IMG_H * 4 * 4 * 4; /* layers, floats, copies */
                unsigned long per_conn = CONF_MAX_FRAME + 64 * 1024 + CONF_MAX_OUTPUT;
                unsigned long asan_q = asan ? 256ul << 20 : 0; /* quarantine_size_mb default */

                budget_kb = ready_kb + (((unsigned long)CONF_CACHE_MB << 20) +
                                        (unsigned long)nclients * per_conn +
                                        CONF_WORKERS * image + asan_q) / 1024;
                fprintf(stderr,
                        "budget: ready %lu kB + cache %u MiB + %d x %lu kB per connection + %d x %lu kB per worker%s = %lu kB\n",
                        ready_kb, CONF_CACHE_MB, nclients, per_conn / 1024, CONF_WORKERS, image / 1024,
                        asan ? " + ASan quarantine 256 MiB" : "", budget_kb);
        }
        for (int i = 0; i < nclients; i++) {
                struct client *c = &clients[i];
                uint64_t p50, p99;

                qsort(c->lat, c->n, sizeof(uint64_t), cmp_u64);
                p50 = pct(c->lat, c->n, 0.50);
                p99 = pct(c->lat, c->n, 0.99);
                fprintf(stderr, "client %2d: %4u renders, p50 %7.1f ms, p99 %7.1f ms, %d failures%s%s\n", i,
                        c->n, p50 / 1e3, p99 / 1e3, c->fails, c->fails ? ": " : "", c->first_error);
                total += c->n;
                min_n = c->n < min_n ? c->n : min_n;
                max_n = c->n > max_n ? c->n : max_n;
                if (c->n) {
                        min_p50 = p50 < min_p50 ? p50 : min_p50;
                        max_p50 = p50 > max_p50 ? p50 : max_p50;
                }
        }
        fprintf(stderr,
                "load: %d clients, %u s, %lu renders (%.1f/s), %d failures, renders per client %lu..%lu, "
                "p50 spread %.2fx (%.1f..%.1f ms), peak RSS %lu kB (VmHWM; sampled VmRSS %lu kB), "
                "budget %lu kB, RSS at ready %lu kB\n",
                nclients, seconds, total, total / ((tc_now_usec() - t0) / 1e6), atomic_load(&failures),
                min_n, max_n, min_p50 ? (double)max_p50 / (double)min_p50 : 0.0, min_p50 / 1e3,
                max_p50 / 1e3, hwm_kb, peak_rss_kb, budget_kb, ready_kb);

        CHECK(atomic_load(&failures) == 0, "%d failures", atomic_load(&failures));
        CHECK(min_n >= 1, "a client completed no render");
        CHECK(hwm_kb > 0 && hwm_kb <= budget_kb, "peak RSS %lu kB over the budget %lu kB", hwm_kb,
              budget_kb);
        CHECK(min_p50 > 0 && max_p50 <= 4 * min_p50, "median latency spread %.2fx > 4x",
              min_p50 ? (double)max_p50 / (double)min_p50 : 0.0);
        CHECK(4 * min_n >= max_n, "renders per client %lu..%lu: unfair", min_n, max_n);
        {
                struct brdfc_stats st;

                CHECK(brdfc_stats(conn, &st) == 0 && st.renders_done >= total,
                      "daemon counted %llu renders, clients %lu",
                      (unsigned long long)st.renders_done, total);
        }
        brdfc_close(conn);
        CHECK(daemon_stop(&D, 60000) == 0, "daemon exit status");
        daemon_cleanup(&D);
        for (int i = 0; i < nclients; i++)
                free(clients[i].lat);
        free(mesh.positions);
        free(mesh.normals);
        free(mesh.indices);
        fprintf(stderr, "%s: %d failures\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
