"""Blendshape solves: a take's markers to per-frame weights of a blendshape model
(``jaxface solve``), and the dense frames of the solve.

For a model of K shapes with deltas ``B`` (K, V, 3) on the mesh and the rig's anchors ``S``,
each marker's motion is linear in the weights: ``S B w`` (M, 3). The weights of a take
minimise, in millimetres,

    sum_t sum over present markers m of |S_m B w_t - d_tm|^2          (the data; gaps masked)
      + smooth * (fps / 60)^2 * sum_t sum_k (w_tk - w_(t-1)k)^2       (temporal smoothness)
      + sparsity * sum_tk |w_tk|  +  ridge * sum_tk c_k w_tk^2          (sparsity, a tiny ridge)

subject to ``lo_k <= w_tk <= hi_k`` (default [0, 1]; per-shape ranges from the model, the
rig's ``shape_ranges`` or the caller), with ``c_k`` shape k's mean data curvature (plus 1e-3 of
the mean over shapes, so that a shape no marker sees stays at 0). ``d_t`` is the control-point
motion ``g(A_t) - g(A_0)`` of the markers through the cross map, as in a reconstruction, so
the neutral frame solves to w = 0.

The whole take is one jitted call (:func:`solve_weights`): proximal ADMM with a per-shape
penalty, over-relaxed, until converged, splits the objective into the per-frame data terms
with the temporal term taken at the previous iterate (batched over frames: one factor shared
by the frames that see every marker, a low-rank correction or a factor of their own for the
frames with a gap) and the bounds with the L1 term (a clip). The final residual is returned,
and a solve that has not converged warns.

The dense result is ``neutral + B w_t`` (``residual=None``) or, by default, the hybrid: the
reconstruction ``W d_t`` of a method (``surface``) plus the model's correction to it,
``(B - W S B) w_t``, scaled by a per-frame gate ``c_t = g^2 / (g^2 + rms_t^2)`` where ``rms_t``
is how far (RMS, mm) the weights miss the present markers and ``g`` is ``gate_mm``:

    P_t = base + W (d_t - S B c_t w_t) + B c_t w_t

The markers are met as the reconstruction meets them; where the model explains the markers the
prior shapes the surface between them, and where it cannot (an expression the model lacks) the
frame leans on the interpolation instead of on a wrong shape. A missing marker's residual is
filled from the present markers' residuals (the model's prediction is the better guess there).
"""

from __future__ import annotations

import math
import os
import time
import warnings
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from ..capture.take import Take
from ..errors import JaxfaceError
from ..face.rig import Rig
from .admm import (
    ITERATIONS,
    RIDGE,
    SMOOTH,
    SPARSITY,
    TOL,
    TOLERANCE,
    gap_layout,
    marker_rms,
    pad_frames,
    solve_weights,
)
from .blendshapes import BlendshapeModel

#: the dense result's trust in the model (mm): the model's correction to the interpolation
#: is scaled by GATE^2 / (GATE^2 + rms^2) for a frame whose weights miss the markers by rms
GATE_MM = 0.5


@dataclass(frozen=True, eq=False)
class Solution:
    """Weights of a solved take. ``weights`` (T, K) float32; ``marker_rms`` (T,) the RMS
    distance (mm) between the present markers and where the weights put them;
    ``confidence`` (T,) the gate of the dense result (1: the model's correction in full, 0:
    the interpolation alone); ``residual``: the solver's final primal residual (largest
    |x - z|, weight units)."""

    weights: np.ndarray
    names: tuple[str, ...]
    ranges: np.ndarray  # (K, 2)
    marker_rms: np.ndarray
    confidence: np.ndarray  # (T,) the gate: the share of the model's correction in the dense
    residual: float
    iterations: int
    seconds: float
    fps: float
    params: dict = field(default_factory=dict)


def marker_basis(model: BlendshapeModel, rig: Rig) -> np.ndarray:
    """(M, 3, K) float64: each marker's anchor motion per unit weight of each shape (the rig's
    anchors on the model's mesh, model units)."""
    r = rig.resolve(model.mesh.faces)
    r.check_mesh(model.mesh.n_vertices)
    idx, w = r.marker_vertices, r.marker_weights
    return np.einsum("mj,kmjd->mdk", w, model.deltas[:, idx].astype(np.float64))


def shape_ranges(model: BlendshapeModel, rig: Rig | None = None, ranges=None) -> np.ndarray:
    """(K, 2) bounds: [0, 1], then the model's ``ranges``, the rig's ``shape_ranges`` and
    ``ranges`` ({name: (lo, hi)}), each overriding the one before."""
    out = np.tile(np.array([0.0, 1.0]), (len(model.names), 1))
    if model.ranges is not None:
        out[:] = model.ranges
    for where, spec in (("rig: shape_ranges", (rig.extra or {}).get("shape_ranges")
                         if rig is not None else None), ("ranges", ranges)):
        if spec is None:
            continue
        if not isinstance(spec, dict):
            raise JaxfaceError(f"{where}: expected {{shape name: [lo, hi]}}, got "
                               f"{type(spec).__name__}")
        for name, lohi in spec.items():
            if name not in model.names:
                raise JaxfaceError(f"{where}: the model has no shape named {name!r} (it has "
                                   f"{', '.join(model.names[:6])}, ...)")
            try:
                lo, hi = (float(v) for v in lohi)
            except (TypeError, ValueError):
                raise JaxfaceError(f"{where}: {name!r} expected [lo, hi], got {lohi!r}"
                                   ) from None
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
                raise JaxfaceError(f"{where}: {name!r} expected finite lo <= hi, got "
                                   f"[{lo}, {hi}]")
            out[model.names.index(name)] = (lo, hi)
    return out


def parse_ranges(items) -> dict:
    """``["jawOpen=0:1.2", ...]`` (the CLI's ``--range``) -> {name: (lo, hi)}."""
    out = {}
    for it in items or ():
        name, sep, val = str(it).partition("=")
        lo, sep2, hi = val.partition(":")
        try:
            if not sep or not sep2 or not name:
                raise ValueError
            out[name] = (float(lo), float(hi))
        except ValueError:
            raise JaxfaceError(f"--range: expected NAME=LO:HI such as jawOpen=0:1.2, got "
                               f"{it!r}") from None
    return out


# ----------------------------------------------------------------------------- the solver


class Solver:
    """A blendshape model solved from takes of one rig (the :class:`jaxface.Reconstructor` of
    weights).

    Parameters
    ----------
    model : a :class:`jaxface.solve.blendshapes.BlendshapeModel` (``load_blendshapes``: ICT npz,
        glTF/GLB morph targets, ``"demo"``); its mesh is the mesh the rig anchors on.
    rig : the marker rig (on the model's mesh; rig units = model units).
    residual : the reconstruction method whose interpolation of the markers' residual is added
        to ``neutral + B w`` (``"surface"``, default; ``"rbf"``, ...), or None for the model
        alone.
    ranges : {name: (lo, hi)} weight bounds (over the model's and the rig's ``shape_ranges``).
    smooth, sparsity, ridge : the solve (module docstring); ``smooth`` in mm^2 per (unit
        weight per frame at 60 fps)^2, ``sparsity`` in mm^2 per unit weight.
    iterations, tol : the solver runs until its residual is at most ``tol`` (weight units), at
        most ``iterations`` times.
    neutral_frame, far_field_mm, cache_dir, **options : the residual's reconstruction (and the
        cross map), as for :class:`jaxface.Reconstructor`.
    block_bytes : memory budget of one block of dense frames.
    residual_smooth_hz : low-pass the residual in time at this cutoff (Hz) before it is
        spread (:mod:`jaxface.solve.residual`); None (default): as measured.
    window_frames : a take longer than this is solved in overlapping windows of this many
        frames (:mod:`jaxface.solve.windows`; default ``WINDOW``, 4,096; 0: the whole take
        at once), and :meth:`solve_to_h5` writes the first windows' frames while the later
        ones are solved.
    """

    def __init__(self, model: BlendshapeModel, rig: Rig, *, residual: str | None = "surface",
                 ranges: dict | None = None, gate_mm: float | None = GATE_MM,
                 smooth: float = SMOOTH,
                 sparsity: float = SPARSITY, ridge: float = RIDGE, iterations: int = ITERATIONS,
                 tol: float = TOL,
                 neutral_frame: int = 0, far_field_mm="auto", cache_dir=None,
                 block_bytes: int = 8 << 20, residual_smooth_hz: float | None = None,
                 window_frames: int | None = None, **options):
        from ..deform.reconstructor import Reconstructor
        from ..units import normalize_unit

        if not isinstance(model, BlendshapeModel):
            raise JaxfaceError(f"model: expected a BlendshapeModel (jaxface.solve.blendshapes."
                               f"load_blendshapes), got {type(model).__name__}")
        if not isinstance(rig, Rig):
            raise JaxfaceError(f"rig: expected a jaxface.Rig, got {type(rig).__name__}")
        if normalize_unit(rig.units) != normalize_unit(model.units):
            raise JaxfaceError(f"rig: units {rig.units!r} differ from the model's "
                               f"{model.units!r}; the rig anchors on the model's mesh")
        for name, v, lo_ok in (("smooth", smooth, 0), ("sparsity", sparsity, 0),
                               ("ridge", ridge, 0)):
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= lo_ok):
                raise JaxfaceError(f"{name}: expected a number >= 0, got {v!r}")
        if gate_mm is not None and not (isinstance(gate_mm, int | float) and gate_mm > 0):
            raise JaxfaceError(f"gate_mm: expected a distance > 0 in mm or None, got "
                               f"{gate_mm!r}")
        if not isinstance(iterations, int) or iterations < 1:
            raise JaxfaceError(f"iterations: expected an int >= 1, got {iterations!r}")
        if block_bytes <= 0:
            raise JaxfaceError(f"block_bytes: expected a positive byte count, got {block_bytes}")
        from .windows import OVERLAP, WINDOW

        if window_frames is None:
            window_frames = WINDOW
        if not isinstance(window_frames, int) or not (window_frames == 0
                                                      or window_frames >= 4 * OVERLAP):
            raise JaxfaceError(f"window_frames: expected 0 (the whole take) or an int >= "
                               f"{4 * OVERLAP}, got {window_frames!r}")
        self.window_frames = int(window_frames)
        from .residual import check_hz

        self.model = model
        self.residual = residual
        self.residual_smooth_hz = check_hz(residual_smooth_hz)
        method = residual if residual is not None else "rbf"
        # the cross map and, with a residual, its interpolation operator
        self.rec = Reconstructor(model.mesh, rig, method=method, neutral_frame=neutral_frame,
                                 far_field_mm=far_field_mm if residual is not None else None,
                                 cache_dir=cache_dir, native=options.pop("native", None),
                                 **options)
        self.rig = self.rec.rig
        self.names = model.names
        self.ranges = shape_ranges(model, self.rig, ranges)
        self.smooth, self.sparsity, self.ridge = float(smooth), float(sparsity), float(ridge)
        self.gate_mm = None if gate_mm is None or math.isinf(gate_mm) else float(gate_mm)
        self.iterations = int(iterations)
        if not (isinstance(tol, int | float) and tol > 0):
            raise JaxfaceError(f"tol: expected a number > 0, got {tol!r}")
        self.tol = float(tol)
        from ..units import scale_factor

        self.mm = scale_factor(model.units, "mm")
        self.Bm = marker_basis(model, self.rig)  # (M, 3, K) model units
        K = len(model.names)
        self._Bm_mm = jnp.asarray(self.Bm * self.mm, jnp.float32)
        from ..deform.engines.blend import BlendEngine

        self._engine = BlendEngine(self.rec.dev, model.deltas, self.Bm,
                                   residual=residual is not None, block_bytes=block_bytes)
        self.block_frames = self._engine.block_frames
        self._lo = jnp.asarray(self.ranges[:, 0], jnp.float32)
        self._hi = jnp.asarray(self.ranges[:, 1], jnp.float32)
        self.params = {"model": model.source, "residual": residual, "gate_mm": self.gate_mm,
                       "smooth": self.smooth,
                       "sparsity": self.sparsity, "ridge": self.ridge,
                       "iterations": self.iterations, "tol": self.tol, "shapes": K,
                       "residual_smooth_hz": self.residual_smooth_hz,
                       "reconstruction": dict(self.rec.params) if residual else None}

    @property
    def neutral_frame(self) -> int:
        return self.rec.neutral_frame

    def __repr__(self) -> str:
        return (f"Solver(K={len(self.names)}, M={self.rig.n_markers}, "
                f"V={self.model.mesh.n_vertices}, residual={self.residual!r})")

    # -------------------------------------------------------------------------- weights
    def prepare(self, take: Take):
        return self.rec.prepare(take)

    def _motion(self, pt):
        """The take's control-point motion g(A_t) - g(A_0) (T, M, 3), mesh units, on the
        device; missing markers hold 0 (they are masked, never filled, in the solve)."""
        from ..deform.engines.jit import take_motion

        dev = self.rec.dev
        T = pt.n_frames
        Tp = pad_frames(T)  # compiled shapes: one per 256 frames
        A = np.concatenate([pt.markers, np.repeat(pt.neutral[None], Tp - T, 0)]).astype(
            np.float32)
        pres = np.concatenate([pt.present, np.ones((Tp - T, pt.present.shape[1]), bool)])
        D = take_motion(pt.cm, dev.fill, jnp.asarray(A), jnp.asarray(pres), np.int32(T),
                        kernel=dev.cross_kernel, cross=dev.cross_map, masked=False,
                        native=bool(self.rec.native))
        return D[:T]

    def solve(self, take: Take | object) -> Solution:
        """Weights of every frame of a take (one jitted call)."""
        from ..deform.prepare import PreparedTake

        pt = take if isinstance(take, PreparedTake) else self.prepare(take)
        return self._solve(pt, self._motion(pt))

    def _solve_window(self, pt, D, x0: int, x1: int):
        """Weights (n, K), marker RMS (n,) mm, residual and iterations of frames [x0, x1) of
        ``D`` (the take's motion, mesh units) solved alone (one jitted call)."""
        n = x1 - x0
        Tp = pad_frames(n)
        Dw = D[x0:x1] * self.mm
        pres = pt.present[x0:x1]
        present = jnp.asarray(pres)
        if Tp > n:
            Dw = jnp.concatenate([Dw, jnp.zeros((Tp - n,) + Dw.shape[1:], Dw.dtype)])
            present = jnp.concatenate([present, jnp.zeros((Tp - n, present.shape[1]), bool)])
        valid = jnp.arange(Tp) < n
        gap_rows, low_rows, low_missing = gap_layout(pres, Tp, len(self.names))
        smooth, auto = self.smooth * (pt.fps / 60.0) ** 2, None if self.rec.native else False
        w, res, n_it = solve_weights(self._Bm_mm, Dw, present, valid, self._lo, self._hi,
                                     jnp.float32(smooth), jnp.float32(self.sparsity),
                                     jnp.float32(self.ridge), jnp.asarray(gap_rows),
                                     jnp.float32(self.tol), jnp.asarray(low_rows),
                                     jnp.asarray(low_missing), iterations=self.iterations,
                                     smooth_on=smooth > 0, native=auto)
        rms = np.asarray(marker_rms(self._Bm_mm, Dw, present, w))[:n]
        return np.asarray(w)[:n], rms, float(res), int(n_it)

    def _cores(self, pt, D):
        """Each window's core in frame order: (c0, c1, weights, marker RMS, residual,
        iterations) of frames [c0, c1) (:mod:`jaxface.solve.windows`)."""
        from .windows import window_for, windows

        window = window_for(pt.present, len(self.names), self.window_frames)
        for c0, c1, x0, x1 in windows(pt.n_frames, window):
            w, rms, res, n_it = self._solve_window(pt, D, x0, x1)
            yield c0, c1, w[c0 - x0 : c1 - x0], rms[c0 - x0 : c1 - x0], res, n_it

    def _solve(self, pt, D) -> Solution:  # the take's weights, window by window
        t0 = time.perf_counter()
        T = pt.n_frames
        w = np.zeros((T, len(self.names)), np.float32)
        rms = np.zeros(T, np.float32)
        res, n_it = 0.0, 0
        for c0, c1, wi, ri, res_i, n_i in self._cores(pt, D):
            w[c0:c1], rms[c0:c1] = wi, ri
            res, n_it = max(res, res_i), max(n_it, n_i)
        judged = None
        if self.residual is not None and self.residual_smooth_hz is not None:
            from .residual import smoothed_rms

            judged = smoothed_rms(np.asarray(D * self.mm), pt.present, self.Bm * self.mm, w,
                                  pt.fps, self.residual_smooth_hz)
        return self._finish(pt, w, rms, res, n_it, t0, judged)

    def _confidence(self, rms) -> np.ndarray:
        """The gate of the dense frames for their marker RMS (mm)."""
        rms = np.asarray(rms, np.float64)
        if self.gate_mm is None or self.residual is None:
            return np.ones(rms.shape, np.float32)
        return (self.gate_mm ** 2 / (self.gate_mm ** 2 + rms ** 2)).astype(np.float32)

    def _finish(self, pt, w, rms, res, n_it, t0, judged=None, t1=None) -> Solution:
        if not np.isfinite(w).all():
            raise JaxfaceError("solve: the weights are not finite (a degenerate model or take)")
        if res > TOLERANCE:
            warnings.warn(f"solve: not converged after {int(n_it)} iterations (residual "
                          f"{res:.2g} > {TOLERANCE:g}); raise iterations", stacklevel=4)
        conf = self._confidence(rms if judged is None else judged)
        return Solution(w, self.names, self.ranges.copy(), rms, conf, float(res),
                        int(n_it), (time.perf_counter() if t1 is None else t1) - t0, pt.fps,
                        dict(self.params))

    # ---------------------------------------------------------------------- dense frames
    def reconstruct(self, take: Take, solution: Solution | None = None, head=None,
                    progress=None) -> np.ndarray:
        """Dense vertices (T, V, 3) float32 of a take's solve (solved here unless given)."""
        pt = self.rec._with_head(self.prepare(take), head)
        D = self._motion(pt)
        sol = solution if solution is not None else self._solve(pt, D)
        self._check_solution(sol, pt.n_frames)
        out = np.empty((pt.n_frames, self.model.mesh.n_vertices, 3), np.float32)
        dense = self._dense_weights(sol)
        self._engine.into(pt, self._spread(pt, D, dense), dense, out, progress)
        return out

    def _spread(self, pt, D, dense):
        """The marker motion the dense frames use: ``D``, or with ``residual_smooth_hz`` its
        residual against the weights low-passed."""
        if self.residual is None or self.residual_smooth_hz is None:
            return D
        from .residual import smooth_motion

        return smooth_motion(D, pt.present, self.Bm, dense, pt.fps, self.residual_smooth_hz)

    @staticmethod
    def _dense_weights(sol: Solution) -> np.ndarray:
        """The weights the dense frames use: the solved ones times the frame's confidence."""
        return (sol.weights * sol.confidence[:, None]).astype(np.float32)

    def _check_solution(self, sol, T):
        if not isinstance(sol, Solution) or sol.weights.shape != (T, len(self.names)):
            got = getattr(getattr(sol, "weights", None), "shape", type(sol).__name__)
            raise JaxfaceError(f"solution: expected a Solution of ({T}, {len(self.names)}) "
                               f"weights, got {got}")

    def solve_to_h5(self, take: Take, path: str | os.PathLike, progress=None, head=None,
                    raw: Take | None = None, extra_attrs: dict | None = None) -> Solution:
        """Solve a take and stream its dense frames into a jaxface HDF5 file with the weights
        under /solve (docs/hdf5-layout.md); returns the :class:`Solution`. A take longer than
        a window has its first windows' frames written while the later ones are solved
        (:mod:`jaxface.solve.tofile`)."""
        from .tofile import solve_to_h5

        return solve_to_h5(self, take, path, progress=progress, head=head, raw=raw,
                           extra_attrs=extra_attrs)
