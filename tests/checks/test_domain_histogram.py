"""Domain.histogram's blocked, in-place binning gives the counts of the plain expressions.

The reference below is the binning as it was written before (one pass over all rows, plain
expressions); the fast path must match it count for count on random directions, directions exactly
on cell edges, the poles, zero and non-finite vectors, and sizes that are not a multiple of the block.
"""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck import domain as domain_mod
from bsdfcheck.domain import Domain, sphere_domain
from bsdfcheck.lobe_domain import lobe_domain, mirror_frame
from bsdfcheck.reference_impl.geometry import TWO_PI
from bsdfcheck.results import IncidentDirection
from bsdfcheck.slope_domain import slope_domain


def _reference_index(dom: Domain, wo: np.ndarray) -> np.ndarray:
    v = dom.to_local(wo)
    z = np.clip(v[:, 2], -1.0, 1.0)
    phi = np.arctan2(v[:, 1], v[:, 0])
    phi = np.where(phi < 0.0, phi + TWO_PI, phi)
    if dom.kind == "sphere":
        ip = (phi * (dom.n_phi / TWO_PI)).astype(np.int64)
        iz = ((z + 1.0) * (0.5 * dom.n_z)).astype(np.int64)
    else:
        iz = np.searchsorted(dom.z_edges, z, side="right") - 1
        ip = np.searchsorted(dom.phi_edges, phi, side="right") - 1
    return np.clip(iz, 0, dom.n_z - 1) * dom.n_phi + np.clip(ip, 0, dom.n_phi - 1)


def _reference_histogram(dom: Domain, wo: np.ndarray, failed: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        idx = dom.cell_index(wo) if type(dom).cell_index is not Domain.cell_index else _reference_index(dom, wo)
    idx[failed] = dom.n_cells
    return np.bincount(idx, minlength=dom.n_cells + 1).astype(np.int64)


def _edge_directions(dom: Domain) -> np.ndarray:
    """Directions on every phi edge x every z edge (and the cell centres), plus special vectors."""
    phi = np.concatenate([dom.phi_edges, 0.5 * (dom.phi_edges[1:] + dom.phi_edges[:-1])])
    z = np.concatenate([dom.z_edges, 0.5 * (dom.z_edges[1:] + dom.z_edges[:-1])])
    pp, zz = np.meshgrid(phi, z)
    s = np.sqrt(np.clip(1.0 - zz.ravel() ** 2, 0.0, 1.0))
    w = np.stack([s * np.cos(pp.ravel()), s * np.sin(pp.ravel()), zz.ravel()], -1)
    w = dom.from_local(w)
    special = np.array([
        [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0], [-1.0, -0.0, 0.0], [-1.0, -1e-300, 0.5], [1.0, -1e-300, 0.0], [np.nan, 0.0, 1.0],
        [0.0, np.nan, 0.0], [0.0, 0.0, np.nan], [np.inf, 0.0, 0.0], [-np.inf, np.inf, 0.0], [0.0, 0.0, np.inf],
        [0.0, 0.0, -np.inf], [1.0, 1.0, 1.0 + 1e-15], [1.0, 1.0, -1.0 - 1e-15],
    ])
    return np.concatenate([w, special])


def _domains() -> list[Domain]:
    wi = IncidentDirection(40.0, 25.0).vector
    rotated = sphere_domain(36, 18)
    rotated = Domain(rotated.phi_edges, rotated.z_edges, kind="grid", frame=mirror_frame(wi))
    return [sphere_domain(), sphere_domain(7, 3), lobe_domain(wi, 0.02, 0.05), rotated,
            slope_domain(wi, 0.05, 0.02)]


@pytest.mark.parametrize("dom", _domains(), ids=lambda d: f"{d.kind}-{d.n_phi}x{d.n_z}-{d.frame is not None}")
def test_histogram_equals_plain_binning(dom: Domain, monkeypatch) -> None:
    rng = np.random.default_rng(5)
    n = 3 * domain_mod.HISTOGRAM_BLOCK + 123  # several blocks and a partial one
    wo = rng.normal(size=(n, 3))
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    edges = _edge_directions(dom)
    wo = np.concatenate([edges, wo, edges])
    failed = rng.random(len(wo)) < 0.1
    ref = _reference_histogram(dom, wo, failed)
    fast = dom.numpy_histogram(wo, failed)
    assert fast.dtype == np.int64 and fast.sum() == len(wo)
    assert np.array_equal(fast, ref)
    assert np.array_equal(dom.histogram(wo, failed), ref)  # the OpenCL kernel where it is loaded, else numpy
    # the edge-exact and special directions alone, none failed
    none = np.zeros(len(edges), dtype=bool)
    assert np.array_equal(dom.histogram(edges, none), _reference_histogram(dom, edges, none))
    # indices of failed samples instead of a mask, and another block size: the same counts
    assert np.array_equal(dom.histogram(wo, np.nonzero(failed)[0]), ref)
    monkeypatch.setattr(domain_mod, "HISTOGRAM_BLOCK", 1000)
    assert np.array_equal(dom.numpy_histogram(wo, failed), ref)


def test_cell_index_unchanged_on_edges() -> None:
    """cell_index itself (used by the adapters directly) equals the plain expressions, edges included."""
    for dom in _domains():
        if type(dom).cell_index is not Domain.cell_index:
            continue
        w = _edge_directions(dom)
        with np.errstate(invalid="ignore"):
            assert np.array_equal(dom.cell_index(w), _reference_index(dom, w))
