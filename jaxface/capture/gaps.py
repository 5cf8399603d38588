"""Gaps and noise in marker takes: gap filling, zero-phase low-pass, spike removal.

Every function returns a new :class:`~jaxface.capture.take.Take` and a small report dict; none
silently invents data beyond what it says.
"""

from __future__ import annotations

import numpy as np

from ..errors import JaxfaceError
from .rigid import kabsch
from .take import Take, runs

#: the fills of ``fill_gaps``
FILLS = ("linear", "cubic", "rigid", "model", "auto")
#: ``auto``: gaps up to this long (s) get the cubic spline, longer ones the marker-space model
#: (the crossing of the two on the real takes, benchmarks/gaps.py)
AUTO_SWITCH_S = 0.25


def fill_gaps(take: Take, method: str = "linear", max_gap_s: float | None = None,
              neighbours: int = 6, model=None, switch_s: float = AUTO_SWITCH_S
              ) -> tuple[Take, dict]:
    """Fill gaps up to ``max_gap_s`` seconds (None: any length).

    ``linear`` / ``cubic`` interpolate each marker over time; ``rigid`` moves the marker's
    neutral position with the rigid motion of its nearest present neighbours in that frame;
    ``model`` fills from the marker-space model of the actor (:mod:`jaxface.capture.model`:
    ``model``, or one learned from this take, of the markers it sees in at least 10 frames);
    ``auto`` uses the cubic spline for gaps up to
    ``switch_s`` seconds and the model beyond. The take should be stabilised (the fills work
    in its frame). Gaps at the start or end of a take are left to the model alone (nothing to
    interpolate from). The report holds ``filled`` (T, M) and, where a model filled,
    ``expected_error`` (T, M, take units; NaN elsewhere).
    """
    if method not in FILLS:
        raise JaxfaceError(f"fill: expected 'linear', 'cubic', 'rigid', 'model' or 'auto', got "
                           f"{method!r}")
    if method in ("model", "auto"):
        return _model_fills(take, method, max_gap_s, model, switch_s)
    A = take.markers.astype(np.float64).copy()
    T, M, _ = A.shape
    miss = np.isnan(A).any(axis=2)
    max_len = np.inf if max_gap_s is None else max_gap_s * take.fps
    filled = np.zeros_like(miss)
    if method == "rigid":
        ref_t = int(np.argmax((~miss).sum(1)))  # the most complete frame as reference
        ref = A[ref_t]
        if np.isnan(ref).any():
            present0 = ~miss[ref_t]
        else:
            present0 = np.ones(M, bool)
        dist = np.linalg.norm(ref[:, None] - ref[None], axis=-1)
    for m in range(M):
        for s, e in runs(miss[:, m]):
            if s == 0 or e == T or (e - s) > max_len:
                continue
            if method == "rigid":
                if not present0[m]:
                    continue
                for t in range(s, e):
                    ok = np.nonzero(~miss[t] & present0)[0]
                    ok = ok[ok != m]
                    if ok.size < 3:
                        continue
                    near = ok[np.argsort(dist[m, ok])[:neighbours]]
                    R, tr = kabsch(ref[near], A[t, near])
                    A[t, m] = R @ ref[m] + tr
                    filled[t, m] = True
                continue
            good = np.nonzero(~miss[:, m])[0]
            tt = np.arange(s, e)
            if method == "linear":
                for k in range(3):
                    A[s:e, m, k] = np.interp(tt, good, A[good, m, k])
            else:
                lo = good[good < s][-4:]
                hi = good[good >= e][:4]
                knots = np.concatenate([lo, hi])
                if knots.size < 4:
                    for k in range(3):
                        A[s:e, m, k] = np.interp(tt, good, A[good, m, k])
                else:
                    A[s:e, m] = _cubic(knots, A[knots, m])(tt)
            filled[s:e, m] = True
    out = Take(A.astype(np.float32), take.names, take.fps, take.units, dict(take.meta))
    return out, {"filled_samples": int(filled.sum()), "left_missing": int(out.missing.sum()),
                 "method": method, "max_gap_s": max_gap_s, "filled": filled,
                 "expected_error": np.full(filled.shape, np.nan)}


def _model_fills(take, method, max_gap_s, model, switch_s):
    from .model import model_fill, own_model

    if not take.missing.any():
        return take, {"filled_samples": 0, "left_missing": 0, "method": method,
                      "max_gap_s": max_gap_s, "filled": np.zeros(take.missing.shape, bool),
                      "expected_error": np.full(take.missing.shape, np.nan)}
    if model is None:
        model = own_model(take)
    short = np.zeros(take.missing.shape, bool)
    if method == "auto" and switch_s > 0:
        take, r = fill_gaps(take, "cubic", min(switch_s, max_gap_s or np.inf))
        short = r["filled"]
    if model is None:  # too few markers seen to learn from: the spline's fill alone
        out, filled, err = take, np.zeros(short.shape, bool), np.full(short.shape, np.nan)
    else:
        out, filled, err = model_fill(take, model, max_gap_s, min_gap_s=0.0)
    filled = filled | short
    return out, {"filled_samples": int(filled.sum()), "left_missing": int(out.missing.sum()),
                 "method": method, "max_gap_s": max_gap_s, "filled": filled,
                 "expected_error": err, "model": model}


def repair_sparse_frames(take: Take, need: int | None = None, protect: int | None = None,
                         frames=None) -> tuple[Take, list[int]]:
    """Interpolate the missing markers of some frames linearly from the neighbouring frames
    (held at the ends): the given ``frames``, or those with fewer than ``need`` markers present
    (``protect``: a frame never touched). Returns the take and the frames repaired."""
    A = take.markers.astype(np.float64).copy()
    miss = np.isnan(A).any(axis=2)
    if frames is None:
        if need is None:
            raise JaxfaceError("repair_sparse_frames: give need= or frames=")
        frames = np.nonzero((~miss).sum(1) < need)[0]
    bad = [int(t) for t in frames if t != protect]
    if not bad:
        return take, []
    for m in range(A.shape[1]):
        good = np.nonzero(~miss[:, m])[0]
        if good.size == 0:
            raise JaxfaceError(
                f"take: marker {take.names[m]!r} is missing in every frame; drop it from the rig"
            )
        for k in range(3):
            A[bad, m, k] = np.interp(bad, good, A[good, m, k])
    return Take(A.astype(np.float32), take.names, take.fps, take.units, dict(take.meta)), bad


def lowpass(take: Take, cutoff_hz: float, order: int = 4) -> tuple[Take, dict]:
    """Zero-phase Butterworth low-pass per marker and axis, over each gap-free run separately
    (gaps stay gaps; runs too short for the filter's padding are left as they are)."""
    if not 0 < cutoff_hz < take.fps / 2:
        raise JaxfaceError(
            f"filter: cutoff {cutoff_hz} Hz must lie in (0, {take.fps / 2:g}) (Nyquist)"
        )
    from scipy.signal import butter, filtfilt  # scipy.signal costs ~0.7 s to import

    b, a = butter(order, cutoff_hz / (take.fps / 2))
    pad = 3 * max(len(a), len(b))
    A = take.markers.astype(np.float64).copy()
    miss = np.isnan(A).any(axis=2)
    skipped = 0
    for m in range(A.shape[1]):
        for s, e in runs(~miss[:, m]):
            if e - s <= pad:
                skipped += e - s
                continue
            A[s:e, m] = filtfilt(b, a, A[s:e, m], axis=0)
    out = Take(A.astype(np.float32), take.names, take.fps, take.units, dict(take.meta))
    return out, {"cutoff_hz": cutoff_hz, "order": order, "unfiltered_samples": int(skipped)}


def despike(take: Take, max_speed: float) -> tuple[Take, dict]:
    """Samples reached and left faster than ``max_speed`` (take units per second) become gaps."""
    if not max_speed > 0:
        raise JaxfaceError(f"spike: max speed must be > 0, got {max_speed}")
    A = take.markers.astype(np.float64).copy()
    v = np.linalg.norm(np.diff(A, axis=0), axis=2) * take.fps  # (T-1, M), NaN across gaps
    fast = np.nan_to_num(v, nan=0.0) > max_speed
    spike = np.zeros(A.shape[:2], bool)
    spike[1:-1] = fast[:-1] & fast[1:]
    A[spike] = np.nan
    out = Take(A.astype(np.float32), take.names, take.fps, take.units, dict(take.meta))
    return out, {"spikes": int(spike.sum()), "max_speed": max_speed}


def neutral_reference(markers: np.ndarray, frame: int, nearest: int = 5) -> np.ndarray:
    """(M,3) neutral marker positions: frame ``frame`` where a marker is present, else the
    median of its ``nearest`` samples closest in time (the take should be stabilised, so that
    these lie in the neutral frame's head pose)."""
    A = np.asarray(markers, np.float64)
    ref = A[frame].copy()
    for m in np.nonzero(np.isnan(ref).any(axis=1))[0]:
        have = np.nonzero(~np.isnan(A[:, m]).any(axis=1))[0]
        if have.size == 0:
            raise JaxfaceError(f"take: marker {m} is missing in every frame; drop it from the rig")
        near = have[np.argsort(np.abs(have - frame), kind="stable")[:nearest]]
        ref[m] = np.median(A[near, m], axis=0)
    return ref


def _cubic(x, y):
    from scipy.interpolate import CubicSpline

    return CubicSpline(x, y)
