"""Weight curves as CSV. jaxface's own layout (below) and Live Link Face's
(:mod:`jaxface.io.livelink`); :func:`load_curves` reads either.

jaxface's layout: ``frame,time_s,NAME,...``, one row per frame (frames from 0), one
column per shape, weights as solved (``%.6g``). With ``names="arkit"`` the columns are Apple
ARKit's 52 in Apple's order (:data:`jaxface.face.shapenames.ARKIT_52`), each the model's shape of
that name (:func:`jaxface.face.shapenames.name_map`); ARKit shapes the model lacks are written as 0
and reported."""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import FileFormatError, JaxfaceError
from .livelink import HEADER as LIVELINK_HEADER


def arkit_curves(weights, names):
    """(weights (T, 52), ARKit names, ARKit names the model lacks, model names unused)."""
    from ..face.shapenames import ARKIT_52, name_map

    Mx, missing, unused = name_map(names, ARKIT_52)
    return np.asarray(weights, np.float64) @ Mx.T, list(ARKIT_52), missing, unused


#: the first two header cells (lower case) of each curves layout
CURVES_HEADERS = {tuple(h.lower() for h in LIVELINK_HEADER[:2]): "livelink",
                  ("frame", "time_s"): "jaxface"}


def curves_format(header) -> str | None:
    """"livelink", "jaxface" or None (not curves) for a CSV header's cells."""
    return CURVES_HEADERS.get(tuple(str(c).strip().lower() for c in list(header)[:2]))


def file_curves_format(path) -> str | None:
    """:func:`curves_format` of a file's first line (None: not curves, or not readable)."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            return curves_format(fh.readline().split(","))
    except (OSError, UnicodeDecodeError):
        return None


def write_curves(path, weights, names, fps: float, convention: str = "model") -> dict:
    """Write ``weights`` (T, K) named ``names`` as CSV (atomically); returns what was written
    (``columns``, ``missing``: ARKit names the model lacks, ``unused``: model names without an
    ARKit column)."""
    from . import atomic_output

    w = np.asarray(weights, np.float64)
    names = [str(n) for n in names]
    if w.ndim != 2 or w.shape[1] != len(names):
        raise JaxfaceError(f"weights: expected (T, {len(names)}), got {w.shape}")
    info = {"convention": convention, "missing": [], "unused": []}
    if convention == "arkit":
        w, names, info["missing"], info["unused"] = arkit_curves(w, names)
    elif convention != "model":
        raise JaxfaceError(f"names: expected 'model' or 'arkit', got {convention!r}")
    with atomic_output(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        out.writerow(["frame", "time_s", *names])
        for t, row in enumerate(w):
            out.writerow([t, f"{t / fps:.6f}", *(f"{v:.6g}" for v in row)])
    info.update(columns=len(names), frames=int(w.shape[0]), path=os.fspath(path))
    return info


def read_curves(path) -> tuple[np.ndarray, tuple[str, ...], float | None]:
    """(weights (T, K), names, fps or None) of a curves CSV written by :func:`write_curves`."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows or rows[0][:2] != ["frame", "time_s"] or len(rows[0]) < 3:
        raise FileFormatError(f"{path}: expected a header 'frame,time_s,NAME,...'")
    try:
        a = np.array([[float(v) for v in r] for r in rows[1:] if r], np.float64)
    except ValueError as exc:
        raise FileFormatError(f"{path}: a value that is not a number ({exc})") from None
    if a.ndim != 2 or a.shape[1] != len(rows[0]):
        raise FileFormatError(f"{path}: rows must have {len(rows[0])} columns")
    fps = None
    if a.shape[0] > 1 and a[-1, 1] > a[0, 1]:  # over the whole take: time_s has 6 decimals
        fps = float(round((a.shape[0] - 1) / (a[-1, 1] - a[0, 1]), 3))
    return a[:, 2:], tuple(rows[0][2:]), fps


@dataclass
class Curves:
    """Weight curves read from a file: ``weights`` (T, K), their ``names``, ``fps`` (None: not
    known), ``head`` (T, 3) yaw/pitch/roll in radians where the file has them, and the file's
    ``format`` ("jaxface" or "livelink") and ``start_seconds``, a Live Link recording's first
    timecode (0 for jaxface's curves)."""

    weights: np.ndarray
    names: tuple[str, ...]
    fps: float | None
    head: np.ndarray | None = None
    format: str = "jaxface"
    notes: list = field(default_factory=list)
    start_seconds: float = 0.0


def load_curves(path, fps: float | None = None, head_units: str = "rad") -> Curves:
    """Weight curves from a CSV: jaxface's ``frame,time_s,NAME,...`` or a Live Link Face
    recording (``Timecode,BlendShapeCount,...``; ``fps`` and ``head_units`` as in
    :func:`jaxface.io.livelink.read_livelink`)."""
    from .livelink import read_livelink

    p = os.fspath(path)
    if not os.path.isfile(p):
        raise JaxfaceError(f"curves: file not found: {p}")
    if file_curves_format(p) == "livelink":
        c = read_livelink(p, fps=fps, head_units=head_units)
        return Curves(c.weights, c.names, c.fps, c.head, "livelink", c.notes, c.start_seconds)
    w, names, found = read_curves(p)
    return Curves(w, names, found if found is not None else fps)
