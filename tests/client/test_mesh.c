/* Mesh import (assimp) and mesh geometry: formats, smooth normals, broken
 * files, transforms. Expected values come from the files' construction
 * (counts, planar normals) and closed forms (inverse-transpose normals). */
#include <errno.h>
#include <math.h>
#include <stdint.h>

#include "mesh.h"
#include "testutil.h"

static int import(const char *path, struct brdfc_mesh *m, struct core_error *err)
{
        memset(m, 0, sizeof(*m));
        core_error_clear(err);
        return mesh_import(path, m, err);
}

/* A unit quad in z = 0 as OBJ without normals: assimp triangulates it, we
 * get smooth normals, which for a plane are all +z (counter-clockwise). */
static void test_obj_quad(void)
{
        const char *p = write_tmp("quad.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n", 0);
        struct core_error err;
        struct brdfc_mesh m;

        CHECK(import(p, &m, &err) == 0, "%s", err.msg);
        CHECK(m.n_triangles == 2, "%u triangles", m.n_triangles);
        CHECK(m.n_vertices == 4, "%u vertices", m.n_vertices);
        for (uint32_t v = 0; v < m.n_vertices; v++) {
                CHECK_NEAR(m.normals[3 * v + 0], 0.0, 1e-6);
                CHECK_NEAR(m.normals[3 * v + 1], 0.0, 1e-6);
                CHECK_NEAR(m.normals[3 * v + 2], 1.0, 1e-6);
        }
        mesh_free(&m);
}

/* ASCII PLY and OFF tetrahedra: 4 vertices, 4 faces, unit normals. */
static void test_ply_off(void)
{
        const char *ply = write_tmp("tet.ply",
                                    "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                                    "property float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n"
                                    "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n",
                                    0);
        const char *off = write_tmp("tet.off", "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n", 0);
        const char *paths[] = { ply, off };

        for (int i = 0; i < 2; i++) {
                struct core_error err;
                struct brdfc_mesh m;

                CHECK(import(paths[i], &m, &err) == 0, "%s: %s", paths[i], err.msg);
                CHECK(m.n_triangles == 4, "%s: %u triangles", paths[i], m.n_triangles);
                CHECK(mesh_validate(&m, "tet", &err) == 0, "%s", err.msg);
                mesh_free(&m);
        }
}

/* glTF 2.0 with an embedded buffer: one triangle (0,0,0) (1,0,0) (0,1,0). */
static void test_gltf(void)
{
        static const char gltf[] =
                "{\"asset\":{\"version\":\"2.0\"},\"scene\":0,\"scenes\":[{\"nodes\":[0]}],"
                "\"nodes\":[{\"mesh\":0}],\"meshes\":[{\"primitives\":[{\"attributes\":{\"POSITION\":0},\"indices\":1}]}],"
                "\"buffers\":[{\"byteLength\":44,\"uri\":\"data:application/octet-stream;base64,"
                "AAAAAAAAAAAAAAAAAACAPwAAAAAAAAAAAAAAAAAAgD8AAAAAAAABAAIAAAA=\"}],"
                "\"bufferViews\":[{\"buffer\":0,\"byteOffset\":0,\"byteLength\":36},{\"buffer\":0,\"byteOffset\":36,\"byteLength\":6}],"
                "\"accessors\":[{\"bufferView\":0,\"componentType\":5126,\"count\":3,\"type\":\"VEC3\",\"min\":[0,0,0],\"max\":[1,1,0]},"
                "{\"bufferView\":1,\"componentType\":5123,\"count\":3,\"type\":\"SCALAR\"}]}";
        const char *p = write_tmp("tri.gltf", gltf, 0);
        struct core_error err;
        struct brdfc_mesh m;

        CHECK(import(p, &m, &err) == 0, "%s", err.msg);
        CHECK(m.n_triangles == 1 && m.n_vertices == 3, "%u triangles, %u vertices", m.n_triangles, m.n_vertices);
        if (m.n_vertices == 3)
                CHECK_NEAR(fabs(m.normals[2]), 1.0, 1e-6);
        mesh_free(&m);
}

/* Binary STL: 80-byte header, count, then 50 bytes per triangle. */
static const char *write_stl(const char *name, uint32_t declared, const void *tris, uint32_t n)
{
        static uint8_t buf[84 + 50 * 4];
        size_t len = 84;

        memset(buf, 0, sizeof(buf));
        memcpy(buf, "binary stl written by test_mesh", 31);
        memcpy(buf + 80, &declared, 4);
        for (uint32_t t = 0; t < n; t++, len += 50) {
                memset(buf + len, 0, 12); /* zero facet normal, as many exporters write */
                memcpy(buf + len + 12, (const float *)tris + 9 * t, 36);
        }
        return write_tmp(name, buf, len);
}

static void test_stl(void)
{
        static const float ok[2][9] = { { 0, 0, 0, 1, 0, 0, 0, 1, 0 }, { 1, 0, 0, 1, 1, 0, 0, 1, 0 } };
        float nan_tri[1][9] = { { 0, 0, 0, 1, 0, 0, 0, 1, 0 } };
        struct core_error err;
        struct brdfc_mesh m;
        const char *p;

        /* Zero facet normals must not reach the daemon: replaced by smooth
         * ones, +z for this planar pair. */
        p = write_stl("ok.stl", 2, ok, 2);
        CHECK(import(p, &m, &err) == 0, "%s", err.msg);
        CHECK(m.n_triangles == 2, "%u triangles", m.n_triangles);
        for (uint32_t v = 0; v < m.n_vertices; v++)
                CHECK_NEAR(m.normals[3 * v + 2], 1.0, 1e-6);
        mesh_free(&m);

        nan_tri[0][4] = NAN;
        p = write_stl("nan.stl", 1, nan_tri, 1);
        CHECK(import(p, &m, &err) < 0, "NaN vertex accepted");
        CHECK_MSG(err.msg, "nan.stl");
        CHECK_MSG(err.msg, "NaN");

        nan_tri[0][4] = INFINITY;
        p = write_stl("inf.stl", 1, nan_tri, 1);
        CHECK(import(p, &m, &err) < 0, "infinite vertex accepted");
        CHECK_MSG(err.msg, "infinite");

        /* Header says 4 triangles, the file holds 1: truncated. */
        p = write_stl("truncated.stl", 4, ok, 1);
        CHECK(import(p, &m, &err) < 0, "truncated STL accepted");
        CHECK_MSG(err.msg, "truncated.stl");

        /* 84 bytes declaring 0 triangles: nothing to render. */
        p = write_stl("zero.stl", 0, ok, 0);
        CHECK(import(p, &m, &err) < 0, "empty STL accepted");
        CHECK_MSG(err.msg, "zero.stl");
}

static void test_broken(void)
{
        struct core_error err;
        struct brdfc_mesh m;
        const char *p;

        p = write_tmp("empty.obj", "", 0);
        /* write_tmp with len 0 and "" writes nothing */
        CHECK(import(p, &m, &err) < 0, "empty file accepted");
        CHECK_MSG(err.msg, "empty file");

        p = write_tmp("lines.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nl 2 3\n", 0);
        CHECK(import(p, &m, &err) < 0, "lines-only OBJ accepted");
        CHECK_MSG(err.msg, "lines.obj");

        p = write_tmp("range.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", 0);
        CHECK(import(p, &m, &err) < 0, "out-of-range index accepted");
        CHECK_MSG(err.msg, "range.off");

        p = write_tmp("inf.off", "OFF\n3 1 0\n0 0 0\n1e999 0 0\n0 1 0\n3 0 1 2\n", 0);
        CHECK(import(p, &m, &err) < 0, "infinite OFF coordinate accepted");
        CHECK_MSG(err.msg, "inf.off");

        p = write_tmp("garbage.ply", "this is not a ply file\n", 0);
        CHECK(import(p, &m, &err) < 0, "garbage accepted");
        CHECK_MSG(err.msg, "garbage.ply");

        p = write_tmp("mesh.xyz", "0 0 0\n", 0);
        CHECK(import(p, &m, &err) < 0, "unsupported extension accepted");
        CHECK_MSG(err.msg, "unsupported mesh format");

        memset(&m, 0, sizeof(m));
        CHECK(mesh_import("/nonexistent/dir/femur.stl", &m, &err) == -ENOENT, "%s", err.msg);
        CHECK_MSG(err.msg, "/nonexistent/dir/femur.stl");
}

/* The demo femur: the OFF header says 3897 vertices and 7798 triangles. */
static void test_femur(const char *path)
{
        struct core_error err;
        struct brdfc_mesh m;
        double lo[3], hi[3];

        CHECK(import(path, &m, &err) == 0, "%s", err.msg);
        CHECK(m.n_triangles == 7798, "%u triangles", m.n_triangles);
        CHECK(m.n_vertices <= 3897 && m.n_vertices > 3000, "%u vertices", m.n_vertices);
        mesh_bounds(&m, lo, hi);
        /* Bounds from the file (checked with awk over its vertex lines). */
        CHECK_NEAR(lo[2], -0.5, 1e-6);
        CHECK_NEAR(hi[2], 0.5, 1e-6);
        CHECK_NEAR(hi[0], 0.199344, 1e-6);
        mesh_free(&m);
}

/* Normals transform with the inverse transpose: under scale (2, 1, 1) the
 * normal (1, 0, 1)/sqrt2 becomes (1/2, 0, 1)/|.|; a mirror flips it. */
static void test_transform(void)
{
        float pos[9] = { 0, 0, 0, 1, 0, 0, 0, 1, 0 };
        float nrm[9] = { (float)M_SQRT1_2, 0, (float)M_SQRT1_2, 1, 0, 0, 0, 0, 1 };
        uint32_t idx[3] = { 0, 1, 2 };
        struct brdfc_mesh m = { .positions = pos, .normals = nrm, .indices = idx, .n_vertices = 3, .n_triangles = 1 };
        const double S[9] = { 2, 0, 0, 0, 1, 0, 0, 0, 1 }, t[3] = { 1, 2, 3 };
        const double Mx[9] = { -1, 0, 0, 0, 1, 0, 0, 0, 1 }, z[3] = { 0, 0, 0 };
        struct core_error err;

        mesh_transform(&m, S, t);
        /* Its centre (2, 2.5, 3) is farther from zero than its size (2):
         * sent relative to it (mesh_origin_wanted), the vertex is origin + pos. */
        CHECK(m.origin[2] == 3.0, "origin.z %g", m.origin[2]);
        CHECK_NEAR(m.origin[0] + pos[3], 3.0, 1e-6);
        CHECK_NEAR(m.origin[1] + pos[4], 2.0, 1e-6);
        CHECK_NEAR(m.origin[2] + pos[5], 3.0, 1e-6);
        CHECK_NEAR(nrm[0], 0.5 / sqrt(1.25), 1e-6);
        CHECK_NEAR(nrm[2], 1.0 / sqrt(1.25), 1e-6);
        mesh_transform(&m, Mx, z);
        CHECK_NEAR(nrm[3], -1.0, 1e-6);
        CHECK(mesh_validate(&m, "t", &err) == 0, "%s", err.msg);

        /* validate: an index out of range and a non-unit normal. */
        idx[2] = 3;
        CHECK(mesh_validate(&m, "t", &err) < 0, "index 3 of 3 vertices accepted");
        CHECK_MSG(err.msg, "out of range");
        idx[2] = 2;
        nrm[6] = 0, nrm[7] = 0, nrm[8] = 2;
        CHECK(mesh_validate(&m, "t", &err) < 0, "normal of length 2 accepted");
        CHECK_MSG(err.msg, "vertex 2");
}

/* Placement far from zero (patient space) keeps the vertices in double
 * (brdfc_mesh.origin): a unit triangle moved by a CT-like 1e5 offset lands
 * on its exact double coordinates (float32 spacing there is 0.0078), and
 * moved back it is in world coordinates again with no origin. A mesh near
 * zero is placed exactly as before (no origin, float(M p + t) bit for bit). */
static void test_transform_far(void)
{
        float pos[9] = { 0.1f, 0.2f, 0.3f, 1.1f, 0.2f, 0.3f, 0.1f, 1.2f, 0.3f };
        const float orig[9] = { 0.1f, 0.2f, 0.3f, 1.1f, 0.2f, 0.3f, 0.1f, 1.2f, 0.3f };
        float nrm[9] = { 0, 0, 1, 0, 0, 1, 0, 0, 1 };
        uint32_t idx[3] = { 0, 1, 2 };
        struct brdfc_mesh m = { .positions = pos, .normals = nrm, .indices = idx, .n_vertices = 3, .n_triangles = 1 };
        const double I[9] = { 1, 0, 0, 0, 1, 0, 0, 0, 1 };
        const double far[3] = { 100000.123456789, -60000.5, 130000.25 }, back[3] = { -far[0], -far[1], -far[2] };
        const double near[3] = { 0.25, 0, 0 };
        double lo[3], hi[3], worst = 0;

        CHECK(mesh_transform(&m, I, far) == 0, "transform");
        CHECK(brdfc_mesh_has_origin(&m), "far mesh without origin");
        for (int v = 0; v < 3; v++)
                for (int k = 0; k < 3; k++)
                        worst = fmax(worst, fabs(m.origin[k] + (double)pos[3 * v + k] - ((double)orig[3 * v + k] + far[k])));
        /* float32 relative to the centre: half an ulp of 0.5 (3e-8), not of 1e5 (0.0039). */
        CHECK(worst < 1e-7, "far vertices off by %g (float32 at 1e5: 0.0078)", worst);
        CHECK(fabs(pos[0]) < 1.0f && fabs(pos[4]) < 1.0f, "positions not relative: %g %g", (double)pos[0], (double)pos[4]);
        mesh_bounds(&m, lo, hi);
        CHECK_NEAR(lo[0], 0.1f + far[0], 1e-7);
        CHECK_NEAR(hi[1], 1.2f + far[1], 1e-7);
        CHECK(mesh_transform(&m, I, back) == 0, "transform back");
        CHECK(!brdfc_mesh_has_origin(&m), "origin %g %g %g left near zero", m.origin[0], m.origin[1], m.origin[2]);
        for (int k = 0; k < 9; k++)
                CHECK_NEAR(pos[k], orig[k], 1e-7);
        memcpy(pos, orig, sizeof(pos));
        CHECK(mesh_transform(&m, I, near) == 0, "transform near");
        CHECK(!brdfc_mesh_has_origin(&m), "near mesh got an origin");
        for (int k = 0; k < 9; k++)
                CHECK(pos[k] == (float)((double)orig[k] + near[k % 3]), "near vertex %d: %.9g", k, (double)pos[k]);
}

/* Area weighting: vertex 0 is shared by a big triangle in z = 0 and a
 * small one in x = 0; its normal leans to the big one by the area ratio. */
static void test_smooth_weights(void)
{
        float pos[15] = { 0, 0, 0, 4, 0, 0, 0, 4, 0, 0, 0, 1, 0, 1, 0 };
        float nrm[15] = { 0 };
        uint32_t idx[6] = { 0, 1, 2, 0, 4, 3 };
        struct brdfc_mesh m = { .positions = pos, .normals = nrm, .indices = idx, .n_vertices = 5, .n_triangles = 2 };
        struct core_error err;

        CHECK(mesh_smooth_normals(&m, &err) == 0, "%s", err.msg);
        /* big: area 8, normal +z; small: area 0.5, normal (0,1,0)x(0,0,1) = +x */
        double len = sqrt(8.0 * 8.0 + 0.5 * 0.5);
        CHECK_NEAR(nrm[0], 0.5 / len, 1e-6);
        CHECK_NEAR(nrm[2], 8.0 / len, 1e-6);
}

/* ---- generated normals against an independent computation --------------
 * The expectation is computed here from the OFF text alone (its own
 * parser, doubles throughout): at each position, the sum of the cross
 * products of its faces' edges (|e1 x e2| = twice the area, so the sum is
 * the area-weighted average), normalized. The mesh's vertices are matched
 * to the file's by position (assimp may reorder or join them). */
struct off_vertex {
        double p[3], n[3];
};

static int off_vertex_cmp(const void *pa, const void *pb)
{
        const struct off_vertex *a = pa, *b = pb;

        for (int k = 0; k < 3; k++)
                if (a->p[k] != b->p[k])
                        return a->p[k] < b->p[k] ? -1 : 1;
        return 0;
}

/* The file's vertices with area-weighted normals, sorted by position, or
 * NULL. Equal positions are summed into the first of them. */
static struct off_vertex *off_expected_normals(const char *path, size_t *ret_n)
{
        FILE *f = fopen(path, "r");
        size_t nv = 0, nf = 0, ne = 0;
        struct off_vertex *v = NULL;
        char magic[8];

        if (!f || fscanf(f, "%7s %zu %zu %zu", magic, &nv, &nf, &ne) != 4 || strcmp(magic, "OFF") != 0 || nv == 0)
                goto fail;
        v = calloc(nv, sizeof(*v));
        for (size_t i = 0; v && i < nv; i++) {
                float p[3];

                /* The client holds float positions (as the daemon does):
                 * the expectation starts from the same numbers. Parsed as
                 * float, not rounded with v.p = (float)v.p: Debian 12's
                 * GCC 12.2 at -O2/-O3 drops that rounding for the first
                 * two elements of such a loop (its SLP vectorizer), which
                 * made this test fail in release builds only. */
                if (fscanf(f, "%f %f %f", &p[0], &p[1], &p[2]) != 3)
                        goto fail;
                for (int c = 0; c < 3; c++)
                        v[i].p[c] = p[c];
        }
        for (size_t t = 0; v && t < nf; t++) {
                size_t k, ix[3];
                double e1[3], e2[3];

                if (fscanf(f, "%zu %zu %zu %zu", &k, &ix[0], &ix[1], &ix[2]) != 4 || k != 3 || ix[0] >= nv ||
                    ix[1] >= nv || ix[2] >= nv)
                        goto fail;
                for (int c = 0; c < 3; c++) {
                        e1[c] = v[ix[1]].p[c] - v[ix[0]].p[c];
                        e2[c] = v[ix[2]].p[c] - v[ix[0]].p[c];
                }
                for (int j = 0; j < 3; j++) {
                        v[ix[j]].n[0] += e1[1] * e2[2] - e1[2] * e2[1];
                        v[ix[j]].n[1] += e1[2] * e2[0] - e1[0] * e2[2];
                        v[ix[j]].n[2] += e1[0] * e2[1] - e1[1] * e2[0];
                }
        }
        fclose(f);
        f = NULL;
        qsort(v, nv, sizeof(*v), off_vertex_cmp);
        for (size_t i = 1; i < nv; i++)
                if (off_vertex_cmp(&v[i - 1], &v[i]) == 0)
                        for (int c = 0; c < 3; c++)
                                v[i].n[c] = v[i - 1].n[c] += v[i].n[c];
        for (size_t i = 0; i < nv; i++) {
                double len = sqrt(v[i].n[0] * v[i].n[0] + v[i].n[1] * v[i].n[1] + v[i].n[2] * v[i].n[2]);

                for (int c = 0; c < 3; c++)
                        v[i].n[c] /= len;
        }
        *ret_n = nv;
        return v;
fail:
        if (f)
                fclose(f);
        free(v);
        return NULL;
}

/* The file vertex at p. Nearest, not equal: assimp's number parser is off
 * by one float ulp on 2 of the femur's 11691 coordinates. */
static const struct off_vertex *off_find(const struct off_vertex *v, size_t n, const float *p)
{
        const struct off_vertex *best = NULL;
        double best_d = INFINITY;

        for (size_t i = 0; i < n; i++) {
                double d = fabs(v[i].p[0] - p[0]) + fabs(v[i].p[1] - p[1]) + fabs(v[i].p[2] - p[2]);

                if (d < best_d)
                        best_d = d, best = &v[i];
        }
        return best_d < 1e-6 ? best : NULL;
}

/* The demo femur has no normals in its file: every vertex's normal must be
 * the area-weighted average of its faces' (assimp's own generation gave
 * 3893 of 3897 vertices the normal of a single face, up to 60 degrees off). */
static void test_femur_normals(const char *path)
{
        struct off_vertex *want;
        struct core_error err;
        struct brdfc_mesh m;
        size_t n = 0, bad = 0;
        double worst = 0;

        want = off_expected_normals(path, &n);
        CHECK(want != NULL, "%s: cannot parse the OFF text", path);
        if (!want)
                return;
        CHECK(import(path, &m, &err) == 0, "%s", err.msg);
        CHECK(m.n_vertices == n, "%u vertices, the file has %zu", m.n_vertices, n);
        for (uint32_t v = 0; v < m.n_vertices; v++) {
                const struct off_vertex *w = off_find(want, n, m.positions + 3 * (size_t)v);
                const float *g = m.normals + 3 * (size_t)v;
                double dot, cx[3], angle;

                if (!w) {
                        CHECK(w != NULL, "vertex %u: position not in the file", v);
                        continue;
                }
                /* atan2 of |g x w| and g . w: acos of a dot product near 1
                 * would turn float rounding (1e-8) into 3e-4 rad. */
                dot = g[0] * w->n[0] + g[1] * w->n[1] + g[2] * w->n[2];
                cx[0] = g[1] * w->n[2] - g[2] * w->n[1];
                cx[1] = g[2] * w->n[0] - g[0] * w->n[2];
                cx[2] = g[0] * w->n[1] - g[1] * w->n[0];
                angle = atan2(sqrt(cx[0] * cx[0] + cx[1] * cx[1] + cx[2] * cx[2]), dot);

                worst = fmax(worst, angle);
                /* A float normal is good to ~1e-7. */
                bad += angle > 1e-6;
        }
        CHECK(bad == 0, "%zu of %u vertex normals differ from the area-weighted average (worst %.3g rad)", bad,
              m.n_vertices, worst);
        free(want);
        mesh_free(&m);
}

/* ---- STL facet normals, welding, smooth ------------------------------- */

/* The file's facet normals are kept (unit), one vertex per facet corner;
 * welded, 6 corners; smoothed, each corner's normal is its direction (by
 * symmetry, the average of its four faces' normals). */
static void test_stl_weld_smooth(void)
{
        const char *p = write_octahedron_stl("oct.stl", 1.0f);
        struct core_error err;
        struct brdfc_mesh m;

        CHECK(import(p, &m, &err) == 0, "%s", err.msg);
        CHECK(m.n_vertices == 24 && m.n_triangles == 8, "%u vertices, %u triangles", m.n_vertices, m.n_triangles);
        for (uint32_t v = 0; v < m.n_vertices; v++)
                for (int k = 0; k < 3; k++)
                        CHECK_NEAR(fabsf(m.normals[3 * v + k]), 1.0 / sqrt(3.0), 1e-6);
        CHECK(mesh_weld(&m, &err) == 0, "%s", err.msg);
        CHECK(m.n_vertices == 6, "welded to %u vertices, want 6", m.n_vertices);
        CHECK(mesh_validate(&m, "oct", &err) == 0, "%s", err.msg);
        CHECK(mesh_smooth_normals(&m, &err) == 0, "%s", err.msg);
        for (uint32_t v = 0; v < m.n_vertices; v++)
                for (int k = 0; k < 3; k++)
                        CHECK_NEAR(m.normals[3 * v + k], m.positions[3 * v + k], 1e-6);
        /* Every index still names a corner of its own triangle's plane. */
        for (uint32_t t = 0; t < m.n_triangles; t++) {
                const uint32_t *ix = m.indices + 3 * t;

                CHECK(ix[0] != ix[1] && ix[1] != ix[2] && ix[0] != ix[2], "triangle %u collapsed", t);
        }
        mesh_free(&m);
}

/* Welding is exact: positions 1e-7 apart stay two vertices, -0 and +0 are
 * one; indices are remapped, the first vertex of a group is kept. */
static void test_weld_exact(void)
{
        float pos[15] = { 0, 0, 0, 1, 0, 0, 0, 1, 0, -0.0f, 0, 0, 1.0000001f, 0, 0 };
        float nrm[15] = { 0, 0, 1, 0, 0, 1, 0, 0, 1, 1, 0, 0, 0, 1, 0 };
        uint32_t idx[6] = { 0, 1, 2, 3, 4, 2 };
        struct brdfc_mesh m = { .n_vertices = 5, .n_triangles = 2 };
        struct core_error err;

        m.positions = malloc(sizeof(pos));
        m.normals = malloc(sizeof(nrm));
        m.indices = malloc(sizeof(idx));
        memcpy(m.positions, pos, sizeof(pos));
        memcpy(m.normals, nrm, sizeof(nrm));
        memcpy(m.indices, idx, sizeof(idx));
        CHECK(mesh_weld(&m, &err) == 0, "%s", err.msg);
        CHECK(m.n_vertices == 4, "%u vertices, want 4", m.n_vertices);
        CHECK(m.indices[3] == 0 && m.indices[4] == 3 && m.indices[5] == 2, "indices %u %u %u", m.indices[3],
              m.indices[4], m.indices[5]);
        CHECK_NEAR(m.positions[9], 1.0000001f, 0);
        CHECK_NEAR(m.normals[2], 1.0, 0);
        mesh_free(&m);
}

/* Non-unit normals as real exporters write them: an STL with facet normals
 * of length 100 (npm stl-models cubeLarge), a PLY with length 0.866 (CGAL
 * colored_tetra.ply), are normalized; a zero normal among given ones is
 * generated from its faces; NaN is refused with the vertex named. */
static void test_normal_lengths(void)
{
        const char *stl = write_octahedron_stl("long.stl", 100.0f);
        const char *ply = write_tmp("tetn.ply",
                                    "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                                    "property float z\nproperty float nx\nproperty float ny\nproperty float nz\n"
                                    "element face 4\nproperty list uchar int vertex_indices\nend_header\n"
                                    "0 0 0 0 0 -0.5\n1 0 0 0 0.866 0\n0 1 0 0 0 0\n0 0 1 3 0 0\n"
                                    "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n",
                                    0);
        const char *nan = write_tmp("tetnan.ply",
                                    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                    "property float z\nproperty float nx\nproperty float ny\nproperty float nz\n"
                                    "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                                    "0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 nan 0 1\n3 0 1 2\n",
                                    0);
        struct core_error err;
        struct brdfc_mesh m;

        CHECK(import(stl, &m, &err) == 0, "%s", err.msg);
        for (uint32_t v = 0; v < m.n_vertices; v++)
                for (int k = 0; k < 3; k++)
                        CHECK_NEAR(fabsf(m.normals[3 * v + k]), 1.0 / sqrt(3.0), 1e-6);
        mesh_free(&m);

        CHECK(import(ply, &m, &err) == 0, "%s", err.msg);
        CHECK(m.n_vertices == 4, "%u vertices", m.n_vertices);
        for (uint32_t v = 0; v < m.n_vertices && m.n_vertices == 4; v++) {
                const float *p = m.positions + 3 * v, *n = m.normals + 3 * v;

                /* Given normals that differ from the smooth ones (which
                 * are the corner directions here): kept, unit length. */
                if (p[0] == 0 && p[1] == 0 && p[2] == 0)
                        CHECK(n[2] == -1.0f && n[0] == 0 && n[1] == 0, "(0, 0, -0.5) -> %g %g %g", n[0], n[1], n[2]);
                else if (p[0] == 1)
                        CHECK(n[1] == 1.0f && n[0] == 0 && n[2] == 0, "(0, 0.866, 0) -> %g %g %g", n[0], n[1], n[2]);
                else if (p[2] == 1)
                        CHECK(n[0] == 1.0f && n[1] == 0 && n[2] == 0, "(3, 0, 0) -> %g %g %g", n[0], n[1], n[2]);
                else {
                        /* (0, 1, 0): faces 0 2 1 (area 1/2, -z) and 0 3 2
                         * (area 1/2, -x) and 1 2 3 (area sqrt3/2, (1,1,1)/sqrt3):
                         * sum of the cross products (-1+1, 1, -1+1) -> +y. */
                        CHECK_NEAR(n[0], 0.0, 1e-6);
                        CHECK_NEAR(n[1], 1.0, 1e-6);
                        CHECK_NEAR(n[2], 0.0, 1e-6);
                }
        }
        CHECK(mesh_validate(&m, "tetn", &err) == 0, "%s", err.msg);
        mesh_free(&m);

        CHECK(import(nan, &m, &err) < 0, "NaN normal accepted");
        CHECK_MSG(err.msg, "tetnan.ply");
        CHECK_MSG(err.msg, "vertex 2");
        CHECK_MSG(err.msg, "normal is NaN");
}

/* An OBJ where one face has normals and the other has none: the given
 * ones are kept (normalized; tilted on purpose, so that they differ from
 * the plane's), the missing ones come from the faces (+z). */
static void test_obj_partial_normals(void)
{
        const char *p = write_tmp("mixed.obj",
                                  "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 3 4\nf 1//1 2//1 3//1\nf 1 3 4\n", 0);
        struct core_error err;
        struct brdfc_mesh m;
        unsigned given = 0;

        CHECK(import(p, &m, &err) == 0, "%s", err.msg);
        CHECK(m.n_vertices == 6, "%u vertices, want 3 with and 3 without normals", m.n_vertices);
        for (uint32_t v = 0; v < m.n_vertices; v++) {
                const float *n = m.normals + 3 * v;

                if (n[1] != 0) {
                        given++;
                        CHECK_NEAR(n[1], 0.6, 1e-6);
                        CHECK_NEAR(n[2], 0.8, 1e-6);
                } else {
                        CHECK_NEAR(n[2], 1.0, 1e-6);
                }
        }
        CHECK(given == 3, "%u vertices with the file's normal, want 3", given);
        CHECK(mesh_validate(&m, "mixed", &err) == 0, "%s", err.msg);
        mesh_free(&m);
}

int main(int argc, char **argv)
{
        test_dir_init();
        test_obj_quad();
        test_ply_off();
        test_gltf();
        test_stl();
        test_broken();
        if (argc > 1) {
                test_femur(argv[1]);
                test_femur_normals(argv[1]);
        }
        test_stl_weld_smooth();
        test_weld_exact();
        test_normal_lengths();
        test_obj_partial_normals();
        test_transform();
        test_transform_far();
        test_smooth_weights();
        test_dir_cleanup();
        if (test_failures)
                fprintf(stderr, "%d check(s) failed\n", test_failures);
        return test_failures ? 1 : 0;
}
