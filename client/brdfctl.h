/* brdfctl internals: subcommands, exit codes, output helpers. */
#ifndef BRDFCTL_BRDFCTL_H
#define BRDFCTL_BRDFCTL_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>

#include <json-c/json.h>

#include "brdfclient.h"
#include "dicom.h"
#include "error.h"

/* Stable exit codes (docs/brdfctl.md, brdfctl --help). */
enum {
        EXIT_OK = 0,
        EXIT_FAILED = 1,      /* the daemon refused or failed the request */
        EXIT_USAGE = 2,       /* bad command line */
        EXIT_UNREACHABLE = 3, /* no daemon at the socket, or it went away */
        EXIT_BAD_SCENE = 4,   /* scene file, mesh or DICOM file rejected before sending */
        EXIT_DEGRADED = 5,    /* health: the daemon is not "serving" */
        EXIT_OUTPUT = 6,      /* an output file could not be written */
        /* DICOM C-STORE to a PACS (send, render --send): the file stays. */
        EXIT_PACS_UNREACHABLE = 7, /* no connection, no answer within --pacs-timeout, connection lost */
        EXIT_PACS_REJECTED = 8,    /* the PACS rejected the association */
        EXIT_PACS_AE_TITLE = 9,    /* rejected: called or calling AE title not recognised */
        EXIT_PACS_STORE = 10,      /* associated, but the PACS did not store the image */
        EXIT_SLURM = 11,      /* batch --slurm: sbatch/squeue missing or failed, submission refused */
        EXIT_INTERRUPTED = 130, /* SIGINT/SIGTERM: the render was cancelled */
};

struct opts {
        const char *socket; /* NULL: $BRDFD_SOCKET, then the default */
        bool json;
        bool progress;      /* a progress bar (only when stderr is a terminal) */
        bool color;
        int timeout_ms;
};

/* Every subcommand: argc/argv start at the subcommand name. */
int cmd_render(struct opts *o, int argc, char **argv);
int cmd_upload(struct opts *o, int argc, char **argv);
int cmd_compare(struct opts *o, int argc, char **argv);
int cmd_demo(struct opts *o, int argc, char **argv);
int cmd_health(struct opts *o, int argc, char **argv);
int cmd_stats(struct opts *o, int argc, char **argv);
int cmd_models(struct opts *o, int argc, char **argv);
int cmd_cancel(struct opts *o, int argc, char **argv);
int cmd_batch(struct opts *o, int argc, char **argv);
int cmd_export(struct opts *o, int argc, char **argv);
int cmd_send(struct opts *o, int argc, char **argv);

/* Parses the options every subcommand takes (--socket, --json, --timeout,
 * --no-progress, --help) mixed with its own; returns the getopt result for
 * the caller's options, -1 at the end, or 'h' for --help. */
struct option;
int common_getopt(struct opts *o, int argc, char **argv, const char *shortopts,
                  const struct option *own, int *ret_exit);

/* Numeric command-line values, checked before any work (exit 2 on a bad
 * one): arg_uint takes decimal digits only (no sign, no blanks, which
 * strtoul would skip or wrap: " -1" is ULONG_MAX) in lo..hi; arg_double a
 * finite number in lo..hi (strtod reads "nan"). 0 or -EINVAL. */
int arg_uint(const char *arg, uint64_t lo, uint64_t hi, uint64_t *ret);
int arg_double(const char *arg, double lo, double hi, double *ret);

/* "brdfctl: render: " + message to stderr (red when colour is on). */
void say_error(const struct opts *o, const char *cmd, const char *fmt, ...)
        __attribute__((format(printf, 3, 4)));
/* For a failing exit whose reason went to stdout instead (health's
 * status, batch's summary): main() then adds no "no message" line. */
void mark_reported(void);
/* Exit code for a library error code. */
int exit_of_error(int code);
/* Connects, reporting failure; returns NULL and sets *ret_exit. */
struct brdfc_conn *connect_or_say(const struct opts *o, const char *cmd, int *ret_exit);
/* Reports the connection's last error and returns its exit code. */
int conn_failed(const struct opts *o, const char *cmd, struct brdfc_conn *c);
/* Prints j to stdout (pretty) and releases it. */
void print_json(struct json_object *j);
/* {"ok": false, "error": {...}} on stdout for --json, with exit code. */
void print_json_error(const char *cmd, int exit_code, int code, const char *msg);

/* Catches SIGINT/SIGTERM from now on: they set a flag (interrupted())
 * that imports, piped scene reads and renders poll. */
void catch_signals(void);
/* Also cancel the render on this connection when one arrives (NULL:
 * none); slot 0 is render's, 1..64 batch's workers'. */
void cancel_on_signal(struct brdfc_conn *c);
void cancel_on_signal_slot(int slot, struct brdfc_conn *c);
bool interrupted(void);
/* "SIGINT" or "SIGTERM", whichever came. */
const char *interrupt_name(void);
/* "interrupted by SIGINT: what" on stderr (and --json); returns 130. */
int say_interrupted(const struct opts *o, const char *cmd, const char *what);

/* Progress bar on stderr for one render; label is e.g. the output name. */
struct progress {
        bool on;
        bool color;
        const char *label;
        int last_pct;
};
void progress_init(struct progress *p, const struct opts *o, const char *label);
int progress_cb(double fraction, uint32_t done, uint32_t total, uint32_t queue, void *ud);
void progress_end(struct progress *p);

/* A DICOM Secondary Capture beside the EXR: sc without the pixels (its
 * width, height, n_frames and rgb are filled from the render), and the
 * identifiers of what was written. */
struct dicom_output {
        const char *path;
        struct dicom_sc sc;
        struct dicom_ids ids;
};

/* Writes the EXR bytes to exr_path and, if png_path, a tone-mapped preview
 * (exposure in stops), and, if dicom, the same pixels as the PNG as a
 * DICOM image: all to temporary files first, renamed over the targets
 * only when all are complete (the rules are in output.c and
 * docs/brdfctl.md). On failure every old file is as it was. */
int write_outputs(const struct brdfc_result *res, const char *exr_path, const char *png_path,
                  struct dicom_output *dicom, double exposure, struct core_error *err);

/* The checks write_outputs makes before it writes, for before a render:
 * regular files or absent, distinct, in existing writable directories
 * (dicom_path may be NULL). */
int outputs_check(const char *exr_path, const char *png_path, const char *dicom_path, struct core_error *err);

/* A set of outputs written one by one and renamed into place together
 * (several frames and a contact sheet): outset_open checks every path as
 * write_outputs does (NULL entries are skipped), outset_write puts one
 * into its temporary file, outset_commit renames them all; outset_free
 * removes what was not committed, leaving every old file as it was. */
struct outset;
int outset_open(const char *const *paths, size_t n, struct outset **ret, struct core_error *err);
int outset_write(struct outset *s, size_t i, const void *buf, size_t len, struct core_error *err);
int outset_commit(struct outset *s, struct core_error *err);
void outset_free(struct outset *s);

/* The tone-mapped sRGB PNG of a rendered EXR (what --png writes). */
int preview_png(const struct brdfc_result *res, double exposure, void **ret, size_t *ret_len,
                struct core_error *err);

/* The preview's RGB pixels (png_preview_rgb8, the PNG's values) of a
 * width x height render into dst (width * height * 3 bytes): a frame of a
 * multi-frame DICOM image. Another size is an error. */
int preview_rgb(const struct brdfc_result *res, double exposure, uint8_t *dst, uint32_t width, uint32_t height,
                struct core_error *err);

/* JSON object of a render report. */
struct json_object *report_json(const struct brdfc_report *r);

/* Loaded and uploaded scene shared by render/upload/compare/demo/batch. */
struct scene_file;
int load_scene_or_say(const struct opts *o, const char *cmd, const char *path,
                      struct scene_file **ret);
/* Checks the scene against the daemon's capabilities and uploads it. */
int upload_scene(const struct opts *o, const char *cmd, struct brdfc_conn *c,
                 const struct scene_file *sf, struct brdfc_upload_info *ret, int *ret_exit);

#endif
