/* Render settings as EXR header attributes (render.h). */
#include <stdio.h>
#include <string.h>

#include "brdf.h"
#include "render.h"

struct strpool {
        char *buf;
        size_t len, used;
};

/* Joins f(i) for every material into the pool; returns the string. */
static const char *join(struct strpool *p, const struct render_request *req,
                        const char *(*f)(const struct brdf_params *, char *, size_t))
{
        char *start = p->buf + p->used, tmp[64];

        if (p->used >= p->len)
                return "";
        *start = '\0';
        for (uint32_t i = 0; i < req->material_count; i++) {
                int n = snprintf(p->buf + p->used, p->len - p->used, "%s%s", i ? "," : "",
                                 f(&req->materials[i], tmp, sizeof(tmp)));

                if (n < 0 || (size_t)n >= p->len - p->used) {
                        p->used = p->len;
                        return start;
                }
                p->used += (size_t)n;
        }
        p->used++; /* the terminator */
        return start;
}

static const char *model_of(const struct brdf_params *m, char *b, size_t l)
{
        const char *s = brdf_model_name(m->model);

        return s ? s : "?";
}

static const char *evaluator_of(const struct brdf_params *m, char *b, size_t l)
{
        const char *s = brdf_evaluator_name(m->evaluator);

        return s ? s : "?";
}

static const char *normalization_of(const struct brdf_params *m, char *b, size_t l)
{
        const char *s = brdf_normalization_name(m->normalization);

        return s ? s : "?";
}

static const char *n_of(const struct brdf_params *m, char *b, size_t l)
{
        snprintf(b, l, "%.17g", m->n);
        return b;
}

size_t render_exr_attributes(const struct render_request *req, const struct render_report *rep,
                             struct exr_header_attr *out, size_t max, char *strbuf, size_t strbuf_len)
{
        struct strpool pool = { strbuf, strbuf_len, 0 };
        struct exr_header_attr a[RENDER_EXR_ATTRS];
        size_t n = 0;

        memset(a, 0, sizeof(a));
        a[n++] = (struct exr_header_attr){ .name = "brdfd.integrator", .kind = EXR_HDR_STRING,
                                           .s = render_integrator_name(req->integrator) };
        a[n++] = (struct exr_header_attr){ .name = "brdfd.model", .kind = EXR_HDR_STRING, .s = join(&pool, req, model_of) };
        a[n++] = (struct exr_header_attr){ .name = "brdfd.evaluator", .kind = EXR_HDR_STRING,
                                           .s = join(&pool, req, evaluator_of) };
        a[n++] = (struct exr_header_attr){ .name = "brdfd.normalization", .kind = EXR_HDR_STRING,
                                           .s = join(&pool, req, normalization_of) };
        a[n++] = (struct exr_header_attr){ .name = "brdfd.n", .kind = EXR_HDR_STRING, .s = join(&pool, req, n_of) };
        a[n++] = (struct exr_header_attr){ .name = "brdfd.spp", .kind = EXR_HDR_INT, .i = (int32_t)req->spp };
        a[n++] = (struct exr_header_attr){ .name = "brdfd.max_depth", .kind = EXR_HDR_INT,
                                           .i = req->integrator == RENDER_INTEGRATOR_PATH ? (int32_t)req->max_depth : 1 };
        /* EXR has no 64-bit integer attribute: the seed goes as a string. */
        {
                char *s = pool.used < pool.len ? pool.buf + pool.used : NULL;
                int w = s ? snprintf(s, pool.len - pool.used, "%llu", (unsigned long long)req->seed) : -1;

                if (w >= 0 && (size_t)w < pool.len - pool.used) {
                        pool.used += (size_t)w + 1;
                        a[n++] = (struct exr_header_attr){ .name = "brdfd.seed", .kind = EXR_HDR_STRING, .s = s };
                }
        }
        if (rep) {
                a[n++] = (struct exr_header_attr){ .name = "brdfd.render_seconds", .kind = EXR_HDR_DOUBLE,
                                                   .d = rep->total_seconds };
                a[n++] = (struct exr_header_attr){ .name = "brdfd.rays", .kind = EXR_HDR_DOUBLE,
                                                   .d = (double)rep->rays_total };
                a[n++] = (struct exr_header_attr){ .name = "brdfd.nonfinite_samples", .kind = EXR_HDR_DOUBLE,
                                                   .d = (double)rep->nonfinite_samples };
                a[n++] = (struct exr_header_attr){ .name = "brdfd.plan", .kind = EXR_HDR_STRING, .s = rep->plan_text };
        }
        if (n > max)
                n = max;
        memcpy(out, a, n * sizeof(*out));
        return n;
}
