"""What a picture of a result needs, read once from the file: the measured markers in mesh
space, the surface points they drive, the motion over the take (its peaks, one colour range for
the whole take) and the box a fixed camera frames. Used by ``jaxface render`` and
``jaxface report``; reads the file only, and never more than a sample of frames beside the
ones drawn (a long take's vertices are never loaded whole)."""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import JaxfaceError
from ..units import scale_factor

SAMPLE_FRAMES = 48  # frames read to fix the camera and the colour range (beside those drawn)


def parse_frames(spec: str | None, T: int) -> list[int]:
    """``A:B:STEP`` (python slice semantics, B exclusive), ``N`` or ``N,M,...`` -> frames."""
    if spec is None:
        return [0]
    try:
        if ":" in spec:
            parts = [int(p) if p.strip() else None for p in spec.split(":")]
            if len(parts) > 3:
                raise ValueError
            frames = list(range(T))[slice(*parts)]
        else:
            frames = [int(p) for p in spec.split(",")]
    except ValueError:
        raise JaxfaceError(f"--frames: expected N, N,M,... or A:B:STEP, got {spec!r}") from None
    bad = [f for f in frames if not 0 <= f < T]
    if bad or not frames:
        raise JaxfaceError(f"--frames: {spec!r} selects no frame in 0..{T - 1}")
    return frames


def local_maxima(x) -> np.ndarray:
    """Indices of the local maxima of ``x`` (n,), a flat top counted once at its middle
    (rounded down) and the first and last samples never (as ``scipy.signal.find_peaks``, whose
    import would cost a command most of a second)."""
    x = np.asarray(x, np.float64)
    if x.size < 3:
        return np.zeros(0, np.int64)
    starts = np.r_[0, np.flatnonzero(np.diff(x) != 0) + 1]  # runs of equal samples
    ends = np.r_[starts[1:], x.size] - 1
    v = x[starts]
    k = np.flatnonzero((v[1:-1] > v[:-2]) & (v[1:-1] > v[2:])) + 1
    return (starts[k] + ends[k]) // 2


def pick_peaks(signal, k: int, min_separation: int | None = None,
               min_height: float = 0.1) -> list[int]:
    """Up to ``k`` frames where ``signal`` (T,) peaks, at least ``min_separation`` frames apart
    (default T / (2k)), the highest first chosen, returned in time order. Peaks lower
    than ``min_height`` times the largest are left out (noise, not expressions), so a take
    with fewer expressions gives fewer frames; there is always at least the largest."""
    s = np.nan_to_num(np.asarray(signal, np.float64), nan=0.0)
    T = s.size
    if T == 0 or k <= 0:
        return []
    sep = max(1, int(min_separation if min_separation is not None else T // (2 * k)))
    idx = local_maxima(np.concatenate([[-np.inf], s, [-np.inf]])) - 1
    order = idx[np.argsort(-s[idx], kind="stable")]  # the highest first
    chosen: list[int] = []
    floor = min_height * float(s.max()) if s.max() > 0 else np.inf
    for i in list(order) + [int(np.argmax(s))]:
        if len(chosen) == k:
            break
        if (s[i] >= floor or not chosen) and all(abs(int(i) - c) >= sep for c in chosen):
            chosen.append(int(i))
    return sorted(chosen)


class ResultView:
    """A result file (``jaxface.io.h5.Result``) seen for pictures.

    ``framing``: ``"face"`` (the vertices within ``covered_mm`` of a control point: the
    marker-covered face) or ``"head"`` (every vertex)."""

    def __init__(self, result, *, framing: str = "face", covered_mm: float = 15.0):
        if framing not in ("face", "head"):
            raise JaxfaceError(f"framing: expected 'face' or 'head', got {framing!r}")
        self.r = r = result
        f = r.file
        self.T, self.V = int(r.vertices.shape[0]), int(r.vertices.shape[1])
        self.units, self.fps = r.units, r.fps
        self.mm = scale_factor(r.units, "mm")
        self.faces = r.faces
        self.rest = r.rest_vertices.astype(np.float64)
        params = r.attrs.get("params", {}) if "animation/vertices" in f else {}
        nf = int(params.get("neutral_frame", 0)) if isinstance(params, dict) else 0
        self.neutral_frame = nf if 0 <= nf < self.T else 0
        self.method = str(r.attrs.get("method", "")) or "result"
        self.names = ([n.decode() if isinstance(n, bytes) else str(n)
                       for n in f["take/names"][()]] if "take/names" in f else None)
        self.cp = f["rig/control_points"][()].astype(np.float64) \
            if "rig/control_points" in f else None
        self.anchors = None
        if "rig/marker_vertices" in f and "rig/marker_weights" in f:
            self.anchors = (f["rig/marker_vertices"][()], f["rig/marker_weights"][()])
        elif self.cp is not None:  # older files: the nearest rest vertex
            from scipy.spatial import cKDTree

            idx = cKDTree(self.rest).query(self.cp)[1]
            self.anchors = (idx[:, None], np.ones((idx.size, 1)))
        self.present = None
        if "take/markers" in f and f["take/markers"].shape[:2] == (self.T, len(self.names or [])):
            self.present = np.isfinite(f["take/markers"][()]).all(axis=-1)
        self.motion = f["animation/marker_motion"][()].astype(np.float64) \
            if "animation/marker_motion" in f else None
        if self.motion is not None and self.anchors is not None and \
                "solve/dense_weights" in f and "solve/deltas" in f:
            # a solve's marker motion is the residual its interpolation spread: the markers'
            # own motion is that plus the model's part at them (S B w)
            idx, w = self.anchors
            u, inv = np.unique(idx, return_inverse=True)
            B = f["solve/deltas"][:, u.tolist(), :].astype(np.float64)[:, inv.reshape(idx.shape)]
            Bm = np.einsum("mj,kmjd->kmd", w, B)
            Wd = f["solve/dense_weights"][()].astype(np.float64)
            if Wd.shape == (self.T, Bm.shape[0]) and Bm.shape[1] == self.motion.shape[1]:
                self.motion = self.motion + np.einsum("tk,kmd->tmd", Wd, Bm)
        self.head = None
        if "animation/head_rotation" in f and "animation/head_translation" in f:
            self.head = (f["animation/head_rotation"][()].astype(np.float64),
                         f["animation/head_translation"][()].astype(np.float64))
        self.mask = np.ones(self.V, bool)
        self.framed_by_markers = framing == "face" and self.anchors is not None
        if framing == "face" and self.cp is not None:
            from ..evaluate.metrics import covered_mask

            m = covered_mask(self.rest, self.cp, covered_mm, self.units)
            if m.sum() >= 3:
                self.mask = m
        self._neutral = None
        self._sample = None

    # -- markers -------------------------------------------------------------------------------
    def measured(self, t: int):
        """(M,3) measured markers of frame ``t`` in mesh space (the cross map applied: the
        control points plus the marker motion), NaN where the marker is missing; None when the
        file holds no marker motion."""
        if self.motion is None or self.cp is None or self.motion.shape[1] != len(self.cp):
            return None
        X = self.cp + self.motion[t]
        if self.head is not None:
            X = X @ self.head[0][t].T + self.head[1][t]
        if self.present is not None and self.present.shape[1] == len(X):
            X = np.where(self.present[t][:, None], X, np.nan)
        return X

    def driven(self, P):
        """(M,3) the surface point each marker drives in the frame's vertices ``P``."""
        if self.anchors is None:
            return None
        idx, w = self.anchors
        return np.einsum("mk,mkd->md", w, np.asarray(P, np.float64)[idx])

    def motion_signal(self) -> np.ndarray:
        """(T,) mean distance (mm) of the markers from the neutral frame, head motion removed:
        what the peaks are picked on (cheap: markers only, never the vertices)."""
        if self.motion is not None:
            D = self.motion - self.motion[self.neutral_frame]
        elif self.present is not None:
            A = self.r.file["take/markers"][()].astype(np.float64)
            D = A - A[self.neutral_frame]
        else:  # no markers in the file: a sample of vertices
            step = max(1, self.V // 500)
            from ..io.h5 import finite_frames

            Y = finite_frames(self.r.vertices[:, ::step].astype(np.float64), 0,
                              f"{self.r.path}: /animation/vertices")
            return np.linalg.norm(Y - Y[self.neutral_frame], axis=-1).mean(1) * self.mm
        d = np.linalg.norm(D, axis=-1)
        if self.present is not None and self.present.shape == d.shape:
            d = np.where(self.present, d, np.nan)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a frame with no marker: 0
            s = np.nanmean(d, axis=1) * self.mm
        return np.nan_to_num(s, nan=0.0)

    def peaks(self, k: int = 5) -> list[int]:
        return pick_peaks(self.motion_signal(), k)

    # -- vertices ------------------------------------------------------------------------------
    def frame(self, t: int) -> np.ndarray:
        from ..io.h5 import finite_frames

        return finite_frames(self.r.vertices[t].astype(np.float64)[None], t,
                             f"{self.r.path}: /animation/vertices")[0]

    def _unhead(self, t: int, P):
        if self.head is None:
            return P
        R, tr = self.head
        return (P - tr[t]) @ R[t]

    def displacement(self, t: int, P=None) -> np.ndarray:
        """(V,) mm of each vertex from the neutral frame (head motion removed when it was
        re-applied to the mesh)."""
        if self._neutral is None:
            self._neutral = self._unhead(self.neutral_frame, self.frame(self.neutral_frame))
        P = self.frame(t) if P is None else np.asarray(P, np.float64)
        return np.linalg.norm(self._unhead(t, P) - self._neutral, axis=1) * self.mm

    def sample(self, frames=()) -> list[int]:
        """The frames read to fix the camera and colour ranges: an even sample, the peaks and
        ``frames`` (those drawn, when they are few: a movie of the whole take is covered by
        the sample and its peaks, not read twice more)."""
        if self._sample is None:
            even = np.linspace(0, self.T - 1, min(self.T, SAMPLE_FRAMES)).round().astype(int)
            self._sample = set(even.tolist()) | set(self.peaks(5))
        drawn = {int(f) for f in frames} if len(frames) <= SAMPLE_FRAMES else set()
        return sorted(self._sample | drawn)

    def bounds(self, frames=()):
        """The box a fixed camera frames, one for the whole take, over the sampled frames:
        ``face``: the surface points the markers drive and the measured markers, padded by
        6 % of the box on each side (the marker-covered face); ``head``: every vertex."""
        lo = np.full(3, np.inf)
        hi = -lo
        for t in self.sample(frames):
            P = self.frame(t)
            pts = [P]
            if self.framed_by_markers:
                pts = [self.driven(P)]
                X = self.measured(t)
                if X is not None:
                    pts.append(X[np.isfinite(X).all(axis=1)])
            Q = np.concatenate(pts)
            lo, hi = np.minimum(lo, Q.min(0)), np.maximum(hi, Q.max(0))
        if self.framed_by_markers:
            pad = 0.06 * (hi - lo).max()
            lo, hi = lo - pad, hi + pad
        return lo, hi

    def ranges(self, frames=(), fn=None) -> tuple[float, float]:
        """(0, top): one colour range for the whole take, the largest value of ``fn(t)``
        (default: the displacement) on the framed vertices over the frames drawn (when they are
        few) and the sample of the take (its motion peaks among them). A movie's frames beyond
        the sample can go higher: the renderer marks those colours (``ABOVE_COLOR``)."""
        fn = fn or self.displacement
        top = max(float(np.max(fn(t)[self.mask])) for t in self.sample(frames))
        return 0.0, max(top, 1e-3)

    def caption(self, t: int) -> str:
        return f"frame {t}   {t / self.fps:.2f} s" if self.fps > 0 else f"frame {t}"


def check_same_mesh(a: ResultView, b: ResultView, what: str) -> None:
    if (a.V, a.faces.shape) != (b.V, b.faces.shape):
        raise JaxfaceError(f"{what}: expected the result's mesh ({a.V} vertices), got "
                           f"{b.V} vertices")
    if b.T < a.T:
        raise JaxfaceError(f"{what}: expected at least the result's {a.T} frames, got {b.T}")
