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
        with np.errstate(invalid="ignore"):  # squared distances (inf: none), per coordinate
            D = sum((X[a:b, :, None, k] - X[a + 1:b + 1, None, :, k]) ** 2 for k in range(3))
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


def chains(pts, link, ratio: float = 2.0):
    """(chain (T, P), n): the tracklet each slot's point belongs to (-1: no point), points
    linked to their unambiguous nearest neighbour in the next frame (:func:`_links`)."""
    T, P, _ = pts.shape
    fin = np.isfinite(pts).all(2)
    nxt_slot = _links(pts, fin, link, ratio)
    chain = np.full((T, P), -1)
    n = 0
    for f in range(T):
        new = fin[f] & (chain[f] < 0)
        chain[f, new] = np.arange(n, n + new.sum())
        n += int(new.sum())
        if f + 1 < T:
            ok = nxt_slot[f] >= 0
            chain[f + 1, nxt_slot[f, ok]] = chain[f, ok]
    return chain, n


def _labels(src, tracklets):
    """The marker each slot's point took ((T, P), -1: none), from ``src`` (T, M), and each
    chain's votes ((n, M + 1): frames it took each marker, and none in the last column)."""
    chain, n = tracklets
    M = src.shape[1]
    label = np.full(chain.shape, -1)
    tt, mm_ = np.nonzero(src >= 0)
    label[tt, src[tt, mm_]] = mm_
    sel = chain >= 0
    votes = np.zeros((n, M + 1), np.int64)
    np.add.at(votes, (chain[sel], np.where(label[sel] >= 0, label[sel], M)), 1)
    return label, votes


def vote(pts, src, link, ratio: float = 2.0, tracklets=None):
    """Tracklet voting: chain each point to its unambiguous nearest neighbour in the next frame
    (within ``link``, mutual, the second nearest ``ratio`` times farther) and give every
    chain of 3 frames or more its majority label (no marker counts as a label) where that
    majority holds 60 % of its frames. Returns the mended ``src`` and the per-frame count of
    labels it changed; a frame where the vote would give one marker two points keeps its own
    labels. ``tracklets``: :func:`chains` of ``pts``, if already made."""
    T = pts.shape[0]
    M = src.shape[1]
    tracklets = chains(pts, link, ratio) if tracklets is None else tracklets
    chain, nxt = tracklets
    label, votes = _labels(src, tracklets)
    sel = chain >= 0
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


def one_marker(src, tracklets, share: float = 0.6):
    """A tracklet is one point, so one marker: where a chain's labels name two markers or more
    and one of them holds ``share`` of its named frames, the others' labels on it are
    withdrawn. Returns the new ``src`` (T, M) and the (T, M) mask of labels withdrawn."""
    chain, n = tracklets
    M = src.shape[1]
    label, votes = _labels(src, tracklets)
    named = votes[:, :M]
    top = named.argmax(1)
    total = named.sum(1)
    mixed = ((named > 0).sum(1) >= 2) & (named[np.arange(n), top] >= share * total)
    f, p = np.nonzero((chain >= 0) & (label >= 0))
    c = chain[f, p]
    bad = mixed[c] & (label[f, p] != top[c])
    out = src.copy()
    gone = np.zeros(src.shape, bool)
    gone[f[bad], label[f[bad], p[bad]]] = True
    out[gone] = -1
    return out, gone


def extend(src, tracklets, min_labels: int = 10):
    """Labels carried along their tracklets: a chain whose labelled frames (at least
    ``min_labels``) all name one marker gives that marker its point in the chain's frames
    where the marker has none (a marker the assignment lost while its point went on, unmoved
    and unambiguous from frame to frame). Returns the extended ``src`` and the per-frame count
    of labels added; a frame where two chains would give a marker a point gets neither."""
    chain, n = tracklets
    T, M = src.shape
    label, votes = _labels(src, tracklets)
    sel = chain >= 0
    named = votes[:, :M].sum(1)
    major = votes[:, :M].argmax(1)
    pure = (named >= min_labels) & (votes[np.arange(n), major] == named)
    f, p = np.nonzero(sel & (label < 0))
    c = chain[f, p]
    f, p, m = f[pure[c]], p[pure[c]], major[c[pure[c]]]
    free = src[f, m] < 0
    f, p, m = f[free], p[free], m[free]
    key = f * M + m
    u, k = np.unique(key, return_counts=True)
    once = np.isin(key, u[k == 1])
    out = src.copy()
    out[f[once], m[once]] = p[once]
    return out, np.bincount(f[once], minlength=T)
