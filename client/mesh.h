/* Client-side triangle meshes: import with assimp, validation, transforms.
 *
 * The daemon takes meshes as plain arrays (positions, normals, indices), so
 * every file format is the client's business: assimp reads STL, OBJ, PLY,
 * OFF and glTF, we flatten its node graph into one array mesh, generate
 * smooth normals where the file has none, and validate what we send (finite
 * numbers, indices in range, triangles only, within the limits). Headers
 * (PLY grammar, OFF/PLY counts) are checked before assimp sees a file, and
 * assimp runs in a child process with a time limit. */
#ifndef BRDFCTL_MESH_H
#define BRDFCTL_MESH_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "brdfclient.h"
#include "error.h"

/* Limits on what one mesh file may bring. The daemon has its own limits;
 * these catch a runaway file before it is read into memory twice. */
#define MESH_FILE_MAX_BYTES (512ull << 20)
#define MESH_MAX_VERTICES (16u << 20)
#define MESH_MAX_TRIANGLES (32u << 20)

/* Milliseconds an import may take (plus a second per MiB of file) before
 * its child process is killed: a defence against importer hangs. */
#define MESH_IMPORT_TIME_LIMIT_MS 30000u

/* Reads the mesh file at path into *ret (all of the file's meshes merged,
 * node transforms applied). On failure *ret is untouched and err names the
 * file and what is wrong ("femur.off: vertex 17: position is NaN"). */
int mesh_import(const char *path, struct brdfc_mesh *ret, struct core_error *err);

/* mesh_import runs assimp in a forked child, killed after ms milliseconds
 * (plus a second per MiB of file): an importer hang or crash becomes an
 * error ("femur.ply: import took longer than the limit of 30.000 s"). 0
 * imports in the calling process (for a fuzzer, which needs assimp's
 * coverage in its own process). Default MESH_IMPORT_TIME_LIMIT_MS. Only
 * a single-threaded process forks (a child of a threaded one can inherit a
 * lock held for ever); with several threads the import runs in process.
 * Not thread-safe: set it before any import. */
void mesh_import_set_time_limit(unsigned ms);

/* The importer child can also be an executable, started with posix_spawn
 * as `exe __import-mesh PARENT_PID PATH` (brdfctl passes /proc/self/exe;
 * its main() hands that mode to mesh_import_helper_main). Unlike fork,
 * that is safe in a process with threads, so every import of such a
 * process gets the time limit, and imports run in parallel. NULL: no
 * helper (the default). Set it before any import. */
#define MESH_IMPORT_HELPER_ARG "__import-mesh"
void mesh_import_set_helper(const char *exe);
/* main() of the helper mode: imports argv[3] and writes the answer to fd
 * 3; never returns except for a bad command line (exit code 2). */
int mesh_import_helper_main(int argc, char **argv);

/* fn (e.g. "a SIGINT or SIGTERM arrived") is polled, at least every
 * 100 ms, while an import or a scene read from a pipe waits: when it
 * returns true the importer is killed and the import fails with
 * -ECANCELED. NULL: never. Set it before any import. */
void mesh_import_set_cancel(bool (*fn)(void));
bool mesh_import_cancelled(void);

/* Checks finite positions/normals, unit normals (to 1e-3), colours (if
 * any) in [0, 1], indices < n_vertices, non-empty, within limits. what
 * names the mesh in messages. */
int mesh_validate(const struct brdfc_mesh *m, const char *what, struct core_error *err);

/* Replaces every normal by the area-weighted average of the normals of
 * the vertex's triangles (computed in double), normalized. A vertex with no
 * triangle of non-zero area (it is never shaded) gets +z. Vertices are not
 * welded: on a mesh with a vertex per face corner (STL) call mesh_weld
 * first, or each normal is just its face's. */
int mesh_smooth_normals(struct brdfc_mesh *m, struct core_error *err);

/* What mesh_import does to a file's normals: a finite non-zero normal is
 * scaled to unit length (exporters write lengths like 100 or 0.866); a zero
 * or non-finite one (a file without normals, an STL exporter's zero facet
 * normals) is generated as in mesh_smooth_normals, the others are kept.
 * NaN or infinite normals in a file are rejected before this by the import;
 * here they only come from assimp's transform of a zero normal. */
int mesh_fix_normals(struct brdfc_mesh *m, struct core_error *err);

/* Welds vertices at exactly equal positions (no tolerance; -0 equals +0)
 * into the lowest-indexed one of them, keeping the vertex order otherwise,
 * and rewrites the indices. The kept vertex keeps its normal and colour. Positions
 * must be finite (mesh_import checks them). */
int mesh_weld(struct brdfc_mesh *m, struct core_error *err);

/* Axis-aligned bounds of the vertices (origin + positions, in double);
 * the mesh must not be empty. */
void mesh_bounds(const struct brdfc_mesh *m, double lo[3], double hi[3]);

/* Applies p' = M p + t to the vertices and the inverse transpose of M to
 * the normals (renormalized). M is row-major 3x3. The placed vertices are
 * computed in double and stored by mesh_set_positions (a far mesh keeps
 * float precision relative to its centre). 0 or -ENOMEM (then m is
 * unchanged). */
int mesh_transform(struct brdfc_mesh *m, const double M[9], const double t[3]);

/* The rule for a mesh origin (docs/scene-format.md "Precision far from
 * zero"): a mesh whose vertices span [lo, hi] relative to o is sent
 * relative to its bounding-box centre (*ret_centre, relative to o) when
 * that centre lies farther from zero, on some axis, than the box's largest
 * edge; nearer meshes are sent in world coordinates, as before v1.3 (their
 * float32 error is at most about twice that of centred coordinates). */
bool mesh_origin_wanted(const double lo[3], const double hi[3], const double o[3], double ret_centre[3]);

/* Stores vertices at o + q (q: 3 doubles per vertex) into m's float
 * positions and m->origin by that rule. */
void mesh_set_positions(struct brdfc_mesh *m, const double *q, const double o[3]);

/* A deep copy of src (its arrays duplicated): 0 or -ENOMEM. */
int mesh_copy(const struct brdfc_mesh *src, struct brdfc_mesh *ret);

void mesh_free(struct brdfc_mesh *m);

#endif
