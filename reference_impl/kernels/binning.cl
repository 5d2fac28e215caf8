/*
 * bsdfcheck OpenCL binning of an adapter's samples (bsdfcheck.binning): the validation of chi2's
 * sample-and-bin loop (harness/checks/chi2.py) and Domain.histogram's cells, fused in one pass.
 *
 * The counts equal the numpy binning exactly.  Everything the kernel decides is either exact IEEE
 * arithmetic that numpy does the same way (comparisons of pdf and weight, z clamped, the z cell by
 * (z + 1) * (n_z / 2) truncated or by a search on the edges) or, where numpy's result depends on
 * its own library rounding (arctan2 for phi, einsum's order of the squared norm), a polynomial
 * value that is trusted only away from the decision: a sample whose phi lies within PHI_MARGIN of
 * a cell edge, whose |wo| - 1 lies within NORM_MARGIN of the unit tolerance, or with a non-finite
 * or huge coordinate is marked RECHECK, counted nowhere here, and binned again by the numpy code
 * on the host (docs/math.md section 8).
 *
 * Codes (one uint per sample, counted where they are made): the cell (0 .. n_cells, n_cells = the
 * absorbed cell) in the low 27 bits, the protocol issues of chi2 in bits 28-31, RECHECK in bit 27.
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
/* No fused multiply-adds: z * (n_z / 2) and the norm must round as numpy's separate operations. */
#pragma OPENCL FP_CONTRACT OFF

#define INLINE inline __attribute__((always_inline))
/* Arithmetic forms that pocl vectorizes (its isfinite/clamp are out-of-line calls, see sampler.cl):
 * FIN(x) is -1 where x is finite (x - x is 0, else NaN). */
#define FIN(x) ((x) - (x) == 0.0)
#define CLAMP(x, lo, hi) ((x) < (lo) ? (lo) : ((x) > (hi) ? (hi) : (x)))

#define CELL_MASK 0x07FFFFFFu
#define RECHECK 0x08000000u
#define NON_FINITE_WO 0x10000000u
#define NON_UNIT_WO 0x20000000u
#define NEGATIVE_PDF 0x40000000u
#define NON_FINITE_PDF 0x80000000u

/* Trust margins: phi in radians (3.4x the polynomial's error, far above numpy's arctan2 error), the
 * norm in absolute units (many orders above the one-ulp differences of einsum's order). */
#define PHI_MARGIN 1e-8
#define NORM_MARGIN 1e-12
#define HUGE_NORM2 1e300

#define PI_D 3.14159265358979323846
#define TWO_PI_D 6.28318530717958647693
#define HALF_PI_D 1.57079632679489661923
#define QUARTER_PI_D 0.78539816339744830962
#define TAN_PI_8_D 0.41421356237309504880

/* atan(t) = t + t s P(s), s = t^2, |t| <= tan(pi/8): a Chebyshev fit of (atan(t) - t) / t^3 in s of
 * degree 4 (max error 2.9e-9 rad, fitted with numpy); the octant reduction is exact.  Only trusted
 * PHI_MARGIN away from a cell edge (docs/math.md section 8). */
#define ATAN_P(s) (-0.333333322140018 + (s) * (0.19999645135252683 + (s) * (-0.14267476312308983 + (s) * \
    (0.10780638010211735 + (s) * -0.06570747212603775))))

/* VW = 8 samples per work-item in double8 lanes: pocl does not vectorize the per-sample code of
 * one work-item itself (see sampler.cl), so the kernels compute in explicit vector types
 * (selects from -1 / 0 masks).  Its vector sqrt and fabs are out-of-line calls: with AVX-512 the
 * sqrt intrinsic (correctly rounded, as OpenCL's double sqrt), and |x| clears the sign bit. */
#define VW 8
#define RV double8
#define LV long8
#define UV uint8
#define IV int8
#define FABSV(x) as_double8(as_ulong8(x) & (ulong8)0x7FFFFFFFFFFFFFFFUL)
#if defined(__AVX512F__)
#define SQRTV(x) __builtin_ia32_sqrtpd512((x), 4)
#else
#define SQRTV(x) sqrt(x)
#endif
/* a long8 mask as the int8 mask of uint8 selects */
#define M32(m) convert_int8(m)

/* phi = atan2(y, x) mapped to [0, 2 pi] (numpy: arctan2, + 2 pi where < 0), within a few ulps. */
INLINE RV phi_of(RV x, RV y)
{
    RV ax = FABSV(x), ay = FABSV(y);
    RV mx = ax > ay ? ax : ay, mn = ax > ay ? ay : ax;
    LV big = mn > TAN_PI_8_D * mx;
    RV tr = (big ? mn - mx : mn) / (big ? mn + mx : mx);
    tr = mx > 0.0 ? tr : (RV)0.0;
    RV s = tr * tr;
    RV a = (big ? (RV)QUARTER_PI_D : (RV)0.0) + (tr + tr * s * ATAN_P(s));
    a = (ay > ax) ? HALF_PI_D - a : a;
    a = (x < 0.0) ? PI_D - a : a;
    a = (y < 0.0) ? TWO_PI_D - a : a;
    return a;
}

/* searchsorted(e, x, 'right') - 1 clipped to [0, n_edges - 2] for VW values at once, by a lookup
 * table of n_lut fine bins and a branch-free search among the next `fix` cells: edge_index of
 * sampler.cl in vector form (Khuong & Morin 2017, "Array layouts for comparison-based searching",
 * the branch-free form), its table reads as gathers. */
#define GATHER(p, c) (RV)((p)[(c).s0], (p)[(c).s1], (p)[(c).s2], (p)[(c).s3], (p)[(c).s4], (p)[(c).s5], \
    (p)[(c).s6], (p)[(c).s7])
#define GATHER_U(p, c) (UV)((p)[(c).s0], (p)[(c).s1], (p)[(c).s2], (p)[(c).s3], (p)[(c).s4], (p)[(c).s5], \
    (p)[(c).s6], (p)[(c).s7])
INLINE UV edge_index(RV x, __global const double *e, uint n_edges, __global const uint *lut, uint n_lut,
                     double scale, uint fix)
{
    RV t = (x - e[0]) * scale;
    UV j = convert_uint8(convert_int8(CLAMP(t, 0.0, (double)(n_lut - 1u))));
    UV last = (UV)(n_edges - 2u);
    UV c = GATHER_U(lut, j);
    c = (M32(GATHER(e, c) > x) & (c > 0u)) ? c - 1u : c;
    for (uint len = fix + 1u; len > 1u;) {
        uint step = len >> 1;
        UV cand = c + step;
        UV safe = cand <= last ? cand : last;
        c = ((cand <= last) & M32(GATHER(e, safe) <= x)) ? cand : c;
        len -= step;
    }
    return c;
}

#define EDGE_ARGS(p) __global const double *p##_e, const uint n_##p##_e, __global const uint *p##_lut, \
    const uint n_##p##_lut, const double p##_scale, const uint p##_fix
#define EDGE_INDEX(x, p) edge_index((x), p##_e, n_##p##_e, p##_lut, n_##p##_lut, p##_scale, p##_fix)
#define GRID_ARGS const uint n_phi, const uint n_z, const uint uniform, const double t_phi, const double t_z, \
    EDGE_ARGS(phi), EDGE_ARGS(z)
#define GRID_PASS n_phi, n_z, uniform, t_phi, t_z, phi_e, n_phi_e, phi_lut, n_phi_lut, phi_scale, phi_fix, \
    z_e, n_z_e, z_lut, n_z_lut, z_scale, z_fix

/* The cells of valid samples (Domain._local_index) or RECHECK.  uniform: the sphere grid's
 * arithmetic, (z + 1) * (n_z / 2) and phi * (n_phi / 2 pi) truncated; else searches on the edges
 * (lane by lane: a few gathers from small tables that stay in cache). */
INLINE UV cell_of(RV x, RV y, RV z, GRID_ARGS)
{
    LV fin = FIN(x) & FIN(y) & FIN(z);
    RV zc = CLAMP(z, -1.0, 1.0);
    RV phi = phi_of(x, y);
    LV near;
    UV cell;
    if (uniform) {
        RV tz = (zc + 1.0) * t_z;
        LV kz = convert_long8(fin ? tz : (RV)0.0);
        kz = CLAMP(kz, (LV)0, (LV)((long)n_z - 1L));
        RV t = fin ? phi * t_phi : (RV)0.0;
        LV k = convert_long8(t);
        RV f = t - convert_double8(k);
        double m = PHI_MARGIN * t_phi;
        near = (f < m) | (f > 1.0 - m);
        k = CLAMP(k, (LV)0, (LV)((long)n_phi - 1L));
        cell = convert_uint8(kz * (long)n_phi + k);
    } else {
        UV ip = EDGE_INDEX(fin ? phi : (RV)1.0, phi);
        UV iz = EDGE_INDEX(fin ? zc : (RV)0.0, z);
        RV p = fin ? phi : (RV)1.0;
        near = ((p - GATHER(phi_e, ip)) < PHI_MARGIN) | ((GATHER(phi_e, ip + 1u) - p) < PHI_MARGIN);
        cell = iz * n_phi + ip;
    }
    return M32(fin & ~near) ? cell : (UV)RECHECK;
}

/* chi2's validation and the codes of samples VW i .. VW i + VW - 1 (harness/checks/chi2.py
 * sample_histogram): failed where the pdf is non-finite or <= 0, every weight channel is 0, or
 * wo is non-finite; the issues non-finite pdf, negative pdf, non-finite wo (of a sample not failed
 * otherwise) and wo off the unit sphere by more than unit_tol (of a valid sample).  A sample to
 * recheck is counted (cell and issues) by the host alone. */
INLINE UV checked_codes(uint i, __global const double *wo, __global const double *pdf, __global const double *w,
                        uint channels, uint w_stride, double unit_tol, GRID_ARGS)
{
    RV p = vload8(i, pdf);
    LV bad_pdf = ~FIN(p);
    UV code = (M32(bad_pdf) ? (UV)NON_FINITE_PDF : (UV)0u) | (M32(p < 0.0) ? (UV)NEGATIVE_PDF : (UV)0u);
    LV zero;
    if (channels == 1u) {
        zero = vload8(i, w) == 0.0;
    } else {
        zero = (LV)(-1L);
        for (uint c = 0; c < channels; ++c) {
            double tmp[VW];
            for (int l = 0; l < VW; ++l)
                tmp[l] = w[((size_t)VW * i + l) * w_stride + c];
            zero &= vload8(0, tmp) == 0.0;
        }
    }
    LV failed = bad_pdf | (p <= 0.0) | zero;
    RV a = vload8(3 * i, wo), b = vload8(3 * i + 1u, wo), c = vload8(3 * i + 2u, wo);
    RV x = (RV)(a.s0, a.s3, a.s6, b.s1, b.s4, b.s7, c.s2, c.s5);
    RV y = (RV)(a.s1, a.s4, a.s7, b.s2, b.s5, c.s0, c.s3, c.s6);
    RV z = (RV)(a.s2, a.s5, b.s0, b.s3, b.s6, c.s1, c.s4, c.s7);
    RV n2 = (x * x + z * z) + y * y;
    LV ok = FIN(n2) & (n2 <= HUGE_NORM2);
    RV off = FABSV(SQRTV(ok ? n2 : (RV)1.0) - 1.0);
    LV unit_near = FABSV(off - unit_tol) < NORM_MARGIN;
    code |= M32(~failed & ok & (off > unit_tol)) ? (UV)NON_UNIT_WO : (UV)0u;
    UV cell = cell_of(x, y, z, GRID_PASS);
    cell = M32(ok & ~unit_near) ? cell : (UV)RECHECK;
    return M32(failed) ? code | (UV)(n_phi * n_z) : (cell == RECHECK ? (UV)RECHECK : code | cell);
}

/* Domain.histogram(wo, failed): failed samples in the absorbed cell, the others binned. */
INLINE UV failed_codes(uint i, __global const double *wo, __global const uchar *failed, GRID_ARGS)
{
    RV a = vload8(3 * i, wo), b = vload8(3 * i + 1u, wo), c = vload8(3 * i + 2u, wo);
    RV x = (RV)(a.s0, a.s3, a.s6, b.s1, b.s4, b.s7, c.s2, c.s5);
    RV y = (RV)(a.s1, a.s4, a.s7, b.s2, b.s5, c.s0, c.s3, c.s6);
    RV z = (RV)(a.s2, a.s5, b.s0, b.s3, b.s6, c.s1, c.s4, c.s7);
    IV f = convert_int8(vload8(i, failed)) != 0;
    return f ? (UV)(n_phi * n_z) : cell_of(x, y, z, GRID_PASS);
}

/* Counting: lane l (one work-item) takes the vectors [l per_lane, (l + 1) per_lane) of the n_vec
 * vectors and adds their codes into its own histogram rows, without atomics (the host sums the
 * rows): SUB rows per lane, sample k of a vector into row k % SUB, so that runs of samples in one
 * cell (a narrow lobe) do not wait on each other's increments.  A sample to recheck goes to the
 * spare bin n_bins - 1 (never read) and is listed at rec[l per_lane VW ...], n_rec[l] of them. */
#define SUB 4
#define COUNT_LOOP(CODES)                                                                            \
    uint l = get_global_id(0);                                                                       \
    uint lo = l * per_lane;                                                                          \
    uint hi = min(lo + per_lane, n_vec);                                                             \
    __global uint *h = hist + (size_t)l * SUB * n_bins;                                              \
    __global uint *r_out = rec + (size_t)lo * VW;                                                    \
    UV nfp = (UV)0u, neg = (UV)0u, nun = (UV)0u, nfw = (UV)0u;                                       \
    uint r = 0u;                                                                                     \
    UV spare = (UV)(n_bins - 1u);                                                                    \
    for (uint i = lo; i < hi; ++i) {                                                                 \
        UV v = CODES;                                                                                \
        nfp += v >> 31;                                                                              \
        neg += (v >> 30) & 1u;                                                                       \
        nun += (v >> 29) & 1u;                                                                       \
        nfw += (v >> 28) & 1u;                                                                       \
        IV again = (v & RECHECK) != 0u;                                                              \
        UV c = again ? spare : (v & CELL_MASK);                                                      \
        h[c.s0] += 1u;                                                                               \
        h[n_bins + c.s1] += 1u;                                                                      \
        h[2u * n_bins + c.s2] += 1u;                                                                 \
        h[3u * n_bins + c.s3] += 1u;                                                                 \
        h[c.s4] += 1u;                                                                               \
        h[n_bins + c.s5] += 1u;                                                                      \
        h[2u * n_bins + c.s6] += 1u;                                                                 \
        h[3u * n_bins + c.s7] += 1u;                                                                 \
        if (any(again)) {                                                                            \
            for (int k = 0; k < VW; ++k)                                                             \
                if (again[k])                                                                        \
                    r_out[r++] = VW * i + k;                                                         \
        }                                                                                            \
    }                                                                                                \
    issues[4 * l] += SUM8(nfp);                                                                      \
    issues[4 * l + 1] += SUM8(neg);                                                                  \
    issues[4 * l + 2] += SUM8(nun);                                                                  \
    issues[4 * l + 3] += SUM8(nfw);                                                                  \
    n_rec[l] = r;

#define SUM8(v) ((v).s0 + (v).s1 + (v).s2 + (v).s3 + (v).s4 + (v).s5 + (v).s6 + (v).s7)
#define COUNT_ARGS const uint n_vec, const uint per_lane, const uint n_bins, __global uint *restrict hist, \
    __global uint *restrict issues, __global uint *restrict rec, __global uint *restrict n_rec

/* restrict: the buffers never alias (the counting loop then keeps no reloads) */
__kernel void count_checked_kernel(__global const double *restrict wo, __global const double *restrict pdf,
                                   __global const double *restrict w,
                                   const uint channels, const uint w_stride, const double unit_tol, GRID_ARGS,
                                   COUNT_ARGS)
{
    COUNT_LOOP(checked_codes(i, wo, pdf, w, channels, w_stride, unit_tol, GRID_PASS))
}

__kernel void count_failed_kernel(__global const double *restrict wo, __global const uchar *restrict failed, GRID_ARGS,
                                  COUNT_ARGS)
{
    COUNT_LOOP(failed_codes(i, wo, failed, GRID_PASS))
}
