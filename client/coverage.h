/* Objects that will not show in the image (#13.4): the scene is valid, so
 * these are warnings, computed from the placed geometry and the camera
 * before the upload (docs/scene-format.md, "Objects that show nothing"). */
#ifndef BRDFCTL_COVERAGE_H
#define BRDFCTL_COVERAGE_H

#include <stddef.h>

#include "scenefile.h"

/* Below this size (bounding-sphere diameter, scene units) single-precision
 * ray tracing stops resolving an object: measured with brdfd, the demo
 * femur (size 1.1) renders at scale 1e-9 and is black at 1e-12, a sphere
 * renders to radius 1e-18 and is black at 1e-20 (auto-framed camera). */
#define COVERAGE_MIN_SIZE 1e-9

/* Sets *msgs to one message per object that is smaller than a pixel in the
 * view or than COVERAGE_MIN_SIZE, and one for the scene when no object
 * would cover a pixel (all too small or outside the view): a
 * NULL-terminated array to free with coverage_free, NULL when there is
 * nothing to say. Returns the number of messages, or -ENOMEM. */
int coverage_warnings(const struct scene_file *sf, char ***msgs);

void coverage_free(char **msgs);

#endif
