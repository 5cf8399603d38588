"""The marker-space model (PPCA learned from the take by EM) and the fills that use it."""

import numpy as np
import pytest

from jaxface.capture.gaps import fill_gaps
from jaxface.capture.model import fit_model, load_model, model_fill
from jaxface.capture.take import Take

from ..conftest import ANIMFACE, needs_animface


def _low_rank_take(T=600, M=20, K=3, noise=0.0, seed=0):
    """Markers that move in a K-dimensional subspace (plus noise): what the model assumes."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(0, 30, (M, 3))
    modes = rng.normal(0, 1, (K, M, 3))
    t = np.arange(T) / 60.0
    c = np.stack([3 * np.sin(2 * np.pi * (0.3 + 0.4 * k) * t + k) for k in range(K)], 1)
    X = rest + np.einsum("tk,kmi->tmi", c, modes) + rng.normal(0, noise, (T, M, 3))
    return Take(X.astype(np.float32), tuple(f"m{i}" for i in range(M)), 60.0, "mm")


def _drop(take, spans):
    X = take.markers.copy()
    for m, s, e in spans:
        X[s:e, m] = np.nan
    return Take(X, take.names, take.fps, take.units)


@pytest.mark.parametrize("ridge", [None, 0.01])
def test_model_recovers_a_low_rank_take(ridge):
    """Without a ridge (the template's model) a low-rank take comes back exactly; the fill's
    model holds its noise at 1 % of a coordinate's variance, which shrinks its estimate by
    about as much (the take moves 6 mm on average)."""
    full = _low_rank_take()
    gappy = _drop(full, [(0, 100, 400), (5, 50, 350), (7, 0, 30), (9, 580, 600)])
    model = fit_model(gappy, ridge=ridge)
    if ridge is None:
        assert 3 <= model.rank <= 24 and model.noise < 1e-3
    else:
        X = full.markers.reshape(len(full.markers), -1).astype(np.float64)
        assert model.rank == 40
        assert model.noise == pytest.approx(np.sqrt(ridge * X.var(0).mean()), rel=0.02)
    out, filled, err = model_fill(gappy, model)
    assert filled.sum() == 300 + 300 + 30 + 20 and not out.missing.any()
    np.testing.assert_allclose(out.markers, full.markers, atol=2e-3 if ridge is None else 0.1)
    assert np.isfinite(err[filled]).all() and np.isnan(err[~filled]).all()


def test_em_with_the_posterior_covariance_learns_the_covariance_through_gaps():
    """30 % of the samples missing at random: the EM's model covariance W W^T + n2 I, from the
    imputation fit_model starts it from, is as close to the true one as the sample covariance
    of the complete data, and far closer than that of the mean-imputed data."""
    from jaxface.capture.model import _imputed
    from jaxface.capture.ppca import em_ppca

    rng = np.random.default_rng(4)
    T, D, K, n2 = 2000, 30, 5, 0.05
    Wt = rng.normal(size=(D, K))
    X = rng.normal(size=(T, K)) @ Wt.T + rng.normal(0, np.sqrt(n2), (T, D)) + 3.0
    obs = rng.uniform(size=(T, D)) > 0.3
    start = np.where(obs, X, np.nanmean(np.where(obs, X, np.nan), 0))
    W, mean = em_ppca(X, obs, _imputed(np.where(obs, X, 0.0), obs, start, K, 60, 1e-4), K, n2)
    true = Wt @ Wt.T + n2 * np.eye(D)

    def err(C):
        return np.linalg.norm(C - true) / np.linalg.norm(true)

    got = err(W @ W.T + n2 * np.eye(D))
    assert got < 1.1 * err(np.cov(X.T)), (got, err(np.cov(X.T)))
    assert got < 0.2 * err(np.cov(start.T))
    np.testing.assert_allclose(mean, 3.0 + 0 * mean, atol=0.15)


@pytest.fixture(scope="module")
def stabilised_jaw():
    """JawMoCap in its head frame (auto stabilisers, neutral frame 0)."""
    from jaxface.capture.stabilize import auto_stabilizers, stabilize
    from jaxface.io import load_take

    take = load_take(ANIMFACE / "JawMoCap.trc")
    return stabilize(take, auto_stabilizers(take), 0).take


@needs_animface
def test_the_ridge_model_beats_the_plain_pca_on_long_gaps_of_a_real_take(stabilised_jaw):
    """Three markers each lose 5 s of a stabilised real take: the fill's model (noise held at
    the ridge, EM with the posterior covariance) misses by well under the template's plain
    PCA (whose small leftover noise lets a conditional trust every marker fully)."""
    st = stabilised_jaw
    truth = st.markers.astype(np.float64)
    rng = np.random.default_rng(0)
    errs = {None: [], 0.01: []}
    for _ in range(1):
        X = truth.copy()
        mask = np.zeros(X.shape[:2], bool)
        for m in rng.choice(X.shape[1], 3, replace=False):
            s = int(rng.integers(1, len(X) - 301))
            mask[s:s + 300, m] = True
        X[mask] = np.nan
        gappy = Take(X.astype(np.float32), st.names, st.fps, st.units)
        for ridge in errs:
            out, _, _ = model_fill(gappy, fit_model(gappy, ridge=ridge))
            errs[ridge].append(np.linalg.norm(out.markers[mask] - truth[mask], axis=1))
    plain, ridged = (np.concatenate(errs[k]).mean() for k in (None, 0.01))
    assert ridged < 0.8 * plain, (ridged, plain)  # 0.41 vs 0.70 mm


def test_shared_patterns_give_each_frames_own_posterior():
    """Frames that see the same coordinates share one inverted precision: the conditional
    mean and the marker's posterior spread equal each frame's own PPCA posterior, solved
    directly, with and without the locality trust."""
    from jaxface.capture.model import MarkerModel, _conditional, marker_conditional

    rng = np.random.default_rng(0)
    D, K, n, m = 30, 6, 300, 4
    U = np.linalg.qr(rng.normal(size=(D, K)))[0]
    model = MarkerModel(tuple(f"m{i}" for i in range(D // 3)), rng.normal(size=D), U,
                        np.linspace(1, 3, K), 0.3, "mm", n)
    X = rng.normal(size=(n, D))
    obs = rng.uniform(size=(n, D)) > 0.2
    obs[::3] = obs[0]  # a third of the frames share one pattern
    obs[:, 3 * m:3 * m + 3] = False
    for trust in (None, rng.uniform(0.1, 1.0, D)):
        w = obs * (1.0 if trust is None else trust[None])
        ref_mean, ref_sd = [], []
        for t in range(n):
            A = U.T @ (w[t][:, None] * U) / 0.09 + np.diag(1 / model.scale**2)
            c = np.linalg.solve(A, U.T @ (w[t] * np.where(obs[t], X[t] - model.mean, 0)) / 0.09)
            ref_mean.append(c @ U.T + model.mean)
            Um = U[3 * m:3 * m + 3]
            ref_sd.append(np.sqrt(np.trace(Um @ np.linalg.solve(A, Um.T)) + 3 * 0.09))
        P, S = marker_conditional(model, X, obs, m, trust, chunk=64)
        np.testing.assert_allclose(P, np.array(ref_mean)[:, 3 * m:3 * m + 3], atol=1e-10)
        np.testing.assert_allclose(S, ref_sd, atol=1e-10)
        got, _ = _conditional(model.mean, U, model.scale**2, 0.09, X, obs, False, trust)
        np.testing.assert_allclose(got, ref_mean, atol=1e-10)


def test_model_fill_meets_the_marker_at_the_gap_edges_and_beats_cubic_on_long_gaps():
    full = _low_rank_take(noise=0.05, K=5, seed=1)
    spans = [(m, 60 + 35 * m, 180 + 35 * m) for m in range(0, 12, 2)]  # 2 s gaps
    gappy = _drop(full, spans)
    out, rep = fill_gaps(gappy, "model")
    cubic, _ = fill_gaps(gappy, "cubic")
    mask = rep["filled"]
    e_model = np.linalg.norm(out.markers[mask] - full.markers[mask], axis=1).mean()
    e_cubic = np.linalg.norm(cubic.markers[mask] - full.markers[mask], axis=1).mean()
    assert e_model < 0.3 * e_cubic, (e_model, e_cubic)
    for m, s, e in spans:  # no step where the fill meets the samples
        step_in = np.linalg.norm(out.markers[s, m] - out.markers[s - 1, m])
        step_out = np.linalg.norm(out.markers[e, m] - out.markers[e - 1, m])
        typical = np.median(np.linalg.norm(np.diff(full.markers[:, m], axis=0), axis=1))
        assert max(step_in, step_out) < 2 * typical + 0.3  # the gap itself misses by mm


def test_auto_uses_the_spline_for_short_gaps_and_the_model_for_long_ones():
    full = _low_rank_take(noise=0.02, seed=2)
    gappy = _drop(full, [(1, 100, 105), (2, 200, 400)])
    auto, rep = fill_gaps(gappy, "auto", switch_s=0.25)
    cubic, _ = fill_gaps(gappy, "cubic")
    model, _ = fill_gaps(gappy, "model")
    np.testing.assert_allclose(auto.markers[100:105, 1], cubic.markers[100:105, 1], atol=1e-5)
    np.testing.assert_allclose(auto.markers[200:400, 2], model.markers[200:400, 2], atol=1e-4)
    assert rep["filled"].sum() == 205 and np.isnan(rep["expected_error"][100:105, 1]).all()
    assert np.isfinite(rep["expected_error"][200:400, 2]).all()


def test_model_fill_only_fills_the_markers_named():
    full = _low_rank_take()
    gappy = _drop(full, [(0, 100, 200), (3, 200, 300)])
    out, filled, _ = model_fill(gappy, fit_model(gappy), only=["m3"])
    assert filled[200:300, 3].all() and filled.sum() == 100
    assert out.missing[100:200, 0].all() and not out.missing[:, 3].any()


def test_max_gap_bounds_the_model_fill():
    full = _low_rank_take()
    gappy = _drop(full, [(0, 100, 110), (3, 200, 500)])
    out, rep = fill_gaps(gappy, "model", max_gap_s=1.0)
    assert rep["filled"][:, 0].sum() == 10 and out.missing[200:500, 3].all()


def test_model_from_other_takes_saved_and_loaded(tmp_path):
    rom = _low_rank_take(T=900, seed=3)
    model = fit_model([rom, rom.frames(0, 300)])
    model.save(tmp_path / "actor.npz")
    again = load_model(tmp_path / "actor.npz")
    assert again.names == model.names and again.rank == model.rank
    np.testing.assert_array_equal(again.basis, model.basis)
    gappy = _drop(rom, [(4, 10, 800)])
    out, _, _ = model_fill(gappy, again)
    np.testing.assert_allclose(out.markers, rom.markers, atol=0.1)  # the ridge's shrinkage


def test_model_errors(tmp_path):
    t = _low_rank_take()
    X = t.markers.copy()
    X[:, 2] = np.nan
    with pytest.raises(ValueError, match="m2 seen in fewer than 2 frames"):
        fit_model(Take(X, t.names, 60.0, "mm"))
    with pytest.raises(ValueError, match="the take lacks marker"):
        model_fill(t.select(t.names[:5]), fit_model(t))
    (tmp_path / "x.npz").write_bytes(b"nope")
    with pytest.raises(ValueError, match="not a jaxface marker model"):
        load_model(tmp_path / "x.npz")
    with pytest.raises(ValueError, match="fill: expected 'linear', 'cubic', 'rigid', 'model' "
                                         "or 'auto'"):
        fill_gaps(t, "magic")


@needs_animface
def test_real_take_long_gaps_model_beats_cubic(stabilised_jaw):
    st = stabilised_jaw
    rng = np.random.default_rng(0)
    spans = [(int(m), int(rng.integers(60, 1400)), 0) for m in rng.choice(41, 6, False)]
    spans = [(m, s, s + 120) for m, s, _ in spans]  # 2 s
    gappy = _drop(st, spans)
    mask = gappy.missing
    errs = {}
    for k in ("cubic", "auto"):
        out, _ = fill_gaps(gappy, k)
        errs[k] = np.linalg.norm(out.markers[mask] - st.markers[mask], axis=1).mean()
    assert errs["auto"] < 0.7 * errs["cubic"], errs


def _gappy_demo(demo, tmp_path):
    import json

    from jaxface.face.mesh import save_obj
    from jaxface.io import save_take

    full = demo.take
    X = full.markers.copy()
    X[20:100, 5] = np.nan  # 1.3 s of a forehead marker that moves then
    X[30:34, 7] = np.nan
    save_take(tmp_path / "gappy.trc", Take(X, full.names, full.fps, full.units))
    save_take(tmp_path / "full.trc", full)
    save_obj(tmp_path / "face.obj", demo.mesh.vertices, demo.mesh.faces)
    (tmp_path / "rig.json").write_text(json.dumps(demo.rig.to_dict()))
    return full, X


def test_convert_fill_writes_the_take_back_in_its_own_coordinates(demo, tmp_path, capsys):
    from jaxface.cli import main
    from jaxface.io import load_take

    full, X = _gappy_demo(demo, tmp_path)
    assert main(["convert", str(tmp_path / "gappy.trc"), str(tmp_path / "filled.trc"),
                 "--fill", "auto", "--save-model", str(tmp_path / "actor.npz")]) == 0
    out = capsys.readouterr().out
    assert "fill (auto): 84 samples filled" in out and "saved to" in out
    got = load_take(tmp_path / "filled.trc").markers
    ok = ~np.isnan(X)
    np.testing.assert_allclose(got[ok], X[ok], atol=2e-3)  # the samples present unchanged
    assert not np.isnan(got).any()
    err = np.linalg.norm(got[20:100, 5] - full.markers[20:100, 5], axis=1).mean()
    lin = np.linalg.norm(np.linspace(X[19, 5], X[100, 5], 82)[1:-1] - full.markers[20:100, 5],
                         axis=1).mean()
    assert err < 0.8 * lin, (err, lin)  # in the capture's coordinates, better than a line
    assert main(["convert", str(tmp_path / "gappy.trc"), str(tmp_path / "f2.trc"), "--fill",
                 "model", "--model-from", str(tmp_path / "actor.npz")]) == 0
    assert main(["convert", str(tmp_path / "gappy.trc"), str(tmp_path / "f3.trc"),
                 "--model-from", str(tmp_path / "actor.npz")]) == 2
    assert "give --fill model or --fill auto" in capsys.readouterr().err


def test_reconstruct_fill_auto_marks_the_filled_samples(demo, tmp_path):
    import h5py

    from jaxface.cli import main

    _gappy_demo(demo, tmp_path)
    assert main(["reconstruct", str(tmp_path / "gappy.trc"), "--mesh", str(tmp_path / "face.obj"),
                 "--rig", str(tmp_path / "rig.json"), "-o", str(tmp_path / "r.h5"),
                 "--stabilize", "auto", "--fill", "auto", "--model-from",
                 str(tmp_path / "full.trc"), "--no-progress", "--method", "rbf"]) == 0
    with h5py.File(tmp_path / "r.h5") as f:
        names = [n.decode() if isinstance(n, bytes) else n for n in f["take/names"][()]]
        filled, err = f["take/filled"][()], f["take/fill_error"][()]
    m3, m7 = names.index(demo.take.names[5]), names.index(demo.take.names[7])
    assert filled.sum() == 84 and filled[20:100, m3].all() and filled[30:34, m7].all()
    assert np.isfinite(err[20:100, m3]).all() and np.isnan(err[~filled]).all()
    assert np.isnan(err[30:34, m7]).all()  # the spline's short gap: no model estimate


def test_reconstruct_and_batch_fill_auto_by_default_and_none_opts_out(demo, tmp_path):
    """Without --fill, reconstruct fills with auto (the model learned from the take itself);
    --fill none ("none" in a manifest too) leaves the gaps to the reconstruction. A manifest
    without a fill fills with auto."""
    import h5py

    from jaxface.batch import run_batch
    from jaxface.cli import main

    _gappy_demo(demo, tmp_path)
    base = ["reconstruct", str(tmp_path / "gappy.trc"), "--mesh", str(tmp_path / "face.obj"),
            "--rig", str(tmp_path / "rig.json"), "--no-progress", "--method", "rbf"]
    assert main([*base, "-o", str(tmp_path / "d.h5")]) == 0
    assert main([*base, "-o", str(tmp_path / "n.h5"), "--fill", "none"]) == 0
    with h5py.File(tmp_path / "d.h5") as f:
        filled, err = f["take/filled"][()], f["take/fill_error"][()]
        assert filled.sum() == 84 and np.isfinite(err[filled]).sum() == 80  # 80 by the model
    with h5py.File(tmp_path / "n.h5") as f:
        assert "filled" not in f["take"]
    (tmp_path / "day.toml").write_text(  # no fill named: auto, as the command line
        'mesh = "face.obj"\nrig = "rig.json"\nmethod = "rbf"\ntakes = ["gappy.trc"]\n')
    assert run_batch(tmp_path / "day.toml", tmp_path / "out", workers=1, progress=False,
                     report=False)["done"] == 1
    with h5py.File(tmp_path / "out" / "gappy.h5") as f:
        assert f["take/filled"][()].sum() == 84


def test_fill_defaults_reconstruct_auto_solve_none():
    """reconstruct fills with auto unless told; a solve masks its gaps unless told."""
    from jaxface.cli import build_parser

    p = build_parser()
    assert p.parse_args(["reconstruct", "t.trc", "--mesh", "m.obj", "--rig", "r.json", "-o",
                         "o.h5"]).fill == "auto"
    assert p.parse_args(["solve", "t.trc", "--blendshapes", "demo", "--rig", "r.json", "-o",
                         "o.h5"]).fill == "none"
    assert p.parse_args(["solve", "t.trc", "--blendshapes", "demo", "--rig", "r.json", "-o",
                         "o.h5", "--fill", "auto"]).fill == "auto"


def test_a_take_s_own_model_leaves_markers_it_barely_sees():
    """A marker seen in under 10 frames is not learned (nor filled, nor an error); with fewer
    than 3 markers seen that often only the spline fills."""
    full = _low_rank_take(T=300)
    X = full.markers.copy()
    X[5:, 3] = np.nan  # seen in 5 frames only
    X[100:200, 6] = np.nan
    out, rep = fill_gaps(Take(X, full.names, 60.0, "mm"), "auto")
    assert rep["model"].names == tuple(n for n in full.names if n != "m3")
    assert rep["filled"][100:200, 6].all() and not rep["filled"][:, 3].any()
    assert out.missing[5:, 3].all() and not out.missing[:, 6].any()
    few = Take(X[:, [3, 5, 6]], tuple(full.names[i] for i in (3, 5, 6)), 60.0, "mm")
    X2 = few.markers.copy()
    X2[50:53, 1] = np.nan
    out, rep = fill_gaps(Take(X2, few.names, 60.0, "mm"), "auto")
    assert rep["model"] is None and rep["filled"][50:53, 1].all()
    assert out.missing[100:200, 2].all()  # the long gap waits for the reconstruction


def test_a_marker_seen_for_a_moment_of_a_long_take_is_learned(monkeypatch):
    """A long take (the model learns from every 10th frame here; a 10-minute take's 2,000
    frames are every 18th) with a marker seen in 12 frames only: it is learned from the
    frames that see it too (it raised that the marker was seen in fewer than 2 frames)."""
    import jaxface.capture.model as model_mod

    full = _low_rank_take(T=3000)
    X = full.markers.copy()
    X[:, 3] = np.nan
    X[1503:1515, 3] = full.markers[1503:1515, 3]
    X[2000:2100, 6] = np.nan
    monkeypatch.setattr(model_mod, "FIT_FRAMES", 300)
    out, rep = fill_gaps(Take(X, full.names, 60.0, "mm"), "auto")
    assert rep["model"].names == full.names and rep["filled"][2000:2100, 6].all()
    np.testing.assert_allclose(out.markers[2000:2100, 6], full.markers[2000:2100, 6], atol=0.2)


def test_batch_manifest_fills_with_a_model(demo, tmp_path):
    from jaxface.batch import run_batch

    _gappy_demo(demo, tmp_path)
    (tmp_path / "day.toml").write_text(
        'mesh = "face.obj"\nrig = "rig.json"\nmethod = "rbf"\ntakes = ["gappy.trc"]\n'
        '[defaults]\nstabilize = "auto"\nfill = "auto"\nmodel_from = ["full.trc"]\n')
    s = run_batch(tmp_path / "day.toml", tmp_path / "out", workers=1, progress=False,
                  report=False)
    assert s["done"] == 1, s
    import h5py

    with h5py.File(tmp_path / "out" / "gappy.h5") as f:
        assert f["take/filled"][()].sum() == 84


def _head_take(T=300, drop=0.0, seed=0, brows=0.0):
    """6 stabilisers (the last three move ``brows`` mm with the face, as brow markers do) and
    10 face markers that move, with smooth head motion; also the true rotations."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    head = rng.normal(0, 40, (6, 3))
    face = rng.normal(0, 40, (10, 3))
    t = np.arange(T) / 60.0
    face_t = face + 4 * np.sin(2 * np.pi * 0.7 * t)[:, None, None] * rng.normal(0, 1, (10, 3))
    head_t = np.broadcast_to(head, (T, 6, 3)).copy()
    head_t[:, 3:, 1] += brows * np.sin(2 * np.pi * 0.7 * t)[:, None] ** 2
    pts = np.concatenate([head_t, face_t], 1)
    R = Rotation.from_rotvec(np.stack([0.05 * np.sin(2 * np.pi * 0.3 * t),
                                       0.08 * np.sin(2 * np.pi * 0.2 * t), 0 * t], 1))
    X = np.einsum("tij,tmj->tmi", R.as_matrix(), pts) + np.stack(
        [5 * np.sin(t), 3 * np.cos(t), 0 * t], 1)[:, None] + rng.normal(0, 0.2, (T, 16, 3))
    X[rng.uniform(size=X.shape[:2]) < drop] = np.nan
    names = tuple(f"Head{i}" for i in range(6)) + tuple(f"Lip{i}" for i in range(10))
    return Take(X.astype(np.float32), names, 60.0, "mm"), R.as_matrix()


def test_the_head_prior_keeps_exact_rigid_motion_and_steadies_noise():
    from jaxface.capture.stabilize import stabilize

    take, R = _head_take()
    stab = [f"Head{i}" for i in range(6)]
    on, off = stabilize(take, stab), stabilize(take, stab, prior=0.0)
    step = np.einsum("tij,tkj->tik", R[1:], R[:-1])  # the true frame-to-frame turn
    err = {}
    for k, st in (("on", on), ("off", off)):
        est = np.einsum("tij,tkj->tik", st.rotation[1:], st.rotation[:-1])
        d = np.einsum("tji,tjk->tik", est, step)
        err[k] = np.degrees(np.arccos(np.clip((np.trace(d, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    # the noise's frame-to-frame jitter of the pose, smoothed
    assert err["on"].max() < 0.5 * err["off"].max(), (err["on"].max(), err["off"].max())
    exact = Take(np.broadcast_to(take.markers[:1], take.markers.shape).copy(), take.names, 60.0,
                 "mm")
    np.testing.assert_allclose(stabilize(exact, stab).take.markers, exact.markers, atol=1e-3)


def test_stabilisation_with_the_model_holds_when_stabilisers_drop():
    """30 % of the samples gone: with --fill auto the stabilisers' gaps are filled by the model
    and every frame's pose comes from the same complete set."""
    from jaxface.capture.preprocess import preprocess

    full, _ = _head_take(T=200, seed=1, brows=3.0)
    X = full.markers.copy()
    rng = np.random.default_rng(2)
    X[rng.uniform(size=X.shape[:2]) < 0.3] = np.nan
    X[0] = full.markers[0]
    gappy = Take(X, full.names, 60.0, "mm")
    stab = ",".join(f"Head{i}" for i in range(6))
    ref = preprocess(full, stabilize=stab).head
    dev = {}
    for fill in (None, "auto"):
        pp = preprocess(gappy, stabilize=stab, fill=fill)
        if fill:
            assert any("fitted again on complete sets" in n for n in pp.notes)
        moved = np.einsum("tij,mj->tmi", pp.head.rotation, full.markers[0, :6]) \
            + pp.head.translation[:, None]
        truth = np.einsum("tij,mj->tmi", ref.rotation, full.markers[0, :6]) \
            + ref.translation[:, None]
        dev[fill] = np.linalg.norm(moved - truth, axis=-1).mean()
    assert dev["auto"] < 0.7 * dev[None], dev
