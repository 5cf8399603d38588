"""Probabilistic PCA of data with missing values, fitted by EM with the posterior covariance
(Tipping & Bishop 1999; Ilin & Raiko 2010, "Practical approaches to principal component
analysis in the presence of missing values").

The model is ``x = mean + W c + noise`` with ``c ~ N(0, I)`` and ``noise ~ N(0, n2 I)``. Each
E-step computes, for every row, the posterior of ``c`` given only the coordinates present in
that row (one K x K inverse per distinct pattern of coordinates present); each M-step solves
for the loadings and the mean of every coordinate from the rows that have it, with the
posterior covariance included, so that a gap neither pulls the model toward what was there
before nor makes a marker look more predictable than it is. The noise variance is held at
a floor given by the caller: it is the ridge of every later conditional (a conditional mean
with a small noise trusts each present coordinate fully and overfits the take).
"""

from __future__ import annotations

import numpy as np


def pattern_index(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of ``obs`` (T, D) bool as float (P, D), and each row's pattern."""
    D = obs.shape[1]
    uniq, inv = np.unique(np.packbits(obs, axis=1), axis=0, return_inverse=True)
    return np.unpackbits(uniq, axis=1, count=D).astype(np.float64), np.asarray(inv).reshape(-1)


def em_ppca(X: np.ndarray, obs: np.ndarray, start: np.ndarray, rank: int, n2: float,
            iterations: int = 30, tol: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Loadings ``W`` (D, rank) and ``mean`` (D,) of rows ``X`` (T, D) whose coordinates
    ``obs`` (T, D) are present (the others are ignored), from the PCA of ``start`` (T, D; the
    rows with their gaps filled somehow), with the noise variance held at ``n2``. Stops when
    no loading or mean moves by more than ``tol`` times the data's scale."""
    T, D = X.shape
    K = int(rank)
    mean = start.mean(0)
    ev, U = np.linalg.eigh(np.cov(start.T, bias=True))
    ev, U = ev[::-1].clip(0), U[:, ::-1]
    W = U[:, :K] * np.sqrt(np.maximum(ev[:K] - n2, 1e-9 * max(ev[0], 1e-300)))
    obs_u, inv = pattern_index(obs)
    Xz = np.where(obs, X, 0.0)
    obsf = obs.astype(np.float64)
    n_d = obsf.sum(0)
    sx = Xz.sum(0)
    eye = np.eye(K + 1)[None] * 1e-9
    counts = np.zeros((len(obs_u), D))  # rows of each pattern that have coordinate d
    np.add.at(counts, inv, obsf)
    scale = max(float(np.sqrt(ev.sum() / D)), 1e-12)
    for _ in range(max(1, iterations)):
        WW = (W[:, :, None] * W[:, None, :]).reshape(D, K * K)
        A = (obs_u @ WW).reshape(-1, K, K) / n2
        A[:, np.arange(K), np.arange(K)] += 1.0
        S = np.linalg.inv(A)  # posterior covariance of c, per pattern
        c = np.einsum("tkl,tl->tk", S[inv], (np.where(obs, X - mean, 0.0) @ W) / n2)
        # M-step, per coordinate d over the rows that have it: [W_d, mean_d] solve
        # [sum(c c^T + S), sum c; sum c^T, n_d] [W_d; mean_d] = [sum x c; sum x]
        Ecc = (obsf.T @ (c[:, :, None] * c[:, None, :]).reshape(T, K * K)
               + counts.T @ S.reshape(len(S), -1)).reshape(D, K, K)
        sc = obsf.T @ c
        Aug = np.empty((D, K + 1, K + 1))
        Aug[:, :K, :K] = Ecc
        Aug[:, :K, K] = sc
        Aug[:, K, :K] = sc
        Aug[:, K, K] = n_d
        rhs = np.concatenate([Xz.T @ c, sx[:, None]], 1)
        sol = np.linalg.solve(Aug + eye, rhs[..., None])[..., 0]
        W_new, mean_new = sol[:, :K], sol[:, K]
        moved = max(float(np.abs(W_new - W).max()), float(np.abs(mean_new - mean).max()))
        W, mean = W_new, mean_new
        if moved < tol * scale:
            break
    return W, mean


def system(mean, U, s2, n2, X, obs, trust):
    """The normal equations of the PPCA posterior of each row of X (T, D) given the coordinates
    ``obs`` (T, D): ``A`` (T, K, K) = U^T diag(w) U / n2 + diag(1/s2) and ``b`` (T, K), with
    ``w`` the presence times ``trust`` (D,; a weight per coordinate, None: 1)."""
    w = obs.astype(np.float64) if trust is None else obs * trust[None]
    Xc = np.where(obs, X - mean, 0.0) * (1.0 if trust is None else trust[None])
    D, K = U.shape
    # U^T diag(w_t) U for every row as one GEMM: (T, D) x (D, K*K)
    A = (w @ (U[:, :, None] * U[:, None, :]).reshape(D, K * K)).reshape(-1, K, K) / n2
    A[:, np.arange(K), np.arange(K)] += 1.0 / s2
    return A, (Xc @ U) / n2


def pattern_inverses(U, s2, n2, obs, trust, chunk: int = 4096, patterns=None):
    """The posterior precision's inverse once per distinct pattern of ``obs`` (T, D): rows
    that see the same coordinates share it. Returns (inverses (P, K, K), row -> pattern).
    ``patterns``: ``obs``'s :func:`pattern_index`, where the caller has it."""
    D, K = U.shape
    obs_u, inv = pattern_index(obs) if patterns is None else patterns
    w_u = obs_u if trust is None else obs_u * trust[None]
    Ainv = np.empty((len(obs_u), K, K))
    UU = (U[:, :, None] * U[:, None, :]).reshape(D, K * K)
    for a in range(0, len(obs_u), chunk):
        A = (w_u[a:a + chunk] @ UU).reshape(-1, K, K) / n2
        A[:, np.arange(K), np.arange(K)] += 1.0 / s2
        Ainv[a:a + chunk] = np.linalg.inv(A)
    return Ainv, inv


def conditional(mean, U, s2, n2, X, obs, variance, trust=None, patterns=None):
    """PPCA conditional mean of rows X (T, D) given the coordinates ``obs`` (T, D), and the
    posterior variance of each coordinate (with the noise) when ``variance``; ``patterns``:
    ``obs``'s :func:`pattern_index`, where the caller has it."""
    n2 = max(float(n2), 1e-12)
    if not variance:  # the precision once per pattern of coordinates seen
        Ainv, inv = pattern_inverses(U, s2, n2, obs, trust, patterns=patterns)
        Xc = np.where(obs, X - mean, 0.0) * (1.0 if trust is None else trust[None])
        c = np.einsum("nkl,nl->nk", Ainv[inv], (Xc @ U) / n2)
        return c @ U.T + mean, None
    A, b = system(mean, U, s2, n2, X, obs, trust)
    L = np.linalg.cholesky(A)
    c = np.linalg.solve(np.swapaxes(L, 1, 2), np.linalg.solve(L, b[..., None]))[..., 0]
    V = U[None] @ np.swapaxes(np.linalg.inv(L), 1, 2)  # (T, D, K): U L^-T
    return c @ U.T + mean, np.sum(V * V, axis=2) + n2


def imputed(Xo, obs, Xf, K, iterations, tol):
    """The gaps of rows ``Xo`` (T, D; coordinates ``obs`` present) imputed by the conditional
    mean of a rank-``K`` PCA of the rows as imputed so far, from ``Xf`` (a time
    interpolation), until they settle: the template's model, and the EM's start."""
    T, D = Xo.shape
    Xf = Xf.copy()
    gap_rows = np.nonzero(~obs.all(1))[0]
    chunks = [gap_rows[a:a + 2048] for a in range(0, gap_rows.size, 2048)]
    patterns = [pattern_index(obs[r]) for r in chunks]  # the same every iteration
    for _ in range(max(1, iterations)):
        mean = Xf.mean(0)
        Xc = Xf - mean
        ev, U = np.linalg.eigh(Xc.T @ Xc / T)
        ev, U = ev[::-1].clip(0), U[:, ::-1]
        n2 = max(ev[K:].mean() if K < D else 0.0, 1e-12)
        s2 = np.maximum(ev[:K] - n2, n2)
        # E-step: each gap frame's missing coordinates from its own samples only (a fill
        # that fed on its own values would keep the interpolation's artefacts)
        change = 0.0
        for r, pat in zip(chunks, patterns, strict=True):
            p, _ = conditional(mean, U[:, :K], s2, n2, Xo[r], obs[r], False, patterns=pat)
            new = np.where(obs[r], Xo[r], p)
            change = max(change, float(np.abs(new - Xf[r]).max()))
            Xf[r] = new
        if change < tol:
            break
    return Xf


def leave_one_out(mean, U, s2, n2, X, present, chunk: int = 2048):
    """Every marker's conditional mean given the other markers present in its frame: ``X``
    (T, M, 3), ``present`` (T, M) bool (values where absent are ignored); (T, M, 3).

    One K x K inverse per distinct pattern of markers present; a present marker is taken out
    of its frame's posterior by a rank-3 downdate (Woodbury): with ``Q = U_m A^-1 U_m^T`` and
    ``z = U_m A^-1 b`` from all present markers, its prediction without itself is
    ``mean_m + (n2 I - Q)^-1 (n2 z - Q (x_m - mean_m))``; an absent one's is ``mean_m + z``."""
    T, M, _ = X.shape
    K = U.shape[1]
    n2 = max(float(n2), 1e-12)
    obs = np.repeat(np.asarray(present, bool), 3, axis=1)
    Ainv, inv = pattern_inverses(U, s2, n2, obs, None, chunk)
    Um = U.reshape(M, 3, K)
    # U_m A^-1 U_m^T per pattern and marker: A^-1 U^T as one batched GEMM, then each
    # marker's 3 x 3 block (5x faster than einsum's own contraction order here)
    AU = (Ainv @ U.T).reshape(-1, K, M, 3)
    Qp = np.einsum("mak,pkmb->pmab", Um, AU)
    Xc = np.where(obs, X.reshape(T, -1) - mean, 0.0)
    b = (Xc @ U) / n2
    out = np.empty((T, M, 3))
    eye = n2 * np.eye(3)
    for a in range(0, T, chunk):
        sl = slice(a, a + chunk)
        c = np.einsum("nkl,nl->nk", Ainv[inv[sl]], b[sl])
        z = (c @ U.T).reshape(-1, M, 3)
        Q = Qp[inv[sl]]
        rhs = n2 * z - np.einsum("nmab,nmb->nma", Q, Xc[sl].reshape(-1, M, 3))
        loo = np.linalg.solve(eye - Q, rhs[..., None])[..., 0]
        out[sl] = np.where(present[sl][..., None], loo, z)
    return out + mean.reshape(M, 3)
