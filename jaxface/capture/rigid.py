"""Rigid and similarity fits of point sets (Kabsch, Umeyama), shared by the head stabiliser,
the rigid gap fill, the rig fit and the prepared take's head motion; the head turns a
labeller's global registration starts from.

``kabsch(P, Q)`` gives the rotation and translation with ``R @ p + t ~= q`` (least squares).
"""

from __future__ import annotations

import numpy as np


def kabsch_batch(P: np.ndarray, Q: np.ndarray, w: np.ndarray | None = None):
    """Per-frame rigid (R (T,3,3), t (T,3)) minimising sum_n w |R p + t - q|^2 for point sets
    P, Q (T, N, 3) (proper rotations, det = +1); ``w`` (T, N), 0 leaves a point out."""
    P = np.asarray(P, np.float64)
    Q = np.asarray(Q, np.float64)
    w = np.ones(P.shape[:2]) if w is None else np.asarray(w, np.float64)
    P = np.where(w[..., None] > 0, P, 0.0)  # left-out points may be NaN
    Q = np.where(w[..., None] > 0, Q, 0.0)
    ws = w.sum(1)[:, None, None]
    cp = (w[..., None] * P).sum(1, keepdims=True) / ws
    cq = (w[..., None] * Q).sum(1, keepdims=True) / ws
    H = np.einsum("tn,tni,tnj->tij", w, P - cp, Q - cq)
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, 1, 2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, 1, 2)))
    d[d == 0] = 1.0
    R = V @ (np.stack([np.ones_like(d), np.ones_like(d), d], 1)[:, :, None]
             * np.swapaxes(U, 1, 2))
    return R, cq[:, 0] - np.einsum("tij,tj->ti", R, cp[:, 0])


def kabsch(P: np.ndarray, Q: np.ndarray, w: np.ndarray | None = None):
    """Rigid (R, t) minimising sum w |R p + t - q|^2 (proper rotation, det = +1)."""
    R, t = kabsch_batch(np.asarray(P)[None], np.asarray(Q)[None],
                        None if w is None else np.asarray(w)[None])
    return R[0], t[0]


def kabsch_small(P: np.ndarray, Q: np.ndarray):
    """Rigid (R, t) with R p + t ~= q for one small point set, without weights or batching:
    a lean Kabsch for loops that fit a few times per frame (the labeller)."""
    n = len(P)
    cp, cq = P.sum(0) / n, Q.sum(0) / n  # the means (np.mean's own arithmetic, less its cost)
    H = (P - cp).T @ (Q - cq)
    U, _, Vt = np.linalg.svd(H)
    R = Vt.T @ U.T
    det = (R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1])
           - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
           + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0]))  # +-1
    if det < 0:  # a reflection: turn the least axis over
        Vt[2] = -Vt[2]
        R = Vt.T @ U.T
    return R, cq - R @ cp


def umeyama(P: np.ndarray, Q: np.ndarray):
    """Similarity (s, R, t) minimising |s R p + t - q|^2 (Umeyama 1991)."""
    P = np.asarray(P, np.float64)
    Q = np.asarray(Q, np.float64)
    cp, cq = P.mean(0), Q.mean(0)
    Pc, Qc = P - cp, Q - cq
    H = Pc.T @ Qc / len(P)
    U, S, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    D = np.diag([1.0, 1.0, d])
    R = Vt.T @ D @ U.T
    var = (Pc**2).sum() / len(P)
    s = float(np.trace(np.diag(S) @ D) / var) if var > 0 else 1.0
    return s, R, cq - s * R @ cp


def turn(axis, angle):
    """The rotation matrix of ``angle`` (rad) about the unit ``axis`` (Rodrigues' formula)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def turn_starts(max_deg: float = 40.0):
    """Rotations to start a global registration from: none, and turns of 20 and ``max_deg``
    degrees about 14 axes (faces, edges of a cube)."""
    axes = [np.array(a, float) for a in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0),
                                         (0, 0, 1), (0, 0, -1))]
    axes += [np.array([x, y, 0.0]) for x in (1, -1) for y in (1, -1)]
    axes += [np.array([x, 0.0, z]) for x in (1, -1) for z in (1, -1)]
    out = [np.eye(3)]
    for deg in (20.0, max_deg):
        for a in axes:
            out.append(turn(a / np.linalg.norm(a), np.radians(deg)))
    return out
