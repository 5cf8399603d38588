import json

import numpy as np

import jaxface
from jaxface.cli import main
from jaxface.face.mesh import save_obj
from jaxface.io.trc import write_trc


def test_demo_runs(tmp_path, capsys):
    out = tmp_path / "demo.h5"
    assert main(["demo", "-o", str(out), "--frames", "90", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "error vs ground truth: mean" in text and out.exists()
    with jaxface.open_result(out) as r:
        assert r.vertices.shape[0] == 90
    assert main(["info", str(out)]) == 0
    assert "/animation/vertices: (90," in capsys.readouterr().out


def test_reconstruct_cli_matches_api(tmp_path, demo, capsys):
    """The command's defaults are the API's (the surface method, the far field)."""
    save_obj(tmp_path / "face.obj", demo.mesh.vertices, demo.mesh.faces)
    (tmp_path / "rig.json").write_text(json.dumps(demo.rig.to_dict()))
    write_trc(tmp_path / "take.trc", demo.take)
    out = tmp_path / "o.h5"
    rc = main(["reconstruct", str(tmp_path / "take.trc"), "--mesh", str(tmp_path / "face.obj"),
               "--rig", str(tmp_path / "rig.json"), "-o", str(out), "--no-progress"])
    assert rc == 0
    said = capsys.readouterr().out
    assert f"120 frames x {demo.mesh.n_vertices} vertices, method surface" in said
    api = jaxface.Reconstructor(demo.mesh, demo.rig)
    assert api.op.method == "surface" and api.params["far_field_mm"] == 75.0
    with jaxface.open_result(out) as r:
        np.testing.assert_allclose(r.vertices[()], api.reconstruct(demo.take), atol=1e-5)


def test_cli_errors_are_clear(tmp_path, capsys):
    (tmp_path / "bad.trc").write_text("garbage\n")
    rc = main(["reconstruct", str(tmp_path / "bad.trc"), "--mesh", "nope.obj", "--rig", "r.json",
               "-o", str(tmp_path / "o.h5")])
    assert rc == 2
    assert "mesh: file not found: nope.obj" in capsys.readouterr().err
    assert main(["info", str(tmp_path / "bad.trc")]) == 2  # read as the take it claims to be
    assert "not a TRC file" in capsys.readouterr().err
    (tmp_path / "bad.h5").write_text("garbage\n")
    assert main(["info", str(tmp_path / "bad.h5")]) == 2
    assert "not a readable HDF5 file" in capsys.readouterr().err


def test_info_on_a_take_and_report_on_a_take(tmp_path, demo, capsys):
    write_trc(tmp_path / "t.trc", demo.take)
    assert main(["info", str(tmp_path / "t.trc")]) == 0
    out = capsys.readouterr().out
    assert "take (trc), 120 frames x 60 markers, 60 fps (2.00 s), mm" in out
    assert main(["report", str(tmp_path / "t.trc"), "-o", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert "expected a jaxface result (.h5, written by reconstruct" in err and "HDF5" not in err


def test_installed_command_persists_compiled_code(tmp_path):
    """The command (argv from the shell) keeps compiled XLA code in a cache directory, so a
    second run skips the compile; JAXFACE_XLA_CACHE=0 turns it off."""
    import os
    import subprocess
    import sys

    cache = tmp_path / "xla"
    env = dict(os.environ, JAXFACE_XLA_CACHE=str(cache))
    cmd = [sys.executable, "-m", "jaxface.cli", "demo", "-o", str(tmp_path / "d.h5"),
           "--frames", "60", "--no-progress", "--method", "rbf"]  # rbf: the quickest build
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert cache.is_dir() and any(cache.iterdir())
    env["JAXFACE_XLA_CACHE"] = "0"
    off = tmp_path / "off"
    env["XDG_CACHE_HOME"] = str(off)
    # the switch itself (the command's own call of it, without a second demo's compile)
    r = subprocess.run([sys.executable, "-c", "from jaxface.cli import enable_compile_cache\n"
                        "print('CACHE', enable_compile_cache())"], env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and "CACHE None" in r.stdout, r.stderr
    assert not (off / "jaxface" / "xla").exists()
