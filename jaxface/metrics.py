"""Error metrics against dense ground truth (in millimetres)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .errors import JaxfaceError
from .units import scale_factor


def covered_mask(vertices, control_points, radius_mm: float = 15.0, units: str = "cm"):
    """Vertices within ``radius_mm`` of some control point (the 'covered face')."""
    r = radius_mm * scale_factor("mm", units)
    d, _ = cKDTree(np.asarray(control_points)).query(np.asarray(vertices))
    return d <= r


def vertex_errors(result, truth, units: str = "cm") -> np.ndarray:
    """Per-frame, per-vertex distance (T, V) in mm."""
    result = np.asarray(result)
    truth = np.asarray(truth)
    if result.shape != truth.shape:
        raise JaxfaceError(
            f"truth: expected the result's shape {result.shape} (frames, vertices, 3), "
            f"got {truth.shape}"
        )
    e = np.linalg.norm(result.astype(np.float64) - truth.astype(np.float64), axis=-1)
    return e * scale_factor(units, "mm")


def summarize(err_mm: np.ndarray, mask=None) -> dict:
    """mean / RMS / p95 / max of per-vertex errors (over all frames), optionally masked."""
    e = err_mm if mask is None else err_mm[..., mask]
    e = e.ravel()
    if e.size == 0:
        return {"mean": float("nan"), "rms": float("nan"), "p95": float("nan"),
                "max": float("nan"), "n": 0}
    return {
        "mean": float(e.mean()),
        "rms": float(np.sqrt((e**2).mean())),
        "p95": float(np.percentile(e, 95)),
        "max": float(e.max()),
        "n": int(e.size),
    }
