/* assimp's part of a mesh import (mesh_assimp.h): built into the test
 * programs, and as brdfctl-assimp.so, the module brdfctl's importer child
 * loads (client/modules.c). */
#include "mesh_assimp.h"

#include <errno.h>
#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <assimp/cimport.h>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include "mesh.h"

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

/* Whether any of assimp's meshes has vertex colours (set 0). */
static bool scene_has_colors(const struct aiScene *s)
{
        for (unsigned i = 0; i < s->mNumMeshes; i++)
                if (s->mMeshes[i]->mColors[0])
                        return true;
        return false;
}

/* Copies assimp's meshes into one array mesh. A vertex without a normal
 * (a file without any, or an OBJ face without "vn") gets a zero one, which
 * mesh_fix_normals then generates from its faces. With out->colors, the
 * vertex colours (set 0, alpha dropped); a mesh of the file without them
 * gets white, which leaves kd as it is. */
static void flatten(const struct aiScene *s, struct brdfc_mesh *out)
{
        uint32_t v0 = 0, t0 = 0;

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
                        if (out->colors) {
                                float *c = out->colors + 3 * (size_t)(v0 + v);

                                c[0] = m->mColors[0] ? m->mColors[0][v].r : 1.0f;
                                c[1] = m->mColors[0] ? m->mColors[0][v].g : 1.0f;
                                c[2] = m->mColors[0] ? m->mColors[0][v].b : 1.0f;
                        }
                }
                for (unsigned f = 0; f < m->mNumFaces; f++)
                        for (unsigned k = 0; k < 3; k++)
                                out->indices[3 * (size_t)(t0 + f) + k] = v0 + m->mFaces[f].mIndices[k];
                v0 += m->mNumVertices;
                t0 += m->mNumFaces;
        }
}

/* assimp repairs some broken input silently: JoinIdenticalVertices merges
 * a NaN vertex into a finite one (NaN compares false), and its OFF reader
 * clamps face indices. So positions and normals are checked on the raw
 * import, before any post-processing, and OFF indices before assimp sees
 * them. */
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
                /* A zero normal means "none given" (STL exporters write them)
                 * and is replaced by a smooth one; a NaN or infinite one is a
                 * broken file, and repairing it silently would hide that. */
                for (unsigned v = 0; m->mNormals && v < m->mNumVertices; v++) {
                        const float n[3] = { m->mNormals[v].x, m->mNormals[v].y, m->mNormals[v].z };

                        for (int k = 0; k < 3; k++)
                                if (!isfinite(n[k]))
                                        return core_error_set(err, -EINVAL, "%s: mesh %u vertex %u: normal is %s",
                                                              name, i, v, isnan(n[k]) ? "NaN" : "infinite");
                }
                /* Vertex colours multiply kd: each channel in [0, 1] (a
                 * PLY's uchar colours come as c / 255; float ones as
                 * written). Alpha is not used. */
                for (unsigned v = 0; m->mColors[0] && v < m->mNumVertices; v++) {
                        const float c[3] = { m->mColors[0][v].r, m->mColors[0][v].g, m->mColors[0][v].b };

                        for (int k = 0; k < 3; k++)
                                if (!(c[k] >= 0.0f && c[k] <= 1.0f))
                                        return core_error_set(err, -EINVAL,
                                                              "%s: mesh %u vertex %u: colour %g is not in [0, 1]",
                                                              name, i, v, (double)c[k]);
                }
                for (unsigned f = 0; f < m->mNumFaces; f++) {
                        /* (assimp's triangulation asserts on one: Debian
                         * builds it with assertions, so the importer aborts) */
                        if (m->mFaces[f].mNumIndices == 0)
                                return core_error_set(err, -EINVAL, "%s: mesh %u face %u: no vertices", name, i, f);
                        for (unsigned k = 0; k < m->mFaces[f].mNumIndices; k++)
                                if (m->mFaces[f].mIndices[k] >= m->mNumVertices)
                                        return core_error_set(err, -EINVAL,
                                                              "%s: mesh %u face %u: index %u out of range (%u vertices)",
                                                              name, i, f, m->mFaces[f].mIndices[k], m->mNumVertices);
                }
        }
        return 0;
}

/* Import without post-processing, checks, then the post-processing. */
static int import_checked(const char *path, const void *text, size_t len, const char *name,
                          const struct aiScene **ret, struct core_error *err)
{
        /* No aiProcess_GenSmoothNormals: on an indexed mesh (OFF, PLY,
         * OBJ, glTF) it gives each vertex the normal of one adjacent face
         * (it expects one vertex per face corner), which shades a smooth
         * surface faceted. mesh_fix_normals generates them instead. */
        const unsigned post = aiProcess_Triangulate | aiProcess_JoinIdenticalVertices |
                              aiProcess_PreTransformVertices;
        const struct aiScene *s;
        int r;

        if (text)
                s = aiImportFileFromMemory(text, (unsigned)len, aiProcess_ValidateDataStructure, "off");
        else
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

int mesh_assimp_read(const char *path, const void *text, size_t len, const char *name,
                     struct brdfc_mesh *ret, struct core_error *err)
{
        const struct aiScene *s = NULL;
        struct brdfc_mesh m;
        uint32_t nv = 0, nt = 0;
        int r;

        r = import_checked(path, text, len, name, &s, err);
        if (r < 0)
                return r;
        r = count_scene(s, name, &nv, &nt, err);
        if (r < 0)
                goto out;
        memset(&m, 0, sizeof(m));
        m.positions = malloc(sizeof(float) * 3 * nv);
        m.normals = malloc(sizeof(float) * 3 * nv);
        m.indices = malloc(sizeof(uint32_t) * 3 * nt);
        if (m.positions && m.normals && m.indices && scene_has_colors(s))
                m.colors = malloc(sizeof(float) * 3 * nv);
        if (!m.positions || !m.normals || !m.indices || (scene_has_colors(s) && !m.colors)) {
                free(m.positions);
                free(m.normals);
                free(m.indices);
                free(m.colors);
                r = core_error_set(err, -ENOMEM, "%s: out of memory for %u vertices", name, nv);
                goto out;
        }
        m.n_vertices = nv;
        m.n_triangles = nt;
        flatten(s, &m);
        *ret = m;
out:
        aiReleaseImport(s);
        return r;
}

#ifdef BRDFCTL_MODULE
__attribute__((visibility("default"))) const struct mesh_assimp_module brdfctl_assimp_module = {
        mesh_assimp_read,
};
#endif
