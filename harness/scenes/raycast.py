"""Numpy ray casting for the scene readers that do not render: rays against planar quads, disks,
spheres and triangles, nearest hit wins.

Each shape returns the ray parameter ``t`` of its nearest hit (``inf`` on a miss) and, for the hits, a
geometric normal and a tangent ``dp_du``; :func:`shading_frame` turns them into the local frame the
incident direction is expressed in. Occlusion between the shapes is exact (nearest ``t``), but shading
normals (vertex normals, bump maps) are not modelled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

#: Rays whose hit lies closer than this (scene units) are misses (self-intersection at the camera).
T_MIN = 1e-6


@dataclass(frozen=True)
class Hits:
    """The nearest hit of each ray on one shape: ``t`` (N,) (``inf``: miss), ``n`` and ``dp_du`` (N, 3)."""

    t: np.ndarray
    n: np.ndarray
    dp_du: np.ndarray


def keep_nearest(t_best: np.ndarray, t: np.ndarray, kept: tuple[np.ndarray, ...],
                 new: tuple[npt.ArrayLike, ...]) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """One step of the nearest-hit accumulation over shapes (or chunks of a mesh's faces).

    Parameters
    ----------
    t_best : ndarray (N,)
        The nearest ray parameter so far (``inf``: no hit yet).
    t : ndarray (N,)
        This shape's hit parameter per ray (``inf``: miss).
    kept : tuple of ndarray
        Per-ray fields of the nearest hit so far (first axis N: shape index, normal, ...).
    new : tuple of ndarray
        The same fields for this shape (arrays or scalars that broadcast against ``kept``).

    Returns
    -------
    (ndarray, tuple of ndarray)
        The new ``t_best`` and fields: this shape's where it is strictly closer, the old ones elsewhere.
    """
    closer = t < t_best
    fields = tuple(np.where(closer.reshape(closer.shape + (1,) * (np.ndim(k) - 1)), v, k)
                   for k, v in zip(kept, new, strict=True))
    return np.where(closer, t, t_best), fields


def _normalize(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 0, v / np.where(norm > 0, norm, 1.0), 0.0)


def transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Affine 4x4 ``m`` applied to points ``p`` (N, 3)."""
    return p @ m[:3, :3].T + m[:3, 3]


def transform_vectors(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The linear part of ``m`` applied to vectors ``v`` (N, 3)."""
    return v @ m[:3, :3].T


def transform_normals(m: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Normals ``n`` (N, 3) under ``m``: the inverse transpose of the linear part, normalised."""
    return _normalize(n @ np.linalg.inv(m[:3, :3]))


def _to_local(m: np.ndarray, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    inv = np.linalg.inv(m)
    return transform_points(inv, o), transform_vectors(inv, d)


def _planar(m: np.ndarray, o: np.ndarray, d: np.ndarray, inside) -> tuple[np.ndarray, np.ndarray]:
    """Hit ``t`` of rays with the plane z = 0 of the shape's local space, kept where ``inside(x, y)``."""
    lo, ld = _to_local(m, o, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -lo[:, 2] / ld[:, 2]
    p = lo + t[:, None] * ld
    ok = np.isfinite(t) & (t > T_MIN) & inside(p[:, 0], p[:, 1])
    return np.where(ok, t, np.inf), p


def rectangle(m: np.ndarray, o: np.ndarray, d: np.ndarray) -> Hits:
    """The square [-1, 1]^2 in the plane z = 0 of local space (Mitsuba's ``rectangle``), mapped by ``m``.

    Normal: local +z; ``dp_du``: local +x (the u axis of the square).
    """
    t, _ = _planar(m, o, d, lambda x, y: (np.abs(x) <= 1.0) & (np.abs(y) <= 1.0))
    n = np.broadcast_to(transform_normals(m, np.array([[0.0, 0.0, 1.0]])), o.shape)
    du = np.broadcast_to(transform_vectors(m, np.array([[1.0, 0.0, 0.0]])), o.shape)
    return Hits(t, n, du)


def disk(m: np.ndarray, o: np.ndarray, d: np.ndarray) -> Hits:
    """The unit disk in the plane z = 0 of local space (Mitsuba's ``disk``), mapped by ``m``.

    Normal: local +z; ``dp_du``: the local radial direction (Mitsuba's disk is parametrised by
    ``u = r``, ``v = phi / 2 pi``).
    """
    t, p = _planar(m, o, d, lambda x, y: x * x + y * y <= 1.0)
    n = np.broadcast_to(transform_normals(m, np.array([[0.0, 0.0, 1.0]])), o.shape)
    radial = _normalize(np.stack([p[:, 0], p[:, 1], np.zeros(len(p))], axis=-1))
    return Hits(t, n, transform_vectors(m, radial))


def sphere(m: np.ndarray, o: np.ndarray, d: np.ndarray) -> Hits:
    """The unit sphere at the origin of local space, mapped by ``m`` (Mitsuba's ``sphere``).

    Nearest root of |o + t d|^2 = 1 in local space with t > :data:`T_MIN`; normal: outward;
    ``dp_du``: d/dphi of the local spherical coordinates, (-y, x, 0).
    """
    lo, ld = _to_local(m, o, d)
    a = np.einsum("ij,ij->i", ld, ld)
    b = 2.0 * np.einsum("ij,ij->i", lo, ld)
    c = np.einsum("ij,ij->i", lo, lo) - 1.0
    disc = b * b - 4.0 * a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (-b - root) / (2.0 * a)
        t1 = (-b + root) / (2.0 * a)
    t = np.where(t0 > T_MIN, t0, np.where(t1 > T_MIN, t1, np.inf))
    t = np.where(disc >= 0.0, t, np.inf)
    p = lo + np.where(np.isfinite(t), t, 0.0)[:, None] * ld
    n = transform_normals(m, p)
    du = transform_vectors(m, np.stack([-p[:, 1], p[:, 0], np.zeros(len(p))], axis=-1))
    return Hits(t, n, du)


def triangles(vertices: np.ndarray, faces: np.ndarray, o: np.ndarray, d: np.ndarray, chunk: int = 1 << 21) -> Hits:
    """Nearest hit of each ray on a triangle mesh (Moller and Trumbore 1997), brute force in chunks.

    Normal: the face normal ``(p1 - p0) x (p2 - p0)``; ``dp_du``: a tangent from
    :func:`coordinate_system` of that normal (a mesh without UVs, as Mitsuba does).
    """
    n_rays = len(o)
    best = np.full(n_rays, np.inf)
    best_face = np.full(n_rays, -1, dtype=np.int64)
    p0, p1, p2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    step = max(1, chunk // max(1, n_rays))  # faces per pass: at most ``chunk`` ray-face pairs
    for start in range(0, len(faces), step):
        sl = slice(start, start + step)
        E1, E2, P0 = e1[sl][None], e2[sl][None], p0[sl][None]
        pv = np.cross(d[:, None, :], E2)
        det = np.einsum("rfk,rfk->rf", E1, pv)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tv = o[:, None, :] - P0
            u = np.einsum("rfk,rfk->rf", tv, pv) * inv
            qv = np.cross(tv, E1)
            v = np.einsum("rk,rfk->rf", d, qv) * inv
            t = np.einsum("rfk,rfk->rf", E2, qv) * inv
        ok = (np.abs(det) > 1e-12) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > T_MIN)
        t = np.where(ok, t, np.inf)
        j = np.argmin(t, axis=1)
        best, (best_face,) = keep_nearest(best, t[np.arange(n_rays), j], (best_face,), (j + start,))
    face_n = _normalize(np.cross(e1, e2))
    n = np.where(best_face[:, None] >= 0, face_n[np.maximum(best_face, 0)], 0.0)
    du, _ = coordinate_system(np.where(best_face[:, None] >= 0, n, np.array([0.0, 0.0, 1.0])))
    return Hits(best, n, du)


def coordinate_system(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two tangents completing the unit normals ``n`` (N, 3) to an orthonormal frame.

    Duff et al. 2017, "Building an Orthonormal Basis, Revisited" (the construction Mitsuba 3 uses).
    """
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    s = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=-1)
    t = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=-1)
    return s, t


def shading_frame(n: np.ndarray, dp_du: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame ``(s, t, n)`` with ``s`` = ``dp_du`` made orthogonal to ``n`` (Gram-Schmidt) and
    ``t = n x s``; where ``dp_du`` is parallel to ``n`` (or zero) the tangent of :func:`coordinate_system`.

    This is Mitsuba 3's ``SurfaceInteraction::initialize_sh_frame``.
    """
    s = dp_du - n * np.einsum("ij,ij->i", n, dp_du)[:, None]
    bad = np.linalg.norm(s, axis=1) < 1e-9
    if np.any(bad):
        s = np.where(bad[:, None], coordinate_system(n)[0], s)
    s = _normalize(s)
    return s, np.cross(n, s), n


def to_local(wi_world: np.ndarray, n: np.ndarray, dp_du: np.ndarray) -> np.ndarray:
    """World directions (N, 3) in the local shading frame of :func:`shading_frame`."""
    s, t, nn = shading_frame(n, dp_du)
    return np.stack([np.einsum("ij,ij->i", wi_world, s), np.einsum("ij,ij->i", wi_world, t),
                     np.einsum("ij,ij->i", wi_world, nn)], axis=-1)
