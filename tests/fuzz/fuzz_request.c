/* Fuzz target 1: bytes a client sends -> frames -> Envelope -> validated
 * request, through the daemon's own code: proto/frame.c (incremental
 * reader, decode, encode), protobuf-c unpacking, daemon/upload.c (Begin,
 * Chunk, End: limits, offsets, index ranges, finiteness, scene id) and
 * daemon/job.c (RenderRequest/CompareRequest conversion, inline scenes),
 * daemon/cache.c (scene id parsing), and for small uploads the render
 * core's scene_create (Embree build), as the daemon's build job does.
 *
 * The daemon has no single pure "bytes -> validated request" entry point
 * (handlers.c mixes validation with replies on a live connection), so the
 * dispatch below restates handlers.c's state machine: Hello first, one
 * upload per connection, an aborted upload until the next Begin. The
 * validation itself is the daemon's.
 *
 * Invariants checked (abort = a crash the fuzzer keeps):
 *   - the reader hands out exactly the frames the length prefixes say, and
 *     rejects a prefix over the maximum instead of buffering it;
 *   - a decoded Envelope re-encodes and decodes again to the same size;
 *   - every rejected request names what is wrong (message and field);
 *   - a parsed scene id formats back to the same lowercase hex. */
#include <ctype.h>
#include <errno.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>

#include "harness.h"

#include "cache.h"
#include "config.h"
#include "frame.h"
#include "job.h"
#include "scene.h"
#include "server.h"
#include "upload.h"

/* Small enough that the fuzzer cannot make us allocate much, large enough
 * for a frame with a few thousand floats. */
#define FUZZ_MAX_FRAME (256u * 1024u)
/* Uploads up to this many triangles are also built with Embree. */
#define FUZZ_BUILD_MAX_TRIANGLES 2000u

static struct brdfd_config cfg;
static struct render_device *dev;

struct fuzz_conn {
        bool hello_done;
        struct upload *up;
        uint64_t up_id;
};

int LLVMFuzzerInitialize(int *argc, char ***argv)
{
        struct core_error err = { 0 };

        config_init(&cfg);
        /* Smaller limits than the defaults, so limit checks are reachable
         * with inputs of a few kilobytes; the checks are the same code. */
        cfg.max_vertices = 1u << 16;
        cfg.max_triangles = 1u << 16;
        cfg.max_meshes = 64;
        cfg.max_spheres = 1024;
        cfg.max_chunk_elements = 1u << 14;
        cfg.max_width = 512;
        cfg.max_height = 512;
        cfg.max_frame_bytes = FUZZ_MAX_FRAME;
        cfg.cache_budget_mb = 64;
        cfg.render_threads = 1;
        if (render_device_new("threads=1", &dev, &err) < 0) {
                fprintf(stderr, "render_device_new: %s\n", err.msg);
                dev = NULL; /* uploads are then validated but not built */
        }
        return 0;
}

/* A rejected request must say what is wrong; -ENOMEM is the one failure
 * without a field (handlers.c answers it ERROR_INTERNAL). */
static void check_rejection(int r, const struct upload_error *ue, const char *what)
{
        FUZZ_CHECK(r < 0, "%s returned %d", what, r);
        if (r == -ENOMEM)
                return;
        FUZZ_CHECK(ue->code != 0, "%s: error code 0 (message \"%s\")", what, ue->msg);
        FUZZ_CHECK(ue->msg[0] != '\0', "%s: empty error message", what);
        FUZZ_CHECK(ue->field[0] != '\0', "%s: error names no field (message \"%s\")", what,
                   ue->msg);
}

/* protobuf-c 1.4 accepts a key for field number 0 when the key varint is
 * written in more than one byte ("81 00"), keeps it as an unknown field,
 * and re-packs it canonically ("01"), which its own decoder then rejects.
 * Field 0 is invalid protobuf; the daemon ignores unknown fields, so this
 * is harmless here (an upstream quirk, docs/reliability-findings.md #8).
 * True when msg or any message inside it holds such a field. */
static bool has_field0(const ProtobufCMessage *msg)
{
        const ProtobufCMessageDescriptor *d;

        if (!msg)
                return false;
        for (unsigned i = 0; i < msg->n_unknown_fields; i++)
                if (msg->unknown_fields[i].tag == 0)
                        return true;
        d = msg->descriptor;
        for (unsigned i = 0; i < d->n_fields; i++) {
                const ProtobufCFieldDescriptor *f = &d->fields[i];
                const char *base = (const char *)msg;

                if (f->type != PROTOBUF_C_TYPE_MESSAGE)
                        continue;
                if (f->label == PROTOBUF_C_LABEL_REPEATED) {
                        size_t n = *(const size_t *)(base + f->quantifier_offset);
                        ProtobufCMessage *const *arr = *(ProtobufCMessage *const *const *)(base + f->offset);

                        for (size_t k = 0; k < n; k++)
                                if (has_field0(arr[k]))
                                        return true;
                        continue;
                }
                if ((f->flags & PROTOBUF_C_FIELD_FLAG_ONEOF) &&
                    *(const uint32_t *)(base + f->quantifier_offset) != f->id)
                        continue;
                if (has_field0(*(ProtobufCMessage *const *)(base + f->offset)))
                        return true;
        }
        return false;
}

static void check_roundtrip(const BrdfEnvelope *env)
{
        BrdfEnvelope *again;
        uint8_t *buf;
        size_t len;
        int r;

        r = frame_encode(env, FRAME_MAX_CEILING, &buf, &len);
        FUZZ_CHECK(r == 0, "re-encoding a decoded envelope failed: %d", r);
        FUZZ_CHECK(frame_get_header(buf) == len - FRAME_HEADER_BYTES, "header %u != payload %zu",
                   frame_get_header(buf), len - FRAME_HEADER_BYTES);
        again = frame_decode(buf + FRAME_HEADER_BYTES, len - FRAME_HEADER_BYTES);
        if (!again && has_field0(&env->base)) {
                free(buf);
                return;
        }
        if (!again) {
                fprintf(stderr, "%s re-encoded as %zu bytes:", frame_body_name(env->body_case),
                        len - FRAME_HEADER_BYTES);
                for (size_t i = FRAME_HEADER_BYTES; i < len && i < 256; i++)
                        fprintf(stderr, " %02x", buf[i]);
                fputc('\n', stderr);
        }
        FUZZ_CHECK(again != NULL, "a re-encoded envelope does not decode");
        FUZZ_CHECK(again->body_case == env->body_case, "body %d became %d", env->body_case,
                   again->body_case);
        FUZZ_CHECK(frame_size(again) == len, "size changed across a round trip");
        frame_envelope_free(again);
        free(buf);
}

static void check_scene_id(const char *hex)
{
        uint8_t id[SCENE_ID_BYTES];
        char back[SCENE_ID_HEX];

        if (!hex || cache_parse_id(hex, id) < 0)
                return;
        cache_format_id(id, back);
        for (size_t i = 0; hex[i]; i++)
                FUZZ_CHECK(i < sizeof(back) && tolower((unsigned char)hex[i]) == back[i],
                           "scene id \"%s\" formats back as \"%s\"", hex, back);
}

/* What the daemon's build job does with a finished upload. */
static void build_upload(const struct upload *u)
{
        struct scene_mesh_desc *md = NULL;
        struct scene_spheres_desc *sets = NULL;
        struct scene_limits lim;
        struct scene_desc desc;
        struct core_error err = { 0 };
        struct scene *sc = NULL;
        float *fl = NULL, *pos = NULL;
        double origin[3];
        uint64_t tris = 0;
        int r;

        for (uint32_t i = 0; i < u->n_meshes; i++)
                tris += u->meshes[i].triangle_count;
        if (!dev || tris > FUZZ_BUILD_MAX_TRIANGLES || u->n_spheres > FUZZ_BUILD_MAX_TRIANGLES)
                return;
        upload_scene_origin(u, origin);
        if (upload_scene_desc(u, origin, &desc, &md, &sets, &fl, &pos) < 0)
                return;
        upload_scene_limits(&cfg, &lim);
        r = scene_create(dev, &desc, &lim, &sc, NULL, &err);
        if (r == 0)
                scene_free(sc);
        else
                FUZZ_CHECK(err.msg[0] != '\0', "scene_create failed (%d) without a message", r);
        free(md);
        free(sets);
        free(fl);
        free(pos);
}

static void on_upload_begin(struct fuzz_conn *c, uint64_t id, const Brdfd__V1__UploadSceneBegin *b)
{
        struct upload_error ue = { 0 };
        struct upload *u = NULL;
        int r;

        if (c->up)
                return; /* ERROR_BUSY: one upload per connection */
        check_scene_id(b->expected_scene_id);
        r = upload_begin(b, &cfg, &u, &ue);
        if (r < 0) {
                check_rejection(r, &ue, "upload_begin");
                return;
        }
        c->up = u;
        c->up_id = id;
}

static void drop_upload(struct fuzz_conn *c)
{
        upload_free(c->up);
        c->up = NULL;
}

static void on_upload_chunk(struct fuzz_conn *c, uint64_t id, const Brdfd__V1__UploadSceneChunk *ch)
{
        struct upload_error ue = { 0 };
        int r;

        if (!c->up || id != c->up_id)
                return; /* ERROR_PROTOCOL */
        r = upload_chunk(c->up, ch, &cfg, &ue);
        if (r < 0) {
                check_rejection(r, &ue, "upload_chunk");
                drop_upload(c); /* a bad chunk aborts the upload */
        }
}

static void on_upload_end(struct fuzz_conn *c, uint64_t id)
{
        struct upload_error ue = { 0 };
        int r;

        if (!c->up || id != c->up_id)
                return;
        r = upload_finish(c->up, &ue);
        if (r < 0)
                check_rejection(r, &ue, "upload_finish");
        else
                build_upload(c->up);
        drop_upload(c);
}

static void prepare_render(const Brdfd__V1__RenderRequest *rr, const char *prefix)
{
        struct upload_error ue = { 0 };
        struct job *j;
        int r;

        if (!rr)
                return;
        if (rr->scene_case == BRDFD__V1__RENDER_REQUEST__SCENE_SCENE_ID)
                check_scene_id(rr->scene_id);
        j = calloc(1, sizeof(*j));
        if (!j)
                return;
        r = job_prepare_render(j, rr, prefix, &cfg, &ue);
        if (r < 0)
                check_rejection(r, &ue, "job_prepare_render");
        else if (j->upload)
                build_upload(j->upload);
        job_render_free(&j->r);
        upload_free(j->upload);
        free(j);
}

static void on_compare(const Brdfd__V1__CompareRequest *cr)
{
        struct upload_error ue = { 0 };
        int ev, nz, r;

        prepare_render(cr->render, "compare.render");
        r = job_prepare_shading(cr->a, "compare.a", &cfg, &ev, &nz, &ue);
        if (r < 0)
                check_rejection(r, &ue, "job_prepare_shading(a)");
        memset(&ue, 0, sizeof(ue));
        r = job_prepare_shading(cr->b, "compare.b", &cfg, &ev, &nz, &ue);
        if (r < 0)
                check_rejection(r, &ue, "job_prepare_shading(b)");
}

static void dispatch(struct fuzz_conn *c, const BrdfEnvelope *env)
{
        if (!c->hello_done) {
                /* Anything before Hello gets ERROR_HANDSHAKE. */
                if (env->body_case == BRDFD__V1__ENVELOPE__BODY_HELLO &&
                    env->hello->protocol_version == BRDFD_PROTOCOL_VERSION)
                        c->hello_done = true;
                return;
        }
        switch (env->body_case) {
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_BEGIN:
                on_upload_begin(c, env->request_id, env->upload_begin);
                break;
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_CHUNK:
                on_upload_chunk(c, env->request_id, env->upload_chunk);
                break;
        case BRDFD__V1__ENVELOPE__BODY_UPLOAD_END:
                on_upload_end(c, env->request_id);
                break;
        case BRDFD__V1__ENVELOPE__BODY_RENDER:
                prepare_render(env->render, "render");
                break;
        case BRDFD__V1__ENVELOPE__BODY_COMPARE:
                on_compare(env->compare);
                break;
        case BRDFD__V1__ENVELOPE__BODY_DROP_SCENE:
                check_scene_id(env->drop_scene->scene_id);
                break;
        case BRDFD__V1__ENVELOPE__BODY_CANCEL:
                if (c->up && env->cancel->target_request_id == c->up_id)
                        drop_upload(c);
                break;
        default:
                break;
        }
        (void)frame_body_name(env->body_case);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
        struct fuzz_conn c = { 0 };
        struct frame_reader rd;
        const uint8_t *payload;
        size_t consumed = 0;
        uint32_t plen;
        int r;

        frame_reader_init(&rd, FUZZ_MAX_FRAME);
        /* Two pushes, split where the first byte says, so frames straddling
         * reads are exercised as with a real socket. */
        size_t split = size ? (size_t)data[0] * size / 256u : 0;
        /* No zero-length pushes: frame_reader_push(len 0) on an empty reader
         * is memcpy(NULL, ..., 0), undefined behaviour UBSan reports
         * (docs/reliability-findings.md #1); the daemon only uses fill(),
         * which never appends 0 bytes. */
        if (split > 0 && frame_reader_push(&rd, data, split) < 0)
                goto out;
        for (int pass = 0; pass < 2; pass++) {
                /* frame_reader_next() on a reader that never got a byte does
                 * NULL + 0 pointer arithmetic (UB; findings #1). The daemon
                 * only calls it after a successful fill. */
                while ((r = rd.buf ? frame_reader_next(&rd, &payload, &plen) : 0) == 1) {
                        BrdfEnvelope *env;

                        consumed += FRAME_HEADER_BYTES + plen;
                        env = frame_decode(payload, plen);
                        if (!env)
                                continue; /* ERROR_MALFORMED, connection stays */
                        check_roundtrip(env);
                        dispatch(&c, env);
                        frame_envelope_free(env);
                }
                if (r == -EMSGSIZE) {
                        /* The daemon answers FRAME_TOO_LARGE and closes. */
                        FUZZ_CHECK(rd.len - rd.consumed >= FRAME_HEADER_BYTES,
                                   "EMSGSIZE without a header");
                        FUZZ_CHECK(frame_get_header(rd.buf + rd.consumed) > FUZZ_MAX_FRAME,
                                   "EMSGSIZE for an allowed length");
                        break;
                }
                FUZZ_CHECK(r == 0, "frame_reader_next returned %d", r);
                if (pass == 0 && size > split && frame_reader_push(&rd, data + split, size - split) < 0)
                        break;
        }
        FUZZ_CHECK(consumed <= size, "handed out %zu bytes of %zu", consumed, size);
out:
        drop_upload(&c);
        frame_reader_free(&rd);
        return 0;
}
