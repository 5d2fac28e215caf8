/*
 * bsdfcheck.h -- the C ABI of bsdfcheck's shared-library adapter (--adapter lib:path/to/libfoo.so).
 *
 * A renderer exposes its BSDF by compiling a small shared library that implements these functions.
 * bsdfcheck loads it with ctypes and calls the batched entry points on whole numpy arrays.
 *
 * Conventions (docs/adapters.md; docs/math.md section 1):
 *   - local shading frame: z = normal, x = the axis alpha_u acts along; directions point away
 *     from the surface; wi is the incident direction;
 *   - arrays are float64, C-contiguous, row-major: wi and wo are n x 3, u is n x 2, scalars n;
 *   - f (eval) never includes the cosine; weight = f * |cos theta_o| / pdf;
 *   - a failed sample (absorbed, below the horizon) has pdf = 0 or weight = 0.
 *
 * All functions returning int return 0 on success and non-zero on failure; after a failure
 * bsdfcheck_last_error(state) returns a message. Functions must be safe to call from one thread
 * at a time per state (bsdfcheck never calls one state from two threads).
 */
#ifndef BSDFCHECK_H
#define BSDFCHECK_H

#include <stddef.h>
#include <stdint.h>

#define BSDFCHECK_ABI_VERSION 1

#ifdef __cplusplus
extern "C" {
#endif

/* Opaque per-material state, created by bsdfcheck_init. */
typedef struct bsdfcheck_state bsdfcheck_state;

/* The ABI version the library implements: must return BSDFCHECK_ABI_VERSION. */
int bsdfcheck_abi_version(void);

/* A short human-readable name of the implementation (static storage), e.g. "example-ggx 1.0". */
const char *bsdfcheck_name(void);

/*
 * Create the state for one material. material_json is a UTF-8 JSON object, the material dict of
 * the adapter protocol, e.g. {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05, "sampling": "ndf"}.
 * On failure returns NULL and writes a NUL-terminated message (at most err_len bytes) to err.
 */
bsdfcheck_state *bsdfcheck_init(const char *material_json, char *err, size_t err_len);

/* Release a state from bsdfcheck_init (NULL is allowed). */
void bsdfcheck_release(bsdfcheck_state *state);

/* The message of the last failed call on this state (static or state-owned storage). */
const char *bsdfcheck_last_error(const bsdfcheck_state *state);

/* Sample n outgoing directions: wi (n x 3), u (n x 2) in [0,1) -> wo (n x 3), pdf (n), weight (n). */
int bsdfcheck_sample(bsdfcheck_state *state, int64_t n, const double *wi, const double *u,
                     double *wo, double *pdf, double *weight);

/* BSDF value f(wi, wo) without the cosine: wi, wo (n x 3) -> f (n). */
int bsdfcheck_eval(bsdfcheck_state *state, int64_t n, const double *wi, const double *wo, double *f);

/* Solid-angle density of bsdfcheck_sample at wo: wi, wo (n x 3) -> pdf (n). */
int bsdfcheck_pdf(bsdfcheck_state *state, int64_t n, const double *wi, const double *wo, double *pdf);

#ifdef __cplusplus
}
#endif

#endif /* BSDFCHECK_H */
