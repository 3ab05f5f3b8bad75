/* Integration (issue 15, clipping): the daemon's named errors for bad
 * clip input, through the real socket. A real brdfd (max_clip_planes = 2
 * in its configuration, so the limit is the daemon's, not the protocol's
 * 6) gets RenderRequests on an uploaded sphere with: a zero normal, a
 * NaN normal, a NaN point, more planes than HelloReply's
 * Limits.max_clip_planes, a box with min > max, a box with a NaN corner,
 * an unknown material in a plane's and in the box's list. Each must come
 * back as an Error with the documented code, message and field
 * (proto/PROTOCOL.md "Clipping"), the connection must stay usable, and a
 * valid clipped render (two planes, a box) must still give an image
 * afterwards. The daemon's clean exit after SIGTERM includes the
 * sanitizers' (and, under scripts/valgrind.sh, memcheck's) verdict. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "tclient.h"

#define EC(x) BRDFD__V1__ERROR_CODE__ERROR_##x
#define B(x) BRDFD__V1__ENVELOPE__BODY_##x

static struct daemon_proc D;
static char scene_id[65];

/* Hello by hand, for HelloReply's limits. */
static uint32_t hello_max_clip_planes(int fd)
{
        Env env = BRDFD__V1__ENVELOPE__INIT, *r;
        Brdfd__V1__Hello h = BRDFD__V1__HELLO__INIT;
        uint32_t n = 0;

        h.protocol_version = BRDFD_PROTOCOL_VERSION;
        h.client_name = "integration-clip";
        env.request_id = 1;
        env.body_case = B(HELLO);
        env.hello = &h;
        CHECK(tc_send(fd, &env) == 0, "hello send");
        r = tc_expect(fd, 1, B(HELLO_REPLY));
        CHECK(r && r->hello_reply->limits, "hello reply with limits");
        if (r && r->hello_reply->limits)
                n = r->hello_reply->limits->max_clip_planes;
        frame_envelope_free(r);
        return n;
}

struct clip_req {
        struct tc_render t;
        Brdfd__V1__ClipPlane pl[4], *plp[4];
        Brdfd__V1__Vec3 pt[4], nr[4], bmin, bmax;
        Brdfd__V1__ClipBox box;
        uint32_t mats[2];
};

/* A 32x32 render of the sphere with n planes through the origin, normal
 * +z (each valid), and no box. */
static void clip_req_init(struct clip_req *c, unsigned n)
{
        tc_render_init(&c->t, scene_id, "blinn", 32, 32, 32);
        for (unsigned i = 0; i < n; i++) {
                brdfd__v1__clip_plane__init(&c->pl[i]);
                brdfd__v1__vec3__init(&c->pt[i]);
                brdfd__v1__vec3__init(&c->nr[i]);
                c->nr[i].z = 1;
                c->pl[i].point = &c->pt[i];
                c->pl[i].normal = &c->nr[i];
                c->plp[i] = &c->pl[i];
        }
        c->t.rr.clip_planes = n ? c->plp : NULL;
        c->t.rr.n_clip_planes = n;
        brdfd__v1__clip_box__init(&c->box);
        brdfd__v1__vec3__init(&c->bmin);
        brdfd__v1__vec3__init(&c->bmax);
        c->bmin.x = c->bmin.y = c->bmin.z = -2;
        c->bmax.x = c->bmax.y = c->bmax.z = 2;
        c->box.min = &c->bmin;
        c->box.max = &c->bmax;
}

/* Sends the request and checks the Error: code, the whole message and
 * the whole field. */
static void expect_error(int fd, uint64_t id, struct clip_req *c, int code, const char *msg, const char *field)
{
        Env *e;

        CHECK(tc_send_render(fd, id, &c->t) == 0, "send %llu", (unsigned long long)id);
        for (;;) {
                e = tc_recv(fd);
                if (!e || e->request_id == id)
                        break;
                frame_envelope_free(e);
        }
        CHECK(e && e->body_case == B(ERROR), "request %llu (%s): no Error reply (got %s)", (unsigned long long)id, msg,
              e ? frame_body_name(e->body_case) : "EOF");
        if (e && e->body_case == B(ERROR)) {
                CHECK((int)e->error->code == code, "request %llu: code %d, want %d (%s)", (unsigned long long)id,
                      e->error->code, code, e->error->message);
                CHECK(strcmp(e->error->message, msg) == 0, "request %llu: message \"%s\", want \"%s\"",
                      (unsigned long long)id, e->error->message, msg);
                CHECK(strcmp(e->error->field, field) == 0, "request %llu: field \"%s\", want \"%s\"",
                      (unsigned long long)id, e->error->field, field);
        }
        frame_envelope_free(e);
}

static void test_clip_errors(void)
{
        struct clip_req c;
        struct tc_mesh m;
        size_t len = 0;
        unsigned progress = 0;
        uint8_t *img;
        Env *up;
        int fd = tc_connect(D.sock);

        CHECK(fd >= 0, "connect");
        if (fd < 0)
                return;
        CHECK(hello_max_clip_planes(fd) == 2, "HelloReply Limits.max_clip_planes is the configured 2");
        tc_mesh_sphere(&m, 200, 1.0f);
        up = tc_upload(fd, 2, &m, 4096);
        CHECK(up != NULL, "upload");
        if (up)
                snprintf(scene_id, sizeof(scene_id), "%s", up->upload_reply->scene_id);
        frame_envelope_free(up);
        tc_mesh_free(&m);

        clip_req_init(&c, 1);
        c.nr[0].z = 0;
        expect_error(fd, 10, &c, EC(INVALID_ARGUMENT), "render.clip_planes[0].normal: must not be the zero vector",
                     "render.clip_planes.normal");

        clip_req_init(&c, 2);
        c.nr[1].y = NAN;
        expect_error(fd, 11, &c, EC(INVALID_ARGUMENT),
                     "render.clip_planes[1].normal: not finite in single precision", "render.clip_planes.normal");

        clip_req_init(&c, 1);
        c.pt[0].x = NAN;
        expect_error(fd, 12, &c, EC(INVALID_ARGUMENT), "render.clip_planes[0].point: not finite",
                     "render.clip_planes.point");

        clip_req_init(&c, 3);
        expect_error(fd, 13, &c, EC(LIMIT), "render.clip_planes: 3 planes exceed max_clip_planes = 2",
                     "max_clip_planes");

        clip_req_init(&c, 0);
        c.bmin.y = 2;
        c.bmax.y = 1;
        c.t.rr.clip_box = &c.box;
        expect_error(fd, 14, &c, EC(INVALID_ARGUMENT), "render.clip_box.min.y: 2 is greater than max.y 1",
                     "render.clip_box.min");

        clip_req_init(&c, 0);
        c.bmax.z = NAN;
        c.t.rr.clip_box = &c.box;
        expect_error(fd, 15, &c, EC(INVALID_ARGUMENT), "render.clip_box: coordinates must be finite",
                     "render.clip_box");

        clip_req_init(&c, 0);
        c.box.min = NULL;
        c.t.rr.clip_box = &c.box;
        expect_error(fd, 16, &c, EC(INVALID_ARGUMENT), "render.clip_box.min: required", "render.clip_box");

        clip_req_init(&c, 2);
        c.mats[0] = 0;
        c.mats[1] = 5;
        c.pl[1].materials = c.mats;
        c.pl[1].n_materials = 2;
        expect_error(fd, 17, &c, EC(INVALID_ARGUMENT),
                     "render.clip_planes[1].materials[1]: material 5 does not exist (1 materials)",
                     "render.clip_planes.materials");

        clip_req_init(&c, 0);
        c.mats[0] = 1;
        c.box.materials = c.mats;
        c.box.n_materials = 1;
        c.t.rr.clip_box = &c.box;
        expect_error(fd, 18, &c, EC(INVALID_ARGUMENT),
                     "render.clip_box.materials[0]: material 1 does not exist (1 materials)",
                     "render.clip_box.materials");

        /* The same connection still renders, clipped: two planes (the
         * limit) and a box. */
        clip_req_init(&c, 2);
        c.nr[1].z = 0;
        c.nr[1].x = 1;
        c.t.rr.clip_box = &c.box;
        CHECK(tc_send_render(fd, 20, &c.t) == 0, "send valid clip");
        img = tc_collect_image(fd, 20, &len, &progress);
        CHECK(img && len > 0, "a valid clipped render after the errors gives an image");
        free(img);
        close(fd);
}

int main(int argc, char **argv)
{
        tc_init(argc, argv);
        if (daemon_start(&D, "max_clip_planes = 2\n", NULL) < 0) {
                daemon_cleanup(&D);
                return 1;
        }
        test_clip_errors();
        CHECK(daemon_stop(&D, 0, 60000) == 0, "clean exit on SIGTERM");
        if (tc_failures)
                daemon_dump_log(&D);
        daemon_cleanup(&D);
        fprintf(stderr, "%s: %d failure(s)\n", argv[0], tc_failures);
        return tc_failures ? 1 : 0;
}
