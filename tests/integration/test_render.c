/* Integration: uploads, renders, compare, cancel, disconnects, limits and
 * invalid scenes against the real daemon. Expectations are independent of
 * the daemon: scene ids are checked with sha256sum over the canonical
 * bytes of PROTOCOL.md, images with exrheader. The daemon runs under the
 * sanitizers in CI; its clean exit (status 0 after SIGTERM) includes
 * LeakSanitizer's verdict, so "everything it held is freed" is checked. */
#include <errno.h>
#include <math.h>
#include <poll.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

static struct daemon_proc D;

/* ---- helpers ---- */

static void put32(FILE *f, uint32_t v)
{
        uint8_t b[4] = { (uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24) };

        fwrite(b, 1, 4, f);
}

/* The scene id by PROTOCOL.md's canonical form, hashed by sha256sum. */
static void expected_id(const struct tc_mesh *m, char out[65])
{
        char path[256], cmd[300];
        FILE *f, *p;

        snprintf(path, sizeof(path), "%s/canon.bin", D.dir);
        f = fopen(path, "wb");
        fwrite("brdfd-scene-v1", 1, 15, f); /* with the NUL */
        put32(f, 1);
        put32(f, 0);
        put32(f, m->nv);
        put32(f, m->nt);
        put32(f, 0);
        put32(f, 0);
        for (uint32_t i = 0; i < 3 * m->nv; i++) {
                uint32_t v;

                memcpy(&v, &m->pos[i], 4);
                put32(f, v);
        }
        for (uint32_t i = 0; i < 3 * m->nt; i++)
                put32(f, m->idx[i]);
        fclose(f);
        snprintf(cmd, sizeof(cmd), "sha256sum '%s'", path);
        p = popen(cmd, "r");
        out[0] = '\0';
        if (p) {
                if (fscanf(p, "%64s", out) != 1)
                        out[0] = '\0';
                pclose(p);
        }
}

static int connect_hello(void)
{
        int fd = tc_connect(D.sock);

        CHECK(fd >= 0, "connect: %s", strerror(-fd));
        CHECK(fd < 0 || tc_hello(fd), "hello");
        return fd;
}

static Env *request(int fd, uint64_t id, int body, void *msg, int reply)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = body;
        env.hello = msg;
        tc_send(fd, &env);
        return tc_expect(fd, id, reply);
}

static Brdfd__V1__StatsReply *stats(int fd, Env **keep)
{
        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;

        *keep = request(fd, 900, B(STATS), &st, B(STATS_REPLY));
        return *keep ? (*keep)->stats_reply : NULL;
}

/* Waits (bounded) until the daemon reports no active render: after a
 * disconnect the cancellation is asynchronous. */
static bool wait_idle(int fd)
{
        for (int i = 0; i < 600; i++) {
                Env *k;
                Brdfd__V1__StatsReply *s = stats(fd, &k);
                bool idle = s && s->active_renders == 0 && s->queue_depth == 0;

                frame_envelope_free(k);
                if (idle)
                        return true;
                usleep(50000);
        }
        return false;
}

static bool exrheader_ok(const uint8_t *img, size_t len, unsigned w, unsigned h, const char *chan)
{
        char path[256], cmd[320], line[512], want[64];
        bool win = false, ch = false;
        FILE *f, *p;

        snprintf(path, sizeof(path), "%s/out.exr", D.dir);
        f = fopen(path, "wb");
        fwrite(img, 1, len, f);
        fclose(f);
        snprintf(cmd, sizeof(cmd), "exrheader '%s' 2>&1", path);
        snprintf(want, sizeof(want), "(0 0) - (%u %u)", w - 1, h - 1);
        p = popen(cmd, "r");
        if (!p)
                return false;
        while (fgets(line, sizeof(line), p)) {
                if (strstr(line, want))
                        win = true;
                if (strstr(line, chan))
                        ch = true;
        }
        return pclose(p) == 0 && win && ch;
}

/* ---- tests ---- */

static char scene_id[65];
static struct tc_mesh mesh;

static void test_upload(void)
{
        int fd = connect_hello(), fd2;
        char want[65];
        Env *r;

        tc_mesh_sphere(&mesh, 2000, 1.0f);
        expected_id(&mesh, want);
        /* Small chunks: many frames per array. */
        r = tc_upload(fd, 10, &mesh, 300);
        CHECK(r != NULL, "upload");
        if (!r)
                return;
        snprintf(scene_id, sizeof(scene_id), "%s", r->upload_reply->scene_id);
        CHECK(strlen(want) == 64 && strcmp(scene_id, want) == 0, "scene id %s, sha256sum %s",
              scene_id, want);
        CHECK(!r->upload_reply->already_present, "first upload is new");
        {
                /* The poles of the UV sphere have zero-area triangles, which
                 * the scene drops: count them here independently. */
                uint32_t degenerate = 0;

                for (uint32_t i = 0; i < mesh.nt; i++) {
                        const float *p0 = &mesh.pos[3 * mesh.idx[3 * i]];
                        const float *p1 = &mesh.pos[3 * mesh.idx[3 * i + 1]];
                        const float *p2 = &mesh.pos[3 * mesh.idx[3 * i + 2]];

                        double u[3], v[3], c[3];

                        for (int k = 0; k < 3; k++)
                                u[k] = (double)p1[k] - p0[k], v[k] = (double)p2[k] - p0[k];
                        c[0] = u[1] * v[2] - u[2] * v[1];
                        c[1] = u[2] * v[0] - u[0] * v[2];
                        c[2] = u[0] * v[1] - u[1] * v[0];
                        /* Real triangles here have area > 1e-4. */
                        degenerate += sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]) < 1e-9;
                }
                CHECK(r->upload_reply->triangles == mesh.nt - degenerate,
                      "triangles %llu, uploaded %u, degenerate %u",
                      (unsigned long long)r->upload_reply->triangles, mesh.nt, degenerate);
        }
        CHECK(r->upload_reply->bytes > 0, "bytes");
        frame_envelope_free(r);

        /* Same geometry from another client, other chunking: stored once. */
        fd2 = connect_hello();
        r = tc_upload(fd2, 11, &mesh, 4096);
        CHECK(r && r->upload_reply->already_present && strcmp(r->upload_reply->scene_id, scene_id) == 0,
              "dedup");
        frame_envelope_free(r);
        {
                Env *k;
                Brdfd__V1__StatsReply *s = stats(fd2, &k);

                CHECK(s && s->cache_scenes == 1, "one scene cached: %u", s ? s->cache_scenes : 0);
                frame_envelope_free(k);
        }
        /* expected_scene_id: answered right after Begin, chunks ignored. */
        {
                Env env = BRDFD__V1__ENVELOPE__INIT;
                Brdfd__V1__UploadSceneBegin b = BRDFD__V1__UPLOAD_SCENE_BEGIN__INIT;
                Brdfd__V1__MeshHeader h = BRDFD__V1__MESH_HEADER__INIT, *hp = &h;
                Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;
                Brdfd__V1__HealthRequest hr = BRDFD__V1__HEALTH_REQUEST__INIT;

                h.vertex_count = mesh.nv;
                h.triangle_count = mesh.nt;
                b.n_meshes = 1;
                b.meshes = &hp;
                b.expected_scene_id = scene_id;
                env.request_id = 12;
                env.body_case = B(UPLOAD_BEGIN);
                env.upload_begin = &b;
                tc_send(fd2, &env);
                r = tc_expect(fd2, 12, B(UPLOAD_REPLY));
                CHECK(r && r->upload_reply->already_present, "expected_scene_id hit");
                frame_envelope_free(r);
                tc_upload_chunk(fd2, 12, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, mesh.pos, 30);
                env.body_case = B(UPLOAD_END);
                env.upload_end = &end;
                tc_send(fd2, &env);
                /* Nothing for the skipped chunk/end: the next reply is Health. */
                r = request(fd2, 13, B(HEALTH), &hr, B(HEALTH_REPLY));
                CHECK(r != NULL, "health after skipped upload");
                frame_envelope_free(r);
        }
        close(fd2);
        close(fd);
}

static void test_render_models(void)
{
        static const char *const models[] = { "phong", "phong-modified", "blinn", "blinn-modified",
                                              "blinn-ndf", "blinn-heightfield" };
        uint8_t *imgs[6] = { 0 };
        size_t lens[6] = { 0 };
        int fd = connect_hello();

        for (int i = 0; i < 6; i++) {
                struct tc_render t;
                unsigned progress = 0;

                tc_render_init(&t, scene_id, models[i], 40, 64, 48);
                tc_send_render(fd, 100 + i, &t);
                imgs[i] = tc_collect_image(fd, 100 + i, &lens[i], &progress);
                CHECK(imgs[i] != NULL, "render %s", models[i]);
                CHECK(progress >= 1, "progress messages for %s: %u", models[i], progress);
        }
        if (imgs[0])
                CHECK(exrheader_ok(imgs[0], lens[0], 64, 48, "R, 32-bit floating-point"),
                      "exrheader reads the image: 64x48 float R");
        /* The render settings travel in the header (issue 4). */
        if (imgs[2])
                CHECK(exrheader_ok(imgs[2], lens[2], 64, 48, "brdfd.model (type string): \"blinn\""),
                      "exrheader shows the model attribute brdfd.model = blinn");
        for (int i = 1; i < 6; i++)
                if (imgs[0] && imgs[i])
                        CHECK(lens[i] != lens[0] || memcmp(imgs[i], imgs[0], lens[0]) != 0,
                              "%s differs from phong", models[i]);
        for (int i = 0; i < 6; i++)
                free(imgs[i]);
        {
                Env *k;
                Brdfd__V1__StatsReply *s = stats(fd, &k);

                CHECK(s && s->renders_done >= 6, "renders_done %llu",
                      s ? (unsigned long long)s->renders_done : 0ull);
                frame_envelope_free(k);
        }
        /* Half floats with layers and zip compression. */
        {
                struct tc_render t;
                char *layers[] = { "normal", "depth" };
                uint8_t *img;
                size_t len;

                tc_render_init(&t, scene_id, "blinn", 100, 32, 32);
                t.out.format = BRDFD__V1__PIXEL_FORMAT__PIXEL_HALF;
                t.out.compression = "zip";
                t.out.layers = layers;
                t.out.n_layers = 2;
                tc_send_render(fd, 120, &t);
                img = tc_collect_image(fd, 120, &len, NULL);
                CHECK(img && exrheader_ok(img, len, 32, 32, "16-bit floating-point"), "half + layers");
                free(img);
        }
        /* Several renders pipelined on one connection, answered by id. */
        {
                struct tc_render t[4];
                int ok = 0;

                for (int i = 0; i < 4; i++) {
                        tc_render_init(&t[i], scene_id, "phong", 10 + i, 16, 16);
                        t[i].rr.no_image = true;
                        tc_send_render(fd, 130 + i, &t[i]);
                }
                for (int i = 0; i < 4; i++) {
                        Env *r = tc_expect(fd, 130 + i, B(RENDER_DONE));

                        ok += r && r->render_done->report && r->render_done->report->image_bytes > 0;
                        frame_envelope_free(r);
                }
                CHECK(ok == 4, "pipelined no_image renders: %d", ok);
        }
        close(fd);
}

/* Many clients at once rendering the one cached scene, each with its own
 * lighting model, all pipelined before any reply is read. */
static void test_many_clients_render(void)
{
        static const char *const models[] = { "phong", "phong-modified", "blinn", "blinn-modified",
                                              "blinn-ndf", "blinn-heightfield" };
        enum { N = 12 };
        struct tc_render t[N];
        int fds[N], ok = 0;

        for (int i = 0; i < N; i++) {
                fds[i] = connect_hello();
                tc_render_init(&t[i], scene_id, models[i % 6], 8 + 4 * i, 24, 24);
                tc_send_render(fds[i], 1000 + i, &t[i]);
        }
        for (int i = 0; i < N; i++) {
                size_t len = 0;
                uint8_t *img = tc_collect_image(fds[i], 1000 + i, &len, NULL);

                ok += img != NULL && len > 0;
                free(img);
                close(fds[i]);
        }
        CHECK(ok == N, "%d of %d concurrent clients got their image", ok, N);
}

static void test_compare(void)
{
        Brdfd__V1__CompareRequest cmp = BRDFD__V1__COMPARE_REQUEST__INIT;
        Brdfd__V1__Shading a = BRDFD__V1__SHADING__INIT, b = BRDFD__V1__SHADING__INIT;
        struct tc_render t;
        int fd = connect_hello();
        Env *r;

        tc_render_init(&t, scene_id, "phong", 40, 48, 48);
        a.evaluator = "exact";
        a.normalization = "analytic";
        b.evaluator = "cs16";
        b.normalization = "exact";
        cmp.render = &t.rr;
        cmp.a = &a;
        cmp.b = &b;
        r = request(fd, 200, B(COMPARE), &cmp, B(COMPARE_REPLY));
        CHECK(r != NULL, "compare");
        if (r) {
                Brdfd__V1__CompareReply *c = r->compare_reply;

                CHECK(c->rmse > 0 && isfinite(c->rmse), "rmse %g", c->rmse);
                CHECK(c->max_abs >= c->rmse, "max_abs %g >= rmse %g", c->max_abs, c->rmse);
                CHECK(c->psnr_db > 10 && c->psnr_db < 999, "psnr %g", c->psnr_db);
                CHECK(c->usec_a > 0 && c->usec_b > 0, "times");
        }
        frame_envelope_free(r);
        /* Same settings twice: identical images. */
        cmp.b = &a;
        r = request(fd, 201, B(COMPARE), &cmp, B(COMPARE_REPLY));
        CHECK(r && r->compare_reply->rmse == 0 && r->compare_reply->psnr_db == 999,
              "identical compare: rmse %g psnr %g", r ? r->compare_reply->rmse : -1,
              r ? r->compare_reply->psnr_db : -1);
        frame_envelope_free(r);
        b.evaluator = "nope";
        cmp.b = &b;
        tc_send(fd, &(Env){ .base = { .descriptor = &brdfd__v1__envelope__descriptor },
                            .request_id = 202, .body_case = B(COMPARE), .compare = &cmp });
        CHECK(tc_expect_error(fd, 202, EC(INVALID_ARGUMENT), "compare.b.evaluator"), "bad evaluator");
        close(fd);
}

static void test_inline_and_drop(void)
{
        Brdfd__V1__DropScene ds = BRDFD__V1__DROP_SCENE__INIT;
        struct tc_mesh g;
        struct tc_render t;
        uint8_t *img;
        size_t len;
        int fd = connect_hello();
        Env *r;

        tc_mesh_grid(&g, 4, 0);
        tc_render_init(&t, NULL, "blinn-modified", 50, 32, 32);
        tc_render_inline(&t, &g);
        tc_send_render(fd, 300, &t);
        img = tc_collect_image(fd, 300, &len, NULL);
        CHECK(img != NULL, "inline scene render");
        free(img);
        /* Inline with an index out of range. */
        g.idx[5] = 999;
        tc_send_render(fd, 301, &t);
        CHECK(tc_expect_error(fd, 301, EC(INVALID_ARGUMENT), "indices[5]"), "inline bad index");
        tc_mesh_free(&g);

        /* Upload a second scene, drop it, render it: not found. */
        tc_mesh_grid(&g, 3, 0.5f);
        r = tc_upload(fd, 302, &g, 1000);
        CHECK(r != NULL, "upload grid");
        if (r) {
                char id[65];

                snprintf(id, sizeof(id), "%s", r->upload_reply->scene_id);
                frame_envelope_free(r);
                ds.scene_id = id;
                r = request(fd, 303, B(DROP_SCENE), &ds, B(DROP_SCENE_REPLY));
                CHECK(r && r->drop_scene_reply->dropped, "dropped");
                frame_envelope_free(r);
                r = request(fd, 304, B(DROP_SCENE), &ds, B(DROP_SCENE_REPLY));
                CHECK(r && !r->drop_scene_reply->dropped, "second drop: not there");
                frame_envelope_free(r);
                tc_render_init(&t, id, "phong", 10, 8, 8);
                tc_send_render(fd, 305, &t);
                CHECK(tc_expect_error(fd, 305, EC(NOT_FOUND), "render.scene_id"), "render dropped scene");
        }
        tc_mesh_free(&g);
        close(fd);
}

/* A render long enough to be cancelled: many samples. */
static void long_render(struct tc_render *t)
{
        tc_render_init(t, scene_id, "phong", 40, 256, 256);
        t->integ.name = "path";
        t->integ.spp = 4096;
        t->integ.max_depth = 4;
        t->rr.no_image = true;
}

static void test_cancel_disconnect(void)
{
        Brdfd__V1__Cancel c = BRDFD__V1__CANCEL__INIT;
        struct tc_render t;
        int fd = connect_hello(), fd2;
        Env *r;

        long_render(&t);
        tc_send_render(fd, 400, &t);
        /* Wait until it runs (a Progress with tiles), then cancel. */
        for (;;) {
                r = tc_recv(fd);
                if (!r || (r->body_case == B(PROGRESS) && r->progress->queue_position == 0))
                        break;
                frame_envelope_free(r);
        }
        frame_envelope_free(r);
        c.target_request_id = 400;
        r = request(fd, 401, B(CANCEL), &c, B(CANCEL_REPLY));
        CHECK(r && r->cancel_reply->found, "cancel found");
        frame_envelope_free(r);
        CHECK(tc_expect_error(fd, 400, EC(CANCELLED), NULL), "cancelled render ends with CANCELLED");
        c.target_request_id = 12345;
        r = request(fd, 402, B(CANCEL), &c, B(CANCEL_REPLY));
        CHECK(r && !r->cancel_reply->found, "cancel of unknown id");
        frame_envelope_free(r);

        /* Queued, then cancelled before it runs. */
        long_render(&t);
        tc_send_render(fd, 403, &t);
        tc_send_render(fd, 404, &t);
        tc_send_render(fd, 405, &t);
        c.target_request_id = 405;
        tc_send(fd, &(Env){ .base = { .descriptor = &brdfd__v1__envelope__descriptor },
                            .request_id = 406, .body_case = B(CANCEL), .cancel = &c });
        CHECK(tc_expect_error(fd, 405, EC(CANCELLED), NULL), "queued render cancelled");

        /* Disconnect with renders running and queued. */
        close(fd);
        fd2 = connect_hello();
        CHECK(wait_idle(fd2), "renders of a closed connection are cancelled");

        /* Disconnect mid-upload. */
        fd = connect_hello();
        tc_upload_begin(fd, 410, &mesh);
        tc_upload_chunk(fd, 410, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, mesh.pos, 300);
        close(fd);
        /* Cancel of an upload. */
        fd = connect_hello();
        tc_upload_begin(fd, 420, &mesh);
        c.target_request_id = 420;
        r = request(fd, 421, B(CANCEL), &c, B(CANCEL_REPLY));
        CHECK(r && r->cancel_reply->found, "upload cancel found");
        frame_envelope_free(r);
        CHECK(tc_expect_error(fd, 420, EC(CANCELLED), "upload"), "upload cancelled");
        close(fd);
        CHECK(tc_hello(fd2), "daemon alive");
        close(fd2);
}

static void expect_render_error(int fd, uint64_t id, struct tc_render *t, int code, const char *needle)
{
        tc_send_render(fd, id, t);
        CHECK(tc_expect_error(fd, id, code, needle), "render error %s", needle);
}

static void test_limits(void)
{
        struct tc_render t;
        struct tc_mesh big;
        int fd = connect_hello();

        tc_render_init(&t, scene_id, "phong", 40, 2000, 16);
        expect_render_error(fd, 500, &t, EC(LIMIT), "max_width");
        tc_render_init(&t, scene_id, "phong", 40, 16, 2000);
        expect_render_error(fd, 501, &t, EC(LIMIT), "max_height");
        tc_render_init(&t, scene_id, "phong", 40, 16, 16);
        t.integ.spp = 100000;
        expect_render_error(fd, 502, &t, EC(LIMIT), "max_spp");
        tc_render_init(&t, scene_id, "phong", 40, 16, 16);
        t.rr.time_budget_ms = 999999999;
        expect_render_error(fd, 503, &t, EC(LIMIT), "max_time_budget_ms");
        tc_render_init(&t, scene_id, "phong", 40, 16, 16);
        t.integ.max_depth = 1000;
        expect_render_error(fd, 504, &t, EC(LIMIT), "max_depth");
        {
                Brdfd__V1__Light *many[10];

                tc_render_init(&t, scene_id, "phong", 40, 16, 16);
                for (int i = 0; i < 10; i++)
                        many[i] = &t.light;
                t.rr.lights = many;
                t.rr.n_lights = 10;
                expect_render_error(fd, 505, &t, EC(LIMIT), "max_lights");
        }
        /* Invalid lighting models. */
        tc_render_init(&t, scene_id, "torrance", 40, 16, 16);
        expect_render_error(fd, 510, &t, EC(INVALID_ARGUMENT), "materials[0].model");
        tc_render_init(&t, scene_id, "phong", 0, 16, 16);
        expect_render_error(fd, 511, &t, EC(INVALID_ARGUMENT), "materials[0].n");
        tc_render_init(&t, scene_id, "phong", -3, 16, 16);
        expect_render_error(fd, 512, &t, EC(INVALID_ARGUMENT), "n");
        tc_render_init(&t, scene_id, "phong", 40, 16, 16);
        t.lpos.x = NAN;
        expect_render_error(fd, 513, &t, EC(INVALID_ARGUMENT), "lights[0]");
        /* Spot and environment lights render; a spot with inner > outer is
         * refused by the render core, naming the light. */
        {
                Brdfd__V1__Vec3 dir = BRDFD__V1__VEC3__INIT;
                uint8_t *img;
                size_t len;

                dir.z = -1;
                tc_render_init(&t, scene_id, "blinn", 40, 16, 16);
                t.light.kind = BRDFD__V1__LIGHT_KIND__LIGHT_SPOT;
                t.light.direction = &dir;
                t.light.spot_inner_deg = 20;
                t.light.spot_outer_deg = 30;
                tc_send_render(fd, 510, &t);
                img = tc_collect_image(fd, 510, &len, NULL);
                CHECK(img != NULL, "spot light render");
                free(img);
                t.light.spot_inner_deg = 40;
                expect_render_error(fd, 509, &t, EC(INVALID_ARGUMENT), "lights[0]");
                tc_render_init(&t, scene_id, "blinn", 40, 16, 16);
                t.light.kind = BRDFD__V1__LIGHT_KIND__LIGHT_ENVIRONMENT;
                t.light.no_shadows = true;
                tc_send_render(fd, 508, &t);
                img = tc_collect_image(fd, 508, &len, NULL);
                CHECK(img != NULL, "environment light render");
                free(img);
                t.light.kind = 77;
                expect_render_error(fd, 507, &t, EC(INVALID_ARGUMENT), "lights[0].kind");
        }
        tc_render_init(&t, scene_id, "phong", 40, 16, 16);
        t.cam.fov_deg = 180;
        expect_render_error(fd, 514, &t, EC(INVALID_ARGUMENT), "camera.fov_deg");
        tc_render_init(&t, scene_id, "phong", 40, 0, 16);
        expect_render_error(fd, 515, &t, EC(INVALID_ARGUMENT), "camera.width");
        tc_render_init(&t, scene_id, "phong", 40, 16, 16);
        t.shading.evaluator = "bogus";
        expect_render_error(fd, 516, &t, EC(INVALID_ARGUMENT), "evaluator");
        tc_render_init(&t, scene_id, "phong", 40, 16, 16);
        t.integ.name = "photon";
        expect_render_error(fd, 517, &t, EC(INVALID_ARGUMENT), "integrator.name");
        tc_render_init(&t, "00", "phong", 40, 16, 16);
        expect_render_error(fd, 518, &t, EC(NOT_FOUND), "scene_id");
        tc_render_init(&t, scene_id, "phong", 40, 16, 16);
        t.out.compression = "lzma";
        expect_render_error(fd, 519, &t, EC(INVALID_ARGUMENT), "output.compression");
        /* Time budget exceeded. */
        long_render(&t);
        t.rr.time_budget_ms = 200;
        expect_render_error(fd, 520, &t, EC(TIMEOUT), "time_budget_ms");
        /* Duplicate in-flight request id. */
        long_render(&t);
        tc_send_render(fd, 521, &t);
        expect_render_error(fd, 521, &t, EC(INVALID_ARGUMENT), "request_id");
        {
                Brdfd__V1__Cancel c = BRDFD__V1__CANCEL__INIT;

                c.target_request_id = 521;
                tc_send(fd, &(Env){ .base = { .descriptor = &brdfd__v1__envelope__descriptor },
                                    .request_id = 522, .body_case = B(CANCEL), .cancel = &c });
                CHECK(tc_expect_error(fd, 521, EC(CANCELLED), NULL), "cancel 521");
        }
        /* Per-client queue limit (max_queue_per_client = 4, one worker busy). */
        {
                int busy = 0;

                for (int i = 0; i < 6; i++) {
                        long_render(&t);
                        tc_send_render(fd, 530 + i, &t);
                }
                for (int i = 0; i < 6; i++) {
                        Brdfd__V1__Cancel c = BRDFD__V1__CANCEL__INIT;

                        c.target_request_id = 530 + i;
                        tc_send(fd, &(Env){ .base = { .descriptor = &brdfd__v1__envelope__descriptor },
                                            .request_id = 540 + i, .body_case = B(CANCEL), .cancel = &c });
                }
                for (int i = 0; i < 12; i++) {
                        Env *e = tc_recv(fd);

                        while (e && e->body_case == B(PROGRESS)) {
                                frame_envelope_free(e);
                                e = tc_recv(fd);
                        }
                        if (e && e->body_case == B(ERROR) && e->error->code == EC(BUSY) &&
                            strstr(e->error->field, "max_queue_per_client"))
                                busy++;
                        frame_envelope_free(e);
                }
                CHECK(busy >= 1, "max_queue_per_client enforced: %d BUSY", busy);
                CHECK(wait_idle(fd), "idle after cancels");
        }

        /* Upload limits and invalid geometry. */
        tc_mesh_grid(&big, 64, 0); /* 8192 triangles > max_triangles 8000 */
        tc_upload_begin(fd, 550, &big);
        CHECK(tc_expect_error(fd, 550, EC(LIMIT), "max_triangles"), "max_triangles");
        tc_mesh_free(&big);
        tc_mesh_grid(&big, 4, 0);
        tc_upload_begin(fd, 551, &big);
        tc_upload_chunk(fd, 551, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 3, big.pos, 3);
        CHECK(tc_expect_error(fd, 551, EC(INVALID_ARGUMENT), "upload_chunk.offset"), "offset");
        {
                float *huge = calloc(5000, sizeof(float));

                tc_upload_begin(fd, 552, &big);
                tc_upload_chunk(fd, 552, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, huge, 5000);
                CHECK(tc_expect_error(fd, 552, EC(LIMIT), "max_chunk_elements"), "chunk size");
                free(huge);
        }
        /* NaN coordinate. */
        big.pos[7] = NAN;
        {
                Env *r = tc_upload(fd, 553, &big, 1000);

                CHECK(!r, "NaN upload refused");
                frame_envelope_free(r);
        }
        big.pos[7] = 0;
        big.idx[4] = 1000;
        {
                Env *r = tc_upload(fd, 554, &big, 1000);

                CHECK(!r, "index out of range refused");
                frame_envelope_free(r);
        }
        big.idx[4] = 1;
        /* Incomplete upload: End before all indices. */
        {
                Env env = BRDFD__V1__ENVELOPE__INIT;
                Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;

                tc_upload_begin(fd, 555, &big);
                tc_upload_chunk(fd, 555, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, big.pos, 3 * big.nv);
                env.request_id = 555;
                env.body_case = B(UPLOAD_END);
                env.upload_end = &end;
                tc_send(fd, &env);
                CHECK(tc_expect_error(fd, 555, EC(INVALID_ARGUMENT), "indices incomplete"), "incomplete");
        }
        /* A chunk with no upload. */
        tc_upload_chunk(fd, 556, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, big.pos, 3);
        CHECK(tc_expect_error(fd, 556, EC(PROTOCOL), "no upload"), "chunk without begin");
        /* Empty scene / n <= 0 counts. */
        {
                struct tc_mesh z = big;

                z.nt = 0;
                tc_upload_begin(fd, 557, &z);
                CHECK(tc_expect_error(fd, 557, EC(INVALID_ARGUMENT), "triangle_count"), "zero triangles");
        }
        tc_mesh_free(&big);
        /* After all that, the connection still works. */
        CHECK(tc_hello(fd), "connection usable after errors");
        close(fd);
}

/* With one worker, a second client's render is not stuck behind all of
 * the first client's queue: round-robin across connections. */
static void test_fairness(void)
{
        int a = connect_hello(), b = connect_hello();
        struct tc_render t;
        int order[8], n = 0, b_pos = -1;

        for (int i = 0; i < 4; i++) {
                /* Long enough that b's request arrives while a's first
                 * render still runs, even on a slow machine. */
                tc_render_init(&t, scene_id, "phong", 40, 96, 96);
                t.integ.spp = 64;
                t.rr.no_image = true;
                tc_send_render(a, 600 + i, &t);
        }
        {
                Env *k;
                Brdfd__V1__StatsReply *s = stats(a, &k); /* a's renders are queued now */

                frame_envelope_free(k);
                (void)s;
        }
        tc_render_init(&t, scene_id, "phong", 40, 96, 96);
        t.integ.spp = 8;
        t.rr.no_image = true;
        tc_send_render(b, 700, &t);
        while (n < 5) {
                struct pollfd p[2] = { { .fd = a, .events = POLLIN }, { .fd = b, .events = POLLIN } };

                if (poll(p, 2, 120000) <= 0)
                        break;
                for (int k = 0; k < 2; k++)
                        if (p[k].revents) {
                                Env *e = tc_recv(p[k].fd);

                                if (!e)
                                        goto out;
                                if (e->body_case == B(RENDER_DONE)) {
                                        order[n] = (int)e->request_id;
                                        if (e->request_id == 700)
                                                b_pos = n;
                                        n++;
                                }
                                frame_envelope_free(e);
                        }
        }
out:
        CHECK(n == 5, "all renders done: %d", n);
        CHECK(b_pos >= 0 && b_pos <= 2, "client b finished at position %d of 5 (first was %d)", b_pos,
              n ? order[0] : -1);
        close(a);
        close(b);
}

/* A client that does not read its image: the daemon keeps serving others,
 * and the image arrives intact when the client reads at last. */
static void test_backpressure(void)
{
        int a = connect_hello(), b;
        struct tc_render t;
        uint8_t *img;
        size_t len;

        tc_render_init(&t, scene_id, "phong", 40, 256, 256); /* 1 MiB float RGBA, uncompressed */
        tc_send_render(a, 800, &t);
        b = connect_hello();
        for (int i = 0; i < 20; i++) {
                Env *k;
                Brdfd__V1__StatsReply *s = stats(b, &k);

                CHECK(s != NULL, "stats while a client is not reading");
                frame_envelope_free(k);
        }
        img = tc_collect_image(a, 800, &len, NULL);
        CHECK(img && len > 1000000, "whole image after a late read: %zu bytes", img ? len : 0);
        if (img)
                CHECK(exrheader_ok(img, len, 256, 256, "R, 32-bit"), "exrheader");
        free(img);
        close(a);
        close(b);
}

/* A render cancelled while its image streams: chunk data goes out by
 * reference to the job's image (queue.c, conn_send_ext), so the job must
 * not be freed under a chunk half in the socket. The client reads the
 * header, lets the daemon fill the socket, cancels, and then reads: every
 * frame whole, chunk offsets contiguous, the stream stopped short of the
 * image, the CANCELLED error last, the connection still good; then a
 * full image with many chunks after it on the same connection (ASan /
 * memcheck watch the freed image). */
static void test_cancel_streaming(void)
{
        Brdfd__V1__Cancel c = BRDFD__V1__CANCEL__INIT;
        struct tc_render t;
        int fd = connect_hello();
        uint64_t total = 0, have = 0;
        unsigned chunks = 0;
        bool ordered = true, cancelled = false;
        uint8_t *img, *part = NULL;
        size_t len = 0;

        tc_render_init(&t, scene_id, "phong", 40, 256, 256); /* 1 MiB float RGBA, uncompressed */
        tc_send_render(fd, 850, &t);
        for (;;) {
                Env *r = tc_recv(fd);
                bool header = r && r->request_id == 850 && r->body_case == B(IMAGE_HEADER);

                if (header) {
                        total = r->image_header->total_bytes;
                        part = calloc(1, total);
                }
                CHECK(r != NULL, "frames until the image header");
                frame_envelope_free(r);
                if (!r || header)
                        break;
        }
        usleep(300000); /* the daemon fills the socket and stops (64 KiB chunks) */
        c.target_request_id = 850;
        tc_send(fd, &(Env){ .base = { .descriptor = &brdfd__v1__envelope__descriptor },
                            .request_id = 851, .body_case = B(CANCEL), .cancel = &c });
        for (;;) {
                Env *r = tc_recv(fd);

                CHECK(r != NULL, "whole frames after the cancel");
                if (!r)
                        break;
                if (r->request_id == 850 && r->body_case == B(IMAGE_CHUNK)) {
                        ordered = ordered && r->image_chunk->offset == have && r->image_chunk->data.len <= 65536 &&
                                  part && have + r->image_chunk->data.len <= total;
                        if (ordered)
                                memcpy(part + have, r->image_chunk->data.data, r->image_chunk->data.len);
                        have += r->image_chunk->data.len;
                        chunks++;
                } else if (r->request_id == 850 && r->body_case == B(ERROR)) {
                        cancelled = r->error->code == EC(CANCELLED);
                        frame_envelope_free(r);
                        break;
                } else if (r->request_id == 850) {
                        CHECK(false, "request 850: unexpected %s", frame_body_name(r->body_case));
                }
                frame_envelope_free(r);
        }
        CHECK(ordered, "chunks contiguous and at most image_chunk_bytes");
        CHECK(cancelled, "the streaming render ends with CANCELLED");
        CHECK(total > 1000000 && have < total, "the stream stopped short: %llu of %llu bytes in %u chunks",
              (unsigned long long)have, (unsigned long long)total, chunks);
        CHECK(tc_hello(fd), "connection usable after the cancel");
        tc_send_render(fd, 852, &t);
        img = tc_collect_image(fd, 852, &len, NULL);
        CHECK(img && len == total, "next image whole: %zu bytes", img ? len : 0);
        if (img)
                CHECK(exrheader_ok(img, len, 256, 256, "R, 32-bit"), "exrheader");
        /* The same request: what came of the cancelled one is a prefix of
         * it, past the header (brdfd.render_seconds differs). */
        CHECK(img && part && ordered && have > 16384 && have <= len &&
              memcmp(img + 16384, part + 16384, have - 16384) == 0,
              "the cancelled stream's pixel bytes are the image's");
        free(img);
        free(part);
        close(fd);
}

/* Dropping a scene a running render uses: the render finishes on it (the
 * scene is pinned), later renders do not find it; ASan checks the scene
 * is freed once, after the render. */
static void test_drop_pinned(void)
{
        Brdfd__V1__DropScene ds = BRDFD__V1__DROP_SCENE__INIT;
        struct tc_render t;
        struct tc_mesh g;
        int fd = connect_hello();
        char id[65] = "";
        Env *r;

        tc_mesh_grid(&g, 6, 0.2f);
        r = tc_upload(fd, 1100, &g, 1000);
        CHECK(r != NULL, "upload");
        if (r)
                snprintf(id, sizeof(id), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        tc_mesh_free(&g);
        tc_render_init(&t, id, "phong", 40, 64, 64);
        t.integ.name = "path";
        t.integ.spp = 256;
        t.rr.no_image = true;
        tc_send_render(fd, 1101, &t);
        for (;;) {
                r = tc_recv(fd);
                if (!r || (r->body_case == B(PROGRESS) && r->progress->queue_position == 0))
                        break;
                frame_envelope_free(r);
        }
        frame_envelope_free(r);
        ds.scene_id = id;
        r = request(fd, 1102, B(DROP_SCENE), &ds, B(DROP_SCENE_REPLY));
        CHECK(r && r->drop_scene_reply->dropped, "pinned scene dropped");
        frame_envelope_free(r);
        r = tc_expect(fd, 1101, B(RENDER_DONE));
        CHECK(r != NULL, "render on the dropped, pinned scene completes");
        frame_envelope_free(r);
        expect_render_error(fd, 1103, &t, EC(NOT_FOUND), "not cached");
        close(fd);
}

static void test_eviction(void)
{
        int fd = connect_hello();
        char first[65] = "";
        Env *k;
        Brdfd__V1__StatsReply *s;
        struct tc_render t;

        /* cache_budget_mb = 2: uploading ~10 scenes of ~0.5 MiB evicts. */
        for (int i = 0; i < 10; i++) {
                struct tc_mesh m;
                Env *r;

                tc_mesh_grid(&m, 60, (float)i * 0.01f);
                r = tc_upload(fd, 900 + i, &m, 4096);
                CHECK(r != NULL, "upload %d", i);
                if (r && i == 0)
                        snprintf(first, sizeof(first), "%s", r->upload_reply->scene_id);
                frame_envelope_free(r);
                tc_mesh_free(&m);
        }
        s = stats(fd, &k);
        CHECK(s && s->cache_evictions > 0, "evictions %llu", s ? (unsigned long long)s->cache_evictions : 0ull);
        CHECK(s && s->cache_bytes <= s->cache_budget_bytes, "bytes %llu <= budget %llu",
              s ? (unsigned long long)s->cache_bytes : 0ull,
              s ? (unsigned long long)s->cache_budget_bytes : 0ull);
        frame_envelope_free(k);
        tc_render_init(&t, first, "phong", 10, 8, 8);
        expect_render_error(fd, 950, &t, EC(NOT_FOUND), "not cached");
        close(fd);
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        if (daemon_start(&D, "workers = 1\nrender_threads = 2\nmax_width = 1024\nmax_height = 1024\n"
                             "max_spp = 8192\nmax_depth = 8\nmax_lights = 4\nmax_triangles = 8000\n"
                             "max_chunk_elements = 4096\nmax_time_budget_ms = 100000\n"
                             "max_queue_per_client = 4\nmax_frame_bytes = 262144\n"
                             "image_chunk_bytes = 65536\nmax_output_bytes = 524288\n"
                             "cache_budget_mb = 2\n",
                         NULL) < 0) {
                daemon_cleanup(&D);
                return 1;
        }
        test_upload();
        if (scene_id[0]) {
                test_render_models();
                test_many_clients_render();
                test_compare();
                test_inline_and_drop();
                test_cancel_disconnect();
                test_limits();
                test_fairness();
                test_backpressure();
                test_cancel_streaming();
                test_drop_pinned();
                test_eviction();
        }
        tc_mesh_free(&mesh);
        {
                int st = daemon_stop(&D, 0, 120000);

                CHECK(st == 0, "clean exit (sanitizers included): status %d", st);
        }
        daemon_cleanup(&D);
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
