"""Blendshape solves (jaxface.solve): the solver against references, bounds, gaps, the dense
result, the HDF5 layout, exports, curves, glTF models and retargeting."""

import dataclasses
import json
import os
import shutil
import subprocess
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import lsq_linear, minimize

import jaxface
from jaxface.errors import FileFormatError, JaxfaceError
from jaxface.solve.admm import NATIVE_MAX_SHAPES, gap_layout, low_markers, native_admm
from jaxface.solve.blendshapes import BlendshapeModel, demo_blendshapes, synthesize
from jaxface.solve.solver import Solver, parse_ranges, shape_ranges, solve_weights

from ..conftest import ICT, ROOT, needs_ict, needs_render


def _curves(T=150, K=4, seed=0):
    """Smooth weights in [0, 1] that start at rest (frame 0 is the neutral frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 60.0
    W = np.zeros((T, K))
    for k in range(K):
        c, s = rng.uniform(0.3, 2.2), rng.uniform(0.2, 0.5)
        W[:, k] = np.exp(-((t - c) / s) ** 2) * rng.uniform(0.5, 1.0)
    W[0] = 0.0
    return W.astype(np.float32)


@pytest.fixture(scope="module")
def take(model, rig):
    W = _curves()
    return W, synthesize(model, rig, W, fps=60.0, seed=0).take


def _dense_ref(Bm, D, present, lo, hi, smooth, sparsity, ridge):
    """The same objective in float64 with L-BFGS-B over every frame at once (small takes); the
    L1 term made smooth by w = p - n with p in [0, hi], n in [0, -lo] (exact at the optimum)."""
    T, K = D.shape[0], Bm.shape[2]
    H = np.einsum("tm,mak,mal->tkl", present, Bm, Bm)
    g = np.einsum("tm,mak,tma->tk", present, Bm, D)
    diag = np.diagonal(H, axis1=1, axis2=2).mean(0)
    c = diag + 1e-3 * diag.mean()

    def f(x):
        pn = x.reshape(2, T, K)
        w = pn[0] - pn[1]
        Hw = np.einsum("tkl,tl->tk", H, w)
        dw = np.diff(w, axis=0)
        val = (np.sum(w * Hw) - 2 * np.sum(g * w) + smooth * np.sum(dw ** 2)
               + sparsity * np.sum(pn) + ridge * np.sum(c * w ** 2))
        grad = 2 * Hw - 2 * g + 2 * ridge * c * w
        grad[1:] += 2 * smooth * dw
        grad[:-1] -= 2 * smooth * dw
        return val, np.concatenate([grad + sparsity, -grad + sparsity]).ravel()

    bounds = ([(max(lo[k], 0), max(hi[k], 0)) for _ in range(T) for k in range(K)]
              + [(0, max(-lo[k], 0)) for _ in range(T) for k in range(K)])
    r = minimize(f, np.zeros(2 * T * K), jac=True, method="L-BFGS-B", bounds=bounds,
                 options={"maxiter": 50000, "ftol": 1e-16, "gtol": 1e-11})
    pn = r.x.reshape(2, T, K)
    return pn[0] - pn[1]


def _problem(T=60, M=12, K=4, seed=1, drop=0.25):
    rng = np.random.default_rng(seed)
    Bm = rng.normal(size=(M, 3, K)) * 5.0
    Wt = np.clip(rng.uniform(-0.2, 1.2, (T, K)), 0, 1)
    D = np.einsum("mak,tk->tma", Bm, Wt) + rng.normal(0, 0.3, (T, M, 3))
    present = rng.uniform(size=(T, M)) > drop
    present[:, :5] = True  # every frame keeps a few markers
    return Bm, D, present


def _run(Bm, D, present, lo, hi, smooth, sparsity, ridge, iterations=3000, low=True):
    """The jitted solve in float64; ``low``: frames missing few markers through the low-rank
    correction (gap_layout), else every gap frame with its own inverse."""
    T = D.shape[0]
    Tp = -(-T // 16) * 16
    pad = Tp - T
    if low:
        rows, low_rows, low_missing = gap_layout(present, Tp, Bm.shape[2], step=8)
        extra = (jnp.asarray(low_rows), jnp.asarray(low_missing))
    else:
        gaps = np.nonzero(~present.all(axis=1))[0]
        rows = np.full(max(gaps.size, 1), Tp, np.int32)
        rows[: gaps.size] = gaps
        extra = ()
    f = jnp.float64
    w, res = solve_weights(
        jnp.asarray(Bm, f), jnp.asarray(np.concatenate([D, np.zeros((pad,) + D.shape[1:])]), f),
        jnp.asarray(np.concatenate([present, np.zeros((pad, present.shape[1]), bool)])),
        jnp.arange(Tp) < T, jnp.asarray(lo, f), jnp.asarray(hi, f), jnp.asarray(smooth, f),
        jnp.asarray(sparsity, f), jnp.asarray(ridge, f), jnp.asarray(rows), f(1e-12), *extra,
        iterations=iterations, smooth_on=smooth > 0)[:2]
    return np.asarray(w)[:T], float(res)


def test_low_markers_pads_the_low_rank_frames_to_the_cheapest_count():
    """Frames missing one marker are not padded to the worst frame's count: those missing
    many take their own inverse when that reads fewer numbers than padding everyone."""
    miss = np.zeros(4000, int)
    miss[:1800] = 1
    miss[1800:1820] = 7
    assert low_markers(miss, 57) == 1  # 1820 frames x 3 columns, 20 x 57 x 57
    miss[1800:3800] = 3  # most frames miss 3: one count of 4 for all is cheaper
    assert low_markers(miss, 57) == 4
    miss[1800:3800] = 7  # 8 x 3 columns (twice) and a 24 x 24 inverse: no fewer than 57 x 57
    assert low_markers(miss, 57) == 1
    miss[:] = 12  # 6 c >= K: every frame its own inverse
    assert low_markers(miss, 57) == 0
    assert low_markers(np.zeros(10, int), 57) == 0


def test_gap_frames_low_rank_correction_is_exact():
    """Frames that miss a few markers (a low-rank downdate of the shared data term, Woodbury)
    and frames that miss many (their own inverse) give the per-frame bounded least squares,
    and the same weights as every gap frame with its own inverse."""
    Bm, D, present = _problem(T=40, M=30, K=24, drop=0.0)
    rng = np.random.default_rng(3)
    for t in range(0, 40, 2):  # one or two markers missing in every other frame
        present[t, rng.choice(np.arange(5, 30), 1 if t < 8 else 2, replace=False)] = False
    present[[7, 21], 5:22] = False  # two frames missing most markers
    rows, low_rows, low_missing = gap_layout(present, 48, 24, step=8)
    miss = (~present).sum(axis=1)
    c = low_missing.shape[1]
    assert c == low_markers(miss, 24, step=8) == 2  # a 6 x 6 capacitance, one frame padded
    assert sorted(low_rows[low_rows < 48]) == list(np.nonzero((miss > 0) & (miss <= c))[0])
    assert sorted(rows[rows < 48]) == list(np.nonzero(miss > c)[0])  # both paths run
    assert (rows < 48).sum() == 2 and (low_rows < 48).sum() == 20
    lo, hi = np.zeros(24), np.ones(24)
    w, res = _run(Bm, D, present, lo, hi, 0.0, 0.0, 0.0, iterations=400)
    assert res < 1e-9
    for t in (0, 2, 7, 21, 30):
        m = present[t]
        A = Bm[m].reshape(-1, 24)
        ref = lsq_linear(A, D[t][m].reshape(-1), bounds=(lo, hi), tol=1e-12).x
        np.testing.assert_allclose(w[t], ref, atol=1e-6)
    # the two inversions give the same iterates: equal after the same number of iterations
    # (with sparsity and the ridge; the smoothness couples frames the same way either way)
    ws, _ = _run(Bm, D, present, lo, hi, 0.0, 0.5, 1e-4, iterations=40)
    ws_dense, _ = _run(Bm, D, present, lo, hi, 0.0, 0.5, 1e-4, iterations=40, low=False)
    np.testing.assert_allclose(ws, ws_dense, atol=1e-6)


def _f32_solve(Bm, D, present, lo, hi, smooth, sparsity, ridge, *, native, iterations, tol):
    """The float32 solve of a take padded to 16 frames, every gap frame through gap_layout
    (both inversions), through XLA or the native iterations."""
    T, K = D.shape[0], Bm.shape[2]
    Tp = -(-T // 16) * 16
    rows, low_rows, low_missing = gap_layout(present, Tp, K, step=8)
    f = jnp.float32
    w, res, n = solve_weights(
        jnp.asarray(Bm, f), jnp.asarray(np.concatenate([D, np.zeros((Tp - T,) + D.shape[1:])]), f),
        jnp.asarray(np.concatenate([present, np.zeros((Tp - T, present.shape[1]), bool)])),
        jnp.arange(Tp) < T, jnp.asarray(lo, f), jnp.asarray(hi, f), f(smooth), f(sparsity),
        f(ridge), jnp.asarray(rows), f(tol), jnp.asarray(low_rows), jnp.asarray(low_missing),
        iterations=iterations, smooth_on=smooth > 0, native=native)
    return np.asarray(w)[:T], float(res), int(n)


def test_native_iterations_equal_the_xla_iterations():
    """The native kernel runs the same iterations as XLA on the same problem: frames missing a
    few markers (the low-rank correction), frames missing many (their own inverse), both
    threads' halves, a negative lower bound (the shrinkage's sign), with and without the
    temporal term, 13 shapes (the kernel pads a frame to 64 numbers); and it converges to the
    float64 optimum of the whole take."""
    K = 13
    from jaxface.deform import native

    if not native.available():
        pytest.skip(f"the native kernel is not available here: {native.status()}")
    assert native_admm(K, jnp.float32) and not native_admm(K, jnp.float64)
    assert not native_admm(NATIVE_MAX_SHAPES + 1, jnp.float32)  # more shapes: XLA
    Bm, D, present = _problem(T=150, M=20, K=K, drop=0.0)
    rng = np.random.default_rng(5)
    for t in range(0, 150, 3):
        present[t, rng.choice(np.arange(5, 20), 1 + t % 2, replace=False)] = False
    present[[10, 77, 149], 5:18] = False
    rows, low_rows, _ = gap_layout(present, 160, K, step=8)
    assert (rows < 160).sum() >= 3 and (low_rows < 160).sum() >= 20  # both inversions
    lo, hi = np.zeros(K), np.ones(K)
    lo[2], hi[1] = -0.5, 0.6
    for smooth, sparsity in ((20.0, 5.0), (0.0, 5.0)):
        args = (Bm, D, present, lo, hi, smooth, sparsity, 1e-4)
        xla, nat = (_f32_solve(*args, native=n, iterations=60, tol=1e-12) for n in (False, True))
        assert xla[2] == nat[2] == 60
        np.testing.assert_allclose(nat[0], xla[0], atol=3e-5)
        np.testing.assert_allclose(nat[1], xla[1], rtol=0.05)  # the same residual
        xla, nat = (_f32_solve(*args, native=n, iterations=3000, tol=1e-5) for n in (False, True))
        assert abs(nat[2] - xla[2]) <= 3 and nat[1] <= 1e-5
        if smooth:  # the frames coupled: the float64 optimum (L-BFGS-B, slow)
            np.testing.assert_allclose(nat[0], _dense_ref(*args), atol=1e-3)
        assert (nat[0] >= lo.astype(np.float32)).all() and (nat[0] <= hi.astype(np.float32)).all()


def test_solver_matches_bounded_least_squares_per_frame():
    """No smoothness, no sparsity: each frame is a bounded least-squares problem on its present
    markers (scipy's lsq_linear); the padding and the gap frames' own data terms included."""
    Bm, D, present = _problem()
    K = Bm.shape[2]
    lo, hi = np.zeros(K), np.ones(K)
    w, res = _run(Bm, D, present, lo, hi, 0.0, 0.0, 0.0)
    ref = np.stack([lsq_linear(Bm[present[t]].reshape(-1, K), D[t][present[t]].reshape(-1),
                               bounds=(lo, hi), tol=1e-12).x for t in range(len(D))])
    assert res < 1e-6
    np.testing.assert_allclose(w, ref, atol=1e-5)


@pytest.mark.parametrize("smooth,sparsity", [(40.0, 0.0), (40.0, 30.0), (0.0, 30.0)])
def test_solver_matches_the_whole_take_objective(smooth, sparsity):
    """With smoothness and sparsity the frames are coupled: the ADMM solve equals a float64
    L-BFGS-B minimisation of the same objective over the whole take (odd length: padding)."""
    Bm, D, present = _problem(T=37)
    lo, hi = np.array([0.0, 0.0, -0.5, 0.0]), np.array([1.0, 0.6, 1.0, 1.0])
    w, res = _run(Bm, D, present, lo, hi, smooth, sparsity, 1e-4)
    ref = _dense_ref(Bm, D, present, lo, hi, smooth, sparsity, 1e-4)
    assert res < 1e-5
    np.testing.assert_allclose(w, ref, atol=2e-4)
    assert (w >= lo - 1e-12).all() and (w <= hi + 1e-12).all()


def test_solver_float32_matches_float64():
    Bm, D, present = _problem(T=40)
    K = Bm.shape[2]
    w64, _ = _run(Bm, D, present, np.zeros(K), np.ones(K), 20.0, 5.0, 1e-4, iterations=400)
    T = D.shape[0]
    Tp = 48
    f = jnp.float32
    rows = np.full(T, Tp, np.int32)
    g = np.nonzero(~present.all(axis=1))[0]
    rows[: g.size] = g
    w32, _, _ = solve_weights(
        jnp.asarray(Bm, f), jnp.asarray(np.concatenate([D, np.zeros((Tp - T,) + D.shape[1:])]), f),
        jnp.asarray(np.concatenate([present, np.zeros((Tp - T, 12), bool)])),
        jnp.arange(Tp) < T, jnp.zeros(K, f), jnp.ones(K, f), f(20.0), f(5.0), f(1e-4),
        jnp.asarray(rows), f(1e-6), iterations=400, smooth_on=True)
    np.testing.assert_allclose(np.asarray(w32)[:T], w64, atol=2e-4)


def test_weights_recovered_in_span(model, rig, take):
    """A take made from the model itself (no noise): the weights come back, the neutral frame
    is zero, and the dense frames are the truth."""
    W, tk = take
    s = Solver(model, rig, residual=None, smooth=0.0, sparsity=0.0)
    sol = s.solve(tk)
    assert sol.weights.shape == W.shape and sol.names == model.names
    np.testing.assert_allclose(sol.weights, W, atol=2e-3)
    assert np.abs(sol.weights[0]).max() < 1e-6
    assert sol.marker_rms.max() < 0.05  # mm
    P = s.reconstruct(tk, sol)
    np.testing.assert_allclose(P, model.frames(W), atol=2e-3)  # cm
    np.testing.assert_array_equal(P[0], model.mesh.vertices.astype(np.float32))


def test_second_solve_does_not_recompile(model, rig, take):
    _, tk = take
    s = Solver(model, rig, residual=None)
    s.solve(tk)
    n = solve_weights._cache_size()
    s.solve(tk.frames(0, 140))  # another length padded to the same 256 frames
    Solver(model, rig, residual=None, iterations=50).solve(tk)  # the count is traced
    assert solve_weights._cache_size() == n


def test_native_blend_equals_the_xla_blend(model, rig, take):
    """The dense frames through the native kernel (base + W r + B w in one pass, the deltas in
    the kernel's panels) equal the XLA blocks, with gaps and without, for even and odd frame
    counts (the kernel's tiles hold two frames); a kept head motion uses XLA."""
    from jaxface.deform import native

    if not native.available():
        pytest.skip(f"the native kernel is not available here: {native.status()}")
    W, tk = take
    m = tk.markers.copy()
    m[5::7, 3] = np.nan  # gaps: the residual's fill runs too
    gappy = jaxface.Take(m, tk.names, tk.fps, tk.units)
    a, b = Solver(model, rig), Solver(model, rig, native=False)
    for t in (tk.frames(0, 60), gappy.frames(0, 60)):
        assert a._engine.native(a.prepare(t)) and not b._engine.native(b.prepare(t))
        sol = a.solve(t)
        want = b.reconstruct(t, sol)
        np.testing.assert_allclose(a.reconstruct(t, sol), want, atol=2e-5)
    # an odd frame count: the same frames less the last (a frame's vertices are its own)
    odd = dataclasses.replace(sol, weights=sol.weights[:59], marker_rms=sol.marker_rms[:59],
                              confidence=sol.confidence[:59])
    np.testing.assert_allclose(a.reconstruct(gappy.frames(0, 59), odd), want[:59], atol=2e-5)


def test_bounds_from_model_rig_and_caller(model, rig, take):
    W, tk = take
    s = Solver(model, rig, residual=None, ranges={"jawOpen": (0.0, 0.3)})
    w = s.solve(tk).weights
    j = model.index("jawOpen")
    assert w[:, j].max() <= 0.3 + 1e-6 and W[:, j].max() > 0.5
    r2 = jaxface.Rig(rig.marker_names, rig.marker_vertices, units="cm",
                     extra={"shape_ranges": {"smile": [0.0, 0.2]}})
    rr = shape_ranges(model, r2, {"blink": (-1.0, 2.0)})
    assert rr[model.index("smile")].tolist() == [0.0, 0.2]
    assert rr[model.index("blink")].tolist() == [-1.0, 2.0]
    assert rr[j].tolist() == [0.0, 1.0]
    m3 = BlendshapeModel(model.mesh, model.deltas, model.names, "cm",
                         np.array([[0, 1], [0, 0.5], [0, 1], [0, 1]]))
    assert shape_ranges(m3)[1].tolist() == [0.0, 0.5]
    with pytest.raises(JaxfaceError, match="no shape named 'nose'"):
        shape_ranges(model, None, {"nose": (0, 1)})
    with pytest.raises(JaxfaceError, match="lo <= hi"):
        shape_ranges(model, None, {"smile": (1, 0)})
    with pytest.raises(JaxfaceError, match="rig: shape_ranges"):
        shape_ranges(model, jaxface.Rig(rig.marker_names, rig.marker_vertices,
                                        extra={"shape_ranges": [1, 2]}))
    assert parse_ranges(["jawOpen=0:1.2"]) == {"jawOpen": (0.0, 1.2)}
    with pytest.raises(JaxfaceError, match="NAME=LO:HI"):
        parse_ranges(["jawOpen=0"])
    with pytest.raises(JaxfaceError, match=r"ranges: expected \(4, 2\)"):
        BlendshapeModel(model.mesh, model.deltas, model.names, "cm", np.zeros((3, 2)))


def test_gaps_are_masked_not_filled(model, rig, take):
    """A missing marker leaves the data term: the frame's weights equal a solve by the rig
    without that marker (no smoothness: frames independent)."""
    W, tk = take
    m = tk.markers.copy()
    gone = rig.marker_names.index("Chin_M")
    m[40:60, gone] = np.nan
    gappy = jaxface.Take(m, tk.names, tk.fps, tk.units)
    kw = dict(residual=None, smooth=0.0, sparsity=0.0, iterations=2000)
    w = Solver(model, rig, **kw).solve(gappy).weights
    sub = rig.subset([n for n in rig.marker_names if n != "Chin_M"])
    w_sub = Solver(model, sub, **kw).solve(tk.select(sub.marker_names)).weights
    np.testing.assert_allclose(w[40:60], w_sub[40:60], atol=1e-4)
    np.testing.assert_allclose(w, W, atol=5e-3)


def test_smoothness_and_sparsity_help_with_noise(model, rig):
    W = _curves(T=240, seed=3)
    tk = synthesize(model, rig, W, fps=60.0, noise_mm=0.5, drop=0.2, seed=2).take
    e = {}
    # smooth 1e-12: no smoothness to speak of, in the same compiled solve as the defaults
    for kw in ({"smooth": 1e-12, "sparsity": 0.0}, {}):
        w = Solver(model, rig, residual=None, **kw).solve(tk).weights
        e[len(kw)] = np.sqrt(np.mean((w - W) ** 2))
    assert e[0] < 0.9 * e[2]  # the defaults: 18 % lower here


def test_hybrid_meets_the_markers(model, rig, take):
    """With the residual and no gate the dense frames pass through the markers (as the
    interpolation does) even where the model cannot reach them."""
    W, tk = take
    m = tk.markers.copy()
    m[:, 3] += np.array([0.0, 2.0, 0.0])[None] * (np.arange(len(m))[:, None] > 0)  # off-model
    off = jaxface.Take(m, tk.names, tk.fps, tk.units)
    s = Solver(model, rig, residual="rbf", gate_mm=None, far_field_mm=None)
    P = s.reconstruct(off)
    pt = s.prepare(off)
    sys_, coef = pt.cross
    target = sys_.evaluate(pt.markers[100].astype(np.float64), coef)
    r = rig.resolve(model.mesh.faces)
    got = np.einsum("mk,mkd->md", r.marker_weights, P[100][r.marker_vertices])
    np.testing.assert_allclose(got, target, atol=1e-3)


def test_gate_falls_back_to_the_interpolation(model, rig, take):
    """A model lacking the shape the face makes misses the markers: its frames lean on the
    interpolation (confidence near 0), frames it explains keep the model (near 1)."""
    W, tk = take
    without = model.without(["jawOpen"])
    s = Solver(without, rig, residual="rbf")
    sol = s.solve(tk)
    j = model.index("jawOpen")
    busy = W[:, j] > 0.5 * W[:, j].max()
    assert sol.confidence[busy].max() < 0.1
    assert sol.confidence[0] > 0.99
    P = s.reconstruct(tk, sol)
    rbf = jaxface.Reconstructor(model.mesh, rig, method="rbf").reconstruct(tk)
    t = int(np.argmax(W[:, j]))
    gap_gate = np.abs(P[t] - rbf[t]).max()
    ungated = Solver(without, rig, residual="rbf", gate_mm=None).reconstruct(tk)
    assert gap_gate < 0.2 * np.abs(ungated[t] - rbf[t]).max()
    with pytest.raises(JaxfaceError, match="gate_mm"):
        Solver(model, rig, gate_mm=-1.0)


def test_input_errors(model, rig, take):
    _, tk = take
    with pytest.raises(JaxfaceError, match="model: expected a BlendshapeModel"):
        Solver("demo", rig)
    with pytest.raises(JaxfaceError, match="smooth: expected a number >= 0"):
        Solver(model, rig, smooth=-1)
    with pytest.raises(JaxfaceError, match="iterations: expected an int >= 1"):
        Solver(model, rig, iterations=0)
    with pytest.raises(JaxfaceError, match="units 'mm' differ from the model's 'cm'"):
        Solver(model, jaxface.Rig(rig.marker_names, rig.marker_vertices, units="mm"))
    s = Solver(model, rig, residual=None)
    with pytest.raises(JaxfaceError, match=r"solution: expected a Solution of \(150, 4\)"):
        s.reconstruct(tk, s.solve(tk.frames(0, 20)))
    with pytest.raises(JaxfaceError, match="duplicate shape names"):
        BlendshapeModel(model.mesh, model.deltas, ("a", "a", "b", "c"))
    with pytest.raises(JaxfaceError, match="finite"):
        BlendshapeModel(model.mesh, model.deltas * np.nan, model.names)


@pytest.fixture(scope="module")
def solved(tmp_path_factory, model, rig, take):
    d = tmp_path_factory.mktemp("solve")
    W, tk = take
    s = Solver(model, rig)  # the default: surface residual, gated
    sol = s.solve_to_h5(tk, d / "s.h5")
    return d, sol, W


def test_h5_layout_and_readers(solved, model):
    import h5py

    d, sol, W = solved
    with h5py.File(d / "s.h5") as f:
        assert f["solve/weights"].shape == W.shape
        assert [n.decode() for n in f["solve/names"][()]] == list(model.names)
        np.testing.assert_allclose(f["solve/dense_weights"][()],
                                   sol.weights * sol.confidence[:, None], atol=1e-7)
        np.testing.assert_allclose(f["solve/deltas"][()], model.deltas)
        assert f["solve/ranges"].shape == (4, 2) and f["solve/confidence"].shape == (150,)
        assert f["animation/vertices"].attrs["method"] == "solve"
        params = json.loads(f["animation/vertices"].attrs["params"])
        assert params["residual"] == "surface" and params["gate_mm"] == 0.5
        assert params["model"] == "demo"  # where the model came from
        # vertices = base + W r + B w_dense (the linear structure, as for a reconstruction)
        Wop, r = f["animation/operator"][()], f["animation/marker_motion"][()]
        base, V = f["animation/base"][()], f["animation/vertices"][()]
        dense = base + np.einsum("vm,tmd->tvd", Wop, r) + np.einsum(
            "tk,kvd->tvd", f["solve/dense_weights"][()], f["solve/deltas"][()])
        np.testing.assert_allclose(V, dense, atol=1e-4)
    assert "solve: 4 shapes over 150 frames" in jaxface.io.h5.info(d / "s.h5")


def test_evaluate_and_exports_of_a_solve(solved, model, rig, take, tmp_path):
    from jaxface.evaluate.truth import evaluate
    from jaxface.io.export import export
    from jaxface.io.gltf import read_morph_targets
    from jaxface.solve.blendshapes import write_truth

    d, sol, W = solved
    _, tk = take
    from jaxface.solve.blendshapes import SynthTake

    write_truth(tmp_path / "truth.h5", model, SynthTake(tk, W, [], None, None), rig)
    r = evaluate(d / "s.h5", tmp_path / "truth.h5")
    assert r["summary_mm"]["covered"]["max"] < 0.05  # mm: in span, no noise
    info = export(d / "s.h5", "gltf", tmp_path / "s.glb")
    assert info["max_abs_error"] < 1e-5 and info["target_names"][:4] == list(model.names)
    only = export(d / "s.h5", "gltf", tmp_path / "only.glb", shapes_only=True)
    assert only["target_names"] == list(model.names) and only["targets"] == 4
    mesh, deltas, names, units, _ = read_morph_targets(tmp_path / "only.glb")
    assert names == model.names and units == "m"
    np.testing.assert_allclose(deltas * 100, model.deltas, atol=1e-6)
    js, _ = jaxface.io.export.read_glb(tmp_path / "only.glb")
    assert js["meshes"][0]["extras"]["targetNames"] == list(model.names)
    with pytest.raises(JaxfaceError, match="not a blendshape solve"):
        export(tmp_path / "truth.h5", "gltf", tmp_path / "y.glb", shapes_only=True)


def test_curves_csv_and_arkit_names(tmp_path):
    from jaxface.face.shapenames import ARKIT_52, arkit_name, name_map
    from jaxface.io.curves import read_curves, write_curves

    assert len(ARKIT_52) == 52 and len(set(ARKIT_52)) == 52
    assert arkit_name("eyeBlink_L") == "eyeBlinkLeft" == arkit_name("EyeBlinkLeft")
    assert arkit_name("eye_blink_left") == "eyeBlinkLeft" == arkit_name("eyeBlink.L")
    assert arkit_name("mouthRollLower") == "mouthRollLower"
    assert arkit_name("jawLeft") == "jawLeft" and arkit_name("PupilDilate_L") is None
    names = ("browInnerUp_L", "browInnerUp_R", "jawOpen", "eyeBlink_L", "PupilDilate_L")
    Mx, missing, unused = name_map(names, ARKIT_52)
    assert unused == ["PupilDilate_L"] and "tongueOut" in missing
    assert Mx[ARKIT_52.index("browInnerUp"), :2].tolist() == [0.5, 0.5]
    back, _, _ = name_map(("browInnerUp", "jawLeft"), ("browInnerUp_L", "browInnerUp_R",
                                                       "jawLeft", "jaw"))
    assert back[:3].tolist() == [[1, 0], [1, 0], [0, 1]] and not back[3].any()
    W = np.array([[0.0, 0.2, 1.0, 0.5, 0.1], [0.4, 0.6, 0.25, 0.0, 0.0]])
    info = write_curves(tmp_path / "m.csv", W, names, 50.0)
    w2, n2, fps = read_curves(tmp_path / "m.csv")
    assert n2 == names and fps == 50.0 and info["missing"] == []
    np.testing.assert_allclose(w2, W, atol=1e-6)
    info = write_curves(tmp_path / "a.csv", W, names, 50.0, "arkit")
    w3, n3, _ = read_curves(tmp_path / "a.csv")
    assert n3 == ARKIT_52 and info["unused"] == ["PupilDilate_L"]
    np.testing.assert_allclose(w3[:, ARKIT_52.index("browInnerUp")], [0.1, 0.5])
    np.testing.assert_allclose(w3[:, ARKIT_52.index("eyeBlinkLeft")], [0.5, 0.0])
    with pytest.raises(FileFormatError, match="frame,time_s"):
        (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
        read_curves(tmp_path / "bad.csv")


def _gltf_json(model, names, scale=1.0, sparse=False, primitives=1):
    """A glTF 2.0 file as JSON with an embedded data URI: the model's mesh (in metres) with
    its deltas as morph targets; ``sparse``: targets as sparse accessors; a node scale."""
    import base64

    from jaxface.face.mesh import triangulate

    X = (model.mesh.vertices / 100).astype(np.float32)
    tris = triangulate(model.mesh.faces)[0].astype(np.uint32)
    parts, views, accs = [], [], []
    off = 0

    def add(a, typ, comp, count):
        nonlocal off
        b = np.ascontiguousarray(a).tobytes()
        views.append({"buffer": 0, "byteOffset": off, "byteLength": len(b)})
        parts.append(b + b"\0" * ((-len(b)) % 4))
        off += len(b) + (-len(b)) % 4
        accs.append({"bufferView": len(views) - 1, "componentType": comp, "count": count,
                     "type": typ})
        return len(accs) - 1

    prims = []
    split = np.array_split(np.arange(len(tris)), primitives)
    for part in split:
        used = np.unique(tris[part])
        remap = -np.ones(len(X), np.int64)
        remap[used] = np.arange(len(used))
        pos = add(X[used], "VEC3", 5126, len(used))
        idx = add(remap[tris[part]].astype(np.uint32).ravel(), "SCALAR", 5125,
                  tris[part].size)
        targets = []
        for k in range(len(names)):
            dk = (model.deltas[k][used] / 100).astype(np.float32)
            if sparse:
                nz = np.nonzero(np.abs(dk).max(1) > 0)[0].astype(np.uint32)
                iv = add(nz, "SCALAR", 5125, len(nz))
                vv = add(dk[nz], "VEC3", 5126, len(nz))
                accs.append({"componentType": 5126, "count": len(used), "type": "VEC3",
                             "sparse": {"count": len(nz),
                                        "indices": {"bufferView": accs[iv]["bufferView"],
                                                    "componentType": 5125},
                                        "values": {"bufferView": accs[vv]["bufferView"]}}})
                targets.append({"POSITION": len(accs) - 1})
            else:
                targets.append({"POSITION": add(dk, "VEC3", 5126, len(used))})
        prims.append({"attributes": {"POSITION": pos}, "indices": idx, "targets": targets})
    data = b"".join(parts)
    return {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
            "nodes": [{"children": [1], "scale": [scale] * 3}, {"mesh": 0}],
            "meshes": [{"primitives": prims, "extras": {"targetNames": list(names)}}],
            "buffers": [{"byteLength": len(data), "uri": "data:application/octet-stream;base64,"
                         + base64.b64encode(data).decode()}],
            "bufferViews": views, "accessors": accs}


def test_gltf_characters_as_models(model, tmp_path):
    from jaxface.solve.blendshapes import load_blendshapes

    names = ["JawOpen", "MouthSmile", "BrowUp", "EyeBlink"]
    for kw in ({}, {"sparse": True}, {"scale": 2.0}, {"primitives": 2}):
        p = tmp_path / f"c{len(kw)}{list(kw)}.gltf"
        p.write_text(json.dumps(_gltf_json(model, names, **kw)))
        m = load_blendshapes(p)
        assert m.names == tuple(names) and m.units == "m"
        s = kw.get("scale", 1.0)
        if "primitives" not in kw:
            np.testing.assert_allclose(m.mesh.vertices, model.mesh.vertices / 100 * s,
                                       atol=1e-6)
        # every vertex's motion is the model's (vertices may be reordered by primitive)
        tree_idx = np.argmin(np.linalg.norm(m.mesh.vertices[:, None] / s * 100
                                            - model.mesh.vertices[None], axis=-1), 1)
        np.testing.assert_allclose(m.deltas * 100 / s, model.deltas[:, tree_idx], atol=1e-5)
    bad = _gltf_json(model, names)
    bad["meshes"][0]["extras"]["targetNames"] = names[:3]
    (tmp_path / "bad.gltf").write_text(json.dumps(bad))
    with pytest.raises(JaxfaceError, match="targets that extras.targetNames names"):
        load_blendshapes(tmp_path / "bad.gltf")
    nomorph = _gltf_json(model, names)
    for p_ in nomorph["meshes"][0]["primitives"]:
        p_.pop("targets")
    (tmp_path / "nomorph.gltf").write_text(json.dumps(nomorph))
    with pytest.raises(JaxfaceError, match="no mesh with morph targets"):
        load_blendshapes(tmp_path / "nomorph.gltf")
    (tmp_path / "junk.glb").write_bytes(b"glTF\x02\x00\x00\x00" + b"\x00" * 4)
    with pytest.raises(FileFormatError, match="truncated"):
        load_blendshapes(tmp_path / "junk.glb")
    (tmp_path / "v1.gltf").write_text(json.dumps({"asset": {"version": "1.0"}}))
    with pytest.raises(FileFormatError, match="not a glTF 2.0 file"):
        load_blendshapes(tmp_path / "v1.gltf")


def test_retarget_to_another_character(solved, model, tmp_path):
    """The solve's curves on a character in metres with other spellings of the names and one
    shape the solve does not have: the dense frames are that character's neutral + B w."""
    from jaxface.solve.blendshapes import load_blendshapes
    from jaxface.solve.retarget import retarget

    d, sol, W = solved
    names = ["JawOpen", "Smile", "browUp", "Frown"]  # ARKit-less names: exact or by key
    (tmp_path / "char.gltf").write_text(json.dumps(_gltf_json(model, names)))
    char = load_blendshapes(tmp_path / "char.gltf")
    info = retarget(d / "s.h5", tmp_path / "char.gltf", tmp_path / "r.h5")
    assert info["missing"] == ["Frown"] and info["unused"] == ["blink"]
    assert info["matched"] == 3
    with jaxface.open_result(tmp_path / "r.h5") as r:
        V = r.vertices[()]
        assert r.units == "m"
    wr = np.zeros_like(sol.weights)
    wr[:, :3] = sol.weights[:, [0, 1, 2]]
    np.testing.assert_allclose(V, char.frames(wr), atol=1e-6)
    info = retarget(d / "s.h5", tmp_path / "char.gltf", tmp_path / "r.glb")
    mesh, deltas, n2, units, _ = jaxface.io.gltf.read_morph_targets(tmp_path / "r.glb")
    assert n2 == tuple(names)
    js, binary = jaxface.io.export.read_glb(tmp_path / "r.glb")
    acc = js["accessors"][js["animations"][0]["samplers"][0]["output"]]
    view = js["bufferViews"][acc["bufferView"]]
    w = np.frombuffer(binary, np.float32, acc["count"], view["byteOffset"]).reshape(-1, 4)
    np.testing.assert_allclose(w, wr, atol=1e-6)
    (tmp_path / "other.gltf").write_text(json.dumps(_gltf_json(model, ["a", "b", "c", "d"])))
    with pytest.raises(JaxfaceError, match="none of the character's 4 shapes"):
        retarget(d / "s.h5", tmp_path / "other.gltf", tmp_path / "n.h5")
    with pytest.raises(JaxfaceError, match="not a blendshape solve"):
        retarget(_plain(tmp_path), tmp_path / "char.gltf", tmp_path / "n.h5")


def _plain(tmp_path):
    from jaxface.io.h5 import write_arrays

    p = tmp_path / "plain.h5"
    m = demo_blendshapes().mesh
    write_arrays(p, vertices=np.repeat(m.vertices[None], 2, 0), rest_vertices=m.vertices,
                 faces=m.faces, units="cm", fps=60.0)
    return p


def test_cli_solve_retarget_export(tmp_path, capsys):
    """The commands end to end on the demo's files (its take is not made from the linear
    model: the solve is out of span, as on a real take)."""
    from jaxface.cli import main

    dd = tmp_path / "demo"
    assert main(["demo", "-o", str(tmp_path / "d.h5"), "--out-dir", str(dd), "--frames", "120",
                 "--no-progress"]) == 0
    out = str(tmp_path / "s.h5")
    assert main(["solve", str(dd / "take.trc"), "--blendshapes", "demo", "--rig",
                 str(dd / "rig.json"), "--mesh", str(dd / "mesh.obj"), "-o", out, "--curves",
                 str(tmp_path / "c.csv"), "--names", "arkit", "--range", "jawOpen=0:1.5",
                 "--livelink", str(tmp_path / "ll.csv"), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "4 shapes, residual surface" in text and "ARKit shape(s) the model lacks" in text
    assert "Live Link Face CSV, 120 frames x 52 shapes, head angles 0" in text
    ll = jaxface.load_curves(tmp_path / "ll.csv")
    ark = jaxface.load_curves(tmp_path / "c.csv")
    assert ll.format == "livelink" and ll.fps == ark.fps == 60.0
    np.testing.assert_array_equal(ll.head, 0.0)
    pos = {n.lower(): i for i, n in enumerate(ark.names)}
    np.testing.assert_allclose(ll.weights, ark.weights[:, [pos[n.lower()] for n in ll.names]],
                               atol=1e-6)
    assert main(["evaluate", out, "--truth", str(dd / "truth.h5")]) == 0
    capsys.readouterr()
    assert main(["export", out, "--format", "curves", "-o", str(tmp_path / "m.csv")]) == 0
    assert "4 curves (model names)" in capsys.readouterr().out
    assert main(["export", out, "--format", "gltf", "-o", str(tmp_path / "s.glb"),
                 "--shapes-only"]) == 0
    assert "4 morph targets (solve basis)" in capsys.readouterr().out
    assert main(["retarget", out, "--blendshapes", str(tmp_path / "s.glb"), "-o",
                 str(tmp_path / "r.h5")]) == 0
    assert "(4 matched by name)" in capsys.readouterr().out
    # errors name the flag
    assert main(["solve", str(dd / "take.trc"), "--blendshapes", "demo", "--rig",
                 str(dd / "rig.json"), "-o", str(tmp_path / "e.h5"), "--range", "jaw"]) == 2
    assert "--range: expected NAME=LO:HI" in capsys.readouterr().err
    assert main(["solve", str(dd / "take.trc"), "--blendshapes", str(tmp_path / "none.npz"),
                 "--rig", str(dd / "rig.json"), "-o", str(tmp_path / "e.h5")]) == 2
    assert "blendshapes" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "d.h5"), "--format", "curves", "-o",
                 str(tmp_path / "x.csv")]) == 2
    assert "not a blendshape solve" in capsys.readouterr().err


@needs_ict
def test_ict_solve_in_span_and_model_choice(tmp_path):
    """ICT-FaceKit: the npz fits the mesh it is given (face region or whole head); a take made
    from its shapes solves back to them."""
    from jaxface.solve.blendshapes import load_blendshapes, preset_curves

    full = load_blendshapes(ICT / "ict_face.npz", full_mesh=True)
    face = load_blendshapes(ICT / "ict_face.npz", n_vertices=9409)
    assert full.mesh.n_vertices == 11248 and face.mesh.n_vertices == 9409
    with pytest.raises(JaxfaceError, match="has 11248 vertices"):
        load_blendshapes(ICT / "ict_face.npz", n_vertices=100)
    rig = jaxface.load_rig(ROOT / "docs" / "examples" / "ict_landmarks68.json", face.mesh)
    W, segs = preset_curves(face, "each", 60.0)
    tk = synthesize(face, rig, W, fps=60.0, noise_mm=0.1, seed=0).take
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = Solver(face, rig).solve(tk)
    for s in segs:
        for n in s["shapes"]:
            assert abs(sol.weights[s["peak"], face.index(n)] - 1.0) < 0.1, n
    assert np.sqrt(np.mean((sol.weights - W) ** 2)) < 0.03


def _blender():
    return shutil.which("blender")


@pytest.mark.skipif(_blender() is None, reason="Blender not installed (.ci/run installs it)")
def test_blender_reads_the_solve_as_shape_keys(solved, tmp_path):
    """Blender 3.4's glTF importer: the model's shapes become shape keys with their names and
    the solved weights as their animation."""
    from jaxface.io.export import export

    d, sol, W = solved
    export(d / "s.h5", "gltf", tmp_path / "s.glb", shapes_only=True)
    frames = [0, 40, 75, 149]
    p = subprocess.run(
        ["blender", "-b", "--factory-startup", "--python-exit-code", "1", "--python",
         os.path.join(ROOT, "scripts", "blender_shapes.py"), "--", str(tmp_path / "s.glb"),
         ",".join(map(str, frames))],
        capture_output=True, text=True, timeout=300,
        env={"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")})
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    rows = [ln.split() for ln in p.stdout.splitlines() if ln.startswith("KEY ")]
    got = {(r[1], int(r[2])): float(r[3]) for r in rows}
    names = demo_blendshapes().names
    assert {k for k, _ in got} == set(names)
    for k, n in enumerate(names):
        for t in frames:
            assert abs(got[(n, t)] - sol.weights[t, k]) < 1e-4, (n, t)


@needs_render
def test_pictures_of_a_solve_show_the_markers_where_they_are(solved):
    """A solve stores the residual its interpolation spread as /animation/marker_motion; the
    pictures' measured markers add the model's part back, so they sit on the surface they
    drive (the surface residual meets them) and the peaks are picked on the markers' motion."""
    from jaxface.viz.takeview import ResultView

    d, sol, W = solved
    with jaxface.open_result(d / "s.h5") as r:
        v = ResultView(r)
        t = int(np.argmax(np.abs(W).sum(1)))
        gap = np.linalg.norm(v.measured(t) - v.driven(v.frame(t)), axis=1)
        assert np.nanmax(gap) < 1e-3 * np.ptp(v.rest, axis=0).max(), np.nanmax(gap)
        motion = np.abs(r.file["animation/marker_motion"][()]).max()
        assert np.abs(v.motion).max() > 5 * motion  # the model's part was added


def test_render_and_compare_a_solve(solved, tmp_path):
    """jaxface render reads a solve like any result: its panels show the frames' shapes, and a
    comparison with the model-alone solve shows where the residual changed the face."""
    import imageio.v2 as imageio

    from jaxface.viz.render import render_result

    d, sol, W = solved
    out = tmp_path / "s.png"
    render_result(d / "s.h5", out, "0,40,75", size=(320, 360), progress=False)
    img = imageio.imread(out)[..., :3].astype(float)
    assert img.shape == (360, 960, 3)
    panels = [img[int(0.08 * 360):int(0.82 * 360), i * 320:(i + 1) * 320] for i in range(3)]
    for a, b in ((0, 1), (1, 2), (0, 2)):
        assert np.abs(panels[a] - panels[b]).mean() > 1.0
    chroma = img / np.maximum(img.sum(-1, keepdims=True), 1.0)
    assert np.ptp(chroma[..., 0]) > 0.3  # the displacement colours span their map
    # the report of a solve plots its largest curves and how well each frame fits
    import base64
    import io
    import re

    from jaxface.viz.report import build_report

    held = build_report(d / "s.h5", tmp_path / "s.html", size=(200, 220), peaks=2)
    assert "Blendshape weights" in held["sections"]
    assert set(held["solve_shapes"]) <= set(sol.names) and held["solve_shapes"]
    page = (tmp_path / "s.html").read_text()
    i = page.index('alt="weight curves"')
    png = base64.b64decode(re.search(r'src="data:image/png;base64,([^"]+)"', page[i:])[1])
    plot = imageio.imread(io.BytesIO(png))[..., :3].astype(float)
    assert plot.std() > 10 and (np.abs(np.diff(plot, axis=1)).sum(-1) > 60).mean() > 0.01


def test_residual_of_each_method(model, rig, take):
    """Any reconstruction method carries the residual; onering's sparse per-frame ring gives
    the frames its folded operator gives."""
    W, tk = take
    short = tk.frames(0, 60)
    out = {}
    for name, kw in (("folded", {"apply": "folded"}), ("sparse", {"apply": "sparse"})):
        s = Solver(model.without(["smile"]), rig, residual="onering", gate_mm=None,
                   reading="smooth", iterations=2, **kw)
        out[name] = s.reconstruct(short)
    np.testing.assert_allclose(out["sparse"], out["folded"], atol=2e-4)
    P = Solver(model, rig, residual="regions").reconstruct(short)
    assert np.isfinite(P).all() and P.shape == (60, model.mesh.n_vertices, 3)


def test_cli_solve_runs_the_quick_checks(tmp_path, capsys):
    """solve, like reconstruct, checks the take first: a frozen channel is a one-line warning;
    a rig that does not fit the model's mesh is refused unless --allow-rig-misfit."""
    import json

    from jaxface.cli import main
    from jaxface.io.trc import write_trc

    scene = jaxface.synth.demo_scene(n_frames=60, noise_mm=0.1)
    m = scene.take.markers.copy()
    m[:, 4] = m[0, 4]  # a frozen channel
    write_trc(tmp_path / "t.trc", jaxface.Take(m, scene.take.names, 60.0, scene.take.units))
    (tmp_path / "rig.json").write_text(json.dumps(scene.rig.to_dict()))
    base = ["solve", str(tmp_path / "t.trc"), "--blendshapes", "demo", "--rig",
            str(tmp_path / "rig.json"), "-o", str(tmp_path / "s.h5"), "--no-progress"]
    assert main(base) == 0
    err = capsys.readouterr().err
    assert f"jaxface: warning: check: dead: 1 marker(s) never move (a frozen channel) " \
           f"[{scene.take.names[4]}]" in err
    rng = np.random.default_rng(0)
    wrong = jaxface.Rig(scene.rig.marker_names,
                        rng.permutation(scene.mesh.n_vertices)[:scene.rig.n_markers][:, None],
                        np.ones((scene.rig.n_markers, 1)), units=scene.rig.units)
    (tmp_path / "wrong.json").write_text(json.dumps(wrong.to_dict()))
    base[5] = str(tmp_path / "wrong.json")
    assert main(base) == 2
    assert "--rig: the rig does not fit the mesh" in capsys.readouterr().err
