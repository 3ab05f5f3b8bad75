/* Mesh file headers checked before assimp (reliability findings 3, 4, 6):
 * PLY headers against the PLY grammar, header counts against the file size
 * and the client's limits, and non-finite normals. Expected outcomes come
 * from how each file is built: a header that breaks the grammar, a count
 * the file cannot hold, a valid file in every PLY encoding. A regression
 * of finding 3 hangs this test, and meson's timeout fails it. */
#include <errno.h>
#include <math.h>
#include <stdint.h>

#include "mesh.h"
#include "testutil.h"

#define TET_ASCII_DATA "0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"
#define PLY_XYZ "property float x\nproperty float y\nproperty float z\n"
#define PLY_FACE "element face 4\nproperty list uchar int vertex_indices\n"

/* Imports and checks failure, untouched output and the message's parts. */
static void expect_fail(const char *path, int code, const char *needle1, const char *needle2)
{
        struct brdfc_mesh m, untouched;
        struct core_error err = { 0 };
        int r;

        memset(&m, 0x5a, sizeof(m));
        untouched = m;
        r = mesh_import(path, &m, &err);
        CHECK(r < 0, "%s accepted", path);
        if (r == 0) {
                mesh_free(&m);
                return;
        }
        CHECK(code == 0 || r == code, "%s: returned %d, expected %d (%s)", path, r, code, err.msg);
        CHECK(memcmp(&m, &untouched, sizeof(m)) == 0, "%s: output touched on failure", path);
        CHECK_MSG(err.msg, strrchr(path, '/') + 1);
        CHECK_MSG(err.msg, needle1);
        if (needle2)
                CHECK_MSG(err.msg, needle2);
}

/* A tetrahedron with corners 0, x, y, z: 4 triangles, bounds [0,1]^3. */
static void expect_tet(const char *path)
{
        struct core_error err = { 0 };
        struct brdfc_mesh m;
        double lo[3], hi[3];

        memset(&m, 0, sizeof(m));
        CHECK(mesh_import(path, &m, &err) == 0, "%s: %s", path, err.msg);
        if (m.n_vertices == 0)
                return;
        CHECK(m.n_triangles == 4, "%s: %u triangles", path, m.n_triangles);
        mesh_bounds(&m, lo, hi);
        for (int k = 0; k < 3; k++) {
                CHECK_NEAR(lo[k], 0.0, 0.0);
                CHECK_NEAR(hi[k], 1.0, 0.0);
        }
        mesh_free(&m);
}

/* The two fuzz reproducers of finding 3 (tests/fuzz/regress/mesh/, less
 * their first byte): each hung assimp 5.2's PLY reader forever. */
static void test_ply_hangs(void)
{
        static const char hang1[] = "ply\nformat ascii 1.0\nelemen8t vertex 3\n" PLY_XYZ
                                    "element face 1\nproperty list uch\n1 0 0\n0 1 0\n3 0 1 2\n";
        static const char hang2[] = "ply\nformat ascii 1.0\nelement vertex 3\n" PLY_XYZ
                                    "element face 0\nproperty list OFF\0\0\0\0\0\0\0\0\0( 0 0\xee\xcf\xdf 0 xgl0\n"
                                    "3 0 \n0 0 0\n1 0 0\n0 1 0\nR 0 1 2\n";

        expect_fail(write_tmp("hang1.ply", hang1, 0), -EINVAL, "PLY header line 3",
                    "unknown keyword \"elemen8t\"");
        expect_fail(write_tmp("hang2.ply", hang2, sizeof(hang2) - 1), -EINVAL, "PLY header line 8",
                    "byte 0x00 is not text");
}

/* A .glb or .gltf name on other content: two assimp importers claim each
 * extension, and when both decline, assimp sniffs every importer; its PLY
 * reader claims "ply" anywhere in the first 200 bytes and hung on these
 * broken headers (the fuzz-mesh timeouts in tests/fuzz/regress/mesh/
 * glb-sniffed-ply-hang and gltf-sniffed-ply-hang, less their first byte).
 * Refused by name, at once; a regression hangs this test. */
static void test_gltf_content(void)
{
        static const char ply1[] = "ply\nformat ascii 1.0\nelem\nproperty float y\nproper\xff"
                                   "e 1\npro \n3 0 1 2\n";
        static const char ply2[] = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                                   "property flo[t y\nprod_header\n 000 \n1 0 0\n0 1 0\n3 0 1 2\n";
        /* The smallest valid glTF: one triangle, its buffer inline. */
        static const char tri[] =
                " \n{\"asset\":{\"version\":\"2.0\"},\"scene\":0,\"scenes\":[{\"nodes\":[0]}],"
                "\"nodes\":[{\"mesh\":0}],\"meshes\":[{\"primitives\":[{\"attributes\":{\"POSITION\":0}}]}],"
                "\"buffers\":[{\"byteLength\":36,\"uri\":\"data:application/octet-stream;base64,"
                "AAAAAAAAAAAAAAAAAACAPwAAAAAAAAAAAAAAAAAAgD8AAAAA\"}],"
                "\"bufferViews\":[{\"buffer\":0,\"byteLength\":36}],"
                "\"accessors\":[{\"bufferView\":0,\"componentType\":5126,\"count\":3,\"type\":\"VEC3\","
                "\"min\":[0,0,0],\"max\":[1,1,0]}]}";
        struct core_error err = { 0 };
        struct brdfc_mesh m;

        expect_fail(write_tmp("sniff1.glb", ply1, 0), -EINVAL, "not a binary glTF file",
                    "does not start with \"glTF\"");
        expect_fail(write_tmp("sniff2.gltf", ply2, 0), -EINVAL, "not a glTF file", "starting with '{'");
        expect_fail(write_tmp("sniff3.glb", "glT", 0), -EINVAL, "not a binary glTF file", NULL);
        expect_fail(write_tmp("sniff4.gltf", "ply\n{}", 0), -EINVAL, "not a glTF file", NULL);
        /* White space before the object is JSON. */
        memset(&m, 0, sizeof(m));
        CHECK(mesh_import(write_tmp("tri.gltf", tri, 0), &m, &err) == 0, "tri.gltf: %s", err.msg);
        CHECK(m.n_vertices == 3 && m.n_triangles == 1, "tri.gltf: %u vertices, %u triangles",
              m.n_vertices, m.n_triangles);
        mesh_free(&m);
}

/* Valid files in every encoding, with comments, obj_info and CRLF: the
 * check must not reject what assimp reads. */
static void test_ply_valid(void)
{
        static const char crlf[] = "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nobj_info tet\r\n"
                                   "element vertex 4\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n"
                                   "element face 4\r\nproperty list uchar int vertex_indices\r\nend_header\r\n"
                                   "0 0 0\r\n1 0 0\r\n0 1 0\r\n0 0 1\r\n3 0 2 1\r\n3 0 1 3\r\n3 0 3 2\r\n3 1 2 3\r\n";
        /* Smallest text a valid file can have, no newline at the end: the
         * size bound (2 bytes per value) must still let it through. */
        static const char tight[] = "ply\nformat ascii 1.0\nelement vertex 4\n" PLY_XYZ PLY_FACE
                                    "end_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3";
        static const float v[4][3] = { { 0, 0, 0 }, { 1, 0, 0 }, { 0, 1, 0 }, { 0, 0, 1 } };
        static const int32_t f[4][3] = { { 0, 2, 1 }, { 0, 1, 3 }, { 0, 3, 2 }, { 1, 2, 3 } };

        expect_tet(write_tmp("crlf.ply", crlf, 0));
        expect_tet(write_tmp("tight.ply", tight, 0));
        for (int big = 0; big < 2; big++) {
                char buf[1024];
                size_t n = (size_t)snprintf(buf, sizeof(buf),
                                            "ply\nformat binary_%s_endian 1.0\nelement vertex 4\n" PLY_XYZ PLY_FACE
                                            "end_header\n",
                                            big ? "big" : "little");

                for (int i = 0; i < 4; i++)
                        for (int k = 0; k < 3; k++) {
                                uint32_t u;

                                memcpy(&u, &v[i][k], 4);
                                u = big ? __builtin_bswap32(u) : u;
                                memcpy(buf + n, &u, 4), n += 4;
                        }
                for (int i = 0; i < 4; i++) {
                        buf[n++] = 3;
                        for (int k = 0; k < 3; k++) {
                                uint32_t u = (uint32_t)f[i][k];

                                u = big ? __builtin_bswap32(u) : u;
                                memcpy(buf + n, &u, 4), n += 4;
                        }
                }
                expect_tet(write_tmp(big ? "be.ply" : "le.ply", buf, n));
        }
}

/* Headers that break the grammar, each named in the message. */
static void test_ply_grammar(void)
{
        static const struct {
                const char *file, *needle;
        } cases[] = {
                { "plx\nformat ascii 1.0\nend_header\n", "line 1: want \"ply\"" },
                { "ply\nelement vertex 4\n" PLY_XYZ "end_header\n" TET_ASCII_DATA, "element before the format line" },
                { "ply\nformat ascii 2.0\nend_header\n", "line 2: want \"format" },
                { "ply\nformat utf8 1.0\nend_header\n", "unknown format \"utf8\"" },
                { "ply\nformat ascii 1.0\nformat ascii 1.0\nend_header\n", "a second format line" },
                { "ply\nformat ascii 1.0\nproperty float x\nend_header\n", "property before any element" },
                { "ply\nformat ascii 1.0\nelement vertex 4\nproperty flaot x\nend_header\n",
                  "unknown property type \"flaot\"" },
                { "ply\nformat ascii 1.0\nelement vertex 4\n" PLY_XYZ
                  "element face 4\nproperty list float int vertex_indices\nend_header\n" TET_ASCII_DATA,
                  "list count type \"float\" is not an integer type" },
                { "ply\nformat ascii 1.0\nelement vertex -4\n" PLY_XYZ "end_header\n" TET_ASCII_DATA,
                  "count \"-4\" is not a number" },
                { "ply\nformat ascii 1.0\nelement vertex 4\n" PLY_XYZ, "no end_header" },
                { "ply\nformat ascii 1.0\nelement vertex 4\n" PLY_XYZ "\nend_header\n" TET_ASCII_DATA,
                  "line 7: blank line" },
                { "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x extra\nend_header\n",
                  "want \"property <type> <name>\"" },
                { "ply\nformat ascii 1.0\nelement vertex 4\n" PLY_XYZ "element face 4\nend_header\n" TET_ASCII_DATA,
                  "face: 4 entries with no properties" },
                { "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\xc3\xa9\nend_header\n",
                  "byte 0xc3 is not ASCII text" },
        };

        for (size_t i = 0; i < sizeof(cases) / sizeof(cases[0]); i++) {
                char name[32];

                snprintf(name, sizeof(name), "grammar%zu.ply", i);
                expect_fail(write_tmp(name, cases[i].file, 0), -EINVAL, cases[i].needle, NULL);
        }
}

/* Counts the file cannot hold: rejected before assimp allocates them. */
static void test_counts(void)
{
        /* 4e9 vertices of at least 6 bytes each in a file of ~170 bytes. */
        expect_fail(write_tmp("absurd.ply",
                              "ply\nformat ascii 1.0\nelement vertex 4000000000\n" PLY_XYZ PLY_FACE
                              "end_header\n" TET_ASCII_DATA,
                              0),
                    -EINVAL, "vertex: 4000000000 entries", NULL);
        /* 100 binary vertices need 1200 bytes; 4 vertices and 4 faces are
         * 100. */
        {
                char buf[512];
                size_t n = (size_t)snprintf(buf, sizeof(buf),
                                            "ply\nformat binary_little_endian 1.0\nelement vertex 100\n" PLY_XYZ
                                            PLY_FACE "end_header\n");

                memset(buf + n, 0, 100);
                expect_fail(write_tmp("short.ply", buf, n + 100), -EINVAL, "vertex: 100 entries",
                            "at least 12 bytes each");
        }
        /* The OFF of finding 4 (tests/faults/data/absurd-counts.off). */
        expect_fail(write_tmp("absurd.off", "OFF\n4000000000 4000000000 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", 0),
                    -E2BIG, "4000000000 vertices", "limit of 16777216");
        /* Within the limits, but 100 vertices cannot fit in 40 bytes. */
        expect_fail(write_tmp("short.off", "OFF\n100 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", 0), -EINVAL,
                    "100 vertices and 1 faces", "at least 602 bytes");
        /* Issue 13.15: a negative index is named as written, not as
         * strtoul's 18446744073709551615. */
        expect_fail(write_tmp("neg.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n", 0), -EINVAL,
                    "face 0: index -1 is negative", NULL);
        /* The tightest valid OFF (no final newline) passes. */
        expect_tet(write_tmp("tight.off", "OFF\n4 4 0\n" TET_ASCII_DATA "\n", 0));
        {
                static const char t[] = "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3";

                expect_tet(write_tmp("tight2.off", t, 0));
        }
}

/* Finding 6: NaN or infinite normals in a file are an error; zero ones
 * mean "none given" and are replaced by the smooth normal, which for a
 * counter-clockwise triangle in z = 0 is +z. */
static void test_normals(void)
{
        static const char tri[] = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
        char buf[256];
        struct core_error err = { 0 };
        struct brdfc_mesh m;

        snprintf(buf, sizeof(buf), "%svn nan nan nan\nf 1//1 2//1 3//1\n", tri);
        expect_fail(write_tmp("nan-normal.obj", buf, 0), -EINVAL, "vertex 0: normal is NaN", NULL);
        snprintf(buf, sizeof(buf), "%svn 0 0 1\nvn 1e999 0 0\nf 1//1 2//1 3//2\n", tri);
        expect_fail(write_tmp("inf-normal.obj", buf, 0), -EINVAL, "vertex 2: normal is infinite", NULL);
        snprintf(buf, sizeof(buf), "%svn 0 0 0\nf 1//1 2//1 3//1\n", tri);
        memset(&m, 0, sizeof(m));
        CHECK(mesh_import(write_tmp("zero-normal.obj", buf, 0), &m, &err) == 0, "%s", err.msg);
        for (uint32_t v = 0; v < m.n_vertices; v++) {
                CHECK_NEAR(m.normals[3 * v + 0], 0.0, 1e-6);
                CHECK_NEAR(m.normals[3 * v + 1], 0.0, 1e-6);
                CHECK_NEAR(m.normals[3 * v + 2], 1.0, 1e-6);
        }
        CHECK(m.n_vertices == 3, "%u vertices", m.n_vertices);
        mesh_free(&m);
}

int main(void)
{
        test_dir_init();
        test_ply_hangs();
        test_gltf_content();
        test_ply_valid();
        test_ply_grammar();
        test_counts();
        test_normals();
        test_dir_cleanup();
        if (test_failures)
                fprintf(stderr, "%d check(s) failed\n", test_failures);
        return test_failures ? 1 : 0;
}
