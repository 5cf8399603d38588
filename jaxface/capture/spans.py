"""A take's frames worked on side by side: split into spans, each worked by a function of its
frames alone in a child process of its own (:func:`jaxface.utils.child.worker`) or here, and
the results stitched back together.

Spans overlap: each is worked from :data:`WARM_S` before its first frame, so that what the
function carries from frame to frame has settled where the span starts, to :data:`TAIL_S`
after its last, so that what it checks ahead is there; only the span's own frames are kept.
The split depends on the number of frames alone, never on the number of workers: the result
is the same on one core as on sixteen.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import warnings

import numpy as np

from ..errors import JaxfaceError

#: the shortest span (s): a take shorter than two of them is worked as one
SPAN_S = 10.0
#: at most this many spans (a power of two, as every count of spans is: work split evenly
#: over 2, 4 or 8 workers)
MAX_SPANS = 16
WARM_S = 2.0
TAIL_S = 1.0

_CODE = r"""
import importlib, os, pickle, sys
with open(sys.argv[1], "rb") as fh:
    target, jobs = pickle.load(fh)
mod, name = target.split(":")
fn = getattr(importlib.import_module(mod), name)
out = [fn(frames, *args) for frames, args in jobs]
with open(sys.argv[2] + ".part", "wb") as fh:
    pickle.dump(out, fh, protocol=pickle.HIGHEST_PROTOCOL)
os.replace(sys.argv[2] + ".part", sys.argv[2])
"""


def split(n_frames: int, fps: float) -> list[tuple[int, int]]:
    """The spans (first frame, frame after the last) of a take of ``n_frames`` at ``fps``."""
    n = max(1, min(MAX_SPANS, int(n_frames / (SPAN_S * fps))))
    n = 1 << (n.bit_length() - 1)
    cuts = np.linspace(0, n_frames, n + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def _cut(res, a: int, b: int):
    """The frames [a, b) of every array in ``res`` (arrays by frame, nested in tuples)."""
    if isinstance(res, tuple):
        return tuple(_cut(r, a, b) for r in res)
    return res[a:b]


def _join(parts):
    if isinstance(parts[0], tuple):
        return tuple(_join([p[i] for p in parts]) for i in range(len(parts[0])))
    return np.concatenate(parts)


def _target(target: str):
    import importlib

    mod, name = target.split(":")
    return getattr(importlib.import_module(mod), name)


class _Worker:
    """A child that stays (:func:`jaxface.utils.child.worker`), with the requests it has not
    answered yet (a warm-up among them: :func:`warm`)."""

    def __init__(self, child):
        self.child, self.pending, self.pid = child, 0, os.getpid()

    def send(self, code: str, path: str, out: str) -> None:
        self.child.send(code, path, out)
        self.pending += 1

    def receive(self) -> tuple[bool, str]:
        """The answer to the last request (the earlier ones' are read and dropped)."""
        while True:
            ok, log = self.child.receive(None)
            self.pending -= 1
            if not self.pending:
                return ok, log


_pool: list[_Worker] = []


def _workers(n: int) -> list[_Worker]:
    """``n`` children of this process's pool (started as needed; fewer where none can be)."""
    from ..utils.child import worker

    global _pool
    _pool = [w for w in _pool if w.pid == os.getpid() and w.child.alive()]
    while len(_pool) < n:
        c = worker()
        if c is None:
            break
        _pool.append(_Worker(c))
    return _pool[:n]


def warm(module: str, workers: int | None = None) -> None:
    """Start the pool's children now and let them import ``module`` (the one a later
    :func:`run_spans` target is in), so that what this process does meanwhile (the labeller
    reads and learns its template) overlaps their start-up."""
    n = (workers or os.cpu_count() or 1) - 1
    for w in _workers(n):
        if not w.pending:
            w.send(f"import {module}", "", "")


def close() -> None:
    """End the pool's children (at exit)."""
    global _pool
    for w in _pool:
        if w.pid == os.getpid():
            w.child.close()
    _pool = []


def agree_on(identity: int, least: float):
    """An ``align`` for :func:`run_spans` where the work names things (markers): the
    ``identity`` array of a result is (frames, n) the point each of n things took (-1: none).
    A span is kept when it names the things as the span before it does in at least ``least``
    of the frames both worked (of the names either gives). A span whose first frame is in an
    expression can start with two close things mistaken for each other and keep them so; it
    is worked again, on from where the span before it started."""

    def align(prev, cur, sp, sc):
        a, b = prev[identity][sp], cur[identity][sc]
        named = (a >= 0) | (b >= 0)
        return cur if not named.any() or (a == b)[named].mean() >= least else None

    return align


def run_spans(target: str, frames: np.ndarray, args: tuple, fps: float,
              workers: int | None = None, spans: list | None = None, align=None,
              meanwhile=None):
    """``target`` ("module:function", called as ``f(frames[lo:hi], *args)``, returning arrays
    by frame, nested in tuples) over the spans of ``frames`` (by default :func:`split`), on
    ``workers`` processes (this one among them; default: the cores); the results stitched as
    one call over all frames would return them. ``align(prev, cur, sp, sc)``: each span's
    result (``cur``) checked against the one before it (``sp``, ``sc``: the frames both
    worked, in each result): kept as it returns it, or, where it returns None, worked again
    here from where the span before it started, as one with it (:func:`agree_on`).
    ``meanwhile``: a function of nothing, called here once this process's own spans are
    worked, while the workers finish theirs (what the caller needs next and can do alone)."""
    if workers is not None and (isinstance(workers, bool) or
                                not isinstance(workers, (int, np.integer)) or workers < 1):
        raise JaxfaceError(f"workers: expected a positive whole number (or None: every core), "
                           f"got {workers!r}")
    T = len(frames)
    spans = split(T, fps) if spans is None else spans
    warm, tail = int(round(WARM_S * fps)), int(round(TAIL_S * fps))
    jobs = [(max(0, a - warm), min(T, b + tail), a, b) for a, b in spans]
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    groups = [jobs[w::workers] for w in range(workers)]

    def work(group):
        fn = _target(target)
        return [fn(frames[lo:hi], *args) for lo, hi, _a, _b in group]

    results: dict[int, object] = {}
    sent = []
    with tempfile.TemporaryDirectory(prefix="jaxface-spans-") as tmp:
        try:
            for w, child in enumerate(_workers(len(groups) - 1), 1):
                path = os.path.join(tmp, f"in{w}.pkl")
                with open(path, "wb") as fh:
                    pickle.dump((target, [(frames[lo:hi], args) for lo, hi, _a, _b in
                                          groups[w]]), fh, protocol=pickle.HIGHEST_PROTOCOL)
                child.send(_CODE, path, os.path.join(tmp, f"out{w}.pkl"))
                sent.append((w, child))
            started = {w for w, _c in sent}
            for w, group in enumerate(groups):  # this process's own, and any not started
                if w == 0 or w not in started:
                    results[w] = work(group)
            if meanwhile is not None:
                meanwhile()
            for w, child in sent:
                ok, log = False, ""
                try:
                    ok, log = child.receive()
                except Exception as exc:  # the child ended without an answer
                    log = f"{type(exc).__name__} {exc}"
                if ok:
                    with open(os.path.join(tmp, f"out{w}.pkl"), "rb") as fh:
                        results[w] = pickle.load(fh)
                else:  # worked here instead: the same result, later
                    last = (log.strip().splitlines() or ["no message"])[-1]
                    warnings.warn(f"a worker process failed ({last}); its frames were worked "
                                  "here", RuntimeWarning, stacklevel=2)
                    results[w] = work(groups[w])
        except BaseException:  # interrupted: the children's state is unknown
            for _w, child in sent:
                child.child.close()
            raise
    parts = [None] * len(jobs)
    for w in range(len(groups)):
        for k, res in enumerate(results[w]):
            parts[w + k * workers] = res
    for i in range(1, len(jobs) if align is not None else 0):
        (lo0, hi0, _, _), (lo1, hi1, a1, b1) = jobs[i - 1], jobs[i]
        kept = align(parts[i - 1], parts[i], slice(lo1 - lo0, hi0 - lo0), slice(0, hi0 - lo1))
        if kept is None:  # one span with the one before: its frames as that one had them
            jobs[i] = (lo0, hi1, a1, b1)
            kept = work([jobs[i]])[0]
        parts[i] = kept
    return _join([_cut(res, a - lo, b - lo) for (lo, _hi, a, b), res in
                  zip(jobs, parts, strict=True)])


import atexit  # noqa: E402

atexit.register(close)
