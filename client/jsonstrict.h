/* What json-c's strict tokener lets through and a scene file must not
 * contain: duplicate keys (json-c keeps the last value silently), numbers
 * outside the JSON grammar ("32.", json-c accepts a bare decimal point)
 * and integers beyond 64 bits (json-c saturates them to 2^64-1). */
#ifndef BRDFCTL_JSONSTRICT_H
#define BRDFCTL_JSONSTRICT_H

#include <stddef.h>

#include "error.h"

/* Scans text[0, len), which json-c has already accepted as one document
 * (so brackets balance and strings are terminated). On a violation
 * returns -EINVAL with "NAME:LINE:COL: PATH: reason" in err, where PATH is
 * the JSON path of the offending key or value ("materials[1].n"). */
int json_strict_check(const char *text, size_t len, const char *name, struct core_error *err);

#endif
