#include "cache.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>

#include "log.h"
#include "scene.h"

/* A linear LRU list: the budget bounds the number of scenes to what fits
 * in memory (hundreds at most), and a lookup is dwarfed by the render it
 * precedes. */

void cache_init(struct scene_cache *c, uint64_t budget_bytes)
{
        memset(c, 0, sizeof(*c));
        c->budget = budget_bytes;
}

static void unlink_entry(struct scene_cache *c, struct cache_entry *e)
{
        if (e->prev)
                e->prev->next = e->next;
        else
                c->head = e->next;
        if (e->next)
                e->next->prev = e->prev;
        else
                c->tail = e->prev;
        e->prev = e->next = NULL;
        e->linked = false;
        c->bytes -= e->bytes;
        c->count--;
}

static void link_front(struct scene_cache *c, struct cache_entry *e)
{
        e->prev = NULL;
        e->next = c->head;
        if (c->head)
                c->head->prev = e;
        c->head = e;
        if (!c->tail)
                c->tail = e;
        e->linked = true;
        c->bytes += e->bytes;
        c->count++;
}

static void entry_free(struct cache_entry *e)
{
        for (uint32_t i = 0; i < e->n_owners; i++)
                free(e->owners[i].groups);
        free(e->owners);
        scene_free(e->scene);
        free(e);
}

static struct cache_owner *owner_find(const struct cache_entry *e, uid_t uid)
{
        for (uint32_t i = 0; i < e->n_owners; i++)
                if (e->owners[i].uid == uid)
                        return &e->owners[i];
        return NULL;
}

bool cache_owned_by(const struct cache_entry *e, uid_t uid)
{
        return owner_find(e, uid) != NULL;
}

static bool in_groups(const gid_t *groups, uint32_t n, gid_t gid)
{
        for (uint32_t i = 0; i < n; i++)
                if (groups[i] == gid)
                        return true;
        return false;
}

/* A share group is tested against the groups each owner had when it
 * uploaded, so a reload that names a group shares the scenes its members
 * uploaded before, and a caller's membership is the one of its own
 * connection (SO_PEERGROUPS at connect). */
bool cache_visible(const struct cache_entry *e, const struct cache_client *who)
{
        if (!who || cache_owned_by(e, who->uid))
                return true;
        for (uint32_t g = 0; g < who->n_share_gids; g++) {
                gid_t gid = who->share_gids[g];

                if (!in_groups(who->groups, who->n_groups, gid))
                        continue;
                for (uint32_t i = 0; i < e->n_owners; i++)
                        if (in_groups(e->owners[i].groups, e->owners[i].n_groups, gid))
                                return true;
        }
        return false;
}

int cache_ref(struct cache_entry *e, const struct cache_client *who)
{
        struct cache_owner *o = owner_find(e, who->uid), *arr;
        gid_t *groups = NULL;

        if (who->n_groups) {
                groups = malloc(who->n_groups * sizeof(*groups));
                if (!groups)
                        return -ENOMEM;
                memcpy(groups, who->groups, who->n_groups * sizeof(*groups));
        }
        if (!o) {
                arr = realloc(e->owners, (e->n_owners + 1) * sizeof(*arr));
                if (!arr) {
                        free(groups);
                        return -ENOMEM;
                }
                e->owners = arr;
                o = &arr[e->n_owners++];
                o->uid = who->uid;
                o->groups = NULL;
        }
        free(o->groups);
        o->groups = groups;
        o->n_groups = who->n_groups;
        return 0;
}

bool cache_unref(struct scene_cache *c, struct cache_entry *e, uid_t uid)
{
        struct cache_owner *o = owner_find(e, uid);

        if (!o)
                return false;
        free(o->groups);
        *o = e->owners[--e->n_owners];
        if (e->n_owners == 0) {
                log_info("cache: scene %s dropped by its last owner (uid %u)", e->hex,
                         (unsigned)uid);
                cache_drop(c, e);
        }
        return true;
}

void cache_drop(struct scene_cache *c, struct cache_entry *e)
{
        if (e->linked)
                unlink_entry(c, e);
        if (e->pins == 0)
                entry_free(e);
}

void cache_clear(struct scene_cache *c)
{
        while (c->head)
                cache_drop(c, c->head);
}

int cache_parse_id(const char *hex, uint8_t ret[SCENE_ID_BYTES])
{
        uint8_t id[SCENE_ID_BYTES];

        if (strlen(hex) != 2 * SCENE_ID_BYTES)
                return -EINVAL;
        for (int i = 0; i < 2 * SCENE_ID_BYTES; i++) {
                char ch = hex[i];
                int v;

                if (ch >= '0' && ch <= '9')
                        v = ch - '0';
                else if (ch >= 'a' && ch <= 'f')
                        v = ch - 'a' + 10;
                else if (ch >= 'A' && ch <= 'F')
                        v = ch - 'A' + 10;
                else
                        return -EINVAL;
                if (i % 2 == 0)
                        id[i / 2] = (uint8_t)(v << 4);
                else
                        id[i / 2] |= (uint8_t)v;
        }
        memcpy(ret, id, SCENE_ID_BYTES);
        return 0;
}

void cache_format_id(const uint8_t id[SCENE_ID_BYTES], char out[SCENE_ID_HEX])
{
        static const char digits[] = "0123456789abcdef";

        for (int i = 0; i < SCENE_ID_BYTES; i++) {
                out[2 * i] = digits[id[i] >> 4];
                out[2 * i + 1] = digits[id[i] & 15];
        }
        out[2 * SCENE_ID_BYTES] = '\0';
}

struct cache_entry *cache_lookup(struct scene_cache *c, const uint8_t id[SCENE_ID_BYTES],
                                 const struct cache_client *who)
{
        for (struct cache_entry *e = c->head; e; e = e->next)
                if (memcmp(e->id, id, SCENE_ID_BYTES) == 0) {
                        if (!cache_visible(e, who))
                                return NULL;
                        if (e != c->head) {
                                unlink_entry(c, e);
                                link_front(c, e);
                        }
                        return e;
                }
        return NULL;
}

/* An entry's bytes: its scene and what renders built on it since (clip
 * variant, material sub-scenes: scene_extra_bytes), which change only
 * while a render of it runs, so they are counted again when one ends
 * (cache_unpin) and before eviction. */
static void recount(struct scene_cache *c, struct cache_entry *e)
{
        uint64_t b = scene_memory_bytes(e->scene) + scene_extra_bytes(e->scene);

        if (e->linked)
                c->bytes = c->bytes - e->bytes + b;
        e->bytes = b;
}

/* Until `extra` more bytes fit the budget, skipping pinned entries: first
 * what renders built on the scenes (dropped from the LRU end; the next
 * render that needs one builds it again: one BVH build, tens of ms), then
 * whole scenes from the LRU end (each costs its client a re-upload, seconds
 * for a large mesh). So two studies viewed in turn under a tight budget
 * rebuild their clip structures, not re-upload each other. */
static void evict_for(struct scene_cache *c, uint64_t extra)
{
        for (struct cache_entry *e = c->tail; e && c->bytes + extra > c->budget; e = e->prev) {
                if (e->pins)
                        continue;
                recount(c, e);
                if (e->bytes > scene_memory_bytes(e->scene)) {
                        log_info("cache: scene %s: dropping its clip variant and sub-scenes (%llu bytes)", e->hex,
                                 (unsigned long long)scene_release_extras(e->scene));
                        recount(c, e);
                }
        }
        for (struct cache_entry *e = c->tail; e && c->bytes + extra > c->budget;) {
                struct cache_entry *prev = e->prev;

                if (e->pins == 0) {
                        log_info("cache: evicting scene %s (%llu bytes)", e->hex, (unsigned long long)e->bytes);
                        c->evictions++;
                        cache_drop(c, e);
                }
                e = prev;
        }
}

int cache_insert(struct scene_cache *c, const uint8_t id[SCENE_ID_BYTES], struct scene *scene,
                 const struct cache_client *who, struct cache_entry **ret, bool *ret_existed)
{
        struct cache_entry *e = cache_lookup(c, id, NULL);

        if (e) {
                /* Same content from another uid: it had the data, so it
                 * gets its own reference to the one stored copy. */
                if (cache_ref(e, who) < 0)
                        return -ENOMEM;
                scene_free(scene);
                *ret = e;
                *ret_existed = true;
                return 0;
        }
        e = calloc(1, sizeof(*e));
        if (!e)
                return -ENOMEM;
        memcpy(e->id, id, SCENE_ID_BYTES);
        cache_format_id(id, e->hex);
        e->scene = scene;
        e->bytes = scene_memory_bytes(scene);
        e->triangles = scene_get_stats(scene)->triangles;
        if (cache_ref(e, who) < 0) {
                free(e);
                return -ENOMEM;
        }
        evict_for(c, e->bytes);
        link_front(c, e);
        *ret = e;
        *ret_existed = false;
        return 0;
}

void cache_pin(struct cache_entry *e)
{
        e->pins++;
}

void cache_unpin(struct scene_cache *c, struct cache_entry *e)
{
        if (--e->pins == 0 && !e->linked) {
                entry_free(e);
                return;
        }
        if (!e->linked)
                return;
        recount(c, e);
        if (c->bytes > c->budget)
                evict_for(c, 0);
}

void cache_set_budget(struct scene_cache *c, uint64_t budget_bytes)
{
        c->budget = budget_bytes;
        evict_for(c, 0);
}
