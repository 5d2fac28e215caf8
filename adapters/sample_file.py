"""The ``file:`` adapter: samples a renderer dumped elsewhere, checked offline.

Spec: ``--adapter file:samples.npz``. The format (``docs/sample-files.md``) is a numpy ``.npz``
with ``format_version = 1`` and

- per sample (N rows): ``wi`` (N, 3), ``u`` (N, 2), ``wo`` (N, 3), ``pdf`` (N,), ``weight`` (N,);
- optional, per incident direction of a grid: ``grid_wi`` (K, 3), ``grid_phi`` (P,) and ``grid_z``
  (Z,) node coordinates, ``grid_pdf`` and/or ``grid_eval`` (K, Z, P);
- optional ``material``: the renderer's material as a JSON string.

What each protocol call can do with stored data, honestly:

- ``histogram(wi, n, seed, domain)`` (the chi2 fast path): bins the first ``n`` stored samples of
  ``wi`` (the seed cannot change stored samples; more samples than stored is an error);
- ``pdf`` / ``eval``: bilinear interpolation of the stored grid (periodic in phi, 0 outside
  ``grid_z``'s range); only as accurate as the grid is fine: interpolation error enters the chi2
  expectation as if it were the renderer's (``grid_interpolation_error`` estimates it). With the
  material key ``pdf_source=reference`` the pdf is instead the reference model's for the material
  (then chi2 asks whether the dumped samples follow the reference density);
- ``sample``: only replays stored rows whose ``(wi, u)`` match the request exactly; checks that
  draw their own random numbers cannot run offline and get an AdapterError saying so.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError
from bsdfcheck.reference_impl.geometry import TWO_PI, spherical

FORMAT_VERSION = 1
WI_ATOL = 1e-9


def _vec(wi: np.ndarray) -> np.ndarray:
    return np.asarray(wi, dtype=np.float64).reshape(3)


class SampleFileAdapter:
    """Serves stored samples (and an optional pdf/eval grid) through the adapter protocol."""

    #: The samples do not depend on the seed: chi2 never splits them into chunks (docs/distributed.md).
    fixed_samples = True

    def __init__(self, path: str, material: dict[str, Any]):
        if not path:
            raise BadInputError("adapter", "file:", "file:path/to/samples.npz")
        p = Path(path).expanduser()
        if not p.is_file():
            raise BadInputError("adapter", f"file:{path}", f"an existing .npz sample file (no file at {p.resolve()})")
        try:
            data = dict(np.load(p, allow_pickle=False))
        except Exception as exc:  # noqa: BLE001 - any unreadable file is bad input
            raise BadInputError("adapter", f"file:{path}", f"a numpy .npz file ({type(exc).__name__}: {exc})") from None
        self.path = str(p)
        version = int(data.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise BadInputError("format_version", version, f"{FORMAT_VERSION} (docs/sample-files.md)")
        for key in ("wi", "u", "wo", "pdf", "weight"):
            if key not in data:
                raise BadInputError(f"{path}: {key}", None, "a stored array (docs/sample-files.md)")
        n = len(data["wi"])
        shapes = {"wi": (n, 3), "u": (n, 2), "wo": (n, 3), "pdf": (n,), "weight": (n,)}
        for key, shape in shapes.items():
            if data[key].shape != shape:
                raise BadInputError(f"{path}: {key}", data[key].shape, f"shape {shape}")
        self.wi = data["wi"].astype(np.float64)
        self.u = data["u"].astype(np.float64)
        self.wo = data["wo"].astype(np.float64)
        self.spdf = data["pdf"].astype(np.float64)
        self.sweight = data["weight"].astype(np.float64)
        self.file_material = json.loads(str(data["material"])) if "material" in data else None
        self.grid = self._grid(data, path)
        self.pdf_source = str(material.get("pdf_source", "grid")).lower()
        if self.pdf_source not in ("grid", "reference"):
            raise BadInputError("pdf_source", self.pdf_source, "grid | reference")
        self._reference = None
        if self.pdf_source == "reference":
            from bsdfcheck.conventions import reference_for

            self._reference, _ = reference_for({k: v for k, v in material.items() if k != "pdf_source"})
        self._replay: dict[bytes, int] | None = None

    # --- loading ----------------------------------------------------------------------
    @staticmethod
    def _grid(data: dict[str, np.ndarray], path: str) -> dict[str, np.ndarray] | None:
        if "grid_wi" not in data:
            return None
        gwi = np.asarray(data["grid_wi"], dtype=np.float64).reshape(-1, 3)
        phi = np.asarray(data.get("grid_phi"), dtype=np.float64)
        z = np.asarray(data.get("grid_z"), dtype=np.float64)
        if phi.ndim != 1 or z.ndim != 1 or len(phi) < 2 or len(z) < 2:
            raise BadInputError(f"{path}: grid_phi/grid_z", None, "1-D node coordinates, at least 2 each")
        if np.any(np.diff(phi) <= 0) or phi[0] < 0 or phi[-1] >= TWO_PI:
            raise BadInputError(f"{path}: grid_phi", None, "strictly increasing nodes in [0, 2 pi)")
        if np.any(np.diff(z) <= 0) or z[0] < -1 or z[-1] > 1:
            raise BadInputError(f"{path}: grid_z", None, "strictly increasing nodes in [-1, 1]")
        grid = {"wi": gwi, "phi": phi, "z": z}
        for key in ("grid_pdf", "grid_eval"):
            if key in data:
                v = np.asarray(data[key], dtype=np.float64)
                if v.shape != (len(gwi), len(z), len(phi)):
                    raise BadInputError(f"{path}: {key}", v.shape, f"shape {(len(gwi), len(z), len(phi))}")
                grid[key[5:]] = v
        return grid

    def incident_directions(self) -> np.ndarray:
        """The distinct incident directions of the stored samples."""
        return np.unique(self.wi, axis=0)

    def _rows(self, wi: np.ndarray) -> np.ndarray:
        return np.flatnonzero(np.all(np.abs(self.wi - _vec(wi)) <= WI_ATOL, axis=1))

    # --- chi2 fast path ---------------------------------------------------------------
    def histogram(self, wi: np.ndarray, n: int, seed: int, domain) -> np.ndarray:
        """Bin the first ``n`` stored samples of ``wi`` (``seed`` is ignored: samples are fixed)."""
        rows = self._rows(wi)
        if len(rows) == 0:
            raise AdapterError(f"{self.path} has no samples for wi={_vec(wi).round(6).tolist()}; it has "
                               f"{len(self.incident_directions())} incident directions (see docs/sample-files.md)")
        if len(rows) < n:
            raise AdapterError(f"{self.path} holds {len(rows)} samples for wi={_vec(wi).round(6).tolist()}, the check "
                               f"asked for {n}: run with --samples {len(rows)} or fewer")
        rows = rows[:n]
        wo, pdf, weight = self.wo[rows], self.spdf[rows], self.sweight[rows]
        failed = ~np.isfinite(pdf) | (pdf <= 0.0) | (weight == 0.0) | ~np.all(np.isfinite(wo), axis=1)
        return domain.histogram(np.where(failed[:, None], 0.0, wo), failed)

    def diff_grid(self, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The stored grid nodes as ``diff`` pairs, with cell edges around them (one node per cell).

        Nodes at ``z <= 0`` are left out (below the horizon a conductor's values are 0 by definition).
        """
        if self.grid is None:
            raise AdapterError(f"{self.path} stores no grid: the diff check needs grid_pdf/grid_eval")
        phi, z = self.grid["phi"], self.grid["z"]
        z = np.maximum(z[z >= 0.0], 1e-9)  # the z = 0 row holds the limit from above (docs/sample-files.md)
        zz, pp = np.meshgrid(z, phi, indexing="ij")
        wo = spherical(zz.ravel(), pp.ravel())
        phi_edges = np.concatenate([[phi[0]], 0.5 * (phi[1:] + phi[:-1]), [TWO_PI]])
        z_edges = np.concatenate([[z[0]], 0.5 * (z[1:] + z[:-1]), [z[-1]]])
        return wo, phi_edges, z_edges

    # --- pdf and eval -----------------------------------------------------------------
    def _interp(self, quantity: str, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        if self.grid is None or quantity not in self.grid:
            alt = ", or use the material key pdf_source=reference" if quantity == "pdf" else ""
            raise AdapterError(f"{self.path} stores no grid_{quantity}: {quantity}() is unavailable offline "
                               f"(add grid_{quantity} to the file{alt}; docs/sample-files.md)")
        wi = np.asarray(wi, dtype=np.float64)
        wo = np.asarray(wo, dtype=np.float64)
        out = np.zeros(len(wo))
        gwi = self.grid["wi"]
        match = np.all(np.abs(wi[:, None, :] - gwi[None, :, :]) <= WI_ATOL, axis=2)
        has = match.any(axis=1)
        if not np.all(has):
            bad = wi[np.flatnonzero(~has)[0]]
            raise AdapterError(f"{self.path} has no {quantity} grid for wi={bad.round(6).tolist()}")
        k = np.argmax(match, axis=1)
        for kk in np.unique(k):
            sel = k == kk
            out[sel] = self._bilinear(self.grid[quantity][kk], wo[sel])
        return out

    def _bilinear(self, table: np.ndarray, wo: np.ndarray) -> np.ndarray:
        # Bilinear interpolation in (phi, z), periodic in phi; 0 outside [z_0, z_last].
        assert self.grid is not None  # the callers checked
        phi_n, z_n = self.grid["phi"], self.grid["z"]
        phi = np.mod(np.arctan2(wo[:, 1], wo[:, 0]), TWO_PI)
        z = np.clip(wo[:, 2], -1.0, 1.0)
        ext_phi = np.append(phi_n, phi_n[0] + TWO_PI)
        ext = np.concatenate([table, table[:, :1]], axis=1)
        phi = np.where(phi < phi_n[0], phi + TWO_PI, phi)
        j = np.clip(np.searchsorted(ext_phi, phi, side="right") - 1, 0, len(ext_phi) - 2)
        i = np.clip(np.searchsorted(z_n, z, side="right") - 1, 0, len(z_n) - 2)
        tp = (phi - ext_phi[j]) / (ext_phi[j + 1] - ext_phi[j])
        tz = np.clip((z - z_n[i]) / (z_n[i + 1] - z_n[i]), 0.0, 1.0)
        v = ((1 - tz) * ((1 - tp) * ext[i, j] + tp * ext[i, j + 1])
             + tz * ((1 - tp) * ext[i + 1, j] + tp * ext[i + 1, j + 1]))
        inside = (wo[:, 2] >= z_n[0]) & (wo[:, 2] <= z_n[-1])
        return np.where(inside, v, 0.0)

    def grid_interpolation_error(self, quantity: str = "pdf") -> float:
        """Estimated relative interpolation error of the stored grid (max over its wi).

        Every odd node is interpolated from its even neighbours (a grid twice as coarse); the
        error of the full grid is about a quarter of that (bilinear is second order). Returned
        relative to the largest stored value.
        """
        if self.grid is None or quantity not in self.grid:
            raise AdapterError(f"{self.path} stores no grid_{quantity}")
        t = self.grid[quantity]
        worst = 0.0
        for table in t:
            a = table[:, 0:-2:2] if table.shape[1] > 2 else table
            mid = 0.5 * (table[:, 0:-2:2] + table[:, 2::2])
            err_p = np.max(np.abs(table[:, 1:-1:2] - mid)) if table.shape[1] > 2 else 0.0
            midz = 0.5 * (table[0:-2:2] + table[2::2])
            err_z = np.max(np.abs(table[1:-1:2] - midz)) if table.shape[0] > 2 else 0.0
            scale = float(np.max(np.abs(a))) or 1.0
            worst = max(worst, 0.25 * max(err_p, err_z) / scale)
        return worst

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Grid-interpolated pdf, or the reference pdf with ``pdf_source=reference``."""
        if self._reference is not None:
            return self._reference.pdf(wi, wo)
        return self._interp("pdf", wi, wo)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Grid-interpolated BSDF value (needs ``grid_eval``)."""
        return self._interp("eval", wi, wo)

    # --- sample: replay only ----------------------------------------------------------
    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Replay stored rows whose ``(wi, u)`` equal the request; anything else is an AdapterError."""
        if self._replay is None:
            keys = np.ascontiguousarray(np.concatenate([self.wi, self.u], axis=1))
            self._replay = {keys[i].tobytes(): i for i in range(len(keys))}
        req = np.ascontiguousarray(np.concatenate([np.asarray(wi, np.float64), np.asarray(u, np.float64)], axis=1))
        idx = np.array([self._replay.get(r.tobytes(), -1) for r in req], dtype=np.int64)
        if np.any(idx < 0):
            raise AdapterError(
                f"{self.path}: a sample file cannot draw new samples ({int(np.sum(idx < 0))} of {len(idx)} requested "
                "(wi, u) pairs are not stored). Offline, chi2 runs from the stored samples (histogram fast path) and "
                "diff from the stored grid; checks that draw their own random numbers need a live adapter"
            )
        return self.wo[idx], self.spdf[idx], self.sweight[idx]


def dump_samples(path: str | Path, adapter, wis: list[np.ndarray], n: int, seed: int = 0,
                 grid: tuple[int, int] | None = (256, 128), material: dict[str, Any] | None = None) -> Path:
    """Write a sample file from any protocol adapter (what a renderer's dump step produces).

    Parameters
    ----------
    path : path
        Output ``.npz``.
    adapter : object
        Anything with the protocol's ``sample`` / ``pdf`` / ``eval``.
    wis : list of (3,) arrays
        Incident directions.
    n : int
        Samples per incident direction.
    seed : int
        Seed of the random numbers ``u``.
    grid : (n_phi, n_z) or None
        Node counts of the pdf/eval grid over the upper hemisphere (``z`` from 0 to 1 inclusive).
    material : dict, optional
        Stored as JSON.
    """
    rng = np.random.default_rng(seed)
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("wi", "u", "wo", "pdf", "weight")}
    for wi in wis:
        wi_b = np.broadcast_to(_vec(wi), (n, 3)).copy()
        u = rng.random((n, 2))
        wo, pdf, weight = adapter.sample(wi_b, u)
        for k, v in zip(cols, (wi_b, u, wo, pdf, weight), strict=True):
            cols[k].append(np.asarray(v, dtype=np.float64))
    out: dict[str, Any] = {k: np.concatenate(v) for k, v in cols.items()}
    out["format_version"] = np.int64(FORMAT_VERSION)
    if material is not None:
        out["material"] = np.str_(json.dumps(material, sort_keys=True))
    if grid is not None:
        n_phi, n_z = grid
        phi = np.linspace(0.0, TWO_PI, n_phi, endpoint=False)
        z = np.linspace(0.0, 1.0, n_z)
        zz, pp = np.meshgrid(z, phi, indexing="ij")
        zc = np.maximum(zz.ravel(), 1e-9)  # the z = 0 row holds the limit from above, not the horizon's 0
        wo = spherical(zc, pp.ravel())
        pdfs, evals = [], []
        for wi in wis:
            wi_b = np.broadcast_to(_vec(wi), wo.shape).copy()
            pdfs.append(np.asarray(adapter.pdf(wi_b, wo)).reshape(n_z, n_phi))
            evals.append(np.asarray(adapter.eval(wi_b, wo)).reshape(n_z, n_phi))
        out.update(grid_wi=np.stack([_vec(w) for w in wis]), grid_phi=phi, grid_z=z, grid_pdf=np.stack(pdfs),
                   grid_eval=np.stack(evals))
    from bsdfcheck.fileio import replacing

    path = Path(path)
    if path.suffix != ".npz":  # numpy.savez appends ".npz" to any other name: return the file it writes
        path = path.with_name(path.name + ".npz")
    with replacing(path) as tmp:  # the same ".npz" suffix: numpy adds no second one
        np.savez_compressed(tmp, **out)
    return path
