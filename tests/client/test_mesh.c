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
        CHECK_NEAR(pos[3], 3.0, 1e-6);
        CHECK_NEAR(pos[4], 2.0, 1e-6);
        CHECK_NEAR(pos[5], 3.0, 1e-6);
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

int main(int argc, char **argv)
{
        test_dir_init();
        test_obj_quad();
        test_ply_off();
        test_gltf();
        test_stl();
        test_broken();
        if (argc > 1)
                test_femur(argv[1]);
        test_transform();
        test_smooth_weights();
        test_dir_cleanup();
        if (test_failures)
                fprintf(stderr, "%d check(s) failed\n", test_failures);
        return test_failures ? 1 : 0;
}
