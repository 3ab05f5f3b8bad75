/* Integration: shared images (v1.4, PROTOCOL.md "Shared images") through
 * the real socket and the real daemon.
 *
 * - the handshake: shared images only when Hello.fd_probe came with a
 *   descriptor (not for the flag alone, nor for a descriptor alone), on
 *   the first Hello or a later one, each needing a probe of its own;
 * - the image in the shared buffer is byte for byte the one the inline
 *   chunks carry (same request, same connection), and the one a
 *   connection without the probe gets in chunks when it asks (fallback);
 * - the buffer: a memfd sealed against shrinking and growing, passed once
 *   and reused, replaced by a larger one for a larger image, but only
 *   once (SHM_MAX_PASSES: then chunks); a compressed
 *   file under a chunk comes in chunks; past shared_image_budget_mb the
 *   image comes in chunks (no error);
 * - cancelling a shared render gives the buffer back; a client that
 *   pipelines shared renders without reading gets all its replies and
 *   a right image afterwards;
 * - descriptors a client sends (with another frame, many at once) are
 *   closed by the daemon: its descriptor count does not grow;
 * - out of descriptors (RLIMIT_NOFILE lowered under the running daemon):
 *   a descriptor sent to it that the kernel cannot install is no harm
 *   (the probe still counts), and a shared image whose buffer the daemon
 *   can make but not pass on comes in chunks (it hung, header never
 *   sent, when the descriptor to pass was dup'ed only at the header);
 * - the daemon exits 0 (LeakSanitizer under ASan) with buffers held by
 *   connected and disconnected clients. */
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

static struct daemon_proc D;
static char scene_id[65];

/* One render of scene_id at w x h, float (or half) with compression
 * comp; returns a malloc'ed copy of the EXR and what came (shared or
 * chunks). */
static uint8_t *render(int fd, uint64_t id, unsigned w, unsigned h, bool half, const char *comp, bool shared,
                       size_t *ret_len, struct tc_image_info *info)
{
        struct tc_render t;
        Brdfd__V1__RenderReport rep = BRDFD__V1__RENDER_REPORT__INIT;
        uint8_t *owned = NULL, *copy = NULL;
        const uint8_t *v;
        char *layers[] = { "beauty", "normal", "depth" };

        tc_render_init(&t, scene_id, "blinn", 40, w, h);
        t.out.format = half ? BRDFD__V1__PIXEL_FORMAT__PIXEL_HALF : BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT;
        t.out.compression = (char *)comp;
        t.out.layers = layers;
        t.out.n_layers = 3;
        t.rr.shared_image = shared;
        if (tc_send_render(fd, id, &t) < 0)
                return NULL;
        v = tc_collect_image_view(fd, id, ret_len, &rep, info, &owned);
        if (!v)
                return NULL;
        CHECK(rep.image_bytes == *ret_len, "request %llu: RenderDone image_bytes %llu, got %zu",
              (unsigned long long)id, (unsigned long long)rep.image_bytes, *ret_len);
        CHECK(*ret_len > 4 && memcmp(v, "\x76\x2f\x31\x01", 4) == 0, "request %llu: not an EXR file",
              (unsigned long long)id);
        if (owned)
                return owned;
        copy = malloc(*ret_len);
        if (copy)
                memcpy(copy, v, *ret_len);
        return copy;
}

/* The header attribute brdfd.render_seconds (name, "double", size 8,
 * value) is the one thing two renders of one request differ in: its value
 * is zeroed before the files are compared. */
static void mask_render_seconds(uint8_t *p, size_t n)
{
        static const char name[] = "brdfd.render_seconds";
        uint8_t *a = memmem(p, n, name, sizeof(name)); /* with the NUL */
        size_t off;

        if (!a)
                return;
        off = (size_t)(a - p) + sizeof(name) + sizeof("double") + 4;
        if (off + 8 <= n && memcmp(a + sizeof(name), "double", sizeof("double")) == 0)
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

/* Hello variants: the flag without a descriptor, a descriptor without the
 * flag (tc_hello_shared sends the flag as told; a raw frame with a
 * descriptor and no flag is the Stats case below), both. */
static void test_handshake(void)
{
        int a = tc_connect(D.sock), b = tc_connect(D.sock), c = tc_connect(D.sock);
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        Env *r;

        CHECK(a >= 0 && b >= 0 && c >= 0, "connect");
        CHECK(tc_hello_shared(a, true), "probe with a descriptor: shared_images");
        /* the flag alone: no descriptor came */
        h.protocol_version = 1;
        h.fd_probe = true;
        env.request_id = 1;
        env.body_case = B(HELLO);
        env.hello = &h;
        tc_send(b, &env);
        r = tc_expect(b, 1, B(HELLO_REPLY));
        CHECK(r && !r->hello_reply->shared_images, "fd_probe without a descriptor: no shared images");
        frame_envelope_free(r);
        CHECK(tc_hello(c), "plain hello");
        /* a later Hello negotiates again: with a probe of its own */
        CHECK(tc_hello_shared(c, true), "second Hello with a probe: shared_images");
        env.request_id = 1;
        tc_send(c, &env); /* the flag again, no descriptor this time */
        r = tc_expect(c, 1, B(HELLO_REPLY));
        CHECK(r && !r->hello_reply->shared_images, "third Hello, flag without a descriptor: off again");
        frame_envelope_free(r);
        tc_close(a);
        tc_close(b);
        tc_close(c);
}

static void test_same_bytes(void)
{
        int fd = tc_connect(D.sock), plain = tc_connect(D.sock);
        struct tc_image_info i1, i2, i3, i4, i5;
        size_t n1 = 0, n2 = 0, n3 = 0, n4 = 0, n5 = 0;
        uint8_t *inl, *sh, *sh2, *fb, *big;

        CHECK(tc_hello_shared(fd, true), "shared hello");
        CHECK(tc_hello(plain), "plain hello");
        inl = render(fd, 10, 64, 48, false, "none", false, &n1, &i1);
        sh = render(fd, 11, 64, 48, false, "none", true, &n2, &i2);
        CHECK(inl && !i1.shared && i1.chunks > 0, "inline request: chunks (%u)", i1.chunks);
        CHECK(sh && i2.shared && i2.chunks == 0 && i2.new_buffer_bytes >= n2,
              "shared request: in the shared buffer, a new one of %llu bytes, no chunks (%u)",
              (unsigned long long)i2.new_buffer_bytes, i2.chunks);
        CHECK(same(inl, n1, sh, n2), "shared image = inline image (%zu / %zu bytes)", n1, n2);
        CHECK(tc_pending_fds(fd) == 0, "the buffer's descriptor used, no other came (%d)", tc_pending_fds(fd));
        /* the same buffer again (the request hands it back) */
        sh2 = render(fd, 12, 64, 48, false, "none", true, &n3, &i3);
        CHECK(sh2 && i3.shared && i3.new_buffer_bytes == 0, "second shared image: the same buffer (%llu)",
              (unsigned long long)i3.new_buffer_bytes);
        CHECK(same(inl, n1, sh2, n3), "second shared image = inline image");
        /* fallback: no probe, asks anyway */
        fb = render(plain, 13, 64, 48, false, "none", true, &n4, &i4);
        CHECK(fb && !i4.shared && i4.chunks > 0, "no probe: chunks");
        CHECK(same(inl, n1, fb, n4), "fallback image = inline image");
        /* a larger image: a larger buffer replaces the first */
        big = render(fd, 14, 250, 200, false, "none", true, &n5, &i5);
        CHECK(big && i5.shared && i5.new_buffer_bytes > i2.new_buffer_bytes && n5 > n2,
              "larger image: a new, larger buffer (%llu after %llu)", (unsigned long long)i5.new_buffer_bytes,
              (unsigned long long)i2.new_buffer_bytes);
        {
                uint8_t *bigin = render(plain, 15, 250, 200, false, "none", false, &n4, &i4);

                CHECK(same(big, n5, bigin, n4), "larger shared image = inline image (%zu / %zu bytes)", n5, n4);
                free(bigin);
        }
        free(big);
        /* two buffers passed (SHM_MAX_PASSES): a still larger image comes
         * in chunks, a small one still in the second buffer */
        big = render(fd, 16, 300, 300, false, "none", true, &n5, &i5);
        CHECK(big && !i5.shared && i5.chunks > 0, "third, larger buffer not passed: chunks");
        free(big);
        big = render(fd, 17, 64, 48, false, "none", true, &n5, &i5);
        CHECK(big && i5.shared && i5.new_buffer_bytes == 0, "small image after that: the second buffer (%llu)",
              (unsigned long long)i5.new_buffer_bytes);
        free(big);
        free(inl);
        free(sh);
        free(sh2);
        free(fb);
        tc_close(fd);
        tc_close(plain);
}

static void test_compressed_budget_cancel(void)
{
        int fd = tc_connect(D.sock);
        struct tc_image_info i;
        size_t n = 0;
        uint8_t *img;
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Cancel cr = BRDFD__V1__CANCEL__INIT;
        struct tc_render t;
        Env *e;
        bool cancelled = false, done = false;

        CHECK(tc_hello_shared(fd, true), "shared hello");
        /* a zip file of less than a chunk (image_chunk_bytes 65536) */
        img = render(fd, 20, 32, 24, true, "zip", true, &n, &i);
        CHECK(img && !i.shared && n < 65536, "small zip file: chunks (%zu bytes)", n);
        free(img);
        /* a zip file of more than a chunk: copied into the shared buffer */
        img = render(fd, 21, 300, 300, false, "zip", true, &n, &i);
        CHECK(img && i.shared && n > 65536, "large zip file (%zu bytes): shared", n);
        free(img);
        /* past shared_image_budget_mb (4): chunks, no error */
        img = render(fd, 22, 400, 400, false, "none", true, &n, &i);
        CHECK(img && !i.shared && i.chunks > 0 && n > ((size_t)4 << 20), "over the budget: chunks (%zu bytes)", n);
        free(img);
        /* cancelled while it renders: the buffer comes back */
        tc_render_init(&t, scene_id, "blinn", 40, 256, 256);
        t.integ.spp = 256;
        t.out.format = BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT;
        t.out.compression = "none";
        t.rr.shared_image = true;
        tc_send_render(fd, 23, &t);
        cr.target_request_id = 23;
        env.request_id = 24;
        env.body_case = B(CANCEL);
        env.cancel = &cr;
        tc_send(fd, &env);
        while (!done && (e = tc_recv(fd))) {
                if (e->request_id == 23 && e->body_case == B(ERROR)) {
                        cancelled = e->error->code == EC(CANCELLED);
                        done = true;
                } else if (e->request_id == 23 && e->body_case == B(RENDER_DONE)) {
                        done = true; /* it ended before the cancel: also fine */
                }
                frame_envelope_free(e);
        }
        CHECK(done, "cancelled render: an end");
        fprintf(stderr, "cancelled render: %s\n", cancelled ? "ERROR_CANCELLED" : "finished first");
        img = render(fd, 25, 64, 48, false, "none", true, &n, &i);
        CHECK(img && i.shared, "after the cancel: shared again");
        free(img);
        tc_close(fd);
}

/* A client that breaks the rule (shared requests pipelined, nothing read
 * until the end): its own images may be spoilt, the daemon is not: every
 * request ends with RenderDone, the connection and the daemon go on, and
 * a shared render done by the rule afterwards is right. */
static void test_pipelined_unread(void)
{
        int fd = tc_connect(D.sock), plain = tc_connect(D.sock);
        struct tc_render t;
        unsigned done = 0, headers = 0;
        struct tc_image_info i1, i2;
        size_t n1 = 0, n2 = 0;
        uint8_t *a, *b;

        CHECK(tc_hello_shared(fd, true) && tc_hello(plain), "hellos");
        tc_render_init(&t, scene_id, "blinn", 40, 160, 120);
        t.out.format = BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT;
        t.out.compression = "none";
        t.rr.shared_image = true;
        for (uint64_t id = 50; id < 56; id++)
                tc_send_render(fd, id, &t);
        /* replies come in request order (one connection's images are sent
         * one after the other); a new buffer must be mapped even for an
         * image the client does not want, as the next header may use it */
        for (uint64_t id = 50; id < 56; id++) {
                Brdfd__V1__RenderReport rep = BRDFD__V1__RENDER_REPORT__INIT;
                struct tc_image_info info;
                uint8_t *owned = NULL;
                size_t n = 0;

                if (tc_collect_image_view(fd, id, &n, &rep, &info, &owned)) {
                        done++;
                        headers += info.shared;
                }
                free(owned);
        }
        CHECK(done == 6, "6 pipelined shared renders: %u ended with their image (%u of them shared)", done, headers);
        a = render(fd, 57, 64, 48, false, "none", true, &n1, &i1);
        b = render(plain, 58, 64, 48, false, "none", false, &n2, &i2);
        CHECK(a && i1.shared && same(a, n1, b, n2), "after the pipelined ones: a right shared image");
        free(a);
        free(b);
        tc_close(fd);
        tc_close(plain);
}

/* Descriptors the daemon did not ask for: closed, whatever frame they
 * come with and however many. */
static void test_stray_descriptors(void)
{
        int fd = tc_connect(D.sock), before, during;
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
        union {
                struct cmsghdr h;
                char buf[CMSG_SPACE(20 * sizeof(int))];
        } cm;
        int fds[20];
        struct iovec iov;
        struct msghdr msg = { .msg_iov = &iov, .msg_iovlen = 1, .msg_control = cm.buf,
                              .msg_controllen = sizeof(cm.buf) };
        uint8_t *buf;
        size_t len;
        Env *r;

        CHECK(tc_hello(fd), "hello");
        before = daemon_fd_count(&D); /* with this connection */
        env.request_id = 30;
        env.body_case = B(STATS);
        env.stats = &st;
        frame_encode(&env, FRAME_MAX_CEILING, &buf, &len);
        for (int i = 0; i < 20; i++)
                fds[i] = open("/dev/null", O_RDONLY | O_CLOEXEC);
        memset(&cm, 0, sizeof(cm));
        cm.h.cmsg_level = SOL_SOCKET;
        cm.h.cmsg_type = SCM_RIGHTS;
        cm.h.cmsg_len = CMSG_LEN(20 * sizeof(int));
        memcpy(CMSG_DATA(&cm.h), fds, sizeof(fds));
        iov.iov_base = buf;
        iov.iov_len = len;
        CHECK(sendmsg(fd, &msg, MSG_NOSIGNAL) == (ssize_t)len, "sendmsg with 20 descriptors");
        for (int i = 0; i < 20; i++)
                close(fds[i]);
        free(buf);
        r = tc_expect(fd, 30, B(STATS_REPLY));
        CHECK(r != NULL, "stats answered after 20 stray descriptors");
        frame_envelope_free(r);
        during = daemon_fd_count(&D);
        /* <=: an earlier connection's close may still be under way */
        CHECK(during >= 0 && during <= before, "daemon descriptors: %d before the 20 stray ones, %d after", before,
              during);
        tc_close(fd);
}

/* The daemon's soft RLIMIT_NOFILE set so that `free` descriptor numbers
 * are left below it (the kernel hands out the lowest free number). */
static bool limit_free_fds(int free, rlim_t *saved)
{
        char path[64];
        bool used[4096] = { false };
        struct dirent *e;
        struct rlimit rl;
        DIR *d;
        int lim = 0;

        snprintf(path, sizeof(path), "/proc/%d/fd", (int)D.pid);
        d = opendir(path);
        if (!d)
                return false;
        while ((e = readdir(d))) {
                long n = strtol(e->d_name, NULL, 10);

                if (e->d_name[0] != '.' && n >= 0 && n < 4096)
                        used[n] = true;
        }
        closedir(d);
        for (int left = free; lim < 4096; lim++)
                if (!used[lim] && left-- == 0)
                        break;
        if (prlimit(D.pid, RLIMIT_NOFILE, NULL, &rl) < 0)
                return false;
        *saved = rl.rlim_cur;
        rl.rlim_cur = (rlim_t)lim;
        return prlimit(D.pid, RLIMIT_NOFILE, &rl, NULL) == 0;
}

static void limit_restore(rlim_t saved)
{
        struct rlimit rl;

        CHECK(prlimit(D.pid, RLIMIT_NOFILE, NULL, &rl) == 0, "prlimit get");
        rl.rlim_cur = saved;
        CHECK(prlimit(D.pid, RLIMIT_NOFILE, &rl, NULL) == 0, "prlimit back: %s", strerror(errno));
}

static void test_out_of_descriptors(void)
{
        int fd = tc_connect(D.sock), nul = open("/dev/null", O_RDONLY | O_CLOEXEC), before;
        struct tc_image_info i;
        union {
                struct cmsghdr h;
                char buf[CMSG_SPACE(sizeof(int))];
        } cm;
        uint8_t frame[4] = { 0, 0, 0, 0 }; /* an empty Envelope: ERROR_UNKNOWN_TYPE */
        struct iovec iov = { frame, sizeof(frame) };
        struct msghdr msg = { .msg_iov = &iov, .msg_iovlen = 1, .msg_control = cm.buf,
                              .msg_controllen = sizeof(cm.buf) };
        rlim_t saved;
        uint8_t *img;
        size_t n = 0;

        CHECK(tc_hello_shared(fd, true), "shared hello");
        before = daemon_fd_count(&D);
        /* no descriptor number free: the one sent is dropped by the kernel
         * (EMFILE) as the daemon reads the frame */
        CHECK(limit_free_fds(0, &saved), "prlimit: no descriptor free");
        memset(&cm, 0, sizeof(cm));
        cm.h.cmsg_level = SOL_SOCKET;
        cm.h.cmsg_type = SCM_RIGHTS;
        cm.h.cmsg_len = CMSG_LEN(sizeof(int));
        memcpy(CMSG_DATA(&cm.h), &nul, sizeof(int));
        CHECK(sendmsg(fd, &msg, MSG_NOSIGNAL) == (ssize_t)sizeof(frame), "sendmsg with a descriptor");
        CHECK(tc_expect_error(fd, 0, EC(UNKNOWN_TYPE), NULL), "the frame whose descriptor was dropped is read");
        CHECK(tc_hello_shared(fd, true), "a probe at the limit still counts: the channel passes descriptors");
        limit_restore(saved);
        /* one free: the buffer (memfd) can be made, its copy for the
         * client cannot, so the image goes in chunks */
        CHECK(limit_free_fds(1, &saved), "prlimit: one descriptor free");
        img = render(fd, 80, 64, 48, false, "none", true, &n, &i);
        CHECK(img && !i.shared && i.chunks > 0, "one descriptor short: the image in chunks (%zu bytes, %s)", n,
              img ? (i.shared ? "shared" : "chunks") : "no image");
        free(img);
        limit_restore(saved);
        img = render(fd, 81, 64, 48, false, "none", true, &n, &i);
        CHECK(img && i.shared && i.new_buffer_bytes > 0, "descriptors back: shared, in a new buffer");
        free(img);
        CHECK(daemon_fd_count(&D) == before + 1, "daemon descriptors: %d, %d before (+1: the buffer)", daemon_fd_count(&D), before);
        close(nul);
        tc_close(fd);
}

int main(int argc, char **argv)
{
        struct tc_mesh mesh;
        int fd, held, st;
        Env *r;

        tc_init(argc, argv);
        if (daemon_start(&D, "workers = 1\nmax_width = 1024\nmax_height = 1024\nmax_spp = 1024\n"
                             "image_chunk_bytes = 65536\nmax_frame_bytes = 262144\nmax_output_bytes = 1048576\n"
                             "shared_image_budget_mb = 4\nmax_chunk_elements = 4096\n",
                         NULL) < 0) {
                daemon_cleanup(&D);
                return 1;
        }
        tc_mesh_sphere(&mesh, 2000, 1.0f);
        fd = tc_connect(D.sock);
        CHECK(fd >= 0 && tc_hello(fd), "hello");
        r = tc_upload(fd, 1, &mesh, 4096);
        CHECK(r != NULL, "upload");
        if (r)
                snprintf(scene_id, sizeof(scene_id), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        tc_mesh_free(&mesh);
        if (scene_id[0]) {
                test_handshake();
                test_same_bytes();
                test_compressed_budget_cancel();
                test_stray_descriptors();
                test_out_of_descriptors();
                test_pipelined_unread();
        }
        /* a client that keeps its buffer while the daemon stops */
        held = tc_connect(D.sock);
        if (held >= 0 && tc_hello_shared(held, true)) {
                struct tc_image_info i;
                size_t n;
                uint8_t *img = render(held, 40, 64, 48, false, "none", true, &n, &i);

                CHECK(img && i.shared, "held buffer: shared");
                free(img);
        }
        tc_close(fd);
        st = daemon_stop(&D, 0, 60000 * (int)tc_time_scale());
        CHECK(st == 0, "brdfd exit status %d", st);
        if (held >= 0)
                tc_close(held);
        if (tc_failures)
                daemon_dump_log(&D);
        daemon_cleanup(&D);
        printf("%s: %d failures\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
