/* Framing for the brdfd protocol, shared by the daemon and the clients.
 *
 * A frame is a 4-byte big-endian payload length followed by the payload,
 * one serialized brdfd.v1.Envelope (proto/brdfd.proto). The length is
 * checked against the reader's maximum BEFORE any buffer is grown for the
 * payload, so a hostile length prefix costs nothing.
 *
 * Two styles:
 *   - incremental (event loops): struct frame_reader accumulates bytes from
 *     a non-blocking fd and hands out complete payloads;
 *   - blocking (simple clients, tests): frame_send() / frame_recv().
 *
 * Functions return 0 (or a count) on success and a negative errno on
 * failure; ret_ outputs are untouched on failure. */
#ifndef BRDFD_PROTO_FRAME_H
#define BRDFD_PROTO_FRAME_H

#include <stddef.h>
#include <stdint.h>

#include "brdfd.pb-c.h"

#define BRDFD_PROTOCOL_VERSION 1u
#define FRAME_HEADER_BYTES 4u
/* Default maximum payload size; both sides may configure a smaller one.
 * The daemon announces its own in HelloReply.limits.max_frame_bytes. */
#define FRAME_MAX_DEFAULT (4u << 20)
/* Hard ceiling of any configuration: lengths above are always rejected. */
#define FRAME_MAX_CEILING (64u << 20)

typedef Brdfd__V1__Envelope BrdfEnvelope;

/* ---- encoding ------------------------------------------------------------ */

/* Size of the frame (header + payload) env encodes to. */
size_t frame_size(const BrdfEnvelope *env);

/* Serializes env as one frame into a malloc'ed buffer (*ret_buf, *ret_len
 * = header + payload). -EMSGSIZE if the payload would exceed max_payload,
 * -ENOMEM. The caller frees *ret_buf. */
int frame_encode(const BrdfEnvelope *env, uint32_t max_payload, uint8_t **ret_buf,
                 size_t *ret_len);

/* Serializes env into buf (capacity cap, at least frame_size(env)); returns
 * the number of bytes written or -ENOBUFS / -EMSGSIZE. */
long frame_encode_into(const BrdfEnvelope *env, uint32_t max_payload, uint8_t *buf,
                       size_t cap);

/* Decodes one payload; NULL when it is not a valid Envelope (malformed).
 * Free with frame_envelope_free(). */
BrdfEnvelope *frame_decode(const uint8_t *payload, size_t len);
void frame_envelope_free(BrdfEnvelope *env);

/* Writes the big-endian length prefix; reads it back. */
void frame_put_header(uint8_t out[FRAME_HEADER_BYTES], uint32_t len);
uint32_t frame_get_header(const uint8_t in[FRAME_HEADER_BYTES]);

/* ---- incremental reader ---------------------------------------------------- */

struct frame_reader {
        uint8_t *buf;
        size_t len;      /* bytes held */
        size_t cap;
        size_t consumed; /* bytes of frames already handed out, dropped on next fill */
        uint32_t max_payload;
};

void frame_reader_init(struct frame_reader *r, uint32_t max_payload);
void frame_reader_free(struct frame_reader *r);

/* One read(2) from fd into the reader. Returns the byte count read (> 0),
 * 0 on end of file, -EAGAIN when nothing is available, another negative
 * errno on error. Never reads more than one frame plus header ahead. */
long frame_reader_fill(struct frame_reader *r, int fd);

/* The same with recvmsg(2) on a Unix socket: descriptors that came with
 * the bytes (SCM_RIGHTS, received close-on-exec) are stored in fds, at
 * most max_fds of them; any beyond max_fds, and any of a truncated
 * control message, are closed. *ret_nfds counts every one that came (so
 * a caller that keeps none still learns that some did); fds holds the
 * first min(*ret_nfds, max_fds). When some came and the kernel could
 * install none (a truncated control message, or this process at
 * RLIMIT_NOFILE: EMFILE), *ret_nfds is 1 and fds[0] is -1.
 * The caller owns (closes) the ones stored that are >= 0. */
long frame_reader_fill_fds(struct frame_reader *r, int fd, int *fds, int max_fds, int *ret_nfds);

/* Appends bytes from memory (for fuzzers and tests). -ENOMEM. */
int frame_reader_push(struct frame_reader *r, const void *data, size_t len);

/* Hands out the next complete frame: returns 1 and sets *ret_payload,
 * *ret_len (valid until the next fill/push/next call); 0 when more bytes
 * are needed; -EMSGSIZE when the length prefix exceeds max_payload (the
 * stream cannot be resynchronized: close it after replying). */
int frame_reader_next(struct frame_reader *r, const uint8_t **ret_payload, uint32_t *ret_len);

/* The len bytes at p, which lie in a payload frame_reader_next handed out
 * (since the last fill or push), as a malloc'ed buffer of their own (free
 * it): the reader's own buffer, the bytes moved to its start, so that no
 * fresh memory is touched for a large payload (an image); the reader
 * keeps the bytes after the frames handed out in a buffer of their own,
 * and every payload pointer it gave is invalid. NULL (the reader
 * unchanged) when the bytes are not all in what was handed out, len is 0,
 * or out of memory. */
void *frame_reader_take(struct frame_reader *r, const uint8_t *p, size_t len);

/* True while part of a frame (header or payload) is buffered: used for the
 * slow-loris timeout. */
int frame_reader_partial(const struct frame_reader *r);

/* ---- blocking helpers ------------------------------------------------------ */

/* Writes all of buf, retrying on EINTR/short writes. -EPIPE etc. */
int frame_write_all(int fd, const void *buf, size_t len);

/* Encodes env and writes the frame. */
int frame_send(int fd, const BrdfEnvelope *env, uint32_t max_payload);

/* Reads exactly one frame and decodes it. -ECONNRESET on EOF (also mid
 * frame), -EMSGSIZE for a length over max_payload, -EBADMSG for a payload
 * that does not decode. *ret is freed with frame_envelope_free(). */
int frame_recv(int fd, uint32_t max_payload, BrdfEnvelope **ret);

/* Name of an Envelope body case ("hello", "render", ...), "none" when not
 * set, for logs and error messages. */
const char *frame_body_name(int body_case);

#endif
