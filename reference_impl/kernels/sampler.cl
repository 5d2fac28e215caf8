/*
 * bsdfcheck OpenCL fast path: sampling of the reference rough conductors (GGX, Beckmann,
 * anisotropic Blinn; NDF and VNDF) and in-kernel histogramming of the sampled directions.
 *
 * The formulas mirror the numpy oracle (reference_impl/distributions.py, bsdf.py) line by line,
 * except where a comment gives an algebraically equal form with fewer divisions (NDF theta and
 * phi normalization) or a different root finder (Beckmann visible slope: fixed Newton steps on the slope instead of
 * scipy's bracketing); each cites its source (docs/math.md section or paper).
 *
 * One body, two lane types: the per-sample formulas (random numbers, D, Lambda, sample_h, the
 * reflection and the binning) are written once, in sampler_lanes.cl, for a lane type T, and
 * included twice below ("instantiations"): T = REAL for the scalar kernels and T = RV (VW
 * samples in an OpenCL vector type) for the histogram fast path bin_kernel_vec.  The host
 * (opencl_backend._kernel_source) inlines the #include lines before compiling.
 *
 * Compile-time defines:
 *   REAL            float or double
 *   USE_DOUBLE      1 when REAL is double (enables cl_khr_fp64)
 *   MODEL_GGX | MODEL_BECKMANN | MODEL_BLINN
 *   SAMPLING_VNDF   visible normals (GGX and Beckmann only), else NDF
 *   VW              samples per work-item of bin_kernel_vec (vector fast path)
 *   VECTOR_KERNELS  0: leave out the *_vec kernels (a device that is not a CPU never launches them, and they
 *                   are ~90 % of the program a GPU's driver would compile: opencl_backend.program_options);
 *                   default 1
 * Per docs/math.md section 8 the per-sample and per-row formulas avoid library transcendentals:
 * sin/cos of psi = 2 pi u1 and the phi bin (atan2) are polynomials with exact quadrant
 * reduction, and exp/expm1/log/log1p/erfc are inline (exp_i, log_i, erfc_i, ... in sampler_lanes.cl), in
 * the sampling paths, D, Lambda, the pdf and the BRDF, and the Beckmann VNDF slope solve; each formula is
 * written once there, and every kernel (histogram, protocol rows, pdf_region_kernel, slope_kernel) calls it.
 * The histogram kernels take the Beckmann VNDF x-slope from a table the host builds for their fixed wi
 * (ST, beckmann_slope_x_tab): a polynomial per interval of u, no transcendental; sample_kernel with a wi
 * per row keeps the Newton solve (beckmann_slope_x).
 */
#if USE_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif

#define R(x) ((REAL)(x))
#ifndef VECTOR_KERNELS
#define VECTOR_KERNELS 1
#endif
/* pocl 3.0 calls its sqrt and fabs builtins out of line, which stops the vectorization of the work-item
 * loop; the clang builtins are the llvm.sqrt/fabs intrinsics (correctly rounded, as OpenCL's sqrt for
 * double and IEEE float), which vectorizes to vsqrtpd/vsqrtps. */
#if USE_DOUBLE
#define SQRTR(x) __builtin_sqrt(x)
#define FABSR(x) __builtin_fabs(x)
#else
#define SQRTR(x) __builtin_sqrtf(x)
#define FABSR(x) __builtin_fabsf(x)
#endif
/* Every helper is inlined: a call inside the work-item loop also stops its vectorization. */
#define INLINE inline __attribute__((always_inline))
/* The lane functions (sampler_lanes.cl) exist for REAL and RV: overloaded. */
#define OVL __attribute__((overloadable))
/* pocl calls isfinite/floor/fmax/fmin/clamp as scalar library functions (docs/math.md 8); these
 * arithmetic forms vectorize.  FIN(x): x - x is 0 for finite x and NaN for inf/NaN. */
#define FIN(x) ((x) - (x) == R(0.0))
#define MAXR(a, b) ((a) > (b) ? (a) : (b))
#define MINR(a, b) ((a) < (b) ? (a) : (b))
#define CLAMPR(x, lo, hi) ((x) < (lo) ? (lo) : ((x) > (hi) ? (hi) : (x)))
#define PI_R R(3.14159265358979323846)
#define TWO_PI_R R(6.28318530717958647693)
#define HALF_PI_R R(1.57079632679489661923)
#define QUARTER_PI_R R(0.78539816339744830962)
#define SQRT_PI_R R(1.77245385090551602730)
#define TWO_OVER_SQRT_PI_R R(1.12837916709551257390)
#define TAN_PI_8_R R(0.41421356237309504880)

/* The Beckmann VNDF x-slope table (beckmann_slope_x_tab; host: reference_impl/slope_table.py LAYOUT, which
 * passes SLOPE_E, SLOPE_M and SLOPE_K as build options): SLOPE_J rows per side; SLOPE_MANT and SLOPE_BIAS are
 * REAL's mantissa bits and exponent bias. */
#ifndef SLOPE_E
#define SLOPE_E 1
#define SLOPE_M 0
#define SLOPE_K 1
#endif
#define SLOPE_J ((SLOPE_E - 1) << SLOPE_M)
#if USE_DOUBLE
#define SLOPE_MANT 52
#define SLOPE_BIAS 1023
#else
#define SLOPE_MANT 23
#define SLOPE_BIAS 127
#endif

#if USE_DOUBLE
#define EPS_R R(2.220446049250313e-16)
#define SLOPE_NEWTON 6
#define SLOPE_XMAX R(6.0)
#define SLOPE_XMIN R(-6.2)
#else
#define EPS_R R(1.1920929e-7)
#define SLOPE_NEWTON 4
#define SLOPE_XMAX R(4.0)
#define SLOPE_XMIN R(-4.3)
#endif

/* ---------------------------------------------------------------- polynomial coefficients -- */
/* sin(x) = x + x z S(z), cos(x) = 1 - z/2 + z^2 C(z), z = x^2, for x in [0, pi/4].  Double:
 * fdlibm __kernel_sin/__kernel_cos minimax coefficients (error < 2^-58).  Float: Cephes
 * sinf/cosf minimax coefficients.  Macros (used by sampler_lanes.cl); one expression gives the same fused multiply-adds as the Horner statements did. */
#if USE_DOUBLE
#define SIN_S(z) (R(-1.66666666666666324348e-01) + (z) * (R(8.33333333332248946124e-03) + (z) * \
    (R(-1.98412698298579493134e-04) + (z) * (R(2.75573137070700676789e-06) + (z) * \
    (R(-2.50507602534068634195e-08) + (z) * R(1.58969099521155010221e-10))))))
#define COS_C(z) (R(4.16666666666666019037e-02) + (z) * (R(-1.38888888888741095749e-03) + (z) * \
    (R(2.48015872894767294178e-05) + (z) * (R(-2.75573143513906633035e-07) + (z) * \
    (R(2.08757232129817482790e-09) + (z) * R(-1.13596475577881948265e-11))))))
#else
#define SIN_S(z) (R(-1.6666654611e-1) + (z) * (R(8.3321608736e-3) + (z) * R(-1.9515295891e-4)))
#define COS_C(z) (R(4.166664568298827e-2) + (z) * (R(-1.388731625493765e-3) + (z) * R(2.443315711809948e-5)))
#endif

/* atan(t) = t + t s P(s), s = t^2, for t in [0, tan(pi/8)].  Double: Chebyshev fit of
 * (atan(t) - t) / t^3 in t^2, degree 9 (max error 1.7e-16, fitted with numpy).  Float: Cephes
 * atanf minimax coefficients. */
#if USE_DOUBLE
#define ATAN_P(s) (R(-0.3333333333332873) + (s) * (R(0.1999999999857774) + (s) * \
    (R(-0.14285714142100672) + (s) * (R(0.11111104154661212) + (s) * (R(-0.090907189083109) + (s) * \
    (R(0.0768912083192409) + (s) * (R(-0.06632576470814734) + (s) * (R(0.05646724870242414) + (s) * \
    (R(-0.04224692470595856) + (s) * R(0.01959881113196199))))))))))
#else
#define ATAN_P(s) (R(-3.33329491539e-1) + (s) * (R(1.99777106478e-1) + (s) * \
    (R(-1.38776856032e-1) + (s) * R(8.05374449538e-2))))
#endif

/* ---------------------------------------------------------------- erf inverse --------------- */
/* Giles' polynomials in w - 2.5 (w < 5) and sqrt(w) - 3, Horner form p = c + p w. */
#define ERFINV_CENTRAL(v) (R(1.50140941) + (R(0.246640727) + (R(-0.00417768164) + (R(-0.00125372503) + \
    (R(0.00021858087) + (R(-4.39150654e-06) + (R(-3.5233877e-06) + (R(3.43273939e-07) + \
    R(2.81022636e-08) * (v)) * (v)) * (v)) * (v)) * (v)) * (v)) * (v)) * (v))
#define ERFINV_TAIL(v) (R(2.83297682) + (R(1.00167406) + (R(0.00943887047) + (R(-0.0076224613) + \
    (R(0.00573950773) + (R(-0.00367342844) + (R(0.00134934322) + (R(0.000100950558) + \
    R(-0.000200214257) * (v)) * (v)) * (v)) * (v)) * (v)) * (v)) * (v)) * (v))

/* Stream increment of the splitmix64 generator (sampler_lanes.cl, splitmix64). */
#define GAMMA 0x9E3779B97F4A7C15UL

/* ---------------------------------------------------------------- lane types ---------------- */
/* pocl's implicit vectorization of the work-item loop fails for scalar per-sample code: its
 * pre-work-group optimizations SLP-pack pairs of scalar operations of one work-item into 2-wide
 * vectors, which the loop vectorizer then rejects ("instruction return type cannot be
 * vectorized").  So the histogram kernel computes VW samples per work-item in explicit vector
 * types (selects from vector comparisons, -1 / 0 masks).
 *
 * VW (compile-time define, chosen by the host): 8 or 16 lanes of double, 16 of float.  Two
 * registers per value (double16) give two independent dependency chains to overlap.
 * pocl's vector sqrt and fabs are out-of-line calls (each call spills the live vector
 * registers): with AVX-512 the sqrt intrinsic is used (both are correctly rounded), and |x|
 * clears the sign bit. */
#if USE_DOUBLE && VW == 8
#define RV double8
#define IV long8      /* select masks need integers of REAL's width */
#define UV ulong8
#define BV uint8
#define CONVERT_RV convert_double8
#define CONVERT_IV convert_long8
#define CONVERT_BV convert_uint8
#define FABSV(x) as_double8(as_ulong8(x) & (ulong8)0x7FFFFFFFFFFFFFFFUL)
#define AS_IV(x) as_long8(x)
#define AS_RV(x) as_double8(x)
#define LANES (UV)(0, 1, 2, 3, 4, 5, 6, 7)
#if defined(__AVX512F__)
#define SQRTV(x) __builtin_ia32_sqrtpd512((x), 4)  /* _mm512_sqrt_pd, current rounding mode */
#endif
#elif USE_DOUBLE && VW == 16
#define RV double16
#define IV long16
#define UV ulong16
#define BV uint16
#define CONVERT_RV convert_double16
#define CONVERT_IV convert_long16
#define CONVERT_BV convert_uint16
#define FABSV(x) as_double16(as_ulong16(x) & (ulong16)0x7FFFFFFFFFFFFFFFUL)
#define AS_IV(x) as_long16(x)
#define AS_RV(x) as_double16(x)
#define LANES (UV)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15)
#if defined(__AVX512F__)
#define SQRTV(x) ((double16)(__builtin_ia32_sqrtpd512((x).lo, 4), __builtin_ia32_sqrtpd512((x).hi, 4)))
#endif
#elif !USE_DOUBLE && VW == 16
#define RV float16
#define IV int16
#define UV ulong16
#define BV uint16
#define CONVERT_RV convert_float16
#define CONVERT_IV convert_int16
#define CONVERT_BV convert_uint16
#define FABSV(x) as_float16(as_uint16(x) & (uint16)0x7FFFFFFFu)
#define AS_IV(x) as_int16(x)
#define AS_RV(x) as_float16(x)
#define LANES (UV)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15)
#if defined(__AVX512F__)
#define SQRTV(x) __builtin_ia32_sqrtps512((x), 4)  /* _mm512_sqrt_ps */
#endif
#else
#error "VW must be 8 or 16 for double, 16 for float"
#endif
#ifndef SQRTV
#define SQRTV(x) sqrt(x)
#endif


/* ---------------------------------------------------------------- instantiations ------------ */
/* One sample per lane type REAL (scalar kernels) ... */
#define T REAL
#define TI int
#define TU ulong
#define CVT_T(x) ((REAL)(x))
#define CVT_TI(x) ((int)(x))
#define CVT_TB(x) ((uint)(x))
#define SQRT_T(x) SQRTR(x)
#define FABS_T(x) FABSR(x)
#define ANY_T(m) (m)
#define TRUE_T 1
#if USE_DOUBLE
#define TW long
#define CVT_TW(x) ((long)(x))
#define AS_TW(x) as_long(x)
#define AS_T(x) as_double(x)
#else
#define TW int
#define CVT_TW(x) ((int)(x))
#define AS_TW(x) as_int(x)
#define AS_T(x) as_float(x)
#endif
#define GATHER_T(p, i) ((p)[i])
#include "sampler_lanes.cl"
#undef T
#undef TI
#undef TU
#undef CVT_T
#undef CVT_TI
#undef CVT_TB
#undef SQRT_T
#undef FABS_T
#undef ANY_T
#undef TRUE_T
#undef TW
#undef CVT_TW
#undef AS_TW
#undef AS_T
#undef GATHER_T

/* ... and VW samples per lane type RV (bin_kernel_vec).
 * gather_rv(p, i): the vector (p[i.s0], p[i.s1], ...), the table reads of beckmann_slope_x_tab.  With AVX-512
 * one vgatherdps/vgatherqpd instruction (the clang builtins of _mm512_i32gather_ps/_mm512_i64gather_pd); the
 * builtin takes a plain pointer, so p goes through an integer: pocl's CPU device has one flat address space
 * (__AVX512F__ is defined only when compiling for such a CPU).  Measured (float32 Beckmann VNDF, load ~4):
 * the vector literal of VW scalar loads 7e7 samples/s, the gather instruction 1.5e8, a loop over the lanes
 * (r[l] = p[i[l]], which goes through memory) 2.2e7.  Elsewhere (GPUs): the vector literal. */
#if VW == 8
#define GATHER_LIT(p, i) ((RV)((p)[(i).s0], (p)[(i).s1], (p)[(i).s2], (p)[(i).s3], (p)[(i).s4], (p)[(i).s5], \
    (p)[(i).s6], (p)[(i).s7]))
#else
#define GATHER_LIT(p, i) ((RV)((p)[(i).s0], (p)[(i).s1], (p)[(i).s2], (p)[(i).s3], (p)[(i).s4], (p)[(i).s5], \
    (p)[(i).s6], (p)[(i).s7], (p)[(i).s8], (p)[(i).s9], (p)[(i).sa], (p)[(i).sb], (p)[(i).sc], (p)[(i).sd], \
    (p)[(i).se], (p)[(i).sf]))
#endif
INLINE RV gather_rv(__global const REAL *p, IV i)
{
#if defined(__AVX512F__) && !USE_DOUBLE
    return __builtin_ia32_gathersiv16sf((RV)(0.0f), (const void *)(ulong)p, i, (ushort)0xFFFF, 4);
#elif defined(__AVX512F__) && VW == 8
    return __builtin_ia32_gatherdiv8df((RV)(0.0), (const void *)(ulong)p, i, (uchar)0xFF, 8);
#elif defined(__AVX512F__)
    return (RV)(__builtin_ia32_gatherdiv8df((double8)(0.0), (const void *)(ulong)p, i.lo, (uchar)0xFF, 8),
                __builtin_ia32_gatherdiv8df((double8)(0.0), (const void *)(ulong)p, i.hi, (uchar)0xFF, 8));
#else
    return GATHER_LIT(p, i);
#endif
}
#define T RV
#define TI IV
#define TU UV
#define CVT_T(x) CONVERT_RV(x)
#define CVT_TI(x) CONVERT_IV(x)
#define CVT_TB(x) CONVERT_BV(x)
#define SQRT_T(x) SQRTV(x)
#define FABS_T(x) FABSV(x)
#define ANY_T(m) any(m)
#define TRUE_T ((IV)(-1))
#define TW IV
#define CVT_TW(x) CONVERT_IV(x)
#define AS_TW(x) AS_IV(x)
#define AS_T(x) AS_RV(x)
#define GATHER_T(p, i) gather_rv((p), (i))
#include "sampler_lanes.cl"
#undef T
#undef TI
#undef TU
#undef CVT_T
#undef CVT_TI
#undef CVT_TB
#undef SQRT_T
#undef FABS_T
#undef ANY_T
#undef TRUE_T
#undef TW
#undef CVT_TW
#undef AS_TW
#undef AS_T
#undef GATHER_T

/* ---------------------------------------------------------------- kernels ------------------- */
/* P layout: [0] ax (ex), [1] ay (ey), [2], [3] phi scales, [4], [5] masking roughness, [6] F.
 * ST (bin kernels, slope_kernel): the Beckmann VNDF slope table of the kernel's wi (host:
 * reference_impl/slope_table.py; beckmann_slope_x_tab); unused by the other models. */

/* ---------------------------------------------------------------- per-row protocol calls ---- */
/* OpenCLSampler.sample / .pdf / .eval (the reference adapter's protocol calls): rows i of wi (3 i ..;
 * wi_stride 0: every row takes wi[0 .. 2]), wo, u (2 i ..) -> out[i] by the row functions of
 * sampler_lanes.cl.  The *_vec kernels take VW rows per work-item (work-item i: rows VW i .. VW i + VW - 1,
 * loaded as vectors and transposed into one vector per component), the scalar kernels one row per
 * work-item from row `first` on: the host gives them the n % VW rows that do not fill a vector. */
#if VW == 16
#define VLOAD_RV vload16
#define VSTORE_RV vstore16
/* rows 16 i .. 16 i + 15 of a (n, 3) array: three vector loads, one shuffle per component */
INLINE void load3_rv(__global const REAL *p, uint i, RV *x, RV *y, RV *z)
{
    __global const REAL *q = p + 48 * (size_t)i;
    RV a = vload16(0, q), b = vload16(1, q), c = vload16(2, q);
    *x = (RV)(a.s0, a.s3, a.s6, a.s9, a.sc, a.sf, b.s2, b.s5, b.s8, b.sb, b.se, c.s1, c.s4, c.s7, c.sa, c.sd);
    *y = (RV)(a.s1, a.s4, a.s7, a.sa, a.sd, b.s0, b.s3, b.s6, b.s9, b.sc, b.sf, c.s2, c.s5, c.s8, c.sb, c.se);
    *z = (RV)(a.s2, a.s5, a.s8, a.sb, a.se, b.s1, b.s4, b.s7, b.sa, b.sd, c.s0, c.s3, c.s6, c.s9, c.sc, c.sf);
}
INLINE void store3_rv(__global REAL *p, uint i, RV x, RV y, RV z)
{
    __global REAL *q = p + 48 * (size_t)i;
    vstore16((RV)(x.s0, y.s0, z.s0, x.s1, y.s1, z.s1, x.s2, y.s2, z.s2, x.s3, y.s3, z.s3, x.s4, y.s4, z.s4, x.s5), 0, q);
    vstore16((RV)(y.s5, z.s5, x.s6, y.s6, z.s6, x.s7, y.s7, z.s7, x.s8, y.s8, z.s8, x.s9, y.s9, z.s9, x.sa, y.sa), 1, q);
    vstore16((RV)(z.sa, x.sb, y.sb, z.sb, x.sc, y.sc, z.sc, x.sd, y.sd, z.sd, x.se, y.se, z.se, x.sf, y.sf, z.sf), 2, q);
}
INLINE void load2_rv(__global const REAL *p, uint i, RV *x, RV *y)
{
    __global const REAL *q = p + 32 * (size_t)i;
    RV a = vload16(0, q), b = vload16(1, q);
    *x = (RV)(a.even, b.even);
    *y = (RV)(a.odd, b.odd);
}
#else
#define VLOAD_RV vload8
#define VSTORE_RV vstore8
/* VW = 8: lane by lane (slower, correct) */
INLINE void load3_rv(__global const REAL *p, uint i, RV *x, RV *y, RV *z)
{
    __global const REAL *q = p + 3 * VW * (size_t)i;
    for (int l = 0; l < VW; ++l) { (*x)[l] = q[3 * l]; (*y)[l] = q[3 * l + 1]; (*z)[l] = q[3 * l + 2]; }
}
INLINE void store3_rv(__global REAL *p, uint i, RV x, RV y, RV z)
{
    __global REAL *q = p + 3 * VW * (size_t)i;
    for (int l = 0; l < VW; ++l) { q[3 * l] = x[l]; q[3 * l + 1] = y[l]; q[3 * l + 2] = z[l]; }
}
INLINE void load2_rv(__global const REAL *p, uint i, RV *x, RV *y)
{
    __global const REAL *q = p + 2 * VW * (size_t)i;
    for (int l = 0; l < VW; ++l) { (*x)[l] = q[2 * l]; (*y)[l] = q[2 * l + 1]; }
}
#endif

/* (1 + Lambda(wi)) wi_z for the VNDF pdf (1 elsewhere) */
#if SAMPLING_VNDF
#define DENOM_OF(x, y, z) one_plus_lambda_cos((x), (y), (z), P[4], P[5])
#else
#define DENOM_OF(x, y, z) R(1.0)
#endif

/* wi of work-item i's VW rows (wi_stride 3) or the one wi of every row (wi_stride 0) and what depends on wi
 * alone, Lambda(wi) and the VNDF denominator: with one wi computed once per work-item, in the scalar
 * instantiation, and broadcast.  (What a kernel leaves unused the compiler removes.) */
INLINE void wi_rv(__global const REAL *wi, uint wi_stride, uint i, __constant REAL *P, RV *wx, RV *wy, RV *wz,
                  RV *lam, RV *den)
{
    if (wi_stride) {
        load3_rv(wi, i, wx, wy, wz);
        *lam = lambda_of(*wx, *wy, *wz, P[4], P[5]);
        *den = DENOM_OF(*wx, *wy, *wz);
    } else {
        REAL w0 = wi[0], w1 = wi[1], w2 = wi[2];
        *wx = (RV)(w0); *wy = (RV)(w1); *wz = (RV)(w2);
        *lam = (RV)(lambda_of(w0, w1, w2, P[4], P[5]));
        *den = (RV)(DENOM_OF(w0, w1, w2));
    }
}

/* pdf (eval = 0) or f (eval = 1; a literal at each call) of work-item i's VW rows, and of row j (the tail). */
INLINE void wo_rows_vec(__global const REAL *wi, uint wi_stride, __global const REAL *wo, __constant REAL *P,
                        __global REAL *out, uint i, const int eval)
{
    RV wx, wy, wz, lam, den, ox, oy, oz;
    wi_rv(wi, wi_stride, i, P, &wx, &wy, &wz, &lam, &den);
    load3_rv(wo, i, &ox, &oy, &oz);
    VSTORE_RV(eval ? eval_wo(wx, wy, wz, ox, oy, oz, P, lam) : pdf_wo(wx, wy, wz, ox, oy, oz, P, den), i, out);
}

INLINE void wo_row(__global const REAL *wi, uint wi_stride, __global const REAL *wo, __constant REAL *P,
                   __global REAL *out, uint j, const int eval)
{
    size_t k = (size_t)wi_stride * j;
    REAL wx = wi[k], wy = wi[k + 1], wz = wi[k + 2], ox = wo[3 * j], oy = wo[3 * j + 1], oz = wo[3 * j + 2];
    out[j] = eval ? eval_wo(wx, wy, wz, ox, oy, oz, P, lambda_of(wx, wy, wz, P[4], P[5]))
                  : pdf_wo(wx, wy, wz, ox, oy, oz, P, DENOM_OF(wx, wy, wz));
}

/* The kernels pdf_kernel_vec, eval_kernel_vec (work-item i: VW rows) and pdf_kernel, eval_kernel (one row per
 * work-item from `first` on), the same four lines each but for the name and the eval literal. */
#define WO_KERNELS_VEC(name, eval) \
__kernel void name##_kernel_vec(__global const REAL *wi, const uint wi_stride, __global const REAL *wo, \
                                __constant REAL *P, __global REAL *out, const uint nv) \
{ \
    uint i = get_global_id(0); \
    if (i < nv) wo_rows_vec(wi, wi_stride, wo, P, out, i, (eval)); \
}
#define WO_KERNELS(name, eval) \
__kernel void name##_kernel(__global const REAL *wi, const uint wi_stride, __global const REAL *wo, \
                            __constant REAL *P, __global REAL *out, const uint n, const uint first) \
{ \
    uint j = first + get_global_id(0); \
    if (j < n) wo_row(wi, wi_stride, wo, P, out, j, (eval)); \
}
#if VECTOR_KERNELS
WO_KERNELS_VEC(pdf, 0)
WO_KERNELS_VEC(eval, 1)
#endif
WO_KERNELS(pdf, 0)
WO_KERNELS(eval, 1)

/* sample: wi per row (wi_stride 3) or one wi (wi_stride 0), the normal by protocol_h (sampler_lanes.cl), then
 * sample_row. */
#if VECTOR_KERNELS
__kernel void sample_kernel_vec(__global const REAL *wi, const uint wi_stride, __global const REAL *u,
                                __constant REAL *P, __global REAL *wo, __global REAL *pdf, __global REAL *weight,
                                const uint nv, __global const REAL *ST)
{
    uint i = get_global_id(0);
    if (i >= nv) return;
    RV u1, u2, wx, wy, wz, lam, den, hx, hy, hz;
    load2_rv(u, i, &u1, &u2);
    wi_rv(wi, wi_stride, i, P, &wx, &wy, &wz, &lam, &den);
    protocol_h(wi, wi_stride, wx, wy, wz, u1, u2, P, ST, &hx, &hy, &hz);
    RV ox, oy, oz, p, w;
    sample_row(wx, wy, wz, hx, hy, hz, P, lam, den, &ox, &oy, &oz, &p, &w);
    store3_rv(wo, i, ox, oy, oz);
    VSTORE_RV(p, i, pdf);
    VSTORE_RV(w, i, weight);
}
#endif

__kernel void sample_kernel(__global const REAL *wi, const uint wi_stride, __global const REAL *u,
                            __constant REAL *P, __global REAL *wo, __global REAL *pdf, __global REAL *weight,
                            const uint n, __global const REAL *ST, const uint first)
{
    uint j = first + get_global_id(0);
    if (j >= n) return;
    size_t k = (size_t)wi_stride * j;
    REAL wx = wi[k], wy = wi[k + 1], wz = wi[k + 2];
    REAL hx, hy, hz, ox, oy, oz, p, w;
    protocol_h(wi, wi_stride, wx, wy, wz, u[2 * j], u[2 * j + 1], P, ST, &hx, &hy, &hz);
    sample_row(wx, wy, wz, hx, hy, hz, P, lambda_of(wx, wy, wz, P[4], P[5]), DENOM_OF(wx, wy, wz),
               &ox, &oy, &oz, &p, &w);
    wo[3 * j] = ox; wo[3 * j + 1] = oy; wo[3 * j + 2] = oz;
    pdf[j] = p;
    weight[j] = w;
}

#if MODEL_BECKMANN && SAMPLING_VNDF
/* The visible standard-Beckmann slopes of sample_h for one stretched (cos_i, sin_i) and u (N, 2):
 * slope[2 i] = the x-slope of u[2 i] (use_table: beckmann_slope_x_tab from ST, the table of this (cos_i,
 * sin_i), as the histogram kernels; else beckmann_slope_x, as sample_kernel), slope[2 i + 1] =
 * erfinv(2 u[2 i + 1] - 1) (use_table: slope_y_tab, else slope_y_of); tests the slope solve against
 * distributions._beckmann_visible_slope_x (OpenCLSampler.beckmann_slopes). */
__kernel void slope_kernel(const REAL cos_i, const REAL sin_i, __global const REAL *u, __global REAL *slope,
                           const uint n, __global const REAL *ST, const uint use_table)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    slope[2 * i] = use_table ? beckmann_slope_x_tab(ST, u[2 * i]) : beckmann_slope_x(cos_i, sin_i, u[2 * i]);
    slope[2 * i + 1] = use_table ? slope_y_tab(ST, u[2 * i + 1]) : slope_y_of(u[2 * i + 1]);
}
#endif

/* The inline math of sampler_lanes.cl on x (n values) for its tests (OpenCLSampler.kernel_math):
 * out[7 i ...] = exp_i(x), expm1_neg_i(min(x, 0)), log_i(x), log1m_i(x), slope_y_of(x) (Beckmann VNDF, else NaN),
 * erfc_exp_i(x)'s erfc(x) and exp(-x^2). */
__kernel void math_kernel(__global const REAL *x, __global REAL *out, const uint n)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    REAL v = x[i];
    out[7 * i] = exp_i(v);
    out[7 * i + 1] = expm1_neg_i(MINR(v, R(0.0)));
    out[7 * i + 2] = log_i(v);
    out[7 * i + 3] = log1m_i(v);
#if MODEL_BECKMANN && SAMPLING_VNDF
    out[7 * i + 4] = slope_y_of(v);
#else
    out[7 * i + 4] = NAN;  /* Beckmann VNDF only */
#endif
    REAL e;
    out[7 * i + 5] = erfc_exp_i(v, &e);
    out[7 * i + 6] = e;
}

/* One sample per work-item (bin_sample with T = REAL), its bin stored (failed samples: n_cells).
 * No atomics and no bounds check (the caller pads `bins` to the global size and counts only the
 * first n entries, count_kernel).  The reference for bin_kernel_vec (OpenCLSampler(vector=False)). */
__kernel void bin_kernel(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                         __global const REAL *ST, const ulong key, const ulong first, const uint n_phi, const uint n_z,
                         __global uint *bins)
{
    uint i = get_global_id(0);
    bins[i] = (uint)bin_sample(wx, wy, wz, P, ST, key, first + (ulong)i, n_phi, n_z);
}

/* The generator positions z1 = key + (2 idx + 1) gamma (stream_z1) of work-item i's samples idx = first +
 * VW i + lane, as one scalar multiply per work-item plus the constant lane offsets 2 lane gamma: the
 * same values mod 2^64, without the per-lane 64-bit multiplies (vpmullq, 3 uops each on AVX-512). */
INLINE UV lane_z1(ulong key, ulong first, uint i)
{
    return (UV)(stream_z1(key, first) + (ulong)i * (2UL * (ulong)VW * GAMMA)) + LANES * (UV)(2UL * GAMMA);
}

/* VW samples per work-item (bin_sample with T = RV): work-item i takes the samples first + VW i +
 * lane, each with the random numbers of bin_kernel, and stores their bins. */
#if VECTOR_KERNELS
__kernel void bin_kernel_vec(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                             __global const REAL *ST, const ulong key, const ulong first, const uint n_phi, const uint n_z,
                             __global BV *bins)
{
    uint i = get_global_id(0);
    bins[i] = CONVERT_BV(bin_sample_z(wx, wy, wz, P, ST, lane_z1(key, first, i), n_phi, n_z));
}
#endif

/* Counting: lane l (one work-item per work-group) adds bins[l * per_lane ...] (at most n in all)
 * into its own histogram row hist[l * n_bins ...], without atomics; the host sums the rows. */
__kernel void count_kernel(__global const uint *bins, const uint n, const uint per_lane,
                           const uint n_bins, __global uint *hist)
{
    uint l = get_global_id(0);
    uint lo = l * per_lane;
    uint hi = min(lo + per_lane, n);
    __global uint *h = hist + (size_t)l * n_bins;
    for (uint j = lo; j < hi; ++j)
        h[bins[j]] += 1u;
}

/* Sampling and counting in one pass, the histogram of a CPU device (OpenCLSampler.histogram, fused):
 * work-item g takes the vectors [g per_item, (g + 1) per_item) of the launch's ceil(m / VW), samples and bins
 * them as bin_kernel_vec (bin_edges_kernel_vec) and adds each bin into its own histogram row
 * hist[g n_bins ...], without atomics (one row per work-item; the host sums the rows); lanes past the
 * launch's m samples are not counted.  The same counts as bin_kernel_vec + count_kernel without the bin
 * buffer's write and second pass (on a GPU those stay: there one row per work-item would need too many rows).
 * The bins of FUSED_BATCH vectors go to a private buffer first and are counted from there: incrementing
 * straight from the vector lanes (16 extracts and read-modify-writes per vector among the sampling arithmetic)
 * measured 1.5x slower on pocl's CPU device than the two kernels, the batch about 5 % faster. */
#define FUSED_BATCH 64u
#if VW == 16
#define VSTORE_BV vstore16
#else
#define VSTORE_BV vstore8
#endif
#define FUSED_LOOP(BINS) \
    uint g = get_global_id(0); \
    uint nv = (m + VW - 1u) / VW, full = m / VW; \
    uint lo = g * per_item, hi = min(lo + per_item, nv); \
    __global uint *h = hist + (size_t)g * n_bins; \
    uint buf[VW * FUSED_BATCH]; \
    for (uint i0 = lo; i0 < hi; i0 += FUSED_BATCH) { \
        uint i1 = min(i0 + FUSED_BATCH, hi); \
        for (uint i = i0; i < i1; ++i) \
            VSTORE_BV(BINS, i - i0, buf); \
        uint cnt = min(VW * i1, m) - VW * i0; \
        for (uint k = 0; k < cnt; ++k) \
            h[buf[k]] += 1u; \
    }
#define FUSED_ARGS const uint m, const uint per_item, const uint n_bins, __global uint *restrict hist

#if VECTOR_KERNELS
__kernel void bin_count_kernel_vec(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                                   __global const REAL *ST, const ulong key, const ulong first, const uint n_phi,
                                   const uint n_z, FUSED_ARGS)
{
    FUSED_LOOP(CONVERT_BV(bin_sample_z(wx, wy, wz, P, ST, lane_z1(key, first, i), n_phi, n_z)))
}
#endif

/* ---------------------------------------------------------------- non-uniform cells --------- */
/* Cell of x among the increasing edges e[0 .. n_edges - 1]: numpy's searchsorted(e, x, 'right') - 1
 * clipped to [0, n_edges - 2] (bsdfcheck.domain.Domain.cell_index), by a branch-free binary search
 * whose step count depends only on n_edges (Khuong & Morin 2017, "Array layouts for
 * comparison-based searching": the branch-free form): base + (e[base] <= x) counts the edges <= x. */
/* Cell of x among the increasing edges e[0 .. n_edges - 1] (n_edges - 1 cells): numpy's
 * searchsorted(e, x, 'right') - 1 clipped to [0, n_edges - 2] (bsdfcheck.domain.Domain.cell_index),
 * without a data-dependent search: lut[j] is the cell of the start of fine bin j of a uniform
 * partition of [e[0], e[n_edges - 1]] into n_lut bins (host: OpenCLSampler._edge_lut), and at most
 * `fix` - 1 edges fall inside one fine bin, so one step down (x rounded into the next fine bin) and
 * a search among the next `fix` cells reach it (a bucketed lookup, as in a uniform hash grid). */
INLINE uint edge_index(REAL x, __global const REAL *e, uint n_edges, __global const uint *lut,
                       uint n_lut, REAL scale, uint fix)
{
    REAL t = (x - e[0]) * scale;
    int j = (int)CLAMPR(t, R(0.0), (REAL)(n_lut - 1u));
    uint last = n_edges - 2u;
    uint c = lut[j];
    c = (c > 0u && e[c] > x) ? c - 1u : c;
    /* the last cell in [c, c + fix] whose left edge is <= x: a branch-free binary search of
     * ceil(log2(fix + 1)) steps (fix is uniform, so every lane takes the same steps) */
    for (uint len = fix + 1u; len > 1u;) {
        uint step = len >> 1, cand = c + step;
        c = (cand <= last && e[cand] <= x) ? cand : c;
        len -= step;
    }
    return c;
}

#define EDGE_ARGS(p) __global const REAL *p##_e, const uint n_##p##_e, __global const uint *p##_lut, \
    const uint n_##p##_lut, const REAL p##_scale, const uint p##_fix
#define EDGE_INDEX(x, p) edge_index((x), p##_e, n_##p##_e, p##_lut, n_##p##_lut, p##_scale, p##_fix)

/* bin_kernel for non-uniform (lobe-adapted) cells: the same sample (sample_dir), phi and z as
 * bin_of (phi_of, z clamped to [-1, 1]), cells by edge_index (flat index iz * n_phi + iphi). */
INLINE uint edge_bin_sample(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P, __global const REAL *ST,
                            const ulong key, const ulong idx, EDGE_ARGS(phi), EDGE_ARGS(z))
{
    REAL vx, vy, vz;
    int ok = sample_dir(wx, wy, wz, P, ST, key, idx, &vx, &vy, &vz);
    uint n_phi = n_phi_e - 1u;
    uint c = EDGE_INDEX(CLAMPR(vz, R(-1.0), R(1.0)), z) * n_phi + EDGE_INDEX(phi_of(vx, vy), phi);
    return ok ? c : n_phi * (n_z_e - 1u);
}

__kernel void bin_edges_kernel(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                               __global const REAL *ST, const ulong key, const ulong first, EDGE_ARGS(phi), EDGE_ARGS(z),
                               __global uint *bins)
{
    uint i = get_global_id(0);
    bins[i] = edge_bin_sample(wx, wy, wz, P, ST, key, first + (ulong)i, phi_e, n_phi_e, phi_lut, n_phi_lut, phi_scale,
                              phi_fix, z_e, n_z_e, z_lut, n_z_lut, z_scale, z_fix);
}

/* The lobe-adapted cells of bin_edges_kernel_vec, VW samples of vector i (bin_edges_count_kernel_vec). */
INLINE BV edge_bins_vec(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P, __global const REAL *ST,
                        UV z1, EDGE_ARGS(phi), EDGE_ARGS(z))
{
    RV vx, vy, vz;
    IV ok = sample_dir_z(wx, wy, wz, P, ST, z1, &vx, &vy, &vz);
    RV phi = phi_of(vx, vy);
    RV zc = CLAMPR(vz, R(-1.0), R(1.0));
    uint n_phi = n_phi_e - 1u, failed = n_phi * (n_z_e - 1u);
    BV out;
    for (int l = 0; l < VW; ++l) {
        uint c = EDGE_INDEX(zc[l], z) * n_phi + EDGE_INDEX(phi[l], phi);
        out[l] = ok[l] ? c : failed;
    }
    return out;
}

/* bin_edges_kernel with VW samples per work-item: the samples in the vector lanes (bin_kernel_vec),
 * then the lookup lane by lane (edge_index: a few gathers; the tables are small and stay in cache). */
#if VECTOR_KERNELS
__kernel void bin_edges_kernel_vec(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                                   __global const REAL *ST, const ulong key, const ulong first, EDGE_ARGS(phi), EDGE_ARGS(z),
                                   __global BV *bins)
{
    uint i = get_global_id(0);
    bins[i] = edge_bins_vec(wx, wy, wz, P, ST, lane_z1(key, first, i), phi_e, n_phi_e, phi_lut, n_phi_lut,
                            phi_scale, phi_fix, z_e, n_z_e, z_lut, n_z_lut, z_scale, z_fix);
}

/* bin_count_kernel_vec for non-uniform (lobe-adapted) cells. */
__kernel void bin_edges_count_kernel_vec(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                                         __global const REAL *ST, const ulong key, const ulong first,
                                         EDGE_ARGS(phi), EDGE_ARGS(z), FUSED_ARGS)
{
    FUSED_LOOP(edge_bins_vec(wx, wy, wz, P, ST, lane_z1(key, first, i), phi_e, n_phi_e, phi_lut, n_phi_lut,
                             phi_scale, phi_fix, z_e, n_z_e, z_lut, n_z_lut, z_scale, z_fix))
}
#endif

/* ---------------------------------------------------------------- counting on a GPU --------- */
/* Sampling and counting in one pass on a GPU (OpenCLSampler.histogram, local counting): work-item i of
 * the launch takes the samples first + i, first + i + G, ... (G the global size, so adjacent work-items
 * take adjacent samples), each as bin_kernel (bin_edges_kernel) takes one, and counts them into its
 * work-group's histogram in local memory (atomic_inc); then the group adds its non-zero counts into the
 * launch's one global histogram (atomic_add).  The same counts as bin_kernel + count_kernel, without the
 * bin buffer, and every thread of the device counts (count_kernel's COUNT_LANES rows suit a CPU; the CPU's
 * fused kernels keep a row per work-item, which on a GPU would need a row per thread).  The host reads
 * the counters back at most every READBACK_EVERY (< 2^32) samples. */
#define LOCAL_ARGS const uint m, const uint n_bins, __global uint *hist, __local uint *lhist
#define LOCAL_COUNT(BIN) \
    for (uint b = get_local_id(0); b < n_bins; b += get_local_size(0)) \
        lhist[b] = 0u; \
    barrier(CLK_LOCAL_MEM_FENCE); \
    for (uint i = get_global_id(0); i < m; i += get_global_size(0)) \
        atomic_inc(&lhist[BIN]); \
    barrier(CLK_LOCAL_MEM_FENCE); \
    for (uint b = get_local_id(0); b < n_bins; b += get_local_size(0)) { \
        uint c = lhist[b]; \
        if (c) \
            atomic_add(&hist[b], c); \
    }

__kernel void bin_count_local_kernel(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                                     __global const REAL *ST, const ulong key, const ulong first, const uint n_phi,
                                     const uint n_z, LOCAL_ARGS)
{
    LOCAL_COUNT((uint)bin_sample(wx, wy, wz, P, ST, key, first + (ulong)i, n_phi, n_z))
}

/* bin_count_local_kernel for non-uniform (lobe-adapted) cells. */
__kernel void bin_edges_count_local_kernel(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                                           __global const REAL *ST, const ulong key, const ulong first,
                                           EDGE_ARGS(phi), EDGE_ARGS(z), LOCAL_ARGS)
{
    LOCAL_COUNT(edge_bin_sample(wx, wy, wz, P, ST, key, first + (ulong)i, phi_e, n_phi_e, phi_lut, n_phi_lut,
                                phi_scale, phi_fix, z_e, n_z_e, z_lut, n_z_lut, z_scale, z_fix))
}

/* ---------------------------------------------------------------- pdf over cells ------------ */
/* The tensor Gauss-Legendre rule of harness/integration.py on regions (u0, u1, v0, v1, tag) of the
 * (phi, s) chart of Domain.points: z = tag (1 - s^2), wo = (sqrt(1 - z^2) cos phi, sqrt(1 - z^2)
 * sin phi, z), measure d omega = 2 s dphi ds (docs/math.md 5).  One work-item per region: out[r] =
 * sum_ij w_i w_j du dv 2 v_j pdf(wi, wo(u_i, v_j)), nodes x and weights w on [0, 1] (GL[0 .. order-1]
 * and GL[order .. 2 order - 1]), summed in the integrator's node order (i-major). */
__kernel void pdf_region_kernel(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                                __global const REAL *regions, const uint n, const uint order,
                                __constant REAL *GL, __global REAL *out)
{
    uint r = get_global_id(0);
    if (r >= n) return;
    __global const REAL *g = regions + 5 * (size_t)r;
    REAL u0 = g[0], du = g[1] - g[0], v0 = g[2], dv = g[3] - g[2], tag = g[4];
    REAL denom = DENOM_OF(wx, wy, wz);
    REAL acc = R(0.0);
    for (uint i = 0; i < order; ++i) {
        REAL u = u0 + du * GL[i];
        REAL cu = cos(u), su = sin(u);
        for (uint j = 0; j < order; ++j) {
            REAL v = v0 + dv * GL[j];
            REAL z = tag * (R(1.0) - v * v);
            REAL st = SQRTR(CLAMPR(R(1.0) - z * z, R(0.0), R(1.0)));
            REAL jac = R(2.0) * v;
            REAL p = pdf_wo(wx, wy, wz, st * cu, st * su, z, P, denom);  /* sampler_lanes.cl */
            REAL val = jac > R(0.0) ? p * jac : R(0.0);
            acc += val * (GL[order + i] * GL[order + j] * (du * dv));
        }
    }
    out[r] = acc;
}

/* ---------------------------------------------------------------- weak white furnace ------- */
/* The weak white furnace's integrand G1(wo, h) max(0, wo.h) D(h) (Heitz 2014, JCGT 3(2), eq. 12;
 * harness/checks/furnace.py) by the same tensor Gauss-Legendre rule as pdf_region_kernel, on regions of the
 * (phi, s) chart of a domain rotated by the frame FR (row-major 3 x 3; h = local @ FR as domain.rotate_columns:
 * h_j = (x FR[j] + y FR[3 + j]) + z FR[6 + j]).  G1(wo, h) = chi+(wo.h) / (1 + Lambda(wo)) (Heitz 2014), Lambda
 * with the masking roughness P[4], P[5] (lambda_of), D = D_of(P[0], P[1]): the kernel's own D and Lambda, those of
 * the protocol's eval.  weak_rule: the rule's sum for regions (u0, du, v0, dv, tag) of lane type T, summed in the
 * integrator's node order (i-major); sin and cos of phi = 2 pi (u / 2 pi) by the inline sincos_2pi. */
#define WEAK_RULE(T, SQRT)                                                                               \
    T acc = (T)(R(0.0));                                                                                \
    for (uint i = 0; i < order; ++i) {                                                                 \
        T u = u0 + du * GL[i];                                                                         \
        T cu, su;                                                                                      \
        sincos_2pi(u / TWO_PI_R, &cu, &su);                                                            \
        for (uint j = 0; j < order; ++j) {                                                             \
            T v = v0 + dv * GL[j];                                                                     \
            T z = tag * (R(1.0) - v * v);                                                              \
            T st = SQRT(CLAMPR(R(1.0) - z * z, R(0.0), R(1.0)));                                       \
            T x = st * cu, y = st * su;                                                                \
            T hx = (x * FR[0] + y * FR[3]) + z * FR[6];                                                \
            T hy = (x * FR[1] + y * FR[4]) + z * FR[7];                                                \
            T hz = (x * FR[2] + y * FR[5]) + z * FR[8];                                                \
            T c = (ox * hx + oy * hy) + oz * hz;                                                       \
            T f = c > R(0.0) ? g1 * c * D_of(hx, hy, hz, P[0], P[1]) : R(0.0);                         \
            T jac = R(2.0) * v;                                                                        \
            T val = jac > R(0.0) ? f * jac : R(0.0);                                                   \
            acc += val * (GL[order + i] * GL[order + j] * (du * dv));                                  \
        }                                                                                              \
    }

/* One region per work-item, rows (u0, u1, v0, v1, tag) of regions (the regions a vector does not fill, or a
 * device without the vector kernels). */
__kernel void weak_region_kernel(const REAL ox, const REAL oy, const REAL oz, __constant REAL *FR,
                                 __constant REAL *P, __global const REAL *regions, const uint n, const uint order,
                                 __constant REAL *GL, __global REAL *out)
{
    uint r = get_global_id(0);
    if (r >= n) return;
    __global const REAL *g = regions + 5 * (size_t)r;
    REAL u0 = g[0], du = g[1] - g[0], v0 = g[2], dv = g[3] - g[2], tag = g[4];
    REAL g1 = R(1.0) / (R(1.0) + lambda_of(ox, oy, oz, P[4], P[5]));
    WEAK_RULE(REAL, SQRTR)
    out[r] = acc;
}

#if VECTOR_KERNELS
/* VW regions per work-item from the columns cols[k n_cols + r] (k = u0, u1, v0, v1, tag; n_cols a multiple
 * of VW): the same expressions in the lane type RV, so the same sums as weak_region_kernel's, bit for bit
 * (tests/reference_impl/test_opencl_speed.py); work-item i writes out[VW i .. VW i + VW - 1]. */
__kernel void weak_region_kernel_vec(const REAL ox, const REAL oy, const REAL oz, __constant REAL *FR,
                                     __constant REAL *P, __global const REAL *cols, const uint n_cols,
                                     const uint order, __constant REAL *GL, __global REAL *out)
{
    uint i = get_global_id(0);
    if ((size_t)VW * i >= n_cols) return;
    size_t m = n_cols;  /* column k starts at cols + k m */
    RV u0 = VLOAD_RV(i, cols), du = VLOAD_RV(i, cols + m) - u0;
    RV v0 = VLOAD_RV(i, cols + 2 * m), dv = VLOAD_RV(i, cols + 3 * m) - v0;
    RV tag = VLOAD_RV(i, cols + 4 * m);
    REAL g1 = R(1.0) / (R(1.0) + lambda_of(ox, oy, oz, P[4], P[5]));
    WEAK_RULE(RV, SQRTV)
    VSTORE_RV(acc, i, out);
}
#endif
