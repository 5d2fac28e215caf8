/*
 * ggx_bsdf.c -- an example anisotropic GGX conductor (F = 1) behind bsdfcheck.h.
 *
 * Shared by both example adapters: built as a shared library (--adapter lib:libggx_example.so)
 * and linked into the process-protocol program ggx_exec (--adapter exec:ggx_exec).
 *
 * Sampling follows docs/math.md section 2 (NDF sampling of p(h) = D(h) cos theta_h, phi
 * from the marginal in its robust vector form, theta from the conditional), masking Heitz 2014
 * (height-correlated G2 by default, "shadowing": "separable" for G1 G1).
 *
 * Compile with -DPLANTED_BUG to get a wrong pdf (alpha_u and alpha_v swapped in D), which
 * bsdfcheck's chi2 and diff checks must catch.
 */
#include "bsdfcheck.h"

#include <ctype.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

struct bsdfcheck_state {
    double ax, ay;
    int separable;
    char error[256];
};

int bsdfcheck_abi_version(void) { return BSDFCHECK_ABI_VERSION; }

const char *bsdfcheck_name(void) {
#ifdef PLANTED_BUG
    return "example-ggx 1.0 (PLANTED_BUG: pdf with swapped alphas)";
#else
    return "example-ggx 1.0";
#endif
}

/* --- a minimal lookup in a flat JSON object (enough for the material dict) ------------- */
static const char *json_value(const char *json, const char *key) {
    size_t klen = strlen(key);
    const char *p = json;
    while ((p = strchr(p, '"')) != NULL) {
        const char *q = p + 1;
        if (strncmp(q, key, klen) == 0 && q[klen] == '"') {
            q += klen + 1;
            while (isspace((unsigned char)*q)) q++;
            if (*q == ':') {
                q++;
                while (isspace((unsigned char)*q)) q++;
                return q;
            }
        }
        p = q;
        /* skip the rest of this string token */
        while (*p && *p != '"') { if (*p == '\\' && p[1]) p++; p++; }
        if (*p) p++;
    }
    return NULL;
}

static int json_number(const char *json, const char *key, double *out) {
    const char *v = json_value(json, key);
    char *end;
    if (!v) return 0;
    *out = strtod(v, &end);
    return end != v;
}

static int json_string_is(const char *json, const char *key, const char *expected, int missing_ok) {
    const char *v = json_value(json, key);
    size_t n = strlen(expected);
    if (!v) return missing_ok;
    return v[0] == '"' && strncmp(v + 1, expected, n) == 0 && v[1 + n] == '"';
}

bsdfcheck_state *bsdfcheck_init(const char *material_json, char *err, size_t err_len) {
    double ax = 0.0, ay = 0.0, a = 0.0, fresnel = 1.0;
    bsdfcheck_state *s;
    if (!json_string_is(material_json, "model", "ggx", 0)) {
        snprintf(err, err_len, "material parameter 'model' is invalid; allowed: ggx (this example implements GGX only)");
        return NULL;
    }
    if (json_number(material_json, "alpha", &a)) ax = ay = a;
    json_number(material_json, "alpha_u", &ax);
    json_number(material_json, "alpha_v", &ay);
    if (!(ax > 0.0 && isfinite(ax)) || !(ay > 0.0 && isfinite(ay))) {
        snprintf(err, err_len, "material parameter 'alpha_u'/'alpha_v' is invalid; allowed: finite and > 0");
        return NULL;
    }
    if (!json_string_is(material_json, "sampling", "ndf", 1)) {
        snprintf(err, err_len, "material parameter 'sampling' is invalid; allowed: ndf (this example has no VNDF)");
        return NULL;
    }
    if (json_number(material_json, "fresnel", &fresnel) && fresnel != 1.0) {
        snprintf(err, err_len, "material parameter 'fresnel' is invalid; allowed: 1 (this example is F = 1)");
        return NULL;
    }
    s = (bsdfcheck_state *)calloc(1, sizeof *s);
    if (!s) { snprintf(err, err_len, "out of memory"); return NULL; }
    s->ax = ax;
    s->ay = ay;
    s->separable = json_string_is(material_json, "shadowing", "separable", 0);
    return s;
}

void bsdfcheck_release(bsdfcheck_state *state) { free(state); }

const char *bsdfcheck_last_error(const bsdfcheck_state *state) { return state ? state->error : "no state"; }

/* --- GGX ------------------------------------------------------------------------------- */
static double ggx_D(double ax, double ay, const double *h) {
    /* D = 1 / (pi ax ay (hx^2/ax^2 + hy^2/ay^2 + hz^2)^2) for hz > 0 (docs/math.md 2) */
    double t;
    if (h[2] <= 0.0) return 0.0;
    t = (h[0] / ax) * (h[0] / ax) + (h[1] / ay) * (h[1] / ay) + h[2] * h[2];
    return 1.0 / (M_PI * ax * ay * t * t);
}

static double ggx_lambda(double ax, double ay, const double *w) {
    /* Lambda = (sqrt(1 + q) - 1) / 2, q = (ax^2 wx^2 + ay^2 wy^2) / wz^2 (Heitz 2014), with q = t^2 for
     * t = |(ax wx, ay wy)| / |wz|: a ratio of norms, so a grazing wz (down to 0, where wz^2 underflows) gives
     * a large t and Lambda -> t / 2 -> inf (G2 -> 0) instead of q / (sqrt(1 + q) + 1) = inf / inf = NaN. */
    double t = hypot(ax * w[0], ay * w[1]) / fabs(w[2]);
    if (t > 1e150) return 0.5 * t; /* sqrt(1 + t^2) = t to double precision; t^2 would overflow */
    return t * t / (2.0 * (sqrt(1.0 + t * t) + 1.0));
}

static double dot3(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

static int half_vector(const double *wi, const double *wo, double *h) {
    double n;
    h[0] = wi[0] + wo[0]; h[1] = wi[1] + wo[1]; h[2] = wi[2] + wo[2];
    n = sqrt(dot3(h, h));
    if (!(n > 0.0)) return 0;
    h[0] /= n; h[1] /= n; h[2] /= n;
    return 1;
}

static double pdf_from_h(const bsdfcheck_state *s, const double *wi, const double *h) {
    /* p(wo) = D(h) h_z / (4 |wi.h|) (docs/math.md 2) */
    double cos_ih = dot3(wi, h);
#ifdef PLANTED_BUG
    double d = ggx_D(s->ay, s->ax, h); /* the planted bug: alphas swapped */
#else
    double d = ggx_D(s->ax, s->ay, h);
#endif
    if (cos_ih <= 0.0) return 0.0;
    return d * h[2] / (4.0 * cos_ih);
}

static double ggx_g2(const bsdfcheck_state *s, const double *wi, const double *wo) {
    /* G2 height-correlated 1 / (1 + Lambda_i + Lambda_o), or separable G1 G1 (Heitz 2014) */
    double li = ggx_lambda(s->ax, s->ay, wi), lo = ggx_lambda(s->ax, s->ay, wo);
    return s->separable ? 1.0 / ((1.0 + li) * (1.0 + lo)) : 1.0 / (1.0 + li + lo);
}

static double eval_from_h(const bsdfcheck_state *s, const double *wi, const double *wo, const double *h) {
    /* f = D G2 / (4 cos_i cos_o) (Walter et al. 2007, eq. 20), divided by one cosine at a time: at grazing
     * wi and wo both (cos down to subnormals) their product underflows to 0 while f is finite */
    double g;
    if (wi[2] <= 0.0 || wo[2] <= 0.0 || dot3(wi, h) <= 0.0 || dot3(wo, h) <= 0.0) return 0.0;
    g = ggx_g2(s, wi, wo);
    if (g == 0.0) return 0.0; /* fully masked */
    return ggx_D(s->ax, s->ay, h) * g / (4.0 * wi[2]) / wo[2];
}

int bsdfcheck_sample(bsdfcheck_state *s, int64_t n, const double *wi, const double *u,
                     double *wo, double *pdf, double *weight) {
    int64_t i;
    if (!s || n < 0) return 1;
    for (i = 0; i < n; i++) {
        const double *w = wi + 3 * i;
        double *o = wo + 3 * i;
        double psi = 2.0 * M_PI * u[2 * i], u2 = u[2 * i + 1];
        double cx = s->ax * cos(psi), cy = s->ay * sin(psi), r = sqrt(cx * cx + cy * cy);
        double cos_phi = cx / r, sin_phi = cy / r;                       /* robust phi (docs/math.md 2) */
        double inv_a = 1.0 / ((cos_phi / s->ax) * (cos_phi / s->ax) + (sin_phi / s->ay) * (sin_phi / s->ay));
        double tan2 = u2 / (1.0 - u2) * inv_a;                           /* tan^2 theta = u2/(1-u2)/A(phi) */
        double cos_t = 1.0 / sqrt(1.0 + tan2);
        double sin_t = isfinite(tan2) ? sqrt(tan2) * cos_t : 1.0;       /* sin from tan (docs/math.md 7) */
        double h[3] = {sin_t * cos_phi, sin_t * sin_phi, cos_t};
        double c = dot3(w, h), p;
        o[0] = 2.0 * c * h[0] - w[0];
        o[1] = 2.0 * c * h[1] - w[1];
        o[2] = 2.0 * c * h[2] - w[2];
        p = pdf_from_h(s, w, h);
        /* failed: below the surface, or a density beyond double's range (wi.h down to subnormals) */
        if (w[2] <= 0.0 || o[2] <= 0.0 || c <= 0.0 || !(p > 0.0) || !isfinite(p) || !isfinite(o[0] + o[1] + o[2])) {
            o[0] = -w[0]; o[1] = -w[1]; o[2] = w[2];                     /* failed: a unit direction */
            pdf[i] = 0.0;
            weight[i] = 0.0;
            continue;
        }
        pdf[i] = p;
        /* f cos_o / p = G2 (wi.h) / (cos_i cos_h) (Walter et al. 2007, eq. 41): no D and no cos_o, so it
         * stays finite where f alone would overflow at grazing wi */
        weight[i] = dot3(o, h) > 0.0 ? ggx_g2(s, w, o) * (c / w[2]) / h[2] : 0.0;
    }
    return 0;
}

int bsdfcheck_eval(bsdfcheck_state *s, int64_t n, const double *wi, const double *wo, double *f) {
    int64_t i;
    if (!s || n < 0) return 1;
    for (i = 0; i < n; i++) {
        double h[3];
        f[i] = half_vector(wi + 3 * i, wo + 3 * i, h) ? eval_from_h(s, wi + 3 * i, wo + 3 * i, h) : 0.0;
    }
    return 0;
}

int bsdfcheck_pdf(bsdfcheck_state *s, int64_t n, const double *wi, const double *wo, double *pdf) {
    int64_t i;
    if (!s || n < 0) return 1;
    for (i = 0; i < n; i++) {
        const double *w = wi + 3 * i, *o = wo + 3 * i;
        double h[3];
        pdf[i] = (w[2] > 0.0 && o[2] > 0.0 && half_vector(w, o, h)) ? pdf_from_h(s, w, h) : 0.0;
    }
    return 0;
}
