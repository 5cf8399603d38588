"""Tracklets: points chained from frame to frame where the chain is unambiguous, and labels
mended by each chain's majority (a labeller's last step, :mod:`jaxface.capture.label`)."""

from __future__ import annotations

import numpy as np


def _links(pts, fin, link, ratio, chunk: int = 256):
    """(T - 1, P): the slot in frame f + 1 that each slot's point in frame f continues as (-1:
    none): its nearest point within ``link``, ``ratio`` times nearer than the second, and the
    other way round too; a frame or the next with fewer than two points links nothing. Frames
    go in chunks, so memory stays at ``chunk`` P x P distances."""
    T, P, _ = pts.shape
    out = np.full((max(T - 1, 0), P), -1)
    if P < 2:
        return out
    X = np.where(fin[..., None], pts, np.inf)
    enough = fin.sum(1) >= 2
    link2, ratio2 = link * link, ratio * ratio
    for a in range(0, T - 1, chunk):
        b = min(a + chunk, T - 1)
        with np.errstate(invalid="ignore"):
            diff = X[a:b, :, None] - X[a + 1:b + 1, None]
            D = np.einsum("fijk,fijk->fij", diff, diff)  # squared distances (inf: none)
        D[np.isnan(D)] = np.inf
        f = np.arange(b - a)[:, None]
        k = D.argmin(2)  # each point's nearest in the next frame
        d0 = D[f, np.arange(P)[None], k]
        i = D.argmin(1)  # each next point's nearest in this frame
        e0 = D[f, i, np.arange(P)[None]]
        R = D.copy()
        R[f, np.arange(P)[None], k] = np.inf
        d1 = R.min(2)
        D[f, i, np.arange(P)[None]] = np.inf
        e1 = D.min(1)
        good = (d0 < link2) & (d1 > ratio2 * d0)
        good &= (np.take_along_axis(i, k, 1) == np.arange(P)[None])
        good &= np.take_along_axis(e1 > ratio2 * e0, k, 1)
        good &= (enough[a:b] & enough[a + 1:b + 1])[:, None]
        out[a:b] = np.where(good, k, -1)
    return out


def vote(pts, src, link, ratio: float = 2.0):
    """Tracklet voting: chain each point to its unambiguous nearest neighbour in the next frame
    (within ``link``, mutual, the second nearest ``ratio`` times farther) and give every
    chain of 3 frames or more its majority label (no marker counts as a label) where that
    majority holds 60 % of its frames. Returns the mended ``src`` and the per-frame count of
    labels it changed; a frame where the vote would give one marker two points keeps its own
    labels."""
    T, P, _ = pts.shape
    M = src.shape[1]
    label = np.full((T, P), -1)  # the marker each slot's point took (-1: none)
    tt, mm_ = np.nonzero(src >= 0)
    label[tt, src[tt, mm_]] = mm_
    fin = np.isfinite(pts).all(2)
    link = _links(pts, fin, link, ratio)
    chain = np.full((T, P), -1)
    nxt = 0
    for f in range(T):
        new = fin[f] & (chain[f] < 0)
        chain[f, new] = np.arange(nxt, nxt + new.sum())
        nxt += int(new.sum())
        if f + 1 < T:
            ok = link[f] >= 0
            chain[f + 1, link[f, ok]] = chain[f, ok]
    sel = chain >= 0
    ids, labs = chain[sel], label[sel]
    votes = np.zeros((nxt, M + 1), np.int64)
    np.add.at(votes, (ids, np.where(labs >= 0, labs, M)), 1)
    n = votes.sum(1)
    major = votes.argmax(1)
    firm = (n >= 3) & (votes[np.arange(nxt), major] >= 0.6 * n)
    newlab = label.copy()
    over = sel.copy()
    over[sel] = firm[chain[sel]]
    newlab[over] = np.where(major[chain[over]] == M, -1, major[chain[over]])
    out = src.copy()
    changed = np.zeros(T, np.int64)
    for f in np.flatnonzero((newlab != label).any(1)):
        row = newlab[f]
        taken = np.flatnonzero(row >= 0)
        if len(np.unique(row[taken])) < len(taken):
            continue  # the vote would give a marker two points here
        out[f] = -1
        out[f, row[taken]] = taken
        changed[f] = int((out[f] != src[f]).sum())
    return out, changed
