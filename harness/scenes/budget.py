"""The sample budget of a scene's plan, split across its BSDFs by pixel coverage with a floor.

Each tested BSDF ``i`` has ``tasks_i`` tasks (its incident directions x its checks, the ``diff`` case
included). Of a total of ``T`` samples (over every task of the plan), BSDF ``i`` gets

    B_i = F tasks_i + (T - F sum_j tasks_j) c_i / sum_j c_j

where ``c_i`` is its pixel coverage and ``F`` the floor per task: the sample count at which chi2 (the
one check with a power analysis) detects a Cohen's ``w`` of ``min_effect`` with power 0.8 at the
per-test significance of the plan (docs/math.md 5): ``F = lambda / w^2`` with ``lambda`` the
non-centrality solving ``ncx2.sf(chi2.isf(alpha, dof), dof, lambda) = 0.8``, for the default
100 x 50 grid's ``dof = 4999`` (pooling only lowers dof, which lowers the floor: the figure is an upper
bound). When ``T`` cannot pay every floor the floors are scaled down together and every share says
which ``w`` it buys instead. Each task of BSDF ``i`` runs ``n_i = B_i / tasks_i`` samples.

``--budget SECONDS`` becomes ``T`` in the command (:mod:`bsdfcheck.cli`): bsdfcheck.budget's pilot
measures each case's cost per sample and :func:`split_for_seconds` finds the largest ``T`` whose split
fits the seconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

#: Default smallest chi2 effect (Cohen's w) every visible BSDF is tested to.
DEFAULT_MIN_EFFECT = 0.05
#: Degrees of freedom of the default chi2 grid (100 x 50 cells, before pooling).
DEFAULT_DOF = 100 * 50 - 1
POWER = 0.8
#: Fewest samples per task (chi2's own floor, bsdfcheck.plans.MIN_CHI2_SAMPLES) and most.
MIN_TASK_SAMPLES = 100
MAX_TASK_SAMPLES = 10**10


@dataclass(frozen=True)
class Share:
    """What one BSDF gets: coverage, tasks, samples per task, and the effect they buy.

    Attributes
    ----------
    id, coverage, tasks
        The BSDF, its pixel coverage and its task count.
    samples
        Samples per task (every check and wi of its cases).
    total
        ``samples * tasks``.
    floor
        The floor per task for ``min_effect``.
    mde_w
        Smallest chi2 effect (Cohen's w) detected with power 0.8 at ``samples``.
    meets_floor
        Whether ``samples >= floor``.
    """

    id: str
    coverage: float
    tasks: int
    samples: int
    total: int
    floor: int
    mde_w: float
    meets_floor: bool


def noncentrality(alpha: float, dof: int = DEFAULT_DOF, power: float = POWER) -> float:
    """``lambda = N w^2`` at which chi2 detects ``w`` with ``power`` (bsdfcheck.statistics.min_detectable_effect)."""
    from bsdfcheck.statistics import min_detectable_effect

    return min_detectable_effect(1, dof, alpha, power) ** 2


def floor_samples(min_effect: float, alpha: float, dof: int = DEFAULT_DOF) -> int:
    """Samples per task for chi2 to detect ``w = min_effect`` with power 0.8 (module docstring)."""
    if not (math.isfinite(min_effect) and min_effect > 0):
        raise ValueError("min_effect must be > 0")
    return int(min(max(math.ceil(noncentrality(alpha, dof) / min_effect**2), MIN_TASK_SAMPLES), MAX_TASK_SAMPLES))


def split_budget(coverage: dict[str, float], tasks: dict[str, int], total: int, floor: int,
                 lam: float | None = None) -> dict[str, Share]:
    """Split ``total`` samples across BSDFs by coverage with a per-task ``floor`` (module docstring).

    Parameters
    ----------
    coverage, tasks
        Per BSDF id: pixel coverage (> 0 for the visible ones) and task count (> 0).
    total
        Samples over every task of the plan.
    floor
        Samples per task every BSDF gets first (when ``total`` pays for them).
    lam
        The non-centrality of :func:`noncentrality` (for ``mde_w``); None leaves ``mde_w`` NaN.
    """
    ids = [i for i in coverage if tasks.get(i, 0) > 0]
    if not ids:
        return {}
    floor_total = sum(floor * tasks[i] for i in ids)
    c_sum = sum(max(coverage[i], 0.0) for i in ids)
    out: dict[str, Share] = {}
    for i in ids:
        share_c = max(coverage[i], 0.0) / c_sum if c_sum > 0 else 1.0 / len(ids)
        if total >= floor_total:
            b = floor * tasks[i] + (total - floor_total) * share_c
        else:
            b = total * floor * tasks[i] / floor_total
        n = int(min(max(b // tasks[i], MIN_TASK_SAMPLES), MAX_TASK_SAMPLES))
        mde = math.sqrt(lam / n) if lam is not None else float("nan")
        out[i] = Share(id=i, coverage=coverage[i], tasks=tasks[i], samples=n, total=n * tasks[i], floor=floor,
                       mde_w=mde, meets_floor=n >= floor)
    return out


def split_for_seconds(coverage: dict[str, float], tasks: dict[str, int], seconds: float,
                      cost: Callable[[dict[str, int]], float], floor: int,
                      lam: float | None = None) -> dict[str, Share]:
    """The split of the largest total whose predicted cost (``cost({id: samples per task})``) fits ``seconds``.

    ``cost`` is monotone in the samples (bsdfcheck.budget's linear fits ``a + b N`` per task); the
    total is found by bisection on a log scale to 1 %.
    """
    def fits(total: float) -> bool:
        shares = split_budget(coverage, tasks, int(total), floor, lam)
        return cost({i: s.samples for i, s in shares.items()}) <= seconds

    n_tasks = sum(tasks.get(i, 0) for i in coverage)
    lo, hi = float(MIN_TASK_SAMPLES * max(n_tasks, 1)), float(MAX_TASK_SAMPLES)
    if not fits(lo):
        return split_budget(coverage, tasks, int(lo), floor, lam)
    if fits(hi):
        return split_budget(coverage, tasks, int(hi), floor, lam)
    while hi / lo > 1.01:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return split_budget(coverage, tasks, int(lo), floor, lam)
