"""CSV takes.

Layouts read (detected from the header):

* **jaxface / generic wide**: a header row ``Frame,Time,NAME_X,NAME_Y,NAME_Z,...`` (also
  ``NAME.X``, ``NAME:X``, ``NAME X``, lower-case axes; ``Frame`` and/or ``Time`` optional).
  Separated by ``,``, ``;`` or tabs (detected). Empty cells and ``NA``/``NaN``/``null`` are
  missing. Other columns (a text ``Stimulustype``, ...) are ignored with a warning. Without a
  ``Time`` column the frame rate comes from ``fps=``.
* **OptiTrack Motive** export: metadata rows (``Format Version``, ``Export Frame Rate``,
  ``Length Units``), then rows ``Type`` (Marker/Rigid Body...), ``Name``, ``ID``, a row of
  ``Position``/``Rotation`` and the axis row ``Frame,Time (Seconds),X,Y,Z,...``. Only ``Marker``
  position columns are read; names are taken after the last ``:`` (``Actor:Chin`` -> ``Chin``).
* **Qualisys QTM** TSV-style export saved as CSV: ``MARKER_NAMES`` and ``FREQUENCY`` header rows
  followed by data rows of x, y, z per marker (tab or comma separated).

Units come from the file when it says (Motive ``Length Units``), else from ``units=``.
"""

from __future__ import annotations

import csv
import io
import os
import re

import numpy as np

from ..errors import FileFormatError, JaxfaceError, MissingInfoError
from ..take import Take
from ..units import normalize_unit
from .files import check_input, clean_coordinates, one_line

_AXIS = re.compile(r"^(.*?)[ _.:\-]?([XYZxyz])$")


MISSING_TOKENS = {"", "na", "n/a", "nan", "null", "none", "-"}


def _floats(cells, path, lineno):
    out = np.empty(len(cells))
    for i, c in enumerate(cells):
        c = c.strip()
        if c.lower() in MISSING_TOKENS:
            out[i] = np.nan
            continue
        try:
            out[i] = float(c)
        except ValueError:
            raise FileFormatError(f"{path}:{lineno}: not a number: {c!r}") from None
    return out


def read_csv(path: str | os.PathLike, units: str | None = None, fps: float | None = None
             ) -> Take:
    path = os.fspath(path)
    check_input(path, "take")
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            text = fh.read()
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({one_line(exc)})") from None
    if "\0" in text[:65536]:
        raise FileFormatError(f"{path}: a binary file, not a CSV file")
    if not text.strip():
        raise FileFormatError(f"{path}: empty file")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise JaxfaceError(f"fps: expected a frame rate > 0, got {fps!r}")
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    delim = max(("\t", ";", ","), key=first.count) if any(d in first for d in "\t;,") else ","
    try:
        rows = list(csv.reader(io.StringIO(text), delimiter=delim))
    except csv.Error as exc:
        raise FileFormatError(f"{path}: not a readable CSV file ({exc})") from None
    if not rows:
        raise FileFormatError(f"{path}: empty file")
    if rows and rows[0] and rows[0][0].strip() == "Format Version":
        return _read_motive(path, rows, units)
    if any(r and r[0].strip().upper() == "MARKER_NAMES" for r in rows[:20]):
        return _read_qualisys(path, rows, units, fps)
    return _read_wide(path, rows, units, fps)


def _read_wide(path, rows, units, fps):
    header = [h.strip() for h in rows[0]]
    frame_col = next((i for i, h in enumerate(header) if h.lower() in ("frame", "frame#")), None)
    time_col = next((i for i, h in enumerate(header)
                     if h.lower() in ("time", "time (seconds)", "time_s", "t")), None)
    names, cols, ignored = [], [], []
    for i, h in enumerate(header):
        if i in (frame_col, time_col):
            continue
        m = _AXIS.match(h)
        if not m or not m.group(1):
            ignored.append(h)
            continue
        name, ax = m.group(1), m.group(2).upper()
        if ax == "X":
            names.append(name)
            cols.append([i, None, None])
        else:
            if not names or names[-1] != name:
                raise FileFormatError(f"{path}:1: column {h!r} does not follow {name}_X")
            cols[-1]["XYZ".index(ax)] = i
    if not names:
        raise FileFormatError(f"{path}:1: no NAME_X, NAME_Y, NAME_Z columns")
    if ignored:
        import warnings

        warnings.warn(f"{path}: {len(ignored)} column(s) that are not marker coordinates were "
                      f"ignored: {', '.join(map(repr, ignored[:6]))}"
                      + (" ..." if len(ignored) > 6 else ""), stacklevel=3)
    if any(c is None for trip in cols for c in trip):
        bad = next(n for n, trip in zip(names, cols, strict=True) if None in trip)
        raise FileFormatError(f"{path}:1: marker {bad!r} lacks a Y or Z column")
    data = [(k + 2, r) for k, r in enumerate(rows[1:]) if any(c.strip() for c in r)]
    if not data:
        raise FileFormatError(f"{path}: no data rows")
    T, M = len(data), len(names)
    out = np.full((T, M, 3), np.nan, np.float64)
    times = []
    for t, (lineno, r) in enumerate(data):
        if len(r) < len(header):
            raise FileFormatError(f"{path}:{lineno}: {len(r)} cells, expected {len(header)} "
                                  "(truncated row?)")
        v = _floats([r[c] for trip in cols for c in trip], path, lineno)
        out[t] = v.reshape(M, 3)
        if time_col is not None:
            times.append(_floats([r[time_col]], path, lineno)[0])
    if fps is None:
        if len(times) >= 2 and np.all(np.isfinite(times)) and times[1] > times[0]:
            with np.errstate(divide="ignore"):
                fps = float(np.round(1.0 / np.median(np.diff(times)), 3))
        else:
            raise MissingInfoError(f"{path}: no Time column to take the frame rate from; "
                                   "pass fps=", "fps")
    if units is None:
        raise MissingInfoError(f"{path}: CSV has no units; pass units='mm' (or cm, m)", "units")
    units = normalize_unit(units, "units")
    if not (np.isfinite(fps) and fps > 0):
        raise FileFormatError(f"{path}: the Time column gives a frame rate of {fps:g}; "
                              "pass fps=")
    return Take(clean_coordinates(out, units, path), tuple(names), fps, units,
                {"source": path, "format": "csv"})


def _read_motive(path, rows, units):
    meta = rows[0]
    kv = {meta[i].strip(): meta[i + 1].strip() for i in range(0, len(meta) - 1, 2)}
    raw = kv.get("Export Frame Rate") or kv.get("Capture Frame Rate") or ""
    fps = _number(raw)
    if not (np.isfinite(fps) and fps > 0):
        raise FileFormatError(f"{path}:1: Motive 'Export Frame Rate' is {raw!r}, expected a "
                              "positive frame rate")
    u = kv.get("Length Units") or units
    if not u:
        raise MissingInfoError(f"{path}: Motive export has no 'Length Units'; pass units=",
                               "units")
    u = {"Millimeters": "mm", "Centimeters": "cm", "Meters": "m"}.get(u, u)
    hdr = next((k for k, r in enumerate(rows) if r and r[0].strip() == "Frame"), None)
    if hdr is None or hdr < 3:
        raise FileFormatError(f"{path}: Motive export lacks the 'Frame,Time,...' axis row")

    def labelled(label):
        for k in range(hdr - 1, -1, -1):
            r = rows[k]
            if r and label in (r[0].strip(), r[1].strip() if len(r) > 1 else ""):
                return r
        raise FileFormatError(f"{path}: Motive export lacks the {label!r} row")

    typ, name = labelled("Type"), labelled("Name")
    kind = rows[hdr - 1]
    axis = rows[hdr]
    width = len(axis)
    typ, name, kind = (r + [""] * (width - len(r)) for r in (typ, name, kind))
    names, cols = [], {}
    for c in range(2, len(axis)):
        if typ[c].strip() != "Marker" or kind[c].strip() != "Position":
            continue
        nm = name[c].strip().split(":")[-1]
        ax = axis[c].strip().upper()
        if ax not in ("X", "Y", "Z"):
            raise FileFormatError(f"{path}:{hdr + 1}: column {c + 1} of marker {nm!r} is "
                                  f"{axis[c]!r}, expected X, Y or Z")
        if nm not in cols:
            names.append(nm)
            cols[nm] = [None, None, None]
        cols[nm]["XYZ".index(ax)] = c
    if not names:
        raise FileFormatError(f"{path}: Motive export has no Marker position columns")
    lack = [n for n in names if None in cols[n]]
    if lack:
        raise FileFormatError(f"{path}: Motive marker {lack[0]!r} lacks an X, Y or Z column")
    data = [(k + 1, r) for k, r in enumerate(rows[hdr + 1 :], start=hdr + 1) if any(r)]
    if not data:
        raise FileFormatError(f"{path}: no data rows")
    out = np.full((len(data), len(names), 3), np.nan, np.float64)
    for t, (lineno, r) in enumerate(data):
        r = r + [""] * (len(axis) - len(r))
        out[t] = _floats([r[c] for n in names for c in cols[n]], path, lineno).reshape(-1, 3)
    u = normalize_unit(u, f"{path}: Length Units")
    return Take(clean_coordinates(out, u, path), tuple(names), fps, u,
                {"source": path, "format": "motive-csv"})


def _read_qualisys(path, rows, units, fps):
    names = freq = None
    start = None
    for k, r in enumerate(rows):
        key = r[0].strip().upper() if r else ""
        if key == "MARKER_NAMES":
            names = [c.strip() for c in r[1:] if c.strip()]
        elif key == "FREQUENCY":
            freq = _number(r[1] if len(r) > 1 else "")
            if not (np.isfinite(freq) and freq > 0):
                raise FileFormatError(f"{path}:{k + 1}: FREQUENCY is "
                                      f"{r[1] if len(r) > 1 else ''!r}, expected a positive "
                                      "frame rate")
        elif names is not None and r and _isnum(r[0]):
            start = k
            break
    if not names:
        raise FileFormatError(f"{path}: Qualisys export lacks MARKER_NAMES")
    fps = fps or freq
    if not fps:
        raise MissingInfoError(f"{path}: Qualisys export lacks FREQUENCY; pass fps=", "fps")
    if units is None:
        units = "mm"  # QTM exports millimetres
    data = [r for r in rows[start:] if any(c.strip() for c in r)] if start is not None else []
    if not data:
        raise FileFormatError(f"{path}: no data rows")
    M = len(names)
    out = np.full((len(data), M, 3), np.nan, np.float64)
    for t, r in enumerate(data):
        v = _floats(r[: 3 * M] + [""] * max(0, 3 * M - len(r)), path, start + t + 1)
        out[t] = v.reshape(M, 3)
    out[np.all(out == 0, axis=2)] = np.nan  # QTM writes 0,0,0 for a missing marker
    units = normalize_unit(units, "units")
    return Take(clean_coordinates(out, units, path), tuple(names), fps, units,
                {"source": path, "format": "qualisys-csv"})


def _number(s) -> float:
    try:
        return float(str(s).strip())
    except ValueError:
        return float("nan")


def _isnum(s):
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_csv(path, take: Take) -> None:
    """Write the generic wide layout: Frame, Time, NAME_X, NAME_Y, NAME_Z ... (9 digits)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["Frame", "Time"] + [f"{n}_{a}" for n in take.names for a in "XYZ"])
        for t in range(take.n_frames):
            vals = ["" if np.isnan(v) else f"{v:.9g}" for v in take.markers[t].ravel()]
            w.writerow([t + 1, f"{t / take.fps:.9g}"] + vals)
