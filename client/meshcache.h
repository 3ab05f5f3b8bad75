/* The persistent client-side mesh cache (docs/brdfctl.md, "Mesh cache").
 *
 * brdfctl keeps the arrays an import produced (positions, normals,
 * indices: what libbrdfclient sends, before the scene file's placement)
 * in $XDG_CACHE_HOME/brdfd (default ~/.cache/brdfd), one file per mesh
 * file and import options, so a repeated render of an unchanged scene
 * does not run assimp again. An entry is used only when the mesh file's
 * path, size, modification time and SHA-256 of its content all match what
 * the entry records; the content is hashed on every lookup (hashing a file
 * is far cheaper than importing it), so a file changed with its size and
 * mtime restored is imported again.
 *
 * Entries are written to a temporary file and renamed into place whole;
 * each carries its length and a SHA-256 of everything before its trailer,
 * so a truncated, corrupt or foreign entry is ignored, removed and the file
 * imported again. The directory is 0700, entries 0600. Its total size is
 * bounded (least recently used entries evicted first). Without a usable
 * directory brdfctl warns once and imports without a cache. */
#ifndef BRDFCTL_MESHCACHE_H
#define BRDFCTL_MESHCACHE_H

#include <stdbool.h>
#include <stdint.h>

#include "brdfclient.h"
#include "error.h"

/* Default bound on the cache directory's total size. */
#define MESH_CACHE_DEFAULT_MAX (256ull << 20)
/* The entry format version: in the key, so a brdfctl with another
 * version neither reads nor removes these entries. */
#define MESH_CACHE_VERSION 2u /* 2: per-vertex colours (issue 15.4) */

/* Everything besides the file that changes the imported arrays. */
struct mesh_import_opts {
        bool smooth; /* weld + area-weighted smooth normals ("smooth": true) */
};

/* What a lookup found (for --json and the tests). */
enum mesh_cache_outcome {
        MESH_CACHE_OFF,     /* no cache (disabled, no usable directory, a format not cached) */
        MESH_CACHE_HIT,
        MESH_CACHE_MISS,    /* no entry */
        MESH_CACHE_STALE,   /* an entry for another size, mtime or content */
        MESH_CACHE_CORRUPT, /* a bad entry: removed */
};

/* Configuration for the process (brdfctl's main and options; set before
 * any import). dir NULL: $XDG_CACHE_HOME/brdfd, else ~/.cache/brdfd.
 * max_bytes 0: no cache. The library's default is no cache;
 * mesh_cache_configure_env() turns it on as brdfctl documents:
 * BRDFCTL_CACHE_MAX (a size, 0 = off) or the default. */
void mesh_cache_configure(const char *dir, uint64_t max_bytes);
/* Reads BRDFCTL_CACHE_MAX; 0, or -EINVAL with err naming the bad value
 * (the cache then keeps its default). */
int mesh_cache_configure_env(struct core_error *err);
/* "256M", "1G", "1048576", "0": bytes, or -EINVAL. */
int mesh_cache_parse_size(const char *s, uint64_t *ret);
uint64_t mesh_cache_max_bytes(void);

/* Imports path as mesh_import does (then mesh_weld + mesh_smooth_normals
 * with o->smooth), through the cache: a valid entry gives the arrays
 * without assimp; otherwise the file is imported and an entry written.
 * *ret_outcome (may be NULL) says which. Cache failures never fail the
 * import: they are a miss (and a warning, once, for an unusable
 * directory). */
int mesh_import_cached(const char *path, const struct mesh_import_opts *o, struct brdfc_mesh *ret,
                       enum mesh_cache_outcome *ret_outcome, struct core_error *err);

/* The pieces, for tests: the entry file of path + o in the configured
 * directory (-ENOENT without a cache). */
int mesh_cache_entry_path(const char *path, const struct mesh_import_opts *o, char *buf, size_t size);
/* Evicts least recently used entries until the directory holds at most
 * max_bytes (and removes abandoned temporary files). */
void mesh_cache_evict(uint64_t max_bytes);
/* Total bytes of the entries in the cache directory. */
uint64_t mesh_cache_usage(void);

const char *mesh_cache_outcome_name(enum mesh_cache_outcome o);

/* The input log, for `brdfctl export --inputs` (docs/brdfctl.md): while
 * on, every import through mesh_import_cached records the path it was
 * given and the SHA-256 of the content the cache vouched for (a hit whose
 * hash matched, or an import whose file kept its size and mtime from the
 * hash before the import to its end). An import the cache does not vouch
 * for (no cache, a format it does not cache, a file changed meanwhile) or
 * any other input (mesh_cache_log_unvouched: a volume) makes the log
 * incomplete. Paths as given, duplicates kept out. */
struct mesh_input {
        char *path;
        uint8_t sha256[32];
};
void mesh_cache_log_inputs(bool on);
void mesh_cache_log_unvouched(void);
/* path is the same file as the logged path as (one inode, size and mtime:
 * a scene's second mesh of one file, copied, not imported again). off:
 * the log is freed and emptied. */
void mesh_cache_log_same(const char *path, const char *as);
/* The inputs logged so far; *ret_complete: none unvouched (and no
 * allocation failed). */
size_t mesh_cache_logged(const struct mesh_input **ret, bool *ret_complete);

#endif
