"""``method="onering"``: reconstruction without divisions (seed paper §5).

Every vertex is adjusted from its one-ring neighbours (vertices sharing a polygon edge), weighted
with Waters' muscle fall-off (Eq. 4)

    w_j = cos((d_j - Rs) / (Rf - Rs) * pi/2),

``d_j`` the rest distance to neighbour j, ``Rs``/``Rf`` the nearest/farthest one-ring distance of
the vertex (all weights 1 when ``Rf - Rs`` is below a tolerance). With ``A`` the row-normalised
weight matrix (``sum_j w_j V_j / sum_j w_j`` = ``(A V)_i``) and ``P_t = X + W (C_t - C)`` the global
RBF deformation, the paper's Eq. 5 ``P'_i = P_t - A V`` leaves open which motion ``V_j`` is:

* ``reading="neutral"`` (default): ``V_j`` is neighbour j's deformation at the neutral frame, so
  Eq. 5 is the calibration of Eq. 1 smoothed over the one-ring: ``P' = P_t - A W (C_0 - C)``.
* ``reading="current"``: ``V_j = P_t,j - X_j`` at the current frame (the literal formula):
  ``P' = X + (I - A) W (C_t - C)``.
* ``reading="smooth"``: the vertex takes the weighted motion of its ring,
  ``P' = X + A^k W (C_t - C)`` (``iterations=k``, default 1).

A vertex without neighbours (used by no face) keeps its own motion (``A_ii = 1``).
All readings are linear, so they fold into one dense (V, M) operator; ``apply="sparse"`` instead
applies ``A`` as a sparse scatter-add inside the jitted call (same numbers).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ...errors import JaxfaceError
from . import BuildContext, MethodOperator, register

READINGS = ("neutral", "current", "smooth")


def muscle_weights(vertices, adjacency, tol: float = 1e-9) -> sp.csr_matrix:
    """Waters fall-off weights w_j of every one-ring (CSR with the adjacency's pattern).

    Nearest neighbour 1, farthest 0; all 1 when ``Rf - Rs <= tol * max(Rf, 1e-300)``.
    """
    X = np.asarray(vertices, np.float64)
    A = sp.csr_matrix(adjacency)
    if A.shape != (X.shape[0], X.shape[0]):
        raise JaxfaceError(
            f"adjacency: expected a ({X.shape[0]}, {X.shape[0]}) matrix, got {A.shape}"
        )
    A.sort_indices()
    rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
    d = np.linalg.norm(X[rows] - X[A.indices], axis=1)
    n = np.diff(A.indptr)
    has = n > 0
    rs = np.full(A.shape[0], np.inf)
    rf = np.full(A.shape[0], -np.inf)
    starts = A.indptr[:-1][has]
    rs[has] = np.minimum.reduceat(d, starts)
    rf[has] = np.maximum.reduceat(d, starts)
    span = (rf - rs)[rows]
    flat = span <= tol * np.maximum(rf[rows], 1e-300)
    t = np.where(flat, 0.0, (d - rs[rows]) / np.where(flat, 1.0, span))
    w = np.cos(np.clip(t, 0.0, 1.0) * np.pi / 2)
    w[~flat & (d >= rf[rows])] = 0.0
    w[flat] = 1.0
    return sp.csr_matrix((w, A.indices.copy(), A.indptr.copy()), shape=A.shape)


def ring_average(vertices, adjacency, tol: float = 1e-9) -> sp.csr_matrix:
    """Row-normalised weights A with (A V)_i = sum_j w_j V_j / sum_j w_j; isolated rows = e_i."""
    Wm = muscle_weights(vertices, adjacency, tol)
    s = np.asarray(Wm.sum(axis=1)).ravel()
    iso = s == 0
    inv = np.where(iso, 0.0, 1.0 / np.where(iso, 1.0, s))
    A = sp.diags(inv) @ Wm
    if iso.any():
        A = A + sp.diags(iso.astype(np.float64))
    return sp.csr_matrix(A)


@register("onering")
def build(ctx: BuildContext, reading: str = "neutral", iterations: int = 1,
          tol: float = 1e-9, apply: str = "auto") -> MethodOperator:
    if reading not in READINGS:
        raise JaxfaceError(
            f"method 'onering': reading must be one of {', '.join(READINGS)}, got {reading!r}"
        )
    if not isinstance(iterations, int | np.integer) or iterations < 1:
        raise JaxfaceError(f"method 'onering': iterations must be an int >= 1, got {iterations!r}")
    if apply not in ("auto", "folded", "sparse"):
        raise JaxfaceError(
            f"method 'onering': apply must be 'auto', 'folded' or 'sparse', got {apply!r}"
        )
    X = ctx.mesh.vertices
    A = ring_average(X, ctx.mesh.adjacency, tol)
    Wg = ctx.rbf.operator(X)
    if ctx.far is not None:
        # the far field on the underlying RBF, and the ring average keeps the far field's
        # fixed vertices as they are (identity rows): the readings never move a held vertex,
        # and the folded and the sparse apply agree
        Wg = ctx.far.apply(Wg)
        if ctx.far.fixed.size:
            keep = np.ones(A.shape[0])
            keep[ctx.far.fixed] = 0.0
            ident = np.zeros(A.shape[0])
            ident[ctx.far.fixed] = 1.0
            A = sp.csr_matrix(sp.diags(keep) @ A + sp.diags(ident))
            A.eliminate_zeros()
    post = None
    if reading == "neutral":
        W, W0 = Wg, A @ Wg
    elif reading == "current":
        W, W0 = Wg - A @ Wg, None
        post = ("current", 1)
    else:
        W = Wg
        for _ in range(int(iterations)):
            W = A @ W
        W0 = None
        post = ("smooth", int(iterations))
    info = {"reading": reading, "iterations": int(iterations),
            "nnz": int(A.nnz), "apply": "folded", "far_field": "faded"}
    sparse = None
    if apply == "sparse" and post is not None:
        # the device applies Wg then A (k times) per frame instead of the folded W
        coo = A.tocoo()
        sparse = {"kind": post[0], "k": post[1], "rows": coo.row, "cols": coo.col,
                  "vals": coo.data, "W_pre": Wg}
        info["apply"] = "sparse"
    return MethodOperator(np.asarray(W), None if W0 is None else np.asarray(W0), info, sparse)
