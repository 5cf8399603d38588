"""Labels checked against the take's own face (a labeller's last step,
:mod:`jaxface.capture.label`).

A marker's labels come in segments: runs of consecutive frames on one tracklet (one point
followed without ambiguity, :func:`jaxface.capture.tracklets.chains`). A long segment is
almost always right; the wrong labels a tracker leaves are short ones, mostly a reflection a
few millimetres off a marker that took its label while the marker was hidden, or beside it.

So the segments that last :data:`SHORT_S` or longer teach a marker-space model of this take
(:func:`jaxface.capture.model.fit_model`, in the head frame of the labeller's fit), and every
shorter one is checked against it. Each frame's marker is predicted from the other markers'
points in that frame (the model's conditional, leaving the marker out:
:func:`jaxface.capture.ppca.leave_one_out`, every marker of a frame at once). A short segment
with long ones of its marker on both sides (:data:`SIDES`; else the model may never have
seen the marker in the expression it is in) is withdrawn when its median residual departs by
more than :data:`DEPART_MM` from both

* what the model misses the marker by in its long segments nearby (their mean residual
  within :data:`WINDOW_S`), and
* the median residual of the marker's other labels within :data:`LOCAL_S` (where there are
  some): during a fast expression a true marker's labels come in short segments, and the
  model may miss all of them alike; a reflection departs from its marker's own labels too.

A reflection sits 3-6 mm off its marker, a true marker's point within a millimetre or two of
where the model puts it. Then a marker still without a label in a frame takes the free point
within :data:`SNAP_MM` of the model's prediction (its long-segment residual added), if no
other free point is nearly as close.

The model learns from at most :data:`FIT_FRAMES` frames spread over the take, and the
conditionals cost one K x K inverse per pattern of markers seen, so the cost is linear in T.
"""

from __future__ import annotations

import numpy as np

from .model import fit_model
from .ppca import leave_one_out
from .rivals import contest
from .take import Take
from .tracklets import extend, one_marker

#: segments at least this long (s) teach the model; shorter ones are checked
SHORT_S = 0.5
#: a short segment departing by more than this (mm, its median residual) from both
#: references is withdrawn
DEPART_MM = 2.5
#: the first reference: the marker's residual in its long segments' frames within this (s)
#: either side, at least REFERENCE of them (else no verdict)
WINDOW_S = 2.0
REFERENCE = 5
#: and at least SIDES long-segment frames of the marker within WINDOW_S before the segment and
#: as many after it: a marker coming back into an expression it was never seen in before
#: (in a long segment) is one the model cannot judge
SIDES = 5
#: every REFERENCE_STRIDE-th frame of a long segment is enough to measure the residual by
REFERENCE_STRIDE = 3
#: the second: the median residual of the marker's other labels within this (s), where there
#: are at least REFERENCE
LOCAL_S = 2.0
#: a marker without a label takes the free point within this (mm) of where the model puts it,
#: if the second nearest free point is SNAP_RATIO times as far
SNAP_MM = 2.0
SNAP_RATIO = 1.5
#: the model: this many components, EM iterations (the gap fill's kind of model, its noise
#: held at 1 % of a coordinate's variance: the conditionals' ridge), learnt from at most
#: FIT_FRAMES frames spread over the take; markers with fewer long-segment frames than
#: MIN_FRAMES, or fewer than MIN_ROWS among those the model learns from, are not checked
RANK = 20
ITERATIONS = 8
MIN_FRAMES = 20
MIN_ROWS = 5
FIT_FRAMES = 1000


def segments(src, chain) -> list[tuple[int, int, int]]:
    """(marker, start, stop) of every run of a marker's labels on one tracklet in consecutive
    frames; ``src`` (T, M) slot per marker (-1: none), ``chain`` (T, P) tracklet per slot."""
    T, M = src.shape
    cid = np.where(src >= 0, np.take_along_axis(chain, np.maximum(src, 0), 1), -1)
    out = []
    for m in range(M):
        c = cid[:, m]
        cut = np.flatnonzero(c[1:] != c[:-1]) + 1
        for s, e in zip(np.r_[0, cut], np.r_[cut, T], strict=True):
            if c[s] >= 0:
                out.append((m, int(s), int(e)))
    return out


def _window_mean(R, rows, T, half):
    """(T, 3) mean of residuals ``R`` (n, 3) at frames ``rows`` within ``half`` frames of each
    frame, and (T,) how many."""
    acc = np.zeros((T + 1, 3))
    cnt = np.zeros(T + 1)
    np.add.at(acc, rows + 1, R)
    np.add.at(cnt, rows + 1, 1.0)
    acc, cnt = np.cumsum(acc, 0), np.cumsum(cnt)
    f = np.arange(T)
    a, b = np.clip(f - half, 0, T), np.clip(f + half + 1, 0, T)
    n = cnt[b] - cnt[a]
    return (acc[b] - acc[a]) / np.maximum(n, 1.0)[:, None], n


def check(pts, src, tracklets, pose, mm: float, fps: float, units: str = "mm",
          min_labels: int = 10, template=None):
    """Withdraw the short segments of ``src`` (T, M) that the take's own model says are not
    their marker, and label markers where the model finds their point. ``pts`` (T, P, 3) the
    points, ``tracklets`` their :func:`~jaxface.capture.tracklets.chains`, ``pose`` (R (T, 3,
    3), t (T, 3)) each frame's head pose (NaN: none), ``mm`` take units per mm (``units``
    their name); ``min_labels``: of a tracklet that carries its label after a withdrawal
    (:func:`~jaxface.capture.tracklets.extend`). Returns the
    new ``src`` and per-frame counts of labels withdrawn and labels added (carried along a
    tracklet again, or given by the model)."""
    T, M = src.shape
    none = np.zeros(T, np.int64)
    rot, shift = pose
    chain = tracklets[0]
    H = np.full((T, M, 3), np.nan)  # each labelled point in the head frame
    tt, mm_ = np.nonzero(src >= 0)
    H[tt, mm_] = np.einsum("nj,nji->ni", pts[tt, src[tt, mm_]] - shift[tt], rot[tt])
    short = max(2, int(round(SHORT_S * fps)))
    segs = segments(src, chain)
    trust = np.zeros((T, M), bool)
    for m, s, e in segs:
        if e - s >= short:
            trust[s:e, m] = True
    trust &= np.isfinite(H).all(2)
    rows = np.unique(np.linspace(0, T - 1, min(T, FIT_FRAMES)).round().astype(int))

    def learn(trusted, markers):
        """The take's model of its ``trusted`` labels (T, M) of ``markers``, and the markers
        it learnt (None: fewer than 4). A marker seen for a moment of a long take may fall
        between the frames the model learns: it is left out."""
        use = markers[(trusted[:, markers].sum(0) >= MIN_FRAMES)
                      & (trusted[rows][:, markers].sum(0) >= MIN_ROWS)]
        if len(use) < 4:
            return None, use
        X = np.where(trusted[:, use, None], H[:, use], np.nan)
        return fit_model(Take(X[rows].astype(np.float32), tuple(str(m) for m in use), fps,
                              units), rank=min(RANK, 3 * len(use) - 1),
                         iterations=ITERATIONS), use

    model, use = learn(trust, np.arange(M))
    if model is None:
        return src, none, none
    usable = set(use.tolist())
    checked = [(m, s, e) for m, s, e in segs if e - s < short and m in usable]
    posed = np.isfinite(rot).all((1, 2))
    half = int(round(WINDOW_S * fps))
    pred = np.full((T, M, 3), np.nan)  # every marker from its frame's other labels
    seen = np.isfinite(H[:, use]).all(2)  # every label (the model learnt from the long ones)
    P = leave_one_out(model.mean, model.basis, model.scale**2, model.noise**2,
                      np.nan_to_num(H[:, use]), seen)
    enough = (seen.sum(1)[:, None] - seen) >= 3  # three other markers at least
    pred[:, use] = np.where((enough & posed[:, None])[..., None], P, np.nan)
    off = np.full((T, M, 3), np.nan)  # what the model misses it by, from its long segments
    for m in use:
        ref = np.flatnonzero(trust[:, m] & np.isfinite(pred[:, m]).all(1))[::REFERENCE_STRIDE]
        mean, n = _window_mean(H[ref, m] - pred[ref, m], ref, T, half)
        off[:, m] = np.where((n >= REFERENCE)[:, None], mean, np.nan)
    res = H - pred
    local = int(round(LOCAL_S * fps))
    out = src.copy()
    withdrawn = np.zeros((T, M), bool)
    ctrust = np.concatenate([np.zeros((1, M)), np.cumsum(trust, 0)])
    for m, s, e in checked:
        before = ctrust[s, m] - ctrust[max(0, s - half), m]
        after = ctrust[min(T, e + half), m] - ctrust[e, m]
        if min(before, after) < SIDES:  # the model has not seen the marker on both sides
            continue
        r = res[s:e, m]
        r = r[np.isfinite(r).all(1)]
        if not len(r):
            continue
        near = np.r_[max(0, s - local):s, e:min(T, e + local)]
        near = near[np.isfinite(res[near, m]).all(1)]
        refs = [off[(s + e - 1) // 2, m]]  # what the model misses the marker by nearby
        if len(near) >= REFERENCE:  # and by the marker's own labels around it
            refs.append(np.median(res[near, m], axis=0))
        dev = np.median(r, axis=0)
        if all(np.isfinite(q).all() and np.linalg.norm(dev - q) > DEPART_MM * mm for q in refs):
            out[s:e, m] = -1
            withdrawn[s:e, m] = True
    given = np.zeros(T, np.int64)
    if template is not None:  # segments a free point beside them rivals
        out, gone, given = contest(pts, out, chain, pose, H, template, trust, use,
                                   segments(out, chain), mm, fps, learn)
        withdrawn |= gone
    out, split = one_marker(out, tracklets)  # a tracklet that names two markers names one
    withdrawn |= split
    out, carried = extend(out, tracklets, min_labels)
    # markers still without a label: the free point where the model puts them
    at = np.where(posed[:, None, None],
                  np.einsum("tmj,tij->tmi", pred + off, np.nan_to_num(rot)) + shift[:, None],
                  np.nan)
    ft, fm = np.nonzero((out < 0) & np.isfinite(at).all(2))
    added = carried.astype(np.int64) + given
    if len(ft):
        taken = np.zeros(pts.shape[:2], bool)
        t2, m2 = np.nonzero(out >= 0)
        taken[t2, out[t2, m2]] = True
        t2, m2 = np.nonzero(withdrawn)
        taken[t2, src[t2, m2]] = True  # a point just withdrawn is not taken back
        D = np.linalg.norm(pts[ft] - at[ft, fm][:, None], axis=2)
        D[np.isnan(D) | taken[ft]] = np.inf
        order = np.argsort(D, axis=1)[:, :2]
        d1 = np.take_along_axis(D, order[:, :1], 1)[:, 0]
        d2 = np.take_along_axis(D, order[:, 1:2], 1)[:, 0] if D.shape[1] > 1 else \
            np.full(len(ft), np.inf)
        ok = (d1 <= SNAP_MM * mm) & (d2 >= SNAP_RATIO * d1)
        ft, fm, p = ft[ok], fm[ok], order[ok, 0]
        key = ft * pts.shape[1] + p  # a point two markers would take goes to neither
        u, c = np.unique(key, return_counts=True)
        once = np.isin(key, u[c == 1])
        out[ft[once], fm[once]] = p[once]
        added = added + np.bincount(ft[once], minlength=T)
    return out, withdrawn.sum(1), added
