/*
 * bsdfcheck.h -- the C ABI of bsdfcheck's shared-library adapter (--adapter lib:path/to/libfoo.so).
 *
 * A renderer exposes its BSDF by compiling a small shared library that implements these functions.
 * bsdfcheck loads it with ctypes and calls the batched entry points on whole numpy arrays.
 *
 * Conventions (docs/adapters.md; docs/math.md section 1):
 *   - local shading frame: z = normal, x = the axis alpha_u acts along; directions point away
 *     from the surface; wi is the incident direction;
 *   - arrays are float64, C-contiguous, row-major: wi and wo are n x 3, u is n x 2 (n x 3 with
 *     bsdfcheck_sample_dimension, below), scalars n (f and weight n x C with bsdfcheck_channels);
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

/*
 * ---- Optional extensions (any subset; a library that exports none of them is unchanged) -----
 * bsdfcheck looks each symbol up with dlsym after bsdfcheck_init and calls it with that state
 * (docs/adapters.md, "C ABI: optional extensions"). Without them: 2 random numbers, one channel,
 * no delta components, one-sided reflection, radiance transport, iors from the material.
 */

/* Random numbers per sample, 2 or 3. With 3, u is n x 3: u[3i] is the lobe-selection number
 * (pbrt's uc, Mitsuba's sample1), u[3i+1], u[3i+2] the 2D sample (Mitsuba's sample2). */
int bsdfcheck_sample_dimension(const bsdfcheck_state *state);

/* Values per f and weight, C >= 1 (3 for RGB, more for spectral): bsdfcheck_eval writes f as
 * n x C and the sample calls write weight as n x C (row-major). pdf stays n. */
int bsdfcheck_channels(const bsdfcheck_state *state);

/* bsdfcheck_sample plus delta flags (n bytes, 1 where wo came from a delta/specular component;
 * then pdf is the discrete probability of that component and weight its throughput). When
 * exported it is called instead of bsdfcheck_sample, which may then be omitted. */
int bsdfcheck_sample_delta(bsdfcheck_state *state, int64_t n, const double *wi, const double *u,
                           double *wo, double *pdf, double *weight, uint8_t *delta);

/* The probability that the sampler picks a delta component at wi: wi (n x 3) -> prob (n). */
int bsdfcheck_delta_probability(bsdfcheck_state *state, int64_t n, const double *wi, double *prob);

/* Flags, non-zero for true: every sample is delta (conductor, dielectric); the BSDF transmits
 * (wo below the surface); it is two-sided (wi below the horizon is valid); eval is the adjoint
 * BSDF (importance transport). */
int bsdfcheck_delta_only(const bsdfcheck_state *state);
int bsdfcheck_transmits(const bsdfcheck_state *state);
int bsdfcheck_two_sided(const bsdfcheck_state *state);
int bsdfcheck_adjoint(const bsdfcheck_state *state);

/* Indices of refraction: return 0 and write ext_ior (the +z side) and int_ior (the -z side) to
 * declare them; non-zero leaves them to the material keys ext_ior / int_ior / eta. */
int bsdfcheck_ior(const bsdfcheck_state *state, double *ext_ior, double *int_ior);

#ifdef __cplusplus
}
#endif

#endif /* BSDFCHECK_H */
