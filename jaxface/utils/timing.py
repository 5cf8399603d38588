"""Phase timing for ``jaxface reconstruct --verbose``: where a run's wall time goes.

``with Phases() as ph:`` makes ``ph`` the active recorder; library code marks its phases with
``with phase("write"):`` (a no-op when no recorder is active). Phases nest: a phase's time
excludes the phases inside it, so the phases add up to the wall time. JAX's compile events
(tracing, lowering, XLA compile or a persistent-cache read) are counted as ``compile`` and taken
out of whatever phase they happened in. Phases timed in another thread (the HDF5 writer thread,
which overlaps the apply) are reported apart, as overlapped, outside the sum.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

_ACTIVE: list = []  # the active Phases (one per process: the CLI's run)
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
                   "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")
_listening = False


class Phases:
    """Exclusive seconds per phase, in the order the phases first ran."""

    def __init__(self, started: float | None = None):
        """``started``: a ``time.perf_counter()`` stamp of the run's start (default now); the
        time before the recorder was made is counted as ``start``."""
        self.seconds: dict[str, float] = {}
        self.overlapped: dict[str, float] = {}  # timed in other threads
        self._stack: list[list] = []  # [name, start, seconds of nested phases]
        self._lock = threading.Lock()
        self._main = threading.get_ident()
        now = time.perf_counter()
        self.started = now if started is None else started
        if now > self.started:
            self.seconds["start"] = now - self.started

    def add(self, name: str, seconds: float) -> None:
        with self._lock:
            if threading.get_ident() != self._main:
                self.overlapped[name] = self.overlapped.get(name, 0.0) + seconds
                return
            self.seconds[name] = self.seconds.get(name, 0.0) + seconds
            if self._stack:
                self._stack[-1][2] += seconds

    @contextmanager
    def phase(self, name: str):
        if threading.get_ident() != self._main:
            t0 = time.perf_counter()
            try:
                yield
            finally:
                self.add(name, time.perf_counter() - t0)
            return
        self._stack.append([name, time.perf_counter(), 0.0])
        try:
            yield
        finally:
            _, t0, inner = self._stack.pop()
            self.add(name, time.perf_counter() - t0 - inner)
            if self._stack:  # add() charged the exclusive part; the parent excludes all of it
                self._stack[-1][2] += inner

    def __enter__(self):
        _listen()
        _ACTIVE.append(self)
        return self

    def __exit__(self, *exc):
        _ACTIVE.remove(self)
        return False

    def table(self, wall: float | None = None) -> str:
        """One line per phase with seconds and share of the wall time."""
        wall = time.perf_counter() - self.started if wall is None else wall
        rows = [f"  {name:11s} {s:7.3f} s  {100 * s / max(wall, 1e-12):5.1f} %"
                for name, s in self.seconds.items()]
        other = wall - sum(self.seconds.values())
        rows.append(f"  {'other':11s} {other:7.3f} s  {100 * other / max(wall, 1e-12):5.1f} %")
        rows.append(f"  {'wall':11s} {wall:7.3f} s")
        for name, sec in self.overlapped.items():
            rows.append(f"  ({name} {sec:.3f} s in a second thread, overlapping the above)")
        return "\n".join(rows)


@contextmanager
def phase(name: str):
    """Time ``name`` in the active :class:`Phases` (nothing when none is active)."""
    ph = _ACTIVE[-1] if _ACTIVE else None
    if ph is None:
        yield
        return
    with ph.phase(name):
        yield


def _on_event(event: str, duration: float, **_):
    ph = _ACTIVE[-1] if _ACTIVE else None
    if ph is not None and event in _COMPILE_EVENTS:
        ph.add("compile", duration)


def _listen():
    """Count JAX's compile events (registered once per process, only where JAX is loaded)."""
    global _listening
    import sys

    if _listening or "jax" not in sys.modules:
        return
    from jax import monitoring

    monitoring.register_event_duration_secs_listener(_on_event)
    _listening = True
