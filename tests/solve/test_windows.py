"""Long takes solved in windows (jaxface.solve.windows): the windows tile the take, the
windowed weights equal the whole take's within the solver's tolerance, and a streamed
solve_to_h5 (windows solved while the first frames are written) writes what the in-memory
path computes, or fails cleanly."""

import h5py
import numpy as np
import pytest

import jaxface
from jaxface.errors import JaxfaceError
from jaxface.solve import windows as win
from jaxface.solve.blendshapes import synthesize
from jaxface.solve.solver import Solver

from .test_solve import _curves


@pytest.fixture(scope="module")
def long_take(model, rig):
    """450 frames (three 150-frame performances): windows of 128 frames with 64-frame cores."""
    W = np.concatenate([_curves(seed=s) for s in range(3)])
    return synthesize(model, rig, W, fps=60.0, noise_mm=0.1, seed=0).take


@pytest.mark.parametrize("T", [1, 128, 129, 150, 1000, 4097])
def test_windows_tile_the_take_with_their_context(T):
    W, O = 128, 32
    got = win.windows(T, W, O)
    assert got[0][0] == 0 and got[-1][1] == T
    for (c0, c1, x0, x1), nxt in zip(got, got[1:] + [None], strict=True):
        assert x0 <= c0 < c1 <= x1 and 0 <= x0 and x1 <= T
        if T > W:  # one compiled length for every window of a long take
            assert x1 - x0 == W
            assert c0 - x0 >= min(O, c0) and x1 - c1 >= min(O, T - c1)
        if nxt is not None:
            assert nxt[0] == c1
    assert win.windows(T, 0) == [(0, T, 0, T)]


def test_windowed_weights_equal_the_whole_take(model, rig, long_take):
    tk = long_take
    kw = dict(residual=None, tol=1e-6, iterations=5000)
    whole = Solver(model, rig, window_frames=0, **kw).solve(tk)
    wind = Solver(model, rig, window_frames=128, **kw).solve(tk)
    assert len(win.windows(tk.n_frames, 128)) == 8
    np.testing.assert_allclose(wind.weights, whole.weights, atol=1e-5)
    np.testing.assert_allclose(wind.marker_rms, whole.marker_rms, atol=1e-3)


def test_streamed_solve_to_h5_writes_what_reconstruct_computes(model, rig, long_take, tmp_path,
                                                               monkeypatch):
    from jaxface.deform import native

    if not native.available():
        pytest.skip(f"the native kernel is not available here: {native.status()}")
    m = long_take.markers.copy()
    m[5::7, 3] = np.nan  # gaps: the residual's fill runs in every window
    tk = jaxface.Take(m, long_take.names, long_take.fps, long_take.units)
    s = Solver(model, rig, window_frames=128)
    started = []
    real = win.WeightStream.__init__
    monkeypatch.setattr(win.WeightStream, "__init__",
                        lambda self, *a: (started.append(1), real(self, *a))[1])
    sol = s.solve_to_h5(tk, tmp_path / "s.h5")
    assert started == [1]  # the streamed path ran
    ref = s.solve(tk)
    np.testing.assert_array_equal(sol.weights, ref.weights)
    P = s.reconstruct(tk, sol)
    with jaxface.open_result(tmp_path / "s.h5") as r:
        np.testing.assert_allclose(r.vertices[:], P, atol=2e-6)
    with h5py.File(tmp_path / "s.h5") as f:
        np.testing.assert_array_equal(f["solve/weights"][:], sol.weights)
        np.testing.assert_array_equal(f["solve/confidence"][:], sol.confidence)
        np.testing.assert_array_equal(f["solve/dense_weights"][:],
                                      sol.weights * sol.confidence[:, None])
        assert '"primal_residual": ' + repr(sol.residual)[:6] in f["animation/vertices"].attrs[
            "params"]
        # the residual the interpolation spread, as the in-memory path computes it
        w, r = s._engine._residual(s.prepare(tk), s._motion(s.prepare(tk)),
                                   s._dense_weights(sol))
        np.testing.assert_allclose(f["animation/marker_motion"][:], r, atol=1e-6)


@pytest.mark.parametrize("window_frames", [0, 128])
def test_solve_to_h5_sends_whole_chunks_to_the_file(model, rig, long_take, tmp_path,
                                                    monkeypatch, window_frames):
    """The solve's file has the reconstruction's HDF5 chunks, which its blocks cover whole:
    no frame goes through HDF5's selection (it cost 0.05 s of a 0.5 s solve to HDF5)."""
    s = Solver(model, rig, window_frames=window_frames)
    if not s._engine.native(s.prepare(long_take)):
        pytest.skip("the native blocks need the native kernel")
    selected = []
    real = h5py.Dataset.__setitem__

    def spy(self, key, value):
        if self.name == "/animation/vertices":
            selected.append(key)
        real(self, key, value)

    monkeypatch.setattr(h5py.Dataset, "__setitem__", spy)
    s.solve_to_h5(long_take, tmp_path / "s.h5")
    assert s.rec.dev.block_frames % s.rec.chunk_frames == 0
    with h5py.File(tmp_path / "s.h5") as f:
        assert f["animation/vertices"].chunks[0] == s.rec.chunk_frames
    assert selected == []


def test_a_failing_window_fails_the_write_cleanly(model, rig, long_take, tmp_path,
                                                 monkeypatch):
    tk = long_take
    s = Solver(model, rig, window_frames=128)
    real = s._solve_window
    calls = []

    def third_fails(pt, D, x0, x1):
        calls.append(x0)
        if len(calls) == 3:
            raise JaxfaceError("solve: a window failed (simulated)")
        return real(pt, D, x0, x1)

    monkeypatch.setattr(s, "_solve_window", third_fails)
    if not s._engine.native(s.prepare(tk)):
        pytest.skip("the streamed path needs the native kernel")
    with pytest.raises(JaxfaceError, match="a window failed"):
        s.solve_to_h5(tk, tmp_path / "s.h5")
    assert list(tmp_path.iterdir()) == []
    assert len(calls) == 3  # nothing solved after the failure


def test_window_frames_is_checked(model, rig):
    with pytest.raises(JaxfaceError, match=r"window_frames: expected 0 \(the whole take\) or "
                                           r"an int >= 128, got 100"):
        Solver(model, rig, window_frames=100)
    with pytest.raises(JaxfaceError, match="window_frames"):
        Solver(model, rig, window_frames=512.0)


def test_windows_shorten_where_frames_need_their_own_inverse():
    """A window of frames missing many markers (6n >= K: a K x K inverse each) is halved until
    those inverses fit DENSE_BYTES; frames missing few markers (a low-rank correction) keep
    the full window."""
    T, M, K = 20000, 68, 57
    present = np.ones((T, M), bool)
    assert win.window_for(present, K) == win.WINDOW
    present[:, :1] = False  # one marker missing everywhere: low-rank corrections
    assert win.window_for(present, K) == win.WINDOW
    present[:, :12] = False  # 12 missing: 6 * 12 >= 57, an inverse per frame
    w = win.window_for(present, K)
    assert w == 2048 and w * K * K * 4 <= win.DENSE_BYTES < 2 * w * K * K * 4
    many = present.copy()
    many[:, :60] = False  # 300 shapes: 6 * 60 >= 300
    assert win.window_for(many, 300) == win.MIN_WINDOW  # never shorter than that
    assert win.window_for(present, K, 0) == 0
    present[: T // 2] = True  # half the take whole: 4,096 frames fit again
    assert win.window_for(present, K) == win.WINDOW
