#include "rtest.h"

#include <errno.h>
#include <math.h>
#include <stdbool.h>
#include <string.h>
#include <sys/stat.h>

#include <openexr.h>

int rtest_failures;

void rmesh_free(struct rmesh *m)
{
        free(m->pos);
        free(m->idx);
        free(m->nrm);
        memset(m, 0, sizeof(*m));
}

struct image *rtest_smooth_sphere(uint32_t w, uint32_t h, const float rgb[3])
{
        const float lx = 0.3f, ly = 0.4f, lz = 0.866f;
        struct core_error err;
        struct image *im;

        if (image_new(w, h, 0, &im, &err) < 0) {
                fprintf(stderr, "rtest_smooth_sphere: %s\n", err.msg);
                exit(2);
        }
        for (uint32_t y = 0; y < h; y++)
                for (uint32_t x = 0; x < w; x++) {
                        float u = ((float)x + 0.5f - 0.5f * (float)w) / (0.36f * (float)w);
                        float v = ((float)y + 0.5f - 0.5f * (float)h) / (0.36f * (float)w);
                        float rr = u * u + v * v, *px = im->layers[IMAGE_LAYER_BEAUTY] + 4 * ((size_t)y * w + x);

                        if (rr < 1.0f) {
                                float nz = sqrtf(1.0f - rr), c = u * lx - v * ly + nz * lz;
                                float val = 0.04f + 0.8f * (c > 0 ? c : 0);

                                px[0] = val * rgb[0];
                                px[1] = val * rgb[1];
                                px[2] = val * rgb[2];
                                px[3] = 1.0f;
                        }
                }
        return im;
}

static void *xmalloc(size_t n)
{
        void *p = malloc(n ? n : 1);

        if (!p) {
                fprintf(stderr, "out of memory\n");
                exit(2);
        }
        return p;
}

/* --- icosphere ---------------------------------------------------------------- */

struct edge_map {
        uint64_t *keys;
        uint32_t *vals;
        size_t cap;
};

static uint32_t midpoint(struct edge_map *em, float *pos, uint32_t *nv, uint32_t a, uint32_t b)
{
        uint64_t key = a < b ? ((uint64_t)a << 32) | b : ((uint64_t)b << 32) | a;
        size_t h = (size_t)((key * 0x9e3779b97f4a7c15ull) >> 20) % em->cap;
        float *p;
        double len;

        while (em->keys[h] != UINT64_MAX) {
                if (em->keys[h] == key)
                        return em->vals[h];
                h = (h + 1) % em->cap;
        }
        p = pos + 3 * (size_t)*nv;
        for (unsigned k = 0; k < 3; k++)
                p[k] = 0.5f * (pos[3 * (size_t)a + k] + pos[3 * (size_t)b + k]);
        len = sqrt((double)p[0] * p[0] + (double)p[1] * p[1] + (double)p[2] * p[2]);
        for (unsigned k = 0; k < 3; k++)
                p[k] = (float)(p[k] / len);
        em->keys[h] = key;
        em->vals[h] = *nv;
        return (*nv)++;
}

void rmesh_icosphere(unsigned levels, float radius, struct rmesh *m)
{
        static const float t = 1.6180339887f;
        static const float v0[12][3] = {
                { -1, t, 0 }, { 1, t, 0 }, { -1, -t, 0 }, { 1, -t, 0 },
                { 0, -1, t }, { 0, 1, t }, { 0, -1, -t }, { 0, 1, -t },
                { t, 0, -1 }, { t, 0, 1 }, { -t, 0, -1 }, { -t, 0, 1 },
        };
        static const uint32_t f0[20][3] = {
                { 0, 11, 5 }, { 0, 5, 1 }, { 0, 1, 7 }, { 0, 7, 10 }, { 0, 10, 11 },
                { 1, 5, 9 }, { 5, 11, 4 }, { 11, 10, 2 }, { 10, 7, 6 }, { 7, 1, 8 },
                { 3, 9, 4 }, { 3, 4, 2 }, { 3, 2, 6 }, { 3, 6, 8 }, { 3, 8, 9 },
                { 4, 9, 5 }, { 2, 4, 11 }, { 6, 2, 10 }, { 8, 6, 7 }, { 9, 8, 1 },
        };
        uint32_t nt = 20, nv = 12, maxt = 20u << (2 * levels), maxv = maxt / 2 + 2;
        float *pos = xmalloc(3 * sizeof(float) * maxv);
        uint32_t *idx = xmalloc(3 * sizeof(uint32_t) * maxt);

        for (unsigned i = 0; i < 12; i++) {
                double len = sqrt(1.0 + (double)t * t);

                for (unsigned k = 0; k < 3; k++)
                        pos[3 * i + k] = (float)(v0[i][k] / len);
        }
        memcpy(idx, f0, sizeof(f0));
        for (unsigned l = 0; l < levels; l++) {
                uint32_t *next = xmalloc(3 * sizeof(uint32_t) * nt * 4);
                struct edge_map em = { .cap = (size_t)nt * 4 };

                em.keys = xmalloc(em.cap * sizeof(uint64_t));
                em.vals = xmalloc(em.cap * sizeof(uint32_t));
                memset(em.keys, 0xff, em.cap * sizeof(uint64_t));
                for (uint32_t f = 0; f < nt; f++) {
                        uint32_t a = idx[3 * f], b = idx[3 * f + 1], c = idx[3 * f + 2];
                        uint32_t ab = midpoint(&em, pos, &nv, a, b);
                        uint32_t bc = midpoint(&em, pos, &nv, b, c);
                        uint32_t ca = midpoint(&em, pos, &nv, c, a);
                        uint32_t q[12] = { a, ab, ca, b, bc, ab, c, ca, bc, ab, bc, ca };

                        memcpy(next + 12 * (size_t)f, q, sizeof(q));
                }
                free(em.keys);
                free(em.vals);
                free(idx);
                idx = next;
                nt *= 4;
        }
        m->nrm = xmalloc(3 * sizeof(float) * nv);
        memcpy(m->nrm, pos, 3 * sizeof(float) * nv);
        for (uint32_t i = 0; i < 3 * nv; i++)
                pos[i] *= radius;
        m->pos = pos;
        m->idx = idx;
        m->nv = nv;
        m->nt = nt;
}

void rmesh_plane(float h, float z0, struct rmesh *m)
{
        static const uint32_t idx[6] = { 0, 1, 2, 0, 2, 3 };
        float pos[12] = { -h, -h, z0, h, -h, z0, h, h, z0, -h, h, z0 };

        m->pos = xmalloc(sizeof(pos));
        memcpy(m->pos, pos, sizeof(pos));
        m->idx = xmalloc(sizeof(idx));
        memcpy(m->idx, idx, sizeof(idx));
        m->nrm = NULL;
        m->nv = 4;
        m->nt = 2;
}

/* Bowl: rings of a lower hemisphere (theta from pi/2 to pi) at radius r
 * (inner) and r + thickness (outer), joined at the rim. */
void rmesh_bowl(unsigned seg, float r, float th, struct rmesh *m)
{
        unsigned rings = seg / 2, nv = 2 * (rings + 1) * seg, nt = 0;
        float *pos = xmalloc(3 * sizeof(float) * nv);
        uint32_t *idx = xmalloc(3 * sizeof(uint32_t) * (size_t)(4 * rings * seg + 2 * seg));

        for (unsigned w = 0; w < 2; w++) {
                float rad = w ? r + th : r;

                for (unsigned i = 0; i <= rings; i++) {
                        double theta = M_PI / 2 + M_PI / 2 * i / rings;

                        for (unsigned j = 0; j < seg; j++) {
                                double phi = 2 * M_PI * j / seg;
                                float *p = pos + 3 * ((size_t)(w * (rings + 1) + i) * seg + j);

                                /* shrink the pole ring a little: no degenerate fan */
                                double st = i == rings ? 1e-3 : sin(theta);

                                p[0] = (float)(rad * st * cos(phi));
                                p[1] = (float)(rad * st * sin(phi));
                                p[2] = (float)(rad * cos(theta));
                        }
                }
        }
        for (unsigned w = 0; w < 2; w++) {
                for (unsigned i = 0; i < rings; i++) {
                        for (unsigned j = 0; j < seg; j++) {
                                uint32_t a = (w * (rings + 1) + i) * seg + j;
                                uint32_t b = (w * (rings + 1) + i) * seg + (j + 1) % seg;
                                uint32_t c = a + seg, d = b + seg;
                                uint32_t q[6] = { a, c, b, b, c, d };

                                memcpy(idx + 3 * nt, q, sizeof(q));
                                nt += 2;
                        }
                }
        }
        for (unsigned j = 0; j < seg; j++) { /* rim between the walls */
                uint32_t a = j, b = (j + 1) % seg, c = (rings + 1) * seg + j, d = (rings + 1) * seg + (j + 1) % seg;
                uint32_t q[6] = { a, b, c, b, d, c };

                memcpy(idx + 3 * nt, q, sizeof(q));
                nt += 2;
        }
        m->pos = pos;
        m->idx = idx;
        m->nrm = NULL;
        m->nv = nv;
        m->nt = nt;
}

void rmesh_subdivide(struct rmesh *m)
{
        struct edge_map em = { .cap = (size_t)m->nt * 4 + 16 };
        uint32_t nv = m->nv, *idx = xmalloc(3 * sizeof(uint32_t) * 4 * (size_t)m->nt);
        float *pos = xmalloc(3 * sizeof(float) * ((size_t)m->nv + 3 * (size_t)m->nt));

        memcpy(pos, m->pos, 3 * sizeof(float) * m->nv);
        em.keys = xmalloc(em.cap * sizeof(uint64_t));
        em.vals = xmalloc(em.cap * sizeof(uint32_t));
        memset(em.keys, 0xff, em.cap * sizeof(uint64_t));
        for (uint32_t f = 0; f < m->nt; f++) {
                uint32_t a = m->idx[3 * f], b = m->idx[3 * f + 1], c = m->idx[3 * f + 2];
                uint32_t v[3][2] = { { a, b }, { b, c }, { c, a } }, mid[3];

                for (int e = 0; e < 3; e++) {
                        uint64_t key = v[e][0] < v[e][1] ? ((uint64_t)v[e][0] << 32) | v[e][1] :
                                                           ((uint64_t)v[e][1] << 32) | v[e][0];
                        size_t h = (size_t)((key * 0x9e3779b97f4a7c15ull) >> 20) % em.cap;

                        while (em.keys[h] != UINT64_MAX && em.keys[h] != key)
                                h = (h + 1) % em.cap;
                        if (em.keys[h] != key) {
                                for (int k = 0; k < 3; k++)
                                        pos[3 * (size_t)nv + k] = 0.5f * (pos[3 * (size_t)v[e][0] + k] +
                                                                          pos[3 * (size_t)v[e][1] + k]);
                                em.keys[h] = key;
                                em.vals[h] = nv++;
                        }
                        mid[e] = em.vals[h];
                }
                uint32_t q[12] = { a, mid[0], mid[2], b, mid[1], mid[0], c, mid[2], mid[1], mid[0], mid[1], mid[2] };

                memcpy(idx + 12 * (size_t)f, q, sizeof(q));
        }
        free(em.keys);
        free(em.vals);
        free(m->pos);
        free(m->idx);
        free(m->nrm);
        m->nrm = NULL;
        m->pos = pos;
        m->idx = idx;
        m->nv = nv;
        m->nt *= 4;
}

void rmesh_normalize(struct rmesh *m)
{
        float lo[3] = { INFINITY, INFINITY, INFINITY }, hi[3] = { -INFINITY, -INFINITY, -INFINITY }, ext = 0;

        for (uint32_t i = 0; i < m->nv; i++)
                for (int k = 0; k < 3; k++) {
                        lo[k] = fminf(lo[k], m->pos[3 * i + k]);
                        hi[k] = fmaxf(hi[k], m->pos[3 * i + k]);
                }
        for (int k = 0; k < 3; k++)
                ext = fmaxf(ext, hi[k] - lo[k]);
        for (uint32_t i = 0; i < m->nv; i++)
                for (int k = 0; k < 3; k++)
                        m->pos[3 * i + k] = (m->pos[3 * i + k] - 0.5f * (lo[k] + hi[k])) * 2.0f / ext;
}

/* --- OFF ----------------------------------------------------------------------- */

static int next_token(FILE *f, char *buf, size_t len)
{
        int c;
        size_t n = 0;

        for (;;) {
                c = fgetc(f);
                if (c == '#') {
                        while (c != '\n' && c != EOF)
                                c = fgetc(f);
                }
                if (c == EOF)
                        return -1;
                if (c != ' ' && c != '\t' && c != '\n' && c != '\r')
                        break;
        }
        while (c != EOF && c != ' ' && c != '\t' && c != '\n' && c != '\r' && n + 1 < len) {
                buf[n++] = (char)c;
                c = fgetc(f);
        }
        if (c != EOF)
                ungetc(c, f); /* the caller may look for the end of the line */
        buf[n] = '\0';
        return 0;
}

int rmesh_read_off(const char *path, struct rmesh *m)
{
        FILE *f = fopen(path, "r");
        char tok[64];
        unsigned long nv, nf, ne;
        size_t cap, nt = 0;

        if (!f)
                return -errno;
        memset(m, 0, sizeof(*m));
        if (next_token(f, tok, sizeof(tok)) < 0 || strcmp(tok, "OFF") != 0)
                goto bad;
        if (next_token(f, tok, sizeof(tok)) < 0 || sscanf(tok, "%lu", &nv) != 1 ||
            next_token(f, tok, sizeof(tok)) < 0 || sscanf(tok, "%lu", &nf) != 1 ||
            next_token(f, tok, sizeof(tok)) < 0 || sscanf(tok, "%lu", &ne) != 1 || nv > 50000000 || nf > 50000000)
                goto bad;
        m->pos = xmalloc(3 * sizeof(float) * nv);
        for (size_t i = 0; i < 3 * nv; i++) {
                if (next_token(f, tok, sizeof(tok)) < 0)
                        goto bad;
                m->pos[i] = strtof(tok, NULL);
        }
        cap = 2 * nf;
        m->idx = xmalloc(3 * sizeof(uint32_t) * cap);
        for (size_t i = 0; i < nf; i++) {
                unsigned long k, v[3];

                if (next_token(f, tok, sizeof(tok)) < 0 || sscanf(tok, "%lu", &k) != 1 || k < 3 || k > 64)
                        goto bad;
                for (unsigned long j = 0; j < k; j++) {
                        if (next_token(f, tok, sizeof(tok)) < 0 || sscanf(tok, "%lu", &v[j < 2 ? j : 2]) != 1)
                                goto bad;
                        if (j >= 2) {
                                if (nt == cap) {
                                        cap *= 2;
                                        m->idx = realloc(m->idx, 3 * sizeof(uint32_t) * cap);
                                        if (!m->idx)
                                                goto bad;
                                }
                                m->idx[3 * nt] = (uint32_t)v[0];
                                m->idx[3 * nt + 1] = (uint32_t)v[1];
                                m->idx[3 * nt + 2] = (uint32_t)v[2];
                                nt++;
                                v[1] = v[2];
                        }
                }
                /* skip optional colour to end of line */
                for (int c = fgetc(f); c != '\n' && c != EOF; c = fgetc(f))
                        ;
        }
        fclose(f);
        m->nv = (uint32_t)nv;
        m->nt = (uint32_t)nt;
        return 0;
bad:
        fclose(f);
        rmesh_free(m);
        return -EINVAL;
}

int rmesh_cgal_path(const char *name, const char *dir, char *buf, size_t len)
{
        char cmd[1024];
        struct stat st;

        snprintf(buf, len, "%s/data/meshes/%s", dir, name);
        if (stat(buf, &st) == 0)
                return 0;
        if (stat("/usr/share/doc/libcgal-dev/data.tar.gz", &st) != 0)
                return -ENOENT;
        snprintf(cmd, sizeof(cmd), "mkdir -p '%s' && tar xzf /usr/share/doc/libcgal-dev/data.tar.gz -C '%s' data/meshes/%s 2>/dev/null",
                 dir, dir, name);
        if (system(cmd) != 0 || stat(buf, &st) != 0)
                return -ENOENT;
        return 0;
}

/* --- EXR reading ------------------------------------------------------------------ */

struct memsrc {
        const unsigned char *buf;
        size_t len;
};

static int64_t mem_read(exr_const_context_t ctxt, void *ud, void *buf, uint64_t sz, uint64_t off,
                        exr_stream_error_func_ptr_t err)
{
        const struct memsrc *m = ud;

        if (off >= m->len)
                return 0;
        if (sz > m->len - off)
                sz = m->len - off;
        memcpy(buf, m->buf + off, sz);
        return (int64_t)sz;
}

static int64_t mem_size(exr_const_context_t ctxt, void *ud)
{
        return (int64_t)((const struct memsrc *)ud)->len;
}

static int read_ctx(exr_context_t ctx, struct rexr *e)
{
        const exr_attr_chlist_t *chl;
        exr_attr_box2i_t dw, disp;
        exr_compression_t comp;
        exr_decode_pipeline_t dec = EXR_DECODE_PIPELINE_INITIALIZER;
        int32_t lines;
        bool inited = false;

        memset(e, 0, sizeof(*e));
        if (exr_get_data_window(ctx, 0, &dw) || exr_get_display_window(ctx, 0, &disp) ||
            exr_get_channels(ctx, 0, &chl) || exr_get_scanlines_per_chunk(ctx, 0, &lines) ||
            exr_get_compression(ctx, 0, &comp))
                return -EIO;
        snprintf(e->compression, sizeof(e->compression), "%d", (int)comp);
        e->x0 = dw.min.x;
        e->y0 = dw.min.y;
        e->width = dw.max.x - dw.min.x + 1;
        e->height = dw.max.y - dw.min.y + 1;
        e->full_w = disp.max.x - disp.min.x + 1;
        e->full_h = disp.max.y - disp.min.y + 1;
        e->nch = chl->num_channels > 32 ? 32 : chl->num_channels;
        for (int c = 0; c < e->nch; c++) {
                snprintf(e->names[c], sizeof(e->names[c]), "%s", chl->entries[c].name.str);
                e->types[c] = (int)chl->entries[c].pixel_type;
                e->data[c] = xmalloc(sizeof(float) * (size_t)e->width * e->height);
        }
        for (int y = dw.min.y; y <= dw.max.y; y += lines) {
                exr_chunk_info_t ci;

                if (exr_read_scanline_chunk_info(ctx, 0, y, &ci))
                        return -EIO;
                if (inited ? exr_decoding_update(ctx, 0, &ci, &dec) : exr_decoding_initialize(ctx, 0, &ci, &dec))
                        return -EIO;
                for (int c = 0; c < dec.channel_count; c++) {
                        exr_coding_channel_info_t *ch = &dec.channels[c];
                        int idx = -1;

                        for (int k = 0; k < e->nch; k++)
                                if (strcmp(e->names[k], ch->channel_name) == 0)
                                        idx = k;
                        ch->decode_to_ptr = idx < 0 ? NULL :
                                (uint8_t *)(e->data[idx] + (size_t)(y - dw.min.y) * e->width);
                        ch->user_pixel_stride = 4;
                        ch->user_line_stride = 4 * e->width;
                        ch->user_bytes_per_element = 4;
                        ch->user_data_type = EXR_PIXEL_FLOAT;
                }
                if (!inited) {
                        if (exr_decoding_choose_default_routines(ctx, 0, &dec))
                                return -EIO;
                        inited = true;
                }
                if (exr_decoding_run(ctx, 0, &dec))
                        return -EIO;
        }
        exr_decoding_destroy(ctx, &dec);
        return 0;
}

int rexr_read(const char *path, struct rexr *e)
{
        exr_context_t ctx;
        int r;

        if (exr_start_read(&ctx, path, NULL) != EXR_ERR_SUCCESS)
                return -EIO;
        r = read_ctx(ctx, e);
        exr_finish(&ctx);
        return r;
}

int rexr_read_mem(const void *buf, size_t len, struct rexr *e)
{
        exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
        struct memsrc m = { buf, len };
        exr_context_t ctx;
        int r;

        init.user_data = &m;
        init.read_fn = mem_read;
        init.size_fn = mem_size;
        if (exr_start_read(&ctx, "memory", &init) != EXR_ERR_SUCCESS)
                return -EIO;
        r = read_ctx(ctx, e);
        exr_finish(&ctx);
        return r;
}

const float *rexr_channel(const struct rexr *e, const char *name)
{
        for (int c = 0; c < e->nch; c++)
                if (strcmp(e->names[c], name) == 0)
                        return e->data[c];
        return NULL;
}

const char *rexr_attr_string(const char *path, const char *name, char *buf, size_t len)
{
        exr_context_t ctx;
        const exr_attribute_t *a = NULL;
        const char *r = NULL;

        if (exr_start_read(&ctx, path, NULL) != EXR_ERR_SUCCESS)
                return NULL;
        if (exr_get_attribute_by_name(ctx, 0, name, &a) == EXR_ERR_SUCCESS && a) {
                if (a->type == EXR_ATTR_STRING)
                        snprintf(buf, len, "%s", a->string->str);
                else if (a->type == EXR_ATTR_INT)
                        snprintf(buf, len, "%d", a->i);
                else if (a->type == EXR_ATTR_DOUBLE)
                        snprintf(buf, len, "%.17g", a->d);
                else
                        snprintf(buf, len, "?");
                r = buf;
        }
        exr_finish(&ctx);
        return r;
}

void rexr_free(struct rexr *e)
{
        for (int c = 0; c < e->nch; c++)
                free(e->data[c]);
        memset(e, 0, sizeof(*e));
}
