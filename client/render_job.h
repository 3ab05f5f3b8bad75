/* One render of a scene file to its outputs: shared by render, demo and
 * batch (which runs many on worker threads, one connection each). */
#ifndef BRDFCTL_RENDER_JOB_H
#define BRDFCTL_RENDER_JOB_H

#include <stdbool.h>
#include <getopt.h>
#include <stdint.h>

#include <json-c/json.h>

#include "brdfctl.h"
#include "dicom.h"

enum { OPT_PNG = 2000, OPT_EXPOSURE, OPT_SPP, OPT_SIZE, OPT_EVALUATOR, OPT_NORMALIZATION, OPT_SEED,
       OPT_DICOM, OPT_DICOM_LIKE, OPT_PATIENT_ID, OPT_PATIENT_NAME, OPT_SEND,
       OPT_PACS, OPT_AET, OPT_CALLED_AET, OPT_PACS_TIMEOUT,
       OPT_VIEW, OPT_ORBIT, OPT_SHEET, OPT_SHEET_COLUMNS,
       OPT_PROGRESSIVE, OPT_PNG_EVERY, OPT_EVERY_SPP, OPT_EVERY_MS, OPT_FIRST_PASS_SCALE };

/* Where and how to C-STORE (send, render --send). */
struct pacs_args {
        const char *address;    /* HOST:PORT as given; NULL: none */
        char host[256];
        uint16_t port;
        const char *aet;        /* ours (calling), default "BRDFCTL" */
        const char *called_aet; /* the PACS's */
        unsigned timeout_s;     /* default 30 */
};
void pacs_args_init(struct pacs_args *p);
/* --pacs, --aet, --called-aet, --pacs-timeout: 1 if c was one of them, 0
 * if not, -1 on a bad value (message printed). */
int pacs_option(const struct opts *o, const char *cmd, struct pacs_args *p, int c, const char *arg);
/* --pacs and --called-aet given: 0, else -1 (message printed). */
int pacs_check(const struct opts *o, const char *cmd, const struct pacs_args *p);
/* C-STORE of path; exit code (0, 4, 7..10), the failure said with where
 * the file is; on success *ret filled. */
int pacs_send(const struct opts *o, const char *cmd, const struct pacs_args *p, const char *path,
              struct dicom_send_result *ret, char *msg, size_t msg_size);
#define PACS_LONG_OPTIONS \
        { "pacs", required_argument, NULL, OPT_PACS }, \
        { "aet", required_argument, NULL, OPT_AET }, \
        { "called-aet", required_argument, NULL, OPT_CALLED_AET }, \
        { "pacs-timeout", required_argument, NULL, OPT_PACS_TIMEOUT }

struct render_args {
        const char *scene;    /* scene file */
        const char *out;      /* EXR path; NULL: the scene's output.exr, else <stem>.exr */
        const char *png;      /* PNG path; NULL: the scene's output.png, or none */
        bool preview;         /* PNG beside the EXR (same name, .png) */
        double exposure;      /* PNG exposure in stops */
        uint32_t spp, width, height; /* 0: the scene's */
        const char *evaluator, *normalization; /* NULL: the scene's */
        uint64_t seed;
        bool seed_set;
        /* DICOM Secondary Capture (render only) */
        const char *dicom;       /* path, or NULL */
        const char *dicom_like;  /* reference file for patient and study */
        const char *patient_id, *patient_name;
        bool send;               /* C-STORE it to pacs after writing */
        struct pacs_args pacs;
        const char *view;     /* --view NAME: only this view; NULL: every view */
        uint32_t orbit;       /* --orbit N: N frames around the up axis; 0: none */
        const char *sheet;    /* --sheet FILE.png: contact sheet of every frame */
        uint32_t sheet_columns; /* 0: automatic */
        bool single_frame;    /* batch: a scene with several views needs a view */
        /* --progressive (protocol v1.3): previews while rendering */
        bool progressive;
        const char *png_every; /* PATH: replaced atomically per frame; with %d (%0Nd): numbered */
        uint32_t every_spp, every_ms, first_pass_scale;
};

/* The DICOM options' rules, before any work: exit 0, 2 (usage) or 4 (an
 * unreadable reference), said on stderr. */
int render_dicom_check(const struct opts *o, const char *cmd, const struct render_args *a);

struct job_result {
        int exit;          /* EXIT_* */
        int code;          /* negative errno of the failure, 0 */
        char msg[CORE_ERROR_MSG_MAX + 128]; /* what failed, for stderr or the batch JSON */
        struct json_object *json; /* on success: what was done */
        char warning[CORE_ERROR_MSG_MAX]; /* on success: something to know ("" for none) */
};

void render_args_init(struct render_args *a);

/* Parses the options render, demo and batch share into a; returns 1 if c
 * was one of them, 0 if not, -1 on a bad value (message printed). */
int render_option(const struct opts *o, const char *cmd, struct render_args *a, int c,
                  const char *arg);
extern const struct option render_long_options[];
#define RENDER_SHORT_OPTIONS "o:p"

/* Loads, uploads, renders and writes; c is an open connection. progress
 * may be NULL. */
void run_render(const struct opts *o, struct brdfc_conn *c, const struct render_args *a,
                struct progress *progress, struct job_result *ret);

/* Applies a's --spp/--size/--seed/--evaluator/--normalization to the
 * scene; -1 (with ret filled) for a name too long. */
int render_apply_overrides(const struct render_args *a, struct scene_file *sf, struct job_result *ret);

/* The same for a scene already loaded (the caller keeps and frees it). */
struct scene_file;
void run_render_loaded(const struct opts *o, struct brdfc_conn *c, const struct render_args *a,
                       struct scene_file *sf, struct progress *progress, struct job_result *ret);

#endif
