#include "mesh.h"

#include <errno.h>
#include <pthread.h>
#include <stdbool.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <stdio.h>
#include <sys/stat.h>

#include <assimp/cimport.h>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

/* The formats we promise (docs/scene-format.md). assimp reads many more, but
 * each extra importer is code we would ship untested. */
static const char *const mesh_exts[] = { ".stl", ".obj", ".ply", ".off", ".gltf", ".glb" };

static pthread_mutex_t import_lock = PTHREAD_MUTEX_INITIALIZER;

static const char *base_name(const char *path)
{
        const char *s = strrchr(path, '/');

        return s ? s + 1 : path;
}

static int check_extension(const char *path, struct core_error *err)
{
        const char *dot = strrchr(base_name(path), '.');

        for (size_t i = 0; dot && i < sizeof(mesh_exts) / sizeof(mesh_exts[0]); i++)
                if (strcasecmp(dot, mesh_exts[i]) == 0)
                        return 0;
        return core_error_set(err, -EINVAL,
                              "%s: unsupported mesh format (use .stl, .obj, .ply, .off, .gltf or .glb)",
                              base_name(path));
}

static int check_file(const char *path, struct core_error *err)
{
        struct stat st;

        if (stat(path, &st) < 0)
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        if (!S_ISREG(st.st_mode))
                return core_error_set(err, -EINVAL, "%s: not a regular file", path);
        if (st.st_size == 0)
                return core_error_set(err, -EINVAL, "%s: empty file", path);
        if ((unsigned long long)st.st_size > MESH_FILE_MAX_BYTES)
                return core_error_set(err, -EFBIG, "%s: %lld bytes, more than the limit of %llu",
                                      path, (long long)st.st_size, MESH_FILE_MAX_BYTES);
        return check_extension(path, err);
}

/* Counts what the flattened mesh will hold and rejects what we cannot send:
 * points and lines (a triangulated scene has only triangles left otherwise),
 * too many vertices. */
static int count_scene(const struct aiScene *s, const char *name, uint32_t *ret_nv,
                       uint32_t *ret_nt, struct core_error *err)
{
        uint64_t nv = 0, nt = 0;

        for (unsigned i = 0; i < s->mNumMeshes; i++) {
                const struct aiMesh *m = s->mMeshes[i];

                for (unsigned f = 0; f < m->mNumFaces; f++)
                        if (m->mFaces[f].mNumIndices != 3)
                                return core_error_set(err, -EINVAL,
                                                      "%s: mesh %u face %u: %u vertices, only triangles (and polygons) are supported",
                                                      name, i, f, m->mFaces[f].mNumIndices);
                nv += m->mNumVertices;
                nt += m->mNumFaces;
        }
        if (nv == 0 || nt == 0)
                return core_error_set(err, -EINVAL, "%s: no triangles", name);
        if (nv > MESH_MAX_VERTICES)
                return core_error_set(err, -E2BIG, "%s: %llu vertices, more than the limit of %u",
                                      name, (unsigned long long)nv, MESH_MAX_VERTICES);
        if (nt > MESH_MAX_TRIANGLES)
                return core_error_set(err, -E2BIG, "%s: %llu triangles, more than the limit of %u",
                                      name, (unsigned long long)nt, MESH_MAX_TRIANGLES);
        *ret_nv = (uint32_t)nv;
        *ret_nt = (uint32_t)nt;
        return 0;
}

static int mesh_alloc(struct brdfc_mesh *m, uint32_t nv, uint32_t nt)
{
        memset(m, 0, sizeof(*m));
        m->positions = malloc(sizeof(float) * 3 * nv);
        m->normals = malloc(sizeof(float) * 3 * nv);
        m->indices = malloc(sizeof(uint32_t) * 3 * nt);
        if (!m->positions || !m->normals || !m->indices) {
                mesh_free(m);
                return -ENOMEM;
        }
        m->n_vertices = nv;
        m->n_triangles = nt;
        return 0;
}

/* Copies assimp's meshes into one array mesh. A mesh without normals (only
 * possible if GenSmoothNormals could not run) gets zero normals, which
 * mesh_import then replaces with smooth ones. */
static bool flatten(const struct aiScene *s, struct brdfc_mesh *out)
{
        uint32_t v0 = 0, t0 = 0;
        bool all_normals = true;

        for (unsigned i = 0; i < s->mNumMeshes; i++) {
                const struct aiMesh *m = s->mMeshes[i];

                for (unsigned v = 0; v < m->mNumVertices; v++) {
                        float *p = out->positions + 3 * (size_t)(v0 + v);
                        float *n = out->normals + 3 * (size_t)(v0 + v);

                        p[0] = m->mVertices[v].x;
                        p[1] = m->mVertices[v].y;
                        p[2] = m->mVertices[v].z;
                        if (m->mNormals) {
                                n[0] = m->mNormals[v].x;
                                n[1] = m->mNormals[v].y;
                                n[2] = m->mNormals[v].z;
                        } else {
                                n[0] = n[1] = n[2] = 0.0f;
                        }
                }
                if (!m->mNormals)
                        all_normals = false;
                for (unsigned f = 0; f < m->mNumFaces; f++)
                        for (unsigned k = 0; k < 3; k++)
                                out->indices[3 * (size_t)(t0 + f) + k] = v0 + m->mFaces[f].mIndices[k];
                v0 += m->mNumVertices;
                t0 += m->mNumFaces;
        }
        return all_normals;
}

/* True when some normal is not a usable direction (zero, as some STL
 * exporters write, or not finite). */
static bool normals_degenerate(const struct brdfc_mesh *m)
{
        for (size_t v = 0; v < m->n_vertices; v++) {
                const float *n = m->normals + 3 * v;
                double len2 = (double)n[0] * n[0] + (double)n[1] * n[1] + (double)n[2] * n[2];

                if (!(len2 > 1e-12) || !isfinite(len2))
                        return true;
        }
        return false;
}

/* Positions come first: a NaN position is a broken file, reported before
 * anything tries to compute normals from it. */
static int check_positions(const struct brdfc_mesh *m, const char *what, struct core_error *err)
{
        for (size_t v = 0; v < m->n_vertices; v++)
                for (int k = 0; k < 3; k++)
                        if (!isfinite(m->positions[3 * v + k]))
                                return core_error_set(err, -EINVAL, "%s: vertex %zu: position is %s",
                                                      what, v, isnan(m->positions[3 * v + k]) ? "NaN" : "infinite");
        return 0;
}

/* assimp repairs some broken input silently: JoinIdenticalVertices merges
 * a NaN vertex into a finite one (NaN compares false), and its OFF reader
 * clamps face indices. So positions are checked on the raw import, before
 * any post-processing, and OFF indices before assimp sees them. */
static int check_raw(const struct aiScene *s, const char *name, struct core_error *err)
{
        for (unsigned i = 0; i < s->mNumMeshes; i++) {
                const struct aiMesh *m = s->mMeshes[i];

                for (unsigned v = 0; v < m->mNumVertices; v++) {
                        const float p[3] = { m->mVertices[v].x, m->mVertices[v].y, m->mVertices[v].z };

                        for (int k = 0; k < 3; k++)
                                if (!isfinite(p[k]))
                                        return core_error_set(err, -EINVAL, "%s: mesh %u vertex %u: position is %s",
                                                              name, i, v, isnan(p[k]) ? "NaN" : "infinite");
                }
                for (unsigned f = 0; f < m->mNumFaces; f++)
                        for (unsigned k = 0; k < m->mFaces[f].mNumIndices; k++)
                                if (m->mFaces[f].mIndices[k] >= m->mNumVertices)
                                        return core_error_set(err, -EINVAL,
                                                              "%s: mesh %u face %u: index %u out of range (%u vertices)",
                                                              name, i, f, m->mFaces[f].mIndices[k], m->mNumVertices);
        }
        return 0;
}

/* Next line of f that is not blank or a comment; NULL at the end. */
static char *off_line(FILE *f, char *buf, int size)
{
        while (fgets(buf, size, f)) {
                char *p = buf + strspn(buf, " \t\r\n");

                if (*p && *p != '#')
                        return p;
        }
        return NULL;
}

/* OFF: header, "V F E", V vertex lines, F face lines "k i1 .. ik". */
static int off_check_indices(const char *path, const char *name, struct core_error *err)
{
        char buf[4096], *p, *end;
        unsigned long nv, nf;
        FILE *f = fopen(path, "re");
        int r = 0;

        if (!f)
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        p = off_line(f, buf, sizeof(buf));
        /* The keyword (OFF, COFF, NOFF, 4OFF, ...), possibly followed by the
         * counts on the same line. */
        if (p && p[strspn(p, "0123456789")] != ' ' && strstr(p, "OFF")) {
                p += strcspn(p, " \t\r\n");
                p += strspn(p, " \t\r\n");
                if (!*p)
                        p = off_line(f, buf, sizeof(buf));
        }
        if (!p || sscanf(p, "%lu %lu", &nv, &nf) != 2) {
                fclose(f);
                return 0; /* let assimp report what it makes of it */
        }
        for (unsigned long v = 0; v < nv && off_line(f, buf, sizeof(buf)); v++)
                ;
        for (unsigned long t = 0; r == 0 && t < nf && (p = off_line(f, buf, sizeof(buf))); t++) {
                unsigned long k = strtoul(p, &end, 10);

                for (unsigned long j = 0; j < k && end != p; j++) {
                        unsigned long ix;

                        p = end;
                        ix = strtoul(p, &end, 10);
                        if (end != p && ix >= nv)
                                r = core_error_set(err, -EINVAL, "%s: face %lu: index %lu out of range (%lu vertices)",
                                                   name, t, ix, nv);
                }
        }
        fclose(f);
        return r;
}

static bool has_ext(const char *path, const char *ext)
{
        const char *dot = strrchr(base_name(path), '.');

        return dot && strcasecmp(dot, ext) == 0;
}

/* Import without post-processing, checks, then the post-processing. */
static int import_checked(const char *path, const char *name, const struct aiScene **ret,
                          struct core_error *err)
{
        const unsigned post = aiProcess_Triangulate | aiProcess_JoinIdenticalVertices |
                              aiProcess_GenSmoothNormals | aiProcess_PreTransformVertices;
        const struct aiScene *s;
        int r;

        if (has_ext(path, ".off")) {
                r = off_check_indices(path, name, err);
                if (r < 0)
                        return r;
        }
        s = aiImportFile(path, aiProcess_ValidateDataStructure);
        if (!s)
                return core_error_set(err, -EINVAL, "%s: cannot read mesh: %s", name, aiGetErrorString());
        r = check_raw(s, name, err);
        if (r < 0) {
                aiReleaseImport(s);
                return r;
        }
        s = aiApplyPostProcessing(s, post);
        if (!s)
                return core_error_set(err, -EINVAL, "%s: cannot process mesh: %s", name, aiGetErrorString());
        *ret = s;
        return 0;
}

int mesh_import(const char *path, struct brdfc_mesh *ret, struct core_error *err)
{
        const char *name = base_name(path);
        const struct aiScene *s = NULL;
        struct brdfc_mesh m;
        uint32_t nv = 0, nt = 0;
        int r;

        r = check_file(path, err);
        if (r < 0)
                return r;
        /* assimp keeps its last error string in a global: one import at a
         * time (batch imports from several threads). */
        pthread_mutex_lock(&import_lock);
        r = import_checked(path, name, &s, err);
        if (r < 0)
                goto out;
        r = count_scene(s, name, &nv, &nt, err);
        if (r < 0)
                goto out;
        r = mesh_alloc(&m, nv, nt);
        if (r < 0) {
                core_error_set(err, r, "%s: out of memory for %u vertices", name, nv);
                goto out;
        }
        bool have_normals = flatten(s, &m);
        r = check_positions(&m, name, err);
        if (r == 0 && (!have_normals || normals_degenerate(&m)))
                r = mesh_smooth_normals(&m, err);
        if (r == 0)
                r = mesh_validate(&m, name, err);
        if (r < 0) {
                if (err && strncmp(err->msg, name, strlen(name)) != 0)
                        core_error_prefix(err, "%s", name);
                mesh_free(&m);
                goto out;
        }
        *ret = m;
out:
        if (s)
                aiReleaseImport(s);
        pthread_mutex_unlock(&import_lock);
        return r;
}

int mesh_validate(const struct brdfc_mesh *m, const char *what, struct core_error *err)
{
        int r;

        if (m->n_vertices == 0 || m->n_triangles == 0)
                return core_error_set(err, -EINVAL, "%s: empty mesh", what);
        if (m->n_vertices > MESH_MAX_VERTICES)
                return core_error_set(err, -E2BIG, "%s: %u vertices, more than the limit of %u",
                                      what, m->n_vertices, MESH_MAX_VERTICES);
        if (m->n_triangles > MESH_MAX_TRIANGLES)
                return core_error_set(err, -E2BIG, "%s: %u triangles, more than the limit of %u",
                                      what, m->n_triangles, MESH_MAX_TRIANGLES);
        r = check_positions(m, what, err);
        if (r < 0)
                return r;
        for (size_t v = 0; v < m->n_vertices; v++) {
                const float *n = m->normals + 3 * v;
                double len = sqrt((double)n[0] * n[0] + (double)n[1] * n[1] + (double)n[2] * n[2]);

                /* float normals from files are unit to ~1e-6; 1e-3 catches
                 * unnormalized data without rejecting rounding. */
                if (!isfinite(len) || fabs(len - 1.0) > 1e-3)
                        return core_error_set(err, -EINVAL, "%s: vertex %zu: normal has length %g, must be 1",
                                              what, v, len);
        }
        for (size_t i = 0; i < 3 * (size_t)m->n_triangles; i++)
                if (m->indices[i] >= m->n_vertices)
                        return core_error_set(err, -EINVAL,
                                              "%s: triangle %zu: index %u out of range (%u vertices)",
                                              what, i / 3, m->indices[i], m->n_vertices);
        return 0;
}

static void sub3(const float *a, const float *b, double out[3])
{
        for (int k = 0; k < 3; k++)
                out[k] = (double)a[k] - (double)b[k];
}

int mesh_smooth_normals(struct brdfc_mesh *m, struct core_error *err)
{
        double *acc = calloc(3 * (size_t)m->n_vertices, sizeof(double));

        if (!acc)
                return core_error_set(err, -ENOMEM, "out of memory for normals");
        for (size_t t = 0; t < m->n_triangles; t++) {
                const uint32_t *ix = m->indices + 3 * t;
                double e1[3], e2[3], c[3];

                if (ix[0] >= m->n_vertices || ix[1] >= m->n_vertices || ix[2] >= m->n_vertices) {
                        free(acc);
                        return core_error_set(err, -EINVAL, "triangle %zu: index out of range", t);
                }
                sub3(m->positions + 3 * (size_t)ix[1], m->positions + 3 * (size_t)ix[0], e1);
                sub3(m->positions + 3 * (size_t)ix[2], m->positions + 3 * (size_t)ix[0], e2);
                /* The cross product's length is twice the area: summing it
                 * unnormalized weights each face by its area. */
                c[0] = e1[1] * e2[2] - e1[2] * e2[1];
                c[1] = e1[2] * e2[0] - e1[0] * e2[2];
                c[2] = e1[0] * e2[1] - e1[1] * e2[0];
                for (int j = 0; j < 3; j++)
                        for (int k = 0; k < 3; k++)
                                acc[3 * (size_t)ix[j] + k] += c[k];
        }
        for (size_t v = 0; v < m->n_vertices; v++) {
                double *a = acc + 3 * v;
                double len = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);

                if (!(len > 0.0) || !isfinite(len)) {
                        /* An unreferenced or degenerate-only vertex is never
                         * shaded; any unit normal keeps the arrays valid. */
                        a[0] = 0.0, a[1] = 0.0, a[2] = 1.0, len = 1.0;
                }
                for (int k = 0; k < 3; k++)
                        m->normals[3 * v + k] = (float)(a[k] / len);
        }
        free(acc);
        return 0;
}

void mesh_bounds(const struct brdfc_mesh *m, double lo[3], double hi[3])
{
        for (int k = 0; k < 3; k++) {
                lo[k] = INFINITY;
                hi[k] = -INFINITY;
        }
        for (size_t v = 0; v < m->n_vertices; v++)
                for (int k = 0; k < 3; k++) {
                        double p = m->positions[3 * v + k];

                        lo[k] = p < lo[k] ? p : lo[k];
                        hi[k] = p > hi[k] ? p : hi[k];
                }
}

/* Inverse transpose of M via the cofactor matrix (the 1/det factor does not
 * matter: normals are renormalized). */
static void cofactor3(const double M[9], double C[9])
{
        C[0] = M[4] * M[8] - M[5] * M[7];
        C[1] = M[5] * M[6] - M[3] * M[8];
        C[2] = M[3] * M[7] - M[4] * M[6];
        C[3] = M[2] * M[7] - M[1] * M[8];
        C[4] = M[0] * M[8] - M[2] * M[6];
        C[5] = M[1] * M[6] - M[0] * M[7];
        C[6] = M[1] * M[5] - M[2] * M[4];
        C[7] = M[2] * M[3] - M[0] * M[5];
        C[8] = M[0] * M[4] - M[1] * M[3];
}

void mesh_transform(struct brdfc_mesh *m, const double M[9], const double t[3])
{
        double C[9];
        double det = M[0] * (M[4] * M[8] - M[5] * M[7]) - M[1] * (M[3] * M[8] - M[5] * M[6]) +
                     M[2] * (M[3] * M[7] - M[4] * M[6]);
        /* A mirroring transform flips the cofactor normals; keep them outward. */
        double sign = det < 0 ? -1.0 : 1.0;

        cofactor3(M, C);
        for (size_t v = 0; v < m->n_vertices; v++) {
                float *p = m->positions + 3 * v, *n = m->normals + 3 * v;
                double q[3], o[3], len;

                for (int r = 0; r < 3; r++) {
                        q[r] = M[3 * r] * p[0] + M[3 * r + 1] * p[1] + M[3 * r + 2] * p[2] + t[r];
                        o[r] = sign * (C[3 * r] * n[0] + C[3 * r + 1] * n[1] + C[3 * r + 2] * n[2]);
                }
                len = sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2]);
                for (int r = 0; r < 3; r++) {
                        p[r] = (float)q[r];
                        n[r] = len > 0 ? (float)(o[r] / len) : n[r];
                }
        }
}

void mesh_free(struct brdfc_mesh *m)
{
        if (!m)
                return;
        free(m->positions);
        free(m->normals);
        free(m->indices);
        m->positions = m->normals = NULL;
        m->indices = NULL;
        m->n_vertices = m->n_triangles = 0;
}
