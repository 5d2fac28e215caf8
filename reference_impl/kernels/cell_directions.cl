/*
 * bsdfcheck OpenCL directions of a cell proposal (bsdfcheck.cell_directions): the furnace check's
 * Monte Carlo directions (harness/checks/furnace.py ``albedo_mc``), the numpy code of
 * cell_directions.numpy_directions in one pass.
 *
 * Per row, from two host random numbers x (one) and r (two): the cell c = searchsorted(cdf,
 * x cdf[last], 'right') clipped to the last cell, exactly as numpy (comparisons of the same doubles);
 * the domain coordinates phi = phi0[c] + dphi[c] r0 and z = z0[c] + dz[c] r1, and
 * s = sqrt(clamp(1 - z z, 0, 1)), rounded as numpy's separate operations (no fused multiply-adds);
 * the direction (s cos phi, s sin phi, z) (docs/math.md 1), rotated by the domain's frame where it has
 * one.  cos and sin are fdlibm's polynomials (SINCOS_PHI), not libm's: the directions agree with the numpy
 * path to about an ulp (1 eps measured, 1.25 eps rotated), the cells exactly (docs/checks.md, furnace).
 *
 * stratified_directions_kernel(_vec): reciprocity's stratified directions (harness/checks/reciprocity.py
 * ``_directions_into``, bsdfcheck.cell_directions.StratifiedDirections) from rows of its Sobol points.
 */
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
/* No fused multiply-adds: phi, z and 1 - z z must round as numpy's separate operations. */
#pragma OPENCL FP_CONTRACT OFF

/* The count of cdf entries <= y (np.searchsorted(cdf, y, side="right")), by a binary search over the
 * whole cdf (padded[n_cdf] = inf). */
inline uint count_le(double y, __global const double *padded, const uint n_cdf)
{
    uint first = 0u, len = n_cdf;  /* the first entry > y, in [0, n_cdf] */
    while (len > 0u) {
        uint step = len >> 1;
        if (padded[first + step] <= y) {
            first += step + 1u;
            len -= step + 1u;
        } else {
            len = step;
        }
    }
    return first;
}

/* count_le through the guide table of GuideSearch (harness/cell_directions.py; Chen & Asau 1974): the
 * count at the bucket's left edge, then `steps` fixed steps that add the next entries <= y; where that is
 * not exact by construction (the bucket's edge above y by rounding, or the steps did not pass y), the
 * binary search answers. */
inline uint cell_count(double y, __global const double *padded, const uint n_cdf, __global const double *edges,
                       __global const uint *start, const uint n_buckets, const double lo, const double scale,
                       const uint steps)
{
    double t = (y - lo) * scale;
    uint j = t <= 0.0 ? 0u : (t >= (double)(n_buckets - 1u) ? n_buckets - 1u : (uint)t);
    uint r = start[j];
    for (uint s = 0; s < steps; ++s)
        r += padded[r] <= y ? 1u : 0u;
    return edges[j] <= y && padded[r] > y ? r : count_le(y, padded, n_cdf);
}

/* sin and cos of phi in [0, 2 pi] (T: double or double8), arithmetic and selects only (pocl's vector sincos
 * runs lane by lane here): phi = k pi/2 + r, |r| <= pi/4, k the nearest integer of phi 2/pi (k <= 4), r by
 * fdlibm's two-constant reduction (PIO2_1 holds pi/2's first 33 bits, so k PIO2_1 is exact), then the
 * __kernel_sin / __kernel_cos minimax polynomials of fdlibm (error < 2^-58 on [0, pi/4]; the same
 * coefficients as sampler.cl's SIN_S / COS_C) and the quadrant k mod 4. */
#define PIO2_1 1.57079632673412561417e+00
#define PIO2_1T 6.07710050650619224932e-11
#define TWO_OVER_PI 6.36619772367581382433e-01
#define ROUND_MAGIC 6755399441055744.0 /* 1.5 2^52: x + it - it rounds x to an integer */
#define FDLIBM_SIN_S(z) (-1.66666666666666324348e-01 + (z) * (8.33333333332248946124e-03 + (z) * \
    (-1.98412698298579493134e-04 + (z) * (2.75573137070700676789e-06 + (z) * \
    (-2.50507602534068634195e-08 + (z) * 1.58969099521155010221e-10)))))
#define FDLIBM_COS_C(z) (4.16666666666666019037e-02 + (z) * (-1.38888888888741095749e-03 + (z) * \
    (2.48015872894767294178e-05 + (z) * (-2.75573143513906633035e-07 + (z) * \
    (2.08757232129817482790e-09 + (z) * -1.13596475577881948265e-11)))))
#define SINCOS_PHI(T, phi, sin_out, cos_out) do { \
    T k_ = ((phi) * TWO_OVER_PI + ROUND_MAGIC) - ROUND_MAGIC; \
    T r_ = ((phi) - k_ * PIO2_1) - k_ * PIO2_1T; \
    T z_ = r_ * r_; \
    T s_ = r_ + r_ * z_ * FDLIBM_SIN_S(z_); \
    T c_ = (1.0 - 0.5 * z_) + z_ * z_ * FDLIBM_COS_C(z_); \
    /* quadrant 1: (cos, sin) = (-s, c); 2: (-c, -s); 3: (s, -c); 0 and 4: (c, s) */ \
    T cq_ = (k_ == 1.0 || k_ == 3.0) ? -s_ : c_; \
    T sq_ = (k_ == 1.0 || k_ == 3.0) ? c_ : s_; \
    cos_out = (k_ == 2.0 || k_ == 3.0) ? -cq_ : cq_; \
    sin_out = (k_ == 2.0 || k_ == 3.0) ? -sq_ : sq_; \
} while (0)

/* The direction (s cos phi, s sin phi, z), s = sqrt(clamp(1 - z z, 0, 1)) (docs/math.md 1); T a scalar or
 * vector type of double. */
#define SPHERICAL(T, phi, z, v0, v1, v2) do { \
    T s2_ = 1.0 - (z) * (z); \
    T s_ = sqrt(s2_ < 0.0 ? (T)0.0 : (s2_ > 1.0 ? (T)1.0 : s2_)); \
    T cp_, sp_; \
    SINCOS_PHI(T, (phi), sp_, cp_); \
    v0 = s_ * cp_; \
    v1 = s_ * sp_; \
    v2 = (z); \
} while (0)

/* SPHERICAL's direction rotated by frame (row-major, the row vector v @ frame) where rotated != 0. */
#define DIRECTION(T, phi, z, frame, rotated, v0, v1, v2) do { \
    SPHERICAL(T, phi, z, v0, v1, v2); \
    if (rotated) { \
        T w0_ = v0 * (frame)[0] + v1 * (frame)[3] + v2 * (frame)[6]; \
        T w1_ = v0 * (frame)[1] + v1 * (frame)[4] + v2 * (frame)[7]; \
        T w2_ = v0 * (frame)[2] + v1 * (frame)[5] + v2 * (frame)[8]; \
        v0 = w0_; \
        v1 = w1_; \
        v2 = w2_; \
    } \
} while (0)

#define PROPOSAL_ARGS __global const double *padded, const uint n_cdf, __global const double *edges, \
    __global const uint *start, const uint n_buckets, const double lo, const double scale, const uint steps, \
    const double total, __global const double *phi0, __global const double *dphi, __global const double *z0, \
    __global const double *dz, __constant double *frame, const uint rotated

/* Rows first .. n - 1, one per work-item: x (n), r (n x 2) -> cell (n, as long: the host indexes with it)
 * and wo (n x 3).  The rows the vector kernel leaves (fewer than VW). */
__kernel void cell_directions_kernel(__global const double *x, __global const double *r, PROPOSAL_ARGS,
                                     __global long *cell, __global double *wo, const uint n, const uint first)
{
    uint i = first + get_global_id(0);
    if (i >= n)
        return;
    double y = x[i] * total;
    uint c = cell_count(y, padded, n_cdf, edges, start, n_buckets, lo, scale, steps);
    c = c < n_cdf - 1u ? c : n_cdf - 1u;
    double phi = phi0[c] + dphi[c] * r[2 * i];
    double z = z0[c] + dz[c] * r[2 * i + 1];
    double v0, v1, v2;
    DIRECTION(double, phi, z, frame, rotated, v0, v1, v2);
    cell[i] = (long)c;
    wo[3 * i] = v0;
    wo[3 * i + 1] = v1;
    wo[3 * i + 2] = v2;
}

/* VW = 8 rows per work-item in double8 lanes (pocl does not vectorize one work-item's scalar code);
 * n_vec work-items, rows 0 .. 8 n_vec - 1.
 * The same arithmetic as the scalar kernel lane by lane; the guide table's reads are gathers, and a lane
 * whose guide step is not exact takes the scalar binary search. */
#define VW 8
#define GATHER(p, c) (double8)((p)[(c).s0], (p)[(c).s1], (p)[(c).s2], (p)[(c).s3], (p)[(c).s4], (p)[(c).s5], \
    (p)[(c).s6], (p)[(c).s7])
#define GATHER_U(p, c) (uint8)((p)[(c).s0], (p)[(c).s1], (p)[(c).s2], (p)[(c).s3], (p)[(c).s4], (p)[(c).s5], \
    (p)[(c).s6], (p)[(c).s7])
/* a long8 comparison mask (-1 / 0) as a uint8 of 1 / 0 */
#define ONE_IF(m) (as_uint8(convert_int8(m)) & (uint8)1u)

__kernel void cell_directions_kernel_vec(__global const double *x, __global const double *r, PROPOSAL_ARGS,
                                         __global long *cell, __global double *wo, const uint n_vec)
{
    uint g = get_global_id(0);
    if (g >= n_vec)
        return;
    double8 y = vload8(g, x) * total;
    double16 rr = vload16(g, r);
    double8 t = (y - lo) * scale;
    double top = (double)(n_buckets - 1u);
    uint8 j = convert_uint8(t <= 0.0 ? (double8)0.0 : (t >= top ? (double8)top : t));
    uint8 c = GATHER_U(start, j);
    for (uint s = 0; s < steps; ++s)
        c += ONE_IF(GATHER(padded, c) <= y);
    int8 ok = convert_int8((GATHER(edges, j) <= y) & (GATHER(padded, c) > y));
    if (!all(ok)) {
        uint cs[VW];
        double ys[VW];
        int oks[VW];
        vstore8(c, 0, cs);
        vstore8(y, 0, ys);
        vstore8(ok, 0, oks);
        for (uint k = 0; k < VW; ++k)
            if (!oks[k])
                cs[k] = count_le(ys[k], padded, n_cdf);
        c = vload8(0, cs);
    }
    c = min(c, (uint8)(n_cdf - 1u));
    double8 phi = GATHER(phi0, c) + GATHER(dphi, c) * rr.even;
    double8 z = GATHER(z0, c) + GATHER(dz, c) * rr.odd;
    double8 v0, v1, v2;
    DIRECTION(double8, phi, z, frame, rotated, v0, v1, v2);
    vstore8(convert_long8(c), g, cell);
    /* the rows' three components interleaved: x0 y0 z0 x1 ... z7 */
    vstore16((double16)(v0.s0, v1.s0, v2.s0, v0.s1, v1.s1, v2.s1, v0.s2, v1.s2, v2.s2, v0.s3, v1.s3, v2.s3,
                        v0.s4, v1.s4, v2.s4, v0.s5), 0, wo + 24 * (size_t)g);
    vstore8((double8)(v1.s5, v2.s5, v0.s6, v1.s6, v2.s6, v0.s7, v1.s7, v2.s7), 0, wo + 24 * (size_t)g + 16);
}

/* Reciprocity's stratified directions (docs/checks.md, reciprocity), from the rows of a block of Sobol points
 * s (row-major, d columns; columns cc, cp, cy and, where flip >= 0, flip): per row, with x = s[cc],
 *   cos theta = max(x, min_cos) where s[cy] < 1/2, else exp(log_min (1 - x)) (log-uniform in
 *   [min_cos, 1]); sin theta = sqrt(clamp(1 - cos^2, 0, 1)); phi = two_pi s[cp];
 *   out = (sin cos phi, sin sin phi, cos theta), z times -1 where s[flip] < 1/2 (a hemisphere sign).
 * Every step rounds as numpy's separate operations (FP_CONTRACT OFF), but exp is OpenCL's and cos, sin are
 * fdlibm's polynomials (SINCOS_PHI): within a few ulps of the numpy path, z exactly where s[cy] < 1/2.
 * log_min = log(min_cos) and two_pi come from the host (numpy's doubles).  The scalar kernel: rows first .. n - 1,
 * one per work-item (the rows the vector kernel leaves). */
#define STRAT_ARGS __global const double *s, const uint d, const uint cc, const uint cp, const uint cy, \
    const int flip, const double min_cos, const double log_min, const double two_pi, __global double *out
#define STRATIFIED(T, x, p, y, f, v0, v1, v2) do { \
    T lu_ = exp(log_min * (1.0 - (x))); \
    T c_ = (y) < 0.5 ? fmax((x), min_cos) : lu_; \
    SPHERICAL(T, two_pi * (p), c_, v0, v1, v2); \
    v2 = flip >= 0 ? ((f) < 0.5 ? -c_ : c_) : c_; \
} while (0)

__kernel void stratified_directions_kernel(STRAT_ARGS, const uint n, const uint first)
{
    uint i = first + get_global_id(0);
    if (i >= n)
        return;
    size_t r = (size_t)i * d;
    double f = flip >= 0 ? s[r + (uint)flip] : 0.0;
    double v0, v1, v2;
    STRATIFIED(double, s[r + cc], s[r + cp], s[r + cy], f, v0, v1, v2);
    out[3 * (size_t)i] = v0;
    out[3 * (size_t)i + 1] = v1;
    out[3 * (size_t)i + 2] = v2;
}

/* A column of 8 consecutive rows (stride d) as a double8. */
#define COLUMN8(b, c) (double8)(s[(b) + (c)], s[(b) + d + (c)], s[(b) + 2 * d + (c)], s[(b) + 3 * d + (c)], \
    s[(b) + 4 * d + (c)], s[(b) + 5 * d + (c)], s[(b) + 6 * d + (c)], s[(b) + 7 * d + (c)])

/* VW = 8 rows per work-item in double8 lanes, n_vec work-items, rows 0 .. 8 n_vec - 1 (the scalar kernel's
 * arithmetic lane by lane). */
__kernel void stratified_directions_kernel_vec(STRAT_ARGS, const uint n_vec)
{
    uint g = get_global_id(0);
    if (g >= n_vec)
        return;
    size_t b = (size_t)VW * g * d;
    double8 f = flip >= 0 ? COLUMN8(b, (uint)flip) : (double8)0.0;
    double8 v0, v1, v2;
    STRATIFIED(double8, COLUMN8(b, cc), COLUMN8(b, cp), COLUMN8(b, cy), f, v0, v1, v2);
    vstore16((double16)(v0.s0, v1.s0, v2.s0, v0.s1, v1.s1, v2.s1, v0.s2, v1.s2, v2.s2, v0.s3, v1.s3, v2.s3,
                        v0.s4, v1.s4, v2.s4, v0.s5), 0, out + 24 * (size_t)g);
    vstore8((double8)(v1.s5, v2.s5, v0.s6, v1.s6, v2.s6, v0.s7, v1.s7, v2.s7), 0, out + 24 * (size_t)g + 16);
}
