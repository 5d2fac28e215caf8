"""A histogram domain in stretched slope space: every microfacet lobe is well conditioned there.

A reflection lobe of roughness ``(alpha_u, alpha_v)`` is a narrow, possibly 1000:1 ridge over the
sphere of outgoing directions (and is cut by the horizon at grazing incidence), but in the
stretched slope space of its half vector it is a round blob of unit size whatever the roughness,
anisotropy or ``wi``. This domain bins a sampled ``wo`` there:

``wo -> h = normalize(wi + wo) -> (X, Y) = (h_x / (h_z alpha_u), h_y / (h_z alpha_v))`` (slopes,
Heitz 2014 section 2), in polar form ``(R, phi_s)``, and ``R -> s = F(R)`` with ``F`` the radial
mass of the standard GGX (``R^2 / (1 + R^2)``) or Beckmann (``1 - exp(-R^2)``) slope
distribution, so that the lobe spreads over all ``s`` bands. The horizon ``wo_z = 0`` is at one
radius ``R*(phi_s)`` on every ray (a quadratic in ``R``, see :func:`horizon_radius`), so the chart
coordinate ``s' = s / F(R*)`` in ``[0, 1]`` maps the cells one to one onto the upper hemisphere
with the horizon as the cell edge ``s' = 1``. Directions below the horizon (failed or
transmitted samples) go to a few bands of a uniform ``(phi, z)`` grid over the lower hemisphere.

The chart is not equal-area: the integrator integrates ``pdf(wo) |d omega / d(phi_s, s')|`` with
the Jacobian of :meth:`SlopeDomain.points` (reflection ``d omega_o = 4 |wi.h| d omega_h``,
Walter et al. 2007 eq. 14; ``d omega_h = h_z^3 dx dy`` for slopes; docs/math.md 2).

The chart is chosen from the *material's declared* roughness only (never from the samples), so a
wrong sampler cannot bend it; for an adapter whose material declares no roughness the default
sphere grid is used. The cells are rows of a tensor layout (``shape``, ``phi_edges`` and
pseudo-``z_edges``: the lower-hemisphere bands keep their true ``z`` in [-1, 0], the chart bands
have ``z_edges = s'`` in [0, 1]) so reports can draw the histogram; the edges are deliberately not
the uniform sphere grid, so no adapter's in-kernel uniform-grid fast path mistakes it for one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .domain import TWO_PI, Domain

#: Chart sectors (in phi_s) and bands (in s'), and bands of the lower-hemisphere grid.
N_PHI = 64
N_S = 48
N_LOW = 4
N_PSI = 16
#: Below this cos(theta_i) the chart degenerates (the horizon reaches the lobe centre): sphere grid.
MIN_COS_THETA_I = 1e-9
#: Region tags of the integrator: chart cells and lower-hemisphere cells in (phi, s) coordinates.
TAG_CHART = 2.0
TAG_LOWER = -1.0
#: Radial maps ``s = F(R)``: the GGX slope mass ``R^2 / (1 + R^2)``, the Beckmann one
#: ``1 - exp(-R^2)`` and ``R / (1 + R)``, whose heavier tail also spreads the visible-normal lobe
#: of grazing incidence (slope density ~ tan(theta_i) R^-3 out to R ~ tan(theta_i), Heitz 2014).
RADIAL_MAPS = ("pareto", "ggx", "gauss")


def lobe_axes(material: dict[str, Any]) -> tuple[float, float, str] | None:
    """``(alpha_x, alpha_y, radial)`` of a material's declared lobe, or None when it cannot be told.

    The alphas are the ones after the material's renderer convention
    (:func:`bsdfcheck.lobe_domain.declared_alphas`; docs/math.md section 1); Blinn exponents map to
    ``alpha = sqrt(2 / (e + 2))`` per axis (Walter et al. 2007, inverse of ``e = 2/alpha^2 - 2``;
    docs/math.md 2). ``radial`` is ``"pareto"`` (:data:`RADIAL_MAPS`) for every model: its tail
    covers the visible-normal lobes of grazing incidence as well as the normal ones.
    """

    from .lobe_domain import declared_alphas

    a = declared_alphas(material)
    return None if a is None else (a[0], a[1], "pareto")


def horizon_radius(wi: np.ndarray, ax: float, ay: float, phi_s: np.ndarray) -> np.ndarray:
    """Stretched slope radius ``R*`` where ``wo`` reaches the horizon along the ray ``phi_s``.

    With ``h ~ (R ax cos phi_s, R ay sin phi_s, 1)`` and ``wo = 2 (wi.h) h - wi``,
    ``wo_z > 0`` iff ``c b R^2 - 2 a R - c < 0`` (``a = ax cos phi_s wi_x + ay sin phi_s wi_y``,
    ``b = ax^2 cos^2 + ay^2 sin^2``, ``c = wi_z``): one positive root, taken in the form without
    cancellation. Inside it ``wi.h > 0`` holds too.
    """
    cp, sp = np.cos(phi_s), np.sin(phi_s)
    a = ax * cp * wi[0] + ay * sp * wi[1]
    b = (ax * cp) ** 2 + (ay * sp) ** 2
    c = float(wi[2])
    root = np.sqrt(a * a + b * c * c)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(a >= 0.0, (a + root) / (b * c), c / (root - a))


@dataclass
class SlopeDomain(Domain):
    """Cells in the stretched slope chart of ``wi``'s reflection lobe (see the module docstring).

    Rows ``0 .. n_low - 1`` are the lower hemisphere (true ``z`` bands), rows ``n_low ..`` the
    chart bands in ``s'``; columns are ``phi`` (lower hemisphere) or ``phi_s`` (chart).
    """

    wi: np.ndarray | None = None
    ax: float = 1.0
    ay: float = 1.0
    radial: str = "pareto"
    n_low: int = N_LOW

    def __post_init__(self):
        super().__post_init__()
        self.wi = np.asarray(self.wi, dtype=np.float64)
        self.chart_edges = self.z_edges[self.n_low:].copy()  # s' edges, [0, 1]
        if self.radial not in RADIAL_MAPS:
            raise ValueError(f"radial map must be one of {RADIAL_MAPS}, got {self.radial!r}")

    # --- radial map s = F(R); everything in terms of q = 1 - s to keep precision near s = 1 -------
    def _q_of_r(self, r: np.ndarray) -> np.ndarray:
        if self.radial == "pareto":
            return 1.0 / (1.0 + r)
        return 1.0 / (1.0 + r * r) if self.radial == "ggx" else np.exp(-r * r)

    def _s_of_r(self, r: np.ndarray) -> np.ndarray:
        if self.radial == "pareto":
            return r / (1.0 + r)
        r2 = r * r
        return r2 / (1.0 + r2) if self.radial == "ggx" else -np.expm1(-r2)

    def _r_of(self, s: np.ndarray, q: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.radial == "pareto":
                return s / q
            return np.sqrt(s / q) if self.radial == "ggx" else np.sqrt(-np.log(q))

    def _r_drds(self, s: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``R dR/ds``, the polar area element of the radial map."""
        if self.radial == "pareto":
            return s / q**3
        return 0.5 / q**2 if self.radial == "ggx" else 0.5 / q

    # --- binning --------------------------------------------------------------------------------------
    def cell_index(self, wo: np.ndarray) -> np.ndarray:
        """Flat cell index of each direction (chart cells above the horizon, grid cells below)."""
        wo = np.asarray(wo, dtype=np.float64)
        wi = self.wi
        assert wi is not None  # set by __post_init__
        up = wo[:, 2] > 0.0
        # Lower hemisphere: uniform (phi, z) bands over z in [-1, 0].
        phi = np.arctan2(wo[:, 1], wo[:, 0])
        phi = np.where(phi < 0.0, phi + TWO_PI, phi)
        z = np.clip(wo[:, 2], -1.0, 0.0)
        iz_low = ((z + 1.0) * self.n_low).astype(np.int64)
        iz_low = np.clip(iz_low, 0, self.n_low - 1)
        ip_low = np.clip(np.searchsorted(self.phi_edges, phi, side="right") - 1, 0, self.n_phi - 1)
        # Upper hemisphere: h -> stretched slopes -> (phi_s, s').
        h = wo + wi[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            hz = np.where(up & (h[:, 2] > 0.0), h[:, 2], 1.0)
            xs = h[:, 0] / (hz * self.ax)
            ys = h[:, 1] / (hz * self.ay)
        phi_s = np.arctan2(ys, xs)
        phi_s = np.where(phi_s < 0.0, phi_s + TWO_PI, phi_s)
        r = np.hypot(xs, ys)
        s_star = self._s_of_r(horizon_radius(wi, self.ax, self.ay, phi_s))
        with np.errstate(divide="ignore", invalid="ignore"):
            sp = np.clip(self._s_of_r(r) / s_star, 0.0, 1.0)
        sp = np.where(np.isfinite(sp), sp, 1.0)
        n_s = len(self.chart_edges) - 1
        iz_up = np.clip(np.searchsorted(self.chart_edges, sp, side="right") - 1, 0, n_s - 1) + self.n_low
        ip_up = np.clip(np.searchsorted(self.phi_edges, phi_s, side="right") - 1, 0, self.n_phi - 1)
        iz = np.where(up, iz_up, iz_low)
        ip = np.where(up, ip_up, ip_low)
        return iz * self.n_phi + ip

    def direction(self, phi: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Directions at pseudo coordinates: true ``(phi, z)`` for ``z < 0``, ``(phi_s, s' = z)`` above."""
        phi, z = np.broadcast_arrays(np.asarray(phi, dtype=np.float64), np.asarray(z, dtype=np.float64))
        out = np.empty(phi.shape + (3,))
        low = z < 0.0
        s = np.sqrt(np.clip(1.0 - z[low] ** 2, 0.0, 1.0))
        out[low] = np.stack([s * np.cos(phi[low]), s * np.sin(phi[low]), z[low]], axis=-1)
        out[~low] = self._chart_points(phi[~low], z[~low])[0]
        return out

    # --- integration -----------------------------------------------------------------------------------
    def integration_regions(self) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``(u0, u1, v0, v1, tag)`` per cell: ``(phi, s)`` below the horizon, ``(phi_s, s')`` above."""
        cells = self.cell_bounds()
        n_low_cells = self.n_low * self.n_phi
        low = cells[:n_low_cells]
        # z = -(1 - s^2) on the lower hemisphere: s = sqrt(1 + z) (the pole substitution of Domain).
        s0, s1 = np.sqrt(np.maximum(1.0 + low[:, 2], 0.0)), np.sqrt(np.maximum(1.0 + low[:, 3], 0.0))
        rows_low = np.stack([low[:, 0], low[:, 1], s0, s1, np.full(len(low), TAG_LOWER)], -1)
        up = cells[n_low_cells:]
        rows_up = np.stack([up[:, 0], up[:, 1], up[:, 2], up[:, 3], np.full(len(up), TAG_CHART)], -1)
        return np.concatenate([rows_low, rows_up]), np.arange(self.n_cells)

    def points(self, u: np.ndarray, v: np.ndarray, tag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Directions and ``d omega / (du dv)`` at integration nodes (tags as in :meth:`integration_regions`)."""
        wo = np.empty(u.shape + (3,))
        jac = np.empty(u.shape)
        low = tag < 0.0
        if np.any(low):
            wo[low], jac[low] = Domain.points(self, u[low], v[low], tag[low])
        up = ~low
        if np.any(up):
            wo[up], jac[up] = self._chart_points(u[up], v[up])
        return wo, jac

    def _chart_points(self, phi_s: np.ndarray, sp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        wi = self.wi
        assert wi is not None  # set by __post_init__
        r_star = horizon_radius(wi, self.ax, self.ay, phi_s)
        q_star = self._q_of_r(r_star)
        s_star = self._s_of_r(r_star)
        s = sp * s_star
        q = (1.0 - sp) + sp * q_star  # 1 - s without cancellation
        r = np.minimum(self._r_of(s, q), r_star)
        x = r * self.ax * np.cos(phi_s)
        y = r * self.ay * np.sin(phi_s)
        inv = 1.0 / np.sqrt(1.0 + x * x + y * y)
        h = np.stack([x * inv, y * inv, inv], axis=-1)
        cos_ih = h @ wi
        wo = 2.0 * cos_ih[:, None] * h - wi[None, :]
        # |d omega_o / d(phi_s, s')| = 4 |wi.h| (reflection, Walter et al. 2007 eq. 14)
        #   * h_z^3 (solid angle of slopes) * ax ay (stretch) * R dR/ds (polar, radial map) * s*.
        jac = 4.0 * np.abs(cos_ih) * inv**3 * self.ax * self.ay * self._r_drds(s, q) * s_star
        return wo, jac

    def describe(self) -> dict:
        """Plain-data description for results and reports."""
        d = super().describe()
        d.update(
            chart="stretched slopes of h = normalize(wi + wo), s' = F(R) / F(R*)",
            radial=self.radial,
            alpha_x=self.ax,
            alpha_y=self.ay,
            chart_bands=len(self.chart_edges) - 1,
            lower_bands=self.n_low,
        )
        return d


def slope_domain(wi: np.ndarray, ax: float, ay: float, radial: str = "pareto", n_phi: int = N_PHI,
                 n_s: int = N_S, n_low: int = N_LOW, n_psi: int = N_PSI) -> SlopeDomain:
    """The slope-chart domain of ``wi``'s reflection lobe for roughness ``(ax, ay)``.

    Parameters
    ----------
    wi : array (3,)
        Incident direction (``wi_z`` at least :data:`MIN_COS_THETA_I`).
    ax, ay : float
        Roughness (stretch) along x and y.
    radial : {"pareto", "ggx", "gauss"}
        Radial map of the chart (:data:`RADIAL_MAPS`).
    n_phi, n_s, n_low, n_psi : int
        Sectors, chart bands, lower-hemisphere bands and unstretched sectors (their edges are
        added to the sectors' unless they coincide); ``n_low != n_s`` keeps the pseudo edges
        from ever looking like the uniform sphere grid.
    """
    if n_low == n_s:
        n_low += 1
    z_edges = np.concatenate([np.linspace(-1.0, 0.0, n_low + 1), np.linspace(0.0, 1.0, n_s + 1)[1:]])
    # Sectors uniform in phi_s resolve the lobe; far from it (a wide component of an external
    # BSDF) the stretch squeezes all azimuths near the narrow axis into a sliver of phi_s, so the
    # images of uniform *unstretched* azimuths are edges too: phi_s = atan2(sin psi / ay, cos psi / ax).
    psi = np.linspace(0.0, TWO_PI, n_psi + 1)
    images = np.arctan2(np.sin(psi) / ay, np.cos(psi) / ax) % TWO_PI
    edges = np.unique(np.concatenate([np.linspace(0.0, TWO_PI, n_phi + 1), images]))
    edges = edges[np.concatenate([[True], np.diff(edges) > 1e-9])]
    edges[0], edges[-1] = 0.0, TWO_PI
    return SlopeDomain(edges, z_edges, kind="slope", wi=np.asarray(wi, dtype=np.float64),
                       ax=float(ax), ay=float(ay), radial=radial, n_low=n_low)
