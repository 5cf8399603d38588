import numpy as np
import pytest

import jaxface

from ..conftest import needs_ict


@pytest.fixture(scope="module")
def scene():
    return jaxface.synth.demo_scene(n_frames=30, noise_mm=0.0)


@pytest.fixture(scope="module")
def surf(scene):
    return jaxface.Reconstructor(scene.mesh, scene.rig, method="surface", cross_map=False)


def test_exact_at_control_points_and_constant_motion(scene, surf):
    idx = scene.rig.marker_vertices[:, 0]
    np.testing.assert_allclose(surf.W[idx], np.eye(len(idx)), atol=1e-9)
    np.testing.assert_allclose(surf.W.sum(axis=1), 1.0, atol=1e-8)  # constants reproduced


@pytest.mark.parametrize("tension_mm, bound", [(None, 0.05), (10.0, 0.08)])
def test_linear_motion_reproduced_away_from_borders(scene, surf, tension_mm, bound):
    """Pure biharmonic: linear functions are reproduced away from borders (5 % here on the
    curved demo face); the default thin plate in tension (a membrane term) nearly so."""
    rec = surf if tension_mm == 10.0 else jaxface.Reconstructor(
        scene.mesh, scene.rig, method="surface", cross_map=False, tension_mm=tension_mm)
    X = scene.mesh.vertices
    C = rec.control_points
    L = np.array([[0.02, 0.01, 0.0], [0.0, 0.03, 0.01], [0.01, 0.0, 0.02]])
    U = rec.W @ (C @ L.T)
    err = np.linalg.norm(U - X @ L.T, axis=1)
    # distance to the nearest border (outer, slit, eyes) over the surface
    from jaxface.face.regions import geodesic_from

    border = np.concatenate(scene.mesh.boundary_loops)
    d = geodesic_from(scene.mesh, border)
    inner = d > 2.5
    scale = np.linalg.norm(X @ L.T - (X @ L.T).mean(0), axis=1).max()
    assert err[inner].max() < bound * scale, err[inner].max() / scale


def test_separate_lips_do_not_move_each_other():
    # two separate strips (upper / lower lip), each with its own control points
    xs = np.linspace(0, 4, 9)
    def strip(y0):
        v = np.array([[x, y0 + dy, 0.1 * x * x] for dy in (0.0, 0.5, 1.0) for x in xs])
        return v
    V = np.concatenate([strip(0.0), strip(1.5)])
    n = len(xs)
    faces = []
    for off in (0, 3 * n):
        for r in range(2):
            for i in range(n - 1):
                a = off + r * n + i
                faces.append([a, a + 1, a + n + 1, a + n])
    mesh = jaxface.Mesh(V, faces)
    lower = [0, 4, 8, 22, 26]
    upper = [3 * n + 0, 3 * n + 4, 3 * n + 8, 3 * n + 22, 3 * n + 26]
    rig = jaxface.Rig(tuple(f"m{i}" for i in range(10)), lower + upper)
    rec = jaxface.Reconstructor(mesh, rig, method="surface", cross_map=False)
    assert np.abs(rec.W[3 * n :, :5]).max() == 0.0  # lower controls never move the upper lip
    assert np.abs(rec.W[: 3 * n, 5:]).max() == 0.0


def test_upper_lip_barely_follows_the_jaw_on_demo_face(scene, surf):
    frames = np.stack([scene.motion.pose(0.0), scene.motion.pose(14.0)])
    idx = scene.rig.marker_vertices[:, 0]
    take = jaxface.Take(frames[:, idx].astype(np.float32), scene.rig.marker_names, 60.0, "cm")
    X = scene.mesh.vertices
    up = (X[:, 1] > -4.5) & (X[:, 1] < -3.6) & (np.abs(X[:, 0]) < 2.0)
    rbf = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, method="rbf")
    e = {k: np.linalg.norm(r.reconstruct(take)[1, up] - frames[1, up], axis=1).mean()
         for k, r in [("rbf", rbf), ("surface", surf)]}
    assert e["surface"] < 0.5 * e["rbf"], e


def test_pinned_and_free_components_and_barycentric(scene):
    V = scene.mesh.vertices
    # add a separate floating quad with no control points: pinned with a warning
    extra = V[:4] + [0, 0, -5.0]
    mesh = jaxface.Mesh(np.concatenate([V, extra]),
                        np.concatenate([scene.mesh.faces, [[len(V), len(V) + 1, len(V) + 2,
                                                            len(V) + 3]]]))
    still = [10, 11, 12]
    rig = jaxface.Rig(scene.rig.marker_names, scene.rig.marker_vertices, units="cm",
                      pinned={"still": still})
    with pytest.warns(UserWarning, match="carry no marker; they are held with the head"):
        rec = jaxface.Reconstructor(mesh, rig, method="surface", cross_map=False)
    assert np.abs(rec.W[len(V):]).max() == 0 and np.abs(rec.W[still]).max() == 0
    # a barycentric marker is an exact linear constraint
    f = scene.mesh.faces[100]
    idx = np.array(scene.rig.marker_vertices)
    names = scene.rig.marker_names + ("Bary",)
    verts = np.zeros((len(names), 4), np.int64)
    w = np.zeros((len(names), 4))
    verts[:-1, 0] = idx[:, 0]
    w[:-1, 0] = 1
    verts[-1] = f
    w[-1] = [0.1, 0.2, 0.3, 0.4]
    rig2 = jaxface.Rig(names, verts, w, units="cm")
    rec2 = jaxface.Reconstructor(scene.mesh, rig2, method="surface", cross_map=False)
    np.testing.assert_allclose(w[-1] @ rec2.W[f], np.eye(len(names))[-1], atol=1e-9)


def test_surface_singular_setups(scene):
    dup = jaxface.Rig(("a", "b", "c", "d"), [0, 50, 300, 50])
    with pytest.raises(jaxface.SingularSystemError, match="'b' and 'd' coincide"):
        jaxface.Reconstructor(scene.mesh, dup, method="surface", degree=0, kernel="linear")
    V = scene.mesh.vertices
    mesh = jaxface.Mesh(np.concatenate([V, V[:4] + [0, 0, -5.0]]),
                        np.concatenate([scene.mesh.faces, [[len(V), len(V) + 1, len(V) + 2,
                                                            len(V) + 3]]]))
    rig = jaxface.Rig(scene.rig.marker_names + ("Lonely",),
                      np.concatenate([scene.rig.marker_vertices[:, 0], [len(V)]]), units="cm")
    with pytest.raises(jaxface.SingularSystemError, match="holds only 1 control point"):
        jaxface.Reconstructor(mesh, rig, method="surface", cross_map=False)


@needs_ict
def test_ict_surface_beats_rbf_on_jaw_open(ict_face):
    from jaxface.evaluate.metrics import covered_mask, vertex_errors

    mesh, idx, names, deltas = ict_face
    rig = jaxface.Rig(tuple(f"LM{i:02d}" for i in range(68)), idx, units="cm")
    jaw = mesh.vertices + deltas[names.index("jawOpen")]
    frames = np.stack([mesh.vertices, jaw])
    take = jaxface.Take(frames[:, idx].astype(np.float32), rig.marker_names, 60.0, "cm")
    cov = covered_mask(mesh.vertices, mesh.vertices[idx], 15.0, "cm")
    e = {}
    for m in ("rbf", "surface"):
        P = jaxface.Reconstructor(mesh, rig, method=m, cross_map=False).reconstruct(take)
        e[m] = vertex_errors(P[1:], frames[1:])[0, cov].mean()
    assert e["surface"] < 0.5 * e["rbf"], e


@pytest.mark.parametrize("variant", ["bdist", "blend"])
def test_surface_variants_interpolate(scene, variant):
    rec = jaxface.Reconstructor(scene.mesh, scene.rig, method="surface", variant=variant,
                                eigenpairs=60, cross_map=False, far_field_mm=None)
    idx = scene.rig.marker_vertices[:, 0]
    np.testing.assert_allclose(rec.W[idx], np.eye(len(idx)), atol=1e-8)
    np.testing.assert_allclose(rec.W.sum(axis=1), 1.0, atol=1e-8)
    with pytest.raises(ValueError, match="variant must be biharmonic, bdist or blend"):
        jaxface.Reconstructor(scene.mesh, scene.rig, method="surface", variant="x")


@needs_ict
def test_ict_default_surface_beats_rbf_on_every_expression(ict_face):
    """The default (thin plate in tension, 10 mm) beats Euclidean RBF on the mean and the p95
    of every preset expression over the covered face, 68 landmarks (docs/methods.md)."""
    from jaxface.evaluate.metrics import covered_mask
    from jaxface.solve.blendshapes import PRESET_GROUPS

    mesh, idx, names, deltas = ict_face
    rig = jaxface.Rig(tuple(f"LM{i:02d}" for i in range(68)), idx, units="cm")
    cov = covered_mask(mesh.vertices, mesh.vertices[idx], 15.0, "cm")
    W = {m: jaxface.Reconstructor(mesh, rig, method=m, cross_map=False).W
         for m in ("rbf", "surface")}
    for group, shapes in PRESET_GROUPS.items():
        d = sum(deltas[names.index(n)].astype(np.float64) for n in shapes)
        stats = {}
        for m, Wm in W.items():
            e = np.linalg.norm(Wm @ d[idx] - d, axis=1)[cov] * 10
            stats[m] = (e.mean(), np.percentile(e, 95))
        assert stats["surface"][0] < stats["rbf"][0] and stats["surface"][1] < stats["rbf"][1], (
            group, stats)


def test_surface_tension_errors(scene):
    with pytest.raises(ValueError, match=r"tension_mm must be a positive length in mm or None "
                       r"\(pure biharmonic\), got -1"):
        jaxface.Reconstructor(scene.mesh, scene.rig, method="surface", tension_mm=-1)
    with pytest.raises(ValueError, match=r"alpha must be in \[0, 1\], got 2"):
        jaxface.Reconstructor(scene.mesh, scene.rig, method="surface", alpha=2)


def test_constrained_minimiser_matches_closed_form_and_diagnoses_singular():
    import scipy.sparse as sp

    from jaxface.deform.methods.surface import constrained_minimiser

    rng = np.random.default_rng(0)
    n, k = 12, 3
    # min u^T u subject to A u = [d, 0]: u = A^T (A A^T)^-1 [d, 0]
    A = sp.csr_matrix(rng.normal(size=(k + 2, n)))
    W = constrained_minimiser(sp.identity(n, format="csr"), A, k)
    Ad = A.toarray()
    expect = Ad.T @ np.linalg.solve(Ad @ Ad.T, np.eye(k + 2)[:, :k])
    np.testing.assert_allclose(W, expect, atol=1e-10)
    np.testing.assert_allclose(Ad @ W, np.eye(k + 2)[:, :k], atol=1e-10)
    # an energy that leaves unknowns free and unconstrained: a singular KKT system
    Q = sp.diags(np.r_[np.ones(n - 2), 0.0, 0.0]).tocsr()
    B = sp.csr_matrix((np.ones(2), ([0, 1], [0, 1])), shape=(2, n))
    with pytest.raises(jaxface.SingularSystemError, match="KKT system is singular"):
        constrained_minimiser(Q, B, 2)
