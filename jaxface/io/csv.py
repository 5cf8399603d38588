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
import itertools
import os
import re

import numpy as np

from ..capture.take import Take
from ..errors import FileFormatError, JaxfaceError, MissingInfoError
from ..units import normalize_unit
from ..utils.files import check_input, clean_coordinates, one_line, refuse_binary

_AXIS = re.compile(r"^(.*?)[ _.:\-]?([XYZxyz])$")
#: a unit after a column name: ``Chin_X (mm)`` or ``Chin_X [mm]`` (what write_csv writes)
_UNIT = re.compile(r"^(.*?)\s*[(\[]\s*([A-Za-z]+)\s*[)\]]$")


MISSING_TOKENS = {"", "na", "n/a", "nan", "null", "none", "-"}


def _floats(cells, path, lineno):
    try:  # every cell a number: numpy parses them in one call
        out = np.array(cells, dtype=np.float64)
        if not np.isnan(out).any():  # 'nan'-like tokens go the careful way
            return out
    except ValueError:
        pass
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
    refuse_binary(path, "take", "a CSV file")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise JaxfaceError(f"fps: expected a frame rate > 0, got {fps!r}")
    try:  # rows read from the file one by one: memory stays near the take's own size
        with open(path, encoding="utf-8-sig", errors="replace", newline="") as fh:
            first = next((ln for ln in fh if ln.strip()), "")
            if not first:
                raise FileFormatError(f"{path}: empty file")
            delim = (max(("\t", ";", ","), key=first.count) if any(d in first for d in "\t;,")
                     else ",")
            fh.seek(0)
            rows = _Rows(csv.reader(fh, delimiter=delim), path)
            if not rows.head:
                raise FileFormatError(f"{path}: empty file")
            if rows.head[0] and rows.head[0][0].strip() == "Format Version":
                return _read_motive(path, rows, units)
            if any(r and r[0].strip().upper() == "MARKER_NAMES" for r in rows.head[:20]):
                return _read_qualisys(path, rows, units, fps)
            return _read_wide(path, rows, units, fps)
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({one_line(exc)})") from None


class _Rows:
    """The rows of a CSV file: the first ``HEAD`` kept for the header, the rest read one by one
    (a list of every cell as a Python string takes 25 times the file's size)."""

    HEAD = 64

    def __init__(self, reader, path):
        self.path = path
        self._it = reader
        self.head = []
        for r in self._guard(reader):
            self.head.append(r)
            if len(self.head) == self.HEAD:
                break

    def _guard(self, it):
        try:
            yield from it
        except csv.Error as exc:
            raise FileFormatError(f"{self.path}: not a readable CSV file ({exc})") from None

    def __getitem__(self, k):
        return self.head[k]

    def tail(self, start: int):
        """(1-based line number, row) of every row from index ``start`` on, read once."""
        for k in range(start, len(self.head)):
            yield k + 1, self.head[k]
        k = max(start, len(self.head))
        for r in self._guard(self._it):
            yield k + 1, r
            k += 1


def _read_wide(path, rows, units, fps):
    header = [h.strip() for h in rows[0]]
    frame_col = next((i for i, h in enumerate(header) if h.lower() in ("frame", "frame#")), None)
    time_col = next((i for i, h in enumerate(header)
                     if h.lower() in ("time", "time (seconds)", "time (s)", "time_s", "t")), None)
    names, cols, ignored, said = [], [], [], set()
    for i, h in enumerate(header):
        if i in (frame_col, time_col):
            continue
        u = _UNIT.match(h)
        if u and _AXIS.match(u.group(1)):
            h = u.group(1)
            said.add(u.group(2))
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
                raise FileFormatError(f"{path}:1: column {h!r} does not follow {name + '_X'!r}")
            cols[-1]["XYZ".index(ax)] = i
    if not names:
        from .curves import curves_format

        fmt = curves_format(header)
        if fmt is not None:
            kind = ("Live Link Face weight curves" if fmt == "livelink"
                    else "weight curves (jaxface solve --curves)")
            raise FileFormatError(f"{path}: {kind}, not a take of marker positions; "
                                  "jaxface retarget and jaxface.load_curves read it")
        raise FileFormatError(f"{path}:1: no NAME_X, NAME_Y, NAME_Z columns")
    if ignored:
        import warnings

        warnings.warn(f"{path}: {len(ignored)} column(s) that are not marker coordinates were "
                      f"ignored: {', '.join(map(repr, ignored[:6]))}"
                      + (" ..." if len(ignored) > 6 else ""), stacklevel=3)
    if any(c is None for trip in cols for c in trip):
        bad = next(n for n, trip in zip(names, cols, strict=True) if None in trip)
        raise FileFormatError(f"{path}:1: marker {bad!r} lacks a Y or Z column")
    M = len(names)
    frames, times = [], []
    for lineno, r in rows.tail(1):
        if not any(c.strip() for c in r):
            continue
        if len(r) < len(header):
            raise FileFormatError(f"{path}:{lineno}: {len(r)} cells, expected {len(header)} "
                                  "(truncated row?)")
        frames.append(_floats([r[c] for trip in cols for c in trip], path, lineno))
        if time_col is not None:
            times.append(_floats([r[time_col]], path, lineno)[0])
    if not frames:
        raise FileFormatError(f"{path}: no data rows")
    out = np.stack(frames).reshape(len(frames), M, 3)
    del frames
    if fps is None:
        if len(times) >= 2 and np.all(np.isfinite(times)) and times[1] > times[0]:
            with np.errstate(divide="ignore"):
                fps = float(np.round(1.0 / np.median(np.diff(times)), 3))
        else:
            raise MissingInfoError(f"{path}: no Time column to take the frame rate from; "
                                   "pass fps=", "fps")
    if len(said) > 1:
        raise FileFormatError(f"{path}:1: the columns give different units: "
                              f"{', '.join(sorted(said))}")
    if said:  # the file says; units= (the CLI's --units) then relabels, see io.takes.read_take
        units = normalize_unit(said.pop(), f"{path}:1: column unit")
    if units is None:
        raise MissingInfoError(f"{path}: CSV has no units; pass units='mm' (or cm, m)", "units")
    units = normalize_unit(units, "units")
    if not (np.isfinite(fps) and fps > 0):
        raise FileFormatError(f"{path}: the Time column gives a frame rate of {fps:g}; "
                              "pass fps=")
    meta = {"source": path, "format": "csv"}
    if len(times) == len(out):
        meta["times"] = np.asarray(times, np.float64)
    return Take(clean_coordinates(out, units, path), tuple(names), fps, units, meta)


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
    hdr = next((k for k, r in enumerate(rows.head) if r and r[0].strip() == "Frame"), None)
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
    frames = []
    for lineno, r in rows.tail(hdr + 1):
        if not any(r):
            continue
        r = r + [""] * (len(axis) - len(r))
        frames.append(_floats([r[c] for n in names for c in cols[n]], path, lineno))
    if not frames:
        raise FileFormatError(f"{path}: no data rows")
    out = np.stack(frames).reshape(len(frames), len(names), 3)
    del frames
    u = normalize_unit(u, f"{path}: Length Units")
    return Take(clean_coordinates(out, u, path), tuple(names), fps, u,
                {"source": path, "format": "motive-csv"})


def _read_qualisys(path, rows, units, fps):
    names = freq = None
    data = rows.tail(0)
    first = None
    for lineno, r in data:
        key = r[0].strip().upper() if r else ""
        if key == "MARKER_NAMES":
            names = [c.strip() for c in r[1:] if c.strip()]
        elif key == "FREQUENCY":
            freq = _number(r[1] if len(r) > 1 else "")
            if not (np.isfinite(freq) and freq > 0):
                raise FileFormatError(f"{path}:{lineno}: FREQUENCY is "
                                      f"{r[1] if len(r) > 1 else ''!r}, expected a positive "
                                      "frame rate")
        elif names is not None and r and _isnum(r[0]):
            first = (lineno, r)
            break
    if not names:
        raise FileFormatError(f"{path}: Qualisys export lacks MARKER_NAMES")
    fps = fps or freq
    if not fps:
        raise MissingInfoError(f"{path}: Qualisys export lacks FREQUENCY; pass fps=", "fps")
    if units is None:
        units = "mm"  # QTM exports millimetres
    M = len(names)
    frames = []
    if first is not None:
        for lineno, r in itertools.chain([first], data):
            if not any(c.strip() for c in r):
                continue
            frames.append(_floats(r[: 3 * M] + [""] * max(0, 3 * M - len(r)), path, lineno))
    if not frames:
        raise FileFormatError(f"{path}: no data rows")
    out = np.stack(frames).reshape(len(frames), M, 3)
    del frames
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
    """Write the generic wide layout: ``Frame, Time (s), NAME_X (mm), NAME_Y (mm), ...`` with
    the take's units in the header, frames numbered from 0 (9 significant digits; gaps empty)."""
    u = take.units
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["Frame", "Time (s)"] + [f"{n}_{a} ({u})" for n in take.names for a in "XYZ"])
        for t in range(take.n_frames):
            vals = ["" if np.isnan(v) else f"{v:.9g}" for v in take.markers[t].ravel()]
            w.writerow([t, f"{t / take.fps:.9g}"] + vals)
