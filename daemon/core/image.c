#include "image.h"

#include "hugebuf.h"

#include <errno.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>

static const unsigned layer_channels[IMAGE_LAYER_COUNT] = { 4, 3, 3, 3, 3, 1 };

static const char *const layer_names[IMAGE_LAYER_COUNT] = {
        "beauty", "diffuse", "specular", "albedo", "normal", "depth",
};

/* Channel names follow OpenEXR's conventions: the beauty layer is the
 * unprefixed RGBA, other layers are "layer.C", depth is the standard "Z". */
static const char *const channel_names[IMAGE_LAYER_COUNT][IMAGE_MAX_CHANNELS] = {
        { "R", "G", "B", "A" },
        { "diffuse.R", "diffuse.G", "diffuse.B", NULL },
        { "specular.R", "specular.G", "specular.B", NULL },
        { "albedo.R", "albedo.G", "albedo.B", NULL },
        { "N.X", "N.Y", "N.Z", NULL },
        { "Z", NULL, NULL, NULL },
};

unsigned image_layer_channels(enum image_layer layer)
{
        return (unsigned)layer < IMAGE_LAYER_COUNT ? layer_channels[layer] : 0;
}

const char *image_layer_name(enum image_layer layer)
{
        return (unsigned)layer < IMAGE_LAYER_COUNT ? layer_names[layer] : "unknown";
}

const char *image_channel_name(enum image_layer layer, unsigned c)
{
        if ((unsigned)layer >= IMAGE_LAYER_COUNT || c >= layer_channels[layer])
                return NULL;
        return channel_names[layer][c];
}

/* Layers of 2 MiB and more go on transparent huge pages where the kernel
 * allows it (THP "madvise" mode): a 1024x1024 beauty layer is then 8 page
 * faults instead of 4096, which on a virtual machine is most of the cost
 * of touching a fresh frame. Zero-filled like calloc when zero is set;
 * else left as allocated (the renderer writes every pixel of every layer,
 * so zeroing first only doubles the memory traffic; the pages are then
 * first touched by the workers that write them, in parallel).
 *
 * Freed layers of huge-page size are kept (hugebuf.h: at most
 * HUGEBUF_CACHE_BYTES in HUGEBUF_SLOTS buffers, process-wide, shared with
 * the EXR encoder's output buffers) and handed to the next image of the
 * same size: a render then writes into memory whose pages are already
 * mapped, instead of taking a page fault and a kernel page clear per
 * 2 MiB (per 4 KiB where huge pages are unavailable), which on this VM
 * cost more than shading the AOV layers. */
static void layer_release(void *p, size_t bytes)
{
        if (!p)
                return;
        if (bytes >= HUGEBUF_MIN)
                hugebuf_free(p, hugebuf_rounded(bytes));
        else
                free(p);
}

static void *layer_alloc(size_t bytes, bool zero)
{
        size_t cap;
        void *p;

        if (bytes < HUGEBUF_MIN)
                return zero ? calloc(1, bytes) : malloc(bytes);
        p = hugebuf_alloc(bytes, &cap);
        if (p && zero)
                memset(p, 0, bytes);
        return p;
}

/* Returns 0 and the byte size of one layer, or -EOVERFLOW. */
static int layer_bytes(uint32_t width, uint32_t height, unsigned channels, size_t *ret)
{
        size_t px;

        if (__builtin_mul_overflow((size_t)width, (size_t)height, &px) ||
            __builtin_mul_overflow(px, (size_t)channels * sizeof(float), ret))
                return -EOVERFLOW;
        return 0;
}

size_t image_memory_estimate(uint32_t width, uint32_t height, uint32_t layer_mask)
{
        size_t total = sizeof(struct image), b;

        layer_mask |= IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY);
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                if (!(layer_mask & IMAGE_LAYER_BIT(l)))
                        continue;
                if (layer_bytes(width, height, layer_channels[l], &b) < 0 ||
                    __builtin_add_overflow(total, b, &total))
                        return SIZE_MAX;
        }
        return total;
}

static int image_alloc(uint32_t width, uint32_t height, uint32_t layer_mask, bool zero,
                       struct image **ret, struct core_error *err)
{
        struct image *img;
        size_t b;

        if (width == 0 || height == 0)
                return core_error_set(err, -EINVAL, "image: size %ux%u is empty", width, height);
        if (layer_mask & ~IMAGE_LAYERS_ALL)
                return core_error_set(err, -EINVAL, "image: unknown layer bits 0x%x",
                                      layer_mask & ~IMAGE_LAYERS_ALL);
        layer_mask |= IMAGE_LAYER_BIT(IMAGE_LAYER_BEAUTY);
        img = calloc(1, sizeof(*img));
        if (!img)
                return core_error_set(err, -ENOMEM, "image: out of memory");
        img->width = img->full_width = width;
        img->height = img->full_height = height;
        img->layer_mask = layer_mask;
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                if (!(layer_mask & IMAGE_LAYER_BIT(l)))
                        continue;
                if (layer_bytes(width, height, layer_channels[l], &b) < 0) {
                        image_free(img);
                        return core_error_set(err, -EOVERFLOW, "image: size %ux%u overflows",
                                              width, height);
                }
                img->layers[l] = layer_alloc(b, zero);
                if (!img->layers[l]) {
                        image_free(img);
                        return core_error_set(err, -ENOMEM, "image: out of memory for %ux%u %s",
                                              width, height, layer_names[l]);
                }
        }
        *ret = img;
        return 0;
}

int image_new(uint32_t width, uint32_t height, uint32_t layer_mask,
              struct image **ret, struct core_error *err)
{
        return image_alloc(width, height, layer_mask, true, ret, err);
}

int image_new_unzeroed(uint32_t width, uint32_t height, uint32_t layer_mask,
                       struct image **ret, struct core_error *err)
{
        return image_alloc(width, height, layer_mask, false, ret, err);
}

void image_free(struct image *img)
{
        if (!img)
                return;
        for (unsigned l = 0; l < IMAGE_LAYER_COUNT; l++) {
                size_t b = 0;

                if (img->layers[l] && layer_bytes(img->width, img->height, layer_channels[l], &b) == 0)
                        layer_release(img->layers[l], b);
                else
                        free(img->layers[l]);
        }
        free(img);
}

float *image_pixel(const struct image *img, enum image_layer layer, uint32_t x, uint32_t y)
{
        if ((unsigned)layer >= IMAGE_LAYER_COUNT || !img->layers[layer] ||
            x >= img->width || y >= img->height)
                return NULL;
        return img->layers[layer] +
               ((size_t)y * img->width + x) * layer_channels[layer];
}

size_t image_memory_bytes(const struct image *img)
{
        return img ? image_memory_estimate(img->width, img->height, img->layer_mask) : 0;
}
