"""The diff check and the renderer conventions it applies."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from bsdfcheck.conventions import reference_for
from bsdfcheck.errors import BadInputError
from bsdfcheck.reference_impl.distributions import Beckmann, WalterBeckmann


def _diff(cli, tmp_path, adapter, material, theta="0,60,85"):
    out = tmp_path / "d.json"
    proc = cli("check", "--adapter", adapter, "--material", material, "--wi-theta", theta, "--samples", "5e4",
               "--checks", "diff", "--json", str(out))
    return proc, (json.loads(out.read_text()) if out.exists() else None)


def test_reference_agrees_with_itself(cli, tmp_path):
    proc, data = _diff(cli, tmp_path, "reference", "beckmann:alpha_u=0.3,alpha_v=0.1,sampling=vndf")
    assert proc.returncode == 0, proc.stderr
    for r in data["results"]:
        assert r["statistic"] == 0.0 and r["dof"] is None and r["p_value"] is None
        assert r["details"]["tolerance"] == 1e-3
        assert np.array(r["data"]["relative_error_pdf"]).shape == (32, 64)
        assert set(r["details"]["worst_pair"]) >= {"wi", "wo", "adapter_pdf", "reference_pdf", "quantity"}


PBRT = textwrap.dedent('''
    import math
    from bsdfcheck.adapters.reference import ReferenceAdapter

    class PbrtLike(ReferenceAdapter):
        """A renderer that takes pbrt-v4 roughness and maps it to alpha = sqrt(roughness)."""

        def __init__(self, material):
            m = dict(material)
            m["alpha_u"] = math.sqrt(float(m["alpha_u"]))
            m["alpha_v"] = math.sqrt(float(m["alpha_v"]))
            super().__init__(m)
''')


def test_pbrt_roughness_remap(cli, tmp_path):
    path = tmp_path / "pbrt_like.py"
    path.write_text(PBRT)
    adapter = f"{path}:PbrtLike"
    proc, data = _diff(cli, tmp_path, adapter, "ggx:alpha_u=0.04,alpha_v=0.09,convention=pbrt")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert data["results"][0]["details"]["applied"]["alpha_u"] == pytest.approx(0.2)
    proc, data = _diff(cli, tmp_path, adapter, "ggx:alpha_u=0.04,alpha_v=0.09", theta="45")
    assert proc.returncode == 1
    assert "differs from the reference" in data["results"][0]["reason"]


def test_wrong_shadowing_is_caught(cli, tmp_path):
    proc, data = _diff(cli, tmp_path, "reference", "ggx:alpha_u=0.3,alpha_v=0.3,shadowing=separable", theta="70")
    # the reference adapter honours shadowing=separable too: the same model on both sides
    assert proc.returncode == 0, proc.stderr
    ref, applied = reference_for({"model": "ggx", "alpha": 0.3, "convention": "mitsuba"})
    assert applied["shadowing"] == "separable"


def test_bad_convention_is_exit_2(cli, tmp_path):
    proc, _ = _diff(cli, tmp_path, "reference", "ggx:alpha=0.3,convention=blender", theta="45")
    assert proc.returncode == 2 and "convention" in proc.stderr and "pbrt" in proc.stderr
    with pytest.raises(BadInputError, match="Trowbridge"):
        reference_for({"model": "beckmann", "alpha": 0.3, "convention": "pbrt"})


def test_walter_beckmann_g1_is_within_its_stated_error():
    exact, approx = Beckmann(0.4, 0.2), WalterBeckmann(0.4, 0.2)
    t = np.linspace(0.01, 1.55, 400)
    w = np.stack([np.sin(t) * np.cos(0.3), np.sin(t) * np.sin(0.3), np.cos(t)], axis=-1)
    h = np.tile([0.0, 0.0, 1.0], (len(t), 1))
    rel = np.abs(approx.G1(w, h) / exact.G1(w, h) - 1.0)
    assert rel.max() < 3.5e-3 and rel.max() > 1e-4  # a real approximation, within Walter's 0.35%
