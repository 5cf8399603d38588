"""The command line as a newcomer meets it: a fast start, complete plain-text help, messages in
the CLI's own words, quiet pipes, and the demo's inputs to try every command on."""

import argparse
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

import jaxface
from jaxface.cli import _cli_words, build_parser, main
from jaxface.registry import EXPORT_FORMATS, KERNELS, METHODS, TAKE_FORMATS

RUN = [sys.executable, "-c"]


def _child(code: str, cwd=None) -> subprocess.CompletedProcess:
    env = {**os.environ}
    return subprocess.run(RUN + [code], capture_output=True, text=True, cwd=cwd, env=env,
                          timeout=240)


def _parsers():
    """(name, parser) of every command and subcommand."""
    ap = build_parser()
    out = [("jaxface", ap)]
    todo = [("jaxface", ap)]
    while todo:
        name, p = todo.pop()
        for act in p._actions:
            if isinstance(act, argparse._SubParsersAction):
                for sub, sp in act.choices.items():
                    out.append((f"{name} {sub}", sp))
                    todo.append((f"{name} {sub}", sp))
    return out


def test_help_imports_nothing_heavy():
    r = _child("import sys\nfrom jaxface.cli import main\n"
               "for argv in (['--help'], ['reconstruct', '--help'], []):\n"
               "    assert main(argv) == 0\n"
               "heavy = sorted(m for m in ('numpy', 'scipy', 'jax', 'h5py', 'pyvista') "
               "if m in sys.modules)\n"
               "print('HEAVY', heavy)")
    assert r.returncode == 0, r.stderr
    assert "HEAVY []" in r.stdout


def test_commands_that_do_not_compute_do_not_import_jax(tmp_path):
    assert main(["demo", "-o", str(tmp_path / "d.h5"), "--frames", "40", "--no-progress",
                 "--out-dir", str(tmp_path / "in")]) == 0
    code = f"""
import os, sys
os.chdir({str(tmp_path)!r})
from jaxface.cli import main
runs = [["info", "d.h5"], ["info", "in/truth.h5"],
        ["convert", "in/take.trc", "t.csv"], ["convert", "t.csv", "t.h5"],
        ["export", "d.h5", "--format", "pc2", "-o", "d.pc2"],
        ["export", "d.h5", "--format", "gltf", "-o", "d.glb"],
        ["export", "d.h5", "--format", "obj", "-o", "frames"],
        ["evaluate", "d.h5", "--truth", "in/truth.h5"]]
for argv in runs:
    assert main(argv) == 0, argv
    assert "jax" not in sys.modules, argv
    assert "jaxtyping" not in sys.modules, argv  # 0.2 s of start-up for annotations only
print("NOJAX")
"""
    r = _child(code)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "NOJAX" in r.stdout


def test_every_option_has_plain_help():
    for name, p in _parsers():
        text = p.format_help()
        assert "``" not in text and ":mod:" not in text, name
        for act in p._actions:
            if isinstance(act, argparse._SubParsersAction):
                for choice in act._choices_actions:
                    assert choice.help, f"{name} {choice.dest}: no help"
                continue
            assert act.help, f"{name} {act.option_strings or act.dest}: no help"
        if name != "jaxface":
            assert "example:" in text, name


def test_help_lists_the_registries():
    text = {n: p.format_help().replace("\n", " ") for n, p in _parsers()}
    for m in METHODS:
        assert m in text["jaxface reconstruct"]
    for k in KERNELS:
        assert k in text["jaxface reconstruct"]
    for ext in TAKE_FORMATS:
        if ext != ".hdf5":
            assert ext in text["jaxface reconstruct"] and ext in text["jaxface convert"]
    for fmt in EXPORT_FORMATS:
        assert fmt in text["jaxface export"]
    assert sorted(METHODS) == jaxface.available_methods()
    assert list(KERNELS) == list(jaxface.KERNELS)


def test_bare_commands_print_their_help(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "Start with 'jaxface demo'" in out and "reconstruct" in out
    assert main(["rig"]) == 0
    assert "fit a marker rig" in capsys.readouterr().out


def test_unknown_method_lists_the_choices(capsys):
    assert main(["reconstruct", "t.trc", "--mesh", "m.obj", "--rig", "r.json", "-o", "o.h5",
                 "--method", "magic"]) == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'magic'" in err and "surface" in err


def test_unknown_kernel_is_refused_before_anything_is_read(capsys):
    assert main(["reconstruct", "t.trc", "--mesh", "m.obj", "--rig", "r.json", "-o", "o.h5",
                 "--kernel", "magic"]) == 2
    err = capsys.readouterr().err
    assert "argument --kernel: unknown kernel 'magic'" in err and "wendland_c2" in err
    from jaxface.deform.kernels import get_kernel
    from jaxface.registry import KERNEL_ALIASES

    for alias, name in KERNEL_ALIASES.items():  # every alias the parser lets through builds
        assert get_kernel(alias).name == name


def test_messages_name_the_flags():
    p = dict(_parsers())["jaxface reconstruct"]
    assert _cli_words(ValueError("smoothing: expected >= 0"), p) == "--smoothing: expected >= 0"
    assert _cli_words(ValueError("take: file not found"), p) == "take: file not found"
    assert (_cli_words(ValueError("x.csv: CSV has no units; pass units='mm' (or cm, m)"), p)
            == "x.csv: CSV has no units; use --units mm (or cm, m)")
    assert _cli_words(ValueError("no FREQUENCY; pass fps="), p) == "no FREQUENCY; use --fps"


def test_cli_errors_use_flags(tmp_path, capsys):
    (tmp_path / "t.csv").write_text("Frame,Time,A_X,A_Y,A_Z\n0,0,1,2,3\n1,0.01,1,2,3\n")
    assert main(["convert", str(tmp_path / "t.csv"), str(tmp_path / "t.trc")]) == 2
    assert "use --units mm (or cm, m)" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "t.csv"), str(tmp_path / "t.trc"),
                 "--units", "furlong"]) == 2
    err = capsys.readouterr().err
    assert "error: --units: unknown unit 'furlong'" in err and "t.csv" not in err
    assert main(["convert", str(tmp_path / "t.csv"), str(tmp_path / "t.trc"), "--units", "mm"
                 ]) == 0
    capsys.readouterr()
    assert main(["render", str(tmp_path / "t.trc"), "-o", str(tmp_path / "no" / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "Errno" not in err and "folder does not exist" in err


def test_a_closed_pipe_is_quiet(tmp_path):
    assert main(["demo", "-o", str(tmp_path / "d.h5"), "--frames", "30", "--no-progress"]) == 0
    p = subprocess.Popen([sys.executable, "-m", "jaxface.cli", "info", str(tmp_path / "d.h5")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader is gone before the command writes
    err = p.stderr.read()
    p.stderr.close()
    p.wait(timeout=120)
    assert err == b"", err
    assert p.returncode == 141


def test_units_override_is_a_relabel_with_a_note(tmp_path, capsys):
    take = jaxface.Take(np.ones((3, 1, 3), np.float32), ("A",), 100.0, "mm")
    from jaxface.io.trc import write_trc

    write_trc(tmp_path / "t.trc", take)
    assert main(["convert", str(tmp_path / "t.trc"), str(tmp_path / "c.h5"), "--units", "cm"
                 ]) == 0
    out = capsys.readouterr().out
    assert "--units: the file says mm, its numbers are read as cm (not converted)" in out
    back = jaxface.load_take(tmp_path / "c.h5")
    assert back.units == "cm" and np.allclose(back.markers, 1.0)


def test_convert_keeps_units_and_says_who_wrote_it(tmp_path, capsys):
    take = jaxface.Take(np.arange(18, dtype=np.float32).reshape(3, 2, 3), ("A", "B"), 50.0, "cm")
    from jaxface.io.csv import write_csv

    write_csv(tmp_path / "t.csv", take)
    head = (tmp_path / "t.csv").read_text().splitlines()
    assert head[0].startswith("Frame,Time (s),A_X (cm),A_Y (cm)") and head[1].startswith("0,")
    assert main(["convert", str(tmp_path / "t.csv"), str(tmp_path / "t.h5")]) == 0
    back = jaxface.load_take(tmp_path / "t.h5")
    assert back.units == "cm" and back.fps == 50.0
    np.testing.assert_array_equal(back.markers, take.markers)
    capsys.readouterr()
    assert main(["info", str(tmp_path / "t.h5")]) == 0
    assert f"written by jaxface {jaxface.__version__}" in capsys.readouterr().out
    (tmp_path / "m.csv").write_text("Time,A_X (mm),A_Y (cm),A_Z (mm)\n0,1,2,3\n0.1,1,2,3\n")
    with pytest.raises(jaxface.FileFormatError, match="different units: cm, mm"):
        jaxface.load_take(tmp_path / "m.csv")


def test_demo_out_dir_gives_inputs_for_every_command(tmp_path, capsys):
    d = tmp_path / "demo"
    assert main(["demo", "-o", str(d / "result.h5"), "--out-dir", str(d), "--frames", "60",
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    for name in ("mesh.obj", "rig.json", "take.trc", "truth.h5"):
        assert (d / name).is_file() and str(d / name) in out
    mesh = jaxface.load_mesh(d / "mesh.obj")
    rig = jaxface.load_rig(d / "rig.json", mesh)
    take = jaxface.load_take(d / "take.trc")
    assert take.n_frames == 60 and rig.n_markers == take.n_markers
    with jaxface.open_result(d / "truth.h5") as t, jaxface.open_result(d / "result.h5") as r:
        assert t.vertices.shape == r.vertices.shape
        np.testing.assert_allclose(t.vertices[0], mesh.vertices, atol=1e-5)  # frame 0: neutral
        assert float(np.abs(t.vertices[()] - r.vertices[()]).max()) < 3.0  # cm: same motion
    assert main(["reconstruct", str(d / "take.trc"), "--mesh", str(d / "mesh.obj"), "--rig",
                 str(d / "rig.json"), "-o", str(d / "again.h5"), "--no-progress"]) == 0
    with h5py.File(d / "again.h5") as a, h5py.File(d / "result.h5") as b:
        # the TRC holds the take to 5 decimals of a mm: the same reconstruction
        np.testing.assert_allclose(a["animation/vertices"][()], b["animation/vertices"][()],
                                   atol=2e-4)
    capsys.readouterr()
    assert main(["evaluate", str(d / "again.h5"), "--truth", str(d / "truth.h5")]) == 0
    assert "| covered (<= 15 mm from a marker) |" in capsys.readouterr().out


def test_verbose_prints_the_phases(tmp_path, capsys):
    d = tmp_path / "demo"
    assert main(["demo", "-o", str(d / "r.h5"), "--out-dir", str(d), "--frames", "40",
                 "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["reconstruct", str(d / "take.trc"), "--mesh", str(d / "mesh.obj"), "--rig",
                 str(d / "rig.json"), "-o", str(d / "o.h5"), "--no-progress", "--stabilize",
                 "auto", "-v"]) == 0
    out = capsys.readouterr().out
    rows = {ln.split()[0]: float(ln.split()[1]) for ln in out.splitlines()
            if ln.startswith("  ") and len(ln.split()) >= 3 and ln.split()[2] == "s"}
    for name in ("start", "read", "stabilize", "build", "prepare", "apply", "write", "wall"):
        assert name in rows, (name, out)
    parts = sum(v for k, v in rows.items() if k != "wall")
    assert abs(parts - rows["wall"]) < 0.01 + 0.01 * rows["wall"]  # the phases add up


def test_no_command_overwrites_its_input_or_writes_the_wrong_extension(tmp_path, capsys):
    """Every command that writes refuses an output that is one of its inputs (by inode: a hard
    or symbolic link too) and an extension that does not fit; the input is left untouched."""
    d = tmp_path / "in"
    r = tmp_path / "r.h5"
    assert main(["demo", "-o", str(r), "--frames", "30", "--out-dir", str(d), "--no-progress"
                 ]) == 0
    os.link(d / "take.trc", tmp_path / "hard.h5")
    os.symlink(r, tmp_path / "soft.pc2")
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "frame_00000.obj").write_bytes(r.read_bytes())  # a result named so
    rig, mesh, take = str(d / "rig.json"), str(d / "mesh.obj"), str(d / "take.trc")
    rec = ["reconstruct", take, "--mesh", mesh, "--rig", rig, "--no-progress", "-o"]
    cases = [
        (rec + [str(tmp_path / "hard.h5")], "is the take"),
        (rec + [str(tmp_path / "o.trc")], "expected .h5 or .hdf5"),
        (["export", str(r), "--format", "pc2", "-o", str(r)], "expected .pc2"),
        (["export", str(r), "--format", "pc2", "-o", str(tmp_path / "soft.pc2")], "is the result"),
        (["export", str(r), "--format", "gltf", "-o", str(tmp_path / "face.obj")],
         "expected .glb"),
        (["export", str(tmp_path / "frames" / "frame_00000.obj"), "--format", "obj", "-o",
          str(tmp_path / "frames")], "under a name that is written there"),
        (["convert", take, take], "is the input"),
        (["convert", take, str(tmp_path / "x.obj")], "expected .trc or .c3d or .csv"),
        (["render", str(r), "-o", str(r)], "expected .png or .mp4 or .gif"),
        (["report", str(r), "-o", str(tmp_path / "r.png")], "expected .html"),
        (["evaluate", str(r), "--truth", str(d / "truth.h5"), "--json", str(d / "truth.h5")],
         "expected .json"),
        (["rig", "fit", "--mesh", mesh, "--take", take, "--landmarks", rig, "-o", rig],
         "is the landmarks"),
        (["regions", "--mesh", mesh, "--rig", rig, "-o", rig], "is the rig"),
        (["synth", "--blendshapes", "demo", "--layout", "demo", "-o", str(r)], None),
        (["demo", "-o", str(tmp_path / "x.h5"), "--out-dir", str(tmp_path), "--frames", "5"],
         None),
    ]
    before = {p: p.read_bytes() for p in (r, d / "take.trc", d / "rig.json", d / "truth.h5")}
    for argv, msg in cases:
        rc = main(argv)
        err = capsys.readouterr().err
        if msg is None:  # allowed: synth writes its own truth file, demo an unrelated folder
            assert rc == 0, (argv, err)
            continue
        assert rc == 2 and msg in err, (argv, err)
        assert err.count("\n") == 1, err
    for p, data in before.items():
        if p != r:  # synth was allowed to write r.h5 (an output, not its input)
            assert p.read_bytes() == data, p
    from jaxface.io.export import export

    with pytest.raises(jaxface.JaxfaceError, match="is the result being exported"):
        export(tmp_path / "soft.pc2", "pc2", r)


def test_hdf5_stores_raw_and_stabilised_markers_as_documented(tmp_path):
    """docs/hdf5-layout.md, read with plain h5py: /take/markers is the stabilised take,
    /take/raw_markers the take as read, and raw = markers R^T + t."""
    from jaxface.io.trc import write_trc

    d = tmp_path / "in"
    assert main(["demo", "-o", str(tmp_path / "d.h5"), "--frames", "60", "--out-dir", str(d),
                 "--no-progress"]) == 0
    take = jaxface.load_take(d / "take.trc")
    rng = np.random.default_rng(3)
    ang = np.radians(4.0) * np.sin(np.linspace(0, 3, take.n_frames))
    R = np.stack([[[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
                  for a in ang])
    tr = rng.normal(0, 5.0, (take.n_frames, 3)).cumsum(0) * 0.2
    moved = np.einsum("tij,tmj->tmi", R, take.markers.astype(np.float64)) + tr[:, None]
    write_trc(tmp_path / "moved.trc", jaxface.Take(moved.astype(np.float32), take.names,
                                                   take.fps, take.units))
    out = tmp_path / "o.h5"
    assert main(["reconstruct", str(tmp_path / "moved.trc"), "--mesh", str(d / "mesh.obj"),
                 "--rig", str(d / "rig.json"), "-o", str(out), "--stabilize",
                 "ForeHead_L,ForeHead_R,ForeHead_M,Temple_L,Temple_R", "--no-progress"]) == 0
    with h5py.File(out) as f:
        g = f["take"]
        assert g.attrs["units"] == f.attrs["units"] == "cm"
        raw, stab = g["raw_markers"][()].astype(np.float64), g["markers"][()].astype(np.float64)
        Rf, tf = g["head_rotation"][()].astype(np.float64), g["head_translation"][()]
    # the raw markers are the file's, in mesh units (cm) and rig order
    np.testing.assert_allclose(raw, moved / 10.0, atol=2e-5)
    np.testing.assert_allclose(np.einsum("tmj,tij->tmi", stab, Rf) + tf[:, None], raw,
                               atol=1e-4)
    assert np.abs(raw - stab).max() > 0.5  # stabilisation changed them
    # without preprocessing nothing is stored twice
    plain = tmp_path / "p.h5"
    assert main(["reconstruct", str(d / "take.trc"), "--mesh", str(d / "mesh.obj"), "--rig",
                 str(d / "rig.json"), "-o", str(plain), "--no-progress"]) == 0
    with h5py.File(plain) as f:
        assert "take/raw_markers" not in f and "take/head_rotation" not in f
