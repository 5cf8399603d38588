import os

import numpy as np
import pytest

import jaxface
from jaxface.deform.kernels import KERNELS
from jaxface.deform.rbf import build_rbf
from jaxface.deform.reconstructor import deform_chunk, marker_motion

EPS = {"gaussian": 0.15, "multiquadric": 0.3, "inverse_multiquadric": 0.3,
       "inverse_quadratic": 0.3, "wendland_c2": 1 / 12.0}


def _mesh_space_take(demo, frames):
    """Markers exactly at the control points of a moved mesh, in mesh units (cm)."""
    idx = demo.rig.marker_vertices[:, 0]
    return jaxface.Take(frames[:, idx].astype(np.float32), demo.rig.marker_names, 60.0, "cm")


@pytest.mark.parametrize("kernel", list(KERNELS))
def test_exact_at_control_points_every_kernel(demo, kernel):
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, kernel=kernel, epsilon=EPS.get(kernel),
                                cross_map=False, method="rbf")
    idx = demo.rig.marker_vertices[:, 0]
    # the float64 operator interpolates: rows at control vertices are unit vectors
    np.testing.assert_allclose(rec.W[idx], np.eye(len(idx)), atol=1e-6)
    truth = demo.truth(0, 40)
    P = rec.reconstruct(_mesh_space_take(demo, truth))
    np.testing.assert_allclose(P[:, idx], truth[:, idx], atol=2e-5)


@pytest.mark.parametrize("kernel", ["linear", "thin_plate_spline", "cubic", "multiquadric"])
def test_affine_motion_reproduced(demo, kernel):
    rng = np.random.default_rng(3)
    # the interpolant itself (far_field_mm=None): the held far field does not follow a motion
    # of the head that a take has not had removed (see the stabilised test below)
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, kernel=kernel, epsilon=EPS.get(kernel),
                                cross_map=False, far_field_mm=None, method="rbf")
    X = demo.mesh.vertices
    frames = [X]  # neutral frame: the rest pose
    for _ in range(5):
        L = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
        b = rng.normal(size=3)
        frames.append(X @ L.T + b)
    frames = np.stack(frames)
    P = rec.reconstruct(_mesh_space_take(demo, frames))
    np.testing.assert_allclose(P, frames, atol=5e-5)


def test_rigid_motion_of_markers_moves_mesh_rigidly(demo, demo_rec):
    from scipy.spatial.transform import Rotation

    rec = jaxface.Reconstructor(demo.mesh, demo.rig, cross_map=False, far_field_mm=None,
                                method="rbf")
    X = demo.mesh.vertices
    R = Rotation.from_euler("xyz", [10, -25, 5], degrees=True).as_matrix()
    frames = np.stack([X, X @ R.T + [1.0, -2.0, 0.5]])
    P = rec.reconstruct(_mesh_space_take(demo, frames))
    np.testing.assert_allclose(P, frames, atol=5e-5)


def test_cross_map_absorbs_capture_transform(demo, demo_rec):
    """Markers in a scaled/rotated/shifted capture space give the same mesh as in mesh space."""
    truth = demo.truth(0, 30)
    cross = demo_rec.reconstruct(jaxface.Take(
        jaxface.synth.to_capture(truth[:, demo.rig.marker_vertices[:, 0]].reshape(-1, 3))
        .reshape(30, -1, 3).astype(np.float32), demo.rig.marker_names, 60.0, "mm"))
    direct = jaxface.Reconstructor(demo.mesh, demo.rig, cross_map=False, method="rbf").reconstruct(
        _mesh_space_take(demo, truth))
    np.testing.assert_allclose(cross, direct, atol=1e-4)


def test_neutral_frame_reproduces_rest_mesh(demo, demo_rec):
    P = demo_rec.reconstruct(demo.take)
    np.testing.assert_array_equal(P[0], demo_rec._rest)
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, neutral_frame=50, method="rbf")
    P = rec.reconstruct(demo.take)
    np.testing.assert_array_equal(P[50], rec._rest)


def test_calibration_removes_smoothing_offset(demo):
    # noisy markers: the capture-to-mesh map is no longer exactly affine, so smoothing matters
    noisy = np.random.default_rng(0).normal(0, 0.5, demo.take.markers.shape)
    take = jaxface.Take(demo.take.markers + noisy, demo.take.names, 60.0, "mm")
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, cross_smoothing=0.05, method="rbf")
    P = rec.reconstruct(take)
    np.testing.assert_array_equal(P[0], rec._rest)
    raw = jaxface.Reconstructor(demo.mesh, demo.rig, cross_smoothing=0.05, calibrate=False,
                                method="rbf")
    Praw = raw.reconstruct(take)
    assert np.abs(Praw[0] - rec._rest).max() > 1e-4  # V_i != 0 with smoothing
    # P' = P - V_i with V_i = P_neutral - X  (Eq. 1)
    np.testing.assert_allclose(P, Praw - (Praw[0] - demo.mesh.vertices)[None], atol=2e-5)


def test_chunked_equals_unchunked(demo):
    big = jaxface.Reconstructor(demo.mesh, demo.rig, chunk_bytes=1 << 30, method="rbf")
    small = jaxface.Reconstructor(demo.mesh, demo.rig, chunk_bytes=7 * demo.mesh.n_vertices * 12,
                                  method="rbf")
    assert small.chunk_frames == 4
    # float32 GEMMs of other shapes round differently: agree to 0.5 micrometre (cm units)
    np.testing.assert_allclose(small.reconstruct(demo.take), big.reconstruct(demo.take),
                               atol=5e-5, rtol=0)


def _reference_f64(demo, rec, take):
    """Independent float64 numpy reconstruction from the public RBF pieces."""
    t = take.to_units("cm")
    A = t.markers.astype(np.float64)
    C = rec.control_points
    cm = build_rbf(A[0], "linear")
    coef = cm.solve(C)
    g = np.stack([cm.evaluate(a, coef) for a in A])
    W = build_rbf(C, "linear").operator(demo.mesh.vertices)
    # the far field from its public pieces: rows faded by a raised cosine of the distance to
    # the nearest control point from 30 to 60 mm (3 to 6 cm), smoothed over the mesh
    from jaxface.deform.farfield import falloff, smooth_fade

    d = np.sqrt(((demo.mesh.vertices[:, None] - C[None]) ** 2).sum(-1)).min(1)
    assert (d > 3.0).any()  # the demo face has vertices in the fall-off
    W = W * smooth_fade(demo.mesh, falloff(d, 3.0, 6.0), d, 6.0)[:, None]
    return demo.mesh.vertices[None] + np.einsum("vm,tmk->tvk", W, g - g[0:1])


def test_float32_agrees_with_float64(demo, demo_rec):
    P = demo_rec.reconstruct(demo.take)
    ref = _reference_f64(demo, demo_rec, demo.take)
    err = np.abs(P - ref).max()
    # stated tolerance: 1e-4 mesh units (1 micrometre in cm) on a 16 cm face
    assert err < 1e-4, err


def test_no_recompile_for_second_take_of_other_length(demo):
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, chunk_bytes=16 * demo.mesh.n_vertices * 12,
                                method="rbf")
    from jaxface.deform.reconstructor import deform_take

    def compiled():
        return (marker_motion._cache_size(), deform_chunk._cache_size(),
                deform_take._cache_size())

    rec.reconstruct(demo.take)  # 120 frames, chunks of 16
    n = compiled()
    rec.reconstruct(demo.take.frames(0, 77))
    rec.reconstruct(demo.take.frames(0, 101))
    assert compiled() == n
    # a second reconstructor on the same mesh and rig shares the compiled function too
    rec2 = jaxface.Reconstructor(demo.mesh, demo.rig, chunk_bytes=16 * demo.mesh.n_vertices * 12,
                                 method="rbf")
    rec2.reconstruct(demo.take.frames(0, 55))
    assert compiled() == n


def test_streamed_h5_equals_in_memory(tmp_path, demo, demo_rec):
    import h5py

    P = demo_rec.reconstruct(demo.take)
    out = tmp_path / "o.h5"
    demo_rec.reconstruct_to_h5(demo.take, out)
    with h5py.File(out, "r") as f:
        assert f.attrs["format"] == "jaxface" and f.attrs["version"] == 1
        assert f.attrs["units"] == "cm" and f.attrs["fps"] == 60.0
        np.testing.assert_array_equal(f["animation/vertices"][()], P)
        assert f["animation/vertices"].chunks[0] >= 1
        assert f["animation/vertices"].attrs["method"] == "rbf"
        assert f["mesh/faces"].dtype == np.int32
        assert [n.decode() for n in f["take/names"][()]] == list(demo.rig.marker_names)
    assert not list(tmp_path.glob(".*partial*"))
    t = jaxface.load_take(out)
    assert t.names == demo.rig.marker_names


def test_interrupted_write_leaves_no_file(tmp_path, demo, demo_rec, monkeypatch):
    out = tmp_path / "o.h5"

    def boom(*a, **k):
        yield 0, np.zeros((1, demo.mesh.n_vertices, 3), np.float32)
        raise KeyboardInterrupt

    monkeypatch.setattr(demo_rec, "_iter_blocks", boom)
    with pytest.raises(KeyboardInterrupt):
        demo_rec.reconstruct_to_h5(demo.take, out)
    assert not out.exists() and not list(tmp_path.iterdir())


def test_unit_conversion_of_take(demo, demo_rec):
    P_mm = demo_rec.reconstruct(demo.take)
    t_m = jaxface.Take(demo.take.markers / 1000.0, demo.take.names, 60.0, "m")
    # float32 inputs of ~1.5 m differ in their last bit between m and mm: 0.5 micrometre
    np.testing.assert_allclose(demo_rec.reconstruct(t_m), P_mm, atol=5e-5)
    # markers in mesh space given in mm map to the same mesh as in cm
    truth = demo.truth(0, 10)
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, cross_map=False, method="rbf")
    t_cm = _mesh_space_take(demo, truth)
    t_mm = jaxface.Take(t_cm.markers * 10, t_cm.names, 60.0, "mm")
    np.testing.assert_allclose(rec.reconstruct(t_mm), rec.reconstruct(t_cm), atol=2e-5)


def test_singular_rig_errors(demo):
    X = demo.mesh.vertices
    # coplanar: four markers on vertices with the same z
    flat = np.nonzero(np.abs(X[:, 2] - X[:, 2].max()) < 1e-9)[0]
    plane = np.argsort(np.abs(X[:, 2] - np.median(X[:, 2])))[:4]
    Xp = X.copy()
    Xp[plane, 2] = Xp[plane[0], 2]
    mesh = jaxface.Mesh(Xp, demo.mesh.faces)
    rig = jaxface.Rig(tuple("abcd"), plane)
    with pytest.raises(jaxface.SingularSystemError, match="lie on a plane.*rank of the polynomial"):
        jaxface.Reconstructor(mesh, rig, method="rbf")
    del flat
    rig = jaxface.Rig(("a", "b", "c", "d", "e"), [0, 10, 200, 900, 0])
    with pytest.raises(jaxface.SingularSystemError, match="'a' and 'e' coincide"):
        jaxface.Reconstructor(demo.mesh, rig, method="rbf")
    rig = jaxface.Rig(("a", "b", "c"), [0, 10, 200])
    with pytest.raises(jaxface.SingularSystemError, match="need at least 4 points not in a common"):
        jaxface.Reconstructor(demo.mesh, rig, method="rbf")


def test_kernel_parameter_errors(demo):
    with pytest.raises(ValueError, match="kernel 'gaussian' needs a shape parameter epsilon"):
        jaxface.Reconstructor(demo.mesh, demo.rig, kernel="gaussian", method="rbf")
    with pytest.raises(ValueError, match="unknown kernel 'spline'"):
        jaxface.Reconstructor(demo.mesh, demo.rig, kernel="spline", method="rbf")
    with pytest.raises(ValueError, match="needs a polynomial of degree >= 1"):
        jaxface.Reconstructor(demo.mesh, demo.rig, kernel="thin_plate_spline", degree=0,
                              method="rbf")
    with pytest.raises(ValueError, match="smoothing must be finite and >= 0"):
        jaxface.Reconstructor(demo.mesh, demo.rig, smoothing=-1, method="rbf")
    with pytest.raises(ValueError, match="unknown method 'magic'"):
        jaxface.Reconstructor(demo.mesh, demo.rig, method="magic")


def test_take_rig_mismatch(demo, demo_rec):
    t = demo.take.select(demo.take.names[:-2])
    with pytest.raises(ValueError, match="names 2 marker.*the take lacks: Jaw2_R, Temple_L"
                       if demo.take.names[-2:] == ("Jaw2_R", "Temple_L") else "take lacks"):
        demo_rec.reconstruct(t)
    extra = jaxface.Take(np.concatenate([demo.take.markers, demo.take.markers[:, :1]], 1),
                         demo.take.names + ("Stray",), 60.0, "mm")
    with pytest.warns(UserWarning, match="ignored: Stray"):
        P = demo_rec.reconstruct(extra)
    np.testing.assert_array_equal(P, demo_rec.reconstruct(demo.take))
    with pytest.raises(ValueError, match="neutral_frame: frame 500 requested but the take has"):
        jaxface.Reconstructor(demo.mesh, demo.rig, neutral_frame=500,
                              method="rbf").reconstruct(demo.take)


def test_missing_markers_equal_fresh_fit_on_present(demo):
    """A gap is reconstructed from the markers present (masked solve == fresh fit)."""
    truth = demo.truth(0, 20)
    take = _mesh_space_take(demo, truth)
    m = take.markers.copy()
    drop = [3, 17, 42]
    m[5:9, drop] = np.nan
    gap = jaxface.Take(m, take.names, 60.0, "cm")
    # the interpolant (far_field_mm=None): the held far field is set by the whole rig
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, cross_map=False, far_field_mm=None,
                                method="rbf")
    P = rec.reconstruct(gap)
    keep = [i for i in range(demo.rig.n_markers) if i not in drop]
    sub = jaxface.Reconstructor(demo.mesh, demo.rig.subset([demo.rig.marker_names[i]
                                                             for i in keep]), cross_map=False,
                                far_field_mm=None, method="rbf")
    Psub = sub.reconstruct(take.select([take.names[i] for i in keep]))
    np.testing.assert_allclose(P[5:9], Psub[5:9], atol=2e-4)
    np.testing.assert_allclose(P[:5], rec.reconstruct(take)[:5], atol=1e-6)
    assert np.isfinite(P).all()


def test_gap_errors(demo, demo_rec):
    m = demo.take.markers.copy()
    m[0, 4] = np.nan
    # a gap in the neutral frame: that marker's neutral position from the nearest frames
    with pytest.warns(UserWarning, match=rf"1 marker\(s\) missing in neutral frame 0 "
                      rf"\({demo.take.names[4]}\).*nearest frames"):
        P = demo_rec.reconstruct(jaxface.Take(m, demo.take.names, 60.0, "mm"))
    assert np.isfinite(P).all()
    assert np.abs(P - demo_rec.reconstruct(demo.take)).max() < 0.05  # cm
    m = demo.take.markers.copy()
    m[:, 4] = np.nan
    with pytest.raises(ValueError, match="missing in every frame"):
        demo_rec.reconstruct(jaxface.Take(m, demo.take.names, 60.0, "mm"))
    m = demo.take.markers.copy()
    m[7, 3:] = np.nan
    with pytest.warns(UserWarning, match=r"1 frame\(s\) have too few.*first: 7.*interpolated"):
        P = demo_rec.reconstruct(jaxface.Take(m, demo.take.names, 60.0, "mm"))
    full = demo_rec.reconstruct(demo.take)
    assert np.isfinite(P).all()
    # frame 7 is rebuilt from frames 6 and 8: close to the complete take
    assert np.abs(P[7] - full[7]).max() < 0.05
    m = demo.take.markers.copy()
    m[9] = np.nan
    with pytest.raises(ValueError, match=r"all markers are missing in 1 frame\(s\) \(first: 9\)"):
        demo_rec.reconstruct(jaxface.Take(m, demo.take.names, 60.0, "mm"))


def test_write_failure_propagates_and_leaves_no_file(tmp_path, demo, demo_rec, monkeypatch):
    from jaxface.io import h5

    def fail(self, start, block):
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(h5.ResultWriter, "write", fail)
    with pytest.raises(jaxface.JaxfaceError, match=r"could not write .*o\.h5 \(disk full"):
        demo_rec.reconstruct_to_h5(demo.take, tmp_path / "o.h5")
    assert not list(tmp_path.iterdir())


def test_reconstruct_device_equals_reconstruct_and_reuses_buffer(demo):
    """The whole-take call (one jit, donated buffer) gives the chunked path's numbers; a buffer
    reused for shorter takes needs no recompile."""
    import jax

    from jaxface.deform.reconstructor import deform_take

    rec = jaxface.Reconstructor(demo.mesh, demo.rig, chunk_bytes=16 * demo.mesh.n_vertices * 12,
                                method="rbf")
    full = rec.reconstruct(demo.take)
    P = rec.reconstruct_device(demo.take)  # fresh (T, V, 3) buffer
    assert isinstance(P, jax.Array) and P.shape == full.shape
    np.testing.assert_allclose(np.asarray(P), full, atol=2e-6)
    buf = rec.output_buffer(demo.take.n_frames)
    buf = rec.reconstruct_device(demo.take, buf)
    n = deform_take._cache_size()
    for T in (77, 101, 5):  # partial last chunk, several chunks, one short chunk
        short = demo.take.frames(0, T)
        buf = rec.reconstruct_device(short, buf)
        np.testing.assert_allclose(np.asarray(buf)[:T], rec.reconstruct(short), atol=2e-6)
    assert deform_take._cache_size() == n
    # a take with gaps (the masked fill runs inside the loop)
    m = demo.take.markers.copy()
    m[30:40, [3, 17]] = np.nan
    gap = jaxface.Take(m, demo.take.names, 60.0, "mm")
    buf = rec.reconstruct_device(gap, buf)
    np.testing.assert_allclose(np.asarray(buf), rec.reconstruct(gap), atol=2e-6)


def test_reconstruct_device_head_motion_and_post_operator(demo, demo_head):
    head = demo_head
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, method="rbf")
    np.testing.assert_allclose(np.asarray(rec.reconstruct_device(demo.take, head=head)),
                               rec.reconstruct(demo.take, head=head), atol=5e-6)
    ring = jaxface.Reconstructor(demo.mesh, demo.rig, method="onering")
    np.testing.assert_allclose(np.asarray(ring.reconstruct_device(demo.take)),
                               ring.reconstruct(demo.take), atol=5e-6)


def test_reconstruct_device_errors(demo, demo_rec):
    V = demo.mesh.n_vertices
    with pytest.raises(ValueError, match=rf"out: expected a float32 jax.Array of shape "
                       rf"\(>= 120, {V}, 3\).*got float32 \(50, {V}, 3\)"):
        demo_rec.reconstruct_device(demo.take, demo_rec.output_buffer(50))
    with pytest.raises(ValueError,
                       match=r"out: expected a float32 jax.Array.*got a ndarray \(numpy output"):
        demo_rec.reconstruct_device(demo.take, np.zeros((120, V, 3), np.float32))
    with pytest.raises(ValueError, match=r"n_frames: expected an int >= 1, got 0"):
        demo_rec.output_buffer(0)


def test_blocks_equal_chunks_and_reuse_buffers(tmp_path, demo):
    """reconstruct/reconstruct_to_h5 run the whole-take kernel in blocks over two reusable
    device buffers: same numbers as the per-chunk path, for several blocks with a partial last
    one, with no allocation and no compile for a second take."""
    from jaxface.deform.reconstructor import deform_take

    rec = jaxface.Reconstructor(demo.mesh, demo.rig, chunk_bytes=2 * demo.mesh.n_vertices * 12,
                                native=False,
                                method="rbf")  # the XLA block path (native: test_native.py)
    assert (rec.chunk_frames, rec.block_frames) == (2, 32)  # 120 frames: 4 blocks, last of 24
    ref = np.concatenate([b for _, b in rec.iter_chunks(demo.take)])
    P = rec.reconstruct(demo.take)
    np.testing.assert_allclose(P, ref, atol=2e-6)
    ptrs = sorted(b.unsafe_buffer_pointer() for b in rec._pool)
    n = deform_take._cache_size()
    P2 = rec.reconstruct(demo.take.frames(0, 77))
    np.testing.assert_allclose(P2, ref[:77], atol=2e-6)
    assert sorted(b.unsafe_buffer_pointer() for b in rec._pool) == ptrs  # memory reused
    assert deform_take._cache_size() == n
    rec.free_buffers()
    assert rec._pool == []
    np.testing.assert_allclose(rec.reconstruct(demo.take), P, atol=0)
    out = tmp_path / "b.h5"
    rec.reconstruct_to_h5(demo.take, out)
    with jaxface.open_result(out) as r:
        np.testing.assert_array_equal(r.vertices[:], P)
        motion = r.file["animation/marker_motion"][:]
    pt = rec.prepare(demo.take)
    np.testing.assert_allclose(motion[50:51], np.asarray(jaxface.deform.reconstructor.marker_motion(
        pt.cm, rec._fill, pt.markers[50:51], pt.present[50:51], kernel="linear", cross=True,
        masked=False)), atol=1e-6)


def test_partial_path_is_fresh_and_beside_target(tmp_path):
    """Temporary outputs are created fresh (truncating an existing empty file makes ext4 flush
    the whole file on close), beside the target, with its extension."""
    from jaxface.io import partial_path

    target = tmp_path / "take.h5"
    names = {partial_path(target) for _ in range(50)}
    assert len(names) == 50
    for n in names:
        assert not os.path.exists(n) and os.path.dirname(n) == str(tmp_path)
        assert os.path.basename(n).startswith(".take.partial-") and n.endswith(".h5")


def test_gap_fill_solves_only_frames_with_gaps_and_matches_the_full_solve(demo_rec):
    """The compacted fill (frames with gaps moved to the front, solved in groups) equals the
    batched solve over every frame, for gaps in more frames than a group, in a partial last
    group, and in none."""
    import jax

    from jaxface.deform.reconstructor import FILL_GROUP, _fill_gaps, _fill_missing

    rng = np.random.default_rng(3)
    M, S = demo_rec.n_markers, 256
    D = rng.standard_normal((S, M, 3)).astype(np.float32)
    for n_gap in (0, 1, FILL_GROUP + 5, S):
        present = np.ones((S, M), bool)
        rows = rng.choice(S, n_gap, replace=False)
        for t in rows:
            present[t, rng.choice(M, rng.integers(1, 6), replace=False)] = False
        D0 = np.where(present[:, :, None], D, 0.0).astype(np.float32)
        full = np.asarray(jax.jit(_fill_missing)(demo_rec._fill, D0, present))
        ours = np.asarray(jax.jit(_fill_gaps)(demo_rec._fill, D0, present))
        np.testing.assert_allclose(ours, full, atol=1e-6)
        complete = present.all(axis=1)
        np.testing.assert_array_equal(ours[complete], D0[complete])
        assert not np.allclose(ours[~complete], D0[~complete]) or n_gap == 0


def test_nearly_coplanar_frames_are_repaired_not_exploded(demo, demo_rec):
    """Frames whose present markers are nearly coplanar (not exactly: the solve succeeds) would
    let the affine term extrapolate wildly; they are detected by conditioning and repaired."""
    import itertools

    C = demo_rec.control_points
    pick = None
    for c in itertools.combinations(range(20), 4):
        X = C[list(c)]
        sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
        if 0.002 < sv[2] / sv[0] < 0.01:
            pick = list(c)
            break
    assert pick is not None
    m = demo.take.markers.copy()
    drop = np.ones(demo.rig.n_markers, bool)
    drop[pick] = False
    m[50:53, drop] = np.nan
    with pytest.warns(UserWarning, match=r"3 frame\(s\) have too few \(or coplanar\)"):
        P = demo_rec.reconstruct(jaxface.Take(m, demo.take.names, 60.0, demo.take.units))
    full = demo_rec.reconstruct(demo.take)
    assert np.abs(P[50:53] - full[50:53]).max() < 0.1  # cm: rebuilt from the neighbours
