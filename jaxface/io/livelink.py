"""Live Link Face CSV: the layout Epic's Live Link Face app records and Unreal's, Maya's,
MotionBuilder's and Blender's importers read.

One header row, then one row per frame::

    Timecode,BlendShapeCount,EyeBlinkLeft,...,TongueOut,HeadYaw,HeadPitch,HeadRoll,
    LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll
    00:00:00:00.000,61,0.0123,...

- ``Timecode``: ``HH:MM:SS:FF.mmm`` (frames ``FF`` at the timecode's rate, ``.mmm`` the
  fraction of a frame in thousandths). Files in the wild also carry plain ``HH:MM:SS:FF`` or an
  integer frame number; all three are read.
- ``BlendShapeCount``: 61 in the app's files (52 shapes + 9 angles); 51 and 52 are seen too.
  The reader goes by the header's names, not by the count.
- The 52 shapes are Apple ARKit's, in PascalCase, in the app's column order (Apple's order but
  for ``JawRight`` before ``JawLeft`` and ``MouthRight`` before ``MouthLeft``); weights 0-1.
- The head and eye angles, in radians (see :func:`head_angles` for the axes and signs).
"""

from __future__ import annotations

import csv
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import FileFormatError, JaxfaceError
from ..face.shapenames import ARKIT_52


def _app_order(names) -> list[str]:
    """Apple's order with the app's two swaps: JawRight before JawLeft, MouthRight before
    MouthLeft."""
    out = list(names)
    for left, right in (("jawLeft", "jawRight"), ("mouthLeft", "mouthRight")):
        i, j = out.index(left), out.index(right)
        out[i], out[j] = out[j], out[i]
    return out


#: the 52 shape columns of a Live Link Face CSV, in the app's order (ARKit's in PascalCase)
LIVELINK_52: tuple[str, ...] = tuple(n[0].upper() + n[1:] for n in _app_order(ARKIT_52))
#: the head and eye angle columns that follow the shapes
ANGLES: tuple[str, ...] = ("HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch",
                           "LeftEyeRoll", "RightEyeYaw", "RightEyePitch", "RightEyeRoll")
HEADER: tuple[str, ...] = ("Timecode", "BlendShapeCount", *LIVELINK_52, *ANGLES)
_TC = re.compile(r"^\s*(\d+):(\d{1,2}):(\d{1,2})[:;](\d{1,3})(?:\.(\d+))?\s*$")
#: the timecode rates a reader may meet, for a file that does not say its own
TIMECODE_RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0, 120.0)


@dataclass
class LiveLinkCurves:
    weights: np.ndarray  # (T, K) float64, the file's shape columns
    names: tuple[str, ...]  # the shape columns' names as written (PascalCase)
    fps: float | None  # frames per second (None: one frame and no rate given)
    times: np.ndarray  # (T,) seconds from the file's first timecode (0 for the first row)
    start_seconds: float  # the first timecode in seconds since midnight (0 for frame numbers)
    head: np.ndarray | None  # (T, 3) HeadYaw, HeadPitch, HeadRoll (radians) if present
    eyes: np.ndarray | None  # (T, 6) LeftEye, RightEye yaw/pitch/roll if present
    count: int | None  # the BlendShapeCount of the first row
    timecode_rate: float | None  # the timecode's frame rate (None: integer frames)
    notes: list[str] = field(default_factory=list)


def format_timecode(seconds: float, rate: float) -> str:
    """``HH:MM:SS:FF.mmm`` of a time in seconds (since midnight) at the timecode ``rate``
    (frames ``FF`` at ``round(rate)`` per second, non-drop; ``.mmm`` the fraction of a frame)."""
    base = max(int(round(rate)), 1)
    ticks = round(seconds * base * 1000)  # in thousandths of a frame, rounded once
    frames, sub = divmod(int(ticks), 1000)
    secs, ff = divmod(frames, base)
    mins, ss = divmod(secs, 60)
    hh, mm = divmod(mins, 60)
    return f"{hh:02d}:{mm:02d}:{ss:02d}:{ff:02d}.{sub:03d}"


def parse_timecode(text: str, rate: float) -> float:
    """Seconds since midnight of ``HH:MM:SS:FF[.fff]`` at the timecode ``rate``."""
    m = _TC.match(text)
    if not m:
        raise ValueError(f"not a timecode: {text!r}")
    hh, mm, ss, ff = (int(g) for g in m.groups()[:4])
    sub = float("0." + m.group(5)) if m.group(5) else 0.0
    base = max(int(round(rate)), 1)
    return hh * 3600 + mm * 60 + ss + (ff + sub) / base


def head_angles(rotation) -> np.ndarray:
    """(T, 3) yaw, pitch, roll in radians of head rotations (T, 3, 3) given in the face's
    own axes: +Y up, +Z out of the face, +X to the face's left (Apple's ARFaceAnchor axes, and
    glTF's: +Y up, the asset's front toward +Z). ``R = Ry(yaw) Rx(pitch) Rz(roll)``, each angle
    right-handed about its axis: yaw > 0 turns the face to its left, pitch > 0 tips it down
    (chin toward the chest), roll > 0 tilts it toward its right shoulder."""
    R = np.asarray(rotation, np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3):
        raise JaxfaceError(f"rotation: expected (T, 3, 3), got {R.shape}")
    pitch = np.arcsin(np.clip(-R[:, 1, 2], -1.0, 1.0))
    yaw = np.arctan2(R[:, 0, 2], R[:, 2, 2])
    roll = np.arctan2(R[:, 1, 0], R[:, 1, 1])
    return np.stack([yaw, pitch, roll], axis=1)


def head_rotation(angles) -> np.ndarray:
    """(T, 3, 3) rotations of (T, 3) yaw, pitch, roll in radians (the inverse of
    :func:`head_angles`)."""
    a = np.asarray(angles, np.float64).reshape(-1, 3)
    cy, sy = np.cos(a[:, 0]), np.sin(a[:, 0])
    cp, sp = np.cos(a[:, 1]), np.sin(a[:, 1])
    cr, sr = np.cos(a[:, 2]), np.sin(a[:, 2])
    o, z = np.ones_like(cy), np.zeros_like(cy)
    Ry = np.stack([cy, z, sy, z, o, z, -sy, z, cy], 1).reshape(-1, 3, 3)
    Rx = np.stack([o, z, z, z, cp, -sp, z, sp, cp], 1).reshape(-1, 3, 3)
    Rz = np.stack([cr, -sr, z, sr, cr, z, z, z, o], 1).reshape(-1, 3, 3)
    return Ry @ Rx @ Rz


def livelink_weights(weights, names) -> tuple[np.ndarray, list[str], list[str]]:
    """(weights (T, 52) in :data:`LIVELINK_52` order, Live Link names the model lacks, model
    names unused): the model's shapes matched to ARKit's by name
    (:func:`jaxface.face.shapenames.name_map`)."""
    from ..face.shapenames import name_map

    target = _app_order(ARKIT_52)  # LIVELINK_52's columns, in ARKit's spelling
    Mx, missing, unused = name_map(list(names), target)
    w = np.asarray(weights, np.float64) @ Mx.T
    return w, [m[0].upper() + m[1:] for m in missing], list(unused)


def write_livelink(path, weights, names, fps: float, *, head=None, eyes=None,
                   start_seconds: float = 0.0, timecode_rate: float | None = None,
                   head_units: str = "rad") -> dict:
    """Write ``weights`` (T, K) named ``names`` as a Live Link Face CSV (atomically).

    ``head``: (T, 3) yaw, pitch, roll in radians (:func:`head_angles`), zero when None;
    ``eyes``: (T, 6) eye angles, zero when None. ``start_seconds``: the first row's timecode
    (seconds since midnight; 0: from the take's start). ``timecode_rate``: the timecode's frame
    rate (default: ``fps``). ``head_units``: ``rad`` (default) or ``deg`` for the angles.
    Returns what was written (``missing``: Live Link shapes the model lacks, written as 0;
    ``unused``: model shapes without a Live Link column)."""
    from . import atomic_output

    w = np.asarray(weights, np.float64)
    if w.ndim != 2 or w.shape[1] != len(names):
        raise JaxfaceError(f"weights: expected (T, {len(names)}), got {w.shape}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise JaxfaceError(f"fps: expected a positive frame rate, got {fps!r}")
    if head_units not in ("rad", "deg"):
        raise JaxfaceError(f"head_units: expected 'rad' or 'deg', got {head_units!r}")
    T = w.shape[0]
    ll, missing, unused = livelink_weights(w, names)
    ang = np.zeros((T, 9))
    for arr, sl, what in ((head, slice(0, 3), "head"), (eyes, slice(3, 9), "eyes")):
        if arr is None:
            continue
        a = np.asarray(arr, np.float64)
        if a.shape != (T, sl.stop - sl.start):
            raise JaxfaceError(f"{what}: expected ({T}, {sl.stop - sl.start}), got {a.shape}")
        ang[:, sl] = np.nan_to_num(a)
    if head_units == "deg":
        ang = np.degrees(ang)
    rate = float(timecode_rate or fps)
    with atomic_output(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(HEADER)
        for t in range(T):
            out.writerow([format_timecode(start_seconds + t / fps, rate), 61,
                          *(f"{v:.6g}" for v in ll[t]), *(f"{v:.6g}" for v in ang[t])])
    return {"frames": T, "columns": len(HEADER), "missing": missing, "unused": unused,
            "head": head is not None, "path": os.fspath(path), "timecode_rate": rate}


def _timecode_rate(codes: list[str]) -> tuple[float, str | None]:
    """The timecode's rate, from the frame fields of ``codes``: where the seconds roll over,
    the last frame field before it is the rate less one (the smallest usual rate at least
    that). A file shorter than a second does not say: the app's 60 fps is assumed (or the
    smallest usual rate above every frame field), with a note."""
    parts = [tuple(int(g) for g in _TC.match(c).groups()[:4]) for c in codes]
    before = [parts[i - 1][3] for i in range(1, len(parts)) if parts[i][:3] != parts[i - 1][:3]]
    top = max(before) if before else max(p[3] for p in parts)
    usual = [r for r in TIMECODE_RATES if r > top]
    if before:
        return (usual[0] if usual else float(top + 1)), None
    rate = 60.0 if top < 60 else (usual[0] if usual else float(top + 1))
    return rate, (f"the timecode's rate is assumed {rate:g} fps (no second boundary in the "
                  "file; pass timecode_rate)")


def read_livelink(path, fps: float | None = None, timecode_rate: float | None = None,
                  head_units: str = "rad") -> LiveLinkCurves:
    """Read a Live Link Face CSV (and its variants: see the module's notes).

    ``fps``: the data's frame rate where the file cannot tell it (integer frames; default
    60, the app's). ``timecode_rate``: the timecode's rate (default: from the frame field
    before the seconds roll over, the smallest usual rate at least that; a file shorter than a
    second is taken at 60). ``head_units``: the unit of the file's angles (``rad`` or
    ``deg``); they are returned in radians."""
    p = os.fspath(path)
    try:
        with open(p, newline="", encoding="utf-8-sig") as fh:
            rows = [r for r in csv.reader(fh) if r and any(c.strip() for c in r)]
    except FileNotFoundError:
        raise JaxfaceError(f"curves: file not found: {p}") from None
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{p}: not a text file ({exc.reason})") from None
    if not rows:
        raise FileFormatError(f"{p}: empty; expected a Live Link Face header "
                              "'Timecode,BlendShapeCount,EyeBlinkLeft,...'")
    header = [c.strip() for c in rows[0]]
    if [h.lower() for h in header[:2]] != [h.lower() for h in HEADER[:2]]:
        raise FileFormatError(f"{p}: expected a Live Link Face header starting "
                              f"'Timecode,BlendShapeCount', got {','.join(header[:3])!r}")
    if len(rows) < 2:
        raise FileFormatError(f"{p}: a header but no frames")
    notes: list[str] = []
    canon = {n.lower(): n for n in (*LIVELINK_52, *ANGLES)}
    cols = header[2:]
    unknown = [c for c in cols if c.lower() not in canon]
    if unknown:
        notes.append(f"{len(unknown)} column(s) that are not Live Link Face's, kept as shapes: "
                     + ", ".join(unknown[:5]))
    names = [canon.get(c.lower(), c) for c in cols]
    width = len(header)
    bad = [i + 2 for i, r in enumerate(rows[1:]) if len(r) < width]
    if bad:
        raise FileFormatError(f"{p}: line {bad[0]} has fewer than the header's {width} columns")
    codes = [r[0].strip() for r in rows[1:]]
    try:
        vals = np.array([[float(v) for v in r[2:width]] for r in rows[1:]], np.float64)
    except ValueError as exc:
        raise FileFormatError(f"{p}: a value that is not a number ({exc})") from None
    try:
        count = int(float(rows[1][1]))
    except ValueError:
        count = None
    if count is not None and count not in (51, 52, 61):
        notes.append(f"BlendShapeCount {count} (Live Link Face writes 61)")
    if all(re.fullmatch(r"\d+", c) for c in codes):  # integer frame numbers
        fr = np.array([int(c) for c in codes], np.float64)
        rate = None
        fps = float(fps or 60.0)
        times, start = (fr - fr[0]) / fps, 0.0
    elif all(_TC.match(c) for c in codes):
        if timecode_rate:
            rate = float(timecode_rate)
        else:
            rate, note = _timecode_rate(codes)
            if note:
                notes.append(note)
        secs = np.array([parse_timecode(c, rate) for c in codes])
        secs = np.where(secs < secs[0] - 12 * 3600, secs + 86400, secs)  # past midnight
        start, times = float(secs[0]), secs - secs[0]
        steps = np.diff(times)
        if (steps <= 0).any():
            i = int(np.argmax(steps <= 0)) + 1
            raise FileFormatError(f"{p}: timecode goes back or repeats at line {i + 2} "
                                  f"({codes[i - 1]} then {codes[i]})")
        if fps is None and steps.size:
            fps = float(round(1.0 / np.median(steps), 3))
    else:
        bad_code = next(c for c in codes if not (_TC.match(c) or re.fullmatch(r"\d+", c)))
        raise FileFormatError(f"{p}: Timecode {bad_code!r}: expected HH:MM:SS:FF.mmm, "
                              "HH:MM:SS:FF or a frame number")
    if head_units not in ("rad", "deg"):
        raise JaxfaceError(f"head_units: expected 'rad' or 'deg', got {head_units!r}")
    idx = {n: i for i, n in enumerate(names)}
    shape_cols = [i for i, n in enumerate(names) if n not in ANGLES]

    def angles(group):
        if not all(n in idx for n in group):
            return None
        a = vals[:, [idx[n] for n in group]]
        return np.radians(a) if head_units == "deg" else a

    return LiveLinkCurves(
        weights=vals[:, shape_cols], names=tuple(names[i] for i in shape_cols), fps=fps,
        times=times, start_seconds=start, head=angles(ANGLES[:3]), eyes=angles(ANGLES[3:]),
        count=count, timecode_rate=rate, notes=notes)


def result_start_seconds(path) -> float:
    """The take's own start time (s) a result keeps (``/take`` attribute ``start_s``: the
    first value of a TRC or CSV Time column), 0 when it has none."""
    import h5py

    with h5py.File(os.fspath(path), "r") as f:
        v = f["take"].attrs.get("start_s", 0.0) if "take" in f else 0.0
    v = float(v)
    return v if np.isfinite(v) and v >= 0 else 0.0


def result_head_angles(path) -> np.ndarray | None:
    """(T, 3) head yaw, pitch, roll (radians, :func:`head_angles`) of a result whose take was
    stabilised (``/take/head_rotation_mesh``: the head pose in the mesh's axes, relative to the
    neutral frame); None when it was not stabilised."""
    import h5py

    with h5py.File(os.fspath(path), "r") as f:
        if "take/head_rotation_mesh" not in f:
            return None
        R = f["take/head_rotation_mesh"][()].astype(np.float64)
    return head_angles(R)
