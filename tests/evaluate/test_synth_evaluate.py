import json

import h5py
import numpy as np
import pytest

import jaxface
from jaxface.cli import main
from jaxface.datasets.synth import procedural_rig
from jaxface.evaluate.truth import evaluate
from jaxface.io.h5 import write_arrays
from jaxface.solve.blendshapes import (
    curves_from_json,
    demo_blendshapes,
    preset_curves,
    synthesize,
    write_truth,
)

from ..conftest import RENDER_PROBLEM


def test_zero_weights_neutral_and_unit_weight_is_the_shape(model):
    K = len(model.names)
    W = np.zeros((2 + K, K), np.float32)
    W[2:] = np.eye(K)
    F = model.frames(W)
    np.testing.assert_allclose(F[0], model.mesh.vertices, atol=1e-6)
    for k in range(K):
        np.testing.assert_allclose(F[2 + k], model.mesh.vertices + model.deltas[k], atol=1e-5)


def test_markers_equal_truth_at_layout_vertices(model, rig, tmp_path):
    W, segs = preset_curves(model, "each")
    st = synthesize(model, rig, W, noise_mm=0.0, segments=segs)
    F = model.frames(W)
    idx = rig.marker_vertices[:, 0]
    np.testing.assert_allclose(st.take.markers, F[:, idx] * 10.0, atol=1e-3)  # mm
    # each preset segment peaks at weight exactly 1
    for s in segs:
        for n in s["shapes"]:
            assert W[s["peak"], model.index(n)] == 1.0


def test_noise_std_and_seed_reproducible(model, rig):
    W, _ = preset_curves(model, "each")
    a = synthesize(model, rig, W, noise_mm=0.2, seed=5).take.markers
    b = synthesize(model, rig, W, noise_mm=0.2, seed=5).take.markers
    c = synthesize(model, rig, W, noise_mm=0.0).take.markers
    np.testing.assert_array_equal(a, b)
    assert abs((a - c).std() - 0.2) < 0.01
    assert not np.array_equal(a, synthesize(model, rig, W, noise_mm=0.2, seed=6).take.markers)


def test_drop_and_head_motion(model, rig):
    W, _ = preset_curves(model, "each")
    st = synthesize(model, rig, W, drop=0.1, head_deg=3.0, head_mm=5.0, seed=1)
    miss = st.take.missing
    assert not miss[0].any() and abs(miss.mean() - 0.1) < 0.02
    R, t = st.rotation, st.translation
    np.testing.assert_allclose(R[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.einsum("tij,tkj->tik", R, R), np.eye(3)[None].repeat(len(R), 0),
                               atol=1e-9)
    assert np.abs(t).max() <= 5.0 + 1e-9


def test_curves_json(model):
    W, _, fps = curves_from_json(model, {"fps": 30, "duration": 2.0,
                                         "curves": {"jawOpen": [[0, 0], [1, 1], [2, 0]]}})
    assert W.shape == (61, 4) and fps == 30.0
    assert W[30, model.index("jawOpen")] == pytest.approx(1.0)
    assert W[:, model.index("smile")].max() == 0
    with pytest.raises(ValueError, match="no shape named 'frown'"):
        curves_from_json(model, {"curves": {"frown": [[0, 0]]}})
    with pytest.raises(ValueError, match="keyframe times must increase"):
        curves_from_json(model, {"curves": {"jawOpen": [[1, 0], [0, 1]]}})


def _write(path, V, T, offset=0.0, units="cm", n=None):
    rng = np.random.default_rng(0)
    rest = rng.normal(size=(V, 3))
    anim = rest[None].repeat(T, 0) + offset
    write_arrays(path, vertices=anim, rest_vertices=rest, faces=np.array([[0, 1, 2]]),
                 units=units, fps=60.0, control_points=rest[:4])
    return rest


def test_evaluate_zero_offset_and_units(tmp_path):
    _write(tmp_path / "a.h5", 50, 4)
    _write(tmp_path / "b.h5", 50, 4)
    r = evaluate(tmp_path / "a.h5", tmp_path / "b.h5")
    assert r["summary_mm"]["all"]["max"] == 0.0
    _write(tmp_path / "c.h5", 50, 4, offset=np.array([0.3, 0.0, 0.4]))  # 0.5 cm
    r = evaluate(tmp_path / "c.h5", tmp_path / "b.h5")
    assert r["summary_mm"]["all"]["mean"] == pytest.approx(5.0, rel=1e-5)
    # the same truth stored in mm: converted before comparing
    with h5py.File(tmp_path / "b.h5", "r") as f:
        v = f["animation/vertices"][()] * 10
        rest = f["mesh/vertices"][()] * 10
    write_arrays(tmp_path / "bmm.h5", vertices=v, rest_vertices=rest, faces=np.array([[0, 1, 2]]),
                 units="mm", fps=60.0)
    r = evaluate(tmp_path / "c.h5", tmp_path / "bmm.h5")
    assert r["summary_mm"]["all"]["mean"] == pytest.approx(5.0, rel=1e-4)


def test_evaluate_mismatch_errors(tmp_path):
    _write(tmp_path / "a.h5", 50, 4)
    _write(tmp_path / "v.h5", 51, 4)
    _write(tmp_path / "t.h5", 50, 5)
    with pytest.raises(ValueError, match="the result has 50 vertices, the truth 51"):
        evaluate(tmp_path / "a.h5", tmp_path / "v.h5")
    with pytest.raises(ValueError, match="the result has 4 frames, the truth 5"):
        evaluate(tmp_path / "a.h5", tmp_path / "t.h5")


def test_synth_reconstruct_evaluate_cli_on_demo(tmp_path, capsys):
    truth, take = tmp_path / "truth.h5", tmp_path / "take.trc"
    assert main(["synth", "--blendshapes", "demo", "--layout", "demo", "-o", str(truth),
                 "--take-out", str(take), "--noise-mm", "0.1"]) == 0
    model = demo_blendshapes()
    rig = procedural_rig(model.mesh)
    res = tmp_path / "res.h5"
    rec = jaxface.Reconstructor(model.mesh, rig, method="rbf")
    rec.reconstruct_to_h5(jaxface.load_take(take), res)
    out = tmp_path / "ev.json"
    png = [] if RENDER_PROBLEM else ["--png", str(tmp_path / "heat.png")]  # no EGL: no picture
    assert main(["evaluate", str(res), "--truth", str(truth), "--json", str(out), *png]) == 0
    r = json.loads(out.read_text())
    cov = r["summary_mm"]["covered"]
    assert 0.05 < cov["mean"] < 2.0
    assert r["upper_lip_drag_mm"] is not None and r["lip_gap_error_mm"]["mean"] >= 0
    assert r["mask_sizes"]["lips"] > 50 and r["mask_sizes"]["eyes"] > 50
    # the step across the rest|eyes border: border_steps over every edge of the mesh
    from jaxface.evaluate.metrics import border_steps
    from jaxface.evaluate.truth import auto_regions

    with jaxface.open_result(res) as R, jaxface.open_result(truth) as G:
        P, Q, X = R.vertices[()], G.vertices[()], R.rest_vertices
        masks = auto_regions(jaxface.Mesh(X, R.faces), 1.2)  # 12 mm in cm
        lab = np.zeros(len(X), np.int64)
        lab[masks["eyes"]], lab[masks["lips"]] = 1, 2
        full = border_steps(model.mesh.adjacency, lab, P - X, ["rest", "eyes", "lips"],
                            reference=Q - X)
    assert full["rest|eyes"] > 0
    assert r["border_step_mm"]["rest|eyes"] == pytest.approx(10.0 * full["rest|eyes"], rel=1e-6)
    if png:  # the heat map spans its colour range on the face (pale to dark red)
        import imageio.v2 as imageio

        img = imageio.imread(tmp_path / "heat.png")[..., :3].astype(float)
        face = img[int(0.08 * img.shape[0]):int(0.8 * img.shape[0])]
        face = face[np.abs(face - 255).sum(-1) > 30]
        ch = face / face.sum(-1, keepdims=True)
        assert (ch[:, 0] > 0.6).mean() > 0.001
        assert ((ch[:, 1] > 0.33) & (face.sum(-1) > 400)).mean() > 0.05
    assert "upper-lip drag" in capsys.readouterr().out


def test_write_truth_roundtrip(model, rig, tmp_path):
    W, segs = preset_curves(model, "each")
    st = synthesize(model, rig, W, segments=segs)
    write_truth(tmp_path / "t.h5", model, st, rig)
    with jaxface.open_result(tmp_path / "t.h5") as r:
        np.testing.assert_allclose(r.vertices[segs[0]["peak"]],
                                   model.frames(W[segs[0]["peak"]][None])[0])
        assert r.attrs["method"] == "truth"
        np.testing.assert_allclose(r.file["truth/weights"][()], W)


def test_far_field_row_measures_the_vertices_away_from_every_marker():
    """evaluate's 'far' mask: vertices farther than far_mm from every control point; an error
    put only there shows in the far row and nowhere in the covered face."""
    from jaxface.evaluate.truth import evaluate_arrays, format_summary

    xs = np.arange(0.0, 20.01, 0.5)  # a 20 x 20 cm sheet of quads, cm
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    n = xs.size
    idx = np.arange(n * n).reshape(n, n)
    F = np.stack([idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(),
                  idx[:-1, 1:].ravel()], 1)
    mesh = jaxface.Mesh(V, F)
    cp = np.array([[1.0, 1.0, 0.0], [4.0, 1.0, 0.0], [1.0, 4.0, 0.0], [4.0, 4.0, 0.0]])
    d = np.min(np.linalg.norm(V[:, None] - cp[None], axis=-1), axis=1)
    truth = np.repeat(V[None], 3, 0).astype(np.float32)
    result = truth.copy()
    result[:, d > 3.0, 2] += 0.1  # 1 mm, only beyond 30 mm of every marker
    r = evaluate_arrays(result, truth, mesh, cp, "cm", far_mm=30.0)
    assert r["mask_sizes"]["far"] == int((d > 3.0).sum()) > 0
    np.testing.assert_allclose(r["summary_mm"]["far"]["mean"], 1.0, rtol=1e-5)
    np.testing.assert_allclose(r["summary_mm"]["far"]["max"], 1.0, rtol=1e-5)
    assert r["summary_mm"]["covered"]["max"] == 0.0
    r["result"], r["truth"] = "r.h5", "t.h5"
    assert "| far (> 30 mm from every marker) |" in format_summary(r)
    with pytest.raises(jaxface.JaxfaceError, match="far_mm: expected more than covered_mm"):
        evaluate_arrays(result, truth, mesh, cp, "cm", far_mm=10.0)
