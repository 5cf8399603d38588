"""PyVista off-screen pictures of faces (EGL: no display needed).

:class:`FrameRenderer` is one scene re-rendered frame after frame: a fixed camera (chosen once
from the extent of what it frames, never from the frame drawn), the mesh with an optional
colour map on a fixed range, measured markers, the surface points they drive and the segments
between them, and a caption burned in. Every layer is updated and the scene rendered before
the picture is taken. :func:`render_frame` is the one-off version.

Off-screen rendering needs an OpenGL library: on a bare Debian ``libegl1 libgl1-mesa-dri``.
Where it cannot load, VTK kills the process (SIGSEGV); :func:`ensure_offscreen` tries it first
in a child process and raises :class:`RenderUnavailableError` instead.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from ..errors import JaxfaceError

VIEWS = {"front": (0.0, 0.0), "three-quarter": (35.0, 10.0), "profile": (90.0, 0.0)}
MARKER_COLOR = (0.12, 0.35, 1.0)  # measured markers: blue
POINT_COLOR = (1.0, 0.55, 0.0)  # the surface points they drive: orange
SEGMENT_COLOR = (0.85, 0.0, 0.0)  # marker -> surface point: red
DEBIAN_GL = "libegl1 libgl1-mesa-dri"


#: the colour of values above the top of a colour range (a movie's frame beyond the sampled
#: ones, or ``--max-mm``): clipped colours are marked, never shown as the top colour
ABOVE_COLOR = "#d400ff"


class RenderUnavailableError(JaxfaceError):
    """Off-screen rendering cannot work on this machine (no loadable OpenGL / EGL)."""


_PROBE = """
import vtkmodules.vtkRenderingOpenGL2
from vtkmodules.vtkRenderingCore import vtkRenderWindow, vtkRenderer
w = vtkRenderWindow()
w.SetOffScreenRendering(1)
w.AddRenderer(vtkRenderer())
w.SetSize(4, 4)
w.Render()
print("jaxface-render-ok", w.GetClassName())
"""
_probed: dict[tuple, str | None] = {}


def _environment() -> None:
    if not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def ensure_offscreen() -> None:
    """Check, once per process and environment, that VTK can open an off-screen window, in a
    child process (where it cannot, VTK segfaults). Raises :class:`RenderUnavailableError`
    naming the Debian packages. ``JAXFACE_RENDER_PROBE=0`` skips the check."""
    _environment()
    if os.environ.get("JAXFACE_RENDER_PROBE") == "0":
        return
    key = tuple(os.environ.get(k) for k in ("VTK_DEFAULT_OPENGL_WINDOW", "DISPLAY",
                                           "LD_LIBRARY_PATH", "LD_PRELOAD"))
    if key not in _probed:
        try:
            p = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                               timeout=120)
            ok = p.returncode == 0 and "jaxface-render-ok" in p.stdout
            why = None if ok else _why(p.returncode, p.stdout + p.stderr)
        except (OSError, subprocess.TimeoutExpired) as exc:
            why = f"the probe could not run ({exc})"
        _probed[key] = why
    why = _probed[key]
    if why is not None:
        win = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "VTK's default")
        raise RenderUnavailableError(
            f"off-screen rendering is not available ({why}; window {win}). Install the "
            f"OpenGL/EGL libraries (Debian/Ubuntu: apt-get install {DEBIAN_GL}), or run with "
            "a display (DISPLAY set)")


def _why(rc: int, text: str) -> str:
    import re

    text = re.sub(r"\x1b\[[0-9;]*m", "", text)  # VTK colours its log lines
    for line in text.splitlines():
        if "Failed to load" in line or "not found" in line or "Error" in line:
            return line.split("|")[-1].strip().rstrip(".")
    return "VTK crashed opening a window" if rc < 0 or rc > 128 else f"exit {rc}"


def _pyvista():
    ensure_offscreen()
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def camera_for(bounds, view: str = "front", window_size=(800, 800), margin: float = 1.08,
               view_angle: float = 30.0):
    """A fixed camera (position, focal point, view-up) that frames the box ``bounds``
    ((3,) min, (3,) max) from ``view``: the face looks toward +Z with Y up (ICT / Maya)."""
    if view not in VIEWS:
        raise JaxfaceError(f"view: expected one of {', '.join(VIEWS)}, got {view!r}")
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    c = 0.5 * (lo + hi)
    az, el = np.deg2rad(VIEWS[view])
    d = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    right = np.cross([0.0, 1.0, 0.0], d)
    right /= np.linalg.norm(right)
    up = np.cross(d, right)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])]) - c
    half_w = np.abs(corners @ right).max()
    half_h = np.abs(corners @ up).max()
    depth = np.abs(corners @ d).max()
    t = np.tan(np.deg2rad(view_angle) / 2)
    aspect = window_size[0] / window_size[1]
    dist = margin * max(half_h / t, half_w / (t * aspect), 1e-9) + depth
    return [tuple(c + dist * d), tuple(c), tuple(up)]


class FrameRenderer:
    """One off-screen scene for a mesh, re-rendered frame after frame.

    ``bounds``: the box the fixed camera frames (default: the first frame's vertices; a take
    passes its extent over the whole take). ``scalars``: the mesh is colour-mapped, on
    ``clim`` unless a frame gives its own. ``markers``: draw measured markers; ``points``: the
    surface points they drive, with a segment from each marker to its point.
    """

    def __init__(self, faces, n_vertices, *, scalars=False, scalar_title="error (mm)",
                 view="front", window_size=(800, 800), color="#e8c4a8", cmap="YlOrRd",
                 clim=None, markers=False, marker_scalars=False, points=False, bounds=None,
                 marker_radius=None, title=None):
        from ..face.mesh import to_polydata

        if view not in VIEWS:
            raise JaxfaceError(f"view: expected one of {', '.join(VIEWS)}, got {view!r}")
        pv = _pyvista()
        self.pv, self.view, self.window_size = pv, view, tuple(window_size)
        self.poly = to_polydata(np.zeros((n_vertices, 3)), faces)
        self.n_vertices = n_vertices
        pl = pv.Plotter(off_screen=True, window_size=list(window_size))
        pl.set_background("white")
        bar = {"title": scalar_title, "color": "black", "vertical": False,
               "position_x": 0.15, "position_y": 0.05, "width": 0.7, "height": 0.1,
               "title_font_size": 15, "label_font_size": 13, "n_labels": 2, "fmt": "%.3g"}
        self._clim = None if clim is None else (float(clim[0]), float(clim[1]))
        if scalars:
            self.poly["scalars"] = np.zeros(n_vertices)
            categorical = isinstance(cmap, list | tuple)  # listed colours: no banding
            extra = {} if categorical else {"above_color": ABOVE_COLOR}
            if not categorical:
                bar["above_label"] = "above"
            self.mesh_actor = pl.add_mesh(self.poly, scalars="scalars", cmap=cmap,
                                          smooth_shading=True, clim=self._clim,
                                          interpolate_before_map=not categorical,
                                          scalar_bar_args=bar, **extra)
        else:
            self.mesh_actor = pl.add_mesh(self.poly, color=color, smooth_shading=True,
                                          specular=0.2)
        self._faces = faces
        self._culled = False
        self.scalars = bool(scalars)
        self.marker_scalars = bool(marker_scalars)
        self.markers = self.points = self.segments = None
        if markers:
            self.markers = pv.PolyData(np.zeros((1, 3)))
            if marker_scalars:
                self.markers["residual (mm)"] = np.zeros(1)
                self.marker_actor = pl.add_mesh(
                    self.markers, scalars="residual (mm)", cmap="coolwarm",
                    scalar_bar_args={**bar, "title": "residual (mm)",
                                     "position_y": 0.85 if scalars else 0.02})
            else:
                self.marker_actor = pl.add_mesh(self.markers, color=MARKER_COLOR)
        if points:
            self.points = pv.PolyData(np.zeros((1, 3)))
            pl.add_mesh(self.points, color=POINT_COLOR)  # drawn smaller: see _spheres
        self.pl = pl
        if points:
            self._segment_layer()
        self.title = title
        self._labels = None
        self._caption = None  # the text actor, made once; each frame sets its text
        self._bounds = bounds
        self._radius = marker_radius
        self._camera_set = False

    def _set_camera(self, V):
        if self._bounds is None:
            self._bounds = (np.nanmin(V, axis=0), np.nanmax(V, axis=0))
        lo, hi = (np.array(b, np.float64) for b in self._bounds)
        if self._radius is None:
            self._radius = 0.012 * float((hi - lo).max())
        if self.scalars or self.marker_scalars:  # room for the colour bar below the face
            lo[1] -= 0.14 * (hi[1] - lo[1])
        self._bounds = (lo, hi)
        self.pl.camera_position = camera_for(self._bounds, self.view, self.window_size)
        self._camera_set = True

    def _spheres(self, target, P, scalars=None, scale=1.0):
        pv = self.pv
        g = pv.PolyData(P if len(P) else np.zeros((0, 3)))
        if scalars is not None:
            g["residual (mm)"] = np.asarray(scalars, np.float64)
        if len(P):
            g = g.glyph(geom=pv.Sphere(radius=scale * self._radius, theta_resolution=12,
                                       phi_resolution=12), scale=False, orient=False)
        target.copy_from(g)

    def render(self, vertices, path=None, *, markers=None, points=None, scalars=None,
               clim=None, labels=None, segments=None, marker_scalars=None, caption=None):
        """Image (H, W, 3) uint8 of one frame; also written to ``path`` when given.

        ``markers`` (M,3) measured markers (NaN rows: not drawn); ``points`` (M,3) the surface
        point each drives (a segment joins each present pair); ``segments`` (a, b): extra
        lines; ``caption``: text burned in at the top left (frame number, time)."""
        pl = self.pl
        V = np.asarray(vertices, np.float64)
        if V.shape != (self.n_vertices, 3):
            raise JaxfaceError(f"vertices: expected ({self.n_vertices}, 3), got {V.shape}")
        if not self._camera_set:
            self._set_camera(V)
        self.poly.points = V
        if not self._culled:  # the inside of a head is not drawn through its openings
            self.mesh_actor.prop.culling = inner_side(V, self._faces)
            self._culled = True
        if self.scalars:
            if scalars is None:
                raise JaxfaceError("scalars: this renderer colours the mesh; pass scalars=")
            self.poly["scalars"] = np.asarray(scalars, np.float64)
            rng = clim if clim is not None else self._clim
            if rng is None:
                s = np.asarray(scalars, np.float64)
                rng = (float(np.nanmin(s)), float(np.nanmax(s)))
            lo, hi = float(rng[0]), float(rng[1])
            self.mesh_actor.mapper.scalar_range = (lo, hi if hi > lo else lo + 1e-9)
        keep = None
        if self.markers is not None and markers is not None:
            m = np.asarray(markers, np.float64)
            keep = np.isfinite(m).all(axis=1)
            ms = None if marker_scalars is None else np.asarray(marker_scalars)[keep]
            self._spheres(self.markers, m[keep], ms)
            if ms is not None and len(ms):
                hi = float(np.max(ms))
                self.marker_actor.mapper.scalar_range = (0.0, hi if hi > 0 else 1.0)
        if self.points is not None and points is not None:
            p = np.asarray(points, np.float64)
            self._spheres(self.points, p[np.isfinite(p).all(axis=1)], scale=0.6)
            if keep is not None:
                both = keep & np.isfinite(p).all(axis=1)
                segments = (m[both], p[both]) if segments is None else segments
        if segments is not None and self.segments is None:
            self._segment_layer()
        if self.segments is not None:
            self._lines(segments)
        if self._labels is not None:
            pl.remove_actor(self._labels)
            self._labels = None
        if labels is not None and keep is not None:
            self._labels = pl.add_point_labels(
                m[keep], [n for n, k in zip(labels, keep, strict=True) if k], font_size=10,
                point_size=1, shape_opacity=0.3, always_visible=True)
        text = "\n".join(t for t in (self.title, caption) if t)
        if self._caption is not None:  # 4x cheaper than a new actor per frame
            self._caption.set_text("upper_left", text)
        elif text:
            self._caption = pl.add_text(text, position="upper_left", font_size=11,
                                        color="black", name="caption")
        pl.renderer.ResetCameraClippingRange()
        pl.render()
        return pl.screenshot(path, return_img=True)

    def _segment_layer(self):
        self.segments = self.pv.PolyData(np.zeros((2, 3)), lines=np.array([2, 0, 1]))
        self.pl.add_mesh(self.segments, color=SEGMENT_COLOR, line_width=3)

    def _lines(self, segments):
        if segments is None or len(segments[0]) == 0:
            self.segments.copy_from(self.pv.PolyData(np.zeros((0, 3))))
            return
        a, b = (np.asarray(x, np.float64) for x in segments)
        n = len(a)
        lines = np.column_stack([np.full(n, 2), np.arange(n), np.arange(n) + n]).ravel()
        self.segments.copy_from(self.pv.PolyData(np.concatenate([a, b]), lines=lines))

    def project(self, points) -> np.ndarray:
        """Pixel (column, row from the top) of world points in this renderer's pictures."""
        from vtkmodules.vtkRenderingCore import vtkCoordinate

        c = vtkCoordinate()
        c.SetCoordinateSystemToWorld()
        h = self.pl.window_size[1]
        out = []
        for p in np.asarray(points, np.float64):
            c.SetValue(*p)
            x, y = c.GetComputedDoubleDisplayValue(self.pl.renderer)
            out.append((x, h - 1 - y))
        return np.array(out)

    def close(self):
        self.pl.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def inner_side(vertices, faces) -> str:
    """Which side of the faces is the mesh's inside, for culling: ``"back"`` where the faces
    wind so that their normals point outward (away from the mesh's centre, mostly), else
    ``"front"``: through an open mouth or an eye opening, the picture shows what is behind the
    mesh, not the inside of the head."""
    from ..face.mesh import triangulate

    V = np.asarray(vertices, np.float64)
    tri = triangulate(np.asarray(faces))[0]
    if not len(tri):
        return "none"
    a, b, c = V[tri[:, 0]], V[tri[:, 1]], V[tri[:, 2]]
    n = np.cross(b - a, c - a)
    out = np.einsum("ij,ij->i", n, (a + b + c) / 3.0 - V.mean(0))
    return "back" if out.sum() >= 0 else "front"


def render_frame(vertices, faces, path=None, *, markers=None, scalars=None, clim=None,
                 scalar_title="error (mm)", view="front", window_size=(800, 800),
                 labels=None, color="#e8c4a8", cmap="YlOrRd", segments=None,
                 marker_scalars=None, points=None, caption=None):
    """Render one frame; returns the image (H, W, 3) uint8 and writes ``path`` when given.

    The face looks toward +Z with Y up (ICT / Maya convention); ``view`` turns the camera about Y.
    """
    V = np.asarray(vertices, np.float64)
    with FrameRenderer(faces, len(V), scalars=scalars is not None, scalar_title=scalar_title,
                       view=view, window_size=window_size, color=color, cmap=cmap, clim=clim,
                       markers=markers is not None, marker_scalars=marker_scalars is not None,
                       points=points is not None) as r:
        return r.render(V, path, markers=markers, scalars=scalars, clim=clim, labels=labels,
                        segments=segments, marker_scalars=marker_scalars, points=points,
                        caption=caption)
