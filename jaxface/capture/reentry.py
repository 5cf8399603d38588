"""Where the labeller (:mod:`jaxface.capture.label`) looks for a marker back from a gap, and
when it trusts the label it finds: guesses from the marker's neighbours (how they moved since
it was last seen, and where their points say the template's shape errs now), offsets held
near the template, and labels withdrawn when their point does not outlast a reflection."""

from __future__ import annotations

import numpy as np


def held(v, limit):
    """Vectors ``v`` (n, 3) shortened to at most ``limit`` long."""
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return v * np.minimum(1.0, limit / np.maximum(n, 1e-300))


def doubtful_starts(pts, src, uncertain, link):
    """(marker, frame) where a marker's labels start on a new point (after a gap in them, or a
    jump beyond ``link``) with an uncertain label: a switch the assignment was not sure of."""
    T, M = src.shape
    out = []
    for m in range(M):
        f = np.flatnonzero(uncertain[:, m] & (src[:, m] >= 0))
        for ff in f:
            if ff == 0 or src[ff - 1, m] < 0 or np.linalg.norm(
                    pts[ff, src[ff, m]] - pts[ff - 1, src[ff - 1, m]]) > link:
                out.append((m, int(ff)))
    return out


def unconfirmed(pts, src, taken_back, frames, link):
    """The labels of ``taken_back`` (marker, first frame: a marker found again after a gap,
    or moved to a new point with an uncertain label) whose point did not last ``frames``
    (from that frame, while each frame's point continues the last within ``link``) are
    withdrawn from ``src``: such a short chain is most often a reflection off the marker, a
    wrong label that a gap avoids."""
    T = len(src)
    for m, f0 in taken_back:
        f = f0
        while f < T and src[f, m] >= 0 and (f == f0 or np.linalg.norm(
                pts[f, src[f, m]] - pts[f - 1, src[f - 1, m]]) <= link):
            f += 1
        if f - f0 < frames:
            src[f0:f, m] = -1


def neighbours_say(fit, Y, idx, nbr):
    """Every marker where the fit puts it, moved by the mean of its neighbours' offsets from
    the fit (head frame; the points ``idx`` assigned them, at least two of its ``nbr``): an
    expression the template's shape misses moves a region of markers alike."""
    M = len(idx)
    res = np.full((M, 3), np.nan)
    hit = idx >= 0
    res[hit] = (Y[idx[hit]] - fit.t) @ fit.R - fit.S[hit]
    near = res[nbr]  # (M, neighbours, 3)
    have = np.isfinite(near).all(2)
    n = have.sum(1)
    corr = np.where(have[..., None], near, 0.0).sum(1) / np.maximum(n, 1)[:, None]
    corr[n < 2] = 0.0
    return (fit.S + corr) @ fit.R.T + fit.t


def neighbour_guess(loc, last_seen, nbr, cur, cur_seen, want):
    """Head-frame guesses (M, 3; NaN: none) for the markers ``want``: where each was last
    seen, moved as its neighbours moved since then (the mean of their displacements, those
    seen now, ``cur`` (n, 3) for the markers ``cur_seen``, and then)."""
    M = len(last_seen)
    out = np.full((M, 3), np.nan)
    now = np.full((M, 3), np.nan)
    now[cur_seen] = cur
    ms = np.flatnonzero(want & (last_seen >= 0))
    if not len(ms):
        return out
    moved = now[nbr[ms]] - loc[last_seen[ms][:, None], nbr[ms]]  # (n, neighbours, 3)
    ok = np.isfinite(moved).all(2)
    n = ok.sum(1)
    mean = np.where(ok[..., None], moved, 0.0).sum(1) / np.maximum(n, 1)[:, None]
    good = n >= 2
    out[ms[good]] = loc[last_seen[ms[good]], ms[good]] + mean[good]
    return out


def beside(pts, src, f, p, m, link, ratio: float = 2.0, frames: int = 30):
    """Whether the point ``p`` of frame ``f`` continues a point that was there beside marker
    ``m``'s own labelled one, followed back over up to ``frames`` frames while each step is
    unambiguous (within ``link``, and each of the two points the other's nearest by
    ``ratio``): a point seen at the same time as the marker is not the marker (a ghost that
    sat near it while it was seen does not take its label when it is hidden)."""

    def nearest(P, q):
        d = np.linalg.norm(P - q, axis=1)
        d[~np.isfinite(d)] = np.inf
        if len(d) < 2:
            return -1
        j, k = np.argsort(d)[:2]
        return int(j) if d[j] <= link and d[k] > ratio * d[j] else -1

    q = p
    for g in range(f - 1, max(f - 1 - frames, -1), -1):
        j = nearest(pts[g], q)
        back = nearest(pts[g + 1], pts[g, j]) if j >= 0 else -1
        if back < 0 or not np.array_equal(pts[g + 1, back], q):
            return False  # the point's chain starts here, or is ambiguous: nothing to say
        if src[g, m] >= 0:
            return src[g, m] != j  # the marker's own point, or another beside it
        q = pts[g, j]
    return False
