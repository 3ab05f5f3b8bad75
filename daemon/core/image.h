/* Float image layers: the render core's output before encoding.
 *
 * Every layer is stored interleaved (all channels of a pixel together),
 * row-major, top row first, as 32-bit float. The image covers the data
 * window [x0, x0 + width) x [y0, y0 + height) of a display window of
 * full_width x full_height pixels (a crop window renders a part of the
 * frame; OpenEXR keeps both windows). */
#ifndef BRDFD_CORE_IMAGE_H
#define BRDFD_CORE_IMAGE_H

#include <stddef.h>
#include <stdint.h>

#include "error.h"

enum image_layer {
        IMAGE_LAYER_BEAUTY,   /* R G B A: always present */
        IMAGE_LAYER_DIFFUSE,  /* diffuse.R/G/B: the k_d (N.L) part */
        IMAGE_LAYER_SPECULAR, /* specular.R/G/B: the paper's specular part alone */
        IMAGE_LAYER_ALBEDO,   /* albedo.R/G/B: k_d + k_s * directional albedo */
        IMAGE_LAYER_NORMAL,   /* N.X/N.Y/N.Z: world-space shading normal */
        IMAGE_LAYER_DEPTH,    /* Z: distance along the primary ray, 0 where it misses (alpha 0) */
        IMAGE_LAYER_COUNT,
};

#define IMAGE_LAYER_BIT(l) (1u << (l))
#define IMAGE_LAYERS_ALL ((1u << IMAGE_LAYER_COUNT) - 1u)
#define IMAGE_MAX_CHANNELS 4

struct image {
        uint32_t width, height;           /* data window size */
        uint32_t x0, y0;                  /* data window origin in the display window */
        uint32_t full_width, full_height; /* display window */
        uint32_t layer_mask;              /* IMAGE_LAYER_BIT()s present */
        float *layers[IMAGE_LAYER_COUNT]; /* NULL for absent layers */
};

/* Allocates an image with the layers of layer_mask (beauty is always added),
 * zero-filled. The data window equals the display window; set x0/y0/full_*
 * afterwards for a crop. -EINVAL for a zero or overflowing size, -ENOMEM. */
int image_new(uint32_t width, uint32_t height, uint32_t layer_mask,
              struct image **ret, struct core_error *err);
/* The same, the pixels left unset: for a writer that sets every pixel of
 * every layer (render_run). */
int image_new_unzeroed(uint32_t width, uint32_t height, uint32_t layer_mask,
                       struct image **ret, struct core_error *err);
void image_free(struct image *img);

unsigned image_layer_channels(enum image_layer layer);
/* "beauty", "diffuse", ... (the name used in plans and EXR headers). */
const char *image_layer_name(enum image_layer layer);
/* EXR channel name of channel c of a layer: "R", "diffuse.G", "N.X", "Z". */
const char *image_channel_name(enum image_layer layer, unsigned c);

/* Pointer to the first channel of pixel (x, y) of the data window, or NULL
 * when the layer is absent or (x, y) is outside. */
float *image_pixel(const struct image *img, enum image_layer layer,
                   uint32_t x, uint32_t y);

size_t image_memory_bytes(const struct image *img);
/* Bytes image_new would allocate (for limits and plans). */
size_t image_memory_estimate(uint32_t width, uint32_t height, uint32_t layer_mask);

#endif
