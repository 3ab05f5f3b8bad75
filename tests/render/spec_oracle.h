/* The paper's specular factors written out independently of daemon/core
 * (double, exact pow): the oracle the closed-form render tests compare
 * against (test_closed_form.c, test_opacity.c, test_colors.c). */
#ifndef BRDFD_TESTS_SPEC_ORACLE_H
#define BRDFD_TESTS_SPEC_ORACLE_H

#include <math.h>

#include "brdf.h"

static inline double dot(const double a[3], const double b[3])
{
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static inline void normalize(double v[3])
{
        double l = sqrt(dot(v, v));

        for (int k = 0; k < 3; k++)
                v[k] /= l;
}

/* The specular fcos factor of each model (exact cos^n, analytic
 * coefficients, the paper's Table 1). */
static inline double spec_fcos(enum brdf_model model, double n, const double N[3], const double V[3], const double L[3])
{
        double nl = dot(N, L), nv = dot(N, V), R[3], H[3], rv, nh, vh, coef, D;

        if (nl <= 0 || nv <= 0)
                return 0;
        for (int k = 0; k < 3; k++) {
                R[k] = 2 * nl * N[k] - L[k];
                H[k] = L[k] + V[k];
        }
        normalize(H);
        rv = dot(R, V);
        nh = dot(N, H);
        vh = dot(V, H);
        switch (model) {
        case BRDF_PHONG:
                return rv > 0 ? (n + 1) / (2 * M_PI) * pow(rv, n) : 0;
        case BRDF_PHONG_MODIFIED:
                return rv > 0 ? (n + 2) / (2 * M_PI) * pow(rv, n) * nl : 0;
        case BRDF_BLINN:
                coef = (n + 2) / (4 * M_PI * (2 - pow(2, -n / 2)));
                return nh > 0 ? coef * pow(nh, n) : 0;
        case BRDF_BLINN_MODIFIED:
                coef = (n + 2) * (n + 4) / (8 * M_PI * (pow(2, -n / 2) + n));
                return nh > 0 ? coef * pow(nh, n) * nl : 0;
        case BRDF_BLINN_NDF:
                D = (n + 1) / (2 * M_PI) * pow(nh, n);
                return nh > 0 && vh > 0 ? D / (4 * vh) : 0;
        case BRDF_BLINN_HEIGHTFIELD:
                D = (n + 2) / (2 * M_PI) * pow(nh, n);
                return nh > 0 ? D / 4 * nl : 0;
        default:
                return NAN;
        }
}

#endif
