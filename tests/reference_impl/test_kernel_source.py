"""The OpenCL kernel source: one body per formula, instantiated for the scalar and vector lanes.

Needs no OpenCL device: it only reads and assembles the source text.
"""

from __future__ import annotations

import re

from bsdfcheck.reference_impl import opencl_backend as ob

KERNELS = ob.KERNEL_PATH.parent
# The per-sample functions of the sampler (sampler_lanes.cl): each must be defined once.
LANE_FUNCTIONS = ("splitmix64", "stream_z1", "to_unit", "sincos_2pi", "phi_of", "exp_i", "log_i", "log1m_i",
                  "slope_y_of", "beckmann_slope_x", "slope_sq", "proj_sq", "blinn_pow", "stretch_wi",
                  "stretched_azimuth", "vndf_h", "ndf_h", "sample_h", "sample_h_row", "protocol_h", "reflect_v",
                  "bin_of", "bin_sample", "half_of", "brdf_of", "pdf_of_h", "pdf_wo", "eval_wo", "sample_row")
# Characteristic expressions of formulas that were once written twice (the histogram path with one wi and the
# per-row path, or pdf_wo and sample_row): each must now occur once in the sampler's code.
ONCE = {
    "wi stretched (Heitz 2014, section 5)": "R(1.0) / SQRT_T(sx * sx + sy * sy + wz * wz)",
    "GGX spherical cap (Dupuy & Benyoub 2023)": "(R(1.0) - u2) * (R(1.0) + wsz) - wsz",
    "Beckmann slope rotation (Jakob 2014)": "-(cphi * slope_x - sphi * slope_y) * ax",
    "Blinn exponent B": "(ex * hx2 + ey * hy2) / s",
    "Blinn norm": "SQRTR((ex + R(2.0)) * (ey + R(2.0))) / TWO_PI_R",
    "p(wo) = p(h) / (4 |wi.h|)": "ph / (R(4.0) * FABS_T(c))",
    "stream position": "(2UL * idx + 1UL) * GAMMA",
    "Lambda's projected roughness": "(ax * wx) * (ax * wx) + (ay * wy) * (ay * wy)",
}
# The second copies of the formulas that the per-row kernels once had (inline math next to library math).
OLD_COPIES = ("D_row", "lambda_row", "olc_row", "half_row", "brdf_row", "pdf_row", "eval_row", "reflect_row",
              "beckmann_slope_x_row", "erfc_nr")


def _definitions(text: str, name: str) -> int:
    return len(re.findall(rf"^INLINE\b[^;{{]*\b{name}\(", text, flags=re.MULTILINE))


def test_lane_functions_written_once():
    """Each per-sample / per-row formula has one definition, in sampler_lanes.cl, none in sampler.cl."""
    lanes = (KERNELS / "sampler_lanes.cl").read_text()
    main = (KERNELS / "sampler.cl").read_text()
    for name in LANE_FUNCTIONS:
        assert _definitions(lanes, name) == 1, name
        assert _definitions(main, name) == 0, name
    # D, Lambda and (1 + Lambda) cos: once per model (three #if branches for D, two for Lambda).
    assert _definitions(lanes, "D_of") == 3 and _definitions(lanes, "lambda_of") == 2
    assert _definitions(lanes, "one_plus_lambda_cos") == 2
    assert _definitions(lanes, "erfc_exp_i") == 2 and _definitions(lanes, "erfc_i") == 1  # float64, float32; a wrapper
    for name in OLD_COPIES:
        assert not re.search(rf"\b{name}\b", lanes + main), name
    # no library transcendental in the formulas: every exp/log/erf/erfc call is an inline one (..._i)
    code = re.sub(r"/\*.*?\*/", "", lanes, flags=re.DOTALL)
    assert not re.search(r"(?<![\w.])(exp|log|erfc|erf)\(", code), "library call in sampler_lanes.cl"
    assert main.count('#include "sampler_lanes.cl"') == 2


def _code(text: str) -> str:
    """The source without comments."""
    return re.sub(r"/\*.*?\*/", "", text, flags=re.DOTALL)


def test_formulas_written_once():
    """The normal samplers, Blinn's p(h) and the pdf from h are one expression each, shared by both paths."""
    code = _code((KERNELS / "sampler_lanes.cl").read_text()) + _code((KERNELS / "sampler.cl").read_text())
    for what, expr in ONCE.items():
        assert code.count(expr) == 1, what
    # the per-wi formulas are not restated per row with the material's parameters spelled out
    for expr in ("P[0] * hx2 + P[1] * hy2", "(P[0] + R(2.0)) * (P[1] + R(2.0))"):
        assert expr not in code, expr


def test_kernel_source_inlines_includes():
    """_kernel_source replaces both #include lines by the file, with #line markers, and nothing else."""
    src = ob._kernel_source()
    lanes = (KERNELS / "sampler_lanes.cl").read_text()
    assert not re.search(r"^\s*#\s*include", src, flags=re.MULTILINE)
    assert src.count('#line 1 "sampler_lanes.cl"') == 2
    assert src.count(lanes.strip()) == 2
    # the lines after each include keep their line numbers in sampler.cl
    main_lines = (KERNELS / "sampler.cl").read_text().splitlines()
    for m in re.finditer(r'^#line (\d+) "sampler.cl"$', src, flags=re.MULTILINE):
        k = int(m.group(1))
        following = src[m.end() + 1:].split("\n", 1)[0]
        assert following == main_lines[k - 1]
