/* Scene cache: content-addressed (SHA-256 of the canonical geometry),
 * bounded by a memory budget, least-recently-used eviction. Entries used by
 * a queued or running render are pinned and never evicted; a dropped or
 * evicted-while-pinned entry is unlinked at once and freed when its last
 * pin goes. Loop thread only.
 *
 * Ownership: storage is shared by content, access is not. Each entry holds
 * one reference per uid that uploaded it (with the groups of the uploading
 * connection); only those uids see the entry, plus the members of a
 * configured share group that an owner was a member of too. An entry whose
 * last reference is released is dropped. */
#ifndef BRDFD_CACHE_H
#define BRDFD_CACHE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/types.h>

#define SCENE_ID_BYTES 32
#define SCENE_ID_HEX (2 * SCENE_ID_BYTES + 1)

struct scene;

/* One uid's reference to a scene: the uploader's uid and the groups
 * (primary first) of the connection that made it. */
struct cache_owner {
        uid_t uid;
        gid_t *groups;
        uint32_t n_groups;
};

/* Who asks, for the access checks: uid, its groups (primary and
 * supplementary) and the configured share groups (scene_share_groups). */
struct cache_client {
        uid_t uid;
        const gid_t *groups;
        uint32_t n_groups;
        const gid_t *share_gids;
        uint32_t n_share_gids;
};

struct cache_entry {
        uint8_t id[SCENE_ID_BYTES];
        char hex[SCENE_ID_HEX];
        struct scene *scene;          /* the cache's reference */
        uint64_t bytes;
        uint64_t triangles;
        /* SHA-256 of the upload header (counts, has_normals, materials,
         * spheres): checks an UploadSceneBegin that claims this id. */
        uint8_t header_digest[SCENE_ID_BYTES];
        unsigned pins;
        bool linked;                  /* false: dropped, waits for its pins */
        struct cache_owner *owners;   /* one per uid, never empty while linked */
        uint32_t n_owners;
        struct cache_entry *prev, *next; /* LRU list, most recent first */
};

struct scene_cache {
        struct cache_entry *head, *tail;
        uint64_t bytes, budget;
        uint32_t count;
        uint64_t evictions;
};

void cache_init(struct scene_cache *c, uint64_t budget_bytes);
void cache_clear(struct scene_cache *c); /* frees unpinned entries; pinned ones are unlinked */

/* Finds by id, marks it most recently used. NULL if absent, or if `who`
 * (NULL: no check) may not see it: neither owns a reference nor is in a
 * share group with an owner. An entry `who` may not see is not
 * touched, so a probe neither reveals it nor keeps it from eviction. */
struct cache_entry *cache_lookup(struct scene_cache *c, const uint8_t id[SCENE_ID_BYTES],
                                 const struct cache_client *who);
bool cache_owned_by(const struct cache_entry *e, uid_t uid);
bool cache_visible(const struct cache_entry *e, const struct cache_client *who);
/* Gives who->uid a reference (no-op when it has one; its groups are
 * refreshed). -ENOMEM. */
int cache_ref(struct cache_entry *e, const struct cache_client *who);
/* Releases uid's reference; the last one drops the entry. False when uid
 * held none (nothing changes). */
bool cache_unref(struct scene_cache *c, struct cache_entry *e, uid_t uid);
/* Parses lowercase/uppercase hex; -EINVAL when not 64 hex digits. */
int cache_parse_id(const char *hex, uint8_t ret[SCENE_ID_BYTES]);
void cache_format_id(const uint8_t id[SCENE_ID_BYTES], char out[SCENE_ID_HEX]);

/* Inserts a scene (taking over the caller's reference to it) owned by
 * `who`. If the id is already there the new scene is freed, `who` gets a
 * reference to the existing entry and it is returned with *ret_existed =
 * true. Evicts LRU unpinned entries to fit the budget. -ENOMEM (the scene
 * stays the caller's). */
int cache_insert(struct scene_cache *c, const uint8_t id[SCENE_ID_BYTES], struct scene *scene,
                 const struct cache_client *who, struct cache_entry **ret, bool *ret_existed);

void cache_pin(struct cache_entry *e);
/* A render of it ended: its bytes are counted again (scene_extra_bytes:
 * what the render built on the scene), and the cache evicts to fit. */
void cache_unpin(struct scene_cache *c, struct cache_entry *e);
/* Removes from the cache whoever owns it (freed now, or when the last pin
 * goes): eviction and shutdown. */
void cache_drop(struct scene_cache *c, struct cache_entry *e);
/* Evicts LRU unpinned entries (each first losing its scene's extras)
 * until bytes <= budget (after a budget change). */
void cache_set_budget(struct scene_cache *c, uint64_t budget_bytes);

#endif
