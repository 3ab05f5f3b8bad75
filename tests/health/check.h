/* Minimal check macros shared by the health tests. */
#ifndef BRDFD_TESTS_HEALTH_CHECK_H
#define BRDFD_TESTS_HEALTH_CHECK_H

#include <stdio.h>

static int failures;

#define CHECK(cond)                                                                 \
        do {                                                                        \
                if (!(cond)) {                                                      \
                        fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__,      \
                                __LINE__, #cond);                                   \
                        failures++;                                                 \
                }                                                                   \
        } while (0)

#define CHECK_EQ(a, b)                                                              \
        do {                                                                        \
                long long a_ = (long long)(a), b_ = (long long)(b);                 \
                if (a_ != b_) {                                                     \
                        fprintf(stderr, "%s:%d: check failed: %s == %s (%lld != %lld)\n", \
                                __FILE__, __LINE__, #a, #b, a_, b_);                \
                        failures++;                                                 \
                }                                                                   \
        } while (0)

static inline int check_report(void)
{
        if (failures)
                fprintf(stderr, "%d check(s) failed\n", failures);
        return failures ? 1 : 0;
}

#endif
