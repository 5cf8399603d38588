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


class FrameRenderer:
    """One off-screen PyVista scene for a mesh, re-rendered frame after frame (movies reuse the
    plotter and the mesh's cells instead of building them for every frame)."""

    def __init__(self, faces, n_vertices, *, scalars=False, scalar_title="error (mm)",
                 view="front", window_size=(800, 800), color="#e8c4a8", cmap="inferno",
                 markers=False, marker_scalars=False):
        from .mesh import to_polydata

        pv = _pyvista()
        if view not in VIEWS:
            raise ValueError(f"view: expected one of {', '.join(VIEWS)}, got {view!r}")
        self.pv, self.view = pv, view
        self.poly = to_polydata(np.zeros((n_vertices, 3)), faces)
        pl = pv.Plotter(off_screen=True, window_size=list(window_size))
        pl.set_background("white")
        if scalars:
            self.poly["scalars"] = np.zeros(n_vertices)
            pl.add_mesh(self.poly, scalars="scalars", cmap=cmap, smooth_shading=True,
                        scalar_bar_args={"title": scalar_title, "color": "black"})
        else:
            pl.add_mesh(self.poly, color=color, smooth_shading=True, specular=0.2)
        self.markers = None
        if markers:
            self.markers = pv.PolyData(np.zeros((1, 3)))
            if marker_scalars:
                self.markers["residual (mm)"] = np.zeros(1)
                pl.add_mesh(self.markers, scalars="residual (mm)", cmap="coolwarm",
                            scalar_bar_args={"title": "residual (mm)", "color": "black"})
            else:
                pl.add_mesh(self.markers, color="#1f77b4")
        self.pl = pl
        self._extra = []  # per-frame actors (labels, segments)

    def render(self, vertices, path=None, *, markers=None, scalars=None, clim=None,
               labels=None, segments=None, marker_scalars=None):
        """Image (H, W, 3) uint8 of one frame; also written to ``path`` when given."""
        pv, pl = self.pv, self.pl
        V = np.asarray(vertices, np.float64)
        self.poly.points = V
        if scalars is not None:
            self.poly["scalars"] = np.asarray(scalars, np.float64)
            if clim is not None:
                pl.update_scalar_bar_range(list(clim))
        for actor in self._extra:
            pl.remove_actor(actor)
        self._extra = []
        size = 0.012 * float(np.ptp(V, axis=0).max())
        if self.markers is not None and markers is not None:
            m = np.asarray(markers, np.float64)
            keep = np.isfinite(m).all(axis=1)
            g = pv.PolyData(m[keep])
            if marker_scalars is not None:
                g["residual (mm)"] = np.asarray(marker_scalars, np.float64)[keep]
            self.markers.copy_from(g.glyph(geom=pv.Sphere(radius=size), scale=False,
                                           orient=False))
            if labels is not None:
                self._extra.append(pl.add_point_labels(
                    m[keep], [n for n, k in zip(labels, keep, strict=True) if k], font_size=10,
                    point_size=1, shape_opacity=0.3, always_visible=True))
        if segments is not None:
            a, b = (np.asarray(x, np.float64) for x in segments)
            n = len(a)
            lines = np.column_stack([np.full(n, 2), np.arange(n), np.arange(n) + n]).ravel()
            self._extra.append(pl.add_mesh(pv.PolyData(np.concatenate([a, b]), lines=lines),
                                           color="red", line_width=3))
        c = self.poly.center
        az, el = VIEWS[self.view]
        dist = 2.6 * float(np.ptp(V, axis=0).max())
        a_, e_ = np.deg2rad(az), np.deg2rad(el)
        pos = (c[0] + dist * np.sin(a_) * np.cos(e_), c[1] + dist * np.sin(e_),
               c[2] + dist * np.cos(a_) * np.cos(e_))
        pl.camera_position = [pos, c, (0.0, 1.0, 0.0)]
        return pl.screenshot(path, return_img=True)

    def close(self):
        self.pl.close()


def render_frame(vertices, faces, path=None, *, markers=None, scalars=None, clim=None,
                 scalar_title="error (mm)", view="front", window_size=(800, 800),
                 labels=None, color="#e8c4a8", cmap="inferno", segments=None,
                 marker_scalars=None):
    """Render one frame; returns the image (H, W, 3) uint8 and writes ``path`` when given.

    The face looks toward +Z with Y up (ICT / Maya convention); ``view`` turns the camera about Y.
    """
    r = FrameRenderer(faces, len(vertices), scalars=scalars is not None,
                      scalar_title=scalar_title, view=view, window_size=window_size,
                      color=color, cmap=cmap, markers=markers is not None,
                      marker_scalars=marker_scalars is not None)
    try:
        return r.render(vertices, path, markers=markers, scalars=scalars, clim=clim,
                        labels=labels, segments=segments, marker_scalars=marker_scalars)
    finally:
        r.close()


def parse_frames(spec: str | None, T: int) -> list[int]:
    """``A:B:STEP`` (python slice semantics, B exclusive) or ``N`` -> frame list."""
    if spec is None:
        return [0]
    try:
        if ":" in spec:
            parts = [int(p) if p else None for p in spec.split(":")]
            frames = list(range(T))[slice(*parts)]
        else:
            frames = [int(spec)]
    except ValueError:
        raise ValueError(f"--frames: expected N or A:B:STEP, got {spec!r}") from None
    bad = [f for f in frames if not 0 <= f < T]
    if bad or not frames:
        raise ValueError(f"--frames: {spec!r} selects no frame in 0..{T - 1}")
    return frames


def render_result(result, out, frames=None, view="front", markers=False, compare=None,
                  truth=None, size=(640, 720), progress=True):
    """Render frames of a result file to a PNG (a still, or a strip of several frames), or an
    MP4/GIF movie. ``compare``: a second result side by side; ``truth``: colour by error (mm).
    Reads the file only (never writes it)."""
    from .errors import JaxfaceError
    from .io.h5 import open_result
    from .units import scale_factor

    ext = os.path.splitext(out)[1].lower()
    if ext not in (".png", ".mp4", ".gif"):
        raise JaxfaceError(f"output: expected .png, .mp4 or .gif, got {ext!r}")
    files = [open_result(result)]
    renderers: dict = {}
    try:
        R = files[0]
        T = R.vertices.shape[0]
        fl = parse_frames(frames, T) if frames else ([0] if ext == ".png" else list(range(T)))
        others = []
        if compare:
            files.append(open_result(compare))
            if files[-1].vertices.shape[1:] != R.vertices.shape[1:]:
                raise JaxfaceError("compare: the two results have different meshes")
            others.append(files[-1])
        G = None
        if truth:
            files.append(open_result(truth))
            G = files[-1]
            if G.vertices.shape[1] != R.vertices.shape[1]:
                raise JaxfaceError("truth: the result and the truth have different meshes")
        faces = R.faces
        cp_idx = None
        if markers and "rig/control_points" in R.file:
            cp = R.file["rig/control_points"][()]
            cp_idx = np.argmin(np.linalg.norm(R.rest_vertices[:, None] - cp[None], axis=-1), 0)
        names = None
        if markers and "take/names" in R.file:
            names = [n.decode() if isinstance(n, bytes) else str(n)
                     for n in R.file["take/names"][()]]
        mm = scale_factor(R.units, "mm")

        def panel(res, f):
            P = res.vertices[f]
            sc, clim = None, None
            if G is not None:
                Q = G.vertices[f] * scale_factor(G.units, res.units)
                sc = np.linalg.norm(P - Q, axis=1) * mm
                clim = (0.0, max(float(np.percentile(sc, 99)), 1e-3))
            mk = P[cp_idx] if cp_idx is not None else None
            if id(res) not in renderers:
                renderers[id(res)] = FrameRenderer(faces, P.shape[0], scalars=sc is not None,
                                                   view=view, window_size=size,
                                                   markers=mk is not None)
            return renderers[id(res)].render(P, markers=mk, scalars=sc, clim=clim,
                                             labels=names if len(fl) == 1 else None)

        def image(f):
            imgs = [panel(R, f)] + [panel(o, f) for o in others]
            return np.concatenate(imgs, axis=1)

        if ext == ".png":
            import imageio.v2 as imageio

            strip = np.concatenate([image(f) for f in fl], axis=1) if len(fl) > 1 else image(
                fl[0])
            imageio.imwrite(out, strip)
            return {"frames": fl, "shape": strip.shape}
        import imageio.v2 as imageio
        from tqdm import tqdm

        fps = R.fps / (fl[1] - fl[0] if len(fl) > 1 else 1)
        kw = {"fps": fps} if ext == ".mp4" else {"duration": 1000.0 / fps, "loop": 0}
        with imageio.get_writer(out, **kw) as w:
            for f in tqdm(fl, unit="frame", desc="render", disable=not progress):
                w.append_data(image(f))
        return {"frames": fl}
    finally:
        for r in renderers.values():
            r.close()
        for f in files:
            f.close()
