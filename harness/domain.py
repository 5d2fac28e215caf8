"""Histogram domains over the sphere of outgoing directions.

A domain is a set of rectangular cells in ``(phi, z = cos theta)``. Because the solid-angle
measure is ``d omega = dz dphi``, cells of equal size in these coordinates have equal area and
the per-cell integral of a pdf needs no Jacobian. One extra "absorbed" cell, appended after the
spatial cells, collects failed samples (docs/math.md 4).

:class:`SphereDomain` is the uniform grid (the default, comparable to Mitsuba 3's 5,050 cells).
Lobe-adapted domains (for very narrow lobes) subclass :class:`Domain` with non-uniform edges.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bsdfcheck.reference_impl.geometry import TWO_PI, spherical

#: Rows per block of :meth:`Domain.numpy_histogram` (its temporaries, ~10 arrays of 8 bytes a row, stay in cache).
HISTOGRAM_BLOCK = 1 << 15
#: Smallest batch :meth:`Domain.histogram` hands to an already loaded OpenCL kernel (a launch costs ~0.1 ms).
KERNEL_MIN_BATCH = 1 << 14


def rotate_columns(x: np.ndarray, y: np.ndarray, z: np.ndarray, m: np.ndarray) -> np.ndarray:
    """The rows ``(x, y, z) @ m`` of a ``(3, 3)`` matrix, from the components (arrays of one shape), written out:
    ``out_j = (x m_0j + y m_1j) + z m_2j`` in numpy's separate roundings.

    A row's value depends on that row alone: the same bits on every machine, BLAS and thread count and for
    any row count (a BLAS product rounds by its own kernel, which can differ with the rows around it:
    OpenBLAS's one-row remainder on an AVX2 CPU). It agrees with ``v @ m`` to a few ulps
    (tests/checks/test_domain_rotate.py). Contiguous components (a point set built column by column) make it
    about as fast as BLAS's small-matrix kernel.
    """
    out = np.empty(np.shape(x) + (3,))
    for j in range(3):
        out[..., j] = x * m[0, j] + y * m[1, j] + z * m[2, j]
    return out


def rotate(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``v @ m`` for directions ``v`` (last axis of 3): :func:`rotate_columns` of its components."""
    v = np.asarray(v, dtype=np.float64)
    return rotate_columns(v[..., 0], v[..., 1], v[..., 2], m)


@dataclass
class Domain:
    """Tensor-product cells with arbitrary edges in ``phi`` and ``z``.

    Parameters
    ----------
    phi_edges : array
        Increasing edges in [0, 2 pi], first 0 and last 2 pi.
    z_edges : array
        Increasing edges in [-1, 1], first -1 and last 1.
    """

    phi_edges: np.ndarray
    z_edges: np.ndarray
    kind: str = "grid"
    frame: np.ndarray | None = field(default=None, repr=False)
    #: Parameters of a lobe-adapted domain (``alpha_min``, ``alpha_max``, ``inner_angle_rad``); ``None`` otherwise.
    lobe: dict[str, float] | None = field(default=None, repr=False)

    def __post_init__(self):
        self.phi_edges = np.asarray(self.phi_edges, dtype=np.float64)
        self.z_edges = np.asarray(self.z_edges, dtype=np.float64)

    @property
    def n_phi(self) -> int:
        """Number of cells along phi."""
        return len(self.phi_edges) - 1

    @property
    def n_z(self) -> int:
        """Number of cells along z = cos theta."""
        return len(self.z_edges) - 1

    @property
    def n_cells(self) -> int:
        """Number of spatial cells (the absorbed cell not included)."""
        return self.n_phi * self.n_z

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_z, n_phi)``: the layout of a histogram reshaped to 2D (row = z band)."""
        return self.n_z, self.n_phi

    def to_local(self, wo: np.ndarray) -> np.ndarray:
        """Rotate directions into the domain's frame (identity unless the domain is rotated)."""
        return wo if self.frame is None else rotate(wo, self.frame.T)

    def from_local(self, v: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_local`."""
        return v if self.frame is None else rotate(v, self.frame)

    def cell_index(self, wo: np.ndarray) -> np.ndarray:
        """Flat cell index of each direction; ``n_cells`` (the absorbed cell) is not returned here.

        ``phi = atan2(y, x)`` mapped to [0, 2 pi), ``z`` clipped to [-1, 1]; the cell by arithmetic on
        uniform edges (``kind == "sphere"``, as the OpenCL kernel computes it), else by
        ``searchsorted(edges, ., "right") - 1``; both clipped to the grid (NaN -> cell 0 of its axis).
        Written with in-place operations (the same operations in the same order as the plain
        expressions, so the same values).
        """
        return self._local_index(self.to_local(wo))

    def _local_index(self, v: np.ndarray) -> np.ndarray:
        """:meth:`cell_index` of directions already in the domain's frame."""
        z = np.clip(v[:, 2], -1.0, 1.0)
        phi = np.arctan2(v[:, 1], v[:, 0])
        np.add(phi, TWO_PI, out=phi, where=phi < 0.0)
        if self.kind == "sphere":
            # Uniform edges: (phi * (n_phi / 2 pi)) and ((z + 1) * (n_z / 2)), truncated.
            phi *= self.n_phi / TWO_PI
            ip = phi.astype(np.int64)
            z += 1.0
            z *= 0.5 * self.n_z
            iz = z.astype(np.int64)
        else:
            iz = np.searchsorted(self.z_edges, z, side="right")
            iz -= 1
            ip = np.searchsorted(self.phi_edges, phi, side="right")
            ip -= 1
        np.clip(iz, 0, self.n_z - 1, out=iz)
        np.clip(ip, 0, self.n_phi - 1, out=ip)
        iz *= self.n_phi
        iz += ip
        return iz

    def direction(self, phi: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Unit directions (world frame) at domain coordinates ``(phi, z)``."""
        return self.from_local(spherical(z, phi))

    def integration_regions(self) -> tuple[np.ndarray, np.ndarray]:
        """Rectangles the integrator starts from and the cell each belongs to.

        Rows are ``(u0, u1, v0, v1, tag)`` in the coordinates :meth:`points` maps; here
        ``(phi, s)`` with ``z = tag (1 - s^2)`` and ``tag = +-1`` the hemisphere: the substitution
        removes the ``sqrt(1 - z)`` singularity that directions have at the poles in ``(phi, z)``
        (``d omega = dphi dz = 2 s dphi ds``). A cell straddling ``z = 0`` gives two rows.
        """
        cells = self.cell_bounds()
        rows, owner = [], []
        for hemi, lo, hi in ((1.0, 0.0, 1.0), (-1.0, -1.0, 0.0)):
            z0 = np.clip(cells[:, 2], lo, hi)
            z1 = np.clip(cells[:, 3], lo, hi)
            part = z1 > z0
            sa = np.sqrt(np.maximum(1.0 - hemi * z0[part], 0.0))
            sb = np.sqrt(np.maximum(1.0 - hemi * z1[part], 0.0))
            s_lo, s_hi = np.minimum(sa, sb), np.maximum(sa, sb)
            rows.append(np.stack([cells[part, 0], cells[part, 1], s_lo, s_hi, np.full(part.sum(), hemi)], -1))
            owner.append(np.nonzero(part)[0])
        return np.concatenate(rows), np.concatenate(owner)

    @staticmethod
    def chart_z(v: np.ndarray, tag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``z = tag (1 - v^2)`` at the integration coordinate ``v`` of the ``(phi, z)`` grids and
        ``sqrt(1 - z^2)`` (:meth:`points`; the solid angle in ``(phi, z)``: docs/math.md 1)."""
        z = tag * (1.0 - v * v)
        return z, np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))

    def points(self, u: np.ndarray, v: np.ndarray, tag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World directions at integration coordinates and the measure ``d omega / (du dv)``.

        For the ``(phi, z)`` grids: ``z = tag (1 - v^2)``, ``d omega = 2 v du dv``.
        """
        z, s = Domain.chart_z(v, tag)
        return Domain.local_points(self, s * np.cos(u), s * np.sin(u), z), 2.0 * v

    def local_points(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """:meth:`from_local` of the local directions with components ``x``, ``y``, ``z`` (the same values),
        without stacking them first where the domain is rotated (:func:`rotate_columns`)."""
        if self.frame is not None:
            return rotate_columns(x, y, z, self.frame)
        w = np.empty(np.shape(z) + (3,))
        w[..., 0], w[..., 1], w[..., 2] = x, y, z  # np.stack(..., -1), column by column
        return w

    def cell_bounds(self) -> np.ndarray:
        """``(n_cells, 4)`` array of ``(phi0, phi1, z0, z1)`` in flat-index order."""
        p0, p1 = self.phi_edges[:-1], self.phi_edges[1:]
        z0, z1 = self.z_edges[:-1], self.z_edges[1:]
        zz0, pp0 = np.meshgrid(z0, p0, indexing="ij")
        zz1, pp1 = np.meshgrid(z1, p1, indexing="ij")
        return np.stack([pp0.ravel(), pp1.ravel(), zz0.ravel(), zz1.ravel()], axis=-1)

    @property
    def plain_cells(self) -> bool:
        """Whether the cells are :class:`Domain`'s own (this class's :meth:`cell_index`, no frame): the
        domains :mod:`bsdfcheck.binning`'s kernel bins (with uniform or increasing edges)."""
        return type(self).cell_index is Domain.cell_index and self.frame is None

    def histogram(self, wo: np.ndarray, failed: np.ndarray, kernel: bool | None = None) -> np.ndarray:
        """Counts of length ``n_cells + 1``; the last entry counts failed samples.

        ``wo`` of failed samples may hold anything (NaN included): they are not binned. ``kernel``:
        ``False`` bins in numpy (:meth:`numpy_histogram`); ``True`` in :mod:`bsdfcheck.binning`'s OpenCL
        kernel where it applies (starting OpenCL if needed); ``None`` (default) in the kernel only when
        this process has it loaded already and the batch is at least :data:`KERNEL_MIN_BATCH` rows.
        The counts are the same.
        """
        if kernel is not False and self.plain_cells and len(wo) >= (1 if kernel else KERNEL_MIN_BATCH):
            from .binning import kernel_histogram

            counts = kernel_histogram(self, wo, failed, start=bool(kernel))
            if counts is not None:
                return counts
        return self.numpy_histogram(wo, failed)

    def numpy_histogram(self, wo: np.ndarray, failed: np.ndarray) -> np.ndarray:
        """:meth:`histogram` in numpy.

        Binned in blocks of :data:`HISTOGRAM_BLOCK` rows: the temporaries of a block stay in cache and
        are reused, where those of a whole 1e6-sample batch (8 MB each) are fresh pages every call (3x
        the time; benchmarks/bench_overhead.py). The counts do not depend on the block size.
        """
        failed = np.asarray(failed)
        if failed.dtype != bool:  # indices of failed samples: as a mask
            mask = np.zeros(len(wo), dtype=bool)
            mask[failed] = True
            failed = mask
        # A subclass with its own cell_index bins block by block with it; the base class rotates
        # once (one matrix product over all rows, as before) and indexes the blocks.
        own = type(self).cell_index is not Domain.cell_index
        with np.errstate(invalid="ignore"):
            v = np.asarray(wo) if own else self.to_local(np.asarray(wo))
        index = self.cell_index if own else self._local_index
        counts = np.zeros(self.n_cells + 1, dtype=np.int64)
        for s in range(0, len(v), HISTOGRAM_BLOCK):
            with np.errstate(invalid="ignore"):
                idx = index(v[s:s + HISTOGRAM_BLOCK])
            idx[failed[s:s + HISTOGRAM_BLOCK]] = self.n_cells
            counts += np.bincount(idx, minlength=self.n_cells + 1)
        return counts

    def describe(self) -> dict:
        """Plain-data description for results and reports."""
        return {
            "kind": self.kind,
            "n_phi": self.n_phi,
            "n_z": self.n_z,
            "cells": self.n_cells,
            "rotated": self.frame is not None,
        }


def sphere_domain(n_phi: int = 100, n_z: int = 50) -> Domain:
    """The default uniform domain: ``n_phi x n_z`` equal-area cells over the whole sphere.

    An even ``n_z`` puts a cell edge at the horizon ``z = 0``, where the pdf of a reflection
    BSDF has its kink.

    Parameters
    ----------
    n_phi, n_z : int
        Cells along phi and along cos theta; each at least 2.
    """
    return Domain(np.linspace(0.0, TWO_PI, n_phi + 1), np.linspace(-1.0, 1.0, n_z + 1), kind="sphere")
