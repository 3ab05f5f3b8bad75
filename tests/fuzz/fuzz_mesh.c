/* Fuzz target 3: mesh import (client/mesh.c over assimp).
 *
 * brdfctl imports meshes by path (assimp picks the importer from the file
 * extension), so the input is written to a file in a private directory
 * (on /dev/shm when there is one: no disk I/O per run) and imported with
 * mesh_import(). The first input byte picks the extension among the six
 * formats the client accepts, so one corpus covers every importer.
 *
 * Invariants (independent of the importer): an imported mesh is
 * non-empty, within the client's limits, every position and normal
 * finite, every index < n_vertices; mesh_validate() accepts it; normals,
 * bounds and transforms on it stay finite. A failed import leaves the
 * output untouched and says why. */
#include <errno.h>
#include <math.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "harness.h"
#include "mesh.h"

static const char *const exts[] = { "stl", "obj", "ply", "off", "gltf", "glb" };
static char dir[256];

static void remove_dir(void)
{
        if (dir[0])
                rmdir(dir);
}

int LLVMFuzzerInitialize(int *argc, char ***argv)
{
        const char *base = access("/dev/shm", W_OK) == 0 ? "/dev/shm" : "/tmp";

        snprintf(dir, sizeof(dir), "%s/brdfd-fuzz-mesh-XXXXXX", base);
        if (!mkdtemp(dir)) {
                perror("mkdtemp");
                abort();
        }
        atexit(remove_dir);
        return 0;
}

static int write_file(const char *path, const uint8_t *data, size_t size)
{
        FILE *f = fopen(path, "wb");
        size_t w;

        if (!f)
                return -errno;
        w = fwrite(data, 1, size, f);
        if (fclose(f) != 0 || w != size)
                return -EIO;
        return 0;
}

static void check_mesh(const struct brdfc_mesh *m, const char *path)
{
        struct core_error err = { 0 };
        double lo[3], hi[3];
        static const double M[9] = { 0, -2, 0, 2, 0, 0, 0, 0, 0.5 };
        static const double t[3] = { 1, 2, 3 };

        FUZZ_CHECK(m->n_vertices > 0 && m->n_triangles > 0, "%s: empty mesh accepted", path);
        FUZZ_CHECK(m->n_vertices <= MESH_MAX_VERTICES && m->n_triangles <= MESH_MAX_TRIANGLES,
                   "%s: %u vertices, %u triangles over the limits", path, m->n_vertices,
                   m->n_triangles);
        FUZZ_CHECK(m->positions && m->indices, "%s: arrays missing", path);
        for (uint64_t i = 0; i < 3ull * m->n_vertices; i++) {
                FUZZ_CHECK(isfinite(m->positions[i]), "%s: positions[%llu] not finite", path,
                           (unsigned long long)i);
                FUZZ_CHECK(!m->normals || isfinite(m->normals[i]), "%s: normals[%llu] not finite",
                           path, (unsigned long long)i);
        }
        for (uint64_t i = 0; i < 3ull * m->n_triangles; i++)
                FUZZ_CHECK(m->indices[i] < m->n_vertices, "%s: indices[%llu] = %u >= %u", path,
                           (unsigned long long)i, m->indices[i], m->n_vertices);
        FUZZ_CHECK(mesh_validate(m, path, &err) == 0, "%s: import result fails validation: %s",
                   path, err.msg);
        mesh_bounds(m, lo, hi);
        for (int k = 0; k < 3; k++)
                FUZZ_CHECK(lo[k] <= hi[k], "%s: bounds inverted on axis %d", path, k);
        /* A transform keeps the mesh valid (normals renormalized, or left
         * out when degenerate). Only for meshes with normals: without them
         * the client generates them first, which may fail legitimately. */
        if (m->normals) {
                mesh_transform((struct brdfc_mesh *)m, M, t);
                for (uint64_t i = 0; i < 3ull * m->n_vertices; i++)
                        FUZZ_CHECK(isfinite(m->positions[i]) && isfinite(m->normals[i]),
                                   "%s: not finite after mesh_transform", path);
        }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
        struct brdfc_mesh m, untouched;
        struct core_error err = { 0 };
        char path[320];
        int r;

        if (size < 1)
                return 0;
        snprintf(path, sizeof(path), "%s/input.%s", dir, exts[data[0] % 6]);
        if (write_file(path, data + 1, size - 1) < 0)
                return 0;
        memset(&m, 0x5a, sizeof(m));
        untouched = m;
        r = mesh_import(path, &m, &err);
        if (r == 0) {
                check_mesh(&m, path);
                mesh_free(&m);
        } else {
                FUZZ_CHECK(r < 0, "mesh_import returned %d", r);
                FUZZ_CHECK(memcmp(&m, &untouched, sizeof(m)) == 0,
                           "mesh_import touched its output on failure");
                FUZZ_CHECK(err.msg[0] != '\0', "mesh_import failed (%d) without a message", r);
        }
        unlink(path);
        return 0;
}
