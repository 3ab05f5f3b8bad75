/* Integration: a render whose replies cannot be queued (review28) through
 * the real socket and the real daemon, built with the test-only fault
 * hook (brdfd-faults, daemon/meson.build: BRDFD_FAULT_SEND="body:count"
 * makes the first `count` frames of that kind fail to be queued, as when
 * the output buffer cannot grow). Before review28 each of these left the
 * render waiting for ever (the client's receive timed out):
 *
 * - the shared ImageHeader cannot be queued: the image comes in chunks
 *   from the shared buffer, byte for byte the inline one, and the buffer
 *   goes back to the connection (the next shared image is shared, within
 *   a 1 MiB shared_image_budget_mb, so a leaked buffer would show);
 * - an ImageChunk cannot be queued with nothing else to flush: the render
 *   ends with ERROR_INTERNAL naming "ImageChunk", and the connection, the
 *   worker (workers = 1) and the buffer serve the next render;
 * - RenderDone cannot be queued: ERROR_INTERNAL naming it, after the
 *   whole image;
 * - not even that Error can be queued: the connection is closed, and the
 *   daemon's descriptors, shared budget and worker are all back (a new
 *   connection gets a shared image in a new buffer);
 * - a pump missed ("pump:1": the write event that drains the output of an
 *   image waiting for the socket does not pump, as when a reply sent
 *   from outside the write path drains it): conns_tick pumps it;
 * - each daemon exits 0 (LeakSanitizer under ASan). */
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

static struct daemon_proc D;
static char scene_id[65];
static int up_fd = -1; /* the upload's connection, open while a daemon runs */

/* What came for a render before its end. */
struct seen {
        unsigned headers, chunks;
        uint64_t total, bytes;
};

static int send_render_size(int fd, uint64_t id, bool shared, unsigned w, unsigned h)
{
        struct tc_render t;

        tc_render_init(&t, scene_id, "blinn", 40, w, h);
        t.out.format = BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT;
        t.out.compression = "none";
        t.rr.shared_image = shared;
        return tc_send_render(fd, id, &t);
}

static int send_render(int fd, uint64_t id, bool shared)
{
        return send_render_size(fd, id, shared, 96, 64);
}

/* A whole render: a malloc'ed copy of the EXR, and how it came. */
static uint8_t *render(int fd, uint64_t id, bool shared, size_t *ret_len, struct tc_image_info *info)
{
        Brdfd__V1__RenderReport rep = BRDFD__V1__RENDER_REPORT__INIT;
        uint8_t *owned = NULL, *copy;
        const uint8_t *v;

        memset(info, 0, sizeof(*info));
        if (send_render(fd, id, shared) < 0)
                return NULL;
        v = tc_collect_image_view(fd, id, ret_len, &rep, info, &owned);
        if (!v)
                return NULL;
        CHECK(rep.image_bytes == *ret_len && *ret_len > 4 && memcmp(v, "\x76\x2f\x31\x01", 4) == 0,
              "request %llu: an EXR file of RenderDone's image_bytes", (unsigned long long)id);
        if (owned)
                return owned;
        copy = malloc(*ret_len);
        if (copy)
                memcpy(copy, v, *ret_len);
        return copy;
}

/* The header attribute brdfd.render_seconds is the one thing two renders
 * of one request differ in: zeroed before comparing. */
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

static bool same(uint8_t *a, size_t na, uint8_t *b, size_t nb)
{
        if (!a || !b || na != nb)
                return false;
        mask_render_seconds(a, na);
        mask_render_seconds(b, nb);
        return memcmp(a, b, na) == 0;
}

/* Frames of request id until its Error (true, code and message checked)
 * or its RenderDone / the end (false); counts the image frames seen. */
static bool expect_render_error(int fd, uint64_t id, const char *needle, struct seen *seen)
{
        memset(seen, 0, sizeof(*seen));
        for (;;) {
                Env *e = tc_recv(fd);
                bool ok;

                if (!e) {
                        fprintf(stderr, "request %llu: closed/timeout before its Error\n", (unsigned long long)id);
                        return false;
                }
                if (e->request_id != id) {
                        frame_envelope_free(e);
                        continue;
                }
                if (e->body_case == B(IMAGE_HEADER)) {
                        seen->headers++;
                        seen->total = e->image_header->total_bytes;
                }
                if (e->body_case == B(IMAGE_CHUNK)) {
                        seen->chunks++;
                        seen->bytes += e->image_chunk->data.len;
                }
                if (e->body_case == B(RENDER_DONE)) {
                        fprintf(stderr, "request %llu: RenderDone, no Error\n", (unsigned long long)id);
                        frame_envelope_free(e);
                        return false;
                }
                if (e->body_case != B(ERROR)) {
                        frame_envelope_free(e);
                        continue;
                }
                ok = e->error->code == EC(INTERNAL) && strstr(e->error->message, needle) != NULL;
                fprintf(stderr, "request %llu: error %d: %s\n", (unsigned long long)id, e->error->code,
                        e->error->message);
                frame_envelope_free(e);
                return ok;
        }
}

/* A fresh daemon whose first frames of the kinds in `faults` fail to be
 * queued; the scene uploaded (the upload's reply is no image frame). */
static bool start(const char *faults)
{
        struct tc_mesh mesh;
        int fd;
        Env *r;

        setenv("BRDFD_FAULT_SEND", faults, 1);
        if (daemon_start(&D, "workers = 1\nmax_width = 512\nmax_height = 512\nimage_chunk_bytes = 65536\n"
                             "max_frame_bytes = 262144\nshared_image_budget_mb = 1\nmax_chunk_elements = 4096\n",
                         NULL) < 0) {
                daemon_cleanup(&D);
                unsetenv("BRDFD_FAULT_SEND");
                return false;
        }
        unsetenv("BRDFD_FAULT_SEND");
        tc_mesh_sphere(&mesh, 1000, 1.0f);
        fd = up_fd = tc_connect(D.sock);
        CHECK(fd >= 0 && tc_hello(fd), "hello");
        r = tc_upload(fd, 1, &mesh, 4096);
        CHECK(r != NULL, "upload");
        scene_id[0] = '\0';
        if (r)
                snprintf(scene_id, sizeof(scene_id), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        tc_mesh_free(&mesh);
        return scene_id[0] != '\0';
}

static void stop(const char *what)
{
        int st;

        tc_close(up_fd);
        st = daemon_stop(&D, 0, 60000 * (int)tc_time_scale());

        CHECK(st == 0, "%s: brdfd exit status %d", what, st);
        if (tc_failures)
                daemon_dump_log(&D);
        daemon_cleanup(&D);
}

/* The shared ImageHeader is not queued: chunks from the shared buffer. */
static void test_shared_header(void)
{
        int fd;
        struct tc_image_info i1, i2, i3;
        size_t n1 = 0, n2 = 0, n3 = 0;
        uint8_t *a, *b, *c;

        if (!start("image_header:1"))
                return;
        fd = tc_connect(D.sock);
        CHECK(tc_hello_shared(fd, true), "shared hello");
        a = render(fd, 10, true, &n1, &i1);
        CHECK(a && !i1.shared && i1.chunks > 0, "shared header not queued: the image in %u chunks (%s)", i1.chunks,
              a ? "an image" : "no image");
        b = render(fd, 11, false, &n2, &i2);
        CHECK(same(a, n1, b, n2), "the chunks from the shared buffer = the inline image (%zu / %zu bytes)", n1, n2);
        c = render(fd, 12, true, &n3, &i3);
        CHECK(c && i3.shared && i3.new_buffer_bytes > 0 && same(c, n3, b, n2),
              "next shared render: shared, in the buffer never passed before (%llu bytes)",
              (unsigned long long)i3.new_buffer_bytes);
        free(a);
        free(b);
        free(c);
        tc_close(fd);
        stop("shared header");
}

/* An ImageChunk (after a shared header that failed too) and RenderDone are
 * not queued: an Error naming each, and the next renders are served. */
static void test_chunk_and_done(void)
{
        int fd;
        struct seen seen;
        struct tc_image_info i;
        size_t n = 0;
        uint8_t *a;

        if (!start("image_header:1,image_chunk:1,render_done:1"))
                return;
        fd = tc_connect(D.sock);
        CHECK(tc_hello_shared(fd, true), "shared hello");
        CHECK(send_render(fd, 20, true) == 0 && expect_render_error(fd, 20, "ImageChunk", &seen),
              "chunk not queued: ERROR_INTERNAL naming ImageChunk");
        CHECK(seen.headers == 1 && seen.chunks == 0 && seen.total > 65536,
              "before it: the header of a chunked image of %llu bytes, no chunk (%u, %u)",
              (unsigned long long)seen.total, seen.headers, seen.chunks);
        CHECK(send_render(fd, 21, false) == 0 && expect_render_error(fd, 21, "RenderDone", &seen),
              "RenderDone not queued: ERROR_INTERNAL naming RenderDone");
        CHECK(seen.headers == 1 && seen.chunks == (seen.total + 65535) / 65536 && seen.bytes == seen.total,
              "before it: the whole image (%u header, %u chunks, %llu of %llu bytes)", seen.headers, seen.chunks,
              (unsigned long long)seen.bytes, (unsigned long long)seen.total);
        a = render(fd, 22, true, &n, &i);
        CHECK(a && i.shared && i.new_buffer_bytes > 0,
              "then a shared render on the same connection: shared (the buffer came back, the worker is free)");
        free(a);
        tc_close(fd);
        stop("chunk and RenderDone");
}

/* Not even the Error can be queued: the connection is closed, and all it
 * held is back. */
static void test_error_too(void)
{
        int fd, before;
        struct seen seen;
        struct tc_image_info i;
        size_t n = 0;
        uint8_t *a;
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
        Env *r;

        if (!start("image_header:1,image_chunk:1,error:1"))
                return;
        before = daemon_fd_count(&D);
        fd = tc_connect(D.sock);
        CHECK(tc_hello_shared(fd, true), "shared hello");
        CHECK(send_render(fd, 30, true) == 0, "send");
        CHECK(!expect_render_error(fd, 30, "ImageChunk", &seen) && seen.headers == 1, "no Error could come");
        CHECK(tc_wait_closed(fd, 10000), "the connection is closed (its Error could not be queued)");
        tc_close(fd);
        fd = tc_connect(D.sock);
        CHECK(tc_hello_shared(fd, true), "shared hello, new connection");
        a = render(fd, 31, true, &n, &i);
        CHECK(a && i.shared && i.new_buffer_bytes > 0,
              "new connection: a shared image in a new buffer (the 1 MiB budget and the worker are free)");
        free(a);
        env.request_id = 32;
        env.body_case = B(STATS);
        env.stats = &st;
        tc_send(fd, &env);
        r = tc_expect(fd, 32, B(STATS_REPLY));
        CHECK(r && r->stats_reply->clients == 2 && r->stats_reply->active_renders == 0 &&
                      r->stats_reply->queue_depth == 0,
              "Stats: 2 clients (this one and the upload's), nothing running or queued");
        frame_envelope_free(r);
        /* this connection and its buffer (memfd): two more than before */
        CHECK(daemon_fd_count(&D) == before + 2, "daemon descriptors %d, %d before the closed connection", daemon_fd_count(&D),
              before);
        tc_close(fd);
        stop("error too");
}

/* Lines of the daemon's log that contain needle. */
static int log_lines(const char *needle)
{
        char line[1024];
        int n = 0;
        FILE *f = fopen(D.log, "r");

        while (f && fgets(line, sizeof(line), f))
                n += strstr(line, needle) != NULL;
        if (f)
                fclose(f);
        return n;
}

/* A pump missed: the chunks of a 1 MiB image wait for the socket (the
 * client reads only after a pause), and the write event that drains the
 * output does not pump (the hook disarms it, as a reply sent from outside
 * the write path does when it drains the output). conns_tick's backstop
 * pumps it: the image comes whole. Before, nothing pumped it again. */
static void test_missed_pump(void)
{
        Brdfd__V1__RenderReport rep = BRDFD__V1__RENDER_REPORT__INIT;
        struct tc_image_info info;
        size_t n = 0;
        uint64_t t0;
        int fd;
        Env *e;

        if (!start("pump:1"))
                return;
        fd = tc_connect(D.sock);
        CHECK(tc_hello(fd), "hello");
        CHECK(send_render_size(fd, 40, false, 256, 256) == 0, "send");
        e = tc_expect(fd, 40, B(IMAGE_HEADER));
        CHECK(e && e->image_header->total_bytes > ((size_t)1 << 20) - 65536, "header of a %llu-byte image",
              e ? (unsigned long long)e->image_header->total_bytes : 0ull);
        frame_envelope_free(e);
        usleep(300000); /* the daemon fills the socket and waits */
        t0 = tc_now_usec();
        /* the rest: chunks from offset 0, then RenderDone */
        memset(&info, 0, sizeof(info));
        {
                uint64_t have = 0;
                bool done = false;

                while (!done && (e = tc_recv(fd))) {
                        if (e->body_case == B(IMAGE_CHUNK) && e->image_chunk->offset == have)
                                have += e->image_chunk->data.len, info.chunks++;
                        done = e->body_case == B(RENDER_DONE) || e->body_case == B(ERROR);
                        if (e->body_case == B(RENDER_DONE) && e->render_done->report)
                                rep.image_bytes = e->render_done->report->image_bytes;
                        frame_envelope_free(e);
                }
                n = (size_t)have;
                CHECK(done && n == rep.image_bytes && n > 0, "the whole image (%zu of %llu bytes, %u chunks) and RenderDone",
                      n, (unsigned long long)rep.image_bytes, info.chunks);
        }
        fprintf(stderr, "missed pump: the rest of the image in %.0f ms after the pause\n",
                (double)(tc_now_usec() - t0) / 1000.0);
        CHECK(log_lines("test build: fault pump") == 1, "the write event's pump was skipped once");
        tc_close(fd);
        stop("missed pump");
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        test_shared_header();
        test_chunk_and_done();
        test_error_too();
        test_missed_pump();
        printf("%s: %d failures\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
