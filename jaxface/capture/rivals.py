"""A marker's labels against a free point beside them (a labeller's last step,
:func:`jaxface.capture.verify.check`).

A ghost that wanders near the face can take a marker's label while the marker is hidden,
and keep it for seconds after the marker is back: the tracker follows the ghost, and the
marker's own point goes on unlabelled beside it. The take's own model does not see this,
because it learnt the ghost's path as the marker's. So two models that did not learn it
judge such a segment (a marker's labels on one tracklet, at least :data:`MIN_S` long) and
each free tracklet beside it (unlabelled points within :data:`NEAR_MM` of the labelled one,
in at least half of :data:`MIN_S` of its frames):

1. the template's model (another take of the actor): where it puts the marker, given each
   frame's other labels, nearer the free points than the labelled ones (their median
   distances, by :data:`PRE_RATIO` and :data:`PRE_MM`), the segment is contested;
2. the take's own model learnt again without the contested segments: where it puts the
   marker nearer the free points too (by :data:`RATIO` and :data:`MARGIN_MM`), with the
   free tracklet beside the segment in at least :data:`COVER` of its frames, the segment's
   labels are withdrawn and the free points take the marker's label. Where the template's
   verdict is strong (:data:`STRONG_RATIO` times as far, :data:`STRONG_MM` farther), it is
   enough that this model does not put the marker clearly nearer the labels (by
   :data:`AGAINST`): a take's model that never saw the marker in the segment's expression
   has no verdict of its own.

Either model alone errs: the template misses expressions it never saw by 5-13 mm, and a
true marker's segment can have a ghost beside it that the template puts nearer; the take's
model puts the marker on the ghost it learnt. One model is learnt again per take, and only
when a segment is contested.
"""

from __future__ import annotations

import numpy as np

from .ppca import leave_one_out

#: segments at least this long (s) are judged
MIN_S = 0.5
#: free points within this (mm) of the labelled one are its rivals
NEAR_MM = 25.0
#: the template contests a segment when it puts the marker PRE_RATIO times as far from the
#: labelled points as from the rival's, and PRE_MM farther (medians over the frames shared)
PRE_RATIO = 0.6
PRE_MM = 2.0
#: the take's model learnt without the contested segments decides: RATIO times as far and
#: MARGIN_MM farther, the rival beside the segment in at least COVER of its frames
RATIO = 0.5
MARGIN_MM = 2.0
COVER = 0.2
#: where the template's verdict is this strong (STRONG_RATIO times as far, STRONG_MM
#: farther), it is enough that the take's model does not put the marker clearly nearer the
#: labels (their distance at least 1 / AGAINST of the rival's)
STRONG_RATIO = 0.35
STRONG_MM = 4.0
AGAINST = 1.25
#: each rival is judged on at most this many of its frames, spread over them
JUDGE_FRAMES = 24
#: the template's conditionals: a noise of this fraction of its mean variance per coordinate
TEMPLATE_NOISE = 0.01


def rivals(pts, src, chain, pose, segs, use, mm: float, fps: float, chunk: int = 256):
    """(marker, start, stop, frames, slots) of every labelled segment in ``segs`` (marker,
    start, stop) of a marker in ``use`` and each free tracklet beside it (in at least
    :data:`COVER` of the segment's frames and half of :data:`MIN_S`), distances in chunks
    of ``chunk`` frames."""
    T, M = src.shape
    lab = np.full(pts.shape[:2], -1)
    tt, mm_ = np.nonzero(src >= 0)
    lab[tt, src[tt, mm_]] = mm_
    free = (lab < 0) & np.isfinite(pts).all(2) & (chain >= 0)
    free &= np.isfinite(pose[0]).all((1, 2))[:, None]
    minf = max(2, int(round(MIN_S * fps)))
    segs = [(m, s, e) for m, s, e in segs if e - s >= minf and m in use]
    sid = np.full((T, M), -1)
    for k, (m, s, e) in enumerate(segs):
        sid[s:e, m] = k
    # the free points of each frame first (a few), then their distances to every label
    order = np.argsort(~free, axis=1, kind="stable")
    F = max(1, int(free.sum(1).max()))
    slot = order[:, :F]
    ok = np.take_along_axis(free, slot, 1)
    Y = np.where(ok[..., None], np.take_along_axis(pts, slot[..., None], 1), np.nan)
    X = np.where((sid >= 0)[..., None],
                 np.take_along_axis(pts, np.maximum(src, 0)[..., None], 1), np.nan)
    found = []
    for a in range(0, T, chunk):
        D = np.linalg.norm(X[a:a + chunk, :, None] - Y[a:a + chunk, None], axis=3)
        f, m, j = np.nonzero(D <= NEAR_MM * mm)
        found.append((f + a, m, slot[f + a, j]))
    f, m, p = (np.concatenate(x) for x in zip(*found, strict=True))
    if not len(f):
        return []
    n_chains = int(chain.max()) + 1
    key = sid[f, m].astype(np.int64) * n_chains + chain[f, p]
    order = np.argsort(key, kind="stable")
    f, m, p, key = f[order], m[order], p[order], key[order]
    u, start, cnt = np.unique(key, return_index=True, return_counts=True)
    out = []
    for k, a, n in zip(u, start, cnt, strict=True):
        mk, s, e = segs[int(k // n_chains)]
        if n >= max(2, minf // 2, COVER * (e - s)):
            out.append((mk, s, e, f[a:a + n], p[a:a + n]))
    return out


def _spread(n: int) -> np.ndarray:
    """At most :data:`JUDGE_FRAMES` indices spread evenly over ``n``."""
    return np.unique(np.linspace(0, n - 1, min(n, JUDGE_FRAMES)).round().astype(int))


def _distances(pts, H, pose, pred, m, g, p):
    """(labelled, rival): the median distances from where ``pred`` (T, M, 3) puts marker
    ``m`` in frames ``g`` to its labelled points there (``H``, head frame) and to the rival
    points ``p``; None where ``pred`` has fewer than 2 of those frames."""
    rot, shift = pose
    q = pred[g, m]
    ok = np.isfinite(q).all(1)
    if ok.sum() < 2:
        return None
    g, p, q = g[ok], p[ok], q[ok]
    ex = np.median(np.linalg.norm(H[g, m] - q, axis=1))
    ey = np.median(np.linalg.norm(np.einsum("nj,nji->ni", pts[g, p] - shift[g], rot[g]) - q,
                                  axis=1))
    return float(ex), float(ey)


def _nearer(d, ratio: float, margin: float) -> bool:
    """Whether distances ``d`` (labelled, rival) put the rival ``ratio`` times as near and
    ``margin`` nearer."""
    return d[1] < ratio * d[0] and d[0] - d[1] > margin


def contest(pts, src, chain, pose, H, template, trust, use, segs, mm: float, fps: float,
            learn):
    """Judge every labelled segment against the free tracklets beside it (module docstring).
    ``H`` (T, M, 3) the labelled points in the head frame, ``template`` the labelling
    :class:`~jaxface.capture.template.Template`, ``trust`` (T, M) the labels that taught the
    take's model of the markers ``use``; ``learn(trusted, markers)`` learns that model again
    from other labels (the model and the markers it learnt; None: too few). Returns the new
    ``src``, the (T, M) labels withdrawn and the (T,) count of labels given."""
    T, M = src.shape
    none = src, np.zeros((T, M), bool), np.zeros(T, np.int64)
    cands = rivals(pts, src, chain, pose, segs, set(use.tolist()), mm, fps)
    if not cands:
        return none
    judged = [(m, s, e, g, p, _spread(len(g))) for m, s, e, g, p in cands]
    need = np.unique(np.concatenate([g[j] for *_, g, _, j in judged]))
    seen = np.isfinite(H).all(2)
    mean = np.asarray(template.mean, np.float64).reshape(-1)
    s2 = np.asarray(template.scale, np.float64) ** 2
    tp = np.full((T, M, 3), np.nan)
    tp[need] = leave_one_out(mean, np.asarray(template.basis, np.float64), s2,
                             TEMPLATE_NOISE * s2.sum() / len(mean),
                             np.nan_to_num(H[need]), seen[need])
    contested = []
    for c in judged:
        d = _distances(pts, H, pose, tp, c[0], c[3][c[5]], c[4][c[5]])
        if d is not None and _nearer(d, PRE_RATIO, PRE_MM * mm):
            contested.append((*c, _nearer(d, STRONG_RATIO, STRONG_MM * mm)))
    if not contested:
        return none
    t2 = trust.copy()
    for m, s, e, *_ in contested:  # the take's model, without what is contested
        t2[s:e, m] = False
        seen[s:e, m] = False
    model, use = learn(t2, use)  # a marker left without labels gets no verdict
    learnt = set(use.tolist())
    contested = [c for c in contested if c[0] in learnt]
    if model is None or not contested:
        return none
    need = np.unique(np.concatenate([c[3][c[5]] for c in contested]))
    pred = np.full((T, M, 3), np.nan)
    pred[need[:, None], use[None, :]] = leave_one_out(
        model.mean, model.basis, model.scale**2, model.noise**2,
        np.nan_to_num(H[need][:, use]), seen[need][:, use])
    out = src.copy()
    gone = np.zeros((T, M), bool)
    given = np.zeros((T, M), bool)
    taken = np.zeros(pts.shape[:2], bool)
    tt, mm_ = np.nonzero(src >= 0)
    taken[tt, src[tt, mm_]] = True
    for m, s, e, g, p, j, strong in contested:
        d = _distances(pts, H, pose, pred, m, g[j], p[j])
        if d is None or not (_nearer(d, RATIO, MARGIN_MM * mm)
                             or (strong and d[1] <= AGAINST * d[0])):
            continue
        seg = np.arange(s, e)
        mine = out[seg, m] == src[seg, m]  # the segment's labels not yet moved
        gone[seg[mine], m] = True
        out[seg[mine], m] = -1
        g, p = g[~taken[g, p]], p[~taken[g, p]]  # a point another rival took stays its
        out[g, m] = p
        taken[g, p] = True
        given[g, m] = True
    return out, gone, given.sum(1)
