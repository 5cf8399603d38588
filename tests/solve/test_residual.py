"""The residual low-passed before it is spread (Solver(residual_smooth_hz=)): the markers'
noise leaves the face when the model explains the take; a slow residual (an expression the
model lacks) stays; bad cutoffs are refused."""

import numpy as np
import pytest

from jaxface.errors import JaxfaceError
from jaxface.solve.blendshapes import synthesize
from jaxface.solve.residual import smooth_motion
from jaxface.solve.solver import Solver


def _curves(T, K):
    t = np.arange(T) / 60.0
    W = np.zeros((T, K), np.float32)
    W[:, 0] = np.sin(np.pi * t / t[-1]) ** 2  # jawOpen, slow
    W[:, 1] = 0.6 * np.sin(np.pi * np.clip(t - 0.5, 0, None) / (t[-1] - 0.5)) ** 2
    return W


def _covered_error(P, truth, rig, model):
    cp = rig.resolve(model.mesh.faces).control_points(model.mesh.vertices)
    d = np.linalg.norm(model.mesh.vertices[:, None] - cp[None], axis=-1).min(1)
    near = d < 0.25 * np.ptp(model.mesh.vertices, axis=0).max()
    return float(np.linalg.norm(P[:, near] - truth[:, near], axis=-1).mean())


def test_noise_leaves_the_face_and_a_slow_residual_stays(model, rig):
    T = 150
    W = _curves(T, len(model.names))
    st = synthesize(model, rig, W, fps=60.0, noise_mm=0.3, seed=4)
    truth = model.frames(W)
    errs = {}
    for label, kw in (("default", {}), ("smoothed", {"residual_smooth_hz": 5.0}),
                      ("model alone", {"residual": None})):
        s = Solver(model, rig, **kw)
        errs[label] = _covered_error(s.reconstruct(st.take), truth, rig, model)
    # in span: the default spreads the noise; low-passed, the frame-to-frame part is gone
    # (what is left is mostly the neutral frame's own noise: constant over the take)
    assert errs["smoothed"] < 0.85 * errs["default"], errs
    assert errs["model alone"] < errs["default"]
    # a model without the second shape (and no noise): its slow motion is in the residual,
    # and the low-pass keeps it
    sub = model.without([model.names[1]])
    clean = synthesize(model, rig, W, fps=60.0, noise_mm=0.0, seed=4).take
    e = {}
    for label, kw in (("default", {}), ("smoothed", {"residual_smooth_hz": 5.0}),
                      ("model alone", {"residual": None})):
        e[label] = _covered_error(Solver(sub, rig, **kw).reconstruct(clean), truth, rig, model)
    assert e["smoothed"] < 1.05 * e["default"] and e["smoothed"] < e["model alone"], e


def test_smooth_motion_keeps_the_prediction_and_bridges_gaps():
    rng = np.random.default_rng(0)
    T, M, K = 120, 6, 2
    Bm = rng.normal(size=(M, 3, K))
    w = rng.uniform(0, 1, (T, K))
    pred = np.einsum("mak,tk->tma", Bm, w)
    slow = np.sin(np.arange(T) / 30.0)[:, None, None] * np.ones((1, M, 3))
    D = pred + slow + rng.normal(0, 0.2, (T, M, 3))
    present = np.ones((T, M), bool)
    present[40:60, 2] = False
    D[~present] = 1e6  # a missing sample's value is never used
    out = smooth_motion(D, present, Bm, w, 60.0, 3.0)
    err = np.abs(out - pred - slow)[present]
    assert err.mean() < 0.06  # the noise (0.16 mean) is gone, the slow part stays
    np.testing.assert_array_equal(out[~present], np.float32(1e6))


def test_bad_cutoffs_are_refused(model, rig):
    for hz in (0, -2.0, float("nan"), "5"):
        with pytest.raises(JaxfaceError, match="residual_smooth_hz: expected a cutoff"):
            Solver(model, rig, residual_smooth_hz=hz)
    with pytest.raises(JaxfaceError, match="not below the take's Nyquist"):
        smooth_motion(np.zeros((60, 2, 3)), np.ones((60, 2), bool), np.zeros((2, 3, 1)),
                      np.zeros((60, 1)), 60.0, 30.0)


def test_command_line_and_manifest_take_the_cutoff(tmp_path, capsys):
    from jaxface.batch.manifest import _solve_table
    from jaxface.cli import main

    assert main(["solve", "t.trc", "--blendshapes", "demo", "--rig", "r.json", "-o", "o.h5",
                 "--residual-smooth", "0"]) == 2
    assert "--residual-smooth" in capsys.readouterr().err
    assert _solve_table({"residual_smooth_hz": 6.0}, "solve", str)["residual_smooth_hz"] == 6.0
    with pytest.raises(JaxfaceError, match="residual_smooth_hz: expected a cutoff in Hz > 0"):
        _solve_table({"residual_smooth_hz": -1}, "solve", str)
