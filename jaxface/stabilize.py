"""Head stabilisation: per-frame rigid fits of stabilising markers to their neutral positions.

``kabsch(P, Q)`` gives the rotation and translation with ``R @ p + t ~= q`` (least squares).
:func:`stabilize` fits, for every frame, the stabilising markers of that frame onto their
neutral-frame positions, robust to one marker misbehaving (if one residual stands out, the fit is
redone without it), removes that rigid motion from all markers, and returns the per-frame head
motion (``A_t ~= R_t A_0 + t_t``). ``auto_stabilizers`` picks the subset that stays most rigid
over the take (smallest variance of pairwise distances).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from .errors import JaxfaceError
from .take import Take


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


@dataclass(frozen=True)
class Stabilization:
    take: Take  # the stabilised take
    rotation: np.ndarray  # (T,3,3): A_t ~= R_t A_0 + t_t on the stabilisers
    translation: np.ndarray  # (T,3), take units
    markers: tuple[str, ...]  # the stabilising markers
    rejected: np.ndarray  # (T,) index into markers of the marker left out, -1 for none
    rms: np.ndarray  # (T,) rigid-fit residual RMS, take units
    keep: bool = False  # re-apply the head motion to the output mesh

    @property
    def units(self) -> str:
        return self.take.units

    def keeping(self, keep: bool = True) -> Stabilization:
        from dataclasses import replace

        return replace(self, keep=keep)


def auto_stabilizers(take: Take, k: int | None = None, candidates=None,
                     neutral_frame: int = 0) -> tuple[str, ...]:
    """The markers whose pairwise distances vary least over the take (at least 4)."""
    names = list(candidates) if candidates is not None else list(take.names)
    t = take.select(names)
    A = t.markers.astype(np.float64)
    M = len(names)
    if M < 3:
        raise JaxfaceError(f"stabilize: need at least 3 candidate markers, got {M}")
    d = np.linalg.norm(A[:, :, None] - A[:, None, :], axis=-1)  # (T,M,M)
    var = np.nanstd(d, axis=0)
    np.fill_diagonal(var, 0.0)
    k = k or min(6, M)
    # greedy: start from the most rigid pair, add the marker that keeps the set most rigid
    i, j = np.unravel_index(np.argmin(var + np.eye(M) * 1e30), var.shape)
    chosen = [int(i), int(j)]
    while len(chosen) < k:
        rest = [m for m in range(M) if m not in chosen]
        cost = [var[m, chosen].mean() for m in rest]
        chosen.append(rest[int(np.argmin(cost))])
    del neutral_frame
    return tuple(names[c] for c in sorted(chosen))


def stabilize(take: Take, markers, neutral_frame: int = 0, outlier: float = 3.0,
              outlier_mm: float = 1.0) -> Stabilization:
    """Remove the rigid head motion of ``markers`` (names) from every marker of ``take``.

    A marker is left out of a frame's fit when its residual exceeds both ``outlier`` times the
    median of the others and ``outlier_mm`` millimetres (robust to one marker misbehaving)."""
    from .units import scale_factor

    floor = outlier_mm * scale_factor("mm", take.units)
    markers = tuple(markers)
    if len(markers) < 3:
        raise JaxfaceError(f"stabilize: need at least 3 stabilising markers, got {len(markers)}")
    lacking = [m for m in markers if m not in take.names]
    if lacking:
        raise JaxfaceError(f"stabilize: the take lacks marker(s) {', '.join(lacking)}")
    idx = [take.names.index(m) for m in markers]
    A = take.markers.astype(np.float64)
    ref = A[neutral_frame, idx]
    if np.isnan(ref).any():
        raise JaxfaceError(f"stabilize: a stabilising marker is missing in neutral frame "
                           f"{neutral_frame}")
    T = A.shape[0]
    ok = ~np.isnan(A[:, idx]).any(2)  # (T, N) stabilisers seen
    enough = ok.sum(1) >= 3
    # frames with fewer than 3 stabilisers seen: a placeholder fit, replaced below by the
    # previous frame's head pose
    refs = np.broadcast_to(ref, ok.shape + (3,))
    P = np.where(enough[:, None, None], A[:, idx], refs)
    w = np.where(enough[:, None], ok, True).astype(np.float64)
    rows = np.arange(T)

    def fit(sel, w):  # R ref + t ~= P for frames sel, and each marker's residual (NaN: unused)
        R, tr = kabsch_batch(refs[sel], P[sel], w)
        r = np.linalg.norm(np.einsum("tij,tnj->tni", R, refs[sel]) + tr[:, None] - P[sel],
                           axis=2)
        return R, tr, np.where(w > 0, r, np.nan)

    Rs, ts, r = fit(rows, w)
    rej = np.full(T, -1)
    # robust to one marker misbehaving: refit without the worst when it stands out
    cand = enough & (ok.sum(1) >= 4)
    if cand.any():
        worst = np.nanargmax(r, axis=1)
        rw = r[rows, worst]
        others = r.copy()
        others[rows, worst] = np.nan
        med = np.nanmedian(others, axis=1)
        trig = cand & (rw > outlier * np.maximum(med, 1e-12)) & (rw > floor)
        ti = np.nonzero(trig)[0]  # refit only the frames where one marker stands out
        if ti.size:
            w2 = w[ti].copy()
            w2[np.arange(ti.size), worst[ti]] = 0.0
            R2, tr2, r2 = fit(ti, w2)
            better = np.sqrt(np.nanmean(r2**2, axis=1)) < np.sqrt(
                np.nanmean(others[ti] ** 2, axis=1)) * 1.5 + 1e-12
            acc = ti[better]
            Rs[acc], ts[acc], r[acc] = R2[better], tr2[better], r2[better]
            rej[acc] = worst[acc]
    rms = np.sqrt(np.nanmean(r**2, axis=1))
    if not enough.all():
        last = np.maximum.accumulate(np.where(enough, rows, -1))
        ident = last < 0
        Rs = np.where(ident[:, None, None], np.eye(3), Rs[np.maximum(last, 0)])
        ts = np.where(ident[:, None], 0.0, ts[np.maximum(last, 0)])
        rms[~enough] = np.nan
    out = np.einsum("tmj,tji->tmi", A - ts[:, None], Rs)  # R^T (a - t)
    st = Take(out.astype(np.float32), take.names, take.fps, take.units, dict(take.meta))
    return Stabilization(st, Rs, ts, markers, rej, rms)


def rigid_residual(take: Take, markers) -> float:
    """Mean over frames of the rigid-fit RMS of ``markers`` (take units), for reporting."""
    s = stabilize(take, markers)
    return float(np.nanmean(s.rms))


def best_subset(take: Take, k: int = 4, candidates=None) -> tuple[str, ...]:
    """Exhaustive search (small candidate sets) of the k markers with the smallest rigid fit."""
    names = list(candidates or take.names)
    best, best_r = None, np.inf
    for c in combinations(names, k):
        r = rigid_residual(take, c)
        if r < best_r:
            best, best_r = c, r
    return tuple(best)
