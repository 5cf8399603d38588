import copy
import json

import numpy as np
import pytest

import jaxface
from jaxface.datasets.synth import DEMO_REGIONS, LOWER_LIP_MARKERS, MOUTH_Y
from jaxface.evaluate.metrics import border_steps
from jaxface.face.regions import REGION_NAMES, build_regions, region_labels

from ..conftest import RENDER_PROBLEM, needs_ict


@pytest.fixture(scope="module")
def scene():
    return jaxface.synth.demo_scene(n_frames=60, noise_mm=0.0)


def _jaw_take(sc, deg=14.0):
    """Markers of a pure jaw opening (mesh space, cm) and the dense truth."""
    frames = np.stack([sc.motion.pose(0.0), sc.motion.pose(deg * 0.5), sc.motion.pose(deg)])
    idx = sc.rig.marker_vertices[:, 0]
    take = jaxface.Take(frames[:, idx].astype(np.float32), sc.rig.marker_names, 60.0, "cm")
    return take, frames


def _upper_lip(sc):
    X = sc.mesh.vertices
    return (X[:, 1] > MOUTH_Y) & (X[:, 1] < MOUTH_Y + 0.9) & (np.abs(X[:, 0]) < 2.3)


def test_auto_lower_lip_never_crosses_the_slit(scene):
    regs = build_regions(scene.mesh, scene.rig)
    X = scene.mesh.vertices
    ll = regs["lower_lip"].vertices
    assert ll.size > 30
    inside_mouth = np.abs(X[ll, 0]) < 2.4
    assert np.all(X[ll[inside_mouth], 1] < MOUTH_Y)  # all below the slit between the corners
    assert not np.any(_upper_lip(scene)[ll])
    # every lower-lip marker vertex is in the region
    for m in LOWER_LIP_MARKERS:
        assert scene.rig.marker_vertices[scene.rig.index(m), 0] in set(ll.tolist())
    # regions partition the mesh
    lab = region_labels(scene.mesh, regs)
    assert sum(r.vertices.size for r in regs.values()) == scene.mesh.n_vertices
    assert set(np.unique(lab)) == {0, 1, 2, 3}


def test_lower_lip_exact_at_its_markers_and_upper_lip_drags_less(scene):
    take, truth = _jaw_take(scene)
    rbf = jaxface.Reconstructor(scene.mesh, scene.rig, cross_map=False, method="rbf")
    reg = jaxface.Reconstructor(scene.mesh, scene.rig, method="regions", cross_map=False)
    P = reg.reconstruct(take)
    for m in LOWER_LIP_MARKERS:
        v = scene.rig.marker_vertices[scene.rig.index(m), 0]
        np.testing.assert_allclose(P[:, v], truth[:, v], atol=2e-5)
    # the user's fix: drive the upper face without the lower-lip markers
    spec = copy.deepcopy(DEMO_REGIONS)
    spec["upper_face"] = {"markers": [m for m in scene.rig.marker_names
                                      if m not in LOWER_LIP_MARKERS]}
    best = jaxface.Reconstructor(scene.mesh, scene.rig, method="regions", regions=spec,
                                 cross_map=False)
    up = _upper_lip(scene)
    move = lambda Q: np.linalg.norm(Q[2, up] - scene.mesh.vertices[up], axis=1).mean()  # noqa
    truth_move = move(truth)
    drag = {k: abs(move(r.reconstruct(take)) - truth_move) for k, r in
            [("rbf", rbf), ("regions", reg), ("best", best)]}
    assert drag["best"] < 0.7 * drag["rbf"], drag
    assert drag["regions"] <= drag["rbf"] + 1e-6, drag


def test_calibrated_neutral_frame_is_rest_mesh(scene):
    reg = jaxface.Reconstructor(scene.mesh, scene.rig, method="regions", cross_smoothing=0.05)
    noisy = scene.take.markers + np.random.default_rng(1).normal(0, 0.5, scene.take.markers.shape)
    P = reg.reconstruct(jaxface.Take(noisy, scene.take.names, 60.0, "mm"))
    np.testing.assert_array_equal(P[0], reg._rest)


def test_folded_operator_equals_per_region_evaluation(scene):
    take, _ = _jaw_take(scene)
    reg = jaxface.Reconstructor(scene.mesh, scene.rig, method="regions", cross_map=False)
    P = reg.reconstruct(take)
    regs = build_regions(scene.mesh, scene.rig)
    for name, r in regs.items():
        sub = jaxface.Reconstructor(scene.mesh, scene.rig.subset(r.markers), cross_map=False,
                                    method="rbf")
        Q = sub.reconstruct(take.select(r.markers))
        np.testing.assert_allclose(P[:, r.vertices], Q[:, r.vertices], atol=5e-5, err_msg=name)


def test_seam_blend_removes_steps_at_eye_borders(scene):
    spec = copy.deepcopy(DEMO_REGIONS)
    for side in ("L", "R"):
        spec[f"{'left' if side == 'L' else 'right'}_eye"]["markers"] = [
            f"EyeUp_{side}", f"EyeDown_{side}", f"EyeIn_{side}", f"EyeOut_{side}",
            f"BrowMid_{side}", f"BrowIn_{side}", f"BrowOut_{side}", f"CheekUp_{side}"]
    take = scene.take
    steps = {}
    G = jaxface.Reconstructor(scene.mesh, scene.rig,
                              method="rbf").reconstruct(take)  # smooth reference
    for bw in (0.0, 0.9):
        rec = jaxface.Reconstructor(scene.mesh, scene.rig, method="regions", regions=spec,
                                    blend_width=bw)
        P = rec.reconstruct(take)
        lab = region_labels(scene.mesh, build_regions(scene.mesh, scene.rig, spec))
        steps[bw] = border_steps(scene.mesh.adjacency, lab, P - P[0:1], REGION_NAMES,
                                 reference=G - G[0:1])
    hard = max(steps[0.0]["left_eye|upper_face"], steps[0.0]["right_eye|upper_face"])
    soft = max(steps[0.9]["left_eye|upper_face"], steps[0.9]["right_eye|upper_face"])
    assert hard > 0.01  # eye operators from eye markers only do leave a step (> 0.1 mm)
    assert soft < 0.2 * hard, (hard, soft)  # measured 0.16 x on the demo face
    assert soft < 0.03, soft  # below 0.3 mm on this face


def test_region_errors(scene, tmp_path):
    rig = scene.rig
    bad = copy.deepcopy(DEMO_REGIONS)
    bad["lower_lip"]["markers"] = ["LowerLip_M", "Nope"]
    with pytest.raises(ValueError, match="region 'lower_lip': unknown marker"):
        jaxface.Reconstructor(scene.mesh, rig, method="regions", regions=bad)
    few = copy.deepcopy(DEMO_REGIONS)
    few["lower_lip"]["markers"] = ["LowerLip_M", "LowerLip1_L", "LowerLip1_R"]
    with pytest.raises(jaxface.SingularSystemError, match="region 'lower_lip'.*3 marker"):
        jaxface.Reconstructor(scene.mesh, rig, method="regions", regions=few)
    ov = copy.deepcopy(DEMO_REGIONS)
    ov["left_eye"]["vertices"] = [0, 1, 2]
    ov["right_eye"]["vertices"] = [2, 3]
    with pytest.raises(ValueError, match="region 'right_eye' overlaps region 'left_eye'"):
        jaxface.Reconstructor(scene.mesh, rig, method="regions", regions=ov)
    oor = copy.deepcopy(DEMO_REGIONS)
    oor["left_eye"]["vertices"] = [0, 10 ** 6]
    with pytest.raises(ValueError, match="region 'left_eye': vertex index 1000000 out of range"):
        jaxface.Reconstructor(scene.mesh, rig, method="regions", regions=oor)
    with pytest.raises(ValueError, match="unknown region"):
        jaxface.Reconstructor(scene.mesh, rig, method="regions", regions={"nose": {}})
    norig = jaxface.Rig(rig.marker_names, rig.marker_vertices, units="cm")
    with pytest.raises(ValueError, match="the rig has no 'regions' key"):
        jaxface.Reconstructor(scene.mesh, norig, method="regions")


def test_regions_cli_writes_vertex_lists(scene, tmp_path):
    from jaxface.cli import main
    from jaxface.face.mesh import save_obj

    save_obj(tmp_path / "f.obj", scene.mesh.vertices, scene.mesh.faces)
    (tmp_path / "rig.json").write_text(json.dumps(scene.rig.to_dict()))
    out = tmp_path / "rig_regions.json"
    png = [] if RENDER_PROBLEM else ["--png", str(tmp_path / "r.png")]  # no EGL: no picture
    assert main(["regions", "--mesh", str(tmp_path / "f.obj"), "--rig",
                 str(tmp_path / "rig.json"), "-o", str(out), *png]) == 0
    d = json.loads(out.read_text())
    built = build_regions(scene.mesh, scene.rig)
    assert sorted(d["regions"]["lower_lip"]["vertices"]) == built["lower_lip"].vertices.tolist()
    # the picture colours the face by region (not one colour, whatever the markers layer does)
    import imageio.v2 as imageio

    if png:
        img = imageio.imread(tmp_path / "r.png")[..., :3].astype(float)
        face = img[int(0.08 * img.shape[0]):int(0.8 * img.shape[0])]
        face = face[np.abs(face - 255).sum(-1) > 60]
        ch = face / face.sum(-1, keepdims=True)
        set1 = np.array([[228, 26, 28], [55, 126, 184], [77, 175, 74], [152, 78, 163]], float)
        seen = [(np.abs(ch - c / c.sum()).max(-1) < 0.04).mean() for c in set1]
        assert sum(s > 0.01 for s in seen) >= 3, seen
    # a rig with explicit vertex lists reproduces the automatic operator
    rig2 = jaxface.load_rig(out, scene.mesh)
    a = jaxface.Reconstructor(scene.mesh, scene.rig, method="regions").W
    b = jaxface.Reconstructor(scene.mesh, rig2, method="regions").W
    np.testing.assert_allclose(a, b)


@needs_ict
def test_ict_regions_reduce_jaw_open_upper_lip_drag(ict_face):
    from jaxface.evaluate.metrics import vertex_errors

    mesh, idx, shape_names, deltas = ict_face
    names = tuple(f"LM{i:02d}" for i in range(68))
    lower = [f"LM{i:02d}" for i in (*range(55, 60), 65, 66, 67, 48, 54, 7, 8, 9)]
    regions = {
        "lower_lip": {"markers": lower,
                      "around": [f"LM{i:02d}" for i in (*range(55, 60), 65, 66, 67)]},
        "left_eye": {"markers": "all", "around": [f"LM{i:02d}" for i in range(42, 48)]},
        "right_eye": {"markers": "all", "around": [f"LM{i:02d}" for i in range(36, 42)]},
        "upper_face": {"markers": [n for n in names if n not in lower[:8]]},
    }
    rig = jaxface.Rig(names, idx, units="cm", regions=regions)
    jaw = mesh.vertices + deltas[shape_names.index("jawOpen")]
    frames = np.stack([mesh.vertices, jaw])
    take = jaxface.Take(frames[:, idx].astype(np.float32), names, 60.0, "cm")
    regs = build_regions(mesh, rig)
    # upper lip: vertices near the upper-lip landmarks, in no lower-lip region
    from jaxface.face.regions import geodesic_from

    up_seeds = idx[[50, 51, 52, 61, 62, 63]]
    dist = geodesic_from(mesh, up_seeds, limit=1.0)
    upper = (dist < 0.8)
    upper[regs["lower_lip"].vertices] = False
    drag = {}
    for name, kw in [("rbf", {"method": "rbf"}), ("regions", {"method": "regions"})]:
        P = jaxface.Reconstructor(mesh, rig, cross_map=False, **kw).reconstruct(take)
        drag[name] = vertex_errors(P[1:], frames[1:])[0, upper].mean()
    assert drag["regions"] < drag["rbf"], drag


def test_connected_lips_fall_back_to_cut_surface():
    from jaxface.datasets.synth import procedural_face, procedural_rig

    mesh = procedural_face(mouth_slit=False)
    assert len(mesh.boundary_loops) == 3  # outer border and the eyes: no slit
    rig = procedural_rig(mesh)
    regs = build_regions(mesh, rig)
    X = mesh.vertices
    ll = regs["lower_lip"].vertices
    assert ll.size > 20
    # the cut surface runs through the lip line: nothing of the region above the upper lip row
    assert X[ll, 1].max() < MOUTH_Y + 0.2
    for m in LOWER_LIP_MARKERS:
        assert rig.marker_vertices[rig.index(m), 0] in set(ll.tolist())


@needs_ict
def test_mouth_slit_found_by_the_lip_markers_on_the_full_head():
    """On the full ICT OBJ the mouth slit is the longest boundary loop (74 edges; the neck cut
    has 54): the slit is chosen by where the lip markers are, so the lower lip is the same as
    on the face region alone."""
    from ..conftest import ICT, ROOT

    layout = ROOT / "docs" / "examples" / "ict_landmarks68.json"
    full = jaxface.load_mesh(ICT / "ict_face_neutral.obj")
    assert len(full.boundary_loops[0]) == 74  # the longest loop is the slit
    d = np.load(ICT / "ict_face.npz")
    nv, nf = int(d["face_region_nverts"]), int(d["face_region_nfaces"])
    face = jaxface.Mesh(d["neutral"][:nv], d["faces"][:nf])
    a = build_regions(full, jaxface.load_rig(layout, full))
    b = build_regions(face, jaxface.load_rig(layout, face))
    assert a["lower_lip"].vertices.size > 300
    np.testing.assert_array_equal(a["lower_lip"].vertices, b["lower_lip"].vertices)


def test_implausibly_small_region_warns(scene):
    spec = copy.deepcopy(scene.rig.regions)
    spec["lower_lip"] = {**spec["lower_lip"], "radius": 1e-4}
    with pytest.warns(UserWarning, match="region 'lower_lip': only .* vertices were built"):
        build_regions(scene.mesh, scene.rig, spec)
