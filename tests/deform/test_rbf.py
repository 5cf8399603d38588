"""Property tests of the float64 RBF systems (jaxface.deform.rbf), held against SciPy's
``RBFInterpolator`` wherever both compute the same thing (smoothing converted with
``RBFSystem.scipy_smoothing``), and of the float32 apply against the float64 operator."""

import warnings

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator
from scipy.spatial.transform import Rotation

import jaxface
from jaxface.deform.rbf import build_rbf, spread
from jaxface.errors import JaxfaceError, SingularSystemError

EPS = {"gaussian": 0.7, "multiquadric": 0.8, "inverse_multiquadric": 0.9,
       "inverse_quadratic": 1.1}
SHARED = ["linear", "thin_plate_spline", "cubic", *EPS]
DEGREES = {"linear": (0, 1), "thin_plate_spline": (1,), "cubic": (1,), "gaussian": (-1, 0, 1),
           "multiquadric": (0, 1), "inverse_multiquadric": (-1, 0, 1),
           "inverse_quadratic": (-1, 0, 1)}
CASES = [(k, d) for k in SHARED for d in DEGREES[k]]


def _points(seed, n=24, m=40):
    rng = np.random.default_rng(seed)
    c = rng.normal(size=(n, 3)) * [3.0, 2.0, 1.5] + [10.0, -4.0, 2.0]
    y = rng.normal(size=(m, 3)) * [3.0, 2.0, 1.5] + [10.0, -4.0, 2.0]
    return c, y, rng.normal(size=(n, 2))


def _fit(c, y, v, kernel, degree, smoothing=0.0, epsilon=None):
    s = build_rbf(c, kernel, epsilon=epsilon or EPS.get(kernel), smoothing=smoothing,
                  degree=degree)
    return s.evaluate(y, s.solve(v)), s


@pytest.mark.parametrize("kernel, degree", CASES)
@pytest.mark.parametrize("smoothing", [0.0, 0.1, "per-point"])
def test_agrees_with_scipy(kernel, degree, smoothing):
    c, y, v = _points(1)
    sm = np.linspace(0.0, 0.3, len(c)) if smoothing == "per-point" else smoothing
    got, s = _fit(c, y, v, kernel, degree, sm)
    ref = RBFInterpolator(c, v, kernel=kernel, degree=degree, epsilon=EPS.get(kernel, 1.0),
                          smoothing=s.scipy_smoothing)(y)
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-9 * np.abs(ref).max())


@pytest.mark.parametrize("kernel, degree", [(k, d) for k, d in CASES if d >= 0])
def test_polynomials_of_the_degree_are_reproduced(kernel, degree):
    c, y, _ = _points(2)
    rng = np.random.default_rng(3)
    coef = rng.normal(size=(4, 2))
    basis = lambda x: np.c_[np.ones(len(x)), x][:, : {-1: 0, 0: 1, 1: 4}[degree]]  # noqa: E731
    for sm in (0.0, 0.5):
        got, _ = _fit(c, y, basis(c) @ coef[: basis(c).shape[1]], kernel, degree, sm)
        np.testing.assert_allclose(got, basis(y) @ coef[: basis(c).shape[1]], atol=1e-9)


@pytest.mark.parametrize("kernel, degree", CASES)
def test_exact_at_the_centres_without_smoothing(kernel, degree):
    c, _, v = _points(4)
    got, _ = _fit(c, c, v, kernel, degree)
    np.testing.assert_allclose(got, v, atol=1e-9)


@pytest.mark.parametrize("kernel, degree", CASES)
@pytest.mark.parametrize("smoothing", [0.0, 0.1])
def test_invariant_to_rotation_translation_scaling_and_order(kernel, degree, smoothing):
    c, y, v = _points(5)
    ref, s = _fit(c, y, v, kernel, degree, smoothing)
    R = Rotation.from_euler("xyz", [45, 30, -60], degrees=True).as_matrix()
    t = np.array([100.0, -50.0, 7.0])
    got, s2 = _fit(c @ R.T + t, y @ R.T + t, v, kernel, degree, smoothing)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-10)
    assert s2.scale == pytest.approx(s.scale, rel=1e-12)  # the spread is rotation invariant
    a = 7.5  # uniform scaling (a shape kernel's epsilon is 1 / length: it scales by 1/a)
    got, _ = _fit(c * a, y * a, v, kernel, degree, smoothing,
                  epsilon=EPS[kernel] / a if kernel in EPS else None)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-10)
    p = np.random.default_rng(6).permutation(len(c))
    got, _ = _fit(c[p], y, v[p], kernel, degree, smoothing)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("kernel, degree", [("linear", 1), ("thin_plate_spline", 1),
                                            ("cubic", 1), ("multiquadric", 0)])
def test_large_smoothing_tends_to_the_least_squares_polynomial(kernel, degree):
    c, y, v = _points(7)
    basis = lambda x: np.c_[np.ones(len(x)), x][:, : 1 + 3 * degree]  # noqa: E731
    lsq = basis(y) @ np.linalg.lstsq(basis(c), v, rcond=None)[0]
    errs = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ill-conditioning warning either
        for sm in (1e2, 1e4, 1e8, 1e9, 1e12):
            got, _ = _fit(c, y, v, kernel, degree, sm)
            errs.append(np.abs(got - lsq).max())
    assert errs[-1] < 1e-8 and errs[2] < 1e-5
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False)), errs


def test_solve_checks_its_data():
    c, y, v = _points(8, n=10)
    s = build_rbf(c, "linear")
    with pytest.raises(JaxfaceError, match=r"values: expected data at the 10 centres, shape "
                                           r"\(10, ...\), got shape \(1,\)"):
        s.solve(np.ones(1))
    with pytest.raises(JaxfaceError, match=r"got shape \(9, 2\)"):
        s.solve(np.ones((9, 2)))
    with pytest.raises(JaxfaceError, match=r"got shape \(\)"):
        s.solve(3.0)
    with pytest.raises(JaxfaceError, match="values: expected numbers"):
        s.solve(np.array(["a"] * 10))
    # trailing shapes: (M, 2, 2) is four columns
    d = np.random.default_rng(9).normal(size=(10, 2, 2))
    got = s.evaluate(y, s.solve(d))
    assert got.shape == (len(y), 2, 2)
    np.testing.assert_allclose(got[:, 1, 0], s.evaluate(y, s.solve(d[:, 1, 0])), atol=1e-12)
    # complex data: both parts
    z = d[:, 0, 0] + 1j * d[:, 1, 1]
    gz = s.evaluate(y, s.solve(z))
    np.testing.assert_allclose(gz.real, s.evaluate(y, s.solve(d[:, 0, 0])), atol=1e-12)
    np.testing.assert_allclose(gz.imag, s.evaluate(y, s.solve(d[:, 1, 1])), atol=1e-12)
    with pytest.raises(JaxfaceError, match="centers: expected real coordinates, got complex"):
        build_rbf(c + 0j, "linear")
    with pytest.raises(JaxfaceError, match=r"coeffs: expected shape \(14, ...\)"):
        s.evaluate(y, np.ones((3, 1)))


def test_smoothing_argument():
    c, _, _ = _points(10, n=10)
    with pytest.raises(JaxfaceError, match=r"smoothing must be a number or one per control "
                                           r"point, shape \(10,\), got shape \(3,\)"):
        build_rbf(c, "linear", smoothing=np.ones(3))
    with pytest.raises(JaxfaceError, match=r"shape \(10,\), got shape \(1,\)"):
        build_rbf(c, "linear", smoothing=np.ones(1))  # not broadcast silently
    with pytest.raises(JaxfaceError, match="smoothing must be real numbers"):
        build_rbf(c, "linear", smoothing=0.1j)
    with pytest.raises(JaxfaceError, match="smoothing must be finite and >= 0"):
        build_rbf(c, "linear", smoothing=-0.1)


def test_one_point_zero_points_and_duplicates():
    x = np.array([[1.0, 2.0, 3.0]])
    y = np.random.default_rng(11).normal(size=(5, 3))
    for kernel, degree in (("linear", 0), ("gaussian", 0), ("gaussian", -1)):
        got, _ = _fit(x, y, np.array([[2.5]]), kernel, degree)
        ref = RBFInterpolator(x, np.array([[2.5]]), kernel=kernel, degree=degree,
                              epsilon=EPS.get(kernel, 1.0))(y)
        np.testing.assert_allclose(got, ref, atol=1e-12)
        if degree == 0:
            np.testing.assert_allclose(got, 2.5)
    with pytest.raises(SingularSystemError, match="expected at least one control point, got 0"):
        build_rbf(np.zeros((0, 3)), "linear", degree=0)
    with pytest.raises(SingularSystemError, match=r"1 control point\(s\) cannot determine a "
                                                  "degree-1 polynomial term"):
        build_rbf(x, "linear", degree=1)
    c, yy, v = _points(12, n=12)
    c[7] = c[2]
    with pytest.raises(SingularSystemError, match="'#2' and '#7' coincide"):
        build_rbf(c, "linear")
    sm = np.zeros(12)
    sm[7] = 0.2  # only one of the pair smoothed: solvable
    got, s = _fit(c, yy, v, "linear", 1, sm)
    # against a dense solve of SciPy's documented system (raw distances + its smoothing);
    # RBFInterpolator itself strays from it by O(1) with coincident centres
    K = -np.linalg.norm(c[:, None] - c[None], axis=-1) + np.diag(s.scipy_smoothing)
    P = np.c_[np.ones(12), c]
    x = np.linalg.solve(np.block([[K, P], [P.T, np.zeros((4, 4))]]), np.r_[v, np.zeros((4, 2))])
    ref = -np.linalg.norm(yy[:, None] - c[None], axis=-1) @ x[:12] + np.c_[np.ones(len(yy)),
                                                                            yy] @ x[12:]
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12)
    assert np.abs(s.evaluate(c[[2]], s.solve(v))[0] - v[2]).max() < 1e-12  # unsmoothed: exact


def test_spread_is_the_radius_about_the_centroid():
    c = np.array([[0.0, 0, 0], [2, 0, 0], [1, 3, 0], [1, 0, 5]])
    assert spread(c) == pytest.approx(np.linalg.norm(c - c.mean(0), axis=1).max())


# ------------------------------------------------------------ through the Reconstructor


def _mesh_space(demo, T=12):
    truth = demo.truth(0, T)
    rig = demo.rig
    cp = np.einsum("mk,tmkd->tmd", rig.marker_weights, truth[:, rig.marker_vertices])
    return jaxface.Take(cp.astype(np.float32), rig.marker_names, 60.0, "cm")


def test_gap_fill_equals_a_fresh_fit_with_the_rigs_normalisation(demo):
    """At any smoothing, a frame with gaps is the fit through its present markers with the same
    smoothing and the rig's normalisation (build_rbf(..., shift=, scale=))."""
    take = _mesh_space(demo)
    m = take.markers.copy()
    drop = [3, 17, 42]
    m[4:8, drop] = np.nan
    gap = jaxface.Take(m, take.names, 60.0, "cm")
    for sm in (0.0, 0.1):
        rec = jaxface.Reconstructor(demo.mesh, demo.rig, cross_map=False, smoothing=sm,
                                    far_field_mm=None, method="rbf")  # the interpolant itself
        P = rec.reconstruct(gap)
        base = rec.reconstruct(take.frames(0, 1))[0]  # frame 0 is the neutral frame: D = 0
        rbf = rec.op.rbf
        keep = np.setdiff1d(np.arange(demo.rig.n_markers), drop)
        fresh = build_rbf(rec.op.control_points[keep], "linear", smoothing=sm,
                          shift=rbf.shift, scale=rbf.scale).operator(demo.mesh.vertices)
        D = (take.markers[4:8] - take.markers[0])[:, keep].astype(np.float64)
        want = base + np.einsum("vm,tmd->tvd", fresh, D)
        np.testing.assert_allclose(P[4:8], want, atol=2e-4)


def test_reconstruction_with_smoothing_is_rotation_invariant(demo):
    R = Rotation.from_euler("xyz", [45, -20, 30], degrees=True).as_matrix().astype(np.float32)
    take = _mesh_space(demo)
    rot_mesh = jaxface.Mesh(demo.mesh.vertices @ R.T, demo.mesh.faces)
    rot_take = jaxface.Take(take.markers @ R.T, take.names, 60.0, "cm")
    for kernel in ("linear", "thin_plate_spline", "cubic"):
        a = jaxface.Reconstructor(demo.mesh, demo.rig, kernel=kernel, smoothing=0.1, method="rbf")
        b = jaxface.Reconstructor(rot_mesh, demo.rig, kernel=kernel, smoothing=0.1, method="rbf")
        Pa, Pb = a.reconstruct(take), b.reconstruct(rot_take)
        # float32 apply: agreement to 2e-5 of a 16 cm face
        np.testing.assert_allclose(Pa @ R.T, Pb, atol=5e-4)


@pytest.mark.parametrize("native", [False, None])
def test_float32_apply_equals_the_float64_operator_any_length_or_chunk(demo, native):
    take = _mesh_space(demo, T=77)
    ref_rec = jaxface.Reconstructor(demo.mesh, demo.rig, cross_map=False, smoothing=0.05,
                                    method="rbf")
    W = ref_rec.op.W  # float64 (V, M)
    base = ref_rec.reconstruct(take.frames(0, 1))[0].astype(np.float64)
    D = (take.markers - take.markers[0]).astype(np.float64)
    want = base + np.einsum("vm,tmd->tvd", W, D)
    for chunk in (16, 64, 1024):
        rec = jaxface.Reconstructor(demo.mesh, demo.rig, cross_map=False, smoothing=0.05,
                                    native=native,
                                    chunk_bytes=chunk * demo.mesh.n_vertices * 12, method="rbf")
        for T in (77, 5, 33):
            got = rec.reconstruct(take.frames(0, T))
            np.testing.assert_allclose(got, want[:T], atol=1e-4)


def test_degree_0_fills_a_frame_with_one_marker_present(demo):
    from jaxface.deform.prepare import sparse_frames

    rec = jaxface.Reconstructor(demo.mesh, demo.rig, degree=0, method="rbf")
    present = np.ones((4, demo.rig.n_markers), bool)
    present[2] = False
    present[2, 5] = True  # one marker: a constant fit, solvable with degree 0
    present[3] = False  # none: rebuilt from the neighbours
    assert sparse_frames(rec.op, present) == [3]
    rec1 = jaxface.Reconstructor(demo.mesh, demo.rig, degree=1, method="rbf")
    assert sparse_frames(rec1.op, present) == [2, 3]


@pytest.mark.parametrize("kw,cond_limit", [
    (dict(degree=1), None), (dict(degree=0), None),
    (dict(kernel="gaussian", epsilon=2.0, degree=0), None),
    (dict(kernel="thin_plate", degree=1, smoothing=0.01), None),
    (dict(degree=1), 1200.0), (dict(kernel="gaussian", epsilon=2.0, degree=0), 22.0)])
def test_sparse_frames_judges_each_pattern_as_build_rbf_does(demo, kw, cond_limit,
                                                             monkeypatch):
    """The batched check of every pattern of present markers flags the frames a per-pattern
    build_rbf (plus the spread test) rejects: too few, a plane, a line, and (with a limit on
    the condition number that about half of them pass) numerically singular systems."""
    import jaxface.deform.rbf as rbf_mod
    from jaxface.deform.prepare import sparse_frames, well_spread
    from jaxface.deform.rbf import n_poly

    rec = jaxface.Reconstructor(demo.mesh, demo.rig, method="rbf", **kw)
    if cond_limit is not None:
        monkeypatch.setattr(rbf_mod, "SINGULAR_COND", cond_limit)
        monkeypatch.setattr(rbf_mod, "WARN_COND", np.inf)
    op, M = rec.op, demo.rig.n_markers
    rng = np.random.default_rng(0)
    present = rng.random((400, M)) > rng.choice([0.02, 0.3, 0.9, 0.97], size=(400, 1))
    C = op.control_points
    flat = np.nonzero(np.abs(C[:, 2] - np.median(C[:, 2])) < 0.2 * C[:, 2].std())[0]
    present[0] = False
    present[0, flat] = True  # markers near one plane
    present[1] = False
    present[1, :3] = True  # three points: an affine term cannot be fitted
    present[2] = False
    present[2, rng.choice(M, 1)] = True

    def reference(mask):
        rbf = op.rbf
        if mask.sum() < max(n_poly(rbf.degree), 1):
            return False
        if rbf.degree >= 1 and not well_spread(C[mask]):
            return False
        try:
            build_rbf(C[mask], op.kernel, epsilon=rbf.epsilon, smoothing=rbf.smoothing[mask],
                      degree=rbf.degree, shift=rbf.shift, scale=rbf.scale)
        except SingularSystemError:
            return False
        return True

    want = [t for t in range(len(present)) if not present[t].all()
            and not reference(present[t])]
    got = sparse_frames(op, present)
    assert got == want
    assert (1 in got) == (kw["degree"] >= 1)  # the test covers both answers
    assert len(got) < len(present) - 50
    if cond_limit is not None:  # the condition number decided for many frames
        monkeypatch.setattr(rbf_mod, "SINGULAR_COND", np.inf)
        assert len(sparse_frames(op, present)) < len(got) - 50


def test_sparse_frames_flags_unsmoothed_duplicates(demo):
    from jaxface.deform.prepare import solvable_patterns

    rec = jaxface.Reconstructor(demo.mesh, demo.rig, method="rbf")
    rbf = rec.op.rbf
    C = rbf.centers.copy()
    C[1] = C[0]  # two markers on one vertex
    with pytest.raises(SingularSystemError, match="coincide"):
        build_rbf(C, rbf.kernel, degree=1, shift=rbf.shift, scale=rbf.scale)
    sys_ = type(rbf)(C, rbf.shift, rbf.scale, rbf.kernel, rbf.epsilon, rbf.degree,
                     rbf.smoothing, rbf.factor, rbf.sigma, rbf.cond)
    masks = np.ones((3, len(C)), bool)
    masks[1, 1] = False  # one of the pair gone: solvable
    masks[2, 5] = False
    assert solvable_patterns(sys_, masks).tolist() == [False, True, False]
