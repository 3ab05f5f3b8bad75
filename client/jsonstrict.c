/* A second pass over text json-c has accepted: it only needs to follow
 * the structure (json-c checked the syntax), track the JSON path for the
 * messages and keep the keys of each open object in a json-c hash table. */
#include "jsonstrict.h"

#include <errno.h>
#include <inttypes.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <json-c/json.h>
#include <json-c/linkhash.h>

#include "scenefile.h"

#define MAX_LEVELS (SCENE_MAX_DEPTH + 1)
#define JPATH_MAX 160

struct level {
        bool object;
        bool expect_key;     /* object: the next string is a key */
        size_t index;        /* array: index of the current element */
        char *key;           /* object: the current key (decoded) */
        struct lh_table *keys; /* object: keys seen so far -> byte offset + 1 */
};

struct scan {
        const char *text, *name;
        size_t len;
        struct core_error *err;
        struct level lv[MAX_LEVELS];
        int depth;
};

static void free_key(struct lh_entry *e)
{
        free((void *)lh_entry_k(e));
}

/* The JSON path of the current position, as the loader writes it:
 * "materials[1].n". upto: number of levels to include. */
static void path_of(const struct scan *s, int upto, char *buf, size_t size)
{
        size_t off = 0;

        buf[0] = '\0';
        for (int i = 0; i < upto && off < size; i++) {
                const struct level *l = &s->lv[i];
                int n;

                if (l->object)
                        n = l->key ? snprintf(buf + off, size - off, "%s%s", off ? "." : "", l->key) : 0;
                else
                        n = snprintf(buf + off, size - off, "[%zu]", l->index);
                if (n < 0)
                        break;
                off += (size_t)n;
        }
}

__attribute__((format(printf, 4, 5))) static int fail_at(struct scan *s, size_t pos, const char *path,
                                                         const char *fmt, ...)
{
        char msg[CORE_ERROR_MSG_MAX];
        unsigned line, col;
        va_list ap;

        va_start(ap, fmt);
        vsnprintf(msg, sizeof(msg), fmt, ap);
        va_end(ap);
        text_line_col(s->text, s->len, pos, &line, &col);
        return core_error_set(s->err, -EINVAL, "%s:%u:%u: %s%s%s", s->name, line, col, path,
                              path[0] ? ": " : "", msg);
}

/* End of the string starting at the quote text[i] (index of the closing quote). */
static size_t string_end(const struct scan *s, size_t i)
{
        for (i++; i < s->len && s->text[i] != '"'; i++)
                if (s->text[i] == '\\')
                        i++;
        return i;
}

/* n bytes of the text as a C string. Not strndup: the text is a length,
 * not a C string, and strndup may look for a NUL past n (ASan's
 * strict_string_checks, which scripts/test.sh sets, reports exactly that:
 * CI's fuzz replay of regress/scene/materials-object). */
static char *copy_bytes(const char *p, size_t n)
{
        char *s = malloc(n + 1);

        if (s) {
                memcpy(s, p, n);
                s[n] = '\0';
        }
        return s;
}

/* The key's value as json-c decodes it ("\u0061" is "a"). */
static char *decode_key(const char *raw, size_t n)
{
        struct json_object *o;
        char *buf, *key = NULL;

        if (!memchr(raw, '\\', n))
                return copy_bytes(raw + 1, n - 2);
        buf = copy_bytes(raw, n);
        if (!buf)
                return NULL;
        o = json_tokener_parse(buf);
        if (o && json_object_is_type(o, json_type_string))
                key = strdup(json_object_get_string(o));
        json_object_put(o);
        free(buf);
        return key;
}

static int on_key(struct scan *s, size_t start, size_t end)
{
        struct level *l = &s->lv[s->depth - 1];
        struct lh_entry *e;
        char *key = decode_key(s->text + start, end - start + 1), path[JPATH_MAX];
        unsigned line, col;

        if (!key)
                return core_error_set(s->err, -ENOMEM, "%s: out of memory", s->name);
        free(l->key);
        l->key = strdup(key);
        e = lh_table_lookup_entry(l->keys, key);
        if (e) {
                path_of(s, s->depth, path, sizeof(path));
                text_line_col(s->text, s->len, (size_t)(uintptr_t)lh_entry_v(e) - 1, &line, &col);
                free(key);
                return fail_at(s, start, path, "duplicate key (first at line %u, column %u; JSON keeps one value, so say it once)",
                               line, col);
        }
        if (!l->key || lh_table_insert(l->keys, key, (void *)(uintptr_t)(start + 1)) < 0) {
                free(key);
                return core_error_set(s->err, -ENOMEM, "%s: out of memory", s->name);
        }
        l->expect_key = false;
        return 0;
}

static bool is_digit(char c)
{
        return c >= '0' && c <= '9';
}

/* A number token at text[i]: the JSON grammar exactly, integers within
 * 64 bits. Returns the index after it, or 0 with err set. */
static size_t on_number(struct scan *s, size_t i, int *ret)
{
        const char *t = s->text;
        size_t start = i, n = s->len;
        bool integer = true;
        char path[JPATH_MAX];

        path_of(s, s->depth, path, sizeof(path));
        if (i < n && t[i] == '-')
                i++;
        while (i < n && is_digit(t[i]))
                i++;
        if (i < n && t[i] == '.') {
                integer = false;
                if (!(i + 1 < n && is_digit(t[i + 1]))) {
                        *ret = fail_at(s, start, path, "%.*s: not a JSON number (a digit must follow the decimal point)",
                                       (int)(i + 1 - start), t + start);
                        return 0;
                }
                for (i++; i < n && is_digit(t[i]); i++)
                        ;
        }
        if (i < n && (t[i] == 'e' || t[i] == 'E')) {
                integer = false;
                i++;
                if (i < n && (t[i] == '+' || t[i] == '-'))
                        i++;
                while (i < n && is_digit(t[i]))
                        i++;
        }
        if (integer) {
                char buf[32];
                size_t len = i - start;

                errno = 0;
                if (len < sizeof(buf)) {
                        memcpy(buf, t + start, len);
                        buf[len] = '\0';
                        if (buf[0] == '-')
                                (void)strtoll(buf, NULL, 10);
                        else
                                (void)strtoull(buf, NULL, 10);
                }
                if (len >= sizeof(buf) || errno == ERANGE) {
                        *ret = fail_at(s, start, path, "integer %.*s%s is out of range (more than 64 bits)",
                                       (int)(len > 24 ? 24 : len), t + start, len > 24 ? "..." : "");
                        return 0;
                }
        }
        return i;
}

static int push(struct scan *s, bool object)
{
        struct level *l;

        if (s->depth >= MAX_LEVELS) /* json-c's depth limit is lower: cannot happen */
                return core_error_set(s->err, -EINVAL, "%s: nested too deeply", s->name);
        l = &s->lv[s->depth++];
        memset(l, 0, sizeof(*l));
        l->object = object;
        l->expect_key = object;
        if (object) {
                l->keys = lh_kchar_table_new(16, free_key);
                if (!l->keys)
                        return core_error_set(s->err, -ENOMEM, "%s: out of memory", s->name);
        }
        return 0;
}

static void pop(struct scan *s)
{
        struct level *l = &s->lv[--s->depth];

        if (l->keys)
                lh_table_free(l->keys);
        free(l->key);
}

static int step(struct scan *s, size_t *pi)
{
        size_t i = *pi;
        char c = s->text[i];
        struct level *top = s->depth ? &s->lv[s->depth - 1] : NULL;
        int r = 0;

        switch (c) {
        case '{':
        case '[':
                r = push(s, c == '{');
                break;
        case '}':
        case ']':
                if (s->depth)
                        pop(s);
                break;
        case ',':
                if (top && top->object)
                        top->expect_key = true;
                else if (top)
                        top->index++;
                break;
        case '\'': {
                /* json-c's tokener takes 'single-quoted' strings; JSON does
                 * not. Refused here, before this scan reads a double quote
                 * inside one as the start of a string that never closes
                 * (which once made on_key read a byte past the text). */
                char path[JPATH_MAX];

                path_of(s, s->depth, path, sizeof(path));
                return fail_at(s, i, path, "a single-quoted string (JSON strings take double quotes)");
        }
        case '"': {
                size_t end = string_end(s, i);
                char path[JPATH_MAX];

                if (end >= s->len) { /* json-c closed it: cannot happen after the case above */
                        path_of(s, s->depth, path, sizeof(path));
                        return fail_at(s, i, path, "a string that does not end");
                }
                if (top && top->object && top->expect_key)
                        r = on_key(s, i, end);
                i = end;
                break;
        }
        default:
                if (c == '-' || is_digit(c)) {
                        size_t next = on_number(s, i, &r);

                        if (!next)
                                return r;
                        i = next - 1;
                }
                break;
        }
        *pi = i + 1;
        return r;
}

int json_strict_check(const char *text, size_t len, const char *name, struct core_error *err)
{
        struct scan s = { .text = text, .name = name, .len = len, .err = err };
        size_t i = 0;
        int r = 0;

        while (r == 0 && i < len)
                r = step(&s, &i);
        while (s.depth)
                pop(&s);
        return r;
}
