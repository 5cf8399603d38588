"""A labelled take made into what an optical system delivers unlabelled: occlusion in runs,
persistent ghost tracks, reflections a few millimetres off a marker, noise, point slots that
change meaning every frame, and (optionally) head turns. The truth comes with it, for
measuring a labeller (:func:`label_scores`)."""

from __future__ import annotations

import numpy as np

from ..capture.take import Take
from ..units import scale_factor


def corrupt(take: Take, seed: int = 0, occlusion: float = 0.15, run_frames=(10, 90),
            ghost_tracks: int = 3, reflections: int = 3, reflect_mm=(3.0, 6.0),
            noise_mm: float = 0.5, turn_deg: float = 0.0, move_mm: float = 0.0,
            per_frame_pose: bool = False) -> tuple[Take, np.ndarray]:
    """Returns the unlabelled take (slots named ``Unlabeled N``, shuffled every frame) and the
    truth: (T, P) the marker index of each slot's point, -1 for a ghost, -2 for an empty slot.

    ``occlusion``: the fraction of each marker's samples lost, in runs of ``run_frames``;
    ``ghost_tracks``: points that wander near the face for 1-10 s at a time;
    ``reflections``: points ``reflect_mm`` off a random marker, for 5-30 frames at a time
    (about that many in every frame); ``turn_deg`` / ``move_mm``: a rigid head motion about
    the take's centre, up to these (one slow motion over the take, or with
    ``per_frame_pose`` a random pose for every frame: single frames far apart)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    mm = scale_factor("mm", take.units)
    X = take.markers.astype(np.float64).copy()
    T, M, _ = X.shape
    c = np.nanmean(X.reshape(-1, 3), axis=0)
    if turn_deg or move_mm:
        if per_frame_pose:
            axis = rng.normal(size=(T, 3))
            axis /= np.linalg.norm(axis, axis=1, keepdims=True)
            ang = np.radians(turn_deg) * rng.uniform(0, 1, T) ** 0.5
            off = rng.normal(size=(T, 3))
            off *= (move_mm * mm * rng.uniform(0, 1, T) /
                    np.linalg.norm(off, axis=1))[:, None]
        else:
            axis = np.repeat(rng.normal(size=(1, 3)), T, 0)
            axis /= np.linalg.norm(axis, axis=1, keepdims=True)
            ang = np.radians(turn_deg) * np.sin(np.linspace(0, np.pi, T))
            off = np.outer(np.sin(np.linspace(0, 2 * np.pi, T)), rng.normal(size=3))
            off *= move_mm * mm / max(np.linalg.norm(off, axis=1).max(), 1e-12)
        R = Rotation.from_rotvec(axis * ang[:, None]).as_matrix()
        X = np.einsum("tij,tmj->tmi", R, X - c) + c + off[:, None]
    gone = np.zeros((T, M), bool)
    lo, hi = run_frames
    for m in range(M):
        while gone[:, m].mean() < occlusion:
            n = int(rng.integers(lo, hi + 1))
            a = int(rng.integers(0, max(1, T - n)))
            gone[a:a + n, m] = True
    X[gone] = np.nan
    X += rng.normal(scale=noise_mm * mm, size=X.shape)
    size = np.nanpercentile(X.reshape(-1, 3), [5, 95], axis=0)
    ghosts = []
    for _ in range(ghost_tracks):  # wandering tracks, one after another in each lane
        G = np.full((T, 3), np.nan)
        f = int(rng.integers(0, 30))
        while f < T:
            n = int(rng.integers(int(take.fps), int(10 * take.fps)))
            start = rng.uniform(size[0] - 20 * mm, size[1] + 20 * mm)
            walk = np.cumsum(rng.normal(scale=0.3 * mm, size=(n, 3)), axis=0)
            G[f:f + n] = (start + walk)[: T - f]
            f += n + int(rng.integers(10, 120))
        ghosts.append(G)
    for _ in range(reflections):  # reflections off a marker, in short runs
        G = np.full((T, 3), np.nan)
        f = int(rng.integers(0, 10))
        while f < T:
            n = int(rng.integers(5, 31))
            m = int(rng.integers(0, M))
            v = rng.normal(size=3)
            v *= rng.uniform(*reflect_mm) * mm / np.linalg.norm(v)
            seg = take.markers[f:f + n, m].astype(np.float64)
            if turn_deg or move_mm:
                seg = np.einsum("tij,tj->ti", R[f:f + n], seg - c) + c + off[f:f + n]
            G[f:f + n] = seg + v + rng.normal(scale=noise_mm * mm, size=seg.shape)
            f += n + int(rng.integers(0, 10))
        ghosts.append(G)
    pts = np.concatenate([X, np.stack(ghosts, 1)], 1) if ghosts else X
    truth = np.concatenate([np.tile(np.arange(M), (T, 1)), np.full((T, len(ghosts)), -1)], 1)
    truth[~np.isfinite(pts).all(2)] = -2
    perm = np.argsort(rng.random(pts.shape[:2]), axis=1)  # new slots every frame
    pts = np.take_along_axis(pts, perm[..., None], axis=1)
    truth = np.take_along_axis(truth, perm, axis=1)
    P = pts.shape[1]
    raw = Take(pts.astype(np.float32), tuple(f"Unlabeled {i + 1000}" for i in range(P)),
               take.fps, take.units, {"source": "corrupt"})
    return raw, truth


def label_scores(source: np.ndarray, truth: np.ndarray, fps: float) -> dict:
    """How well a labelling did: ``source`` (T, M) the slot each marker took (-1: none),
    ``truth`` (T, P) each slot's marker (-1: a ghost, -2: empty). Accuracy over the points
    present (a ghost left out counts as right; SOMA's definition), macro F1 over the markers,
    wrong labels (a point named after another marker or a ghost named), and swap onsets per
    minute (a marker on another marker's point where it was not in the frame before)."""
    T, M = source.shape
    P = truth.shape[1]
    pred = np.full((T, P), -1)
    tt, mm_ = np.nonzero(source >= 0)
    pred[tt, source[tt, mm_]] = mm_
    present = truth > -2
    truth = np.where(present, truth, -1)
    acc = float((pred[present] == truth[present]).mean()) if present.any() else 1.0
    f1 = []
    for m in range(M):
        tp = np.sum((pred == m) & (truth == m))
        fp = np.sum((pred == m) & (truth != m))
        fn = np.sum((pred != m) & (truth == m))
        f1.append(1.0 if tp + fp + fn == 0 else 2 * tp / (2 * tp + fp + fn))
    wrong = (pred >= 0) & (pred != truth)
    swapped = (pred >= 0) & (truth >= 0) & (pred != truth)
    onset = 0
    for m in range(M):
        on = np.zeros(T, bool)
        f, p = np.nonzero(swapped & (pred == m))
        on[f] = True
        onset += int(np.sum(on[1:] & ~on[:-1]) + on[0])
    return {"accuracy": acc, "macro_f1": float(np.mean(f1)), "wrong_labels": int(wrong.sum()),
            "wrong_fraction": float(wrong.sum() / max(present.sum(), 1)),
            "ghosts_labelled": int(np.sum((pred >= 0) & (truth < 0))),
            "swaps_per_min": onset / (T / fps / 60.0), "points": int(present.sum())}
