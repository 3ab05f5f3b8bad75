/* Helpers for the render tests and benchmarks: procedural meshes, a tiny
 * OFF reader, an OpenEXRCore reader for checking written files, checks. */
#ifndef BRDFD_TESTS_RTEST_H
#define BRDFD_TESTS_RTEST_H

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "image.h"

extern int rtest_failures;

#define CHECK(cond, ...)                                                               \
        do {                                                                           \
                if (!(cond)) {                                                         \
                        fprintf(stderr, "%s:%d: CHECK(%s) failed: ", __FILE__, __LINE__, #cond); \
                        fprintf(stderr, __VA_ARGS__);                                  \
                        fputc('\n', stderr);                                           \
                        rtest_failures++;                                              \
                }                                                                      \
        } while (0)

#define REQUIRE(cond, ...)                                                             \
        do {                                                                           \
                if (!(cond)) {                                                         \
                        CHECK(cond, __VA_ARGS__);                                      \
                        exit(1);                                                       \
                }                                                                      \
        } while (0)

struct rmesh {
        float *pos;
        uint32_t *idx;
        float *nrm; /* may be NULL */
        uint32_t nv, nt;
};

void rmesh_free(struct rmesh *m);
/* Unit icosphere subdivided `levels` times (20 * 4^levels triangles),
 * with exact sphere normals. */
void rmesh_icosphere(unsigned levels, float radius, struct rmesh *m);
/* Square [-h, h]^2 in the plane z = z0, normal +z, two triangles. */
void rmesh_plane(float h, float z0, struct rmesh *m);
/* Open hemispherical bowl (inner and outer wall, rim), radius r, opening
 * towards +z: a non-convex object that sees itself. */
void rmesh_bowl(unsigned seg, float r, float thickness, struct rmesh *m);
/* Midpoint subdivision: every triangle into 4 (flat, same shape). */
void rmesh_subdivide(struct rmesh *m);
/* Centre and scale so the bounding box is [-1, 1] on its longest axis. */
void rmesh_normalize(struct rmesh *m);
/* OFF reader (triangles; polygons fanned). Returns 0 or -errno. */
int rmesh_read_off(const char *path, struct rmesh *m);
/* Extracts data/meshes/<name> from libcgal-demo's data.tar.gz into dir and
 * returns the path in buf; -ENOENT when unavailable. */
int rmesh_cgal_path(const char *name, const char *dir, char *buf, size_t len);

/* A smooth test image for the encoders: a Lambert sphere (light
 * (0.3, -0.4, 0.866)) filling most of a w x h beauty layer, radiance
 * (0.04 + 0.8 cos) * rgb, alpha 1 on it and 0 around it. */
struct image *rtest_smooth_sphere(uint32_t w, uint32_t h, const float rgb[3]);

/* Decoded EXR: every channel as float, by name. */
struct rexr {
        int width, height, x0, y0, full_w, full_h;
        int nch;
        char names[32][64];
        int types[32];          /* 1 half, 2 float */
        float *data[32];        /* width * height each */
        char compression[32];
};

int rexr_read(const char *path, struct rexr *e);
int rexr_read_mem(const void *buf, size_t len, struct rexr *e);
const float *rexr_channel(const struct rexr *e, const char *name);
/* A string attribute of part 0, or NULL. */
const char *rexr_attr_string(const char *path, const char *name, char *buf, size_t len);
void rexr_free(struct rexr *e);

#endif
