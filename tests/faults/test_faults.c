/* Faults against the real daemon over the real socket (issue 8):
 *   - a client process killed (SIGKILL) mid-upload and mid-render: the
 *     daemon keeps serving others, drops the client's partial upload and
 *     stops its render (Stats: clients, active renders, cache);
 *   - a scene over the cache memory budget, uploaded or inline:
 *     ERROR_LIMIT naming cache_budget_mb, nothing cached;
 *   - a catalogue of malformed frames, each on its own connection, with
 *     the reply PROTOCOL.md specifies and whether the connection survives;
 *   - slow-loris clients: half frames and drips are closed after
 *     read_timeout_ms and their slots (max_clients) are free again;
 *   - bad geometry in raw frames: NaN/Inf coordinates, out-of-range
 *     indices, absurd counts, zero-area triangles only, wrong inline
 *     counts: each an Error naming the field, the daemon alive after.
 * Every wait is bounded; waits for the daemon poll Stats, never sleep a
 * guessed time. */
#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define BODY(x) BRDFD__V1__ENVELOPE__BODY_##x

/* Small limits so each fault is cheap to provoke; the code paths are the
 * same as with the defaults. */
static const char conf[] = "read_timeout_ms = 1500\n"
                           "max_clients = 12\n"
                           "cache_budget_mb = 8\n"
                           "max_frame_bytes = 1048576\n"
                           "image_chunk_bytes = 262144\n"
                           "max_chunk_elements = 200000\n"
                           "workers = 1\n"
                           "render_threads = 2\n"
                           "drain_grace_ms = 2000\n";

static struct daemon_proc D;

static int connect_hello(void)
{
        int fd = tc_connect(D.sock);

        if (fd < 0) {
                CHECK(0, "connect: %s", strerror(-fd));
                return -1;
        }
        if (!tc_hello(fd)) {
                CHECK(0, "hello failed");
                close(fd);
                return -1;
        }
        return fd;
}

static void send_body(int fd, uint64_t id, int body_case, void *msg)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = body_case;
        env.hello = msg; /* every body member is a pointer in one union */
        tc_send(fd, &env);
}

/* One Stats reply (caller frees), NULL on failure. */
static Env *stats(int fd)
{
        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;

        send_body(fd, 900, BODY(STATS), &st);
        return tc_expect(fd, 900, BODY(STATS_REPLY));
}

/* Polls Stats (every 50 ms, at most timeout_ms) until pred holds. */
static bool wait_stats(int fd, bool (*pred)(const Brdfd__V1__StatsReply *, const void *),
                       const void *arg, int timeout_ms, Brdfd__V1__StatsReply *last)
{
        uint64_t end = tc_now_usec() + (uint64_t)timeout_ms * 1000u;

        for (;;) {
                Env *e = stats(fd);
                bool ok;

                if (!e)
                        return false;
                ok = pred(e->stats_reply, arg);
                if (last)
                        *last = *e->stats_reply;
                frame_envelope_free(e);
                if (ok)
                        return true;
                if (tc_now_usec() > end)
                        return false;
                usleep(50000);
        }
}

/* The next frame for id other than Progress (NULL on EOF/timeout). */
static Env *next_for(int fd, uint64_t id)
{
        for (int i = 0; i < 10000; i++) {
                Env *e = tc_recv(fd);

                if (!e || (e->request_id == id && e->body_case != BODY(PROGRESS)))
                        return e;
                frame_envelope_free(e);
        }
        return NULL;
}

static bool error_says(const Env *e, const char *needle)
{
        return e && e->body_case == BODY(ERROR) && e->error->message &&
               strstr(e->error->message, needle) != NULL;
}

static bool clients_at_most(const Brdfd__V1__StatsReply *s, const void *arg)
{
        return s->clients <= *(const unsigned *)arg;
}

static bool idle(const Brdfd__V1__StatsReply *s, const void *arg)
{
        return s->active_renders == 0 && s->queue_depth == 0 &&
               s->clients <= *(const unsigned *)arg;
}

/* A small render that must succeed: the daemon still serves. */
static void check_serves(const char *what)
{
        struct tc_render t;
        struct tc_mesh m;
        size_t len = 0;
        uint8_t *img;
        Env *up;
        int fd = connect_hello();

        if (fd < 0)
                return;
        tc_mesh_grid(&m, 2, 0);
        up = tc_upload(fd, 5, &m, 4096);
        CHECK(up != NULL, "%s: upload after the fault failed", what);
        if (up) {
                tc_render_init(&t, up->upload_reply->scene_id, "phong", 20, 16, 16);
                tc_send_render(fd, 6, &t);
                img = tc_collect_image(fd, 6, &len, NULL);
                CHECK(img && len > 0, "%s: render after the fault failed", what);
                free(img);
                frame_envelope_free(up);
        }
        tc_mesh_free(&m);
        close(fd);
}

/* ---- clients killed ---------------------------------------------------- */

/* Runs child() in a forked process that reports readiness through a pipe,
 * then SIGKILLs it once it is ready. */
static void kill_child_when_ready(void (*child)(int ready_fd))
{
        int p[2], status;
        char c;
        pid_t pid;

        if (pipe(p) < 0)
                return;
        pid = fork();
        if (pid == 0) {
                close(p[0]);
                child(p[1]);
                _exit(0);
        }
        close(p[1]);
        /* The child writes one byte when it is mid-way; EOF means it failed. */
        CHECK(read(p[0], &c, 1) == 1, "child did not get mid-way");
        kill(pid, SIGKILL);
        waitpid(pid, &status, 0);
        close(p[0]);
        CHECK(WIFSIGNALED(status), "child was not killed");
}

static struct tc_mesh big_mesh;

static void child_upload(int ready)
{
        int fd = connect_hello();
        uint64_t np = 3ull * big_mesh.nv;

        if (fd < 0)
                return;
        tc_upload_begin(fd, 11, &big_mesh);
        /* Half the positions, then stop: the upload is in progress. */
        for (uint64_t o = 0; o < np / 2; o += 30000)
                tc_upload_chunk(fd, 11, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, o,
                                big_mesh.pos + o, np / 2 - o < 30000 ? np / 2 - o : 30000);
        /* A Stats round trip proves the daemon has read every chunk. */
        free(stats(fd));
        (void)!write(ready, "x", 1);
        pause();
}

static char long_scene_id[72];

static void child_render(int ready)
{
        struct tc_render t;
        int fd = connect_hello();

        if (fd < 0)
                return;
        /* Far more work than the test waits for: minutes at these sizes. */
        tc_render_init(&t, long_scene_id, "blinn", 50, 512, 512);
        t.integ.name = "path";
        t.integ.spp = 1024;
        t.integ.max_depth = 8;
        tc_send_render(fd, 12, &t);
        for (int i = 0; i < 2000; i++) {
                Env *e = tc_recv(fd);

                if (!e)
                        break;
                if (e->body_case == BODY(PROGRESS) && e->progress->queue_position == 0) {
                        frame_envelope_free(e);
                        (void)!write(ready, "x", 1);
                        pause();
                }
                frame_envelope_free(e);
        }
}

static void test_kill_mid_upload(void)
{
        Brdfd__V1__StatsReply before, after;
        unsigned base = 1;
        int fd = connect_hello();
        Env *e, *up;

        if (fd < 0)
                return;
        e = stats(fd);
        CHECK(e != NULL, "stats");
        if (!e)
                return;
        before = *e->stats_reply;
        frame_envelope_free(e);
        kill_child_when_ready(child_upload);
        /* The daemon notices the closed socket and frees the upload. */
        CHECK(wait_stats(fd, clients_at_most, &base, 20000, &after),
              "killed uploader still counted: %u clients", after.clients);
        CHECK(after.cache_bytes == before.cache_bytes && after.cache_scenes == before.cache_scenes,
              "partial upload changed the cache: %llu -> %llu bytes",
              (unsigned long long)before.cache_bytes, (unsigned long long)after.cache_bytes);
        /* Uploading the same geometry now is new: nothing of the partial
         * upload was kept under its id. */
        up = tc_upload(fd, 13, &big_mesh, 30000);
        CHECK(up && !up->upload_reply->already_present, "re-upload after the kill: %s",
              up ? "reported already present" : "failed");
        if (up)
                snprintf(long_scene_id, sizeof(long_scene_id), "%s", up->upload_reply->scene_id);
        frame_envelope_free(up);
        close(fd);
        check_serves("kill mid-upload");
        fprintf(stderr, "kill mid-upload: clients %u -> %u, cache %llu -> %llu bytes\n",
                before.clients, after.clients, (unsigned long long)before.cache_bytes,
                (unsigned long long)after.cache_bytes);
}

static void test_kill_mid_render(void)
{
        Brdfd__V1__StatsReply last;
        unsigned base = 1;
        uint64_t t0;
        int fd;

        if (!long_scene_id[0])
                return;
        fd = connect_hello();
        if (fd < 0)
                return;
        kill_child_when_ready(child_render);
        t0 = tc_now_usec();
        /* The render is cancelled when its connection goes: the worker is
         * free long before the minutes the render would take. */
        CHECK(wait_stats(fd, idle, &base, 30000, &last),
              "render of a killed client still running: active %u, queued %u, clients %u",
              last.active_renders, last.queue_depth, last.clients);
        fprintf(stderr, "kill mid-render: worker free %.2f s after the kill\n",
                (double)(tc_now_usec() - t0) / 1e6);
        close(fd);
        check_serves("kill mid-render");
}

/* ---- memory budget ----------------------------------------------------- */

static void test_over_budget(void)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;
        struct tc_mesh m;
        Env *s, *e;
        uint64_t np, ni;
        uint32_t before_scenes;
        int fd = connect_hello();

        if (fd < 0)
                return;
        s = stats(fd);
        before_scenes = s ? s->stats_reply->cache_scenes : 0;
        frame_envelope_free(s);
        /* 600x600 quads: 361201 vertices, 720000 triangles, about 13 MB of
         * arrays before the BVH: over cache_budget_mb = 8. */
        tc_mesh_grid(&m, 600, 0);
        np = 3ull * m.nv, ni = 3ull * m.nt;
        tc_upload_begin(fd, 21, &m);
        for (uint64_t o = 0; o < np; o += 60000)
                tc_upload_chunk(fd, 21, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, o, m.pos + o,
                                np - o < 60000 ? np - o : 60000);
        for (uint64_t o = 0; o < ni; o += 60000)
                tc_upload_chunk(fd, 21, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, o, m.idx + o,
                                ni - o < 60000 ? ni - o : 60000);
        env.request_id = 21;
        env.body_case = BODY(UPLOAD_END);
        env.upload_end = &end;
        tc_send(fd, &env);
        /* PROTOCOL.md: ERROR_LIMIT naming cache_budget_mb, the key as
         * configured, with the budget in its unit (MiB) and the scene's
         * estimated need; not the render core's derived max_memory_bytes
         * (docs/reliability-findings.md #2, fixed by review28). The need is
         * the core's estimate for 361201 vertices and 720000 triangles at
         * medium quality: 16 v + (12 + 128) t = 106579216 bytes. */
        e = next_for(fd, 21);
        CHECK(e && e->body_case == BODY(ERROR) && e->error->code == EC(LIMIT) &&
                      strcmp(e->error->field, "cache_budget_mb") == 0 &&
                      error_says(e, "cache_budget_mb = 8") && error_says(e, "106579216 bytes") &&
                      !error_says(e, "max_memory_bytes"),
              "scene over the memory budget: %s \"%s\" (field \"%s\")", e ? frame_body_name(e->body_case) : "nothing",
              e && e->body_case == BODY(ERROR) ? e->error->message : "",
              e && e->body_case == BODY(ERROR) ? e->error->field : "");
        if (e && e->body_case == BODY(ERROR))
                fprintf(stderr, "over budget: %s\n", e->error->message);
        frame_envelope_free(e);
        s = stats(fd);
        CHECK(s && s->stats_reply->cache_scenes == before_scenes, "the refused scene was cached");
        CHECK(s && s->stats_reply->cache_bytes <= s->stats_reply->cache_budget_bytes,
              "cache over its budget after the refusal");
        frame_envelope_free(s);
        tc_mesh_free(&m);
        close(fd);
        check_serves("over budget");
}

/* The same budget for an inline scene (RenderRequest.inline_scene, built
 * for the render and not cached): a 175x175 grid, 30976 vertices and 61250
 * triangles (under 1 MiB in the frame), needs 16 v + 140 t = 9070616
 * bytes by the core's estimate, more than cache_budget_mb = 8. */
static void test_inline_over_budget(void)
{
        struct tc_render t;
        struct tc_mesh g;
        Env *e;
        int fd = connect_hello();

        if (fd < 0)
                return;
        tc_mesh_grid(&g, 175, 0);
        tc_render_init(&t, NULL, "blinn", 40, 16, 16);
        tc_render_inline(&t, &g);
        CHECK(tc_send_render(fd, 22, &t) == 0, "send the inline render");
        e = next_for(fd, 22);
        CHECK(e && e->body_case == BODY(ERROR) && e->error->code == EC(LIMIT) &&
                      strcmp(e->error->field, "cache_budget_mb") == 0 &&
                      error_says(e, "cache_budget_mb = 8") && error_says(e, "9070616 bytes") &&
                      !error_says(e, "max_memory_bytes"),
              "inline scene over the memory budget: %s \"%s\" (field \"%s\")",
              e ? frame_body_name(e->body_case) : "nothing",
              e && e->body_case == BODY(ERROR) ? e->error->message : "",
              e && e->body_case == BODY(ERROR) ? e->error->field : "");
        if (e && e->body_case == BODY(ERROR))
                fprintf(stderr, "inline over budget: %s\n", e->error->message);
        frame_envelope_free(e);
        tc_mesh_free(&g);
        close(fd);
        check_serves("inline over budget");
}

/* ---- malformed frames -------------------------------------------------- */

struct bad_frame {
        const char *name;
        const uint8_t *bytes;
        size_t len;
        int code;      /* expected Error code, 0: none expected (just closed or ignored) */
        int alt_code;  /* also accepted */
        bool closes;   /* the daemon closes the connection */
        bool hello;    /* say Hello first */
};

static const uint8_t f_huge[] = { 0x7f, 0xff, 0xff, 0xff, 'x' };
static const uint8_t f_max[] = { 0xff, 0xff, 0xff, 0xff };
static const uint8_t f_over[] = { 0x00, 0x10, 0x00, 0x01 }; /* 1 MiB + 1 */
static const uint8_t f_garbage[] = { 0, 0, 0, 5, 0xff, 0xff, 0xff, 0xff, 0xff };
static const uint8_t f_empty[] = { 0, 0, 0, 0 };
/* request_id = 1, field 99 (length-delimited, 2 bytes): a body from the future */
static const uint8_t f_future[] = { 0, 0, 0, 7, 0x08, 0x01, 0x9a, 0x06, 0x02, 0x08, 0x01 };
/* field 1 (request_id) with wire type 2 (length-delimited) */
static const uint8_t f_wiretype[] = { 0, 0, 0, 3, 0x0a, 0x01, 0x00 };
/* hello (field 10) whose length runs past the payload */
static const uint8_t f_overrun[] = { 0, 0, 0, 4, 0x52, 0x7f, 0x08, 0x01 };
/* stats (field 17) before hello */
static const uint8_t f_before_hello[] = { 0, 0, 0, 5, 0x08, 0x02, 0x8a, 0x01, 0x00 };
/* hello with protocol_version 2 */
static const uint8_t f_version[] = { 0, 0, 0, 6, 0x08, 0x03, 0x52, 0x02, 0x08, 0x02 };
/* a reply type sent by a client: hello_reply (field 40) */
static const uint8_t f_reply_type[] = { 0, 0, 0, 5, 0x08, 0x04, 0xc2, 0x02, 0x00 };
/* upload chunk (field 12) without a Begin */
static const uint8_t f_chunk[] = { 0, 0, 0, 6, 0x08, 0x05, 0x62, 0x02, 0x10, 0x01 };
/* upload end (field 13) without a Begin */
static const uint8_t f_end[] = { 0, 0, 0, 4, 0x08, 0x06, 0x6a, 0x00 };
/* a varint that never ends (11 continuation bytes) */
static const uint8_t f_varint[] = { 0, 0, 0, 12, 0x08, 0xff, 0xff, 0xff, 0xff, 0xff,
                                    0xff, 0xff, 0xff, 0xff, 0xff, 0xff };
/* hello with client_name not UTF-8 */
static const uint8_t f_utf8[] = { 0, 0, 0, 10, 0x08, 0x07, 0x52, 0x06, 0x08, 0x01, 0x12, 0x02, 0xff, 0xfe };
/* render (field 14) with a camera whose width is a 10-byte varint 2^64-1 */
static const uint8_t f_render_bigvar[] = { 0, 0, 0, 17, 0x08, 0x08, 0x72, 0x0d, 0x2a, 0x0b, 0x28,
                                           0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01 };
/* a header cut short, then the connection is closed */
static const uint8_t f_half_header[] = { 0, 0 };
/* a payload cut short, then closed */
static const uint8_t f_half_payload[] = { 0, 0, 0, 100, 0x08, 0x01 };

static const struct bad_frame bad_frames[] = {
        { "length 0x7fffffff", f_huge, sizeof(f_huge), EC(FRAME_TOO_LARGE), 0, true, false },
        { "length 0xffffffff", f_max, sizeof(f_max), EC(FRAME_TOO_LARGE), 0, true, false },
        { "length max_frame_bytes + 1", f_over, sizeof(f_over), EC(FRAME_TOO_LARGE), 0, true, true },
        { "garbage payload", f_garbage, sizeof(f_garbage), EC(MALFORMED), 0, false, true },
        { "empty envelope", f_empty, sizeof(f_empty), EC(UNKNOWN_TYPE), 0, false, true },
        { "unknown body field 99", f_future, sizeof(f_future), EC(UNKNOWN_TYPE), 0, false, true },
        { "wrong wire type", f_wiretype, sizeof(f_wiretype), EC(MALFORMED), 0, false, true },
        { "nested length past the payload", f_overrun, sizeof(f_overrun), EC(MALFORMED), 0, false, true },
        { "request before hello", f_before_hello, sizeof(f_before_hello), EC(HANDSHAKE), 0, false, false },
        { "hello version 2", f_version, sizeof(f_version), EC(VERSION), 0, false, false },
        { "reply type from a client", f_reply_type, sizeof(f_reply_type), EC(UNKNOWN_TYPE),
          EC(PROTOCOL), false, true },
        { "chunk without begin", f_chunk, sizeof(f_chunk), EC(PROTOCOL), 0, false, true },
        { "end without begin", f_end, sizeof(f_end), EC(PROTOCOL), 0, false, true },
        { "endless varint", f_varint, sizeof(f_varint), EC(MALFORMED), 0, false, true },
        { "client_name not UTF-8", f_utf8, sizeof(f_utf8), 0, EC(MALFORMED), false, false },
        { "render with 2^64-1 width", f_render_bigvar, sizeof(f_render_bigvar), EC(INVALID_ARGUMENT),
          EC(LIMIT), false, true },
};

static bool ping(int fd)
{
        Env *e = stats(fd);
        bool ok = e != NULL;

        frame_envelope_free(e);
        return ok;
}

static void one_bad_frame(const struct bad_frame *b)
{
        int fd = tc_connect(D.sock);
        Env *e;

        if (fd < 0) {
                CHECK(0, "%s: connect", b->name);
                return;
        }
        if (b->hello && !tc_hello(fd)) {
                CHECK(0, "%s: hello", b->name);
                close(fd);
                return;
        }
        tc_send_raw(fd, b->bytes, b->len);
        if (b->code || b->alt_code) {
                e = tc_recv(fd);
                if (b->code == 0 && e && e->body_case == BODY(HELLO_REPLY)) {
                        /* accepted as is: fine for a free-text field */
                } else {
                        CHECK(e && e->body_case == BODY(ERROR) &&
                                      ((int)e->error->code == b->code || (int)e->error->code == b->alt_code),
                              "%s: expected error %d/%d, got %s %d", b->name, b->code, b->alt_code,
                              e ? frame_body_name(e->body_case) : "nothing",
                              e && e->body_case == BODY(ERROR) ? (int)e->error->code : -1);
                        CHECK(!e || e->body_case != BODY(ERROR) || (e->error->message && e->error->message[0]),
                              "%s: error without a message", b->name);
                }
                frame_envelope_free(e);
        }
        if (b->closes)
                CHECK(tc_wait_closed(fd, 10000), "%s: connection not closed", b->name);
        else
                CHECK((b->hello || tc_hello(fd)) && ping(fd), "%s: connection not usable after", b->name);
        close(fd);
}

static void test_malformed(void)
{
        const uint8_t *cuts[] = { f_half_header, f_half_payload };
        size_t cut_len[] = { sizeof(f_half_header), sizeof(f_half_payload) };
        unsigned n = 0;

        for (size_t i = 0; i < sizeof(bad_frames) / sizeof(bad_frames[0]); i++, n++)
                one_bad_frame(&bad_frames[i]);
        /* Cut short, then closed by the client: nothing to answer, the
         * daemon must just forget the connection. */
        for (int i = 0; i < 2; i++, n++) {
                int fd = tc_connect(D.sock);

                if (fd >= 0) {
                        tc_send_raw(fd, cuts[i], cut_len[i]);
                        close(fd);
                }
        }
        /* Many frames in one write: every one answered, in order. */
        {
                uint8_t buf[64 * 9];
                int fd = connect_hello(), got = 0;

                for (int i = 0; i < 64; i++)
                        memcpy(buf + 9 * i,
                               (const uint8_t[]){ 0, 0, 0, 5, 0x08, (uint8_t)(1 + i), 0x8a, 0x01, 0x00 }, 9);
                if (fd >= 0) {
                        tc_send_raw(fd, buf, sizeof(buf));
                        for (int i = 0; i < 64; i++) {
                                Env *e = tc_recv(fd);

                                got += e && e->body_case == BODY(STATS_REPLY) &&
                                       e->request_id == (uint64_t)(1 + i);
                                frame_envelope_free(e);
                        }
                        CHECK(got == 64, "pipelined: %d of 64 stats replies in order", got);
                        close(fd);
                }
                n++;
        }
        fprintf(stderr, "malformed frames: %u kinds sent\n", n);
        check_serves("malformed frames");
}

/* ---- slow loris -------------------------------------------------------- */

static void test_slow_loris(void)
{
        int loris[12], n = 0, fd, drip;
        unsigned base = 1;
        uint64_t t0;
        bool closed_all = true;
        Brdfd__V1__StatsReply last;

        /* Start from an idle daemon: earlier tests' connections are gone. */
        fd = connect_hello();
        if (fd >= 0) {
                CHECK(wait_stats(fd, clients_at_most, &base, 10000, &last), "clients %u before loris",
                      last.clients);
                close(fd);
        }
        /* Fill every slot with half a header. */
        for (int i = 0; i < 12; i++) {
                loris[i] = tc_connect(D.sock);
                if (loris[i] >= 0) {
                        tc_send_raw(loris[i], "\0\0", 2);
                        n++;
                }
        }
        CHECK(n == 12, "opened %d of 12 slow connections", n);
        /* A 13th client is refused while they hold the slots. */
        fd = tc_connect(D.sock);
        if (fd >= 0) {
                Env *e = tc_recv(fd);

                CHECK(!e || e->body_case == BODY(ERROR), "13th client served while the slots are full");
                frame_envelope_free(e);
                close(fd);
        }
        /* read_timeout_ms = 1500: each is closed within a few seconds. */
        t0 = tc_now_usec();
        for (int i = 0; i < 12; i++)
                if (loris[i] >= 0) {
                        closed_all &= tc_wait_closed(loris[i], 15000);
                        close(loris[i]);
                }
        CHECK(closed_all, "a half-frame connection outlived read_timeout_ms");
        fprintf(stderr, "slow loris: 12 half frames closed %.2f s after the last byte\n",
                (double)(tc_now_usec() - t0) / 1e6);
        /* A drip: one byte every 400 ms never completes a 1000-byte frame;
         * the partial frame is older than read_timeout_ms, so it is closed
         * although bytes keep arriving. */
        drip = connect_hello();
        if (drip >= 0) {
                bool closed = false;

                tc_send_raw(drip, "\0\0\x03\xe8", 4);
                for (int i = 0; i < 40 && !closed; i++) {
                        closed = tc_wait_closed(drip, 400);
                        if (!closed)
                                tc_send_raw(drip, "\x08", 1);
                }
                CHECK(closed, "a dripping client was never closed");
                close(drip);
        }
        /* The slots are free again. */
        fd = connect_hello();
        CHECK(fd >= 0, "no slot after the slow clients were closed");
        if (fd >= 0) {
                CHECK(wait_stats(fd, clients_at_most, &base, 10000, &last), "clients %u after loris",
                      last.clients);
                close(fd);
        }
}

/* ---- bad geometry in raw frames ---------------------------------------- */

static void upload_expect(int fd, uint64_t id, const struct tc_mesh *m, int code, const char *needle,
                          const char *what)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;

        tc_upload_begin(fd, id, m);
        tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, m->pos, 3ull * m->nv);
        tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, 0, m->idx, 3ull * m->nt);
        env.request_id = id;
        env.body_case = BODY(UPLOAD_END);
        env.upload_end = &end;
        tc_send(fd, &env);
        CHECK(tc_expect_error(fd, id, code, needle), "%s: expected error %d naming \"%s\"", what, code,
              needle);
}

static void test_bad_geometry(void)
{
        Brdfd__V1__UploadSceneBegin b = BRDFD__V1__UPLOAD_SCENE_BEGIN__INIT;
        Brdfd__V1__MeshHeader h = BRDFD__V1__MESH_HEADER__INIT, *hp = &h;
        struct tc_mesh m;
        struct tc_render t;
        Brdfd__V1__InlineScene is = BRDFD__V1__INLINE_SCENE__INIT;
        Brdfd__V1__InlineMesh im = BRDFD__V1__INLINE_MESH__INIT, *imp = &im;
        float pos7[7] = { 0, 0, 0, 1, 0, 0, 0 };
        uint32_t idx3[3] = { 0, 1, 2 };
        int fd = connect_hello();
        unsigned n = 0;

        if (fd < 0)
                return;
        tc_mesh_grid(&m, 2, 0);
        m.pos[4] = NAN;
        upload_expect(fd, 31, &m, EC(INVALID_ARGUMENT), "positions", "NaN position"); n++;
        m.pos[4] = INFINITY;
        upload_expect(fd, 32, &m, EC(INVALID_ARGUMENT), "positions", "Inf position"); n++;
        m.pos[4] = -INFINITY;
        upload_expect(fd, 33, &m, EC(INVALID_ARGUMENT), "positions", "-Inf position"); n++;
        m.pos[4] = 0;
        m.idx[5] = m.nv;
        upload_expect(fd, 34, &m, EC(INVALID_ARGUMENT), "indices", "index == vertex_count"); n++;
        m.idx[5] = UINT32_MAX;
        upload_expect(fd, 35, &m, EC(INVALID_ARGUMENT), "indices", "index 2^32-1"); n++;
        /* Zero-area triangles only: all three corners at one point. */
        for (uint32_t i = 0; i < 3 * m.nt; i++)
                m.idx[i] = 0;
        {
                Env env = BRDFD__V1__ENVELOPE__INIT, *e;
                Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;

                tc_upload_begin(fd, 36, &m);
                tc_upload_chunk(fd, 36, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, m.pos, 3ull * m.nv);
                tc_upload_chunk(fd, 36, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, 0, m.idx, 3ull * m.nt);
                env.request_id = 36;
                env.body_case = BODY(UPLOAD_END);
                env.upload_end = &end;
                tc_send(fd, &env);
                e = next_for(fd, 36);
                if (e && e->body_case == BODY(UPLOAD_REPLY)) {
                        /* Accepted at upload (the indices are valid); a
                         * render of the empty scene must then say so. */
                        struct tc_render tr;
                        Env *r;

                        tc_render_init(&tr, e->upload_reply->scene_id, "phong", 10, 8, 8);
                        tc_send_render(fd, 37, &tr);
                        r = next_for(fd, 37);
                        CHECK(error_says(r, "empty"), "render of zero-area triangles only: %s",
                              r ? frame_body_name(r->body_case) : "nothing");
                        frame_envelope_free(r);
                } else {
                        CHECK(error_says(e, "empty"), "zero-area triangles only: %s \"%s\"",
                              e ? frame_body_name(e->body_case) : "nothing",
                              e && e->body_case == BODY(ERROR) ? e->error->message : "");
                }
                frame_envelope_free(e);
                n++;
        }
        tc_mesh_free(&m);
        /* Absurd counts in Begin: refused before any geometry arrives. */
        h.vertex_count = UINT32_MAX;
        h.triangle_count = UINT32_MAX;
        b.meshes = &hp;
        b.n_meshes = 1;
        send_body(fd, 38, BODY(UPLOAD_BEGIN), &b);
        CHECK(tc_expect_error(fd, 38, EC(LIMIT), "max_"), "absurd counts"); n++;
        h.vertex_count = 0;
        h.triangle_count = 1;
        send_body(fd, 39, BODY(UPLOAD_BEGIN), &b);
        {
                Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;
                Env *e;

                /* Refused at Begin, or at End (indices incomplete). */
                send_body(fd, 39, BODY(UPLOAD_END), &end);
                e = next_for(fd, 39);
                CHECK(e && e->body_case == BODY(ERROR) && e->error->message[0],
                      "zero vertices, one triangle: %s", e ? frame_body_name(e->body_case) : "nothing");
                frame_envelope_free(e);
                n++;
        }
        /* Inline scene with 7 floats (not a multiple of 3). */
        tc_render_init(&t, NULL, "phong", 10, 8, 8);
        im.positions = pos7;
        im.n_positions = 7;
        im.indices = idx3;
        im.n_indices = 3;
        is.meshes = &imp;
        is.n_meshes = 1;
        t.rr.scene_case = BRDFD__V1__RENDER_REQUEST__SCENE_INLINE_SCENE;
        t.rr.inline_scene = &is;
        tc_send_render(fd, 40, &t);
        CHECK(tc_expect_error(fd, 40, EC(INVALID_ARGUMENT), "inline_scene"), "7 inline floats"); n++;
        /* Inline NaN camera and absurd image size. */
        tc_render_init(&t, NULL, "phong", 10, 8, 8);
        im.n_positions = 6;
        t.rr.scene_case = BRDFD__V1__RENDER_REQUEST__SCENE_INLINE_SCENE;
        t.rr.inline_scene = &is;
        t.eye.x = NAN;
        tc_send_render(fd, 41, &t);
        CHECK(tc_expect_error(fd, 41, EC(INVALID_ARGUMENT), "camera"), "NaN eye"); n++;
        t.eye.x = 0;
        t.cam.width = 100000;
        tc_send_render(fd, 42, &t);
        CHECK(tc_expect_error(fd, 42, EC(LIMIT), "max_width"), "width 100000"); n++;
        t.cam.width = 8;
        t.mat.n = -1;
        tc_send_render(fd, 43, &t);
        CHECK(tc_expect_error(fd, 43, EC(INVALID_ARGUMENT), "materials"), "n = -1"); n++;
        t.mat.n = NAN;
        tc_send_render(fd, 44, &t);
        CHECK(tc_expect_error(fd, 44, EC(INVALID_ARGUMENT), "materials"), "n = NaN"); n++;
        t.mat.n = 10;
        t.kd.r = INFINITY;
        tc_send_render(fd, 45, &t);
        CHECK(tc_expect_error(fd, 45, EC(INVALID_ARGUMENT), "materials"), "kd = Inf"); n++;
        fprintf(stderr, "bad geometry/requests in raw frames: %u kinds\n", n);
        close(fd);
        check_serves("bad geometry");
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        if (daemon_start(&D, conf, NULL) < 0)
                return 1;
        tc_mesh_grid(&big_mesh, 150, 0.5f); /* 22801 vertices, 45000 triangles */
        test_malformed();
        test_bad_geometry();
        test_kill_mid_upload();
        test_kill_mid_render();
        test_over_budget();
        test_inline_over_budget();
        test_slow_loris();
        tc_mesh_free(&big_mesh);
        CHECK(daemon_stop(&D, SIGTERM, 60000) == 0, "daemon exit status after the faults");
        daemon_cleanup(&D);
        fprintf(stderr, "%s: %d failures\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
