"""The far field: held vertices, the fall-off, rigid parts, and a stabilised head."""

import json

import numpy as np
import pytest

import jaxface
from jaxface.deform.farfield import falloff, plan

from ..conftest import needs_ict

METHODS = [dict(method="rbf"), dict(method="regions"), dict(method="onering"),
           dict(method="onering", reading="smooth", iterations=2, apply="sparse"),
           dict(method="surface")]


@pytest.fixture(scope="module")
def scene():
    return jaxface.synth.demo_scene(n_frames=30, noise_mm=0.0)


def _dist_mm(scene, rec):
    C = rec.control_points
    X = scene.mesh.vertices
    return np.sqrt(((X[:, None] - C[None]) ** 2).sum(-1)).min(1) * 10.0  # cm -> mm


def test_falloff_is_a_smooth_raised_cosine():
    d = np.array([0.0, 10.0, 15.0, 20.0, 25.0, 30.0, 31.0])
    f = falloff(d, 10.0, 30.0)
    np.testing.assert_allclose(f, [1, 1, 1 - 0.5 * (1 - np.cos(np.pi / 4)), 0.5,
                                   0.5 * (1 + np.cos(3 * np.pi / 4)), 0, 0], atol=1e-12)
    # C1: the slope vanishes at both ends
    h = 1e-6
    for x in (10.0, 30.0):
        assert abs(falloff(x + h, 10.0, 30.0) - falloff(x - h, 10.0, 30.0)) < 1e-9
    with pytest.raises(ValueError, match="expected 0 <= Rs < Rf"):
        falloff(d, 30.0, 10.0)


@pytest.mark.parametrize("kw", METHODS, ids=lambda k: "-".join(map(str, k.values())))
def test_far_vertices_hold_still_and_markers_stay_exact(scene, kw):
    """Beyond far_field_mm every method leaves the mesh at rest; markers are still met."""
    rec = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, far_field_mm=12.0,
                                **kw)
    d = _dist_mm(scene, rec)
    held = d > 12.0
    assert 50 < held.sum() < scene.mesh.n_vertices - 50
    truth = scene.truth(0, 30)
    take = jaxface.Take(truth[:, scene.rig.marker_vertices[:, 0]].astype(np.float32),
                        scene.rig.marker_names, 60.0, "cm")
    P = rec.reconstruct(take)
    np.testing.assert_allclose(P[:, held], np.broadcast_to(
        scene.mesh.vertices[held], P[:, held].shape), atol=1e-6)
    if kw.get("reading") != "smooth":  # the smoothing reading is a low-pass, not exact
        np.testing.assert_allclose(P[:, scene.rig.marker_vertices[:, 0]],
                                   truth[:, scene.rig.marker_vertices[:, 0]], atol=2e-4)
    # and it did move the face
    assert np.abs(P[:, ~held] - scene.mesh.vertices[~held]).max() > 0.1
    assert rec.op.info["far_field_mm"] == 12.0 and rec.op.info["fixed"] == held.sum()


def test_interpolating_methods_fade_their_rows(scene):
    """rbf: W = f * W_rbf row by row, f the raised-cosine fall-off from far/2 to far smoothed
    by one-ring averages: 1 within far/4, 0 beyond far, in between smooth."""
    from jaxface.deform.farfield import smooth_fade

    a = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, far_field_mm=12.0,
                              method="rbf")
    b = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, far_field_mm=None,
                              method="rbf")
    d = _dist_mm(scene, a)
    f = smooth_fade(scene.mesh, falloff(d / 10, 0.6, 1.2), d / 10, 1.2)  # mesh units: cm
    assert ((f > 0) & (f < 1)).sum() > 50
    assert np.all(f[d <= 3.0] == 1.0) and np.all(f[d > 12.0] == 0.0)
    np.testing.assert_allclose(a.W, f[:, None] * b.W, atol=1e-12)
    # averaging passes make it smoother than the raw fall-off (the largest step between
    # neighbours is smaller) and keep its ends
    A = scene.mesh.adjacency.tocoo()
    raw = falloff(d / 10, 0.6, 1.2)
    g = smooth_fade(scene.mesh, raw, d / 10, 1.2, k=5)
    assert np.abs(g[A.row] - g[A.col]).max() < np.abs(raw[A.row] - raw[A.col]).max()
    assert np.all(g[d <= 3.0] == 1.0) and np.all(g[d > 12.0] == 0.0)
    assert "far_field_mm" in a.params and a.params["far_field_mm"] == 12.0


def test_surface_bends_smoothly_into_the_held_field(scene):
    """Surface: the held vertices are constraints of the energy, not a cut. The largest step
    between neighbouring vertices is smaller than cutting the free solution at the same
    distance, and the band next to the hold moves less than without it."""
    free = jaxface.Reconstructor(scene.mesh, scene.rig, method="surface", cross_map=False,
                                 far_field_mm=None)
    held = jaxface.Reconstructor(scene.mesh, scene.rig, method="surface", cross_map=False,
                                 far_field_mm=12.0)
    d = _dist_mm(scene, held)
    D = scene.truth(15, 16)[0][scene.rig.marker_vertices[:, 0]] - held.control_points
    u_free, u_held = free.W @ D, held.W @ D
    cut = np.where((d > 12.0)[:, None], 0.0, u_free)
    A = scene.mesh.adjacency.tocoo()

    def step(u):
        return np.linalg.norm(u[A.row] - u[A.col], axis=1).max()

    assert step(u_held) < 0.8 * step(cut), (step(u_held), step(cut))
    band = (d > 9.0) & (d <= 12.0)
    assert np.linalg.norm(u_held[band], axis=1).mean() < np.linalg.norm(
        u_free[band], axis=1).mean()


def test_stabilised_head_motion_moves_the_whole_mesh_rigidly(scene):
    """A take with head motion, stabilised and kept: the far field moves with the head (the
    hold is in the head frame), exactly as the rest of a rigid head."""
    from scipy.spatial.transform import Rotation

    from jaxface.capture.stabilize import stabilize

    X = scene.mesh.vertices
    rec = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, far_field_mm=12.0,
                                method="rbf")
    T = 12
    R = Rotation.from_euler("xyz", np.c_[np.linspace(0, 8, T), np.linspace(0, -12, T),
                                         np.zeros(T)], degrees=True).as_matrix()
    t = np.c_[np.linspace(0, 1.5, T), np.zeros(T), np.linspace(0, -0.8, T)]
    idx = scene.rig.marker_vertices[:, 0]
    frames = np.einsum("tij,vj->tvi", R, X[idx]) + t[:, None]
    take = jaxface.Take(frames.astype(np.float32), scene.rig.marker_names, 60.0, "cm")
    st = stabilize(take, list(scene.rig.marker_names))
    P = rec.reconstruct(st.take, head=st.keeping())
    want = np.einsum("tij,vj->tvi", R, X) + t[:, None]
    np.testing.assert_allclose(P, want, atol=2e-4)


def _with_teeth(scene):
    """The demo face plus a separate 'teeth' quad strip behind the chin (no markers)."""
    X = scene.mesh.vertices
    chin = scene.rig.marker_vertices[:, 0][np.argmin(X[scene.rig.marker_vertices[:, 0], 1])]
    c = X[chin] + [0.0, 0.8, -1.0]
    tv = np.array([c + [-1, 0, 0], c + [1, 0, 0], c + [1, 0.3, 0.2], c + [-1, 0.3, 0.2]])
    V = X.shape[0]
    faces = np.asarray(scene.mesh.faces)
    quad = np.array([[V, V + 1, V + 2, V + 3]])
    if faces.shape[1] == 3:
        quad = np.array([[V, V + 1, V + 2], [V, V + 2, V + 3]])
    mesh = jaxface.Mesh(np.vstack([X, tv]), np.vstack([faces, quad]))
    return mesh, np.arange(V, V + 4)


def test_unmarked_pieces_hold_with_the_head(scene):
    mesh, teeth = _with_teeth(scene)
    with pytest.warns(UserWarning, match="carry no marker; they are held with the head"):
        rec = jaxface.Reconstructor(mesh, scene.rig, cross_map=False, far_field_mm=None,
                                    method="rbf")
    np.testing.assert_array_equal(rec.W[teeth], 0.0)
    assert rec.op.info["parts"]["unmarked pieces"]["vertices"] == 4


@pytest.mark.parametrize("method", ["rbf", "surface"])
def test_rigid_part_follows_its_markers_exactly(scene, method):
    """A declared rigid part (lower teeth) follows the affine fit of its markers: a rigid jaw
    motion of those markers moves it rigidly, whatever the rest of the face does."""
    from scipy.spatial.transform import Rotation

    mesh, teeth = _with_teeth(scene)
    X = mesh.vertices
    idx = scene.rig.marker_vertices[:, 0]
    low = np.argsort(X[idx, 1])[:8]  # the 8 lowest markers: the jaw
    names = [scene.rig.marker_names[i] for i in low]
    rig = jaxface.Rig(scene.rig.marker_names, scene.rig.marker_vertices, units="cm",
                      rigid={"lower_teeth": {"vertices": teeth.tolist(), "follow": names}})
    rec = jaxface.Reconstructor(mesh, rig, method=method, cross_map=False)
    R = Rotation.from_euler("x", 12, degrees=True).as_matrix()
    piv = X[idx[low]].mean(0) + [0, 0.5, -3.0]  # a hinge behind the jaw
    D = np.zeros((rig.n_markers, 3))
    D[low] = (X[idx[low]] - piv) @ R.T + piv - X[idx[low]]
    U = rec.W @ D
    np.testing.assert_allclose(U[teeth], (X[teeth] - piv) @ R.T + piv - X[teeth], atol=1e-9)
    assert rec.op.info["parts"]["lower_teeth"]["follow"] == names


def test_rigid_part_errors(scene, tmp_path):
    mesh, teeth = _with_teeth(scene)
    two = list(scene.rig.marker_names[:2])
    rig = jaxface.Rig(scene.rig.marker_names, scene.rig.marker_vertices, units="cm",
                      rigid={"t": {"vertices": teeth.tolist(), "follow": two}})
    with pytest.raises(jaxface.RigError, match=r"rig.rigid: a part follows markers .*at least "
                                                r"4 markers not in one plane, got 2"):
        jaxface.Reconstructor(mesh, rig, cross_map=False, method="rbf")
    bad = jaxface.Rig(scene.rig.marker_names, scene.rig.marker_vertices, units="cm",
                      rigid={"t": {"vertices": teeth.tolist(), "follow": ["Nope"] * 4}})
    with pytest.raises(jaxface.RigError, match=r"rig.rigid.t: follows unknown marker"):
        jaxface.Reconstructor(mesh, bad, cross_map=False, method="rbf")
    clash = jaxface.Rig(scene.rig.marker_names, scene.rig.marker_vertices, units="cm",
                        rigid={"t": {"vertices": [int(scene.rig.marker_vertices[0, 0])]}})
    with pytest.raises(jaxface.RigError, match="carries a marker and is held"):
        jaxface.Reconstructor(scene.mesh, clash, cross_map=False, method="rbf")
    for bad in (-1.0, "near", float("nan"), True):
        with pytest.raises(ValueError, match="far_field_mm: expected a positive distance in mm"):
            jaxface.Reconstructor(scene.mesh, scene.rig, far_field_mm=bad)
    # auto: the method's own default
    assert jaxface.Reconstructor(scene.mesh, scene.rig).params["far_field_mm"] == 75.0
    assert jaxface.Reconstructor(scene.mesh, scene.rig, method="rbf").params[
        "far_field_mm"] == 60.0
    # the rig file
    d = scene.rig.to_dict()
    for rigid, msg in [("x", "'rigid' must be an object"),
                       ({"t": [1]}, "rigid part 't' must be an object with 'vertices'"),
                       ({"t": {"vertices": []}}, "'vertices' must be a non-empty list"),
                       ({"t": {"vertices": [1], "follow": "jaw"}},
                        "'follow' must be \"head\" or a list of marker names"),
                       ({"t": {"vertices": [1], "move": 1}}, r"unknown key\(s\) \['move'\]")]:
        p = tmp_path / "r.json"
        p.write_text(json.dumps({**d, "rigid": rigid}))
        with pytest.raises(jaxface.RigError, match=msg):
            jaxface.load_rig(p)
    p.write_text(json.dumps({**d, "rigid": {"t": {"vertices": [1, 2], "follow": "head"}}}))
    r = jaxface.load_rig(p)
    assert r.rigid == {"t": {"vertices": [1, 2], "follow": "head"}}
    r.save(tmp_path / "again.json")  # round trip
    assert jaxface.load_rig(tmp_path / "again.json").rigid == r.rigid


def test_far_field_is_part_of_the_cache_key(scene, tmp_path):
    a = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, far_field_mm=12.0,
                              cache_dir=tmp_path, method="rbf")
    b = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, far_field_mm=None,
                              cache_dir=tmp_path, method="rbf")
    c = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, far_field_mm=12.0,
                              cache_dir=tmp_path, method="rbf")
    assert not b.op.cache_hit and c.op.cache_hit
    assert not np.allclose(a.W, b.W)
    np.testing.assert_array_equal(a.W, c.W)


def test_plan_reports(scene):
    rig = scene.rig.resolve(scene.mesh.faces)
    C = rig.control_points(scene.mesh.vertices)
    p = plan(scene.mesh, rig, C, None)
    assert p.fixed.size == 0 and np.all(p.fade == 1.0)
    q = plan(scene.mesh, rig, C, 12.0)
    assert q.report()["beyond_far_mm"] == q.fixed.size > 0


@needs_ict
def test_ict_full_head_far_field(ict):
    """On the whole ICT head (scalp, ears, neck), a jaw opening: the far field (> 30 mm from
    every marker) moves 3-5x less with the hold, the covered face is unchanged to 0.02 mm."""
    from jaxface.deform.methods.surface import constraint_matrix
    from jaxface.evaluate.metrics import covered_mask
    from jaxface.solve.blendshapes import load_blendshapes

    from ..conftest import ICT, ROOT

    model = load_blendshapes(ICT / "ict_face.npz", full_mesh=True)
    mesh = model.mesh
    rig = jaxface.load_rig(ROOT / "docs" / "examples" / "ict_landmarks68.json", mesh)
    k = list(model.names).index("jawOpen")
    D = np.asarray(model.deltas[k], np.float64)
    for method, before_after in (("rbf", (10.0, 2.5)), ("surface", (4.5, 1.5))):
        errs = {}
        for far in (None, 60.0):
            rec = jaxface.Reconstructor(mesh, rig, method=method, cross_map=False,
                                        far_field_mm=far)
            B = constraint_matrix(rec.rig, mesh.n_vertices)
            e = np.linalg.norm(rec.W @ (B @ D) - D, axis=1) * 10.0
            C = rec.control_points
            errs[far] = (e[covered_mask(mesh.vertices, C, 15.0, "cm")].mean(),
                         e[~covered_mask(mesh.vertices, C, 30.0, "cm")].mean())
        assert errs[None][1] > before_after[0] and errs[60.0][1] < before_after[1], errs
        assert abs(errs[60.0][0] - errs[None][0]) < 0.02, errs


def test_cli_notes_a_moving_head_without_stabilisation(tmp_path, scene, capsys):
    """reconstruct says so when the head moves in a take that is not stabilised (the far
    field holds still in the take's frame), and is quiet when it is stabilised."""
    from scipy.spatial.transform import Rotation

    from jaxface.cli import main
    from jaxface.face.mesh import save_obj
    from jaxface.io.trc import write_trc

    save_obj(tmp_path / "face.obj", scene.mesh.vertices, scene.mesh.faces)
    (tmp_path / "rig.json").write_text(json.dumps(scene.rig.to_dict()))
    m = scene.take.markers.astype(np.float64)
    T = m.shape[0]
    R = Rotation.from_euler("y", np.linspace(0, 6, T)[:, None], degrees=True).as_matrix()
    c = np.nanmean(m[0], 0)
    moved = np.einsum("tij,tmj->tmi", R, m - c) + c
    write_trc(tmp_path / "take.trc", jaxface.Take(moved.astype(np.float32), scene.take.names,
                                                  scene.take.fps, scene.take.units))
    args = ["reconstruct", str(tmp_path / "take.trc"), "--mesh", str(tmp_path / "face.obj"),
            "--rig", str(tmp_path / "rig.json"), "-o", str(tmp_path / "o.h5"), "--no-progress"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "--far-field: the head moves the markers up to" in out and "6.0 deg" in out, out
    assert main(args + ["--stabilize", "auto"]) == 0
    assert "--far-field: the head moves" not in capsys.readouterr().out
    assert main(args + ["--far-field", "off"]) == 0
    assert "--far-field: the head moves" not in capsys.readouterr().out


def test_point_clouds_and_loose_marker_vertices(demo):
    """A mesh without faces is a valid target for rbf (every point interpolated), and a
    vertex that no face uses but that carries a marker moves with it (it is not held)."""
    cloud = jaxface.Mesh(demo.mesh.vertices, np.zeros((0, 3), np.int64))
    take = demo.take.frames(0, 30)
    full = jaxface.Reconstructor(demo.mesh, demo.rig, method="rbf",
                                 far_field_mm=None).reconstruct(take)
    P = jaxface.Reconstructor(cloud, demo.rig, method="rbf", far_field_mm=None).reconstruct(take)
    np.testing.assert_allclose(P, full, atol=1e-5)
    anchors = demo.rig.marker_vertices[:, 0]
    motion = np.linalg.norm(full[:, anchors] - demo.mesh.vertices[anchors], axis=2).max(0)
    v = int(anchors[np.argmax(motion)])  # the marker that moves most
    faces = np.asarray(demo.mesh.faces)
    keep = ~(faces == v).any(axis=1)  # the marker's vertex left loose
    loose = jaxface.Mesh(demo.mesh.vertices, faces[keep])
    P = jaxface.Reconstructor(loose, demo.rig, method="rbf").reconstruct(take)
    moved = np.linalg.norm(P[:, v] - demo.mesh.vertices[v], axis=1)
    assert moved.max() > 0.5  # cm: it follows its marker (held, it would not move at all)
    np.testing.assert_allclose(P[:, v], full[:, v], atol=0.05)
