/* Test client for the integration suite: starts the real brdfd, talks to
 * it over the real socket with raw frames (so tests can also send broken
 * ones), and small builders for scenes and render requests. */
#ifndef BRDFD_TEST_TCLIENT_H
#define BRDFD_TEST_TCLIENT_H

#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <sys/types.h>

#include "frame.h"

extern int tc_failures;

#define CHECK(cond, ...)                                                                   \
        do {                                                                               \
                if (!(cond)) {                                                             \
                        tc_failures++;                                                     \
                        fprintf(stderr, "%s:%d: CHECK(%s) failed: ", __FILE__, __LINE__, #cond); \
                        fprintf(stderr, __VA_ARGS__);                                      \
                        fputc('\n', stderr);                                               \
                }                                                                          \
        } while (0)

typedef Brdfd__V1__Envelope Env;

struct notify_log;

struct daemon_proc {
        pid_t pid;
        char dir[128];       /* temporary directory */
        char sock[192];      /* socket path */
        char conf[192];      /* config file path */
        char log[192];       /* daemon stderr */
        int notify_fd;       /* our NOTIFY_SOCKET */
        struct notify_log *nlog; /* drained by a thread, like systemd does */
};

/* Starts brdfd (path in argv[1] of the test, see tc_brdfd_path) with
 * --socket and --config in a fresh temporary directory. conf_text is
 * written to the config file (NULL: empty). extra: NULL-terminated extra
 * arguments. Waits for READY=1 on a NOTIFY_SOCKET the test owns. */
int daemon_start(struct daemon_proc *d, const char *conf_text, const char *const *extra);
/* Waits for the next notify message containing `what` (e.g. "READY=1"). */
int daemon_wait_notify(struct daemon_proc *d, const char *what, int timeout_ms);
/* Sends sig (0: SIGTERM), waits up to timeout_ms; returns the exit status
 * (>= 0), 128+signal when killed by a signal, -ETIMEDOUT (then SIGKILLs). */
int daemon_stop(struct daemon_proc *d, int sig, int timeout_ms);
void daemon_cleanup(struct daemon_proc *d);
void daemon_dump_log(const struct daemon_proc *d);
/* The daemon's open descriptors (/proc/PID/fd), -1 when unreadable. */
int daemon_fd_count(const struct daemon_proc *d);
/* Rewrites the config file. */
int daemon_write_conf(struct daemon_proc *d, const char *conf_text);

void tc_init(int argc, char **argv);
const char *tc_brdfd_path(void);

int tc_connect(const char *path);
/* Connects as another user (needs root): a child process takes exactly
 * these credentials (setgroups to `groups`, setgid, setuid, as a login
 * would), connects, and hands the socket back over SCM_RIGHTS. The daemon
 * sees the child's credentials, which the kernel records at connect
 * (SO_PEERCRED, SO_PEERGROUPS). Returns the fd or the child's negative
 * errno (e.g. -EACCES from connect). */
int tc_connect_as(const char *path, uid_t uid, gid_t gid, const gid_t *groups, int n_groups);
int tc_send(int fd, const Env *env);
/* Receives one frame; NULL on EOF/timeout/error. */
Env *tc_recv(int fd);
/* Receives frames until one with body_case (for request id) arrives; other
 * frames of that id are skipped (Progress). Returns NULL, and prints, when
 * an Error or EOF comes instead. */
Env *tc_expect(int fd, uint64_t id, int body_case);
/* Receives frames until an Error for id; checks the code and that the
 * message contains `needle` (may be NULL). Returns true on a match. */
bool tc_expect_error(int fd, uint64_t id, int code, const char *needle);
/* Hello, checks HelloReply. */
bool tc_hello(int fd);
/* Sends raw bytes. */
int tc_send_raw(int fd, const void *buf, size_t len);
/* True when the peer closes the connection within timeout_ms. */
bool tc_wait_closed(int fd, int timeout_ms);

/* ---- scenes ---- */
struct tc_mesh {
        float *pos;
        uint32_t *idx;
        uint32_t nv, nt;
};
/* A grid of (n x n) quads in the z = 0 plane, [-1, 1]^2, 2 n^2 triangles. */
void tc_mesh_grid(struct tc_mesh *m, unsigned n, float z);
/* A UV-sphere-like closed mesh with about `tris` triangles, radius r. */
void tc_mesh_sphere(struct tc_mesh *m, unsigned tris, float r);
void tc_mesh_free(struct tc_mesh *m);

/* Uploads the mesh in chunks of chunk_elems elements (id = request id);
 * returns the UploadSceneReply envelope (caller frees) or NULL. */
Env *tc_upload(int fd, uint64_t id, const struct tc_mesh *m, unsigned chunk_elems);
/* Sends Begin + some chunks only (for disconnect / abort tests). */
int tc_upload_begin(int fd, uint64_t id, const struct tc_mesh *m);
int tc_upload_chunk(int fd, uint64_t id, int kind, uint64_t offset, const void *data, size_t n);

/* ---- render requests ---- */
struct tc_render {
        Brdfd__V1__RenderRequest rr;
        Brdfd__V1__Material mat, *matp;
        Brdfd__V1__Color kd, ks, amb, inten;
        Brdfd__V1__Light light, *lightp;
        Brdfd__V1__Vec3 lpos, eye, at, up;
        Brdfd__V1__Camera cam;
        Brdfd__V1__Integrator integ;
        Brdfd__V1__Shading shading;
        Brdfd__V1__Output out;
        Brdfd__V1__InlineScene is;
        Brdfd__V1__InlineMesh im, *imp;
};
/* A camera looking at the origin from +z, one point light, one material. */
void tc_render_init(struct tc_render *t, const char *scene_id, const char *model, double n,
                    unsigned w, unsigned h);
/* Makes t's scene the inline scene of mesh m (m must outlive t). */
void tc_render_inline(struct tc_render *t, const struct tc_mesh *m);
int tc_send_render(int fd, uint64_t id, struct tc_render *t);
/* Collects a whole render: returns the EXR bytes (malloc'ed) or NULL;
 * *ret_progress counts Progress frames. */
uint8_t *tc_collect_image(int fd, uint64_t id, size_t *ret_len, unsigned *ret_progress);
/* Same, also copying RenderDone's report (daemon-side timings). */
uint8_t *tc_collect_image_report(int fd, uint64_t id, size_t *ret_len, unsigned *ret_progress,
                                 Brdfd__V1__RenderReport *ret_report);

/* v1.4 shared images. Hello with fd_probe and, when probe, a descriptor
 * attached (SCM_RIGHTS); returns HelloReply.shared_images. */
bool tc_hello_shared(int fd, bool probe);
struct tc_image_info {
        bool header_seen, shared;
        uint64_t new_buffer_bytes; /* ImageHeader.shared_buffer_bytes */
        unsigned chunks, progress;
};
/* tc_collect_image_report that does not copy a shared image: returns a
 * view of the image, in the socket's shared buffer mapping (valid until
 * the next image of fd or tc_close) or in *ret_owned (malloc'ed, inline
 * chunks; the caller frees it). NULL on failure. */
const uint8_t *tc_collect_image_view(int fd, uint64_t id, size_t *ret_len, Brdfd__V1__RenderReport *ret_report,
                                     struct tc_image_info *info, uint8_t **ret_owned);
/* Descriptors received on fd and not used (yet) by a shared image. */
int tc_pending_fds(int fd);
/* close(fd), with its queued descriptors and shared mapping. */
void tc_close(int fd);

uint64_t tc_now_usec(void);
/* BRDFD_TEST_TIME_SCALE (set by scripts/valgrind.sh), 1 by default. */
unsigned tc_time_scale(void);

#endif
