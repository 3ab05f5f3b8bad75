#include "colortable.h"

#include <ctype.h>
#include <stdbool.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

static int read_all(const char *path, char **ret, struct core_error *err)
{
        struct stat st;
        FILE *f = fopen(path, "rb");
        char *buf;

        if (!f)
                return core_error_set(err, -errno, "%s: %s", path, strerror(errno));
        if (fstat(fileno(f), &st) < 0 || !S_ISREG(st.st_mode)) {
                fclose(f);
                return core_error_set(err, -EINVAL, "%s: not a regular file", path);
        }
        if ((uint64_t)st.st_size > COLORTABLE_MAX_BYTES) {
                fclose(f);
                return core_error_set(err, -E2BIG, "%s: %lld bytes, more than the limit of %u for a colour table",
                                      path, (long long)st.st_size, COLORTABLE_MAX_BYTES);
        }
        buf = malloc((size_t)st.st_size + 1);
        if (!buf) {
                fclose(f);
                return core_error_set(err, -ENOMEM, "%s: out of memory", path);
        }
        size_t n = fread(buf, 1, (size_t)st.st_size, f);
        fclose(f);
        buf[n] = '\0';
        if (strlen(buf) != n) {
                free(buf);
                return core_error_set(err, -EINVAL, "%s: contains a NUL byte (not a text colour table)", path);
        }
        *ret = buf;
        return 0;
}

/* ITK-SNAP: IDX R G B A VIS MSH "NAME" (R G B 0..255, A 0..1). */
static int parse_itksnap(char *line, struct colortable_entry *e, const char **why)
{
        long long idx;
        double c[3], a;
        int vis, msh, used = 0;
        char *q, *q2;

        if (sscanf(line, "%lld %lf %lf %lf %lf %d %d %n", &idx, &c[0], &c[1], &c[2], &a, &vis, &msh, &used) < 7 ||
            line[used] != '"') {
                *why = "expected IDX R G B A VIS MSH \"NAME\" (ITK-SNAP label description)";
                return -EINVAL;
        }
        q = line + used + 1;
        q2 = strchr(q, '"');
        if (!q2) {
                *why = "label name without its closing quote";
                return -EINVAL;
        }
        *q2 = '\0';
        e->label = idx;
        snprintf(e->name, sizeof(e->name), "%s", q);
        for (int k = 0; k < 3; k++)
                e->rgb[k] = c[k];
        return 0;
}

/* 3D Slicer: LABEL NAME R G B A (all 0..255). */
static int parse_slicer(char *line, struct colortable_entry *e, const char **why)
{
        long long idx;
        double c[3], a;
        char name[COLORTABLE_NAME_MAX];

        if (sscanf(line, "%lld %127s %lf %lf %lf %lf", &idx, name, &c[0], &c[1], &c[2], &a) != 6) {
                *why = "expected LABEL NAME R G B A (3D Slicer colour table)";
                return -EINVAL;
        }
        e->label = idx;
        snprintf(e->name, sizeof(e->name), "%s", name);
        for (int k = 0; k < 3; k++)
                e->rgb[k] = c[k];
        return 0;
}

static int parse_line(char *line, struct colortable_entry *e, char *why, size_t why_size)
{
        const char *w = NULL;
        int r;

        r = strchr(line, '"') ? parse_itksnap(line, e, &w) : parse_slicer(line, e, &w);
        if (r < 0) {
                snprintf(why, why_size, "%s", w);
                return r;
        }
        for (int k = 0; k < 3; k++) {
                if (!(e->rgb[k] >= 0 && e->rgb[k] <= 255)) {
                        snprintf(why, why_size, "colour %g out of 0..255", e->rgb[k]);
                        return -EINVAL;
                }
                e->rgb[k] /= 255.0;
        }
        if (e->label < 0 || e->label > INT32_MAX) {
                snprintf(why, why_size, "label %lld out of 0..%d", (long long)e->label, INT32_MAX);
                return -EINVAL;
        }
        if (!e->name[0]) {
                snprintf(why, why_size, "empty label name");
                return -EINVAL;
        }
        return 0;
}

static bool blank(const char *s)
{
        while (*s && isspace((unsigned char)*s))
                s++;
        return *s == '\0' || *s == '#';
}

int colortable_load(const char *path, struct colortable *ret, struct core_error *err)
{
        struct colortable t = { 0 };
        char *text = NULL, *line, *next, why[160];
        unsigned lineno = 0;
        int r;

        r = read_all(path, &text, err);
        if (r < 0)
                return r;
        for (line = text; line; line = next) {
                struct colortable_entry e = { 0 };

                next = strchr(line, '\n');
                if (next)
                        *next++ = '\0';
                lineno++;
                if (blank(line))
                        continue;
                r = parse_line(line, &e, why, sizeof(why));
                if (r == 0 && colortable_find(&t, e.label)) {
                        snprintf(why, sizeof(why), "label %lld listed twice", (long long)e.label);
                        r = -EINVAL;
                }
                if (r == 0 && t.n >= COLORTABLE_MAX_ENTRIES) {
                        snprintf(why, sizeof(why), "more than %u entries", COLORTABLE_MAX_ENTRIES);
                        r = -E2BIG;
                }
                if (r < 0) {
                        core_error_set(err, r, "%s: line %u: %s", path, lineno, why);
                        goto fail;
                }
                if ((t.n & (t.n - 1)) == 0) {
                        struct colortable_entry *ne = realloc(t.entries, (t.n ? 2 * t.n : 1) * sizeof(*ne));

                        if (!ne) {
                                r = core_error_set(err, -ENOMEM, "%s: out of memory", path);
                                goto fail;
                        }
                        t.entries = ne;
                }
                t.entries[t.n++] = e;
        }
        if (t.n == 0) {
                r = core_error_set(err, -EINVAL, "%s: no labels in the colour table", path);
                goto fail;
        }
        free(text);
        *ret = t;
        return 0;
fail:
        free(text);
        free(t.entries);
        return r;
}

const struct colortable_entry *colortable_find(const struct colortable *t, int64_t label)
{
        for (uint32_t i = 0; t && i < t->n; i++)
                if (t->entries[i].label == label)
                        return &t->entries[i];
        return NULL;
}

const struct colortable_entry *colortable_find_name(const struct colortable *t, const char *name)
{
        for (uint32_t i = 0; t && i < t->n; i++)
                if (strcmp(t->entries[i].name, name) == 0)
                        return &t->entries[i];
        return NULL;
}

void colortable_free(struct colortable *t)
{
        free(t->entries);
        t->entries = NULL;
        t->n = 0;
}
