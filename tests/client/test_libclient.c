/* libbrdfclient against a real brdfd (started here on a private socket,
 * with max_chunk_elements = 1024 so every array travels in many chunks):
 * connect errors, capabilities, upload (scene id checked against SHA-256 of
 * the canonical geometry of PROTOCOL.md, computed here with Nettle), render
 * with progress, cancel from the callback and from another thread, daemon
 * errors as codes + messages naming the field.
 *
 * usage: test_libclient BRDFD */
#include <errno.h>
#include <math.h>
#include <nettle/sha2.h>
#include <pthread.h>
#include <signal.h>
#include <spawn.h>
#include <stdint.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>

#include "brdfclient.h"
#include "testutil.h"

extern char **environ;

/* A UV sphere of (rings x segments) quads split into triangles. */
static void make_sphere(struct brdfc_mesh *m, uint32_t rings, uint32_t segs)
{
        uint32_t nv = (rings + 1) * (segs + 1), nt = 2 * rings * segs, t = 0;

        m->positions = malloc(sizeof(float) * 3 * nv);
        m->normals = malloc(sizeof(float) * 3 * nv);
        m->indices = malloc(sizeof(uint32_t) * 3 * nt);
        m->n_vertices = nv;
        m->n_triangles = nt;
        m->material = 0;
        for (uint32_t r = 0; r <= rings; r++)
                for (uint32_t s = 0; s <= segs; s++) {
                        double th = M_PI * r / rings, ph = 2 * M_PI * s / segs;
                        float *p = m->positions + 3 * (r * (segs + 1) + s), *n = m->normals + 3 * (r * (segs + 1) + s);

                        n[0] = (float)(sin(th) * cos(ph));
                        n[1] = (float)cos(th);
                        n[2] = (float)(sin(th) * sin(ph));
                        memcpy(p, n, sizeof(float) * 3);
                }
        for (uint32_t r = 0; r < rings; r++)
                for (uint32_t s = 0; s < segs; s++) {
                        uint32_t a = r * (segs + 1) + s, b = a + segs + 1;
                        uint32_t q[6] = { a, a + 1, b, a + 1, b + 1, b };

                        memcpy(m->indices + 3 * t, q, sizeof(q));
                        t += 2;
                }
}

static void u32(struct sha256_ctx *h, uint32_t v)
{
        uint8_t b[4] = { (uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24) };

        sha256_update(h, 4, b);
}

/* PROTOCOL.md "Scene id", little-endian (this test runs on x86). */
static void scene_id(const struct brdfc_scene *s, char out[65])
{
        static const char magic[] = "brdfd-scene-v1";
        struct sha256_ctx h;
        uint8_t d[SHA256_DIGEST_SIZE];

        sha256_init(&h);
        sha256_update(&h, sizeof(magic), (const uint8_t *)magic); /* with the NUL */
        u32(&h, s->n_meshes);
        u32(&h, s->n_spheres);
        for (uint32_t i = 0; i < s->n_meshes; i++) {
                const struct brdfc_mesh *m = &s->meshes[i];

                u32(&h, m->n_vertices);
                u32(&h, m->n_triangles);
                u32(&h, m->normals != NULL);
                u32(&h, m->material);
                sha256_update(&h, 12 * (size_t)m->n_vertices, (const uint8_t *)m->positions);
                if (m->normals)
                        sha256_update(&h, 12 * (size_t)m->n_vertices, (const uint8_t *)m->normals);
                sha256_update(&h, 12 * (size_t)m->n_triangles, (const uint8_t *)m->indices);
        }
        for (uint32_t i = 0; i < s->n_spheres; i++) {
                const struct brdfc_sphere *sp = &s->spheres[i];

                sha256_update(&h, 24, (const uint8_t *)sp->center);
                sha256_update(&h, 8, (const uint8_t *)&sp->radius);
                u32(&h, sp->material);
        }
        sha256_digest(&h, sizeof(d), d);
        for (int i = 0; i < 32; i++)
                sprintf(out + 2 * i, "%02x", d[i]);
}

struct prog {
        int calls;
        double last;
        int monotonic;
        int cancel_at; /* cancel when calls reaches this (0: never) */
};

static int on_progress(double f, uint32_t done, uint32_t total, uint32_t queue, void *ud)
{
        struct prog *p = ud;

        (void)done;
        (void)total;
        if (queue == 0) {
                if (f < p->last)
                        p->monotonic = 0;
                p->last = f;
        }
        p->calls++;
        return p->cancel_at && p->calls >= p->cancel_at;
}

static void view_for(struct brdfc_view *v, struct brdfc_material *mat, uint32_t w, uint32_t h, uint32_t spp)
{
        brdfc_view_defaults(v);
        brdfc_material_defaults(mat);
        v->materials = mat;
        v->n_materials = 1;
        v->camera.width = w;
        v->camera.height = h;
        v->spp = spp;
}

struct canceller {
        struct brdfc_conn *c;
        int delay_ms;
};

static void *cancel_later(void *ud)
{
        struct canceller *k = ud;
        struct timespec ts = { k->delay_ms / 1000, (k->delay_ms % 1000) * 1000000L };

        nanosleep(&ts, NULL);
        brdfc_request_cancel(k->c);
        return NULL;
}

/* extra: one more "--set KEY=VALUE" (NULL: none). */
static pid_t start_daemon(const char *brdfd, const char *sock, const char *extra)
{
        char conf[300];
        pid_t pid;

        snprintf(conf, sizeof(conf), "%s/empty.conf", test_dir);
        write_tmp("empty.conf", "# defaults\n", 0);
        char *argv[] = { (char *)brdfd, "--config", conf, "--socket", (char *)sock, "--log-level", "warning",
                         "--set", "max_chunk_elements=1024", "--set", "workers=1",
                         "--set", (char *)(extra ? extra : "workers=1"), NULL };
        if (posix_spawn(&pid, brdfd, NULL, NULL, argv, environ) != 0) {
                perror("posix_spawn");
                exit(1);
        }
        for (int i = 0; i < 600; i++) { /* up to 60 s: wait for the socket */
                struct stat st;
                struct timespec ts = { 0, 100000000L };

                if (stat(sock, &st) == 0)
                        return pid;
                if (waitpid(pid, NULL, WNOHANG) == pid) {
                        fprintf(stderr, "brdfd exited early\n");
                        exit(1);
                }
                nanosleep(&ts, NULL);
        }
        fprintf(stderr, "brdfd did not create %s\n", sock);
        kill(pid, SIGKILL);
        exit(1);
}

static void test_connect_errors(void)
{
        struct brdfc_error err = { 0 };
        struct brdfc_conn *c = NULL;
        char path[300];

        snprintf(path, sizeof(path), "%s/absent.sock", test_dir);
        CHECK(brdfc_connect(path, "t", &c, &err) == -ENOENT && c == NULL, "connect to a missing socket: %s", err.msg);
        CHECK(err.code == -ENOENT, "err.code %d", err.code);
        CHECK_MSG(err.msg, path);
        char longp[200];
        memset(longp, 'x', sizeof(longp) - 1);
        longp[sizeof(longp) - 1] = '\0';
        CHECK(brdfc_connect(longp, "t", &c, &err) == -ENAMETOOLONG, "long path: %s", err.msg);
}

/* Protocol v1.1 lights through the library: the new fields reach the
 * daemon (no_shadows shows in the ray count: with shadows every sample
 * that hits the sphere sends a shadow ray towards the environment;
 * without, the camera's rays are all), a zero-initialized new field means
 * shadows on, and the daemon's range checks come back naming the light. */
static void test_lights(struct brdfc_conn *c, const char *scene_id)
{
        struct brdfc_light env = { .type = BRDFC_LIGHT_ENVIRONMENT, .intensity = { 1, 1, 1 } };
        struct brdfc_light spot = { .type = BRDFC_LIGHT_SPOT, .position = { 0, 0, 5 }, .direction = { 0, 0, -1 },
                                    .intensity = { 20, 20, 20 }, .spot_inner_deg = 10, .spot_outer_deg = 20 };
        struct brdfc_light rect = { .type = BRDFC_LIGHT_RECT, .position = { -1, 2, -1 }, .rect_u = { 2, 0, 0 },
                                    .rect_v = { 0, 0, 2 }, .intensity = { 1, 1, 1 } };
        struct brdfc_material mat;
        struct brdfc_view v;
        struct brdfc_result res;
        uint64_t rays_shadowed = 0, samples = 0;
        int r;

        view_for(&v, &mat, 48, 32, 1);
        v.lights = &env;
        v.n_lights = 1;
        r = brdfc_render(c, scene_id, &v, NULL, NULL, &res);
        CHECK(r == 0, "environment light: %s", brdfc_last_error(c)->msg);
        if (r == 0) {
                rays_shadowed = res.report.rays;
                samples = res.report.samples;
                CHECK(rays_shadowed > samples, "environment with shadows: rays %llu, samples %llu",
                      (unsigned long long)rays_shadowed, (unsigned long long)samples);
                brdfc_result_free(&res);
        }
        env.no_shadows = 1;
        r = brdfc_render(c, scene_id, &v, NULL, NULL, &res);
        CHECK(r == 0, "environment light, no shadows: %s", brdfc_last_error(c)->msg);
        if (r == 0) {
                CHECK(res.report.rays == samples && res.report.samples == samples,
                      "no_shadows: rays %llu, samples %llu (camera rays only: %llu)",
                      (unsigned long long)res.report.rays, (unsigned long long)res.report.samples,
                      (unsigned long long)samples);
                brdfc_result_free(&res);
        }
        v.lights = &spot;
        r = brdfc_render(c, scene_id, &v, NULL, NULL, &res);
        CHECK(r == 0, "spot light: %s", brdfc_last_error(c)->msg);
        if (r == 0)
                brdfc_result_free(&res);
        v.lights = &rect;
        r = brdfc_render(c, scene_id, &v, NULL, NULL, &res);
        CHECK(r == 0, "rect light: %s", brdfc_last_error(c)->msg);
        if (r == 0)
                brdfc_result_free(&res);
        /* The library passes values on; the daemon judges them. */
        spot.spot_inner_deg = 30;
        v.lights = &spot;
        r = brdfc_render(c, scene_id, &v, NULL, NULL, &res);
        CHECK(r == -EINVAL, "spot inner > outer: %d %s", r, brdfc_last_error(c)->msg);
        CHECK_MSG(brdfc_last_error(c)->msg, "lights[0]");
        CHECK_MSG(brdfc_last_error(c)->msg, "spot_");
        rect.rect_v[0] = 4, rect.rect_v[2] = 0; /* parallel to u */
        v.lights = &rect;
        r = brdfc_render(c, scene_id, &v, NULL, NULL, &res);
        CHECK(r == -EINVAL, "zero-area rect: %d %s", r, brdfc_last_error(c)->msg);
        CHECK_MSG(brdfc_last_error(c)->msg, "rect_v: parallel to u");
        env.type = (enum brdfc_light_type)99;
        v.lights = &env;
        r = brdfc_render(c, scene_id, &v, NULL, NULL, &res);
        CHECK(r == -EINVAL, "unknown light type: %d %s", r, brdfc_last_error(c)->msg);
        CHECK_MSG(brdfc_last_error(c)->msg, "lights[0].kind");
}

/* The header attribute brdfd.render_seconds is the one thing two renders
 * of one request differ in: zeroed before files are compared. */
static void mask_render_seconds(uint8_t *p, size_t n)
{
        static const char name[] = "brdfd.render_seconds";
        uint8_t *a = memmem(p, n, name, sizeof(name));
        size_t off;

        if (!a)
                return;
        off = (size_t)(a - p) + sizeof(name) + sizeof("double") + 4;
        if (off + 8 <= n)
                memset(p + off, 0, 8);
}

/* v1.4 shared images through libbrdfclient: off by default (chunks), on
 * after brdfc_set_shared_images, the same file either way, and the
 * result still the caller's to free. */
static void test_shared_images(struct brdfc_conn *c, const char *scene_id)
{
        struct brdfc_material mat;
        struct brdfc_view v;
        struct brdfc_result a = { 0 }, b = { 0 }, d = { 0 };
        int r;

        view_for(&v, &mat, 160, 120, 1);
        v.pixel_float = 1;
        snprintf(v.compression, sizeof(v.compression), "none");
        r = brdfc_render(c, scene_id, &v, NULL, NULL, &a);
        CHECK(r == 0, "inline render: %s", brdfc_last_error(c)->msg);
        r = brdfc_set_shared_images(c, 1);
        CHECK(r == 1, "brdfc_set_shared_images: %d (%s)", r, brdfc_last_error(c)->msg);
        CHECK(brdfc_render(c, scene_id, &v, NULL, NULL, &b) == 0, "shared render: %s", brdfc_last_error(c)->msg);
        CHECK(brdfc_render(c, scene_id, &v, NULL, NULL, &d) == 0, "second shared render: %s",
              brdfc_last_error(c)->msg);
        CHECK(a.exr && b.exr && d.exr && a.exr_size == b.exr_size && b.exr_size == d.exr_size,
              "sizes %zu, %zu, %zu", a.exr_size, b.exr_size, d.exr_size);
        if (a.exr && b.exr && d.exr && a.exr_size == b.exr_size && b.exr_size == d.exr_size) {
                mask_render_seconds(a.exr, a.exr_size);
                mask_render_seconds(b.exr, b.exr_size);
                mask_render_seconds(d.exr, d.exr_size);
                CHECK(memcmp(a.exr, b.exr, a.exr_size) == 0 && memcmp(a.exr, d.exr, a.exr_size) == 0,
                      "shared images = inline image");
        }
        CHECK(b.report.image_bytes == b.exr_size, "report image_bytes %llu", (unsigned long long)b.report.image_bytes);
        brdfc_result_free(&a);
        brdfc_result_free(&b);
        brdfc_result_free(&d);
        CHECK(brdfc_set_shared_images(c, 0) == 0, "off again");
        CHECK(brdfc_render(c, scene_id, &v, NULL, NULL, &a) == 0 && a.exr_size > 0, "inline again: %s",
              brdfc_last_error(c)->msg);
        brdfc_result_free(&a);
}

static void test_session(struct brdfc_conn *c)
{
        const struct brdfc_caps *caps = brdfc_capabilities(c);
        struct brdfc_mesh mesh = { 0 }; /* zeroed: origin (v1.3) unset */
        struct brdfc_sphere sph = { .center = { 2.5, 0, 0 }, .radius = 0.5, .material = 0 };
        struct brdfc_scene scene = { .meshes = &mesh, .n_meshes = 1, .spheres = &sph, .n_spheres = 1 };
        struct brdfc_upload_info up, up2;
        struct brdfc_health h;
        struct brdfc_material mat;
        struct brdfc_view v;
        struct brdfc_result res;
        struct prog p = { .monotonic = 1 };
        char want[65];
        int r;

        CHECK(caps->protocol_version == 1 && caps->n_models == 6, "caps: protocol %u, %u models", caps->protocol_version,
              caps->n_models);
        CHECK(caps->limits.max_chunk_elements == 1024, "max_chunk_elements %u", caps->limits.max_chunk_elements);
        CHECK(brdfc_health(c, &h) == 0 && strcmp(h.status, "serving") == 0, "health %s", h.status);

        /* 40 x 60 quads: 2501 vertices, 7503 floats per array: 8 chunks. */
        make_sphere(&mesh, 40, 60);
        scene_id(&scene, want);
        r = brdfc_upload(c, &scene, &up);
        CHECK(r == 0, "upload: %s", brdfc_last_error(c)->msg);
        CHECK(strcmp(up.scene_id, want) == 0, "scene id %s, SHA-256 of the canonical geometry is %s", up.scene_id, want);
        /* The 2 x 60 pole triangles have zero area; the daemon counts what
         * it keeps. */
        CHECK(up.triangles == mesh.n_triangles - 2 * 60, "triangles %llu of %u", (unsigned long long)up.triangles,
              mesh.n_triangles);
        CHECK(!up.skipped_transfer, "first upload claims it sent nothing");
        char lib_id[65];
        brdfc_scene_id(&scene, lib_id);
        CHECK(strcmp(lib_id, want) == 0, "brdfc_scene_id %s, expected %s", lib_id, want);
        /* Again: the daemon knows the id, so no array travels. */
        CHECK(brdfc_upload(c, &scene, &up2) == 0 && up2.already_present && strcmp(up2.scene_id, want) == 0,
              "second upload not deduplicated");
        CHECK(up2.skipped_transfer, "second upload sent the geometry again");
        CHECK(brdfc_health(c, &h) == 0, "connection unusable after a skipped upload: %s", brdfc_last_error(c)->msg);

        view_for(&v, &mat, 96, 64, 2);
        r = brdfc_render(c, up.scene_id, &v, on_progress, &p, &res);
        CHECK(r == 0, "render: %s", brdfc_last_error(c)->msg);
        if (r == 0) {
                static const uint8_t exr_magic[4] = { 0x76, 0x2f, 0x31, 0x01 };

                CHECK(res.exr_size > 4 && memcmp(res.exr, exr_magic, 4) == 0, "not an OpenEXR file");
                CHECK(res.width == 96 && res.height == 64, "%ux%u", res.width, res.height);
                CHECK(res.report.image_bytes == res.exr_size, "report image_bytes %llu, got %zu",
                      (unsigned long long)res.report.image_bytes, res.exr_size);
                CHECK(p.monotonic, "progress went backwards");
                brdfc_result_free(&res);
        }

        /* Cancel from the progress callback: -ECANCELED, connection usable. */
        view_for(&v, &mat, 1024, 1024, 64);
        struct prog pc = { .monotonic = 1, .cancel_at = 1 };
        r = brdfc_render(c, up.scene_id, &v, on_progress, &pc, &res);
        CHECK(r == -ECANCELED, "cancel from callback: %d %s", r, brdfc_last_error(c)->msg);
        CHECK(brdfc_health(c, &h) == 0, "connection unusable after cancel: %s", brdfc_last_error(c)->msg);

        /* Cancel from another thread. */
        struct canceller k = { .c = c, .delay_ms = 300 };
        pthread_t th;
        pthread_create(&th, NULL, cancel_later, &k);
        r = brdfc_render(c, up.scene_id, &v, NULL, NULL, &res);
        pthread_join(th, NULL);
        CHECK(r == -ECANCELED, "cancel from a thread: %d %s", r, brdfc_last_error(c)->msg);

        /* Daemon errors: codes, the daemon's code, and the field named. */
        r = brdfc_render(c, "0000000000000000000000000000000000000000000000000000000000000000", &v, NULL, NULL, &res);
        CHECK(r == -ESRCH, "unknown scene: %d %s", r, brdfc_last_error(c)->msg);
        CHECK(brdfc_last_error(c)->daemon_code == 8, "daemon code %d, expected ERROR_NOT_FOUND",
              brdfc_last_error(c)->daemon_code);
        view_for(&v, &mat, 96, 64, 1);
        v.camera.fov_deg = 200;
        r = brdfc_render(c, up.scene_id, &v, NULL, NULL, &res);
        CHECK(r == -EINVAL, "fov 200: %d %s", r, brdfc_last_error(c)->msg);
        CHECK_MSG(brdfc_last_error(c)->msg, "fov");
        view_for(&v, &mat, caps->limits.max_width + 1, 64, 1);
        r = brdfc_render(c, up.scene_id, &v, NULL, NULL, &res);
        CHECK(r == -E2BIG || r == -EINVAL, "width over max: %d %s", r, brdfc_last_error(c)->msg);
        CHECK_MSG(brdfc_last_error(c)->msg, "width");

        /* The library does not validate geometry: the daemon does. */
        mesh.indices[5] = mesh.n_vertices + 7;
        r = brdfc_upload(c, &scene, &up2);
        CHECK(r == -EINVAL, "index out of range uploaded: %d %s", r, brdfc_last_error(c)->msg);
        CHECK(brdfc_health(c, &h) == 0, "connection unusable after a rejected upload: %s", brdfc_last_error(c)->msg);
        test_lights(c, up.scene_id);
        test_shared_images(c, up.scene_id);
        free(mesh.positions);
        free(mesh.normals);
        free(mesh.indices);
}

/* A daemon that closed the connection after an error (here the idle
 * timeout) has left the reason in our receive buffer: the next call fails
 * to send (EPIPE) but reports the daemon's reason (issue 12.8). */
static void test_reason_after_close(const char *brdfd)
{
        struct brdfc_error err = { 0 };
        struct brdfc_conn *c = NULL;
        struct brdfc_health h;
        char sock[300];
        pid_t pid;
        int r;

        snprintf(sock, sizeof(sock), "%s/idle.sock", test_dir);
        pid = start_daemon(brdfd, sock, "idle_timeout_ms=500");
        CHECK(brdfc_connect(sock, "test_libclient", &c, &err) == 0, "connect: %s", err.msg);
        if (c) {
                /* idle 0.5 s, then up to 2 s of lingering: closed by 5 s */
                sleep(5);
                r = brdfc_health(c, &h);
                CHECK(r == -ETIME && brdfc_last_error(c)->daemon_code != 0,
                      "health on a connection closed for idleness: %d %s", r, brdfc_last_error(c)->msg);
                CHECK_MSG(brdfc_last_error(c)->msg, "idle_timeout_ms");
                brdfc_close(c);
        }
        kill(pid, SIGTERM);
        waitpid(pid, NULL, 0);
}

int main(int argc, char **argv)
{
        struct brdfc_error err = { 0 };
        struct brdfc_conn *c = NULL;
        char sock[300];
        pid_t pid;

        if (argc < 2) {
                fprintf(stderr, "usage: %s BRDFD\n", argv[0]);
                return 2;
        }
        test_dir_init();
        test_connect_errors();
        snprintf(sock, sizeof(sock), "%s/brdfd.sock", test_dir);
        test_reason_after_close(argv[1]);
        pid = start_daemon(argv[1], sock, NULL);
        CHECK(brdfc_connect(sock, "test_libclient", &c, &err) == 0, "connect: %s", err.msg);
        if (c) {
                test_session(c);
                brdfc_close(c);
        }
        kill(pid, SIGTERM);
        waitpid(pid, NULL, 0);
        test_dir_cleanup();
        if (test_failures)
                fprintf(stderr, "%d check(s) failed\n", test_failures);
        return test_failures ? 1 : 0;
}
