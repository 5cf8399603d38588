"""The residual the dense frames spread, low-passed in time (``Solver(residual_smooth_hz=)``).

With a model built for the actor, a take in its span is explained by the weights and what is
left at the markers, ``r_t = d_t - S B w_t``, is mostly the markers' noise: the hybrid spreads
it onto the face. A zero-phase low-pass of ``r`` per marker and axis keeps the slow part (an
expression the model lacks) and drops the frame-to-frame noise. A missing sample is bridged
in time for the filter (linearly between the marker's present samples); the spread fills it
from the present markers as before.

The gate (``Solver(gate_mm=)``) then judges the model by the low-passed residual too: noise
alone no longer scales the model's share down.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import JaxfaceError

#: the filter's order (Butterworth, applied forward and backward: zero phase)
ORDER = 2


def check_hz(hz, fps: float | None = None):
    """``hz`` checked: None, or a cutoff in Hz above 0 (and below the take's Nyquist)."""
    if hz is None:
        return None
    if not (isinstance(hz, int | float) and not isinstance(hz, bool) and math.isfinite(hz)
            and hz > 0):
        raise JaxfaceError(f"residual_smooth_hz: expected a cutoff in Hz > 0 or None, got "
                           f"{hz!r}")
    if fps is not None and hz >= fps / 2:
        raise JaxfaceError(f"residual_smooth_hz: {hz:g} Hz is not below the take's Nyquist "
                           f"frequency ({fps / 2:g} Hz at {fps:g} fps)")
    return float(hz)


def _lowpass_residual(D, present, Bm, weights, fps: float, hz: float):
    """(prediction S B w, low-passed residual) (T, M, 3) float64, or None for a take too short
    for the filter's edges."""
    from scipy.signal import butter, sosfiltfilt

    hz = check_hz(hz, fps)
    D = np.asarray(D, np.float64)
    pres = np.asarray(present, bool)
    T = D.shape[0]
    if T < 3 * (2 * ORDER + 1) + 1:
        return None
    pred = np.einsum("mak,tk->tma", np.asarray(Bm, np.float64), np.asarray(weights, np.float64))
    r = D - pred
    t = np.arange(T)
    for m in np.nonzero(~pres.all(axis=0))[0]:
        ok = pres[:, m]
        if not ok.any():
            r[:, m] = 0.0
            continue
        for a in range(3):
            r[~ok, m, a] = np.interp(t[~ok], t[ok], r[ok, m, a])
    return pred, sosfiltfilt(butter(ORDER, hz, fs=fps, output="sos"), r, axis=0)


def smoothed_rms(D, present, Bm, weights, fps: float, hz: float) -> np.ndarray | None:
    """(T,) RMS over the present markers of the low-passed residual: how far the weights miss
    the markers but for the noise (what the gate judges the model by when the residual is
    low-passed). None for a take too short to filter."""
    out = _lowpass_residual(D, present, Bm, weights, fps, hz)
    if out is None:
        return None
    pres = np.asarray(present, bool)
    e2 = np.where(pres, np.sum(out[1] ** 2, axis=-1), 0.0)
    return np.sqrt(e2.sum(1) / np.maximum(pres.sum(1), 1))


def smooth_motion(D, present, Bm, weights, fps: float, hz: float) -> np.ndarray:
    """The marker motion ``D`` (T, M, 3) with its residual against the weights low-passed at
    ``hz``: ``S B w + lowpass(D - S B w)`` for the present samples (the others unchanged).
    ``Bm`` (M, 3, K) the marker basis in D's units, ``weights`` (T, K) those the dense frames
    use."""
    out = _lowpass_residual(D, present, Bm, weights, fps, hz)
    if out is None:  # too short for the filter's edges: nothing to low-pass
        return np.asarray(D, np.float32)
    pred, rs = out
    return np.where(np.asarray(present, bool)[:, :, None], pred + rs, D).astype(np.float32)
