/* Length-prefixed protobuf framing; see frame.h. */
#include "frame.h"

#include <errno.h>
#include <stdlib.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

/* Reads are done in slices of this size, so a reader holds at most one
 * frame plus one slice; small frames (Hello, Stats) need one read(2). */
#define READ_SLICE (64u * 1024u)

void frame_put_header(uint8_t out[FRAME_HEADER_BYTES], uint32_t len)
{
        out[0] = (uint8_t)(len >> 24);
        out[1] = (uint8_t)(len >> 16);
        out[2] = (uint8_t)(len >> 8);
        out[3] = (uint8_t)len;
}

uint32_t frame_get_header(const uint8_t in[FRAME_HEADER_BYTES])
{
        return (uint32_t)in[0] << 24 | (uint32_t)in[1] << 16 | (uint32_t)in[2] << 8 |
               (uint32_t)in[3];
}

size_t frame_size(const BrdfEnvelope *env)
{
        return FRAME_HEADER_BYTES + brdfd__v1__envelope__get_packed_size(env);
}

long frame_encode_into(const BrdfEnvelope *env, uint32_t max_payload, uint8_t *buf, size_t cap)
{
        size_t n = brdfd__v1__envelope__get_packed_size(env);

        if (n > max_payload || n > FRAME_MAX_CEILING)
                return -EMSGSIZE;
        if (cap < FRAME_HEADER_BYTES + n)
                return -ENOBUFS;
        frame_put_header(buf, (uint32_t)n);
        brdfd__v1__envelope__pack(env, buf + FRAME_HEADER_BYTES);
        return (long)(FRAME_HEADER_BYTES + n);
}

int frame_encode(const BrdfEnvelope *env, uint32_t max_payload, uint8_t **ret_buf, size_t *ret_len)
{
        size_t n = frame_size(env);
        uint8_t *buf;
        long w;

        if (n - FRAME_HEADER_BYTES > max_payload || n - FRAME_HEADER_BYTES > FRAME_MAX_CEILING)
                return -EMSGSIZE;
        buf = malloc(n);
        if (!buf)
                return -ENOMEM;
        w = frame_encode_into(env, max_payload, buf, n);
        if (w < 0) {
                free(buf);
                return (int)w;
        }
        *ret_buf = buf;
        *ret_len = (size_t)w;
        return 0;
}

BrdfEnvelope *frame_decode(const uint8_t *payload, size_t len)
{
        return brdfd__v1__envelope__unpack(NULL, len, payload);
}

void frame_envelope_free(BrdfEnvelope *env)
{
        if (env)
                brdfd__v1__envelope__free_unpacked(env, NULL);
}

void frame_reader_init(struct frame_reader *r, uint32_t max_payload)
{
        memset(r, 0, sizeof(*r));
        r->max_payload = max_payload < FRAME_MAX_CEILING ? max_payload : FRAME_MAX_CEILING;
}

void frame_reader_free(struct frame_reader *r)
{
        free(r->buf);
        memset(r, 0, sizeof(*r));
}

/* Drops the frames already handed out, keeping the partial tail. */
static void reader_compact(struct frame_reader *r)
{
        if (r->consumed == 0)
                return;
        memmove(r->buf, r->buf + r->consumed, r->len - r->consumed);
        r->len -= r->consumed;
        r->consumed = 0;
}

/* Grows the buffer to hold at least want bytes. The caller has bounded
 * want by max_payload + header + READ_SLICE. */
static int reader_reserve(struct frame_reader *r, size_t want)
{
        uint8_t *nb;
        size_t cap;

        if (r->cap >= want)
                return 0;
        cap = r->cap ? r->cap : 4096;
        /* Doubling amortizes small growth; a frame whose header announced
         * more than twice the buffer (an image, an upload chunk) is held
         * exactly: a 750 KB image in 750 KB, not 1 MiB (fresh pages to
         * fault in, and brdfctl's heap on one huge page, not two). */
        if (want > cap * 2)
                cap = want;
        while (cap < want)
                cap *= 2;
        nb = realloc(r->buf, cap);
        if (!nb)
                return -ENOMEM;
        r->buf = nb;
        r->cap = cap;
        return 0;
}

/* How many bytes the reader wants next: the rest of the current frame when
 * its (valid) header is in, else one slice. */
static size_t reader_want(const struct frame_reader *r)
{
        size_t need = READ_SLICE;

        if (r->len >= FRAME_HEADER_BYTES) {
                uint32_t plen = frame_get_header(r->buf);

                if (plen <= r->max_payload && FRAME_HEADER_BYTES + (size_t)plen > r->len) {
                        need = FRAME_HEADER_BYTES + (size_t)plen - r->len;
                        /* The buffer holds the frame's end already: no
                         * slice beyond it (the read fills what is there),
                         * so a large frame's exact buffer is not doubled
                         * for its last few kilobytes. */
                        if (r->cap >= r->len + need)
                                return need;
                }
        }
        return need < READ_SLICE ? READ_SLICE : need;
}

long frame_reader_fill(struct frame_reader *r, int fd)
{
        size_t want;
        ssize_t n;
        int ret;

        reader_compact(r);
        want = reader_want(r);
        ret = reader_reserve(r, r->len + want);
        if (ret < 0)
                return ret;
        do
                n = read(fd, r->buf + r->len, r->cap - r->len);
        while (n < 0 && errno == EINTR);
        if (n < 0)
                return errno == EWOULDBLOCK ? -EAGAIN : -errno;
        r->len += (size_t)n;
        return (long)n;
}

/* Room for this many descriptors in one control message: more than any
 * caller keeps, so that a few extra ones are received (and closed) rather
 * than left to the kernel's truncation. */
#define FDS_CMSG_MAX 16

long frame_reader_fill_fds(struct frame_reader *r, int fd, int *fds, int max_fds, int *ret_nfds)
{
        union {
                struct cmsghdr h;
                char buf[CMSG_SPACE(FDS_CMSG_MAX * sizeof(int))];
        } cm;
        struct iovec iov;
        struct msghdr msg = { .msg_iov = &iov, .msg_iovlen = 1, .msg_control = cm.buf,
                              .msg_controllen = sizeof(cm.buf) };
        size_t want;
        ssize_t n;
        int ret, got = 0;

        *ret_nfds = 0;
        reader_compact(r);
        want = reader_want(r);
        ret = reader_reserve(r, r->len + want);
        if (ret < 0)
                return ret;
        iov.iov_base = r->buf + r->len;
        iov.iov_len = r->cap - r->len;
        do
                n = recvmsg(fd, &msg, MSG_CMSG_CLOEXEC | MSG_DONTWAIT);
        while (n < 0 && errno == EINTR);
        if (n < 0)
                return errno == EWOULDBLOCK ? -EAGAIN : -errno;
        for (struct cmsghdr *h = CMSG_FIRSTHDR(&msg); h; h = CMSG_NXTHDR(&msg, h)) {
                size_t k;

                if (h->cmsg_level != SOL_SOCKET || h->cmsg_type != SCM_RIGHTS)
                        continue;
                k = (h->cmsg_len - CMSG_LEN(0)) / sizeof(int);
                for (size_t i = 0; i < k; i++) {
                        int d;

                        memcpy(&d, CMSG_DATA(h) + i * sizeof(int), sizeof(d));
                        if (got < max_fds)
                                fds[got] = d;
                        else
                                close(d);
                        got++;
                }
        }
        if ((msg.msg_flags & MSG_CTRUNC) && got == 0) {
                /* Some came but none was installed: the kernel dropped
                 * them (no room in the control buffer, or this process is
                 * at RLIMIT_NOFILE, EMFILE). Counted, as -1: no descriptor
                 * for the caller to use or close. */
                if (max_fds > 0)
                        fds[0] = -1;
                got = 1;
        }
        *ret_nfds = got; /* fds holds the first min(got, max_fds) */
        r->len += (size_t)n;
        return (long)n;
}

int frame_reader_push(struct frame_reader *r, const void *data, size_t len)
{
        int ret;

        if (len == 0) /* nothing to add; a fresh reader has no buffer yet */
                return 0;
        reader_compact(r);
        ret = reader_reserve(r, r->len + len);
        if (ret < 0)
                return ret;
        memcpy(r->buf + r->len, data, len);
        r->len += len;
        return 0;
}

int frame_reader_next(struct frame_reader *r, const uint8_t **ret_payload, uint32_t *ret_len)
{
        size_t avail = r->len - r->consumed;
        const uint8_t *p;
        uint32_t plen;

        /* Checked before any arithmetic on buf, which is NULL until the
         * first byte arrives (NULL + 0 is undefined behaviour in C). */
        if (avail < FRAME_HEADER_BYTES)
                return 0;
        p = r->buf + r->consumed;
        plen = frame_get_header(p);
        if (plen > r->max_payload)
                return -EMSGSIZE;
        if (avail < FRAME_HEADER_BYTES + (size_t)plen)
                return 0;
        *ret_payload = p + FRAME_HEADER_BYTES;
        *ret_len = plen;
        r->consumed += FRAME_HEADER_BYTES + (size_t)plen;
        return 1;
}

void *frame_reader_take(struct frame_reader *r, const uint8_t *p, size_t len)
{
        uintptr_t b = (uintptr_t)r->buf, q = (uintptr_t)p;
        size_t tail;
        uint8_t *rest = NULL, *buf, *shrunk;

        /* The handed-out frames end at consumed. */
        if (!r->buf || len == 0 || q < b || q - b > r->consumed || len > r->consumed - (q - b))
                return NULL;
        tail = r->len - r->consumed;
        if (tail > 0) {
                rest = malloc(tail);
                if (!rest)
                        return NULL;
                memcpy(rest, r->buf + r->consumed, tail);
        }
        buf = r->buf;
        memmove(buf, p, len);
        r->buf = rest;
        r->len = r->cap = tail;
        r->consumed = 0;
        shrunk = realloc(buf, len);
        return shrunk ? shrunk : buf;
}

int frame_reader_partial(const struct frame_reader *r)
{
        return r->len > r->consumed;
}

int frame_write_all(int fd, const void *buf, size_t len)
{
        const uint8_t *p = buf;

        while (len > 0) {
                ssize_t n = write(fd, p, len);

                if (n < 0) {
                        if (errno == EINTR)
                                continue;
                        return -errno;
                }
                p += n;
                len -= (size_t)n;
        }
        return 0;
}

int frame_send(int fd, const BrdfEnvelope *env, uint32_t max_payload)
{
        uint8_t *buf;
        size_t len;
        int ret;

        ret = frame_encode(env, max_payload, &buf, &len);
        if (ret < 0)
                return ret;
        ret = frame_write_all(fd, buf, len);
        free(buf);
        return ret;
}

static int read_exact(int fd, uint8_t *p, size_t len)
{
        while (len > 0) {
                ssize_t n = read(fd, p, len);

                if (n < 0) {
                        if (errno == EINTR)
                                continue;
                        return -errno;
                }
                if (n == 0)
                        return -ECONNRESET;
                p += n;
                len -= (size_t)n;
        }
        return 0;
}

int frame_recv(int fd, uint32_t max_payload, BrdfEnvelope **ret)
{
        uint8_t hdr[FRAME_HEADER_BYTES], *payload;
        BrdfEnvelope *env;
        uint32_t plen;
        int r;

        r = read_exact(fd, hdr, sizeof(hdr));
        if (r < 0)
                return r;
        plen = frame_get_header(hdr);
        if (plen > max_payload || plen > FRAME_MAX_CEILING)
                return -EMSGSIZE;
        payload = malloc(plen ? plen : 1);
        if (!payload)
                return -ENOMEM;
        r = read_exact(fd, payload, plen);
        if (r < 0) {
                free(payload);
                return r;
        }
        env = frame_decode(payload, plen);
        free(payload);
        if (!env)
                return -EBADMSG;
        *ret = env;
        return 0;
}

const char *frame_body_name(int body_case)
{
        switch (body_case) {
        case BRDFD__V1__ENVELOPE__BODY_HELLO: return "hello";
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_BEGIN: return "upload_begin";
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_CHUNK: return "upload_chunk";
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_END: return "upload_end";
        case BRDFD__V1__ENVELOPE__BODY_RENDER: return "render";
        case BRDFD__V1__ENVELOPE__BODY_CANCEL: return "cancel";
        case BRDFD__V1__ENVELOPE__BODY_COMPARE: return "compare";
        case BRDFD__V1__ENVELOPE__BODY_STATS: return "stats";
        case BRDFD__V1__ENVELOPE__BODY_HEALTH: return "health";
        case BRDFD__V1__ENVELOPE__BODY_DROP_SCENE: return "drop_scene";
        case BRDFD__V1__ENVELOPE__BODY_HELLO_REPLY: return "hello_reply";
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_REPLY: return "upload_reply";
        case BRDFD__V1__ENVELOPE__BODY_PROGRESS: return "progress";
        case BRDFD__V1__ENVELOPE__BODY_IMAGE_HEADER: return "image_header";
        case BRDFD__V1__ENVELOPE__BODY_IMAGE_CHUNK: return "image_chunk";
        case BRDFD__V1__ENVELOPE__BODY_RENDER_DONE: return "render_done";
        case BRDFD__V1__ENVELOPE__BODY_CANCEL_REPLY: return "cancel_reply";
        case BRDFD__V1__ENVELOPE__BODY_COMPARE_REPLY: return "compare_reply";
        case BRDFD__V1__ENVELOPE__BODY_STATS_REPLY: return "stats_reply";
        case BRDFD__V1__ENVELOPE__BODY_HEALTH_REPLY: return "health_reply";
        case BRDFD__V1__ENVELOPE__BODY_DROP_SCENE_REPLY: return "drop_scene_reply";
        case BRDFD__V1__ENVELOPE__BODY_ERROR: return "error";
        case BRDFD__V1__ENVELOPE__BODY_PREVIEW: return "preview";
        }
        return "none";
}
