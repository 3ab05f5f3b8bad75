/* Shared by the fuzz harnesses: the libFuzzer entry points (defined by
 * each harness; main() comes from libFuzzer or from replay.c) and a check
 * that aborts, so a broken invariant is a crash the fuzzer keeps. */
#ifndef BRDFD_TESTS_FUZZ_HARNESS_H
#define BRDFD_TESTS_FUZZ_HARNESS_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);
/* Optional: a harness that needs one-time setup defines it. */
int LLVMFuzzerInitialize(int *argc, char ***argv) __attribute__((weak));

/* An invariant of the code under test: abort() so libFuzzer records the
 * input as a crash (assert() would vanish with -DNDEBUG). */
#define FUZZ_CHECK(cond, ...)                                                        \
        do {                                                                         \
                if (!(cond)) {                                                       \
                        fprintf(stderr, "%s:%d: invariant broken: %s: ", __FILE__,   \
                                __LINE__, #cond);                                    \
                        fprintf(stderr, __VA_ARGS__);                                \
                        fputc('\n', stderr);                                         \
                        abort();                                                     \
                }                                                                    \
        } while (0)

#endif
