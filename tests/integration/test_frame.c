/* Unit: the framing library (proto/frame.c). Frames built here by hand
 * (big-endian length written byte by byte, payload packed by protobuf-c
 * directly) must be read back whatever the split; an oversized length is
 * refused from the header alone, before the buffer grows; a slice of a
 * payload can be taken as a buffer of its own (frame_reader_take); a
 * large frame read from a socket is held in a buffer of exactly its size
 * (not the next power of two). */
#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include "tclient.h"

static size_t hand_frame(uint64_t id, uint32_t version, uint8_t *out)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        size_t n;

        h.protocol_version = version;
        h.client_name = "x";
        env.request_id = id;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_HELLO;
        env.hello = &h;
        n = brdfd__v1__envelope__pack(&env, out + 4);
        out[0] = (uint8_t)(n >> 24), out[1] = (uint8_t)(n >> 16);
        out[2] = (uint8_t)(n >> 8), out[3] = (uint8_t)n;
        return n + 4;
}

static void test_splits(void)
{
        uint8_t stream[4096];
        size_t len = 0;

        for (uint32_t i = 0; i < 20; i++)
                len += hand_frame(1000 + i, i, stream + len);
        /* Every chunk size from 1 byte to the whole stream. */
        for (size_t step = 1; step <= len; step += (step < 16 ? 1 : 37)) {
                struct frame_reader r;
                uint32_t got = 0;

                frame_reader_init(&r, 1024);
                for (size_t off = 0; off < len; off += step) {
                        const uint8_t *p;
                        uint32_t plen;
                        int k;

                        frame_reader_push(&r, stream + off, off + step > len ? len - off : step);
                        while ((k = frame_reader_next(&r, &p, &plen)) == 1) {
                                Env *e = frame_decode(p, plen);

                                CHECK(e && e->request_id == 1000 + got &&
                                              e->hello->protocol_version == got,
                                      "step %zu frame %u", step, got);
                                frame_envelope_free(e);
                                got++;
                        }
                        CHECK(k == 0, "no error");
                }
                CHECK(got == 20, "step %zu: %u frames", step, got);
                CHECK(!frame_reader_partial(&r), "nothing left");
                frame_reader_free(&r);
        }
}

static void test_oversized(void)
{
        struct frame_reader r;
        const uint8_t *p;
        uint32_t plen;
        uint8_t hdr[4] = { 0x00, 0x10, 0x00, 0x01 }; /* 1 MiB + 1 */

        frame_reader_init(&r, 1u << 20);
        frame_reader_push(&r, hdr, 3);
        CHECK(frame_reader_next(&r, &p, &plen) == 0, "3 header bytes: need more");
        CHECK(frame_reader_partial(&r), "partial");
        frame_reader_push(&r, hdr + 3, 1);
        CHECK(frame_reader_next(&r, &p, &plen) == -EMSGSIZE, "1 MiB + 1 > max: EMSGSIZE");
        CHECK(r.cap < 65536, "no allocation for the announced payload: cap %zu", r.cap);
        frame_reader_free(&r);

        /* Exactly max is fine. */
        {
                uint8_t *buf = calloc(1, 4 + 100);

                frame_put_header(buf, 100);
                frame_reader_init(&r, 100);
                frame_reader_push(&r, buf, 104);
                CHECK(frame_reader_next(&r, &p, &plen) == 1 && plen == 100, "payload == max accepted");
                CHECK(frame_decode(p, plen) == NULL, "100 zero bytes: not an Envelope");
                frame_reader_free(&r);
                free(buf);
        }
}

static void test_fd_roundtrip(void)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__ImageChunk ch = BRDFD__V1__IMAGE_CHUNK__INIT;
        int sv[2];
        uint8_t *data = malloc(300000);
        Env *got = NULL;

        for (int i = 0; i < 300000; i++)
                data[i] = (uint8_t)(i * 7);
        ch.offset = 12345;
        ch.data.data = data;
        ch.data.len = 300000;
        env.request_id = 77;
        env.body_case = BRDFD__V1__ENVELOPE__BODY_IMAGE_CHUNK;
        env.image_chunk = &ch;
        socketpair(AF_UNIX, SOCK_STREAM, 0, sv);
        CHECK(frame_send(sv[0], &env, 100000) == -EMSGSIZE, "send refuses > max_payload");
        if (fork() == 0) {
                close(sv[1]); /* else the write never sees the reader go */
                frame_send(sv[0], &env, FRAME_MAX_DEFAULT);
                _exit(0);
        }
        CHECK(frame_recv(sv[1], 1000, &got) == -EMSGSIZE, "recv refuses > max from the header");
        close(sv[0]);
        close(sv[1]);
        socketpair(AF_UNIX, SOCK_STREAM, 0, sv);
        if (fork() == 0) {
                close(sv[1]); /* else the write never sees the reader go */
                frame_send(sv[0], &env, FRAME_MAX_DEFAULT);
                _exit(0);
        }
        CHECK(frame_recv(sv[1], FRAME_MAX_DEFAULT, &got) == 0, "recv");
        CHECK(got && got->request_id == 77 && got->image_chunk->offset == 12345 &&
                      got->image_chunk->data.len == 300000 &&
                      memcmp(got->image_chunk->data.data, data, 300000) == 0,
              "300 kB chunk round trip");
        frame_envelope_free(got);
        close(sv[0]);
        while (wait(NULL) > 0)
                ;
        /* EOF mid-frame. */
        {
                uint8_t hdr[6] = { 0, 0, 0, 50, 8, 1 };
                int sp[2];

                socketpair(AF_UNIX, SOCK_STREAM, 0, sp);
                frame_write_all(sp[0], hdr, 6);
                close(sp[0]);
                got = NULL;
                CHECK(frame_recv(sp[1], 1000, &got) == -ECONNRESET, "EOF mid frame");
                close(sp[1]);
        }
        close(sv[1]);
        free(data);
        CHECK(strcmp(frame_body_name(BRDFD__V1__ENVELOPE__BODY_RENDER_DONE), "render_done") == 0,
              "body names");
}

/* frame_reader_take: a slice of the frame handed out last comes back as a
 * buffer of its own, equal byte for byte; the frames after it (already
 * buffered, whole or in part) still come out; bytes outside the reader,
 * or a slice running past what was handed out, is refused and changes
 * nothing. */
static void test_take(void)
{
        uint8_t stream[4096];
        size_t len = 0, first, second;

        first = hand_frame(7, 1, stream);
        len = first;
        second = hand_frame(8, 2, stream + len);
        len += second;
        len += hand_frame(9, 3, stream + len);
        for (size_t cut = first; cut <= len; cut++) {
                struct frame_reader r;
                const uint8_t *p;
                uint32_t plen;
                uint8_t *buf;
                uint8_t copy[256];
                int k;

                frame_reader_init(&r, 1024);
                frame_reader_push(&r, stream, cut);
                k = frame_reader_next(&r, &p, &plen);
                CHECK(k == 1 && plen + 4 == first && plen > 4, "cut %zu: first frame", cut);
                if (k != 1)
                        break;
                memcpy(copy, p, plen);
                CHECK(!frame_reader_take(&r, copy, 2), "cut %zu: bytes outside the reader", cut);
                CHECK(!frame_reader_take(&r, p + 1, plen), "cut %zu: a slice past the payload", cut);
                CHECK(!frame_reader_take(&r, p + plen, 1), "cut %zu: bytes not handed out yet", cut);
                CHECK(!frame_reader_take(&r, p, 0), "cut %zu: an empty slice", cut);
                buf = frame_reader_take(&r, p + 2, plen - 2);
                CHECK(buf && memcmp(buf, copy + 2, plen - 2) == 0, "cut %zu: the slice taken", cut);
                free(buf);
                frame_reader_push(&r, stream + cut, len - cut);
                for (uint64_t id = 8; id <= 9; id++) {
                        Env *e = NULL;

                        k = frame_reader_next(&r, &p, &plen);
                        if (k == 1)
                                e = frame_decode(p, plen);
                        CHECK(e && e->request_id == id && e->hello->protocol_version == id - 6,
                              "cut %zu: frame %llu after the take", cut, (unsigned long long)id);
                        frame_envelope_free(e);
                }
                CHECK(frame_reader_next(&r, &p, &plen) == 0 && !frame_reader_partial(&r), "cut %zu: nothing left",
                      cut);
                frame_reader_free(&r);
        }
}

/* A frame announced by its header as more than twice the buffer is read
 * into a buffer of exactly header + payload: doubling from 64 KiB would
 * make 300004 bytes a 512 KiB buffer (for brdfctl, an image's worth of
 * fresh pages more). */
static void test_exact_reserve(void)
{
        enum { N = 300000 };
        uint8_t *frame = malloc(4 + N);
        struct frame_reader r;
        const uint8_t *p = NULL;
        uint32_t plen = 0;
        int sv[2], k = 0;

        for (uint32_t i = 0; i < N; i++)
                frame[4 + i] = (uint8_t)(i * 13);
        frame_put_header(frame, N);
        socketpair(AF_UNIX, SOCK_STREAM, 0, sv);
        if (fork() == 0) {
                close(sv[1]);
                frame_write_all(sv[0], frame, 4 + N);
                free(frame);
                _exit(0);
        }
        close(sv[0]);
        frame_reader_init(&r, FRAME_MAX_DEFAULT);
        while ((k = frame_reader_next(&r, &p, &plen)) == 0 && frame_reader_fill(&r, sv[1]) > 0)
                ;
        CHECK(k == 1 && plen == N && memcmp(p, frame + 4, N) == 0, "300 kB frame read whole");
        CHECK(r.cap == 4 + N, "buffer of exactly the frame: cap %zu, want %d", r.cap, 4 + N);
        frame_reader_free(&r);
        close(sv[1]);
        while (wait(NULL) > 0)
                ;
        free(frame);
}

/* frame_reader_fill_fds: the bytes as frame_reader_fill reads them; of the
 * descriptors that came with them it keeps max_fds (usable: the file they
 * name), closes the others and counts them all; none when none came. */
static int open_fds(void)
{
        int n = 0;

        for (int fd = 0; fd < 1024; fd++)
                n += fcntl(fd, F_GETFD) >= 0;
        return n;
}

static void test_fill_fds(void)
{
        struct frame_reader r;
        const uint8_t *p;
        uint32_t plen;
        uint8_t frame[8] = { 0, 0, 0, 4, 8, 7, 16, 1 };
        union {
                struct cmsghdr h;
                char buf[CMSG_SPACE(3 * sizeof(int))];
        } cm;
        struct iovec iov = { frame, sizeof(frame) };
        struct msghdr msg = { .msg_iov = &iov, .msg_iovlen = 1, .msg_control = cm.buf,
                              .msg_controllen = sizeof(cm.buf) };
        int sv[2], fds[3], kept[1] = { -1 }, n = -1, before;
        long got;
        char c = 0;

        CHECK(socketpair(AF_UNIX, SOCK_STREAM, 0, sv) == 0, "socketpair");
        for (int i = 0; i < 3; i++)
                fds[i] = open("/dev/zero", O_RDONLY);
        memset(&cm, 0, sizeof(cm));
        cm.h.cmsg_level = SOL_SOCKET;
        cm.h.cmsg_type = SCM_RIGHTS;
        cm.h.cmsg_len = CMSG_LEN(3 * sizeof(int));
        memcpy(CMSG_DATA(&cm.h), fds, sizeof(fds));
        CHECK(sendmsg(sv[0], &msg, 0) == (ssize_t)sizeof(frame), "sendmsg with 3 descriptors");
        for (int i = 0; i < 3; i++)
                close(fds[i]);
        before = open_fds();
        frame_reader_init(&r, 1000);
        got = frame_reader_fill_fds(&r, sv[1], kept, 1, &n);
        CHECK(got == (long)sizeof(frame) && n == 3, "8 bytes and 3 descriptors counted (%ld, %d)", got, n);
        CHECK(open_fds() == before + 1, "one descriptor kept, two closed (%d open, %d before)", open_fds(),
              before);
        CHECK(kept[0] >= 0 && read(kept[0], &c, 1) == 1 && c == 0 && (fcntl(kept[0], F_GETFD) & FD_CLOEXEC),
              "the kept one is the file sent, close-on-exec");
        CHECK(frame_reader_next(&r, &p, &plen) == 1 && plen == 4 && p[1] == 7, "the frame itself");
        if (kept[0] >= 0)
                close(kept[0]);
        /* bytes without descriptors: none */
        CHECK(write(sv[0], frame, sizeof(frame)) == (ssize_t)sizeof(frame), "write");
        got = frame_reader_fill_fds(&r, sv[1], kept, 1, &n);
        CHECK(got == (long)sizeof(frame) && n == 0, "no descriptors: 0 (%ld, %d)", got, n);
        /* a descriptor the kernel cannot install (this process at its
         * RLIMIT_NOFILE: EMFILE, MSG_CTRUNC): counted, and fds[0] is -1,
         * not left as it was (the daemon closed that stale value).
         * Memcheck emulates setrlimit(RLIMIT_NOFILE) without lowering the
         * kernel's limit, so there the case cannot be made: skipped. */
        if (getenv("LD_PRELOAD") && strstr(getenv("LD_PRELOAD"), "vgpreload")) {
                fprintf(stderr, "under valgrind: EMFILE case skipped\n");
        } else {
                struct rlimit rl, low;
                int z = open("/dev/zero", O_RDONLY), top = -1;

                memset(&cm, 0, sizeof(cm));
                cm.h.cmsg_level = SOL_SOCKET;
                cm.h.cmsg_type = SCM_RIGHTS;
                cm.h.cmsg_len = CMSG_LEN(sizeof(int));
                memcpy(CMSG_DATA(&cm.h), &z, sizeof(int));
                msg.msg_controllen = CMSG_SPACE(sizeof(int));
                CHECK(z >= 0 && sendmsg(sv[0], &msg, 0) == (ssize_t)sizeof(frame), "sendmsg with 1 descriptor");
                close(z);
                for (int fd = 0; fd < 1024; fd++)
                        if (fcntl(fd, F_GETFD) >= 0)
                                top = fd;
                CHECK(getrlimit(RLIMIT_NOFILE, &rl) == 0, "getrlimit");
                low = rl;
                /* no free number below the limit: the lowest free one */
                low.rlim_cur = (rlim_t)top + 1;
                for (int fd = 0; fd < top; fd++)
                        if (fcntl(fd, F_GETFD) < 0) {
                                low.rlim_cur = (rlim_t)fd;
                                break;
                        }
                kept[0] = 12345;
                n = -1;
                CHECK(setrlimit(RLIMIT_NOFILE, &low) == 0, "setrlimit %llu", (unsigned long long)low.rlim_cur);
                got = frame_reader_fill_fds(&r, sv[1], kept, 1, &n);
                CHECK(setrlimit(RLIMIT_NOFILE, &rl) == 0, "setrlimit back");
                CHECK(got == (long)sizeof(frame) && n == 1 && kept[0] == -1,
                      "EMFILE: the bytes, 1 counted, none stored (%ld, %d, fds[0] = %d)", got, n, kept[0]);
                if (kept[0] >= 0 && kept[0] != 12345)
                        close(kept[0]);
        }
        close(sv[0]);
        CHECK(frame_reader_fill_fds(&r, sv[1], kept, 1, &n) == 0 && n == 0, "EOF");
        close(sv[1]);
        frame_reader_free(&r);
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        test_splits();
        test_take();
        test_oversized();
        test_fd_roundtrip();
        test_exact_reserve();
        test_fill_fds();
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
