#include "mesh.h"

#include <errno.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdbool.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <stdio.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <time.h>
#include <spawn.h>
#include <sys/prctl.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "mesh_assimp.h"

extern char **environ; /* for the importer helper's environment */

/* The formats we promise (docs/scene-format.md). assimp reads many more, but
 * each extra importer is code we would ship untested. */
static const char *const mesh_exts[] = { ".stl", ".obj", ".ply", ".off", ".gltf", ".glb" };

static pthread_mutex_t import_lock = PTHREAD_MUTEX_INITIALIZER;

static const char *base_name(const char *path)
{
        const char *s = strrchr(path, '/');

        return s ? s + 1 : path;
}

static int check_extension(const char *path, struct core_error *err)
{
        const char *dot = strrchr(base_name(path), '.');

        for (size_t i = 0; dot && i < sizeof(mesh_exts) / sizeof(mesh_exts[0]); i++)
                if (strcasecmp(dot, mesh_exts[i]) == 0)
                        return 0;
        return core_error_set(err, -EINVAL,
                              "%s: unsupported mesh format (use .stl, .obj, .ply, .off, .gltf or .glb)",
                              base_name(path));
}

static int check_file(const char *path, struct core_error *err)
{
        struct stat st;

        if (stat(path, &st) < 0)
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        if (!S_ISREG(st.st_mode))
                return core_error_set(err, -EINVAL, "%s: not a regular file", path);
        if (st.st_size == 0)
                return core_error_set(err, -EINVAL, "%s: empty file", path);
        if ((unsigned long long)st.st_size > MESH_FILE_MAX_BYTES)
                return core_error_set(err, -EFBIG, "%s: %lld bytes, more than the limit of %llu",
                                      path, (long long)st.st_size, MESH_FILE_MAX_BYTES);
        return check_extension(path, err);
}

static int mesh_alloc(struct brdfc_mesh *m, uint32_t nv, uint32_t nt)
{
        memset(m, 0, sizeof(*m));
        m->positions = malloc(sizeof(float) * 3 * nv);
        m->normals = malloc(sizeof(float) * 3 * nv);
        m->indices = malloc(sizeof(uint32_t) * 3 * nt);
        if (!m->positions || !m->normals || !m->indices) {
                mesh_free(m);
                return -ENOMEM;
        }
        m->n_vertices = nv;
        m->n_triangles = nt;
        return 0;
}

int mesh_copy(const struct brdfc_mesh *src, struct brdfc_mesh *ret)
{
        struct brdfc_mesh m;
        int r = mesh_alloc(&m, src->n_vertices, src->n_triangles);

        if (r < 0)
                return r;
        memcpy(m.positions, src->positions, sizeof(float) * 3 * m.n_vertices);
        if (src->normals)
                memcpy(m.normals, src->normals, sizeof(float) * 3 * m.n_vertices);
        else {
                free(m.normals);
                m.normals = NULL;
        }
        memcpy(m.indices, src->indices, sizeof(uint32_t) * 3 * m.n_triangles);
        m.material = src->material;
        if (src->colors) {
                m.colors = malloc(sizeof(float) * 3 * m.n_vertices);
                if (!m.colors) {
                        mesh_free(&m);
                        return -ENOMEM;
                }
                memcpy(m.colors, src->colors, sizeof(float) * 3 * m.n_vertices);
        }
        memcpy(m.origin, src->origin, sizeof(m.origin));
        *ret = m;
        return 0;
}

/* Positions come first: a NaN position is a broken file, reported before
 * anything tries to compute normals from it. */
/* Coordinates beyond this are absurd for any scan (1e18 mm is 100 light
 * years) and leave no headroom: a placement's scale would overflow float
 * to infinity (found by the mesh fuzzer with coordinates near FLT_MAX). */
#define MESH_MAX_COORD 1e18

static int check_positions(const struct brdfc_mesh *m, const char *what, struct core_error *err)
{
        for (size_t v = 0; v < m->n_vertices; v++)
                for (int k = 0; k < 3; k++) {
                        float x = m->positions[3 * v + k];

                        if (!isfinite(x))
                                return core_error_set(err, -EINVAL, "%s: vertex %zu: position is %s",
                                                      what, v, isnan(x) ? "NaN" : "infinite");
                        if (fabsf(x) > MESH_MAX_COORD)
                                return core_error_set(err, -ERANGE,
                                                      "%s: vertex %zu: coordinate %g is beyond the limit of %g",
                                                      what, v, (double)x, MESH_MAX_COORD);
                }
        return 0;
}

/* Next line of f that is not blank or a comment; NULL at the end. */
static char *off_line(FILE *f, char *buf, int size)
{
        while (fgets(buf, size, f)) {
                char *p = buf + strspn(buf, " \t\r\n");

                if (*p && *p != '#')
                        return p;
        }
        return NULL;
}

/* A header count: decimal digits only (strtoull would take "-1" as 2^64-1
 * and "0x10" as 16). Sets *end past the digits. */
static int parse_count(const char *s, const char **end, uint64_t *ret)
{
        uint64_t v = 0;
        const char *p = s;

        for (; *p >= '0' && *p <= '9'; p++) {
                if (v > (UINT64_MAX - 9) / 10)
                        return -ERANGE;
                v = 10 * v + (uint64_t)(*p - '0');
        }
        if (p == s)
                return -EINVAL;
        *end = p;
        *ret = v;
        return 0;
}

/* Header counts against the client's limits and the file size: assimp
 * allocates what a header declares before it reads a byte of data, so a
 * 30-byte file claiming 4e9 vertices would otherwise cost 64 GB. min_*
 * are the fewest bytes one vertex / face can take in the file. */
static int check_counts(const char *name, uint64_t nv, uint64_t nf, uint64_t min_v, uint64_t min_f,
                        uint64_t data_bytes, struct core_error *err)
{
        if (nv > MESH_MAX_VERTICES)
                return core_error_set(err, -E2BIG, "%s: header declares %llu vertices, more than the limit of %u",
                                      name, (unsigned long long)nv, MESH_MAX_VERTICES);
        if (nf > MESH_MAX_TRIANGLES)
                return core_error_set(err, -E2BIG, "%s: header declares %llu faces, more than the limit of %u",
                                      name, (unsigned long long)nf, MESH_MAX_TRIANGLES);
        /* Both counts are below 2^25 and the minima below 2^12: no overflow. */
        if (nv * min_v + nf * min_f > data_bytes)
                return core_error_set(err, -EINVAL,
                                      "%s: header declares %llu vertices and %llu faces, which need at least %llu bytes, but the file has only %llu",
                                      name, (unsigned long long)nv, (unsigned long long)nf,
                                      (unsigned long long)(nv * min_v + nf * min_f), (unsigned long long)data_bytes);
        return 0;
}

/* OFF: header, "V F E", V vertex lines, F face lines "k i1 .. ik". Checks
 * the counts, then the face indices (assimp's OFF reader clamps them). */
static int off_check(const char *path, const char *name, struct core_error *err)
{
        char buf[4096], *p, *end;
        const char *q;
        uint64_t nv, nf;
        struct stat st;
        FILE *f = fopen(path, "re");
        int r = 0;

        if (!f)
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        p = off_line(f, buf, sizeof(buf));
        /* The keyword (OFF, COFF, NOFF, 4OFF, ...), possibly followed by the
         * counts on the same line. */
        if (p && p[strspn(p, "0123456789")] != ' ' && strstr(p, "OFF")) {
                p += strcspn(p, " \t\r\n");
                p += strspn(p, " \t\r\n");
                if (!*p)
                        p = off_line(f, buf, sizeof(buf));
        }
        r = p ? parse_count(p, &q, &nv) : -EINVAL;
        if (r == 0 && !strchr(" \t", *q))
                r = -EINVAL;
        if (r == 0)
                r = parse_count(q + strspn(q, " \t"), &q, &nf);
        if (r == -ERANGE) {
                /* More digits than 64 bits hold: assimp would wrap or
                 * saturate it and allocate accordingly. */
                fclose(f);
                return core_error_set(err, -E2BIG, "%s: header count does not fit in 64 bits", name);
        }
        if (r < 0) {
                fclose(f);
                return 0; /* let assimp report what it makes of it */
        }
        /* The smallest vertex is "0 0 0\n" (6 bytes), the smallest face
         * "3\n" (2, a bound: a real face is longer). The data follow a
         * header of at least 4 bytes, so the whole file size bounds them
         * with room for a last line without its newline. */
        if (fstat(fileno(f), &st) == 0)
                r = check_counts(name, nv, nf, 6, 2, (uint64_t)st.st_size, err);
        for (uint64_t v = 0; r == 0 && v < nv && off_line(f, buf, sizeof(buf)); v++)
                ;
        for (uint64_t t = 0; r == 0 && t < nf && (p = off_line(f, buf, sizeof(buf))); t++) {
                unsigned long k = strtoul(p, &end, 10);

                for (unsigned long j = 0; j < k && end != p; j++) {
                        unsigned long ix;

                        p = end;
                        ix = strtoul(p, &end, 10);
                        /* strtoul takes "-1" as ULONG_MAX: name the sign. */
                        if (end != p && p[strspn(p, " \t")] == '-') {
                                r = core_error_set(err, -EINVAL, "%s: face %llu: index %.*s is negative",
                                                   name, (unsigned long long)t,
                                                   (int)(end - p - strspn(p, " \t")), p + strspn(p, " \t"));
                                break;
                        }
                        if (end != p && ix >= nv)
                                r = core_error_set(err, -EINVAL, "%s: face %llu: index %lu out of range (%llu vertices)",
                                                   name, (unsigned long long)t, ix, (unsigned long long)nv);
                }
        }
        fclose(f);
        return r;
}

/* ---- COFF ------------------------------------------------------------------
 * assimp 5.2's OFF reader takes vertex colours only as four values (RGBA),
 * keeps them unscaled (255 stays 255, far outside [0, 1]), and refuses
 * the COFF that CGAL writes (three values r g b, "# comments" after the
 * numbers): "Cannot parse string ... as a real number". So a COFF file is
 * read here, checked, and handed to assimp rewritten as the RGBA COFF it
 * reads: comments dropped, positions and indices as written, colours as
 * floats in [0, 1] (integers of a file that has no fractional colour value
 * are 0..255 and divided by 255), face colours dropped. assimp still
 * triangulates the polygons, as for any OFF. */

/* The longest line of a COFF file (a face of many vertices). */
#define COFF_LINE_MAX (1u << 20)
#define COFF_TOKENS_MAX 16

struct coff_reader {
        FILE *f;
        char *line;
        size_t cap;
        unsigned long long lineno;
        int rc; /* -E2BIG: a line over COFF_LINE_MAX */
};

/* Next line that is not blank once its comment is cut; NULL at the end
 * (r->rc < 0 for a line too long). */
static char *coff_line(struct coff_reader *r)
{
        ssize_t n;

        while ((n = getline(&r->line, &r->cap, r->f)) >= 0) {
                char *p, *hash;

                r->lineno++;
                if ((size_t)n > COFF_LINE_MAX) {
                        r->rc = -E2BIG;
                        return NULL;
                }
                hash = memchr(r->line, '#', (size_t)n);
                if (hash)
                        *hash = '\0';
                p = r->line + strspn(r->line, " \t\r\n");
                if (*p)
                        return p;
        }
        return NULL;
}

/* The line of element i of n ("vertices", "faces"), or NULL with the
 * error set: a line too long, or the file ending before element i. */
static char *coff_element_line(struct coff_reader *rd, const char *name, const char *what, uint64_t i,
                               uint64_t n, int *ret_r, struct core_error *err)
{
        char *p = coff_line(rd);

        if (p)
                return p;
        *ret_r = rd->rc ? rd->rc : -EINVAL;
        if (rd->rc)
                core_error_set(err, *ret_r, "%s: line %llu: longer than %u bytes", name, rd->lineno, COFF_LINE_MAX);
        else
                core_error_set(err, *ret_r, "%s: ends after %llu of %llu %s", name, (unsigned long long)i,
                               (unsigned long long)n, what);
        return NULL;
}

/* Splits at blanks; at most max tokens kept, the count of all returned. */
static int coff_split(char *p, char **tok, int max)
{
        char *save = NULL;
        int n = 0;

        for (char *t = strtok_r(p, " \t\r\n", &save); t; t = strtok_r(NULL, " \t\r\n", &save)) {
                if (n < max)
                        tok[n] = t;
                n++;
        }
        return n;
}

static bool coff_number(const char *t, double *ret)
{
        char *end;

        errno = 0;
        *ret = strtod(t, &end);
        return end != t && !*end && errno != ERANGE && isfinite(*ret);
}

/* A colour value written as an integer (no fraction, no exponent). */
static bool coff_integer(const char *t)
{
        return t[strspn(t, "+-0123456789")] == '\0';
}

struct obuf {
        char *p;
        size_t len, cap;
};

static int obuf_printf(struct obuf *o, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static int obuf_printf(struct obuf *o, const char *fmt, ...)
{
        for (;;) {
                va_list ap;
                int n;

                va_start(ap, fmt);
                n = vsnprintf(o->p ? o->p + o->len : NULL, o->p ? o->cap - o->len : 0, fmt, ap);
                va_end(ap);
                if (n < 0)
                        return -EINVAL;
                if (o->p && o->len + (size_t)n < o->cap) {
                        o->len += (size_t)n;
                        return 0;
                }
                size_t nc = o->cap ? o->cap : 1 << 16;

                while (nc <= o->len + (size_t)n)
                        nc *= 2;
                char *np = realloc(o->p, nc);

                if (!np)
                        return -ENOMEM;
                o->p = np;
                o->cap = nc;
        }
}

/* The OFF keyword of the file: "COFF", "CNOFF" (colours) and the others. */
static bool off_has_colors(const char *path)
{
        char buf[256], *p;
        FILE *f = fopen(path, "re");
        bool yes = false;

        if (!f)
                return false;
        p = off_line(f, buf, sizeof(buf));
        if (p) {
                size_t n = strcspn(p, " \t\r\n#");

                yes = n >= 4 && memcmp(p + n - 3, "OFF", 3) == 0 && memchr(p, 'C', n) != NULL;
        }
        fclose(f);
        return yes;
}

/* One pass over the file: checks everything; with out, writes the RGBA
 * COFF (colours scaled by scale). *ret_int: every colour value is an
 * integer (then they are 0..255). */
static int coff_pass(const char *path, const char *name, struct obuf *out, double scale, bool *ret_int,
                     struct core_error *err)
{
        struct coff_reader rd = { .f = fopen(path, "re") };
        char *tok[COFF_TOKENS_MAX], *p;
        uint64_t nv = 0, nf = 0;
        unsigned skip = 0;   /* normals of CNOFF */
        bool all_int = true;
        int n, r = 0;

        if (!rd.f)
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        p = coff_line(&rd);
        n = p ? coff_split(p, tok, COFF_TOKENS_MAX) : 0;
        if (n < 1 || (strcmp(tok[0], "COFF") != 0 && strcmp(tok[0], "CNOFF") != 0)) {
                r = core_error_set(err, -EINVAL, "%s: OFF variant \"%.16s\" is not supported (OFF, COFF or CNOFF)", name,
                                   n >= 1 ? tok[0] : "");
                goto out;
        }
        skip = strcmp(tok[0], "CNOFF") == 0 ? 3 : 0;
        if (n == 1) {
                p = coff_line(&rd);
                n = p ? coff_split(p, tok, COFF_TOKENS_MAX) : 0;
        } else {
                memmove(tok, tok + 1, sizeof(tok[0]) * (size_t)(n < COFF_TOKENS_MAX ? n - 1 : COFF_TOKENS_MAX - 1));
                n--;
        }
        {
                const char *e1 = NULL, *e2 = NULL;

                if (n < 2 || n > 3 || parse_count(tok[0], &e1, &nv) < 0 || *e1 || parse_count(tok[1], &e2, &nf) < 0 ||
                    *e2) {
                        r = core_error_set(err, -EINVAL, "%s: line %llu: want the counts \"vertices faces edges\"", name,
                                           rd.lineno);
                        goto out;
                }
        }
        r = check_counts(name, nv, nf, 6, 2, UINT64_MAX, err);
        if (r == 0 && out)
                r = obuf_printf(out, "COFF\n%llu %llu 0\n", (unsigned long long)nv, (unsigned long long)nf);
        for (uint64_t v = 0; r == 0 && v < nv; v++) {
                unsigned want = 3 + skip, ncol;
                double x;

                p = coff_element_line(&rd, name, "vertices", v, nv, &r, err);
                if (!p)
                        break;
                n = coff_split(p, tok, COFF_TOKENS_MAX);
                ncol = n > (int)want ? (unsigned)n - want : 0;
                if (ncol != 3 && ncol != 4) {
                        r = core_error_set(err, -EINVAL, "%s: line %llu: vertex %llu has %d values, want %u (x y z%s r g b [a])",
                                           name, rd.lineno, (unsigned long long)v, n, want + 3, skip ? " nx ny nz" : "");
                        break;
                }
                for (int k = 0; k < n && r == 0; k++) {
                        if (!coff_number(tok[k], &x))
                                r = core_error_set(err, -EINVAL, "%s: line %llu: vertex %llu: \"%.32s\" is not a finite number",
                                                   name, rd.lineno, (unsigned long long)v, tok[k]);
                        else if (k >= (int)want && k < (int)want + 3 && !coff_integer(tok[k]))
                                all_int = false;
                }
                if (r < 0 || !out)
                        continue;
                r = obuf_printf(out, "%s %s %s", tok[0], tok[1], tok[2]);
                for (unsigned k = 0; r == 0 && k < 3; k++) {
                        double c;

                        coff_number(tok[want + k], &c);
                        c *= scale;
                        if (!(c >= 0.0 && c <= 1.0))
                                r = core_error_set(err, -EINVAL,
                                                   "%s: line %llu: vertex %llu: colour value %.32s is not in %s (COFF colours are floats in [0, 1], or integers in [0, 255] in a file with no fractional one)",
                                                   name, rd.lineno, (unsigned long long)v, tok[want + k],
                                                   scale == 1.0 ? "[0, 1]" : "[0, 255]");
                        else
                                r = obuf_printf(out, " %.9g", (double)(float)c);
                }
                if (r == 0)
                        r = obuf_printf(out, " 1\n");
        }
        for (uint64_t t = 0; r == 0 && t < nf; t++) {
                char *save = NULL, *q;
                uint64_t k = 0, ix;
                const char *end;
                unsigned extra = 0;

                p = coff_element_line(&rd, name, "faces", t, nf, &r, err);
                if (!p)
                        break;
                q = strtok_r(p, " \t\r\n", &save);
                if (parse_count(q, &end, &k) < 0 || *end || k == 0 || k > nv) {
                        r = core_error_set(err, -EINVAL, "%s: line %llu: face %llu: vertex count \"%.32s\" is not in [1, %llu]",
                                           name, rd.lineno, (unsigned long long)t, q, (unsigned long long)nv);
                        break;
                }
                if (out)
                        r = obuf_printf(out, "%llu", (unsigned long long)k);
                for (uint64_t j = 0; r == 0 && j < k; j++) {
                        q = strtok_r(NULL, " \t\r\n", &save);
                        if (!q)
                                r = core_error_set(err, -EINVAL, "%s: line %llu: face %llu: %llu of %llu indices", name,
                                                   rd.lineno, (unsigned long long)t, (unsigned long long)j,
                                                   (unsigned long long)k);
                        else if (parse_count(q, &end, &ix) < 0 || *end)
                                r = core_error_set(err, -EINVAL, "%s: line %llu: face %llu: index \"%.32s\" is not a count",
                                                   name, rd.lineno, (unsigned long long)t, q);
                        else if (ix >= nv)
                                r = core_error_set(err, -EINVAL, "%s: face %llu: index %llu out of range (%llu vertices)",
                                                   name, (unsigned long long)t, (unsigned long long)ix,
                                                   (unsigned long long)nv);
                        else if (out)
                                r = obuf_printf(out, " %llu", (unsigned long long)ix);
                }
                while (r == 0 && strtok_r(NULL, " \t\r\n", &save))
                        extra++;
                if (r == 0 && extra > 4)
                        r = core_error_set(err, -EINVAL, "%s: line %llu: face %llu: %u values after the indices, want at most 4 (a face colour)",
                                           name, rd.lineno, (unsigned long long)t, extra);
                if (r == 0 && out)
                        r = obuf_printf(out, "\n");
        }
        if (r == -ENOMEM)
                core_error_set(err, r, "%s: out of memory", name);
out:
        free(rd.line);
        fclose(rd.f);
        if (r == 0)
                *ret_int = all_int;
        return r;
}

/* The COFF file at path as the RGBA COFF assimp reads, in *ret (malloc'ed). */
static int coff_rewrite(const char *path, const char *name, struct obuf *ret, struct core_error *err)
{
        struct obuf o = { 0 };
        bool all_int = false;
        int r = coff_pass(path, name, NULL, 1.0, &all_int, err);

        if (r == 0)
                r = coff_pass(path, name, &o, all_int ? 1.0 / 255.0 : 1.0, &all_int, err);
        if (r < 0) {
                free(o.p);
                return r;
        }
        *ret = o;
        return 0;
}

/* ---- PLY header ----------------------------------------------------------
 * assimp 5.2's PLY reader loops forever on some broken headers (a
 * misspelt "element", a list with an unknown type: reliability finding 3),
 * and it trusts element counts. So the header is checked strictly against
 * the PLY grammar (Turk's ply.h: ply, format, then element / property /
 * comment / obj_info lines up to end_header) before assimp sees the file. */

/* The whole header must fit here; real headers are a few hundred bytes. */
#define PLY_HEADER_MAX 65536
#define PLY_MAX_ELEMENTS 64
#define PLY_MAX_TOKENS 6

enum ply_format { PLY_NONE, PLY_ASCII, PLY_BINARY };

struct ply_element {
        char name[32];
        uint64_t count;
        unsigned n_props;
        /* Fewest bytes one entry takes: binary, the scalar sizes plus each
         * list's count; ASCII, one digit and a separator per property. */
        uint64_t min_bytes;
};

struct ply_header {
        enum ply_format format;
        unsigned n_elements;
        struct ply_element el[PLY_MAX_ELEMENTS];
        size_t length; /* bytes up to and including end_header's newline */
};

/* Size in bytes of a PLY scalar type, 0 for an unknown name. */
static unsigned ply_type_size(const char *t)
{
        static const struct {
                const char *name;
                unsigned size;
        } types[] = {
                { "char", 1 },   { "uchar", 1 },  { "int8", 1 },   { "uint8", 1 },    { "short", 2 },
                { "ushort", 2 }, { "int16", 2 },  { "uint16", 2 }, { "int", 4 },      { "uint", 4 },
                { "int32", 4 },  { "uint32", 4 }, { "float", 4 },  { "float32", 4 },  { "double", 8 },
                { "float64", 8 },
        };

        for (size_t i = 0; i < sizeof(types) / sizeof(types[0]); i++)
                if (strcmp(t, types[i].name) == 0)
                        return types[i].size;
        return 0;
}

/* Splits line in place at blanks; returns the number of tokens, at most
 * PLY_MAX_TOKENS + 1 (more than any valid line has). */
static int ply_split(char *line, char *tok[PLY_MAX_TOKENS + 1])
{
        char *save = NULL;
        int n = 0;

        for (char *p = strtok_r(line, " \t", &save); p && n <= PLY_MAX_TOKENS; p = strtok_r(NULL, " \t", &save))
                tok[n++] = p;
        return n;
}

static int ply_format_line(struct ply_header *h, char **tok, int n, const char *where,
                           struct core_error *err)
{
        if (h->format != PLY_NONE)
                return core_error_set(err, -EINVAL, "%s: a second format line", where);
        if (n != 3 || strcmp(tok[2], "1.0") != 0)
                return core_error_set(err, -EINVAL, "%s: want \"format <ascii|binary_little_endian|binary_big_endian> 1.0\"",
                                      where);
        if (strcmp(tok[1], "ascii") == 0)
                h->format = PLY_ASCII;
        else if (strcmp(tok[1], "binary_little_endian") == 0 || strcmp(tok[1], "binary_big_endian") == 0)
                h->format = PLY_BINARY;
        else
                return core_error_set(err, -EINVAL, "%s: unknown format \"%.32s\"", where, tok[1]);
        return 0;
}

static int ply_element_line(struct ply_header *h, char **tok, int n, const char *where,
                            struct core_error *err)
{
        struct ply_element *e;
        const char *end;

        if (h->format == PLY_NONE)
                return core_error_set(err, -EINVAL, "%s: element before the format line", where);
        if (n != 3)
                return core_error_set(err, -EINVAL, "%s: want \"element <name> <count>\"", where);
        if (h->n_elements == PLY_MAX_ELEMENTS)
                return core_error_set(err, -E2BIG, "%s: more than %d elements", where, PLY_MAX_ELEMENTS);
        e = &h->el[h->n_elements];
        if (parse_count(tok[2], &end, &e->count) < 0 || *end)
                return core_error_set(err, -EINVAL, "%s: element %.32s: count \"%.32s\" is not a number", where,
                                      tok[1], tok[2]);
        snprintf(e->name, sizeof(e->name), "%s", tok[1]);
        e->n_props = 0;
        e->min_bytes = 0;
        h->n_elements++;
        return 0;
}

static int ply_property_line(struct ply_header *h, char **tok, int n, const char *where,
                             struct core_error *err)
{
        struct ply_element *e;
        unsigned size;

        if (h->n_elements == 0)
                return core_error_set(err, -EINVAL, "%s: property before any element", where);
        e = &h->el[h->n_elements - 1];
        if (n == 5 && strcmp(tok[1], "list") == 0) {
                size = ply_type_size(tok[2]);
                if (size == 0 || strcmp(tok[2], "float") == 0 || strcmp(tok[2], "double") == 0 ||
                    strcmp(tok[2], "float32") == 0 || strcmp(tok[2], "float64") == 0)
                        return core_error_set(err, -EINVAL, "%s: list count type \"%.32s\" is not an integer type",
                                              where, tok[2]);
                if (ply_type_size(tok[3]) == 0)
                        return core_error_set(err, -EINVAL, "%s: unknown list item type \"%.32s\"", where, tok[3]);
        } else if (n == 3) {
                size = ply_type_size(tok[1]);
                if (size == 0)
                        return core_error_set(err, -EINVAL, "%s: unknown property type \"%.32s\"", where, tok[1]);
        } else {
                return core_error_set(err, -EINVAL,
                                      "%s: want \"property <type> <name>\" or \"property list <type> <type> <name>\"",
                                      where);
        }
        e->n_props++;
        e->min_bytes += h->format == PLY_BINARY ? size : 2;
        return 0;
}

/* One header line (without its newline); *done at end_header. */
static int ply_line(struct ply_header *h, char *line, size_t len, unsigned lineno, bool *done,
                    const char *name, struct core_error *err)
{
        char *tok[PLY_MAX_TOKENS + 1], where[96];
        int n;

        snprintf(where, sizeof(where), "%.60s: PLY header line %u", name, lineno);
        /* By length: a NUL byte must not end the line early. */
        for (const char *p = line; p < line + len; p++)
                if ((unsigned char)*p < 0x20 && *p != '\t')
                        return core_error_set(err, -EINVAL, "%s: byte 0x%02x is not text", where, (unsigned char)*p);
                else if ((unsigned char)*p >= 0x7f)
                        return core_error_set(err, -EINVAL, "%s: byte 0x%02x is not ASCII text", where,
                                              (unsigned char)*p);
        if (lineno == 1)
                return strcmp(line, "ply") == 0 ? 0 : core_error_set(err, -EINVAL, "%s: want \"ply\"", where);
        if (strncmp(line, "comment", 7) == 0 && (!line[7] || line[7] == ' ' || line[7] == '\t'))
                return 0;
        if (strncmp(line, "obj_info", 8) == 0 && (!line[8] || line[8] == ' ' || line[8] == '\t'))
                return 0;
        n = ply_split(line, tok);
        if (n == 0)
                return core_error_set(err, -EINVAL, "%s: blank line", where);
        if (strcmp(tok[0], "format") == 0)
                return ply_format_line(h, tok, n, where, err);
        if (strcmp(tok[0], "element") == 0)
                return ply_element_line(h, tok, n, where, err);
        if (strcmp(tok[0], "property") == 0)
                return ply_property_line(h, tok, n, where, err);
        if (strcmp(tok[0], "end_header") == 0 && n == 1) {
                if (h->format == PLY_NONE)
                        return core_error_set(err, -EINVAL, "%s: end_header without a format line", where);
                *done = true;
                return 0;
        }
        return core_error_set(err, -EINVAL, "%s: unknown keyword \"%.32s\"", where, tok[0]);
}

/* Parses the header in buf (len bytes, NUL-terminated by the caller). */
static int ply_parse(char *buf, size_t len, const char *name, struct ply_header *h,
                     struct core_error *err)
{
        unsigned lineno = 0;
        bool done = false;
        char *line = buf;
        int r;

        memset(h, 0, sizeof(*h));
        while (!done) {
                char *nl = memchr(line, '\n', len - (size_t)(line - buf));

                if (!nl)
                        return core_error_set(err, -EINVAL, "%s: PLY header has no end_header in its first %d bytes",
                                              name, PLY_HEADER_MAX);
                size_t n = (size_t)(nl - line);

                /* CRLF headers are common (Windows exporters). */
                if (n > 0 && line[n - 1] == '\r')
                        n--;
                line[n] = '\0';
                r = ply_line(h, line, n, ++lineno, &done, name, err);
                if (r < 0)
                        return r;
                line = nl + 1;
        }
        h->length = (size_t)(line - buf);
        return 0;
}

/* Every element's count against the data that follow the header; vertex
 * and face counts against the client's limits. */
static int ply_check_sizes(const struct ply_header *h, uint64_t file_size, const char *name,
                           struct core_error *err)
{
        uint64_t left = file_size - h->length, nv = 0, nf = 0;
        /* ASCII: the last value may lack its separator. */
        uint64_t need = 0, slack = h->format == PLY_ASCII ? 1 : 0;

        for (unsigned i = 0; i < h->n_elements; i++) {
                const struct ply_element *e = &h->el[i];

                if (e->count == 0)
                        continue;
                if (e->n_props == 0)
                        return core_error_set(err, -EINVAL, "%s: PLY element %s: %llu entries with no properties",
                                              name, e->name, (unsigned long long)e->count);
                if (strcmp(e->name, "vertex") == 0)
                        nv = e->count;
                else if (strcmp(e->name, "face") == 0)
                        nf = e->count;
                /* min_bytes <= 8 * PLY_HEADER_MAX: compare by division. */
                if (e->count > (left + slack - need) / e->min_bytes)
                        return core_error_set(err, -EINVAL,
                                              "%s: PLY element %s: %llu entries need at least %llu bytes each, but the file has %llu after the header",
                                              name, e->name, (unsigned long long)e->count,
                                              (unsigned long long)e->min_bytes, (unsigned long long)left);
                need += e->count * e->min_bytes;
        }
        return check_counts(name, nv, nf, 0, 0, 0, err);
}

/* Up to max bytes from the start of fd into buf: the count, or -errno. */
static ssize_t read_head(int fd, void *buf, size_t max)
{
        size_t n = 0;

        while (n < max) {
                ssize_t got = read(fd, (char *)buf + n, max - n);

                if (got < 0 && errno == EINTR)
                        continue;
                if (got < 0)
                        return -errno;
                if (got == 0)
                        break;
                n += (size_t)got;
        }
        return (ssize_t)n;
}

static int ply_check(const char *path, const char *name, struct core_error *err)
{
        struct ply_header *h = NULL;
        char *buf = malloc(PLY_HEADER_MAX + 1);
        int fd = open(path, O_RDONLY | O_CLOEXEC);
        struct stat st;
        ssize_t len = 0;
        int r;

        if (fd < 0 || !buf) {
                r = fd < 0 ? -errno : -ENOMEM;
                r = core_error_set(err, r, "%s: %s", path, strerror(-r));
                goto out;
        }
        len = read_head(fd, buf, PLY_HEADER_MAX);
        if (len < 0) {
                r = core_error_set(err, (int)len, "%s: %s", path, strerror((int)-len));
                goto out;
        }
        buf[len] = '\0';
        h = malloc(sizeof(*h));
        if (!h || fstat(fd, &st) < 0) {
                r = core_error_set(err, h ? -errno : -ENOMEM, "%s: cannot check the PLY header", path);
                goto out;
        }
        r = ply_parse(buf, (size_t)len, name, h, err);
        if (r == 0)
                r = ply_check_sizes(h, (uint64_t)st.st_size, name, err);
out:
        if (fd >= 0)
                close(fd);
        free(buf);
        free(h);
        return r;
}

static bool has_ext(const char *path, const char *ext)
{
        const char *dot = strrchr(base_name(path), '.');

        return dot && strcasecmp(dot, ext) == 0;
}

/* A .glb must start with glTF's magic and a .gltf with a JSON object.
 * Not a full check (assimp's glTF reader does that): two importers claim
 * each of these extensions, so assimp asks them to look at the content,
 * and when both decline it offers the file to every importer by content
 * sniffing. The PLY reader claims any file with "ply" in its first 200
 * bytes, and a broken PLY header behind a .glb name hung it (fuzz-mesh,
 * regress/mesh/glb-sniffed-ply-hang) without the PLY check above ever
 * running. The extension picks the format; content of another format is
 * refused here, by name. */
static int gltf_check(const char *path, const char *name, bool binary, struct core_error *err)
{
        unsigned char head[64];
        int fd = open(path, O_RDONLY | O_CLOEXEC);
        ssize_t got;
        size_t n, i = 0;

        if (fd < 0)
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        got = read_head(fd, head, sizeof(head));
        close(fd);
        if (got < 0)
                return core_error_set(err, (int)got, "%s: %s", path, strerror((int)-got));
        n = (size_t)got;
        if (binary) {
                if (n < 4 || memcmp(head, "glTF", 4) != 0)
                        return core_error_set(err, -EINVAL,
                                              "%s: not a binary glTF file (it does not start with \"glTF\"; the extension .glb picks the format)",
                                              name);
                return 0;
        }
        if (n >= 3 && memcmp(head, "\xef\xbb\xbf", 3) == 0) /* a UTF-8 byte order mark */
                i = 3;
        while (i < n && (head[i] == ' ' || head[i] == '\t' || head[i] == '\n' || head[i] == '\r'))
                i++;
        if (i >= n || head[i] != '{')
                return core_error_set(err, -EINVAL,
                                      "%s: not a glTF file (a .gltf file is a JSON object, starting with '{'; the extension .gltf picks the format)",
                                      name);
        return 0;
}

/* The header checks, the COFF rewrite, then assimp (mesh_assimp_read:
 * the import, checks on the raw import, post-processing, flattening). */
static int import_read(const char *path, const char *name, struct brdfc_mesh *ret, struct core_error *err)
{
        int r;

        /* Headers first: assimp allocates what they declare, and its PLY
         * reader can hang on a broken one. */
        if (has_ext(path, ".off"))
                r = off_check(path, name, err);
        else if (has_ext(path, ".ply"))
                r = ply_check(path, name, err);
        else if (has_ext(path, ".glb") || has_ext(path, ".gltf"))
                r = gltf_check(path, name, has_ext(path, ".glb"), err);
        else
                r = 0;
        if (r < 0)
                return r;
        if (has_ext(path, ".off") && off_has_colors(path)) {
                struct obuf o;

                r = coff_rewrite(path, name, &o, err);
                if (r < 0)
                        return r;
                r = mesh_assimp_read(path, o.p, o.len, name, ret, err);
                free(o.p);
                return r;
        }
        return mesh_assimp_read(path, NULL, 0, name, ret, err);
}

/* The import proper, in whichever process runs it. */
static int import_here(const char *path, const char *name, struct brdfc_mesh *ret,
                       struct core_error *err)
{
        struct brdfc_mesh m;
        int r;

        r = import_read(path, name, &m, err);
        if (r < 0)
                return r;
        r = check_positions(&m, name, err);
        if (r == 0)
                r = mesh_fix_normals(&m, err);
        if (r == 0)
                r = mesh_validate(&m, name, err);
        if (r < 0) {
                if (err && strncmp(err->msg, name, strlen(name)) != 0)
                        core_error_prefix(err, "%s", name);
                mesh_free(&m);
                return r;
        }
        *ret = m;
        return 0;
}

/* ---- import in a child process -------------------------------------------
 * The header checks catch the importer hangs we know of; this catches the
 * ones we do not (and importer crashes): assimp runs in a forked child
 * that sends the arrays back over a pipe, and the parent kills it when it
 * runs past the time limit. */

/* A libFuzzer build (clang, -fsanitize=fuzzer-no-link) imports in process
 * by default: coverage counters, ASan reports and leaks of a child never
 * reach the fuzzer. */
#if defined(__has_feature)
#if __has_feature(coverage_sanitizer)
#define MESH_IMPORT_DEFAULT_MS 0u
#endif
#endif
#ifndef MESH_IMPORT_DEFAULT_MS
#define MESH_IMPORT_DEFAULT_MS MESH_IMPORT_TIME_LIMIT_MS
#endif

static unsigned import_time_limit_ms = MESH_IMPORT_DEFAULT_MS;
static const char *helper_exe; /* NULL: fork (single-threaded) or in process */
static bool (*cancel_fn)(void);

void mesh_import_set_time_limit(unsigned ms)
{
        import_time_limit_ms = ms;
}

void mesh_import_set_helper(const char *exe)
{
        helper_exe = exe;
}

void mesh_import_set_cancel(bool (*fn)(void))
{
        cancel_fn = fn;
}

bool mesh_import_cancelled(void)
{
        return cancel_fn && cancel_fn();
}

/* What the child sends first; the arrays follow when r == 0. */
struct import_reply {
        int32_t r;
        uint32_t n_vertices, n_triangles;
        uint32_t has_colors; /* then the colours follow the normals */
        char msg[CORE_ERROR_MSG_MAX];
};

static int write_all(int fd, const void *buf, size_t len)
{
        const char *p = buf;

        while (len > 0) {
                ssize_t w = write(fd, p, len);

                if (w < 0 && errno == EINTR)
                        continue;
                if (w <= 0)
                        return -errno;
                p += w;
                len -= (size_t)w;
        }
        return 0;
}

/* parent: the pid that started this child; if it is gone already (it died
 * before PR_SET_PDEATHSIG took effect), nobody waits for the answer. */
static _Noreturn void import_child(int fd, const char *path, const char *name, pid_t parent)
{
        struct core_error err = { 0 };
        struct import_reply rep;
        struct brdfc_mesh m;

        /* Dies with the parent: no orphaned importer spinning forever. And
         * Ctrl-C stops it even where the parent catches SIGINT. */
        prctl(PR_SET_PDEATHSIG, SIGKILL);
        if (getppid() != parent)
                _exit(1);
        signal(SIGINT, SIG_DFL);
        signal(SIGTERM, SIG_DFL);
        memset(&rep, 0, sizeof(rep));
        rep.r = import_here(path, name, &m, &err);
        snprintf(rep.msg, sizeof(rep.msg), "%s", err.msg);
        if (rep.r == 0) {
                rep.n_vertices = m.n_vertices;
                rep.n_triangles = m.n_triangles;
                rep.has_colors = m.colors != NULL;
        }
        if (write_all(fd, &rep, sizeof(rep)) < 0 ||
            (rep.r == 0 && (write_all(fd, m.positions, sizeof(float) * 3 * m.n_vertices) < 0 ||
                            write_all(fd, m.normals, sizeof(float) * 3 * m.n_vertices) < 0 ||
                            (m.colors && write_all(fd, m.colors, sizeof(float) * 3 * m.n_vertices) < 0) ||
                            write_all(fd, m.indices, sizeof(uint32_t) * 3 * m.n_triangles) < 0)))
                _exit(1);
        /* _exit: no atexit handlers or leak report of the parent's state. */
        _exit(0);
}

/* The fd the helper process writes its answer to. */
#define HELPER_FD 3

int mesh_import_helper_main(int argc, char **argv)
{
        char *end;
        long parent;

        if (argc != 4 || strcmp(argv[1], MESH_IMPORT_HELPER_ARG) != 0) {
                fprintf(stderr, "%s: internal command of brdfctl (the mesh importer process)\n", argv[0]);
                return 2;
        }
        errno = 0;
        parent = strtol(argv[2], &end, 10);
        if (errno || *end || parent <= 1) {
                fprintf(stderr, "%s: bad parent pid \"%s\"\n", argv[1], argv[2]);
                return 2;
        }
        import_child(HELPER_FD, argv[3], base_name(argv[3]), (pid_t)parent);
}

static int64_t now_ms(void)
{
        struct timespec ts;

        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* Reads len bytes before deadline (CLOCK_MONOTONIC ms): 0, -ETIMEDOUT,
 * -ECANCELED (the cancel hook said so), or -EPIPE when the child ended
 * first. The wait is sliced: in a threaded process (batch) a signal may be
 * delivered to another thread and never interrupt this poll. */
static int read_all(int fd, void *buf, size_t len, int64_t deadline)
{
        char *p = buf;

        while (len > 0) {
                struct pollfd pfd = { .fd = fd, .events = POLLIN };
                int64_t left = deadline - now_ms();
                ssize_t got;
                int n;

                if (mesh_import_cancelled())
                        return -ECANCELED;
                if (left <= 0)
                        return -ETIMEDOUT;
                n = poll(&pfd, 1, left > 100 ? 100 : (int)left);
                if (n < 0 && errno == EINTR)
                        continue;
                if (n < 0)
                        return -errno;
                if (n == 0)
                        continue;
                got = read(fd, p, len);
                if (got < 0 && (errno == EINTR || errno == EAGAIN))
                        continue;
                if (got < 0)
                        return -errno;
                if (got == 0)
                        return -EPIPE;
                p += got;
                len -= (size_t)got;
        }
        return 0;
}

static int read_reply(int fd, const char *name, struct brdfc_mesh *ret, int64_t deadline,
                      struct core_error *err)
{
        struct import_reply rep;
        struct brdfc_mesh m;
        int r;

        r = read_all(fd, &rep, sizeof(rep), deadline);
        if (r < 0)
                return r;
        rep.msg[sizeof(rep.msg) - 1] = '\0';
        if (rep.r < 0)
                return core_error_set(err, rep.r, "%s", rep.msg);
        if (rep.r > 0 || rep.n_vertices > MESH_MAX_VERTICES || rep.n_triangles > MESH_MAX_TRIANGLES ||
            rep.has_colors > 1)
                return -EPROTO;
        r = mesh_alloc(&m, rep.n_vertices, rep.n_triangles);
        if (r == 0 && rep.has_colors) {
                m.colors = malloc(sizeof(float) * 3 * m.n_vertices);
                if (!m.colors) {
                        mesh_free(&m);
                        r = -ENOMEM;
                }
        }
        if (r < 0)
                return core_error_set(err, r, "%s: out of memory for %u vertices", name, rep.n_vertices);
        r = read_all(fd, m.positions, sizeof(float) * 3 * m.n_vertices, deadline);
        if (r == 0)
                r = read_all(fd, m.normals, sizeof(float) * 3 * m.n_vertices, deadline);
        if (r == 0 && m.colors)
                r = read_all(fd, m.colors, sizeof(float) * 3 * m.n_vertices, deadline);
        if (r == 0)
                r = read_all(fd, m.indices, sizeof(uint32_t) * 3 * m.n_triangles, deadline);
        if (r < 0) {
                mesh_free(&m);
                return r;
        }
        *ret = m;
        return 0;
}

/* Reaps the child (killing it first unless it sent a complete answer: it
 * may be hung, or blocked on a pipe nobody reads now) and names what went
 * wrong when it sent no complete answer. */
static int child_failed(int r, pid_t pid, const char *name, uint64_t limit_ms, struct core_error *err)
{
        int status = 0;

        if (r != 0)
                kill(pid, SIGKILL);
        while (waitpid(pid, &status, 0) < 0 && errno == EINTR)
                ;
        if (r == 0)
                return 0;
        if (err && err->code < 0)
                return r; /* the child's own message */
        if (r == -ETIMEDOUT)
                return core_error_set(err, r, "%s: import took longer than the limit of %.3f s (importer hang?)",
                                      name, (double)limit_ms / 1000);
        /* SIGTERM to the whole process tree (scancel, a time limit, a
         * service stop) may reach the importer a moment before brdfctl:
         * a child ended by a stop signal is the stop's doing, not a crash,
         * once brdfctl's own signal has come (within 1 s). */
        if (r == -EPIPE && WIFSIGNALED(status) &&
            (WTERMSIG(status) == SIGTERM || WTERMSIG(status) == SIGINT || WTERMSIG(status) == SIGHUP)) {
                int64_t until = now_ms() + 1000;

                while (!mesh_import_cancelled() && now_ms() < until) {
                        struct timespec ts = { .tv_sec = 0, .tv_nsec = 10 * 1000000L };

                        nanosleep(&ts, NULL);
                }
                if (mesh_import_cancelled())
                        r = -ECANCELED;
        }
        if (r == -ECANCELED)
                return core_error_set(err, r, "%s: import interrupted", name);
        if (r == -EPIPE && WIFSIGNALED(status))
                return core_error_set(err, -EIO, "%s: the importer crashed (signal %d)", name, WTERMSIG(status));
        return core_error_set(err, r == -EPIPE ? -EIO : r, "%s: the importer process failed (%s)", name,
                              strerror(r == -EPIPE ? EIO : -r));
}

/* Starts helper_exe in its importer mode, writing to HELPER_FD. posix_spawn
 * (not fork) because the caller may have threads: the helper execs at
 * once, so no lock another thread held can be inherited. */
static int spawn_helper(const char *path, int wfd, pid_t *ret_pid)
{
        posix_spawn_file_actions_t fa;
        posix_spawnattr_t at;
        sigset_t none, dfl;
        char ppid[24];
        char *argv[] = { (char *)helper_exe, (char *)MESH_IMPORT_HELPER_ARG, ppid, (char *)path, NULL };
        int r;

        snprintf(ppid, sizeof(ppid), "%ld", (long)getpid());
        sigemptyset(&none);
        sigemptyset(&dfl);
        sigaddset(&dfl, SIGINT);
        sigaddset(&dfl, SIGTERM);
        posix_spawn_file_actions_init(&fa);
        posix_spawnattr_init(&at);
        /* stdout is the user's; the answer goes to its own fd. */
        r = posix_spawn_file_actions_adddup2(&fa, wfd, HELPER_FD);
        if (r == 0)
                r = posix_spawn_file_actions_addopen(&fa, STDIN_FILENO, "/dev/null", O_RDONLY, 0);
        if (r == 0)
                r = posix_spawn_file_actions_addopen(&fa, STDOUT_FILENO, "/dev/null", O_WRONLY, 0);
        if (r == 0)
                r = posix_spawnattr_setsigmask(&at, &none);
        if (r == 0)
                r = posix_spawnattr_setsigdefault(&at, &dfl);
        if (r == 0)
                r = posix_spawnattr_setflags(&at, POSIX_SPAWN_SETSIGMASK | POSIX_SPAWN_SETSIGDEF);
        if (r == 0)
                r = posix_spawn(ret_pid, helper_exe, &fa, &at, argv, environ);
        posix_spawnattr_destroy(&at);
        posix_spawn_file_actions_destroy(&fa);
        return -r;
}

static int import_child_process(const char *path, const char *name, struct brdfc_mesh *ret,
                                struct core_error *err)
{
        /* Time for the biggest file too: assimp reads text at well over
         * 1 MiB/s, so the limit grows by a second per MiB. */
        uint64_t limit = import_time_limit_ms;
        pid_t parent = getpid();
        struct stat st;
        int64_t deadline;
        int fds[2], r;
        pid_t pid;

        if (stat(path, &st) == 0)
                limit += 1000 * ((uint64_t)st.st_size >> 20);
        if (pipe2(fds, O_CLOEXEC) < 0)
                return core_error_set(err, -errno, "%s: pipe: %s", name, strerror(errno));
        if (helper_exe) {
                r = spawn_helper(path, fds[1], &pid);
                if (r < 0) {
                        close(fds[0]);
                        close(fds[1]);
                        return core_error_set(err, r, "%s: cannot start the importer %s: %s", name, helper_exe,
                                              strerror(-r));
                }
        } else {
                pid = fork();
                if (pid < 0) {
                        r = -errno;
                        close(fds[0]);
                        close(fds[1]);
                        return core_error_set(err, r, "%s: fork: %s", name, strerror(-r));
                }
                if (pid == 0) {
                        close(fds[0]);
                        import_child(fds[1], path, name, parent);
                }
        }
        close(fds[1]);
        deadline = now_ms() + (int64_t)limit;
        if (err)
                core_error_clear(err);
        r = read_reply(fds[0], name, ret, deadline, err);
        close(fds[0]);
        /* Ctrl-C on a terminal reaches the child too: its death is then
         * the interrupt's doing, not a crash. */
        if (r < 0 && r != -ECANCELED && mesh_import_cancelled()) {
                if (err)
                        core_error_clear(err);
                r = -ECANCELED;
        }
        return child_failed(r, pid, name, limit, err);
}

/* fork() copies only the calling thread: a lock another thread held at
 * that moment (malloc's under ASan, libstdc++'s) stays locked forever in
 * the child, and the import would hit the time limit for nothing (seen in
 * `brdfctl batch`, whose workers import concurrently). So without a helper
 * executable the child is forked only while the process has one thread. */
static bool single_threaded(void)
{
        char line[128];
        bool one = false;
        FILE *f = fopen("/proc/self/status", "re");

        if (!f)
                return false;
        while (fgets(line, sizeof(line), f))
                if (strncmp(line, "Threads:", 8) == 0) {
                        one = strtol(line + 8, NULL, 10) == 1;
                        break;
                }
        fclose(f);
        return one;
}

int mesh_import(const char *path, struct brdfc_mesh *ret, struct core_error *err)
{
        const char *name = base_name(path);
        int r;

        r = check_file(path, err);
        if (r < 0)
                return r;
        if (mesh_import_cancelled())
                return core_error_set(err, -ECANCELED, "%s: import interrupted", name);
        /* A helper process imports on its own: imports run in parallel. */
        if (import_time_limit_ms > 0 && helper_exe)
                return import_child_process(path, name, ret, err);
        /* assimp keeps its last error string in a global: one import at a
         * time in this process (batch imports from several threads). */
        pthread_mutex_lock(&import_lock);
        if (import_time_limit_ms > 0 && single_threaded())
                r = import_child_process(path, name, ret, err);
        else
                r = import_here(path, name, ret, err);
        pthread_mutex_unlock(&import_lock);
        return r;
}

int mesh_validate(const struct brdfc_mesh *m, const char *what, struct core_error *err)
{
        int r;

        if (m->n_vertices == 0 || m->n_triangles == 0)
                return core_error_set(err, -EINVAL, "%s: empty mesh", what);
        if (m->n_vertices > MESH_MAX_VERTICES)
                return core_error_set(err, -E2BIG, "%s: %u vertices, more than the limit of %u",
                                      what, m->n_vertices, MESH_MAX_VERTICES);
        if (m->n_triangles > MESH_MAX_TRIANGLES)
                return core_error_set(err, -E2BIG, "%s: %u triangles, more than the limit of %u",
                                      what, m->n_triangles, MESH_MAX_TRIANGLES);
        r = check_positions(m, what, err);
        if (r < 0)
                return r;
        for (size_t v = 0; v < m->n_vertices; v++) {
                const float *n = m->normals + 3 * v;
                double len = sqrt((double)n[0] * n[0] + (double)n[1] * n[1] + (double)n[2] * n[2]);

                /* float normals from files are unit to ~1e-6; 1e-3 catches
                 * unnormalized data without rejecting rounding. */
                if (!isfinite(len) || fabs(len - 1.0) > 1e-3)
                        return core_error_set(err, -EINVAL, "%s: vertex %zu: normal has length %g, must be 1",
                                              what, v, len);
        }
        for (size_t k = 0; m->colors && k < 3 * (size_t)m->n_vertices; k++)
                if (!(m->colors[k] >= 0.0f && m->colors[k] <= 1.0f))
                        return core_error_set(err, -EINVAL, "%s: vertex %zu: colour %g is not in [0, 1]", what, k / 3,
                                              (double)m->colors[k]);
        for (size_t i = 0; i < 3 * (size_t)m->n_triangles; i++)
                if (m->indices[i] >= m->n_vertices)
                        return core_error_set(err, -EINVAL,
                                              "%s: triangle %zu: index %u out of range (%u vertices)",
                                              what, i / 3, m->indices[i], m->n_vertices);
        return 0;
}

static void sub3(const float *a, const float *b, double out[3])
{
        for (int k = 0; k < 3; k++)
                out[k] = (double)a[k] - (double)b[k];
}

/* Sums of the area-weighted face normals at each vertex, in double: the
 * cross product of two edges is twice the face's area in length, so adding
 * it unnormalized weights each face by its area. */
static int face_normal_sums(const struct brdfc_mesh *m, double **ret, struct core_error *err)
{
        double *acc = calloc(3 * (size_t)m->n_vertices, sizeof(double));

        if (!acc)
                return core_error_set(err, -ENOMEM, "out of memory for the normals of %u vertices",
                                      m->n_vertices);
        for (size_t t = 0; t < m->n_triangles; t++) {
                const uint32_t *ix = m->indices + 3 * t;
                double e1[3], e2[3], c[3];

                if (ix[0] >= m->n_vertices || ix[1] >= m->n_vertices || ix[2] >= m->n_vertices) {
                        free(acc);
                        return core_error_set(err, -EINVAL, "triangle %zu: index out of range (%u vertices)", t,
                                              m->n_vertices);
                }
                sub3(m->positions + 3 * (size_t)ix[1], m->positions + 3 * (size_t)ix[0], e1);
                sub3(m->positions + 3 * (size_t)ix[2], m->positions + 3 * (size_t)ix[0], e2);
                c[0] = e1[1] * e2[2] - e1[2] * e2[1];
                c[1] = e1[2] * e2[0] - e1[0] * e2[2];
                c[2] = e1[0] * e2[1] - e1[1] * e2[0];
                for (int j = 0; j < 3; j++)
                        for (int k = 0; k < 3; k++)
                                acc[3 * (size_t)ix[j] + k] += c[k];
        }
        *ret = acc;
        return 0;
}

/* a / |a| into n; +z where a has no direction. */
static void store_unit(float *n, const double *a)
{
        double len = sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);

        if (!(len > 0.0) || !isfinite(len)) {
                /* An unreferenced vertex, or one with only zero-area faces,
                 * is never shaded; any unit normal keeps the arrays valid. */
                n[0] = 0.0f, n[1] = 0.0f, n[2] = 1.0f;
                return;
        }
        for (int k = 0; k < 3; k++)
                n[k] = (float)(a[k] / len);
}

int mesh_smooth_normals(struct brdfc_mesh *m, struct core_error *err)
{
        double *acc;
        int r = face_normal_sums(m, &acc, err);

        if (r < 0)
                return r;
        for (size_t v = 0; v < m->n_vertices; v++)
                store_unit(m->normals + 3 * v, acc + 3 * v);
        free(acc);
        return 0;
}

/* A normal with a direction: finite and not zero. In double, where the
 * square of a float cannot overflow or underflow. */
static bool has_direction(const float *n, double *ret_len)
{
        double len = sqrt((double)n[0] * n[0] + (double)n[1] * n[1] + (double)n[2] * n[2]);

        *ret_len = len;
        return len > 0.0 && isfinite(len);
}

int mesh_fix_normals(struct brdfc_mesh *m, struct core_error *err)
{
        size_t missing = 0;
        double *acc;
        int r;

        for (size_t v = 0; v < m->n_vertices; v++) {
                float *n = m->normals + 3 * v;
                double len;

                if (!has_direction(n, &len)) {
                        missing++;
                        continue;
                }
                /* Exporters write normals of any length (100, 0.866): the
                 * direction is what they mean. */
                for (int k = 0; k < 3; k++)
                        n[k] = (float)(n[k] / len);
        }
        if (missing == 0)
                return 0;
        r = face_normal_sums(m, &acc, err);
        if (r < 0)
                return r;
        for (size_t v = 0; v < m->n_vertices; v++) {
                double len;

                if (!has_direction(m->normals + 3 * v, &len))
                        store_unit(m->normals + 3 * v, acc + 3 * v);
        }
        free(acc);
        return 0;
}

/* ---- welding ------------------------------------------------------------ */

struct weld_key {
        float p[3];
        uint32_t v;
};

static bool same_position(const float a[3], const float b[3])
{
        /* ==, not memcmp: -0 and +0 are the same point. */
        return a[0] == b[0] && a[1] == b[1] && a[2] == b[2];
}

/* By position, then by index: each run of equal positions starts with its
 * lowest-indexed vertex, whatever order qsort leaves equal keys in. */
static int weld_cmp(const void *pa, const void *pb)
{
        const struct weld_key *a = pa, *b = pb;

        for (int k = 0; k < 3; k++)
                if (a->p[k] != b->p[k])
                        return a->p[k] < b->p[k] ? -1 : 1;
        return a->v < b->v ? -1 : a->v > b->v;
}

/* rep[v]: the lowest-indexed vertex at v's position. */
static int weld_map(const struct brdfc_mesh *m, uint32_t *rep)
{
        struct weld_key *keys = malloc(sizeof(*keys) * m->n_vertices);

        if (!keys)
                return -ENOMEM;
        for (uint32_t v = 0; v < m->n_vertices; v++) {
                memcpy(keys[v].p, m->positions + 3 * (size_t)v, sizeof(keys[v].p));
                keys[v].v = v;
        }
        qsort(keys, m->n_vertices, sizeof(*keys), weld_cmp);
        for (uint32_t i = 0; i < m->n_vertices; i++)
                rep[keys[i].v] = i > 0 && same_position(keys[i - 1].p, keys[i].p) ? rep[keys[i - 1].v] : keys[i].v;
        free(keys);
        return 0;
}

int mesh_weld(struct brdfc_mesh *m, struct core_error *err)
{
        uint32_t *rep, next = 0;
        int r;

        if (m->n_vertices == 0)
                return 0;
        rep = malloc(sizeof(*rep) * m->n_vertices);
        r = rep ? weld_map(m, rep) : -ENOMEM;
        if (r < 0) {
                free(rep);
                return core_error_set(err, r, "out of memory for welding %u vertices", m->n_vertices);
        }
        /* Compacts in index order. A representative comes before the
         * vertices it stands for, so by then rep[] of it holds its new
         * index and rep[] can be rewritten in place. */
        for (uint32_t v = 0; v < m->n_vertices; v++) {
                if (rep[v] != v) {
                        rep[v] = rep[rep[v]];
                        continue;
                }
                memmove(m->positions + 3 * (size_t)next, m->positions + 3 * (size_t)v, 3 * sizeof(float));
                memmove(m->normals + 3 * (size_t)next, m->normals + 3 * (size_t)v, 3 * sizeof(float));
                if (m->colors)
                        memmove(m->colors + 3 * (size_t)next, m->colors + 3 * (size_t)v, 3 * sizeof(float));
                rep[v] = next++;
        }
        for (size_t i = 0; i < 3 * (size_t)m->n_triangles; i++)
                if (m->indices[i] < m->n_vertices)
                        m->indices[i] = rep[m->indices[i]];
        free(rep);
        m->n_vertices = next;
        return 0;
}

void mesh_bounds(const struct brdfc_mesh *m, double lo[3], double hi[3])
{
        for (int k = 0; k < 3; k++) {
                lo[k] = INFINITY;
                hi[k] = -INFINITY;
        }
        for (size_t v = 0; v < m->n_vertices; v++)
                for (int k = 0; k < 3; k++) {
                        double p = m->origin[k] + (double)m->positions[3 * v + k];

                        lo[k] = p < lo[k] ? p : lo[k];
                        hi[k] = p > hi[k] ? p : hi[k];
                }
}

/* Inverse transpose of M via the cofactor matrix (the 1/det factor does not
 * matter: normals are renormalized). */
static void cofactor3(const double M[9], double C[9])
{
        C[0] = M[4] * M[8] - M[5] * M[7];
        C[1] = M[5] * M[6] - M[3] * M[8];
        C[2] = M[3] * M[7] - M[4] * M[6];
        C[3] = M[2] * M[7] - M[1] * M[8];
        C[4] = M[0] * M[8] - M[2] * M[6];
        C[5] = M[1] * M[6] - M[0] * M[7];
        C[6] = M[1] * M[5] - M[2] * M[4];
        C[7] = M[2] * M[3] - M[0] * M[5];
        C[8] = M[0] * M[4] - M[1] * M[3];
}

bool mesh_origin_wanted(const double lo[3], const double hi[3], const double o[3], double ret_centre[3])
{
        double ext = 0, far = 0;

        for (int k = 0; k < 3; k++) {
                ret_centre[k] = 0.5 * lo[k] + 0.5 * hi[k];
                ext = fmax(ext, hi[k] - lo[k]);
                far = fmax(far, fabs(o[k] + ret_centre[k]));
        }
        return far > ext;
}

void mesh_set_positions(struct brdfc_mesh *m, const double *q, const double o[3])
{
        double lo[3] = { INFINITY, INFINITY, INFINITY }, hi[3] = { -INFINITY, -INFINITY, -INFINITY }, c[3];

        /* fmin(lo, x) and fmax(hi, x) as x86-64 glibc computes them
         * (minsd/maxsd: x when equal, so the sign of a zero is the same;
         * lo or hi when x is NaN), inline: the libm calls were a fifth of
         * a warm render's placement time. */
        for (size_t v = 0; v < m->n_vertices; v++)
                for (int k = 0; k < 3; k++) {
                        double x = q[3 * v + k];

                        lo[k] = lo[k] < x || isnan(x) ? lo[k] : x;
                        hi[k] = hi[k] > x || isnan(x) ? hi[k] : x;
                }
        if (m->n_vertices && mesh_origin_wanted(lo, hi, o, c)) {
                for (int k = 0; k < 3; k++)
                        m->origin[k] = o[k] + c[k];
                for (size_t v = 0; v < m->n_vertices; v++)
                        for (int k = 0; k < 3; k++)
                                m->positions[3 * v + k] = (float)(q[3 * v + k] - c[k]);
                return;
        }
        for (int k = 0; k < 3; k++)
                m->origin[k] = 0;
        for (size_t v = 0; v < m->n_vertices; v++)
                for (int k = 0; k < 3; k++)
                        m->positions[3 * v + k] = (float)(o[k] + q[3 * v + k]);
}

int mesh_transform(struct brdfc_mesh *m, const double M[9], const double t[3])
{
        double *q = malloc(3 * sizeof(double) * ((size_t)m->n_vertices + 1)), o[3];
        double C[9];
        double det = M[0] * (M[4] * M[8] - M[5] * M[7]) - M[1] * (M[3] * M[8] - M[5] * M[6]) +
                     M[2] * (M[3] * M[7] - M[4] * M[6]);
        /* A mirroring transform flips the cofactor normals; keep them outward. */
        double sign = det < 0 ? -1.0 : 1.0;

        if (!q)
                return -ENOMEM;
        /* world = origin + p: M world + t = M p + (M origin + t), the
         * translation kept in double (mesh_set_positions). */
        for (int r = 0; r < 3; r++)
                o[r] = M[3 * r] * m->origin[0] + M[3 * r + 1] * m->origin[1] + M[3 * r + 2] * m->origin[2] + t[r];
        cofactor3(M, C);
        for (size_t v = 0; v < m->n_vertices; v++) {
                const float *p = m->positions + 3 * v;
                float *n = m->normals + 3 * v;
                double nn[3], len;

                for (int r = 0; r < 3; r++) {
                        q[3 * v + r] = M[3 * r] * p[0] + M[3 * r + 1] * p[1] + M[3 * r + 2] * p[2];
                        nn[r] = sign * (C[3 * r] * n[0] + C[3 * r + 1] * n[1] + C[3 * r + 2] * n[2]);
                }
                len = sqrt(nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2]);
                for (int r = 0; r < 3; r++)
                        n[r] = len > 0 ? (float)(nn[r] / len) : n[r];
        }
        mesh_set_positions(m, q, o);
        free(q);
        return 0;
}

void mesh_free(struct brdfc_mesh *m)
{
        if (!m)
                return;
        free(m->positions);
        free(m->normals);
        free(m->indices);
        free(m->colors);
        m->positions = m->normals = m->colors = NULL;
        m->indices = NULL;
        m->n_vertices = m->n_triangles = 0;
}
