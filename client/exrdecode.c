/* libbrdfclient: decoding an OpenEXR file held in memory (what brdfd
 * sends) straight into one float array the caller owns (brdfclient.h,
 * "EXR decoding"). OpenEXRCore does the decoding; this file only points
 * its decode pipelines at the caller's buffer.
 *
 * Each chunk is decoded into per-channel planes of a scratch buffer the
 * size of one chunk, then interleaved into the caller's rows in the order
 * asked for while the chunk is still in the cache. Not straight into the
 * interleaved rows: OpenEXRCore's specialised unpackers for 3 or 4 half
 * channels pick the output order by version (3.1 writes R G B A from a
 * file's A B G R whatever the pointers say; later versions follow the
 * pointers), the planar ones follow the pointers in every version.
 */
#include "brdfclient.h"

#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <openexr.h>

struct membuf {
        const uint8_t *data;
        size_t size;
};

static int64_t mem_read(exr_const_context_t ctxt, void *ud, void *buf, uint64_t sz, uint64_t off,
                        exr_stream_error_func_ptr_t error_cb)
{
        const struct membuf *m = ud;

        (void)ctxt;
        (void)error_cb;
        if (off >= m->size)
                return 0;
        if (sz > m->size - off)
                sz = m->size - off;
        memcpy(buf, m->data + off, sz);
        return (int64_t)sz;
}

static int64_t mem_size(exr_const_context_t ctxt, void *ud)
{
        (void)ctxt;
        return (int64_t)((const struct membuf *)ud)->size;
}

/* Errors come back as codes and become the caller's message; OpenEXRCore's
 * default handler would also print them to stderr. */
static void quiet_handler(exr_const_context_t ctxt, exr_result_t code, const char *msg)
{
        (void)ctxt;
        (void)code;
        (void)msg;
}

__attribute__((format(printf, 3, 4))) static int set_err(struct brdfc_error *err, int code, const char *fmt, ...)
{
        if (err) {
                va_list ap;

                memset(err, 0, sizeof(*err));
                err->code = code;
                va_start(ap, fmt);
                vsnprintf(err->msg, sizeof(err->msg), fmt, ap);
                va_end(ap);
        }
        return code;
}

struct exr_file {
        struct membuf mb;
        exr_context_t ctx;
        exr_attr_box2i_t dw;
        int32_t width, height, lines, chunks;
        const exr_attr_chlist_t *chl;
};

/* Opens data and checks everything the decode relies on: one scanline part,
 * a data window of at most 65536 x 65536, no subsampled channel, at most
 * BRDFC_EXR_MAX_CHANNELS channels. */
static int exr_open(struct exr_file *f, const void *data, size_t size, struct brdfc_error *err)
{
        exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
        exr_storage_t storage;
        int parts = 0;

        memset(f, 0, sizeof(*f));
        if (!data || size == 0)
                return set_err(err, -EINVAL, "EXR: no data");
        f->mb.data = data;
        f->mb.size = size;
        init.user_data = &f->mb;
        init.read_fn = mem_read;
        init.size_fn = mem_size;
        init.error_handler_fn = quiet_handler;
        exr_result_t rv = exr_start_read(&f->ctx, "<brdfd image>", &init);
        if (rv != EXR_ERR_SUCCESS) {
                f->ctx = NULL;
                return set_err(err, -EINVAL, "EXR: not a readable OpenEXR file (%s)", exr_get_default_error_message(rv));
        }
        if (exr_get_count(f->ctx, &parts) != EXR_ERR_SUCCESS || parts != 1)
                return set_err(err, -ENOTSUP, "EXR: %d parts (only single-part files are decoded)", parts);
        if (exr_get_storage(f->ctx, 0, &storage) != EXR_ERR_SUCCESS || storage != EXR_STORAGE_SCANLINE)
                return set_err(err, -ENOTSUP, "EXR: not a scanline image (tiled or deep)");
        if (exr_get_data_window(f->ctx, 0, &f->dw) != EXR_ERR_SUCCESS || f->dw.max.x < f->dw.min.x ||
            f->dw.max.y < f->dw.min.y || (int64_t)f->dw.max.x - f->dw.min.x >= 65536 ||
            (int64_t)f->dw.max.y - f->dw.min.y >= 65536)
                return set_err(err, -EINVAL, "EXR: unusable data window");
        f->width = f->dw.max.x - f->dw.min.x + 1;
        f->height = f->dw.max.y - f->dw.min.y + 1;
        if (exr_get_channels(f->ctx, 0, &f->chl) != EXR_ERR_SUCCESS || !f->chl || f->chl->num_channels < 1)
                return set_err(err, -EINVAL, "EXR: no channels");
        if (f->chl->num_channels > BRDFC_EXR_MAX_CHANNELS)
                return set_err(err, -ENOTSUP, "EXR: %d channels (at most %d)", f->chl->num_channels,
                               BRDFC_EXR_MAX_CHANNELS);
        for (int i = 0; i < f->chl->num_channels; i++) {
                const exr_attr_chlist_entry_t *e = &f->chl->entries[i];

                if (e->x_sampling != 1 || e->y_sampling != 1)
                        return set_err(err, -ENOTSUP, "EXR: channel %s is subsampled", e->name.str);
                if (e->pixel_type != EXR_PIXEL_UINT && e->pixel_type != EXR_PIXEL_HALF &&
                    e->pixel_type != EXR_PIXEL_FLOAT)
                        return set_err(err, -EINVAL, "EXR: channel %s has an unknown pixel type", e->name.str);
        }
        if (exr_get_scanlines_per_chunk(f->ctx, 0, &f->lines) != EXR_ERR_SUCCESS || f->lines < 1 ||
            exr_get_chunk_count(f->ctx, 0, &f->chunks) != EXR_ERR_SUCCESS ||
            (int64_t)f->chunks * f->lines < f->height)
                return set_err(err, -EINVAL, "EXR: unusable chunk layout");
        return 0;
}

static void exr_close(struct exr_file *f)
{
        if (f->ctx)
                exr_finish(&f->ctx);
}

int brdfc_exr_info(const void *data, size_t size, struct brdfc_exr_info *ret, struct brdfc_error *err)
{
        struct exr_file f;
        exr_compression_t comp = EXR_COMPRESSION_NONE;
        int r = exr_open(&f, data, size, err);

        if (r == 0 && exr_get_compression(f.ctx, 0, &comp) != EXR_ERR_SUCCESS)
                r = set_err(err, -EINVAL, "EXR: no compression attribute");
        if (r == 0) {
                memset(ret, 0, sizeof(*ret));
                ret->width = (uint32_t)f.width;
                ret->height = (uint32_t)f.height;
                ret->x = f.dw.min.x;
                ret->y = f.dw.min.y;
                ret->compression = (int32_t)comp;
                ret->lines_per_chunk = (uint32_t)f.lines;
                ret->n_channels = (uint32_t)f.chl->num_channels;
                for (int i = 0; i < f.chl->num_channels; i++) {
                        const exr_attr_chlist_entry_t *e = &f.chl->entries[i];

                        snprintf(ret->channels[i].name, sizeof(ret->channels[i].name), "%s", e->name.str);
                        ret->channels[i].type = e->pixel_type == EXR_PIXEL_UINT   ? BRDFC_EXR_UINT
                                                : e->pixel_type == EXR_PIXEL_HALF ? BRDFC_EXR_HALF
                                                                                  : BRDFC_EXR_FLOAT;
                }
        }
        exr_close(&f);
        return r;
}

struct decode_job {
        struct exr_file *f;
        float *out;
        const uint32_t *order; /* NULL: file order */
        int first, step;       /* chunks first, first + step, ... */
        exr_result_t rv;
        int32_t bad_y;
};

/* rows (pixels x nc, interleaved) from planes (nc planes of plane floats):
 * pixel p's channel k = plane order[k] (NULL: k). */
static void interleave_rows(float *rows, const float *planes, size_t plane, size_t pixels, unsigned nc,
                            const uint32_t *order)
{
        for (unsigned k = 0; k < nc; k++) {
                const float *src = planes + (size_t)(order ? order[k] : k) * plane;
                float *dst = rows + k;

                for (size_t p = 0; p < pixels; p++)
                        dst[p * nc] = src[p];
        }
}

static void *decode_run(void *arg)
{
        struct decode_job *j = arg;
        struct exr_file *f = j->f;
        exr_decode_pipeline_t dec = EXR_DECODE_PIPELINE_INITIALIZER;
        unsigned nc = (unsigned)f->chl->num_channels;
        size_t row = (size_t)f->width * nc, plane = (size_t)f->width * (size_t)f->lines;
        float *scratch = malloc(plane * nc * sizeof(float));
        bool init = false;
        exr_result_t rv = scratch ? EXR_ERR_SUCCESS : EXR_ERR_OUT_OF_MEMORY;

        for (int ci_idx = j->first; rv == EXR_ERR_SUCCESS && ci_idx < f->chunks; ci_idx += j->step) {
                int32_t y = f->dw.min.y + ci_idx * f->lines;
                exr_chunk_info_t ci;

                if (y > f->dw.max.y)
                        break;
                j->bad_y = y;
                rv = exr_read_scanline_chunk_info(f->ctx, 0, y, &ci);
                if (rv != EXR_ERR_SUCCESS)
                        break;
                if (ci.start_y < f->dw.min.y || ci.height < 1 || ci.height > f->lines ||
                    ci.start_y + ci.height - 1 > f->dw.max.y || ci.width != f->width) {
                        rv = EXR_ERR_BAD_CHUNK_LEADER;
                        break;
                }
                rv = init ? exr_decoding_update(f->ctx, 0, &ci, &dec) : exr_decoding_initialize(f->ctx, 0, &ci, &dec);
                if (rv != EXR_ERR_SUCCESS)
                        break;
                init = true;
                if (dec.channel_count != (int16_t)nc) {
                        rv = EXR_ERR_INCORRECT_CHUNK;
                        break;
                }
                for (int16_t c = 0; c < dec.channel_count; c++) {
                        exr_coding_channel_info_t *ch = &dec.channels[c];

                        if (ch->width != f->width || ch->height != ci.height) {
                                rv = EXR_ERR_INCORRECT_CHUNK;
                                break;
                        }
                        ch->decode_to_ptr = (uint8_t *)(scratch + (size_t)c * plane);
                        ch->user_pixel_stride = (int32_t)sizeof(float);
                        ch->user_line_stride = f->width * (int32_t)sizeof(float);
                        ch->user_data_type = EXR_PIXEL_FLOAT;
                        ch->user_bytes_per_element = sizeof(float);
                }
                if (rv != EXR_ERR_SUCCESS)
                        break;
                rv = exr_decoding_choose_default_routines(f->ctx, 0, &dec);
                if (rv == EXR_ERR_SUCCESS)
                        rv = exr_decoding_run(f->ctx, 0, &dec);
                if (rv == EXR_ERR_SUCCESS)
                        interleave_rows(j->out + (size_t)(ci.start_y - f->dw.min.y) * row, scratch, plane,
                                        (size_t)f->width * (size_t)ci.height, nc, j->order);
        }
        if (init)
                exr_decoding_destroy(f->ctx, &dec);
        free(scratch);
        j->rv = rv;
        return NULL;
}

int brdfc_exr_decode(const void *data, size_t size, float *out, size_t out_floats, const uint32_t *order,
                     uint32_t n_order, int threads, struct brdfc_error *err)
{
        struct exr_file f;
        struct decode_job jobs[2];
        pthread_t th;
        bool identity = true, started = false;
        int r = exr_open(&f, data, size, err), n = 1;

        if (r < 0)
                goto out;
        unsigned nc = (unsigned)f.chl->num_channels;
        size_t need = (size_t)f.width * (size_t)f.height * nc;
        if (!out || out_floats != need) {
                r = set_err(err, -EINVAL, "EXR: the output holds %zu floats, the image %d x %d x %u needs %zu",
                            out_floats, f.width, f.height, nc, need);
                goto out;
        }
        if (order) {
                bool seen[BRDFC_EXR_MAX_CHANNELS] = { false };

                if (n_order != nc) {
                        r = set_err(err, -EINVAL, "EXR: order names %u channels, the file has %u", n_order, nc);
                        goto out;
                }
                for (unsigned k = 0; k < nc; k++) {
                        if (order[k] >= nc || seen[order[k]]) {
                                r = set_err(err, -EINVAL, "EXR: order is not a permutation of the %u channels", nc);
                                goto out;
                        }
                        seen[order[k]] = true;
                        identity = identity && order[k] == k;
                }
        }
        /* Reads the chunk table once before any thread does. */
        {
                exr_chunk_info_t ci;
                exr_result_t rv = exr_read_scanline_chunk_info(f.ctx, 0, f.dw.min.y, &ci);

                if (rv != EXR_ERR_SUCCESS) {
                        r = set_err(err, -EINVAL, "EXR: chunk table unreadable (%s)", exr_get_default_error_message(rv));
                        goto out;
                }
        }
        if (threads > 1 && f.chunks > 1)
                n = 2;
        for (int t = 0; t < n; t++)
                jobs[t] = (struct decode_job){ .f = &f, .out = out, .order = identity ? NULL : order,
                                               .first = t, .step = n, .rv = EXR_ERR_SUCCESS };
        if (n == 2 && pthread_create(&th, NULL, decode_run, &jobs[1]) == 0)
                started = true;
        else if (n == 2)
                jobs[0].step = 1, n = 1; /* no thread: all chunks here */
        decode_run(&jobs[0]);
        if (started)
                pthread_join(th, NULL);
        for (int t = 0; t < n; t++)
                if (jobs[t].rv != EXR_ERR_SUCCESS) {
                        r = set_err(err, -EINVAL, "EXR: decoding the chunk at line %d: %s", (int)jobs[t].bad_y,
                                    exr_get_default_error_message(jobs[t].rv));
                        break;
                }
out:
        exr_close(&f);
        return r;
}
