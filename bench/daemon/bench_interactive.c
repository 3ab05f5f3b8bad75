/* Interactive viewer benchmark (issue 14.5): progressive frames and
 * supersede through the real daemon. Prints figures, asserts nothing.
 *
 * The cached femur (client/demo/femur.off, uploaded once), 512x512,
 * direct integrator, 1 spp, one point light with shadows, blinn n = 64:
 *
 *   1. camera change -> first displayable frame: N renders from an idle
 *      daemon, each at a new camera (progressive, no_image, supersede);
 *      p50/p99 of the time from sending the request to the first
 *      PreviewFrame, and to the full-resolution (final) one. Once with the
 *      default first pass at 1/4 size, once without it (first_pass_scale 1),
 *      alternated.
 *   2. dragging: an orbit of 60 camera positions, each sent (supersede) as
 *      soon as a frame of the previous position has arrived; frames per
 *      second = 60 / elapsed. Two ways: the next position on the first
 *      frame (the 1/4 pass), and on the full-resolution frame.
 *
 * Usage: brdfd-bench-interactive PATH/TO/brdfd FEMUR.off [--reps N] [--size S]
 * Build without sanitizers (buildtype=release). */
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tclient.h"

#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

static int cmp_u64(const void *a, const void *b)
{
        uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;

        return x < y ? -1 : x > y;
}

static int cmp_double(const void *a, const void *b)
{
        double x = *(const double *)a, y = *(const double *)b;

        return x < y ? -1 : x > y;
}

static double pct(uint64_t *v, size_t n, double p)
{
        size_t i;

        qsort(v, n, sizeof(*v), cmp_u64);
        i = (size_t)ceil(p * (double)n);
        i = i ? i - 1 : 0;
        return (double)v[i > n - 1 ? n - 1 : i] / 1000.0;
}

static int load_off(const char *path, struct tc_mesh *m)
{
        FILE *f = fopen(path, "r");
        char magic[8];
        unsigned nv, nf, ne;

        memset(m, 0, sizeof(*m));
        if (!f)
                return -errno;
        if (fscanf(f, "%7s %u %u %u", magic, &nv, &nf, &ne) != 4 || strcmp(magic, "OFF") != 0) {
                fclose(f);
                return -EINVAL;
        }
        m->pos = malloc(3 * sizeof(float) * nv);
        m->idx = malloc(3 * sizeof(uint32_t) * nf);
        m->nv = nv;
        m->nt = nf;
        for (unsigned i = 0; i < 3 * nv; i++)
                if (fscanf(f, "%f", &m->pos[i]) != 1)
                        goto bad;
        for (unsigned i = 0; i < nf; i++) {
                unsigned k;

                if (fscanf(f, "%u %u %u %u", &k, &m->idx[3 * i], &m->idx[3 * i + 1], &m->idx[3 * i + 2]) != 4 ||
                    k != 3)
                        goto bad;
        }
        fclose(f);
        return 0;
bad:
        fclose(f);
        return -EINVAL;
}

struct view {
        struct tc_render t;
        Brdfd__V1__Progressive p;
        double center[3], radius;
        unsigned size;
};

static void view_init(struct view *v, const char *scene_id, const struct tc_mesh *m, unsigned size)
{
        double lo[3] = { 1e30, 1e30, 1e30 }, hi[3] = { -1e30, -1e30, -1e30 };

        for (uint32_t i = 0; i < m->nv; i++)
                for (int k = 0; k < 3; k++) {
                        lo[k] = fmin(lo[k], m->pos[3 * i + k]);
                        hi[k] = fmax(hi[k], m->pos[3 * i + k]);
                }
        v->radius = 0;
        for (int k = 0; k < 3; k++) {
                v->center[k] = 0.5 * (lo[k] + hi[k]);
                v->radius = fmax(v->radius, 0.5 * (hi[k] - lo[k]));
        }
        v->size = size;
        tc_render_init(&v->t, scene_id, "blinn", 64, size, size);
        v->t.cam.fov_deg = 40;
        v->t.at.x = v->center[0];
        v->t.at.y = v->center[1];
        v->t.at.z = v->center[2];
        v->t.up.x = 0;
        v->t.up.y = 0;
        v->t.up.z = 1;
        v->t.rr.no_image = true;
        v->t.rr.supersede = true;
        brdfd__v1__progressive__init(&v->p);
        v->p.format = "png";
        v->t.rr.progressive = &v->p;
}

/* Camera on a circle around the femur's long (z) axis, light at the eye. */
static void view_orbit(struct view *v, double deg)
{
        double a = deg * M_PI / 180.0, d = 3.2 * v->radius;

        v->t.eye.x = v->center[0] + d * cos(a);
        v->t.eye.y = v->center[1] + d * sin(a);
        v->t.eye.z = v->center[2] + 0.3 * d;
        v->t.lpos = v->t.eye;
        v->t.inten.r = v->t.inten.g = v->t.inten.b = d * d * 1.5;
}

/* Receives until a PreviewFrame of id (final only if want_final); RenderDone
 * or Error of id also end it (returns false). Frames of other ids (the
 * superseded renders) are read and dropped, as a viewer does. */
static uint64_t last_render_usec; /* PreviewFrame.render_usec of the frame wait_frame returned */

static bool wait_frame(int fd, uint64_t id, bool want_final, bool *ret_final, unsigned *ret_w)
{
        for (;;) {
                Env *e = tc_recv(fd);
                bool hit = false, end = false;

                if (!e)
                        return false;
                if (e->request_id == id) {
                        if (e->body_case == B(PREVIEW) && (!want_final || e->preview->final)) {
                                hit = true;
                                *ret_final = e->preview->final;
                                *ret_w = e->preview->width;
                                last_render_usec = e->preview->render_usec;
                        } else if (e->body_case == B(RENDER_DONE) || e->body_case == B(ERROR)) {
                                end = true;
                                if (e->body_case == B(ERROR))
                                        fprintf(stderr, "request %llu: %s\n", (unsigned long long)id,
                                                e->error->message);
                        }
                }
                frame_envelope_free(e);
                if (hit)
                        return true;
                if (end)
                        return false;
        }
}

/* Reads until RenderDone/Error of id. */
static void drain(int fd, uint64_t id)
{
        for (;;) {
                Env *e = tc_recv(fd);
                bool end = !e || (e->request_id == id &&
                                  (e->body_case == B(RENDER_DONE) || e->body_case == B(ERROR)));

                frame_envelope_free(e);
                if (end)
                        return;
        }
}

static uint64_t next_id = 100;

static void bench_first_frame(int fd, struct view *v, unsigned reps)
{
        uint64_t *first[2], *full[2], *pass1[2], *passf[2];
        unsigned scales[2] = { 4, 1 };

        for (int s = 0; s < 2; s++) {
                first[s] = calloc(reps, sizeof(uint64_t));
                full[s] = calloc(reps, sizeof(uint64_t));
                pass1[s] = calloc(reps, sizeof(uint64_t));
                passf[s] = calloc(reps, sizeof(uint64_t));
        }
        for (unsigned i = 0; i < 2 * reps + 10; i++) {
                int s = (int)(i % 2);
                uint64_t id = next_id++, t0;
                bool fin = false;
                unsigned w = 0;

                view_orbit(v, 7.0 * i);
                v->p.first_pass_scale = scales[s];
                t0 = tc_now_usec();
                tc_send_render(fd, id, &v->t);
                if (!wait_frame(fd, id, false, &fin, &w))
                        continue;
                if (i >= 10) {
                        first[s][(i - 10) / 2] = tc_now_usec() - t0;
                        pass1[s][(i - 10) / 2] = last_render_usec;
                }
                if (!fin && !wait_frame(fd, id, true, &fin, &w))
                        continue;
                if (i >= 10) {
                        full[s][(i - 10) / 2] = tc_now_usec() - t0;
                        passf[s][(i - 10) / 2] = last_render_usec;
                }
                drain(fd, id);
        }
        for (int s = 0; s < 2; s++) {
                printf("camera change -> first frame, first_pass_scale %u (%s): p50 %.2f ms, p99 %.2f ms; "
                       "-> full-resolution frame: p50 %.2f ms, p99 %.2f ms (%u renders)\n",
                       scales[s], scales[s] > 1 ? "a 1/4-size pass, then full" : "full size at once",
                       pct(first[s], reps, 0.5), pct(first[s], reps, 0.99), pct(full[s], reps, 0.5),
                       pct(full[s], reps, 0.99), reps);
                printf("    of which rendering (PreviewFrame.render_usec, before the PNG): first frame p50 %.2f ms, "
                       "full-resolution p50 %.2f ms\n",
                       pct(pass1[s], reps, 0.5), pct(passf[s], reps, 0.5));
                free(first[s]);
                free(full[s]);
                free(pass1[s]);
                free(passf[s]);
        }
}

/* 60 positions; the next one is sent as soon as a frame of the current
 * one arrived (any frame, or only the full-resolution one). */
static void bench_drag(int fd, struct view *v, bool want_full, unsigned rounds)
{
        double fps[16];
        unsigned full_frames_total = 0;

        v->p.first_pass_scale = 0;
        for (unsigned r = 0; r < rounds && r < 16; r++) {
                uint64_t t0 = tc_now_usec(), last = 0;
                unsigned full_frames = 0;

                for (unsigned i = 0; i < 60; i++) {
                        uint64_t id = next_id++;
                        bool fin = false;
                        unsigned w = 0;

                        view_orbit(v, 6.0 * i);
                        tc_send_render(fd, id, &v->t);
                        if (wait_frame(fd, id, want_full, &fin, &w) && w == v->size)
                                full_frames++;
                        last = id;
                }
                fps[r] = 60.0 / ((double)(tc_now_usec() - t0) * 1e-6);
                full_frames_total += full_frames;
                drain(fd, last);
        }
        qsort(fps, rounds, sizeof(double), cmp_double);
        {
                double sum = 0, mn = 1e30, mx = 0;

                for (unsigned r = 0; r < rounds; r++) {
                        sum += fps[r];
                        mn = fmin(mn, fps[r]);
                        mx = fmax(mx, fps[r]);
                }
                printf("dragging, 60 positions, next on the %s frame: %.1f frames/s (mean of %u orbits, min %.1f, max %.1f); "
                       "full-resolution frames among them: %.0f%%\n",
                       want_full ? "full-resolution" : "first", sum / rounds, rounds, mn, mx,
                       100.0 * full_frames_total / (60.0 * rounds));
        }
}

int main(int argc, char **argv)
{
        unsigned reps = 100, size = 512, rounds = 5;
        struct daemon_proc d;
        struct tc_mesh m;
        struct view v;
        char conf[512];
        Env *r;
        int fd;

        if (argc < 3) {
                fprintf(stderr, "usage: %s PATH/TO/brdfd FEMUR.off [--reps N] [--size S] [--rounds R]\n", argv[0]);
                return 2;
        }
        for (int i = 3; i + 1 < argc; i += 2) {
                if (!strcmp(argv[i], "--reps"))
                        reps = (unsigned)atoi(argv[i + 1]);
                else if (!strcmp(argv[i], "--size"))
                        size = (unsigned)atoi(argv[i + 1]);
                else if (!strcmp(argv[i], "--rounds"))
                        rounds = (unsigned)atoi(argv[i + 1]);
        }
        if (reps < 1 || size < 16 || rounds < 1 || rounds > 16) {
                fprintf(stderr, "bad --reps/--size/--rounds\n");
                return 2;
        }
        if (load_off(argv[2], &m) < 0) {
                fprintf(stderr, "%s: not a triangle OFF file\n", argv[2]);
                return 1;
        }
        tc_init(2, argv);
        snprintf(conf, sizeof(conf), "log_level = warning\nmax_queue_per_client = 64\nmax_queue = 256\n");
        if (daemon_start(&d, conf, NULL) < 0) {
                daemon_cleanup(&d);
                return 1;
        }
        fd = tc_connect(d.sock);
        if (fd < 0 || !tc_hello(fd) || !(r = tc_upload(fd, 2, &m, 262144))) {
                fprintf(stderr, "upload failed\n");
                daemon_stop(&d, 0, 10000);
                daemon_cleanup(&d);
                return 1;
        }
        view_init(&v, r->upload_reply->scene_id, &m, size);
        printf("femur (%u triangles, cached), %ux%u, direct, 1 spp, 1 point light with shadows, blinn n 64; "
               "daemon defaults (workers 2, render_threads = all CPUs: %ld)\n",
               m.nt, size, size, sysconf(_SC_NPROCESSORS_ONLN));
        bench_first_frame(fd, &v, reps);
        bench_drag(fd, &v, false, rounds);
        bench_drag(fd, &v, true, rounds);
        frame_envelope_free(r);
        close(fd);
        daemon_stop(&d, 0, 20000);
        daemon_cleanup(&d);
        tc_mesh_free(&m);
        return 0;
}
