/* assimp's part of a mesh import (client/mesh_assimp.c), behind a C
 * interface without assimp's headers: mesh.c does the header checks and
 * the COFF rewrite before it, the normals and validation after it.
 *
 * brdfctl loads it as the module brdfctl-assimp.so in the importer child
 * only (client/modules.c): a warm render of cached meshes never imports,
 * and assimp's libraries (libassimp, draco, minizip, libstdc++) cost every
 * process start their loading and relocation (docs/brdfctl.md "Mesh
 * cache"). The test programs link mesh_assimp.c directly. */
#ifndef BRDFCTL_MESH_ASSIMP_H
#define BRDFCTL_MESH_ASSIMP_H

#include <stddef.h>

#include "brdfclient.h"
#include "error.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Imports path with assimp (or, when text is not NULL, the OFF text
 * text[0..len) in its place), checks the raw import (finite positions
 * and normals, colours in [0, 1], indices in range), triangulates, joins
 * identical vertices, applies node transforms, and flattens every mesh of
 * the file into *ret (malloc'ed arrays; a vertex without a normal gets a
 * zero one; colours only when the file has them). name names the file in
 * messages. On failure *ret is untouched. */
int mesh_assimp_read(const char *path, const void *text, size_t len, const char *name,
                     struct brdfc_mesh *ret, struct core_error *err);

/* What brdfctl-assimp.so exports (client/modules.c). */
struct mesh_assimp_module {
        int (*read)(const char *path, const void *text, size_t len, const char *name, struct brdfc_mesh *ret,
                    struct core_error *err);
};
#define MESH_ASSIMP_MODULE_SYMBOL "brdfctl_assimp_module"

#ifdef __cplusplus
}
#endif

#endif
