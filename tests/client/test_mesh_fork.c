/* mesh_import's child process: the arrays that come back over the pipe
 * are bit for bit those of an import in the calling process, errors keep
 * their message, and a child past its time limit is killed and reported
 * (a 1 ms limit: no assimp import, fork included, is that fast). With a
 * second thread alive the import runs in process, where no limit applies
 * (a forked child could inherit a lock that thread holds). */
#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <sys/wait.h>
#include <time.h>

#include "mesh.h"
#include "testutil.h"

static int import(const char *path, unsigned limit_ms, struct brdfc_mesh *m, struct core_error *err)
{
        memset(m, 0, sizeof(*m));
        core_error_clear(err);
        mesh_import_set_time_limit(limit_ms);
        return mesh_import(path, m, err);
}

static void test_same_arrays(const char *path)
{
        struct brdfc_mesh here, child;
        struct core_error err;

        CHECK(import(path, 0, &here, &err) == 0, "in process: %s", err.msg);
        CHECK(import(path, MESH_IMPORT_TIME_LIMIT_MS, &child, &err) == 0, "child: %s", err.msg);
        CHECK(here.n_vertices == child.n_vertices && here.n_triangles == child.n_triangles,
              "%u/%u vertices, %u/%u triangles", here.n_vertices, child.n_vertices, here.n_triangles,
              child.n_triangles);
        if (here.n_vertices == child.n_vertices && here.n_triangles == child.n_triangles && here.n_vertices) {
                CHECK(memcmp(here.positions, child.positions, 12 * (size_t)here.n_vertices) == 0, "positions differ");
                CHECK(memcmp(here.normals, child.normals, 12 * (size_t)here.n_vertices) == 0, "normals differ");
                CHECK(memcmp(here.indices, child.indices, 12 * (size_t)here.n_triangles) == 0, "indices differ");
        }
        mesh_free(&here);
        mesh_free(&child);
}

/* The child's error message reaches the caller unchanged. */
static void test_child_error(void)
{
        const char *p = write_tmp("nan.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn nan 0 1\nf 1//1 2//1 3//1\n", 0);
        struct core_error err;
        struct brdfc_mesh m;

        CHECK(import(p, MESH_IMPORT_TIME_LIMIT_MS, &m, &err) == -EINVAL, "%s", err.msg);
        CHECK_MSG(err.msg, "nan.obj: mesh 0 vertex 0: normal is NaN");
}

static void test_time_limit(const char *path)
{
        struct brdfc_mesh m, untouched;
        struct core_error err = { 0 };
        int r;

        memset(&m, 0x5a, sizeof(m));
        untouched = m;
        mesh_import_set_time_limit(1);
        r = mesh_import(path, &m, &err);
        CHECK(r == -ETIMEDOUT, "returned %d: %s", r, err.msg);
        CHECK_MSG(err.msg, "import took longer than the limit of 0.001 s");
        CHECK(memcmp(&m, &untouched, sizeof(m)) == 0, "output touched on timeout");
        /* The killed child was reaped: no child is left. */
        CHECK(waitpid(-1, NULL, WNOHANG) == -1 && errno == ECHILD, "a child process is left over");
        /* And the next import works. */
        CHECK(import(path, MESH_IMPORT_TIME_LIMIT_MS, &m, &err) == 0, "after a timeout: %s", err.msg);
        mesh_free(&m);
}

static pthread_mutex_t gate_lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t gate_cond = PTHREAD_COND_INITIALIZER;
static int gate_open;

static void *wait_for_gate(void *arg)
{
        pthread_mutex_lock(&gate_lock);
        while (!gate_open)
                pthread_cond_wait(&gate_cond, &gate_lock);
        pthread_mutex_unlock(&gate_lock);
        return arg;
}

static void test_threaded_in_process(const char *path)
{
        struct core_error err;
        struct brdfc_mesh m;
        pthread_t th;

        CHECK(pthread_create(&th, NULL, wait_for_gate, NULL) == 0, "pthread_create");
        CHECK(import(path, 1, &m, &err) == 0, "with a second thread: %s", err.msg);
        CHECK(m.n_vertices > 0, "no vertices");
        mesh_free(&m);
        pthread_mutex_lock(&gate_lock);
        gate_open = 1;
        pthread_cond_signal(&gate_cond);
        pthread_mutex_unlock(&gate_lock);
        pthread_join(th, NULL);
}

int main(int argc, char **argv)
{
        if (argc < 2) {
                fprintf(stderr, "usage: %s femur.off\n", argv[0]);
                return 2;
        }
        test_dir_init();
        test_same_arrays(argv[1]);
        test_child_error();
        test_time_limit(argv[1]);
        test_threaded_in_process(argv[1]);
        test_dir_cleanup();
        if (test_failures)
                fprintf(stderr, "%d check(s) failed\n", test_failures);
        return test_failures ? 1 : 0;
}
