/* The preview's EXR decoder against images of known pixels, encoded by
 * the render core's writer in half and float and with each lossless
 * compression: every channel must come back in its place (R G B A), to
 * half precision for half files and exactly for float files. */
#include <math.h>

#include "exr.h"
#include "exrread.h"
#include "testutil.h"

#define W 37
#define H 53 /* odd sizes: chunks of 16/32 scanlines end short */

static float value(uint32_t x, uint32_t y, int c)
{
        switch (c) {
        case 0:
                return (float)x / W;
        case 1:
                return (float)y / H * 4.0f; /* > 1: HDR values survive */
        case 2:
                return 0.25f + 0.001f * (float)((x * 7 + y) % 13);
        default:
                return (x + y) % 2 ? 1.0f : 0.5f;
        }
}

static void roundtrip(enum exr_out_pixel pixel, enum exr_out_compression comp)
{
        struct exr_write_options opts;
        struct core_error err = { 0 };
        struct image *img, *back = NULL;
        void *buf = NULL;
        size_t len = 0;
        double tol = pixel == EXR_OUT_HALF ? 4.0 / 2048.0 : 0.0;

        CHECK(image_new(W, H, 0, &img, &err) == 0, "%s", err.msg);
        for (uint32_t y = 0; y < H; y++)
                for (uint32_t x = 0; x < W; x++)
                        for (int c = 0; c < 4; c++)
                                image_pixel(img, IMAGE_LAYER_BEAUTY, x, y)[c] = value(x, y, c);
        exr_write_options_default(&opts);
        opts.pixel = pixel;
        opts.compression = comp;
        CHECK(exr_encode(img, &opts, &buf, &len, &err) == 0, "encode: %s", err.msg);
        CHECK(preview_decode_exr(buf, len, &back, &err) == 0, "decode (%s): %s", exr_out_compression_name(comp),
              err.msg);
        if (back) {
                CHECK(back->width == W && back->height == H, "%ux%u", back->width, back->height);
                int bad = 0;
                for (uint32_t y = 0; y < H && !bad; y++)
                        for (uint32_t x = 0; x < W && !bad; x++)
                                for (int c = 0; c < 4; c++) {
                                        float got = image_pixel(back, IMAGE_LAYER_BEAUTY, x, y)[c];
                                        double want = value(x, y, c);

                                        if (fabs(got - want) > tol * fmax(1.0, fabs(want))) {
                                                CHECK(0, "%s %s pixel (%u,%u) channel %d: %g, expected %g",
                                                      pixel == EXR_OUT_HALF ? "half" : "float",
                                                      exr_out_compression_name(comp), x, y, c, got, want);
                                                bad = 1;
                                                break;
                                        }
                                }
                image_free(back);
        }
        free(buf);
        image_free(img);
}

int main(void)
{
        const enum exr_out_compression comps[] = { EXR_OUT_COMPRESSION_NONE, EXR_OUT_COMPRESSION_RLE,
                                                   EXR_OUT_COMPRESSION_ZIPS, EXR_OUT_COMPRESSION_ZIP,
                                                   EXR_OUT_COMPRESSION_PIZ };
        struct core_error err = { 0 };
        struct image *img = NULL;
        static const char junk[] = "this is not an OpenEXR file, just text";

        for (size_t i = 0; i < sizeof(comps) / sizeof(comps[0]); i++) {
                roundtrip(EXR_OUT_HALF, comps[i]);
                roundtrip(EXR_OUT_FLOAT, comps[i]);
        }
        CHECK(preview_decode_exr(junk, sizeof(junk), &img, &err) < 0 && img == NULL, "junk decoded");
        if (test_failures)
                fprintf(stderr, "%d check(s) failed\n", test_failures);
        return test_failures ? 1 : 0;
}
