/* Label colour tables: names and colours of the labels of a segmentation.
 *
 * Two text formats, told apart line by line:
 *   3D Slicer .ctbl:         LABEL NAME R G B A      (0..255 each, NAME without spaces)
 *   ITK-SNAP label description: IDX R G B A VIS MSH "NAME"   (A in 0..1, NAME quoted)
 * '#' starts a comment line; blank lines are ignored. Both are what the
 * tools write; no library reads them (VTK's and ITK's readers do not), so
 * this small parser is ours. */
#ifndef BRDFCTL_COLORTABLE_H
#define BRDFCTL_COLORTABLE_H

#include <stdint.h>

#include "error.h"

#define COLORTABLE_MAX_BYTES (4u << 20)
#define COLORTABLE_MAX_ENTRIES 4096u
#define COLORTABLE_NAME_MAX 128

struct colortable_entry {
        int64_t label;
        char name[COLORTABLE_NAME_MAX];
        double rgb[3]; /* 0..1 */
};

struct colortable {
        struct colortable_entry *entries;
        uint32_t n;
};

/* Reads the table at path into *ret. Errors name the file and the line
 * ("labels.ctbl: line 4: colour 300 out of 0..255"); a label listed twice
 * is an error. On failure *ret is untouched. */
int colortable_load(const char *path, struct colortable *ret, struct core_error *err);

/* The entry of label, or NULL. */
const struct colortable_entry *colortable_find(const struct colortable *t, int64_t label);
/* The entry named name (case-sensitive, as the tools write it), or NULL. */
const struct colortable_entry *colortable_find_name(const struct colortable *t, const char *name);

void colortable_free(struct colortable *t);

#endif
