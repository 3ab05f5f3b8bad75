#include "upload.h"

#include <errno.h>
#include <math.h>
#include <nettle/sha2.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "render.h"

int upload_error_set(struct upload_error *err, int code, const char *field, const char *fmt, ...)
{
        va_list ap;

        err->code = code;
        snprintf(err->field, sizeof(err->field), "%s", field);
        va_start(ap, fmt);
        vsnprintf(err->msg, sizeof(err->msg), fmt, ap);
        va_end(ap);
        return -EINVAL;
}

#define E_LIMIT BRDFD__V1__ERROR_CODE__ERROR_LIMIT
#define E_ARG BRDFD__V1__ERROR_CODE__ERROR_INVALID_ARGUMENT

void upload_free(struct upload *u)
{
        if (!u)
                return;
        if (u->account)
                *u->account -= u->bytes;
        for (uint32_t i = 0; i < u->n_meshes; i++) {
                free(u->meshes[i].positions);
                free(u->meshes[i].normals);
                free(u->meshes[i].colors);
                free(u->meshes[i].indices);
        }
        free(u->meshes);
        free(u->spheres);
        free(u);
}

/* The render core's bound on coordinates (announced in HelloReply as
 * max_abs_coordinate), checked here so the error names the limit. */
static double max_abs_coordinate(void)
{
        struct scene_limits l;

        scene_limits_default(&l);
        return l.max_abs_coordinate;
}

static int check_vec(const Brdfd__V1__Vec3 *v, double *out)
{
        if (!v) {
                out[0] = out[1] = out[2] = 0;
                return 0;
        }
        out[0] = v->x;
        out[1] = v->y;
        out[2] = v->z;
        return isfinite(v->x) && isfinite(v->y) && isfinite(v->z) ? 0 : -EINVAL;
}

int upload_begin(const Brdfd__V1__UploadSceneBegin *b, const struct brdfd_config *cfg,
                 struct upload **ret, struct upload_error *err)
{
        uint64_t tris = 0, verts = 0;
        struct upload *u;

        if (b->n_meshes > cfg->max_meshes)
                return upload_error_set(err, E_LIMIT, "max_meshes",
                            "upload_begin.meshes: %zu meshes exceed max_meshes = %u", b->n_meshes,
                            cfg->max_meshes);
        if (b->n_spheres > cfg->max_spheres)
                return upload_error_set(err, E_LIMIT, "max_spheres",
                            "upload_begin.spheres: %zu spheres exceed max_spheres = %u",
                            b->n_spheres, cfg->max_spheres);
        if (b->n_meshes == 0 && b->n_spheres == 0)
                return upload_error_set(err, E_ARG, "upload_begin.meshes",
                            "upload_begin: empty scene (no meshes, no spheres)");
        for (size_t i = 0; i < b->n_meshes; i++) {
                const Brdfd__V1__MeshHeader *m = b->meshes[i];

                if (m->vertex_count == 0 || m->triangle_count == 0)
                        return upload_error_set(err, E_ARG, "upload_begin.meshes.vertex_count",
                                    "upload_begin.meshes[%zu]: vertex_count and triangle_count must be > 0, got %u and %u",
                                    i, m->vertex_count, m->triangle_count);
                if (m->material >= cfg->max_materials)
                        return upload_error_set(err, E_LIMIT, "max_materials",
                                    "upload_begin.meshes[%zu].material: %u, max_materials = %u", i,
                                    m->material, cfg->max_materials);
                tris += m->triangle_count;
                verts += m->vertex_count;
        }
        if (tris > cfg->max_triangles)
                return upload_error_set(err, E_LIMIT, "max_triangles",
                            "upload_begin.meshes: %llu triangles exceed max_triangles = %llu",
                            (unsigned long long)tris, (unsigned long long)cfg->max_triangles);
        if (verts > cfg->max_vertices)
                return upload_error_set(err, E_LIMIT, "max_vertices",
                            "upload_begin.meshes: %llu vertices exceed max_vertices = %llu",
                            (unsigned long long)verts, (unsigned long long)cfg->max_vertices);
        if (b->expected_scene_id && b->expected_scene_id[0]) {
                uint8_t id[SCENE_ID_BYTES];

                if (cache_parse_id(b->expected_scene_id, id) < 0)
                        return upload_error_set(err, E_ARG, "upload_begin.expected_scene_id",
                                    "upload_begin.expected_scene_id: not 64 hex digits");
        }
        u = calloc(1, sizeof(*u));
        if (!u)
                return -ENOMEM;
        u->meshes = calloc(b->n_meshes ? b->n_meshes : 1, sizeof(*u->meshes));
        u->spheres = calloc(b->n_spheres ? b->n_spheres : 1, sizeof(*u->spheres));
        if (!u->meshes || !u->spheres) {
                upload_free(u);
                return -ENOMEM;
        }
        u->n_meshes = (uint32_t)b->n_meshes;
        u->bytes = b->n_meshes * sizeof(*u->meshes) + b->n_spheres * sizeof(*u->spheres);
        for (size_t i = 0; i < b->n_meshes; i++) {
                struct upload_mesh *m = &u->meshes[i];

                m->vertex_count = b->meshes[i]->vertex_count;
                m->triangle_count = b->meshes[i]->triangle_count;
                m->material = b->meshes[i]->material;
                m->has_normals = b->meshes[i]->has_normals;
                m->has_colors = b->meshes[i]->has_colors;
                if (check_vec(b->meshes[i]->origin, m->origin) < 0) {
                        upload_free(u);
                        return upload_error_set(err, E_ARG, "upload_begin.meshes.origin",
                                    "upload_begin.meshes[%zu].origin: not finite", i);
                }
                for (int k = 0; k < 3; k++) {
                        double o = m->origin[k];

                        if (fabs(o) > max_abs_coordinate()) {
                                upload_free(u);
                                return upload_error_set(err, E_LIMIT, "max_abs_coordinate",
                                            "upload_begin.meshes[%zu].origin.%c: |%g| exceeds max_abs_coordinate = %g",
                                            i, "xyz"[k], o, max_abs_coordinate());
                        }
                }
                m->has_origin = m->origin[0] != 0 || m->origin[1] != 0 || m->origin[2] != 0;
                if (!m->has_origin)
                        m->origin[0] = m->origin[1] = m->origin[2] = 0; /* -0 is 0: one canonical form */
        }
        for (size_t i = 0; i < b->n_spheres; i++) {
                const Brdfd__V1__Sphere *s = b->spheres[i];
                struct upload_sphere *d = &u->spheres[i];

                if (check_vec(s->center, d->c) < 0 || !isfinite(s->radius)) {
                        upload_free(u);
                        return upload_error_set(err, E_ARG, "upload_begin.spheres",
                                    "upload_begin.spheres[%zu]: center/radius not finite", i);
                }
                if (fabs(d->c[0]) > max_abs_coordinate() || fabs(d->c[1]) > max_abs_coordinate() ||
                    fabs(d->c[2]) > max_abs_coordinate() || s->radius > max_abs_coordinate()) {
                        upload_free(u);
                        return upload_error_set(err, E_LIMIT, "max_abs_coordinate",
                                    "upload_begin.spheres[%zu]: center/radius beyond max_abs_coordinate = %g",
                                    i, max_abs_coordinate());
                }
                if (!(s->radius > 0)) {
                        upload_free(u);
                        return upload_error_set(err, E_ARG, "upload_begin.spheres.radius",
                                    "upload_begin.spheres[%zu].radius: must be > 0, got %g", i,
                                    s->radius);
                }
                if (s->material >= cfg->max_materials) {
                        upload_free(u);
                        return upload_error_set(err, E_LIMIT, "max_materials",
                                    "upload_begin.spheres[%zu].material: %u, max_materials = %u", i,
                                    s->material, cfg->max_materials);
                }
                d->r = s->radius;
                d->material = s->material;
        }
        u->n_spheres = (uint32_t)b->n_spheres;
        if (b->expected_scene_id)
                snprintf(u->expected, sizeof(u->expected), "%s", b->expected_scene_id);
        *ret = u;
        return 0;
}

void upload_account(struct upload *u, uint64_t *total)
{
        u->account = total;
        *total += u->bytes;
}

/* The memory budgets: growing an array by `grow` bytes must keep this
 * upload within max_upload_mb and all uploads within upload_budget_mb. */
static int check_budget(const struct upload *u, uint64_t grow, const struct brdfd_config *cfg,
                        struct upload_error *err)
{
        uint64_t mine = cfg->max_upload_mb << 20, all = cfg->upload_budget_mb << 20;

        if (u->bytes + grow > mine)
                return upload_error_set(err, E_LIMIT, "max_upload_mb",
                            "upload_chunk: the upload's arrays would take %llu bytes, more than max_upload_mb = %llu MiB",
                            (unsigned long long)(u->bytes + grow),
                            (unsigned long long)cfg->max_upload_mb);
        if (u->account && *u->account + grow > all)
                return upload_error_set(err, E_LIMIT, "upload_budget_mb",
                            "upload_chunk: uploads in progress hold %llu bytes; %llu more exceed upload_budget_mb = %llu MiB (retry later)",
                            (unsigned long long)*u->account, (unsigned long long)grow,
                            (unsigned long long)cfg->upload_budget_mb);
        return 0;
}

/* Appends n elements of size sz to *arr (cap grows geometrically, never
 * beyond total), within the budgets. */
static int append(struct upload *u, void **arr, uint64_t *have, uint64_t *cap, uint64_t total,
                  const void *src, size_t n, size_t sz, const struct brdfd_config *cfg,
                  struct upload_error *err)
{
        if (*have + n > *cap) {
                uint64_t nc = *cap ? *cap : 1024;
                void *na;
                int r;

                while (nc < *have + n)
                        nc *= 2;
                if (nc > total)
                        nc = total;
                r = check_budget(u, (nc - *cap) * sz, cfg, err);
                if (r < 0)
                        return r;
                na = realloc(*arr, nc * sz);
                if (!na)
                        return -ENOMEM;
                u->bytes += (nc - *cap) * sz;
                if (u->account)
                        *u->account += (nc - *cap) * sz;
                *arr = na;
                *cap = nc;
        }
        memcpy((char *)*arr + *have * sz, src, n * sz);
        *have += n;
        return 0;
}

static const char *kind_name(int kind)
{
        switch (kind) {
        case BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS: return "positions";
        case BRDFD__V1__ARRAY_KIND__ARRAY_NORMALS: return "normals";
        case BRDFD__V1__ARRAY_KIND__ARRAY_INDICES: return "indices";
        case BRDFD__V1__ARRAY_KIND__ARRAY_COLORS: return "colors";
        }
        return "?";
}

int upload_chunk(struct upload *u, const Brdfd__V1__UploadSceneChunk *ch,
                 const struct brdfd_config *cfg, struct upload_error *err)
{
        struct upload_mesh *m;
        uint64_t *have, *cap, total;
        size_t n;
        void **arr;
        const void *src;
        size_t sz;

        if (ch->mesh >= u->n_meshes)
                return upload_error_set(err, E_ARG, "upload_chunk.mesh",
                            "upload_chunk.mesh: %u out of range (%u meshes)", ch->mesh, u->n_meshes);
        m = &u->meshes[ch->mesh];
        switch (ch->kind) {
        case BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS:
                arr = (void **)&m->positions, have = &m->n_pos, cap = &m->cap_pos;
                total = 3ull * m->vertex_count, n = ch->n_floats, src = ch->floats, sz = sizeof(float);
                break;
        case BRDFD__V1__ARRAY_KIND__ARRAY_NORMALS:
                if (!m->has_normals)
                        return upload_error_set(err, E_ARG, "upload_chunk.kind",
                                    "upload_chunk.kind: normals for mesh %u, which has has_normals = false",
                                    ch->mesh);
                arr = (void **)&m->normals, have = &m->n_nrm, cap = &m->cap_nrm;
                total = 3ull * m->vertex_count, n = ch->n_floats, src = ch->floats, sz = sizeof(float);
                break;
        case BRDFD__V1__ARRAY_KIND__ARRAY_COLORS:
                if (!m->has_colors)
                        return upload_error_set(err, E_ARG, "upload_chunk.kind",
                                    "upload_chunk.kind: colors for mesh %u, which has has_colors = false",
                                    ch->mesh);
                arr = (void **)&m->colors, have = &m->n_col, cap = &m->cap_col;
                total = 3ull * m->vertex_count, n = ch->n_floats, src = ch->floats, sz = sizeof(float);
                break;
        case BRDFD__V1__ARRAY_KIND__ARRAY_INDICES:
                arr = (void **)&m->indices, have = &m->n_idx, cap = &m->cap_idx;
                total = 3ull * m->triangle_count, n = ch->n_indices, src = ch->indices;
                sz = sizeof(uint32_t);
                break;
        default:
                return upload_error_set(err, E_ARG, "upload_chunk.kind", "upload_chunk.kind: unknown value %d",
                            (int)ch->kind);
        }
        if ((ch->kind == BRDFD__V1__ARRAY_KIND__ARRAY_INDICES ? ch->n_floats : ch->n_indices) > 0)
                return upload_error_set(err, E_ARG, "upload_chunk.kind",
                            "upload_chunk: %s chunk carries the wrong element type", kind_name(ch->kind));
        if (n > cfg->max_chunk_elements)
                return upload_error_set(err, E_LIMIT, "max_chunk_elements",
                            "upload_chunk: %zu elements exceed max_chunk_elements = %u", n,
                            cfg->max_chunk_elements);
        if (ch->offset != *have)
                return upload_error_set(err, E_ARG, "upload_chunk.offset",
                            "upload_chunk.offset: meshes[%u].%s expected %llu, got %llu", ch->mesh,
                            kind_name(ch->kind), (unsigned long long)*have,
                            (unsigned long long)ch->offset);
        if (*have + n > total)
                return upload_error_set(err, E_ARG, "upload_chunk",
                            "upload_chunk: meshes[%u].%s overflows: %llu + %zu > %llu elements",
                            ch->mesh, kind_name(ch->kind), (unsigned long long)*have, n,
                            (unsigned long long)total);
        if (n == 0)
                return 0;
        return append(u, arr, have, cap, total, src, n, sz, cfg, err);
}

static int check_finite(const float *a, uint64_t n, uint64_t *ret_bad)
{
        for (uint64_t i = 0; i < n; i++)
                if (!isfinite(a[i])) {
                        *ret_bad = i;
                        return -EINVAL;
                }
        return 0;
}

/* Vertices at origin + position (x y z per vertex), in double. */
static int check_within(const float *a, uint64_t n, const double origin[3], double max_abs, uint64_t *ret_bad)
{
        for (uint64_t i = 0; i < n; i++)
                if (fabs(origin[i % 3] + (double)a[i]) > max_abs) {
                        *ret_bad = i;
                        return -E2BIG;
                }
        return 0;
}

/* Colours: each value in [0, 1] (NaN fails the test). */
static int check_unit(const float *a, uint64_t n, uint64_t *ret_bad)
{
        for (uint64_t i = 0; i < n; i++)
                if (!(a[i] >= 0.0f && a[i] <= 1.0f)) {
                        *ret_bad = i;
                        return -EINVAL;
                }
        return 0;
}

static void hash_u32(struct sha256_ctx *h, uint32_t v)
{
        uint8_t b[4] = { (uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24) };

        sha256_update(h, 4, b);
}

static void hash_f64(struct sha256_ctx *h, double d)
{
        uint64_t v;
        uint8_t b[8];

        memcpy(&v, &d, 8);
        for (int i = 0; i < 8; i++)
                b[i] = (uint8_t)(v >> (8 * i));
        sha256_update(h, 8, b);
}

/* Arrays of floats/uint32 hashed as little-endian bytes: on a
 * little-endian host the memory image is the canonical form. */
static void hash_array(struct sha256_ctx *h, const void *a, uint64_t n)
{
#if __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
        sha256_update(h, n * 4, a);
#else
        const uint32_t *w = a;

        for (uint64_t i = 0; i < n; i++)
                hash_u32(h, w[i]);
#endif
}

/* The word after a mesh's counts in the canonical form: has_normals in
 * bit 0 (what v1.0 hashed as a bool, so scenes without colours keep their
 * ids), has_colors in bit 1 (v1.2) and, in bit 2 (v1.3), an origin whose
 * x y z follow as doubles after the material: a mesh without colours or
 * origin hashes as before. */
static uint32_t mesh_flags(const struct upload_mesh *m)
{
        return (m->has_normals ? 1u : 0u) | (m->has_colors ? 2u : 0u) | (m->has_origin ? 4u : 0u);
}

static void hash_mesh_header(struct sha256_ctx *h, const struct upload_mesh *m)
{
        hash_u32(h, m->vertex_count);
        hash_u32(h, m->triangle_count);
        hash_u32(h, mesh_flags(m));
        hash_u32(h, m->material);
        if (m->has_origin)
                for (int k = 0; k < 3; k++)
                        hash_f64(h, m->origin[k]);
}

static void upload_hash(struct upload *u)
{
        static const char tag[] = "brdfd-scene-v1";
        struct sha256_ctx h;

        sha256_init(&h);
        sha256_update(&h, sizeof(tag), (const uint8_t *)tag); /* with its NUL */
        hash_u32(&h, u->n_meshes);
        hash_u32(&h, u->n_spheres);
        for (uint32_t i = 0; i < u->n_meshes; i++) {
                const struct upload_mesh *m = &u->meshes[i];

                hash_mesh_header(&h, m);
                hash_array(&h, m->positions, m->n_pos);
                if (m->has_normals)
                        hash_array(&h, m->normals, m->n_nrm);
                if (m->has_colors)
                        hash_array(&h, m->colors, m->n_col);
                hash_array(&h, m->indices, m->n_idx);
        }
        for (uint32_t i = 0; i < u->n_spheres; i++) {
                for (int k = 0; k < 3; k++)
                        hash_f64(&h, u->spheres[i].c[k]);
                hash_f64(&h, u->spheres[i].r);
                hash_u32(&h, u->spheres[i].material);
        }
        sha256_digest(&h, SHA256_DIGEST_SIZE, u->id);
}

void upload_header_digest(const struct upload *u, uint8_t ret[SCENE_ID_BYTES])
{
        static const char tag[] = "brdfd-header-v1";
        struct sha256_ctx h;

        sha256_init(&h);
        sha256_update(&h, sizeof(tag), (const uint8_t *)tag);
        hash_u32(&h, u->n_meshes);
        hash_u32(&h, u->n_spheres);
        for (uint32_t i = 0; i < u->n_meshes; i++)
                hash_mesh_header(&h, &u->meshes[i]);
        for (uint32_t i = 0; i < u->n_spheres; i++) {
                for (int k = 0; k < 3; k++)
                        hash_f64(&h, u->spheres[i].c[k]);
                hash_f64(&h, u->spheres[i].r);
                hash_u32(&h, u->spheres[i].material);
        }
        sha256_digest(&h, SHA256_DIGEST_SIZE, ret);
}

int upload_finish(struct upload *u, struct upload_error *err)
{
        for (uint32_t i = 0; i < u->n_meshes; i++) {
                const struct upload_mesh *m = &u->meshes[i];
                uint64_t bad;

                if (m->n_pos != 3ull * m->vertex_count)
                        return upload_error_set(err, E_ARG, "upload_end",
                                    "upload_end: meshes[%u].positions incomplete: %llu of %llu floats",
                                    i, (unsigned long long)m->n_pos, 3ull * m->vertex_count);
                if (m->has_normals && m->n_nrm != 3ull * m->vertex_count)
                        return upload_error_set(err, E_ARG, "upload_end",
                                    "upload_end: meshes[%u].normals incomplete: %llu of %llu floats",
                                    i, (unsigned long long)m->n_nrm, 3ull * m->vertex_count);
                if (m->has_colors && m->n_col != 3ull * m->vertex_count)
                        return upload_error_set(err, E_ARG, "upload_end",
                                    "upload_end: meshes[%u].colors incomplete: %llu of %llu floats",
                                    i, (unsigned long long)m->n_col, 3ull * m->vertex_count);
                if (m->n_idx != 3ull * m->triangle_count)
                        return upload_error_set(err, E_ARG, "upload_end",
                                    "upload_end: meshes[%u].indices incomplete: %llu of %llu",
                                    i, (unsigned long long)m->n_idx, 3ull * m->triangle_count);
                if (check_finite(m->positions, m->n_pos, &bad) < 0)
                        return upload_error_set(err, E_ARG, "meshes.positions",
                                    "meshes[%u].positions[%llu]: not finite", i,
                                    (unsigned long long)bad);
                if (check_within(m->positions, m->n_pos, m->origin, max_abs_coordinate(), &bad) < 0)
                        return upload_error_set(err, E_LIMIT, "max_abs_coordinate",
                                    "meshes[%u].positions[%llu]: |%g| exceeds max_abs_coordinate = %g",
                                    i, (unsigned long long)bad, m->origin[bad % 3] + (double)m->positions[bad],
                                    max_abs_coordinate());
                if (m->has_normals && check_finite(m->normals, m->n_nrm, &bad) < 0)
                        return upload_error_set(err, E_ARG, "meshes.normals",
                                    "meshes[%u].normals[%llu]: not finite", i, (unsigned long long)bad);
                if (m->has_colors && check_unit(m->colors, m->n_col, &bad) < 0)
                        return upload_error_set(err, E_ARG, "meshes.colors",
                                    "meshes[%u].colors[%llu]: %g is not in [0, 1]", i,
                                    (unsigned long long)bad, (double)m->colors[bad]);
                for (uint64_t k = 0; k < m->n_idx; k++)
                        if (m->indices[k] >= m->vertex_count)
                                return upload_error_set(err, E_ARG, "meshes.indices",
                                            "meshes[%u].indices[%llu]: %u out of range (vertex_count %u)",
                                            i, (unsigned long long)k, m->indices[k], m->vertex_count);
        }
        upload_hash(u);
        return 0;
}

int spheres_group(const struct upload_sphere *sp, uint32_t n, const double origin[3],
                  struct scene_spheres_desc **ret_sets, uint32_t *ret_n_sets, float **ret_floats)
{
        struct scene_spheres_desc *sets;
        uint32_t n_sets = 0, pos = 0;
        float *fl;

        sets = calloc(n ? n : 1, sizeof(*sets));
        fl = malloc((n ? n : 1) * 4 * sizeof(float));
        if (!sets || !fl) {
                free(sets);
                free(fl);
                return -ENOMEM;
        }
        /* One set per material, in order of first appearance; quadratic in
         * the number of distinct materials (<= max_materials). */
        for (uint32_t i = 0; i < n; i++) {
                bool seen = false;

                for (uint32_t s = 0; s < n_sets; s++)
                        seen |= sets[s].material == sp[i].material;
                if (seen)
                        continue;
                sets[n_sets].material = sp[i].material;
                sets[n_sets].spheres = fl + 4 * pos;
                for (uint32_t k = i; k < n; k++)
                        if (sp[k].material == sp[i].material) {
                                fl[4 * pos] = (float)(sp[k].c[0] - origin[0]);
                                fl[4 * pos + 1] = (float)(sp[k].c[1] - origin[1]);
                                fl[4 * pos + 2] = (float)(sp[k].c[2] - origin[2]);
                                fl[4 * pos + 3] = (float)sp[k].r;
                                pos++;
                                sets[n_sets].count++;
                        }
                n_sets++;
        }
        *ret_sets = sets;
        *ret_n_sets = n_sets;
        *ret_floats = fl;
        return 0;
}

void upload_scene_origin(const struct upload *u, double ret[3])
{
        double lo[3] = { INFINITY, INFINITY, INFINITY }, hi[3] = { -INFINITY, -INFINITY, -INFINITY };

        for (uint32_t i = 0; i < u->n_meshes; i++) {
                const struct upload_mesh *m = &u->meshes[i];

                for (uint64_t j = 0; j < m->n_pos; j++) {
                        double v = m->origin[j % 3] + (double)m->positions[j];

                        lo[j % 3] = fmin(lo[j % 3], v);
                        hi[j % 3] = fmax(hi[j % 3], v);
                }
        }
        for (uint32_t i = 0; i < u->n_spheres; i++)
                for (int k = 0; k < 3; k++) {
                        lo[k] = fmin(lo[k], u->spheres[i].c[k] - u->spheres[i].r);
                        hi[k] = fmax(hi[k], u->spheres[i].c[k] + u->spheres[i].r);
                }
        for (int k = 0; k < 3; k++)
                ret[k] = lo[k] <= hi[k] ? 0.5 * lo[k] + 0.5 * hi[k] : 0.0;
}

int upload_scene_desc(const struct upload *u, const double origin[3], struct scene_desc *desc,
                      struct scene_mesh_desc **ret_meshes, struct scene_spheres_desc **ret_sets,
                      float **ret_floats, float **ret_positions)
{
        struct scene_mesh_desc *md = calloc(u->n_meshes ? u->n_meshes : 1, sizeof(*md));
        uint64_t n_pos = 0;
        float *pos;
        int r;

        for (uint32_t i = 0; i < u->n_meshes; i++)
                n_pos += u->meshes[i].n_pos;
        pos = malloc((n_pos ? n_pos : 1) * sizeof(float));
        if (!md || !pos) {
                free(md);
                free(pos);
                return -ENOMEM;
        }
        n_pos = 0;
        for (uint32_t i = 0; i < u->n_meshes; i++) {
                const struct upload_mesh *m = &u->meshes[i];
                double d[3];

                /* origin + position - scene origin: the mesh's offset first
                 * (both doubles), then the float, so the float is relative
                 * to the scene's centre. */
                for (int k = 0; k < 3; k++)
                        d[k] = m->origin[k] - origin[k];
                for (uint64_t j = 0; j < m->n_pos; j++)
                        pos[n_pos + j] = (float)(d[j % 3] + (double)m->positions[j]);
                md[i].positions = pos + n_pos;
                n_pos += m->n_pos;
                md[i].normals = u->meshes[i].has_normals ? u->meshes[i].normals : NULL;
                md[i].colors = u->meshes[i].has_colors ? u->meshes[i].colors : NULL;
                md[i].indices = u->meshes[i].indices;
                md[i].vertex_count = u->meshes[i].vertex_count;
                md[i].triangle_count = u->meshes[i].triangle_count;
                md[i].material = u->meshes[i].material;
        }
        memset(desc, 0, sizeof(*desc));
        r = spheres_group(u->spheres, u->n_spheres, origin, ret_sets, &desc->sphere_set_count, ret_floats);
        if (r < 0) {
                free(md);
                free(pos);
                return r;
        }
        *ret_positions = pos;
        desc->meshes = md;
        desc->mesh_count = u->n_meshes;
        desc->sphere_sets = *ret_sets;
        desc->quality = SCENE_BUILD_MEDIUM;
        for (int k = 0; k < 3; k++)
                desc->origin[k] = origin[k];
        *ret_meshes = md;
        return 0;
}

void upload_scene_limits(const struct brdfd_config *cfg, struct scene_limits *lim)
{
        scene_limits_default(lim);
        lim->max_meshes = cfg->max_meshes;
        lim->max_triangles = cfg->max_triangles;
        lim->max_vertices = cfg->max_vertices;
        lim->max_spheres = cfg->max_spheres;
        lim->max_sphere_sets = cfg->max_materials;
        lim->max_material_slot = cfg->max_materials - 1;
        lim->max_memory_bytes = cfg->cache_budget_mb << 20;
}
