/* Lights (internal): validated, precomputed, sampled from a shading point.
 * Radiometric conventions are in render.h. */
#ifndef BRDFD_CORE_LIGHT_H
#define BRDFD_CORE_LIGHT_H

#include <math.h>
#include <stdbool.h>

#include "error.h"
#include "render.h"

struct light {
        enum light_type type;
        bool shadows;
        float rgb[3];          /* color * intensity */
        float pos[3];          /* point, spot; rect corner */
        float dir[3];          /* unit: direction light travels (directional, spot) */
        float cos_inner, cos_outer;
        float u[3], v[3];      /* rect edges */
        float normal[3];       /* rect: unit u x v */
        float area;            /* rect */
};

/* The incident light at a point, for next-event estimation. */
struct light_sample {
        float wi[3];      /* unit, towards the light */
        float dist;       /* to the light (INFINITY for directional, environment) */
        float li[3];      /* incident radiance / pdf: multiplies fcos directly */
        float pdf;        /* solid-angle pdf (0 for delta lights) */
        bool delta;
};

int light_init(const struct light_desc *d, struct light *ret, struct core_error *err);

/* Samples light l from P with shading normal N (environment: cosine
 * around N). u1, u2 in [0,1). Returns false when no light arrives. */
bool light_sample(const struct light *l, const float P[3], const float N[3], float u1, float u2,
                  struct light_sample *ret);

/* Solid-angle pdf with which light_sample would pick wi from P (N), for
 * MIS; rect: *ret_t is the distance to the rectangle, INFINITY if missed. */
float light_pdf(const struct light *l, const float P[3], const float N[3], const float wi[3],
                float *ret_t);

/* Ray/rect: distance t > 0 to the emitting side, or INFINITY. */
float light_rect_hit(const struct light *l, const float org[3], const float dir[3]);

static inline float dot3f(const float a[3], const float b[3])
{
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

#endif
