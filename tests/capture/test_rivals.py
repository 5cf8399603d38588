"""The labeller's last checks of its long segments: a tracklet names one marker
(jaxface.capture.tracklets.one_marker), and a labelled segment against the free points
beside it (jaxface.capture.rivals)."""

import numpy as np
import pytest

import jaxface
from jaxface.capture import verify
from jaxface.capture.label import build_template, label_take
from jaxface.capture.tracklets import one_marker
from jaxface.datasets.corrupt import corrupt

from ..conftest import ANIMFACE, needs_animface


def _no_contest(pts, src, *a, **k):
    return src, np.zeros(src.shape, bool), np.zeros(len(src), np.int64)


def test_a_tracklet_names_one_marker():
    """A chain labelled marker 0 in 10 frames and marker 1 in 4 keeps marker 0 only; a chain
    split half and half between two markers, and a chain of one marker, are left alone."""
    T = 20
    chain = np.full((T, 3), -1)
    chain[:14, 0] = 0
    chain[:, 1] = 1
    chain[:10, 2] = 2
    src = np.full((T, 4), -1)
    src[:10, 0] = 0  # chain 0: marker 0 ...
    src[10:14, 1] = 0  # ... then marker 1 on the same point
    src[:10, 2] = 1  # chain 1: markers 2 and 3 half and half
    src[10:, 3] = 1
    src[:10, 1] = 2  # chain 2: marker 1 alone
    out, gone = one_marker(src, (chain, 3))
    assert gone[10:14, 1].all() and gone.sum() == 4
    assert (out[10:14, 1] == -1).all() and (out[:10, 0] == 0).all()
    assert (out[:, 2:] == src[:, 2:]).all() and (out[:10, 1] == 2).all()


@pytest.fixture(scope="module")
def scene():
    take = jaxface.synth.demo_scene(n_frames=240, noise_mm=0.0).take
    return take, build_template(take)


def test_a_wandering_ghost_gives_a_hidden_markers_label_back(scene, monkeypatch):
    """A marker hidden from frame 40 to 100; a ghost appears 2 mm from it at frame 70 and
    drifts away (4 mm off when the marker is back, 13 mm at the end). The tracker follows the
    ghost with the marker's label, and the marker's own point goes on unlabelled beside it;
    the take's own model learns the ghost's path. The check against the free point gives the
    label back: the ghost ends with none, the marker has its own from frame 100 on. Without
    it the ghost keeps the label for 170 frames."""
    take, template = scene
    X = take.markers.astype(np.float64).copy()
    T, M, _ = X.shape
    m = 20
    ghost = np.full((T, 1, 3), np.nan)
    ghost[70:, 0] = X[70, m] + [2.0, 0.0, 0.0] + np.outer(np.arange(T - 70), [0.06, 0.03, 0.0])
    X[40:100, m] = np.nan
    pts = np.concatenate([X, ghost], axis=1)
    raw = jaxface.Take(pts.astype(np.float32), tuple(f"U{i}" for i in range(M + 1)), take.fps,
                       take.units)
    src = label_take(raw, template, workers=1)[1]["source"]
    assert not (src == M).any() and (src[100:, m] == m).all()
    monkeypatch.setattr(verify, "contest", _no_contest)
    src = label_take(raw, template, workers=1)[1]["source"]
    assert (src[:, m] == M).sum() > 150 and not (src[100:, m] == m).any()


@needs_animface
def test_a_ghost_that_held_a_real_markers_label_for_seconds_gives_it_back():
    """JawMoCap corrupted (seed 7), frames 500-1200, labelled from CheeksMoCap: a wandering
    ghost takes NoseTop's label at its re-entry and keeps it while NoseTop's own point is seen
    beside it (without the check: 500 wrong labels and 175 right ones, measured when the test
    was written); the check gives the label back."""
    jaw = jaxface.load_take(ANIMFACE / "JawMoCap.trc")
    tpl = build_template(jaxface.load_take(ANIMFACE / "CheeksMoCap.trc").select(jaw.names))
    raw, truth = corrupt(jaw, seed=7)
    raw, truth = raw.frames(500, 1200), truth[500:1200]
    m = jaw.names.index("NoseTop")

    def counts(src):
        on = src[:, m] >= 0
        right = truth[np.arange(len(src)), np.maximum(src[:, m], 0)] == m
        return int((on & ~right).sum()), int((on & right).sum())

    wrong, right = counts(label_take(raw, tpl, workers=1)[1]["source"])
    assert wrong < 60 and right > 300, (wrong, right)


@needs_animface
@pytest.mark.parametrize("take, template, seed, marker, right", [
    ("CheeksMoCap", "JawMoCap", 16, "Lcheek_Outside", 850),
    ("JawMoCap", "CheeksMoCap", 8, "Mouth_Up", 1150)])
def test_a_ghost_the_template_sees_through_gives_the_label_back(take, template, seed, marker,
                                                                right):
    """A wandering ghost takes a marker's label at its re-entry and keeps it for 6-8 s while
    the marker's own point goes on beside it (CheeksMoCap seed 16: Lcheek_Outside 3-14 mm
    away; JawMoCap seed 8: Mouth_Up). The template's model puts the marker 1.5 mm from its
    own point and 6.5 mm from the ghost (3.3 and 10.9 mm); the take's model, learnt without
    the segment, has not seen the marker in that expression and puts it 5.7 and 6.2 mm from
    them (14.4 and 12.0 mm): no verdict of its own, so the template's strong one stands.
    Without that: 498 and 385 wrong labels, 722 and 1,013 right ones (measured when the test
    was written)."""
    tk = jaxface.load_take(ANIMFACE / f"{take}.trc")
    tpl = build_template(jaxface.load_take(ANIMFACE / f"{template}.trc").select(tk.names))
    raw, truth = corrupt(tk, seed=seed)
    m = tk.names.index(marker)
    src = label_take(raw, tpl, workers=1)[1]["source"]
    on = src[:, m] >= 0
    ok = truth[np.arange(len(src)), np.maximum(src[:, m], 0)] == m
    assert (on & ~ok).sum() < 20 and (on & ok).sum() > right
