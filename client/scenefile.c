#include "scenefile.h"

#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <json-c/json.h>
#include <nettle/sha2.h>

#include "colortable.h"
#include "jsonstrict.h"
#include "mesh.h"
#include "meshcache.h"
#include "volume.h"
#include "validate.h"

#define PATH_BUF 128

/* Parsing context: the file name for messages, the error to fill. */
/* A mesh file as imported (before placement), kept while the scene loads
 * so that a file referenced by several meshes is imported once: the same
 * file (device, inode, size, modification time) with the same "smooth". */
struct imported {
        const char *path; /* the scene file's, for mesh_cache_log_same */
        dev_t dev;
        ino_t ino;
        off_t size;
        struct timespec mtime;
        bool smooth;
        struct brdfc_mesh m;
};

struct ctx {
        const char *file;
        const char *dir;
        struct core_error *err;
        struct scene_file *sf;
        bool has_look_at;
        bool has_lights;
        struct imported *imported; /* one per distinct mesh file */
        size_t n_imported;
        bool no_import; /* scene_file_load_view(): mesh files checked, not imported */
};

static void imported_free(struct ctx *x)
{
        /* The indices went to the scene (import_once), which frees them. */
        for (size_t i = 0; i < x->n_imported; i++) {
                x->imported[i].m.indices = NULL;
                mesh_free(&x->imported[i].m);
        }
        free(x->imported);
        x->imported = NULL;
        x->n_imported = 0;
}

__attribute__((format(printf, 4, 5))) static int fail(struct ctx *x, const char *path, int code,
                                                      const char *fmt, ...)
{
        char msg[CORE_ERROR_MSG_MAX];
        va_list ap;

        va_start(ap, fmt);
        vsnprintf(msg, sizeof(msg), fmt, ap);
        va_end(ap);
        if (path && path[0])
                return core_error_set(x->err, code, "%s: %s: %s", x->file, path, msg);
        return core_error_set(x->err, code, "%s: %s", x->file, msg);
}

/* JSON paths for messages; a path too long for the buffer is truncated
 * (the message still names the start of it). */
__attribute__((format(printf, 3, 4))) static void pathf(char *buf, size_t size, const char *fmt, ...)
{
        va_list ap;

        va_start(ap, fmt);
        vsnprintf(buf, size, fmt, ap);
        va_end(ap);
}

static void join(char *buf, size_t size, const char *path, const char *key)
{
        pathf(buf, size, "%s%s%s", path, path[0] ? "." : "", key);
}

/* Numbers in messages: shortest round-trip (proto/validate.h), so that
 * 1000000.0001 against a limit of 1e6 shows the difference. */
#define num lim_num

static const char *type_name(const struct json_object *o)
{
        return o ? json_type_to_name(json_object_get_type(o)) : "null";
}

/* Rejects keys not in allowed: a typo ("fvo") must not silently become a
 * default. Keys starting with '$' or "comment" are free for annotations. */
static int check_keys(struct ctx *x, struct json_object *obj, const char *path,
                      const char *const *allowed)
{
        json_object_object_foreach(obj, key, val) {
                bool ok = key[0] == '$' || strcmp(key, "comment") == 0;

                (void)val;
                for (size_t i = 0; !ok && allowed[i]; i++)
                        ok = strcmp(key, allowed[i]) == 0;
                if (!ok) {
                        char p[PATH_BUF];

                        join(p, sizeof(p), path, key);
                        return fail(x, p, -EINVAL, "unknown key");
                }
        }
        return 0;
}

static int want_object(struct ctx *x, struct json_object *o, const char *path)
{
        if (!json_object_is_type(o, json_type_object))
                return fail(x, path, -EINVAL, "must be an object, got %s", type_name(o));
        return 0;
}

static int want_array(struct ctx *x, struct json_object *o, const char *path, size_t max)
{
        if (!json_object_is_type(o, json_type_array))
                return fail(x, path, -EINVAL, "must be an array, got %s", type_name(o));
        if (json_object_array_length(o) > max)
                return fail(x, path, -E2BIG, "%zu entries, more than the limit of %zu",
                            json_object_array_length(o), max);
        return 0;
}

static bool is_number(const struct json_object *o)
{
        return json_object_is_type(o, json_type_double) || json_object_is_type(o, json_type_int);
}

static int to_number(struct ctx *x, struct json_object *o, const char *path, double *ret)
{
        double d;

        if (!is_number(o))
                return fail(x, path, -EINVAL, "must be a number, got %s", type_name(o));
        d = json_object_get_double(o);
        if (!isfinite(d))
                return fail(x, path, -EINVAL, "must be finite");
        *ret = d;
        return 0;
}

/* Optional number in [lo, hi] (lo excluded when lo_open); absent leaves
 * *ret as it is (the default). */
static int get_number(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                      double lo, double hi, bool lo_open, double *ret)
{
        struct json_object *o;
        char p[PATH_BUF];
        double d;
        int r;

        if (!json_object_object_get_ex(obj, key, &o))
                return 0;
        join(p, sizeof(p), path, key);
        r = to_number(x, o, p, &d);
        if (r < 0)
                return r;
        if (lo_open ? !(d > lo) : !(d >= lo))
                return fail(x, p, -EINVAL, "must be %s %s, got %s", lo_open ? ">" : ">=", num(lo).s,
                            num(d).s);
        if (d > hi)
                return fail(x, p, -EINVAL, "must be <= %s, got %s", num(hi).s, num(d).s);
        *ret = d;
        return 0;
}

static int get_uint(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                    uint64_t lo, uint64_t hi, uint64_t *ret)
{
        struct json_object *o;
        char p[PATH_BUF];
        int64_t v;
        uint64_t u;

        if (!json_object_object_get_ex(obj, key, &o))
                return 0;
        join(p, sizeof(p), path, key);
        if (!json_object_is_type(o, json_type_int))
                return fail(x, p, -EINVAL, "must be an integer, got %s", type_name(o));
        /* json-c keeps integers above INT64_MAX as uint64 (get_int64 would
         * clamp 2^63 to 2^63-1); beyond 64 bits json_strict_check refused. */
        v = json_object_get_int64(o);
        u = v < 0 ? 0 : json_object_get_uint64(o);
        if (v < 0)
                return fail(x, p, -EINVAL, "must be in %llu..%llu, got %lld", (unsigned long long)lo,
                            (unsigned long long)hi, (long long)v);
        if (u < lo || u > hi)
                return fail(x, p, -EINVAL, "must be in %llu..%llu, got %llu", (unsigned long long)lo,
                            (unsigned long long)hi, (unsigned long long)u);
        *ret = u;
        return 0;
}

static int get_u32(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                   uint32_t lo, uint32_t hi, uint32_t *ret)
{
        uint64_t v = *ret;
        int r = get_uint(x, obj, path, key, lo, hi, &v);

        if (r == 0)
                *ret = (uint32_t)v;
        return r;
}

static int get_string(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                      char *buf, size_t size)
{
        struct json_object *o;
        char p[PATH_BUF];
        const char *s;

        if (!json_object_object_get_ex(obj, key, &o))
                return 0;
        join(p, sizeof(p), path, key);
        if (!json_object_is_type(o, json_type_string))
                return fail(x, p, -EINVAL, "must be a string, got %s", type_name(o));
        s = json_object_get_string(o);
        if (strlen(s) >= size)
                return fail(x, p, -EINVAL, "longer than %zu characters", size - 1);
        memcpy(buf, s, strlen(s) + 1);
        return 0;
}

/* A file path, resolved against the scene file's directory. */
static int get_path(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                    char **ret)
{
        char buf[4096], *s;
        int r;

        buf[0] = '\0';
        r = get_string(x, obj, path, key, buf, sizeof(buf));
        if (r < 0 || !buf[0]) {
                char p[PATH_BUF];

                join(p, sizeof(p), path, key);
                if (r == 0 && json_object_object_get_ex(obj, key, NULL))
                        return fail(x, p, -EINVAL, "must not be empty");
                return r;
        }
        if (buf[0] == '/' || !x->dir || !x->dir[0])
                s = strdup(buf);
        else if (asprintf(&s, "%s/%s", x->dir, buf) < 0)
                s = NULL;
        if (!s)
                return fail(x, path, -ENOMEM, "out of memory");
        free(*ret);
        *ret = s;
        return 0;
}

/* [x, y, z]; with allow_scalar a single number means all three (colours);
 * |each| <= max. */
static int get_vec3_max(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                        bool allow_scalar, double lo, double max, double out[3], bool *ret_present)
{
        struct json_object *o;
        char p[PATH_BUF], pe[PATH_BUF + 8];
        double v[3];
        int r;

        if (!json_object_object_get_ex(obj, key, &o))
                return 0;
        join(p, sizeof(p), path, key);
        if (allow_scalar && is_number(o)) {
                r = to_number(x, o, p, &v[0]);
                if (r < 0)
                        return r;
                v[1] = v[2] = v[0];
        } else {
                if (!json_object_is_type(o, json_type_array) || json_object_array_length(o) != 3)
                        return fail(x, p, -EINVAL, "must be an array of 3 numbers%s",
                                    allow_scalar ? " or a number" : "");
                for (size_t i = 0; i < 3; i++) {
                        pathf(pe, sizeof(pe), "%s[%zu]", p, i);
                        r = to_number(x, json_object_array_get_idx(o, i), pe, &v[i]);
                        if (r < 0)
                                return r;
                }
        }
        for (int i = 0; i < 3; i++) {
                if (fabs(v[i]) > max)
                        return fail(x, p, -EINVAL, "|%s| exceeds %s%s", num(v[i]).s, num(max).s,
                                    max == SCENE_MAX_COORD ? " (brdfd's max_abs_coordinate)" : "");
                if (v[i] < lo)
                        return fail(x, p, -EINVAL, "must be >= %s, got %s", num(lo).s, num(v[i]).s);
        }
        memcpy(out, v, sizeof(v));
        if (ret_present)
                *ret_present = true;
        return 0;
}

/* Positions, directions, scale factors: within brdfd's coordinate bound. */
static int get_vec3(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                    bool allow_scalar, double lo, double out[3], bool *ret_present)
{
        return get_vec3_max(x, obj, path, key, allow_scalar, lo, SCENE_MAX_COORD, out, ret_present);
}

/* Colours, intensities, radiance: >= 0, a number for grey. */
static int get_color(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                     double out[3])
{
        return get_vec3_max(x, obj, path, key, true, 0.0, SCENE_MAX_VALUE, out, NULL);
}

/* A shared check's verdict (proto/validate.h) under the JSON path. */
static int check_shared(struct ctx *x, int r, const char *path, const char *key, const char *why)
{
        char p[PATH_BUF];

        if (r == 0)
                return 0;
        if (key)
                join(p, sizeof(p), path, key);
        return fail(x, key ? p : path, r, "%s", why);
}

static int get_bool(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                    bool *ret);
static int need_vec3(struct ctx *x, struct json_object *o, const char *path, const char *key,
                     bool nonzero, const char *why, double out[3]);

/* --- materials ---------------------------------------------------------------- */

static int parse_material(struct ctx *x, struct json_object *o, const char *path,
                          struct brdfc_material *m, char **ret_name)
{
        static const char *const keys[] = { "name", "model", "n", "kd", "ks", "ka", "opacity", "cap_color", NULL };
        bool has_cap = false;
        char name[64] = "";
        double opacity = 1.0;
        int r;

        brdfc_material_defaults(m);
        r = want_object(x, o, path);
        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r == 0)
                r = get_string(x, o, path, "name", name, sizeof(name));
        if (r == 0)
                r = get_string(x, o, path, "model", m->model, sizeof(m->model));
        if (r == 0)
                r = get_number(x, o, path, "n", 0.0, SCENE_N_MAX, true, &m->n);
        if (r == 0)
                r = get_color(x, o, path, "kd", m->kd);
        if (r == 0)
                r = get_color(x, o, path, "ks", m->ks);
        if (r == 0)
                r = get_color(x, o, path, "ka", m->ka);
        /* v1.2: sent as transparency = 1 - opacity (an unset field is opaque) */
        if (r == 0)
                r = get_number(x, o, path, "opacity", 0.0, 1.0, false, &opacity);
        if (r == 0)
                m->transparency = 1.0 - opacity;
        if (r == 0)
                r = get_vec3_max(x, o, path, "cap_color", true, 0.0, 1.0, m->cap_color, &has_cap);
        m->has_cap_color = has_cap;
        /* Accepted as 0 for old files; the ambient term is ambient * kd
         * (docs/scene-format.md), so a ka that would change nothing in the
         * image is refused rather than silently ignored. */
        if (r == 0 && (m->ka[0] != 0 || m->ka[1] != 0 || m->ka[2] != 0)) {
                char p[PATH_BUF];

                join(p, sizeof(p), path, "ka");
                r = fail(x, p, -EINVAL,
                         "not supported: ambient light is reflected by kd (the ambient term is ambient * kd); remove ka or set it to 0");
        }
        if (r < 0)
                return r;
        *ret_name = strdup(name);
        return *ret_name ? 0 : fail(x, path, -ENOMEM, "out of memory");
}

/* kd + ks <= 1 per channel: the paper's point is that a normalized lobe
 * reflects at most what arrives; with normalization "none" (the classic,
 * non-conserving model, kept for comparison) the sum is free. */
static int check_energy(struct ctx *x)
{
        const struct brdfc_view *v = &x->sf->view;

        if (strcmp(v->normalization, "none") == 0)
                return 0;
        for (uint32_t i = 0; i < v->n_materials; i++)
                for (int k = 0; k < 3; k++) {
                        double s = v->materials[i].kd[k] + v->materials[i].ks[k];

                        if (s > 1.0 + 1e-9) {
                                char p[PATH_BUF];

                                pathf(p, sizeof(p), "materials[%u]", i);
                                return fail(x, p, -EINVAL,
                                            "kd + ks = %s in channel %d exceeds 1 (the surface would reflect more than it receives; use normalization \"none\" for the classic model)",
                                            num(s).s, k);
                        }
                }
        return 0;
}

static int parse_materials(struct ctx *x, struct json_object *root)
{
        struct scene_file *sf = x->sf;
        struct json_object *arr;
        size_t n;
        int r;

        if (!json_object_object_get_ex(root, "materials", &arr))
                arr = NULL;
        if (arr) {
                /* Check the type before any json_object_array_* call: json-c
                 * asserts (aborts) on a non-array. */
                r = want_array(x, arr, "materials", SCENE_MAX_MATERIALS);
                if (r < 0)
                        return r;
                if (json_object_array_length(arr) == 0)
                        arr = NULL;
        }
        /* No materials: one default material for everything. */
        n = arr ? json_object_array_length(arr) : 1;
        sf->view.materials = calloc(n, sizeof(*sf->view.materials));
        sf->material_names = calloc(n, sizeof(char *));
        if (!sf->view.materials || !sf->material_names)
                return fail(x, "materials", -ENOMEM, "out of memory");
        if (!arr) {
                brdfc_material_defaults(&sf->view.materials[0]);
                sf->view.n_materials = 1;
                sf->material_names[0] = strdup("");
                return sf->material_names[0] ? 0 : -ENOMEM;
        }
        for (size_t i = 0; i < n; i++) {
                char p[PATH_BUF];

                pathf(p, sizeof(p), "materials[%zu]", i);
                r = parse_material(x, json_object_array_get_idx(arr, i), p, &sf->view.materials[i],
                                   &sf->material_names[i]);
                if (r < 0)
                        return r;
                sf->view.n_materials = (uint32_t)i + 1;
                for (size_t j = 0; sf->material_names[i][0] && j < i; j++)
                        if (strcmp(sf->material_names[j], sf->material_names[i]) == 0)
                                return fail(x, p, -EINVAL, "name \"%s\" already used by materials[%zu]",
                                            sf->material_names[i], j);
        }
        return 0;
}

/* "material": a name or an index into materials. */
static int get_material_ref(struct ctx *x, struct json_object *obj, const char *path,
                            uint32_t *ret)
{
        const struct scene_file *sf = x->sf;
        struct json_object *o;
        char p[PATH_BUF];

        if (!json_object_object_get_ex(obj, "material", &o))
                return 0;
        join(p, sizeof(p), path, "material");
        if (json_object_is_type(o, json_type_string)) {
                const char *name = json_object_get_string(o);

                for (uint32_t i = 0; name[0] && i < sf->view.n_materials; i++)
                        if (strcmp(sf->material_names[i], name) == 0) {
                                *ret = i;
                                return 0;
                        }
                return fail(x, p, -EINVAL, "no material named \"%s\"", name);
        }
        if (!json_object_is_type(o, json_type_int))
                return fail(x, p, -EINVAL, "must be a material name or index, got %s", type_name(o));
        int64_t i = json_object_get_int64(o);
        if (i < 0 || i >= sf->view.n_materials)
                return fail(x, p, -EINVAL, "index %lld out of range (%u materials)", (long long)i,
                            sf->view.n_materials);
        *ret = (uint32_t)i;
        return 0;
}

/* --- clipping (v1.2) ----------------------------------------------------------- */

/* "materials": names or indices; absent = all (n = 0); an empty list is
 * a mistake (a plane that cuts nothing). */
static int parse_clip_materials(struct ctx *x, struct json_object *o, const char *path, uint32_t *ret_n,
                                uint32_t list[BRDFC_MAX_CLIP_MATERIALS])
{
        struct json_object *arr;
        char p[PATH_BUF];
        size_t n;
        int r;

        *ret_n = 0;
        if (!json_object_object_get_ex(o, "materials", &arr))
                return 0;
        join(p, sizeof(p), path, "materials");
        r = want_array(x, arr, p, SCENE_MAX_MATERIALS);
        if (r < 0)
                return r;
        n = json_object_array_length(arr);
        if (n == 0)
                return fail(x, p, -EINVAL, "empty: name at least one material (leave the key out for all)");
        for (size_t i = 0; i < n; i++) {
                struct json_object *e = json_object_array_get_idx(arr, i);
                const struct scene_file *sf = x->sf;
                char pe[PATH_BUF + 8];
                bool found = false;

                pathf(pe, sizeof(pe), "%s[%zu]", p, i);
                if (json_object_is_type(e, json_type_string)) {
                        const char *name = json_object_get_string(e);

                        for (uint32_t m = 0; !found && name[0] && m < sf->view.n_materials; m++) {
                                if (strcmp(sf->material_names[m], name) == 0) {
                                        list[i] = m;
                                        found = true;
                                }
                        }
                        if (!found)
                                return fail(x, pe, -EINVAL, "no material named \"%s\"", name);
                        continue;
                }
                if (!json_object_is_type(e, json_type_int))
                        return fail(x, pe, -EINVAL, "must be a material name or index, got %s", type_name(e));
                int64_t m = json_object_get_int64(e);
                if (m < 0 || m >= sf->view.n_materials)
                        return fail(x, pe, -EINVAL, "index %lld out of range (%u materials)", (long long)m,
                                    sf->view.n_materials);
                list[i] = (uint32_t)m;
        }
        *ret_n = (uint32_t)n;
        return 0;
}

static int parse_clip_plane(struct ctx *x, struct json_object *o, const char *path, struct brdfc_clip_plane *cp)
{
        static const char *const keys[] = { "point", "normal", "materials", NULL };
        char msg[160];
        int r = want_object(x, o, path);

        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r == 0)
                r = need_vec3(x, o, path, "point", false, "a point on the plane", cp->point);
        if (r == 0)
                r = need_vec3(x, o, path, "normal", true, "towards the side that is cut away", cp->normal);
        if (r == 0)
                r = check_shared(x, lim_check_direction(cp->normal, msg, sizeof(msg)), path, "normal", msg);
        if (r == 0)
                r = parse_clip_materials(x, o, path, &cp->n_materials, cp->materials);
        return r;
}

static int parse_clip_box(struct ctx *x, struct json_object *o, const char *path, struct brdfc_clip_box *b)
{
        static const char *const keys[] = { "min", "max", "materials", NULL };
        char pm[PATH_BUF];
        int r = want_object(x, o, path);

        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r == 0)
                r = need_vec3(x, o, path, "min", false, "the corner with the smallest coordinates", b->min);
        if (r == 0)
                r = need_vec3(x, o, path, "max", false, "the corner with the largest coordinates", b->max);
        join(pm, sizeof(pm), path, "min");
        for (int k = 0; r == 0 && k < 3; k++) {
                if ((float)b->min[k] > (float)b->max[k])
                        r = fail(x, pm, -EINVAL, "%s on axis %c is greater than max %s", num(b->min[k]).s, "xyz"[k],
                                 num(b->max[k]).s);
        }
        if (r == 0)
                r = parse_clip_materials(x, o, path, &b->n_materials, b->materials);
        return r;
}

/* A clip object, {"planes": [...], "box": {...}}, at path ("clip", or
 * "views[2].clip"): planes into planes[*ret_n], the box into *box
 * (*ret_box set when there is one). */
static int parse_clip_obj(struct ctx *x, struct json_object *o, const char *path,
                          struct brdfc_clip_plane planes[BRDFC_MAX_CLIP_PLANES], uint32_t *ret_n,
                          struct brdfc_clip_box *box, bool *ret_box)
{
        static const char *const keys[] = { "planes", "box", NULL };
        struct json_object *arr, *bo;
        char p[PATH_BUF];
        int r;

        *ret_n = 0;
        *ret_box = false;
        r = want_object(x, o, path);
        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r < 0)
                return r;
        if (json_object_object_get_ex(o, "planes", &arr)) {
                size_t n;

                join(p, sizeof(p), path, "planes");
                if (!json_object_is_type(arr, json_type_array))
                        return fail(x, p, -EINVAL, "must be an array, got %s", type_name(arr));
                n = json_object_array_length(arr);
                if (n > BRDFC_MAX_CLIP_PLANES)
                        return fail(x, p, -E2BIG, "%zu planes, at most %d", n, BRDFC_MAX_CLIP_PLANES);
                for (size_t i = 0; i < n; i++) {
                        char pi[PATH_BUF + 16];

                        pathf(pi, sizeof(pi), "%s[%zu]", p, i);
                        r = parse_clip_plane(x, json_object_array_get_idx(arr, i), pi, &planes[i]);
                        if (r < 0)
                                return r;
                }
                *ret_n = (uint32_t)n;
        }
        if (json_object_object_get_ex(o, "box", &bo)) {
                join(p, sizeof(p), path, "box");
                r = parse_clip_box(x, bo, p, box);
                if (r < 0)
                        return r;
                *ret_box = true;
        }
        return 0;
}

/* "clip": {"planes": [...], "box": {...}}: the scene's clip state (each
 * view's own "clip" replaces it for that view). */
static int parse_clip(struct ctx *x, struct json_object *root)
{
        struct scene_file *sf = x->sf;
        struct json_object *o;
        uint32_t n;
        bool has_box;
        int r;

        if (!json_object_object_get_ex(root, "clip", &o))
                return 0;
        r = parse_clip_obj(x, o, "clip", sf->clip_planes, &n, &sf->clip_box, &has_box);
        if (r < 0)
                return r;
        if (n) {
                sf->view.clip_planes = sf->clip_planes;
                sf->view.n_clip_planes = n;
        }
        if (has_box)
                sf->view.clip_box = &sf->clip_box;
        return 0;
}

/* --- meshes: import and place ----------------------------------------------- */

struct placement {
        bool center;
        double fit;        /* 0: keep size */
        double scale[3];
        double M[9];       /* accumulated rotations */
        double translate[3];
};

static void mat_mul(const double A[9], const double B[9], double C[9])
{
        for (int r = 0; r < 3; r++)
                for (int c = 0; c < 3; c++)
                        C[3 * r + c] = A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c];
}

/* Rodrigues' rotation matrix about a unit axis. */
static void rotation(const double axis[3], double deg, double R[9])
{
        double t = deg * M_PI / 180.0, c = cos(t), s = sin(t), C = 1.0 - c;
        double a = axis[0], b = axis[1], d = axis[2];

        R[0] = c + a * a * C, R[1] = a * b * C - d * s, R[2] = a * d * C + b * s;
        R[3] = b * a * C + d * s, R[4] = c + b * b * C, R[5] = b * d * C - a * s;
        R[6] = d * a * C - b * s, R[7] = d * b * C + a * s, R[8] = c + d * d * C;
}

static int parse_one_rotation(struct ctx *x, struct json_object *o, const char *path,
                              struct placement *pl)
{
        static const char *const keys[] = { "axis", "degrees", NULL };
        double axis[3] = { 0, 1, 0 }, deg = 0, R[9], M[9], len;
        int r;

        r = want_object(x, o, path);
        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r == 0)
                r = get_vec3(x, o, path, "axis", false, -INFINITY, axis, NULL);
        if (r == 0)
                r = get_number(x, o, path, "degrees", -360.0, 360.0, false, &deg);
        if (r < 0)
                return r;
        len = sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]);
        if (!(len > 0)) {
                char p[PATH_BUF];

                join(p, sizeof(p), path, "axis");
                return fail(x, p, -EINVAL, "must not be the zero vector");
        }
        for (int k = 0; k < 3; k++)
                axis[k] /= len;
        rotation(axis, deg, R);
        mat_mul(R, pl->M, M);
        memcpy(pl->M, M, sizeof(M));
        return 0;
}

static int parse_rotate(struct ctx *x, struct json_object *obj, const char *path,
                        struct placement *pl)
{
        struct json_object *o;
        char p[PATH_BUF], pe[PATH_BUF + 8];
        int r;

        if (!json_object_object_get_ex(obj, "rotate", &o))
                return 0;
        join(p, sizeof(p), path, "rotate");
        if (!json_object_is_type(o, json_type_array))
                return parse_one_rotation(x, o, p, pl);
        r = want_array(x, o, p, 16);
        for (size_t i = 0; r == 0 && i < json_object_array_length(o); i++) {
                pathf(pe, sizeof(pe), "%s[%zu]", p, i);
                r = parse_one_rotation(x, json_object_array_get_idx(o, i), pe, pl);
        }
        return r;
}

static int parse_placement(struct ctx *x, struct json_object *o, const char *path,
                           struct placement *pl)
{
        struct json_object *s;
        int r;

        memset(pl, 0, sizeof(*pl));
        pl->scale[0] = pl->scale[1] = pl->scale[2] = 1.0;
        pl->M[0] = pl->M[4] = pl->M[8] = 1.0;
        if (json_object_object_get_ex(o, "center", &s)) {
                char p[PATH_BUF];

                join(p, sizeof(p), path, "center");
                if (!json_object_is_type(s, json_type_boolean))
                        return fail(x, p, -EINVAL, "must be true or false, got %s", type_name(s));
                pl->center = json_object_get_boolean(s);
        }
        r = get_number(x, o, path, "fit", 0.0, SCENE_MAX_COORD, true, &pl->fit);
        if (r == 0)
                r = get_vec3(x, o, path, "scale", true, -SCENE_MAX_COORD, pl->scale, NULL);
        if (r == 0)
                r = parse_rotate(x, o, path, pl);
        if (r == 0)
                r = get_vec3(x, o, path, "translate", false, -SCENE_MAX_COORD, pl->translate, NULL);
        if (r < 0)
                return r;
        for (int k = 0; k < 3; k++)
                if (pl->scale[k] == 0.0) {
                        char p[PATH_BUF];

                        join(p, sizeof(p), path, "scale");
                        return fail(x, p, -EINVAL, "must not be 0 (the mesh would be flat)");
                }
        return 0;
}

/* center, fit, scale, rotate, translate: in that order. */
static int apply_placement(struct brdfc_mesh *m, const struct placement *pl)
{
        double lo[3], hi[3], c[3] = { 0, 0, 0 }, f = 1.0, S[9] = { 0 }, A[9], t[3];

        mesh_bounds(m, lo, hi);
        if (pl->center)
                for (int k = 0; k < 3; k++)
                        c[k] = 0.5 * (lo[k] + hi[k]);
        if (pl->fit > 0) {
                double ext = fmax(hi[0] - lo[0], fmax(hi[1] - lo[1], hi[2] - lo[2]));

                f = ext > 0 ? pl->fit / ext : 1.0;
        }
        for (int k = 0; k < 3; k++)
                S[4 * k] = f * pl->scale[k];
        mat_mul(pl->M, S, A);
        /* p' = A (p - c) + translate */
        for (int r = 0; r < 3; r++)
                t[r] = pl->translate[r] - (A[3 * r] * c[0] + A[3 * r + 1] * c[1] + A[3 * r + 2] * c[2]);
        return mesh_transform(m, A, t);
}

/* What the daemon would refuse or drop, named by file: a coordinate beyond
 * max_abs_coordinate after placement, or only zero-area triangles (the
 * daemon drops those, and the mesh would draw nothing). */
static int check_placed_mesh(struct ctx *x, const struct brdfc_mesh *m, const char *p, const char *file)
{
        char why[160];
        uint32_t kept = 0;

        for (size_t k = 0; k < 3 * (size_t)m->n_vertices; k++) {
                double v = m->origin[k % 3] + (double)m->positions[k];
                float f = (float)v;

                /* lim_check_coordinate's test inline; the call names what is wrong. */
                if (!(isfinite(f) && fabs((double)f) <= LIM_MAX_ABS_COORDINATE) &&
                    lim_check_coordinate(v, why, sizeof(why)) < 0)
                        return fail(x, p, -E2BIG, "%s: after placement, vertex %zu: %s", file, k / 3, why);
        }
        for (uint32_t t = 0; t < m->n_triangles && !kept; t++)
                kept += !lim_triangle_degenerate(m->positions, m->indices + 3 * (size_t)t);
        if (!kept)
                return fail(x, p, -EINVAL,
                            "%s: all %u triangles are degenerate (zero area) after placement: brdfd drops them, nothing would be drawn",
                            file, m->n_triangles);
        return 0;
}

/* A copy of e's arrays for a placement, sharing its indices (owned by the
 * scene since e was kept): a placement writes positions and normals only,
 * and each copy of the indices would be as many fresh pages to fault in
 * (the demo's six femurs: 560 KB). */
static int placement_copy(const struct brdfc_mesh *e, struct brdfc_mesh *ret)
{
        size_t bytes = sizeof(float) * 3 * (size_t)e->n_vertices;
        struct brdfc_mesh m = *e;

        m.positions = malloc(bytes);
        m.normals = e->normals ? malloc(bytes) : NULL;
        m.colors = e->colors ? malloc(bytes) : NULL;
        if (!m.positions || (e->normals && !m.normals) || (e->colors && !m.colors)) {
                free(m.positions);
                free(m.normals);
                free(m.colors);
                return -ENOMEM;
        }
        memcpy(m.positions, e->positions, bytes);
        if (m.normals)
                memcpy(m.normals, e->normals, bytes);
        if (m.colors)
                memcpy(m.colors, e->colors, bytes);
        *ret = m;
        return 0;
}

/* Imports path (welded and smoothed when asked) into *ret, or copies the
 * arrays of an earlier mesh of this scene from the same file and options
 * (the demo's six femurs: one import, not six). What is kept for later
 * meshes is the arrays before placement; the indices are shared. */
static int import_once(struct ctx *x, const char *path, bool smooth, struct brdfc_mesh *ret,
                       struct core_error *err)
{
        struct imported key = { .path = path, .smooth = smooth }, *grown;
        struct brdfc_mesh m = { 0 };
        struct stat st;
        bool keyed = stat(path, &st) == 0 && S_ISREG(st.st_mode);
        int r;

        if (keyed) {
                key.dev = st.st_dev;
                key.ino = st.st_ino;
                key.size = st.st_size;
                key.mtime = st.st_mtim;
                for (size_t k = 0; k < x->n_imported; k++) {
                        const struct imported *e = &x->imported[k];

                        if (e->dev == key.dev && e->ino == key.ino && e->size == key.size &&
                            e->mtime.tv_sec == key.mtime.tv_sec && e->mtime.tv_nsec == key.mtime.tv_nsec &&
                            e->smooth == smooth) {
                                mesh_cache_log_same(path, e->path);
                                return placement_copy(&e->m, ret) < 0
                                               ? core_error_set(err, -ENOMEM, "%s: out of memory", path)
                                               : 0;
                        }
                }
        }
        /* Through the persistent cache (meshcache.h): a hit is the
         * arrays of an earlier import of the same content and options. */
        const struct mesh_import_opts io = { .smooth = smooth };
        enum mesh_cache_outcome how;

        r = mesh_import_cached(path, &io, &m, &how, err);
        if (r < 0)
                return r;
        x->sf->mesh_cache[how]++;
        /* Kept for a later mesh of the same file; without memory for the
         * copy, a later one imports again. */
        grown = keyed ? realloc(x->imported, (x->n_imported + 1) * sizeof(*grown)) : NULL;
        if (grown) {
                uint32_t **owned = realloc(x->sf->shared_indices,
                                           (x->sf->n_shared_indices + 1) * sizeof(*owned));

                x->imported = grown;
                if (owned)
                        x->sf->shared_indices = owned;
                key.m = m;
                if (owned && placement_copy(&m, ret) == 0) {
                        x->sf->shared_indices[x->sf->n_shared_indices++] = m.indices;
                        x->imported[x->n_imported++] = key;
                        return 0;
                }
        }
        *ret = m;
        return 0;
}

static int parse_mesh(struct ctx *x, struct json_object *o, const char *path, uint32_t i)
{
        static const char *const keys[] = { "path", "material", "center", "fit", "scale",
                                            "rotate", "translate", "smooth", "vertex_colors", NULL };
        struct scene_file *sf = x->sf;
        struct brdfc_mesh *m = &sf->scene.meshes[i];
        struct core_error merr = { 0 };
        struct placement pl;
        char p[PATH_BUF];
        uint32_t mat = 0;
        bool smooth = false, colors = true, colors_given;
        int r;

        r = want_object(x, o, path);
        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r == 0)
                r = get_path(x, o, path, "path", &sf->mesh_paths[i]);
        if (r == 0 && !sf->mesh_paths[i])
                return fail(x, path, -EINVAL, "path: missing (the mesh file to import)");
        if (r == 0)
                r = get_material_ref(x, o, path, &mat);
        if (r == 0)
                r = parse_placement(x, o, path, &pl);
        if (r == 0)
                r = get_bool(x, o, path, "smooth", &smooth);
        colors_given = r == 0 && json_object_object_get_ex(o, "vertex_colors", NULL);
        if (r == 0)
                r = get_bool(x, o, path, "vertex_colors", &colors);
        if (r < 0)
                return r;
        join(p, sizeof(p), path, "path");
        if (x->no_import) {
                struct stat st;

                if (stat(sf->mesh_paths[i], &st) < 0 || access(sf->mesh_paths[i], R_OK) < 0)
                        return fail(x, p, -errno, "%s: %s", sf->mesh_paths[i], strerror(errno));
                if (!S_ISREG(st.st_mode))
                        return fail(x, p, -EINVAL, "%s: not a regular file", sf->mesh_paths[i]);
                sf->scene.n_meshes = i + 1;
                return 0;
        }
        r = import_once(x, sf->mesh_paths[i], smooth, m, &merr);
        if (r < 0)
                return fail(x, p, r, "%s", merr.msg);
        sf->scene.n_meshes = i + 1;
        /* Format v1.2: a file's vertex colours multiply kd unless
         * "vertex_colors": false; asking for them where the file has none
         * is an error (a typo'd path or a format that lost them). */
        if (!colors) {
                free(m->colors);
                m->colors = NULL;
        } else if (colors_given && !m->colors) {
                char q[PATH_BUF];

                join(q, sizeof(q), path, "vertex_colors");
                return fail(x, q, -EINVAL, "true, but %s has no vertex colours (PLY red green blue, OBJ \"v x y z r g b\", glTF COLOR_0, COFF)",
                            sf->mesh_paths[i]);
        }
        m->material = mat;
        if (apply_placement(m, &pl) < 0)
                return fail(x, p, -ENOMEM, "%s: out of memory", sf->mesh_paths[i]);
        r = mesh_validate(m, sf->mesh_paths[i], &merr);
        if (r < 0)
                return fail(x, p, r, "after transform: %s", merr.msg);
        return check_placed_mesh(x, m, p, sf->mesh_paths[i]);
}

static int parse_meshes(struct ctx *x, struct json_object *root)
{
        struct scene_file *sf = x->sf;
        struct json_object *arr;
        size_t n;
        int r;

        if (!json_object_object_get_ex(root, "meshes", &arr))
                return 0;
        r = want_array(x, arr, "meshes", SCENE_MAX_MESHES);
        if (r < 0)
                return r;
        n = json_object_array_length(arr);
        sf->scene.meshes = calloc(n + 1, sizeof(*sf->scene.meshes));
        sf->mesh_paths = calloc(n + 1, sizeof(char *));
        if (!sf->scene.meshes || !sf->mesh_paths)
                return fail(x, "meshes", -ENOMEM, "out of memory");
        for (size_t i = 0; i < n; i++) {
                char p[PATH_BUF];

                pathf(p, sizeof(p), "meshes[%zu]", i);
                r = parse_mesh(x, json_object_array_get_idx(arr, i), p, (uint32_t)i);
                if (r < 0)
                        return r;
        }
        return 0;
}

/* --- volumes: label maps and scans to surfaces (client/volume.h) ------------ */

/* Label colours without a colour table: distinct, mid-bright, in label
 * order, so that a segmentation shows its structures apart by default. */
static const double label_palette[][3] = {
        { 0.90, 0.30, 0.25 }, { 0.30, 0.75, 0.35 }, { 0.30, 0.45, 0.90 }, { 0.95, 0.80, 0.25 },
        { 0.70, 0.40, 0.85 }, { 0.25, 0.80, 0.80 }, { 0.95, 0.55, 0.25 }, { 0.85, 0.85, 0.78 },
};

struct vol_label {
        int64_t label;
        int64_t material;   /* -1: a material of the label's colour */
        char name[COLORTABLE_NAME_MAX];
};

/* One entry of "labels": a number, a name from the colour table, or
 * {"label": number or name, "material": name or index}. */
static int parse_vol_label(struct ctx *x, struct json_object *o, const char *path, const struct colortable *ct,
                           struct vol_label *ret)
{
        static const char *const keys[] = { "label", "material", NULL };
        struct json_object *l = o;
        int r;

        ret->material = -1;
        if (json_object_is_type(o, json_type_object)) {
                uint32_t m = 0;

                r = check_keys(x, o, path, keys);
                if (r < 0)
                        return r;
                if (!json_object_object_get_ex(o, "label", &l))
                        return fail(x, path, -EINVAL, "label: missing (a label number or name)");
                if (json_object_object_get_ex(o, "material", NULL)) {
                        r = get_material_ref(x, o, path, &m);
                        if (r < 0)
                                return r;
                        ret->material = m;
                }
        }
        if (json_object_is_type(l, json_type_string)) {
                const struct colortable_entry *e = colortable_find_name(ct, json_object_get_string(l));

                if (!e)
                        return fail(x, path, -EINVAL, "no label named \"%s\" in %s", json_object_get_string(l),
                                    ct ? "the colour table" : "the volume (names come from a colour table: give \"colors\")");
                ret->label = e->label;
        } else if (json_object_is_type(l, json_type_int)) {
                ret->label = json_object_get_int64(l);
                if (ret->label <= 0 || ret->label > INT32_MAX)
                        return fail(x, path, -EINVAL, "label must be in 1..%d (0 is the background), got %lld", INT32_MAX,
                                    (long long)ret->label);
        } else {
                return fail(x, path, -EINVAL, "must be a label number, a label name or an object, got %s", type_name(l));
        }
        const struct colortable_entry *e = colortable_find(ct, ret->label);
        snprintf(ret->name, sizeof(ret->name), "%s", e ? e->name : "");
        return 0;
}

/* A material for a label without one: the base material, kd the label's
 * colour times the base's largest kd channel (so kd + ks <= 1 still holds
 * when it held for the base). */
static int add_label_material(struct ctx *x, const char *path, uint32_t base, const double rgb[3], uint32_t *ret)
{
        struct scene_file *sf = x->sf;
        uint32_t n = sf->view.n_materials;
        struct brdfc_material *nm;
        char **nn;

        if (n >= SCENE_MAX_MATERIALS)
                return fail(x, path, -E2BIG, "one material per label: more than the limit of %u materials",
                            SCENE_MAX_MATERIALS);
        nm = realloc(sf->view.materials, (n + 1) * sizeof(*nm));
        if (nm)
                sf->view.materials = nm;
        nn = nm ? realloc(sf->material_names, (n + 1) * sizeof(*nn)) : NULL;
        if (nn)
                sf->material_names = nn;
        if (!nm || !nn || !(sf->material_names[n] = strdup("")))
                return fail(x, path, -ENOMEM, "out of memory");
        nm[n] = nm[base];
        double k = fmax(nm[base].kd[0], fmax(nm[base].kd[1], nm[base].kd[2]));
        for (int c = 0; c < 3; c++)
                nm[n].kd[c] = rgb[c] * k;
        sf->view.n_materials = n + 1;
        *ret = n;
        return 0;
}

static int append_mesh(struct ctx *x, const char *path, struct brdfc_mesh *m, char *what)
{
        struct scene_file *sf = x->sf;
        uint32_t n = sf->scene.n_meshes;
        struct brdfc_mesh *nm;
        char **np;

        if (n >= SCENE_MAX_MESHES)
                return fail(x, path, -E2BIG, "more than the limit of %u meshes", SCENE_MAX_MESHES);
        /* n + 2: the spare slot scene_file_free expects (a partial import). */
        nm = realloc(sf->scene.meshes, (n + 2) * sizeof(*nm));
        if (nm)
                sf->scene.meshes = nm;
        np = nm ? realloc(sf->mesh_paths, (n + 2) * sizeof(*np)) : NULL;
        if (np)
                sf->mesh_paths = np;
        if (!nm || !np)
                return fail(x, path, -ENOMEM, "out of memory");
        nm[n] = *m;
        memset(&nm[n + 1], 0, sizeof(nm[n + 1]));
        np[n] = what;
        np[n + 1] = NULL;
        memset(m, 0, sizeof(*m));
        sf->scene.n_meshes = n + 1;
        return 0;
}

struct vol_opts {
        struct volume_request q;
        struct vol_label *labels;
        uint32_t n_labels;
        uint32_t material;
        struct colortable ct;
        bool has_ct;
        char *path, *colors;
};

static int parse_vol_labels(struct ctx *x, struct json_object *o, const char *path, struct vol_opts *v)
{
        struct json_object *arr;
        char p[PATH_BUF], pe[PATH_BUF + 16];
        int r;

        if (!json_object_object_get_ex(o, "labels", &arr))
                return 0;
        join(p, sizeof(p), path, "labels");
        if (v->q.threshold_mode)
                return fail(x, p, -EINVAL, "not used with \"threshold\" (a scalar scan has one surface)");
        r = want_array(x, arr, p, VOLUME_MAX_LABELS);
        if (r < 0)
                return r;
        if (json_object_array_length(arr) == 0)
                return fail(x, p, -EINVAL, "empty: leave it out for every label of the volume");
        v->n_labels = (uint32_t)json_object_array_length(arr);
        v->labels = calloc(v->n_labels, sizeof(*v->labels));
        if (!v->labels)
                return fail(x, p, -ENOMEM, "out of memory");
        for (uint32_t i = 0; i < v->n_labels; i++) {
                pathf(pe, sizeof(pe), "%s[%u]", p, i);
                r = parse_vol_label(x, json_object_array_get_idx(arr, i), pe, v->has_ct ? &v->ct : NULL,
                                    &v->labels[i]);
                for (uint32_t j = 0; r == 0 && j < i; j++)
                        if (v->labels[j].label == v->labels[i].label)
                                r = fail(x, pe, -EINVAL, "label %lld already selected by %s[%u]",
                                         (long long)v->labels[i].label, p, j);
                if (r < 0)
                        return r;
        }
        return 0;
}

static int parse_vol_opts(struct ctx *x, struct json_object *o, const char *path, struct vol_opts *v)
{
        static const char *const keys[] = { "path", "labels", "threshold", "material", "colors",
                                            "smooth", "target_triangles", "space", NULL };
        char space[8] = "LPS", p[PATH_BUF];
        int r;

        v->q.smooth_iterations = 15;
        r = want_object(x, o, path);
        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r == 0)
                r = get_path(x, o, path, "path", &v->path);
        if (r == 0 && !v->path)
                return fail(x, path, -EINVAL, "path: missing (the volume file or DICOM folder)");
        if (r == 0 && json_object_object_get_ex(o, "threshold", NULL)) {
                v->q.threshold_mode = true;
                r = get_number(x, o, path, "threshold", -1e30, 1e30, false, &v->q.threshold);
        }
        if (r == 0)
                r = get_material_ref(x, o, path, &v->material);
        if (r == 0)
                r = get_path(x, o, path, "colors", &v->colors);
        if (r == 0 && v->colors) {
                struct core_error cerr = { 0 };

                join(p, sizeof(p), path, "colors");
                r = colortable_load(v->colors, &v->ct, &cerr);
                if (r < 0)
                        return fail(x, p, r, "%s", cerr.msg);
                v->has_ct = true;
        }
        if (r == 0)
                r = parse_vol_labels(x, o, path, v);
        if (r == 0)
                r = get_u32(x, o, path, "smooth", 0, VOLUME_MAX_SMOOTH_ITERATIONS, &v->q.smooth_iterations);
        if (r == 0)
                r = get_u32(x, o, path, "target_triangles", 0, MESH_MAX_TRIANGLES, &v->q.target_triangles);
        if (r == 0)
                r = get_string(x, o, path, "space", space, sizeof(space));
        if (r < 0)
                return r;
        join(p, sizeof(p), path, "space");
        if (strcmp(space, "LPS") != 0 && strcmp(space, "RAS") != 0)
                return fail(x, p, -EINVAL, "must be \"LPS\" or \"RAS\", got \"%s\"", space);
        v->q.ras = strcmp(space, "RAS") == 0;
        v->q.path = v->path;
        return 0;
}

/* The material of one extracted surface: the label's own, else one of its
 * colour (colour table, else the palette); a threshold surface takes the
 * volume's material. */
static int surface_material(struct ctx *x, const char *path, const struct vol_opts *v, int64_t label,
                            uint32_t *ret)
{
        const struct colortable_entry *e;

        if (v->q.threshold_mode) {
                *ret = v->material;
                return 0;
        }
        for (uint32_t i = 0; i < v->n_labels; i++)
                if (v->labels[i].label == label && v->labels[i].material >= 0) {
                        *ret = (uint32_t)v->labels[i].material;
                        return 0;
                }
        e = v->has_ct ? colortable_find(&v->ct, label) : NULL;
        if (e)
                return add_label_material(x, path, v->material, e->rgb, ret);
        return add_label_material(x, path, v->material,
                                  label_palette[(uint64_t)(label - 1) % (sizeof(label_palette) / sizeof(label_palette[0]))],
                                  ret);
}

static int add_surfaces(struct ctx *x, const char *path, uint32_t vi, struct vol_opts *v, struct volume_result *res)
{
        struct scene_file *sf = x->sf;
        int r = 0;

        for (uint32_t i = 0; r == 0 && i < res->n_surfaces; i++) {
                struct volume_surface *s = &res->surfaces[i];
                const struct colortable_entry *e = v->has_ct ? colortable_find(&v->ct, s->label) : NULL;
                char *what = NULL, p[PATH_BUF];
                uint32_t mat = 0;

                if (v->q.threshold_mode)
                        r = asprintf(&what, "%s (threshold %g)", v->path, v->q.threshold);
                else
                        r = asprintf(&what, "%s label %lld%s%s%s", v->path, (long long)s->label, e ? " (" : "",
                                     e ? e->name : "", e ? ")" : "");
                if (r < 0)
                        return fail(x, path, -ENOMEM, "out of memory");
                r = surface_material(x, path, v, s->label, &mat);
                if (r == 0) {
                        s->mesh.material = mat;
                        pathf(p, sizeof(p), "%s.path", path);
                        r = check_placed_mesh(x, &s->mesh, p, what);
                }
                if (r == 0)
                        r = append_mesh(x, path, &s->mesh, what);
                else
                        free(what);
                if (r == 0 && sf->volumes_n < SCENE_MAX_VOLUME_SURFACES) {
                        struct scene_volume_surface *o = &sf->volumes[sf->volumes_n++];

                        o->volume = vi;
                        o->label = s->label;
                        o->mesh = sf->scene.n_meshes - 1;
                        o->extracted_triangles = s->extracted_triangles;
                        o->seconds = res->seconds;
                        snprintf(o->name, sizeof(o->name), "%s", e ? e->name : "");
                }
        }
        return r;
}

static void vol_opts_free(struct vol_opts *v)
{
        free(v->labels);
        free(v->path);
        free(v->colors);
        if (v->has_ct)
                colortable_free(&v->ct);
}

static int parse_volume(struct ctx *x, struct json_object *o, const char *path, uint32_t vi)
{
        struct vol_opts v = { 0 };
        struct volume_result res = { 0 };
        struct core_error verr = { 0 };
        int64_t *labels = NULL;
        char p[PATH_BUF];
        int r;

        r = parse_vol_opts(x, o, path, &v);
        if (r == 0 && x->no_import) {
                /* scene_file_load_view(): the volume is checked, not read. */
                join(p, sizeof(p), path, "path");
                if (access(v.path, R_OK) < 0)
                        r = fail(x, p, -errno, "%s: %s", v.path, strerror(errno));
                vol_opts_free(&v);
                return r;
        }
        if (r == 0 && v.n_labels) {
                labels = calloc(v.n_labels, sizeof(*labels));
                if (!labels)
                        r = fail(x, path, -ENOMEM, "out of memory");
                for (uint32_t i = 0; labels && i < v.n_labels; i++)
                        labels[i] = v.labels[i].label;
                v.q.labels = labels;
                v.q.n_labels = v.n_labels;
        }
        if (r == 0) {
                join(p, sizeof(p), path, "path");
                mesh_cache_log_unvouched(); /* files the input log does not list */
                r = volume_extract(&v.q, &res, &verr);
                if (r < 0)
                        r = fail(x, p, r, "%s", verr.msg);
        }
        if (r == 0)
                r = add_surfaces(x, path, vi, &v, &res);
        volume_result_free(&res);
        free(labels);
        vol_opts_free(&v);
        return r;
}

static int parse_volumes(struct ctx *x, struct json_object *root)
{
        struct json_object *arr;
        int r;

        if (!json_object_object_get_ex(root, "volumes", &arr))
                return 0;
        r = want_array(x, arr, "volumes", SCENE_MAX_VOLUMES);
        if (r < 0)
                return r;
        x->sf->volumes = calloc(SCENE_MAX_VOLUME_SURFACES, sizeof(*x->sf->volumes));
        if (!x->sf->volumes)
                return fail(x, "volumes", -ENOMEM, "out of memory");
        for (size_t i = 0; i < json_object_array_length(arr); i++) {
                char p[PATH_BUF];

                pathf(p, sizeof(p), "volumes[%zu]", i);
                r = parse_volume(x, json_object_array_get_idx(arr, i), p, (uint32_t)i);
                if (r < 0)
                        return r;
        }
        return 0;
}

static int parse_spheres(struct ctx *x, struct json_object *root)
{
        static const char *const keys[] = { "center", "radius", "material", NULL };
        struct scene_file *sf = x->sf;
        struct json_object *arr;
        size_t n;
        int r;

        if (!json_object_object_get_ex(root, "spheres", &arr))
                return 0;
        r = want_array(x, arr, "spheres", SCENE_MAX_SPHERES);
        if (r < 0)
                return r;
        n = json_object_array_length(arr);
        sf->scene.spheres = calloc(n + 1, sizeof(*sf->scene.spheres));
        if (!sf->scene.spheres)
                return fail(x, "spheres", -ENOMEM, "out of memory");
        for (size_t i = 0; i < n; i++) {
                struct json_object *o = json_object_array_get_idx(arr, i);
                struct brdfc_sphere *s = &sf->scene.spheres[i];
                char p[PATH_BUF];

                pathf(p, sizeof(p), "spheres[%zu]", i);
                s->radius = 1.0;
                r = want_object(x, o, p);
                if (r == 0)
                        r = check_keys(x, o, p, keys);
                if (r == 0)
                        r = get_vec3(x, o, p, "center", false, -SCENE_MAX_COORD, s->center, NULL);
                if (r == 0)
                        r = get_number(x, o, p, "radius", 0.0, SCENE_MAX_COORD, true, &s->radius);
                if (r == 0) {
                        char why[160];

                        r = check_shared(x, lim_check_radius(s->radius, why, sizeof(why)), p, "radius", why);
                }
                if (r == 0)
                        r = get_material_ref(x, o, p, &s->material);
                if (r < 0)
                        return r;
                sf->scene.n_spheres = (uint32_t)i + 1;
        }
        return 0;
}

/* --- camera, lights, settings ------------------------------------------------- */

/* The keys of a camera object into c (the scene's "camera" or a view's). */
static int parse_camera_obj(struct ctx *x, struct json_object *o, const char *path, struct brdfc_camera *c,
                            bool *ret_has_eye, bool *ret_has_look_at)
{
        static const char *const keys[] = { "eye", "look_at", "up", "fov", "width", "height", NULL };
        int r;

        r = want_object(x, o, path);
        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r == 0)
                r = get_vec3(x, o, path, "eye", false, -SCENE_MAX_COORD, c->eye, ret_has_eye);
        if (r == 0)
                r = get_vec3(x, o, path, "look_at", false, -SCENE_MAX_COORD, c->look_at, ret_has_look_at);
        if (r == 0)
                r = get_vec3(x, o, path, "up", false, -SCENE_MAX_COORD, c->up, NULL);
        if (r == 0)
                r = get_number(x, o, path, "fov", 0.0, LIM_FOV_MAX_DEG, true, &c->fov_deg);
        if (r == 0) {
                char why[160];

                r = check_shared(x, lim_check_fov(c->fov_deg, why, sizeof(why)), path, "fov", why);
        }
        if (r == 0)
                r = get_u32(x, o, path, "width", 1, SCENE_MAX_SIZE, &c->width);
        if (r == 0)
                r = get_u32(x, o, path, "height", 1, SCENE_MAX_SIZE, &c->height);
        return r;
}

static int parse_camera(struct ctx *x, struct json_object *root)
{
        struct json_object *o;
        bool has_eye = false;
        int r;

        x->sf->camera_auto = true;
        if (!json_object_object_get_ex(root, "camera", &o))
                return 0;
        r = parse_camera_obj(x, o, "camera", &x->sf->view.camera, &has_eye, &x->has_look_at);
        if (r < 0)
                return r;
        x->sf->camera_auto = !has_eye;
        return 0;
}

/* After auto-framing (which places the eye): the daemon's look-at rules,
 * e.g. an eye straight above the target with the default up [0, 1, 0]. */
static int check_camera(struct ctx *x)
{
        const struct brdfc_camera *c = &x->sf->view.camera;
        const char *field = "";
        char p[PATH_BUF], why[160];
        int r = lim_check_camera(c->eye, c->look_at, c->up, &field, why, sizeof(why));

        if (r == 0)
                return 0;
        pathf(p, sizeof(p), "camera.%s", field);
        if (x->sf->camera_auto && strcmp(field, "up") == 0)
                return fail(x, p, r, "%s (the eye was placed by auto-framing: give camera.eye)", why);
        return fail(x, p, r, "%s", why);
}

/* --- views ------------------------------------------------------------------------ */

/* A view's name becomes part of output file names (brdfctl.md, "Several
 * frames"), so it is kept to characters every file system and shell takes
 * as they are. */
static int check_view_name(struct ctx *x, const char *name, const char *path)
{
        size_t n = strlen(name);

        if (n == 0)
                return fail(x, path, -EINVAL, "must not be empty");
        if (n > SCENE_VIEW_NAME_MAX)
                return fail(x, path, -EINVAL, "\"%s\" is longer than %u characters", name, SCENE_VIEW_NAME_MAX);
        if (strspn(name, "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-") != n ||
            name[0] == '.' || name[0] == '-')
                return fail(x, path, -EINVAL,
                            "\"%s\": only letters, digits, '.', '_' and '-' (not first), since it names output files",
                            name);
        return 0;
}

static int parse_view(struct ctx *x, struct json_object *o, const char *path, struct scene_view *v)
{
        static const char *const keys[] = { "name", "camera", "model", "clip", NULL };
        char p[PATH_BUF], name[256] = "", why[160];
        struct json_object *cam, *clip;
        const char *field = "";
        int r;

        r = want_object(x, o, path);
        if (r == 0)
                r = check_keys(x, o, path, keys);
        if (r < 0)
                return r;
        join(p, sizeof(p), path, "name");
        if (!json_object_object_get_ex(o, "name", NULL))
                return fail(x, p, -EINVAL, "required (each view needs a name: --view NAME picks it)");
        r = get_string(x, o, path, "name", name, sizeof(name));
        if (r == 0)
                r = check_view_name(x, name, p);
        if (r < 0)
                return r;
        memcpy(v->name, name, strlen(name) + 1);
        /* A view's camera starts from the scene's (as framed) and replaces
         * the keys it gives. */
        v->camera = x->sf->view.camera;
        join(p, sizeof(p), path, "camera");
        if (json_object_object_get_ex(o, "camera", &cam)) {
                r = parse_camera_obj(x, cam, p, &v->camera, NULL, NULL);
                if (r < 0)
                        return r;
        }
        r = lim_check_camera(v->camera.eye, v->camera.look_at, v->camera.up, &field, why, sizeof(why));
        if (r < 0) {
                char pf[PATH_BUF + 16];

                pathf(pf, sizeof(pf), "%s.%s", p, field);
                return fail(x, pf, r, "%s", why);
        }
        /* A view's clip replaces the scene's for that view ({} = none). */
        if (json_object_object_get_ex(o, "clip", &clip)) {
                join(p, sizeof(p), path, "clip");
                r = parse_clip_obj(x, clip, p, v->clip_planes, &v->n_clip_planes, &v->clip_box, &v->has_clip_box);
                if (r < 0)
                        return r;
                v->has_clip = true;
        }
        return get_string(x, o, path, "model", v->model, sizeof(v->model));
}

static int parse_views(struct ctx *x, struct json_object *root)
{
        struct scene_file *sf = x->sf;
        struct json_object *arr;
        size_t n;
        int r;

        if (!json_object_object_get_ex(root, "views", &arr))
                return 0;
        r = want_array(x, arr, "views", SCENE_MAX_VIEWS);
        if (r < 0)
                return r;
        n = json_object_array_length(arr);
        if (n == 0)
                return fail(x, "views", -EINVAL, "empty: leave the key out for the scene's camera alone");
        sf->views = calloc(n, sizeof(*sf->views));
        if (!sf->views)
                return fail(x, "views", -ENOMEM, "out of memory");
        for (size_t i = 0; i < n; i++) {
                char p[PATH_BUF];

                pathf(p, sizeof(p), "views[%zu]", i);
                r = parse_view(x, json_object_array_get_idx(arr, i), p, &sf->views[i]);
                if (r < 0)
                        return r;
                sf->n_views = (uint32_t)i + 1;
                for (size_t j = 0; j < i; j++)
                        if (strcmp(sf->views[j].name, sf->views[i].name) == 0) {
                                pathf(p, sizeof(p), "views[%zu].name", i);
                                return fail(x, p, -EINVAL, "\"%s\" already used by views[%zu]", sf->views[i].name,
                                            j);
                        }
        }
        return 0;
}

int scene_file_find_view(const struct scene_file *sf, const char *name)
{
        for (uint32_t i = 0; i < sf->n_views; i++)
                if (strcmp(sf->views[i].name, name) == 0)
                        return (int)i;
        return -ENOENT;
}

/* Keys per light type: a key the type does not use ("inner_deg" on a
 * point light) is a mistake, not something to ignore. */
static const char *const point_keys[] = { "type", "position", "intensity", "shadows", NULL };
static const char *const dir_keys[] = { "type", "direction", "intensity", "shadows", NULL };
static const char *const spot_keys[] = { "type",      "position",  "direction", "inner_deg",
                                         "outer_deg", "intensity", "shadows",   NULL };
static const char *const rect_keys[] = { "type", "corner", "u", "v", "radiance", "intensity", "shadows", NULL };
static const char *const env_keys[] = { "type", "radiance", "intensity", "shadows", NULL };

static const struct light_kind {
        const char *name;
        enum brdfc_light_type type;
        const char *const *keys;
} light_kinds[] = {
        { "point", BRDFC_LIGHT_POINT, point_keys },
        { "directional", BRDFC_LIGHT_DIRECTIONAL, dir_keys },
        { "spot", BRDFC_LIGHT_SPOT, spot_keys },
        { "rect", BRDFC_LIGHT_RECT, rect_keys },
        { "environment", BRDFC_LIGHT_ENVIRONMENT, env_keys },
};

static bool is_zero3(const double v[3])
{
        return v[0] == 0 && v[1] == 0 && v[2] == 0;
}

static int get_bool(struct ctx *x, struct json_object *obj, const char *path, const char *key,
                    bool *ret)
{
        struct json_object *o;
        char p[PATH_BUF];

        if (!json_object_object_get_ex(obj, key, &o))
                return 0;
        join(p, sizeof(p), path, key);
        if (!json_object_is_type(o, json_type_boolean))
                return fail(x, p, -EINVAL, "must be true or false, got %s", type_name(o));
        *ret = json_object_get_boolean(o);
        return 0;
}

/* A required vector; nonzero for directions and edges. */
static int need_vec3(struct ctx *x, struct json_object *o, const char *path, const char *key,
                     bool nonzero, const char *why, double out[3])
{
        bool has = false;
        char p[PATH_BUF];
        int r = get_vec3(x, o, path, key, false, -SCENE_MAX_COORD, out, &has);

        if (r < 0)
                return r;
        join(p, sizeof(p), path, key);
        if (!has)
                return fail(x, p, -EINVAL, "missing (%s)", why);
        if (nonzero && is_zero3(out))
                return fail(x, p, -EINVAL, "must not be the zero vector (%s)", why);
        return 0;
}

/* A light direction the daemon normalizes in float. */
static int need_direction(struct ctx *x, struct json_object *o, const char *path, const char *why,
                          double out[3])
{
        char msg[160];
        int r = need_vec3(x, o, path, "direction", true, why, out);

        if (r == 0)
                r = check_shared(x, lim_check_direction(out, msg, sizeof(msg)), path, "direction", msg);
        return r;
}

/* Rect and environment lights emit radiance: the key says so, "intensity"
 * is accepted as its synonym (one light, one brightness, so not both). */
static int get_brightness(struct ctx *x, struct json_object *o, const char *path, double out[3])
{
        bool radiance = json_object_object_get_ex(o, "radiance", NULL);
        char p[PATH_BUF];

        if (radiance && json_object_object_get_ex(o, "intensity", NULL)) {
                join(p, sizeof(p), path, "intensity");
                return fail(x, p, -EINVAL, "give either radiance or intensity, not both");
        }
        return get_color(x, o, path, radiance ? "radiance" : "intensity", out);
}

/* Cone half-angles: 0 <= inner <= outer < 90 (the render core's range; a
 * hemisphere or wider is not a spot). inner defaults to outer: a hard
 * edge. */
static int parse_spot(struct ctx *x, struct json_object *o, const char *path, struct brdfc_light *l)
{
        struct json_object *v;
        char p[PATH_BUF];
        int r;

        r = need_vec3(x, o, path, "position", false, "a spot light needs a position", l->position);
        if (r == 0)
                r = need_direction(x, o, path, "a spot light needs a direction", l->direction);
        join(p, sizeof(p), path, "outer_deg");
        if (r == 0 && !json_object_object_get_ex(o, "outer_deg", &v))
                return fail(x, p, -EINVAL, "missing (a spot light needs its cone half-angle)");
        if (r == 0)
                r = to_number(x, v, p, &l->spot_outer_deg);
        if (r < 0)
                return r;
        l->spot_inner_deg = l->spot_outer_deg;
        if (json_object_object_get_ex(o, "inner_deg", &v)) {
                char pi[PATH_BUF];

                join(pi, sizeof(pi), path, "inner_deg");
                r = to_number(x, v, pi, &l->spot_inner_deg);
                if (r < 0)
                        return r;
                if (!(l->spot_inner_deg >= 0 && l->spot_inner_deg < 90))
                        return fail(x, pi, -EINVAL, "must be in [0, 90), got %s", num(l->spot_inner_deg).s);
        }
        if (!(l->spot_outer_deg >= l->spot_inner_deg && l->spot_outer_deg < 90))
                return fail(x, p, -EINVAL, "must be in [inner_deg, 90), got %s (inner_deg %s)",
                            num(l->spot_outer_deg).s, num(l->spot_inner_deg).s);
        /* In float, as the daemon sees them: 89.99999999 is 90. */
        const char *field = "";
        char why[160];

        r = lim_check_spot(l->spot_inner_deg, l->spot_outer_deg, &field, why, sizeof(why));
        return check_shared(x, r, path, strcmp(field, "inner") == 0 ? "inner_deg" : "outer_deg", why);
}

/* One-sided: it emits towards u x v, so parallel edges (zero area) are
 * an error here rather than a black light. */
static int parse_rect(struct ctx *x, struct json_object *o, const char *path, struct brdfc_light *l)
{
        const char *field = "";
        char why[160];
        int r;

        r = need_vec3(x, o, path, "corner", false, "a rect light needs a corner", l->position);
        if (r == 0)
                r = need_vec3(x, o, path, "u", true, "an edge from the corner", l->rect_u);
        if (r == 0)
                r = need_vec3(x, o, path, "v", true, "an edge from the corner", l->rect_v);
        if (r < 0)
                return r;
        /* Parallel edges, or an area that is 0 in float (tiny edges). */
        r = lim_check_rect(l->rect_u, l->rect_v, &field, why, sizeof(why));
        return check_shared(x, r, path, field, why);
}

static bool key_in(const char *const *list, const char *key)
{
        for (size_t i = 0; list[i]; i++)
                if (strcmp(list[i], key) == 0)
                        return true;
        return false;
}

/* A key of another light type gets a clearer message than "unknown key":
 * "inner_deg" on a point light usually means the type is wrong. */
static int check_other_kinds(struct ctx *x, struct json_object *o, const char *path,
                             const struct light_kind *k)
{
        json_object_object_foreach(o, key, val) {
                char p[PATH_BUF];

                (void)val;
                if (key_in(k->keys, key))
                        continue;
                for (size_t i = 0; i < sizeof(light_kinds) / sizeof(light_kinds[0]); i++)
                        if (key_in(light_kinds[i].keys, key)) {
                                join(p, sizeof(p), path, key);
                                return fail(x, p, -EINVAL, "not used by type \"%s\"", k->name);
                        }
        }
        return 0;
}

static int parse_light(struct ctx *x, struct json_object *o, const char *path, struct brdfc_light *l)
{
        const struct light_kind *k = NULL;
        char type[32] = "point", p[PATH_BUF];
        bool shadows = true;
        int r;

        memset(l, 0, sizeof(*l));
        l->intensity[0] = l->intensity[1] = l->intensity[2] = 1.0;
        r = want_object(x, o, path);
        if (r == 0)
                r = get_string(x, o, path, "type", type, sizeof(type));
        if (r < 0)
                return r;
        for (size_t i = 0; i < sizeof(light_kinds) / sizeof(light_kinds[0]); i++)
                if (strcmp(type, light_kinds[i].name) == 0)
                        k = &light_kinds[i];
        join(p, sizeof(p), path, "type");
        if (!k)
                return fail(x, p, -EINVAL,
                            "unknown light type \"%s\" (use point, directional, spot, rect or environment)",
                            type);
        l->type = k->type;
        r = check_other_kinds(x, o, path, k);
        if (r == 0)
                r = check_keys(x, o, path, k->keys);
        if (r == 0)
                r = get_bool(x, o, path, "shadows", &shadows);
        if (r < 0)
                return r;
        l->no_shadows = !shadows;
        switch (k->type) {
        case BRDFC_LIGHT_POINT:
                r = need_vec3(x, o, path, "position", false, "a point light needs a position", l->position);
                break;
        case BRDFC_LIGHT_DIRECTIONAL:
                r = need_direction(x, o, path, "a directional light needs a direction", l->direction);
                break;
        case BRDFC_LIGHT_SPOT:
                r = parse_spot(x, o, path, l);
                break;
        case BRDFC_LIGHT_RECT:
                r = parse_rect(x, o, path, l);
                break;
        case BRDFC_LIGHT_ENVIRONMENT:
                break;
        }
        if (r < 0)
                return r;
        if (k->type == BRDFC_LIGHT_RECT || k->type == BRDFC_LIGHT_ENVIRONMENT)
                return get_brightness(x, o, path, l->intensity);
        return get_color(x, o, path, "intensity", l->intensity);
}

static int parse_lights(struct ctx *x, struct json_object *root)
{
        struct scene_file *sf = x->sf;
        struct json_object *arr;
        size_t n;
        int r;

        if (!json_object_object_get_ex(root, "lights", &arr))
                return 0;
        x->has_lights = true;
        r = want_array(x, arr, "lights", SCENE_MAX_LIGHTS);
        if (r < 0)
                return r;
        n = json_object_array_length(arr);
        sf->view.lights = calloc(n + 1, sizeof(*sf->view.lights));
        if (!sf->view.lights)
                return fail(x, "lights", -ENOMEM, "out of memory");
        for (size_t i = 0; i < n; i++) {
                char p[PATH_BUF];

                pathf(p, sizeof(p), "lights[%zu]", i);
                r = parse_light(x, json_object_array_get_idx(arr, i), p, &sf->view.lights[i]);
                if (r < 0)
                        return r;
                sf->view.n_lights = (uint32_t)i + 1;
        }
        return 0;
}

static int parse_integrator(struct ctx *x, struct json_object *root)
{
        static const char *const keys[] = { "name", "spp", "max_depth", "seed", NULL };
        struct brdfc_view *v = &x->sf->view;
        struct json_object *o;
        int r;

        if (!json_object_object_get_ex(root, "integrator", &o))
                return 0;
        r = want_object(x, o, "integrator");
        if (r == 0)
                r = check_keys(x, o, "integrator", keys);
        if (r == 0)
                r = get_string(x, o, "integrator", "name", v->integrator, sizeof(v->integrator));
        if (r == 0)
                r = get_u32(x, o, "integrator", "spp", 1, SCENE_MAX_SPP, &v->spp);
        if (r == 0)
                r = get_u32(x, o, "integrator", "max_depth", 0, SCENE_MAX_DEPTH_BOUNCES, &v->max_depth);
        if (r == 0)
                r = get_uint(x, o, "integrator", "seed", 0, UINT64_MAX >> 1, &v->seed);
        return r;
}

static int parse_shading(struct ctx *x, struct json_object *root)
{
        static const char *const keys[] = { "evaluator", "normalization", NULL };
        struct brdfc_view *v = &x->sf->view;
        struct json_object *o;
        int r;

        if (!json_object_object_get_ex(root, "shading", &o))
                return 0;
        r = want_object(x, o, "shading");
        if (r == 0)
                r = check_keys(x, o, "shading", keys);
        if (r == 0)
                r = get_string(x, o, "shading", "evaluator", v->evaluator, sizeof(v->evaluator));
        if (r == 0)
                r = get_string(x, o, "shading", "normalization", v->normalization, sizeof(v->normalization));
        return r;
}

static int parse_layers(struct ctx *x, struct json_object *o)
{
        struct brdfc_view *v = &x->sf->view;
        struct json_object *arr;
        int r;

        if (!json_object_object_get_ex(o, "layers", &arr))
                return 0;
        r = want_array(x, arr, "output.layers", BRDFC_MAX_LAYERS);
        for (size_t i = 0; r == 0 && i < json_object_array_length(arr); i++) {
                struct json_object *e = json_object_array_get_idx(arr, i);
                char p[PATH_BUF];

                pathf(p, sizeof(p), "output.layers[%zu]", i);
                if (!json_object_is_type(e, json_type_string) ||
                    strlen(json_object_get_string(e)) - 1 >= BRDFC_NAME_MAX - 1)
                        return fail(x, p, -EINVAL, "must be a layer name");
                snprintf(v->layers[i], sizeof(v->layers[i]), "%s", json_object_get_string(e));
        }
        return r;
}

static int parse_output(struct ctx *x, struct json_object *root)
{
        static const char *const keys[] = { "exr", "png", "layers", "format", "compression", NULL };
        struct brdfc_view *v = &x->sf->view;
        struct json_object *o;
        char format[16] = "half";
        int r;

        if (!json_object_object_get_ex(root, "output", &o))
                return 0;
        r = want_object(x, o, "output");
        if (r == 0)
                r = check_keys(x, o, "output", keys);
        if (r == 0)
                r = get_path(x, o, "output", "exr", &x->sf->out_exr);
        if (r == 0)
                r = get_path(x, o, "output", "png", &x->sf->out_png);
        if (r == 0)
                r = parse_layers(x, o);
        if (r == 0)
                r = get_string(x, o, "output", "format", format, sizeof(format));
        if (r == 0)
                r = get_string(x, o, "output", "compression", v->compression, sizeof(v->compression));
        if (r < 0)
                return r;
        if (strcmp(format, "half") != 0 && strcmp(format, "float") != 0)
                return fail(x, "output.format", -EINVAL, "must be \"half\" or \"float\", got \"%s\"", format);
        v->pixel_float = strcmp(format, "float") == 0;
        return 0;
}

/* --- defaults that depend on the geometry --------------------------------------- */

static void scene_bounds(const struct scene_file *sf, double lo[3], double hi[3])
{
        for (int k = 0; k < 3; k++)
                lo[k] = INFINITY, hi[k] = -INFINITY;
        for (uint32_t i = 0; i < sf->scene.n_meshes; i++) {
                double a[3], b[3];

                mesh_bounds(&sf->scene.meshes[i], a, b);
                for (int k = 0; k < 3; k++)
                        lo[k] = fmin(lo[k], a[k]), hi[k] = fmax(hi[k], b[k]);
        }
        for (uint32_t i = 0; i < sf->scene.n_spheres; i++) {
                const struct brdfc_sphere *s = &sf->scene.spheres[i];

                for (int k = 0; k < 3; k++)
                        lo[k] = fmin(lo[k], s->center[k] - s->radius),
                        hi[k] = fmax(hi[k], s->center[k] + s->radius);
        }
}

static void normalize3(double v[3])
{
        double l = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);

        if (l > 0)
                v[0] /= l, v[1] /= l, v[2] /= l;
}

static void cross3(const double a[3], const double b[3], double c[3])
{
        c[0] = a[1] * b[2] - a[2] * b[1];
        c[1] = a[2] * b[0] - a[0] * b[2];
        c[2] = a[0] * b[1] - a[1] * b[0];
}

/* Without an eye, the camera looks at the centre of the bounds from +z
 * (slightly above) at the distance where the bounding sphere fills the
 * smaller field of view with a 10% margin. */
static void frame_camera(struct ctx *x)
{
        struct brdfc_camera *c = &x->sf->view.camera;
        double lo[3], hi[3], ctr[3], rad = 0, dir[3] = { 0.0, 0.25, 1.0 };
        double aspect = (double)c->width / c->height;
        double half = 0.5 * c->fov_deg * M_PI / 180.0;

        scene_bounds(x->sf, lo, hi);
        for (int k = 0; k < 3; k++) {
                ctr[k] = 0.5 * (lo[k] + hi[k]);
                rad += 0.25 * (hi[k] - lo[k]) * (hi[k] - lo[k]);
        }
        rad = sqrt(rad);
        if (!(rad > 0))
                rad = 1.0;
        if (aspect < 1.0)
                half = atan(tan(half) * aspect);
        normalize3(dir);
        if (!x->has_look_at)
                memcpy(c->look_at, ctr, sizeof(ctr));
        double dist = 1.1 * rad / sin(half);
        for (int k = 0; k < 3; k++)
                c->eye[k] = c->look_at[k] + dist * dir[k];
}

/* Without lights: one directional light from above, behind the viewer's
 * left shoulder, with irradiance pi so that a white Lambert surface facing
 * it has radiance kd. Relative to the camera, so each view and orbit frame
 * gets its own (scene_file_frame). */
void scene_file_default_light(const struct brdfc_camera *cam, struct brdfc_light *l)
{
        double f[3], right[3], up[3];

        memset(l, 0, sizeof(*l));
        for (int k = 0; k < 3; k++)
                f[k] = cam->look_at[k] - cam->eye[k];
        normalize3(f);
        cross3(f, cam->up, right);
        normalize3(right);
        cross3(right, f, up);
        l->type = BRDFC_LIGHT_DIRECTIONAL;
        for (int k = 0; k < 3; k++) {
                l->direction[k] = f[k] - 0.7 * up[k] + 0.5 * right[k];
                l->intensity[k] = M_PI;
        }
        normalize3(l->direction);
}

static int default_light(struct ctx *x)
{
        struct brdfc_view *v = &x->sf->view;
        struct brdfc_light *l;

        l = calloc(1, sizeof(*l));
        if (!l)
                return fail(x, "lights", -ENOMEM, "out of memory");
        scene_file_default_light(&v->camera, l);
        v->lights = l;
        v->n_lights = 1;
        x->sf->light_auto = true;
        return 0;
}

/* "version": 1 (the original format) or 1.2 (views, #15/#16); both read
 * the same way: the number says which documentation a file was written
 * against. */
static int get_version(struct ctx *x, struct json_object *root)
{
        struct json_object *o;
        double d;
        int r;

        if (!json_object_object_get_ex(root, "version", &o))
                return 0;
        r = to_number(x, o, "version", &d);
        if (r < 0)
                return r;
        if (d != 1.0 && d != 1.2)
                return fail(x, "version", -EINVAL, "unknown format version %s (brdfctl reads 1 and 1.2)", num(d).s);
        return 0;
}

static int parse_root(struct ctx *x, struct json_object *root)
{
        static const char *const keys[] = { "version", "description", "materials", "meshes",
                                            "volumes", "spheres", "camera", "lights", "ambient", "integrator",
                                            "shading", "output", "time_budget_ms", "views", "clip", NULL };
        struct scene_file *sf = x->sf;
        int r;

        brdfc_view_defaults(&sf->view);
        r = want_object(x, root, "");
        if (r == 0)
                r = check_keys(x, root, "", keys);
        if (r == 0)
                r = get_version(x, root);
        if (r == 0)
                r = parse_materials(x, root);
        if (r == 0)
                r = parse_shading(x, root);
        if (r == 0)
                r = check_energy(x);
        if (r == 0)
                r = parse_clip(x, root);
        if (r == 0)
                r = parse_meshes(x, root);
        if (r == 0)
                r = parse_volumes(x, root);
        if (r == 0)
                r = parse_spheres(x, root);
        if (r == 0)
                r = parse_camera(x, root);
        if (r == 0)
                r = parse_lights(x, root);
        if (r == 0)
                r = get_color(x, root, "", "ambient", sf->view.ambient);
        if (r == 0)
                r = parse_integrator(x, root);
        if (r == 0)
                r = parse_output(x, root);
        if (r == 0)
                r = get_u32(x, root, "", "time_budget_ms", 0, UINT32_MAX, &sf->view.time_budget_ms);
        if (r < 0)
                return r;
        if (sf->scene.n_meshes == 0 && sf->scene.n_spheres == 0)
                return fail(x, "", -EINVAL, "no geometry: give at least one of meshes, volumes or spheres");
        /* Without the imported meshes there are no bounds to frame. */
        if (x->no_import && sf->camera_auto)
                return x->has_lights ? 0 : default_light(x);
        if (sf->camera_auto)
                frame_camera(x);
        r = check_camera(x);
        if (r == 0)
                r = parse_views(x, root);
        if (r < 0)
                return r;
        if (!x->has_lights)
                return default_light(x);
        return 0;
}

void text_line_col(const char *text, size_t len, size_t offset, unsigned *ret_line, unsigned *ret_col)
{
        unsigned line = 1, col = 1;

        for (size_t i = 0; i < offset && i < len; i++) {
                if (text[i] == '\n')
                        line++, col = 1;
                else
                        col++;
        }
        *ret_line = line;
        *ret_col = col;
}

/* Strict JSON (no trailing commas, no comments), nesting bounded, nothing
 * after the document. Syntax errors give file:line:column. */
static int parse_json(struct ctx *x, const char *text, size_t len, struct json_object **ret)
{
        struct json_tokener *tok = json_tokener_new_ex(SCENE_MAX_DEPTH);
        struct json_object *root;
        enum json_tokener_error je;
        unsigned line, col;
        size_t end;

        if (!tok)
                return fail(x, NULL, -ENOMEM, "out of memory");
        /* ALLOW_TRAILING_CHARS: we report data after the document ourselves,
         * with its position. */
        json_tokener_set_flags(tok, JSON_TOKENER_STRICT | JSON_TOKENER_ALLOW_TRAILING_CHARS);
        root = json_tokener_parse_ex(tok, text, (int)len);
        je = json_tokener_get_error(tok);
        end = json_tokener_get_parse_end(tok);
        json_tokener_free(tok);
        if (je == json_tokener_continue || (!root && je == json_tokener_success)) {
                text_line_col(text, len, len, &line, &col);
                return core_error_set(x->err, -EINVAL, "%s:%u:%u: unexpected end of file", x->file, line, col);
        }
        if (je != json_tokener_success) {
                text_line_col(text, len, end, &line, &col);
                return core_error_set(x->err, -EINVAL, "%s:%u:%u: %s", x->file, line, col,
                                      json_tokener_error_desc(je));
        }
        for (size_t i = end; i < len; i++)
                if (text[i] != ' ' && text[i] != '\n' && text[i] != '\t' && text[i] != '\r') {
                        json_object_put(root);
                        text_line_col(text, len, i, &line, &col);
                        return core_error_set(x->err, -EINVAL, "%s:%u:%u: data after the end of the JSON document",
                                              x->file, line, col);
                }
        /* What json-c lets through: duplicate keys, "32.", 2^64. */
        int r = json_strict_check(text, end, x->file, x->err);

        if (r < 0) {
                json_object_put(root);
                return r;
        }
        *ret = root;
        return 0;
}

static int parse_text(const char *text, size_t len, const char *name, const char *dir, bool no_import,
                      struct scene_file **ret, struct core_error *err)
{
        struct ctx x = { .file = name, .dir = dir, .err = err, .no_import = no_import };
        struct json_object *root = NULL;
        int r;

        if (len > SCENE_FILE_MAX_BYTES)
                return core_error_set(err, -EFBIG, "%s: %zu bytes, more than the limit of %u", name,
                                      len, SCENE_FILE_MAX_BYTES);
        if (memchr(text, '\0', len))
                return core_error_set(err, -EINVAL, "%s: contains a NUL byte: not a JSON text file", name);
        r = parse_json(&x, text, len, &root);
        if (r < 0)
                return r;
        x.sf = calloc(1, sizeof(*x.sf));
        if (!x.sf) {
                json_object_put(root);
                return core_error_set(err, -ENOMEM, "%s: out of memory", name);
        }
        x.sf->name = strdup(name);
        r = x.sf->name ? parse_root(&x, root) : -ENOMEM;
        imported_free(&x);
        json_object_put(root);
        if (r < 0) {
                scene_file_free(x.sf);
                return r;
        }
        *ret = x.sf;
        return 0;
}

/* A scene file may be a regular file or a pipe (`brdfctl render <(jq ...
 * scene.json)`, a FIFO): a pipe is read to its end, at most
 * SCENE_FILE_MAX_BYTES and for at most SCENE_PIPE_TIME_LIMIT_MS, so a FIFO
 * nobody writes to is an error, not a hang. Anything else (a directory, a
 * device, a socket) is refused before a byte is read. */
static int64_t mono_ms(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* Waits until fd is readable (or hung up); 0, -ETIMEDOUT, -ECANCELED. */
static int wait_readable(int fd, int64_t deadline)
{
        for (;;) {
                struct pollfd pfd = { .fd = fd, .events = POLLIN };
                int64_t left = deadline - mono_ms();
                int n;

                if (mesh_import_cancelled())
                        return -ECANCELED;
                if (left <= 0)
                        return -ETIMEDOUT;
                /* Short slices: a signal may be delivered to another thread
                 * (batch), so the cancel flag is polled too. */
                n = poll(&pfd, 1, left > 100 ? 100 : (int)left);
                if (n > 0)
                        return 0;
                if (n < 0 && errno != EINTR)
                        return -errno;
        }
}

static int read_pipe(int fd, const char *path, char **ret, size_t *ret_len, struct core_error *err)
{
        int64_t deadline = mono_ms() + SCENE_PIPE_TIME_LIMIT_MS;
        size_t cap = 0, got = 0;
        char *buf = NULL;
        int r;

        for (;;) {
                if (got == cap) {
                        size_t ncap = cap ? 2 * cap : 64 << 10;
                        char *nb;

                        if (ncap > SCENE_FILE_MAX_BYTES + 1)
                                ncap = SCENE_FILE_MAX_BYTES + 1;
                        nb = realloc(buf, ncap + 1);
                        if (!nb) {
                                free(buf);
                                return core_error_set(err, -ENOMEM, "%s: out of memory", path);
                        }
                        buf = nb;
                        cap = ncap;
                }
                r = wait_readable(fd, deadline);
                if (r < 0)
                        break;
                ssize_t n = read(fd, buf + got, cap - got);

                if (n < 0 && (errno == EINTR || errno == EAGAIN))
                        continue;
                if (n < 0) {
                        r = -errno;
                        break;
                }
                if (n == 0) {
                        buf[got] = '\0';
                        *ret = buf;
                        *ret_len = got;
                        return 0;
                }
                got += (size_t)n;
                if (got > SCENE_FILE_MAX_BYTES) {
                        free(buf);
                        return core_error_set(err, -EFBIG, "%s: pipe: more than the limit of %u bytes", path,
                                              SCENE_FILE_MAX_BYTES);
                }
        }
        free(buf);
        if (r == -ETIMEDOUT)
                return core_error_set(err, r,
                                      "%s: pipe: not at its end after %u s (%zu bytes read; is anything writing to it?)",
                                      path, SCENE_PIPE_TIME_LIMIT_MS / 1000, got);
        if (r == -ECANCELED)
                return core_error_set(err, r, "%s: interrupted while reading", path);
        return core_error_set(err, r, "%s: %s", path, strerror(-r));
}

static int read_regular(int fd, const struct stat *st, const char *path, char **ret, size_t *ret_len,
                        struct core_error *err)
{
        char *buf;
        size_t got = 0;

        if ((size_t)st->st_size > SCENE_FILE_MAX_BYTES)
                return core_error_set(err, -EFBIG, "%s: %lld bytes, more than the limit of %u", path,
                                      (long long)st->st_size, SCENE_FILE_MAX_BYTES);
        buf = malloc((size_t)st->st_size + 1);
        if (!buf)
                return core_error_set(err, -ENOMEM, "%s: out of memory", path);
        while (got < (size_t)st->st_size) {
                ssize_t n = read(fd, buf + got, (size_t)st->st_size - got);

                if (n < 0 && errno == EINTR)
                        continue;
                if (n < 0) {
                        int r = -errno;

                        free(buf);
                        return core_error_set(err, r, "%s: %s", path, strerror(-r));
                }
                if (n == 0)
                        break;
                got += (size_t)n;
        }
        buf[got] = '\0';
        *ret = buf;
        *ret_len = got;
        return 0;
}

static int read_file(const char *path, char **ret, size_t *ret_len, bool *ret_pipe, struct core_error *err)
{
        struct stat st;
        int fd, r;

        /* O_NONBLOCK: opening a FIFO without a writer must not block; the
         * read below waits, with a time limit. */
        fd = open(path, O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY);
        if (fd < 0)
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        if (fstat(fd, &st) < 0) {
                r = core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        } else if (S_ISREG(st.st_mode)) {
                *ret_pipe = false;
                r = read_regular(fd, &st, path, ret, ret_len, err);
        } else if (S_ISFIFO(st.st_mode)) {
                *ret_pipe = true;
                r = read_pipe(fd, path, ret, ret_len, err);
        } else {
                r = core_error_set(err, -EINVAL, "%s: not a regular file or a pipe (%s)", path,
                                   S_ISDIR(st.st_mode) ? "a directory" : S_ISCHR(st.st_mode) ? "a character device"
                                   : S_ISBLK(st.st_mode) ? "a block device" : S_ISSOCK(st.st_mode) ? "a socket"
                                   : "a special file");
        }
        close(fd);
        return r;
}

int scene_file_parse(const char *text, size_t len, const char *name, const char *dir,
                     struct scene_file **ret, struct core_error *err)
{
        return parse_text(text, len, name, dir, false, ret, err);
}

static int load(const char *path, bool no_import, struct scene_file **ret, struct core_error *err)
{
        char *text = NULL, *dir, *slash;
        size_t len = 0;
        int r;

        bool pipe = false;

        r = read_file(path, &text, &len, &pipe, err);
        if (r < 0)
                return r;
        /* Relative paths in a piped scene (<(jq ...) is /dev/fd/63) are
         * relative to the current directory, as for any command's input. */
        dir = strdup(pipe ? "" : path);
        if (!dir) {
                free(text);
                return core_error_set(err, -ENOMEM, "out of memory");
        }
        slash = strrchr(dir, '/');
        if (slash)
                slash[slash == dir ? 1 : 0] = '\0';
        else
                dir[0] = '\0';
        r = parse_text(text, len, path, dir, no_import, ret, err);
        if (r == 0 && !pipe) {
                struct sha256_ctx h;

                sha256_init(&h);
                sha256_update(&h, len, (const uint8_t *)text);
                sha256_digest(&h, sizeof((*ret)->text_sha256), (*ret)->text_sha256);
                (*ret)->text_hashed = true;
        }
        free(dir);
        free(text);
        return r;
}

int scene_file_load(const char *path, struct scene_file **ret, struct core_error *err)
{
        return load(path, false, ret, err);
}

int scene_file_load_view(const char *path, struct scene_file **ret, struct core_error *err)
{
        return load(path, true, ret, err);
}

static bool in_list(const char *name, const char list[][BRDFC_NAME_MAX], uint32_t n)
{
        for (uint32_t i = 0; i < n; i++)
                if (strcmp(list[i], name) == 0)
                        return true;
        return false;
}

static void list_str(char *buf, size_t size, const char list[][BRDFC_NAME_MAX], uint32_t n)
{
        size_t off = 0;

        buf[0] = '\0';
        for (uint32_t i = 0; i < n && off < size; i++)
                off += (size_t)snprintf(buf + off, size - off, "%s%s", i ? ", " : "", list[i]);
}

#define CHECK_NAME(path, value, list, n, what)                                                  \
        do {                                                                                    \
                if ((value)[0] && (n) > 0 && !in_list((value), (list), (n))) {                  \
                        char l_[160];                                                           \
                        list_str(l_, sizeof(l_), (list), (n));                                  \
                        return fail(&x, (path), -EINVAL, "unknown " what " \"%s\" (brdfd offers: %s)", \
                                    (value), l_);                                               \
                }                                                                               \
        } while (0)

/* The geometry against the daemon's configured limits, before the upload
 * is spent on it; the mesh that crosses a total is named. */
/* Where mesh i comes from in the file: meshes[j].path, or volumes[v].path
 * for a surface extracted from a volume (those follow the meshes). */
static void mesh_json_path(const struct scene_file *sf, uint32_t i, char *buf, size_t size)
{
        for (uint32_t k = 0; k < sf->volumes_n; k++)
                if (sf->volumes[k].mesh == i) {
                        pathf(buf, size, "volumes[%u].path", sf->volumes[k].volume);
                        return;
                }
        pathf(buf, size, "meshes[%u].path", i);
}

static int check_geometry_caps(struct ctx *x, const struct scene_file *sf, const struct brdfc_limits *l)
{
        uint64_t tris = 0, verts = 0;
        char p[PATH_BUF];

        if (l->max_meshes && sf->scene.n_meshes > l->max_meshes)
                return fail(x, "meshes", -E2BIG, "%u exceed brdfd's max_meshes = %u", sf->scene.n_meshes,
                            l->max_meshes);
        if (l->max_spheres && sf->scene.n_spheres > l->max_spheres)
                return fail(x, "spheres", -E2BIG, "%u exceed brdfd's max_spheres = %u", sf->scene.n_spheres,
                            l->max_spheres);
        for (uint32_t i = 0; i < sf->scene.n_meshes; i++) {
                const struct brdfc_mesh *m = &sf->scene.meshes[i];

                tris += m->n_triangles;
                verts += m->n_vertices;
                mesh_json_path(sf, i, p, sizeof(p));
                if (l->max_triangles && tris > l->max_triangles)
                        return fail(x, p, -E2BIG,
                                    "%s: %u triangles bring the scene to %llu, more than brdfd's max_triangles = %llu",
                                    sf->mesh_paths[i], m->n_triangles, (unsigned long long)tris,
                                    (unsigned long long)l->max_triangles);
                if (l->max_vertices && verts > l->max_vertices)
                        return fail(x, p, -E2BIG,
                                    "%s: %u vertices bring the scene to %llu, more than brdfd's max_vertices = %llu",
                                    sf->mesh_paths[i], m->n_vertices, (unsigned long long)verts,
                                    (unsigned long long)l->max_vertices);
        }
        return 0;
}

int scene_file_check_caps(const struct scene_file *sf, const struct brdfc_caps *caps,
                          struct core_error *err)
{
        struct ctx x = { .file = sf->name, .err = err };
        const struct brdfc_view *v = &sf->view;
        const struct brdfc_limits *l = &caps->limits;
        char p[PATH_BUF];

        for (uint32_t i = 0; i < v->n_materials; i++) {
                pathf(p, sizeof(p), "materials[%u].model", i);
                CHECK_NAME(p, v->materials[i].model, caps->models, caps->n_models, "model");
        }
        CHECK_NAME("shading.evaluator", v->evaluator, caps->evaluators, caps->n_evaluators, "evaluator");
        CHECK_NAME("shading.normalization", v->normalization, caps->normalizations,
                   caps->n_normalizations, "normalization");
        CHECK_NAME("integrator.name", v->integrator, caps->integrators, caps->n_integrators, "integrator");
        CHECK_NAME("output.compression", v->compression, caps->compressions, caps->n_compressions,
                   "compression");
        for (int i = 0; i < BRDFC_MAX_LAYERS && v->layers[i][0]; i++) {
                pathf(p, sizeof(p), "output.layers[%d]", i);
                CHECK_NAME(p, v->layers[i], caps->layers, caps->n_layers, "layer");
        }
        if (l->max_width && v->camera.width > l->max_width)
                return fail(&x, "camera.width", -E2BIG, "%u exceeds brdfd's max_width = %u",
                            v->camera.width, l->max_width);
        if (l->max_height && v->camera.height > l->max_height)
                return fail(&x, "camera.height", -E2BIG, "%u exceeds brdfd's max_height = %u",
                            v->camera.height, l->max_height);
        if (l->max_spp && v->spp > l->max_spp)
                return fail(&x, "integrator.spp", -E2BIG, "%u exceeds brdfd's max_spp = %u", v->spp,
                            l->max_spp);
        if (l->max_depth && v->max_depth > l->max_depth)
                return fail(&x, "integrator.max_depth", -E2BIG, "%u exceeds brdfd's max_depth = %u",
                            v->max_depth, l->max_depth);
        if (l->max_materials && v->n_materials > l->max_materials)
                return fail(&x, "materials", -E2BIG, "%u exceed brdfd's max_materials = %u",
                            v->n_materials, l->max_materials);
        if (l->max_lights && v->n_lights > l->max_lights)
                return fail(&x, "lights", -E2BIG, "%u exceed brdfd's max_lights = %u", v->n_lights,
                            l->max_lights);
        if ((v->n_clip_planes || v->clip_box) && l->max_clip_planes == 0)
                return fail(&x, "clip", -EPROTONOSUPPORT,
                            "this brdfd has no clipping (max_clip_planes = 0: protocol v1.2 or its configuration)");
        if (v->n_clip_planes > l->max_clip_planes)
                return fail(&x, "clip.planes", -E2BIG, "%u exceed brdfd's max_clip_planes = %u", v->n_clip_planes,
                            l->max_clip_planes);
        if (l->max_time_budget_ms && v->time_budget_ms > l->max_time_budget_ms)
                return fail(&x, "time_budget_ms", -E2BIG, "%u exceeds brdfd's max_time_budget_ms = %u",
                            v->time_budget_ms, l->max_time_budget_ms);
        for (uint32_t i = 0; i < sf->n_views; i++) {
                const struct brdfc_camera *c = &sf->views[i].camera;

                pathf(p, sizeof(p), "views[%u].model", i);
                if (sf->views[i].model[0])
                        CHECK_NAME(p, sf->views[i].model, caps->models, caps->n_models, "model");
                if (sf->views[i].n_clip_planes > l->max_clip_planes ||
                    (sf->views[i].has_clip_box && l->max_clip_planes == 0)) {
                        pathf(p, sizeof(p), "views[%u].clip", i);
                        if (l->max_clip_planes == 0)
                                return fail(&x, p, -EPROTONOSUPPORT,
                                            "this brdfd has no clipping (max_clip_planes = 0: protocol v1.2 or "
                                            "its configuration)");
                        pathf(p, sizeof(p), "views[%u].clip.planes", i);
                        return fail(&x, p, -E2BIG, "%u exceed brdfd's max_clip_planes = %u",
                                    sf->views[i].n_clip_planes, l->max_clip_planes);
                }
                pathf(p, sizeof(p), "views[%u].camera.width", i);
                if (l->max_width && c->width > l->max_width)
                        return fail(&x, p, -E2BIG, "%u exceeds brdfd's max_width = %u", c->width, l->max_width);
                pathf(p, sizeof(p), "views[%u].camera.height", i);
                if (l->max_height && c->height > l->max_height)
                        return fail(&x, p, -E2BIG, "%u exceeds brdfd's max_height = %u", c->height,
                                    l->max_height);
        }
        return check_geometry_caps(&x, sf, l);
}

void scene_file_free(struct scene_file *sf)
{
        if (!sf)
                return;
        for (uint32_t i = 0; sf->mesh_paths && sf->scene.meshes && i <= sf->scene.n_meshes; i++) {
                struct brdfc_mesh *m = &sf->scene.meshes[i];

                for (uint32_t k = 0; m->indices && k < sf->n_shared_indices; k++)
                        if (m->indices == sf->shared_indices[k])
                                m->indices = NULL;
                mesh_free(m);
                free(sf->mesh_paths[i]);
        }
        for (uint32_t k = 0; k < sf->n_shared_indices; k++)
                free(sf->shared_indices[k]);
        free(sf->shared_indices);
        for (uint32_t i = 0; sf->material_names && i < sf->view.n_materials; i++)
                free(sf->material_names[i]);
        free(sf->material_names);
        free(sf->mesh_paths);
        free(sf->volumes);
        free(sf->scene.meshes);
        free(sf->scene.spheres);
        free(sf->view.materials);
        free(sf->view.lights);
        free(sf->out_exr);
        free(sf->out_png);
        free(sf->views);
        free(sf->name);
        free(sf);
}
