"""Figures of a report: chi2 heatmaps (PNG, matplotlib Agg), float EXR (OpenImageIO), plots.

Heatmaps are drawn over the domain coordinates (phi, cos theta) with the true cell edges, so
lobe-adapted (non-uniform) domains show as they are. EXR images hold one float channel ``Y``
per cell; row 0 is the band nearest ``z = +1`` (the top of the image is the pole).
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .chi2data import Chi2Grids

DPI = 80
QUANTITIES = ("observed", "expected", "residual")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    plt = _pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def heatmap_png(grids: Chi2Grids, quantity: str, title: str = "") -> bytes:
    """A PNG heatmap of ``observed``, ``expected`` or ``residual`` over (phi, cos theta).

    Counts use a logarithmic scale; the residual a diverging scale symmetric about 0, with
    cells that got samples where none were expected drawn in black.
    """
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    plt = _pyplot()
    from matplotlib import colors

    rows = grids.occupied_rows()
    z_edges = grids.z_edges[rows.start: rows.stop + 1]
    phi_deg = np.degrees(grids.phi_edges)
    values = getattr(grids, quantity)[rows]
    fig, ax = plt.subplots(figsize=(4.2, 2.7))
    if quantity == "residual":
        finite = values[np.isfinite(values)]
        lim = max(3.0, float(np.percentile(np.abs(finite), 99.5)) if finite.size else 3.0)
        cmap = plt.get_cmap("RdBu_r").copy()
        mesh = ax.pcolormesh(phi_deg, z_edges, np.ma.masked_invalid(np.clip(values, -lim, lim)), cmap=cmap,
                             norm=colors.Normalize(-lim, lim), shading="flat", rasterized=True)
        hits = np.isinf(values)
        if hits.any():  # samples where the pdf integrates to 0: a hard failure, drawn in black
            ax.pcolormesh(phi_deg, z_edges, np.ma.masked_where(~hits, np.ones_like(values)),
                          cmap=colors.ListedColormap(["black"]), shading="flat", rasterized=True)
            ax.text(0.01, 0.99, f"black: {int(hits.sum())} cells with samples but expected 0", fontsize=7,
                    transform=ax.transAxes, va="top")
        fig.colorbar(mesh, ax=ax, label="(obs - exp) / sqrt(exp)", extend="both")
    else:
        vmax = max(float(np.max(np.maximum(grids.observed[rows], grids.expected[rows]))), 1.0)
        magma = plt.get_cmap("magma")
        cmap = magma.with_extremes(bad=magma(0.0))  # a copy; Colormap.set_bad is deprecated (matplotlib 3.11)
        mesh = ax.pcolormesh(phi_deg, z_edges, np.ma.masked_less_equal(values, 0.0), cmap=cmap,
                             norm=colors.LogNorm(vmin=min(0.5, vmax), vmax=vmax), shading="flat", rasterized=True)
        fig.colorbar(mesh, ax=ax, label="samples per cell")
    ax.set_facecolor(plt.get_cmap("magma")(0.0) if quantity != "residual" else "white")
    ax.set_xlabel("phi (deg)")
    ax.set_ylabel("cos theta")
    ax.set_xlim(0.0, 360.0)
    ax.set_xticks([0, 90, 180, 270, 360])
    ax.set_title(title or quantity, fontsize=10)
    return _png(fig)


def histogram_png(values: Sequence[float], title: str, xlabel: str, log_x: bool = False,
                  reference: float | None = None) -> bytes:
    """A PNG histogram of a list of numbers (error distributions, p-values ...).

    ``log_x`` bins the absolute values on a log scale (relative errors spanning decades);
    ``reference`` draws a vertical line (a tolerance or a threshold).
    """
    plt = _pyplot()
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    v = v[np.isfinite(v)]
    fig, ax = plt.subplots(figsize=(4.2, 2.6))
    if v.size:
        if log_x:
            a = np.abs(v)
            pos = a[a > 0]
            lo = float(pos.min()) if pos.size else 1e-17
            hi = float(max(a.max(), lo * 10))
            bins = np.geomspace(lo, hi, 40)
            ax.hist(np.clip(a, lo, None), bins=bins, color="#3b6ea8")
            ax.set_xscale("log")
            if (a == 0).any():
                ax.text(0.02, 0.92, f"{int((a == 0).sum())} exact zeros at left edge", transform=ax.transAxes,
                        fontsize=7)
        else:
            ax.hist(v, bins=min(40, max(5, int(math.sqrt(v.size)))), color="#3b6ea8")
        if reference is not None:
            ax.axvline(reference, color="#c0392b", linestyle="--", linewidth=1)
    else:
        ax.text(0.5, 0.5, "no finite values", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.set_title(title, fontsize=10)
    return _png(fig)


def line_png(x: Sequence[float], ys: dict[str, Sequence[float]], title: str, xlabel: str,
             reference: float | None = None) -> bytes:
    """A PNG plot of one or more series against ``x`` (furnace albedo against cos theta_i)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.2, 2.6))
    xv = np.asarray([np.nan if a is None else a for a in x], dtype=np.float64)
    order = np.argsort(xv)
    for name, y in ys.items():
        yv = np.asarray([np.nan if a is None else a for a in y], dtype=np.float64)
        ax.plot(xv[order], yv[order], marker="o", markersize=3, linewidth=1, label=name)
    if reference is not None:
        ax.axhline(reference, color="#c0392b", linestyle="--", linewidth=1)
    ax.set_xlabel(xlabel)
    ax.set_title(title, fontsize=10)
    if len(ys) > 1:
        ax.legend(fontsize=7)
    return _png(fig)


def matrix_png(values: Sequence[Sequence[float]], title: str) -> bytes:
    """A PNG heatmap of a 2D list (e.g. a stability sweep of failure counts)."""
    plt = _pyplot()
    m = np.asarray([[np.nan if a is None else a for a in row] for row in values], dtype=np.float64)
    fig, ax = plt.subplots(figsize=(4.2, 2.8))
    mesh = ax.imshow(m, aspect="auto", cmap="viridis", interpolation="nearest")
    fig.colorbar(mesh, ax=ax)
    ax.set_title(title, fontsize=10)
    return _png(fig)


def write_exr(path: str | Path, image: np.ndarray, metadata: dict[str, Any]) -> Path:
    """Write a 2D float image as a single-channel (``Y``) float EXR with metadata (OpenImageIO).

    ``metadata`` values may be str, int, float or a sequence of floats (stored as ``float[n]``);
    None values are skipped. Raises RuntimeError when OpenImageIO cannot write the file.
    """
    import OpenImageIO

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.ascontiguousarray(np.asarray(image, dtype=np.float32)[:, :, None])
    h, w = img.shape[:2]
    spec = OpenImageIO.ImageSpec(w, h, 1, "float")
    spec.channelnames = ("Y",)
    spec.attribute("compression", "zip")
    for key, value in metadata.items():
        if value is None:
            continue
        if isinstance(value, bool):
            spec.attribute(key, int(value))
        elif isinstance(value, (int, np.integer)):
            spec.attribute(key, int(value))
        elif isinstance(value, (float, np.floating)):
            spec.attribute(key, float(value))
        elif isinstance(value, str):
            spec.attribute(key, value)
        else:
            arr = [float(x) for x in value]
            spec.attribute(key, OpenImageIO.TypeDesc(f"float[{len(arr)}]"), arr)
    from bsdfcheck.fileio import replacing

    # OpenImageIO writes to a temporary name with the same suffix; it replaces ``path`` only
    # when the image is complete (an interrupted or failing write leaves the previous file).
    with replacing(path) as tmp:
        out = OpenImageIO.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise RuntimeError(f"OpenImageIO cannot write {path}: {OpenImageIO.geterror()}")
        try:
            if not out.write_image(img):
                raise RuntimeError(f"OpenImageIO failed writing {path}: {out.geterror()}")
        finally:
            if not out.close():
                raise RuntimeError(f"OpenImageIO failed closing {path}: {out.geterror()}")
    return path


def chi2_exr_images(grids: Chi2Grids) -> dict[str, np.ndarray]:
    """The three EXR images, flipped so that row 0 is the band nearest z = +1."""
    return {q: np.flipud(getattr(grids, q)) for q in QUANTITIES}
