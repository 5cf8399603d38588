"""Tracklets: points chained from frame to frame where the chain is unambiguous, and labels
mended by each chain's majority (a labeller's last step, :mod:`jaxface.capture.label`)."""

from __future__ import annotations

import numpy as np


def _two_nearest(D):
    """The nearest and second nearest column of every row of ``D`` (n, m >= 2), as
    ``cKDTree.query(k=2)`` gives them: (distances (n, 2), indices (n, 2)), nearest first. A
    few dozen points a frame: the distance matrix is cheaper than building two trees."""
    j = np.argpartition(D, 1, axis=1)[:, :2]
    d = np.take_along_axis(D, j, axis=1)
    swap = d[:, 1] < d[:, 0]
    j[swap] = j[swap][:, ::-1]
    d[swap] = d[swap][:, ::-1]
    return d, j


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
    chain = np.full((T, P), -1)
    nxt = 0
    fin = np.isfinite(pts).all(2)
    for f in range(T):
        new = fin[f] & (chain[f] < 0)
        chain[f, new] = np.arange(nxt, nxt + new.sum())
        nxt += int(new.sum())
        if f + 1 == T:
            break
        a, b = np.flatnonzero(fin[f]), np.flatnonzero(fin[f + 1])
        if len(a) < 2 or len(b) < 2:
            continue
        D = np.linalg.norm(pts[f, a][:, None] - pts[f + 1, b][None], axis=2)
        d, j = _two_nearest(D)
        bd, bj = _two_nearest(D.T)
        i = np.flatnonzero((d[:, 0] < link) & (d[:, 1] > ratio * d[:, 0]))
        k = j[i, 0]
        mutual = (bj[k, 0] == i) & (bd[k, 1] > ratio * bd[k, 0])
        chain[f + 1, b[k[mutual]]] = chain[f, a[i[mutual]]]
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
