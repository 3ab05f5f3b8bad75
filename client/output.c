/* Outputs and progress: the files a render leaves behind, and what the user
 * sees while it runs. */
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <sys/stat.h>
#include <unistd.h>

#include "atomicfile.h"
#include "brdfctl.h"
#include "dicom.h"
#include "exrread.h"
#include "png.h"

/* --- output files ------------------------------------------------------------------
 * The rules (docs/brdfctl.md, "Output files"):
 *  - a target is a regular file or does not exist yet; a device, FIFO,
 *    socket or directory is refused (brdfctl never writes into one, and as
 *    root never replaces /dev/null with an image);
 *  - a symbolic link is followed: the file it points to is replaced, in
 *    that file's directory, and the link stays; a dangling one is refused;
 *  - every output goes to a temporary file in its target's directory
 *    (".brdfctl-XXXXXX": short, so a name up to NAME_MAX still fits),
 *    fsynced; only when all of them are complete are they renamed over the
 *    targets, then the directories fsynced. Any failure before the renames
 *    leaves every old file as it was and no temporary file;
 *  - an existing target keeps its permission bits, owner and group (if
 *    they cannot be kept, e.g. another user's file without root, it is
 *    refused); a new one gets 0666 & ~umask (and the directory's default
 *    ACL), like any file a shell redirection creates;
 *  - a target with several hard links: only the named link is replaced,
 *    the other names keep the old image (rename semantics);
 *  - the same file twice (--out x --png x, or two spellings of one path)
 *    is refused. */

struct target {
        const char *path;    /* as given, for messages */
        char *dir, *base;    /* where the file that is replaced lives */
        bool exists;
        struct stat st;      /* of the existing file */
        int dirfd;
        bool dirfd_shared;   /* another target's dirfd (same directory): not closed here */
        char tmp[32];        /* temporary name in dir, "" when none */
        int fd;
};

static const char *file_kind(mode_t m)
{
        return S_ISDIR(m) ? "a directory" : S_ISCHR(m) ? "a character device" : S_ISBLK(m) ? "a block device"
               : S_ISFIFO(m) ? "a FIFO" : S_ISSOCK(m) ? "a socket" : "not a regular file";
}

static void target_free(struct target *t)
{
        if (t->fd >= 0)
                close(t->fd);
        if (t->tmp[0] && t->dirfd >= 0)
                unlinkat(t->dirfd, t->tmp, 0);
        if (t->dirfd >= 0 && !t->dirfd_shared)
                close(t->dirfd);
        free(t->dir);
        free(t->base);
        t->fd = t->dirfd = -1;
        t->tmp[0] = '\0';
        t->dir = t->base = NULL;
}

/* Splits p into its directory (realpath'd, so two spellings compare equal)
 * and its last component. */
static int split_path(const struct target *t, const char *p, char **ret_dir, char **ret_base,
                      struct core_error *err)
{
        const char *slash = strrchr(p, '/');
        const char *base = slash ? slash + 1 : p;
        char *d, *rd;

        if (!*base || strcmp(base, ".") == 0 || strcmp(base, "..") == 0)
                return core_error_set(err, -EISDIR, "%s: names a directory, not a file", t->path);
        if (!slash)
                d = strdup(".");
        else if (slash == p)
                d = strdup("/");
        else
                d = strndup(p, (size_t)(slash - p));
        if (!d)
                return core_error_set(err, -ENOMEM, "%s: out of memory", t->path);
        rd = realpath(d, NULL);
        if (!rd) {
                int r = -errno;

                core_error_set(err, r, "%s: directory %s: %s", t->path, d, strerror(-r));
                free(d);
                return r;
        }
        free(d);
        *ret_base = strdup(base);
        if (!*ret_base) {
                free(rd);
                return core_error_set(err, -ENOMEM, "%s: out of memory", t->path);
        }
        *ret_dir = rd;
        return 0;
}

/* Where path leads: the file to replace, after a final symbolic link. */
static int target_resolve(struct target *t, const char *path, struct core_error *err)
{
        struct stat st;
        char *real = NULL;
        const char *p = path;
        int r;

        memset(t, 0, sizeof(*t));
        t->path = path;
        t->fd = t->dirfd = -1;
        if (!*path)
                return core_error_set(err, -EINVAL, "output path is empty");
        if (lstat(path, &st) == 0 && S_ISLNK(st.st_mode)) {
                real = realpath(path, NULL);
                if (!real) {
                        r = -errno;
                        return core_error_set(err, r, "%s: a symbolic link that leads nowhere usable: %s", path,
                                              strerror(-r));
                }
                p = real;
        }
        if (lstat(p, &st) == 0) {
                if (!S_ISREG(st.st_mode)) {
                        r = core_error_set(err, S_ISDIR(st.st_mode) ? -EISDIR : -EINVAL,
                                           "%s%s%s: %s: brdfctl writes only regular files (the old one is left as it is)",
                                           path, real ? " -> " : "", real ? real : "", file_kind(st.st_mode));
                        free(real);
                        return r;
                }
                t->exists = true;
                t->st = st;
        } else if (errno != ENOENT) {
                r = -errno;
                core_error_set(err, r, "%s: %s", path, strerror(-r));
                free(real);
                return r;
        }
        r = split_path(t, p, &t->dir, &t->base, err);
        free(real);
        if (r < 0)
                return r;
        t->dirfd = open(t->dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
        if (t->dirfd < 0) {
                r = -errno;
                core_error_set(err, r, "%s: directory %s: %s", path, t->dir, strerror(-r));
                target_free(t);
                return r;
        }
        return 0;
}

static bool same_file(const struct target *a, const struct target *b)
{
        if (a->exists && b->exists)
                return a->st.st_dev == b->st.st_dev && a->st.st_ino == b->st.st_ino;
        return strcmp(a->dir, b->dir) == 0 && strcmp(a->base, b->base) == 0;
}

/* Frees t[0..n): temporary files first, then the directories (a shared
 * dirfd belongs to the first target of its directory). */
static void targets_free(struct target *t, size_t n)
{
        for (size_t i = n; i-- > 0;)
                if (t[i].dirfd_shared)
                        target_free(&t[i]);
        for (size_t i = n; i-- > 0;)
                target_free(&t[i]);
}

/* Several frames go to one or two directories: one descriptor per
 * directory, not per file (a 360-frame orbit would otherwise hold 720). */
static void share_dirfd(struct target *t, size_t i)
{
        for (size_t k = 0; k < i; k++)
                if (t[k].dirfd >= 0 && !t[k].dirfd_shared && strcmp(t[k].dir, t[i].dir) == 0) {
                        close(t[i].dirfd);
                        t[i].dirfd = t[k].dirfd;
                        t[i].dirfd_shared = true;
                        return;
                }
}

/* Resolves and checks every path (NULLs skipped); on failure nothing is
 * left open. */
static int targets_open(const char *const *paths, size_t n, struct target *t, struct core_error *err)
{
        size_t i;
        int r = 0;

        for (i = 0; i < n; i++) {
                memset(&t[i], 0, sizeof(t[i]));
                t[i].fd = t[i].dirfd = -1;
                if (!paths[i])
                        continue;
                r = target_resolve(&t[i], paths[i], err);
                if (r < 0)
                        break;
                share_dirfd(t, i);
                for (size_t k = 0; k < i && r == 0; k++)
                        if (paths[k] && same_file(&t[k], &t[i]))
                                r = core_error_set(err, -EINVAL, "%s and %s are the same file: give each output its own name",
                                                   paths[k], paths[i]);
                if (r < 0) {
                        i++;
                        break;
                }
                if (faccessat(t[i].dirfd, ".", W_OK, AT_EACCESS) < 0) {
                        r = -errno;
                        core_error_set(err, r, "%s: directory %s: %s", paths[i], t[i].dir, strerror(-r));
                        i++;
                        break;
                }
        }
        if (r < 0)
                targets_free(t, i);
        return r;
}

int outputs_check(const char *exr_path, const char *png_path, const char *dicom_path, struct core_error *err)
{
        const char *paths[3] = { exr_path, png_path, dicom_path };
        struct target t[3];
        int r = targets_open(paths, 3, t, err);

        if (r < 0)
                return r;
        targets_free(t, 3);
        return 0;
}

/* A new file in t->dir that nobody else can have opened: O_EXCL with a
 * random short name (mkostemp has no directory-fd form and no mode). */
static int tmp_create(struct target *t, struct core_error *err)
{
        static const char chars[] = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789";
        /* An existing file's mode is set once its owner is: until then only
         * we may read it. A new one gets 0666 minus the umask. */
        mode_t mode = t->exists ? 0600 : 0666;

        for (int attempt = 0; attempt < 100; attempt++) {
                unsigned char rnd[6];

                if (getrandom(rnd, sizeof(rnd), 0) != (ssize_t)sizeof(rnd))
                        for (size_t k = 0; k < sizeof(rnd); k++)
                                rnd[k] = (unsigned char)rand();
                memcpy(t->tmp, ".brdfctl-", 9);
                for (size_t k = 0; k < sizeof(rnd); k++)
                        t->tmp[9 + k] = chars[rnd[k] % (sizeof(chars) - 1)];
                t->tmp[9 + sizeof(rnd)] = '\0';
                t->fd = openat(t->dirfd, t->tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC | O_NOFOLLOW, mode);
                if (t->fd >= 0)
                        return 0;
                if (errno != EEXIST) {
                        int r = -errno;

                        t->tmp[0] = '\0';
                        return core_error_set(err, r, "%s: cannot create a temporary file in %s: %s", t->path, t->dir,
                                              strerror(-r));
                }
        }
        t->tmp[0] = '\0';
        return core_error_set(err, -EEXIST, "%s: no free temporary name in %s", t->path, t->dir);
}

/* Writes buf to a temporary file beside the target, with the old file's
 * owner, group and permission bits, and fsyncs it. */
static int tmp_write(struct target *t, const void *buf, size_t len, struct core_error *err)
{
        int r = tmp_create(t, err);

        if (r < 0)
                return r;
        if (t->exists) {
                if (fchown(t->fd, t->st.st_uid, t->st.st_gid) < 0) {
                        r = -errno;
                        return core_error_set(err, r,
                                              "%s: cannot keep its owner and group (uid %u, gid %u): %s; the old file is left as it is",
                                              t->path, (unsigned)t->st.st_uid, (unsigned)t->st.st_gid, strerror(-r));
                }
                if (fchmod(t->fd, t->st.st_mode & 0777) < 0) {
                        r = -errno;
                        return core_error_set(err, r, "%s: cannot keep its mode %04o: %s", t->path,
                                              (unsigned)(t->st.st_mode & 0777), strerror(-r));
                }
        }
        r = write_all_fd(t->fd, buf, len, err);
        if (r < 0)
                return core_error_prefix(err, "%s", t->path);
        if (fsync(t->fd) < 0) {
                r = -errno;
                return core_error_set(err, r, "%s: fsync: %s", t->path, strerror(-r));
        }
        if (close(t->fd) < 0) {
                t->fd = -1;
                r = -errno;
                return core_error_set(err, r, "%s: close: %s", t->path, strerror(-r));
        }
        t->fd = -1;
        return 0;
}

/* Replaces the target by its temporary file. The target is checked again
 * first: it may have been swapped for something else during the render. */
static int tmp_commit(struct target *t, struct core_error *err)
{
        struct stat st;
        int r;

        if (fstatat(t->dirfd, t->base, &st, AT_SYMLINK_NOFOLLOW) == 0 && !S_ISREG(st.st_mode))
                return core_error_set(err, -EINVAL, "%s: became %s during the render: not replaced", t->path,
                                      file_kind(st.st_mode));
        if (renameat(t->dirfd, t->tmp, t->dirfd, t->base) < 0) {
                r = -errno;
                return core_error_set(err, r, "%s: rename: %s", t->path, strerror(-r));
        }
        t->tmp[0] = '\0';
        if (fsync(t->dirfd) < 0) {
                r = -errno;
                return core_error_set(err, r, "%s: fsync of directory %s: %s", t->path, t->dir, strerror(-r));
        }
        return 0;
}

/* The PNG and the DICOM image from the EXR's pixels, tone-mapped once:
 * the DICOM holds exactly the PNG's RGB values. */
static int encode_previews(const struct brdfc_result *res, const char *png_path, struct dicom_output *dicom,
                           double exposure, void **ret_png, size_t *ret_png_len, void **ret_dcm,
                           size_t *ret_dcm_len, struct core_error *err)
{
        struct png_preview_options po;
        struct image *img = NULL;
        uint8_t *rgb = NULL;
        int r;

        r = preview_decode_exr(res->exr, res->exr_size, &img, err);
        if (r < 0)
                return core_error_prefix(err, "%s: preview", png_path ? png_path : dicom->path);
        png_preview_options_default(&po);
        po.exposure_stops = (float)exposure;
        if (png_path) {
                r = png_write_preview(img, &po, ret_png, ret_png_len, err);
                if (r < 0) {
                        core_error_prefix(err, "%s", png_path);
                        goto out;
                }
        }
        if (dicom) {
                r = png_preview_rgb8(img, &po, &rgb, err);
                if (r == 0) {
                        dicom->sc.width = img->width;
                        dicom->sc.height = img->height;
                        dicom->sc.n_frames = 1;
                        dicom->sc.rgb = rgb;
                        r = dicom_sc_encode(&dicom->sc, ret_dcm, ret_dcm_len, &dicom->ids, err);
                        dicom->sc.rgb = NULL;
                }
                if (r < 0) {
                        core_error_prefix(err, "%s", dicom->path);
                        if (png_path)
                                free(*ret_png);
                }
        }
out:
        free(rgb);
        image_free(img);
        return r;
}

/* The EXR exactly as brdfd encoded it; the PNG and the DICOM image from
 * decoding that EXR. All are in memory before any file is touched:
 * nothing is written before the whole image has arrived, and a daemon that
 * dies mid-render leaves no trace. */
int write_outputs(const struct brdfc_result *res, const char *exr_path, const char *png_path,
                  struct dicom_output *dicom, double exposure, struct core_error *err)
{
        const char *paths[3] = { exr_path, png_path, dicom ? dicom->path : NULL };
        void *data[3] = { res->exr, NULL, NULL };
        size_t len[3] = { res->exr_size, 0, 0 };
        struct target t[3];
        int r;

        if (png_path || dicom) {
                r = encode_previews(res, png_path, dicom, exposure, &data[1], &len[1], &data[2], &len[2], err);
                if (r < 0)
                        return r;
        }
        r = targets_open(paths, 3, t, err);
        if (r == 0) { /* on failure targets_open has freed what it opened */
                for (int i = 0; i < 3 && r == 0; i++)
                        if (paths[i])
                                r = tmp_write(&t[i], data[i], len[i], err);
                for (int i = 0; i < 3 && r == 0; i++)
                        if (paths[i])
                                r = tmp_commit(&t[i], err);
                targets_free(t, 3);
        }
        free(data[1]);
        free(data[2]);
        return r;
}

/* --- a set of outputs written over time (several frames, a contact sheet) ----------
 * The same rules for every file; all are renamed into place only at
 * outset_commit, so an interrupted or failed set leaves no file changed. */

struct outset {
        size_t n;
        struct target t[];
};

int outset_open(const char *const *paths, size_t n, struct outset **ret, struct core_error *err)
{
        struct outset *s = calloc(1, sizeof(*s) + n * sizeof(s->t[0]));
        int r;

        if (!s)
                return core_error_set(err, -ENOMEM, "out of memory");
        r = targets_open(paths, n, s->t, err);
        if (r < 0) {
                free(s);
                return r;
        }
        s->n = n;
        *ret = s;
        return 0;
}

int outset_write(struct outset *s, size_t i, const void *buf, size_t len, struct core_error *err)
{
        if (i >= s->n || !s->t[i].path || s->t[i].tmp[0])
                return core_error_set(err, -EINVAL, "output %zu: nothing to write or written twice", i);
        return tmp_write(&s->t[i], buf, len, err);
}

int outset_commit(struct outset *s, struct core_error *err)
{
        for (size_t i = 0; i < s->n; i++)
                if (s->t[i].path && !s->t[i].tmp[0])
                        return core_error_set(err, -EINVAL, "%s: not written", s->t[i].path);
        for (size_t i = 0; i < s->n; i++) {
                int r = s->t[i].path ? tmp_commit(&s->t[i], err) : 0;

                if (r < 0)
                        return r;
        }
        return 0;
}

void outset_free(struct outset *s)
{
        if (!s)
                return;
        targets_free(s->t, s->n);
        free(s);
}

int preview_png(const struct brdfc_result *res, double exposure, void **ret, size_t *ret_len,
                struct core_error *err)
{
        struct png_preview_options po;
        struct image *img = NULL;
        int r;

        r = preview_decode_exr(res->exr, res->exr_size, &img, err);
        if (r < 0)
                return r;
        png_preview_options_default(&po);
        po.exposure_stops = (float)exposure;
        r = png_write_preview(img, &po, ret, ret_len, err);
        image_free(img);
        return r;
}

int preview_rgb(const struct brdfc_result *res, double exposure, uint8_t *dst, uint32_t width, uint32_t height,
                struct core_error *err)
{
        struct png_preview_options po;
        struct image *img = NULL;
        uint8_t *rgb = NULL;
        int r;

        r = preview_decode_exr(res->exr, res->exr_size, &img, err);
        if (r < 0)
                return r;
        if (img->width != width || img->height != height) {
                r = core_error_set(err, -EINVAL, "a %ux%u frame among %ux%u ones: one DICOM image needs one size",
                                   img->width, img->height, width, height);
                image_free(img);
                return r;
        }
        png_preview_options_default(&po);
        po.exposure_stops = (float)exposure;
        r = png_preview_rgb8(img, &po, &rgb, err);
        image_free(img);
        if (r < 0)
                return r;
        memcpy(dst, rgb, (size_t)width * height * 3);
        free(rgb);
        return 0;
}

struct json_object *report_json(const struct brdfc_report *r)
{
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "queue_usec", json_object_new_uint64(r->queue_usec));
        json_object_object_add(j, "scene_usec", json_object_new_uint64(r->scene_usec));
        json_object_object_add(j, "render_usec", json_object_new_uint64(r->render_usec));
        json_object_object_add(j, "encode_usec", json_object_new_uint64(r->encode_usec));
        json_object_object_add(j, "total_usec", json_object_new_uint64(r->total_usec));
        json_object_object_add(j, "rays", json_object_new_uint64(r->rays));
        json_object_object_add(j, "samples", json_object_new_uint64(r->samples));
        json_object_object_add(j, "nonfinite_samples", json_object_new_uint64(r->nonfinite_samples));
        json_object_object_add(j, "half_clamped_values", json_object_new_uint64(r->half_clamped_values));
        json_object_object_add(j, "layers_truncated", json_object_new_uint64(r->layers_truncated));
        json_object_object_add(j, "image_bytes", json_object_new_uint64(r->image_bytes));
        json_object_object_add(j, "frames_sent", json_object_new_uint64(r->frames_sent));
        json_object_object_add(j, "frames_dropped", json_object_new_uint64(r->frames_dropped));
        return j;
}

/* --- progress bar ------------------------------------------------------------------ */

#define BAR_WIDTH 30

void progress_init(struct progress *p, const struct opts *o, const char *label)
{
        p->on = o->progress && isatty(STDERR_FILENO);
        p->color = o->color;
        p->label = label;
        p->last_pct = -1;
}

int progress_cb(double fraction, uint32_t done, uint32_t total, uint32_t queue, void *ud)
{
        struct progress *p = ud;
        char bar[BAR_WIDTH + 1];
        int pct, fill;

        /* Ctrl-C: returning non-zero makes the library cancel the render. */
        if (interrupted())
                return 1;
        if (!p->on)
                return 0;
        if (queue > 0) {
                fprintf(stderr, "\r\033[K%s: queued (position %u)", p->label, queue);
                return 0;
        }
        if (!(fraction >= 0))
                fraction = 0;
        if (fraction > 1)
                fraction = 1;
        pct = (int)(fraction * 100.0 + 0.5);
        if (pct == p->last_pct)
                return 0;
        p->last_pct = pct;
        fill = (int)(fraction * BAR_WIDTH + 0.5);
        memset(bar, '#', (size_t)fill);
        memset(bar + fill, '.', (size_t)(BAR_WIDTH - fill));
        bar[BAR_WIDTH] = '\0';
        fprintf(stderr, "\r\033[K%s: %s[%s]%s %3d%% (%u/%u tiles)", p->label, p->color ? "\033[32m" : "", bar,
                p->color ? "\033[0m" : "", pct, done, total);
        return 0;
}

void progress_end(struct progress *p)
{
        if (p->on && p->last_pct >= 0)
                fputs("\r\033[K", stderr);
        p->last_pct = -1;
}
