"""Solves in batch manifests: a [solve] table for every take, per-take tables and opt-outs,
the same weights as `jaxface solve`, curves beside the results, resume, reports, errors."""

import json

import h5py
import numpy as np
import pytest

import jaxface
from jaxface.batch.runner import load_manifest, run_batch
from jaxface.face.mesh import save_obj
from jaxface.io import save_take
from jaxface.solve.blendshapes import synthesize

SOLVE_TOML = '''mesh = "face.obj"
rig = "rig.json"
takes = ["takes/*.trc"]
report = false
[defaults]
stabilize = "auto"
[solve]
blendshapes = "demo"
names = "arkit"
curves = true
livelink = true
ranges = {jawOpen = [0, 1.5]}
[overrides.t1]
solve = {smooth = 5.0, livelink = false}
[overrides.t2]
solve = false
'''


@pytest.fixture(scope="module")
def day(tmp_path_factory, model, rig):
    d = tmp_path_factory.mktemp("solveday")
    save_obj(d / "face.obj", model.mesh.vertices, model.mesh.faces)
    (d / "rig.json").write_text(json.dumps(rig.to_dict()))
    (d / "takes").mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        T = 50 + 10 * i
        W = np.zeros((T, len(model.names)), np.float32)
        W[:, i % len(model.names)] = np.sin(np.linspace(0, np.pi, T)) ** 2
        W[:, (i + 1) % len(model.names)] = rng.uniform(0, 0.3) * np.sin(np.linspace(0, 3, T))
        st = synthesize(model, rig, np.clip(W, 0, 1), fps=60.0, noise_mm=0.05, head_deg=4.0,
                        head_mm=3.0, seed=i)
        save_take(d / "takes" / f"t{i}.trc", st.take)
    (d / "m.toml").write_text(SOLVE_TOML)
    return d


def test_manifest_solve_tables(day):
    m = load_manifest(day / "m.toml")
    assert m.solve["blendshapes"] == "demo" and m.solve["ranges"] == {"jawOpen": [0, 1.5]}
    assert m.jobs[1].options["solve"]["smooth"] == 5.0
    assert m.jobs[1].options["solve"]["names"] == "arkit"  # over the [solve] table
    assert m.jobs[2].options["solve"] is False


@pytest.mark.parametrize("text, msg", [
    ('rig = "rig.json"\ntakes = ["takes/t0.trc"]\n[solve]\nnames = "arkit"\n',
     r"\[solve\] needs 'blendshapes'"),
    ('rig = "rig.json"\ntakes = ["takes/t0.trc"]\n[solve]\nblendshapes = "demo"\nspeed = 2\n',
     r"solve: unknown option\(s\) \['speed'\]"),
    ('rig = "rig.json"\ntakes = ["takes/t0.trc"]\n[solve]\nblendshapes = "demo"\n'
     'residual = "magic"\n', "residual: expected one of"),
    ('rig = "rig.json"\ntakes = ["takes/t0.trc"]\n[solve]\nblendshapes = "demo"\n'
     'ranges = {jawOpen = [1, 0]}\n', "ranges: expected"),
    ('rig = "rig.json"\ntakes = ["takes/t0.trc"]\n[solve]\nblendshapes = "nope.npz"\n',
     "blendshapes file not found"),
    ('rig = "rig.json"\ntakes = ["takes/t0.trc"]\n[solve]\nblendshapes = "demo"\n'
     '[overrides.t0]\nsolve = false\n', "take 't0' is reconstructed, which needs 'mesh'"),
    ('mesh = "face.obj"\nrig = "rig.json"\ntakes = ["takes/t0.trc"]\n[overrides.t0]\n'
     'solve = true\n', r"solve = true needs a \[solve\] table"),
    ('mesh = "face.obj"\nrig = "rig.json"\ntakes = ["takes/t0.trc"]\n[overrides.t0]\n'
     'solve = "yes"\n', "solve: expected true, false or a table"),
])
def test_manifest_solve_errors(day, text, msg):
    bad = day / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ValueError, match=msg):
        load_manifest(bad)


def test_batch_solves_resume_and_match_the_command(day, tmp_path, capsys):
    from jaxface.cli import main

    out = tmp_path / "out"
    s = run_batch(day / "m.toml", out, workers=1, progress=False)
    assert s["done"] == 3 and s["failed"] == 0, s
    by = {r["take"]: r for r in s["takes"]}
    assert by["t0"]["solve"]["shapes"] == 4 and "solve" not in by["t2"]
    with h5py.File(out / "t2.h5") as f:
        assert "solve/weights" not in f  # solve = false: reconstructed
    with h5py.File(out / "t1.h5") as f:
        assert json.loads(f["animation/vertices"].attrs["params"])["smooth"] == 5.0
    # t0: the same weights as `jaxface solve` with the same options
    assert main(["solve", str(day / "takes" / "t0.trc"), "--blendshapes", "demo", "--rig",
                 str(day / "rig.json"), "--mesh", str(day / "face.obj"), "-o",
                 str(tmp_path / "cli.h5"), "--stabilize", "auto", "--range", "jawOpen=0:1.5",
                 "--no-progress"]) == 0
    capsys.readouterr()
    with h5py.File(out / "t0.h5") as a, h5py.File(tmp_path / "cli.h5") as b:
        np.testing.assert_allclose(a["solve/weights"][()], b["solve/weights"][()], atol=1e-5)
        assert "take/head_rotation_mesh" in a
    # the curves beside the results; t1 asked for no Live Link file
    ll = jaxface.load_curves(out / "t0_livelink.csv")
    assert ll.format == "livelink" and np.abs(ll.head).max() > np.radians(1)
    assert jaxface.load_curves(out / "t1.csv").names[0] == "eyeBlinkLeft"
    assert not (out / "t1_livelink.csv").exists() and not (out / "t2.csv").exists()
    # a second run skips everything (curves deleted since are written again from the
    # results); a changed [solve] table redoes the solves
    before = (out / "t0_livelink.csv").read_text()
    (out / "t0_livelink.csv").unlink()
    s2 = run_batch(day / "m.toml", out, workers=1, progress=False)
    assert s2["skipped"] == 3 and (out / "t0_livelink.csv").read_text() == before
    m2 = day / "m2.toml"
    m2.write_text(SOLVE_TOML.replace("names = \"arkit\"", "names = \"arkit\"\nsparsity = 1.0"))
    s3 = run_batch(m2, out, workers=1, progress=False)
    assert {r["take"]: r["status"] for r in s3["takes"]} == {"t0": "done", "t1": "done",
                                                              "t2": "done"}


def test_batch_solve_reports_and_index(day, tmp_path):
    """With reports: each solve gets its page (with the solve's section) and the index."""
    text = SOLVE_TOML.replace("report = false\n", "").replace('takes = ["takes/*.trc"]',
                                                              'takes = ["takes/t0.trc"]')
    text = text[:text.index("[overrides.t1]")]
    (day / "r.toml").write_text(text)
    s = run_batch(day / "r.toml", tmp_path / "o", workers=1, progress=False)
    assert s["done"] == 1 and "report_error" not in s["takes"][0], s["takes"][0]
    page = (tmp_path / "o" / "t0.html").read_text()
    assert "<h2>Blendshape weights</h2>" in page and "The weights miss the markers" in page
    assert "t0" in (tmp_path / "o" / "index.html").read_text()
