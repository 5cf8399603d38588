"""Head stabilisation: per-frame rigid fits of stabilising markers to their neutral positions.

``kabsch(P, Q)`` gives the rotation and translation with ``R @ p + t ~= q`` (least squares).
:func:`stabilize` fits, for every frame, the stabilising markers of that frame onto their
neutral-frame positions with smooth robust weights (a drifting marker is down-weighted
gradually, never switched off), removes that rigid motion from all markers, and returns the
per-frame head motion (``A_t ~= R_t A_0 + t_t``). ``auto_stabilizers`` picks the subset that
stays most rigid over the take (smallest spread of pairwise distances), leaving out markers
that move with expressions (jaw, chin, lips, cheeks).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from ..errors import JaxfaceError
from .rigid import kabsch_batch
from .take import Take


@dataclass(frozen=True)
class Stabilization:
    take: Take  # the stabilised take
    rotation: np.ndarray  # (T,3,3): A_t ~= R_t A_0 + t_t on the stabilisers
    translation: np.ndarray  # (T,3), take units
    markers: tuple[str, ...]  # the stabilising markers
    rejected: np.ndarray  # (T,) index into markers of the most down-weighted (w < 0.5), or -1
    rms: np.ndarray  # (T,) rigid-fit residual RMS, take units (NaN: transform interpolated)
    keep: bool = False  # re-apply the head motion to the output mesh
    weights: np.ndarray | None = None  # (T, N) robust weights of the stabilisers (0: missing)
    interpolated: np.ndarray | None = None  # (T,) frames whose transform was interpolated

    @property
    def units(self) -> str:
        return self.take.units

    def keeping(self, keep: bool = True) -> Stabilization:
        from dataclasses import replace

        return replace(self, keep=keep)


#: words in marker names that move with expressions: never picked by ``auto`` unless asked
MOVING = ("jaw", "chin", "lip", "mouth", "cheek")


def is_moving(name: str) -> bool:
    n = name.lower()
    return any(w in n for w in MOVING)


def _spread(P) -> float:
    """Second over first singular value of centred points: 0 for a line, ~1 for a blob."""
    X = np.asarray(P, np.float64)
    sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
    return float(sv[1] / sv[0]) if sv[0] > 0 else 0.0


#: words of markers placed on the skull (no expression moves them much): ``auto`` starts from
#: these where there are at least three
HEAD = ("forehead", "temple", "bridge", "ear", "crown", "scalp", "skull", "stab", "headband")


def is_head(name: str) -> bool:
    n = name.lower()
    return any(w in n for w in HEAD)


#: frames (evenly spread) that auto_stabilizers measures rigidity on
RIGIDITY_FRAMES = 3000


def _greedy(spread, pool, k, start=()):
    """From every pair of ``pool`` as a seed (or from ``start``), add the marker of ``pool``
    most rigid to the set until it has ``k``; the set whose pairwise distances vary least."""
    pool = list(pool)
    k = min(k, len(pool) + len(start))
    seeds = [list(start)] if len(start) >= 2 else [
        list(start) + [a, b] for x, a in enumerate(pool) for b in pool[x + 1:]
        if a not in start and b not in start]
    best, best_total = None, np.inf
    for cand in seeds:
        total = spread[np.ix_(cand, cand)].sum() / 2
        while len(cand) < k:
            rest = [m for m in pool if m not in cand]
            cost = spread[np.ix_(rest, cand)].sum(1)
            m = int(np.argmin(cost))
            total += cost[m]
            cand = cand + [rest[m]]
        if total < best_total:
            best, best_total = cand, total
    return best


def auto_stabilizers(take: Take, k: int | None = None, candidates=None,
                     neutral_frame: int = 0, include_moving: bool = False,
                     min_spread: float = 0.25) -> tuple[str, ...]:
    """The markers that stay most rigid to each other over the whole take, spread enough to
    fix a rotation.

    Rigidity is the spread of each pairwise distance (the 90th percentile of its deviation from
    its median, robust to gaps and spikes). Markers named as skull markers (:data:`HEAD`:
    forehead, temples, nose bridge, ears...) are taken first when there are at least three:
    all of them (the ``k`` most rigid when more), then the markers most rigid to them up to
    ``k`` (default 6). Otherwise a set grows greedily from every pair and the most rigid set
    wins. A group that moves together with an expression (a row of brow markers rising) is
    rigid to itself, which pairwise distances cannot tell from the head: hence the names. A
    nearly collinear set (second singular value under ``min_spread`` times the first) gets the
    marker that spreads it most. Jaw, chin, lip, mouth and cheek markers (:data:`MOVING`) are
    left out unless ``include_moving``."""
    names = list(candidates) if candidates is not None else list(take.names)
    if not include_moving:
        still = [n for n in names if not is_moving(n)]
        names = still if len(still) >= 3 else names
    t = take.select(names)
    # rigidity from at most RIGIDITY_FRAMES frames spread over the take: (T, M, M) distances
    # of a 10-minute take would take gigabytes
    rows = np.unique(np.linspace(0, t.n_frames - 1, min(t.n_frames, RIGIDITY_FRAMES))
                     .round().astype(int))
    A = t.markers[rows].astype(np.float64)
    M = len(names)
    if M < 3:
        raise JaxfaceError(f"stabilize: need at least 3 candidate markers, got {M}")
    d = np.linalg.norm(A[:, :, None] - A[:, None, :], axis=-1)  # (T,M,M)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # numpy's nan-quantiles loop over columns in Python: without gaps the plain ones
        med, pct = (np.median, np.percentile) if np.isfinite(A).all() else \
            (np.nanmedian, np.nanpercentile)
        spread = pct(np.abs(d - med(d, axis=0)), 90, axis=0)
        ref = med(A, axis=0)  # each marker's typical position
    spread = np.where(np.isfinite(spread), spread, 1e30)
    np.fill_diagonal(spread, 0.0)
    k = k or min(6, M)
    head = [m for m in range(M) if is_head(names[m])]
    if len(head) >= 3:
        chosen = head if len(head) <= k else _greedy(spread, head, k)
        chosen = _greedy(spread, [m for m in range(M) if m not in chosen], k, start=chosen) \
            if len(chosen) < k else chosen
    else:
        chosen = _greedy(spread, range(M), k)
    rest = [m for m in range(M) if m not in chosen]
    if rest and np.isfinite(ref[chosen]).all() and _spread(ref[chosen]) < min_spread:
        # nearly collinear: add the marker that spreads the set most
        gain = [_spread(ref[chosen + [m]]) if np.isfinite(ref[m]).all() else -1.0
                for m in rest]
        chosen = chosen + [rest[int(np.argmax(gain))]]
    del neutral_frame
    return tuple(names[c] for c in sorted(chosen))


#: a frame's present stabilisers carry a rigid fit when their second singular value is at
#: least this fraction of the first (three nearly in a row fix no rotation about that row)
MIN_FIT_SPREAD = 0.2


def _usable(S, ok, min_spread):
    """Frames whose present stabilisers carry a rigid fit: >= 3, not nearly collinear (the
    second singular value of the centred points above ``min_spread`` and above
    :data:`MIN_FIT_SPREAD` times the first)."""
    n = ok.sum(1)
    X = np.where(ok[..., None], S, 0.0)
    c = X.sum(1, keepdims=True) / np.maximum(n, 1)[:, None, None]
    Xc = np.where(ok[..., None], X - c, 0.0)
    sv = np.linalg.svd(Xc, compute_uv=False)  # (T, 3)
    return (n >= 3) & (sv[:, 1] > min_spread) & (sv[:, 1] >= MIN_FIT_SPREAD * sv[:, 0])


def _fit(ref, S, w):
    R, t = kabsch_batch(np.broadcast_to(ref, S.shape), S, w)
    r = np.linalg.norm(np.einsum("tij,nj->tni", R, ref) + t[:, None] - S, axis=2)
    return R, t, np.where(w > 0, r, np.nan)


def _interpolate(R, t, good):
    """Transforms of frames not ``good`` from the good ones: slerp / linear between the nearest
    good frames, held before the first and after the last."""
    from scipy.spatial.transform import Rotation, Slerp

    T = len(good)
    gi = np.nonzero(good)[0]
    rows = np.clip(np.arange(T), gi[0], gi[-1])
    if gi.size == 1:
        return np.repeat(R[gi], T, 0), np.repeat(t[gi], T, 0)
    Ri = Slerp(gi, Rotation.from_matrix(R[gi]))(rows).as_matrix()
    ti = np.stack([np.interp(rows, gi, t[gi, k]) for k in range(3)], 1)
    return np.where(good[:, None, None], R, Ri), np.where(good[:, None], t, ti)


def smooth_transforms(R, t, fps: float, cutoff_hz: float, order: int = 2):
    """Zero-phase Butterworth low-pass of a head motion: translation per axis, rotation as
    sign-continuous unit quaternions (renormalised)."""
    from scipy.signal import butter, filtfilt
    from scipy.spatial.transform import Rotation

    if not 0 < cutoff_hz < fps / 2:
        raise JaxfaceError(f"stabilize smoothing: cutoff {cutoff_hz} Hz must lie in "
                           f"(0, {fps / 2:g}) (Nyquist)")
    b, a = butter(order, cutoff_hz / (fps / 2))
    if len(t) <= 3 * max(len(a), len(b)):
        return R, t
    q = Rotation.from_matrix(R).as_quat()
    flip = np.cumprod(np.where(np.sum(q[1:] * q[:-1], axis=1) < 0, -1.0, 1.0))
    q[1:] *= flip[:, None]
    q = filtfilt(b, a, q, axis=0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return Rotation.from_quat(q).as_matrix(), filtfilt(b, a, t, axis=0)


#: the head's temporal prior (see :func:`smooth_poses`): the typical frame-to-frame step of
#: the head pose at 60 fps (mm; about a head's radius turns rotation into displacement)
POSE_PRIOR = 0.3
HEAD_RADIUS_MM = 80.0


def _pose_information(R, ref, w, length):
    """Each frame's 6 x 6 information of its rigid fit in (length * rotation vector, centre)
    coordinates: sum_n w_n J_n^T J_n with J_n = [-[q_n]_x / length, I] at q_n = R (p_n - c),
    c the centroid of the reference points ``ref``."""
    q = np.einsum("tij,nj->tni", R, ref - ref.mean(0))
    T, N, _ = q.shape
    J = np.zeros((T, N, 3, 6))
    x, y, z = q[..., 0], q[..., 1], q[..., 2]
    # -[q]_x = [[0, z, -y], [-z, 0, x], [y, -x, 0]]
    J[..., 0, 1], J[..., 0, 2] = z, -y
    J[..., 1, 0], J[..., 1, 2] = -z, x
    J[..., 2, 0], J[..., 2, 1] = y, -x
    J[..., :, :3] /= length
    J[..., 0, 3] = J[..., 1, 4] = J[..., 2, 5] = 1.0
    return np.einsum("tn,tnai,tnaj->tij", w, J, J)


def smooth_poses(R, t, centre, info, stiffness: float, length: float):
    """The head poses that balance each frame's own fit (``info``: its 6 x 6 information, see
    :func:`_pose_information`) against a frame-to-frame step of stiffness ``stiffness``:

        min sum_t (x_t - x^_t)^T H_t (x_t - x^_t) + stiffness * sum_t |x_t - x_(t-1)|^2

    with x = (length * rotation vector, the head's centre R_t c + t_t for the stabilisers'
    centroid c = ``centre``), solved as one sparse block-tridiagonal
    system (linear in T). A pose the frame's markers fix well stays where they put it; a
    direction they barely fix (three stabilisers nearly in a row, a frame with too few) follows
    its neighbours instead of jumping. Rotation vectors are taken relative to the take's mean
    rotation, so turns of tens of degrees stay in the linear range."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve
    from scipy.spatial.transform import Rotation

    T = len(R)
    if T < 2 or stiffness <= 0:
        return R, t
    rot = Rotation.from_matrix(R)
    mean = rot.mean()
    phi = (mean.inv() * rot).as_rotvec()  # R_t = M exp(phi_t)
    ct = np.einsum("tij,j->ti", R, centre) + t  # where the head's centre goes
    xh = np.concatenate([phi * length, ct], axis=1)  # (T, 6)
    Hm = info.copy()
    # the information is of world-frame rotations about the head; phi is about the mean's
    # frame: rotate the rotation block (the mean rotation is the same for every frame)
    Mm = mean.as_matrix()
    B = np.eye(6)
    B[:3, :3] = Mm
    Hm = np.einsum("ai,tab,bj->tij", B, Hm, B)
    eye = sp.identity(6, format="csr")
    D = sp.diags([np.ones(T - 1), -np.ones(T - 1)], [0, 1], shape=(T - 1, T))  # x_t - x_(t+1)
    L = stiffness * sp.kron(D.T @ D, eye, format="csr")
    H = sp.block_diag(list(Hm), format="csr")
    x = spsolve((H + L).tocsc(), H @ xh.ravel()).reshape(T, 6)
    Rs = (mean * Rotation.from_rotvec(x[:, :3] / length)).as_matrix()
    return Rs, x[:, 3:] - np.einsum("tij,j->ti", Rs, centre)


def stabilize(take: Take, markers, neutral_frame: int = 0, outlier: float = 3.0,
              outlier_mm: float = 1.0, smooth_hz: float | None = None,
              iterations: int = 6, prior: float = POSE_PRIOR) -> Stabilization:
    """Remove the rigid head motion of ``markers`` (names) from every marker of ``take``.

    Each frame is a weighted rigid fit (Kabsch) of the stabilisers present in it (>= 3, not
    collinear) onto their neutral positions. The weights are robust and smooth: Geman-McClure
    weights ``1 / (1 + (r / c)^2)^2`` of each marker's residual ``r``, with one scale ``c`` for
    the whole take (``outlier`` times the median residual, at least ``outlier_mm`` mm), refined over
    ``iterations`` reweighted fits. A marker that drifts is down-weighted gradually, so the
    transform never jumps when it starts or stops drifting.

    A stabiliser missing in the neutral frame gets its neutral position from the frames nearest
    to it where it is present (in the stabilised frame). ``prior``: the head's temporal prior,
    its typical frame-to-frame step in mm at 60 fps (:func:`smooth_poses`; 0 turns it off):
    each frame's pose is balanced against its neighbours' by how well its own stabilisers fix
    it (their fit's information over its residual), so a pose never jumps where the markers
    do not, and directions that three nearly collinear stabilisers barely fix follow the
    neighbouring frames. Frames with too few stabilisers are interpolated (slerp), with a
    warning. ``smooth_hz``: low-pass the head motion
    (zero-phase) before removing it."""
    from ..units import scale_factor

    floor = outlier_mm * scale_factor("mm", take.units)
    markers = tuple(markers)
    if len(markers) < 3:
        raise JaxfaceError(f"stabilize: need at least 3 stabilising markers, got {len(markers)}")
    lacking = [m for m in markers if m not in take.names]
    if lacking:
        raise JaxfaceError(f"stabilize: the take lacks marker(s) {', '.join(lacking)}")
    T = take.n_frames
    if not 0 <= neutral_frame < T:
        raise JaxfaceError(f"neutral_frame: expected a frame in 0..{T - 1}, got {neutral_frame}")
    idx = [take.names.index(m) for m in markers]
    A = take.markers.astype(np.float64)
    S = A[:, idx]
    ok = np.isfinite(S).all(2)
    usable = _usable(S, ok, 0.1 * floor)
    if not usable.any():
        raise JaxfaceError(f"stabilize: no frame has 3 non-collinear stabilisers of "
                           f"{', '.join(markers)} present")
    # the reference pose: the usable frame nearest the neutral frame with the most stabilisers
    count = np.where(usable, ok.sum(1), -1)
    best = np.nonzero(count == count.max())[0]
    r0 = int(best[np.argmin(np.abs(best - neutral_frame))])
    ref = np.where(ok[r0][:, None], S[r0], 0.0)

    def inputs(use, w):  # frames not used: a dummy fit of the reference onto itself
        return (np.where(use[:, None, None], np.nan_to_num(S), ref),
                np.where(use[:, None], w, 1.0))

    if not ok[r0].all():  # stabilisers missing at the reference: from the nearest frames
        w1 = (ok & ok[r0][None]).astype(np.float64)
        use1 = usable & (w1.sum(1) >= 3)
        Rs, ts, _ = _fit(ref, *inputs(use1, w1))
        from .gaps import neutral_reference

        seen = ok & use1[:, None]
        lost = [markers[n] for n in np.nonzero(~seen.any(axis=0))[0]]
        if lost:
            raise JaxfaceError(f"stabilize: marker {lost[0]!r} is never seen in a frame "
                               "with a rigid fit")
        St = np.einsum("tnj,tji->tni", S - ts[:, None], Rs)  # R^T (s - t)
        missing = ~ok[r0]
        ref[missing] = neutral_reference(np.where(seen[..., None], St, np.nan), r0)[missing]
    w0 = (ok & usable[:, None]).astype(np.float64)
    S0, wfit = inputs(usable, w0)
    Rs, ts, r = _fit(ref, S0, wfit)
    wt = w0
    for _ in range(max(0, iterations)):
        c = max(outlier * float(np.nanmedian(r[w0 > 0])), floor)
        wt = w0 / (1.0 + (np.nan_to_num(r) / c) ** 2) ** 2  # Geman-McClure
        Rs, ts, r = _fit(ref, *inputs(usable, wt))
    r = np.where(w0 > 0, r, np.nan)
    rms = np.full(T, np.nan)
    rms[usable] = np.sqrt(np.nanmean(r[usable] ** 2, axis=1))
    if not usable.all():
        warnings.warn(f"stabilize: {int((~usable).sum())} frame(s) have fewer than 3 "
                      "non-collinear stabilisers; their head motion was interpolated from "
                      "the neighbouring frames", stacklevel=2)
        Rs, ts = _interpolate(Rs, ts, usable)
    if prior and prior > 0:
        mm = scale_factor("mm", take.units)
        length = HEAD_RADIUS_MM * mm
        # the fit's information in units of its own residual (noise-free markers: a fit the
        # prior cannot move), the prior's stiffness from the head's typical step
        res2 = np.nanmedian(np.where(w0 > 0, r, np.nan)[usable] ** 2) if usable.any() else 0.0
        sigma2 = max(float(res2), (1e-4 * mm) ** 2)
        info = _pose_information(Rs, ref, np.where(usable[:, None], wt, 0.0), length) / sigma2
        step = prior * mm * 60.0 / take.fps
        Rs, ts = smooth_poses(Rs, ts, ref.mean(0), info, 1.0 / step**2, length)
    if smooth_hz:
        Rs, ts = smooth_transforms(Rs, ts, take.fps, smooth_hz)
    # express everything in the neutral frame's head pose: R_neutral = I
    Rn, tn = Rs[neutral_frame], ts[neutral_frame]
    Rs = np.einsum("tij,kj->tik", Rs, Rn)  # R_t Rn^T
    ts = ts - np.einsum("tij,j->ti", Rs, tn)
    out = np.einsum("tmj,tji->tmi", A - ts[:, None], Rs)  # R^T (a - t)
    st = Take(out.astype(np.float32), take.names, take.fps, take.units, dict(take.meta))
    low = np.where(w0 > 0, wt, np.inf)  # the robust weight of each stabiliser present
    rej = np.where(low.min(1) < 0.5, np.argmin(low, axis=1), -1)
    return Stabilization(st, Rs, ts, markers, rej, rms, weights=wt, interpolated=~usable)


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
