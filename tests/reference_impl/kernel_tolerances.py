"""The stated agreement of the float64 OpenCL kernels with the numpy oracle (docs/math.md 8), shared by
the kernel tests: the histogram path's per-sample kernel (test_opencl.py) and the protocol kernels
(test_protocol_kernels.py) are held to the same bounds."""

#: Absolute difference of a sampled unit ``wo``.
WO_ATOL_F64 = 1e-11
#: Relative difference of a sample's pdf.
PDF_RTOL_F64 = 1e-9
#: Relative difference of a sample's weight (``f |cos_o| / pdf``: the quotient adds the pdf's error).
WEIGHT_RTOL_F64 = 1e-8
