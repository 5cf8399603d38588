"""Labelling: unlabelled 3-D points (ghosts, occlusions, slots that change meaning from frame to
frame) named after the markers of a labelled take of the same actor.

The template is a deformable face: the marker model (:mod:`jaxface.capture.model`, PPCA of the
labelled take in its head frame) placed by a rigid head pose. Every frame of the unlabelled take
is labelled in three steps:

1. **Predict** each marker from the previous frame's fit (a frame without one, the first, or
   one where tracking was lost, is registered globally: the template's mean shape from several
   head turns, each refined by assignment and pose fits, the best kept).
2. **Assign** points to markers by an optimal one-to-one assignment (Hungarian) with a null
   choice for every marker: a marker takes a point only if it is closer than the marker's gate
   (what its prediction is worth: tight for a marker fitted in the previous frame, wider for
   one coming back from a gap), so a point that is no marker (a ghost, a reflection a few
   millimetres off) is left out, and a marker without its point is a gap.
3. **Fit** the head pose and the model's shape to the assigned points, predict every marker
   again from that fit, and assign once more (a marker seen again after a gap is looked for
   between where its neighbours have carried it since it was last seen and where their points
   say the model's shape errs now).

A lost marker is looked for again among the points nobody took, but never on a point that was
there beside its own while it was seen (one marker is one point: a ghost that sat near it);
one taken back that way keeps its label only if its point lasts (:data:`REID_CONFIRM_S`): a
reflection off a hidden marker is brief. Each marker's remembered offset from the model is
held within :data:`OFFSET_MAX_MM`.

Then **tracklets**: points that continue from frame to frame without ambiguity are chained,
and a chain whose labels disagree takes its majority label (a frame where two neighbours
swapped is mended; a chain that is mostly no marker is left out as a whole). A label that is
still doubtful (its point is near the gate, or a second point is almost as close) is
**uncertain** and left out by default: a wrong label is worse than a gap, which the gap fill
handles. A chain whose remaining labels all name one marker carries it to its other frames.
"""

from __future__ import annotations

import numpy as np

from ..errors import JaxfaceError
from ..units import scale_factor
from .fitting import Fit, assign, fit_pose
from .reentry import beside, doubtful_starts, held, neighbour_guess, neighbours_say, unconfirmed
from .rigid import turn_starts
from .spans import agree_on, run_spans
from .take import Take
from .template import Template, build_template, refit_template
from .tracklets import chains, extend, vote
from .verify import check

#: gates in mm (scaled to the take's units): a marker fitted in the previous frame, and one
#: predicted from the others only (back from a gap)
GATE_TRACKED_MM = 3.0
GATE_PREDICTED_MM = 2.5
#: a lost marker is looked for this far from its guess, and taken back when the same point
#: stays its nearest for this many frames; a point this close to a labelled one is its
#: reflection
GATE_REID_MM = 15.0
REID_FRAMES = 10
#: a point followed back (each frame's step within BESIDE_LINK_MM, and unambiguous, for at most
#: BESIDE_S seconds) to a frame where it was there beside the marker's own is not that marker
#: (a ghost that sat near a marker does not take its label when the marker is hidden)
BESIDE_LINK_MM = 2.0
BESIDE_S = 2.0
REFLECTION_MM = 6.5
#: a marker taken back that way, or one that moved to a new point with an uncertain label,
#: stays labelled only if its point then lasts this long (s): a reflection off a hidden marker
#: is brief, the marker itself comes back to stay
REID_CONFIRM_S = 0.5
#: how far (mm) a marker may sit from where the template's shape puts it, in the head frame:
#: what it was last seen to differ by, and where its neighbours carry it back from a gap, are
#: held within this (a label that went astray once does not send its guess astray for good)
OFFSET_MAX_MM = 8.0
#: how much of a marker's new offset from the model a frame takes (the rest: the previous
#: frames', so the prediction carries less of one sample's noise)
SMOOTH = 0.5
#: a frame registered on its own (``independent``): rounds of assignment and fit within a
#: wide gate, so that the model's shape follows an expression the template is far from, then
#: the final assignment within a tight one (few more wrong labels): 0.4 times the distance to
#: the marker's nearest neighbour, within these bounds (mm)
GATE_SINGLE_MM = 12.0
SINGLE_ROUNDS = 3
GATE_SINGLE_FINAL_MM = (5.0, 6.0)
#: the neighbours that carry a marker back from a gap
NEIGHBOURS = 4
#: a registration refines every start with these gates (mm), then the REGISTER_KEEP best
#: with the fine ones
REGISTER_COARSE_MM = (20.0, 10.0)
REGISTER_FINE_MM = (6.0, 4.0, GATE_TRACKED_MM)
REGISTER_KEEP = 4
#: the fit's noise floor (mm per coordinate): a capture's own noise
NOISE_MM = 0.3
#: a label is uncertain when its point is farther than this fraction of its gate, or a second
#: point is within this factor of the first's distance
UNCERTAIN_GATE = 0.95
UNCERTAIN_RATIO = 1.25
#: tracking is lost (a global registration follows) when fewer than this fraction of the
#: markers are assigned
LOST = 0.5
#: a tracklet link (:func:`jaxface.capture.tracklets.vote`): the nearest point in the next
#: frame, within this (mm), and clearly nearer than the second nearest (ratio)
LINK_MM = 3.0
LINK_RATIO = 2.0
#: the take's spans are tracked side by side (:mod:`~jaxface.capture.spans`); a span whose
#: labels agree with the span before it less than this in the frames both tracked is tracked
#: again, on from where that one started
SPAN_AGREE = 0.95
EXTEND_LABELS = 10  # a tracklet labelled this often, all one marker, labels all its frames


def _reidentify(f, Y, ok, idx, guess, near, cand, src, mm, taken_back, pts, fps, banned):
    """Markers still without a point, matched to the points nobody took (within
    ``GATE_REID_MM`` of their guess, not a reflection of a labelled point): a match that
    continues the marker's candidate of the previous frames (within ``LINK_MM``) for
    ``REID_FRAMES`` frames is accepted, in this frame (``idx``) and the candidate's earlier
    frames (``src``); ``taken_back`` gets (marker, first frame) of each. A point that was
    there beside the marker's own while it was seen (:func:`~jaxface.capture.reentry.beside`)
    is never its match, nor are that point's continuations (``banned``: marker -> where the
    point is now)."""
    lost = np.flatnonzero(idx < 0)
    for m in [m for m in banned if idx[m] >= 0]:
        del banned[m]  # seen again
    taken = np.zeros(len(Y), bool)
    taken[idx[idx >= 0]] = True
    free = np.flatnonzero(~taken)
    if len(free) and (idx >= 0).any():
        A, B = Y[free], Y[idx[idx >= 0]]
        d2 = sum((A[:, None, k] - B[None, :, k]) ** 2 for k in range(3))
        free = free[(d2 > (near[idx >= 0] ** 2)[None]).all(1)]
    if not len(free):
        for m in lost:
            cand.pop(int(m), None)
            banned.pop(int(m), None)
        return
    gate, link = GATE_REID_MM * mm, BESIDE_LINK_MM * mm
    forbid = np.zeros((len(lost), len(free)), bool)
    for a, m in enumerate(lost):
        if int(m) in banned:  # the banned point, followed
            dd = np.linalg.norm(Y[free] - banned[int(m)], axis=1)
            b = int(np.argmin(dd))
            if dd[b] <= link:
                forbid[a, b] = True
                banned[int(m)] = Y[free[b]]
            else:
                del banned[int(m)]
    checked = forbid.copy()
    for _ in range(4):  # the matches checked, until none is a point seen beside its marker
        j, d, _ = assign(guess[lost], Y[free], np.full(len(lost), gate), forbid)
        found = False
        for a, b in enumerate(j):
            m = int(lost[a])
            if b < 0 or checked[a, b] or m in cand:  # a candidate continues its own chain
                continue
            checked[a, b] = True
            if beside(pts, src, f, Y[free[b]], m, link, LINK_RATIO, int(round(BESIDE_S * fps))):
                forbid[a, b] = found = True
                banned[m] = Y[free[b]]
        if not found:
            break
    else:
        j, d, _ = assign(guess[lost], Y[free], np.full(len(lost), gate), forbid)
    for m, jj in zip(lost, j, strict=True):
        m = int(m)
        if jj < 0:
            cand.pop(m, None)
            continue
        p = Y[free[jj]]
        hist = cand.get(m, [])
        if hist and (hist[-1][0] != f - 1 or np.linalg.norm(hist[-1][2] - p) > LINK_MM * mm):
            hist = []
        hist.append((f, int(ok[free[jj]]), p))
        cand[m] = hist
        if len(hist) >= REID_FRAMES:
            idx[m] = free[jj]
            taken_back.append((m, hist[0][0]))
            for ff, slot, _p in hist[:-1]:
                if src[ff, m] < 0 and slot not in src[ff]:
                    src[ff, m] = slot
            cand.pop(m, None)


def _register(tpl: Template, Y, noise, mm, turns, cache=None):
    """Global registration without a prior: the mean shape turned by each of ``turns`` about
    the points' centroid, refined by assignment and fits with shrinking gates; the best fit.
    Every turn gets the coarse gates; only the ``REGISTER_KEEP`` best go on to the fine ones
    (a turn far from the face's own does not recover there)."""
    c_s = tpl.mean.mean(0)
    c_y = Y.mean(0)
    M = tpl.n_markers

    def refine(f, gates):
        for g in gates:
            idx, d, _ = assign(f.place(), Y, np.full(M, g * mm))
            nf = fit_pose(tpl, Y, idx, noise, shape=g <= 6.0, cache=cache)
            if nf is None:
                return None
            f = nf
        return f

    def cost(f, g):
        idx, d, _ = assign(f.place(), Y, np.full(M, g * mm))
        return float(np.sum(np.where(idx >= 0, (d / (g * mm)) ** 2, 1.0)))

    coarse = []
    for R0 in turns:
        f = refine(Fit(R0, c_y - R0 @ c_s, tpl.mean, None), REGISTER_COARSE_MM)
        if f is not None:
            coarse.append((cost(f, REGISTER_COARSE_MM[-1]), len(coarse), f))
    best, best_cost = None, np.inf
    for _c, _i, f in sorted(coarse, key=lambda x: x[:2])[:REGISTER_KEEP]:
        f = refine(f, REGISTER_FINE_MM)
        if f is not None:
            c = cost(f, GATE_TRACKED_MM)
            if c < best_cost:
                best, best_cost = f, c
    return best


def _track(pts, tpl, mm, fps, independent, max_turn_deg):
    """One labelling pass over the points ``pts`` (T, P, 3): (src, uncertain, registered,
    where) before the tracklet vote."""
    T, P, _ = pts.shape
    M = tpl.n_markers
    noise = NOISE_MM * mm
    turns = turn_starts(max_turn_deg)
    src = np.full((T, M), -1)
    uncertain = np.zeros((T, M), bool)
    registered = np.zeros(T, bool)
    fit, prev_seen = None, np.ones(M, bool)
    where = np.full((T, M, 3), np.nan)  # every marker where the frame's fit puts it
    rot, shift = np.full((T, 3, 3), np.nan), np.full((T, 3), np.nan)  # each frame's head pose
    off = np.zeros((M, 3))  # what each marker differs from the model by (head frame)
    loc = np.full((T, M, 3), np.nan)  # each marker's point in the head frame, where seen
    last_seen = np.full(M, -1)
    dist = np.linalg.norm(tpl.mean[:, None] - tpl.mean[None], axis=2)
    nbr = np.argsort(dist, axis=1)[:, 1:NEIGHBOURS + 1]
    # a point this close to a labelled one is its reflection, not another marker
    near = np.minimum(REFLECTION_MM * mm, 0.6 * np.sort(dist, axis=1)[:, 1])
    # a single frame's final gate: wide enough for an expression the template misses, but
    # short of where a marker's neighbour could be
    final_gate = np.clip(0.4 * np.sort(dist, axis=1)[:, 1], GATE_SINGLE_FINAL_MM[0] * mm,
                         GATE_SINGLE_FINAL_MM[1] * mm)
    cand = {}  # marker -> [(frame, slot, point)]: a lost marker's candidate, frame by frame
    banned = {}  # marker -> a point seen beside it, followed (never its match)
    taken_back = []  # (marker, first frame) of each marker taken back by _reidentify
    vel = np.zeros((M, 3))
    cache = {}  # the shape's posterior per pattern of markers seen (fit_pose)
    fin = np.isfinite(pts).all(2)
    for f in range(T):
        ok = np.flatnonzero(fin[f])
        Y = pts[f, ok]
        if len(Y) < 3:
            fit = None
            continue
        idx = None
        if fit is not None and not independent:
            gate = np.where(prev_seen, GATE_TRACKED_MM * mm,
                            np.maximum(GATE_PREDICTED_MM * mm, 2.0 * fit.sd))
            idx, d, _ = assign(fit.place(off) + vel, Y, gate)
            if (idx >= 0).sum() < LOST * M:
                idx = None
        last = fit
        if idx is None:
            fit = _register(tpl, Y, noise, mm, turns, cache)
            registered[f] = True
            if fit is None:
                continue
            off[:], vel[:], last = 0.0, 0.0, None
            last_seen[:] = -1
            prev_seen = np.ones(M, bool)
        else:
            fit = fit_pose(tpl, Y, idx, noise, off=off, cache=cache) or fit
        # the second assignment, around this frame's own fit; a marker back from a gap where
        # its neighbours moved it since it was last seen
        guess = fit.place(off)
        if idx is not None:
            back = neighbour_guess(loc, last_seen, nbr, (Y[idx[idx >= 0]] - fit.t) @ fit.R,
                                    idx >= 0, ~prev_seen)
            good = np.isfinite(back).all(1)
            back[good] = fit.S[good] + held(back[good] - fit.S[good], OFFSET_MAX_MM * mm)
            guess[good] = back[good] @ fit.R.T + fit.t
            # and where the neighbours' points say the template's shape errs now: the mean of
            # both where the marker was seen before, the neighbours' alone where not
            lost = ~prev_seen
            said = neighbours_say(fit, Y, idx, nbr)
            guess[lost & good] = 0.5 * (guess[lost & good] + said[lost & good])
            guess[lost & ~good] = said[lost & ~good]
        gate = np.where(prev_seen, GATE_TRACKED_MM * mm,
                        np.maximum(GATE_PREDICTED_MM * mm, 2.0 * fit.sd))
        if independent:  # the frame's own fit is all there is
            gate = np.maximum(GATE_SINGLE_MM * mm, 2.0 * fit.sd)
        first = idx
        idx, d, second = assign(guess, Y, gate)
        if first is None or not np.array_equal(first, idx):  # else the fit stands
            nf = fit_pose(tpl, Y, idx, noise, off=off, cache=cache)
            if nf is not None:
                fit = nf
        for r in range(SINGLE_ROUNDS + 1 if independent else 0):  # refit on what it sees
            guess = fit.place(off)
            last_round = r == SINGLE_ROUNDS
            if last_round:  # the fit moved where its neighbours' points say it errs
                guess = neighbours_say(fit, Y, idx, nbr)
            gate = np.maximum(final_gate if last_round else GATE_SINGLE_MM * mm, 2.0 * fit.sd)
            prev = idx
            idx, d, second = assign(guess, Y, gate)
            if last_round:  # and once more, from the points the tight gate took
                guess = neighbours_say(fit, Y, idx, nbr)
                idx, d, second = assign(guess, Y, gate)
                break
            if np.array_equal(prev, idx):
                continue
            nf = fit_pose(tpl, Y, idx, noise, off=off, cache=cache)
            if nf is not None:
                fit = nf
        seen = idx >= 0
        if not independent and not seen.all() and len(Y) > seen.sum():
            _reidentify(f, Y, ok, idx, guess, near, cand, src, mm, taken_back, pts, fps,
                        banned)
            seen = idx >= 0
        where[f], rot[f], shift[f] = guess, fit.R, fit.t
        loc[f, seen] = (Y[idx[seen]] - fit.t) @ fit.R
        new = (Y[idx[seen]] - fit.t) @ fit.R - fit.S[seen]
        w = np.where(prev_seen[seen] & (last_seen[seen] == f - 1), SMOOTH, 1.0)[:, None]
        off[seen] = held((1.0 - w) * off[seen] + w * new, OFFSET_MAX_MM * mm)  # noise averaged
        last_seen[seen] = f
        if last is not None:  # the model's own motion, damped, for the next prediction
            vel = 0.7 * (fit.place() - last.place())
        src[f] = np.where(seen, ok[np.maximum(idx, 0)], -1)
        uncertain[f] = seen & ((d > UNCERTAIN_GATE * gate) | (second < UNCERTAIN_RATIO * d))
        prev_seen = seen
    taken_back += doubtful_starts(pts, src, uncertain, LINK_MM * mm)
    unconfirmed(pts, src, taken_back, int(round(REID_CONFIRM_S * fps)), LINK_MM * mm)
    return src, uncertain, registered, where, (rot, shift)


def label_take(raw: Take, template, *, keep_uncertain: bool = False, independent: bool = False,
               model=None, max_turn_deg: float = 40.0,
               refit: bool | None = None, workers: int | None = None) -> tuple[Take, dict]:
    """Label the points of ``raw`` (any names, any number of slots) with the markers of
    ``template`` (a labelled :class:`Take` of the same actor and marker set, or a
    :class:`Template`). Returns the labelled take (the template's names, ``raw``'s rate and
    units; a marker not seen is a gap) and a report with per-frame counts (``labelled``,
    ``ghosts``, ``missing``, ``uncertain``, ``relabelled``), the point each marker took
    (``source``, (T, M) slot index or -1) and totals.

    ``independent``: every frame registered on its own (frames far apart, not a take);
    ``refit`` (default: ``independent``): labelled a second time from the template refitted
    with the first labelling (:func:`~jaxface.capture.template.refit_template`): frames far
    apart, or a template that lacks the take's expressions (its first seconds, say);
    ``keep_uncertain``: keep doubtful labels instead of leaving gaps;
    ``workers``: processes that track the take's spans side by side (default: the cores; the
    labels are the same with any number, :mod:`~jaxface.capture.spans`)."""
    if not isinstance(raw, Take):
        raise JaxfaceError(f"raw: expected a Take, got {type(raw).__name__}")
    tpl = template if isinstance(template, Template) else build_template(template, model)
    if independent if refit is None else refit:
        first, _ = label_take(raw, tpl, independent=independent, max_turn_deg=max_turn_deg,
                              refit=False, workers=workers)
        tpl = refit_template(tpl, first)  # what those frames show that the template lacks
    mm = scale_factor("mm", tpl.units)  # template units per mm
    pts = raw.to_units(tpl.units).markers.astype(np.float64)
    got = []  # the take's spans tracked side by side; its tracklets chained meanwhile
    src, uncertain, registered, where, pose = run_spans(
        "jaxface.capture.label:_track", pts, (tpl, mm, raw.fps, independent, max_turn_deg),
        raw.fps, workers, align=agree_on(0, SPAN_AGREE),
        meanwhile=lambda: got.append(chains(pts, LINK_MM * mm, LINK_RATIO)))
    (T, M), tracklets = src.shape, got[0]
    src, relabelled = vote(pts, src, LINK_MM * mm, LINK_RATIO, tracklets)
    uncertain &= src >= 0
    keep = (src >= 0) & ~uncertain if not keep_uncertain else src >= 0
    final = np.where(keep, src, -1)
    withdrawn = np.zeros(T, np.int64)
    if not independent:  # a marker lost while its point went on, unambiguously, takes it
        final, extended = extend(final, tracklets, EXTEND_LABELS)
        final, withdrawn, added = check(pts, final, tracklets, pose, mm, raw.fps, tpl.units,
                                        EXTEND_LABELS, tpl)  # by the take's own face
        relabelled = relabelled + extended + added
    tt, mm_ = np.nonzero(final >= 0)
    taken = np.zeros(pts.shape[:2], bool)
    taken[tt, final[tt, mm_]] = True
    # uncertain labels left out: neither their marker nor their point labelled after all
    left = (src >= 0) & ~keep & (final < 0) & ~np.take_along_axis(taken, np.maximum(src, 0), 1)
    out = np.full((T, M, 3), np.nan)
    out[tt, mm_] = pts[tt, final[tt, mm_]]
    present = np.isfinite(pts).all(2).sum(1)
    labelled = (final >= 0).sum(1)
    report = {
        "labelled": labelled, "ghosts": present - labelled - left.sum(1), "missing": M - labelled,
        "uncertain": uncertain.sum(1) if keep_uncertain else left.sum(1),
        "relabelled": relabelled, "withdrawn": withdrawn,
        "registered": registered, "source": final,
        "uncertain_kept": bool(keep_uncertain), "predicted": where,
    }
    report["totals"] = {k: int(np.sum(report[k])) for k in
                        ("labelled", "ghosts", "missing", "uncertain", "relabelled",
                         "withdrawn", "registered")}
    report["totals"]["points"] = int(present.sum())
    labelled_take = Take(out.astype(np.float32), tpl.names, raw.fps, tpl.units,
                         {**raw.meta, "labelled_from": "template"})
    return labelled_take.to_units(raw.units) if raw.units != tpl.units else labelled_take, report
