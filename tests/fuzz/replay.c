/* Replays fuzz inputs through a harness without libFuzzer.
 *
 * The normal (gcc) build links every harness with this main(), so the
 * committed seed corpus and every crash reproducer under regress/ run on
 * each `meson test --suite unit`: a fixed bug that comes back fails the
 * suite, not only the next fuzzing session. Arguments are files or
 * directories (one level deep); an empty or missing directory is fine, a
 * run that replays nothing at all is a failure (it would prove nothing). */
#include <dirent.h>
#include <stdbool.h>
#include <sys/wait.h>
#include <unistd.h>
#include <errno.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "harness.h"

/* Inputs larger than this are not fuzz inputs (libFuzzer's -max_len is far
 * below); refuse them rather than read a stray big file into memory. */
#define REPLAY_MAX_BYTES (16u << 20)
/* An open finding that hangs is cut off after this long. */
#define OPEN_TIME_LIMIT_S 20

static bool open_mode;
static int run_open(const char *path);

static int replay_file(const char *path)
{
        struct stat st;
        uint8_t *buf;
        size_t got;
        FILE *f;

        if (stat(path, &st) < 0 || !S_ISREG(st.st_mode))
                return 0;
        if ((uint64_t)st.st_size > REPLAY_MAX_BYTES) {
                fprintf(stderr, "%s: %lld bytes, over the replay limit\n", path,
                        (long long)st.st_size);
                return -EFBIG;
        }
        f = fopen(path, "rb");
        if (!f) {
                fprintf(stderr, "%s: %s\n", path, strerror(errno));
                return -errno;
        }
        buf = malloc(st.st_size ? (size_t)st.st_size : 1);
        if (!buf) {
                fclose(f);
                return -ENOMEM;
        }
        got = fread(buf, 1, (size_t)st.st_size, f);
        fclose(f);
        fprintf(stderr, "replay %s (%zu bytes)\n", path, got);
        LLVMFuzzerTestOneInput(buf, got);
        free(buf);
        return 1;
}

static int cmp_names(const void *a, const void *b)
{
        return strcmp(*(char *const *)a, *(char *const *)b);
}

/* Files of a directory in name order, so a failure reproduces in order. */
static int replay_dir(const char *dir)
{
        char **names = NULL, path[4096];
        size_t n = 0, cap = 0;
        struct dirent *de;
        int count = 0;
        DIR *d;

        d = opendir(dir);
        if (!d)
                return 0;
        while ((de = readdir(d))) {
                char **nn;

                if (de->d_name[0] == '.')
                        continue;
                if (n == cap) {
                        cap = cap ? 2 * cap : 64;
                        nn = realloc(names, cap * sizeof(*names));
                        if (!nn)
                                break;
                        names = nn;
                }
                names[n] = strdup(de->d_name);
                if (names[n])
                        n++;
        }
        closedir(d);
        if (n > 1)
                qsort(names, n, sizeof(*names), cmp_names);
        for (size_t i = 0; i < n; i++) {
                int r;

                snprintf(path, sizeof(path), "%s/%s", dir, names[i]);
                r = open_mode ? run_open(path) : replay_file(path);
                if (r > 0)
                        count += r;
                free(names[i]);
        }
        free(names);
        return count;
}

/* --open mode: inputs of known, still open findings. Each runs in a child
 * (with a time limit, for hangs) and must still fail; one that passes
 * means the bug was fixed: move it to regress/ so it stays fixed. */
static int open_failures, open_total;

static int run_open(const char *path)
{
        int status;
        pid_t pid;

        fflush(NULL);
        pid = fork();
        if (pid < 0)
                return -errno;
        if (pid == 0) {
                alarm(OPEN_TIME_LIMIT_S);
                replay_file(path);
                _exit(0);
        }
        if (waitpid(pid, &status, 0) < 0)
                return -errno;
        open_total++;
        if (WIFEXITED(status) && WEXITSTATUS(status) == 0) {
                fprintf(stderr, "%s: no longer fails: the bug is fixed, move it to regress/\n", path);
                open_failures++;
        } else {
                fprintf(stderr, "%s: still fails (%s %d), as recorded\n", path,
                        WIFSIGNALED(status) ? "signal" : "exit",
                        WIFSIGNALED(status) ? WTERMSIG(status) : WEXITSTATUS(status));
        }
        return 1;
}

int main(int argc, char **argv)
{
        int total = 0;

        if (argc > 1 && strcmp(argv[1], "--open") == 0) {
                open_mode = true;
                argv++;
                argc--;
        }
        if (LLVMFuzzerInitialize)
                LLVMFuzzerInitialize(&argc, &argv);
        for (int i = 1; i < argc; i++) {
                struct stat st;

                if (stat(argv[i], &st) == 0 && S_ISDIR(st.st_mode))
                        total += replay_dir(argv[i]);
                else
                        total += (open_mode ? run_open(argv[i]) : replay_file(argv[i])) > 0;
        }
        if (open_mode) {
                fprintf(stderr, "open findings: %d inputs, %d fixed\n", open_total, open_failures);
                return open_failures ? 1 : 0;
        }
        fprintf(stderr, "replayed %d inputs\n", total);
        return total > 0 ? 0 : 1;
}
