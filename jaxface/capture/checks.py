"""Checks of a take before it is trusted: what a capture day gets wrong, each found from the take
alone (:mod:`jaxface.face.checks` adds the rig and the mesh).

Every check returns :class:`Finding` s: what is wrong, where (markers, frames) and what to do,
on one line each. Thresholds are in mm (converted to the take's units) and at the take's rate.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..units import scale_factor
from .take import Take

#: a face: the markers span this (mm) from one side to the other
FACE_SPAN_MM = (80.0, 400.0)
#: a marker that moves less than this (mm) over the whole take is frozen
DEAD_MM = 1e-3
#: a marker whose frame-to-frame jitter (the second difference) is this many times the median
#: marker's, and at least this (mm), is noisy (the AnimFace takes: 0.01-0.02 mm median)
JITTER_RATIO = 5.0
JITTER_MM = 0.1
#: a take whose median jitter is below this (mm) is noiseless (synthetic): its still markers
#: are not frozen channels
NOISELESS_MM = 0.002
#: a spike: a jump there and back of more than this (mm) and this many times the marker's
#: typical step
SPIKE_MM = 4.0
SPIKE_RATIO = 8.0
#: a swap: two markers within this (mm) whose jumps each land on the other's last position
SWAP_PAIR_MM = 40.0
SWAP_JUMP_MM = 3.0
#: the neutral frame is suspicious this far (mm, mean over markers) from the rest shape, and
#: this many times farther than the best frame
NEUTRAL_MM = 1.5
NEUTRAL_RATIO = 2.0
#: the most rigid markers should stay this rigid to each other (mm RMS)
RIGID_MM = 1.0


@dataclass(frozen=True)
class Finding:
    """One thing wrong with a take: ``code`` (what kind), ``message``, ``where`` and
    ``advice``, with the ``markers`` and ``frames`` (first, last) it concerns."""

    code: str
    message: str
    advice: str
    markers: tuple[str, ...] = ()
    frames: tuple[int, ...] = ()
    values: dict = field(default_factory=dict)

    def line(self) -> str:
        where = []
        if self.markers:
            where.append(", ".join(self.markers[:6]) + (" ..." if len(self.markers) > 6 else ""))
        if self.frames:
            a, b = self.frames[0], self.frames[-1]
            where.append(f"frame {a}" if a == b else f"frames {a}-{b}")
        return (f"{self.code}: {self.message}" + (f" [{'; '.join(where)}]" if where else "")
                + f"; {self.advice}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["markers"], d["frames"] = list(self.markers), list(self.frames)
        return d


def _mm(take: Take) -> float:
    """Take units per mm."""
    return scale_factor("mm", take.units)


def check_rate(take: Take) -> list[Finding]:
    """The declared frame rate against the file's Time column (where the reader kept one)."""
    times = np.asarray(take.meta.get("times", ()), np.float64)
    if times.ndim != 1 or len(times) < 3 or len(times) != take.n_frames:
        return []
    dt = np.diff(times)
    step = float(np.median(dt))
    out = []
    if step > 0:
        rate = 1.0 / step
        if abs(rate - take.fps) > 0.01 * take.fps:
            out.append(Finding(
                "rate", f"the take declares {take.fps:g} fps but its Time column advances "
                f"{step:.6g} s a frame ({rate:.4g} fps): every key would play "
                f"{take.fps / rate:.3g}x as fast", f"give the true rate (--fps {rate:.4g}) or "
                "fix the export", values={"declared": take.fps, "time_column": rate}))
        jumps = np.flatnonzero(np.abs(dt - step) > 0.5 * step)
        if len(jumps):
            out.append(Finding(
                "rate", f"the Time column steps unevenly at {len(jumps)} frame(s) (dropped or "
                "repeated frames)", "re-export the take, or check the capture for dropped frames",
                frames=(int(jumps[0]) + 1, int(jumps[-1]) + 1)))
    else:
        out.append(Finding("rate", "the Time column does not increase", "fix the export"))
    return out


def check_units(take: Take, rest: np.ndarray) -> list[Finding]:
    """Marker spacing against a face's size: a take in metres read as mm spans 0.2 mm."""
    ok = np.isfinite(rest).all(1)
    if ok.sum() < 3:
        return []
    P = rest[ok]
    span = float(np.max(np.linalg.norm(P[:, None] - P[None], axis=2))) / _mm(take)
    lo, hi = FACE_SPAN_MM
    if lo <= span <= hi:
        return []
    numbers = span * _mm(take)  # the span in the file's own numbers
    guess = next((u for u in ("mm", "cm", "m") if u != take.units
                  and lo <= numbers * scale_factor(u, "mm") <= hi), None)
    advice = (f"if its numbers are in {guess}, read it with --units {guess}" if guess else
              "check the file's units")
    return [Finding("units", f"the markers span {span:.3g} mm, where a face spans "
                    f"{lo:g}-{hi:g} mm: the units ({take.units}) look wrong", advice,
                    values={"span_mm": span})]


def check_markers(take: Take) -> list[Finding]:
    """Markers never seen, frozen, far noisier than the others, and spikes."""
    A = take.markers.astype(np.float64)
    names = take.names
    mm = _mm(take)
    seen = ~np.isnan(A[..., 0])
    out = []
    never = [names[m] for m in np.flatnonzero(~seen.any(0))]
    if never:
        out.append(Finding("missing", f"{len(never)} marker(s) are never seen", "leave them out "
                           "of the rig, or check the labelling", markers=tuple(never)))
    with np.errstate(invalid="ignore"):
        move = np.nanmax(np.nanmax(A, 0) - np.nanmin(A, 0), axis=1)  # (M,)
    d2 = A[2:] - 2 * A[1:-1] + A[:-2]  # jitter: the second difference
    with np.errstate(invalid="ignore"):
        jit = np.sqrt(np.nanmedian(np.sum(d2 * d2, axis=2), axis=0))
    # a measured take always has some noise; a noiseless one (synthetic) has still markers
    measured = np.isfinite(jit).any() and np.nanmedian(jit) > NOISELESS_MM * mm
    dead = [names[m] for m in np.flatnonzero(seen.sum(0) > 1) if move[m] < DEAD_MM * mm]
    if dead and measured:
        out.append(Finding("dead", f"{len(dead)} marker(s) never move (a frozen channel)",
                           "leave them out, or re-export the take", markers=tuple(dead)))
    live = np.isfinite(jit) & (move >= DEAD_MM * mm)
    if live.sum() >= 3:
        med = float(np.median(jit[live]))
        noisy = [m for m in np.flatnonzero(live) if jit[m] > JITTER_RATIO * med and
                 jit[m] > JITTER_MM * mm]
        if noisy:
            out.append(Finding(
                "jitter", f"{len(noisy)} marker(s) jitter {JITTER_RATIO:g}x or more above the "
                f"median marker ({', '.join(f'{jit[m] / mm:.2f}' for m in noisy[:4])} mm against "
                f"{med / mm:.2f} mm a frame)", "filter the take (--filter-hz) or check those "
                "markers' cameras", markers=tuple(names[m] for m in noisy)))
    step = np.linalg.norm(np.diff(A, axis=0), axis=2)  # (T-1, M)
    with np.errstate(invalid="ignore"):
        typical = np.nanmedian(step, axis=0)
        back = np.linalg.norm(A[2:] - A[:-2], axis=2)
        s1, s2 = step[:-1], step[1:]
        thr = np.maximum(SPIKE_MM * mm, SPIKE_RATIO * typical)[None]
        spike = (s1 > thr) & (s2 > thr) & (back < 0.5 * np.minimum(s1, s2))
    if spike.any():
        f, m = np.nonzero(spike)
        out.append(Finding(
            "spike", f"{len(f)} sample(s) jump away and back (spikes)", "drop them "
            f"(--spike-speed {_speed(A, mm, take.fps):.0f}) before filling",
            markers=tuple(names[k] for k in sorted(set(m.tolist()))),
            frames=(int(f.min()) + 1, int(f.max()) + 1)))
    return out


def _speed(A, mm, fps) -> float:
    """A spike speed (units/s) well above what the take's markers do between frames."""
    step = np.linalg.norm(np.diff(A, axis=0), axis=2)
    with np.errstate(invalid="ignore"):
        return float(max(np.nanpercentile(step, 99.9) * 2, SPIKE_MM * mm) * fps)


def check_swaps(take: Take, rest: np.ndarray) -> list[Finding]:
    """Two labels that exchange their trajectories: at the swap each marker's jump lands on
    the other's previous position (and again where they swap back)."""
    A = take.markers.astype(np.float64)
    mm = _mm(take)
    ok = np.isfinite(rest).all(1)
    D = np.linalg.norm(rest[:, None] - rest[None], axis=2)
    pairs = [(a, b) for a in range(len(rest)) for b in range(a + 1, len(rest))
             if ok[a] and ok[b] and D[a, b] < SWAP_PAIR_MM * mm]
    if not pairs:
        return []
    a, b = np.array(pairs).T
    prev, cur = A[:-1], A[1:]
    with np.errstate(invalid="ignore"):
        ja = np.linalg.norm(cur[:, a] - prev[:, a], axis=2)
        jb = np.linalg.norm(cur[:, b] - prev[:, b], axis=2)
        xa = np.linalg.norm(cur[:, a] - prev[:, b], axis=2)
        xb = np.linalg.norm(cur[:, b] - prev[:, a], axis=2)
        gap = np.linalg.norm(prev[:, a] - prev[:, b], axis=2)
        hit = ((ja > SWAP_JUMP_MM * mm) & (jb > SWAP_JUMP_MM * mm) & (xa < 0.3 * ja)
               & (xb < 0.3 * jb) & (gap > SWAP_JUMP_MM * mm))
    out = []
    for k in np.flatnonzero(hit.any(0)):
        ev = (np.flatnonzero(hit[:, k]) + 1).tolist()
        for i in range(0, len(ev), 2):
            s = ev[i]
            e = ev[i + 1] - 1 if i + 1 < len(ev) else take.n_frames - 1
            na, nb = take.names[a[k]], take.names[b[k]]
            out.append(Finding("swap", f"{na} and {nb} exchange their trajectories",
                               "relabel them over those frames (a swap makes gap filling and "
                               "stabilisation fail)", markers=(na, nb), frames=(s, e)))
    return out


def check_neutral(take: Take, neutral_frame: int | None, aligned: np.ndarray,
                  rest: np.ndarray) -> list[Finding]:
    """The neutral frame: gaps in it, and its distance from the take's rest shape (each
    marker's median in the head frame) against the best frame's."""
    if neutral_frame is None:
        return []
    mm = _mm(take)
    T = take.n_frames
    nf = int(neutral_frame)
    if not 0 <= nf < T:
        return [Finding("neutral", f"neutral frame {nf} is outside the take's {T} frames",
                        "give a frame in range, or --neutral-frame auto")]
    out = []
    gone = [take.names[m] for m in np.flatnonzero(np.isnan(take.markers[nf, :, 0]))]
    if gone:
        out.append(Finding("neutral", f"{len(gone)} marker(s) are missing in the neutral frame",
                           "use --neutral-frame auto, or a frame where all are seen",
                           markers=tuple(gone), frames=(nf,)))
    with np.errstate(invalid="ignore"):
        dist = np.nanmean(np.linalg.norm(aligned - rest[None], axis=2), axis=1)  # (T,)
    count = (~np.isnan(take.markers[..., 0])).sum(1)
    full = np.flatnonzero(count == count.max())
    best = int(full[np.nanargmin(dist[full])]) if np.isfinite(dist[full]).any() else nf
    if np.isfinite(dist[nf]) and dist[nf] > NEUTRAL_MM * mm and \
            dist[nf] > NEUTRAL_RATIO * dist[best]:
        out.append(Finding(
            "neutral", f"the neutral frame is {dist[nf] / mm:.2f} mm (mean) from the take's rest "
            f"shape; frame {best} is {dist[best] / mm:.2f} mm", f"use --neutral-frame {best} "
            "(or auto)", frames=(nf,), values={"distance_mm": dist[nf] / mm, "best": best}))
    return out


def check_stabilizers(take: Take) -> list[Finding]:
    """The markers that stay most rigid to each other, and how rigid they are."""
    import warnings

    from ..errors import JaxfaceError
    from .stabilize import auto_stabilizers, stabilize

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            names = auto_stabilizers(take)
            st = stabilize(take, names)
    except (JaxfaceError, ValueError) as exc:
        return [Finding("stabilizers", f"no head stabilisation possible ({exc})",
                        "name skull markers (--stabilize A,B,C)")]
    rms = float(np.nanmean(st.rms)) / _mm(take)
    if rms <= RIGID_MM:
        return []
    return [Finding("stabilizers", f"the most rigid markers move {rms:.2f} mm RMS against each "
                    "other: the take has no rigid head markers, and stabilisation will follow "
                    "the face", "add skull markers (forehead, temples, nose bridge) or name the "
                    "stillest ones (--stabilize A,B,C)", markers=tuple(names),
                    values={"rms_mm": rms})]


def head_frame(take: Take) -> tuple[np.ndarray, np.ndarray]:
    """Every frame rigidly aligned to the rest shape (the third of the markers that move least
    carry the fit), and the rest shape: ((T, M, 3), (M, 3))."""
    from .template import _head_frame

    aligned = _head_frame(take).markers.astype(np.float64)
    return aligned, np.nanmedian(aligned, axis=0)


def check_take(take: Take, neutral_frame: int | None = 0, cheap: bool = False
               ) -> list[Finding]:
    """Every take-only check (``cheap``: leave out the stabilisers', which stabilises)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        aligned, rest = head_frame(take)
    out = check_rate(take) + check_units(take, rest) + check_markers(take)
    out += check_swaps(take, rest) + check_neutral(take, neutral_frame, aligned, rest)
    if not cheap:
        out += check_stabilizers(take)
    return out
