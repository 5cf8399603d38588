"""The labeller's last step: short segments of labels checked against the take's own model
(jaxface.capture.verify), and the leave-one-out conditional it predicts every marker by."""

import numpy as np
import pytest

import jaxface
from jaxface.capture import verify
from jaxface.capture.label import build_template, label_take
from jaxface.capture.model import MarkerModel, marker_conditional
from jaxface.capture.ppca import leave_one_out
from jaxface.datasets.corrupt import corrupt, label_scores


@pytest.fixture(scope="module")
def take():
    """The demo's 60 markers through its expressions, 240 frames at 60 fps, in mm."""
    return jaxface.synth.demo_scene(n_frames=240, noise_mm=0.0).take


def _labelled(take, extra=1, seed=0):
    """The take's points as slots (one per marker, ``extra`` empty slots after them), 0.2 mm
    noise, every marker on its own slot, one tracklet per slot, and the identity head pose."""
    rng = np.random.default_rng(seed)
    T, M, _ = take.markers.shape
    pts = np.full((T, M + extra, 3), np.nan)
    pts[:, :M] = take.markers + rng.normal(0.0, 0.2, (T, M, 3))
    src = np.tile(np.arange(M), (T, 1))
    chain = np.tile(np.arange(M + extra), (T, 1))
    pose = (np.tile(np.eye(3), (T, 1, 1)), np.zeros((T, 3)))
    return pts, src, chain, pose


def _check(pts, src, chain, pose):
    chain = np.where(np.isfinite(pts).all(2), chain, -1)  # no point, no tracklet
    return verify.check(pts, src, (chain, int(chain.max()) + 1), pose, 1.0, 60.0)


def test_leave_one_out_is_each_markers_conditional_without_it():
    """Every marker of every frame at once by the rank-3 downdate equals the conditional
    computed with the marker hidden, for markers present and absent."""
    rng = np.random.default_rng(0)
    M, K, T = 9, 6, 80
    U = np.linalg.qr(rng.normal(size=(3 * M, K)))[0]
    model = MarkerModel(tuple(f"m{i}" for i in range(M)), rng.normal(size=3 * M), U,
                        np.linspace(1, 3, K), 0.3, "mm", T)
    X = rng.normal(size=(T, M, 3)) * 2
    present = rng.uniform(size=(T, M)) > 0.3
    present[::4] = present[0]  # frames that share a pattern
    got = leave_one_out(model.mean, U, model.scale**2, model.noise**2, X, present)
    for m in range(M):
        obs = present.copy()
        obs[:, m] = False
        want, _ = marker_conditional(model, X.reshape(T, -1), np.repeat(obs, 3, axis=1), m,
                                     None)
        np.testing.assert_allclose(got[:, m], want, atol=1e-9)


def test_a_marker_seen_for_a_moment_of_a_long_take_gets_no_verdict(take, monkeypatch):
    """A marker seen for 35 frames where the model learns from every 48th frame (a 10-minute
    take's 1,000 frames): it is left out of the model and keeps its labels, and the check
    does not fail (it raised that the marker was seen in fewer than 2 frames)."""
    pts, src, chain, pose = _labelled(take)
    pts[:, 7] = np.nan
    pts[100:135, 7] = take.markers[100:135, 7]
    src[:, 7] = np.where(np.isfinite(pts[:, 7]).all(1), 7, -1)
    monkeypatch.setattr(verify, "FIT_FRAMES", 6)
    out, withdrawn, _ = _check(pts, src, chain, pose)
    assert (out[100:135, 7] == 7).all() and not withdrawn.any()


def test_segments_are_runs_of_one_tracklet():
    src = np.array([[0, -1], [0, 1], [2, 1], [2, -1], [-1, 1]])
    chain = np.array([[5, 6, 7], [5, 6, 7], [8, 6, 7], [8, 9, 7], [8, 9, 7]])
    # marker 0: slot 0 (chain 5) in frames 0-1, slot 2 (chain 7) in 2-3; marker 1: slot 1
    # (chain 6) in frames 1-2, then slot 1 again in frame 4, now chain 9
    assert verify.segments(src, chain) == [(0, 0, 2), (0, 2, 4), (1, 1, 3), (1, 4, 5)]


def test_a_reflection_that_took_a_hidden_markers_label_is_withdrawn(take):
    """A marker hidden for 40 frames, and a reflection 4 mm off it (on a tracklet of its own,
    15 frames) that took its label: the model of the long segments says it is not the marker,
    and only its labels are withdrawn; 2 mm off, within a true marker's spread, it stays."""
    m = int(np.argmax(np.ptp(take.markers, axis=0).max(1)))  # the marker that moves most
    for off_mm, gone in ((4.0, True), (1.0, False)):
        pts, src, chain, pose = _labelled(take)
        P = pts.shape[1] - 1
        pts[100:140, m] = np.nan
        src[100:140, m] = -1
        v = np.array([off_mm, 0.0, 0.0])
        pts[110:125, P] = take.markers[110:125, m] + v
        src[110:125, m] = P
        out, withdrawn, added = _check(pts, src, chain, pose)
        expect = src.copy()
        if gone:
            expect[110:125, m] = -1
        np.testing.assert_array_equal(out, expect)
        assert withdrawn.sum() == (15 if gone else 0) and added.sum() == 0


def test_a_reflection_beside_its_marker_gives_the_label_back_to_the_marker(take):
    """The marker seen throughout, but its label on a reflection 4 mm off for 15 frames: the
    reflection's labels are withdrawn, and the marker's own tracklet (labelled on both sides)
    carries the label back to its point; both are counted."""
    m = int(np.argmax(np.ptp(take.markers, axis=0).max(1)))
    pts, src, chain, pose = _labelled(take)
    P = pts.shape[1] - 1
    pts[110:125, P] = take.markers[110:125, m] + np.array([4.0, 0.0, 0.0])
    src[110:125, m] = P
    out, withdrawn, added = _check(pts, src, chain, pose)
    np.testing.assert_array_equal(out[:, m], m)
    assert withdrawn.sum() == 15 and added.sum() == 15


def test_a_segment_without_long_segments_on_both_sides_gets_no_verdict(take):
    """The same reflection, but the marker hidden from frame 100 to the end: the model has
    not seen the marker after the segment (it may be an expression the marker was never seen
    in before), so the segment is kept."""
    m = int(np.argmax(np.ptp(take.markers, axis=0).max(1)))
    pts, src, chain, pose = _labelled(take)
    P = pts.shape[1] - 1
    pts[100:, m] = np.nan
    src[100:, m] = -1
    pts[110:125, P] = take.markers[110:125, m] + np.array([4.0, 0.0, 0.0])
    src[110:125, m] = P
    out, withdrawn, _ = _check(pts, src, chain, pose)
    np.testing.assert_array_equal(out, src)


def test_a_marker_the_model_misses_keeps_its_short_segments(take, monkeypatch):
    """A marker 5 mm off its usual place for frames 40-200 (an expression only it makes),
    where its point's tracklet breaks every 10 frames: the model of its long segments misses
    it, but so do most of its own labels around each segment, so none is withdrawn; judged
    by the model alone, those with long segments on both sides would be."""
    move = np.ptp(take.markers, axis=0).max(1)
    m = int(np.argsort(move)[len(move) // 2])  # a marker that moves, not the most
    pts, src, chain, pose = _labelled(take)
    pts[40:200, m] += np.array([0.0, 5.0, 0.0])
    chain[40:200, m] = 1000 + np.arange(160) // 10  # a new tracklet every 10 frames
    out, withdrawn, _ = _check(pts, src, chain, pose)
    np.testing.assert_array_equal(out, src)
    monkeypatch.setattr(verify, "LOCAL_S", 0.0)  # the model's reference alone
    out, withdrawn, _ = _check(pts, src, chain, pose)
    assert withdrawn.sum() >= 60 and (out[40:200, m] < 0).sum() >= 60, withdrawn.sum()


def test_a_marker_without_its_label_takes_the_point_where_the_model_puts_it(take):
    """A marker whose labels were lost for 10 frames while its point was there (no tracklet
    to carry them: the point's chain breaks every frame), with a ghost 4 mm off: it takes its
    own point back in every frame, never the ghost; a marker whose point is gone stays a gap,
    and one whose point is doubled (two points 0.05 mm apart: which is which?) too."""
    pts, src, chain, pose = _labelled(take, extra=2)
    M = take.n_markers
    m, n = 7, 30
    src[100:110, m] = -1
    chain[100:110, m] = 2000 + np.arange(10)
    pts[100:110, M] = take.markers[100:110, m] + np.array([0.0, 0.0, 4.0])
    pts[50:60, n] = np.nan
    src[50:60, n] = -1
    k = 40
    src[150:160, k] = -1
    chain[150:160, k] = 3000 + np.arange(10)
    pts[150:160, M + 1] = pts[150:160, k] + np.array([0.05, 0.0, 0.0])
    out, withdrawn, added = _check(pts, src, chain, pose)
    np.testing.assert_array_equal(out[100:110, m], m)
    assert (out[50:60, n] < 0).all() and (out[150:160, k] < 0).all()
    assert added.sum() == 10 and withdrawn.sum() == 0
    assert not np.isin(out, [M, M + 1]).any()


def test_labelling_withdraws_the_reflections_it_took():
    """The whole labeller on 7 s of the demo with many reflections (6 a frame, 3-6 mm off a
    marker) and 15 % occlusion: measured 4 wrong labels and 0.9993 accuracy, 47 and 0.9942
    without the check (docs/labelling.md: ten such runs)."""
    take = jaxface.synth.demo_scene(n_frames=420, noise_mm=0.0).take
    raw, truth = corrupt(take, seed=4, ghost_tracks=1, reflections=6, occlusion=0.15)
    rep = label_take(raw, build_template(take))[1]
    s = label_scores(rep["source"], truth, raw.fps)
    tot = rep["totals"]
    assert tot["withdrawn"] > 0
    assert tot["labelled"] + tot["ghosts"] + tot["uncertain"] == tot["points"]
    assert s["wrong_labels"] < 24 and s["accuracy"] > 0.997, s
