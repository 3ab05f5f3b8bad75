/* Several frames from one upload: views, orbits, the contact sheet. */
#ifndef BRDFCTL_FRAMES_H
#define BRDFCTL_FRAMES_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "brdfclient.h"
#include "render_job.h"
#include "scenefile.h"
#include "sheet.h"

#define ORBIT_MAX 360u        /* --orbit N: 1..360 (one frame per degree at most) */
#define FRAMES_MAX 1024u      /* views x orbit frames in one command */
#define SHEET_MAX_TILES 64u   /* frames on one contact sheet */
#define SHEET_COLUMNS_MAX 64u

struct frame {
        int view;                 /* index into scene_file.views, -1: the scene's camera */
        uint32_t orbit_index;
        double orbit_deg;
        struct brdfc_camera camera;
        char label[SCENE_VIEW_NAME_MAX + 16]; /* file-name suffix; "" for the scene's own camera */
};

struct frame_plan {
        struct frame *frames;
        size_t n;
};

/* The frames a's --view/--orbit/--size ask of sf; msg says what is wrong
 * (-ENOENT unknown view, -E2BIG too many frames, -EINVAL several frames
 * where one is wanted). */
int frame_plan_build(const struct scene_file *sf, const struct render_args *a, struct frame_plan *p,
                     char *msg, size_t msg_size);
void frame_plan_free(struct frame_plan *p);

/* The RenderRequest view of frame f: sf->view with the frame's camera, the
 * view's model (a materials copy in *ret_mats, to free) and, when the
 * scene has no lights, the camera-relative default light in *light. */
int frame_view(const struct scene_file *sf, const struct frame *f, struct brdfc_view *v,
               struct brdfc_material **ret_mats, struct brdfc_light *light);

/* "<stem>-<label><ext>" of path. */
char *frame_path(const char *path, const char *label);

/* The second line under a tile: "blinn-ndf, n = 64". */
void frame_model_text(const struct scene_file *sf, const struct brdfc_view *v, char *buf, size_t size);

void sheet_layout(const struct frame_plan *p, uint32_t columns, struct sheet_size *ret);
/* Before any render: a sheet of these frames can be made. */
int sheet_check(const struct frame_plan *p, uint32_t columns, char *msg, size_t msg_size);

/* The sheet itself is drawn by cairo in the module brdfctl-sheet.so
 * (client/sheet.c), loaded on the first sheet_new (client/modules.c): 0,
 * or -ENOMEM or -ENOTSUP (the module cannot be loaded) with msg said. */
int sheet_new(const struct frame_plan *p, uint32_t columns, struct sheet **ret, char *msg, size_t msg_size);
/* Draws frame index's preview PNG into its cell, name and model under it. */
int sheet_add(struct sheet *s, size_t index, const void *png, size_t png_len, const char *name,
              const char *model, char *msg, size_t msg_size);
int sheet_png(struct sheet *s, void **ret, size_t *ret_len, char *msg, size_t msg_size);
void sheet_free(struct sheet *s);

#endif
