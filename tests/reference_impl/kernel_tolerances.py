"""The stated agreement of the float64 OpenCL kernels with the numpy oracle (docs/math.md 8), shared by
the kernel tests: the histogram path's per-sample kernel (test_opencl.py) and the protocol kernels
(test_protocol_kernels.py) are held to the same bounds."""

#: Absolute difference of a sampled unit ``wo``.
WO_ATOL_F64 = 1e-11
#: Relative difference of a sample's pdf.
PDF_RTOL_F64 = 1e-9
#: Relative difference of a sample's weight (``f |cos_o| / pdf``: the quotient adds the pdf's error).
WEIGHT_RTOL_F64 = 1e-8

#: Blinn's pdf bound in units of ``(e + 2) 2^-53`` (:func:`pdf_rtol_f64`).
BLINN_PDF_ULPS = 2.0


def pdf_rtol_f64(material) -> float:
    """The relative pdf bound of a sample of ``material`` (a parsed Material): :data:`PDF_RTOL_F64`, and for Blinn
    ``max(PDF_RTOL_F64, k (e + 2) 2^-53)`` with ``e = max(|ex|, |ey|)`` and ``k`` = :data:`BLINN_PDF_ULPS`.

    The conditioning of ``p(h) = norm h_z^(B+1)`` (docs/math.md 8): a relative change ``d`` of the sampled ``h_z``
    changes it by ``(B + 1) d``. The oracle's ``h_z = np.exp(log_cos)`` (numpy's SIMD exp) lies up to one ulp from
    the kernel's ``exp_parts`` (measured: 10 % of numpy's exps at ``x`` in ``[-4e-6, 0]`` are one ulp below
    ``math.exp``), and one ulp of ``h_z`` in ``[1/2, 1)`` (``h_z >= 1/2`` for every sample at ``B >= 52``; below,
    ``PDF_RTOL_F64`` dominates) is a relative ``2^-53 .. 2^-52``: ``k = 2``. Measured at 1e7/1e7 (every row above
    2e-10 is a one-ulp shift of ``h_z``, 99.8 % upwards): 1.0000 ``(e + 2) 2^-53``, 1.11e-9. The weight is not
    affected (``D`` cancels in ``f |cos_o| / pdf``: measured 1.4e-12).
    """
    if material.model != "blinn":
        return PDF_RTOL_F64
    e = max(abs(material.ax), abs(material.ay))
    return max(PDF_RTOL_F64, BLINN_PDF_ULPS * (e + 2.0) * 2.0**-53)
