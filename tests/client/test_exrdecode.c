/* libbrdfclient's EXR decode (brdfc_exr_info, brdfc_exr_decode) against
 * images of known pixels with every layer, encoded by the render core's
 * writer in half and float with each lossless compression brdfd offers,
 * and with a crop's data window: every channel of every layer in its place
 * (file order, a permutation, 1 and 2 threads), exactly for float files and
 * to half precision for half files; an output of the wrong size refused
 * before decoding; truncated and corrupted files refused with -EINVAL or
 * decoded without reading or writing outside the buffers (ASan, memcheck). */
#include <errno.h>
#include <math.h>

#include "brdfclient.h"
#include "exr.h"
#include "testutil.h"

#define W 37
#define H 53 /* odd sizes: chunks of 16/32 scanlines end short */

static float value(uint32_t x, uint32_t y, unsigned layer, unsigned c)
{
        return (float)x / W + (float)y / H * 4.0f + 0.125f * (float)c + (float)layer * 10.0f +
               0.001f * (float)((x * 7 + y) % 13);
}

static struct image *make_image(void)
{
        struct core_error err = { 0 };
        struct image *img = NULL;

        CHECK(image_new(W, H, IMAGE_LAYERS_ALL, &img, &err) == 0, "%s", err.msg);
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++)
                for (uint32_t y = 0; y < H; y++)
                        for (uint32_t x = 0; x < W; x++)
                                for (unsigned c = 0; c < image_layer_channels(l); c++)
                                        image_pixel(img, l, x, y)[c] = value(x, y, l, c);
        return img;
}

/* The layer and channel of an EXR channel name. */
static int find_channel(const char *name, unsigned *layer, unsigned *c)
{
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++)
                for (unsigned k = 0; k < image_layer_channels(l); k++)
                        if (strcmp(image_channel_name(l, k), name) == 0) {
                                *layer = l, *c = k;
                                return 0;
                        }
        return -1;
}

static void check_pixels(const struct brdfc_exr_info *inf, const float *out, const uint32_t *order, bool half,
                         const char *what)
{
        unsigned nc = inf->n_channels;
        int bad = 0;

        for (unsigned k = 0; k < nc && !bad; k++) {
                unsigned l = 0, c = 0;
                const char *name = inf->channels[order ? order[k] : k].name;

                if (find_channel(name, &l, &c) < 0) {
                        CHECK(0, "%s: unknown channel %s", what, name);
                        return;
                }
                for (uint32_t y = 0; y < inf->height && !bad; y++)
                        for (uint32_t x = 0; x < inf->width; x++) {
                                float got = out[((size_t)y * inf->width + x) * nc + k];
                                float want = value(x, y, l, c); /* data-window relative */

                                if (half ? fabsf(got - want) > fmaxf(1.0f, fabsf(want)) / 1024.0f : got != want) {
                                        CHECK(0, "%s: pixel (%u,%u) %s = %.9g, expected %.9g", what, x, y, name,
                                              (double)got, (double)want);
                                        bad = 1;
                                        break;
                                }
                        }
        }
}

static void *encode(struct image *img, enum exr_out_pixel pixel, enum exr_out_compression comp, size_t *len)
{
        struct exr_write_options opts;
        struct core_error err = { 0 };
        void *buf = NULL;

        exr_write_options_default(&opts);
        opts.pixel = pixel;
        opts.compression = comp;
        opts.threads = 1;
        CHECK(exr_encode(img, &opts, &buf, len, &err) == 0, "encode: %s", err.msg);
        return buf;
}

static void roundtrip(struct image *img, enum exr_out_pixel pixel, enum exr_out_compression comp, const char *tag)
{
        struct brdfc_error err;
        struct brdfc_exr_info inf;
        size_t len = 0;
        void *buf = encode(img, pixel, comp, &len);
        char what[96];
        bool half = pixel == EXR_OUT_HALF;

        snprintf(what, sizeof(what), "%s %s %s", tag, half ? "half" : "float", exr_out_compression_name(comp));
        if (!buf)
                return;
        CHECK(brdfc_exr_info(buf, len, &inf, &err) == 0, "%s: info: %s", what, err.msg);
        CHECK(inf.width == img->width && inf.height == img->height && inf.x == (int32_t)img->x0 &&
                      inf.y == (int32_t)img->y0 && inf.n_channels == 17,
              "%s: %ux%u at %d,%d, %u channels", what, inf.width, inf.height, inf.x, inf.y, inf.n_channels);
        for (unsigned k = 0; k < inf.n_channels; k++)
                CHECK(inf.channels[k].type == (half ? BRDFC_EXR_HALF : BRDFC_EXR_FLOAT), "%s: type", what);
        size_t n = (size_t)inf.width * inf.height * inf.n_channels;
        float *out = malloc(n * sizeof(float));
        uint32_t rev[BRDFC_EXR_MAX_CHANNELS];

        for (unsigned k = 0; k < inf.n_channels; k++)
                rev[k] = inf.n_channels - 1 - k;
        for (int threads = 1; threads <= 2; threads++) {
                memset(out, 0xff, n * sizeof(float));
                CHECK(brdfc_exr_decode(buf, len, out, n, NULL, 0, threads, &err) == 0, "%s: %s", what, err.msg);
                check_pixels(&inf, out, NULL, half, what);
                memset(out, 0xff, n * sizeof(float));
                CHECK(brdfc_exr_decode(buf, len, out, n, rev, inf.n_channels, threads, &err) == 0, "%s: %s",
                      what, err.msg);
                check_pixels(&inf, out, rev, half, what);
        }
        /* The output's size and the order are checked before decoding. */
        CHECK(brdfc_exr_decode(buf, len, out, n - 1, NULL, 0, 1, &err) == -EINVAL, "short output accepted");
        CHECK_MSG(err.msg, "needs");
        CHECK(brdfc_exr_decode(buf, len, NULL, n, NULL, 0, 1, &err) == -EINVAL, "NULL output accepted");
        rev[0] = rev[1];
        CHECK(brdfc_exr_decode(buf, len, out, n, rev, inf.n_channels, 1, &err) == -EINVAL, "bad order accepted");
        CHECK(brdfc_exr_decode(buf, len, out, n, rev, 3, 1, &err) == -EINVAL, "short order accepted");
        free(out);
        free(buf);
}

/* Every truncation length near the start, a sample of the rest, and one
 * byte flipped at every offset of the header and chunk table and at a
 * sample of the pixel data: an error, or a decode that stays in bounds. */
static void damage(struct image *img)
{
        size_t len = 0;
        uint8_t *buf = encode(img, EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, &len);
        struct brdfc_exr_info inf;
        struct brdfc_error err;
        size_t n = (size_t)W * H * 17;
        float *out = malloc(n * sizeof(float));
        int refused = 0, tried = 0;

        if (!buf || !out)
                return;
        for (size_t cut = 0; cut < len; cut += cut < 1200 ? 1 : 97) {
                int r = brdfc_exr_info(buf, cut, &inf, &err);

                if (r == 0)
                        r = brdfc_exr_decode(buf, cut, out, n, NULL, 0, 2, &err);
                CHECK(r == -EINVAL || r == -ENOTSUP, "truncated at %zu of %zu: %d", cut, len, r);
                CHECK(r == 0 || err.msg[0] != '\0', "no message");
        }
        uint8_t *copy = malloc(len);
        for (size_t pos = 0; pos < len; pos += pos < 1200 ? 1 : 61) {
                memcpy(copy, buf, len);
                copy[pos] ^= 0x5a;
                int r = brdfc_exr_info(copy, len, &inf, &err);

                if (r == 0 && (size_t)inf.width * inf.height * inf.n_channels == n)
                        r = brdfc_exr_decode(copy, len, out, n, NULL, 0, 2, &err);
                tried++;
                refused += r < 0;
        }
        CHECK(refused > 0 && tried > refused / 2, "%d of %d flips refused", refused, tried);
        free(copy);
        free(out);
        free(buf);
}

int main(void)
{
        const enum exr_out_compression comps[] = { EXR_OUT_COMPRESSION_NONE, EXR_OUT_COMPRESSION_RLE,
                                                   EXR_OUT_COMPRESSION_ZIPS, EXR_OUT_COMPRESSION_ZIP,
                                                   EXR_OUT_COMPRESSION_PIZ };
        static const char junk[] = "this is not an OpenEXR file, just text";
        struct brdfc_error err;
        struct brdfc_exr_info inf;
        struct image *img = make_image();

        if (!img)
                return 1;
        for (size_t i = 0; i < sizeof(comps) / sizeof(comps[0]); i++) {
                roundtrip(img, EXR_OUT_HALF, comps[i], "full");
                roundtrip(img, EXR_OUT_FLOAT, comps[i], "full");
        }
        /* A crop: the data window at (11, 7) of a 100 x 90 display window. */
        img->x0 = 11, img->y0 = 7, img->full_width = 100, img->full_height = 90;
        roundtrip(img, EXR_OUT_HALF, EXR_OUT_COMPRESSION_ZIP, "crop");
        roundtrip(img, EXR_OUT_FLOAT, EXR_OUT_COMPRESSION_PIZ, "crop");
        img->x0 = img->y0 = 0, img->full_width = W, img->full_height = H;
        damage(img);
        CHECK(brdfc_exr_info(junk, sizeof(junk), &inf, &err) == -EINVAL, "junk accepted");
        CHECK_MSG(err.msg, "not a readable OpenEXR file");
        CHECK(brdfc_exr_info(NULL, 0, &inf, NULL) == -EINVAL, "NULL accepted");
        image_free(img);
        if (test_failures)
                fprintf(stderr, "%d check(s) failed\n", test_failures);
        return test_failures ? 1 : 0;
}
