"""From a :class:`~bsdfcheck.scenes.model.Scene` to a plan: cases, the budget split, the TOML text, the table.

:func:`scene_cases` decides what each BSDF becomes (a case for its adapter from its chosen directions,
plus a ``diff`` case where it has a reference-model material; nothing, with the reason, where it is
unused, invisible or untestable). :func:`plan_document` writes the plan as TOML (``tomlkit``) with a
comment per case (material id, where it is defined, pixel coverage, incident-angle range, what its
share buys); ``bsdfcheck.plans.load_plan`` reads it unchanged. :func:`materials_table` is the
table the command prints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .budget import Share
from .directions import DEFAULT_QUANTILES, choose_wi, theta_range
from .model import Scene, SceneBSDF

#: The checks each scene case runs (``--checks`` overrides them); ``diff`` cases run ``diff``.
DEFAULT_CHECKS = ("chi2", "pdf-integral", "weight", "reciprocity")


@dataclass(frozen=True)
class SceneCase:
    """What one BSDF of the scene becomes.

    ``wi`` empty and ``skipped`` set: it is listed, not tested (``skipped`` says why).
    """

    bsdf: SceneBSDF
    wi: tuple[tuple[float, float], ...]
    checks: tuple[str, ...]
    diff: bool
    skipped: str = ""

    @property
    def tasks(self) -> int:
        """Tasks of its cases: directions x (checks + diff)."""
        return len(self.wi) * (len(self.checks) + (1 if self.diff else 0))


def _why_not(b: SceneBSDF) -> str:
    if not b.used:
        return "unused: no shape refers to it"
    for n in b.notes:
        if n.startswith("not tested: "):
            return n[len("not tested: "):]
    if not b.adapter:
        return "no adapter for it"
    if b.coverage <= 0 or not len(b.wi):
        return "not visible from the camera (no first hit)"
    return ""


def scene_cases(scene: Scene, checks: tuple[str, ...] = DEFAULT_CHECKS, n_quantiles: int = DEFAULT_QUANTILES,
                ) -> list[SceneCase]:
    """One :class:`SceneCase` per BSDF of the scene, in the scene's order."""
    out = []
    for b in scene.bsdfs:
        why = _why_not(b)
        if why:
            out.append(SceneCase(b, (), tuple(checks), False, why))
            continue
        wi = tuple(choose_wi(b.wi, b.weights, n=n_quantiles))
        if not wi:
            out.append(SceneCase(b, (), tuple(checks), False, "no direction of positive weight"))
            continue
        out.append(SceneCase(b, wi, tuple(checks), b.reference is not None))
    return out


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def _wi_range(b: SceneBSDF) -> str:
    r = theta_range(b.wi, b.weights)
    return "-" if r is None else f"{r[0]:.1f}..{r[1]:.1f} deg"


def _plain(material: dict[str, Any]) -> dict[str, Any]:
    """A material table for TOML: numbers and strings (bools as true/false strings)."""
    out: dict[str, Any] = {}
    for k, v in material.items():
        if isinstance(v, bool):
            out[k] = "true" if v else "false"
        elif isinstance(v, (int, float, str)):
            out[k] = v
        else:
            out[k] = str(v)
    return out


def plan_document(scene: Scene, cases: list[SceneCase], shares: dict[str, Share], *, name: str, seed: int = 1,
                  alpha: float = 0.01, min_effect: float | None = None, budget_note: str = "") -> str:
    """The plan as TOML text with a comment per case (module docstring)."""
    import tomlkit

    doc = tomlkit.document()
    doc.add(tomlkit.comment(f"bsdfcheck plan from the {scene.format} scene {scene.path} (`bsdfcheck scene`)"))
    doc.add(tomlkit.comment("each case: one BSDF the scene uses, from the incident directions its first hits produce "
                            "(docs/scenes.md)"))
    for n in scene.notes:
        doc.add(tomlkit.comment(f"note: {n}"))
    if budget_note:
        doc.add(tomlkit.comment(budget_note))
    if min_effect is not None:
        doc.add(tomlkit.comment(f"floor: every visible BSDF gets enough samples for chi2 to detect w >= {min_effect:g} "
                                "(power 0.8) where the budget allows"))
    for c in cases:
        if c.skipped:
            doc.add(tomlkit.comment(f"skipped: {c.bsdf.id} ({c.bsdf.kind}, {c.bsdf.source}): {c.skipped}"))
    doc.add(tomlkit.nl())
    doc.add("name", name)
    doc.add("seed", seed)
    doc.add("alpha", alpha)
    aot = tomlkit.aot()
    for c in cases:
        if c.skipped:
            continue
        b = c.bsdf
        s = shares.get(b.id)
        samples = s.samples if s is not None else 1_000_000
        lines = [
            f"{b.id} ({b.kind}, defined at {b.source}): {_pct(b.coverage)} of the pixels, theta_i {_wi_range(b)} "
            f"({len(b.wi)} first hits)",
            f"wi: {len(c.wi)} directions: weighted quantiles of theta_i and the most grazing direction seen",
        ]
        if s is not None:
            buys = f"chi2 detects w >= {s.mde_w:.3g}" if s.mde_w == s.mde_w else "its share"
            lines.append(f"share: {samples:,} samples per check and wi ({s.total:,} in all) buys: {buys}"
                         + ("" if s.meets_floor else f" (below the floor of {s.floor:,}: the budget is too small)"))
        lines += [f"note: {n}" for n in b.notes]
        for diff in ((False, True) if c.diff else (False,)):
            t = tomlkit.table()
            for line in lines if not diff else [f"{b.id}: diff against bsdfcheck's reference model "
                                                f"({b.reference.get('model') if b.reference else '?'})"]:
                t.add(tomlkit.comment(line))
            t.add("adapter", b.adapter)
            mat = tomlkit.inline_table()
            mat.update(_plain(b.reference if diff and b.reference is not None else b.material))
            arr = tomlkit.array()
            arr.append(mat)
            t.add("materials", arr)
            wi = tomlkit.array()
            for w in c.wi:
                wi.append([float(w[0]), float(w[1])])
            t.add("wi", wi)
            t.add("checks", ["diff"] if diff else list(c.checks))
            t.add("samples", samples)
            aot.append(t)
    doc.add("cases", aot)
    return tomlkit.dumps(doc)


def materials_table(scene: Scene, cases: list[SceneCase], shares: dict[str, Share]) -> str:
    """The table the command prints: id, kind, coverage, wi range, cases, samples (and why not tested)."""
    rows = [("id", "kind", "coverage", "theta_i", "cases", "samples", "")]
    for c in cases:
        b = c.bsdf
        s = shares.get(b.id)
        n_cases = 0 if c.skipped else (2 if c.diff else 1)
        rows.append((b.id, b.kind, _pct(b.coverage), _wi_range(b), str(n_cases),
                     f"{s.samples:,}" if s is not None and not c.skipped else "-",
                     c.skipped and f"not tested: {c.skipped}"))
    widths = [max(len(r[k]) for r in rows) for k in range(6)]
    lines = []
    for r in rows:
        lines.append("  ".join(r[k].ljust(widths[k]) for k in range(6)) + (f"  {r[6]}" if r[6] else ""))
    return "\n".join(line.rstrip() for line in lines)


_RANK = {"failed": 4, "error": 3, "inconclusive": 2, "passed": 1}


def bsdf_verdicts(cases: list[SceneCase], plan: Any, run: Any) -> dict[str, tuple[str, str]]:
    """Per BSDF id: its verdict (the worst of its results: failed > error > inconclusive > passed; only
    ``not_applicable`` results: ``not tested``) and a short reason.

    ``cases`` are the tested :class:`SceneCase` in plan order (a ``diff`` case follows its BSDF's case);
    ``plan`` the loaded plan, ``run`` its :class:`~bsdfcheck.results.RunResult`.
    """
    owner: dict[tuple[str, str], str] = {}
    case_ids = [c.bsdf.id for c in cases for _ in range(2 if c.diff else 1)]
    for pc, bid in zip(plan.cases, case_ids, strict=True):
        for spec in pc.material_specs:
            owner[(pc.adapter, spec)] = bid
    worst: dict[str, tuple[int, str, str]] = {}
    for r in run.results:
        found = owner.get((r.adapter, r.material_spec))
        if found is None:
            continue
        bid = found
        status = r.status.value if hasattr(r.status, "value") else str(r.status)
        rank = _RANK.get(status, 0)
        wi = f"({r.wi.get('theta_deg', 0):g},{r.wi.get('phi_deg', 0):g})"
        why = "" if status == "passed" else f"{r.check} wi={wi}: {r.reason or status}"
        if bid not in worst or rank > worst[bid][0]:
            worst[bid] = (rank, status, why)
    out: dict[str, tuple[str, str]] = {}
    for c in cases:
        rank, status, why = worst.get(c.bsdf.id, (0, "not tested", "no result"))
        out[c.bsdf.id] = ("not tested", why or "not applicable") if rank == 0 else (status, why)
    return out
