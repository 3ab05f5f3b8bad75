/* One truth for the fixed limits and the pure validation rules of a scene
 * and a render request, shared by brdfd (the render core's scene, camera
 * and light validation, and the request checks in daemon/job.c) and by
 * brdfctl (client/scenefile.c), so that the client refuses before any
 * upload exactly what the daemon would refuse after it.
 *
 * Library `brdfvalidate` (dependency `validate_dep`): libm only, no Embree, no
 * protobuf. The limits an operator configures (max_triangles, max_width,
 * ...) are not here: they reach the client in HelloReply.limits.
 *
 * Inputs are doubles (what a scene file holds and what the protocol
 * carries); the render core works in single precision, so each check
 * converts to float first, as the daemon does, and judges the float
 * values: [1e-300, 0, 0] is a fine double but the zero vector in float.
 *
 * Each check returns 0 or -EINVAL and then writes into why (size n) the
 * reason without the field name ("parallel to the view direction ..."),
 * for the caller to prefix with its own path (JSON path, protobuf field). */
#ifndef BRDFD_PROTO_VALIDATE_H
#define BRDFD_PROTO_VALIDATE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* Pinhole vertical field of view in degrees: (0, LIM_FOV_MAX_DEG]. */
#define LIM_FOV_MAX_DEG 179.0
/* |x|, |y|, |z| of every vertex and sphere centre, and every radius, after
 * placement. Beyond it float spacing (1 at 1.6e7) makes hits unreliable. */
#define LIM_MAX_ABS_COORDINATE 1e7
/* Spot cone half-angles: 0 <= inner <= outer < LIM_SPOT_MAX_DEG. */
#define LIM_SPOT_MAX_DEG 90.0
/* Light colours and intensities (finite in float, products too). */
#define LIM_MAX_INTENSITY 1e12

/* The shortest decimal that reads back as d ("1000000.0001", "1e-300",
 * "20000000"): messages must show how a value differs from its limit,
 * which %g (6 digits) rounds away. */
struct lim_num {
        char s[32];
};
struct lim_num lim_num(double d);

/* Pinhole field of view. */
int lim_check_fov(double deg, char *why, size_t n);

/* One coordinate (vertex, centre, radius) against LIM_MAX_ABS_COORDINATE. */
int lim_check_coordinate(double v, char *why, size_t n);

/* A sphere radius: > 0 in float, within LIM_MAX_ABS_COORDINATE. */
int lim_check_radius(double r, char *why, size_t n);

/* A direction to normalize (light direction, rotation axis): finite and a
 * non-zero length in float. */
int lim_check_direction(const double v[3], char *why, size_t n);

/* Look-at camera: *ret_field is set to "eye", "look_at" or "up" (the one to
 * change) on failure. up must not be zero or parallel to look_at - eye
 * (an eye straight above the target with up [0, 1, 0]). */
int lim_check_camera(const double eye[3], const double look_at[3], const double up[3],
                     const char **ret_field, char *why, size_t n);

/* Spot cone half-angles in degrees. *ret_field: "inner" or "outer". */
int lim_check_spot(double inner_deg, double outer_deg, const char **ret_field, char *why, size_t n);

/* Rect light edges from the corner: a non-zero area in float. *ret_field:
 * "u" or "v". */
int lim_check_rect(const double u[3], const double v[3], const char **ret_field, char *why, size_t n);

/* Zero-area triangle (repeated index, collinear or coincident corners, by
 * a test relative to the longest edge): the daemon drops it, so a mesh of
 * nothing else renders as nothing. pos: 3 floats per vertex; t: 3 indices
 * already checked against the vertex count. */
bool lim_triangle_degenerate(const float *pos, const uint32_t *t);

#endif
