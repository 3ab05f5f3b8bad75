/* The persistent mesh cache (meshcache.h, docs/brdfctl.md "Mesh cache").
 *
 * Entry file: DIR/<key>.mesh, key = hex SHA-256 of (format version, the
 * mesh file's real path, the import options). Layout, little-endian:
 *
 *   0   magic "BRDFMSH\n"
 *   8   u32 version (MESH_CACHE_VERSION)
 *   12  u32 header bytes (HDR_BYTES)
 *   16  u64 entry bytes (the whole file, trailer included)
 *   24  u8[32] key (the binary SHA-256 the file is named after)
 *   56  u8[32] SHA-256 of the mesh file's content when it was imported
 *   88  i64 mesh file size, 96 i64 mtime seconds, 104 i64 mtime nanoseconds
 *   112 u32 n_vertices, 116 u32 n_triangles, 120 u32 n_arrays (<= MAX_ARRAYS)
 *   124 u32 reserved (0)
 *   128 MAX_ARRAYS x { u32 kind, u32 reserved (0), u64 bytes }
 *   HDR_BYTES  the arrays, in table order, each its exact bytes
 *   end - 32   SHA-256 of everything before it
 *
 * Kinds: 1 positions (float32 x 3 per vertex), 2 normals (float32 x 3 per
 * vertex), 3 indices (uint32 x 3 per triangle), 4 per-vertex colours
 * (float32 x 3 per vertex, from version 2: a version-1 entry never has
 * them, even for a file with colours, so it is not used). An unknown kind, a length that does
 * not follow from the counts, a short file or a checksum mismatch makes
 * the entry corrupt: it is removed and never used. */
#include "meshcache.h"

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <pwd.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <time.h>
#include <unistd.h>

#include <nettle/sha2.h>

#include "mesh.h"

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "cache entries are little-endian: add byte swapping for this host"
#endif

#define MAGIC "BRDFMSH\n"
#define MAX_ARRAYS 4u
#define HDR_BYTES (128u + 16u * MAX_ARRAYS)
#define TRAILER_BYTES SHA256_DIGEST_SIZE
#define ENTRY_SUFFIX ".mesh"
#define TMP_PREFIX "tmp-"
/* A temporary file older than this was left by a process that died. */
#define TMP_ABANDONED_SEC 600

enum { KIND_POSITIONS = 1, KIND_NORMALS = 2, KIND_INDICES = 3, KIND_COLORS = 4 };

struct array_desc {
        uint32_t kind;
        uint32_t reserved;
        uint64_t bytes;
};

struct header {
        char magic[8];
        uint32_t version;
        uint32_t header_bytes;
        uint64_t entry_bytes;
        uint8_t key[32];
        uint8_t content[32];
        int64_t src_size;
        int64_t src_mtime_sec;
        int64_t src_mtime_nsec;
        uint32_t n_vertices;
        uint32_t n_triangles;
        uint32_t n_arrays;
        uint32_t reserved;
        struct array_desc arrays[MAX_ARRAYS];
};

_Static_assert(sizeof(struct header) == HDR_BYTES, "cache entry header layout");

/* --- configuration ------------------------------------------------------------ */

static char cfg_dir[PATH_MAX];    /* "" : resolve from the environment */
static uint64_t cfg_max;          /* 0: off (the library's default) */
static atomic_bool warned;        /* the unusable-directory warning, once */
static atomic_bool dir_broken;    /* no usable directory: behave as off */

void mesh_cache_configure(const char *dir, uint64_t max_bytes)
{
        snprintf(cfg_dir, sizeof(cfg_dir), "%s", dir ? dir : "");
        cfg_max = max_bytes;
        atomic_store(&warned, false);
        atomic_store(&dir_broken, false);
}

uint64_t mesh_cache_max_bytes(void)
{
        return cfg_max;
}

int mesh_cache_parse_size(const char *s, uint64_t *ret)
{
        uint64_t v = 0, mult = 1;
        const char *p = s;

        if (!s || *s < '0' || *s > '9')
                return -EINVAL;
        for (; *p >= '0' && *p <= '9'; p++) {
                if (v > (UINT64_MAX - 9) / 10)
                        return -EINVAL;
                v = v * 10 + (uint64_t)(*p - '0');
        }
        if (*p) {
                const char *units = "KMG", *u = strchr(units, *p & ~0x20);

                if (!u)
                        return -EINVAL;
                mult = 1ull << (10 * (1 + (u - units)));
                p++;
                /* K, KB, KiB (all binary). */
                if (strcmp(p, "") != 0 && strcmp(p, "B") != 0 && strcmp(p, "iB") != 0)
                        return -EINVAL;
        }
        if (v > UINT64_MAX / mult)
                return -EINVAL;
        *ret = v * mult;
        return 0;
}

int mesh_cache_configure_env(struct core_error *err)
{
        const char *s = getenv("BRDFCTL_CACHE_MAX");
        uint64_t v = MESH_CACHE_DEFAULT_MAX;

        if (s && s[0] && mesh_cache_parse_size(s, &v) < 0) {
                mesh_cache_configure(NULL, MESH_CACHE_DEFAULT_MAX);
                return core_error_set(err, -EINVAL,
                                      "BRDFCTL_CACHE_MAX: must be a size in bytes (K, M, G suffixes; 0 turns the cache off), got \"%s\"",
                                      s);
        }
        mesh_cache_configure(NULL, v);
        return 0;
}

const char *mesh_cache_outcome_name(enum mesh_cache_outcome o)
{
        switch (o) {
        case MESH_CACHE_HIT:
                return "hit";
        case MESH_CACHE_MISS:
                return "miss";
        case MESH_CACHE_STALE:
                return "stale";
        case MESH_CACHE_CORRUPT:
                return "corrupt";
        case MESH_CACHE_OFF:
        default:
                return "off";
        }
}

__attribute__((format(printf, 1, 2))) static void warn_once(const char *fmt, ...)
{
        va_list ap;

        atomic_store(&dir_broken, true);
        if (atomic_exchange(&warned, true))
                return;
        fputs("brdfctl: warning: mesh cache off: ", stderr);
        va_start(ap, fmt);
        vfprintf(stderr, fmt, ap);
        va_end(ap);
        fputs(" (meshes are imported without it)\n", stderr);
}

/* The cache directory: the configured one, or $XDG_CACHE_HOME/brdfd (an
 * absolute XDG_CACHE_HOME only, as the XDG spec says), or ~/.cache/brdfd. */
static int base_dir(char *buf, size_t size)
{
        const char *xdg = getenv("XDG_CACHE_HOME"), *home = getenv("HOME");
        int n;

        if (cfg_dir[0])
                n = snprintf(buf, size, "%s", cfg_dir);
        else if (xdg && xdg[0] == '/')
                n = snprintf(buf, size, "%s/brdfd", xdg);
        else {
                if (!home || home[0] != '/') {
                        struct passwd *pw = getpwuid(geteuid());

                        home = pw ? pw->pw_dir : NULL;
                }
                if (!home || home[0] != '/')
                        return -ENOENT;
                n = snprintf(buf, size, "%s/.cache/brdfd", home);
        }
        return n < 0 || (size_t)n >= size ? -ENAMETOOLONG : 0;
}

/* Creates the directory (and a missing parent) 0700 and checks it is ours
 * and private; a failure warns once and turns the cache off. */
static int cache_dir(char *buf, size_t size)
{
        struct stat st;
        int r;

        if (cfg_max == 0 || atomic_load(&dir_broken))
                return -ENOENT;
        r = base_dir(buf, size);
        if (r < 0) {
                warn_once("no cache directory (XDG_CACHE_HOME and HOME unset or not absolute)");
                return r;
        }
        if (mkdir(buf, 0700) < 0 && errno == ENOENT) {
                /* The parent (~/.cache) does not exist yet: make it, 0700 as XDG asks. */
                char *slash = strrchr(buf, '/');

                if (slash && slash != buf) {
                        *slash = '\0';
                        (void)mkdir(buf, 0700);
                        *slash = '/';
                }
                (void)mkdir(buf, 0700);
        }
        if (lstat(buf, &st) < 0) {
                warn_once("cannot create %s: %s", buf, strerror(errno));
                return -errno;
        }
        if (!S_ISDIR(st.st_mode)) {
                warn_once("%s is not a directory", buf);
                return -ENOTDIR;
        }
        if (st.st_uid != geteuid()) {
                warn_once("%s belongs to uid %u, not to this user", buf, (unsigned)st.st_uid);
                return -EPERM;
        }
        if ((st.st_mode & 077) && chmod(buf, 0700) < 0) {
                warn_once("%s is mode %03o and cannot be made private: %s", buf, (unsigned)(st.st_mode & 0777),
                          strerror(errno));
                return -EPERM;
        }
        if (access(buf, W_OK | X_OK) < 0) {
                warn_once("%s is not writable: %s", buf, strerror(errno));
                return -EACCES;
        }
        return 0;
}

/* Formats whose arrays come from the one file: glTF may load buffers from
 * other files, which the key would not see. */
static bool cacheable(const char *path)
{
        static const char *const exts[] = { ".stl", ".ply", ".off", ".obj" };
        const char *slash = strrchr(path, '/'), *dot = strrchr(slash ? slash + 1 : path, '.');

        for (size_t i = 0; dot && i < sizeof(exts) / sizeof(exts[0]); i++)
                if (strcasecmp(dot, exts[i]) == 0)
                        return true;
        return false;
}

static void key_of(const char *real, const struct mesh_import_opts *o, uint8_t key[32])
{
        static const char magic[] = "brdfd-mesh-cache-key"; /* hashed with its NUL */
        uint32_t v = MESH_CACHE_VERSION, smooth = o->smooth;
        struct sha256_ctx h;

        sha256_init(&h);
        sha256_update(&h, sizeof(magic), (const uint8_t *)magic);
        sha256_update(&h, sizeof(v), (const uint8_t *)&v);
        sha256_update(&h, strlen(real) + 1, (const uint8_t *)real);
        sha256_update(&h, sizeof(smooth), (const uint8_t *)&smooth);
        sha256_digest(&h, 32, key);
}

static int entry_name(const char *dir, const uint8_t key[32], char *buf, size_t size)
{
        char hex[65];
        int n;

        for (int i = 0; i < 32; i++)
                snprintf(hex + 2 * i, 3, "%02x", key[i]);
        n = snprintf(buf, size, "%s/%s" ENTRY_SUFFIX, dir, hex);
        return n < 0 || (size_t)n >= size ? -ENAMETOOLONG : 0;
}

int mesh_cache_entry_path(const char *path, const struct mesh_import_opts *o, char *buf, size_t size)
{
        char dir[PATH_MAX], real[PATH_MAX];
        uint8_t key[32];
        int r = cache_dir(dir, sizeof(dir));

        if (r < 0)
                return r;
        if (!realpath(path, real))
                return -errno;
        key_of(real, o, key);
        return entry_name(dir, key, buf, size);
}

/* --- reading ------------------------------------------------------------------ */

static int read_full(int fd, void *buf, size_t len)
{
        uint8_t *p = buf;

        while (len > 0) {
                ssize_t n = read(fd, p, len);

                if (n < 0 && errno == EINTR)
                        continue;
                if (n < 0)
                        return -errno;
                if (n == 0)
                        return -EIO; /* short */
                p += n;
                len -= (size_t)n;
        }
        return 0;
}

/* SHA-256 of what fd holds (size bytes): the file that stat described. */
static int hash_file(int fd, uint64_t size, uint8_t out[32])
{
        /* 64 KiB: from the heap (under malloc's mmap threshold) and in
         * L2, so a lookup touches 16 fresh pages, not 64 (on a VM each
         * first touch of a page costs microseconds). */
        enum { CHUNK = 64 << 10 };
        uint8_t *buf = malloc(CHUNK);
        struct sha256_ctx h;
        uint64_t done = 0;
        int r = 0;

        if (!buf)
                return -ENOMEM;
        sha256_init(&h);
        for (;;) {
                ssize_t n = read(fd, buf, CHUNK);

                if (n < 0 && errno == EINTR)
                        continue;
                if (n < 0) {
                        r = -errno;
                        break;
                }
                if (n == 0)
                        break;
                sha256_update(&h, (size_t)n, buf);
                done += (uint64_t)n;
        }
        free(buf);
        if (r == 0 && done != size)
                r = -EAGAIN; /* changed while read */
        if (r == 0)
                sha256_digest(&h, 32, out);
        return r;
}

static uint64_t array_bytes(uint32_t kind, uint32_t nv, uint32_t nt)
{
        switch (kind) {
        case KIND_POSITIONS:
        case KIND_NORMALS:
        case KIND_COLORS:
                return 12ull * nv;
        case KIND_INDICES:
                return 12ull * nt;
        default:
                return UINT64_MAX;
        }
}

/* Reads and checks the entry at fd (st: its stat) into *ret. -EBADMSG:
 * corrupt. The source facts are checked by the caller from *hdr. */
static int read_entry(int fd, const struct stat *st, const uint8_t key[32], struct header *hdr,
                      struct brdfc_mesh *ret)
{
        struct brdfc_mesh m = { 0 };
        struct sha256_ctx h;
        uint8_t sum[32], want[32];
        uint64_t total = HDR_BYTES + TRAILER_BYTES;
        bool seen[5] = { false };
        int r;

        if (st->st_size < (off_t)(HDR_BYTES + TRAILER_BYTES))
                return -EBADMSG;
        r = read_full(fd, hdr, sizeof(*hdr));
        if (r < 0)
                return r == -EIO ? -EBADMSG : r;
        if (memcmp(hdr->magic, MAGIC, 8) != 0 || hdr->version != MESH_CACHE_VERSION || hdr->header_bytes != HDR_BYTES ||
            hdr->entry_bytes != (uint64_t)st->st_size || memcmp(hdr->key, key, 32) != 0 || hdr->n_arrays > MAX_ARRAYS ||
            hdr->reserved != 0 || hdr->n_vertices == 0 || hdr->n_triangles == 0 ||
            hdr->n_vertices > MESH_MAX_VERTICES || hdr->n_triangles > MESH_MAX_TRIANGLES)
                return -EBADMSG;
        for (uint32_t i = 0; i < MAX_ARRAYS; i++) {
                const struct array_desc *a = &hdr->arrays[i];

                if (i >= hdr->n_arrays) {
                        if (a->kind || a->reserved || a->bytes)
                                return -EBADMSG;
                        continue;
                }
                if (a->kind < KIND_POSITIONS || a->kind > KIND_COLORS || seen[a->kind] || a->reserved ||
                    a->bytes != array_bytes(a->kind, hdr->n_vertices, hdr->n_triangles))
                        return -EBADMSG;
                seen[a->kind] = true;
                total += a->bytes;
        }
        if (!seen[KIND_POSITIONS] || !seen[KIND_INDICES] || total != hdr->entry_bytes)
                return -EBADMSG;
        m.n_vertices = hdr->n_vertices;
        m.n_triangles = hdr->n_triangles;
        sha256_init(&h);
        sha256_update(&h, sizeof(*hdr), (const uint8_t *)hdr);
        for (uint32_t i = 0; i < hdr->n_arrays; i++) {
                const struct array_desc *a = &hdr->arrays[i];
                void *p = malloc(a->bytes);

                if (!p) {
                        mesh_free(&m);
                        return -ENOMEM;
                }
                if (a->kind == KIND_POSITIONS)
                        m.positions = p;
                else if (a->kind == KIND_NORMALS)
                        m.normals = p;
                else if (a->kind == KIND_COLORS)
                        m.colors = p;
                else
                        m.indices = p;
                r = read_full(fd, p, a->bytes);
                if (r < 0) {
                        mesh_free(&m);
                        return r == -EIO ? -EBADMSG : r;
                }
                sha256_update(&h, a->bytes, p);
        }
        r = read_full(fd, want, sizeof(want));
        sha256_digest(&h, 32, sum);
        if (r < 0 || memcmp(sum, want, 32) != 0) {
                mesh_free(&m);
                return r < 0 && r != -EIO ? r : -EBADMSG;
        }
        *ret = m;
        return 0;
}

/* Removes a bad entry, if the name still holds the file that was read (a
 * good entry renamed over it since stays). */
static void remove_entry(const char *name, const struct stat *was)
{
        struct stat now;

        if (lstat(name, &now) == 0 && now.st_ino == was->st_ino && now.st_dev == was->st_dev)
                (void)unlink(name);
}

/* --- writing and eviction ----------------------------------------------------- */

static int write_all(int fd, const void *buf, size_t len)
{
        const uint8_t *p = buf;

        while (len > 0) {
                ssize_t n = write(fd, p, len);

                if (n < 0 && errno == EINTR)
                        continue;
                if (n < 0)
                        return -errno;
                p += n;
                len -= (size_t)n;
        }
        return 0;
}

static void store(const char *dir, const char *name, const uint8_t key[32], const uint8_t content[32],
                  const struct stat *src, const struct brdfc_mesh *m)
{
        struct header hdr = { 0 };
        struct sha256_ctx h;
        uint8_t sum[32];
        char tmp[PATH_MAX];
        const void *data[MAX_ARRAYS];
        int fd, r = 0;

        memcpy(hdr.magic, MAGIC, 8);
        hdr.version = MESH_CACHE_VERSION;
        hdr.header_bytes = HDR_BYTES;
        memcpy(hdr.key, key, 32);
        memcpy(hdr.content, content, 32);
        hdr.src_size = src->st_size;
        hdr.src_mtime_sec = src->st_mtim.tv_sec;
        hdr.src_mtime_nsec = src->st_mtim.tv_nsec;
        hdr.n_vertices = m->n_vertices;
        hdr.n_triangles = m->n_triangles;
        hdr.arrays[hdr.n_arrays] = (struct array_desc){ .kind = KIND_POSITIONS, .bytes = 12ull * m->n_vertices };
        data[hdr.n_arrays++] = m->positions;
        if (m->normals) {
                hdr.arrays[hdr.n_arrays] = (struct array_desc){ .kind = KIND_NORMALS, .bytes = 12ull * m->n_vertices };
                data[hdr.n_arrays++] = m->normals;
        }
        if (m->colors) {
                hdr.arrays[hdr.n_arrays] = (struct array_desc){ .kind = KIND_COLORS, .bytes = 12ull * m->n_vertices };
                data[hdr.n_arrays++] = m->colors;
        }
        hdr.arrays[hdr.n_arrays] = (struct array_desc){ .kind = KIND_INDICES, .bytes = 12ull * m->n_triangles };
        data[hdr.n_arrays++] = m->indices;
        hdr.entry_bytes = HDR_BYTES + TRAILER_BYTES;
        for (uint32_t i = 0; i < hdr.n_arrays; i++)
                hdr.entry_bytes += hdr.arrays[i].bytes;
        /* Larger than the whole cache: not kept (it would evict everything). */
        if (hdr.entry_bytes > cfg_max)
                return;
        if (snprintf(tmp, sizeof(tmp), "%s/" TMP_PREFIX "XXXXXX", dir) >= (int)sizeof(tmp))
                return;
        fd = mkstemp(tmp); /* 0600 */
        if (fd < 0) {
                warn_once("cannot write in %s: %s", dir, strerror(errno));
                return;
        }
        sha256_init(&h);
        sha256_update(&h, sizeof(hdr), (const uint8_t *)&hdr);
        r = write_all(fd, &hdr, sizeof(hdr));
        for (uint32_t i = 0; r == 0 && i < hdr.n_arrays; i++) {
                sha256_update(&h, hdr.arrays[i].bytes, data[i]);
                r = write_all(fd, data[i], hdr.arrays[i].bytes);
        }
        sha256_digest(&h, 32, sum);
        if (r == 0)
                r = write_all(fd, sum, sizeof(sum));
        if (close(fd) < 0 && r == 0)
                r = -errno;
        /* Complete, then renamed into place: a reader sees the old entry,
         * no entry or this one, never a part of it. */
        if (r < 0 || rename(tmp, name) < 0) {
                (void)unlink(tmp);
                return;
        }
        mesh_cache_evict(cfg_max);
}

struct dent {
        char name[NAME_MAX + 1];
        struct timespec used;
        uint64_t bytes;
};

static int by_use(const void *a, const void *b)
{
        const struct dent *x = a, *y = b;

        if (x->used.tv_sec != y->used.tv_sec)
                return x->used.tv_sec < y->used.tv_sec ? -1 : 1;
        if (x->used.tv_nsec != y->used.tv_nsec)
                return x->used.tv_nsec < y->used.tv_nsec ? -1 : 1;
        return strcmp(x->name, y->name);
}

/* The entries of the directory (and, with sweep, abandoned temporaries
 * removed): an entry another process removes meanwhile is skipped. */
static int scan(const char *dir, bool sweep, struct dent **ret, size_t *ret_n, uint64_t *ret_total)
{
        DIR *d = opendir(dir);
        struct dent *v = NULL;
        size_t n = 0, cap = 0;
        uint64_t total = 0;
        struct dirent *e;
        time_t now = time(NULL);

        if (!d)
                return -errno;
        while ((e = readdir(d))) {
                size_t len = strlen(e->d_name);
                struct stat st;

                if (fstatat(dirfd(d), e->d_name, &st, AT_SYMLINK_NOFOLLOW) < 0 || !S_ISREG(st.st_mode))
                        continue;
                if (strncmp(e->d_name, TMP_PREFIX, strlen(TMP_PREFIX)) == 0) {
                        if (sweep && now - st.st_mtim.tv_sec > TMP_ABANDONED_SEC)
                                (void)unlinkat(dirfd(d), e->d_name, 0);
                        continue;
                }
                if (len <= strlen(ENTRY_SUFFIX) || strcmp(e->d_name + len - strlen(ENTRY_SUFFIX), ENTRY_SUFFIX) != 0)
                        continue;
                if (n == cap) {
                        struct dent *g = realloc(v, (cap = cap ? 2 * cap : 64) * sizeof(*v));

                        if (!g)
                                break;
                        v = g;
                }
                snprintf(v[n].name, sizeof(v[n].name), "%s", e->d_name);
                v[n].used = st.st_mtim;
                v[n].bytes = (uint64_t)st.st_size;
                total += v[n].bytes;
                n++;
        }
        closedir(d);
        *ret = v;
        *ret_n = n;
        *ret_total = total;
        return 0;
}

void mesh_cache_evict(uint64_t max_bytes)
{
        char dir[PATH_MAX], name[PATH_MAX + NAME_MAX + 2];
        struct dent *v = NULL;
        uint64_t total = 0;
        size_t n = 0;

        if (cache_dir(dir, sizeof(dir)) < 0 || scan(dir, true, &v, &n, &total) < 0)
                return;
        if (total > max_bytes) {
                qsort(v, n, sizeof(*v), by_use);
                /* Oldest use first. Two processes evicting at once may both
                 * remove one (ENOENT: ignored) or remove a little more than
                 * needed: a later import refills it. */
                for (size_t i = 0; i < n && total > max_bytes; i++) {
                        snprintf(name, sizeof(name), "%s/%s", dir, v[i].name);
                        if (unlink(name) == 0 || errno == ENOENT)
                                total -= v[i].bytes;
                }
        }
        free(v);
}

uint64_t mesh_cache_usage(void)
{
        char dir[PATH_MAX];
        struct dent *v = NULL;
        uint64_t total = 0;
        size_t n = 0;

        if (cache_dir(dir, sizeof(dir)) < 0 || scan(dir, false, &v, &n, &total) < 0)
                return 0;
        free(v);
        return total;
}

/* --- the import ------------------------------------------------------------------ */

static int import_plain(const char *path, const struct mesh_import_opts *o, struct brdfc_mesh *ret,
                        struct core_error *err)
{
        struct brdfc_mesh m = { 0 };
        int r = mesh_import(path, &m, err);

        if (r == 0 && o->smooth) {
                /* Replace the file's normals by smooth ones (an STL has
                 * only facet normals, which shade it faceted). The corners
                 * that STL (or an OBJ's split normals) duplicates per face
                 * are welded first, or each would keep its face's normal. */
                r = mesh_weld(&m, err);
                if (r == 0)
                        r = mesh_smooth_normals(&m, err);
        }
        if (r < 0) {
                mesh_free(&m);
                return r;
        }
        *ret = m;
        return 0;
}

static bool same_facts(const struct header *h, const struct stat *st)
{
        return h->src_size == (int64_t)st->st_size && h->src_mtime_sec == (int64_t)st->st_mtim.tv_sec &&
               h->src_mtime_nsec == (int64_t)st->st_mtim.tv_nsec;
}

static bool log_on, log_incomplete;
static struct mesh_input *log_v;
static size_t log_n;

void mesh_cache_log_inputs(bool on)
{
        log_on = on;
        if (!on) {
                for (size_t i = 0; i < log_n; i++)
                        free(log_v[i].path);
                free(log_v);
                log_v = NULL;
                log_n = 0;
                log_incomplete = false;
        }
}

void mesh_cache_log_unvouched(void)
{
        log_incomplete = true;
}

static void log_input(const char *path, const uint8_t sha[32]);

void mesh_cache_log_same(const char *path, const char *as)
{
        if (!log_on)
                return;
        for (size_t i = 0; i < log_n; i++)
                if (strcmp(log_v[i].path, as) == 0) {
                        uint8_t sha[32];

                        memcpy(sha, log_v[i].sha256, 32); /* log_input may move log_v */
                        log_input(path, sha);
                        return;
                }
        log_incomplete = true;
}

size_t mesh_cache_logged(const struct mesh_input **ret, bool *ret_complete)
{
        *ret = log_v;
        *ret_complete = !log_incomplete;
        return log_n;
}

static void log_input(const char *path, const uint8_t sha[32])
{
        struct mesh_input *grown;

        if (!log_on)
                return;
        for (size_t i = 0; i < log_n; i++)
                if (strcmp(log_v[i].path, path) == 0) {
                        if (memcmp(log_v[i].sha256, sha, 32) != 0)
                                log_incomplete = true; /* the file changed between two imports */
                        return;
                }
        grown = realloc(log_v, (log_n + 1) * sizeof(*grown));
        if (!grown || !(grown[log_n].path = strdup(path))) {
                if (grown)
                        log_v = grown;
                log_incomplete = true;
                return;
        }
        log_v = grown;
        memcpy(log_v[log_n++].sha256, sha, 32);
}

int mesh_import_cached(const char *path, const struct mesh_import_opts *o, struct brdfc_mesh *ret,
                       enum mesh_cache_outcome *ret_outcome, struct core_error *err)
{
        enum mesh_cache_outcome out = MESH_CACHE_OFF;
        char dir[PATH_MAX], real[PATH_MAX], name[PATH_MAX + 80];
        uint8_t key[32], content[32];
        struct stat st, after;
        bool hashed = false;
        int src = -1, r;

        if (ret_outcome)
                *ret_outcome = MESH_CACHE_OFF;
        if (cfg_max == 0 || !cacheable(path) || !realpath(path, real) || cache_dir(dir, sizeof(dir)) < 0) {
                log_incomplete |= log_on;
                return import_plain(path, o, ret, err);
        }
        src = open(real, O_RDONLY | O_CLOEXEC);
        if (src < 0 || fstat(src, &st) < 0 || !S_ISREG(st.st_mode) || (uint64_t)st.st_size > MESH_FILE_MAX_BYTES) {
                /* mesh_import names what is wrong with it. */
                if (src >= 0)
                        close(src);
                log_incomplete |= log_on;
                return import_plain(path, o, ret, err);
        }
        key_of(real, o, key);
        if (entry_name(dir, key, name, sizeof(name)) < 0) {
                close(src);
                log_incomplete |= log_on;
                return import_plain(path, o, ret, err);
        }
        out = MESH_CACHE_MISS;
        int efd = open(name, O_RDONLY | O_CLOEXEC | O_NOFOLLOW);
        struct stat est;

        if (efd >= 0 && fstat(efd, &est) == 0 && S_ISREG(est.st_mode)) {
                struct header hdr;
                struct brdfc_mesh m = { 0 };

                r = read_entry(efd, &est, key, &hdr, &m);
                if (r == -EBADMSG) {
                        out = MESH_CACHE_CORRUPT;
                        remove_entry(name, &est);
                } else if (r == 0 && !same_facts(&hdr, &st)) {
                        out = MESH_CACHE_STALE;
                        mesh_free(&m);
                } else if (r == 0) {
                        /* Size and mtime agree: the content must as well. */
                        hashed = hash_file(src, (uint64_t)st.st_size, content) == 0;
                        if (hashed && memcmp(content, hdr.content, 32) == 0 &&
                            mesh_validate(&m, path, NULL) == 0) {
                                /* Last use, for the eviction order. */
                                (void)futimens(efd, (const struct timespec[2]){ { .tv_nsec = UTIME_OMIT },
                                                                                 { .tv_nsec = UTIME_NOW } });
                                close(efd);
                                close(src);
                                m.material = 0;
                                *ret = m;
                                if (ret_outcome)
                                        *ret_outcome = MESH_CACHE_HIT;
                                log_input(path, content);
                                return 0;
                        }
                        /* Checksum right but arrays invalid: not written
                         * by brdfctl; removed like any corrupt entry. */
                        if (hashed && memcmp(content, hdr.content, 32) == 0) {
                                out = MESH_CACHE_CORRUPT;
                                remove_entry(name, &est);
                        } else {
                                out = MESH_CACHE_STALE;
                        }
                        mesh_free(&m);
                }
        }
        if (efd >= 0)
                close(efd);
        if (ret_outcome)
                *ret_outcome = out;
        /* The content is hashed before the import reads the file, and the
         * entry written only if the file's size and mtime did not change
         * meanwhile: an entry never pairs a hash with other content than
         * its facts promise (short of an edit that restores the mtime
         * during the import itself). */
        if (!hashed) {
                if (lseek(src, 0, SEEK_SET) == 0)
                        hashed = hash_file(src, (uint64_t)st.st_size, content) == 0;
        }
        r = import_plain(path, o, ret, err);
        if (r == 0 && hashed && fstat(src, &after) == 0 && after.st_size == st.st_size &&
            after.st_mtim.tv_sec == st.st_mtim.tv_sec && after.st_mtim.tv_nsec == st.st_mtim.tv_nsec) {
                store(dir, name, key, content, &st, ret);
                log_input(path, content);
        } else if (r == 0) {
                log_incomplete |= log_on;
        }
        close(src);
        return r;
}
