"""Error metrics against dense ground truth (in millimetres)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import JaxfaceError
from ..units import scale_factor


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


def edge_list(adjacency) -> tuple[np.ndarray, np.ndarray]:
    """Each undirected edge of a symmetric adjacency once: (i, j) with i < j."""
    import scipy.sparse as sp

    A = sp.triu(adjacency, k=1).tocoo()
    return A.row, A.col


def border_steps(adjacency, labels, displacement, names=None, reference=None) -> dict:
    """Largest step (mesh units) across each region border, over all frames.

    ``adjacency``: a symmetric sparse matrix, or its :func:`edge_list`.
    ``displacement`` (T,V,3) or (V,3): vertex motion; ``labels`` (V,) region of each vertex. The
    step of an edge (i, j) is ``|(u_i - u_j) - (r_i - r_j)|`` with ``r`` a smooth reference motion
    (e.g. the global RBF; zero when not given), so genuine motion gradients do not count as steps.
    Edges inside one region give the ``"interior"`` value (its 99th percentile and max).
    """
    u = np.asarray(displacement, np.float64)
    if u.ndim == 2:
        u = u[None]
    if reference is not None:
        r = np.asarray(reference, np.float64)
        u = u - (r if r.ndim == 3 else r[None])
    if isinstance(adjacency, tuple):  # precomputed (i, j) edge list
        i, j = adjacency
    else:
        i, j = edge_list(adjacency)
    step = np.linalg.norm(u[:, i] - u[:, j], axis=-1).max(axis=0)  # (E,)
    li, lj = labels[i], labels[j]
    out = {}
    inner = li == lj
    if inner.any():
        out["interior"] = {"p99": float(np.percentile(step[inner], 99)),
                           "max": float(step[inner].max())}
    for a, b in sorted({tuple(sorted((int(x), int(y)))) for x, y in zip(li[~inner], lj[~inner],
                                                                        strict=True)}):
        m = ((li == a) & (lj == b)) | ((li == b) & (lj == a))
        key = f"{names[a]}|{names[b]}" if names is not None else f"{a}|{b}"
        out[key] = float(step[m].max())
    return out
