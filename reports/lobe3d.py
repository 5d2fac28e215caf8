"""3D lobe views with pyvista: the pdf lobe, the sampled histogram and the wi/mirror arrows.

Each view is a pyvista scene rendered offscreen to a PNG (the fallback) and exported as a
vtk.js scene (pyvista's trame export, ``plotter.trame.export_vtksz``). The page embeds the
vtk.js viewer that pyvista's ``export_html`` uses (trame-vtk's ``static_viewer.html``) ONCE, and
each view as its own base64 scene blob: see :func:`viewer_module_code` and ``reports/html.py``.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from bsdfcheck.reference_impl.geometry import spherical

from .chi2data import Chi2Grids

WINDOW = (640, 480)
FAVICON = re.compile(r'(\w+)=document\.querySelector\("head"\);\1&&\[16,32,96,160,196\]')
RESIDUAL_RANGE = 5.0


def _pyvista():
    os.environ.setdefault("VTK_MODULE_NAME", "vtkmodules")
    import pyvista as pv

    pv.OFF_SCREEN = True
    try:  # the X11 probe of VTK warns on a display-less machine before it falls back to EGL/OSMesa
        from vtkmodules.vtkCommonCore import vtkLogger

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    except ImportError:  # pragma: no cover - older VTK
        pass
    return pv


@dataclass
class LobeView:
    """One exported 3D view: the vtk.js scene (a zip, as ``export_vtksz`` writes) and a PNG."""

    scene_zip: bytes
    png: bytes
    title: str


def _directions(phi: np.ndarray, z: np.ndarray, frame: np.ndarray | None) -> np.ndarray:
    """Unit vectors at domain coordinates, rotated to the surface frame (bsdfcheck.domain.Domain.direction)."""
    v = spherical(z, phi)
    return v if frame is None else v @ frame


def lobe_surfaces(grids: Chi2Grids) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Radial lobe geometry at the cell centres: ``r = density / max density``.

    Returns
    -------
    points_pdf, points_hist : ndarray
        ``(rows, n_phi + 1, 3)`` grids (the first column repeated to close the seam); the pdf
        surface has one more row at the pole when the domain reaches z = 1.
    pdf_density, residual : ndarray
        ``(rows, n_phi + 1)`` mean pdf per cell and residual of the pdf surface, for colouring.
    scale : float
        The density that maps to radius 1.
    """
    rows = grids.occupied_rows()
    phi_c = 0.5 * (grids.phi_edges[:-1] + grids.phi_edges[1:])
    z_c = 0.5 * (grids.z_edges[:-1] + grids.z_edges[1:])[rows]
    d_exp = grids.density(grids.expected)[rows]
    d_obs = grids.density(grids.observed)[rows]
    res = grids.residual[rows]
    scale = float(max(d_exp.max(initial=0.0), 1e-300))
    close = np.r_[np.arange(len(phi_c)), 0]
    pp, zz = np.meshgrid(np.r_[phi_c, phi_c[0] + 2 * math.pi], z_c)
    dirs = _directions(pp, zz, grids.frame)
    r_pdf = (d_exp / scale)[:, close]
    r_hist = np.minimum(d_obs / scale, 3.0)[:, close]
    pts_pdf = dirs * r_pdf[..., None]
    dens, res = d_exp[:, close], res[:, close]
    if rows.stop == grids.observed.shape[0] and grids.z_edges[-1] >= 1.0:
        # Close the lobe at the pole z = 1 with the mean of the top band (the cells meet there).
        pole = _directions(np.zeros(1), np.ones(1), grids.frame)[0]
        pts_pdf = np.concatenate([pts_pdf, np.broadcast_to(pole * r_pdf[-1].mean(), pts_pdf[-1:].shape)])
        dens = np.concatenate([dens, np.full_like(dens[-1:], dens[-1].mean())])
        finite = res[-1][np.isfinite(res[-1])]
        res = np.concatenate([res, np.full_like(res[-1:], finite.mean() if finite.size else 0.0)])
    return pts_pdf, dirs * r_hist[..., None], dens, res, scale


def build_plotter(grids: Chi2Grids, wi: np.ndarray, title: str = ""):
    """The pyvista scene of one chi2 result (offscreen)."""
    pv = _pyvista()
    pts_pdf, pts_hist, _dens, res, _scale = lobe_surfaces(grids)
    plotter = pv.Plotter(off_screen=True, window_size=WINDOW)
    plotter.set_background("white")
    pts_pdf = pts_pdf.astype(np.float32)  # float32 points halve the exported scene
    surf = pv.StructuredGrid(pts_pdf[..., 0], pts_pdf[..., 1], pts_pdf[..., 2])
    finite_res = np.where(np.isfinite(res), res, 10.0)
    surf["residual"] = np.clip(finite_res, -RESIDUAL_RANGE, RESIDUAL_RANGE).astype(np.float32).ravel(order="F")
    plotter.add_mesh(surf.extract_surface(algorithm="dataset_surface"), scalars="residual", cmap="coolwarm",
                     clim=(-RESIDUAL_RANGE, RESIDUAL_RANGE), opacity=0.7, show_scalar_bar=False,
                     smooth_shading=True, ambient=0.35, diffuse=0.7, specular=0.1, name="pdf lobe")
    occupied = (np.linalg.norm(pts_hist, axis=-1) > 0).ravel()
    cloud = pv.PolyData(pts_hist.reshape(-1, 3)[occupied].astype(np.float32))
    if cloud.n_points:
        plotter.add_mesh(cloud, color="#222222", point_size=4.0, render_points_as_spheres=False, name="histogram")
    wi = np.asarray(wi, dtype=np.float64)
    mirror = np.array([-wi[0], -wi[1], wi[2]])
    for vec, colour in ((wi, "#1f5fbf"), (mirror, "#2e9e44")):
        plotter.add_mesh(pv.Arrow(start=(0.0, 0.0, 0.0), direction=vec, scale=1.2, shaft_radius=0.012,
                                  tip_radius=0.04, tip_length=0.12), color=colour)
    plotter.add_mesh(pv.Disc(center=(0.0, 0.0, -0.002), inner=0.0, outer=1.0, normal=(0.0, 0.0, 1.0), c_res=64),
                     color="#e6e6e6", lighting=False)
    plotter.add_mesh(pv.Line((0.0, 0.0, 0.0), (0.0, 0.0, 1.2)), color="#777777", line_width=2)
    phi_i = math.atan2(wi[1], wi[0]) if abs(wi[0]) + abs(wi[1]) > 1e-9 else 0.0
    side = np.array([-math.sin(phi_i), math.cos(phi_i), 0.0])
    along = np.array([math.cos(phi_i), math.sin(phi_i), 0.0])
    view_dir = 0.7 * side + 0.15 * along + 0.9 * np.array([0.0, 0.0, 1.0])
    focal = np.array([0.0, 0.0, 0.4])
    # A fixed distance (not reset_camera/zoom, which the vtk.js export does not carry over).
    eye = focal + 3.4 * view_dir / np.linalg.norm(view_dir)
    plotter.camera_position = [tuple(eye), tuple(focal), (0.0, 0.0, 1.0)]
    return plotter


def render_view(grids: Chi2Grids, wi: np.ndarray, title: str = "") -> LobeView:
    """Build the scene, render the PNG fallback and export the vtk.js scene."""
    plotter = build_plotter(grids, wi, title)
    try:
        buf = io.BytesIO()
        plotter.screenshot(buf, return_img=False)
        png = buf.getvalue()
        scene = export_scene(plotter.render_window)
    finally:
        plotter.close()
    return LobeView(scene_zip=bytes(scene), png=png, title=title)


def export_scene(render_window) -> bytes:
    """Serialize a render window as a vtk.js standalone scene: a zip with ``index.json``.

    The same state as pyvista's ``export_vtksz``/``export_html`` (trame-vtk's serializers and
    its ``viewport.geometry.view.get.export`` RPC, trame_vtk/modules/vtk/protocols/local_rendering.py),
    built here without starting a trame server (which would open a port and, with trame-vtklocal
    installed, try to download VTK.wasm).
    """
    from trame_vtk.modules.vtk.serializers import (
        SynchronizationContext,
        extract_array_hash,
        initialize_serializers,
        reference_id,
        serialize,
    )

    initialize_serializers()
    render_window.Render()
    context = SynchronizationContext()
    context.set_ignore_last_dependencies(True)
    renderer = render_window.GetRenderers().GetFirstRenderer()
    camera = renderer.GetActiveCamera()
    scene = serialize(None, render_window, reference_id(render_window), context, 1)
    if not scene:
        raise RuntimeError("trame-vtk could not serialize the render window")
    scene["extra"] = {
        "vtkRefId": reference_id(render_window),
        "centerOfRotation": list(camera.GetFocalPoint()),
        "camera": reference_id(camera),
    }
    context.set_ignore_last_dependencies(False)
    hashes = {}
    for entry in extract_array_hash(scene):
        h = entry.get("hash")
        hashes[h] = dict(**entry, content=context.get_cached_data_array(h, False))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("index.json", json.dumps({"hashes": hashes, "scene": scene}), compress_type=zipfile.ZIP_DEFLATED)
    return buf.getvalue()


@lru_cache(maxsize=1)
def viewer_module_gzip() -> bytes:
    """:func:`viewer_module_code` gzip-compressed (a page embeds it as base64, about 0.4 MB)."""
    import gzip

    return gzip.compress(viewer_module_code().encode("utf-8"), compresslevel=9, mtime=0)


@lru_cache(maxsize=1)
def viewer_module_code() -> str:
    """The vtk.js OfflineLocalView module that pyvista's ``export_html`` embeds (trame-vtk).

    ``export_html`` writes this ~1 MB script plus one scene per file; a report page embeds the
    script once and loads each scene into its own frame (reports/html.py).
    """
    from trame_vtk.tools.vtksz2html import HTML_VIEWER_PATH

    text = Path(HTML_VIEWER_PATH).read_text(encoding="utf-8")
    m = re.search(r'<script type="module">(.*)</script>\s*</body>', text, flags=re.S)
    if m is None:
        raise RuntimeError(f"unexpected layout of {HTML_VIEWER_PATH}: no module script before </body>")
    code = m.group(1)
    if "OfflineLocalView" not in code or "</script" in code.lower():
        raise RuntimeError(f"unexpected vtk.js viewer code in {HTML_VIEWER_PATH}")
    # The viewer adds favicon <link>s to kitware.github.io on load: a network request in a
    # top-level page (subframes fetch no favicons, but an offline report should not even ask).
    return FAVICON.sub(r"\1=null;\1&&[16,32,96,160,196]", code, count=1)
