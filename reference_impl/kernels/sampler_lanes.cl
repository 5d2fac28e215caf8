/*
 * The per-sample formulas of the OpenCL sampler, written ONCE for a lane type T and included
 * twice by sampler.cl: with T = REAL (one sample per work-item: bin_kernel, sample_kernel) and
 * with T = RV (VW samples per work-item in OpenCL vector types: bin_kernel_vec).  Both
 * instantiations therefore run the same expressions in the same order (so the same fused
 * multiply-adds), and the scalar kernel is the count-for-count reference of the vector one
 * (tests/reference_impl/test_opencl.py).  The functions are overloaded (OVL) on T.
 *
 * Macros the includer defines (sampler.cl, "instantiations"):
 *   T           per-sample real: REAL or RV
 *   TI          per-sample integer of REAL's width (selection masks, indices): int or IV
 *   TU          per-sample generator state: ulong or UV
 *   CVT_T(x), CVT_TI(x), CVT_TB(x)   conversion to T, TI and the uint lane type (truncating)
 *   SQRT_T(x), FABS_T(x)             sqrt and |x| of T (vectorizing forms, see sampler.cl)
 *   ANY_T(m)    whether any lane of the mask m is set; TRUE_T the all-set mask
 *
 * Writing one body for both: values that depend only on wi and the material stay REAL
 * (uniform over the lanes); comparisons give TI masks (1/0 for a scalar, -1/0 per lane for a
 * vector), combined with &, | and ! (never ~, which is not a logical not of a scalar 1);
 * `m ? a : b` with a mask m is a per-lane select; loops run until no lane is active.
 */

/* ---------------------------------------------------------------- random numbers ------------ */
/* splitmix64 finalizer (Steele, Lea & Flood 2014, "Fast splittable pseudorandom number
 * generators"): stream value k of a generator seeded with `key` is mix(key + k * gamma). */
INLINE OVL TU splitmix64(TU z)
{
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9UL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBUL;
    return z ^ (z >> 31);
}

/* The stream position z1 = key + (2 idx + 1) gamma of sample idx's u1 (u2: z1 + gamma; sample_dir_z). */
INLINE OVL TU stream_z1(ulong key, TU idx) { return key + (2UL * idx + 1UL) * GAMMA; }

/* Conversions between double and 64-bit integer lanes by their bits (docs/math.md 8): AVX2 has no packed
 * double <-> int64 conversion, so LLVM converts such a vector one lane at a time with scalar instructions; these
 * forms are exact and stay vector operations (float's int32 conversions are packed already).  2^52 + m for an
 * integer m in [0, 2^52) has m in its low 52 bits (exponent 0x433).  floor_nn: floor(x) for x in [0, 2^51]
 * (x rounded by adding and subtracting 2^52, then one less where that rounded up; NaN stays NaN); int_of: an
 * integer-valued double in [0, 2^51] as an integer. */
#if USE_DOUBLE
#define TWO52 R(4503599627370496.0)
INLINE OVL T floor_nn(T x) { T r = (x + TWO52) - TWO52; return (r > x) ? r - R(1.0) : r; }
INLINE OVL TW int_of(T k) { return AS_TW(k + TWO52) - (TW)0x4330000000000000L; }
#endif

/* Uniform in [0, 1): the top 53 (double) or 24 (float) bits times 2^-53 / 2^-24, exact (double: the top 27 and
 * the next 26 of them as two doubles, 2^26 hi + lo). */
INLINE OVL T to_unit(TU z)
{
#if USE_DOUBLE
    T hi = AS_T((z >> 37) | 0x4330000000000000UL) - TWO52;
    T lo = AS_T(((z >> 11) & 0x3FFFFFFUL) | 0x4330000000000000UL) - TWO52;
    return (hi * R(67108864.0) + lo) * R(1.1102230246251565e-16);
#else
    return CVT_T(CVT_TB(z >> 40)) * R(5.9604644775390625e-8);
#endif
}

/* ---------------------------------------------------------------- polynomial sin/cos/atan --- */
/* Coefficients: SIN_S, COS_C, ATAN_P in sampler.cl. */
INLINE OVL T poly_sin(T x) { T z = x * x; return x + x * z * SIN_S(z); }
INLINE OVL T poly_cos(T x) { T z = x * x; return R(1.0) - R(0.5) * z + z * z * COS_C(z); }
INLINE OVL T poly_atan_small(T t) { T s = t * t; return t + t * s * ATAN_P(s); }

/* (cos, sin) of psi = 2 pi u for u in [0, 1] with the quadrant taken exactly from u: q = 4u is
 * exact, k = floor(q) the quadrant, f = q - k exact in [0, 1); the angle (pi/2) f is folded to
 * [0, pi/4] via 1 - f (exact).  u = 0.25, 0.5, 0.75 give exactly the axis directions
 * (docs/math.md 7: the vector form must keep psi's quadrant). */
INLINE OVL void sincos_2pi(T u, T *c_out, T *s_out)
{
    T q = u * R(4.0);
#if USE_DOUBLE
    T kf = floor_nn(q);
    TW ki = int_of(kf);
#else
    TI ki = CVT_TI(q);            /* q >= 0: truncation is floor */
    T kf = CVT_T(ki);
#endif
    T f = q - kf;
    TI fold = f > R(0.5);
    T g = fold ? R(1.0) - f : f;
    T a = HALF_PI_R * g;
    T sa = poly_sin(a), ca = poly_cos(a);
    T c = fold ? sa : ca;         /* cos((pi/2) f) */
    T s = fold ? ca : sa;         /* sin((pi/2) f) */
    /* quadrant k = ki & 3 (u = 1 -> k = 4 -> quadrant 0, psi = 2 pi): an odd k rotates (c, s) by
     * pi/2 to (-s, c), k & 2 by pi to (-c, -s).  Independent selects and a multiplication by an
     * exact +-1, not a k == 0/1/2 chain, which LLVM turns into a switch that blocks vectorization. */
    TI odd = (ki & 1) != 0;
#if USE_DOUBLE
    T sg = ((ki & 2) != 0) ? R(-1.0) : R(1.0);
#else
    T sg = CVT_T(1 - (ki & 2));
#endif
    *c_out = sg * (odd ? -s : c);
    *s_out = sg * (odd ? c : s);
}

/* phi = atan2(y, x) mapped to [0, 2 pi) like bsdfcheck.domain.Domain.cell_index, by octant
 * reduction: t = min/max in [0, 1], t > tan(pi/8) folded with atan(t) = pi/4 + atan((t-1)/(t+1))
 * = pi/4 + atan((min - max)/(min + max)). */
INLINE OVL T phi_of(T x, T y)
{
    T ax = FABS_T(x), ay = FABS_T(y);
    T mx = MAXR(ax, ay), mn = MINR(ax, ay);
    TI big = mn > TAN_PI_8_R * mx;
    T tr = (big ? mn - mx : mn) / (big ? mn + mx : mx);  /* one division (both arms are computed) */
    tr = mx > R(0.0) ? tr : R(0.0);
    T a = (big ? QUARTER_PI_R : R(0.0)) + poly_atan_small(tr);  /* atan is odd: tr may be < 0 */
    a = (ay > ax) ? HALF_PI_R - a : a;
    a = (x < R(0.0)) ? PI_R - a : a;
    a = (y < R(0.0)) ? TWO_PI_R - a : a;
    return a;
}

/* ---------------------------------------------------------------- inline exp / log --------- */
/* pocl calls its exp/log/log1p/expm1 out of line (docs/math.md 8): one call halves the throughput
 * of an otherwise vectorized kernel.  These inline forms use only arithmetic, bit casts and
 * selects, so they vectorize.  Error bounds over the stated domain are tested against numpy in
 * tests/reference_impl/test_kernel_math.py (math_kernel in sampler.cl).
 *
 * exp_parts(x, &scale): x = n ln2 + r, |r| <= ln2/2 (Cody & Waite reduction, n rounded to nearest
 * by adding and subtracting 1.5 2^52 (float: 1.5 2^23)), scale = 2^n from the exponent bits, and
 * returns q = expm1(r): double the Taylor polynomial of degree 13 (truncation < 5e-18), float the
 * Cephes expf minimax polynomial (Moshier, Cephes Math Library, expf.c).  Then exp(x) = scale +
 * scale q and expm1(x) = (scale - 1) + scale q (both terms exact or of the result's sign).
 * x is clamped to [EXP_LO, EXP_HI], inside which 2^n is a normal number. */
#if USE_DOUBLE
#define EXP_LO R(-708.0)
#define EXP_HI R(709.0)
#else
#define EXP_LO R(-87.0)
#define EXP_HI R(88.0)
#endif
INLINE OVL T exp_parts(T x, T *scale)
{
    T xc = CLAMPR(x, EXP_LO, EXP_HI);
#if USE_DOUBLE
    T nm = xc * R(1.4426950408889634) + R(6755399441055744.0);
    T n = nm - R(6755399441055744.0);
    T r = (xc - n * R(6.93147180369123816490e-01)) - n * R(1.90821492927058770002e-10);
    T q = r + r * r * (R(0.5) + r * (R(1.6666666666666666e-01) + r * (R(4.1666666666666664e-02) +
          r * (R(8.3333333333333332e-03) + r * (R(1.3888888888888889e-03) + r * (R(1.9841269841269841e-04) +
          r * (R(2.4801587301587302e-05) + r * (R(2.7557319223985893e-06) + r * (R(2.7557319223985888e-07) +
          r * (R(2.5052108385441720e-08) + r * (R(2.0876756987868100e-09) + r * R(1.6059043836821613e-10))))))))))));
    *scale = AS_T((AS_TW(nm) + (TW)1023) << 52);  /* nm = 1.5 2^52 + n: n + 1023 in the low bits */
#else
    T n = (xc * R(1.44269504088896341) + R(12582912.0)) - R(12582912.0);
    T r = (xc - n * R(0.693359375)) + n * R(2.12194440e-4);
    T q = r + r * r * (R(5.0000001201e-1) + r * (R(1.6666665459e-1) + r * (R(4.1665795894e-2) +
          r * (R(8.3334519073e-3) + r * (R(1.3981999507e-3) + r * R(1.9875691500e-4))))));
    *scale = AS_T((CVT_TW(n) + (TW)127) << 23);
#endif
    return q;
}

/* exp(x): 0 below EXP_LO (true value < 1.7e-38 float, 3.3e-308 double), inf above EXP_HI. */
INLINE OVL T exp_i(T x)
{
    T sc;
    T q = exp_parts(x, &sc);
    T y = sc + sc * q;
    y = (x < EXP_LO) ? R(0.0) : y;
    return (x > EXP_HI) ? (T)(INFINITY) : y;
}

/* expm1(x) for x <= 0 (Blinn's theta): (2^n - 1) + 2^n q; -1 below EXP_LO. */
INLINE OVL T expm1_neg_i(T x)
{
    T sc;
    T q = exp_parts(x, &sc);
    T y = (sc - R(1.0)) + sc * q;
    return (x < EXP_LO) ? R(-1.0) : y;
}

/* log(x): x = 2^k m, m in [sqrt(1/2), sqrt(2)) from the bits (subnormals scaled by 2^54, float
 * 2^24, first), f = m - 1.  Double: fdlibm e_log.c (Sun Microsystems 1993): s = f / (2 + f),
 * log(1 + f) = f - (f^2/2 - s (f^2/2 + R(s^2))), R the Remez polynomial Lg1..Lg7 (error < 1 ulp).
 * Float: Cephes logf.c: log(1 + f) = f - f^2/2 + f^3 P(f), P of degree 8.  log(0) = -inf,
 * log(inf) = inf, NaN for x < 0 or NaN. */
INLINE OVL T log_i(T x)
{
#if USE_DOUBLE
    TI sub = x < R(2.2250738585072014e-308);
    T xs = sub ? x * R(18014398509481984.0) : x;
    TW hx = AS_TW(xs);
    TW k = (hx >> 52) - (TW)1023;
    k = sub ? k - (TW)54 : k;
    T m = AS_T((hx & (TW)0x000FFFFFFFFFFFFFL) | (TW)0x3FF0000000000000L);
#else
    TI sub = x < R(1.17549435e-38);
    T xs = sub ? x * R(16777216.0) : x;
    TW hx = AS_TW(xs);
    TW k = (hx >> 23) - (TW)127;
    k = sub ? k - (TW)24 : k;
    T m = AS_T((hx & (TW)0x007FFFFF) | (TW)0x3F800000);
#endif
    TI big = m > R(1.41421356237309504880);
    m = big ? R(0.5) * m : m;
    k = big ? k + (TW)1 : k;
    T f = m - R(1.0);
#if USE_DOUBLE
    T dk = AS_T((k + (TW)2048) | (TW)0x4330000000000000L) - (TWO52 + R(2048.0));  /* k, by its bits (above) */
    T hfsq = R(0.5) * f * f;
    T s = f / (R(2.0) + f);
    T z = s * s, w = z * z;
    T t1 = w * (R(3.999999999940941908e-01) + w * (R(2.222219843214978396e-01) + w * R(1.531383769920937332e-01)));
    T t2 = z * (R(6.666666666666735130e-01) + w * (R(2.857142874366239149e-01) + w * (R(1.818357216161805012e-01) +
          w * R(1.479819860511658591e-01))));
    T rr = t2 + t1;
    T y = dk * R(6.93147180369123816490e-01) - ((hfsq - (s * (hfsq + rr) + dk * R(1.90821492927058770002e-10))) - f);
#else
    T dk = CVT_T(k);
    T z = f * f;
    T p = R(7.0376836292e-2) * f + R(-1.1514610310e-1);
    p = p * f + R(1.1676998740e-1);
    p = p * f + R(-1.2420140846e-1);
    p = p * f + R(1.4249322787e-1);
    p = p * f + R(-1.6668057665e-1);
    p = p * f + R(2.0000714765e-1);
    p = p * f + R(-2.4999993993e-1);
    p = p * f + R(3.3333331174e-1);
    T y = f * z * p + dk * R(-2.12194440e-4) - R(0.5) * z;
    y = f + y + dk * R(0.693359375);
#endif
    y = (x == R(0.0)) ? (T)(-INFINITY) : y;
    y = (x == (T)(INFINITY)) ? (T)(INFINITY) : y;
    return ((x < R(0.0)) | (x != x)) ? (T)(NAN) : y;
}

/* log1p(-u) for u in [0, 1]: log(w), w = 1 - u, plus the first-order correction ((1 - w) - u) / w
 * of w's rounding (zero where u is on the generator's lattice k 2^-53, float 2^-24, where w is
 * exact); -inf at u = 1. */
INLINE OVL T log1m_i(T u)
{
    T w = R(1.0) - u;
    T corr = ((R(1.0) - w) - u) / w;
    return log_i(w) + (w > R(0.0) ? corr : R(0.0));
}

/* log1m_i(u) for u on the generator's lattice (to_unit: k 2^-53, float k 2^-24; lattice a literal at each call):
 * there 1 - u is exact and the correction is +0, so log(1 - u) alone gives the same bits (log_i(1) is +0) without
 * the correction's division; elsewhere (a protocol call's u) log1m_i. */
INLINE OVL T log1m_u(T u, const int lattice)
{
    return lattice ? log_i(R(1.0) - u) : log1m_i(u);
}

/* exp(x) with gradual underflow: below EXP_LO (where exp_i gives 0) exp(x/2)^2 (x/2 exact), so a
 * subnormal result stays nonzero as the library's (D of Beckmann and Blinn: a value that the division by
 * pi ax ay hz^4 or the cosines can bring back to a normal one); 0 below about -1416 (true value < 1e-615). */
INLINE OVL T exp_u_i(T x)
{
    TI low = x < EXP_LO;
    T e = exp_i(low ? R(0.5) * x : x);
    return low ? e * e : e;
}

/* erfc(x) for all x, and exp(-x^2) in *ex (erfc_exp_i; every caller of erfc takes both but one), inline (pocl's
 * erfc is out of line, docs/math.md 8).  Double: one polynomial for every
 * lane, after Shepherd and Laframboise (Math. Comp. 36 (1981) 249-253): for a = |x|, (1 + 2a) exp(a^2) erfc(a) =
 * 1 + P(q), q = (a - 2) / (a + 2) in [-1, 13/15] for a in [0, 28], P of degree 25 (least squares at Chebyshev
 * nodes in 60-digit arithmetic: reference_impl/erfc_fit.py, which prints these lines; |error| < 1e-16), so
 * erfc(a) = exp(-a^2) (1 + P) / (1 + 2a).  exp(-a^2) from a = zt + (a - zt), zt = a with its low 32 bits cleared
 * (zt^2 exact): -zt^2 + (zt - a)(zt + a) split into eh + el exactly (Fast2Sum, |zt^2| >= |(zt - a)(zt + a)|), and
 * exp(eh + el) = exp(eh) (1 + el) to within el^2 / 2 < 1e-32 relative.  erfc(-x) = 2 - erfc(x); 2 below -6, 0
 * from 28 on; below about 1e-308 (|x| > 26.5) 0 where the library gives a subnormal.  Against a 30-digit erfc
 * at most 2.4 ulps (tests/reference_impl/test_kernel_math.py: <= 3); fdlibm's s_erf.c, before, 2.0, but its four
 * rationals were all evaluated per lane (Beckmann's eval 1.3-1.4x as fast with this one).  *ex is that exp(-a^2),
 * 0 from |x| = 28 on (where the split would give inf - inf), more accurate than exp_i(-x * x) (x * x rounded:
 * up to x^2 2^-53 relative).  Float: the Numerical Recipes erfcc (Press et al., 2nd ed., 6.2; fractional error
 * < 1.2e-7), *ex = exp_i(-x * x). */
#if USE_DOUBLE
INLINE OVL T erfc_exp_i(T x, T *ex)
{
    T ax = FABS_T(x);
    T q = (ax - R(2.0)) / (ax + R(2.0));
    T p = R(-6.136967494084041e-09);
    p = p * q + R(-2.1480125061148498e-08); p = p * q + R(6.459901832423714e-09);
    p = p * q + R(1.2758390609972446e-07); p = p * q + R(1.6236670755478113e-07);
    p = p * q + R(-2.0951186747696788e-07); p = p * q + R(-8.517516396873278e-07);
    p = p * q + R(-7.44377660411318e-07); p = p * q + R(1.5111407534413274e-06);
    p = p * q + R(5.252862496806747e-06); p = p * q + R(3.7089049478503567e-06);
    p = p * q + R(-1.3504320762307886e-05); p = p * q + R(-3.642310798320652e-05);
    p = p * q + R(-1.5068209781216233e-06); p = p * q + R(0.00015103917192301288);
    p = p * q + R(0.00020636668078984633); p = p * q + R(-0.0004543408336372334);
    p = p * q + R(-0.0014568138873093906); p = p * q + R(0.0012713389662589011);
    p = p * q + R(0.008722653871690203); p = p * q + R(-0.00803401508243893);
    p = p * q + R(-0.05422000099189519); p = p * q + R(0.16405128003344233);
    p = p * q + R(-0.16603039761529137); p = p * q + R(-0.092763826585746);
    p = p * q + R(0.27697838155252874);
    T zt = AS_T(AS_TW(ax) & (TW)0xFFFFFFFF00000000L);
    T ea = -zt * zt;
    T eb = (zt - ax) * (zt + ax);
    T eh = ea + eb;
    T el = (ea - eh) + eb;
    T ee = exp_i(eh) * (R(1.0) + el);
    *ex = (ax >= R(28.0)) ? R(0.0) : ee;
    T ra = ee * ((R(1.0) + p) / (R(1.0) + R(2.0) * ax));
    T e = (x < R(0.0)) ? R(2.0) - ra : ra;
    e = (x < R(-6.0)) ? R(2.0) : e;
    return (ax >= R(28.0)) ? ((x > R(0.0)) ? R(0.0) : R(2.0)) : e;
}
#else
INLINE OVL T erfc_exp_i(T z, T *ex)
{
    T a = FABS_T(z);
    *ex = exp_i(-z * z);
    T t = R(1.0) / (R(1.0) + R(0.5) * a);
    T p = R(-1.26551223) + t * (R(1.00002368) + t * (R(0.37409196) + t * (R(0.09678418) + t * (R(-0.18628806) +
          t * (R(0.27886807) + t * (R(-1.13520398) + t * (R(1.48851587) + t * (R(-0.82215223) + t * R(0.17087277)))))))));
    T r = t * exp_i(p - a * a);
    return z < R(0.0) ? R(2.0) - r : r;
}
#endif
INLINE OVL T erfc_i(T x) { T ex; return erfc_exp_i(x, &ex); }

/* ---------------------------------------------------------------- distributions ------------- */
/* D(h), Smith Lambda(w) and (1 + Lambda(w)) w_z of each model, one definition for every kernel: the full
 * sample, pdf and eval of the rows (sample_row, pdf_wo, eval_wo) and the pdf of the chi2 / pdf-integral
 * integration (pdf_region_kernel in sampler.cl); the histogram path needs none of them (it only bins).  Every
 * transcendental is inline (exp_u_i, log_i, exp_i, erfc_i), so the vector instantiation does not fall back to
 * pocl's one-lane-at-a-time library calls (docs/math.md 8). */
/* hz^2 times the stretched squared slope of h, (hx/ax)^2 + (hy/ay)^2: the ellipse term of D (GGX and Beckmann,
 * docs/math.md 2); and (ax wx)^2 + (ay wy)^2, wz^2 times Lambda's q (Heitz 2014, eqs. 84, 86). */
INLINE OVL T slope_sq(T hx, T hy, REAL ax, REAL ay) { return (hx / ax) * (hx / ax) + (hy / ay) * (hy / ay); }
INLINE OVL T proj_sq(T wx, T wy, REAL ax, REAL ay) { return (ax * wx) * (ax * wx) + (ay * wy) * (ay * wy); }

#if MODEL_GGX
/* GGX D = 1 / (pi ax ay (hx^2/ax^2 + hy^2/ay^2 + hz^2)^2), component form (docs/math.md 2, 7). */
INLINE OVL T D_of(T hx, T hy, T hz, REAL ax, REAL ay)
{
    T t = slope_sq(hx, hy, ax, ay) + hz * hz;
    return hz > R(0.0) ? R(1.0) / (PI_R * ax * ay * t * t) : R(0.0);
}
#elif MODEL_BECKMANN
/* Beckmann D = exp(-(hx^2/ax^2 + hy^2/ay^2)/hz^2) / (pi ax ay hz^4) (docs/math.md 2); 0 where hz^4
 * underflows (exp(-e) is 0 there too), as the oracle's guard (docs/math.md 7); exp_u_i keeps a subnormal
 * exp(-e) nonzero, as the library's. */
INLINE OVL T D_of(T hx, T hy, T hz, REAL ax, REAL ay)
{
    TI pos = hz > R(0.0);
    T hzs = pos ? hz : R(1.0);
    pos = pos & (hzs * hzs * hzs * hzs > R(0.0));
    T e = slope_sq(hx, hy, ax, ay) / (hzs * hzs);
    return pos ? exp_u_i(-e) / (PI_R * ax * ay * hzs * hzs * hzs * hzs) : R(0.0);
}
#else
/* AS-Blinn norm hz^(B + k), norm = sqrt((ex+2)(ey+2)) / (2 pi), B = (ex hx^2 + ey hy^2)/(hx^2 + hy^2), limit
 * (ex+ey)/2 at the pole (Ashikhmin & Shirley 2000; docs/math.md 2), in one power: k = 0 (a literal at each
 * call) is D, k = 1 the NDF's p(h) = D hz (D hz overflows in D for B -> -2; distributions.AshikhminShirley.pdf_h). */
INLINE OVL T blinn_pow(T hx, T hy, T hz, REAL ex, REAL ey, const int k)
{
    T hx2 = hx * hx, hy2 = hy * hy, s = hx2 + hy2;
    T b = s > R(0.0) ? (ex * hx2 + ey * hy2) / s : R(0.5) * (ex + ey);
    TI pos = hz > R(0.0);
    REAL norm = SQRTR((ex + R(2.0)) * (ey + R(2.0))) / TWO_PI_R;
    return pos ? norm * exp_u_i((k ? b + R(1.0) : b) * log_i(pos ? hz : R(1.0))) : R(0.0);
}

INLINE OVL T D_of(T hx, T hy, T hz, REAL ex, REAL ey) { return blinn_pow(hx, hy, hz, ex, ey, 0); }
#endif

#if MODEL_GGX
/* GGX Lambda = (sqrt(1 + q) - 1)/2 = q / (2 (sqrt(1 + q) + 1)), q = (ax^2 wx^2 + ay^2 wy^2)/wz^2
 * (Heitz 2014, eq. 86; docs/math.md 3). */
INLINE OVL T lambda_of(T wx, T wy, T wz, REAL ax, REAL ay)
{
    T q = proj_sq(wx, wy, ax, ay) / (wz * wz);
    return q / (R(2.0) * (SQRT_T(R(1.0) + q) + R(1.0)));
}
/* (1 + Lambda) wz = (wz + sqrt(wz^2 + ax^2 wx^2 + ay^2 wy^2)) / 2 (Heitz 2014, eq. 86). */
INLINE OVL T one_plus_lambda_cos(T wx, T wy, T wz, REAL ax, REAL ay)
{
    T s2 = proj_sq(wx, wy, ax, ay);
    return R(0.5) * (wz + SQRT_T(wz * wz + s2));
}
#else
/* Beckmann Lambda: a = 1/sqrt(q), Lambda = -erfc(a)/2 + exp(-a^2)/(2 a sqrt(pi)) (Heitz 2014,
 * eq. 84); AS-Blinn uses it with ax,y = sqrt(2/(e+2)) (docs/math.md 3). */
INLINE OVL T lambda_of(T wx, T wy, T wz, REAL ax, REAL ay)
{
    T q = proj_sq(wx, wy, ax, ay) / (wz * wz);
    T a = R(1.0) / SQRT_T(q);
    T e;
    T lam = R(-0.5) * erfc_exp_i(a, &e) + e / (R(2.0) * a * SQRT_PI_R);
    return q > R(0.0) ? MAXR(lam, R(0.0)) : R(0.0);
}
/* (1 + Lambda) wz = wz erfc(-a)/2 + s exp(-a^2)/(2 sqrt(pi)), a = wz/s (Heitz 2014, eq. 84; 1 + erf(a) =
 * erfc(-a)). */
INLINE OVL T one_plus_lambda_cos(T wx, T wy, T wz, REAL ax, REAL ay)
{
    T s = SQRT_T(proj_sq(wx, wy, ax, ay));
    T a = s > R(0.0) ? wz / s : (T)(INFINITY);
    T e;
    T ef = erfc_exp_i(-a, &e);
    T tail = s > R(0.0) ? s * e / (R(2.0) * SQRT_PI_R) : R(0.0);
    return wz * R(0.5) * ef + tail;
}
#endif

/* ---------------------------------------------------------------- Beckmann visible slopes --- */
#if MODEL_BECKMANN && SAMPLING_VNDF
/* Giles 2010, "Approximating the erfinv function": the single-precision polynomial (relative error
 * ~4e-7), unrefined; the float32 slope_y_of and the start of beckmann_slope_x. */
INLINE OVL T erfinv_poly(T b)
{
    T w = -log_i((R(1.0) - b) * (R(1.0) + b));
    T p = (w < R(5.0)) ? ERFINV_CENTRAL(w - R(2.5)) : ERFINV_TAIL(SQRT_T(w) - R(3.0));
    return p * b;
}

/* The y-slope erfinv(2 u - 1) of u in [0, 1] (-inf at u = 0, inf at u = 1).
 * Double: Phi^-1(u) / sqrt(2) by Wichura 1988, "Algorithm AS 241: The Percentage Points of the
 * Normal Distribution" (PPND16, relative error about 1e-16): a rational function of q = u - 1/2 for
 * |q| <= 0.425, else of r = sqrt(-log(min(u, 1 - u))) - 1.6 (r <= 5) or r - 5, all from b = 2 u - 1
 * (q = b / 2, min(u, 1 - u) = (1 -+ b) / 2, exact), so the tails keep their relative accuracy down to
 * u = 2^-53 and the result is erfinv of the same b as the oracle's.  The three rationals share one
 * division (numerator and denominator selected per lane).
 * Float: Giles 2010, "Approximating the erfinv function", the single-precision polynomial of
 * b = 2 u - 1 (relative error ~4e-7; b is exact on the generator's lattice). */
#if USE_DOUBLE
#define AS241_A(r) (R(3.3871328727963666080e0) + (r) * (R(1.3314166789178437745e+2) + (r) * \
    (R(1.9715909503065514427e+3) + (r) * (R(1.3731693765509461125e+4) + (r) * (R(4.5921953931549871457e+4) + \
    (r) * (R(6.7265770927008700853e+4) + (r) * (R(3.3430575583588128105e+4) + (r) * R(2.5090809287301226727e+3))))))))
#define AS241_B(r) (R(1.0) + (r) * (R(4.2313330701600911252e+1) + (r) * (R(6.8718700749205790830e+2) + (r) * \
    (R(5.3941960214247511077e+3) + (r) * (R(2.1213794301586595867e+4) + (r) * (R(3.9307895800092710610e+4) + \
    (r) * (R(2.8729085735721942674e+4) + (r) * R(5.2264952788528545610e+3))))))))
#define AS241_C(r) (R(1.42343711074968357734e0) + (r) * (R(4.63033784615654529590e0) + (r) * \
    (R(5.76949722146069140550e0) + (r) * (R(3.64784832476320460504e0) + (r) * (R(1.27045825245236838258e0) + \
    (r) * (R(2.41780725177450611770e-1) + (r) * (R(2.27238449892691845833e-2) + (r) * R(7.74545014278341407640e-4))))))))
#define AS241_D(r) (R(1.0) + (r) * (R(2.05319162663775882187e0) + (r) * (R(1.67638483018380384940e0) + (r) * \
    (R(6.89767334985100004550e-1) + (r) * (R(1.48103976427480074590e-1) + (r) * (R(1.51986665636164571966e-2) + \
    (r) * (R(5.47593808499534494600e-4) + (r) * R(1.05075007164441684324e-9))))))))
#define AS241_E(r) (R(6.65790464350110377720e0) + (r) * (R(5.46378491116411436990e0) + (r) * \
    (R(1.78482653991729133580e0) + (r) * (R(2.96560571828504891230e-1) + (r) * (R(2.65321895265761230930e-2) + \
    (r) * (R(1.24266094738807843860e-3) + (r) * (R(2.71155556874348757815e-5) + (r) * R(2.01033439929228813265e-7))))))))
#define AS241_F(r) (R(1.0) + (r) * (R(5.99832206555887937690e-1) + (r) * (R(1.36929880922735805310e-1) + (r) * \
    (R(1.48753612908506148525e-2) + (r) * (R(7.86869131145613259100e-4) + (r) * (R(1.84631831751005468180e-5) + \
    (r) * (R(1.42151175831644588870e-7) + (r) * R(2.04426310338993978564e-15))))))))
#endif
INLINE OVL T slope_y_of(T u)
{
#if USE_DOUBLE
    T b = R(2.0) * u - R(1.0);   /* rounded as the oracle's erfinv(2 u - 1); exact on the generator's lattice */
    T q = R(0.5) * b;
    T rc = R(0.180625) - q * q;
    T rt = SQRT_T(-log_i(R(0.5) * (q < R(0.0) ? R(1.0) + b : R(1.0) - b)));  /* 1 -+ b exact for |b| >= 1/2 */
    TI mid = FABS_T(q) <= R(0.425), far = rt > R(5.0);
    T r1 = rt - R(1.6), r2 = rt - R(5.0);
    T num = mid ? q * AS241_A(rc) : (far ? AS241_E(r2) : AS241_C(r1));
    T den = mid ? AS241_B(rc) : (far ? AS241_F(r2) : AS241_D(r1));
    T x = num / den;
    x = (!mid & (q < R(0.0))) ? -x : x;
    x = x * R(0.70710678118654752440);
#else
    T b = R(2.0) * u - R(1.0);
    T x = erfinv_poly(b);
#endif
    x = (u <= R(0.0)) ? (T)(-INFINITY) : x;
    return (u >= R(1.0)) ? (T)(INFINITY) : x;
}

/* Visible standard-Beckmann x-slope (Jakob 2014, "An Improved Visible Normal Sampling Routine for
 * the Beckmann Distribution"; docs/math.md 2): with c = cot theta_i, t = tan theta_i, s = t/sqrt(pi),
 * the density ~ (c - x) exp(-x^2) on x < c has the (unnormalized) CDF
 * N(x) = erfc(-x) + s exp(-x^2), total norm = N(c) = 1 + erf(c) + s exp(-c^2), N'(x) =
 * 2/sqrt(pi) exp(-x^2) (1 - t x).  Solve N(x) = u norm for the slope x itself by SLOPE_NEWTON
 * Newton steps, a fixed count (every lane takes the same steps: no data-dependent loop):
 *  - u <= 1/2 on log N(x) = log(u norm), u > 1/2 on log Q(x) = log((1 - u) norm) with the upper
 *    tail Q = norm - N = (erfc(x) - erfc(c)) + (s exp(-c^2) - s exp(-x^2)), both from one erfc call
 *    (exact tails: Q = erfc(x) at normal incidence).  N and Q are log-concave (the CDF and
 *    survival function of a log-concave density), so Newton on their logs converges monotonically
 *    after at most one overshoot, and quadratically; a step at or past c goes half way to c.
 *  - start: Jakob's b0 = erf(c) - (1 + erf(c)) erf(sqrt(-log u)) (exact at grazing), x0 =
 *    erfinv_poly(b0); for u > 1/2 at least c - sqrt((1 - u) norm / (s exp(-c^2))), the root of Q's
 *    quadratic lower bound s exp(-c^2) (c - x)^2 (exp(-z^2) >= exp(-c^2) on [x, c] for x >= -c),
 *    and within the bounds of the root for u in [2^-53, 1 - 2^-53] (float: 2^-24): Q(x) < erfc(x)
 *    and norm >= 1 give x < erfcinv(2^-53) = 5.86 (float: erfcinv(2^-24) = 3.80) = SLOPE_XMAX;
 *    N(x) / norm <= 2.7 exp(-x^2) for x <= -1 gives x > -sqrt(ln 2.7 + 53 ln 2) = -6.14 (float:
 *    -4.19) > SLOPE_XMIN.
 * Exact grazing (t infinite) takes t = s = 0, as distributions._beckmann_visible_slope_x; u = 0
 * gives -inf (a failed sample).  With t = 0 and c finite (tan theta_i overflowed: c < 1e-307) the density
 * exp(-x^2) does not vanish at c, so Q is linear in c - x there and Newton on log Q crawls away from c
 * (~1e-3 left after the fixed steps): every u takes the lower side, where N is smooth up to c and no tail
 * is lost (N(c) = norm = 1).  N and N' are scaled by w = 1/(1 + t) (t x overflows for t > 1.8e308/6.2,
 * cos theta_i below ~3e-308; the Newton step and log(N/target) are ratios, unchanged).
 * erfc, exp and log are the inline erfc_i, exp_i, log_i (erf = 1 - erfc: only in the start and the
 * normalization 1 + erf(c), where its absolute error of 1 ulp of 1 is that of the sum).
 * cos_i, sin_i are per lane (a wi per row: sample_h_row, through vndf_h) or one value (slope_kernel). */
INLINE OVL T beckmann_slope_x(T cos_i, T sin_i, T u)
{
    T tan_i = cos_i > R(0.0) ? sin_i / cos_i : (T)(INFINITY);
    T cot_i = sin_i > R(0.0) ? cos_i / sin_i : (T)(INFINITY);
    T tt = FIN(tan_i) ? tan_i : R(0.0);
    T ts = tt / SQRT_PI_R;
    T ecc;
    T erfc_c = erfc_exp_i(cot_i, &ecc);
    T upper = R(1.0) - erfc_c;
    T ec = ts * ecc;
    T norm = R(1.0) + upper + ec;
    TI lower = (u <= R(0.5)) | ((tt == R(0.0)) & (cot_i < R(1.0)));
    T tgt = (lower ? u : R(1.0) - u) * norm;
    T w = R(1.0) / (R(1.0) + tt), tw = tt * w, tsw = ts * w;  /* the scale w = 1/(1 + t) (above) */
    T tgtw = tgt * w, ecw = ec * w, erfc_cw = erfc_c * w;
    T b0 = upper - (R(1.0) + upper) * (R(1.0) - erfc_i(SQRT_T(-log_i(u))));
    T x = erfinv_poly(b0);
    /* within the bounds of the root (above); b0 = -1 (u < ~1e-16, erfinv_poly(-1) is inf or NaN) -> XMIN */
    x = MINR(((b0 > R(-1.0)) & (x > SLOPE_XMIN)) ? x : SLOPE_XMIN, SLOPE_XMAX);
    T xl = cot_i - SQRT_T(tgt / ec);  /* not finite where ec = 0 (then unused) */
    x = (!lower & FIN(xl) & ((xl > x) | (x >= cot_i))) ? xl : x;
    for (int k = 0; k < SLOPE_NEWTON; ++k) {
        T e;
        T ef = erfc_exp_i(lower ? -x : x, &e);
        T m = lower ? ef * w + tsw * e : (ef * w - erfc_cw) + (ecw - tsw * e);
        T d = TWO_OVER_SQRT_PI_R * e * (w - tw * x);
        T g = log_i(m / tgtw);
        T xn = x - (lower ? g : -g) * m / d;
        xn = (xn < cot_i) ? xn : R(0.5) * (x + cot_i);
        x = FIN(xn) ? xn : x;
    }
    return (u > R(0.0)) ? x : (T)(-INFINITY);
}

/* The slopes from the host's table ST for this wi (reference_impl/slope_table.py; docs/math.md 8).  A row
 * per interval of v = min(u, 1 - u) (1 - u exact for u >= 1/2): v's octave e = -SLOPE_E .. -2 and its top
 * SLOPE_M mantissa bits give the row j, the remaining mantissa bits as a fraction t in [0, 1) (exact, no
 * logarithm), and the slope is sum_k ST[row SLOPE_K + k] (t - 1/2)^k by Horner (a gather per coefficient).
 * v = 1/2 is t = 1 of the last row; v < 2^-SLOPE_E (never drawn by the generator, whose u > 0 are >=
 * 2^-SLOPE_E) takes the first row's start.  Rows 0 .. J - 1: the x-slope for u <= 1/2 (N(x) = v norm),
 * J .. 2J - 1: for u > 1/2 (Q(x) = v norm), 2J .. 3J - 1: the y-slope erfinv(2 v - 1), odd about u = 1/2
 * (J = SLOPE_J). */
INLINE OVL T slope_tab(__global const REAL *ST, T u, TW side, TI lower)
{
    T v = lower ? u : R(1.0) - u;
    TW bits = AS_TW(v);
    TW j = (bits >> (SLOPE_MANT - SLOPE_M)) - (TW)(((long)SLOPE_BIAS - SLOPE_E) << SLOPE_M);
#if USE_DOUBLE  /* the bits as 1 + t's mantissa (above) */
    T t = AS_T(((bits & (TW)((1L << (SLOPE_MANT - SLOPE_M)) - 1L)) << SLOPE_M) | (TW)0x3FF0000000000000L) - R(1.0);
#else
    T t = CVT_T(bits & (TW)((1L << (SLOPE_MANT - SLOPE_M)) - 1L)) * (R(1.0) / (REAL)(1L << (SLOPE_MANT - SLOPE_M)));
#endif
    t = (j >= (TW)SLOPE_J) ? R(1.0) : t;
    t = (j < (TW)0) ? R(0.0) : t;
    j = CLAMPR(j, (TW)0, (TW)(SLOPE_J - 1));
    TW row = (j + side) * (TW)SLOPE_K;
    T s = t - R(0.5);
    T x = GATHER_T(ST, row + (TW)(SLOPE_K - 1));
    for (int k = SLOPE_K - 2; k >= 0; --k)
        x = x * s + GATHER_T(ST, row + (TW)k);
    return x;
}

/* x-slope (as beckmann_slope_x); u = 0 gives -inf. */
INLINE OVL T beckmann_slope_x_tab(__global const REAL *ST, T u)
{
    TI lower = u <= R(0.5);
    T x = slope_tab(ST, u, lower ? (TW)0 : (TW)SLOPE_J, lower);
    return (u > R(0.0)) ? x : (T)(-INFINITY);
}

/* y-slope erfinv(2 u - 1) (as slope_y_of); -inf at u = 0, inf at u = 1. */
INLINE OVL T slope_y_tab(__global const REAL *ST, T u)
{
    TI lower = u <= R(0.5);
    T y = slope_tab(ST, u, (TW)(2 * SLOPE_J), lower);
    y = lower ? y : -y;
    y = (u <= R(0.0)) ? (T)(-INFINITY) : y;
    return (u >= R(1.0)) ? (T)(INFINITY) : y;
}
#endif

/* ---------------------------------------------------------------- microfacet normal --------- */
#if MODEL_BLINN
/* The AS-Blinn normal for (u1, u2), exponents ex, ey, phi scales phx, phy = sqrt(ey+2), sqrt(ex+2)
 * (docs/math.md 2): (cos phi, sin phi) = normalize(phx cos psi, phy sin psi) (the marginal, vector form);
 * cos(theta) = (1 - u2)^(1/(B+2)) = exp(log_cos), B = ex cos^2 phi + ey sin^2 phi, and sin from -expm1:
 * sin^2 = 1 - cos^2 = -(cos - 1)(cos + 1) (docs/math.md 7).  Both exp and expm1 of log_cos from one
 * exp_parts.  exact_cos (a literal at each call): cos = exp(log_cos) to its own rounding, with gradual
 * underflow as exp_u_i (the protocol sample: bsdf.ConductorBSDF.sample's np.exp, whose cos down to
 * subnormals decides wo_z = 2 (wi.h) h_z - wi_z > 0 at wi_z -> 0, docs/math.md 8); else cos = 1 + expm1,
 * absolute error 1e-16 (the histogram path, kept bit for bit: its cos below 1e-16 gives wo_z < 0 for any
 * wi_z >= 1e-16 either way). */
INLINE OVL void blinn_h(T u1, T u2, REAL ex, REAL ey, REAL phx, REAL phy, const int exact_cos,
                        const int lattice, T *hx, T *hy, T *hz)
{
    T c, s;
    sincos_2pi(u1, &c, &s);
    T cx = phx * c, cy = phy * s;
    T inv_r = R(1.0) / SQRT_T(cx * cx + cy * cy);  /* one division for both components */
    T cp = cx * inv_r, sp = cy * inv_r;
    T b = ex * cp * cp + ey * sp * sp;
    T log_cos = log1m_u(u2, lattice) / (b + R(2.0));
    T em1, ct;
    if (exact_cos) {
        TI low = log_cos < EXP_LO;
        T xl = low ? R(0.5) * log_cos : log_cos;  /* exp(x) = exp(x/2)^2 below EXP_LO (exp_u_i) */
        T sc;
        T q = exp_parts(xl, &sc);
        T e = (xl < EXP_LO) ? R(0.0) : sc + sc * q;
        ct = low ? e * e : e;
        em1 = low ? R(-1.0) : (sc - R(1.0)) + sc * q;  /* expm1_neg_i(log_cos) */
    } else {
        em1 = expm1_neg_i(log_cos);            /* cos(theta) - 1 */
        ct = R(1.0) + em1;
    }
    T st = SQRT_T(-em1 * (R(2.0) + em1));
    *hx = st * cp; *hy = st * sp; *hz = ct;
}
#endif

#if SAMPLING_VNDF
/* wi stretched to the configuration of unit roughness, ws = normalize(ax wx, ay wy, wz) (Heitz 2014,
 * section 5; docs/math.md 2), and its sin theta and (cos phi, sin phi) ((1, 0) at normal incidence): the
 * per-wi quantities of vndf_h.  One wi (sample_h): REAL, once, broadcast; a wi per row (sample_h_row): T. */
INLINE OVL void stretch_wi(T wx, T wy, T wz, REAL ax, REAL ay, T *wsx, T *wsy, T *wsz)
{
    T sx = ax * wx, sy = ay * wy;
    T inv = R(1.0) / SQRT_T(sx * sx + sy * sy + wz * wz);
    *wsx = sx * inv; *wsy = sy * inv; *wsz = wz * inv;
}

INLINE OVL void stretched_azimuth(T wsx, T wsy, T *sin_i, T *cphi, T *sphi)
{
    T st = SQRT_T(wsx * wsx + wsy * wsy);
    TI sp = st > R(0.0);
    *sin_i = st; *cphi = sp ? wsx / st : R(1.0); *sphi = sp ? wsy / st : R(0.0);
}

/* The visible normal for the stretched wi (ws; Beckmann: sin_i, cphi, sphi of stretched_azimuth) and (u1, u2),
 * per lane or broadcast, returned unnormalized (sample_h).
 * slopes (Beckmann; a literal at each call): 0, a wi per row (sample_h_row): the x-slope by Newton
 * (beckmann_slope_x), the y-slope by AS 241 (slope_y_of); 1, the histogram path: both slopes from the host's
 * table ST for its fixed wi; 2, the protocol sample with one wi: the x-slope from the table, the y-slope by
 * AS 241 (slope_y_of rounds b = 2 u - 1 as the oracle's erfinv(2 u - 1) does; the table's y-slope, that of the
 * exact 2 u - 1, differs by that rounding off the generator's lattice: 2e-6 at u = 1e-12; docs/math.md 8). */
INLINE OVL void vndf_h(T wsx, T wsy, T wsz, T sin_i, T cphi, T sphi, T u1, T u2, REAL ax, REAL ay,
                       __global const REAL *ST, const int slopes, T *hx, T *hy, T *hz)
{
#if MODEL_GGX
    /* Dupuy & Benyoub 2023, "Sampling Visible GGX Normals with Spherical Caps": the spherical cap
     * z in [-ws_z, 1], plus ws, unstretched to (ax hs_x, ay hs_y, max(hs_z, 0)), not normalized */
    T c, s;
    sincos_2pi(u1, &c, &s);
    T z = (R(1.0) - u2) * (R(1.0) + wsz) - wsz;
    T st = SQRT_T(CLAMPR(R(1.0) - z * z, R(0.0), R(1.0)));
    T hsx = st * c + wsx, hsy = st * s + wsy, hsz = z + wsz;
    *hx = ax * hsx; *hy = ay * hsy; *hz = MAXR(hsz, R(0.0));
#else
    /* Jakob 2014: the visible standard-Beckmann slopes, rotated by wi's phi and unstretched */
    T slope_x = slopes ? beckmann_slope_x_tab(ST, u1) : beckmann_slope_x(wsz, sin_i, u1);
    T slope_y = slopes == 1 ? slope_y_tab(ST, u2) : slope_y_of(u2);
    T mx = -(cphi * slope_x - sphi * slope_y) * ax;
    T my = -(sphi * slope_x + cphi * slope_y) * ay;
    /* h = normalize(-slope_x, -slope_y, 1) (Heitz 2014, section 5), left as (mx, my, 1) */
    TI fin = FIN(mx) & FIN(my);
    /* infinite slope: a horizon microfacet, pdf 0 (failed sample), as the oracle */
    *hx = fin ? mx : R(0.0); *hy = fin ? my : R(0.0); *hz = fin ? R(1.0) : R(0.0);
#endif
}
#elif !MODEL_BLINN
/* GGX and Beckmann NDF normal: with (cos phi, sin phi) = normalize(ax cos psi, ay sin psi) and
 * A(phi) = cos^2 phi / ax^2 + sin^2 phi / ay^2 = 1 / (ax^2 cos^2 psi + ay^2 sin^2 psi), the slope
 * tan(theta) (cos phi, sin phi) = sqrt(t / A) (cos phi, sin phi) is sqrt(t) (ax cos psi, ay sin psi),
 * t = tan^2(theta) A = u2 / (1 - u2) (GGX) or -log(1 - u2) (Beckmann, log1p) (docs/math.md 2), and
 * h = normalize(tan(theta) cos phi, tan(theta) sin phi, 1), left unnormalized:
 * GGX (sqrt(u2) ax cos psi, sqrt(u2) ay sin psi, sqrt(1 - u2)), Beckmann (sqrt(t) ax cos psi,
 * sqrt(t) ay sin psi, 1). */
INLINE OVL void ndf_h(T u1, T u2, REAL ax, REAL ay, const int lattice, T *hx, T *hy, T *hz)
{
    T c, s;
    sincos_2pi(u1, &c, &s);
#if MODEL_GGX
    T r = SQRT_T(u2);
    *hx = r * (ax * c); *hy = r * (ay * s); *hz = SQRT_T(R(1.0) - u2);
#else
    T t = -log1m_u(u2, lattice);
    T r = SQRT_T(t);
    TI fin = FIN(t);  /* t = inf (u2 = 1): the horizon, a failed sample */
    *hx = fin ? r * (ax * c) : R(0.0); *hy = fin ? r * (ay * s) : R(0.0); *hz = fin ? R(1.0) : R(0.0);
#endif
}
#endif

/* Sample a microfacet normal for one incident (wx, wy, wz), uniform over the lanes, and (u1, u2); ax, ay:
 * roughness (Blinn: exponents), phx, phy: the NDF phi scales (see OpenCLSampler._param_array); slopes: of
 * vndf_h (1 or 2; other models ignore it); lattice: u2 from the generator (log1m_u; NDF and Blinn).
 * Returns a positive multiple v = |v| h of the unit normal h: GGX and Beckmann leave it unnormalized, which
 * saves a square root and a division per sample (reflect_v takes v as it is, sample_row normalizes it for D
 * and the pdf); Blinn returns h itself.  v_z > 0 exactly where h_z > 0; a failed normal (infinite slope) is
 * v = 0.  VNDF: the per-wi quantities in REAL, once. */
INLINE OVL void sample_h(REAL wx, REAL wy, REAL wz, T u1, T u2, REAL ax, REAL ay,
                         REAL phx, REAL phy, __global const REAL *ST, const int slopes, const int lattice,
                         T *hx, T *hy, T *hz)
{
#if SAMPLING_VNDF
    REAL wsx, wsy, wsz, sin_i, cphi, sphi;
    stretch_wi(wx, wy, wz, ax, ay, &wsx, &wsy, &wsz);
    stretched_azimuth(wsx, wsy, &sin_i, &cphi, &sphi);
    vndf_h((T)(wsx), (T)(wsy), (T)(wsz), (T)(sin_i), (T)(cphi), (T)(sphi), u1, u2, ax, ay, ST, slopes,
           hx, hy, hz);
#elif MODEL_BLINN
    blinn_h(u1, u2, ax, ay, phx, phy, 0, lattice, hx, hy, hz);
#else
    ndf_h(u1, u2, ax, ay, lattice, hx, hy, hz);
#endif
}

/* ---------------------------------------------------------------- reflection and bins ------- */
/* wo = 2 (wi.h) h - wi (docs/math.md 2) for h = v / |v|, written for the unnormalized v of sample_h
 * as wo = (2 (wi.v) / (v.v)) v - wi (one division, no square root), and whether the sample is valid
 * as far as the directions go: wi_z > 0, wo_z > 0, wi.h > 0 (wi.v > 0) and wo finite.  wi per lane (sample_row)
 * or one wi broadcast (sample_dir_z). */
INLINE OVL TI reflect_v(T wx, T wy, T wz, T hx, T hy, T hz, T *ox, T *oy, T *oz)
{
    T c = wx * hx + wy * hy + wz * hz;
#if MODEL_BLINN
    T k = R(2.0) * c;  /* Blinn's sample_h is unit: wo = 2 (wi.h) h - wi, no division */
#else
    T k = R(2.0) * c / (hx * hx + hy * hy + hz * hz);
#endif
    T vx = k * hx - wx, vy = k * hy - wy, vz = k * hz - wz;
    TI ok = (vz > R(0.0)) & (c > R(0.0)) & FIN(vx) & FIN(vy) & FIN(vz);
    *ox = vx; *oy = vy; *oz = vz;
    return (wz > R(0.0)) & ok;
}

/* Uniform (phi, z) bin of a direction (flat index iz * n_phi + iphi as Domain.cell_index). */
INLINE OVL TI bin_of(T ox, T oy, T oz, uint n_phi, uint n_z)
{
    T phi = phi_of(ox, oy);
    T zc = CLAMPR(oz, R(-1.0), R(1.0));
#if USE_DOUBLE
    TI ip = int_of(floor_nn(phi * ((REAL)n_phi / TWO_PI_R)));  /* >= 0: floor is the truncation */
    TI iz = int_of(floor_nn((zc + R(1.0)) * (R(0.5) * (REAL)n_z)));
#else
    TI ip = CVT_TI(phi * ((REAL)n_phi / TWO_PI_R));
    TI iz = CVT_TI((zc + R(1.0)) * (R(0.5) * (REAL)n_z));
#endif
    ip = CLAMPR(ip, (TI)0, (TI)(n_phi - 1));
    iz = CLAMPR(iz, (TI)0, (TI)(n_z - 1));
    return iz * (TI)n_phi + ip;
}

/* The histogram path: sample `idx` of the generator `key` (u1, u2 its stream values 2 idx + 1,
 * 2 idx + 2: splitmix64 of z1 = key + (2 idx + 1) gamma and of z1 + gamma; the _z forms take z1, which
 * the vector kernels step from lane to lane by constants instead of two 64-bit multiplies per lane), reflected (sample_dir: the direction and whether it is valid) and binned
 * (bin_sample, uniform cells; the edge kernels of sampler.cl bin by search); n_phi n_z for a failed sample: wi_z <= 0, wo_z <= 0,
 * wi.h <= 0, non-finite wo, or h_z <= 0 (where D(h) = 0; D > 0 elsewhere because the sampled h
 * never underflows D, so pdf > 0 exactly where this says valid). */
INLINE OVL TI sample_dir_z(REAL wx, REAL wy, REAL wz, __constant REAL *P, __global const REAL *ST, TU z1,
                           T *vx, T *vy, T *vz)
{
    T u1 = to_unit(splitmix64(z1));
    T u2 = to_unit(splitmix64(z1 + GAMMA));
    T hx, hy, hz;
    sample_h(wx, wy, wz, u1, u2, P[0], P[1], P[2], P[3], ST, 1, 1, &hx, &hy, &hz);  /* the generator's u */
    return reflect_v((T)(wx), (T)(wy), (T)(wz), hx, hy, hz, vx, vy, vz) & (hz > R(0.0));
}

/* sample_dir_z with the generator position from the sample index: z1 = key + (2 idx + 1) gamma. */
INLINE OVL TI sample_dir(REAL wx, REAL wy, REAL wz, __constant REAL *P, __global const REAL *ST, ulong key,
                         TU idx, T *vx, T *vy, T *vz)
{
    return sample_dir_z(wx, wy, wz, P, ST, stream_z1(key, idx), vx, vy, vz);
}

INLINE OVL TI bin_sample_z(REAL wx, REAL wy, REAL wz, __constant REAL *P, __global const REAL *ST, TU z1,
                           uint n_phi, uint n_z)
{
    T vx, vy, vz;
    TI ok = sample_dir_z(wx, wy, wz, P, ST, z1, &vx, &vy, &vz);
    TI b = bin_of(vx, vy, vz, n_phi, n_z);
    return ok ? b : (TI)(n_phi * n_z);
}

INLINE OVL TI bin_sample(REAL wx, REAL wy, REAL wz, __constant REAL *P, __global const REAL *ST, ulong key,
                         TU idx, uint n_phi, uint n_z)
{
    return bin_sample_z(wx, wy, wz, P, ST, stream_z1(key, idx), n_phi, n_z);
}

/* ---------------------------------------------------------------- pdf, eval, sample --------- */
/* pdf, eval and the full sample with wi a T (bsdf.ConductorBSDF.pdf, .eval, .sample): the reference adapter's
 * protocol calls of rows that each have their own wi (OpenCLSampler.sample, .pdf, .eval: VW rows per work-item
 * in the *_vec kernels of sampler.cl, the rows that do not fill a vector in the scalar instantiation, with the
 * same expressions) and, with T = REAL, the pdf of the chi2 / pdf-integral integration (pdf_region_kernel). */

/* h = normalize(wi + wo), 0 where wi = -wo (docs/math.md 2). */
INLINE OVL void half_of(T wx, T wy, T wz, T ox, T oy, T oz, T *hx, T *hy, T *hz)
{
    T sx = wx + ox, sy = wy + oy, sz = wz + oz;
    T nn = SQRT_T(sx * sx + sy * sy + sz * sz);
    TI pos = nn > R(0.0);
    *hx = pos ? sx / nn : R(0.0);
    *hy = pos ? sy / nn : R(0.0);
    *hz = pos ? sz / nn : R(0.0);
}

/* The BRDF at unit h with d = D(h) and lam_i = Lambda(wi): f = F D G2 / (4 |cos_i| |cos_o|)
 * (Walter et al. 2007, eq. 20), G2 = chi+(wi.h) chi+(wo.h) / (1 + Lambda(wi) + Lambda(wo)) (Heitz 2014);
 * 0 where G2 = 0. */
INLINE OVL T brdf_of(T wx, T wy, T wz, T ox, T oy, T oz, T hx, T hy, T hz, T d, T lam_i, __constant REAL *P)
{
    TI vis = ((wx * hx + wy * hy + wz * hz) > R(0.0)) & ((ox * hx + oy * hy + oz * hz) > R(0.0));
    T g = vis ? R(1.0) / (R(1.0) + lam_i + lambda_of(ox, oy, oz, P[4], P[5])) : R(0.0);
    T f = P[6] * d * g / (R(4.0) * FABS_T(wz) * FABS_T(oz));
    return g > R(0.0) ? f : R(0.0);
}

/* p(wo) = p(h) / (4 |wi.h|) at the unit normal h, c = wi.h, with p(h) = D(h) h_z (NDF; Blinn as norm
 * h_z^(B+1) in one power, blinn_pow) or max(0, wi.h) D(h) / ((1 + Lambda(wi)) wi_z) (VNDF, Heitz 2014)
 * (docs/math.md 2); denom = (1 + Lambda(wi)) wi_z (VNDF; unused otherwise); *d = D(h) (Blinn: p(h) / h_z,
 * p(h) >= min(1, 2^-53) for a sampled h: no underflow; docs/math.md 2).  pdf_wo and sample_row. */
INLINE OVL T pdf_of_h(T c, T hx, T hy, T hz, __constant REAL *P, T denom, T *d)
{
#if MODEL_BLINN
    T ph = blinn_pow(hx, hy, hz, P[0], P[1], 1);
    *d = ph / (hz > R(0.0) ? hz : R(1.0));
#else
    *d = D_of(hx, hy, hz, P[0], P[1]);
#if SAMPLING_VNDF
    T ph = ((c > R(0.0)) & (denom > R(0.0))) ? c * *d / denom : R(0.0);
#else
    T ph = *d * MAXR(hz, R(0.0));
#endif
#endif
    return ph / (R(4.0) * FABS_T(c));
}

/* pdf(wi, wo) as bsdf.ConductorBSDF.pdf: h = normalize(wi + wo) (0 where wi = -wo); 0 unless
 * wi_z > 0, wo_z > 0 and wi.h > 0; p(wo) by pdf_of_h. */
INLINE OVL T pdf_wo(T wx, T wy, T wz, T ox, T oy, T oz, __constant REAL *P, T denom)
{
    T hx, hy, hz, d;
    half_of(wx, wy, wz, ox, oy, oz, &hx, &hy, &hz);
    T c = wx * hx + wy * hy + wz * hz;
    TI ok = (wz > R(0.0)) & (oz > R(0.0)) & (c > R(0.0));
    T p = pdf_of_h(c, hx, hy, hz, P, denom, &d);
    return ok ? p : R(0.0);
}

/* f(wi, wo), 0 unless wi_z > 0 and wo_z > 0 (bsdf.ConductorBSDF.eval); lam_i = Lambda(wi). */
INLINE OVL T eval_wo(T wx, T wy, T wz, T ox, T oy, T oz, __constant REAL *P, T lam_i)
{
    T hx, hy, hz;
    half_of(wx, wy, wz, ox, oy, oz, &hx, &hy, &hz);
    T f = brdf_of(wx, wy, wz, ox, oy, oz, hx, hy, hz, D_of(hx, hy, hz, P[0], P[1]), lam_i, P);
    return ((wz > R(0.0)) & (oz > R(0.0))) ? f : R(0.0);
}

/* sample_h for a wi per row (NDF and Blinn do not depend on wi; VNDF: the per-wi quantities per lane). */
INLINE OVL void sample_h_row(T wx, T wy, T wz, T u1, T u2, __constant REAL *P, T *hx, T *hy, T *hz)
{
    REAL ax = P[0], ay = P[1];
#if SAMPLING_VNDF
    T wsx, wsy, wsz, sin_i, cphi, sphi;
    stretch_wi(wx, wy, wz, ax, ay, &wsx, &wsy, &wsz);
    stretched_azimuth(wsx, wsy, &sin_i, &cphi, &sphi);
    vndf_h(wsx, wsy, wsz, sin_i, cphi, sphi, u1, u2, ax, ay, (__global const REAL *)0, 0, hx, hy, hz);
#elif MODEL_BLINN
    blinn_h(u1, u2, ax, ay, P[2], P[3], 1, 0, hx, hy, hz);  /* cos to its own rounding, as the oracle's exp */
#else
    ndf_h(u1, u2, ax, ay, 0, hx, hy, hz);
#endif
}

/* The normal of the protocol sample (sample_kernel, sample_kernel_vec): a wi per row (wi_stride 3) by
 * sample_h_row; one wi (wi_stride 0: wi[0 .. 2], equal to every lane of wx, wy, wz) by sample_h, whose Beckmann
 * VNDF x-slope comes from the table ST of that wi, as the histogram kernels, and the y-slope from slope_y_of, as
 * the oracle rounds it (slopes 2); Blinn by sample_h_row either way (its normal does not depend on wi:
 * sample_h_row's exact cos, blinn_h). */
INLINE OVL void protocol_h(__global const REAL *wi, uint wi_stride, T wx, T wy, T wz, T u1, T u2,
                           __constant REAL *P, __global const REAL *ST, T *hx, T *hy, T *hz)
{
    if (wi_stride || MODEL_BLINN)
        sample_h_row(wx, wy, wz, u1, u2, P, hx, hy, hz);
    else
        sample_h(wi[0], wi[1], wi[2], u1, u2, P[0], P[1], P[2], P[3], ST, 2, 0, hx, hy, hz);
}

/* The full conductor sample from the sampled normal v (sample_h / sample_h_row): wo = 2 (wi.h) h - wi,
 * pdf and weight = f |cos_o| / pdf (Walter et al. 2007, eq. 20; height-correlated G2, Heitz 2014);
 * lam_i = Lambda(wi), denom = (1 + Lambda(wi)) wi_z (VNDF).  Failed samples: pdf = weight = 0, wo the mirror
 * of wi. */
INLINE OVL void sample_row(T wx, T wy, T wz, T hx, T hy, T hz, __constant REAL *P, T lam_i, T denom,
                           T *ox, T *oy, T *oz, T *pdf_out, T *w_out)
{
    T vx, vy, vz;
    TI ok = reflect_v(wx, wy, wz, hx, hy, hz, &vx, &vy, &vz);
#if !MODEL_BLINN
    /* the unit normal for D, the pdf and G2 (Blinn's sample_h is unit already) */
    T nh = SQRT_T(hx * hx + hy * hy + hz * hz);
    T inh = nh > R(0.0) ? R(1.0) / nh : R(0.0);
    hx *= inh; hy *= inh; hz *= inh;
#endif
    T cos_ih = wx * hx + wy * hy + wz * hz;
    T d;
    T pdf = pdf_of_h(cos_ih, hx, hy, hz, P, denom, &d);
    pdf = ok ? pdf : R(0.0);
    ok = ok & (pdf > R(0.0));
    pdf = ok ? pdf : R(0.0);
    T f = brdf_of(wx, wy, wz, vx, vy, vz, hx, hy, hz, d, lam_i, P);
    *pdf_out = pdf;
    *w_out = ok ? f * FABS_T(vz) / pdf : R(0.0);
    *ox = ok ? vx : -wx; *oy = ok ? vy : -wy; *oz = ok ? vz : wz;
}
