"""Helpers shared by the gate, database and dashboard tests."""

from __future__ import annotations

from pathlib import Path

GOOD = "from bsdfcheck.adapters.reference import ReferenceAdapter as Adapter  # noqa: F401\n"
# run_cli puts the repository root on PYTHONPATH, so the adapter file can import the test helpers.
PLANTED = "from tests.planted_bugs import SwappedAlphasAdapter as Adapter  # noqa: F401\n"
ANISO = "ggx:alpha_u=0.2,alpha_v=0.05"  # fails when the sampler swaps the alphas
ISO = "ggx:alpha_u=0.3,alpha_v=0.3"  # unaffected by the swap
# A fixed seed (the suite is deterministic); the false-failure rate of correct samplers at these
# settings is measured separately (bsdfcheck calibrate), not assumed.
FAST = ("--samples", "2e4", "--grid", "20x10", "--seed", "2", "--no-progress")


def adapter_file(folder: Path, planted: bool) -> str:
    """Write ``folder/renderer_bsdf.py`` (correct or planted) and return its adapter spec.

    The spec (and so every check key) stays the same when the file changes, like a renderer's
    adapter from one commit to the next.
    """
    path = folder / "renderer_bsdf.py"
    path.write_text(PLANTED if planted else GOOD)
    return f"{path}:Adapter"
