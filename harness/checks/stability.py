"""Stability at the extremes (docs/math.md 4 and 7), through the adapter protocol.

Sweeps, for the model of the material under test (every other key is kept):

- GGX / Beckmann: alpha 1e-4 .. 2 and anisotropy 1000:1; AS-Blinn: exponents -1.9 .. 1e7 and
  anisotropy 1000:1 (other models: the material itself only);
- cos(theta_i) from 1e-6 to 1 at three azimuths (and, for an adapter that transmits or is
  two-sided, the same directions below the horizon);
- u1, u2 at 0, 2^-24, 0.25, 0.5, 0.75, 1 - 2^-24 and their neighbours (+-2^-20, +-2^-19), plus
  random u. Continuity is tested at the interior special values (0.25, 0.5, 0.75): u need not be
  periodic (Beckmann VNDF's u1 is not an azimuth), so no stencil wraps around 0 or 1.
- for an adapter with ``sample_dimension = 3``: that grid over the 2D sample ``u[:,1:3]`` at every
  lobe-selection number ``u[:,0]`` in the special values and their neighbours at +-2^-20, and
  random u in all three dimensions. Continuity is tested along ``u[:,1]`` and ``u[:,2]`` only
  (named ``u2`` and ``u3`` in the examples): ``u[:,0]`` picks a lobe, and a jump of ``wo`` where it
  crosses a lobe boundary is by design.

It flags NaN/Inf pdf or weight and negative pdf (of samples not marked failed by an exact zero
weight or pdf), non-finite ``wo`` (of any sample), non-unit ``wo`` (of live samples),
NaN/Inf/negative ``pdf()`` / ``eval()`` (at the sampled ``wo``, at grazing ``wo`` and below the horizon), and
discontinuities of ``wo`` at the special u values (a jump more than ``JUMP_RATIO`` times the
neighbouring steps, e.g. the ``atan(tan)`` quarter-point flip). Deterministic: no p-value.

For the reference adapter it also maps the float32 OpenCL sampler against the float64 reference
(its float64 kernel or the oracle; ``bsdfcheck.reference_impl.opencl_backend``, when present) and
reports where precision runs out; the map informs, it does not fail the check. Option
``stability_sweep``: ``full`` (default) or ``material`` (only the material under test).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import time
from typing import Any

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError

from ..results import CheckResult, StabilityDetails, Status, worst_channel
from .base import CheckContext
from .common import finite_rows, protocol_failed, row_dots, row_norms, spherical, vec_list
from .tolerance import EPS, FLOAT64_TINY, adapter_precision
from .transmission import both_sides

U_SPECIALS = (0.0, 2.0**-24, 0.25, 0.5, 0.75, 1.0 - 2.0**-24)
DELTA = 2.0**-20
JUMP_RATIO = 20.0
JUMP_ABS = 1e-4  # above the rounding noise of a float64 wo, far below a half-plane flip (~1)
# A sampler that takes sqrt of a difference of O(1) numbers (disk -> hemisphere, sin from cos)
# has an absolute noise up to sqrt(eps) in wo (float32: 3.5e-4, the 2-4e-4 jitter of pbrt-v4's
# float32 visible-normal sampling near u1 -> 1); a jump must exceed JUMP_SQRT_EPS of those.
JUMP_SQRT_EPS = 4.0
NOISE_RATIO = 4.0  # a jump must also exceed 4x the jitter measured between u and u + 1 float32 ulp
UNIT_TOL = 1e-5
OVERFLOW_COS = 1e-6  # below it (either direction), +Inf from a float32 adapter is float32 overflow
COS_I = (1e-6, 1e-4, 1e-2, 0.1, 0.5, 0.9, 1.0)
PHI_I = (0.0, 0.6, math.pi / 2)
# Extreme incident angles, down to the smallest normal double and exactly 0 (one azimuth): an old
# pbrt-v4 D was NaN only for cos theta below ~5e-12 (float32 cos^4 underflows to 0, tan^2 is huge).
EXTREME_COS_I = (1e-9, 1e-12, 1e-15, 1e-30, 1e-100, 1e-300, FLOAT64_TINY, 0.0)
EXTREME_PHI_I = 0.6
# cos theta_o of the grazing pdf()/eval() probes (at four azimuths), also down to 0.
GRAZE_COS = (0.0, FLOAT64_TINY, 1e-300, 1e-100, 1e-30, 1e-15, 1e-12, 1e-9, 1e-6, 1e-3)
ALPHA_SWEEP = [(a, a) for a in (1e-4, 1e-3, 1e-2, 0.1, 0.5, 1.0, 2.0)] + [(1e-3, 1.0), (1.0, 1e-3), (2e-3, 2.0)]
EXP_SWEEP = [(e, e) for e in (-1.9, -1.0, 0.0, 1.0, 10.0, 100.0, 1e3, 1e4, 1e5, 1e6, 1e7)] + [
    (1.0, 1000.0),
    (1e4, 10.0),
    (1e7, 1e4),
]
N_RANDOM = 2048
#: cos(theta_i) of the float32 map's cells (:func:`float32_map`, at phi_i = 0.6).
F32_MAP_COS = (1e-4, 1e-2, 0.5, 1.0)
ISSUE_KINDS = (
    "nan_inf_pdf",
    "nan_inf_weight",
    "negative_pdf",
    "non_finite_wo",
    "non_unit_wo",
    "nan_inf_pdf_eval",
    "negative_pdf_eval",
    "nan_inf_eval",
    "negative_eval",
    "discontinuity",
)


def sweep_materials(material: dict[str, Any], mode: str = "full") -> list[dict[str, Any]]:
    """The materials of the sweep: the material itself first, then its model's extremes."""
    out = [dict(material)]
    if mode != "full":
        return out
    model = str(material.get("model", "")).lower()
    base = {k: v for k, v in material.items() if k not in ("alpha", "alpha_u", "alpha_v", "exponent",
                                                              "exponent_u", "exponent_v")}
    if model in ("ggx", "beckmann"):
        out += [{**base, "alpha_u": a, "alpha_v": b} for a, b in ALPHA_SWEEP]
    elif model == "blinn":
        out += [{**base, "exponent_u": a, "exponent_v": b} for a, b in EXP_SWEEP]
    return out


def incident_directions(both_sides: bool = False) -> np.ndarray:
    """The swept incident directions (cos theta_i from 1 down to 2.2e-308 and exactly 0).

    ``both_sides`` (an adapter that transmits or is two-sided): the same directions mirrored below
    the horizon too (cos theta_i from -2.2e-308 down to -1; docs/math.md 10).
    """
    dirs = []
    for c in COS_I:
        for p in PHI_I if c < 1.0 else (0.0,):
            dirs.append(spherical(np.array(c), np.array(p)))
    for c in EXTREME_COS_I:
        dirs.append(spherical(np.array(c), np.array(EXTREME_PHI_I)))
    out = np.array(dirs)
    if both_sides:
        below = out[out[:, 2] > 0.0] * np.array([1.0, 1.0, -1.0])
        out = np.concatenate([out, below])
    return out


def jump_floor(precision: str) -> float:
    """The absolute part of the jump threshold: ``max(JUMP_ABS, JUMP_SQRT_EPS sqrt(eps))`` of the precision."""
    return max(JUMP_ABS, JUMP_SQRT_EPS * math.sqrt(EPS[precision]))


def ulp_step(u: np.ndarray) -> np.ndarray:
    """``u`` moved up by one float32 ulp (down at the top of [0, 1)): the nearest distinct float32 input."""
    u32 = u.astype(np.float32)
    up = np.nextafter(u32, np.float32(1.0))
    down = np.nextafter(u32, np.float32(0.0))
    return np.where(up < 1.0, up, down).astype(np.float64)


def _u_axis() -> np.ndarray:
    """Special values with neighbours at +-DELTA and +-2 DELTA (circular in [0, 1))."""
    vals = []
    for s in U_SPECIALS:
        for k in (-2, -1, 0, 1, 2):
            vals.append((s + k * DELTA) % 1.0)
    return np.array(vals)


def _jumps(wo: np.ndarray, live: np.ndarray, floor: float = JUMP_ABS, noise: np.ndarray | None = None) -> np.ndarray:
    """Discontinuity flags of 5-point stencils ``(s-2d, s-d, s, s+d, s+2d)``: shape (M, 5, 3) -> (M,).

    A jump: a step touching ``s`` above ``JUMP_RATIO`` times the outer steps plus
    ``max(floor, NOISE_RATIO * noise)``, ``noise`` (M,) the stencil's measured precision jitter.
    """
    d = row_norms(np.diff(wo, axis=1))  # (M, 4) steps (np.linalg.norm's bits, by components)
    ok = live[:, :-1] & live[:, 1:]
    d = np.where(ok, d, np.nan)
    centre = np.fmax(d[:, 1], d[:, 2])  # steps touching s
    outer = np.fmax(d[:, 0], d[:, 3])
    absolute = np.full(len(wo), floor) if noise is None else np.fmax(floor, NOISE_RATIO * noise)
    with np.errstate(invalid="ignore"):
        jump = (centre > JUMP_RATIO * outer + absolute) & np.isfinite(outer)
    return jump


class _Tally:
    def __init__(self):
        self.counts = dict.fromkeys(ISSUE_KINDS, 0)
        self.examples: dict[str, dict[str, Any]] = {}
        self.samples = 0
        self.precision: tuple[str, str] | None = None
        self.noise = 0.0  # largest wo jitter between u and u + 1 float32 ulp at the stencil points
        self.jump_floor = JUMP_ABS
        self.overflow = 0  # +Inf pdf()/eval() of a float32 adapter at cos theta < OVERFLOW_COS
        self.overflow_example: dict[str, Any] | None = None

    def add(self, kind: str, mask: np.ndarray, example):
        n = int(np.count_nonzero(mask))
        if n:
            self.counts[kind] += n
            if kind not in self.examples:
                self.examples[kind] = example(int(np.flatnonzero(mask)[0]))


def _lobe_axis() -> np.ndarray:
    """The lobe-selection numbers ``u[:,0]`` probed for ``sample_dimension = 3``: the special values
    and their neighbours at +-DELTA (both sides of a lobe boundary at a special value)."""
    return np.unique(np.array([(s + k * DELTA) % 1.0 for s in U_SPECIALS for k in (-1, 0, 1)]))


@functools.lru_cache(maxsize=1)
def _probe_grid() -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray], np.ndarray, tuple[str, ...]]:
    """The parts of a probe that do not depend on the material or ``wi`` (built once per process).

    The u axis of special values, its 2D grid, the stencil points (not their centres: a defect at
    exactly s must not count as jitter) moved by one float32 ulp along the stencil's axis (the
    jitter measures precision noise), and the grazing ``wo`` probes with their labels. Callers
    must not modify the arrays (they are read-only).
    """
    ax = _u_axis()
    n_ax = len(ax)
    u1, u2 = np.meshgrid(ax, ax, indexing="ij")
    grid = np.stack([u1.ravel(), u2.ravel()], -1)
    outer = np.array([5 * k + j for k in range(len(U_SPECIALS)) for j in (0, 1, 3, 4)
                      if 2 * DELTA <= U_SPECIALS[k] <= 1.0 - 2 * DELTA])
    nudged = []
    for axis in (0, 1):
        pts = grid.reshape(n_ax, n_ax, 2)[outer] if axis == 0 else grid.reshape(n_ax, n_ax, 2)[:, outer]
        pts = pts.reshape(-1, 2).copy()  # the 2D sample (u0, if any, is prepended by the caller)
        pts[:, axis] = ulp_step(pts[:, axis])
        nudged.append(pts)
    phis = np.array([0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi])
    graze = np.concatenate([spherical(np.full(4, c), phis) for c in GRAZE_COS])
    labels = tuple(f"grazing wo, cos theta_o = {c:.3g}" for c in GRAZE_COS for _ in phis)
    for a in (ax, grid, outer, graze, *nudged):
        a.setflags(write=False)
    return ax, grid, outer, nudged, graze, labels


def _slices(adapter) -> list[tuple[float | None, bool]]:
    """The ``(u0, first)`` slices of one ``wi``: the 2D grid of special values, and for
    ``sample_dimension = 3`` that grid at every lobe-selection number of :func:`_lobe_axis`
    (random ``u`` and the grazing probes with the first one only)."""
    if int(getattr(adapter, "sample_dimension", 2)) == 2:
        return [(None, True)]
    return [(float(u0), k == 0) for k, u0 in enumerate(_lobe_axis())]


def _slice_u(u0: float | None, first: bool, rng) -> np.ndarray:
    """The ``u`` of one slice: the grid, the random ``u`` (``first`` only) and the stencils moved by one ulp."""
    _ax, grid, _outer, nudged, _graze, _labels = _probe_grid()
    n_random = N_RANDOM if first else 0
    if u0 is None:
        return np.concatenate([grid, rng.random((n_random, 2)), *nudged])

    def lead(a: np.ndarray) -> np.ndarray:
        return np.column_stack([np.full(len(a), u0), a])

    return np.concatenate([lead(grid), rng.random((n_random, 3)), *(lead(a) for a in nudged)])


def _slices_u(slices: list[tuple[float | None, bool]], rng) -> tuple[list[np.ndarray], np.ndarray | None]:
    """``[_slice_u(u0, first, rng) for u0, first in slices]`` and, where every slice is a 2D ``first`` one
    (``u0`` None: a ``sample_dimension = 2`` adapter), the rows of all of them as one array, whose views the
    slices' ``u`` are (else ``None``). The same numbers: one draw of ``k n`` random rows is the ``k`` draws of
    ``n`` rows in order (a Generator's ``random`` takes one double of the stream per number)."""
    if not slices or any(u0 is not None or not first for u0, first in slices):
        return [_slice_u(u0, first, rng) for u0, first in slices], None
    _ax, grid, _outer, nudged, _graze, _labels = _probe_grid()
    n_g, n_sl = len(grid), len(slices)
    out = np.empty((n_sl, n_g + N_RANDOM + sum(len(a) for a in nudged), 2))
    out[:, :n_g] = grid
    out[:, n_g:n_g + N_RANDOM] = rng.random((n_sl * N_RANDOM, 2)).reshape(n_sl, N_RANDOM, 2)
    out[:, n_g + N_RANDOM:] = np.concatenate(nudged)
    return list(out), out.reshape(-1, 2)


def _channel_of(values: np.ndarray, c: int, channels: int) -> np.ndarray:
    """Channel ``c`` of ``eval`` / ``weight`` values: ``(N,)`` for ``(N,)`` values (one value for every
    channel) and column ``c`` of ``(N, channels)`` ones.

    Raises
    ------
    AdapterError
        ``(N, C)`` values with ``C`` other than ``channels`` (a swept material's adapter with another
        channel count than the material under test's).
    """
    if values.ndim == 1:
        return values
    if values.shape[1] != channels:
        raise AdapterError(f"stability: a swept material's adapter returned {values.shape[1]} channel(s), "
                           f"the material under test {channels}")
    return values[:, c]


def _repeat_rows(rows: list[np.ndarray], counts: list[int]) -> np.ndarray:
    """``rows[k]`` repeated ``counts[k]`` times, in order, as one C-ordered ``(sum(counts), 3)`` array (a
    concatenation of broadcast rows is Fortran-ordered, which the kernels' calls would copy): the values of
    ``np.repeat(rows, counts, axis=0)``, filled column by column (a scalar into a strided column: about half
    the time of ``np.repeat`` on 1e5 rows)."""
    vals = np.array(rows, dtype=np.float64).reshape(-1, 3)
    out = np.empty((int(sum(counts)), 3))
    lo = 0
    for row, n in zip(vals, counts, strict=True):
        block = out[lo:lo + n]
        for j in range(3):
            block[:, j] = row[j]
        lo += n
    return out


def _probe_material(adapter, material: dict[str, Any], wis: np.ndarray, tallies: list[_Tally], rng,
                    progress=None, cache: dict[Any, Any] | None = None) -> None:
    """Probe one material at every ``wi`` of ``wis``: each ``(wi, slice)`` of :func:`_slices` as
    :func:`_probe_sampled` and :func:`_probe_evaluated` describe, with one ``sample``, one ``pdf`` and
    one ``eval`` call for all of them (the rows are independent, so the values are those of one call
    per slice; the tally sees the slices in the order of one call each). ``progress(m)`` after each
    ``wi`` with its sample count.

    ``tallies``: one :class:`_Tally` per channel of the adapter's ``eval`` / ``weight`` values (one for
    a scalar adapter or a channel view). Channel ``c``'s tally sees what a run on
    ``adapter.channel(c)`` saw: the same ``wo`` and ``pdf``, column ``c`` of the weight, ``pdf()`` and
    column ``c`` of ``eval()`` at the probe directions of that channel's live samples (a sample is
    live per channel: its weight there is finite and not exactly 0). The calls are made once at the
    union of the channels' probe directions (in row order), and each channel takes its own rows of
    it, in the same order.

    ``cache`` (a dict kept by the caller for this adapter and material, or ``None``): what a slice's
    seed-independent rows gave, stored on the first probe and reused after: ``sample`` at the grid
    and the nudged stencils, ``pdf``/``eval`` at the grid's live ``wo`` and at the fixed probes, and
    the continuity outcome (:func:`_continuity_all`, at the same jump floor) per channel. Only the random
    ``u`` (the seed's) is sampled again, so the tally is what the full probe gives (the rows are
    independent; the same rows give the same values).
    """
    ax = _probe_grid()[0]
    n_grid = len(ax) * len(ax)
    n_ch = len(tallies)
    specs = [(wi, u0, first) for wi in wis for u0, first in _slices(adapter)]
    us, u_all = _slices_u([(u0, first) for _wi, u0, first in specs], rng)  # the rng's draws in slice order
    keys = [(np.asarray(wi, dtype=np.float64).tobytes(), u0) for wi, u0, _f in specs]
    hits = [None if cache is None else cache.get(k) for k in keys]
    n_rand = [N_RANDOM if first else 0 for _wi, _u0, first in specs]
    # Rows to sample: every row of a new slice, the random rows of a cached one.
    fresh = [u if hit is None else u[n_grid:n_grid + nr] for u, hit, nr in zip(us, hits, n_rand, strict=True)]
    w = _repeat_rows([wi for wi, _u0, _f in specs], [len(u) for u in fresh])
    fresh_all = u_all if u_all is not None and all(hit is None for hit in hits) else np.concatenate(fresh)
    wo_all, pdf_all, weight_all = adapter.sample(w, fresh_all)
    cuts = np.cumsum([0] + [len(u) for u in fresh])
    if any(hit is not None for hit in hits):
        # Every slice's rows, in slice order: a cached slice's grid rows, its fresh random rows, its nudged rows.
        def assembled(k: int, part: np.ndarray) -> np.ndarray:
            pieces = []
            for hit, a, b in zip(hits, cuts[:-1], cuts[1:], strict=True):
                held = None if hit is None else hit["sampled"][k]
                pieces += [part[a:b]] if held is None else [held[:n_grid], part[a:b], held[n_grid:]]
            return np.concatenate(pieces)

        wo_all, pdf_all, weight_all = (assembled(k, part) for k, part in enumerate((wo_all, pdf_all, weight_all)))
        cuts = np.cumsum([0] + [len(u) for u in us])
    # The per-row tests of every slice at once (elementwise: a slice's rows of them are its own tests' values).
    rows_geo = _row_geometry(wo_all)
    masks = [_sample_masks(pdf_all, _channel_of(weight_all, c, n_ch), *rows_geo) for c in range(n_ch)]
    slices = []  # per slice: its per-channel states and the union of their probe rows
    for (wi, u0, first), u, nr, a, b in zip(specs, us, n_rand, cuts[:-1], cuts[1:], strict=True):
        wo, pdf, weight = wo_all[a:b], pdf_all[a:b], weight_all[a:b]
        geometry = _sample_geometry(wi, wo, first, (rows_geo[0][a:b], rows_geo[1][a:b]))  # the same for every channel
        sts = [_probe_sampled(adapter, material, wi, tally, u, u0, first, wo, pdf, _channel_of(weight, c, n_ch),
                              geometry, {k: v[a:b] for k, v in masks[c].items()}) for c, tally in enumerate(tallies)]
        n_main = sts[0]["n_main"]
        if n_ch == 1:  # the channel's own probe rows
            live, probe_wo, sel = sts[0]["live"][:n_main], sts[0]["probe_wo"], None
        else:  # the sampled wo live in any channel, then the fixed probes (the same for every channel)
            live = np.logical_or.reduce([st["live"][:n_main] for st in sts])
            fixed = geometry["fixed"]
            probe_wo = np.concatenate([wo[:n_main][live], fixed])
            sel = [np.concatenate([st["live"][:n_main][live], np.ones(len(fixed), dtype=bool)]) for st in sts]
        slices.append({"sts": sts, "wi": wi, "probe_wo": probe_wo, "sel": sel, "n_random": nr,
                       "n_grid_live": int(np.count_nonzero(live[:n_grid])), "n_s": int(np.count_nonzero(live)),
                       "wo": wo, "pdf": pdf, "weight": weight})

    def probed(sl: dict[str, Any], hit) -> np.ndarray:
        # The probe rows to evaluate: all of a new slice, the sampled random ones of a cached slice.
        return sl["probe_wo"] if hit is None else sl["probe_wo"][sl["n_grid_live"]:sl["n_s"]]

    probe_wo = np.concatenate([probed(sl, hit) for sl, hit in zip(slices, hits, strict=True)])
    pw = _repeat_rows([sl["wi"] for sl in slices], [len(probed(sl, hit)) for sl, hit in zip(slices, hits, strict=True)])
    p2_all = adapter.pdf(pw, probe_wo)
    f_all = adapter.eval(pw, probe_wo)
    cuts = np.cumsum([0] + [len(probed(sl, hit)) for sl, hit in zip(slices, hits, strict=True)])
    per_wi = len(specs) // max(len(wis), 1)
    # The continuity outcome of each (slice, channel): the cached one at its floor, else that of an earlier
    # channel with the same live samples and floor (the same function of the same rows), else computed, in
    # one batch per channel.
    continuity: dict[tuple[int, int], dict[str, Any]] = {}
    twins: dict[tuple[int, int], int] = {}
    todo: list[list[int]] = [[] for _ in tallies]
    for k, (sl, hit) in enumerate(zip(slices, hits, strict=True)):
        for c, (st, tally) in enumerate(zip(sl["sts"], tallies, strict=True)):
            if hit is not None and hit["jump_floor"][c] == tally.jump_floor:  # the outcome's floor
                continuity[(k, c)] = hit["continuity"][c]
                continue
            twin = next((e for e, (prev, t) in enumerate(zip(sl["sts"][:c], tallies[:c], strict=True))
                         if t.jump_floor == tally.jump_floor and np.array_equal(prev["live"], st["live"])), None)
            if twin is None:
                todo[c].append(k)
            else:
                twins[(k, c)] = twin
    for c, (ks, tally) in enumerate(zip(todo, tallies, strict=True)):
        outs = _continuity_all([slices[k]["sts"][c] for k in ks], tally.jump_floor)
        continuity.update({(k, c): o for k, o in zip(ks, outs, strict=True)})
    for (k, c), twin in sorted(twins.items()):  # an earlier channel's outcome is resolved first
        continuity[(k, c)] = continuity[(k, twin)]
    for k, (sl, hit, key, a, b) in enumerate(zip(slices, hits, keys, cuts[:-1], cuts[1:], strict=True)):
        p2, f = p2_all[a:b], f_all[a:b]
        if hit is not None:  # the grid's probes, the fresh random ones, the fixed probes
            p2, f = (np.concatenate([c[0], x, c[1]]) for c, x in zip(hit["probed"], (p2, f), strict=True))
        outcomes: list[dict[str, Any]] = []
        for c, (st, tally) in enumerate(zip(sl["sts"], tallies, strict=True)):
            p2_c, f_c = p2, _channel_of(f, c, n_ch)
            if sl["sel"] is not None:
                p2_c, f_c = p2_c[sl["sel"][c]], f_c[sl["sel"][c]]
            outcomes.append(_probe_evaluated(st, tally, p2_c, f_c, continuity[(k, c)]))
        if cache is not None and hit is None:
            g, n_s, nr = sl["n_grid_live"], sl["n_s"], sl["n_random"]
            cache[key] = {
                "sampled": tuple(np.concatenate([c[:n_grid], c[n_grid + nr:]])
                                 for c in (sl["wo"], sl["pdf"], sl["weight"])),
                "probed": tuple((c[:g].copy(), c[n_s:].copy()) for c in (p2, f)),
                "continuity": outcomes,
                "jump_floor": [tally.jump_floor for tally in tallies],
            }
        if progress is not None and (k + 1) % per_wi == 0:
            progress(sum(len(u) for u in us[k + 1 - per_wi:k + 1]))


def _row_geometry(wo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows with finite ``wo`` and those of them off the unit sphere (by more than ``UNIT_TOL``), per row."""
    fin = finite_rows(wo)
    norm = row_norms(wo if fin.all() else np.where(fin[:, None], wo, 0.0))  # (np.where copies even where all hold)
    return fin, fin & (np.abs(norm - 1.0) > UNIT_TOL)


@functools.lru_cache(maxsize=2)
def _below_probes(side: float) -> np.ndarray:
    """The four fixed probes on the other side of the surface than ``wi`` (``side``: +1 above, -1 below),
    at ``cos theta_o = -0.5 side`` (read-only; built once per process)."""
    phis = np.array([0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi])
    out = spherical(np.full(4, -0.5 * side), phis)
    out.setflags(write=False)
    return out


def _sample_geometry(wi: np.ndarray, wo: np.ndarray, first: bool,
                     rows: tuple[np.ndarray, np.ndarray]) -> dict[str, Any]:
    """What :func:`_probe_sampled` takes from ``wi`` and the sampled ``wo`` alone (the same for every
    channel): the rows with finite ``wo`` (``fin``), those off the unit sphere (``off_unit``), the side
    of the surface opposite ``wi`` (``side``) and the fixed ``pdf()`` / ``eval()`` probe directions
    (``fixed``: grazing, mirror and below the horizon for the ``first`` slice of a ``wi``, else none).
    ``rows``: :func:`_row_geometry` of ``wo`` (its rows of the material's whole array)."""
    graze = _probe_grid()[4]
    fin, off_unit = rows
    # pdf() and eval() at the sampled directions and at grazing (down to cos theta_o = 0) and
    # mirror directions and below the horizon.
    mirror = np.array([[-wi[0], -wi[1], wi[2]]])
    side = -1.0 if wi[2] < 0.0 else 1.0  # the other side of the surface than wi's
    below = np.concatenate([mirror * np.array([1.0, 1.0, -1.0]), _below_probes(side)])
    fixed = np.concatenate([graze, mirror, below]) if first else np.zeros((0, 3))
    return {"fin": fin, "off_unit": off_unit, "side": side, "fixed": fixed}


def _sample_masks(pdf: np.ndarray, weight: np.ndarray, fin: np.ndarray, off_unit: np.ndarray) -> dict[str, np.ndarray]:
    """The per-row tests of ``sample``'s answers (one channel's ``(N,)`` weight; ``fin``, ``off_unit``:
    :func:`_row_geometry` of its ``wo``): the rows of each sampled issue kind, and ``live``, the samples
    not marked failed with finite pdf, weight and ``wo``.

    A sample marked failed by an exact zero weight or pdf (the protocol) carries no usable value;
    everything else must be finite and non-negative. ``non_finite_wo`` counts failed samples too:
    renderers may touch ``wo`` first."""
    marked_failed = protocol_failed(pdf, weight)
    live = ~marked_failed & np.isfinite(pdf) & np.isfinite(weight)
    return {"nan_inf_pdf": ~np.isfinite(pdf) & ~marked_failed,
            "nan_inf_weight": ~np.isfinite(weight) & ~marked_failed,
            "negative_pdf": (pdf < 0.0) & ~marked_failed,
            "non_finite_wo": ~fin,
            "non_unit_wo": live & off_unit,
            "live": live & fin}


def _probe_sampled(adapter, material: dict[str, Any], wi: np.ndarray, tally: _Tally, u: np.ndarray,
                   u0: float | None, first: bool, wo: np.ndarray, pdf: np.ndarray,
                   weight: np.ndarray, geometry: dict[str, Any], masks: dict[str, np.ndarray]) -> dict[str, Any]:
    """The first half of one slice: the special-value grid over the 2D sample (after the fixed
    lobe-selection number ``u0``, if any), as ``sample`` answered it at ``u``.

    ``first``: also the random ``u`` (all dimensions) and the grazing / mirror / below-horizon
    ``pdf()`` / ``eval()`` probes, which do not depend on ``u0``. Continuity is tested along the 2D
    sample only: a jump along ``u[:,0]`` is a change of lobe, by design. Returns the slice's state:
    the ``wo`` to probe with ``pdf()`` / ``eval()`` and the tallies of the samples, applied by
    :func:`_probe_evaluated` (in slice order). ``geometry``: :func:`_sample_geometry` of ``wi``,
    ``wo`` and ``first`` (the channels of one slice share it). ``masks``: :func:`_sample_masks` of these
    rows (the caller's rows of a longer array's: read, not modified).
    """
    n_ax = len(_probe_grid()[0])
    n_random = N_RANDOM if first else 0
    tally.samples += len(u)
    n_main = n_ax * n_ax + n_random
    if tally.precision is None:
        tally.precision = adapter_precision(adapter, wo[:n_main], pdf[:n_main], weight[:n_main])
        tally.jump_floor = jump_floor(tally.precision[0])
    cos_i = float(wi[2])

    def ex(i, extra=None):
        d = {"material": material, "wi": vec_list(wi), "u": vec_list(u[i]), "wo": vec_list(wo[i]),
             "pdf": float(pdf[i]), "weight": float(weight[i]), "probe": f"sample() at cos theta_i = {cos_i:.3g}"}
        if extra:
            d.update(extra)
        return d

    geo = geometry
    events = [(kind, masks[kind], ex) for kind in ("nan_inf_pdf", "nan_inf_weight", "negative_pdf", "non_finite_wo",
                                                   "non_unit_wo")]
    live = masks["live"]
    # wo[:n_main][live[:n_main]] gathered by take (the same rows, faster than a boolean mask), then the fixed probes
    probe_wo = np.concatenate([wo.take(np.flatnonzero(live[:n_main]), axis=0), geo["fixed"]])
    return {"material": material, "wi": wi, "u0": u0, "wo": wo, "pdf": pdf, "weight": weight, "live": live,
            "events": events,
            "probe_wo": probe_wo, "n_s": int(np.count_nonzero(live[:n_main])), "side": geo["side"],
            "n_main": n_main}


def _probe_evaluated(st: dict[str, Any], tally: _Tally, p2: np.ndarray, f: np.ndarray,
                     continuity: dict[str, Any]) -> dict[str, Any]:
    """The second half of one slice (:func:`_probe_sampled`): its sample tallies, then ``pdf()`` and
    ``eval()`` at its probe directions and the continuity of ``wo`` at the special values
    (``continuity``: its outcome for these rows, :func:`_continuity_all`). Returns the continuity outcome."""
    graze_labels = _probe_grid()[5]
    for kind, mask, example in st["events"]:
        tally.add(kind, mask, example)
    material, wi = st["material"], st["wi"]
    probe_wo, n_s, side = st["probe_wo"], st["n_s"], st["side"]
    cos_i = float(wi[2])

    def label(i: int) -> str:
        # What probe row i is (only the rows of an example are named).
        if i < n_s:
            return "sampled wo"
        i -= n_s
        if i < len(graze_labels):
            return graze_labels[i]
        if i == len(graze_labels):
            return "mirror wo"
        return "wo below the horizon" if side > 0 else "wo above the horizon"

    def ex2(i):
        return {"material": material, "wi": vec_list(wi), "wo": vec_list(probe_wo[i]),
                "pdf_eval": float(p2[i]), "eval": float(f[i]),
                "probe": f"{label(i)} at cos theta_i = {cos_i:.3g}"}

    # float32 overflow: +Inf is the correctly rounded float32 value of an f or pdf above 3.4e38, which
    # f ~ 1 / cos theta reaches at grazing mirror pairs; reported, not a failure (NaN and -Inf are).
    overflow = np.zeros(len(probe_wo), dtype=bool)
    if tally.precision is not None and tally.precision[0] == "float32":
        extreme = np.minimum(abs(cos_i), np.abs(probe_wo[:, 2])) < OVERFLOW_COS
        overflow = extreme & ((p2 == np.inf) | (f == np.inf))
        n_over = int(np.count_nonzero(overflow))
        if n_over:
            tally.overflow += n_over
            if tally.overflow_example is None:
                tally.overflow_example = ex2(int(np.flatnonzero(overflow)[0]))
    tally.add("nan_inf_pdf_eval", ~np.isfinite(p2) & ~(overflow & (p2 == np.inf)), ex2)
    tally.add("negative_pdf_eval", p2 < 0.0, ex2)
    tally.add("nan_inf_eval", ~np.isfinite(f) & ~(overflow & (f == np.inf)), ex2)
    tally.add("negative_eval", f < 0.0, ex2)
    for noise in continuity["noise"]:
        tally.noise = max(tally.noise, noise)
    for n_jumps, example in continuity["discontinuities"]:
        tally.counts["discontinuity"] += n_jumps
        if "discontinuity" not in tally.examples:
            tally.examples["discontinuity"] = copy.deepcopy(example)  # results share no objects
    return continuity


def _continuity(st: dict[str, Any], jump_floor: float) -> dict[str, Any]:
    """The continuity of one slice's ``wo`` (:func:`_probe_evaluated`): the precision noise of its
    stencils (``noise``: the largest jitter per axis) and its discontinuities (``discontinuities``:
    ``(count, example)`` per special value and axis with jumps), in the order the tally takes them.
    A function of the grid and nudged rows and ``jump_floor`` alone.

    The readable per-slice form: the check runs :func:`_continuity_all`, its batch over many slices,
    which tests/checks/test_stability_memo.py holds to this, bit for bit."""
    ax, _grid, outer, _nudged, _graze, _labels = _probe_grid()
    wo, live, n_main = st["wo"], st["live"], st["n_main"]
    n_ax = len(ax)
    n_out = len(outer) * n_ax
    noises: list[float] = []
    found: list[tuple[int, dict[str, Any]]] = []
    # Precision noise: how far wo moves when u moves by one float32 ulp (stencil points only).
    g_wo = wo[: n_ax * n_ax].reshape(n_ax, n_ax, 3)
    g_live = live[: n_ax * n_ax].reshape(n_ax, n_ax)
    jitter = []
    for axis in (0, 1):
        sl = slice(n_main + axis * n_out, n_main + (axis + 1) * n_out)
        base = (g_wo[outer] if axis == 0 else g_wo[:, outer]).reshape(-1, 3)
        base_live = (g_live[outer] if axis == 0 else g_live[:, outer]).ravel()
        j = np.linalg.norm(wo[sl] - base, axis=1)
        j = np.where(base_live & live[sl], j, np.nan)
        jitter.append(j.reshape((len(outer), n_ax) if axis == 0 else (n_ax, len(outer))))
        if np.any(np.isfinite(j)):
            noises.append(float(np.nanmax(j)))
    # Continuity at the special values, along u1 (u2 fixed) and along u2 (u1 fixed).
    centres = [5 * k + 2 for k in range(len(U_SPECIALS))]
    pos = {int(o): i for i, o in enumerate(outer)}
    for axis in (0, 1):
        stencils = []  # (k, wo (M, 5, 3), live (M, 5), noise (M,)) of the special values u = U_SPECIALS[k]
        for k, c in enumerate(centres):
            if not (2 * DELTA <= U_SPECIALS[k] <= 1.0 - 2 * DELTA):
                continue  # u need not be periodic (e.g. Beckmann VNDF): no stencil wraps around 0 or 1
            sl = slice(c - 2, c + 3)
            cols = [pos[c + o] for o in (-2, -1, 1, 2)]
            if axis == 0:
                st_wo, st_live = g_wo[sl].transpose(1, 0, 2), g_live[sl].T
                noise = np.nanmax(np.where(np.isfinite(jitter[0][cols]), jitter[0][cols], 0.0), axis=0)
            else:
                st_wo, st_live = g_wo[:, sl], g_live[:, sl]
                noise = np.nanmax(np.where(np.isfinite(jitter[1][:, cols]), jitter[1][:, cols], 0.0), axis=1)
            stencils.append((k, st_wo, st_live, noise))
        if not stencils:
            continue
        # One _jumps call for all special values of the axis (its flags are per stencil row).
        jumps = np.split(_jumps(np.concatenate([t[1] for t in stencils]), np.concatenate([t[2] for t in stencils]),
                                jump_floor, np.concatenate([t[3] for t in stencils])),
                         np.cumsum([len(t[1]) for t in stencils])[:-1])
        for (k, st_wo, _, noise), jump in zip(stencils, jumps, strict=True):
            if np.any(jump):
                j = int(np.flatnonzero(jump)[0])
                found.append((int(np.count_nonzero(jump)),
                              _jump_example(st, axis, k, float(ax[j]), st_wo[j], float(noise[j]), jump_floor)))
    return {"noise": noises, "discontinuities": found}


def _jump_example(st: dict[str, Any], axis: int, k: int, u_other: float, stencil: np.ndarray, noise: float,
                  jump_floor: float) -> dict[str, Any]:
    """The example of a discontinuity of slice ``st`` along ``axis`` at ``U_SPECIALS[k]`` (the other
    number ``u_other``): its stencil of five ``wo``, their steps and the threshold they crossed."""
    material, wi, u0 = st["material"], st["wi"], st["u0"]
    col = 0 if u0 is None else 1  # the column of the 2D sample's first number
    uu = [float(U_SPECIALS[k]), u_other] if axis == 0 else [u_other, float(U_SPECIALS[k])]
    if u0 is not None:
        uu = [u0, *uu]
    steps = np.linalg.norm(np.diff(stencil, axis=0), axis=-1)
    return {"material": material, "wi": vec_list(wi), "u": uu, "axis": f"u{col + axis + 1}",
            "wo_stencil": [vec_list(v) for v in stencil], "steps": vec_list(steps),
            "threshold_abs": float(max(jump_floor, NOISE_RATIO * noise)),
            "precision_noise": noise,
            "probe": f"continuity along u{col + axis + 1} at cos theta_i = {float(wi[2]):.3g}"
                     + ("" if u0 is None else f", lobe selection u1 = {u0:.9g}")}


def _continuity_all(sts: list[dict[str, Any]], jump_floor: float) -> list[dict[str, Any]]:
    """:func:`_continuity` of many slices at once: ``[_continuity(st, jump_floor) for st in sts]``.

    The grids of all slices are stacked and the jitter, the stencils' steps and their jump flags
    (:func:`_jumps`'s formula) are computed in a few array operations over a leading slice axis
    instead of ~30 small ones per slice; the same operations on the same rows, so the same outcomes
    (tests/checks/test_stability_memo.py compares them). Examples are built as there.
    """
    if not sts:
        return []
    ax, _grid, outer, _nudged, _graze, _labels = _probe_grid()
    n_ax, n_sl = len(ax), len(sts)
    n_g, n_out = n_ax * n_ax, len(outer) * n_ax
    g_wo = np.stack([st["wo"][:n_g] for st in sts]).reshape(n_sl, n_ax, n_ax, 3)
    g_live = np.stack([st["live"][:n_g] for st in sts]).reshape(n_sl, n_ax, n_ax)
    # Precision noise: how far wo moves when u moves by one float32 ulp (stencil points only), per axis.
    jitter = []
    noises: list[list[float]] = [[] for _ in sts]
    for axis in (0, 1):
        rows = [slice(st["n_main"] + axis * n_out, st["n_main"] + (axis + 1) * n_out) for st in sts]
        nud = np.stack([st["wo"][r] for st, r in zip(sts, rows, strict=True)])
        nud_live = np.stack([st["live"][r] for st, r in zip(sts, rows, strict=True)])
        base = (g_wo[:, outer] if axis == 0 else g_wo[:, :, outer]).reshape(n_sl, n_out, 3)
        base_live = (g_live[:, outer] if axis == 0 else g_live[:, :, outer]).reshape(n_sl, n_out)
        moved = np.where(base_live & nud_live, row_norms(nud - base), np.nan)  # np.linalg.norm's bits, by components
        jitter.append(moved.reshape((n_sl, len(outer), n_ax) if axis == 0 else (n_sl, n_ax, len(outer))))
        has = np.any(np.isfinite(moved), axis=1)
        top = np.fmax.reduce(moved, axis=1)  # np.nanmax where a value is finite
        for r in np.flatnonzero(has):
            noises[r].append(float(top[r]))
    # Continuity at the interior special values, along u1 (u2 fixed) and along u2 (u1 fixed):
    # stencils (slice, axis, special, row, 5, 3) with their noise (slice, axis, special, row).
    ks = [k for k in range(len(U_SPECIALS)) if 2 * DELTA <= U_SPECIALS[k] <= 1.0 - 2 * DELTA]
    pos = {int(o): i for i, o in enumerate(outer)}
    st_wo = np.empty((n_sl, 2, len(ks), n_ax, 5, 3))
    st_live = np.empty((n_sl, 2, len(ks), n_ax, 5), dtype=bool)
    noise = np.empty((n_sl, 2, len(ks), n_ax))
    for m, k in enumerate(ks):
        c = 5 * k + 2
        sl = slice(c - 2, c + 3)
        cols = [pos[c + o] for o in (-2, -1, 1, 2)]
        st_wo[:, 0, m] = g_wo[:, sl].transpose(0, 2, 1, 3)
        st_live[:, 0, m] = g_live[:, sl].transpose(0, 2, 1)
        j0 = jitter[0][:, cols]
        noise[:, 0, m] = np.nanmax(np.where(np.isfinite(j0), j0, 0.0), axis=1)
        st_wo[:, 1, m] = g_wo[:, :, sl]
        st_live[:, 1, m] = g_live[:, :, sl]
        j1 = jitter[1][:, :, cols]
        noise[:, 1, m] = np.nanmax(np.where(np.isfinite(j1), j1, 0.0), axis=2)
    flat = (n_sl * 2 * len(ks) * n_ax,)
    jumps = _jumps(st_wo.reshape(flat + (5, 3)), st_live.reshape(flat + (5,)), jump_floor,
                   noise.reshape(flat)).reshape(noise.shape)
    out = []
    has_jump = np.any(jumps, axis=-1).tolist()  # (slice, axis, special): whether any row of its stencils jumps
    for i, st in enumerate(sts):
        found: list[tuple[int, dict[str, Any]]] = []
        for axis in (0, 1):
            for m, k in enumerate(ks):
                if not has_jump[i][axis][m]:
                    continue
                jump = jumps[i, axis, m]
                j = int(np.flatnonzero(jump)[0])
                found.append((int(np.count_nonzero(jump)), _jump_example(
                    st, axis, k, float(ax[j]), st_wo[i, axis, m, j], float(noise[i, axis, m, j]), jump_floor)))
        out.append({"noise": noises[i], "discontinuities": found})
    return out


def _map_reference(ref, cl) -> Any:
    """The float64 side of :func:`float32_map` for oracle ``ref`` (a ``ConductorBSDF``) against the float32
    sampler ``cl``: the float64 kernel of the same device where its ``sample`` agrees with the oracle
    (``opencl_backend.KERNEL_CALLS``' ``sample`` of the model and sampling, a distribution :class:`FastConductor`
    covers, the device with float64), else :class:`FastConductor` (the oracle's bits) or the oracle itself.

    The float64 kernel agrees with the oracle to float64 rounding, with the same zero masks (the stated tolerances
    of tests/reference_impl/test_protocol_kernels.py: ``wo`` 1e-11, pdf 1e-9 relative (Blinn ``2 (e + 2) 2^-53``),
    weight 1e-8), far below the float32 errors the map reports (~1e-7) and its 1e-3 flag, and it is ~5x faster
    than numpy on the Beckmann VNDF slope solve; docs/checks.md (float32 map) states the measured change of the
    medians against the oracle as reference."""
    from bsdfcheck.reference_impl.fast_conductor import FastConductor, supports
    from bsdfcheck.reference_impl.opencl_backend import KERNEL_CALLS, OpenCLSampler, device_has_fp64

    if not supports(ref):
        return ref
    m = ref.material
    if "sample" in KERNEL_CALLS.get((m.model, m.sampling), frozenset()) and device_has_fp64(cl.device):
        return OpenCLSampler(m, precision="float64", device=cl.device)
    return FastConductor(ref)


def float32_map(material: dict[str, Any], device: str | int | None = None) -> dict[str, Any] | str:
    """float32 OpenCL sampler (on OpenCL device ``device``, the ``device`` option) vs the float64
    reference (:func:`_map_reference`) over alpha x cos(theta_i), or 'unavailable'."""
    if str(material.get("bsdf", "conductor")).lower() == "dielectric":
        return "unavailable (bsdf=dielectric has no OpenCL kernel)"
    try:
        from bsdfcheck.reference_impl.opencl_backend import OpenCLSampler, opencl_available
    except ImportError:
        return "unavailable (bsdfcheck.reference_impl.opencl_backend not installed)"
    try:
        if not opencl_available():
            return "unavailable (no OpenCL device)"
    except Exception as exc:  # noqa: BLE001 - optional backend
        return f"unavailable ({type(exc).__name__}: {exc})"
    from bsdfcheck.reference_impl.bsdf import ConductorBSDF

    rng = np.random.default_rng(12345)
    rows: list[dict[str, Any]] = []
    n_u = 4096
    for mat in sweep_materials(material):
        try:
            ref = ConductorBSDF(mat)
            cl = OpenCLSampler(ref.material, precision="float32", device=device)
            oracle = _map_reference(ref, cl)
        except Exception as exc:  # noqa: BLE001
            rows.append({"material": mat, "error": f"{type(exc).__name__}: {exc}"})
            continue
        # The cells of one material in one call each: the float64 reference's values and the float32 kernel's,
        # per row, so the same as one call per cell; the rng's draws in cell order.
        u = rng.random((len(F32_MAP_COS), n_u, 2)).reshape(-1, 2)
        wi = np.repeat(np.stack([spherical(np.array(c), np.array(0.6)) for c in F32_MAP_COS]), n_u, axis=0)
        wo64, p64, w64 = oracle.sample(wi, u)
        wo32, p32, w32 = (np.asarray(a, dtype=np.float64) for a in cl.sample(wi, u))
        ok64_all, ok32_all = p64 > 0, p32 > 0
        with np.errstate(invalid="ignore", divide="ignore"):
            ang_all = np.arccos(np.clip(row_dots(wo64, wo32), -1.0, 1.0))
            rp_all = np.abs(p32 - p64) / p64
            rw_all = np.abs(w32 - w64) / np.abs(w64)
        for k, c in enumerate(F32_MAP_COS):
            cell = slice(k * n_u, (k + 1) * n_u)
            ok64, ok32 = ok64_all[cell], ok32_all[cell]
            both = ok64 & ok32

            def med(a: np.ndarray, both=both, cell=cell) -> float | None:
                return float(np.nanmedian(a[cell][both])) if both.any() else None

            row: dict[str, Any] = {
                "material": mat,
                "cos_theta_i": c,
                "status_mismatch_share": float(np.mean(ok64 != ok32)),
                "median_angle_error_rad": med(ang_all),
                "median_pdf_rel_error": med(rp_all),
                "median_weight_rel_error": med(rw_all),
            }
            row["precision_ran_out"] = bool(
                row["status_mismatch_share"] > 0.01 or (row["median_pdf_rel_error"] or 0.0) > 1e-3
            )
            rows.append(row)
    return {"rows": rows, "ran_out": [r for r in rows if r.get("precision_ran_out")]}


def _float32_map_memo(ctx: CheckContext) -> dict[str, Any] | str:
    """:func:`float32_map` of the context's material and device, once per process with ``ctx.memo``:
    it depends on neither ``wi`` nor the seed (its random numbers have a fixed seed), so every
    ``wi`` of a material shares one map (a deep copy each, as results must not share objects)."""
    import copy
    import json

    device = ctx.options.get("device")
    if ctx.memo is None:
        return float32_map(ctx.material, device)
    key = ("stability.float32_map", json.dumps(ctx.material, sort_keys=True, default=str), str(device))
    if key not in ctx.memo:
        ctx.memo[key] = float32_map(ctx.material, device)
    return copy.deepcopy(ctx.memo[key])


def _rows_cache(ctx: CheckContext, mat: dict[str, Any]) -> dict[Any, Any] | None:
    """The :func:`_probe_material` cache of swept material ``mat`` in ``ctx.memo`` (``None`` without a
    memo): the tasks of one plan material at other ``wi`` or seeds probe the same materials and
    directions, and share the seed-independent rows. Only the latest plan material's caches are kept
    (a plan's tasks come material by material), which bounds the memory to one sweep."""
    import json

    if ctx.memo is None:
        return None
    owner = (ctx.adapter_spec, json.dumps(ctx.material, sort_keys=True, default=str),
             getattr(ctx.adapter, "channel_index", None), str(ctx.options.get("stability_sweep", "full")))
    held: tuple[Any, dict[str, dict[Any, Any]]] | None = ctx.memo.get("stability.rows")
    if held is None or held[0] != owner:
        held = (owner, {})
        ctx.memo["stability.rows"] = held
    rows: dict[Any, Any] = held[1].setdefault(json.dumps(mat, sort_keys=True, default=str), {})
    return rows


#: What each issue kind is called in a result's reason.
_LABELS = {
    "nan_inf_pdf": "NaN/Inf pdf from sample()",
    "nan_inf_weight": "NaN/Inf weight from sample()",
    "negative_pdf": "negative pdf from sample()",
    "non_finite_wo": "non-finite wo",
    "non_unit_wo": "wo off the unit sphere",
    "nan_inf_pdf_eval": "NaN/Inf pdf()",
    "negative_pdf_eval": "negative pdf()",
    "nan_inf_eval": "NaN/Inf eval()",
    "negative_eval": "negative eval()",
    "discontinuity": "discontinuity of wo at a special u",
}


def _channels(adapter, wi: np.ndarray) -> int:
    """The channels one pass of the sweep tallies: 1 for a channel view (``adapter.channel(c)``) or a
    scalar adapter, else the ``C`` of the adapter's ``(N, C)`` eval / weight values."""
    if getattr(adapter, "channel_index", None) is not None or not hasattr(adapter, "channels_at"):
        return 1
    return int(adapter.channels_at(wi))


def run_stability(ctx: CheckContext) -> CheckResult:
    """Sweep materials, incident directions and special random numbers through the adapter.

    On an adapter with ``C > 1`` channels (``eval`` / ``weight`` values ``(N, C)``) one pass tallies
    every channel: each ``sample`` / ``pdf`` / ``eval`` call is made once, where a run per channel
    (``adapter.channel(c)``) made it ``C`` times; each channel's tally is what its own run gave
    (:func:`_probe_material`), and the result is the worst channel's
    (:func:`~bsdfcheck.results.worst_channel`: ``details.channels``, ``details.channel``, the reason
    prefixed ``channel c of C:``), the run of ``executor.run_task`` for a ``per_channel`` check.
    """
    from bsdfcheck.adapters.loader import load_adapter

    t0 = time.perf_counter()
    mode = str(ctx.options.get("stability_sweep", "full"))
    rng = np.random.default_rng(ctx.seed)
    n_ch = _channels(ctx.adapter, ctx.wi_vector)
    tallies = [_Tally() for _ in range(n_ch)]
    rejected = []
    mats = sweep_materials(ctx.material, mode)
    wis = incident_directions(both_sides(ctx.adapter))
    for i, mat in enumerate(mats):
        if i == 0:
            adapter = ctx.adapter
        else:
            try:
                adapter = load_adapter(ctx.adapter_spec, mat)
                channel = getattr(ctx.adapter, "channel_index", None)
                if channel is not None:  # the channel this run tests (a channel view of the adapter)
                    adapter = adapter.channel(channel)
            except (BadInputError, AdapterError) as exc:  # a swept material the adapter does not support
                rejected.append({"material": mat, "reason": str(exc)})
                continue
        with np.errstate(all="ignore"):  # extremes raise floating-point warnings by design
            _probe_material(adapter, mat, wis, tallies, rng, ctx.progress, _rows_cache(ctx, mat))
    mapped = ctx.adapter_spec == "reference" and ctx.options.get("float32_map", True)
    f32 = _float32_map_memo(ctx) if mapped else "not applicable (reference adapter only)"
    results = [_result(ctx, tally, mode, len(mats), rejected if c == 0 else copy.deepcopy(rejected), len(wis),
                       f32 if c == 0 else copy.deepcopy(f32), time.perf_counter() - t0)
               for c, tally in enumerate(tallies)]
    if n_ch == 1:
        return results[0]
    worst = worst_channel(results, n_ch)  # sums the runtimes: the pass's own is the one to report
    return dataclasses.replace(worst, runtime_s=time.perf_counter() - t0)


def _result(ctx: CheckContext, tally: _Tally, mode: str, n_mats: int, rejected: list[dict[str, Any]], n_wis: int,
            f32: dict[str, Any] | str, runtime_s: float) -> CheckResult:
    """The stability result of one channel's tally."""
    bad = {k: v for k, v in tally.counts.items() if v}
    prec, prec_source = tally.precision or ("float64", "no samples")
    passed = not bad
    reason = ""
    if not passed:
        parts = []
        for k, v in bad.items():
            e = tally.examples.get(k, {})
            wi_first = np.round(e.get("wi", []), 7).tolist()
            where = f" (first: {e.get('probe', '')}, material {e.get('material')}, wi {wi_first}, u {e.get('u')})"
            parts.append(f"{_LABELS[k]}: {v}{where}")
        reason = "; ".join(parts)
    return ctx.result(
        "stability",
        status=Status.from_passed(passed),
        p_value=None,
        statistic=float(sum(bad.values())),
        dof=None,
        samples=tally.samples,
        runtime_s=runtime_s,
        reason=reason,
        detectable={
            "materials": n_mats - len(rejected),
            "incident_directions": n_wis,
            "u_specials": list(U_SPECIALS),
            "neighbour_step": DELTA,
            "samples": tally.samples,
        },
        details=StabilityDetails(
            counts=tally.counts,
            examples=tally.examples,
            rejected_materials=rejected,
            sweep=mode,
            float32_map=f32,
            float32_map_summary=f32 if isinstance(f32, str) else f"{len(f32['ran_out'])} of {len(f32['rows'])} "
            "(material, cos theta_i) cells where float32 precision runs out",
            # Precision-scaled continuity and extreme probes.
            precision=prec,
            precision_source=prec_source,
            jump_ratio=JUMP_RATIO,
            jump_threshold_abs=tally.jump_floor,
            noise_ratio=NOISE_RATIO,
            precision_noise=tally.noise,
            float32_overflow=tally.overflow,
            float32_overflow_example=tally.overflow_example or {},
            extreme_cos_theta_i=list(EXTREME_COS_I),
            grazing_cos_theta_o=list(GRAZE_COS),
        ),
    )
