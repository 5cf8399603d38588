"""MoCap takes: T frames x M markers x 3, NaN where a marker was not seen."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import JaxfaceError
from ..units import normalize_unit, scale_factor

if TYPE_CHECKING:  # jaxtyping's shape aliases: annotations only (its import costs 0.2 s)
    from ..utils._typing import Markers


def _check_bound(m: np.ndarray, units) -> None:
    """The readers' bound for every take: a coordinate farther than
    :func:`~jaxface.utils.files.max_coordinate_m` from the origin is no marker (1e30 would
    come out of a reconstruction as a frame of NaN)."""
    from ..utils.files import max_coordinate_m

    try:
        bound = max_coordinate_m() * scale_factor("m", normalize_unit(units, "take.units"))
    except JaxfaceError:
        return  # the units are refused below, by name
    with np.errstate(invalid="ignore"):
        far = np.abs(m) > bound
    if far.any():
        t, k, _ = np.argwhere(far)[0]
        raise JaxfaceError(
            f"take.markers: {int(far.any(axis=2).sum())} sample(s) farther than "
            f"{max_coordinate_m():g} m from the origin (first: frame {int(t)}, marker {int(k)}: "
            f"{float(np.max(np.abs(m[t, k]))):.3g} {units}); expected coordinates in {units}, "
            "NaN for a missing sample (the readers turn such values into gaps)")


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the True runs of a 1-D bool array (a marker's gaps, its seen spans)."""
    d = np.diff(np.concatenate([[0], np.asarray(mask).astype(np.int8), [0]]))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0], strict=True))


@dataclass(frozen=True, eq=False)
class Take:
    """A marker take. ``markers`` (T,M,3) float32 with NaN for missing samples."""

    markers: Markers
    names: tuple[str, ...]
    fps: float = 60.0
    units: str = "mm"
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        m = np.asarray(self.markers)
        if m.ndim != 3 or m.shape[2] != 3:
            raise JaxfaceError(f"take.markers: expected shape (T, M, 3), got {m.shape}")
        if not np.issubdtype(m.dtype, np.number) or np.iscomplexobj(m):
            raise JaxfaceError(f"take.markers: expected a real float array, got dtype {m.dtype}")
        if m.shape[0] == 0:
            raise JaxfaceError("take.markers: expected at least one frame, got 0")
        _check_bound(m, self.units)
        with np.errstate(over="ignore"):  # beyond float32: refused just below, as inf
            m = np.ascontiguousarray(m, dtype=np.float32)
        if np.isinf(m).any():
            raise JaxfaceError("take.markers: expected finite values or NaN, got inf")
        part = np.isnan(m).any(axis=2)
        if part.any() and not np.isnan(m[part]).all():
            m = m.copy()
            m[part] = np.nan  # a sample with any coordinate missing is missing as a whole
        names = tuple(str(n) for n in self.names)
        if len(names) != m.shape[1]:
            raise JaxfaceError(
                f"take.names: expected {m.shape[1]} names (one per marker), got {len(names)}"
            )
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise JaxfaceError(f"take.names: duplicate marker names {dup}")
        try:
            fps = float(self.fps)
        except (TypeError, ValueError):
            fps = float("nan")
        if not np.isfinite(fps) or fps <= 0:
            raise JaxfaceError(f"take.fps: expected a positive frame rate, got {self.fps!r}")
        m.setflags(write=False)
        object.__setattr__(self, "markers", m)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "units", normalize_unit(self.units, "take.units"))

    @property
    def n_frames(self) -> int:
        return self.markers.shape[0]

    @property
    def n_markers(self) -> int:
        return self.markers.shape[1]

    @property
    def missing(self) -> np.ndarray:
        """(T,M) bool: True where a marker sample is missing."""
        # __post_init__ makes a sample missing as a whole, so x alone tells (and a reduction
        # over the 3-wide last axis costs 10x more)
        return np.isnan(self.markers[:, :, 0])

    def __repr__(self) -> str:
        return (
            f"Take(T={self.n_frames}, M={self.n_markers}, fps={self.fps:g}, "
            f"units={self.units!r}, missing={int(self.missing.sum())})"
        )

    def to_units(self, units: str) -> Take:
        s = scale_factor(self.units, units)
        if s == 1.0 and normalize_unit(units) == self.units:
            return self  # immutable: no copy, no re-validation
        # already validated: scaling keeps shape, dtype, finiteness and the gaps, so the copy
        # skips __post_init__'s checks (a few ms per 10k frames)
        m = self.markers if s == 1.0 else self.markers * np.float32(s)
        m.setflags(write=False)
        out = object.__new__(Take)
        for k, v in (("markers", m), ("names", self.names), ("fps", self.fps),
                     ("units", normalize_unit(units, "units")), ("meta", self.meta)):
            object.__setattr__(out, k, v)
        return out

    def clock(self) -> np.ndarray | None:
        """The take's own clock (T,) in seconds, where its file had one (a TRC or CSV Time
        column, a C3D's first frame number: ``meta["times"]``, finite, from 0 or later,
        increasing), else None."""
        t = (self.meta or {}).get("times")
        if t is None or np.ndim(t) != 1 or len(t) != self.n_frames or not len(t):
            return None
        t = np.asarray(t, np.float64)
        ok = np.isfinite(t).all() and t[0] >= 0 and (np.diff(t) > 0).all()
        return t if ok else None

    def with_meta(self, **items) -> Take:
        """The same take with ``items`` added to its ``meta``."""
        return Take(self.markers, self.names, self.fps, self.units, {**self.meta, **items})

    def select(self, names, *, what: str = "rig") -> Take:
        """Reorder/subset to ``names``. Missing names are an error that lists them."""
        if tuple(names) == self.names:
            return self
        pos = {n: i for i, n in enumerate(self.names)}
        lacking = [n for n in names if n not in pos]
        if lacking:
            raise JaxfaceError(
                f"take: the {what} names {len(lacking)} marker(s) the take lacks: "
                f"{', '.join(lacking)}"
            )
        sel = [pos[n] for n in names]
        return Take(self.markers[:, sel], tuple(names), self.fps, self.units, self.meta)

    def frames(self, start: int = 0, stop: int | None = None, step: int = 1) -> Take:
        meta, times = self.meta, self.meta.get("times")
        if times is not None and np.ndim(times) == 1 and len(times) == self.n_frames:
            meta = {**meta, "times": np.asarray(times)[start:stop:step]}
        return Take(self.markers[start:stop:step], self.names, self.fps / step, self.units, meta)


def match_rig(take: Take, rig_names, *, warn: bool = True) -> Take:
    """Select the rig's markers from ``take`` in rig order; warn about extra take markers."""
    extra = [n for n in take.names if n not in set(rig_names)]
    if extra and warn:
        warnings.warn(
            f"take has {len(extra)} marker(s) the rig does not name; ignored: "
            + ", ".join(extra[:10])
            + (" ..." if len(extra) > 10 else ""),
            stacklevel=3,
        )
    return take.select(rig_names)
