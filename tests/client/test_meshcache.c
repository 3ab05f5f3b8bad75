/* The persistent mesh cache (client/meshcache.c) in process: a hit gives
 * the arrays of an import bit for bit; a file changed with its size and
 * mtime restored is imported again (the content hash); an entry truncated
 * to every length, and one with a bit flipped at every offset, is never
 * used, is removed and replaced by a good one; the size bound holds and
 * the least recently used entry goes first; an unusable directory is no
 * cache, not an error; files 0600, the directory 0700.
 * argv[1]: client/demo/femur.off. */
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <sys/stat.h>
#include <time.h>

#include "mesh.h"
#include "meshcache.h"
#include "testutil.h"

static char cache_dir[300];

static bool same_arrays(const struct brdfc_mesh *a, const struct brdfc_mesh *b)
{
        if (a->n_vertices != b->n_vertices || a->n_triangles != b->n_triangles || !a->normals != !b->normals ||
            !a->colors != !b->colors)
                return false;
        return memcmp(a->positions, b->positions, 12ull * a->n_vertices) == 0 &&
               (!a->normals || memcmp(a->normals, b->normals, 12ull * a->n_vertices) == 0) &&
               (!a->colors || memcmp(a->colors, b->colors, 12ull * a->n_vertices) == 0) &&
               memcmp(a->indices, b->indices, 12ull * a->n_triangles) == 0;
}

/* A tetrahedron as OFF, its first vertex at x: distinct files, distinct arrays. */
static const char *write_tetra(const char *name, double x)
{
        char text[256];

        snprintf(text, sizeof(text),
                 "OFF\n4 4 0\n%.3f 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n", x);
        return write_tmp(name, text, 0);
}

static char *read_file(const char *path, size_t *len)
{
        FILE *f = fopen(path, "rb");
        char *buf;
        long n;

        if (!f)
                return NULL;
        fseek(f, 0, SEEK_END);
        n = ftell(f);
        fseek(f, 0, SEEK_SET);
        buf = malloc((size_t)n + 1);
        if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) {
                free(buf);
                buf = NULL;
        }
        if (buf)
                buf[n] = '\0';
        fclose(f);
        *len = (size_t)n;
        return buf;
}

static void write_file(const char *path, const void *buf, size_t len)
{
        FILE *f = fopen(path, "wb");

        if (!f || fwrite(buf, 1, len, f) != len) {
                perror(path);
                exit(1);
        }
        fclose(f);
}

static enum mesh_cache_outcome get(const char *path, bool smooth, struct brdfc_mesh *m)
{
        const struct mesh_import_opts o = { .smooth = smooth };
        struct core_error err = { 0 };
        enum mesh_cache_outcome how = MESH_CACHE_OFF;
        int r = mesh_import_cached(path, &o, m, &how, &err);

        CHECK(r == 0, "%s: %s", path, err.msg);
        return how;
}

static void test_hit_equals_import(const char *femur)
{
        struct brdfc_mesh ref = { 0 }, ref_s = { 0 }, a = { 0 }, b = { 0 }, c = { 0 };
        struct core_error err = { 0 };
        const struct mesh_import_opts plain = { .smooth = false }, smooth = { .smooth = true };
        char entry[PATH_MAX + 80], entry_s[PATH_MAX + 80];
        struct stat st;

        CHECK(mesh_import(femur, &ref, &err) == 0, "%s", err.msg);
        CHECK(mesh_import(femur, &ref_s, &err) == 0 && mesh_weld(&ref_s, &err) == 0 &&
                      mesh_smooth_normals(&ref_s, &err) == 0,
              "%s", err.msg);
        CHECK(get(femur, false, &a) == MESH_CACHE_MISS, "first import: a miss");
        CHECK(get(femur, false, &b) == MESH_CACHE_HIT, "second import: a hit");
        CHECK(get(femur, true, &c) == MESH_CACHE_MISS, "smooth: its own entry");
        CHECK(same_arrays(&a, &ref) && same_arrays(&b, &ref), "hit and miss give the import's arrays");
        CHECK(same_arrays(&c, &ref_s), "smooth: the welded, smoothed arrays");
        mesh_free(&c);
        CHECK(get(femur, true, &c) == MESH_CACHE_HIT && same_arrays(&c, &ref_s), "smooth hit");
        CHECK(mesh_cache_entry_path(femur, &plain, entry, sizeof(entry)) == 0, "entry path");
        CHECK(mesh_cache_entry_path(femur, &smooth, entry_s, sizeof(entry_s)) == 0, "entry path");
        CHECK(strcmp(entry, entry_s) != 0, "the options are in the key");
        CHECK(stat(entry, &st) == 0 && (st.st_mode & 0777) == 0600, "entry mode %03o", (unsigned)(st.st_mode & 0777));
        CHECK(stat(cache_dir, &st) == 0 && (st.st_mode & 0777) == 0700, "directory mode %03o",
              (unsigned)(st.st_mode & 0777));
        mesh_free(&ref);
        mesh_free(&ref_s);
        mesh_free(&a);
        mesh_free(&b);
        mesh_free(&c);
}

/* Vertex colours (issue 15.4) are kept in the entry: a hit gives the
 * import's colours bit for bit (PLY uchar and CGAL-style COFF). */
static void test_colors(void)
{
        static const char *const files[][2] = {
                { "col.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                             "property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
                             "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                             "0 0 0 255 0 0\n1 0 0 0 128 0\n0 1 0 0 0 64\n3 0 1 2\n" },
                { "col.off", "COFF\n3 1 0\n0 0 0 0.9 0 0 # red\n1 0 0 0 0.5 0\n0 1 0 0 0 0.25\n3 0 1 2\n" },
        };

        for (size_t i = 0; i < 2; i++) {
                const char *path = write_tmp(files[i][0], files[i][1], 0);
                struct brdfc_mesh ref = { 0 }, a = { 0 }, b = { 0 };
                struct core_error err = { 0 };

                CHECK(mesh_import(path, &ref, &err) == 0 && ref.colors, "%s: %s", path, err.msg);
                CHECK(get(path, false, &a) == MESH_CACHE_MISS, "%s: a miss", path);
                CHECK(get(path, false, &b) == MESH_CACHE_HIT, "%s: a hit", path);
                CHECK(ref.colors && same_arrays(&a, &ref) && same_arrays(&b, &ref), "%s: the hit's colours", path);
                mesh_free(&ref);
                mesh_free(&a);
                mesh_free(&b);
        }
}

/* Same size, mtime put back: only the content hash sees the change. */
static void test_changed_content(void)
{
        const char *p = write_tetra("changed.off", 0.0);
        struct brdfc_mesh a = { 0 }, b = { 0 }, c = { 0 };
        struct stat st;
        size_t len;
        char *text;

        CHECK(get(p, false, &a) == MESH_CACHE_MISS, "first");
        CHECK(stat(p, &st) == 0, "stat");
        text = read_file(p, &len);
        /* "0.000" -> "0.500": the first vertex moves, the size stays. */
        strstr(text, "0.000")[2] = '5';
        write_file(p, text, len);
        CHECK(utimensat(AT_FDCWD, p, (const struct timespec[2]){ st.st_atim, st.st_mtim }, 0) == 0, "utimensat");
        {
                struct stat st2;

                CHECK(stat(p, &st2) == 0 && st2.st_size == st.st_size && st2.st_mtim.tv_sec == st.st_mtim.tv_sec &&
                              st2.st_mtim.tv_nsec == st.st_mtim.tv_nsec,
                      "size and mtime restored");
        }
        CHECK(get(p, false, &b) == MESH_CACHE_STALE, "changed content: stale, imported again");
        CHECK(b.positions[0] == 0.5f && a.positions[0] == 0.0f, "the new content's arrays (x %g)", (double)b.positions[0]);
        CHECK(get(p, false, &c) == MESH_CACHE_HIT && same_arrays(&b, &c), "the new entry hits");
        free(text);
        mesh_free(&a);
        mesh_free(&b);
        mesh_free(&c);
}

/* Every truncation and a flipped bit at every offset: corrupt, removed,
 * the file imported again (the same arrays) and a good entry written. */
static void test_corrupt_entries(void)
{
        const char *p = write_tetra("fuzz.off", 0.25);
        const struct mesh_import_opts o = { .smooth = false };
        struct brdfc_mesh ref = { 0 };
        char entry[PATH_MAX + 80];
        size_t len, len2, bad = 0, runs = 0;
        char *good;

        CHECK(get(p, false, &ref) == MESH_CACHE_MISS, "first");
        CHECK(mesh_cache_entry_path(p, &o, entry, sizeof(entry)) == 0, "entry path");
        good = read_file(entry, &len);
        CHECK(good && len > 192 + 32, "entry of %zu bytes", len);
        for (size_t k = 0; good && k < 2 * len + 1; k++) {
                struct brdfc_mesh m = { 0 };
                enum mesh_cache_outcome how;
                char *now;

                if (k < len) {
                        write_file(entry, good, k); /* truncated to k bytes */
                } else if (k < 2 * len) {
                        good[k - len] ^= (char)(1u << (k % 8));
                        write_file(entry, good, len);
                        good[k - len] ^= (char)(1u << (k % 8));
                } else {
                        /* One byte more. */
                        char *longer = malloc(len + 1);

                        memcpy(longer, good, len);
                        longer[len] = 0;
                        write_file(entry, longer, len + 1);
                        free(longer);
                }
                how = get(p, false, &m);
                runs++;
                if (how != MESH_CACHE_CORRUPT || !same_arrays(&m, &ref)) {
                        bad++;
                        CHECK(false, "case %zu (%s %zu): outcome %s", k, k < len ? "truncated to" : "flipped at",
                              k < len ? k : k - len, mesh_cache_outcome_name(how));
                }
                mesh_free(&m);
                now = read_file(entry, &len2);
                /* The replacement is the good entry again (same import, same
                 * facts): byte for byte, but for nothing. */
                CHECK(now && len2 == len && memcmp(now, good, len) == 0, "case %zu: entry rewritten", k);
                free(now);
                if (bad > 5)
                        break;
        }
        printf("corrupt entries: %zu cases (entry %zu bytes), %zu used or not recovered\n", runs, len, bad);
        free(good);
        mesh_free(&ref);
}

/* The bound holds after every store; a hit makes an entry young again. */
static void test_size_bound(void)
{
        const struct mesh_import_opts o = { .smooth = false };
        char names[8][32], entry[8][PATH_MAX + 80];
        const char *paths[8];
        struct brdfc_mesh m = { 0 };
        uint64_t one, max;
        struct stat st;

        for (int i = 0; i < 8; i++) {
                snprintf(names[i], sizeof(names[i]), "bound%d.off", i);
                paths[i] = strdup(write_tetra(names[i], 2.0 + i));
        }
        /* A fresh directory: the size of one entry. */
        mesh_cache_configure(cache_dir, MESH_CACHE_DEFAULT_MAX);
        mesh_cache_evict(0);
        CHECK(mesh_cache_usage() == 0, "emptied: %llu bytes", (unsigned long long)mesh_cache_usage());
        get(paths[0], false, &m);
        mesh_free(&m);
        one = mesh_cache_usage();
        CHECK(one > 0, "one entry");
        max = 3 * one + one / 2; /* room for three */
        mesh_cache_configure(cache_dir, max);
        for (int i = 1; i < 8; i++) {
                struct timespec ms = { 0, 20 * 1000 * 1000 };

                nanosleep(&ms, NULL); /* distinct use times */
                if (i == 4) {
                        /* paths[1] used again: paths[2] is now the oldest. */
                        CHECK(get(paths[1], false, &m) == MESH_CACHE_HIT, "bound1 still cached");
                        mesh_free(&m);
                        nanosleep(&ms, NULL);
                }
                CHECK(get(paths[i], false, &m) == MESH_CACHE_MISS, "bound%d: a miss", i);
                mesh_free(&m);
                CHECK(mesh_cache_usage() <= max, "after bound%d: %llu bytes > bound %llu", i,
                      (unsigned long long)mesh_cache_usage(), (unsigned long long)max);
                if (i == 4) {
                        mesh_cache_entry_path(paths[1], &o, entry[1], sizeof(entry[1]));
                        mesh_cache_entry_path(paths[2], &o, entry[2], sizeof(entry[2]));
                        mesh_cache_entry_path(paths[3], &o, entry[3], sizeof(entry[3]));
                        CHECK(stat(entry[1], &st) == 0, "the entry used last is kept");
                        CHECK(stat(entry[2], &st) < 0 && errno == ENOENT, "the least recently used is evicted");
                        CHECK(stat(entry[3], &st) == 0, "a younger one is kept");
                }
        }
        CHECK(mesh_cache_usage() >= 3 * one, "three entries fit (%llu bytes)", (unsigned long long)mesh_cache_usage());
        /* Larger than the bound: imported, not kept. */
        mesh_cache_configure(cache_dir, one - 1);
        mesh_cache_evict(0);
        CHECK(get(paths[0], false, &m) == MESH_CACHE_MISS && mesh_cache_usage() == 0, "an entry over the bound is not written");
        mesh_free(&m);
        for (int i = 0; i < 8; i++)
                free((char *)paths[i]);
        mesh_cache_configure(cache_dir, MESH_CACHE_DEFAULT_MAX);
}

static void test_unusable_dir(void)
{
        const char *p = write_tetra("nodir.off", 7.0);
        const char *file = write_tmp("not-a-dir", "x", 1);
        char dir[600];
        struct brdfc_mesh m = { 0 };

        snprintf(dir, sizeof(dir), "%s/brdfd", file); /* under a regular file */
        mesh_cache_configure(dir, MESH_CACHE_DEFAULT_MAX);
        CHECK(get(p, false, &m) == MESH_CACHE_OFF && m.n_vertices == 4, "no directory: imported, no cache");
        mesh_free(&m);
        mesh_cache_configure(NULL, 0);
        CHECK(get(p, false, &m) == MESH_CACHE_OFF && m.n_vertices == 4, "off: imported");
        mesh_free(&m);
        /* glTF may load other files: never cached. */
        mesh_cache_configure(cache_dir, MESH_CACHE_DEFAULT_MAX);
        {
                uint64_t v = 0;

                CHECK(mesh_cache_parse_size("256M", &v) == 0 && v == 256ull << 20, "256M");
                CHECK(mesh_cache_parse_size("1GiB", &v) == 0 && v == 1ull << 30, "1GiB");
                CHECK(mesh_cache_parse_size("0", &v) == 0 && v == 0, "0");
                CHECK(mesh_cache_parse_size("12k", &v) == 0 && v == 12288, "12k");
                CHECK(mesh_cache_parse_size("-1", &v) < 0 && mesh_cache_parse_size("1T", &v) < 0 &&
                              mesh_cache_parse_size("", &v) < 0 && mesh_cache_parse_size("1Mx", &v) < 0 &&
                              mesh_cache_parse_size("99999999999999999999", &v) < 0 &&
                              mesh_cache_parse_size("17179869184G", &v) < 0,
                      "bad sizes refused");
        }
}

int main(int argc, char **argv)
{
        if (argc < 2) {
                fprintf(stderr, "usage: %s femur.off\n", argv[0]);
                return 2;
        }
        test_dir_init();
        snprintf(cache_dir, sizeof(cache_dir), "%s/xdg/brdfd", test_dir);
        mesh_cache_configure(cache_dir, MESH_CACHE_DEFAULT_MAX);
        test_hit_equals_import(argv[1]);
        test_colors();
        test_changed_content();
        test_corrupt_entries();
        test_size_bound();
        test_unusable_dir();
        test_dir_cleanup();
        if (test_failures) {
                fprintf(stderr, "%d check(s) failed\n", test_failures);
                return 1;
        }
        printf("ok\n");
        return 0;
}
