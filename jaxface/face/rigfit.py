"""Rig fitting: from a take's neutral markers and a few named landmarks to a full marker rig.

1. Umeyama similarity from the landmark markers (neutral frame) to their mesh vertices.
2. Every marker is projected onto the closest point of the mesh surface (triangle + barycentric).
3. ICP-style refinement: refit the similarity to all markers (landmarks to their vertices, the
   others to their projections) and project again, until it settles.
The rig anchors each marker (landmarks too) at its projection on a triangle of the
triangulated faces, with a report of each marker's distance to the surface
in mm; markers farther than ``suspect_mm`` are listed as suspect.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..capture.rigid import umeyama
from ..capture.take import Take
from ..errors import JaxfaceError
from ..units import scale_factor
from .mesh import Mesh
from .rig import Rig


def closest_point_triangles(p, a, b, c):
    """Closest points of p (N,3) on triangles (a, b, c) (N,3 each): (points, bary (N,3))."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = (ab * ap).sum(-1)
    d2 = (ac * ap).sum(-1)
    bp = p - b
    d3 = (ab * bp).sum(-1)
    d4 = (ac * bp).sum(-1)
    cp = p - c
    d5 = (ab * cp).sum(-1)
    d6 = (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v = vb / denom
        w = vc / denom
        bary = np.stack([1 - v - w, v, w], -1)
        # regions outside the face (Ericson, Real-Time Collision Detection 5.1.5)
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    conds = [
        ((d1 <= 0) & (d2 <= 0), lambda: np.stack([np.ones_like(d1), 0 * d1, 0 * d1], -1)),
        ((d3 >= 0) & (d4 <= d3), lambda: np.stack([0 * d1, np.ones_like(d1), 0 * d1], -1)),
        ((d6 >= 0) & (d5 <= d6), lambda: np.stack([0 * d1, 0 * d1, np.ones_like(d1)], -1)),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: np.stack([1 - t_ab, t_ab, 0 * d1], -1)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: np.stack([1 - t_ac, 0 * d1, t_ac], -1)),
        ((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),
         lambda: np.stack([0 * d1, 1 - t_bc, t_bc], -1)),
    ]
    done = np.zeros(len(p), bool)
    for cond, val in conds:
        m = cond & ~done
        if m.any():
            bary[m] = val()[m]
            done |= m
    bary = np.nan_to_num(bary, nan=1.0 / 3)
    pts = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return pts, bary


def project_to_mesh(points, mesh: Mesh, k: int = 24):
    """Closest surface points: (triangle index (N,), bary (N,3), point (N,3), distance (N,))."""
    X = mesh.vertices
    tri = mesh.triangles
    cen = X[tri].mean(axis=1)
    tree = cKDTree(cen)
    p = np.asarray(points, np.float64)
    k = min(k, len(tri))
    _, cand = tree.query(p, k=k)
    cand = cand.reshape(len(p), k)
    best_d = np.full(len(p), np.inf)
    best_t = np.zeros(len(p), np.int64)
    best_b = np.zeros((len(p), 3))
    best_q = np.zeros((len(p), 3))
    for j in range(k):
        t = cand[:, j]
        q, b = closest_point_triangles(p, X[tri[t, 0]], X[tri[t, 1]], X[tri[t, 2]])
        d = np.linalg.norm(q - p, axis=1)
        better = d < best_d
        best_d[better], best_t[better] = d[better], t[better]
        best_b[better], best_q[better] = b[better], q[better]
    return best_t, best_b, best_q, best_d


def fit_rig(mesh: Mesh, take: Take, landmarks: dict[str, int], *, mesh_units: str = "cm",
            neutral_frame: int = 0, iterations: int = 20, suspect_mm: float = 5.0,
            markers=None) -> tuple[Rig, dict]:
    """Fit a rig for ``take``'s markers on ``mesh`` from a few named landmark vertices."""
    if not isinstance(landmarks, dict) or len(landmarks) < 4:
        raise JaxfaceError(
            f"landmarks: expected at least 4 marker name -> vertex index pairs, got "
            f"{len(landmarks) if isinstance(landmarks, dict) else landmarks!r}"
        )
    lacking = [n for n in landmarks if n not in take.names]
    if lacking:
        raise JaxfaceError(f"landmarks: the take lacks marker(s) {', '.join(lacking)}")
    bad = [n for n, v in landmarks.items()
           if not isinstance(v, int | np.integer) or not 0 <= v < mesh.n_vertices]
    if bad:
        raise JaxfaceError(f"landmarks: vertex index of {bad[0]!r} out of range for "
                           f"{mesh.n_vertices} vertices")
    names = tuple(markers) if markers is not None else take.names
    t = take.select(names)
    if neutral_frame >= t.n_frames:
        raise JaxfaceError(f"neutral_frame: frame {neutral_frame} requested but the take has "
                           f"only {t.n_frames} frames")
    A0 = t.markers[neutral_frame].astype(np.float64)
    if np.isnan(A0).any():
        gone = [n for n, a in zip(names, np.isnan(A0).any(1), strict=True) if a]
        raise JaxfaceError(f"rig fit: markers missing in neutral frame {neutral_frame}: "
                           f"{', '.join(gone)}")
    X = mesh.vertices
    lm = [names.index(n) for n in landmarks]
    lv = np.array([landmarks[n] for n in landmarks])
    Pl = X[lv]
    sv = np.linalg.svd(Pl - Pl.mean(0), compute_uv=False)
    if sv[2] < 1e-6 * sv[0]:
        raise JaxfaceError("landmarks: the landmark vertices are coplanar; a similarity needs "
                           "4 or more not in a common plane")
    s, R, tr = umeyama(A0[lm], Pl)
    others = np.array([i for i in range(len(names)) if i not in set(lm)], np.int64)
    history = []
    for _ in range(iterations):
        Y = s * A0 @ R.T + tr
        ti, b, q, d = project_to_mesh(Y[others], mesh) if others.size else (None,) * 4
        target = np.empty_like(Y)
        target[lm] = Pl
        if others.size:
            target[others] = q
        s2, R2, t2 = umeyama(A0, target)
        change = np.abs(s2 * A0 @ R2.T + t2 - Y).max()
        s, R, tr = s2, R2, t2
        history.append(float(change))
        if change < 1e-7 * np.ptp(X, axis=0).max():
            break
    Y = s * A0 @ R.T + tr
    ti, b, q, d = project_to_mesh(Y, mesh)
    mm = scale_factor(mesh_units, "mm")
    tri = mesh.triangles
    K = max(3, mesh.faces.shape[1])
    verts = np.zeros((len(names), K), np.int64)
    wts = np.zeros((len(names), K))
    for i in range(len(names)):
        verts[i, :3] = tri[ti[i]]
        wts[i, :3] = b[i]
    dist_mm = d * mm
    lm_res = np.linalg.norm(Y[lm] - Pl, axis=1) * mm
    suspects = [n for n, e in zip(names, dist_mm, strict=True) if e > suspect_mm]
    report = {
        "scale": float(s), "rotation": R.tolist(), "translation": tr.tolist(),
        "iterations": len(history), "distance_mm": dict(zip(names, map(float, dist_mm),
                                                            strict=True)),
        "mean_distance_mm": float(dist_mm.mean()), "max_distance_mm": float(dist_mm.max()),
        "suspect_mm": suspect_mm, "suspects": suspects, "landmarks": dict(landmarks),
        "landmark_misfit_mm": dict(zip(landmarks, map(float, lm_res), strict=True)),
        "fitted_markers": Y.tolist(),
    }
    rig = Rig(names, verts, wts, units=mesh_units, extra={"fit": {
        k: v for k, v in report.items() if k != "fitted_markers"}})
    return rig, report
