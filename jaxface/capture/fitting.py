"""The labeller's two primitives (:mod:`jaxface.capture.label`): the template's fit to assigned
points (a rigid head pose and the marker model's shape, with each marker's posterior spread),
and the gated one-to-one assignment of points to predicted markers with a null choice for
each marker (a ghost left out, a marker without its point a gap)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..utils.assignment import linear_sum_assignment
from .rigid import kabsch_small as kabsch
from .template import Template


@dataclass
class Fit:
    R: np.ndarray
    t: np.ndarray
    S: np.ndarray  # (M, 3) the model's shape in the head frame
    sd: np.ndarray  # (M,) posterior standard deviation of each marker (units)

    def place(self, off=None) -> np.ndarray:
        """Every marker where the fit puts it (M, 3), with per-marker head-frame ``off``sets."""
        return (self.S if off is None else self.S + off) @ self.R.T + self.t


def _posterior(tpl: Template, obs, noise, cache):
    """The shape's posterior for the markers ``obs`` (M,) bool: their basis rows (3n, K), the
    posterior covariance (K, K) and every marker's spread (M,);
    kept in ``cache`` (a dict the caller owns, for one template and noise) by pattern, since
    a take's frames mostly see the same markers as the frame before."""
    key = obs.tobytes()
    hit = None if cache is None else cache.get(key)
    if hit is None:
        K, n2 = tpl.basis.shape[1], noise**2
        U = tpl.basis.reshape(-1, 3, K)[obs].reshape(-1, K)
        # K x K, symmetric positive definite: the shape's and the spread's
        Ai = np.linalg.inv(U.T @ U / n2 + np.diag(1.0 / tpl.scale**2))
        # posterior variance of every marker's position: U_m A^-1 U_m^T (+ the noise)
        var = np.sum((tpl.basis @ Ai) * tpl.basis, axis=1).reshape(-1, 3).sum(1) + 3 * n2
        hit = (U, Ai, np.sqrt(var))
        if cache is not None:
            if len(cache) >= 4096:
                cache.clear()
            cache[key] = hit
    return hit


def fit_pose(tpl: Template, Y, idx, noise, shape: bool = True, off=None,
             cache: dict | None = None) -> Fit | None:
    """Head pose and shape from the assigned points: ``idx`` (M,) point index or -1; ``off``
    (M, 3): what each marker is known to differ from the model by, in the head frame;
    ``cache``: a dict kept across calls with the same ``tpl`` and ``noise``."""
    obs = idx >= 0
    if obs.sum() < 3:
        return None
    off_o = 0.0 if off is None else off[obs]
    mean_o = tpl.mean[obs]
    P = Y[idx[obs]]
    R, t = kabsch(mean_o + off_o, P)
    U, Ai, sd = _posterior(tpl, obs, noise, cache)
    if not shape:
        return Fit(R, t, tpl.mean, sd)
    local = (P - t) @ R - off_o  # R^T (p - t), less the known offsets
    c = Ai @ (U.T @ (local - mean_o).ravel() / noise**2)
    S = tpl.mean + (tpl.basis @ c).reshape(-1, 3)
    R, t = kabsch(S[obs] + off_o, P)
    return Fit(R, t, S, sd)


def assign(pred, Y, gate, forbid=None):
    """Optimal one-to-one assignment of points Y (n, 3) to markers at ``pred`` (M, 3) with a
    null choice per marker at its ``gate`` (M,) (``forbid`` (M, n) bool: pairs never made):
    (idx (M,), d (M,) distances, second (M,) the distance of the second nearest point)."""
    M, n = len(pred), len(Y)
    d0 = pred[:, 0, None] - Y[None, :, 0]  # per coordinate: 3x faster than an einsum here
    d1 = pred[:, 1, None] - Y[None, :, 1]
    d2 = pred[:, 2, None] - Y[None, :, 2]
    D2 = d0 * d0 + d1 * d1 + d2 * d2
    g2 = (gate * gate)[:, None]
    C = np.empty((M, n + M))
    np.divide(D2, g2, out=C[:, :n])
    C[:, :n][~(D2 < g2)] = 1e9  # outside the gate
    if forbid is not None:
        C[:, :n][forbid] = 1e9
    C[:, n:] = 1e9
    C[:, n:].flat[:: M + 1] = 1.0  # each marker's own null choice
    _, col = linear_sum_assignment(C)  # rows come back in order: col[m] is marker m's
    idx = np.where(col < n, col, -1)
    hit = np.flatnonzero(idx >= 0)
    d = np.full(M, np.inf)
    d[hit] = np.sqrt(D2[hit, idx[hit]])  # distances only where needed (sqrt is monotone)
    if n >= 2:
        D2[hit, idx[hit]] = np.inf
        second = np.sqrt(D2.min(1))
    else:
        second = np.full(M, np.inf)
    return idx, d, second

