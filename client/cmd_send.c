/* send: a DICOM file to a PACS with a C-STORE (DCMTK, client/dicom.cpp),
 * and the PACS options render --send shares. */
#include <errno.h>
#include <getopt.h>
#include <string.h>

#include "brdfctl.h"
#include "dicom.h"
#include "render_job.h"

void pacs_args_init(struct pacs_args *p)
{
        memset(p, 0, sizeof(*p));
        p->aet = "BRDFCTL";
        p->timeout_s = 30;
}

/* An AE title: 1..16 characters of the default repertoire, no backslash;
 * leading and trailing spaces are not significant in DICOM, so refused
 * here rather than silently meaning something else. */
static int check_aet(const struct opts *o, const char *cmd, const char *what, const char *v)
{
        size_t n = strlen(v);
        bool ok = n >= 1 && n <= DICOM_AE_MAX && v[0] != ' ' && v[n - 1] != ' ';

        for (const char *s = v; ok && *s; s++)
                ok = *s >= 0x20 && *s < 0x7f && *s != '\\';
        if (!ok)
                say_error(o, cmd, "%s: an AE title is 1..16 printable ASCII characters, no backslash, no leading or trailing space; got \"%s\"",
                          what, v);
        return ok ? 0 : -1;
}

static int parse_address(const struct opts *o, const char *cmd, struct pacs_args *p, const char *arg)
{
        const char *colon = strrchr(arg, ':');
        uint64_t port;

        if (!colon || colon == arg || (size_t)(colon - arg) >= sizeof(p->host) || strchr(arg, '[') ||
            arg_uint(colon + 1, 1, 65535, &port) < 0) {
                say_error(o, cmd, "--pacs: must be HOST:PORT (a host name or IPv4 address, port 1..65535), got \"%s\"",
                          arg);
                return -1;
        }
        memcpy(p->host, arg, (size_t)(colon - arg));
        p->host[colon - arg] = '\0';
        p->port = (uint16_t)port;
        p->address = arg;
        return 0;
}

int pacs_option(const struct opts *o, const char *cmd, struct pacs_args *p, int c, const char *arg)
{
        uint64_t v;

        switch (c) {
        case OPT_PACS:
                return parse_address(o, cmd, p, arg) < 0 ? -1 : 1;
        case OPT_AET:
                if (check_aet(o, cmd, "--aet", arg) < 0)
                        return -1;
                p->aet = arg;
                return 1;
        case OPT_CALLED_AET:
                if (check_aet(o, cmd, "--called-aet", arg) < 0)
                        return -1;
                p->called_aet = arg;
                return 1;
        case OPT_PACS_TIMEOUT:
                if (arg_uint(arg, 1, 3600, &v) < 0) {
                        say_error(o, cmd, "--pacs-timeout: must be 1..3600 seconds, got \"%s\"", arg);
                        return -1;
                }
                p->timeout_s = (unsigned)v;
                return 1;
        default:
                return 0;
        }
}

int pacs_check(const struct opts *o, const char *cmd, const struct pacs_args *p)
{
        if (!p->address || !p->called_aet) {
                say_error(o, cmd, "a C-STORE needs --pacs HOST:PORT and --called-aet AE (the PACS's AE title)");
                return -1;
        }
        return 0;
}

static int exit_of_send(enum dicom_send_failure why)
{
        switch (why) {
        case DICOM_SEND_FAILED_NONE:
                return EXIT_OK;
        case DICOM_SEND_FAILED_REJECTED:
                return EXIT_PACS_REJECTED;
        case DICOM_SEND_FAILED_AE_TITLE:
                return EXIT_PACS_AE_TITLE;
        case DICOM_SEND_FAILED_STORE:
                return EXIT_PACS_STORE;
        case DICOM_SEND_FAILED_FILE:
                return EXIT_BAD_SCENE;
        case DICOM_SEND_FAILED_NETWORK:
        default:
                return EXIT_PACS_UNREACHABLE;
        }
}

int pacs_send(const struct opts *o, const char *cmd, const struct pacs_args *p, const char *path,
              struct dicom_send_result *ret, char *msg, size_t msg_size)
{
        struct dicom_peer peer = {
                .host = p->host, .port = p->port, .aet = p->aet, .called_aet = p->called_aet,
                .timeout_s = p->timeout_s,
        };
        enum dicom_send_failure why = DICOM_SEND_FAILED_NONE;
        struct core_error err = { 0 };

        (void)o;
        (void)cmd;
        if (dicom_send(path, &peer, ret, &why, &err) == 0)
                return EXIT_OK;
        if (why == DICOM_SEND_FAILED_FILE)
                snprintf(msg, msg_size, "%s", err.msg);
        else
                snprintf(msg, msg_size, "%s; not sent: the image is kept in %s (retry with brdfctl send)", err.msg,
                         path);
        return exit_of_send(why);
}

int cmd_send(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl send --pacs HOST:PORT --called-aet AE [--aet AE] [--pacs-timeout S] FILE.dcm\n"
                "Stores a DICOM file (e.g. brdfctl render --dicom) in a PACS with one C-STORE\n"
                "association (DCMTK). The file is never changed or removed.\n"
                "  --pacs HOST:PORT     the PACS's DICOM port (a host name or IPv4 address)\n"
                "  --called-aet AE      the PACS's AE title (as configured there)\n"
                "  --aet AE             ours, the calling AE title (default BRDFCTL): the PACS\n"
                "                       may have to know it\n"
                "  --pacs-timeout S     bound on the TCP connect, the association and each reply\n"
                "                       (1..3600 seconds, default 30)\n"
                "exit codes: 0 stored, 2 usage, 4 not a DICOM file, 7 PACS unreachable or no\n"
                "answer in time, 8 association rejected, 9 AE title not recognised,\n"
                "10 associated but not stored.\n";
        static const struct option own[] = { PACS_LONG_OPTIONS, { NULL, 0, NULL, 0 } };
        struct dicom_send_result res;
        struct pacs_args p;
        char msg[CORE_ERROR_MSG_MAX + 256];
        int ex = EXIT_OK, c;

        pacs_args_init(&p);
        while ((c = common_getopt(o, argc, argv, "", own, &ex)) != -1) {
                if (c == 'h') {
                        fputs(usage, stdout);
                        return EXIT_OK;
                }
                if (c == '?' || pacs_option(o, "send", &p, c, optarg) <= 0)
                        return ex ? ex : EXIT_USAGE;
        }
        if (argc - optind != 1) {
                say_error(o, "send", "expected one DICOM file (see brdfctl send --help)");
                return EXIT_USAGE;
        }
        if (pacs_check(o, "send", &p) < 0)
                return EXIT_USAGE;
        ex = pacs_send(o, "send", &p, argv[optind], &res, msg, sizeof(msg));
        if (ex != EXIT_OK) {
                say_error(o, "send", "%s", msg);
                if (o->json)
                        print_json_error("send", ex, -EIO, msg);
                return ex;
        }
        if (o->json) {
                struct json_object *j = json_object_new_object();

                json_object_object_add(j, "ok", json_object_new_boolean(1));
                json_object_object_add(j, "command", json_object_new_string("send"));
                json_object_object_add(j, "file", json_object_new_string(argv[optind]));
                json_object_object_add(j, "pacs", json_object_new_string(p.address));
                json_object_object_add(j, "called_aet", json_object_new_string(p.called_aet));
                json_object_object_add(j, "aet", json_object_new_string(p.aet));
                json_object_object_add(j, "sop_class_uid", json_object_new_string(res.ids.sop_class_uid));
                json_object_object_add(j, "sop_instance_uid", json_object_new_string(res.ids.sop_uid));
                json_object_object_add(j, "patient_id", json_object_new_string(res.ids.patient_id));
                json_object_object_add(j, "study_instance_uid", json_object_new_string(res.ids.study_uid));
                json_object_object_add(j, "series_instance_uid", json_object_new_string(res.ids.series_uid));
                json_object_object_add(j, "status", json_object_new_int(res.status));
                print_json(j);
        }
        if (res.status != 0)
                fprintf(stderr, "brdfctl: send: warning: stored with C-STORE status 0x%04x (the PACS changed or dropped some attributes)\n",
                        res.status);
        return EXIT_OK;
}
