/* Scene cache: content-addressed (SHA-256 of the canonical geometry),
 * bounded by a memory budget, least-recently-used eviction. Entries used by
 * a queued or running render are pinned and never evicted; a dropped or
 * evicted-while-pinned entry is unlinked at once and freed when its last
 * pin goes. Loop thread only. */
#ifndef BRDFD_CACHE_H
#define BRDFD_CACHE_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define SCENE_ID_BYTES 32
#define SCENE_ID_HEX (2 * SCENE_ID_BYTES + 1)

struct scene;

struct cache_entry {
        uint8_t id[SCENE_ID_BYTES];
        char hex[SCENE_ID_HEX];
        struct scene *scene;          /* the cache's reference */
        uint64_t bytes;
        uint64_t triangles;
        unsigned pins;
        bool linked;                  /* false: dropped, waits for its pins */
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

/* Finds by id, marks it most recently used. NULL if absent. */
struct cache_entry *cache_lookup(struct scene_cache *c, const uint8_t id[SCENE_ID_BYTES]);
/* Parses lowercase/uppercase hex; -EINVAL when not 64 hex digits. */
int cache_parse_id(const char *hex, uint8_t ret[SCENE_ID_BYTES]);
void cache_format_id(const uint8_t id[SCENE_ID_BYTES], char out[SCENE_ID_HEX]);

/* Inserts a scene (taking over the caller's reference). If the id is
 * already there the new scene is freed and the existing entry returned
 * with *ret_existed = true. Evicts LRU unpinned entries to fit the budget.
 * -ENOMEM. */
int cache_insert(struct scene_cache *c, const uint8_t id[SCENE_ID_BYTES], struct scene *scene,
                 struct cache_entry **ret, bool *ret_existed);

void cache_pin(struct cache_entry *e);
void cache_unpin(struct scene_cache *c, struct cache_entry *e);
/* Removes from the cache (freed now, or when the last pin goes). */
void cache_drop(struct scene_cache *c, struct cache_entry *e);
/* Evicts LRU unpinned entries until bytes <= budget (after a budget change). */
void cache_set_budget(struct scene_cache *c, uint64_t budget_bytes);

#endif
