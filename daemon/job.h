/* Render and Compare jobs: converting a RenderRequest (checked field by
 * field, errors name the field or the limit) into the render core's
 * request, and the worker side (build inline scene, render, encode EXR,
 * compare metrics). */
#ifndef BRDFD_JOB_H
#define BRDFD_JOB_H

#include "server.h"
#include "upload.h"

/* Fills j->r from rr (and j->upload for an inline scene). prefix is the
 * field path of rr ("render" or "compare.render"). */
int job_prepare_render(struct job *j, const Brdfd__V1__RenderRequest *rr, const char *prefix,
                       const struct brdfd_config *cfg, struct upload_error *err);
/* Second shading of a Compare. */
int job_prepare_shading(const Brdfd__V1__Shading *sh, const char *prefix,
                        const struct brdfd_config *cfg, int *ret_eval, int *ret_norm,
                        struct upload_error *err);
void job_render_free(struct job_render *r);
/* Sets the render core's camera, light and clip coordinates to the
 * request's world coordinates minus origin (the scene's,
 * scene_stats.origin), computed in double before they become float. */
void job_rebase(struct job_render *r, const double origin[3]);

/* The worker entry point (sched_run_fn). */
void job_run(struct job *j);

/* Image difference metrics over the RGB channels of two beauty layers. */
void job_compare_images(const struct image *a, const struct image *b, double *ret_rmse,
                        double *ret_max_abs, double *ret_psnr);

#endif
