/* The floor (floor.c): the rays of a render traced by Embree alone. */
#ifndef BRDFD_BENCH_FLOOR_H
#define BRDFD_BENCH_FLOOR_H

#include <stdint.h>

#include "render.h"
#include "scene.h"

enum floor_kind {
        FLOOR_PRIMARY, /* camera rays, rtcIntersect16 on 4x4 blocks */
        FLOOR_SHADOW,  /* the same + rtcOccluded16 per shadowed light */
        FLOOR_PATH,    /* rtcIntersect1 / rtcOccluded1 random walks */
};

struct floor_result {
        double seconds; /* wall, t buffer allocation + tracing */
        uint64_t rays;
        uint32_t threads;
};

/* Traces the rays of `kind` for req on s (same window, tiles, threads as
 * render_run would use). 0 or -1. */
int floor_run(const struct scene *s, const struct render_request *req, enum floor_kind kind,
              struct floor_result *ret);

/* opacity_mech.c: translucent-surface mechanisms compared on s (meshes
 * only), opacity by geomID, camera rays of cd (centre of each pixel) and
 * a shadow ray from each first hit against light_dir (the direction the
 * light travels). Best of `rounds` for each; max_diff: largest difference
 * of the transmittances the two compute. */
struct opacity_mech {
        double relaunch_s, filter_s, max_diff, queries_per_block;
};
int opacity_mech_compare(const struct scene *s, const float *opacity_by_geom, const struct camera_desc *cd,
                         const float light_dir[3], unsigned rounds, struct opacity_mech *ret);

#endif
