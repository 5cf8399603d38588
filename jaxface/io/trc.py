"""TRC (OpenSim / Motion Analysis, PathFileType 4) reader and writer. Empty cells are NaN."""

from __future__ import annotations

import os

import numpy as np

from ..capture.take import Take
from ..errors import FileFormatError, MissingInfoError
from ..units import normalize_unit
from ..utils.files import check_input, clean_coordinates, one_line, refuse_binary


def read_trc(path: str | os.PathLike, units: str | None = None) -> Take:
    """Read a TRC file. ``units``: the units where the header has no Units entry (to read the
    numbers as other units than the header's, see :func:`jaxface.io.takes.read_take`)."""
    path = os.fspath(path)
    check_input(path, "take")
    refuse_binary(path, "take", "a TRC file")
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read()
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({one_line(exc)})") from None
    lines = text.splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise FileFormatError(
            f"{path}: not a TRC file (expected 'PathFileType' on line 1 and a 5-line header)"
        )
    keys = lines[1].split("\t")
    vals = lines[2].split("\t")
    if len(vals) < len(keys):
        raise FileFormatError(f"{path}:3: header has {len(vals)} values for {len(keys)} keys")
    header = {k.strip(): v.strip() for k, v in zip(keys, vals, strict=False)}
    try:
        fps = float(header.get("DataRate") or header.get("CameraRate"))
        n_frames = int(header["NumFrames"])
        n_markers = int(header["NumMarkers"])
    except (KeyError, TypeError, ValueError):
        raise FileFormatError(
            f"{path}:2-3: header needs DataRate, NumFrames and NumMarkers, got {header}"
        ) from None
    unit = header.get("Units", "") or units
    if not unit:
        raise MissingInfoError(f"{path}: header has no Units; pass units='mm' (or cm, m)",
                               "units")
    unit = normalize_unit(unit, f"{path}: Units")
    cells = lines[3].split("\t")
    if len(cells) < 2 or cells[0].strip() != "Frame#":
        raise FileFormatError(f"{path}:4: expected 'Frame#<TAB>Time<TAB>names...'")
    names = [c.strip() for c in cells[2:] if c.strip()]
    if len(names) != n_markers:
        raise FileFormatError(
            f"{path}:4: header says NumMarkers={n_markers}, line 4 names {len(names)} markers"
        )
    data_lines = [(i + 1, ln) for i, ln in enumerate(lines[5:], start=5) if ln.strip()]
    ncol = 2 + 3 * n_markers
    if n_markers <= 0:
        raise FileFormatError(f"{path}:3: NumMarkers is {n_markers}, expected at least 1")
    markers = np.full((len(data_lines), n_markers, 3), np.nan, np.float64)
    times = np.full(len(data_lines), np.nan)
    for row, (lineno, ln) in enumerate(data_lines):
        parts = ln.split("\t")
        if len(parts) > ncol and any(p.strip() for p in parts[ncol:]):
            raise FileFormatError(
                f"{path}:{lineno}: {len(parts)} columns, expected {ncol} (frame, time, xyz each)"
            )
        if len(parts) < 2:
            raise FileFormatError(f"{path}:{lineno}: truncated data row")
        if row == len(data_lines) - 1 and len(parts) < ncol and not text.endswith("\n"):
            raise FileFormatError(
                f"{path}:{lineno}: the last row has {len(parts)} of {ncol} columns and no line "
                "end (truncated file?)")
        parts = parts[:ncol] + [""] * (ncol - len(parts))
        try:
            try:  # numpy parses a row of numbers in one call; empty cells (gaps) need the loop
                vals = np.array(parts[2:], np.float64)
            except ValueError:
                vals = np.array([float(p) if p.strip() else np.nan for p in parts[2:]],
                                np.float64)
        except ValueError:
            bad = next(p for p in parts[2:] if p.strip() and not _isfloat(p))
            raise FileFormatError(f"{path}:{lineno}: not a number: {bad!r}") from None
        markers[row] = vals.reshape(n_markers, 3)
        if _isfloat(parts[1]):
            times[row] = float(parts[1])
    if len(data_lines) != n_frames:
        raise FileFormatError(
            f"{path}: header says NumFrames={n_frames} but the file holds {len(data_lines)} "
            "data rows (truncated file?)"
        )
    if n_frames == 0:
        raise FileFormatError(f"{path}: no data rows")
    if not (np.isfinite(fps) and fps > 0):
        raise FileFormatError(f"{path}:3: DataRate is {fps:g}, expected a positive frame rate")
    markers = clean_coordinates(markers, unit, path)
    meta = {"source": path, "format": "trc"}
    if np.isfinite(times).all():
        meta["times"] = times  # the Time column, for jaxface check
    return Take(markers, tuple(names), fps, unit, meta)


def _isfloat(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_trc(path: str | os.PathLike, take: Take, name: str | None = None) -> None:
    """Write ``take`` as TRC (NaN written as empty cells). Numbers use 9 significant digits,
    enough to round-trip float32 exactly. The Time column is the take's own clock where it
    has one (``meta["times"]``, read from a TRC or CSV: a cut keeps its place), else
    frame / fps from 0."""
    path = os.fspath(path)
    T, M, _ = take.markers.shape
    times = take.clock()  # the take's own clock (a cut keeps its place)
    if times is None:
        times = np.arange(T) / take.fps
    start = int(round(times[0] * take.fps)) + 1 if T else 1
    with open(path, "w") as fh:
        fh.write(f"PathFileType\t4\t(X/Y/Z)\t{name or os.path.basename(path)}\n")
        fh.write(
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t"
            "OrigDataStartFrame\tOrigNumFrames\n"
        )
        fh.write(f"{take.fps:g}\t{take.fps:g}\t{T}\t{M}\t{take.units}\t{take.fps:g}\t{start}\t"
                 f"{T}\n")
        fh.write("Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in take.names) + "\n")
        fh.write("\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, M + 1)) + "\n\n")
        row = "%d\t%.6f" + "\t%.9g" * (3 * M) + "\n"  # NaN formats as nan: an empty cell
        vals = take.markers.reshape(T, 3 * M).astype(np.float64)
        for a in range(0, T, 1024):  # a block of rows formatted at once
            b = min(T, a + 1024)
            cols = np.column_stack([np.arange(a + 1, b + 1), times[a:b], vals[a:b]])
            text = (row * (b - a)) % tuple(cols.ravel().tolist())  # %d takes the float frame
            fh.write(text.replace("\tnan", "\t"))
