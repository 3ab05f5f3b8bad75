/* health, stats, models, cancel: one request, one answer. */
#include <errno.h>
#include <getopt.h>
#include <inttypes.h>
#include <stdlib.h>
#include <string.h>

#include "brdfctl.h"

/* Parses a command without options of its own; returns -1 to go on, else
 * the exit code (for --help or a usage error). */
static int simple_options(struct opts *o, int argc, char **argv, const char *usage, int operands)
{
        int ex = EXIT_OK, c;

        while ((c = common_getopt(o, argc, argv, "", NULL, &ex)) != -1) {
                if (c == 'h') {
                        fputs(usage, stdout);
                        return EXIT_OK;
                }
                return ex ? ex : EXIT_USAGE;
        }
        if (argc - optind != operands) {
                say_error(o, argv[0], "expected %d operand%s (see brdfctl %s --help)", operands,
                          operands == 1 ? "" : "s", argv[0]);
                return EXIT_USAGE;
        }
        return -1;
}

static struct json_object *u64(uint64_t v)
{
        return json_object_new_uint64(v);
}

int cmd_health(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl health [--json]\n"
                "Prints the daemon's status. Exit 0 when it is \"serving\", 5 when it\n"
                "answers but is degraded, draining or starting, 3 when unreachable.\n";
        struct brdfc_health h;
        struct brdfc_conn *c;
        int ex = simple_options(o, argc, argv, usage, 0);

        if (ex >= 0)
                return ex;
        c = connect_or_say(o, "health", &ex);
        if (!c)
                return ex;
        if (brdfc_health(c, &h) < 0) {
                ex = conn_failed(o, "health", c);
                brdfc_close(c);
                return ex;
        }
        ex = strcmp(h.status, "serving") == 0 ? EXIT_OK : EXIT_DEGRADED;
        if (o->json) {
                struct json_object *j = json_object_new_object();

                json_object_object_add(j, "ok", json_object_new_boolean(ex == EXIT_OK));
                json_object_object_add(j, "command", json_object_new_string("health"));
                json_object_object_add(j, "status", json_object_new_string(h.status));
                json_object_object_add(j, "uptime_sec", u64(h.uptime_sec));
                json_object_object_add(j, "detail", json_object_new_string(h.detail));
                json_object_object_add(j, "server_version",
                                       json_object_new_string(brdfc_capabilities(c)->server_version));
                print_json(j);
        } else {
                printf("%s%s%s\n", h.status, h.detail[0] ? ": " : "", h.detail);
                fflush(stdout);
                mark_reported(); /* the status is the reason for exit 5 */
        }
        brdfc_close(c);
        return ex;
}

int cmd_stats(struct opts *o, int argc, char **argv)
{
        static const char usage[] = "usage: brdfctl stats [--json]\nPrints the daemon's counters.\n";
        struct brdfc_stats s;
        struct brdfc_conn *c;
        int ex = simple_options(o, argc, argv, usage, 0);

        if (ex >= 0)
                return ex;
        c = connect_or_say(o, "stats", &ex);
        if (!c)
                return ex;
        if (brdfc_stats(c, &s) < 0) {
                ex = conn_failed(o, "stats", c);
                brdfc_close(c);
                return ex;
        }
        const struct { const char *name; uint64_t v; } f[] = {
                { "uptime_sec", s.uptime_sec },
                { "requests_served", s.requests_served },
                { "requests_failed", s.requests_failed },
                { "queue_depth", s.queue_depth },
                { "active_renders", s.active_renders },
                { "clients", s.clients },
                { "cache_bytes", s.cache_bytes },
                { "cache_budget_bytes", s.cache_budget_bytes },
                { "cache_scenes", s.cache_scenes },
                { "cache_evictions", s.cache_evictions },
                { "renders_done", s.renders_done },
                { "last_render_usec", s.last_render_usec },
                { "mean_render_usec", s.mean_render_usec },
                { "upload_bytes", s.upload_bytes },
                { "upload_budget_bytes", s.upload_budget_bytes },
                { "peers_refused", s.peers_refused },
        };
        struct json_object *j = o->json ? json_object_new_object() : NULL;

        if (j) {
                json_object_object_add(j, "ok", json_object_new_boolean(1));
                json_object_object_add(j, "command", json_object_new_string("stats"));
        }
        for (size_t i = 0; i < sizeof(f) / sizeof(f[0]); i++) {
                if (j)
                        json_object_object_add(j, f[i].name, u64(f[i].v));
                else
                        printf("%-20s %" PRIu64 "\n", f[i].name, f[i].v);
        }
        if (j)
                print_json(j);
        brdfc_close(c);
        return EXIT_OK;
}

static struct json_object *name_list(const char list[][BRDFC_NAME_MAX], uint32_t n)
{
        struct json_object *a = json_object_new_array();

        for (uint32_t i = 0; i < n; i++)
                json_object_array_add(a, json_object_new_string(list[i]));
        return a;
}

static void print_list(const char *what, const char list[][BRDFC_NAME_MAX], uint32_t n)
{
        printf("%-15s", what);
        for (uint32_t i = 0; i < n; i++)
                printf(" %s", list[i]);
        putchar('\n');
}

static struct json_object *limits_json(const struct brdfc_limits *l)
{
        struct json_object *j = json_object_new_object();

        json_object_object_add(j, "max_frame_bytes", u64(l->max_frame_bytes));
        json_object_object_add(j, "max_triangles", u64(l->max_triangles));
        json_object_object_add(j, "max_vertices", u64(l->max_vertices));
        json_object_object_add(j, "max_meshes", u64(l->max_meshes));
        json_object_object_add(j, "max_spheres", u64(l->max_spheres));
        json_object_object_add(j, "max_width", u64(l->max_width));
        json_object_object_add(j, "max_height", u64(l->max_height));
        json_object_object_add(j, "max_spp", u64(l->max_spp));
        json_object_object_add(j, "max_depth", u64(l->max_depth));
        json_object_object_add(j, "max_time_budget_ms", u64(l->max_time_budget_ms));
        json_object_object_add(j, "max_materials", u64(l->max_materials));
        json_object_object_add(j, "max_lights", u64(l->max_lights));
        json_object_object_add(j, "max_queue", u64(l->max_queue));
        json_object_object_add(j, "max_queue_per_client", u64(l->max_queue_per_client));
        json_object_object_add(j, "max_chunk_elements", u64(l->max_chunk_elements));
        json_object_object_add(j, "image_chunk_bytes", u64(l->image_chunk_bytes));
        json_object_object_add(j, "cache_budget_mb", u64(l->cache_budget_mb));
        json_object_object_add(j, "max_output_bytes", u64(l->max_output_bytes));
        json_object_object_add(j, "read_timeout_ms", u64(l->read_timeout_ms));
        json_object_object_add(j, "idle_timeout_ms", u64(l->idle_timeout_ms));
        json_object_object_add(j, "max_clients", u64(l->max_clients));
        json_object_object_add(j, "drain_grace_ms", u64(l->drain_grace_ms));
        json_object_object_add(j, "max_abs_coordinate", json_object_new_double(l->max_abs_coordinate));
        json_object_object_add(j, "max_fov_deg", json_object_new_double(l->max_fov_deg));
        json_object_object_add(j, "max_exponent", json_object_new_double(l->max_exponent));
        json_object_object_add(j, "max_spot_deg", json_object_new_double(l->max_spot_deg));
        json_object_object_add(j, "max_clients_per_uid", u64(l->max_clients_per_uid));
        json_object_object_add(j, "hello_timeout_ms", u64(l->hello_timeout_ms));
        json_object_object_add(j, "upload_timeout_ms", u64(l->upload_timeout_ms));
        json_object_object_add(j, "max_upload_mb", u64(l->max_upload_mb));
        json_object_object_add(j, "upload_budget_mb", u64(l->upload_budget_mb));
        json_object_object_add(j, "max_layers", u64(l->max_layers));
        return j;
}

int cmd_models(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl models [--json]\n"
                "Lists what the daemon offers: models, evaluators, normalizations,\n"
                "integrators, layers, compressions, and its limits.\n";
        const struct brdfc_caps *k;
        struct brdfc_conn *c;
        int ex = simple_options(o, argc, argv, usage, 0);

        if (ex >= 0)
                return ex;
        c = connect_or_say(o, "models", &ex);
        if (!c)
                return ex;
        k = brdfc_capabilities(c);
        if (o->json) {
                struct json_object *j = json_object_new_object();

                json_object_object_add(j, "ok", json_object_new_boolean(1));
                json_object_object_add(j, "command", json_object_new_string("models"));
                json_object_object_add(j, "server_version", json_object_new_string(k->server_version));
                json_object_object_add(j, "protocol_version", u64(k->protocol_version));
                json_object_object_add(j, "models", name_list(k->models, k->n_models));
                json_object_object_add(j, "evaluators", name_list(k->evaluators, k->n_evaluators));
                json_object_object_add(j, "normalizations", name_list(k->normalizations, k->n_normalizations));
                json_object_object_add(j, "integrators", name_list(k->integrators, k->n_integrators));
                json_object_object_add(j, "layers", name_list(k->layers, k->n_layers));
                json_object_object_add(j, "compressions", name_list(k->compressions, k->n_compressions));
                json_object_object_add(j, "limits", limits_json(&k->limits));
                print_json(j);
        } else {
                printf("%-15s %s (protocol %u)\n", "server", k->server_version, k->protocol_version);
                print_list("models", k->models, k->n_models);
                print_list("evaluators", k->evaluators, k->n_evaluators);
                print_list("normalizations", k->normalizations, k->n_normalizations);
                print_list("integrators", k->integrators, k->n_integrators);
                print_list("layers", k->layers, k->n_layers);
                print_list("compressions", k->compressions, k->n_compressions);
                printf("%-15s %ux%u, spp <= %u, depth <= %u, %" PRIu64 " triangles\n", "limits",
                       k->limits.max_width, k->limits.max_height, k->limits.max_spp, k->limits.max_depth,
                       k->limits.max_triangles);
        }
        brdfc_close(c);
        return EXIT_OK;
}

int cmd_cancel(struct opts *o, int argc, char **argv)
{
        static const char usage[] =
                "usage: brdfctl cancel [--json] REQUEST_ID\n"
                "Sends Cancel{REQUEST_ID}. brdfd cancels only requests of the connection\n"
                "that sends the Cancel, so from a new connection this reports whether the\n"
                "daemon knew the id (exit 0) or not (exit 1). To stop a render started by\n"
                "brdfctl, interrupt that brdfctl (Ctrl-C): it cancels its render.\n";
        struct brdfc_conn *c;
        uint64_t id;
        int ex = simple_options(o, argc, argv, usage, 1), found = 0;

        if (ex >= 0)
                return ex;
        if (arg_uint(argv[optind], 0, UINT64_MAX, &id) < 0) {
                say_error(o, "cancel", "REQUEST_ID: must be a non-negative integer, got \"%s\"", argv[optind]);
                return EXIT_USAGE;
        }
        c = connect_or_say(o, "cancel", &ex);
        if (!c)
                return ex;
        if (brdfc_cancel(c, id, &found) < 0) {
                ex = conn_failed(o, "cancel", c);
                brdfc_close(c);
                return ex;
        }
        if (o->json) {
                struct json_object *j = json_object_new_object();

                json_object_object_add(j, "ok", json_object_new_boolean(found));
                json_object_object_add(j, "command", json_object_new_string("cancel"));
                json_object_object_add(j, "request_id", u64(id));
                json_object_object_add(j, "found", json_object_new_boolean(found));
                print_json(j);
        } else if (!found) {
                say_error(o, "cancel", "request %llu: not found on this connection", (unsigned long long)id);
        }
        brdfc_close(c);
        return found ? EXIT_OK : EXIT_FAILED;
}
