"""C3D reader/writer via ezc3d: POINT labels, units and rate; residual < 0 or NaN -> missing.

Analog data is ignored.
"""

from __future__ import annotations

import os
import struct

import numpy as np

from ..capture.take import Take
from ..errors import FileFormatError, MissingInfoError
from ..units import normalize_unit
from ..utils.files import check_elements, check_input, clean_coordinates, read_in_child


def _ezc3d():
    try:
        import ezc3d
    except ImportError:  # pragma: no cover - a dependency
        raise FileFormatError("C3D needs the ezc3d package (pip install ezc3d)") from None
    return ezc3d


def c3d_header_frames(path: str) -> int:
    """The frames a C3D file's 512-byte header declares (last - first + 1), after checking
    that the file holds the 3-D and analog data they take."""
    return c3d_header(path)[0]


def c3d_header(path: str) -> tuple[int, float | None]:
    """(frames, frame rate) a C3D file's 512-byte header declares, the frames checked as
    :func:`c3d_header_frames` does; the rate is None where the header's float is DEC's or
    not a positive number."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(512)
        if len(head) < 512 or head[1] != 0x50:
            raise FileFormatError(f"{path}: not a C3D file (no 512-byte header with key 0x50)")
        pblock = head[0]
        fh.seek(max(0, pblock - 1) * 512)
        ph = fh.read(4)
    proc = ph[3] if len(ph) == 4 else 84
    if proc == 86:
        order = ">"  # MIPS / SGI
    elif proc in (83, 84, 85):
        order = "<"  # Intel (DEC floats differ, but the integers read alike)
    else:
        raise FileFormatError(f"{path}: C3D parameter section has processor type {proc}, "
                              "expected 84 (Intel), 85 (DEC) or 86 (MIPS)")
    n, analog, first, last = struct.unpack(order + "hHHH", head[2:10])
    (scale,) = struct.unpack(order + "f", head[12:16])
    (data_block,) = struct.unpack(order + "H", head[16:18])
    if proc == 85:
        scale = -1.0 if head[15 if order == "<" else 12] & 0x80 else 1.0
    if n < 0:
        raise FileFormatError(f"{path}: C3D header declares {n} points")
    frames = max(0, last - first + 1)
    word = 4 if scale < 0 else 2
    data_start = max(0, data_block - 1) * 512
    data_bytes = frames * (n * 4 + analog) * word
    if data_start + data_bytes > size:
        have = (size - data_start) // max(1, (n * 4 + analog) * word)
        raise FileFormatError(
            f"{path}: truncated C3D file: its header declares {frames} frames of {n} points "
            f"({data_start + data_bytes:,} bytes), the file has {size:,} bytes "
            f"(about {max(0, have)} frames)")
    check_elements((frames, n, 4), 8, f"{path}: C3D")
    rate = None if proc == 85 else struct.unpack(order + "f", head[20:24])[0]
    return frames, (float(rate) if rate is not None and rate > 0 else None)


#: run in a child process (ezc3d crashes on some corrupt files); saves what read_c3d needs
_CHILD = r"""
import sys
import numpy as np
import ezc3d
c = ezc3d.c3d(sys.argv[1])
pt = c["parameters"].get("POINT", {})
labels = list(pt.get("LABELS", {}).get("value", []))
pts = np.asarray(c["data"]["points"], np.float64)
n = pts.shape[1] if pts.ndim == 3 else 0
k = 2
while len(labels) < n and f"LABELS{k}" in pt:  # labels beyond 255 go on in LABELS2, ...
    labels += list(pt[f"LABELS{k}"]["value"])
    k += 1
units = (pt.get("UNITS", {}).get("value", [""]) or [""])[0]
rate = np.atleast_1d(np.asarray(pt.get("RATE", {}).get("value", [0]), np.float64)).ravel()
res = c["data"].get("meta_points", {}).get("residuals")
res = np.zeros(0) if res is None else np.asarray(res, np.float64)
first = float(c["header"]["points"].get("first_frame", 0))  # 0-based
start = c["parameters"].get("TRIAL", {}).get("ACTUAL_START_FIELD", {}).get("value")
if start is not None and len(start) >= 2:  # 1-based, two 16-bit words: takes past 65,535
    first = float(start[0]) + 65536.0 * float(start[1]) - 1.0
np.savez(sys.argv[2], points=pts, labels=np.array([str(s) for s in labels], dtype=str),
         units=np.array(str(units)), rate=rate, residuals=res, first=np.float64(first))
"""


def read_c3d(path: str | os.PathLike, units: str | None = None) -> Take:
    path = os.fspath(path)
    check_input(path, "take")
    _ezc3d()  # a clear message when the package is missing
    declared = c3d_header_frames(path)
    # a corrupt parameter section can send ezc3d into endless recursion: bounded by a timeout
    z = read_in_child(_CHILD, path, "C3D file", timeout=30.0 + os.path.getsize(path) / 1e7)
    pts, labels = z["points"], [str(x) for x in z["labels"]]
    n = pts.shape[1] if pts.ndim == 3 else 0
    if n == 0:
        raise FileFormatError(f"{path}: the C3D file holds no 3-D points")
    labels = [s.strip() for s in labels[:n]]
    labels += [""] * (n - len(labels))
    blank = [i for i, s in enumerate(labels) if not s]
    if blank:  # unlabelled point slots: named, for jaxface label
        import warnings

        have = set(labels)
        for i in blank:
            name, k = f"Unlabeled {i + 1}", 1
            while name in have:
                name, k = f"Unlabeled {i + 1}.{k}", k + 1
            labels[i] = name
            have.add(name)
        warnings.warn(f"{path}: {len(blank)} of {n} point slots have no label (POINT:LABELS); "
                      "they are named 'Unlabeled N' (jaxface label names them after a "
                      "labelled take)", stacklevel=2)
    unit = str(z["units"]).strip() or units  # units=: where the file has none
    if not unit:
        raise MissingInfoError(f"{path}: no POINT:UNITS; pass units='mm' (or cm, m)", "units")
    unit = normalize_unit(str(unit).strip(), f"{path}: POINT:UNITS")
    rate = [float(x) for x in z["rate"]]
    fps = float(rate[0]) if len(rate) else 0.0
    if not (np.isfinite(fps) and fps > 0):
        raise FileFormatError(f"{path}: POINT:RATE is {rate!r}, expected a positive frame rate")
    if pts.shape[2] < declared:
        raise FileFormatError(f"{path}: truncated C3D file: its header declares "
                              f"{declared} frames, {pts.shape[2]} could be read")
    if pts.shape[2] == 0:
        raise FileFormatError(f"{path}: the C3D file holds no frames")
    if len(set(labels)) < len(labels):
        dup = sorted({s for s in labels if labels.count(s) > 1})
        raise FileFormatError(f"{path}: POINT:LABELS names {dup} more than once")
    xyz = pts[:3].transpose(2, 1, 0).astype(np.float64)  # (T, M, 3)
    res = z["residuals"]
    if res.size and res.size % (n * pts.shape[2]) == 0:
        r = res.reshape(-1, n, pts.shape[2])[0].T  # (T, M)
        xyz[(r < 0) | np.isnan(r)] = np.nan
    xyz = clean_coordinates(xyz, unit, path)
    meta = {"source": path, "format": "c3d"}
    first = float(z["first"])  # 0-based
    if np.isfinite(first) and first >= 1:  # a cut of a longer capture keeps its own clock
        meta["times"] = (first + np.arange(xyz.shape[0])) / fps
    return Take(xyz, tuple(labels), fps, unit, meta)


def write_c3d(path: str | os.PathLike, take: Take) -> None:
    ezc3d = _ezc3d()
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(take.fps)]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(take.names)
    T, M, _ = take.markers.shape
    p = np.ones((4, M, T))
    p[:3] = take.markers.transpose(2, 1, 0)
    c["data"]["points"] = p
    c.add_parameter("POINT", "UNITS", take.units)
    clock = take.clock()
    first = int(round(clock[0] * take.fps)) if clock is not None else 0
    if first > 0:  # the take's own clock: its first frame's number (0-based here)
        if first + T <= 65535:
            c["header"]["points"]["first_frame"] = first
        c.add_parameter("TRIAL", "ACTUAL_START_FIELD", [(first + 1) % 65536, (first + 1) // 65536])
    c.write(os.fspath(path))
