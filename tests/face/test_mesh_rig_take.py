import json

import numpy as np
import pytest

import jaxface
from jaxface.face.mesh import one_ring_adjacency, triangulate
from jaxface.io.trc import read_trc, write_trc


def test_one_ring_quads_have_no_diagonals():
    # two quads sharing an edge: 0-1-2-3 and 1-4-5-2
    faces = np.array([[0, 1, 2, 3], [1, 4, 5, 2]])
    A = one_ring_adjacency(faces, 7)
    nb = {i: sorted(A[i].indices.tolist()) for i in range(7)}
    assert nb == {0: [1, 3], 1: [0, 2, 4], 2: [1, 3, 5], 3: [0, 2], 4: [1, 5], 5: [2, 4], 6: []}
    assert (A != A.T).nnz == 0 and A.diagonal().sum() == 0


def test_one_ring_mixed_polygons_with_padding():
    faces = np.array([[0, 1, 2, -1], [0, 2, 3, 4]])
    A = one_ring_adjacency(faces, 5)
    assert sorted(A[0].indices.tolist()) == [1, 2, 4]
    assert sorted(A[2].indices.tolist()) == [0, 1, 3]
    tris, src = triangulate(faces)
    assert tris.shape == (3, 3) and src.tolist() == [0, 1, 1]


def test_mesh_validation_messages():
    with pytest.raises(ValueError, match=r"vertices: expected a \(V, 3\)"):
        jaxface.Mesh(np.zeros((4, 2)), [[0, 1, 2]])
    with pytest.raises(ValueError, match="out of range for 3 vertices"):
        jaxface.Mesh(np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(ValueError, match="NaN or inf"):
        jaxface.Mesh(np.full((3, 3), np.nan), [[0, 1, 2]])


def test_demo_face_has_mouth_slit_and_eye_holes(demo):
    loops = demo.mesh.boundary_loops
    assert len(loops) == 4  # outer border, mouth, two eyes
    V = demo.mesh.vertices
    mouth = [lp for lp in loops if abs(V[lp, 1].mean() - jaxface.synth.MOUTH_Y) < 0.2]
    assert len(mouth) == 1
    # no edge crosses the slit between the lips
    A = demo.mesh.adjacency.tocoo()
    y0, y1 = V[A.row, 1], V[A.col, 1]
    cross = (np.minimum(y0, y1) < -4.5) & (np.maximum(y0, y1) > -4.5)
    assert not np.any(cross & (np.abs(V[A.row, 0]) < 2.0))


def test_obj_roundtrip_keeps_vertex_order(tmp_path, demo):
    from jaxface.face.mesh import save_obj

    p = tmp_path / "f.obj"
    save_obj(p, demo.mesh.vertices, demo.mesh.faces)
    m = jaxface.load_mesh(p)
    np.testing.assert_allclose(m.vertices, demo.mesh.vertices, rtol=1e-8)
    np.testing.assert_array_equal(m.faces, demo.mesh.faces)


def test_rig_json_roundtrip_and_face_anchor(tmp_path, demo):
    d = demo.rig.to_dict()
    d["markers"]["Extra"] = {"face": 10, "bary": [0.25, 0.25, 0.25, 0.25]}
    p = tmp_path / "rig.json"
    p.write_text(json.dumps(d))
    rig = jaxface.load_rig(p)  # without mesh: face anchor resolved later
    with pytest.raises(ValueError, match="not resolved"):
        rig.control_points(demo.mesh.vertices)
    rig = rig.resolve(demo.mesh.faces)
    cp = rig.control_points(demo.mesh.vertices)
    np.testing.assert_allclose(cp[-1], demo.mesh.vertices[demo.mesh.faces[10]].mean(0))
    rig2 = jaxface.load_rig(p, demo.mesh)
    np.testing.assert_allclose(rig2.control_points(demo.mesh.vertices), cp)


def test_rig_errors(tmp_path):
    with pytest.raises(ValueError, match="duplicate marker names"):
        jaxface.Rig(("a", "a"), [0, 1])
    p = tmp_path / "r.json"
    p.write_text(json.dumps({"format": "jaxface-rig", "version": 1, "markers": {"a": 1}}))
    with pytest.raises(ValueError, match="'units' is missing"):
        jaxface.load_rig(p)
    p.write_text(json.dumps({"format": "jaxface-rig", "version": 1, "units": "furlong",
                             "markers": {"a": 1}}))
    with pytest.raises(ValueError, match="unknown unit 'furlong'"):
        jaxface.load_rig(p)
    r = jaxface.Rig(("a", "b"), [0, 99])
    with pytest.raises(ValueError, match="marker 'b' refers to vertex 99, out of range"):
        r.check_mesh(10)


def test_take_validation():
    with pytest.raises(ValueError, match=r"take.markers: expected shape \(T, M, 3\)"):
        jaxface.Take(np.zeros((3, 4)), ("a",) * 4)
    with pytest.raises(ValueError, match="expected 2 names"):
        jaxface.Take(np.zeros((3, 2, 3)), ("a",))
    with pytest.raises(ValueError, match="take.fps"):
        jaxface.Take(np.zeros((3, 1, 3)), ("a",), fps=0)


def test_trc_roundtrip_with_gaps(tmp_path):
    rng = np.random.default_rng(1)
    m = rng.normal(size=(7, 3, 3)).astype(np.float32) * 100
    m[2, 1] = np.nan
    take = jaxface.Take(m, ("A", "B", "C"), 120.0, "mm")
    p = tmp_path / "t.trc"
    write_trc(p, take)
    t2 = jaxface.load_take(p)
    assert t2.names == take.names and t2.fps == 120.0 and t2.units == "mm"
    np.testing.assert_array_equal(np.isnan(t2.markers), np.isnan(m))
    np.testing.assert_array_equal(np.nan_to_num(t2.markers), np.nan_to_num(m))
    # a gap is empty cells, never the text "nan"; rows are written in blocks: a take longer
    # than one block comes back whole, frame numbers and times included
    long = np.tile(m, (300, 1, 1))  # 2,100 frames
    write_trc(p, jaxface.Take(long, take.names, 120.0, "mm"))
    text = p.read_text()
    assert "nan" not in text.lower()
    rows = text.splitlines()[6:]
    assert len(rows) == 2100 and rows[-1].startswith("2100\t17.491667\t")
    assert rows[2].split("\t")[5:8] == ["", "", ""]  # frame 2's B
    t3 = jaxface.load_take(p)
    np.testing.assert_array_equal(np.nan_to_num(t3.markers), np.nan_to_num(long))


def test_trc_truncated_and_invalid(tmp_path):
    take = jaxface.Take(np.ones((5, 2, 3), np.float32), ("A", "B"), 60.0, "mm")
    p = tmp_path / "t.trc"
    write_trc(p, take)
    lines = p.read_text().splitlines()
    (tmp_path / "trunc.trc").write_text("\n".join(lines[:-2]) + "\n")
    with pytest.raises(jaxface.FileFormatError, match="NumFrames=5 but the file holds 3"):
        read_trc(tmp_path / "trunc.trc")
    bad = lines.copy()
    bad[7] = bad[7].replace("1", "x", 3)
    (tmp_path / "bad.trc").write_text("\n".join(bad) + "\n")
    with pytest.raises(jaxface.FileFormatError, match="not a number"):
        read_trc(tmp_path / "bad.trc")
    (tmp_path / "junk.trc").write_text("hello\n")
    with pytest.raises(jaxface.FileFormatError, match="not a TRC file"):
        read_trc(tmp_path / "junk.trc")
    noun = [ln.replace("\tmm\t", "\t\t") if i == 2 else ln for i, ln in enumerate(lines)]
    (tmp_path / "nounits.trc").write_text("\n".join(noun) + "\n")
    with pytest.raises(jaxface.FileFormatError, match="no Units"):
        read_trc(tmp_path / "nounits.trc")
    assert read_trc(tmp_path / "nounits.trc", units="cm").units == "cm"


def test_take_unit_conversion():
    t = jaxface.Take(np.ones((2, 1, 3), np.float32) * 1500, ("a",), units="mm")
    np.testing.assert_allclose(t.to_units("m").markers, 1.5)
    np.testing.assert_allclose(t.to_units("cm").markers, 150.0)
