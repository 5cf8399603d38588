"""Labelling unlabelled points from a labelled take: shuffled slots, ghosts, occlusion, head
motion; the command, the report and the readers of unlabelled files."""

import json

import numpy as np
import pytest

import jaxface
from jaxface.capture.label import build_template, label_take
from jaxface.cli import main
from jaxface.datasets.corrupt import corrupt, label_scores
from jaxface.errors import JaxfaceError
from jaxface.io import save_take
from jaxface.io.csv import read_csv


@pytest.fixture(scope="module")
def take():
    """The demo's markers moving through its expressions, 240 frames at 60 fps, in mm."""
    return jaxface.synth.demo_scene(n_frames=240, noise_mm=0.0).take


@pytest.fixture(scope="module")
def template(take):
    """The take itself as the labelled range of motion: a template that has seen every
    expression (one that has not labels worse: docs/labelling.md)."""
    return build_template(take)


def test_shuffled_points_are_labelled_exactly(take, template):
    """Slots shuffled every frame, no ghosts or gaps: every point gets its own marker."""
    raw, truth = corrupt(take, seed=0, occlusion=0.0, ghost_tracks=0, reflections=0,
                         noise_mm=0.1)
    assert raw.names[0].startswith("Unlabeled")
    lab, rep = label_take(raw, template)
    s = label_scores(rep["source"], truth, raw.fps)
    assert s["accuracy"] > 0.999 and s["wrong_labels"] == 0, s
    assert lab.names == template.names and lab.units == raw.units
    ok = ~np.isnan(lab.markers)
    np.testing.assert_allclose(lab.markers[ok], take.markers[ok], atol=1.0)  # the noise only
    assert rep["totals"]["registered"] == 1  # the first frame; then tracked


def test_ghosts_gaps_and_head_motion(take, template):
    """Occlusion in runs, a wandering ghost, reflections 3-6 mm off a marker, 0.3 mm noise and
    a slow 20 deg / 30 mm head motion, on the demo's 60 markers (some only 3 mm apart):
    measured 0.998 accuracy and no wrong label (0.973 and 1.0 % before a marker lost was
    looked for where its neighbours' points say the template's shape errs)."""
    raw, truth = corrupt(take, seed=3, turn_deg=20.0, move_mm=30.0, ghost_tracks=1,
                         reflections=1, occlusion=0.1, noise_mm=0.3)
    lab, rep = label_take(raw, template)
    s = label_scores(rep["source"], truth, raw.fps)
    assert s["accuracy"] > 0.995, s
    assert s["wrong_fraction"] < 0.002, s
    # the report adds up: every point present is labelled, left out as no marker or uncertain
    tot = rep["totals"]
    assert tot["labelled"] + tot["ghosts"] + tot["uncertain"] == tot["points"]
    assert (rep["labelled"] + rep["missing"] == template.n_markers).all()
    # a gap is NaN; each labelled sample is one of the frame's points
    X = raw.markers
    f, m = np.nonzero(rep["source"] >= 0)
    np.testing.assert_array_equal(lab.markers[f, m], X[f, rep["source"][f, m]])
    assert np.isnan(lab.markers[rep["source"] < 0]).all()
    # uncertain labels are gaps unless kept
    kept, rep2 = label_take(raw, template, keep_uncertain=True)
    assert (~np.isnan(kept.markers[..., 0])).sum() >= (~np.isnan(lab.markers[..., 0])).sum()


def _single_frames(frames, template):
    """``frames`` each turned up to 30 deg and moved up to 50 mm, one ghost track and one
    reflection, 0.2 mm noise, labelled one by one: (scores, report)."""
    raw, truth = corrupt(frames, seed=5, turn_deg=30.0, move_mm=50.0, per_frame_pose=True,
                         run_frames=(1, 1), ghost_tracks=1, reflections=1, noise_mm=0.2)
    _, rep = label_take(raw, template, independent=True)
    return label_scores(rep["source"], truth, raw.fps), rep


def test_single_frames_far_apart(take, template):
    """Frames registered on their own, each turned up to 30 deg and moved up to 50 mm, then
    refitted on what they see, and labelled again from the template refitted with the first
    labelling (measured 0.992 accuracy and 2 wrong labels, 0.13 %; 0.969 and 3 labelled once;
    0.952 and 0.07 % without the refit rounds)."""
    frames = take.frames(0, None, 8)
    s, rep = _single_frames(frames, template)
    assert s["accuracy"] > 0.985 and s["wrong_fraction"] < 0.004, s
    assert rep["totals"]["registered"] == frames.n_frames


def test_single_frames_from_a_template_that_lacks_their_expressions(take):
    """A template of the take's first half only: the final, tight assignment looks for each
    marker where its neighbours' points say the template's shape errs, and the second
    labelling's template has learned the expressions the first one found (measured 0.959
    accuracy, 10 wrong labels; 0.944 and 10 labelled once, 0.929 around the shape alone)."""
    tpl = build_template(take.frames(0, 120))
    s, _ = _single_frames(take.frames(0, None, 8), tpl)
    assert s["accuracy"] > 0.952 and s["wrong_fraction"] < 0.01, s


def test_template_errors(take):
    m = take.markers.copy()
    m[:, 2] = np.nan
    with pytest.raises(JaxfaceError, match=r"template: marker\(s\) .* are never seen"):
        build_template(jaxface.Take(m, take.names, take.fps, take.units))
    with pytest.raises(JaxfaceError, match="raw: expected a Take, got ndarray"):
        label_take(take.markers, take)


def test_label_command(take, tmp_path, capsys):
    raw, truth = corrupt(take.frames(0, 120), seed=1)
    save_take(tmp_path / "raw.c3d", raw)
    save_take(tmp_path / "rom.trc", take.frames(120, 240))
    out = tmp_path / "labelled.trc"
    assert main(["label", str(tmp_path / "raw.c3d"), "--template", str(tmp_path / "rom.trc"),
                 "-o", str(out), "--json", str(tmp_path / "l.json"),
                 "--report", str(tmp_path / "l.html")]) == 0
    text = capsys.readouterr().out
    assert "120 frames, " in text and "left out as no marker" in text
    assert f"report: {tmp_path / 'l.html'}" in text  # the page: tests/viz/test_labelreport.py
    assert "Frames to look at" in (tmp_path / "l.html").read_text()
    lab = jaxface.load_take(out)
    assert lab.names == take.names and lab.n_frames == 120
    doc = json.loads((tmp_path / "l.json").read_text())
    assert len(doc["frames"]["labelled"]) == 120 and doc["markers"] == list(take.names)
    assert doc["totals"]["labelled"] == int((~np.isnan(lab.markers[..., 0])).sum())
    # a page that cannot be written is refused before the labelling, and nothing is written
    for bad, msg in ((tmp_path / "no" / "p.html", "--report: folder does not exist"),
                     (tmp_path / "p.png", "--report: ")):
        assert main(["label", str(tmp_path / "raw.c3d"), "--template", str(tmp_path / "rom.trc"),
                     "-o", str(tmp_path / "y.trc"), "--report", str(bad)]) == 2
        assert msg in capsys.readouterr().err and not (tmp_path / "y.trc").exists()
    # a missing template is named as the flag
    assert main(["label", str(tmp_path / "raw.c3d"), "--template", str(tmp_path / "no.trc"),
                 "-o", str(tmp_path / "x.trc")]) == 2
    assert "--template: file not found" in capsys.readouterr().err


def test_unlabelled_c3d_and_motive_columns_load(take, tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [60.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("Chin", "", "")
    p = np.ones((4, 3, 5))
    p[:3] = np.random.default_rng(0).normal(size=(3, 3, 5))
    c["data"]["points"] = p
    c.add_parameter("POINT", "UNITS", "mm")
    c.write(str(tmp_path / "u.c3d"))
    with pytest.warns(UserWarning, match="2 of 3 point slots have no label"):
        t = jaxface.load_take(tmp_path / "u.c3d")
    assert t.names == ("Chin", "Unlabeled 2", "Unlabeled 3") and t.n_frames == 5
    mot = tmp_path / "motive.csv"
    mot.write_text(
        "Format Version,1.23,Take Name,t1,Export Frame Rate,120.000000,Length Units,Millimeters\n"
        "\n"
        ",Type,Marker,Marker,Marker,Marker,Marker,Marker\n"
        ",Name,Unlabeled 1004,Unlabeled 1004,Unlabeled 1004,Unlabeled 1011,Unlabeled 1011,"
        "Unlabeled 1011\n"
        ",ID,1004,1004,1004,1011,1011,1011\n"
        ",,Position,Position,Position,Position,Position,Position\n"
        "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n"
        "0,0.000,1.5,2.5,3.5,,,\n"
        "1,0.008,1.6,2.6,3.6,7,8,9\n")
    t = read_csv(mot)
    assert t.names == ("Unlabeled 1004", "Unlabeled 1011")
    assert np.isnan(t.markers[0, 1]).all() and t.markers[1, 1, 2] == 9.0


SHARED = __import__("pathlib").Path(__file__).resolve().parents[3] / "shared" / "data" / "animface"


@pytest.mark.skipif(not (SHARED / "CheeksMoCap.trc").is_file(), reason="../shared/data not found")
def test_real_take_labelled_by_another_take():
    """JawMoCap (600 frames, the benchmark's corruption) labelled with CheeksMoCap as the
    template: measured 0.971 accuracy and 0.74 % wrong labels (0.969 before labels were carried
    along their tracklets; 1.6 % wrong before short re-identified chains were withdrawn and
    the offsets held; the naive tracker given the true first frame: 0.957)."""
    jaw = jaxface.load_take(SHARED / "JawMoCap.trc").frames(0, 600)
    cheeks = jaxface.load_take(SHARED / "CheeksMoCap.trc").select(jaw.names)
    raw, truth = corrupt(jaw, seed=0)
    _, rep = label_take(raw, build_template(cheeks))
    s = label_scores(rep["source"], truth, raw.fps)
    assert s["accuracy"] > 0.965 and s["wrong_fraction"] < 0.011, s



def test_a_reflection_off_a_hidden_marker_takes_no_label(take, template):
    """A marker hidden for 1.5 s, and a reflection 4.5 mm off it for 0.3 s of that: taken back
    by re-identification (its point stays near the marker's guess for more than 10 frames),
    but a point that does not outlast a reflection loses the label again. The marker itself,
    back for good, is labelled."""
    X = take.markers.astype(np.float64).copy()
    m = 20
    hidden = slice(60, 150)
    ghost = np.full((take.n_frames, 1, 3), np.nan)
    ghost[80:98, 0] = X[80:98, m] + np.array([3.0, 3.0, 2.12])  # 4.5 mm off
    X[hidden, m] = np.nan
    pts = np.concatenate([X, ghost], axis=1)
    slots = tuple(f"Unlabeled {i}" for i in range(pts.shape[1]))
    raw = jaxface.Take(pts.astype(np.float32), slots, take.fps, take.units)
    lab, rep = label_take(raw, template)
    src = rep["source"]
    assert (src[80:98, m] == -1).all(), src[80:98, m]  # the reflection is no label
    assert not (src == X.shape[1]).any()  # nor any other marker's
    back = src[150:, m]
    assert (back == m).mean() > 0.9, back  # the marker back from its gap has its own point


def test_a_ghost_seen_beside_a_marker_does_not_take_its_label(take, template, monkeypatch):
    """A ghost that moves with a marker 10 mm off it, seen all along: when the marker is
    hidden for 2.3 s the ghost is the nearest point to its guess, but it was there beside the
    marker's own point, so it is never the marker; the marker back from its gap is labelled.
    Without the rule the ghost takes the label, and the check of a labelled segment against
    the free point beside it gives the label back to the marker once it is back; without
    both the ghost keeps it."""
    from jaxface.capture import label as lab_mod
    from jaxface.capture import verify

    X = take.markers.astype(np.float64).copy()
    m = 20
    ghost = X[:, m:m + 1] + np.array([0.0, 0.0, 10.0])
    X[60:200, m] = np.nan
    pts = np.concatenate([X, ghost], axis=1)
    slots = tuple(f"Unlabeled {i}" for i in range(pts.shape[1]))
    raw = jaxface.Take(pts.astype(np.float32), slots, take.fps, take.units)
    src = label_take(raw, template)[1]["source"]
    assert not (src == X.shape[1]).any()  # the ghost is no marker
    assert (src[200:, m] == m).all() and (src[:60, m] == m).all()
    monkeypatch.setattr(lab_mod, "beside", lambda *a, **k: False)
    src = label_take(raw, template)[1]["source"]
    assert not (src[200:] == X.shape[1]).any() and (src[210:, m] == m).all()
    monkeypatch.setattr(verify, "contest", lambda pts, src, *a, **k: (
        src, np.zeros(src.shape, bool), np.zeros(len(src), np.int64)))
    src = label_take(raw, template)[1]["source"]
    assert (src[60:200, m] == X.shape[1]).mean() > 0.9 and (src[200:, m] != m).all()


def test_a_ghost_that_sat_beside_a_marker_is_not_it_when_it_comes_near_later(take, template,
                                                                            monkeypatch):
    """A ghost that moved with a marker 25 mm off it (beyond the gate a lost marker is looked
    for in) while the marker was seen drifts to 8 mm off it half a second after the marker is
    hidden: followed back, it was there beside the marker's own point, so it never takes the
    marker's label. Followed back over a sixth of a second only (ten frames at 60 fps, what
    the labeller did), it is taken for the marker for the rest of the gap and after it. (The
    check that gives a labelled segment's points to a free tracklet beside it is off, so
    that the tracker is seen alone: here it would mend the labels once the marker is back.)"""
    from jaxface.capture import label as lab_mod
    from jaxface.capture import verify

    monkeypatch.setattr(verify, "contest", lambda pts, src, *a, **k: (
        src, np.zeros(src.shape, bool), np.zeros(len(src), np.int64)))

    X = take.markers.astype(np.float64).copy()
    m = 20
    off = np.zeros((len(X), 3))
    off[:, 2] = np.interp(np.arange(len(X)), [0, 90, 120, len(X)], [25.0, 25.0, 8.0, 8.0])
    ghost = X[:, m:m + 1] + off[:, None]
    X[60:200, m] = np.nan
    pts = np.concatenate([X, ghost], axis=1)
    slots = tuple(f"Unlabeled {i}" for i in range(pts.shape[1]))
    raw = jaxface.Take(pts.astype(np.float32), slots, take.fps, take.units)
    got = []
    for beside_s in (lab_mod.BESIDE_S, 10 / take.fps):
        monkeypatch.setattr(lab_mod, "BESIDE_S", beside_s)
        got.append(label_take(raw, template)[1]["source"])
    assert not (got[0] == X.shape[1]).any()  # the ghost is no marker
    assert (got[0][200:, m] == m).all() and (got[0][:60, m] == m).all()
    assert (got[1][120:, m] == X.shape[1]).mean() > 0.9


def test_refit_labels_again_from_what_a_short_template_lacked(tmp_path):
    """A template of the take's first half second (at rest) lacks the expressions that follow:
    labelled once, many points are missed; ``--refit`` labels the take again from the
    template refitted with the first labelling, and finds them (measured when the test was
    written: 0.973 of the points right and 86 wrong labels, against 0.9999 and none)."""
    from jaxface.cli import main
    from jaxface.io import save_take

    take = jaxface.synth.demo_scene(n_frames=360, noise_mm=0.0).take
    save_take(tmp_path / "tpl.trc", take.frames(0, 30))
    raw, truth = corrupt(take.frames(30, None), seed=1)
    save_take(tmp_path / "raw.h5", raw)
    got = []
    for extra in ([], ["--refit"]):
        assert main(["label", str(tmp_path / "raw.h5"), "--template", str(tmp_path / "tpl.trc"),
                     "-o", str(tmp_path / "out.h5"), *extra]) == 0
        lab = jaxface.load_take(tmp_path / "out.h5").markers
        slot = np.full(lab.shape[:2], -1)  # each marker's true slot, frame by frame
        tt, pp = np.nonzero(truth >= 0)
        slot[tt, truth[tt, pp]] = pp
        true = np.take_along_axis(raw.markers, np.maximum(slot, 0)[..., None], 1)
        named = np.isfinite(lab).all(2)
        wrong = named & ((slot < 0) | (np.linalg.norm(lab - true, axis=2) > 1e-3))
        got.append((int((named & ~wrong).sum()), int(wrong.sum())))
    (right1, wrong1), (right2, wrong2) = got
    assert right2 > 1.02 * right1 and wrong2 < 0.2 * wrong1, got


def test_a_refitted_template_learns_what_the_labelled_frames_show(take):
    """A template of the first half refitted with frames of the second half: those frames'
    shapes are in its shape space (the fit's residual drops), the first half's stay, and
    the names and units are the template's."""
    from jaxface.capture.fitting import fit_pose
    from jaxface.capture.template import refit_template

    tpl = build_template(take.frames(0, 120))
    later = take.frames(120, None, 4)
    new = refit_template(tpl, later)
    assert new.names == tpl.names and new.units == tpl.units

    def residual(t, frames):
        out = []
        for Y in frames.markers.astype(np.float64):
            f = fit_pose(t, Y, np.arange(len(Y)), 0.3)
            out.append(np.linalg.norm((Y - f.t) @ f.R - f.S, axis=1).mean())
        return float(np.mean(out))

    assert residual(new, later) < 0.7 * residual(tpl, later)  # measured 1.19 against 2.18 mm
    early = take.frames(0, 120, 4)
    assert residual(new, early) < residual(tpl, early)  # 0.99 against 1.44 mm


def test_a_fit_from_the_pattern_cache_is_the_fit_without_it(take, template):
    """fit_pose keeps the shape's posterior per pattern of markers seen: a fit that finds its
    pattern there, with or without offsets, equals one computed afresh; another pattern
    gets its own entry."""
    from jaxface.capture.fitting import fit_pose

    rng = np.random.default_rng(2)
    cache = {}
    M = template.n_markers
    for f in (10, 60, 61, 150):
        Y = take.markers[f].astype(np.float64)
        idx = np.arange(M)
        idx[rng.choice(M, 4, replace=False) if f != 61 else [3, 8]] = -1
        off = rng.normal(0.0, 0.2, (M, 3)) if f % 2 else None
        for shape in (True, False):
            want = fit_pose(template, Y, idx, 0.3, shape=shape, off=off)
            for _ in range(2):  # the second call finds its pattern in the cache
                got = fit_pose(template, Y, idx, 0.3, shape=shape, off=off, cache=cache)
                for a in ("R", "t", "S", "sd"):
                    np.testing.assert_array_equal(getattr(got, a), getattr(want, a))
    assert len(cache) == 4


def test_a_marker_that_drifts_from_the_template_keeps_its_label(take, template, monkeypatch):
    """A marker whose point drifts 18 mm from where the template puts it, smoothly over 2 s
    (an expression the template lacks): the assignment loses it now and then (10 % of the
    last second), but its point goes on unambiguously from frame to frame, so its tracklet
    carries the label to every frame."""
    from jaxface.capture import label as lab_mod

    X = take.markers.astype(np.float64).copy()
    m = 20
    X[:, m] += np.clip((np.arange(len(X)) - 60) / 120, 0, 1)[:, None] * np.array([0, 16, 8.0])
    raw, truth = corrupt(jaxface.Take(X.astype(np.float32), take.names, take.fps, take.units),
                         seed=1, occlusion=0.0, ghost_tracks=0, reflections=0, noise_mm=0.1)
    own = np.argmax(truth == m, axis=1)  # the marker's slot in each frame
    rep = label_take(raw, template)[1]
    assert (rep["source"][:, m] == own).all()
    assert rep["totals"]["relabelled"] > 0
    monkeypatch.setattr(lab_mod, "extend", lambda src, tracklets, n: (src, np.zeros(len(src))))
    monkeypatch.setattr(lab_mod, "check", lambda pts, src, *a: (src, 0, 0))  # nor the model's
    src = label_take(raw, template)[1]["source"]
    assert (src[:, m] == own).mean() < 0.99 and (src[:, m] != own)[:60].sum() == 0
