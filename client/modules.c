/* brdfctl's VTK, DCMTK, assimp and cairo parts as modules, loaded on
 * first use.
 *
 * Linked into brdfctl, VTK and DCMTK cost every process start ~28 ms of
 * CPU (the dynamic loader relocating some 50 more shared libraries), which
 * a render of mesh files (the common case, and the whole of a warm render
 * with the mesh cache) never uses. So brdfctl links this file, which
 * implements volume.h and dicom.h by loading brdfctl-volume.so or
 * brdfctl-dicom.so (volume.cc, dicom.cpp built as modules) the first time
 * one of their functions is called. The same for assimp (about 3 ms of
 * CPU per start: libassimp, draco, minizip, libstdc++), which only the
 * importer child calls (mesh_assimp_read, brdfctl-assimp.so from
 * mesh_assimp.c), and cairo (about 4 ms: pixman, fontconfig, freetype,
 * X11, xcb), which only a contact sheet needs (brdfctl-sheet.so from
 * sheet.c); a warm render of cached meshes loads none of them. A module is looked for beside the
 * executable (the build tree), then in ../LIBDIR/brdfd relative to it
 * (an installation, also under DESTDIR), then in the configured
 * PREFIX/LIBDIR/brdfd. The test programs link volume.cc and dicom.cpp
 * directly. */
#include <dlfcn.h>
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

#include "dicom.h"
#include "frames.h"
#include "mesh_assimp.h"
#include "sheet.h"
#include "volume.h"

#ifndef BRDFCTL_MODULE_DIR
#error "BRDFCTL_MODULE_DIR: the installed module directory (client/meson.build)"
#endif
#ifndef BRDFCTL_MODULE_RELDIR
#error "BRDFCTL_MODULE_RELDIR: the module directory relative to the executable's (client/meson.build)"
#endif

struct module {
        const char *file;
        const char *symbol;
        pthread_once_t once;
        const void *table;
        char why[PATH_MAX + 256];
};

static void load(struct module *m)
{
        char exe[PATH_MAX], cand[3][2 * PATH_MAX];
        ssize_t n = readlink("/proc/self/exe", exe, sizeof(exe) - 1);
        size_t nc = 0;
        char *slash;

        if (n > 0 && (size_t)n < sizeof(exe) - 1) {
                exe[n] = '\0';
                slash = strrchr(exe, '/');
                if (slash) {
                        *slash = '\0';
                        snprintf(cand[nc++], sizeof(cand[0]), "%s/%s", exe, m->file);
                        snprintf(cand[nc++], sizeof(cand[0]), "%s/%s/%s", exe, BRDFCTL_MODULE_RELDIR, m->file);
                }
        }
        snprintf(cand[nc++], sizeof(cand[0]), "%s/%s", BRDFCTL_MODULE_DIR, m->file);
        snprintf(m->why, sizeof(m->why), "not beside the executable, in %s from it, or in %s",
                 BRDFCTL_MODULE_RELDIR, BRDFCTL_MODULE_DIR);
        for (size_t i = 0; i < nc && !m->table; i++) {
                void *h;

                if (access(cand[i], R_OK) < 0)
                        continue;
                /* Never closed: VTK's and DCMTK's static objects and exit
                 * hooks stay referenced until the process ends. */
                h = dlopen(cand[i], RTLD_NOW | RTLD_LOCAL);
                if (!h) {
                        snprintf(m->why, sizeof(m->why), "%s", dlerror());
                        continue;
                }
                m->table = dlsym(h, m->symbol);
                if (!m->table)
                        snprintf(m->why, sizeof(m->why), "%.2048s: no symbol %s", cand[i], m->symbol);
        }
}

static struct module volume_mod = { "brdfctl-volume.so", VOLUME_MODULE_SYMBOL, PTHREAD_ONCE_INIT, NULL, "" };
static struct module dicom_mod = { "brdfctl-dicom.so", DICOM_MODULE_SYMBOL, PTHREAD_ONCE_INIT, NULL, "" };
static struct module assimp_mod = { "brdfctl-assimp.so", MESH_ASSIMP_MODULE_SYMBOL, PTHREAD_ONCE_INIT, NULL, "" };
static struct module sheet_mod = { "brdfctl-sheet.so", SHEET_MODULE_SYMBOL, PTHREAD_ONCE_INIT, NULL, "" };

static void __attribute__((unused)) load_volume(void)
{
        load(&volume_mod);
}

static void load_dicom(void)
{
        load(&dicom_mod);
}

static void load_assimp(void)
{
        load(&assimp_mod);
}

static void load_sheet(void)
{
        load(&sheet_mod);
}

static const struct dicom_module *dicom(struct core_error *err)
{
        pthread_once(&dicom_mod.once, load_dicom);
        if (!dicom_mod.table)
                core_error_set(err, -ENOTSUP, "cannot load brdfctl's DICOM module %s (DCMTK): %s", dicom_mod.file,
                               dicom_mod.why);
        return dicom_mod.table;
}

#ifndef BRDFCTL_NO_VOLUME_MODULE
static const struct volume_module *volume(struct core_error *err)
{
        pthread_once(&volume_mod.once, load_volume);
        if (!volume_mod.table)
                core_error_set(err, -ENOTSUP, "cannot load brdfctl's volume module %s (VTK): %s", volume_mod.file,
                               volume_mod.why);
        return volume_mod.table;
}

/* --- volume.h ---------------------------------------------------------------------- */

static atomic_bool progress_on;

bool volume_supported(void)
{
        const struct volume_module *v = volume(NULL);

        return v && v->supported();
}

void volume_set_progress(bool on)
{
        /* Passed on when the module is loaded (not before: setting it
         * must not load VTK). */
        atomic_store(&progress_on, on);
        if (volume_mod.table)
                ((const struct volume_module *)volume_mod.table)->set_progress(on);
}

int volume_extract(const struct volume_request *q, struct volume_result *ret, struct core_error *err)
{
        const struct volume_module *v = volume(err);

        if (!v)
                return err ? core_error_prefix(err, "%s", q->path) : -ENOTSUP;
        v->set_progress(atomic_load(&progress_on));
        return v->extract(q, ret, err);
}

void volume_result_free(struct volume_result *r)
{
        const struct volume_module *v = volume(NULL);

        if (v)
                v->result_free(r);
}

#endif /* BRDFCTL_NO_VOLUME_MODULE: volume_none.c */

/* --- dicom.h ------------------------------------------------------------------------ */

int dicom_check_lo(const char *what, const char *value, size_t max, struct core_error *err)
{
        const struct dicom_module *d = dicom(err);

        return d ? d->check_lo(what, value, max, err) : err ? err->code : -ENOTSUP;
}

int dicom_check_like(const char *path, struct core_error *err)
{
        const struct dicom_module *d = dicom(err);

        return d ? d->check_like(path, err) : err ? err->code : -ENOTSUP;
}

int dicom_sc_encode(const struct dicom_sc *sc, void **ret_buf, size_t *ret_len, struct dicom_ids *ret_ids,
                    struct core_error *err)
{
        const struct dicom_module *d = dicom(err);

        return d ? d->sc_encode(sc, ret_buf, ret_len, ret_ids, err) : err ? err->code : -ENOTSUP;
}

int dicom_send(const char *path, const struct dicom_peer *peer, struct dicom_send_result *ret,
               enum dicom_send_failure *ret_why, struct core_error *err)
{
        const struct dicom_module *d = dicom(err);

        if (!d) {
                if (ret_why)
                        *ret_why = DICOM_SEND_FAILED_FILE;
                return err ? err->code : -ENOTSUP;
        }
        return d->send(path, peer, ret, ret_why, err);
}

/* --- mesh_assimp.h ----------------------------------------------------------------- */

int mesh_assimp_read(const char *path, const void *text, size_t len, const char *name,
                     struct brdfc_mesh *ret, struct core_error *err)
{
        pthread_once(&assimp_mod.once, load_assimp);
        if (!assimp_mod.table)
                return core_error_set(err, -ENOTSUP, "%s: cannot load brdfctl's mesh import module %s (assimp): %s",
                                      name, assimp_mod.file, assimp_mod.why);
        return ((const struct mesh_assimp_module *)assimp_mod.table)->read(path, text, len, name, ret, err);
}

/* --- the contact sheet (frames.h) --------------------------------------------------- */

static const struct sheet_module *sheet_module(void)
{
        pthread_once(&sheet_mod.once, load_sheet);
        return sheet_mod.table;
}

int sheet_new(const struct frame_plan *p, uint32_t columns, struct sheet **ret, char *msg, size_t msg_size)
{
        const struct sheet_module *m = sheet_module();
        struct sheet_size z;

        if (!m) {
                snprintf(msg, msg_size, "contact sheet: cannot load brdfctl's sheet module %s (cairo): %s",
                         sheet_mod.file, sheet_mod.why);
                return -ENOTSUP;
        }
        sheet_layout(p, columns, &z);
        *ret = m->create(&z);
        if (!*ret) {
                snprintf(msg, msg_size, "contact sheet: out of memory");
                return -ENOMEM;
        }
        return 0;
}

/* Only called with a sheet sheet_new made: the module is loaded. */
int sheet_add(struct sheet *s, size_t index, const void *png, size_t png_len, const char *name,
              const char *model, char *msg, size_t msg_size)
{
        return sheet_module()->add(s, index, png, png_len, name, model, msg, msg_size);
}

int sheet_png(struct sheet *s, void **ret, size_t *ret_len, char *msg, size_t msg_size)
{
        return sheet_module()->png(s, ret, ret_len, msg, msg_size);
}

void sheet_free(struct sheet *s)
{
        if (s)
                sheet_module()->free(s);
}
