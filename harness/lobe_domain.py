"""Lobe-adapted histogram domains for narrow lobes (tiny roughness, huge Blinn exponents).

The default uniform grid (100 x 50 equal-area cells) cannot resolve a lobe of angular width
``~2 alpha`` around the mirror direction once ``alpha`` is smaller than a cell: every sample lands
in one or two cells and a collapsed sampler looks the same as a correct one. This module builds a
:class:`~bsdfcheck.domain.Domain` whose ``z`` and ``phi`` edges are concentrated geometrically
around the mirror direction ``wr = (-wi_x, -wi_y, wi_z)`` (from a tenth of the lobe width out to
1 rad), over a coarse uniform background grid. The frame is left unrotated on purpose: the
horizon, where a reflection pdf jumps to 0, stays a cell edge (a rotated frame puts that jump
inside cells and the adaptive integrator spends most of its time there). :func:`mirror_frame`
gives the rotation onto the mirror direction for callers that want it.

The domain is chosen from the *material* and ``wi`` only (never from the samples), so it cannot
adapt itself to a wrong sampler. Because the cells are rectangles in ``(phi, z)``,
``d omega = dz dphi`` still holds and :func:`bsdfcheck.integration.integrate_cells` integrates them
unchanged.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .domain import TWO_PI, Domain

#: Geometric rings inside ``LOBE_OUTER_ANGLE`` and uniform-z rings beyond, and phi sectors.
N_LOBE_RINGS = 40
N_OUTER_RINGS = 16
N_PHI = 64
LOBE_OUTER_ANGLE = 1.0  # rad
#: Above this alpha_max / alpha_min the automatic choice keeps the default grid.
MAX_ANISOTROPY = 20.0
#: The automatic choice switches to the lobe grid once the lobe width 2 alpha_min is below this
#: fraction of a default cell: down to a quarter cell the default grid still sees the lobe's shape
#: in its neighbouring cells and keeps the fast path of adapters that bin uniform grids.
LOBE_RESOLVE_FRACTION = 0.25


def declared_alphas(material: dict[str, Any]) -> tuple[float, float] | None:
    """``(alpha_x, alpha_y)`` a material declares, or None when it cannot be told.

    The material is first mapped by its renderer convention (the renderer's roughness keys and
    ``roughness_remap``; docs/math.md section 1), so the lobe is the one the renderer draws.
    GGX/Beckmann style keys ``alpha_u``/``alpha_v``/``alpha`` are then used as they are; Blinn
    exponents map to ``alpha = sqrt(2 / (e + 2))`` per axis (Walter et al. 2007, inverse of
    ``e = 2/alpha^2 - 2``; docs/math.md 2). Non-finite or non-positive values give None.
    """
    from bsdfcheck.reference_impl.params import MaterialError
    from bsdfcheck.reference_impl.renderer_conventions import model_material

    try:
        material, _ = model_material(material)
    except MaterialError:
        pass  # a material the convention cannot map: its keys as given (the loader reports bad knobs)

    def num(key: str) -> float | None:
        try:
            v = float(material[key])
        except (KeyError, TypeError, ValueError):
            return None
        return v if math.isfinite(v) else None

    model = str(material.get("model", "")).lower()
    if model == "blinn" or any(k in material for k in ("exponent", "exponent_u", "exponent_v")):
        eu = num("exponent_u") if "exponent_u" in material else num("exponent")
        ev = num("exponent_v") if "exponent_v" in material else num("exponent")
        if eu is None or ev is None or eu <= -2 or ev <= -2:
            return None
        ax, ay = (math.sqrt(2.0 / (e + 2.0)) for e in (eu, ev))
    else:
        au = num("alpha_u") if "alpha_u" in material else num("alpha")
        av = num("alpha_v") if "alpha_v" in material else num("alpha")
        if au is None or av is None:
            return None
        ax, ay = au, av
    if not (ax > 0.0 and ay > 0.0 and math.isfinite(ax) and math.isfinite(ay)):
        return None
    return ax, ay


def lobe_alphas(material: dict[str, Any]) -> tuple[float, float] | None:
    """``(alpha_min, alpha_max)`` of a material's lobe (:func:`declared_alphas`), or None."""
    a = declared_alphas(material)
    return None if a is None else (min(a), max(a))


def mirror_frame(wi: np.ndarray) -> np.ndarray:
    """Rotation (rows = local axes in world coordinates) whose z axis is the mirror of ``wi``."""
    wr = np.array([-wi[0], -wi[1], wi[2]], dtype=np.float64)
    wr /= np.linalg.norm(wr)
    a = np.array([0.0, 0.0, 1.0]) if abs(wr[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = a - np.dot(a, wr) * wr
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(wr, e1)
    return np.stack([e1, e2, wr])


def default_grid_cell_angle(domain: Domain, wi: np.ndarray) -> float:
    """Angular size (rad) of a cell of a uniform ``(phi, z)`` grid at the mirror direction of ``wi``."""
    dz = 2.0 / domain.n_z
    dphi = TWO_PI / domain.n_phi
    sin_r = math.hypot(wi[0], wi[1])
    s = max(sin_r, math.sqrt(dz))  # at the pole a ring of height dz spans about sqrt(2 dz)
    return max(dz / s, dphi * s)


def _unique_edges(edges: np.ndarray, lo: float, hi: float, min_gap: float) -> np.ndarray:
    e = np.unique(np.clip(np.concatenate([edges, [lo, hi]]), lo, hi))
    keep = np.concatenate([[True], np.diff(e) > min_gap])
    e = e[keep]
    e[0], e[-1] = lo, hi
    return e


def lobe_domain(
    wi: np.ndarray,
    alpha_min: float,
    alpha_max: float,
    n_rings: int = N_LOBE_RINGS,
    n_phi: int = N_PHI,
    n_base: int = N_OUTER_RINGS,
) -> Domain:
    """A tensor-product domain with edges concentrated on the lobe around the mirror direction.

    The frame is not rotated, so the horizon ``z = 0`` (where a reflection pdf jumps to 0) stays a
    cell edge and the integrator never has to resolve it inside a cell. ``z`` edges are placed at
    polar angles ``theta_r +- t_k`` and ``phi`` edges at ``phi_r +- t_k / sin(theta_r)``, with
    ``t_k`` geometric from a tenth of the lobe width to 1 rad; a coarse uniform grid
    (``n_base`` bands, ``n_base`` sectors) covers the rest. Around the pole (``theta_r`` within a
    few lobe widths) the sectors are uniform.

    Parameters
    ----------
    wi : array (3,)
        Incident direction.
    alpha_min, alpha_max : float
        Narrowest and widest roughness of the lobe.
    n_rings : int
        Geometric steps on each side of the lobe centre.
    n_phi : int
        Sectors when the lobe surrounds the pole.
    n_base : int
        Bands and sectors of the coarse background grid (even: keeps the horizon an edge).
    """
    wi = np.asarray(wi, dtype=np.float64)
    # The wo lobe has angular width ~2 alpha in the plane of incidence and ~2 alpha cos(theta_i)
    # across it (wo = 2 (wi.h) h - wi, docs/math.md 2); start the steps at a tenth of that.
    t_lo = min(0.2 * alpha_min * max(float(wi[2]), 0.1), 0.1 * LOBE_OUTER_ANGLE)
    steps = np.geomspace(t_lo, LOBE_OUTER_ANGLE, n_rings)
    theta_r = math.acos(min(max(float(wi[2]), -1.0), 1.0))
    phi_r = math.atan2(-wi[1], -wi[0]) % TWO_PI
    thetas = np.concatenate([theta_r - steps, theta_r + steps])
    thetas = thetas[(thetas > 0.0) & (thetas < 0.5 * math.pi)]
    z_edges = _unique_edges(np.concatenate([np.cos(thetas), np.linspace(-1.0, 1.0, n_base + 1)]), -1.0, 1.0, 1e-14)
    sin_r = math.sin(theta_r)
    if sin_r <= 4.0 * alpha_max:
        phi_edges = np.linspace(0.0, TWO_PI, n_phi + 1)
    else:
        dphi = np.minimum(steps / sin_r, math.pi)
        cluster = np.concatenate([phi_r - dphi, phi_r + dphi]) % TWO_PI
        phi_edges = _unique_edges(np.concatenate([cluster, np.linspace(0.0, TWO_PI, n_base + 1)]), 0.0, TWO_PI, 1e-13)
    dom = Domain(phi_edges, z_edges, kind="lobe")
    dom.lobe = {"alpha_min": alpha_min, "alpha_max": alpha_max, "inner_angle_rad": float(t_lo)}
    return dom


def maybe_lobe_domain(ctx, default_domain: Domain) -> Domain:
    """The lobe-adapted domain when the material's lobe is narrower than ``default_domain`` resolves.

    Option ``lobe_domain``: ``auto`` (default), ``always`` or ``never``. The decision uses only
    the material and ``wi``; ``auto`` keeps the default grid for anisotropy above
    :data:`MAX_ANISOTROPY` (a known limitation: such ridges need a frame aligned with them).
    """
    mode = str(ctx.options.get("lobe_domain", "auto")).lower()
    if mode == "never":
        return default_domain
    alphas = lobe_alphas(ctx.material)
    if alphas is None:
        return default_domain
    wi = np.asarray(ctx.wi_vector, dtype=np.float64)
    if wi[2] <= 0.0:
        return default_domain  # built around a reflection lobe above the horizon (docs/math.md 10)
    a_min, a_max = alphas
    if mode != "always":
        if 2.0 * a_min >= LOBE_RESOLVE_FRACTION * default_grid_cell_angle(default_domain, wi):
            return default_domain
        if a_max > MAX_ANISOTROPY * a_min:
            # A long narrow ridge runs diagonally through (phi, z) cells at general azimuths; the
            # concentrated edges do not follow it (see docs/checks.md, limitations).
            return default_domain
    return lobe_domain(wi, a_min, a_max)
