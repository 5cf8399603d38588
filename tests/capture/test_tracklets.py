"""Tracklets: points chained from frame to frame, the majority vote over a chain's labels, and
labels carried along a chain whose labels all name one marker."""

import numpy as np

from jaxface.capture.tracklets import chains, extend, vote


def _scene(T=40):
    """Two points moving slowly 20 mm apart, and a third that appears at frame 10: slots
    shuffled every frame, so only the chains say which point is which."""
    rng = np.random.default_rng(0)
    base = np.array([[0.0, 0.0, 0.0], [20.0, 0.0, 0.0], [0.0, 20.0, 0.0]])
    pts = base[None] + 0.2 * np.arange(T)[:, None, None] * np.array([1.0, 0.5, 0.0])
    pts = pts + rng.normal(scale=0.05, size=pts.shape)
    pts[:10, 2] = np.nan
    perm = np.argsort(rng.random((T, 3)), axis=1)
    pts = np.take_along_axis(pts, perm[..., None], axis=1)
    slot = np.argsort(perm, axis=1)  # slot[f, i]: where point i is in frame f
    return pts, slot


def test_chains_follow_each_point():
    pts, slot = _scene()
    ch, n = chains(pts, 3.0, 2.0)
    assert n == 3
    for i in range(3):
        frames = np.arange(10 if i == 2 else 0, len(pts))
        assert len(np.unique(ch[frames, slot[frames, i]])) == 1  # one chain per point
    assert (ch[np.arange(10), slot[:10, 2]] == -1).all()  # no point, no chain


def test_extend_carries_a_label_along_its_chain():
    pts, slot = _scene()
    T = len(pts)
    tr = chains(pts, 3.0, 2.0)
    src = np.full((T, 3), -1)
    src[:, 0] = slot[:, 0]
    src[20:30, 0] = -1  # marker 0 lost for 10 frames while its point went on
    src[:12, 1] = slot[:12, 1]  # marker 1: 12 labels, then lost
    src[10:15, 2] = slot[10:15, 2]  # marker 2: only 5 labels
    out, added = extend(src, tr, 10)
    assert (out[:, 0] == slot[:, 0]).all()  # its point, in every frame
    assert (out[:, 1] == slot[:, 1]).all()
    assert (out[15:, 2] == -1).all() and (out[10:15, 2] == slot[10:15, 2]).all()  # too few
    assert added.sum() == 10 + (T - 12) and added[20] == 2
    # a chain whose labels disagree carries none
    mixed = src.copy()
    mixed[5, 0] = slot[5, 1]
    mixed[5, 1] = slot[5, 0]
    out, _ = extend(mixed, tr, 10)
    assert (out[20:30, 0] == -1).all() and (out[12:, 1] == -1).all()
    # a marker labelled in a frame keeps its own point there
    own = src.copy()
    own[25, 0] = slot[25, 2]
    out, _ = extend(own, tr, 10)
    assert out[25, 0] == slot[25, 2] and (out[20:25, 0] == slot[20:25, 0]).all()
    # two chains that would give one marker a point in the same frame give it neither
    two = np.full((T, 3), -1)
    two[:12, 1] = slot[:12, 1]
    two[12:24, 1] = slot[12:24, 2]  # marker 1 named on point 2's chain too
    out, _ = extend(two, tr, 10)
    assert (out[24:, 1] == -1).all() and (out[:24] == two[:24]).all()


def test_vote_takes_the_chain_majority():
    pts, slot = _scene()
    T = len(pts)
    src = np.stack([slot[:, 0], slot[:, 1], np.full(T, -1)], 1)
    src[7] = [slot[7, 1], slot[7, 0], -1]  # a frame where the two swapped
    out, changed = vote(pts, src, 3.0, 2.0, chains(pts, 3.0, 2.0))
    assert (out[:, 0] == slot[:, 0]).all() and (out[:, 1] == slot[:, 1]).all()
    assert changed[7] == 2 and changed.sum() == 2
