import json
import os
import re
import shutil
import struct
import subprocess

import numpy as np
import pytest

import jaxface
from jaxface.cli import main
from jaxface.io.export import export, read_glb, read_mdd, read_pc2
from jaxface.io.h5 import write_arrays

from ..conftest import RENDER_PROBLEM

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(scope="module")
def result(tmp_path_factory, demo, demo_rec):
    p = tmp_path_factory.mktemp("res") / "demo.h5"
    demo_rec.reconstruct_to_h5(demo.take.frames(0, 40), p)
    return p


def _frames(path):
    with jaxface.open_result(path) as r:
        return r.vertices[()], r.fps


def test_pc2_mdd_layout_and_round_trip(result, tmp_path):
    P, fps = _frames(result)
    export(result, "pc2", tmp_path / "a.pc2", start_frame=1.0)
    raw = (tmp_path / "a.pc2").read_bytes()
    assert raw[:12] == b"POINTCACHE2\0"
    ver, n, start, rate, T = struct.unpack("<iiffi", raw[12:32])
    assert (ver, n, start, rate, T) == (1, P.shape[1], 1.0, 1.0, P.shape[0])
    assert len(raw) == 32 + P.size * 4
    got, _ = read_pc2(tmp_path / "a.pc2")
    np.testing.assert_array_equal(got, P)
    export(result, "mdd", tmp_path / "a.mdd")
    raw = (tmp_path / "a.mdd").read_bytes()
    assert struct.unpack(">ii", raw[:8]) == (P.shape[0], P.shape[1])
    times = np.frombuffer(raw[8 : 8 + 4 * P.shape[0]], ">f4")
    np.testing.assert_allclose(times, np.arange(P.shape[0]) / fps, rtol=1e-6)
    got, _ = read_mdd(tmp_path / "a.mdd")
    np.testing.assert_array_equal(got, P)
    export(result, "mdd", tmp_path / "z.mdd", up="z")
    gz, _ = read_mdd(tmp_path / "z.mdd")
    np.testing.assert_array_equal(gz[..., 0], P[..., 0])
    np.testing.assert_array_equal(gz[..., 1], -P[..., 2])
    np.testing.assert_array_equal(gz[..., 2], P[..., 1])


def _gltf_arrays(gl, b, T, V):
    acc, views = gl["accessors"], gl["bufferViews"]

    def arr(i, dt, shape):
        v = views[acc[i]["bufferView"]]
        return np.frombuffer(b, dt, count=int(np.prod(shape)), offset=v["byteOffset"]).reshape(
            shape)

    prim = gl["meshes"][0]["primitives"][0]
    K = len(prim["targets"])
    smp = gl["animations"][0]["samplers"][0]
    return {"base": arr(prim["attributes"]["POSITION"], "<f4", (V, 3)),
            "normals": arr(prim["attributes"]["NORMAL"], "<f4", (V, 3)),
            "targets": np.stack([arr(t["POSITION"], "<f4", (V, 3)) for t in prim["targets"]]),
            "dnormals": np.stack([arr(t["NORMAL"], "<f4", (V, 3)) for t in prim["targets"]]),
            "times": arr(smp["input"], "<f4", (T,)), "w": arr(smp["output"], "<f4", (T, K))}


@pytest.mark.parametrize("ext", [".glb", ".gltf"])
def test_gltf_subspace_export_is_exact(result, tmp_path, ext):
    """glTF in metres on the rest mesh, with normals and named targets, exact to float32."""
    P, fps = _frames(result)
    info = export(result, "gltf", tmp_path / f"a{ext}")
    assert info["basis"] == "operator" and info["max_abs_error"] < 1e-5
    if ext == ".glb":
        gl, b = read_glb(tmp_path / "a.glb")
    else:
        gl = json.loads((tmp_path / "a.gltf").read_text())
        assert gl["buffers"][0]["uri"] == "a.bin"
        b = (tmp_path / "a.bin").read_bytes()
        assert len(b) == gl["buffers"][0]["byteLength"]
    T, V = P.shape[:2]
    g = _gltf_arrays(gl, b, T, V)
    with jaxface.open_result(result) as r:
        rest, units = r.rest_vertices[()], r.units
    to_m = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[units]
    # the base is the rest (neutral) face, in metres
    np.testing.assert_allclose(g["base"], rest * to_m, rtol=1e-6, atol=1e-9)
    ext_m = np.ptp(g["base"], axis=0)
    np.testing.assert_allclose(ext_m, np.ptp(rest, axis=0) * to_m, rtol=1e-5)
    assert 0.05 < ext_m.max() < 0.5  # a face, not a building
    # smooth shading: unit vertex normals, pointing out of the face (+Z) on average
    np.testing.assert_allclose(np.linalg.norm(g["normals"], axis=1), 1.0, atol=1e-5)
    assert g["normals"][:, 2].mean() > 0.5
    w = g["w"]
    assert w.min() >= 0 and w.max() <= 1  # importers that clamp shape keys read it right
    np.testing.assert_allclose(g["times"], np.arange(T) / fps, rtol=1e-6)
    rec = g["base"][None] + np.einsum("tk,kvd->tvd", w.astype(np.float64), g["targets"])
    np.testing.assert_allclose(rec / to_m, P, atol=1e-5)
    K = g["targets"].shape[0]
    assert K <= 2 * (3 * 60 + 1) and K == info["targets"]
    names = gl["meshes"][0]["extras"]["targetNames"]
    assert len(names) == K and len(set(names)) == K
    assert all(re.fullmatch(r"\w+\.[xyz][+-]?|calibration[+-]?", n) for n in names), names[:5]
    assert gl["meshes"][0]["weights"] == [0.0] * K  # a still viewer shows the neutral face
    # a normal delta is what the target does to the normals at weight 1
    k = int(np.argmax(np.abs(g["targets"]).max(axis=(1, 2))))
    assert np.abs(g["dnormals"][k]).max() > 1e-4
    with pytest.raises(jaxface.JaxfaceError, match="glTF is Y up"):
        export(result, "gltf", tmp_path / "z.glb", up="z")



def test_obj_vtk_series_and_unused_vertices(tmp_path):
    rest = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [1, 1, 0.0]])
    faces = np.array([[0, 1, 4, 2]])  # vertex 3 is unused
    anim = np.stack([rest, rest + [0, 0, 0.5]])
    write_arrays(tmp_path / "r.h5", vertices=anim, rest_vertices=rest, faces=faces,
                 units="cm", fps=30.0)
    info = export(tmp_path / "r.h5", "pc2", tmp_path / "r.pc2")
    assert info["dropped_unused_vertices"] == 1 and info["vertices"] == 4
    got, _ = read_pc2(tmp_path / "r.pc2")
    np.testing.assert_allclose(got, anim[:, [0, 1, 2, 4]].astype(np.float32))
    export(tmp_path / "r.h5", "obj-mesh", tmp_path / "m.obj")
    m = jaxface.load_mesh(tmp_path / "m.obj")
    assert m.n_vertices == 4 and m.faces.tolist() == [[0, 1, 3, 2]]
    lines = (tmp_path / "m.obj").read_text().splitlines()
    vn = np.array([[float(x) for x in ln.split()[1:]] for ln in lines if ln.startswith("vn ")])
    assert vn.shape == (4, 3)  # one normal per vertex: smooth shading, no split vertices
    np.testing.assert_allclose(np.linalg.norm(vn, axis=1), 1.0, atol=1e-5)
    assert [ln for ln in lines if ln.startswith("f ")] == ["f 1//1 2//2 4//4 3//3"]
    info = export(tmp_path / "r.h5", "obj", tmp_path / "seq")
    assert info["files"] == 2 and sorted(os.listdir(tmp_path / "seq")) == [
        "frame_00000.obj", "frame_00001.obj"]  # numbered from 0, like the VTK series
    f2 = jaxface.load_mesh(tmp_path / "seq" / "frame_00001.obj")
    np.testing.assert_allclose(f2.vertices, anim[1, [0, 1, 2, 4]], atol=1e-7)
    info = export(tmp_path / "r.h5", "vtk", tmp_path / "vtk")
    assert info["files"] == 2
    pvd = (tmp_path / "vtk" / "frame.pvd").read_text()
    assert pvd.count("<DataSet") == 2 and 'file="frame_00001.vtp"' in pvd
    import pyvista as pv

    v0, v1 = (pv.read(tmp_path / "vtk" / f"frame_0000{i}.vtp") for i in (0, 1))
    np.testing.assert_allclose(v0.points, anim[0, [0, 1, 2, 4]], atol=1e-6)
    np.testing.assert_allclose(v1.points, anim[1, [0, 1, 2, 4]], atol=1e-6)
    assert v1.n_cells == v0.n_cells == 1 and v1.faces.tolist() == [4, 0, 1, 3, 2]
    # SVD basis when no operator is stored
    info = export(tmp_path / "r.h5", "gltf", tmp_path / "r.glb")
    assert info["basis"] == "svd" and info["max_abs_error"] < 1e-6


def test_series_of_chosen_frames_keep_their_numbers(tmp_path, monkeypatch):
    rest = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]])
    anim = rest[None] + np.arange(12)[:, None, None] * [0, 0, 0.1]
    write_arrays(tmp_path / "r.h5", vertices=anim, rest_vertices=rest, faces=[[0, 1, 2]],
                 units="cm", fps=30.0)
    from jaxface.cli import main
    from jaxface.io.export import source

    # chunks of 2 frames: the chosen frames are read across chunks
    monkeypatch.setattr(source._Source.__init__, "__defaults__", ("y", 2))
    assert main(["export", str(tmp_path / "r.h5"), "--format", "obj", "-o",
                 str(tmp_path / "seq"), "--frames", "1::4"]) == 0
    info = export(tmp_path / "r.h5", "vtk", tmp_path / "vtk", frames=[3, 4, 11])
    assert sorted(os.listdir(tmp_path / "seq")) == [
        "frame_00001.obj", "frame_00005.obj", "frame_00009.obj"]
    for t in (1, 5, 9):
        f = jaxface.load_mesh(tmp_path / "seq" / f"frame_{t:05d}.obj")
        np.testing.assert_allclose(f.vertices, anim[t], atol=1e-6)
        assert (tmp_path / "seq" / f"frame_{t:05d}.obj").read_text().startswith(f"# frame {t},")
    assert info["files"] == 3 and info["frames"] == 3
    pvd = (tmp_path / "vtk" / "frame.pvd").read_text()
    assert re.findall(r'timestep="([^"]+)" part="0" file="frame_(\d+).vtp"', pvd) == [
        ("0.1", "00003"), ("0.133333333", "00004"), ("0.366666667", "00011")]
    import pyvista as pv

    np.testing.assert_allclose(pv.read(tmp_path / "vtk" / "frame_00011.vtp").points, anim[11],
                               atol=1e-6)
    for bad, match in (([4, 3], "increasing"), ([0, 12], r"0\.\.11"), ([], "non-empty"),
                       ([0.5], "integers")):
        with pytest.raises(jaxface.JaxfaceError, match=match):
            export(tmp_path / "r.h5", "obj", tmp_path / "bad", frames=bad)
    with pytest.raises(jaxface.JaxfaceError, match="only the obj and vtk series"):
        export(tmp_path / "r.h5", "pc2", tmp_path / "r.pc2", frames=[1])
    assert main(["export", str(tmp_path / "r.h5"), "--format", "mdd", "-o",
                 str(tmp_path / "r.mdd"), "--frames", "0:2"]) == 2
    assert not (tmp_path / "bad").exists() and not (tmp_path / "r.mdd").exists()


def test_export_errors(result, tmp_path, capsys):
    with pytest.raises(ValueError, match="unknown export format 'fbx'"):
        export(result, "fbx", tmp_path / "x.fbx")
    with pytest.raises(ValueError, match="cannot write to|does not exist|cannot create"):
        export(result, "pc2", "/proc/nope/x.pc2")
    import h5py

    with h5py.File(tmp_path / "noanim.h5", "w") as f:
        f.attrs["format"] = "jaxface"
        f.attrs["version"] = 1
        f.attrs["units"] = "cm"
        f.attrs["fps"] = 60.0
    assert main(["export", str(tmp_path / "noanim.h5"), "--format", "pc2", "-o",
                 str(tmp_path / "x.pc2")]) == 2
    assert "/mesh/vertices is missing" in capsys.readouterr().err


def _missing_consumers() -> str:
    """What of Blender, node and the npm gltf-validator is not installed ('' when all are)."""
    val = os.path.join(ROOT, ".ci", "node", "node_modules", "gltf-validator")
    gone = [what for what, ok in (("Blender", shutil.which("blender")),
                                  ("node", shutil.which("node")),
                                  ("the npm gltf-validator", os.path.isdir(val))) if not ok]
    return " and ".join(gone)


def test_usd_import_in_blender_4(result, tmp_path):
    """Blender 4.2's USD importer (the PyPI bpy that .ci/run installs in .ci/bpy), set up by
    scripts/blender_import.py: the take's rate and range, metres, every sampled vertex."""
    bpy = os.path.join(ROOT, ".ci", "bpy", "bin", "python")
    if not os.path.exists(bpy):
        pytest.skip("no .ci/bpy (the PyPI bpy module; .ci/run installs it)")
    P, fps = _frames(result)
    usd = tmp_path / "t.usd"
    export(result, "usd", usd)
    frames = [0, P.shape[0] // 2, P.shape[0] - 1]
    P[frames].astype("<f4").tofile(tmp_path / "e.f32")
    with jaxface.open_result(result) as r:
        to_m = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[r.units]
    p = subprocess.run([bpy, os.path.join(ROOT, "scripts", "usd_check.py"), str(usd),
                        str(tmp_path / "e.f32"), ",".join(map(str, frames)), str(fps),
                        repr(to_m)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and "USD CHECK OK" in p.stdout, p.stdout + p.stderr[-2000:]
    assert f"scene {fps:g} fps, frames 0-{P.shape[0] - 1}" in p.stdout


@pytest.mark.skipif(bool(_missing_consumers()),
                    reason=f"{_missing_consumers()} not installed (.ci/run installs them)")
def test_blender_and_gltf_validator_read_the_exports(result, tmp_path):
    p = subprocess.run(["python", os.path.join(ROOT, "scripts", "check_exports.py"),
                        str(result), str(tmp_path)], capture_output=True, text=True,
                       env={**os.environ, "PATH": os.path.dirname(os.sys.executable) + ":" +
                            os.environ.get("PATH", "")})
    out = p.stdout + p.stderr
    assert p.returncode == 0, out[-3000:]
    assert "PC2: max |blender - jaxface| over" in out and "BLENDER CHECK OK" in out
    assert "0 errors, 0 warnings" in out  # the Khronos validator
    lines = [ln for ln in out.splitlines() if ln.startswith(("PC2:", "MDD:"))]
    for ln in lines:
        assert float(ln.rsplit("=", 1)[1]) < 1e-5
    # what scripts/blender_import.py sets up: the take's rate over frames 0..T-1, in metres
    with jaxface.open_result(result) as r:
        T, fps = r.vertices.shape[0], r.fps
    for fmt in ("PC2", "MDD", "glTF"):
        ln = next(ln for ln in out.splitlines() if ln.startswith(f"{fmt} via blender_import"))
        assert f"scene {fps:g} fps, frames 0-{T - 1}" in ln, ln
    assert "glTF shading: 100% of the polygons smooth" in out
    if os.path.exists(os.path.join(ROOT, ".ci", "bpy", "bin", "python")):
        assert "USD CHECK OK" in out, out[-3000:]
        ln = next(ln for ln in out.splitlines() if ln.startswith("USD: Blender"))
        assert f"scene {fps:g} fps, frames 0-{T - 1}" in ln, ln


def test_inspection_scripts(tmp_path):
    """scripts/ keeps small inspection tools built on the same functions; they run."""
    take = jaxface.Take(np.random.default_rng(0).normal(size=(30, 5, 3)).astype(np.float32),
                        tuple("ABCDE"), 60.0, "mm")
    m = take.markers.copy()
    m[5:9, 1] = np.nan
    jaxface.io.save_take(tmp_path / "t.trc", jaxface.Take(m, take.names, 60.0, "mm"))
    runs = [["plot_trajectories.py", str(tmp_path / "t.trc"), "-o", str(tmp_path / "p.png")]]
    if RENDER_PROBLEM is None:  # compare_methods renders with PyVista
        runs.append(["compare_methods.py", "-o", str(tmp_path / "c.png"), "--methods",
                     "rbf,surface"])
    import contextlib
    import importlib.util
    import io

    for args in runs:  # its main(), in this process (start-up and compiled code shared)
        spec = importlib.util.spec_from_file_location(
            "script_" + args[0][:-3], os.path.join(ROOT, "scripts", args[0]))
        script = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(script)
        with contextlib.redirect_stdout(io.StringIO()):
            assert script.main(args[1:]) in (None, 0)
    import imageio.v2 as imageio

    for r in runs:  # pictures, not blank canvases
        assert imageio.imread(r[r.index("-o") + 1])[..., :3].std() > 10


def test_failed_export_or_convert_leaves_no_file(result, tmp_path, monkeypatch):
    """A writer that fails half-way leaves neither the target nor a temporary file."""
    import jaxface.io.export as ex

    def broken(src, path, *a, **k):
        target = os.path.join(path, "frame_00000.obj") if os.path.isdir(path) else path
        with open(target, "wb") as fh:
            fh.write(b"half")
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(ex, "write_pc2", broken)
    with pytest.raises(OSError, match="disk full"):
        export(result, "pc2", tmp_path / "a.pc2")
    monkeypatch.setattr(ex, "write_obj_sequence", broken)
    with pytest.raises(OSError, match="disk full"):
        export(result, "obj", tmp_path / "seq")
    import jaxface.io.trc as trc

    def broken_trc(path, take, **k):
        broken(None, path)

    monkeypatch.setattr(trc, "write_trc", broken_trc)
    take = jaxface.Take(np.zeros((2, 1, 3), np.float32), ("A",), 60.0, "mm")
    with pytest.raises(OSError, match="disk full"):
        jaxface.io.save_take(tmp_path / "t.trc", take)
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "seq" or any(p.iterdir())]
    assert leftovers == [], leftovers


@pytest.mark.parametrize("ext", [".usd", ".usda"])
def test_usd_carries_its_own_speed_scale_and_axis(result, tmp_path, ext):
    """The USD export read back with usd-core: every frame a time sample (time code = frame),
    the take's rate, metres per mesh unit, Y up, normals, the rest mesh's topology."""
    pxr = pytest.importorskip("pxr", reason="usd-core not installed")
    from pxr import Usd, UsdGeom

    P, fps = _frames(result)
    out = tmp_path / f"take{ext}"
    assert main(["export", str(result), "--format", "usd", "-o", str(out)]) == 0
    st = Usd.Stage.Open(str(out))
    assert st.GetTimeCodesPerSecond() == fps and st.GetFramesPerSecond() == fps
    assert (st.GetStartTimeCode(), st.GetEndTimeCode()) == (0.0, P.shape[0] - 1)
    assert UsdGeom.GetStageUpAxis(st) == "Y"
    with jaxface.open_result(result) as r:
        units, faces = r.units, r.faces[()]
    assert UsdGeom.GetStageMetersPerUnit(st) == {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[units]
    m = UsdGeom.Mesh(st.GetPrimAtPath("/jaxface/face"))
    pts = m.GetPointsAttr()
    assert pts.GetTimeSamples() == [float(t) for t in range(P.shape[0])]
    for t in (0, P.shape[0] // 2, P.shape[0] - 1):
        np.testing.assert_array_equal(np.array(pts.Get(t), np.float32), P[t])
        n = np.array(m.GetNormalsAttr().Get(t))
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert m.GetNormalsInterpolation() == "vertex"
    counts = np.array(m.GetFaceVertexCountsAttr().Get())
    np.testing.assert_array_equal(counts, (faces >= 0).sum(1))
    np.testing.assert_array_equal(np.array(m.GetFaceVertexIndicesAttr().Get()),
                                  faces[faces >= 0])
    del pxr


def test_export_check_skips_what_is_not_installed(result, tmp_path):
    """A consumer that is not installed is skipped with a line naming it; the check passes
    unless --strict."""
    gone = str(tmp_path / "nothing")
    cmd = [os.sys.executable, os.path.join(ROOT, "scripts", "check_exports.py"), str(result),
           str(tmp_path / "out"), "--blender", gone, "--bpy", gone, "--validator", gone]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    skipped = [ln for ln in p.stdout.splitlines() if ln.startswith("skipped: ")]
    assert len(skipped) == 3, p.stdout
    assert "Blender" in skipped[0] and "bpy" in skipped[1] and (
        "gltf-validator" in skipped[2] or "node" in skipped[2])
    assert "EXPORT CHECK OK (3 consumer(s) not installed, skipped)" in p.stdout
    assert (tmp_path / "out" / "take.glb").is_file()
    p = subprocess.run(cmd + ["--strict"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 1 and "skipped: " in p.stdout


def test_skip_reason_names_what_is_missing(monkeypatch):
    monkeypatch.setattr(shutil, "which", lambda n: "/usr/bin/blender" if n == "blender" else None)
    missing = _missing_consumers()
    assert "Blender" not in missing and missing.startswith("node")
    monkeypatch.setattr(shutil, "which", lambda n: None)
    assert _missing_consumers().startswith("Blender and node")


def test_obj_mesh_message_speaks_of_one_mesh(result, tmp_path, capsys):
    from jaxface.cli import main

    assert main(["export", str(result), "--format", "obj-mesh", "-o",
                 str(tmp_path / "m.obj")]) == 0
    out = capsys.readouterr().out
    assert "obj-mesh, the rest mesh, " in out and "frames" not in out
    assert main(["export", str(result), "--format", "pc2", "-o", str(tmp_path / "m.pc2")]) == 0
    assert "40 frames x " in capsys.readouterr().out
