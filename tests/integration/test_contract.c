/* Integration: proto/brdfd.proto and proto/PROTOCOL.md against the real
 * daemon, read as an integrator writing a client in another language would
 * read them. Each test pins one statement of the documents:
 *   - defaults: no Output message = half pixels, like Output{};
 *   - the ambient term is ambient * kd (a closed-form pixel), ka refused;
 *   - every name the proto comments give as an example is one the daemon
 *     lists in HelloReply; the limits table of PROTOCOL.md and the Limits
 *     message name the same limits, and HelloReply fills every one;
 *   - an ERROR_LIMIT names the limit by its Limits field name;
 *   - request id 0 is an ordinary, cancellable id;
 *   - anything before Hello (an empty frame too) is ERROR_HANDSHAKE;
 *   - expected_scene_id is verified (header against the cached scene,
 *     computed id against the claim);
 *   - queue positions (0 = running, k = k - 1 ahead) and
 *     max_queue_per_client counting running renders too;
 *   - unknown enum values refused with the field named;
 *   - camera size errors name the real values.
 * Pixels are read from the EXR by a small independent parser of
 * uncompressed scanline files (the OpenEXR file layout), not by the
 * daemon's code. argv: brdfd, proto/brdfd.proto, proto/PROTOCOL.md. */
#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

static struct daemon_proc D;
static const char *proto_path, *protocol_md_path;
static char scene_id[65];

/* ---- helpers ---- */

static void send_body(int fd, uint64_t id, int body_case, void *msg)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = body_case;
        env.hello = msg; /* every body member is a pointer in the same union */
        CHECK(tc_send(fd, &env) == 0, "send %s", frame_body_name(body_case));
}

static int connect_hello(void)
{
        int fd = tc_connect(D.sock);

        CHECK(fd >= 0, "connect: %s", strerror(-fd));
        CHECK(fd < 0 || tc_hello(fd), "hello");
        return fd;
}

/* Receives frames until an Error for id; returns it (caller frees). */
static Env *expect_error_env(int fd, uint64_t id)
{
        for (;;) {
                Env *e = tc_recv(fd);

                if (!e) {
                        fprintf(stderr, "expected an error for %llu: closed/timeout\n", (unsigned long long)id);
                        return NULL;
                }
                if (e->request_id == id && e->body_case == B(ERROR))
                        return e;
                if (e->request_id == id && e->body_case != B(PROGRESS)) {
                        fprintf(stderr, "expected an error for %llu, got %s\n", (unsigned long long)id,
                                frame_body_name(e->body_case));
                        frame_envelope_free(e);
                        return NULL;
                }
                frame_envelope_free(e);
        }
}

/* An Error with code and exactly this field. */
static bool expect_field(int fd, uint64_t id, int code, const char *field)
{
        Env *e = expect_error_env(fd, id);
        bool ok = e && (int)e->error->code == code && strcmp(e->error->field, field) == 0;

        if (e && !ok)
                fprintf(stderr, "request %llu: wanted error %d field \"%s\", got %d field \"%s\": %s\n",
                        (unsigned long long)id, code, field, e->error->code, e->error->field,
                        e->error->message);
        frame_envelope_free(e);
        return ok;
}

static Env *hello_reply(int fd)
{
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;

        h.protocol_version = 1;
        send_body(fd, 3, B(HELLO), &h);
        return tc_expect(fd, 3, B(HELLO_REPLY));
}

static bool listed(char **names, size_t n, const char *name)
{
        for (size_t i = 0; i < n; i++)
                if (strcmp(names[i], name) == 0)
                        return true;
        return false;
}

/* ---- an independent reader of uncompressed scanline OpenEXR files ---- */

struct exr_view {
        int32_t xmin, ymin, xmax, ymax;
        int compression;
        unsigned n_ch;
        char ch_name[16][32];
        int ch_type[16]; /* 0 uint, 1 half, 2 float */
        const uint8_t *data;
        size_t len, chunks; /* offset of the offset table's end */
};

static uint32_t rd32(const uint8_t *p)
{
        return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint64_t rd64(const uint8_t *p)
{
        return (uint64_t)rd32(p) | (uint64_t)rd32(p + 4) << 32;
}

static float half_to_float(uint16_t h)
{
        int s = h >> 15, e = (h >> 10) & 31, m = h & 1023;
        float v;

        if (e == 0)
                v = ldexpf((float)m, -24);
        else if (e == 31)
                v = m ? NAN : INFINITY;
        else
                v = ldexpf((float)(m | 1024), e - 25);
        return s ? -v : v;
}

static int parse_chlist(struct exr_view *x, const uint8_t *p, size_t size)
{
        size_t o = 0;

        while (o < size && p[o] && x->n_ch < 16) {
                size_t n = strnlen((const char *)p + o, size - o);

                if (n >= 32 || o + n + 1 + 16 > size)
                        return -EINVAL;
                memcpy(x->ch_name[x->n_ch], p + o, n + 1);
                o += n + 1;
                x->ch_type[x->n_ch++] = (int)rd32(p + o);
                o += 16; /* type, pLinear + 3 reserved, xSampling, ySampling */
        }
        return 0;
}

static int exr_open(struct exr_view *x, const uint8_t *d, size_t len)
{
        size_t o = 8;

        memset(x, 0, sizeof(*x));
        x->compression = -1;
        /* magic, version 2, flags: not tiled (0x200), deep (0x800) or
         * multi-part (0x1000); long names (0x400) are fine */
        if (len < 8 || rd32(d) != 20000630u || d[4] != 2 || (d[5] & 0x1a))
                return -EINVAL;
        while (o < len && d[o]) {
                const char *name = (const char *)d + o, *type;
                uint32_t size;

                o += strnlen(name, len - o) + 1;
                type = (const char *)d + o;
                o += strnlen(type, len - o) + 1;
                if (o + 4 > len)
                        return -EINVAL;
                size = rd32(d + o);
                o += 4;
                if (o + size > len)
                        return -EINVAL;
                if (strcmp(name, "dataWindow") == 0 && size == 16) {
                        x->xmin = (int32_t)rd32(d + o);
                        x->ymin = (int32_t)rd32(d + o + 4);
                        x->xmax = (int32_t)rd32(d + o + 8);
                        x->ymax = (int32_t)rd32(d + o + 12);
                } else if (strcmp(name, "compression") == 0 && size == 1) {
                        x->compression = d[o];
                } else if (strcmp(name, "channels") == 0 && parse_chlist(x, d + o, size) < 0) {
                        return -EINVAL;
                }
                o += size;
        }
        x->data = d;
        x->len = len;
        x->chunks = o + 1;
        return x->n_ch && x->xmax >= x->xmin && x->ymax >= x->ymin ? 0 : -EINVAL;
}

/* The value of channel `name` at pixel (px, py), NAN when not readable
 * (only uncompressed files: one scanline per chunk). */
static float exr_pixel(const struct exr_view *x, const char *name, int px, int py)
{
        int w = x->xmax - x->xmin + 1, line = py - x->ymin;
        size_t off, o;

        if (x->compression != 0 || line < 0 || line > x->ymax - x->ymin || px < 0 || px >= w)
                return NAN;
        if (x->chunks + 8 * ((size_t)line + 1) > x->len)
                return NAN;
        off = rd64(x->data + x->chunks + 8 * (size_t)line);
        if (off + 8 > x->len || (int32_t)rd32(x->data + off) != py)
                return NAN;
        o = off + 8;
        for (unsigned c = 0; c < x->n_ch; c++) {
                size_t sz = x->ch_type[c] == 1 ? 2 : 4;

                if (strcmp(x->ch_name[c], name) == 0) {
                        const uint8_t *p = x->data + o + sz * (size_t)px;
                        float f;

                        if (p + sz > x->data + x->len)
                                return NAN;
                        if (sz == 2)
                                return half_to_float((uint16_t)(p[0] | p[1] << 8));
                        if (x->ch_type[c] == 0)
                                return (float)rd32(p);
                        uint32_t u = rd32(p);
                        memcpy(&f, &u, 4);
                        return f;
                }
                o += sz * (size_t)w;
        }
        return NAN;
}

static int exr_channel_type(const struct exr_view *x, const char *name)
{
        for (unsigned c = 0; c < x->n_ch; c++)
                if (strcmp(x->ch_name[c], name) == 0)
                        return x->ch_type[c];
        return -1;
}

/* ---- tests ---- */

static void upload_scene(void)
{
        int fd = connect_hello();
        struct tc_mesh m;
        Env *r;

        tc_mesh_grid(&m, 4, 0.0f);
        r = tc_upload(fd, 2, &m, 4096);
        CHECK(r != NULL, "upload");
        if (r)
                snprintf(scene_id, sizeof(scene_id), "%s", r->upload_reply->scene_id);
        frame_envelope_free(r);
        tc_mesh_free(&m);
        close(fd);
}

/* No Output message, Output{} and PIXEL_HALF are all half; PIXEL_FLOAT is
 * float; an unknown PixelFormat is refused naming the field. */
static void test_output_default(void)
{
        int fd = connect_hello();
        struct tc_render t;
        struct exr_view x;
        uint8_t *img;
        size_t len;

        for (int k = 0; k < 3; k++) {
                tc_render_init(&t, scene_id, "phong", 20, 16, 12);
                if (k == 0) {
                        t.rr.output = NULL;
                } else {
                        brdfd__v1__output__init(&t.out);
                        if (k == 2)
                                t.out.format = BRDFD__V1__PIXEL_FORMAT__PIXEL_FLOAT;
                }
                tc_send_render(fd, 10 + k, &t);
                img = tc_collect_image(fd, 10 + k, &len, NULL);
                CHECK(img, "render %d", k);
                /* Default compression (zip): the header is still readable. */
                if (img) {
                        CHECK(exr_open(&x, img, len) == 0, "EXR header of render %d", k);
                        CHECK(exr_channel_type(&x, "R") == (k == 2 ? 2 : 1),
                              "%s: channel R has pixel type %d, wanted %s",
                              k == 0 ? "no Output message" : k == 1 ? "Output{}" : "PIXEL_FLOAT",
                              exr_channel_type(&x, "R"), k == 2 ? "float (2)" : "half (1)");
                }
                free(img);
        }
        tc_render_init(&t, scene_id, "phong", 20, 16, 12);
        t.out.format = (Brdfd__V1__PixelFormat)7;
        tc_send_render(fd, 20, &t);
        CHECK(expect_field(fd, 20, EC(INVALID_ARGUMENT), "render.output.format"), "PixelFormat 7 refused");
        close(fd);
}

/* No lights: every pixel on the plane is exactly ambient * kd (the
 * documented ambient term); a non-zero ka is refused, not ignored. */
static void test_ambient(void)
{
        int fd = connect_hello();
        Brdfd__V1__Color ka = BRDFD__V1__COLOR__INIT;
        struct tc_render t;
        struct exr_view x;
        uint8_t *img;
        size_t len;

        tc_render_init(&t, scene_id, "blinn-ndf", 50, 16, 16);
        t.rr.n_lights = 0;
        t.kd.r = 0.5, t.kd.g = 0.25, t.kd.b = 0.125;
        t.ks.r = t.ks.g = t.ks.b = 0.3;
        t.amb.r = 0.2, t.amb.g = 0.4, t.amb.b = 0.8;
        tc_send_render(fd, 30, &t);
        img = tc_collect_image(fd, 30, &len, NULL);
        CHECK(img && exr_open(&x, img, len) == 0, "ambient render readable");
        if (img) {
                float want[3] = { 0.2f * 0.5f, 0.4f * 0.25f, 0.8f * 0.125f };
                const char *ch[3] = { "R", "G", "B" };

                for (int c = 0; c < 3; c++)
                        for (int p = 6; p <= 9; p++) {
                                float v = exr_pixel(&x, ch[c], p, p);

                                CHECK(fabsf(v - want[c]) <= 1e-6f, "pixel (%d,%d).%s = %.9g, ambient * kd = %.9g",
                                      p, p, ch[c], (double)v, (double)want[c]);
                        }
                /* A corner sees no geometry: no ambient there. */
                CHECK(exr_pixel(&x, "R", 0, 0) == 0.0f, "background pixel %g", (double)exr_pixel(&x, "R", 0, 0));
        }
        free(img);
        ka.r = 0.1;
        t.mat.ka = &ka;
        tc_send_render(fd, 31, &t);
        CHECK(expect_field(fd, 31, EC(INVALID_ARGUMENT), "render.materials.ka"), "non-zero ka refused");
        /* ka = 0 (as an old client sends it) is accepted. */
        ka.r = 0;
        t.out.compression = "zip";
        tc_send_render(fd, 32, &t);
        img = tc_collect_image(fd, 32, &len, NULL);
        CHECK(img, "ka = 0 accepted");
        free(img);
        close(fd);
}

/* `// one of HelloReply.<list>, e.g. "a", "b"` or `...: "a", "b"` and
 * `empty: "x"` in brdfd.proto: every quoted name must be in that list. */
static void check_proto_line(const char *line, const Brdfd__V1__HelloReply *hr)
{
        static const struct {
                const char *list;
        } lists[] = { { "models" }, { "evaluators" }, { "normalizations" }, { "integrators" },
                      { "layers" }, { "compressions" } };
        const char *p = strstr(line, "one of HelloReply.");
        char list[32] = "";
        char **names = NULL;
        size_t n = 0;

        if (!p)
                return;
        sscanf(p + strlen("one of HelloReply."), "%31[a-z]", list);
        for (size_t i = 0; i < sizeof(lists) / sizeof(lists[0]); i++)
                if (strcmp(list, lists[i].list) == 0) {
                        const ProtobufCFieldDescriptor *f =
                                protobuf_c_message_descriptor_get_field_by_name(&brdfd__v1__hello_reply__descriptor, list);

                        names = *(char ***)((const char *)hr + f->offset);
                        n = *(size_t *)((const char *)hr + f->quantifier_offset);
                }
        CHECK(names != NULL, "brdfd.proto names an unknown list HelloReply.%s: %s", list, line);
        for (const char *q = strchr(p, '"'); names && q; q = strchr(q, '"')) {
                char name[64];
                size_t k = strcspn(q + 1, "\"");

                if (k >= sizeof(name) || !q[1 + k])
                        break;
                memcpy(name, q + 1, k);
                name[k] = '\0';
                CHECK(listed(names, n, name), "brdfd.proto: \"%s\" is not in HelloReply.%s: %s", name, list, line);
                q += k + 2;
        }
}

static void test_doc_names(void)
{
        char line[512];
        int fd = tc_connect(D.sock), lines = 0;
        Env *r = fd >= 0 ? hello_reply(fd) : NULL;
        FILE *f = fopen(proto_path, "r");

        CHECK(r && f, "hello reply and %s", proto_path);
        while (r && f && fgets(line, sizeof(line), f)) {
                if (strstr(line, "one of HelloReply."))
                        lines++;
                check_proto_line(line, r->hello_reply);
        }
        CHECK(lines >= 6, "%d example lines found in brdfd.proto", lines);
        if (f)
                fclose(f);
        frame_envelope_free(r);
        close(fd);
}

/* The "Limits" table of PROTOCOL.md: first column names (split at " / "),
 * each must be a field of the Limits message, and every Limits field must
 * be in the table; the third column (error field) is the limit's own name
 * or a parenthesis. HelloReply fills each field. */
static void test_limits_table(void)
{
        const ProtobufCMessageDescriptor *ld = &brdfd__v1__limits__descriptor;
        bool in_table[64] = { false }, in_section = false;
        char line[512];
        FILE *f = fopen(protocol_md_path, "r");
        int fd = tc_connect(D.sock), rows = 0;
        Env *r = fd >= 0 ? hello_reply(fd) : NULL;

        CHECK(f && r, "%s and hello", protocol_md_path);
        while (f && fgets(line, sizeof(line), f)) {
                char *cols[4] = { 0 }, *save = NULL, *tok;
                int nc = 0;

                if (strncmp(line, "## ", 3) == 0)
                        in_section = strncmp(line, "## Limits", 9) == 0;
                if (!in_section || line[0] != '|' || strstr(line, "---") || strstr(line, "| limit "))
                        continue;
                for (tok = strtok_r(line + 1, "|", &save); tok && nc < 4; tok = strtok_r(NULL, "|", &save))
                        cols[nc++] = tok;
                if (nc < 3)
                        continue;
                rows++;
                /* names: "max_width / max_height (per scene)" */
                for (char *s2 = NULL, *nm = strtok_r(cols[0], " /", &s2); nm; nm = strtok_r(NULL, " /", &s2)) {
                        const ProtobufCFieldDescriptor *fd2;

                        if (nm[0] == '(' || strchr(nm, ')'))
                                continue;
                        fd2 = protobuf_c_message_descriptor_get_field_by_name(ld, nm);
                        CHECK(fd2 != NULL, "PROTOCOL.md limits table: %s is not a field of Limits", nm);
                        if (fd2)
                                in_table[fd2 - ld->fields] = true;
                        /* the error field column names the same limit */
                        if (fd2 && !strchr(cols[2], '('))
                                CHECK(strstr(cols[2], nm) != NULL,
                                      "PROTOCOL.md limits table: error field of %s is \"%s\"", nm, cols[2]);
                }
        }
        CHECK(rows >= 15, "%d rows in the limits table", rows);
        for (unsigned i = 0; i < ld->n_fields; i++) {
                const ProtobufCFieldDescriptor *fi = &ld->fields[i];
                const char *base = r && r->hello_reply->limits ? (const char *)r->hello_reply->limits : NULL;
                double v = 0;

                CHECK(in_table[i], "Limits.%s is not in PROTOCOL.md's limits table", fi->name);
                if (!base)
                        continue;
                if (fi->type == PROTOBUF_C_TYPE_UINT32)
                        v = *(const uint32_t *)(base + fi->offset);
                else if (fi->type == PROTOBUF_C_TYPE_UINT64)
                        v = (double)*(const uint64_t *)(base + fi->offset);
                else if (fi->type == PROTOBUF_C_TYPE_DOUBLE)
                        v = *(const double *)(base + fi->offset);
                else if (fi->type == PROTOBUF_C_TYPE_BOOL) /* a capability (mesh_origin): this daemon has it */
                        v = *(const protobuf_c_boolean *)(base + fi->offset);
                /* idle_timeout_ms = 0 means never, and is this daemon's
                 * configuration; every other limit is a positive number. */
                if (strcmp(fi->name, "idle_timeout_ms") != 0)
                        CHECK(v > 0, "HelloReply.limits.%s = %g: not filled", fi->name, v);
        }
        if (r && r->hello_reply->limits) {
                const Brdfd__V1__Limits *l = r->hello_reply->limits;

                CHECK(l->cache_budget_mb == 64 && l->max_output_bytes == 16777216 &&
                      l->read_timeout_ms == 20000 && l->max_clients == 40 && l->drain_grace_ms == 5000,
                      "configured limits announced: %llu %llu %u %u %u",
                      (unsigned long long)l->cache_budget_mb, (unsigned long long)l->max_output_bytes,
                      l->read_timeout_ms, l->max_clients, l->drain_grace_ms);
                CHECK(l->max_abs_coordinate == 1e7 && l->max_fov_deg == 179 && l->max_exponent == 1e6 &&
                      l->max_spot_deg == 90, "fixed ranges: %g %g %g %g", l->max_abs_coordinate,
                      l->max_fov_deg, l->max_exponent, l->max_spot_deg);
        }
        if (f)
                fclose(f);
        frame_envelope_free(r);
        close(fd);
}

/* ERROR_LIMIT errors carry the Limits field name; fixed ranges are
 * enforced by the daemon and named. */
static void test_limit_fields(void)
{
        int fd = connect_hello();
        struct tc_render t;
        struct tc_mesh m;
        Env *e;

        tc_render_init(&t, scene_id, "phong", 20, 5000, 16);
        tc_send_render(fd, 40, &t);
        CHECK(expect_field(fd, 40, EC(LIMIT), "max_width"), "width over max_width");
        tc_render_init(&t, scene_id, "phong", 20, 16, 16);
        t.integ.spp = 100;
        tc_send_render(fd, 41, &t);
        CHECK(expect_field(fd, 41, EC(LIMIT), "max_spp"), "spp over max_spp");
        tc_render_init(&t, scene_id, "phong", 20, 16, 16);
        t.rr.time_budget_ms = 700000;
        tc_send_render(fd, 42, &t);
        CHECK(expect_field(fd, 42, EC(LIMIT), "max_time_budget_ms"), "time budget over the limit");
        /* fov in the daemon's documented range (0, max_fov_deg = 179]. */
        tc_render_init(&t, scene_id, "phong", 20, 16, 16);
        t.cam.fov_deg = 179.5;
        tc_send_render(fd, 43, &t);
        e = expect_error_env(fd, 43);
        CHECK(e && e->error->code == EC(INVALID_ARGUMENT) && strcmp(e->error->field, "render.camera.fov_deg") == 0 &&
              strstr(e->error->message, "max_fov_deg"), "fov 179.5: %s", e ? e->error->message : "no error");
        frame_envelope_free(e);
        tc_render_init(&t, scene_id, "phong", 2e6, 16, 16);
        tc_send_render(fd, 44, &t);
        CHECK(expect_field(fd, 44, EC(INVALID_ARGUMENT), "render.materials.n"), "n over max_exponent");
        /* A vertex beyond max_abs_coordinate. */
        tc_mesh_grid(&m, 1, 0.0f);
        m.pos[4] = -3e7f;
        {
                Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;

                tc_upload_begin(fd, 46, &m);
                tc_upload_chunk(fd, 46, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, m.pos, 3 * m.nv);
                tc_upload_chunk(fd, 46, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, 0, m.idx, 3 * m.nt);
                send_body(fd, 46, B(UPLOAD_END), &end);
                CHECK(expect_field(fd, 46, EC(LIMIT), "max_abs_coordinate"), "coordinate limit named");
        }
        tc_mesh_free(&m);
        close(fd);
}

/* id 0 is a request id like any other: a render with id 0 is cancelled by
 * Cancel{0}. Errors not tied to a request carry id 0. */
static void test_request_id_zero(void)
{
        int fd = connect_hello();
        Brdfd__V1__Cancel cn = BRDFD__V1__CANCEL__INIT;
        struct tc_render t;
        uint8_t junk[7];
        Env *r;

        tc_render_init(&t, scene_id, "phong", 20, 2048, 2048);
        t.integ.name = "path";
        t.integ.spp = 64;
        tc_send_render(fd, 0, &t);
        r = tc_expect(fd, 0, B(PROGRESS));
        CHECK(r != NULL, "render 0 progress");
        frame_envelope_free(r);
        cn.target_request_id = 0;
        send_body(fd, 5, B(CANCEL), &cn);
        r = tc_expect(fd, 5, B(CANCEL_REPLY));
        CHECK(r && r->cancel_reply->found, "Cancel{0} found the render with id 0");
        frame_envelope_free(r);
        CHECK(tc_expect_error(fd, 0, EC(CANCELLED), NULL), "render 0 cancelled");
        frame_put_header(junk, 3);
        junk[4] = 0x0f, junk[5] = 0xff, junk[6] = 0xff;
        tc_send_raw(fd, junk, 7);
        CHECK(tc_expect_error(fd, 0, EC(MALFORMED), NULL), "a malformed frame's error has id 0");
        close(fd);
}

/* Before Hello, every frame is a handshake error, the empty one too. */
static void test_empty_before_hello(void)
{
        int fd = tc_connect(D.sock);
        uint8_t hdr[4];

        frame_put_header(hdr, 0);
        tc_send_raw(fd, hdr, 4);
        CHECK(tc_expect_error(fd, 0, EC(HANDSHAKE), "hello"), "empty frame before Hello: ERROR_HANDSHAKE");
        CHECK(tc_hello(fd), "hello after the handshake error");
        tc_send_raw(fd, hdr, 4);
        CHECK(tc_expect_error(fd, 0, EC(UNKNOWN_TYPE), "body"), "empty frame after Hello: ERROR_UNKNOWN_TYPE");
        close(fd);
}

static int send_begin_claim(int fd, uint64_t id, const struct tc_mesh *m, const char *claim)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneBegin b = BRDFD__V1__UPLOAD_SCENE_BEGIN__INIT;
        Brdfd__V1__MeshHeader h = BRDFD__V1__MESH_HEADER__INIT, *hp = &h;

        h.vertex_count = m->nv;
        h.triangle_count = m->nt;
        b.n_meshes = 1;
        b.meshes = &hp;
        b.expected_scene_id = (char *)claim;
        env.request_id = id;
        env.body_case = B(UPLOAD_BEGIN);
        env.upload_begin = &b;
        return tc_send(fd, &env);
}

static void send_mesh_rest(int fd, uint64_t id, const struct tc_mesh *m)
{
        Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;

        tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, m->pos, 3 * m->nv);
        tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, 0, m->idx, 3 * m->nt);
        send_body(fd, id, B(UPLOAD_END), &end);
}

static void test_expected_scene_id(void)
{
        int fd = connect_hello();
        struct tc_mesh one = { 0 }, grid, other;
        Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
        Env *r;

        /* A 1-triangle Begin claiming the cached 32-triangle scene. */
        tc_mesh_grid(&grid, 4, 0.0f);
        one.nv = 3, one.nt = 1;
        one.pos = grid.pos, one.idx = grid.idx;
        send_begin_claim(fd, 50, &one, scene_id);
        CHECK(expect_field(fd, 50, EC(INVALID_ARGUMENT), "upload_begin.expected_scene_id"),
              "claimed id with a header that differs from the cached scene");
        /* The matching header: answered at once; End is optional. */
        send_begin_claim(fd, 51, &grid, scene_id);
        r = tc_expect(fd, 51, B(UPLOAD_REPLY));
        CHECK(r && r->upload_reply->already_present && strcmp(r->upload_reply->scene_id, scene_id) == 0 &&
              r->upload_reply->triangles == 32, "matching claim: already present");
        frame_envelope_free(r);
        send_body(fd, 52, B(STATS), &st);
        r = tc_expect(fd, 52, B(STATS_REPLY));
        CHECK(r, "next request without End");
        frame_envelope_free(r);
        /* A claim that is not cached and is not the geometry's id. */
        tc_mesh_grid(&other, 3, 0.5f);
        send_begin_claim(fd, 53, &other, "00000000000000000000000000000000000000000000000000000000000000aa");
        send_mesh_rest(fd, 53, &other);
        CHECK(expect_field(fd, 53, EC(INVALID_ARGUMENT), "upload_begin.expected_scene_id"),
              "a claim that differs from the computed id is reported");
        /* Not cached under any id: a plain upload of it is new. */
        r = tc_upload(fd, 54, &other, 4096);
        CHECK(r && !r->upload_reply->already_present, "the mis-claimed scene was not cached");
        if (r) {
                /* The right claim on a scene that is cached: fine. */
                char id[65];

                snprintf(id, sizeof(id), "%s", r->upload_reply->scene_id);
                frame_envelope_free(r);
                send_begin_claim(fd, 55, &other, id);
                r = tc_expect(fd, 55, B(UPLOAD_REPLY));
                CHECK(r && r->upload_reply->already_present, "right claim");
                send_mesh_rest(fd, 55, &other); /* dropped quietly until End */
        }
        frame_envelope_free(r);
        /* Nothing comes for the dropped chunks and End: the next frame is
         * the reply to the next request. */
        send_body(fd, 56, B(STATS), &st);
        r = tc_recv(fd);
        CHECK(r && r->request_id == 56 && r->body_case == B(STATS_REPLY), "no reply to skipped chunks: got %s for %llu",
              r ? frame_body_name(r->body_case) : "nothing", r ? (unsigned long long)r->request_id : 0ull);
        frame_envelope_free(r);
        tc_mesh_free(&grid);
        tc_mesh_free(&other);
        close(fd);
}

/* A render that runs for minutes unless cancelled (a 2048^2 path render
 * with 64 spp under the sanitizers): the queue tests need one that is
 * certainly still running when the next request arrives. */
static void long_render(struct tc_render *t)
{
        tc_render_init(t, scene_id, "phong", 20, 2048, 2048);
        t->integ.name = "path";
        t->integ.spp = 64;
}

static uint32_t first_position(int fd, uint64_t id, bool *ok)
{
        Env *r = tc_expect(fd, id, B(PROGRESS));
        uint32_t p = r ? r->progress->queue_position : 999;

        *ok = r != NULL;
        frame_envelope_free(r);
        return p;
}

static void cancel(int fd, uint64_t cid, uint64_t target)
{
        Brdfd__V1__Cancel cn = BRDFD__V1__CANCEL__INIT;
        Env *r;

        cn.target_request_id = target;
        send_body(fd, cid, B(CANCEL), &cn);
        r = tc_expect(fd, cid, B(CANCEL_REPLY));
        CHECK(r && r->cancel_reply->found, "cancel %llu", (unsigned long long)target);
        frame_envelope_free(r);
        CHECK(tc_expect_error(fd, target, EC(CANCELLED), NULL), "%llu cancelled", (unsigned long long)target);
}

/* workers = 1, max_queue_per_client = 2. */
static void test_queue_positions(void)
{
        int a = connect_hello(), b = connect_hello();
        struct tc_render t;
        bool ok;
        uint32_t p;

        long_render(&t);
        tc_send_render(a, 60, &t);
        p = first_position(a, 60, &ok);
        CHECK(ok && p == 0, "a render on an idle daemon starts at once: first queue_position %u, wanted 0", p);
        tc_send_render(a, 61, &t);
        p = first_position(a, 61, &ok);
        CHECK(ok && p == 1, "queued behind the running one: position %u, wanted 1 (next)", p);
        /* 60 running + 61 queued = max_queue_per_client. The refusal comes
         * at once: before the reply to a Stats sent right behind it. */
        tc_send_render(a, 62, &t);
        {
                Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
                bool refused = false;
                Env *e;

                send_body(a, 65, B(STATS), &st);
                while ((e = tc_recv(a)) && !(e->request_id == 65 && e->body_case == B(STATS_REPLY))) {
                        if (e->request_id == 62 && e->body_case == B(ERROR))
                                refused = e->error->code == EC(BUSY) &&
                                          strcmp(e->error->field, "max_queue_per_client") == 0;
                        frame_envelope_free(e);
                }
                frame_envelope_free(e);
                CHECK(refused, "a third render of the connection: max_queue_per_client counts the running one");
                if (!refused)
                        cancel(a, 66, 62);
        }
        tc_send_render(b, 70, &t);
        p = first_position(b, 70, &ok);
        CHECK(ok && p == 2, "another client's render behind a's queued one: position %u, wanted 2", p);
        cancel(b, 71, 70);
        cancel(a, 63, 61);
        cancel(a, 64, 60);
        close(a);
        close(b);
}

/* Every enum of the proto: an unknown value is refused with the field. */
static void test_unknown_enums(void)
{
        int fd = connect_hello();
        struct tc_render t;
        struct tc_mesh m;

        tc_render_init(&t, scene_id, "phong", 20, 8, 8);
        t.light.kind = (Brdfd__V1__LightKind)9;
        tc_send_render(fd, 80, &t);
        CHECK(expect_field(fd, 80, EC(INVALID_ARGUMENT), "render.lights.kind"), "LightKind 9");
        t.light.kind = BRDFD__V1__LIGHT_KIND__LIGHT_UNSPECIFIED;
        tc_send_render(fd, 81, &t);
        CHECK(expect_field(fd, 81, EC(INVALID_ARGUMENT), "render.lights.kind"), "LIGHT_UNSPECIFIED");
        tc_mesh_grid(&m, 1, 0.0f);
        tc_upload_begin(fd, 82, &m);
        tc_upload_chunk(fd, 82, 9, 0, m.pos, 3);
        CHECK(expect_field(fd, 82, EC(INVALID_ARGUMENT), "upload_chunk.kind"), "ArrayKind 9");
        tc_upload_begin(fd, 83, &m);
        tc_upload_chunk(fd, 83, BRDFD__V1__ARRAY_KIND__ARRAY_UNSPECIFIED, 0, m.pos, 3);
        CHECK(expect_field(fd, 83, EC(INVALID_ARGUMENT), "upload_chunk.kind"), "ARRAY_UNSPECIFIED");
        tc_mesh_free(&m);
        close(fd);
}

/* Vertex colours (v1.2, issue 15.4): a coloured mesh uploads and renders
 * under another scene id than the same mesh without colours; a colour out
 * of [0, 1], colours for a mesh without has_colors, incomplete colours
 * and an inline colours array of the wrong length are named errors. */
static void colored_begin(int fd, uint64_t id, const struct tc_mesh *m)
{
        Brdfd__V1__UploadSceneBegin b = BRDFD__V1__UPLOAD_SCENE_BEGIN__INIT;
        Brdfd__V1__MeshHeader h = BRDFD__V1__MESH_HEADER__INIT, *hp = &h;

        h.vertex_count = m->nv;
        h.triangle_count = m->nt;
        h.has_colors = true;
        b.n_meshes = 1;
        b.meshes = &hp;
        send_body(fd, id, B(UPLOAD_BEGIN), &b);
}

static void test_vertex_colors(void)
{
        Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;
        Brdfd__V1__InlineMesh im = BRDFD__V1__INLINE_MESH__INIT, *imp = &im;
        Brdfd__V1__InlineScene is = BRDFD__V1__INLINE_SCENE__INIT;
        int fd = connect_hello();
        struct tc_render t;
        struct tc_mesh m;
        float col[12] = { 1, 0, 0, 0, 1, 0, 0, 0, 1, 0.5f, 0.5f, 0.5f };
        char id_col[65] = "", id_plain[65] = "";
        uint8_t *img;
        size_t len;
        Env *e;

        tc_mesh_grid(&m, 1, 0.0f);
        CHECK(m.nv == 4, "grid of 4 vertices, got %u", m.nv);
        if (m.nv != 4)
                return;
        colored_begin(fd, 100, &m);
        tc_upload_chunk(fd, 100, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, m.pos, 12);
        tc_upload_chunk(fd, 100, BRDFD__V1__ARRAY_KIND__ARRAY_COLORS, 0, col, 12);
        tc_upload_chunk(fd, 100, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, 0, m.idx, 3 * m.nt);
        send_body(fd, 100, B(UPLOAD_END), &end);
        e = tc_expect(fd, 100, B(UPLOAD_REPLY));
        CHECK(e != NULL, "coloured upload");
        if (e)
                snprintf(id_col, sizeof(id_col), "%s", e->upload_reply->scene_id);
        frame_envelope_free(e);
        e = tc_upload(fd, 101, &m, 1000);
        CHECK(e != NULL, "plain upload");
        if (e)
                snprintf(id_plain, sizeof(id_plain), "%s", e->upload_reply->scene_id);
        frame_envelope_free(e);
        CHECK(id_col[0] && id_plain[0] && strcmp(id_col, id_plain) != 0, "scene ids with and without colours: %s %s",
              id_col, id_plain);
        tc_render_init(&t, id_col, "blinn", 20, 8, 8);
        tc_send_render(fd, 102, &t);
        img = tc_collect_image(fd, 102, &len, NULL);
        CHECK(img != NULL, "render of the coloured scene");
        free(img);

        col[4] = 1.5f;
        colored_begin(fd, 103, &m);
        tc_upload_chunk(fd, 103, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, m.pos, 12);
        tc_upload_chunk(fd, 103, BRDFD__V1__ARRAY_KIND__ARRAY_COLORS, 0, col, 12);
        tc_upload_chunk(fd, 103, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, 0, m.idx, 3 * m.nt);
        send_body(fd, 103, B(UPLOAD_END), &end);
        e = expect_error_env(fd, 103);
        CHECK(e && strcmp(e->error->field, "meshes.colors") == 0 &&
              strstr(e->error->message, "meshes[0].colors[4]: 1.5 is not in [0, 1]"),
              "colour 1.5: \"%s\"", e ? e->error->message : "");
        frame_envelope_free(e);
        col[4] = 1.0f;

        tc_upload_begin(fd, 104, &m);
        tc_upload_chunk(fd, 104, BRDFD__V1__ARRAY_KIND__ARRAY_COLORS, 0, col, 12);
        CHECK(tc_expect_error(fd, 104, EC(INVALID_ARGUMENT), "has_colors = false"), "colours without has_colors");

        colored_begin(fd, 105, &m);
        tc_upload_chunk(fd, 105, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, m.pos, 12);
        tc_upload_chunk(fd, 105, BRDFD__V1__ARRAY_KIND__ARRAY_COLORS, 0, col, 6);
        tc_upload_chunk(fd, 105, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, 0, m.idx, 3 * m.nt);
        send_body(fd, 105, B(UPLOAD_END), &end);
        CHECK(tc_expect_error(fd, 105, EC(INVALID_ARGUMENT), "meshes[0].colors incomplete: 6 of 12"), "incomplete colours");

        im.positions = m.pos;
        im.n_positions = 12;
        im.indices = m.idx;
        im.n_indices = 3 * m.nt;
        im.colors = col;
        im.n_colors = 9;
        is.meshes = &imp;
        is.n_meshes = 1;
        tc_render_init(&t, NULL, "blinn", 20, 8, 8);
        t.rr.scene_case = BRDFD__V1__RENDER_REQUEST__SCENE_INLINE_SCENE;
        t.rr.inline_scene = &is;
        tc_send_render(fd, 106, &t);
        CHECK(expect_field(fd, 106, EC(INVALID_ARGUMENT), "render.inline_scene.meshes.colors"), "inline colours of 9");
        im.n_colors = 12;
        tc_send_render(fd, 107, &t);
        img = tc_collect_image(fd, 107, &len, NULL);
        CHECK(img != NULL, "inline coloured render");
        free(img);
        tc_mesh_free(&m);
        close(fd);
}

static void test_camera_size_messages(void)
{
        int fd = connect_hello();
        struct tc_render t;
        Env *e;

        tc_render_init(&t, scene_id, "phong", 20, 0, 8);
        tc_send_render(fd, 90, &t);
        e = expect_error_env(fd, 90);
        CHECK(e && strcmp(e->error->field, "render.camera.width") == 0 &&
              strstr(e->error->message, "render.camera.width: must be > 0, got 0") && !strstr(e->error->message, "0x"),
              "width 0: \"%s\"", e ? e->error->message : "");
        frame_envelope_free(e);
        tc_render_init(&t, scene_id, "phong", 20, 8, 0);
        tc_send_render(fd, 91, &t);
        e = expect_error_env(fd, 91);
        CHECK(e && strcmp(e->error->field, "render.camera.height") == 0 &&
              strstr(e->error->message, "render.camera.height: must be > 0, got 0"),
              "height 0: \"%s\"", e ? e->error->message : "");
        frame_envelope_free(e);
        close(fd);
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        if (argc < 4) {
                fprintf(stderr, "usage: %s BRDFD brdfd.proto PROTOCOL.md\n", argv[0]);
                return 2;
        }
        proto_path = argv[2];
        protocol_md_path = argv[3];
        if (daemon_start(&D, "workers = 1\nmax_queue_per_client = 2\nmax_spp = 64\n"
                             "cache_budget_mb = 64\nmax_output_bytes = 16777216\nread_timeout_ms = 20000\n"
                             "max_clients = 40\ndrain_grace_ms = 5000\n",
                         NULL) < 0) {
                daemon_cleanup(&D);
                return 1;
        }
        upload_scene();
        CHECK(scene_id[0], "scene uploaded");
        test_empty_before_hello();
        test_doc_names();
        test_limits_table();
        if (scene_id[0]) {
                test_output_default();
                test_ambient();
                test_limit_fields();
                test_request_id_zero();
                test_expected_scene_id();
                test_queue_positions();
                test_unknown_enums();
                test_vertex_colors();
                test_camera_size_messages();
        }
        CHECK(daemon_stop(&D, 0, 120000) == 0, "clean exit on SIGTERM");
        daemon_cleanup(&D);
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
