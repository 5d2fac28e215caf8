/*
 * bsdfcheck OpenCL fast path: sampling of the reference rough conductors (GGX, Beckmann,
 * anisotropic Blinn; NDF and VNDF) and in-kernel histogramming of the sampled directions.
 *
 * The formulas mirror the numpy oracle (reference_impl/distributions.py, bsdf.py) line by line,
 * except where a comment gives an algebraically equal form with fewer divisions (NDF theta and
 * phi normalization) or a different root finder (Beckmann visible slope: Newton instead of
 * scipy's bracketing); each cites its source (docs/math.md section or paper).  The
 * histogram path computes VW samples per work-item in vector types (section "vector fast
 * path").  Compile-time defines:
 *   REAL            float or double
 *   USE_DOUBLE      1 when REAL is double (enables cl_khr_fp64)
 *   MODEL_GGX | MODEL_BECKMANN | MODEL_BLINN
 *   SAMPLING_VNDF   visible normals (GGX and Beckmann only), else NDF
 *   VW              samples per work-item of bin_kernel_vec (vector fast path)
 * Per docs/math.md section 8 the per-sample path avoids library transcendentals where it can:
 * sin/cos of psi = 2 pi u1 and the phi bin (atan2) are polynomials with exact quadrant
 * reduction (log1p/exp/expm1/erf of Beckmann and Blinn are pocl's vectorized SLEEF functions).
 */
#if USE_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif

#define R(x) ((REAL)(x))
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
/* Helpers with a scalar and a vector version are overloaded. */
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

#if USE_DOUBLE
#define EPS_R R(2.220446049250313e-16)
#define SLOPE_MAXIT 100
#define ERFINV_NEWTON 3
#else
#define EPS_R R(1.1920929e-7)
#define SLOPE_MAXIT 60
#define ERFINV_NEWTON 2
#endif

/* ---------------------------------------------------------------- random numbers ------------ */
/* splitmix64 finalizer (Steele, Lea & Flood 2014, "Fast splittable pseudorandom number
 * generators"): stream value k of a generator seeded with `key` is mix(key + k * gamma). */
INLINE OVL ulong splitmix64(ulong z)
{
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9UL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBUL;
    return z ^ (z >> 31);
}

/* Uniform in [0, 1): the top 53 (double) or 24 (float) bits times 2^-53 / 2^-24, exact. */
INLINE OVL REAL to_unit(ulong z)
{
#if USE_DOUBLE
    return (REAL)(z >> 11) * R(1.1102230246251565e-16);
#else
    return (REAL)((uint)(z >> 40)) * R(5.9604644775390625e-8);
#endif
}

/* ---------------------------------------------------------------- polynomial sin/cos -------- */
/* sin(x) = x + x z S(z), cos(x) = 1 - z/2 + z^2 C(z), z = x^2, for x in [0, pi/4].  Double:
 * fdlibm __kernel_sin/__kernel_cos minimax coefficients (error < 2^-58).  Float: Cephes
 * sinf/cosf minimax coefficients.  Macros so that the scalar and the vector (VW-wide) functions
 * share them; one expression gives the same fused multiply-adds as the Horner statements did. */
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

INLINE OVL REAL poly_sin(REAL x) { REAL z = x * x; return x + x * z * SIN_S(z); }
INLINE OVL REAL poly_cos(REAL x) { REAL z = x * x; return R(1.0) - R(0.5) * z + z * z * COS_C(z); }

/* (cos, sin) of psi = 2 pi u for u in [0, 1] with the quadrant taken exactly from u: q = 4u is
 * exact, k = floor(q) the quadrant, f = q - k exact in [0, 1); the angle (pi/2) f is folded to
 * [0, pi/4] via 1 - f (exact).  u = 0.25, 0.5, 0.75 give exactly the axis directions
 * (docs/math.md 7: the vector form must keep psi's quadrant). */
INLINE OVL void sincos_2pi(REAL u, REAL *c_out, REAL *s_out)
{
    REAL q = u * R(4.0);
    int ki = (int)q;           /* q >= 0: truncation is floor */
    REAL kf = (REAL)ki;
    REAL f = q - kf;
    int fold = f > R(0.5);
    REAL g = fold ? R(1.0) - f : f;
    REAL a = HALF_PI_R * g;
    REAL sa = poly_sin(a), ca = poly_cos(a);
    REAL c = fold ? sa : ca;   /* cos((pi/2) f) */
    REAL s = fold ? ca : sa;   /* sin((pi/2) f) */
    /* quadrant k = ki & 3 (u = 1 -> k = 4 -> quadrant 0, psi = 2 pi): an odd k rotates (c, s) by
     * pi/2 to (-s, c), k & 2 by pi to (-c, -s).  Independent selects and a multiplication by an
     * exact +-1, not a k == 0/1/2 chain, which LLVM turns into a switch that blocks vectorization. */
    int odd = ki & 1;
    REAL sg = (REAL)(1 - (ki & 2));
    REAL co = sg * (odd ? -s : c);
    REAL si = sg * (odd ? c : s);
    *c_out = co;
    *s_out = si;
}

/* ---------------------------------------------------------------- polynomial atan2 ---------- */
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

INLINE OVL REAL poly_atan_small(REAL t) { REAL s = t * t; return t + t * s * ATAN_P(s); }

/* phi = atan2(y, x) mapped to [0, 2 pi) like bsdfcheck.domain.Domain.cell_index, by octant
 * reduction: t = min/max in [0, 1], t > tan(pi/8) folded with atan(t) = pi/4 + atan((t-1)/(t+1))
 * = pi/4 + atan((min - max)/(min + max)). */
INLINE OVL REAL phi_of(REAL x, REAL y)
{
    REAL ax = FABSR(x), ay = FABSR(y);
    REAL mx = MAXR(ax, ay), mn = MINR(ax, ay);
    int big = mn > TAN_PI_8_R * mx;
    REAL tr = (big ? mn - mx : mn) / (big ? mn + mx : mx);  /* one division (both arms are computed) */
    tr = mx > R(0.0) ? tr : R(0.0);
    REAL a = (big ? QUARTER_PI_R : R(0.0)) + poly_atan_small(tr);  /* atan is odd: tr may be < 0 */
    a = (ay > ax) ? HALF_PI_R - a : a;
    a = (x < R(0.0)) ? PI_R - a : a;
    a = (y < R(0.0)) ? TWO_PI_R - a : a;
    return a;
}

/* ---------------------------------------------------------------- erf inverse --------------- */
/* erfinv(b): Giles 2010, "Approximating the erfinv function" (single-precision polynomial) as a
 * start, refined by Newton steps on erf(x) = b with a tail-accurate residual (1 + b and 1 - b are
 * exact for |b| >= 1/2, so the residual is taken against erfc there). */
/* Giles' polynomials in w - 2.5 (w < 5) and sqrt(w) - 3, Horner form p = c + p w. */
#define ERFINV_CENTRAL(v) (R(1.50140941) + (R(0.246640727) + (R(-0.00417768164) + (R(-0.00125372503) + \
    (R(0.00021858087) + (R(-4.39150654e-06) + (R(-3.5233877e-06) + (R(3.43273939e-07) + \
    R(2.81022636e-08) * (v)) * (v)) * (v)) * (v)) * (v)) * (v)) * (v)) * (v))
#define ERFINV_TAIL(v) (R(2.83297682) + (R(1.00167406) + (R(0.00943887047) + (R(-0.0076224613) + \
    (R(0.00573950773) + (R(-0.00367342844) + (R(0.00134934322) + (R(0.000100950558) + \
    R(-0.000200214257) * (v)) * (v)) * (v)) * (v)) * (v)) * (v)) * (v)) * (v))

INLINE OVL REAL erfinv_r(REAL b)
{
    if (b <= R(-1.0)) return -INFINITY;
    if (b >= R(1.0)) return INFINITY;
    REAL w = -log((R(1.0) - b) * (R(1.0) + b));
    REAL p = (w < R(5.0)) ? ERFINV_CENTRAL(w - R(2.5)) : ERFINV_TAIL(SQRTR(w) - R(3.0));
    REAL x = p * b;
    for (int k = 0; k < ERFINV_NEWTON; ++k) {
        /* Newton on erf(x) - b, d/dx erf = 2/sqrt(pi) exp(-x^2). */
        REAL r = (b < R(-0.5)) ? erfc(-x) - (R(1.0) + b) : ((b > R(0.5)) ? (R(1.0) - b) - erfc(x) : erf(x) - b);
        REAL d = TWO_OVER_SQRT_PI_R * exp(-x * x);
        x = (d > R(0.0)) ? x - r / d : x;
    }
    return x;
}

/* ---------------------------------------------------------------- distributions ------------- */
#if MODEL_GGX
/* GGX D = 1 / (pi ax ay (hx^2/ax^2 + hy^2/ay^2 + hz^2)^2), component form (docs/math.md 2, 7). */
INLINE REAL D_of(REAL hx, REAL hy, REAL hz, REAL ax, REAL ay)
{
    REAL t = (hx / ax) * (hx / ax) + (hy / ay) * (hy / ay) + hz * hz;
    return hz > R(0.0) ? R(1.0) / (PI_R * ax * ay * t * t) : R(0.0);
}
#elif MODEL_BECKMANN
/* Beckmann D = exp(-(hx^2/ax^2 + hy^2/ay^2)/hz^2) / (pi ax ay hz^4) (docs/math.md 2). */
INLINE REAL D_of(REAL hx, REAL hy, REAL hz, REAL ax, REAL ay)
{
    int pos = hz > R(0.0);
    REAL hzs = pos ? hz : R(1.0);
    REAL e = ((hx / ax) * (hx / ax) + (hy / ay) * (hy / ay)) / (hzs * hzs);
    return pos ? exp(-e) / (PI_R * ax * ay * hzs * hzs * hzs * hzs) : R(0.0);
}
#else
/* AS-Blinn D = sqrt((ex+2)(ey+2)) / (2 pi) hz^B, B = (ex hx^2 + ey hy^2)/(hx^2 + hy^2), limit
 * (ex+ey)/2 at the pole (Ashikhmin & Shirley 2000; docs/math.md 2). */
INLINE REAL D_of(REAL hx, REAL hy, REAL hz, REAL ex, REAL ey)
{
    REAL hx2 = hx * hx, hy2 = hy * hy, s = hx2 + hy2;
    REAL b = s > R(0.0) ? (ex * hx2 + ey * hy2) / s : R(0.5) * (ex + ey);
    int pos = hz > R(0.0);
    REAL norm = SQRTR((ex + R(2.0)) * (ey + R(2.0))) / TWO_PI_R;
    return pos ? norm * exp(b * log(pos ? hz : R(1.0))) : R(0.0);
}
#endif

#if MODEL_GGX
/* GGX Lambda = (sqrt(1 + q) - 1)/2 = q / (2 (sqrt(1 + q) + 1)), q = (ax^2 wx^2 + ay^2 wy^2)/wz^2
 * (Heitz 2014, eq. 86; docs/math.md 3). */
INLINE REAL lambda_of(REAL wx, REAL wy, REAL wz, REAL ax, REAL ay)
{
    REAL q = ((ax * wx) * (ax * wx) + (ay * wy) * (ay * wy)) / (wz * wz);
    return q / (R(2.0) * (SQRTR(R(1.0) + q) + R(1.0)));
}
/* (1 + Lambda) wz = (wz + sqrt(wz^2 + ax^2 wx^2 + ay^2 wy^2)) / 2 (Heitz 2014, eq. 86). */
INLINE REAL one_plus_lambda_cos(REAL wx, REAL wy, REAL wz, REAL ax, REAL ay)
{
    REAL s2 = (ax * wx) * (ax * wx) + (ay * wy) * (ay * wy);
    return R(0.5) * (wz + SQRTR(wz * wz + s2));
}
#else
/* Beckmann Lambda: a = 1/sqrt(q), Lambda = (erf(a) - 1)/2 + exp(-a^2)/(2 a sqrt(pi)) (Heitz 2014,
 * eq. 84); AS-Blinn uses it with ax,y = sqrt(2/(e+2)) (docs/math.md 3). */
INLINE REAL lambda_of(REAL wx, REAL wy, REAL wz, REAL ax, REAL ay)
{
    REAL q = ((ax * wx) * (ax * wx) + (ay * wy) * (ay * wy)) / (wz * wz);
    REAL a = R(1.0) / SQRTR(q);
    REAL lam = R(-0.5) * erfc(a) + exp(-a * a) / (R(2.0) * a * SQRT_PI_R);
    return q > R(0.0) ? fmax(lam, R(0.0)) : R(0.0);
}
/* (1 + Lambda) wz = wz (1 + erf(a))/2 + s exp(-a^2)/(2 sqrt(pi)), a = wz/s (Heitz 2014, eq. 84). */
INLINE REAL one_plus_lambda_cos(REAL wx, REAL wy, REAL wz, REAL ax, REAL ay)
{
    REAL s = SQRTR((ax * wx) * (ax * wx) + (ay * wy) * (ay * wy));
    REAL a = s > R(0.0) ? wz / s : INFINITY;
    REAL tail = s > R(0.0) ? s * exp(-a * a) / (R(2.0) * SQRT_PI_R) : R(0.0);
    return wz * R(0.5) * (R(1.0) + erf(a)) + tail;
}
#endif

#if MODEL_BECKMANN && SAMPLING_VNDF
/* Visible standard-Beckmann x-slope (Jakob 2014, "An Improved Visible Normal Sampling Routine for
 * the Beckmann Distribution"): solve CDF(b) = u for b = erf(x) on [-1, erf(cot theta_i)],
 * CDF(b) = (1 + b + t exp(-erfinv(b)^2)/sqrt(pi)) / norm, by Newton (dCDF/db = (1 - t x)/norm)
 * safeguarded by bisection of the bracket, as distributions._beckmann_visible_slope_x. */
INLINE OVL REAL beckmann_slope_x(REAL cos_i, REAL sin_i, REAL u)
{
    REAL tan_i = cos_i > R(0.0) ? sin_i / cos_i : INFINITY;
    REAL cot_i = sin_i > R(0.0) ? cos_i / sin_i : INFINITY;
    REAL ts = isfinite(tan_i) ? tan_i / SQRT_PI_R : R(0.0);
    REAL upper = erf(cot_i);
    REAL norm = R(1.0) + upper + ts * exp(-(cot_i * cot_i));
    REAL lo = R(-1.0), hi = upper;
    /* start: the exact solution for t = 0 (normal incidence), b = u (1 + upper) - 1 */
    REAL b = clamp(u * (R(1.0) + upper) - R(1.0), lo, hi);
    for (int it = 0; it < SLOPE_MAXIT; ++it) {
        REAL x = erfinv_r(b);
        REAL F = (R(1.0) + b + ts * exp(-x * x)) / norm - u;
        if (F == R(0.0)) break;
        if (F > R(0.0)) hi = b; else lo = b;
        REAL d = (R(1.0) - SQRT_PI_R * ts * x) / norm;
        REAL bn = b - F / d;
        REAL tol = R(2.0) * EPS_R * fmax(FABSR(b), R(0.5));
        /* A Newton step below the tolerance is convergence, tested before the bracket: b has
         * just become a bracket end, so a converged step that rounds onto or past it would
         * otherwise bisect the whole bracket again (up to ~50 more iterations). */
        int conv = FABSR(bn - b) <= tol;
        if (!conv && !(bn > lo && bn < hi)) bn = R(0.5) * (lo + hi);
        int done = conv || FABSR(bn - b) <= tol || !(hi > lo);
        b = bn;
        if (done) break;
    }
    b = clamp(b, R(-1.0), upper);
    return erfinv_r(b);
}
#endif

/* Sample a microfacet normal h for incident (wx, wy, wz) and (u1, u2); P = model parameters. */
INLINE OVL void sample_h(REAL wx, REAL wy, REAL wz, REAL u1, REAL u2, REAL ax, REAL ay,
                     REAL phx, REAL phy, REAL *hx, REAL *hy, REAL *hz)
{
#if SAMPLING_VNDF && MODEL_GGX
    /* Dupuy & Benyoub 2023, "Sampling Visible GGX Normals with Spherical Caps": stretch wi, sample
     * the spherical cap z in [-ws_z, 1], add ws, unstretch. */
    REAL sx = ax * wx, sy = ay * wy;
    REAL inv = R(1.0) / SQRTR(sx * sx + sy * sy + wz * wz);
    REAL wsx = sx * inv, wsy = sy * inv, wsz = wz * inv;
    REAL c, s;
    sincos_2pi(u1, &c, &s);
    REAL z = (R(1.0) - u2) * (R(1.0) + wsz) - wsz;
    REAL st = SQRTR(CLAMPR(R(1.0) - z * z, R(0.0), R(1.0)));
    REAL hsx = st * c + wsx, hsy = st * s + wsy, hsz = z + wsz;
    REAL vx = ax * hsx, vy = ay * hsy, vz = MAXR(hsz, R(0.0));
    REAL in2 = R(1.0) / SQRTR(vx * vx + vy * vy + vz * vz);
    *hx = vx * in2; *hy = vy * in2; *hz = vz * in2;
#elif SAMPLING_VNDF && MODEL_BECKMANN
    /* Jakob 2014: stretch wi, sample the visible standard-Beckmann slopes, rotate, unstretch. */
    REAL sx = ax * wx, sy = ay * wy;
    REAL inv = R(1.0) / SQRTR(sx * sx + sy * sy + wz * wz);
    REAL wsx = sx * inv, wsy = sy * inv, wsz = wz * inv;
    REAL sin_i = SQRTR(wsx * wsx + wsy * wsy), cos_i = wsz;
    REAL slope_x = beckmann_slope_x(cos_i, sin_i, u1);
    REAL slope_y = erfinv_r(R(2.0) * u2 - R(1.0));
    REAL cphi = sin_i > R(0.0) ? wsx / sin_i : R(1.0);
    REAL sphi = sin_i > R(0.0) ? wsy / sin_i : R(0.0);
    REAL mx = -(cphi * slope_x - sphi * slope_y) * ax;
    REAL my = -(sphi * slope_x + cphi * slope_y) * ay;
    REAL in2 = R(1.0) / SQRTR(mx * mx + my * my + R(1.0));
    REAL vx = mx * in2, vy = my * in2, vz = in2;
    int fin = FIN(vx) && FIN(vy) && FIN(vz);
    /* infinite slope: a horizon microfacet, pdf 0 (failed sample), as the oracle */
    *hx = fin ? vx : R(0.0); *hy = fin ? vy : R(0.0); *hz = fin ? vz : R(0.0);
#else
    /* phi from the marginal, vector form (cos phi, sin phi) = normalize(phx cos psi, phy sin psi)
     * (docs/math.md 2: phx, phy = ax, ay for GGX/Beckmann, sqrt(ey+2), sqrt(ex+2) for Blinn). */
    REAL c, s;
    sincos_2pi(u1, &c, &s);
    REAL cx = phx * c, cy = phy * s;
    REAL inv_r = R(1.0) / SQRTR(cx * cx + cy * cy);  /* one division for both components */
    REAL cp = cx * inv_r, sp = cy * inv_r;
#if MODEL_BLINN
    /* cos(theta) = (1 - u2)^(1/(B+2)), B = ex cos^2 phi + ey sin^2 phi; sin from -expm1 (docs/math.md 2, 7) */
    REAL b = ax * cp * cp + ay * sp * sp;
    REAL log_cos = log1p(-u2) / (b + R(2.0));
    REAL ct = exp(log_cos);
    REAL st = SQRTR(-expm1(R(2.0) * log_cos));
#else
    /* A(phi) = cos^2 phi / ax^2 + sin^2 phi / ay^2 (docs/math.md 2) */
    REAL a = cp * cp * (R(1.0) / (ax * ax)) + sp * sp * (R(1.0) / (ay * ay));
    /* tan^2(theta) = t / A with t = u2 / (1 - u2) (GGX) or -log(1 - u2) (Beckmann, log1p)
     * (docs/math.md 2, 7); the unit vector cos = 1/sqrt(1 + tan^2), sin = tan cos written with
     * one division: cos^2 = A n / (A n + m), sin^2 = m / (A n + m) for t = m / n. */
#if MODEL_GGX
    REAL an = (R(1.0) - u2) * a, m = u2;
#else
    REAL an = a, m = -log1p(-u2);
#endif
    REAL d = R(1.0) / (an + m);
    REAL ct = SQRTR(an * d);
    REAL st = FIN(m) ? SQRTR(m * d) : R(1.0);  /* m = inf (u2 = 1, Beckmann): the horizon */
#endif
    *hx = st * cp; *hy = st * sp; *hz = ct;
#endif
}

/* Full conductor sample (bsdf.ConductorBSDF.sample): wo = 2 (wi.h) h - wi (docs/math.md 2);
 * returns ok.  With full != 0 also pdf and weight = f |cos_o| / pdf, f = F D G2 / (4 |cos_i|
 * |cos_o|) (Walter et al. 2007, eq. 20; height-correlated G2, Heitz 2014).  The histogram kernel
 * calls it with full = 0: failure is then wi_z <= 0, wo_z <= 0, wi.h <= 0, non-finite wo or h_z <= 0
 * (where D(h) = 0); D > 0 elsewhere because the sampled h never underflows D. */
INLINE int sample_one(REAL wx, REAL wy, REAL wz, REAL u1, REAL u2, __constant REAL *P, int full,
                      REAL *ox, REAL *oy, REAL *oz, REAL *pdf_out, REAL *w_out)
{
    REAL ax = P[0], ay = P[1];
    REAL hx, hy, hz;
    sample_h(wx, wy, wz, u1, u2, ax, ay, P[2], P[3], &hx, &hy, &hz);
    REAL cos_ih = wx * hx + wy * hy + wz * hz;
    REAL vx = R(2.0) * cos_ih * hx - wx, vy = R(2.0) * cos_ih * hy - wy, vz = R(2.0) * cos_ih * hz - wz;
    int ok = wz > R(0.0) && vz > R(0.0) && cos_ih > R(0.0) && FIN(vx) && FIN(vy) && FIN(vz);
    *ox = vx; *oy = vy; *oz = vz;
    if (!full) return ok && hz > R(0.0);
    REAL d = D_of(hx, hy, hz, ax, ay);
#if SAMPLING_VNDF
    /* p(h) = G1(wi,h) max(0, wi.h) D(h) / wi_z with (1 + Lambda) wi_z finite (Heitz 2014);
     * p(wo) = p(h) / (4 |wi.h|) (docs/math.md 2) */
    REAL denom = one_plus_lambda_cos(wx, wy, wz, P[4], P[5]);
    REAL ph = cos_ih > R(0.0) ? cos_ih * d / denom : R(0.0);
    ph = denom > R(0.0) ? ph : R(0.0);
#else
    /* p(h) = D(h) h_z; p(wo) = p(h) / (4 |wi.h|) (docs/math.md 2) */
    REAL ph = d * MAXR(hz, R(0.0));
#endif
    REAL pdf = ph / (R(4.0) * FABSR(cos_ih));
    pdf = ok ? pdf : R(0.0);
    ok = ok && pdf > R(0.0);
    pdf = ok ? pdf : R(0.0);
    /* height-correlated G2 = chi+ chi+ / (1 + Lambda(wi) + Lambda(wo)) (Heitz 2014) */
    int vis = cos_ih > R(0.0) && (vx * hx + vy * hy + vz * hz) > R(0.0);
    REAL g = vis ? R(1.0) / (R(1.0) + lambda_of(wx, wy, wz, P[4], P[5]) + lambda_of(vx, vy, vz, P[4], P[5])) : R(0.0);
    REAL f = P[6] * d * g / (R(4.0) * FABSR(wz) * FABSR(vz));
    f = g > R(0.0) ? f : R(0.0);
    *pdf_out = pdf;
    *w_out = ok ? f * FABSR(vz) / pdf : R(0.0);
    if (!ok) { *ox = -wx; *oy = -wy; *oz = wz; }  /* failed: mirror of wi, as the oracle */
    return ok;
}

/* P layout: [0] ax (ex), [1] ay (ey), [2], [3] phi scales, [4], [5] masking roughness, [6] F. */

__kernel void sample_kernel(__global const REAL *wi, __global const REAL *u, __constant REAL *P,
                            __global REAL *wo, __global REAL *pdf, __global REAL *weight, const uint n)
{
    uint i = get_global_id(0);
    if (i >= n) return;
    REAL ox, oy, oz, p = R(0.0), w = R(0.0);
    sample_one(wi[3 * i], wi[3 * i + 1], wi[3 * i + 2], u[2 * i], u[2 * i + 1], P, 1, &ox, &oy, &oz, &p, &w);
    wo[3 * i] = ox; wo[3 * i + 1] = oy; wo[3 * i + 2] = oz;
    pdf[i] = p;
    weight[i] = w;
}

/* Uniform (phi, z) bin of a direction (flat index iz * n_phi + iphi as Domain.cell_index). */
INLINE uint bin_of(REAL ox, REAL oy, REAL oz, uint n_phi, uint n_z)
{
    REAL phi = phi_of(ox, oy);
    REAL zc = CLAMPR(oz, R(-1.0), R(1.0));
    int ip = (int)(phi * ((REAL)n_phi / TWO_PI_R));
    int iz = (int)((zc + R(1.0)) * (R(0.5) * (REAL)n_z));
    ip = CLAMPR(ip, 0, (int)n_phi - 1);
    iz = CLAMPR(iz, 0, (int)n_z - 1);
    return (uint)iz * n_phi + (uint)ip;
}

/* Sample index `idx` of the generator `key`: u1, u2 are stream values 2 idx + 1, 2 idx + 2. */
#define GAMMA 0x9E3779B97F4A7C15UL

/* One sample per work-item: counter-based RNG, sample, reflect, and store the bin (failed
 * samples: n_cells).  No atomics and no bounds check (the caller pads `bins` to the global size
 * and counts only the first n entries, count_kernel).  The reference for bin_kernel_vec
 * (OpenCLSampler(vector=False)). */
__kernel void bin_kernel(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                         const ulong key, const ulong first, const uint n_phi, const uint n_z,
                         __global uint *bins)
{
    uint i = get_global_id(0);
    ulong idx = first + (ulong)i;
    REAL u1 = to_unit(splitmix64(key + (2UL * idx + 1UL) * GAMMA));
    REAL u2 = to_unit(splitmix64(key + (2UL * idx + 2UL) * GAMMA));
    REAL ox, oy, oz, p, w;
    int ok = sample_one(wx, wy, wz, u1, u2, P, 0, &ox, &oy, &oz, &p, &w);
    uint b = bin_of(ox, oy, oz, n_phi, n_z);
    bins[i] = ok ? b : n_phi * n_z;
}

/* ---------------------------------------------------------------- vector fast path ---------- */
/* pocl's implicit vectorization of the work-item loop fails for the scalar kernel above: its
 * pre-work-group optimizations SLP-pack pairs of scalar operations of one work-item into 2-wide
 * vectors, which the loop vectorizer then rejects ("instruction return type cannot be
 * vectorized").  So the histogram kernel computes VW samples per work-item in explicit vector
 * types.  The functions below are the scalar ones of this file with REAL -> RV: same
 * expressions, same order (so the same fused multiply-adds), selects from vector comparisons
 * (-1 / 0 masks).  tests/test_opencl.py checks that both give the same bins.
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

INLINE OVL UV splitmix64(UV z)
{
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9UL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBUL;
    return z ^ (z >> 31);
}

INLINE OVL RV to_unit(UV z)
{
#if USE_DOUBLE
    return CONVERT_RV(z >> 11) * R(1.1102230246251565e-16);
#else
    return CONVERT_RV(convert_uint16(z >> 40)) * R(5.9604644775390625e-8);
#endif
}

INLINE OVL RV poly_sin(RV x) { RV z = x * x; return x + x * z * SIN_S(z); }
INLINE OVL RV poly_cos(RV x) { RV z = x * x; return R(1.0) - R(0.5) * z + z * z * COS_C(z); }
INLINE OVL RV poly_atan_small(RV t) { RV s = t * t; return t + t * s * ATAN_P(s); }

/* sincos_2pi for VW values of u. */
INLINE OVL void sincos_2pi(RV u, RV *c_out, RV *s_out)
{
    RV q = u * R(4.0);
    IV ki = CONVERT_IV(q);
    RV f = q - CONVERT_RV(ki);
    IV fold = f > R(0.5);
    RV g = fold ? R(1.0) - f : f;
    RV a = HALF_PI_R * g;
    RV sa = poly_sin(a), ca = poly_cos(a);
    RV c = fold ? sa : ca;
    RV s = fold ? ca : sa;
    IV odd = (ki & 1) != 0;
    RV sg = CONVERT_RV(1 - (ki & 2));
    *c_out = sg * (odd ? -s : c);
    *s_out = sg * (odd ? c : s);
}

/* phi_of for VW directions. */
INLINE OVL RV phi_of(RV x, RV y)
{
    RV ax = FABSV(x), ay = FABSV(y);
    RV mx = MAXR(ax, ay), mn = MINR(ax, ay);
    IV big = mn > TAN_PI_8_R * mx;
    RV tr = (big ? mn - mx : mn) / (big ? mn + mx : mx);
    tr = mx > R(0.0) ? tr : R(0.0);
    RV a = (big ? QUARTER_PI_R : R(0.0)) + poly_atan_small(tr);
    a = (ay > ax) ? HALF_PI_R - a : a;
    a = (x < R(0.0)) ? PI_R - a : a;
    a = (y < R(0.0)) ? TWO_PI_R - a : a;
    return a;
}

#if SAMPLING_VNDF && MODEL_BECKMANN
/* erfinv_r for VW values: both polynomials and all three residual forms are evaluated and
 * selected per lane (erfc of -x or x in one call). */
INLINE OVL RV erfinv_r(RV b)
{
    RV w = -log((R(1.0) - b) * (R(1.0) + b));
    RV p = (w < R(5.0)) ? ERFINV_CENTRAL(w - R(2.5)) : ERFINV_TAIL(SQRTV(w) - R(3.0));
    RV x = p * b;
    for (int k = 0; k < ERFINV_NEWTON; ++k) {
        RV ec = erfc((b < R(-0.5)) ? -x : x);
        RV r = (b < R(-0.5)) ? ec - (R(1.0) + b) : ((b > R(0.5)) ? (R(1.0) - b) - ec : erf(x) - b);
        RV d = TWO_OVER_SQRT_PI_R * exp(-x * x);
        x = (d > R(0.0)) ? x - r / d : x;
    }
    x = (b <= R(-1.0)) ? (RV)(-INFINITY) : x;
    return (b >= R(1.0)) ? (RV)(INFINITY) : x;
}

/* beckmann_slope_x for VW values of u (the wi terms are uniform): each lane runs the scalar
 * iteration and freezes when it would have stopped; the loop ends when all lanes have. */
INLINE OVL RV beckmann_slope_x(REAL cos_i, REAL sin_i, RV u)
{
    REAL tan_i = cos_i > R(0.0) ? sin_i / cos_i : INFINITY;
    REAL cot_i = sin_i > R(0.0) ? cos_i / sin_i : INFINITY;
    REAL ts = isfinite(tan_i) ? tan_i / SQRT_PI_R : R(0.0);
    REAL upper = erf(cot_i);
    REAL norm = R(1.0) + upper + ts * exp(-(cot_i * cot_i));
    RV lo = R(-1.0), hi = upper;
    RV b = clamp(u * (R(1.0) + upper) - R(1.0), R(-1.0), upper);
    IV active = (IV)(-1);
    for (int it = 0; it < SLOPE_MAXIT && any(active); ++it) {
        RV x = erfinv_r(b);
        RV F = (R(1.0) + b + ts * exp(-x * x)) / norm - u;
        IV go = active & (F != R(0.0));
        IV pos = F > R(0.0);
        hi = (go & pos) ? b : hi;
        lo = (go & ~pos) ? b : lo;
        RV d = (R(1.0) - SQRT_PI_R * ts * x) / norm;
        RV bn = b - F / d;
        RV tol = R(2.0) * EPS_R * MAXR(FABSV(b), R(0.5));
        IV conv = FABSV(bn - b) <= tol;
        bn = (conv | ((bn > lo) & (bn < hi))) ? bn : R(0.5) * (lo + hi);
        IV done = conv | (FABSV(bn - b) <= tol) | ~(hi > lo);
        b = go ? bn : b;
        active = go & ~done;
    }
    b = clamp(b, R(-1.0), upper);
    return erfinv_r(b);
}
#endif

/* sample_h for VW random number pairs. */
INLINE OVL void sample_h(REAL wx, REAL wy, REAL wz, RV u1, RV u2, REAL ax, REAL ay,
                         REAL phx, REAL phy, RV *hx, RV *hy, RV *hz)
{
#if SAMPLING_VNDF && MODEL_GGX
    /* GGX: Dupuy & Benyoub 2023 (spherical caps), as the scalar sample_h. */
    REAL sx = ax * wx, sy = ay * wy;
    REAL inv = R(1.0) / SQRTR(sx * sx + sy * sy + wz * wz);
    REAL wsx = sx * inv, wsy = sy * inv, wsz = wz * inv;
    RV c, s;
    sincos_2pi(u1, &c, &s);
    RV z = (R(1.0) - u2) * (R(1.0) + wsz) - wsz;
    RV st = SQRTV(CLAMPR(R(1.0) - z * z, R(0.0), R(1.0)));
    RV hsx = st * c + wsx, hsy = st * s + wsy, hsz = z + wsz;
    RV vx = ax * hsx, vy = ay * hsy, vz = MAXR(hsz, R(0.0));
    RV in2 = R(1.0) / SQRTV(vx * vx + vy * vy + vz * vz);
    *hx = vx * in2; *hy = vy * in2; *hz = vz * in2;
#elif SAMPLING_VNDF && MODEL_BECKMANN
    /* Beckmann: Jakob 2014, as the scalar sample_h. */
    REAL sx = ax * wx, sy = ay * wy;
    REAL inv = R(1.0) / SQRTR(sx * sx + sy * sy + wz * wz);
    REAL wsx = sx * inv, wsy = sy * inv, wsz = wz * inv;
    REAL sin_i = SQRTR(wsx * wsx + wsy * wsy), cos_i = wsz;
    RV slope_x = beckmann_slope_x(cos_i, sin_i, u1);
    RV slope_y = erfinv_r(R(2.0) * u2 - R(1.0));
    REAL cphi = sin_i > R(0.0) ? wsx / sin_i : R(1.0);
    REAL sphi = sin_i > R(0.0) ? wsy / sin_i : R(0.0);
    RV mx = -(cphi * slope_x - sphi * slope_y) * ax;
    RV my = -(sphi * slope_x + cphi * slope_y) * ay;
    RV in2 = R(1.0) / SQRTV(mx * mx + my * my + R(1.0));
    RV vx = mx * in2, vy = my * in2, vz = in2;
    IV fin = FIN(vx) & FIN(vy) & FIN(vz);
    *hx = fin ? vx : R(0.0); *hy = fin ? vy : R(0.0); *hz = fin ? vz : R(0.0);
#else
    /* phi from the marginal, vector form (docs/math.md 2), as the scalar sample_h. */
    RV c, s;
    sincos_2pi(u1, &c, &s);
    RV cx = phx * c, cy = phy * s;
    RV inv_r = R(1.0) / SQRTV(cx * cx + cy * cy);
    RV cp = cx * inv_r, sp = cy * inv_r;
#if MODEL_BLINN
    RV b = ax * cp * cp + ay * sp * sp;
    RV log_cos = log1p(-u2) / (b + R(2.0));
    RV ct = exp(log_cos);
    RV st = SQRTV(-expm1(R(2.0) * log_cos));
#else
    RV a = cp * cp * (R(1.0) / (ax * ax)) + sp * sp * (R(1.0) / (ay * ay));
#if MODEL_GGX
    RV an = (R(1.0) - u2) * a, m = u2;
#else
    RV an = a, m = -log1p(-u2);
#endif
    RV d = R(1.0) / (an + m);
    RV ct = SQRTV(an * d);
    RV st = FIN(m) ? SQRTV(m * d) : R(1.0);
#endif
    *hx = st * cp; *hy = st * sp; *hz = ct;
#endif
}

/* VW samples per work-item: work-item i takes the samples first + VW i + lane, each with the
 * random numbers of bin_kernel, and stores their bins (sample_one with full = 0, bin_of). */
__kernel void bin_kernel_vec(const REAL wx, const REAL wy, const REAL wz, __constant REAL *P,
                             const ulong key, const ulong first, const uint n_phi, const uint n_z,
                             __global BV *bins)
{
    uint i = get_global_id(0);
    UV idx = (UV)(first + (ulong)VW * (ulong)i) + LANES;
    RV u1 = to_unit(splitmix64(key + (2UL * idx + 1UL) * GAMMA));
    RV u2 = to_unit(splitmix64(key + (2UL * idx + 2UL) * GAMMA));
    RV hx, hy, hz;
    sample_h(wx, wy, wz, u1, u2, P[0], P[1], P[2], P[3], &hx, &hy, &hz);
    RV cos_ih = wx * hx + wy * hy + wz * hz;
    RV vx = R(2.0) * cos_ih * hx - wx, vy = R(2.0) * cos_ih * hy - wy, vz = R(2.0) * cos_ih * hz - wz;
    IV ok = (vz > R(0.0)) & (cos_ih > R(0.0)) & FIN(vx) & FIN(vy) & FIN(vz) & (hz > R(0.0));
    ok = wz > R(0.0) ? ok : (IV)0;
    RV phi = phi_of(vx, vy);
    RV zc = CLAMPR(vz, R(-1.0), R(1.0));
    IV ip = CONVERT_IV(phi * ((REAL)n_phi / TWO_PI_R));
    IV iz = CONVERT_IV((zc + R(1.0)) * (R(0.5) * (REAL)n_z));
    ip = CLAMPR(ip, (IV)0, (IV)(n_phi - 1));
    iz = CLAMPR(iz, (IV)0, (IV)(n_z - 1));
    IV b = iz * (IV)n_phi + ip;
    bins[i] = CONVERT_BV(ok ? b : (IV)(n_phi * n_z));
}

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
