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
            return render_frame(P, faces, markers=mk, scalars=sc, clim=clim, view=view,
                                window_size=size, labels=names if len(fl) == 1 else None)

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
        for f in files:
            f.close()
