"""The report's scene view: the first-hit material-id image with each BSDF coloured by its verdict.

``scene.png`` (matplotlib, Agg) and ``scene.html`` (the picture and a legend table: id, kind, pixel
coverage, verdict, why) are written next to the report's other pages, atomically
(:mod:`bsdfcheck.fileio`). It takes plain values (the id image and one :class:`SceneEntry` per BSDF),
so the outputs layer needs nothing of :mod:`bsdfcheck.scenes`.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bsdfcheck.fileio import write_bytes_atomic, write_text_atomic

from .html import esc

#: Verdict -> colour (RGB 0..1) of its pixels.
COLOURS = {
    "passed": (0.20, 0.66, 0.33),
    "failed": (0.85, 0.16, 0.16),
    "inconclusive": (0.95, 0.65, 0.10),
    "error": (0.55, 0.10, 0.55),
    "not tested": (0.62, 0.62, 0.62),
}
BACKGROUND = (0.08, 0.08, 0.10)


@dataclass(frozen=True)
class SceneEntry:
    """One BSDF of the scene as the view shows it."""

    id: str
    kind: str
    coverage: float
    verdict: str  # passed | failed | inconclusive | error | not tested
    why: str = ""


def verdict_image(id_image: np.ndarray, entries: Sequence[SceneEntry]) -> np.ndarray:
    """(H, W, 3) float RGB: each pixel coloured by the verdict of the BSDF it rests on (background: dark)."""
    ids = np.asarray(id_image, dtype=np.int64)
    lut = np.array([COLOURS.get(e.verdict, COLOURS["not tested"]) for e in entries] + [BACKGROUND])
    idx = np.where((ids >= 0) & (ids < len(entries)), ids, len(entries))
    return lut[idx]


def scene_png(id_image: np.ndarray, entries: Sequence[SceneEntry]) -> bytes:
    """The verdict picture as PNG bytes (nearest-neighbour, one cell per cast ray)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    rgb = verdict_image(id_image, entries)
    h, w = rgb.shape[:2]
    scale = max(1.0, 480.0 / max(w, 1))
    fig = plt.figure(figsize=(w * scale / 80, h * scale / 80), dpi=80)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.imshow(rgb, interpolation="nearest")
    ax.set_axis_off()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    return buf.getvalue()


def write_scene_view(outdir: str | Path, id_image: np.ndarray, entries: Sequence[SceneEntry],
                     title: str = "scene") -> Path:
    """Write ``scene.png`` and ``scene.html`` into ``outdir``; returns the page."""
    out = Path(outdir)
    write_bytes_atomic(out / "scene.png", scene_png(id_image, entries))
    rows = []
    for e in entries:
        r, g, b = (int(255 * c) for c in COLOURS.get(e.verdict, COLOURS["not tested"]))
        swatch = f'<span style="display:inline-block;width:1em;height:1em;background:rgb({r},{g},{b})"></span>'
        rows.append(f"<tr><td>{swatch}</td><td>{esc(e.id)}</td><td>{esc(e.kind)}</td>"
                    f"<td>{100 * e.coverage:.1f} %</td><td>{esc(e.verdict)}</td><td>{esc(e.why)}</td></tr>")
    covered = sum(e.coverage for e in entries if e.verdict == "passed")
    html = (
        "<!doctype html><html><head><meta charset='utf-8'>"
        f"<title>{esc(title)}: scene view</title></head><body>"
        f"<h1>{esc(title)}: which pixels rest on verified BSDFs</h1>"
        f"<p>{100 * covered:.1f} % of the pixels rest on BSDFs that passed every check. "
        "<a href='index.html'>the report</a></p>"
        "<img src='scene.png' alt='first-hit BSDF image coloured by verdict' style='image-rendering:pixelated'>"
        "<table border='1' cellpadding='4'><tr><th></th><th>id</th><th>kind</th><th>coverage</th>"
        "<th>verdict</th><th>why</th></tr>" + "".join(rows) + "</table></body></html>"
    )
    return write_text_atomic(out / "scene.html", html)
