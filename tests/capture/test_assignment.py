"""The labeller's Hungarian solver, loaded without all of scipy.optimize, and its head turns
without scipy.spatial: the same numbers as SciPy's public functions, and a labelling run that
imports neither package."""

import subprocess
import sys

import numpy as np
import pytest

from jaxface.capture.rigid import turn as _turn
from jaxface.utils.assignment import linear_sum_assignment


@pytest.mark.parametrize("shape", [(5, 5), (4, 9), (9, 4), (1, 3)])
def test_the_assignment_is_scipys(shape):
    from scipy.optimize import linear_sum_assignment as scipy_lsa

    C = np.random.default_rng(sum(shape)).random(shape)
    r, c = linear_sum_assignment(C)
    r0, c0 = scipy_lsa(C)
    np.testing.assert_array_equal(r, r0)
    np.testing.assert_array_equal(c, c0)
    with pytest.raises(ValueError):
        linear_sum_assignment(np.full((2, 2), np.nan))


def test_a_turn_is_scipys_rotation():
    from scipy.spatial.transform import Rotation

    for axis, deg in (((1.0, 0.0, 0.0), 20.0), ((1.0, -1.0, 0.0), 40.0), ((0.0, 1.0, 1.0), -35.0)):
        a = np.array(axis) / np.linalg.norm(axis)
        np.testing.assert_allclose(_turn(a, np.radians(deg)),
                                   Rotation.from_rotvec(np.radians(deg) * a).as_matrix(),
                                   atol=1e-15)


def test_labelling_imports_no_optimiser(tmp_path):
    """Start-up is most of a short take's labelling time: SciPy's optimisers (0.4-0.6 s) and
    rotations (0.2 s) stay out of it."""
    import jaxface
    from jaxface.datasets.corrupt import corrupt
    from jaxface.io import save_take

    take = jaxface.synth.demo_scene(n_frames=4, noise_mm=0.0).take
    raw, _ = corrupt(take, seed=0, occlusion=0.0, ghost_tracks=0, reflections=0)
    save_take(tmp_path / "raw.trc", raw)
    save_take(tmp_path / "rom.trc", take)
    code = (
        "import sys\n"
        "import jaxface\n"
        "from jaxface.capture.label import label_take\n"
        f"raw = jaxface.load_take({str(tmp_path / 'raw.trc')!r})\n"
        f"lab, rep = label_take(raw, jaxface.load_take({str(tmp_path / 'rom.trc')!r}))\n"
        "assert rep['totals']['labelled'] > 0\n"
        "print(sorted(m for m in sys.modules if m in ('scipy.optimize', 'scipy.spatial')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def _links_one_frame_at_a_time(pts, link, ratio):
    """The tracklet links by their definition, frame by frame."""
    T, P, _ = pts.shape
    out = np.full((T - 1, P), -1)
    fin = np.isfinite(pts).all(2)
    for f in range(T - 1):
        a, b = np.flatnonzero(fin[f]), np.flatnonzero(fin[f + 1])
        if len(a) < 2 or len(b) < 2:
            continue
        D = np.linalg.norm(pts[f, a][:, None] - pts[f + 1, b][None], axis=2)
        for i in range(len(a)):
            o = np.argsort(D[i])
            k = o[0]
            c = np.argsort(D[:, k])
            if (D[i, o[0]] < link and D[i, o[1]] > ratio * D[i, o[0]] and c[0] == i
                    and D[c[1], k] > ratio * D[c[0], k]):
                out[f, a[i]] = b[k]
    return out


def test_tracklet_links_in_batches_are_the_frame_by_frame_ones():
    from jaxface.capture.tracklets import _links

    rng = np.random.default_rng(4)
    T, P = 120, 9
    walk = np.cumsum(rng.normal(scale=0.8, size=(T, P, 3)), axis=0) + rng.random((1, P, 3)) * 30
    walk[rng.random((T, P)) < 0.25] = np.nan  # gaps, and frames with one point or none
    walk[50:53, 1:] = np.nan
    fin = np.isfinite(walk).all(2)
    want = _links_one_frame_at_a_time(walk, 2.0, 2.0)
    assert (want >= 0).sum() > 300  # most points link, some do not
    for chunk in (7, 256):
        np.testing.assert_array_equal(_links(walk, fin, 2.0, 2.0, chunk=chunk), want)


def test_a_doubtful_move_to_a_new_point_must_last():
    """A marker's label moves 4 mm to a new point in a frame where it is uncertain: withdrawn
    unless the new point lasts (30 frames here); a sure move, or one that lasts, is kept."""
    from jaxface.capture.reentry import doubtful_starts, unconfirmed

    T = 100
    pts = np.zeros((T, 2, 3))
    pts[:, 0, 0] = np.linspace(0.0, 5.0, T)  # slot 0: the marker's first point, moving slowly
    pts[:, 1] = pts[:, 0] + [0.0, 4.0, 0.0]  # slot 1: a point 4 mm off it
    for new_run, doubt, kept in ((15, True, False), (15, False, True), (40, True, True)):
        src = np.full((T, 1), -1)
        src[:50, 0] = 0
        src[50:50 + new_run, 0] = 1
        uncertain = np.zeros((T, 1), bool)
        uncertain[50, 0] = doubt
        starts = doubtful_starts(pts, src, uncertain, 3.0)
        assert starts == ([(0, 50)] if doubt else [])
        unconfirmed(pts, src, starts, 30, 3.0)
        assert (src[:50, 0] == 0).all()  # what came before stays
        assert (src[50:50 + new_run, 0] == (1 if kept else -1)).all(), (new_run, doubt)
