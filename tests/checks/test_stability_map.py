"""Stability's float32 map: its float64 side is the float64 kernel where the reference adapter's protocol
``sample`` takes it, and the map it gives differs from the map against the numpy oracle only in the last
digits of its medians (docs/checks.md, float32 map: the measured bounds), with the same status mismatch
shares and ``precision_ran_out`` flags."""

from __future__ import annotations

import pytest

from bsdfcheck.checks import stability
from bsdfcheck.materials import parse_material_string

#: The measured largest changes (docs/checks.md) with a margin of ~5x: absolute for the angle (``arccos``
#: near 1 resolves ~1e-8) and the weight (medians of 0 or one ulp), relative for the pdf.
ANGLE_ATOL, PDF_RTOL, WEIGHT_ATOL = 1e-9, 1e-7, 5e-14


def _opencl_fp64() -> bool:
    try:
        from bsdfcheck.reference_impl.opencl_backend import device_has_fp64, opencl_available

        return opencl_available() and device_has_fp64()
    except Exception:  # noqa: BLE001 - optional backend
        return False


@pytest.mark.skipif(not _opencl_fp64(), reason="needs an OpenCL device with float64")
@pytest.mark.parametrize("material", ["beckmann:alpha_u=0.2,alpha_v=0.4,sampling=vndf",
                                      "blinn:exponent_u=10,exponent_v=100"])
def test_kernel_reference_matches_the_oracle_map(monkeypatch: pytest.MonkeyPatch, material: str) -> None:
    from bsdfcheck.reference_impl.fast_conductor import FastConductor
    from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler

    mat = parse_material_string(material)
    kinds = []
    real = stability._map_reference

    def spy(ref, cl):
        out = real(ref, cl)
        kinds.append(type(out))
        return out

    monkeypatch.setattr(stability, "_map_reference", spy)
    kernel = stability.float32_map(mat)
    assert kinds and set(kinds) == {OpenCLSampler}
    monkeypatch.setattr(stability, "_map_reference", lambda ref, cl: FastConductor(ref))
    oracle = stability.float32_map(mat)
    assert isinstance(kernel, dict) and isinstance(oracle, dict)
    assert len(kernel["rows"]) == len(oracle["rows"]) == len(stability.sweep_materials(mat)) * 4
    assert len(kernel["ran_out"]) == len(oracle["ran_out"])
    for k, o in zip(kernel["rows"], oracle["rows"], strict=True):
        assert k.keys() == o.keys()
        assert (k["material"], k["cos_theta_i"], k["status_mismatch_share"], k["precision_ran_out"]) == (
            o["material"], o["cos_theta_i"], o["status_mismatch_share"], o["precision_ran_out"])
        for key, tol, relative in (("median_angle_error_rad", ANGLE_ATOL, False),
                                   ("median_pdf_rel_error", PDF_RTOL, True),
                                   ("median_weight_rel_error", WEIGHT_ATOL, False)):
            a, b = k[key], o[key]
            assert (a is None) == (b is None)
            if a is not None:
                assert abs(a - b) <= tol * (abs(b) if relative else 1.0), (key, k["material"], a, b)


@pytest.mark.skipif(not _opencl_fp64(), reason="needs an OpenCL device with float64")
def test_reference_without_float64_is_the_oracle(monkeypatch: pytest.MonkeyPatch) -> None:
    """A device without float64 keeps the numpy oracle's bits (FastConductor) as the map's reference."""
    from bsdfcheck.reference_impl import opencl_backend
    from bsdfcheck.reference_impl.bsdf import ConductorBSDF
    from bsdfcheck.reference_impl.fast_conductor import FastConductor

    ref = ConductorBSDF(parse_material_string("beckmann:alpha_u=0.2,alpha_v=0.4,sampling=vndf"))
    cl = opencl_backend.OpenCLSampler(ref.material, precision="float32")
    assert isinstance(stability._map_reference(ref, cl), opencl_backend.OpenCLSampler)
    monkeypatch.setattr(opencl_backend, "device_has_fp64", lambda device=None: False)
    assert isinstance(stability._map_reference(ref, cl), FastConductor)
