/* Integration (issue 14.5): progressive frames and supersede through the
 * real socket. Expectations independent of the daemon: the previews are
 * decoded and compared by OpenImageIO (idiff) against the EXR converted to
 * sRGB by oiiotool; the final image against a render without progressive
 * (idiff -fail 0: bit-identical pixels). The daemon's clean exit under the
 * sanitizers (or memcheck) says every frame it held was freed. */
#include <errno.h>
#include <poll.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

#define SLOW_W 288

static struct daemon_proc D;
static char scene_id[65], rough_id[65];
static struct tc_mesh mesh;

static int connect_hello(void)
{
        int fd = tc_connect(D.sock);

        CHECK(fd >= 0, "connect: %s", strerror(-fd));
        CHECK(fd < 0 || tc_hello(fd), "hello");
        return fd;
}

struct frame {
        uint32_t seq, spp, w, h, scale;
        bool final;
        size_t len;
        uint8_t *png;
};

/* Everything one render sent, until RenderDone or Error. */
struct collected {
        struct frame f[64];
        unsigned n;
        uint8_t *exr;
        size_t exr_len, exr_got;
        bool done, header_after_final, preview_after_header;
        Brdfd__V1__RenderReport rep;
        int err_code;
        char err_msg[512], err_field[96];
        size_t preview_bytes;
};

static void collected_free(struct collected *c)
{
        for (unsigned i = 0; i < c->n; i++)
                free(c->f[i].png);
        free(c->exr);
        memset(c, 0, sizeof(*c));
}

/* Frames of other request ids are skipped. */
static void collect(int fd, uint64_t id, struct collected *c)
{
        bool header = false;

        memset(c, 0, sizeof(*c));
        for (;;) {
                Env *e = tc_recv(fd);

                if (!e) {
                        CHECK(0, "request %llu: connection ended before its end", (unsigned long long)id);
                        return;
                }
                if (e->request_id != id) {
                        frame_envelope_free(e);
                        continue;
                }
                switch (e->body_case) {
                case B(PREVIEW):
                        if (c->n < 64) {
                                struct frame *f = &c->f[c->n++];

                                f->seq = e->preview->sequence;
                                f->spp = e->preview->spp;
                                f->w = e->preview->width;
                                f->h = e->preview->height;
                                f->scale = e->preview->scale;
                                f->final = e->preview->final;
                                f->len = e->preview->data.len;
                                f->png = malloc(f->len);
                                memcpy(f->png, e->preview->data.data, f->len);
                                CHECK(strcmp(e->preview->format, "image/png") == 0, "format %s",
                                      e->preview->format);
                        }
                        c->preview_bytes += e->preview->data.len;
                        if (header)
                                c->preview_after_header = true;
                        break;
                case B(IMAGE_HEADER):
                        header = true;
                        c->header_after_final = c->n > 0 && c->f[c->n - 1].final;
                        c->exr_len = e->image_header->total_bytes;
                        c->exr = malloc(c->exr_len);
                        break;
                case B(IMAGE_CHUNK):
                        if (c->exr && e->image_chunk->offset + e->image_chunk->data.len <= c->exr_len) {
                                memcpy(c->exr + e->image_chunk->offset, e->image_chunk->data.data,
                                       e->image_chunk->data.len);
                                c->exr_got += e->image_chunk->data.len;
                        }
                        break;
                case B(RENDER_DONE):
                        c->done = true;
                        if (e->render_done->report)
                                c->rep = *e->render_done->report;
                        frame_envelope_free(e);
                        return;
                case B(ERROR):
                        c->err_code = e->error->code;
                        snprintf(c->err_msg, sizeof(c->err_msg), "%s", e->error->message);
                        snprintf(c->err_field, sizeof(c->err_field), "%s", e->error->field);
                        frame_envelope_free(e);
                        return;
                default:
                        break;
                }
                frame_envelope_free(e);
        }
}

static void write_file(const char *name, const void *buf, size_t len, char *path, size_t size)
{
        FILE *f;

        snprintf(path, size, "%s/%s", D.dir, name);
        f = fopen(path, "wb");
        if (f) {
                fwrite(buf, 1, len, f);
                fclose(f);
        }
}

static int run(const char *cmd)
{
        int st = system(cmd);

        return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

/* The PNG's own header: signature, IHDR width/height, 8-bit RGB. */
static bool png_header_ok(const struct frame *f)
{
        static const uint8_t sig[8] = { 0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n' };
        uint32_t w, h;

        if (f->len < 33 || memcmp(f->png, sig, 8) != 0 || memcmp(f->png + 12, "IHDR", 4) != 0)
                return false;
        w = (uint32_t)f->png[16] << 24 | (uint32_t)f->png[17] << 16 | (uint32_t)f->png[18] << 8 | f->png[19];
        h = (uint32_t)f->png[20] << 24 | (uint32_t)f->png[21] << 16 | (uint32_t)f->png[22] << 8 | f->png[23];
        return w == f->w && h == f->h && f->png[24] == 8 && f->png[25] == 2;
}

static void prog_init(Brdfd__V1__Progressive *p, uint32_t every_spp, uint32_t every_ms, uint32_t scale)
{
        brdfd__v1__progressive__init(p);
        p->every_spp = every_spp;
        p->every_ms = every_ms;
        p->first_pass_scale = scale;
        p->format = "png";
}

/* Frames in order, spp increasing, the final one is the result's preview
 * (OpenImageIO: within one 8-bit level of the EXR in sRGB), and the EXR is
 * pixel for pixel the one of a render without progressive. */
static void test_frames_and_final(void)
{
        int fd = connect_hello();
        Brdfd__V1__Progressive p;
        struct tc_render t;
        struct collected a, b;
        char pa[256], pb[256], pp[256], ref[256], cmd[1200];

        tc_render_init(&t, scene_id, "blinn", 40, 96, 64);
        t.integ.spp = 8;
        prog_init(&p, 1, 0, 4);
        t.rr.progressive = &p;
        tc_send_render(fd, 10, &t);
        collect(fd, 10, &a);
        CHECK(a.done, "progressive render done (error %d %s)", a.err_code, a.err_msg);
        /* passes: 24x16 at 1 spp, then 96x64 at 1, 2, 4, 8 spp */
        CHECK(a.n == 5, "5 frames, got %u", a.n);
        for (unsigned i = 0; i < a.n; i++) {
                const struct frame *f = &a.f[i];

                CHECK(f->seq == i + 1, "frame %u: sequence %u", i, f->seq);
                CHECK(png_header_ok(f), "frame %u: a %ux%u RGB PNG", i, f->w, f->h);
                CHECK(f->final == (i + 1 == a.n), "frame %u: final %d", i, f->final);
                if (i > 0)
                        CHECK(f->spp >= a.f[i - 1].spp && (f->scale < a.f[i - 1].scale || f->spp > a.f[i - 1].spp),
                              "frame %u: spp %u scale %u after spp %u scale %u", i, f->spp, f->scale,
                              a.f[i - 1].spp, a.f[i - 1].scale);
        }
        if (a.n == 5) {
                CHECK(a.f[0].scale == 4 && a.f[0].w == 24 && a.f[0].h == 16 && a.f[0].spp == 1,
                      "first pass 24x16 scale 4 spp 1: %ux%u scale %u spp %u", a.f[0].w, a.f[0].h, a.f[0].scale,
                      a.f[0].spp);
                CHECK(a.f[4].spp == 8 && a.f[4].w == 96 && a.f[4].h == 64 && a.f[4].scale == 1,
                      "final 96x64 spp 8: %ux%u spp %u", a.f[4].w, a.f[4].h, a.f[4].spp);
        }
        CHECK(a.header_after_final && !a.preview_after_header, "the final preview comes before the image");
        CHECK(a.rep.frames_sent == 5 && a.rep.frames_dropped == 0, "report: %llu sent, %llu dropped",
              (unsigned long long)a.rep.frames_sent, (unsigned long long)a.rep.frames_dropped);
        CHECK(a.exr && a.exr_got == a.exr_len, "whole EXR");

        t.rr.progressive = NULL;
        tc_send_render(fd, 11, &t);
        collect(fd, 11, &b);
        CHECK(b.done && b.n == 0 && b.rep.frames_sent == 0, "plain render: no previews");
        if (a.exr && b.exr && a.n == 5) {
                write_file("prog.exr", a.exr, a.exr_len, pa, sizeof(pa));
                write_file("plain.exr", b.exr, b.exr_len, pb, sizeof(pb));
                write_file("final.png", a.f[4].png, a.f[4].len, pp, sizeof(pp));
                snprintf(cmd, sizeof(cmd), "idiff -q -fail 0 -failpercent 0 -warn 0 '%s' '%s' >/dev/null 2>&1", pa,
                         pb);
                CHECK(run(cmd) == 0, "final EXR pixels equal a render without progressive (idiff -fail 0)");
                snprintf(ref, sizeof(ref), "%s/ref.png", D.dir);
                snprintf(cmd, sizeof(cmd),
                         "oiiotool '%s' --ch R,G,B --colorconvert linear sRGB -d uint8 -o '%s' >/dev/null 2>&1 && "
                         "idiff -q -fail 0.0040 -failpercent 0 -warn 0.0040 '%s' '%s' >/dev/null 2>&1",
                         pa, ref, ref, pp);
                CHECK(run(cmd) == 0, "final preview = sRGB of the EXR within one 8-bit level (oiiotool, idiff)");
        }
        collected_free(&a);
        collected_free(&b);

        /* every_ms: after the first frame, passes within the interval send
         * nothing; the final frame always comes. */
        prog_init(&p, 1, 60000, 4);
        t.rr.progressive = &p;
        t.rr.no_image = true;
        tc_send_render(fd, 12, &t);
        collect(fd, 12, &a);
        CHECK(a.done && a.n == 2, "every_ms 60000: first and final frame only, got %u", a.n);
        if (a.n == 2)
                CHECK(a.f[0].seq == 1 && a.f[1].seq == 2 && a.f[1].final && a.f[1].spp == 8,
                      "every_ms: sequence 1, 2 (final, 8 spp)");
        CHECK(a.exr == NULL && a.rep.image_bytes == 0, "no_image with progressive: no EXR at all");
        collected_free(&a);
        close(fd);
}

static void expect_refusal(int fd, uint64_t id, struct tc_render *t, int code, const char *field,
                           const char *needle)
{
        struct collected c;

        tc_send_render(fd, id, t);
        collect(fd, id, &c);
        CHECK(!c.done && c.err_code == code && strcmp(c.err_field, field) == 0 && strstr(c.err_msg, needle),
              "request %llu: want error %d field %s (\"%s\"), got %d field %s: %s", (unsigned long long)id, code,
              field, needle, c.err_code, c.err_field, c.err_msg);
        collected_free(&c);
}

static void test_limits(void)
{
        int fd = connect_hello();
        Brdfd__V1__Progressive p;
        struct tc_render t;

        tc_render_init(&t, scene_id, "phong", 20, 64, 64);
        t.rr.progressive = &p;
        prog_init(&p, 1, 2, 0);
        expect_refusal(fd, 20, &t, EC(LIMIT), "preview_min_interval_ms", "below preview_min_interval_ms = 10");
        prog_init(&p, 1, 0, 0);
        p.format = "jpeg";
        expect_refusal(fd, 21, &t, EC(INVALID_ARGUMENT), "render.progressive.format", "\"jpeg\" is not supported");
        prog_init(&p, 1, 0, 17);
        expect_refusal(fd, 22, &t, EC(INVALID_ARGUMENT), "render.progressive.first_pass_scale", "17 not in 0..16");
        prog_init(&p, 1, 0, 0);
        t.integ.spp = 4096; /* 1 + 13 passes > max_preview_frames = 8 */
        expect_refusal(fd, 23, &t, EC(LIMIT), "max_preview_frames", "exceed max_preview_frames = 8");
        t.integ.spp = 1;
        t.cam.width = t.cam.height = 400; /* 400x400 RGB does not fit a 262144-byte frame */
        expect_refusal(fd, 24, &t, EC(LIMIT), "max_frame_bytes", "more than max_frame_bytes = 262144");
        close(fd);
}

static void test_supersede(void)
{
        int fd = connect_hello();
        Brdfd__V1__Progressive p;
        struct tc_render slow, fast, bad;
        struct collected a, b;

        /* A long render, then a new camera that supersedes it. */
        tc_render_init(&slow, scene_id, "phong", 20, 128, 128);
        slow.integ.name = "path";
        slow.integ.spp = 256;
        slow.integ.max_depth = 2;
        slow.rr.no_image = true;
        tc_send_render(fd, 30, &slow);
        /* wait until it runs */
        for (;;) {
                Env *e = tc_recv(fd);
                bool running = e && e->body_case == B(PROGRESS) && e->progress->queue_position == 0;

                if (!e || e->body_case == B(ERROR) || e->body_case == B(RENDER_DONE)) {
                        CHECK(0, "slow render ended early");
                        frame_envelope_free(e);
                        break;
                }
                frame_envelope_free(e);
                if (running)
                        break;
        }
        /* An invalid superseding request supersedes nothing. */
        tc_render_init(&bad, scene_id, "phong", 20, 64, 64);
        bad.rr.supersede = true;
        bad.cam.fov_deg = 500;
        tc_send_render(fd, 31, &bad);
        collect(fd, 31, &a);
        CHECK(!a.done && a.err_code == EC(INVALID_ARGUMENT), "bad superseding request refused: %d %s", a.err_code,
              a.err_msg);
        collected_free(&a);

        tc_render_init(&fast, scene_id, "phong", 20, 64, 64);
        fast.eye.x = 1; /* the camera moved */
        prog_init(&p, 1, 0, 0);
        fast.rr.progressive = &p;
        fast.rr.supersede = true;
        {
                uint64_t t0 = tc_now_usec();

                tc_send_render(fd, 32, &fast);
                collect(fd, 30, &a);
                CHECK(!a.done && a.err_code == EC(CANCELLED) && strstr(a.err_msg, "superseded by request 32"),
                      "superseded render: ERROR_CANCELLED naming request 32, got %d \"%s\"", a.err_code, a.err_msg);
                CHECK(strcmp(a.err_field, "request_id") == 0, "field request_id, got %s", a.err_field);
                CHECK(tc_now_usec() - t0 < 20000000ull * tc_time_scale(), "cancelled at its next tile");
                collected_free(&a);
        }
        collect(fd, 32, &b);
        CHECK(b.done && b.n >= 2 && b.f[b.n - 1].final, "superseding render completes with previews (%u)", b.n);
        collected_free(&b);
        close(fd);
}

/* workers = 1: a viewer's superseding request takes the worker its
 * cancelled render frees, ahead of another client's render queued
 * meanwhile (which would otherwise be next in the round-robin ring): it
 * ends first although the other was queued before it. */
static void test_supersede_turn(void)
{
        int v = connect_hello(), o = connect_hello();
        Brdfd__V1__Progressive p;
        struct tc_render slow, other, next;
        uint64_t t_next = 0, t_other = 0;

        tc_render_init(&slow, scene_id, "phong", 20, 128, 128);
        slow.integ.name = "path";
        slow.integ.spp = 256;
        slow.integ.max_depth = 2;
        slow.rr.no_image = true;
        tc_send_render(v, 50, &slow);
        for (;;) {
                Env *e = tc_recv(v);
                bool running = e && e->body_case == B(PROGRESS) && e->progress->queue_position == 0;

                if (!e || e->body_case == B(ERROR) || e->body_case == B(RENDER_DONE)) {
                        CHECK(0, "viewer's render ended early");
                        frame_envelope_free(e);
                        break;
                }
                frame_envelope_free(e);
                if (running)
                        break;
        }
        tc_render_init(&other, scene_id, "phong", 20, 64, 64);
        other.integ.name = "path";
        other.integ.spp = 32;
        other.integ.max_depth = 1;
        other.rr.no_image = true;
        tc_send_render(o, 60, &other);
        {
                Env *e = tc_expect(o, 60, B(PROGRESS)); /* queued behind the viewer's render */

                CHECK(e && e->progress->queue_position == 1, "other client's render queued (position %u)",
                      e ? e->progress->queue_position : 0);
                frame_envelope_free(e);
        }
        tc_render_init(&next, scene_id, "phong", 20, 64, 64);
        prog_init(&p, 1, 0, 0);
        next.rr.progressive = &p;
        next.rr.supersede = true;
        next.rr.no_image = true;
        tc_send_render(v, 51, &next);
        /* Both sockets at once: when did each render end? */
        {
                struct pollfd pf[2] = { { .fd = v, .events = POLLIN }, { .fd = o, .events = POLLIN } };
                bool cancelled = false;

                while ((!t_next || !t_other) && poll(pf, 2, 120000 * (int)tc_time_scale()) > 0) {
                        for (int k = 0; k < 2; k++) {
                                Env *e;

                                if (!(pf[k].revents & (POLLIN | POLLHUP)))
                                        continue;
                                e = tc_recv(pf[k].fd);
                                if (!e) {
                                        t_next = t_next ? t_next : 1;
                                        t_other = t_other ? t_other : 1;
                                        break;
                                }
                                if (e->request_id == 50 && e->body_case == B(ERROR))
                                        cancelled = e->error->code == EC(CANCELLED);
                                if (e->request_id == 51 && (e->body_case == B(RENDER_DONE) || e->body_case == B(ERROR))) {
                                        CHECK(e->body_case == B(RENDER_DONE), "superseding render done");
                                        t_next = tc_now_usec();
                                }
                                if (e->request_id == 60 && (e->body_case == B(RENDER_DONE) || e->body_case == B(ERROR))) {
                                        CHECK(e->body_case == B(RENDER_DONE), "other client's render done");
                                        t_other = tc_now_usec();
                                }
                                frame_envelope_free(e);
                        }
                }
                CHECK(cancelled, "viewer's first render superseded");
        }
        CHECK(t_next < t_other, "the superseding render ran first (it took the freed worker)");
        close(v);
        close(o);
}

/* Wait until request id of fd runs (a Progress with queue_position 0). */
static void wait_running(int fd, uint64_t id)
{
        for (;;) {
                Env *e = tc_recv(fd);
                bool ended = !e || (e->request_id == id && (e->body_case == B(ERROR) || e->body_case == B(RENDER_DONE)));
                bool running = e && e->request_id == id && e->body_case == B(PROGRESS) &&
                               e->progress->queue_position == 0;

                frame_envelope_free(e);
                if (ended) {
                        CHECK(0, "request %llu ended before it ran", (unsigned long long)id);
                        return;
                }
                if (running)
                        return;
        }
}

/* A superseding request the queue refuses (max_queue full with another
 * client's render) is answered ERROR_BUSY and cancels nothing: the
 * viewer keeps the render it has (it was cancelled first, before the
 * admission check moved ahead of queue_supersede). Its own daemon:
 * max_queue = 1. */
static void test_supersede_refused(void)
{
        struct daemon_proc E;
        Brdfd__V1__Cancel cn = BRDFD__V1__CANCEL__INIT;
        Env env = BRDFD__V1__ENVELOPE__INIT, *r;
        struct tc_render slow, other, next;
        char sid[65] = "";
        int v, o;

        if (daemon_start(&E, "workers = 1\nrender_threads = 1\nmax_queue = 1\nmax_queue_per_client = 1\n"
                             "max_spp = 8192\nmax_time_budget_ms = 600000\n",
                         NULL) < 0) {
                CHECK(0, "second daemon (max_queue = 1) starts");
                daemon_cleanup(&E);
                return;
        }
        v = tc_connect(E.sock);
        o = tc_connect(E.sock);
        CHECK(v >= 0 && o >= 0 && tc_hello(v) && tc_hello(o), "connect and hello");
        r = tc_upload(v, 1, &mesh, 4096);
        CHECK(r != NULL, "upload");
        if (r)
                snprintf(sid, sizeof(sid), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);

        tc_render_init(&slow, sid, "phong", 20, 128, 128);
        slow.integ.name = "path";
        slow.integ.spp = 2048;
        slow.integ.max_depth = 2;
        slow.rr.no_image = true;
        tc_send_render(v, 70, &slow);
        wait_running(v, 70);
        /* The other client's render fills the queue (max_queue = 1). */
        tc_render_init(&other, sid, "phong", 20, 32, 32);
        other.rr.no_image = true;
        tc_send_render(o, 80, &other);
        r = tc_expect(o, 80, B(PROGRESS));
        CHECK(r && r->progress->queue_position == 1, "other client's render queued (position %u)",
              r ? r->progress->queue_position : 0);
        frame_envelope_free(r);

        tc_render_init(&next, sid, "phong", 20, 64, 64);
        next.eye.x = 1;
        next.rr.supersede = true;
        next.rr.no_image = true;
        tc_send_render(v, 71, &next);
        CHECK(tc_expect_error(v, 71, EC(BUSY), "queue: 1 requests queued, max_queue = 1"),
              "refused superseding request: ERROR_BUSY naming max_queue");
        /* Request 70 is still there: our Cancel finds it, and it ends with
         * the Cancel's message, not "superseded by request 71". */
        cn.target_request_id = 70;
        env.request_id = 72;
        env.body_case = B(CANCEL);
        env.cancel = &cn;
        tc_send(v, &env);
        r = tc_expect(v, 72, B(CANCEL_REPLY));
        CHECK(r && r->cancel_reply->found, "the viewer's render survived the refused supersede");
        frame_envelope_free(r);
        {
                struct collected a;

                collect(v, 70, &a);
                CHECK(!a.done && a.err_code == EC(CANCELLED) && !strstr(a.err_msg, "superseded"),
                      "request 70 ends by the Cancel, not superseded: %d \"%s\"", a.err_code, a.err_msg);
                collected_free(&a);
                collect(o, 80, &a);
                CHECK(a.done, "the other client's render completes (%d %s)", a.err_code, a.err_msg);
                collected_free(&a);
        }
        close(v);
        close(o);
        {
                int st = daemon_stop(&E, 0, 120000);

                CHECK(st == 0, "second daemon: clean exit, status %d", st);
        }
        if (tc_failures)
                daemon_dump_log(&E);
        daemon_cleanup(&E);
}

/* A client that does not read: the daemon keeps at most one unsent
 * preview per render (newer ones replace it, frames_dropped) and about
 * image_chunk_bytes of output, so what the client finally reads is
 * bounded whatever the frames produced. */
static uint64_t renders_done(int mon, uint64_t id, uint32_t *ret_active)
{
        Env env = BRDFD__V1__ENVELOPE__INIT, *r;
        Brdfd__V1__StatsRequest sr = BRDFD__V1__STATS_REQUEST__INIT;
        uint64_t n = 0;

        env.request_id = id;
        env.body_case = B(STATS);
        env.stats = &sr;
        tc_send(mon, &env);
        r = tc_expect(mon, id, B(STATS_REPLY));
        if (r) {
                n = r->stats_reply->renders_done;
                *ret_active = r->stats_reply->active_renders;
        }
        frame_envelope_free(r);
        return n;
}

static void test_slow_reader(void)
{
        int fd = connect_hello(), mon = connect_hello();
        Brdfd__V1__Progressive p;
        struct tc_render t;
        struct collected c;
        unsigned gaps = 0;
        uint32_t active = 0;
        uint64_t base = renders_done(mon, 999, &active);

        /* a direct render of a rough surface (one facet every few pixels):
         * cheap passes, previews that do not compress much */
        tc_render_init(&t, rough_id, "phong", 20, SLOW_W, SLOW_W);
        t.integ.spp = 8;
        t.eye.z = 2.2;
        t.rr.no_image = true;
        prog_init(&p, 1, 0, 1); /* full size from the start: 4 frames (1, 2, 4, 8 spp) */
        t.rr.progressive = &p;
        tc_send_render(fd, 40, &t);
        /* Not reading fd: wait (on another connection) until the render is
         * over, so every frame has been produced. */
        for (int i = 0; i < 3000 * (int)tc_time_scale(); i++) {
                if (renders_done(mon, 1000 + (uint64_t)i, &active) > base && active == 0)
                        break;
                usleep(20000);
        }
        collect(fd, 40, &c);
        CHECK(c.done, "slow reader's render done (%d %s)", c.err_code, c.err_msg);
        for (unsigned i = 1; i < c.n; i++)
                gaps += c.f[i].seq != c.f[i - 1].seq + 1;
        CHECK(c.n >= 1 && c.f[c.n - 1].final && c.f[c.n - 1].seq == 4, "the final frame (4) arrives: n %u", c.n);
        CHECK(c.rep.frames_dropped > 0 && gaps > 0, "frames dropped for the slow reader: %llu, gaps %u",
              (unsigned long long)c.rep.frames_dropped, gaps);
        CHECK(c.rep.frames_sent + c.rep.frames_dropped == 4, "sent %llu + dropped %llu = 4 produced",
              (unsigned long long)c.rep.frames_sent, (unsigned long long)c.rep.frames_dropped);
        CHECK(c.rep.frames_sent == c.n, "report counts what arrived");
        fprintf(stderr, "slow reader: %u of 4 frames arrived, %zu bytes of previews\n", c.n, c.preview_bytes);
        collected_free(&c);
        close(fd);
        close(mon);
}

int main(int argc, char **argv)
{
        Env *r;
        int fd;

        tc_init(argc, argv);
        if (daemon_start(&D, "workers = 1\nrender_threads = 2\nmax_width = 1024\nmax_height = 1024\n"
                             "max_spp = 8192\nmax_time_budget_ms = 600000\nmax_frame_bytes = 262144\n"
                             "image_chunk_bytes = 16384\nmax_output_bytes = 524288\n"
                             "max_preview_frames = 8\npreview_min_interval_ms = 10\nmax_chunk_elements = 4096\n",
                         NULL) < 0) {
                daemon_cleanup(&D);
                return 1;
        }
        tc_mesh_sphere(&mesh, 2000, 1.0f);
        fd = connect_hello();
        r = tc_upload(fd, 1, &mesh, 4096);
        CHECK(r != NULL, "upload");
        if (r)
                snprintf(scene_id, sizeof(scene_id), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        {
                /* a 90x90 grid with pseudo-random heights */
                struct tc_mesh g;

                tc_mesh_grid(&g, 90, 0.0f);
                for (uint32_t i = 0; i < g.nv; i++)
                        g.pos[3 * i + 2] = 0.04f * (float)((i * 2654435761u) >> 24) / 255.0f;
                r = tc_upload(fd, 2, &g, 4096);
                CHECK(r != NULL, "upload rough grid");
                if (r)
                        snprintf(rough_id, sizeof(rough_id), "%s", r->upload_reply->scene_id);
                frame_envelope_free(r);
                tc_mesh_free(&g);
        }
        close(fd);
        if (scene_id[0] && rough_id[0]) {
                test_frames_and_final();
                test_limits();
                test_supersede();
                test_supersede_turn();
                test_supersede_refused();
                test_slow_reader();
        }
        tc_mesh_free(&mesh);
        {
                int st = daemon_stop(&D, 0, 120000);

                CHECK(st == 0, "clean exit (sanitizers included): status %d", st);
        }
        if (tc_failures)
                daemon_dump_log(&D);
        daemon_cleanup(&D);
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
