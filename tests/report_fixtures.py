"""Realistic results files for the report tests, made by the real CLI.

``passing_run`` checks the reference GGX sampler; ``failing_run`` checks a planted-bug adapter
(written to a file here) whose pdf is that of the swapped roughnesses (alpha_u <-> alpha_v):
the sampled directions then do not follow pdf() and chi2 fails for an anisotropic material,
while an isotropic material (where the swap changes nothing) still passes.
``other_checks_run`` adds results shaped like those of the other checks (weight, reciprocity,
furnace, stability, calibrate): synthetic dicts with the fields those checks report, to test
that the generic sections render them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .conftest import run_cli

GGX = "ggx:alpha_u=0.2,alpha_v=0.05"
GGX_ISO = "ggx:alpha_u=0.3,alpha_v=0.3"

SWAPPED_ADAPTER = '''
"""A planted bug: pdf() and sample()'s pdf are those of the swapped roughnesses."""
import numpy as np
from bsdfcheck.reference_impl.bsdf import ConductorBSDF


class SwappedAlphaPdf:
    def __init__(self, material):
        self.bsdf = ConductorBSDF(dict(material))
        wrong = dict(material)
        wrong["alpha_u"], wrong["alpha_v"] = material["alpha_v"], material["alpha_u"]
        self.wrong = ConductorBSDF(wrong)

    def sample(self, wi, u):
        wo, true_pdf, _w = self.bsdf.sample(wi, u)
        pdf = self.wrong.pdf(wi, wo)
        f = self.bsdf.eval(wi, wo)
        ok = (true_pdf > 0) & (pdf > 0)
        weight = np.where(ok, f * np.abs(wo[:, 2]) / np.where(ok, pdf, 1.0), 0.0)
        return wo, np.where(ok, pdf, 0.0), weight

    def pdf(self, wi, wo):
        return self.wrong.pdf(wi, wo)

    def eval(self, wi, wo):
        return self.bsdf.eval(wi, wo)
'''


def write_swapped_adapter(directory: Path) -> str:
    """Write the planted-bug adapter; returns its ``file.py:Class`` spec."""
    path = Path(directory) / "swapped_alpha_adapter.py"
    path.write_text(SWAPPED_ADAPTER)
    return f"{path}:SwappedAlphaPdf"


def passing_run(directory: Path, samples: str = "1e5", extra: tuple[str, ...] = ()) -> tuple[Path, object]:
    """Check the reference GGX at wi = (45, 30); returns (results.json, CompletedProcess)."""
    out = Path(directory) / "passing.json"
    proc = run_cli("check", "--adapter", "reference", "--material", GGX, "--wi-theta", "45", "--wi-phi", "30",
                   "--samples", samples, "--seed", "1", "--checks", "chi2", "--json", str(out), *extra)
    return out, proc


def failing_run(directory: Path, samples: str = "1e5", extra: tuple[str, ...] = ()) -> tuple[Path, object]:
    """Check the swapped-alpha adapter on an isotropic (passes) and an anisotropic GGX (fails)."""
    spec = write_swapped_adapter(directory)
    out = Path(directory) / "failing.json"
    proc = run_cli("check", "--adapter", spec, "--material", GGX_ISO, "--material", GGX, "--wi-theta", "45",
                   "--wi-phi", "30", "--samples", samples, "--seed", "1", "--checks", "chi2", "--json", str(out),
                   *extra)
    return out, proc


def _base(check: str, passed: bool, p_value=None, **kw) -> dict:
    d = {
        "check": check, "material": {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}, "material_spec": GGX,
        "wi": {"theta_deg": 45.0, "phi_deg": 30.0, "vector": [0.612, 0.354, 0.707]}, "passed": passed,
        "p_value": p_value, "statistic": None, "dof": None, "samples": 4096, "alpha": 0.01, "runtime_s": 0.05,
        "adapter": "reference", "seed": 7, "status": "passed" if passed else "failed", "reason": "",
        "min_detectable_effect": None, "detectable": {}, "hard_failures": [], "details": {}, "data": {},
    }
    d.update(kw)
    return d


def other_checks_results(seed: int = 3) -> list[dict]:
    """Results shaped like the weight, reciprocity, furnace, stability and calibrate checks."""
    rng = np.random.default_rng(seed)
    cos_i = np.linspace(0.05, 1.0, 12)
    return [
        _base("weight", True, details={"max_rel_error": 3.1e-13, "tolerance": 1e-6, "n_compared": 4096},
              data={"rel_errors": (10.0 ** rng.uniform(-16, -12, 300)).tolist()}),
        _base("reciprocity", False, reason="f(wi, wo) != f(wo, wi) for 12 of 4096 pairs (max rel error 0.31)",
              details={"max_rel_error": 0.31, "tolerance": 1e-6, "violations": 12},
              data={"rel_errors": np.r_[10.0 ** rng.uniform(-16, -13, 280), rng.uniform(0.01, 0.31, 12)].tolist()}),
        _base("furnace", True, details={"max_albedo": 0.991, "bound": 1.0},
              data={"cos_theta_i": cos_i.tolist(), "albedo": (0.99 - 0.2 * (1 - cos_i) ** 3).tolist()}),
        _base("stability", False, reason="NaN pdf at alpha_u=1e-4", details={"cases": 6, "failures": 1},
              data={"cases": [{"parameter": "alpha_u", "value": v, "nan": int(v == 1e-4), "passed": v != 1e-4}
                              for v in (1e-4, 1e-3, 0.01, 0.1, 1.0, 2.0)]}),
        _base("calibrate", True, p_value=0.42, details={"runs": 200, "ks_statistic": 0.061},
              data={"p_values": rng.uniform(0, 1, 200).tolist()}),
    ]


def other_checks_run(directory: Path, base_json: Path) -> Path:
    """A results file: the chi2 results of ``base_json`` plus the other checks' results."""
    run = json.loads(Path(base_json).read_text())
    run["results"] = run["results"] + other_checks_results()
    run["passed"] = all(r["passed"] for r in run["results"])
    out = Path(directory) / "mixed.json"
    out.write_text(json.dumps(run))
    return out
