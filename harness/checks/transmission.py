"""Transmission and ``wi`` anywhere on the sphere: which side of the surface a BSDF is defined on,
its indices of refraction, its transport mode and the eta factors of reciprocity and energy
(docs/math.md 10).

The declarations are read from the :class:`~bsdfcheck.adapters.protocol.CheckedAdapter` (its
``transmits``, ``two_sided``, ``ior()`` and ``adjoint``, docs/adapters.md, "Optional declarations").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import CheckContext

#: The ``reason`` of every check at a ``wi`` below the horizon of a one-sided BSDF.
ONE_SIDED_REASON = ("one-sided BSDF, wi below the horizon (an adapter that transmits or is two-sided declares "
                    "`transmits = True` or `two_sided = True`)")


def transmits(adapter: Any) -> bool:
    """Whether the adapter declares a transmission component (docs/adapters.md, "Optional declarations")."""
    return bool(getattr(adapter, "transmits", False))


def two_sided(adapter: Any) -> bool:
    """Whether the adapter declares itself two-sided (docs/adapters.md, "Optional declarations")."""
    return bool(getattr(adapter, "two_sided", False))


def both_sides(adapter: Any) -> bool:
    """Whether ``wi`` below the horizon is tested: the adapter transmits or is two-sided."""
    return transmits(adapter) or two_sided(adapter)


def below_horizon(wi: np.ndarray) -> bool:
    """``wi_z < 0``: the incident direction is below the surface (theta > 90 degrees)."""
    return bool(np.asarray(wi, dtype=np.float64)[2] < 0.0)


def wi_not_applicable(ctx: CheckContext) -> str | None:
    """The not-applicable reason of a check at ``ctx.wi``, or None when the check applies there.

    A ``wi`` below the horizon is tested only for an adapter that declares ``transmits`` or
    ``two_sided``; for any other (a one-sided reflector) no check applies there.
    """
    if below_horizon(ctx.wi_vector) and not both_sides(ctx.adapter):
        return ONE_SIDED_REASON
    return None


def ior(ctx: CheckContext) -> tuple[float, float]:
    """``(ext_ior, int_ior)``: the indices of refraction of the ``+z`` and ``-z`` sides
    (:meth:`bsdfcheck.adapters.protocol.CheckedAdapter.ior`)."""
    ext, inn = ctx.adapter.ior()
    return float(ext), float(inn)


def adjoint(ctx: CheckContext) -> bool:
    """Whether ``eval`` is the adjoint BSDF (importance transport; default radiance)."""
    return bool(ctx.adapter.adjoint)


def eta_of(w: np.ndarray, ext_ior: float, int_ior: float) -> np.ndarray:
    """``eta(w)``: ``ext_ior`` where ``w_z > 0`` (the +z side), ``int_ior`` elsewhere (docs/math.md 10)."""
    return np.where(np.asarray(w)[..., 2] > 0.0, ext_ior, int_ior)


def reciprocity_scales(wi: np.ndarray, wo: np.ndarray, ext_ior: float, int_ior: float,
                       is_adjoint: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(s1, s2)`` with ``s1 f(wi, wo) == s2 f(wo, wi)`` for a reciprocal BSDF (docs/math.md 10).

    Radiance (``wi`` towards the viewer): ``f(wi, wo) / eta(wi)^2 == f(wo, wi) / eta(wo)^2``;
    adjoint: ``f(wi, wo) / eta(wo)^2 == f(wo, wi) / eta(wi)^2`` (Veach 1997, section 5.2, in
    bsdfcheck's directions). Both sides are multiplied by ``eta(wi) eta(wo)``, so that ``s1 = s2 = 1``
    wherever ``wi`` and ``wo`` are on the same side (reflection: plain symmetry).
    """
    r = eta_of(wo, ext_ior, int_ior) / eta_of(wi, ext_ior, int_ior)
    return (1.0 / r, r) if is_adjoint else (r, 1.0 / r)


def energy_scale(wi: np.ndarray, wo: np.ndarray, ext_ior: float, int_ior: float, is_adjoint: bool) -> np.ndarray:
    """The factor that turns ``f(wi, wo)`` into the eta-unscaled BSDF whose albedo is at most 1.

    Radiance: ``(eta(wo) / eta(wi))^2`` (a radiance BTDF carries ``(eta(wi) / eta(wo))^2``, the
    radiance change across the interface; docs/math.md 10); adjoint: 1 (it conserves power as it is).
    """
    if is_adjoint:
        return np.ones(len(np.asarray(wo)))
    r = eta_of(wo, ext_ior, int_ior) / eta_of(wi, ext_ior, int_ior)
    return r * r


def refract_macro(w: np.ndarray, ext_ior: float, int_ior: float) -> tuple[np.ndarray, np.ndarray]:
    """The refraction of ``w`` through the macro surface (normal z) and where it exists.

    Snell: ``eta(w) sin theta = eta_t sin theta_t`` with ``eta_t`` the other side's index; the
    refracted direction points away from the surface on the other side,
    ``(-r w_x, -r w_y, -sign(w_z) cos theta_t)``, ``r = eta(w) / eta_t``. Where total internal
    reflection leaves no refracted direction the mirror direction is returned and the mask is False.
    """
    w = np.asarray(w, dtype=np.float64)
    up = w[..., 2] > 0.0
    r = np.where(up, ext_ior / int_ior, int_ior / ext_ior)
    sin2_t = r * r * np.maximum(1.0 - w[..., 2] ** 2, 0.0)
    ok = sin2_t <= 1.0
    cos_t = np.sqrt(np.maximum(1.0 - sin2_t, 0.0))
    t = np.stack([-r * w[..., 0], -r * w[..., 1], np.where(up, -cos_t, cos_t)], axis=-1)
    mirror = w * np.array([-1.0, -1.0, 1.0])
    return np.where(ok[..., None], t, mirror), ok


def describe_transport(ctx: CheckContext) -> dict[str, Any]:
    """Plain data for results: the sides, indices and transport mode the check used."""
    ext, inn = ior(ctx)
    return {"transmits": transmits(ctx.adapter), "two_sided": two_sided(ctx.adapter),
            "ext_ior": ext, "int_ior": inn, "adjoint": adjoint(ctx)}
