"""PyVista off-screen pictures of reconstructed frames (EGL: no display needed)."""

from __future__ import annotations

import os

import numpy as np


def _pyvista():
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


VIEWS = {"front": (0.0, 0.0), "three-quarter": (35.0, 10.0), "profile": (90.0, 0.0)}


def render_frame(vertices, faces, path=None, *, markers=None, scalars=None, clim=None,
                 scalar_title="error (mm)", view="front", window_size=(800, 800),
                 labels=None, color="#e8c4a8", cmap="inferno", segments=None,
                 marker_scalars=None):
    """Render one frame; returns the image (H, W, 3) uint8 and writes ``path`` when given.

    The face looks toward +Z with Y up (ICT / Maya convention); ``view`` turns the camera about Y.
    """
    from .mesh import to_polydata

    pv = _pyvista()
    if view not in VIEWS:
        raise ValueError(f"view: expected one of {', '.join(VIEWS)}, got {view!r}")
    poly = to_polydata(np.asarray(vertices, np.float64), faces)
    pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    pl.set_background("white")
    if scalars is not None:
        poly["scalars"] = np.asarray(scalars, np.float64)
        pl.add_mesh(poly, scalars="scalars", cmap=cmap, clim=clim, smooth_shading=True,
                    scalar_bar_args={"title": scalar_title, "color": "black"})
    else:
        pl.add_mesh(poly, color=color, smooth_shading=True, specular=0.2)
    if markers is not None:
        m = np.asarray(markers, np.float64)
        m = m[np.isfinite(m).all(axis=1)]
        size = 0.012 * float(np.ptp(np.asarray(vertices), axis=0).max())
        if marker_scalars is not None:
            pdm = pv.PolyData(m)
            pdm["residual (mm)"] = np.asarray(marker_scalars, np.float64)
            pl.add_mesh(pdm.glyph(geom=pv.Sphere(radius=size), scale=False, orient=False),
                        scalars="residual (mm)", cmap="coolwarm",
                        scalar_bar_args={"title": "residual (mm)", "color": "black"})
        else:
            pl.add_mesh(pv.PolyData(m).glyph(geom=pv.Sphere(radius=size), scale=False,
                                             orient=False), color="#1f77b4")
    if segments is not None:
        a, b = (np.asarray(x, np.float64) for x in segments)
        pts = np.concatenate([a, b])
        n = len(a)
        lines = np.column_stack([np.full(n, 2), np.arange(n), np.arange(n) + n]).ravel()
        pl.add_mesh(pv.PolyData(pts, lines=lines), color="red", line_width=3)
        if labels is not None:
            pl.add_point_labels(m, list(labels), font_size=10, point_size=1, shape_opacity=0.3)
    c = poly.center
    az, el = VIEWS[view]
    dist = 2.6 * float(np.ptp(np.asarray(vertices), axis=0).max())
    a, e = np.deg2rad(az), np.deg2rad(el)
    pos = (c[0] + dist * np.sin(a) * np.cos(e), c[1] + dist * np.sin(e),
           c[2] + dist * np.cos(a) * np.cos(e))
    pl.camera_position = [pos, c, (0.0, 1.0, 0.0)]
    img = pl.screenshot(path, return_img=True)
    pl.close()
    return img
