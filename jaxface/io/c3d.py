"""C3D reader/writer via ezc3d: POINT labels, units and rate; residual < 0 or NaN -> missing.

Analog data is ignored.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import FileFormatError, MissingInfoError
from ..take import Take
from ..units import normalize_unit


def _ezc3d():
    try:
        import ezc3d
    except ImportError:  # pragma: no cover - a dependency
        raise FileFormatError("C3D needs the ezc3d package (pip install ezc3d)") from None
    return ezc3d


def read_c3d(path: str | os.PathLike, units: str | None = None) -> Take:
    path = os.fspath(path)
    ezc3d = _ezc3d()
    try:
        c = ezc3d.c3d(path)
    except Exception as exc:  # noqa: BLE001 - ezc3d raises plain RuntimeErrors
        raise FileFormatError(f"{path}: not a readable C3D file ({exc})") from None
    pt = c["parameters"].get("POINT", {})
    labels = list(pt.get("LABELS", {}).get("value", []))
    pts = np.asarray(c["data"]["points"])
    n = pts.shape[1] if pts.ndim == 3 else 0
    if n == 0:
        raise FileFormatError(f"{path}: the C3D file holds no 3-D points")
    if len(labels) < n:
        # labels beyond 255 continue in LABELS2, LABELS3, ...
        k = 2
        while len(labels) < n and f"LABELS{k}" in pt:
            labels += list(pt[f"LABELS{k}"]["value"])
            k += 1
    labels = [str(s).strip() for s in labels[:n]]
    if len(labels) < n or any(not s for s in labels):
        raise FileFormatError(
            f"{path}: the C3D file has {n} points but {sum(bool(s) for s in labels)} labels "
            "(POINT:LABELS); unlabelled points cannot be matched to a rig"
        )
    unit = units or (pt.get("UNITS", {}).get("value", [""]) or [""])[0]
    if not unit:
        raise MissingInfoError(f"{path}: no POINT:UNITS; pass units='mm' (or cm, m)", "units")
    unit = normalize_unit(str(unit).strip(), f"{path}: POINT:UNITS")
    rate = pt.get("RATE", {}).get("value", [0])
    fps = float(rate[0]) if len(rate) else 0.0
    if not fps > 0:
        raise FileFormatError(f"{path}: POINT:RATE is {rate!r}, expected a positive frame rate")
    xyz = pts[:3].transpose(2, 1, 0).astype(np.float32)  # (T, M, 3)
    res = c["data"].get("meta_points", {}).get("residuals")
    if res is not None and np.size(res):
        r = np.asarray(res)[0].T  # (T, M)
        xyz[(r < 0) | np.isnan(r)] = np.nan
    return Take(xyz, tuple(labels), fps, unit, {"source": path, "format": "c3d"})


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
    c.write(os.fspath(path))
