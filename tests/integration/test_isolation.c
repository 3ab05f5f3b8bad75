/* Isolation between clients (issue 12.5-12.7), against the real daemon:
 * connections made by other uids (tc_connect_as: a child process with
 * exactly the given uid, gid and supplementary groups connects and passes
 * the socket back, so the daemon sees those credentials).
 *
 * - scene ownership: uid B can neither render, compare, drop nor claim
 *   (expected_scene_id) uid A's scene; B uploading the same content gets
 *   its own reference, and A's drop releases only A's; scene_share_groups
 *   lets members of a group render each other's scenes, not drop them;
 * - supplementary groups count for allow_groups (SO_PEERGROUPS), also
 *   through a 0660 socket owned by the allowed group, as under systemd;
 * - a reload that removes a user ends its running and queued renders with
 *   an error naming allow_users, says so on the connection, and closes it.
 *
 * Needs root (setuid); skipped otherwise. */
#include <errno.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/time.h>
#include <unistd.h>

#include "tclient.h"

#define B(x) BRDFD__V1__ENVELOPE__BODY_##x
#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x

/* Unprivileged ids that need no passwd/group entries. */
#define UID_A 65534
#define UID_B 65533
#define UID_C 65532
#define GID_USERS 65534
#define GID_SHARE 4242
#define GID_ALLOWED 4243

static Env *request(int fd, uint64_t id, int body, void *msg, int reply)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;

        env.request_id = id;
        env.body_case = body;
        env.hello = msg; /* any member of the body union */
        if (tc_send(fd, &env) < 0)
                return NULL;
        return tc_expect(fd, id, reply);
}

static int connect_as(const struct daemon_proc *d, uid_t uid, const gid_t *groups, int n)
{
        int fd = tc_connect_as(d->sock, uid, GID_USERS, groups, n);

        CHECK(fd >= 0, "connect as uid %u: %s", (unsigned)uid, strerror(fd < 0 ? -fd : 0));
        CHECK(fd < 0 || tc_hello(fd), "hello as uid %u", (unsigned)uid);
        return fd;
}

/* Uploads the mesh, returns the UploadSceneReply (caller frees). */
static Env *upload(int fd, uint64_t id, const struct tc_mesh *m)
{
        Env *r = tc_upload(fd, id, m, 4096);

        CHECK(r != NULL, "upload %llu", (unsigned long long)id);
        return r;
}

static bool drop(int fd, uint64_t id, const char *scene_id)
{
        Brdfd__V1__DropScene ds = BRDFD__V1__DROP_SCENE__INIT;
        Env *r;
        bool dropped;

        ds.scene_id = (char *)scene_id;
        r = request(fd, id, B(DROP_SCENE), &ds, B(DROP_SCENE_REPLY));
        CHECK(r != NULL, "drop %llu answered", (unsigned long long)id);
        dropped = r && r->drop_scene_reply->dropped;
        frame_envelope_free(r);
        return dropped;
}

/* A small render of scene_id: true when it completes with an image. */
static bool render_ok(int fd, uint64_t id, const char *scene_id)
{
        struct tc_render t;
        size_t len = 0;
        uint8_t *img;

        tc_render_init(&t, scene_id, "phong", 20, 8, 8);
        if (tc_send_render(fd, id, &t) < 0)
                return false;
        img = tc_collect_image(fd, id, &len, NULL);
        free(img);
        return img != NULL && len > 0;
}

/* A render (or compare) of scene_id answered NOT_FOUND, worded exactly as
 * for an id that is not cached at all. */
static bool render_not_found(int fd, uint64_t id, const char *scene_id, bool compare)
{
        Brdfd__V1__CompareRequest cr = BRDFD__V1__COMPARE_REQUEST__INIT;
        Brdfd__V1__Shading a = BRDFD__V1__SHADING__INIT, b = BRDFD__V1__SHADING__INIT;
        Env env = BRDFD__V1__ENVELOPE__INIT;
        struct tc_render t;

        tc_render_init(&t, scene_id, "phong", 20, 8, 8);
        env.request_id = id;
        if (compare) {
                b.evaluator = "cs16";
                cr.render = &t.rr;
                cr.a = &a;
                cr.b = &b;
                env.body_case = B(COMPARE);
                env.compare = &cr;
        } else {
                env.body_case = B(RENDER);
                env.render = &t.rr;
        }
        if (tc_send(fd, &env) < 0)
                return false;
        return tc_expect_error(fd, id, EC(NOT_FOUND), "is not cached");
}

/* Begin with expected_scene_id, then the whole geometry and End, then a
 * Health: returns the one UploadSceneReply for id (caller frees); any
 * other reply to the upload (a second reply, an error) is a failure. */
static Env *upload_claiming(int fd, uint64_t id, const struct tc_mesh *m, const char *claim)
{
        Env env = BRDFD__V1__ENVELOPE__INIT;
        Brdfd__V1__UploadSceneBegin b = BRDFD__V1__UPLOAD_SCENE_BEGIN__INIT;
        Brdfd__V1__MeshHeader h = BRDFD__V1__MESH_HEADER__INIT, *hp = &h;
        Brdfd__V1__UploadSceneEnd end = BRDFD__V1__UPLOAD_SCENE_END__INIT;
        Brdfd__V1__HealthRequest hr = BRDFD__V1__HEALTH_REQUEST__INIT;
        Env *reply = NULL;

        h.vertex_count = m->nv;
        h.triangle_count = m->nt;
        b.n_meshes = 1;
        b.meshes = &hp;
        b.expected_scene_id = (char *)claim;
        env.request_id = id;
        env.body_case = B(UPLOAD_BEGIN);
        env.upload_begin = &b;
        tc_send(fd, &env);
        tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_POSITIONS, 0, m->pos, 3u * m->nv);
        tc_upload_chunk(fd, id, BRDFD__V1__ARRAY_KIND__ARRAY_INDICES, 0, m->idx, 3u * m->nt);
        env.body_case = B(UPLOAD_END);
        env.upload_end = &end;
        tc_send(fd, &env);
        /* After the reply (the build may take a while), a Health: any
         * second answer to the upload would come before its reply. */
        for (;;) {
                Env *e = tc_recv(fd);

                if (!e)
                        break;
                if (e->request_id == id + 1 && e->body_case == B(HEALTH_REPLY)) {
                        frame_envelope_free(e);
                        break;
                }
                if (e->request_id == id && e->body_case == B(UPLOAD_REPLY) && !reply) {
                        reply = e;
                        env.request_id = id + 1;
                        env.body_case = B(HEALTH);
                        env.health = &hr;
                        tc_send(fd, &env);
                        continue;
                }
                CHECK(0, "upload %llu: unexpected %s", (unsigned long long)id,
                      frame_body_name(e->body_case));
                frame_envelope_free(e);
        }
        CHECK(reply != NULL, "upload %llu: UploadSceneReply", (unsigned long long)id);
        return reply;
}

static void test_ownership(void)
{
        struct daemon_proc d;
        struct tc_mesh m;
        Env *ra, *rb;
        char *sid;
        int a, b, root;

        CHECK(daemon_start(&d, "socket_mode = 0666\nallow_users = 65534,65533,65532\n", NULL) == 0,
              "start");
        tc_mesh_grid(&m, 6, 0);
        a = connect_as(&d, UID_A, NULL, 0);
        b = connect_as(&d, UID_B, NULL, 0);
        ra = upload(a, 1, &m);
        CHECK(ra && !ra->upload_reply->already_present, "A's upload is new");
        sid = strdup(ra && ra->upload_reply->scene_id ? ra->upload_reply->scene_id : "");
        frame_envelope_free(ra);

        /* B cannot use A's scene: not renderable, not comparable, not droppable. */
        CHECK(render_not_found(b, 10, sid, false), "B's render of A's scene: NOT_FOUND");
        CHECK(render_not_found(b, 11, sid, true), "B's compare of A's scene: NOT_FOUND");
        CHECK(!drop(b, 12, sid), "B's drop of A's scene: dropped = false");
        CHECK(render_ok(a, 2, sid), "A still renders its scene after B's drop");
        ra = upload(a, 6, &m);
        CHECK(ra && ra->upload_reply->already_present, "A's scene is still cached for A");
        frame_envelope_free(ra);

        /* Claiming A's id proves nothing: B's upload is not short-cut and
         * the reply does not say the content was there. */
        rb = upload_claiming(b, 13, &m, sid);
        CHECK(rb && !rb->upload_reply->already_present,
              "B claiming A's id: already_present = false (the scene is A's)");
        CHECK(rb && rb->upload_reply->scene_id && strcmp(rb->upload_reply->scene_id, sid) == 0,
              "B's upload has the same content id");
        frame_envelope_free(rb);
        /* B uploaded the content, so B has its own reference now. */
        CHECK(render_ok(b, 15, sid), "B renders after its own upload");
        rb = upload(b, 16, &m);
        CHECK(rb && rb->upload_reply->already_present, "B's second upload: already present (B's own)");
        frame_envelope_free(rb);

        /* A's drop releases A's reference only. */
        CHECK(drop(a, 3, sid), "A drops its reference");
        CHECK(render_not_found(a, 4, sid, false), "A no longer sees the scene");
        CHECK(!drop(a, 5, sid), "A's second drop: nothing left to drop");
        CHECK(render_ok(b, 17, sid), "B still renders: A's drop did not remove B's reference");
        {
                /* Stored once all along: one scene in the cache. */
                Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
                Env *s = request(b, 18, B(STATS), &st, B(STATS_REPLY));

                CHECK(s && s->stats_reply->cache_scenes == 1, "one cached scene: %u",
                      s ? s->stats_reply->cache_scenes : 0);
                frame_envelope_free(s);
        }
        /* Root is just another uid here. */
        root = tc_connect(d.sock);
        CHECK(root >= 0 && tc_hello(root), "root connects");
        CHECK(render_not_found(root, 30, sid, false), "root does not see B's scene");
        CHECK(!drop(root, 31, sid), "root cannot drop B's scene");
        CHECK(drop(b, 19, sid), "B drops the last reference");
        {
                Brdfd__V1__StatsRequest st = BRDFD__V1__STATS_REQUEST__INIT;
                Env *s = request(root, 32, B(STATS), &st, B(STATS_REPLY));

                CHECK(s && s->stats_reply->cache_scenes == 0, "the last reference freed the scene: %u",
                      s ? s->stats_reply->cache_scenes : 0);
                frame_envelope_free(s);
        }
        close(root);
        close(a);
        close(b);
        free(sid);
        tc_mesh_free(&m);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

static void test_share_groups(void)
{
        static const gid_t share[] = { GID_SHARE };
        struct daemon_proc d;
        struct tc_mesh m;
        Env *r;
        char *sid;
        int a, b, c;

        CHECK(daemon_start(&d, "socket_mode = 0666\nallow_users = 65534,65533,65532\n"
                               "scene_share_groups = 4242\n",
                           NULL) == 0,
              "start");
        tc_mesh_grid(&m, 5, 0);
        a = connect_as(&d, UID_A, share, 1);
        b = connect_as(&d, UID_B, share, 1);
        c = connect_as(&d, UID_C, NULL, 0);
        r = upload(a, 1, &m);
        sid = strdup(r && r->upload_reply->scene_id ? r->upload_reply->scene_id : "");
        frame_envelope_free(r);
        CHECK(render_ok(b, 10, sid), "B (same share group) renders A's scene");
        CHECK(!drop(b, 11, sid), "B cannot drop A's shared scene");
        CHECK(render_ok(a, 2, sid), "A still renders after B's drop");
        r = upload_claiming(b, 12, &m, sid);
        CHECK(r && r->upload_reply->already_present, "B's claim of a shared scene short-cuts");
        frame_envelope_free(r);
        CHECK(render_not_found(c, 20, sid, false), "C (not in the group) does not see it");
        CHECK(!drop(c, 21, sid), "C cannot drop it");
        /* Sharing is read access, not a reference: A's drop removes it. */
        CHECK(drop(a, 3, sid), "A drops");
        CHECK(render_not_found(b, 14, sid, false), "gone for B too once A dropped it");
        close(a);
        close(b);
        close(c);
        free(sid);
        tc_mesh_free(&m);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

/* Expect the allow-list refusal on fd (then the close). */
static bool refused(int fd)
{
        bool ok = fd >= 0 && tc_expect_error(fd, 0, EC(PERMISSION), "allow_users") &&
                  tc_wait_closed(fd, 10000);

        if (fd >= 0)
                close(fd);
        return ok;
}

static void test_supplementary_groups(void)
{
        static const gid_t allowed[] = { 100, GID_ALLOWED };
        struct daemon_proc d;
        int fd;

        CHECK(daemon_start(&d, "socket_mode = 0666\nallow_groups = 4243\n", NULL) == 0, "start");
        fd = tc_connect_as(d.sock, UID_B, GID_USERS, allowed, 2);
        CHECK(fd >= 0 && tc_hello(fd), "allowed group as a supplementary group only: accepted");
        if (fd >= 0)
                close(fd);
        fd = tc_connect_as(d.sock, UID_B, GID_USERS, allowed, 1);
        CHECK(refused(fd), "without the allowed group: refused");
        fd = tc_connect_as(d.sock, UID_B, GID_ALLOWED, NULL, 0);
        CHECK(fd >= 0 && tc_hello(fd), "allowed group as the primary group: accepted");
        if (fd >= 0)
                close(fd);
        {
                /* More groups than the daemon's first guess (16): the
                 * allowed one last, so the whole list must be read. */
                gid_t many[40];

                for (int i = 0; i < 40; i++)
                        many[i] = (gid_t)(5000 + i);
                many[39] = GID_ALLOWED;
                fd = tc_connect_as(d.sock, UID_B, GID_USERS, many, 40);
                CHECK(fd >= 0 && tc_hello(fd), "allowed group 40th of 40 supplementary groups: accepted");
                if (fd >= 0)
                        close(fd);
                fd = tc_connect_as(d.sock, UID_B, GID_USERS, many, 39);
                CHECK(refused(fd), "39 other groups: refused");
        }
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);

        /* As under systemd: a 0660 socket owned by the clients' group, and
         * the user a member of it through /etc/group (a supplementary
         * group). Both checks, the file mode and allow_groups, pass. */
        CHECK(daemon_start(&d, "allow_groups = 4243\n", NULL) == 0, "start 0660");
        CHECK(chown(d.sock, 0, GID_ALLOWED) == 0, "chown socket: %s", strerror(errno));
        fd = tc_connect_as(d.sock, UID_B, GID_USERS, allowed, 2);
        CHECK(fd >= 0 && tc_hello(fd), "member of the socket's group (supplementary): served");
        if (fd >= 0)
                close(fd);
        fd = tc_connect_as(d.sock, UID_B, GID_USERS, NULL, 0);
        CHECK(fd == -EACCES, "not a member: EACCES from the socket mode (got %d)", fd);
        if (fd >= 0)
                close(fd);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        daemon_cleanup(&d);
}

/* Reads everything up to the close; counts the PERMISSION errors naming
 * allow_users for requests r1, r2 and the connection (id 0). */
static void read_revocation(int fd, uint64_t r1, uint64_t r2, bool *e1, bool *e2, bool *e0,
                            bool *done)
{
        for (;;) {
                Env *e = tc_recv(fd);

                if (!e)
                        return;
                if (e->body_case == B(RENDER_DONE))
                        *done = true;
                if (e->body_case == B(ERROR)) {
                        bool named = e->error->code == EC(PERMISSION) &&
                                     strstr(e->error->message, "allow_users") &&
                                     strcmp(e->error->field, "allow_users") == 0;

                        if (!named)
                                fprintf(stderr, "request %llu: error %d \"%s\"\n",
                                        (unsigned long long)e->request_id, e->error->code,
                                        e->error->message);
                        if (e->request_id == r1)
                                *e1 = named;
                        else if (e->request_id == r2)
                                *e2 = named;
                        else if (e->request_id == 0)
                                *e0 = named;
                }
                frame_envelope_free(e);
        }
}

static void test_reload_revokes(void)
{
        struct daemon_proc d;
        struct tc_render slow, queued;
        struct tc_mesh m;
        bool e1 = false, e2 = false, e0 = false, done = false;
        Env *r;
        char *sid;
        int a, b;

        /* One worker: A's first render runs, its second waits in the queue. */
        CHECK(daemon_start(&d, "socket_mode = 0666\nallow_users = 65534,65533\nworkers = 1\n", NULL) == 0,
              "start");
        tc_mesh_sphere(&m, 2000, 1);
        a = connect_as(&d, UID_A, NULL, 0);
        b = connect_as(&d, UID_B, NULL, 0);
        r = upload(a, 1, &m);
        sid = strdup(r && r->upload_reply->scene_id ? r->upload_reply->scene_id : "");
        frame_envelope_free(r);
        /* Long enough to still run when the reload comes (it is cancelled). */
        tc_render_init(&slow, sid, "phong", 20, 512, 512);
        slow.integ.spp = 4096;
        slow.rr.no_image = true;
        /* Without the revocation it would end by ERROR_TIMEOUT, not hang. */
        slow.rr.time_budget_ms = 60000;
        tc_send_render(a, 2, &slow);
        for (;;) {
                r = tc_expect(a, 2, B(PROGRESS));
                if (!r || r->progress->queue_position == 0)
                        break;
                frame_envelope_free(r);
        }
        CHECK(r != NULL, "render 2 started");
        frame_envelope_free(r);
        tc_render_init(&queued, sid, "blinn", 20, 8, 8);
        tc_send_render(a, 3, &queued);
        r = tc_expect(a, 3, B(PROGRESS));
        CHECK(r && r->progress->queue_position > 0, "render 3 queued");
        frame_envelope_free(r);

        daemon_write_conf(&d, "socket_mode = 0666\nallow_users = 65533\nworkers = 1\n");
        kill(d.pid, SIGHUP);
        CHECK(daemon_wait_notify(&d, "RELOADING=1", 30000) == 0, "RELOADING=1");
        CHECK(daemon_wait_notify(&d, "READY=1", 30000) == 0, "READY=1 after reload");
        {
                /* Everything is due at once; do not wait out the default 120 s. */
                struct timeval tv = { .tv_sec = (time_t)30 * tc_time_scale() };

                setsockopt(a, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
        }
        read_revocation(a, 2, 3, &e1, &e2, &e0, &done);
        CHECK(e1, "running render: ERROR_PERMISSION naming allow_users");
        CHECK(e2, "queued render: ERROR_PERMISSION naming allow_users");
        CHECK(e0, "the connection: ERROR_PERMISSION naming allow_users before the close");
        CHECK(!done, "no render of the removed user completed");
        CHECK(tc_wait_closed(a, 1000), "A's connection closed");
        close(a);
        /* A new connection of A is refused; B, still allowed, is served. */
        CHECK(refused(tc_connect_as(d.sock, UID_A, GID_USERS, NULL, 0)), "A refused after reload");
        {
                /* B's render waits for the worker that A's cancelled render frees. */
                Env *up = upload(b, 20, &m);

                CHECK(up && render_ok(b, 21, up->upload_reply->scene_id), "B served after reload");
                frame_envelope_free(up);
        }
        close(b);
        CHECK(daemon_stop(&d, 0, 60000) == 0, "exit");
        {
                char cmd[700];

                snprintf(cmd, sizeof(cmd),
                         "grep -q 'uid 65534 no longer in allow_users/allow_groups: 2 requests ended' '%s' && "
                         "grep -q 'reload: closed 1 connection' '%s'",
                         d.log, d.log);
                CHECK(system(cmd) == 0, "the log names the connection and counts it");
        }
        free(sid);
        tc_mesh_free(&m);
        daemon_cleanup(&d);
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        if (getuid() != 0) {
                fprintf(stderr, "SKIP: needs root (connects as other uids)\n");
                return 77;
        }
        test_ownership();
        test_share_groups();
        test_supplementary_groups();
        test_reload_revokes();
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
