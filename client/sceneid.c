/* Scene ids computed client side (PROTOCOL.md "Scene id"): SHA-256 with
 * GNU Nettle, as the daemon does, over the canonical little-endian form. */
#include <stdio.h>
#include <string.h>

#include <nettle/sha2.h>

#include "brdfclient.h"

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "the canonical scene form is little-endian: add byte swapping for this host"
#endif

static void put_u32(struct sha256_ctx *h, uint32_t v)
{
        sha256_update(h, sizeof(v), (const uint8_t *)&v);
}

int brdfc_mesh_has_origin(const struct brdfc_mesh *m)
{
        return m->origin[0] != 0 || m->origin[1] != 0 || m->origin[2] != 0;
}

void brdfc_scene_id(const struct brdfc_scene *s, char ret[65])
{
        static const char magic[] = "brdfd-scene-v1"; /* hashed with its NUL */
        uint8_t d[SHA256_DIGEST_SIZE];
        struct sha256_ctx h;

        sha256_init(&h);
        sha256_update(&h, sizeof(magic), (const uint8_t *)magic);
        put_u32(&h, s->n_meshes);
        put_u32(&h, s->n_spheres);
        for (uint32_t i = 0; i < s->n_meshes; i++) {
                const struct brdfc_mesh *m = &s->meshes[i];

                put_u32(&h, m->n_vertices);
                put_u32(&h, m->n_triangles);
                /* bit 0 has_normals, bit 1 has_colors (v1.2), bit 2 an origin follows (v1.3) */
                put_u32(&h, (uint32_t)(m->normals != NULL) | (uint32_t)(m->colors != NULL) << 1 |
                                    (uint32_t)brdfc_mesh_has_origin(m) << 2);
                put_u32(&h, m->material);
                if (brdfc_mesh_has_origin(m))
                        sha256_update(&h, 3 * sizeof(double), (const uint8_t *)m->origin);
                sha256_update(&h, 12 * (size_t)m->n_vertices, (const uint8_t *)m->positions);
                if (m->normals)
                        sha256_update(&h, 12 * (size_t)m->n_vertices, (const uint8_t *)m->normals);
                if (m->colors)
                        sha256_update(&h, 12 * (size_t)m->n_vertices, (const uint8_t *)m->colors);
                sha256_update(&h, 12 * (size_t)m->n_triangles, (const uint8_t *)m->indices);
        }
        for (uint32_t i = 0; i < s->n_spheres; i++) {
                const struct brdfc_sphere *sp = &s->spheres[i];

                sha256_update(&h, 3 * sizeof(double), (const uint8_t *)sp->center);
                sha256_update(&h, sizeof(double), (const uint8_t *)&sp->radius);
                put_u32(&h, sp->material);
        }
        sha256_digest(&h, sizeof(d), d);
        for (int i = 0; i < SHA256_DIGEST_SIZE; i++)
                snprintf(ret + 2 * i, 3, "%02x", d[i]);
}
