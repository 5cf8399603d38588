"""``jaxface render``: PNG stills and strips, MP4/GIF movies of a result file.

Every picture of a take shares one camera (fixed from the framed vertices' extent over the
take) and one colour range (the largest displacement or error over the take), so frames can be
compared panel to panel. A strip without ``frames`` shows the take's motion peaks."""

from __future__ import annotations

import os

import numpy as np

from ..errors import JaxfaceError
from ..registry import RENDER_FORMATS as FORMATS

COLORS = ("displacement", "skin")


def _panel_title(view, path) -> str:
    return f"{view.method}: {os.path.basename(os.fspath(path))}"


def render_result(result, out, frames=None, view="front", markers=False, compare=None,
                  truth=None, size=(640, 720), progress=True, *, color="displacement",
                  framing="face", peaks=5, labels=None, max_mm=None):
    """Render frames of a result file to a PNG (a still, or a strip of several frames) or an
    MP4/GIF movie; returns ``{"frames": [...], "shape": (H, W, 3)}``.

    ``frames``: ``N``, ``N,M,...`` or ``A:B:STEP``; default: the ``peaks`` largest motion peaks
    for a PNG, every frame for a movie. ``color``: ``displacement`` (mm from the neutral frame,
    one range for the take) or ``skin``; with ``truth`` the mesh is coloured by the error (mm)
    instead. ``markers``: draw the measured markers (blue, in mesh space), the surface points
    they drive (orange) and the segment between them (red). ``compare``: a second result side
    by side, and a third panel with the distance between the two (mm). ``framing``: ``face``
    (the marker-covered face) or ``head``. ``max_mm``: the top of the colour range (default:
    the take's largest), to see small motion beside a large one. Reads the files only."""
    from ..io import atomic_output
    from ..io.h5 import open_result
    from ..units import scale_factor
    from .takeview import ResultView, check_same_mesh, parse_frames

    ext = os.path.splitext(os.fspath(out))[1].lower()
    if ext not in FORMATS:
        raise JaxfaceError(f"output: expected .png, .mp4 or .gif, got {ext!r}")
    if color not in COLORS:
        raise JaxfaceError(f"color: expected one of {', '.join(COLORS)}, got {color!r}")
    folder = os.path.dirname(os.path.abspath(os.fspath(out)))
    if not os.path.isdir(folder):
        raise JaxfaceError(f"output: folder does not exist: {folder}")
    if not isinstance(peaks, int | np.integer) or peaks < 1:
        raise JaxfaceError(f"peaks: expected an int >= 1, got {peaks!r}")
    files, renderers = [], {}
    try:
        files.append(open_result(result))
        A = ResultView(files[0], framing=framing)
        fl = (parse_frames(frames, A.T) if frames else
              (A.peaks(peaks) if ext == ".png" else list(range(A.T))))
        B = G = None
        if compare:
            files.append(open_result(compare))
            B = ResultView(files[-1], framing=framing)
            check_same_mesh(A, B, "compare")
        if truth:
            files.append(open_result(truth))
            G = ResultView(files[-1], framing=framing)
            check_same_mesh(A, G, "truth")
            g_scale = scale_factor(G.units, A.units)
        cache: dict = {}

        def verts(v, t):
            key = (id(v), t)
            if key not in cache:
                if len(cache) > 8:
                    cache.clear()
                cache[key] = v.frame(t)
            return cache[key]

        def colour_fn(v):
            if G is not None:
                return lambda t: np.linalg.norm(verts(v, t) - verts(G, t) * g_scale,
                                                axis=1) * A.mm, "error (mm)"
            if color == "displacement":
                return lambda t: v.displacement(t, verts(v, t)), "displacement (mm)"
            return None, None

        panels = [(A, colour_fn(A), _panel_title(A, result) if B is not None else None)]
        if B is not None:
            panels.append((B, colour_fn(B), _panel_title(B, compare)))
            diff = (lambda t: np.linalg.norm(verts(A, t) - verts(B, t), axis=1) * A.mm,
                    "difference (mm)")
            panels.append((A, diff, "distance between the two"))
        lo, hi = A.bounds(fl)
        if B is not None:
            lo2, hi2 = B.bounds(fl)
            lo, hi = np.minimum(lo, lo2), np.maximum(hi, hi2)
        clims = []
        for v, (fn, _), _ in panels:
            clims.append(None if fn is None else v.ranges(fl, fn))
        if B is not None and clims[0] is not None:  # the two results on one scale
            top = max(clims[0][1], clims[1][1])
            clims[0] = clims[1] = (0.0, top)
        if max_mm is not None:
            if not max_mm > 0:
                raise JaxfaceError(f"max_mm: expected a number > 0, got {max_mm!r}")
            clims = [None if c is None else (0.0, float(max_mm)) for c in clims]

        def panel(i, t):
            from .scene import FrameRenderer

            v, (fn, title), head = panels[i]
            P = verts(v, t)
            show = markers and i < 2 and v.cp is not None
            if i not in renderers:
                renderers[i] = FrameRenderer(
                    v.faces, v.V, scalars=fn is not None, scalar_title=title or "",
                    cmap="PuRd" if i == 2 else "YlOrRd",
                    clim=clims[i], view=view, window_size=size, markers=show, points=show,
                    bounds=(lo, hi), title=head)
            mk = v.measured(t) if show else None
            return renderers[i].render(
                P, scalars=None if fn is None else fn(t), clim=clims[i], markers=mk,
                points=v.driven(P) if show else None, caption=v.caption(t),
                labels=(v.names if (labels or (labels is None and len(fl) == 1)) and
                        mk is not None else None))

        def image(t):
            return np.concatenate([panel(i, t) for i in range(len(panels))], axis=1)

        import imageio.v2 as imageio

        if ext == ".png":
            strip = np.concatenate([image(t) for t in fl], axis=1)
            with atomic_output(out) as tmp:
                imageio.imwrite(tmp, strip, format="png")
            return {"frames": fl, "shape": strip.shape}
        from ..utils.progress import progress_bar

        step = fl[1] - fl[0] if len(fl) > 1 and fl[1] > fl[0] else 1
        fps = A.fps / step
        kw = {"fps": fps, "format": "FFMPEG", "macro_block_size": 8} if ext == ".mp4" else {
            "duration": 1000.0 / fps, "loop": 0, "format": "GIF"}
        shape = None
        with atomic_output(out) as tmp:
            with imageio.get_writer(tmp, **kw) as w:
                bar = progress_bar(progress, len(fl), "render")
                for t in fl:
                    img = image(t)
                    shape = img.shape
                    w.append_data(img)
                    if bar is not None:
                        bar.update(1)
                if bar is not None:
                    bar.close()
            check_movie(tmp, ext, out)  # ffmpeg can fail on close (a full disk) and exit 0
        return {"frames": fl, "shape": shape}
    finally:
        for r in renderers.values():
            r.close()
        for f in files:
            f.close()


def check_movie(path, ext: str, name=None) -> None:
    """Refuse a movie that was not finished: an MP4 whose top-level boxes do not span the file
    or lack ``moov`` (written last by ffmpeg), a GIF without its trailer byte."""
    name = name or path
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        if ext == ".gif":
            fh.seek(max(0, size - 1))
            ok = size > 13 and fh.read(1) == b"\x3b"
        else:
            boxes, at = set(), 0
            while at + 8 <= size:
                fh.seek(at)
                n, kind = int.from_bytes(fh.read(4), "big"), fh.read(4)
                if n == 1:
                    n = int.from_bytes(fh.read(8), "big")
                elif n == 0:
                    n = size - at
                if n < 8:
                    break
                boxes.add(kind)
                at += n
            ok = at == size and b"moov" in boxes and b"mdat" in boxes
    if not ok:
        raise JaxfaceError(f"output: the movie {name} could not be finished (disk full?); "
                           "nothing was written")


def heatmap(result_path, truth_path, frame: int, png: str, covered_mm: float = 15.0):
    """PNG of the per-vertex error (mm) at ``frame`` with a colour bar up to the frame's
    largest error (``covered_mm`` is kept for callers; the whole mesh sets the range)."""
    from ..io.h5 import open_result
    from ..units import scale_factor
    from .scene import render_frame

    with open_result(result_path) as R, open_result(truth_path) as G:
        P = R.vertices[frame].astype(np.float64)
        Q = G.vertices[frame].astype(np.float64) * scale_factor(G.units, R.units)
        e = np.linalg.norm(P - Q, axis=-1) * scale_factor(R.units, "mm")
        top = max(float(e.max()), 1e-3)  # the frame's largest error tops the bar
        render_frame(P, R.faces, png, scalars=e, clim=(0.0, top),
                     scalar_title=f"error (mm), frame {frame}")
    return png
