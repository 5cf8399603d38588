"""Long takes solved in windows, and the dense frames started before the last window is solved.

A take longer than ``WINDOW`` frames is solved in windows of exactly ``WINDOW`` frames (one
compiled shape for every long take; shorter where most frames miss many markers) that
overlap by at least ``OVERLAP`` frames on each side
of the frames they keep (their core). The temporal term couples frames over a few frames only
(its reach is about ``sqrt(smooth / curvature)`` frames), so a window's core equals the
whole-take solve within the solver's tolerance (``tests/solve/test_windows.py``), and the
solver's memory is a window's whatever the take's length: the per-frame inverses of gap frames,
and the ADMM state are a window's.

:class:`WeightStream` solves the windows in a worker thread, in order, and publishes each
core's dense weights and marker residual as soon as they are known, so that the dense frames
of the first windows are computed and written while the later ones are solved.
"""

from __future__ import annotations

import threading
import time

import numpy as np

#: frames of a window (the compiled length of every long take's solve)
WINDOW = 4096
#: frames of context on each side of a window's core
OVERLAP = 32
#: a window's frames that miss many markers each get their own K x K inverse: the window is
#: halved (down to MIN_WINDOW) until those inverses take at most this many bytes
DENSE_BYTES = 32 << 20
MIN_WINDOW = 1024


def window_for(present, K: int, window: int | None = WINDOW) -> int:
    """The window length for a take with presence ``present`` (T, M) and K shapes: ``window``,
    or shorter where most frames miss so many markers that each gets its own inverse
    (:func:`~jaxface.solve.admm.low_markers`; 0 or None: the whole take)."""
    if not window:
        return 0
    from .admm import low_markers

    miss = (~np.asarray(present, bool)).sum(axis=1)
    dense = float(np.mean(miss > low_markers(miss, K))) if miss.size else 0.0
    w = int(window)
    while w > MIN_WINDOW and dense * w * K * K * 4 > DENSE_BYTES:
        w //= 2
    return w


def windows(T: int, window: int | None = WINDOW, overlap: int = OVERLAP):
    """``[(c0, c1, x0, x1)]``: the cores ``[c0, c1)`` tile ``[0, T)``; each is solved with
    its context ``[x0, x1)`` (``window`` frames, at least ``overlap`` frames each side where
    the take has them). A take of at most ``window`` frames is one window."""
    if not window or T <= window:
        return [(0, T, 0, T)]
    core = window - 2 * overlap
    if core < 1:
        raise ValueError(f"window: {window} frames leave no core with {overlap} of overlap")
    out = []
    for c0 in range(0, T, core):
        c1 = min(T, c0 + core)
        x0 = min(max(c0 - overlap, 0), T - window)
        out.append((c0, c1, x0, x0 + window))
    return out


class WeightStream:
    """The windows of a take solved in a worker thread. ``dense`` (T, K) and ``residual``
    (T, M, 3) fill up in frame order; :meth:`wait` blocks until frames ``[0, upto)`` are
    there (re-raising the worker's error); :meth:`solution` joins and returns the
    :class:`~jaxface.solve.solver.Solution`."""

    def __init__(self, solver, pt, D):
        T = pt.n_frames
        self._solver, self._pt, self._D = solver, pt, D
        self.dense = np.zeros((T, len(solver.names)), np.float32)
        self.residual = np.zeros((T,) + tuple(D.shape[1:]), np.float32)
        self._w = np.zeros_like(self.dense)
        self._rms = np.zeros(T, np.float32)
        self._ready = 0
        self._error: BaseException | None = None
        self._cancel = False
        self._cv = threading.Condition()
        self._res, self._its = 0.0, 0
        self._t0 = self._t1 = time.perf_counter()
        self._thread = threading.Thread(target=self._work, name="jaxface-solve-windows",
                                        daemon=True)
        self._thread.start()

    def _work(self):
        s, pt = self._solver, self._pt
        try:
            for c0, c1, w, rms, res, n_it in s._cores(pt, self._D):
                if self._cancel:
                    return
                dense = w * s._confidence(rms)[:, None]
                r = s._engine.window_residual(pt, self._D, dense, c0, c1)
                with self._cv:
                    self._w[c0:c1], self._rms[c0:c1] = w, rms
                    self.dense[c0:c1], self.residual[c0:c1] = dense, r
                    self._res, self._its = max(self._res, res), max(self._its, n_it)
                    self._ready = c1
                    self._t1 = time.perf_counter()  # the weights' time: the last window's end
                    self._cv.notify_all()
        except BaseException as exc:  # noqa: BLE001 - re-raised where the frames are awaited
            with self._cv:
                self._error = exc
                self._cv.notify_all()

    def wait(self, upto: int) -> None:
        with self._cv:
            self._cv.wait_for(lambda: self._ready >= upto or self._error is not None)
            if self._error is not None:
                raise self._error

    def cancel(self) -> None:
        """Stop after the window being solved (the consumer stopped early)."""
        self._cancel = True
        self._thread.join()

    def solution(self):
        self.wait(self._pt.n_frames)
        self._thread.join()
        return self._solver._finish(self._pt, self._w, self._rms, self._res, self._its,
                                    self._t0, t1=self._t1)
