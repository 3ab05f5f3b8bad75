/* PNG preview through libpng's simplified API (png_image_write_to_memory):
 * the library does the encoding, this file only tone-maps. */
#include "png.h"

#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* Our own header is also "png.h" and comes first on the include path. */
#include <libpng16/png.h>

#include "atomicfile.h"

void png_preview_options_default(struct png_preview_options *opts)
{
        memset(opts, 0, sizeof(*opts));
        opts->tonemap = PNG_TONEMAP_CLAMP;
        opts->layer = IMAGE_LAYER_BEAUTY;
}

/* IEC 61966-2-1 sRGB transfer function. */
static float srgb_oetf(float x)
{
        return x <= 0.0031308f ? 12.92f * x : 1.055f * powf(x, 1.0f / 2.4f) - 0.055f;
}

static uint8_t to_byte(float x)
{
        if (!(x > 0.0f)) /* also NaN */
                return 0;
        if (x >= 1.0f)
                return 255;
        return (uint8_t)lrintf(x * 255.0f);
}

static float tonemap(float x, const struct png_preview_options *o, float scale)
{
        x *= scale;
        if (!isfinite(x) || x < 0.0f)
                x = x > 0.0f ? 1.0f : 0.0f;
        if (o->tonemap == PNG_TONEMAP_REINHARD)
                x = x / (1.0f + x);
        return srgb_oetf(fminf(x, 1.0f));
}

/* RGBA 8-bit pixels of the chosen layer: alpha from beauty, 1 otherwise. */
static uint8_t *tonemapped_rgba(const struct image *img, const struct png_preview_options *o)
{
        size_t n = (size_t)img->width * img->height;
        unsigned layer = (unsigned)o->layer, ch = image_layer_channels(layer);
        const float *src = img->layers[layer], *beauty = img->layers[IMAGE_LAYER_BEAUTY];
        float scale = exp2f(o->exposure_stops);
        uint8_t *px = malloc(n * 4);

        if (!px)
                return NULL;
        for (size_t i = 0; i < n; i++) {
                for (unsigned c = 0; c < 3; c++)
                        px[4 * i + c] = to_byte(tonemap(src[i * ch + (ch == 1 ? 0 : c)], o, scale));
                px[4 * i + 3] = layer == IMAGE_LAYER_BEAUTY ? to_byte(beauty[4 * i + 3]) : 255;
        }
        return px;
}

static int check_preview(const struct image *img, const struct png_preview_options *opts,
                         struct core_error *err)
{
        if (!img || img->width == 0 || img->height == 0 || img->width > INT32_MAX / 4)
                return core_error_set(err, -EINVAL, "png: empty or oversized image");
        if (opts->layer < 0 || opts->layer >= IMAGE_LAYER_COUNT || !img->layers[opts->layer])
                return core_error_set(err, -EINVAL, "png.layer: %d not in the image", opts->layer);
        if (!isfinite(opts->exposure_stops) || fabsf(opts->exposure_stops) > 64.0f)
                return core_error_set(err, -EINVAL, "png.exposure_stops: must be finite, |x| <= 64");
        if (opts->tonemap != PNG_TONEMAP_CLAMP && opts->tonemap != PNG_TONEMAP_REINHARD)
                return core_error_set(err, -EINVAL, "png.tonemap: unknown %d", (int)opts->tonemap);
        return 0;
}

int png_preview_rgb8(const struct image *img, const struct png_preview_options *opts, uint8_t **ret_px,
                     struct core_error *err)
{
        struct png_preview_options defaults;
        uint8_t *px;
        size_t n;
        int r;

        if (!opts) {
                png_preview_options_default(&defaults);
                opts = &defaults;
        }
        r = check_preview(img, opts, err);
        if (r < 0)
                return r;
        px = tonemapped_rgba(img, opts);
        if (!px)
                return core_error_set(err, -ENOMEM, "png: out of memory");
        /* RGBA to RGB in place: each pixel moves to a lower offset. */
        n = (size_t)img->width * img->height;
        for (size_t i = 0; i < n; i++)
                memmove(px + 3 * i, px + 4 * i, 3);
        *ret_px = px;
        return 0;
}

int png_write_preview(const struct image *img, const struct png_preview_options *opts,
                      void **ret_buf, size_t *ret_len, struct core_error *err)
{
        struct png_preview_options defaults;
        png_image pi;
        png_alloc_size_t len = 0;
        uint8_t *px;
        void *buf;
        int r;

        if (!opts) {
                png_preview_options_default(&defaults);
                opts = &defaults;
        }
        r = check_preview(img, opts, err);
        if (r < 0)
                return r;
        px = tonemapped_rgba(img, opts);
        if (!px)
                return core_error_set(err, -ENOMEM, "png: out of memory");
        memset(&pi, 0, sizeof(pi));
        pi.version = PNG_IMAGE_VERSION;
        pi.width = img->width;
        pi.height = img->height;
        /* The bytes are already sRGB encoded: 8-bit formats are sRGB to libpng. */
        pi.format = PNG_FORMAT_RGBA;
        /* First call sizes the buffer, second one writes. */
        if (!png_image_write_get_memory_size(pi, len, 0, px, 0, NULL)) {
                png_image_free(&pi);
                free(px);
                return core_error_set(err, -EIO, "png: %s", pi.message);
        }
        buf = malloc(len);
        if (!buf || !png_image_write_to_memory(&pi, buf, &len, 0, px, 0, NULL)) {
                r = core_error_set(err, buf ? -EIO : -ENOMEM, "png: %s", buf ? pi.message : "out of memory");
                png_image_free(&pi);
                free(buf);
                free(px);
                return r;
        }
        free(px);
        *ret_buf = buf;
        *ret_len = len;
        return 0;
}

int png_write_preview_path(const struct image *img, const struct png_preview_options *opts,
                           const char *path, struct core_error *err)
{
        void *buf;
        size_t len;
        int r = png_write_preview(img, opts, &buf, &len, err);

        if (r < 0)
                return r;
        r = write_file_atomic(path, buf, len, err);
        free(buf);
        return r;
}
