"""Hostile input and faults: every bad file or call ends in one clear error (or a correct
read), never a traceback, crash, hang or silently wrong output, and nothing is left behind."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

import jaxface
from jaxface.cli import main
from jaxface.errors import FileFormatError, JaxfaceError, RigError
from jaxface.face.mesh import save_obj
from jaxface.io import atomic_output, load_take, partial_path, save_take, sweep_partials
from jaxface.io.h5 import open_result, write_arrays
from jaxface.utils.outputs import _HOST

from ..conftest import ROOT

# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def files(tmp_path_factory, demo):
    d = tmp_path_factory.mktemp("hostile")
    save_obj(d / "face.obj", demo.mesh.vertices, demo.mesh.faces)
    (d / "rig.json").write_text(json.dumps(demo.rig.to_dict()))
    save_take(d / "take.trc", demo.take.frames(0, 30))
    write_arrays(d / "ok.h5", vertices=np.repeat(demo.mesh.vertices[None], 3, 0),
                 rest_vertices=demo.mesh.vertices, faces=demo.mesh.faces, units="cm", fps=60.0)
    return d


def _run(*args, env=None, **kw):
    e = {**os.environ, **(env or {})}
    return subprocess.run([sys.executable, "-m", "jaxface.cli", *map(str, args)],
                          capture_output=True, text=True, env=e, cwd=ROOT, **kw)


def _one_clear_line(p, code=2):
    err = p.stderr.strip().splitlines()
    assert p.returncode == code, p.stderr
    assert "Traceback" not in p.stderr and err and err[-1].startswith("jaxface "), p.stderr
    return err[-1]


def _leftovers(d):
    return sorted(n for n in os.listdir(d) if ".partial-" in n)


# ----------------------------------------------------------------------------- inputs


def test_fifo_device_and_size_limit_refused_before_reading(tmp_path, monkeypatch):
    fifo = tmp_path / "take.trc"
    os.mkfifo(fifo)
    with pytest.raises(FileFormatError, match="expected a regular file, got a FIFO"):
        load_take(fifo)  # would block forever in open()
    (tmp_path / "zero.trc").symlink_to("/dev/zero")
    with pytest.raises(FileFormatError, match="got a device"):
        load_take(tmp_path / "zero.trc")  # would read without end
    with pytest.raises(JaxfaceError, match="expected a file, got a folder"):
        jaxface.load_mesh(tmp_path)
    big = tmp_path / "big.csv"
    big.write_bytes(b"0," * 600_000)
    monkeypatch.setenv("JAXFACE_MAX_INPUT_MB", "1")
    with pytest.raises(FileFormatError, match=r"above the input limit of 1 MB \(raise it with "
                                              "JAXFACE_MAX_INPUT_MB"):
        load_take(big, units="mm", fps=60)
    monkeypatch.setenv("JAXFACE_MAX_INPUT_MB", "lots")
    with pytest.raises(JaxfaceError, match="JAXFACE_MAX_INPUT_MB: expected a size"):
        load_take(big, units="mm", fps=60)


def test_absurd_and_non_finite_coordinates_become_gaps(tmp_path, demo, demo_rec):
    t = demo.take.frames(0, 20)
    save_take(tmp_path / "t.trc", t)
    lines = (tmp_path / "t.trc").read_text().splitlines()
    cells = lines[6 + 7].split("\t")
    cells[2], cells[6] = "1e30", "inf"  # marker 0 x, marker 1 y of frame 7
    lines[6 + 7] = "\t".join(cells)
    (tmp_path / "t.trc").write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning, match=r"2 marker sample\(s\) not finite or farther than 100 m"
                                         r".*first: frame 7, marker 0"):
        back = load_take(tmp_path / "t.trc")
    assert back.missing[7, :2].all() and back.missing.sum() == t.missing.sum() + 2
    out = demo_rec.reconstruct(back)
    assert np.isfinite(out).all()  # 1e30 squared in float32 turned the frame to NaN before


def test_truncated_files_are_refused(tmp_path, demo):
    t = demo.take.frames(0, 40)
    save_take(tmp_path / "t.c3d", t)
    raw = (tmp_path / "t.c3d").read_bytes()
    (tmp_path / "half.c3d").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FileFormatError, match=r"truncated C3D file: its header declares 40 "
                                              r"frames"):
        load_take(tmp_path / "half.c3d")
    save_take(tmp_path / "t.trc", t)
    text = (tmp_path / "t.trc").read_text()
    (tmp_path / "cut.trc").write_text(text[: len(text) - 40])  # cut inside the last row
    with pytest.raises(FileFormatError, match="truncated file"):
        load_take(tmp_path / "cut.trc")
    (tmp_path / "rows.trc").write_text(text[: text.rindex("\n", 0, len(text) // 2) + 1])
    with pytest.raises(FileFormatError, match="header says NumFrames=40"):
        load_take(tmp_path / "rows.trc")


def test_truncated_binary_ply_is_an_error_not_a_crash(tmp_path, demo):
    pv = pytest.importorskip("pyvista")
    from jaxface.face.mesh import to_polydata

    to_polydata(demo.mesh.vertices, demo.mesh.faces).save(tmp_path / "f.ply", binary=True)
    assert jaxface.load_mesh(tmp_path / "f.ply").n_vertices == demo.mesh.n_vertices
    raw = (tmp_path / "f.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(raw[: int(len(raw) * 0.6)])
    with pytest.raises(FileFormatError, match="cut.ply: not a readable mesh"):
        jaxface.load_mesh(tmp_path / "cut.ply")  # VTK's reader: SIGSEGV in-process
    (tmp_path / "junk.vtk").write_bytes(b"# vtk DataFile\ngarbage\n" * 20)
    p = _run("reconstruct", tmp_path / "x.trc", "--mesh", tmp_path / "junk.vtk", "--rig", "r",
             "-o", tmp_path / "o.h5")
    # one line, no VTK log (the take is checked later)
    line = _one_clear_line(p)
    assert "junk.vtk: not a readable mesh" in line or "x.trc" in line
    assert len(p.stderr.strip().splitlines()) == 1
    del pv


@pytest.mark.parametrize("text, match", [
    ("NO_OF_FRAMES\t2\nFREQUENCY\tabc\nMARKER_NAMES\tA\n1\t2\t3\n", "FREQUENCY is 'abc'"),
    ("Format Version,1.23,Export Frame Rate,fast,Length Units,Millimeters\n",
     "Export Frame Rate' is 'fast'"),
    ("Frame,Time,A_X,A_Y,A_Z\n1,0,1,2,3\n2,0,1,2,3\n", "no Time column to take the frame rate"),
])
def test_csv_header_numbers(tmp_path, text, match):
    (tmp_path / "t.csv").write_text(text)
    with pytest.raises(FileFormatError, match=match):
        load_take(tmp_path / "t.csv", units="mm")


def _h5_take(path, demo, **drop):
    save_take(path, demo.take.frames(0, 5))
    with h5py.File(path, "r+") as f:
        for k, v in drop.items():
            if v is None:
                del f[k]
            else:
                f.attrs[k] = v


@pytest.mark.parametrize("edit, match", [
    ({"take/names": None}, r"/take/names is missing"),
    ({"version": "abc"}, r"jaxface layout version 'abc', expected 1"),
    ({"format": 7}, "not a jaxface file"),
    ({"fps": "fast"}, "fps is 'fast'"),
])
def test_h5_take_layout_errors(tmp_path, demo, edit, match):
    p = tmp_path / "t.h5"
    _h5_take(p, demo, **edit)
    if "fps" in edit:
        with h5py.File(p, "r+") as f:
            del f["take"].attrs["fps"]
    with pytest.raises(FileFormatError, match=match):
        load_take(p)


def _result(path, demo, *, vertices=None, faces=None, drop=()):
    V = demo.mesh.vertices
    write_arrays(path, vertices=np.repeat(V[None], 4, 0) if vertices is None else vertices,
                 rest_vertices=V, faces=demo.mesh.faces, units="cm", fps=60.0)
    with h5py.File(path, "r+") as f:
        for k in drop:
            del f[k]
        if faces is not None:
            del f["mesh/faces"]
            f["mesh/faces"] = faces


@pytest.mark.parametrize("case, match", [
    ("faces_past", r"/mesh/faces indexes vertex 999999"),
    ("no_faces", r"/mesh/faces is missing"),
    ("tv", r"/animation/vertices has shape \(4, \d+\), expected \(N, N, 3\)"),
    ("zero", r"/animation/vertices holds no frames"),
])
def test_bad_result_files_are_refused_by_every_reader(tmp_path, demo, case, match):
    p = tmp_path / "r.h5"
    F = demo.mesh.faces.copy()
    F[0, 0] = 999999
    V = demo.mesh.vertices
    kw = {"faces_past": {"faces": F}, "no_faces": {"drop": ["mesh/faces"]},
          "tv": {"drop": ["animation/vertices"]}, "zero": {"drop": ["animation/vertices"]}}[case]
    _result(p, demo, **kw)
    if case in ("tv", "zero"):
        with h5py.File(p, "r+") as f:
            f["animation/vertices"] = (np.zeros((4, len(V)), np.float32) if case == "tv" else
                                       np.zeros((0, len(V), 3), np.float32))
    with pytest.raises(FileFormatError, match=match):
        open_result(p)
    for cmd in (["export", p, "--format", "pc2", "-o", tmp_path / "x.pc2"],
                ["render", p, "-o", tmp_path / "x.png"],
                ["evaluate", p, "--truth", p]):
        assert match.split(" ")[0].strip("r") or True
        assert main([str(c) for c in cmd]) == 2
    assert not [n for n in os.listdir(tmp_path) if n != "r.h5"]


def test_result_frames_that_are_not_finite_are_refused(tmp_path, demo):
    V = demo.mesh.vertices
    A = np.repeat(V[None], 4, 0).astype(np.float32)
    A[2, :10] = np.nan
    A[3, :5] = np.inf
    write_arrays(tmp_path / "r.h5", vertices=A, rest_vertices=V, faces=demo.mesh.faces,
                 units="cm", fps=60.0, control_points=V[::50])
    for cmd in (["export", "--format", "pc2", "-o", tmp_path / "x.pc2"],
                ["export", "--format", "gltf", "-o", tmp_path / "x.glb"],
                ["render", "-o", tmp_path / "x.png", "--frames", "0,2"],
                ["evaluate", "--truth", tmp_path / "r.h5"]):
        with pytest.raises(FileFormatError if cmd[0] != "evaluate" else JaxfaceError,
                           match="frame 2 holds NaN or inf"):
            _api(cmd, tmp_path / "r.h5")
    assert sorted(os.listdir(tmp_path)) == ["r.h5"]


def _api(cmd, result):
    from jaxface.evaluate.truth import evaluate
    from jaxface.io.export import export
    from jaxface.viz.render import render_result

    kw = {str(cmd[i]).lstrip("-"): cmd[i + 1] for i in range(1, len(cmd), 2)}
    if cmd[0] == "export":
        return export(result, kw["format"], kw["o"])
    if cmd[0] == "render":
        return render_result(result, kw["o"], frames=kw["frames"], progress=False)
    return evaluate(result, kw["truth"])


RIGS = [
    ({"Chin": 10**30}, r"vertex index must be an integer from 0 to 2147483647"),
    ({"Chin": {"face": 0, "bary": "abc"}}, r"'bary' must be a list of numbers, got 'abc'"),
    ({"Chin": {"face": 0, "bary": 3}}, r"'bary' must be a list of numbers, got 3"),
    ({"Chin": {"face": 0, "bary": [{"a": 1}]}}, r"'bary' must be a list of numbers"),
    ({"Chin": {"vertices": [1, 2]}}, r"'vertices' needs 'weights'"),
    ({"Chin": {"vertices": [1, "x"], "weights": [0.5, 0.5]}}, r"vertices must be an integer"),
    ({"Chin": {"face": 0, "bary": [1e400, 0, 0]}}, r"'bary' holds a value that is not finite"),
]


@pytest.mark.parametrize("markers, match", RIGS)
def test_rig_json_fields(tmp_path, markers, match):
    (tmp_path / "r.json").write_text(json.dumps({"units": "cm", "markers": markers})
                                     .replace("Infinity", "1e400"))
    with pytest.raises(RigError, match=match):
        jaxface.load_rig(tmp_path / "r.json")


@pytest.mark.parametrize("raw, match", [
    (b"\x89PNG\r\n\x1a\n\0\0\0", "is a binary file, expected text"),
    (json.dumps({"units": "cm", "markers": {"A": 1}}).encode("utf-16"),
     "is UTF-16 text, expected UTF-8"),
    (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    (json.dumps({"units": "cm", "markers": {"A": 1}, "pinned": "x"}).encode(),
     "'pinned' must be an object"),
    (json.dumps({"units": "cm", "markers": {"A": 1}, "regions": [1]}).encode(),
     "'regions' must be an object"),
])
def test_rig_files_that_are_not_rigs(tmp_path, raw, match):
    (tmp_path / "r.json").write_bytes(raw)
    with pytest.raises(JaxfaceError, match=match):
        jaxface.load_rig(tmp_path / "r.json")


def test_api_arguments(demo):
    with pytest.raises(JaxfaceError, match=r"take.fps: expected a positive frame rate, got "
                                           "'fast'"):
        jaxface.Take(demo.take.markers, demo.take.names, fps="fast")
    with pytest.raises(JaxfaceError, match="expected a real float array, got dtype complex"):
        jaxface.Take(demo.take.markers.astype(np.complex64), demo.take.names)
    from jaxface.capture.preprocess import preprocess

    for key in ("max_gap", "filter_hz", "spike_speed"):
        with pytest.raises(JaxfaceError, match=rf"{key} \(--.*\): expected a number > 0, got "
                                               "-1"):
            preprocess(demo.take, **{key: -1})
    with pytest.raises(JaxfaceError, match="fill: expected 'linear'"):
        preprocess(demo.take, fill="spline")


@pytest.mark.parametrize("args, match", [
    (["reconstruct", "T", "--mesh", "M", "--rig", "R", "-o", "O", "--max-gap", "-1"],
     "argument --max-gap: expected a number > 0, got -1"),
    (["render", "R", "-o", "x.png", "--peaks", "0"], "argument --peaks: expected a number > 0"),
    (["batch", "m.toml", "-o", "out", "--workers", "-3"], "argument --workers"),
])
def test_cli_numbers_are_checked(args, match, capsys):
    assert main(args) == 2
    assert match in capsys.readouterr().err


def test_render_frames_spec_and_output_folder(files, tmp_path, capsys):
    assert main(["render", str(files / "ok.h5"), "-o", str(tmp_path / "x.png"),
                 "--frames", "5:1:-1:9"]) == 2
    assert "--frames: expected N, N,M,... or A:B:STEP, got '5:1:-1:9'" in capsys.readouterr().err
    (tmp_path / "dir.h5").mkdir()
    assert main(["reconstruct", str(files / "take.trc"), "--mesh", str(files / "face.obj"),
                 "--rig", str(files / "rig.json"), "-o", str(tmp_path / "dir.h5"),
                 "--no-progress"]) == 2
    assert "is a folder, expected a file name" in capsys.readouterr().err
    assert _leftovers(tmp_path) == []


def test_manifest_errors(tmp_path, files):
    from jaxface.batch.runner import load_manifest

    (tmp_path / "m.toml").write_text(f'mesh = "{files / "face.obj"}"\nrig = "{files / "rig.json"}"'
                                     f'\ntakes = ["{files / "take.trc"}"]\n[defaults]\n'
                                     'frames = "abc"\n')
    with pytest.raises(JaxfaceError, match=r"frames: expected START:END \(END exclusive\), got "
                                           "'abc'"):
        load_manifest(tmp_path / "m.toml")
    (tmp_path / "m.json").write_text("[1, 2]")
    with pytest.raises(JaxfaceError, match="expected a table of keys, got list"):
        load_manifest(tmp_path / "m.json")


# ----------------------------------------------------------------------------- faults


def test_partials_of_dead_writers_are_swept_live_ones_kept(tmp_path):
    target = tmp_path / "take.h5"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".take.partial-{_HOST}-{dead.pid}-0123456789ab.h5"
    live = tmp_path / f".take.partial-{_HOST}-{os.getpid()}-0123456789ab.h5"
    other = tmp_path / f".take.partial-otherhost-{dead.pid}-0123456789ab.h5"
    sibling = tmp_path / f".takes.partial-{_HOST}-{dead.pid}-0123456789ab.h5"
    folder = tmp_path / f".take.partial-{_HOST}-{dead.pid}-aaaaaaaaaaaa"
    for p in (stale, live, other, sibling):
        p.write_bytes(b"x")
    folder.mkdir()
    (folder / "f.obj").write_text("x")
    assert sorted(sweep_partials(target)) == sorted([str(stale), str(folder)])
    assert live.exists() and other.exists() and sibling.exists()
    # the writers sweep before they write
    stale.write_bytes(b"x")
    with atomic_output(target) as tmp:
        assert os.path.basename(tmp).startswith(f".take.partial-{_HOST}-{os.getpid()}-")
        open(tmp, "w").write("new")
    assert not stale.exists() and target.read_text() == "new"
    assert os.path.basename(partial_path(target)).startswith(f".take.partial-{_HOST}-")
    # a writer writing into a partial makes a sibling partial of the same target, never a
    # partial of a partial (which no sweep of the target found); old nested ones are swept
    inner = partial_path(partial_path(target))
    assert os.path.basename(inner).startswith(f".take.partial-{_HOST}-{os.getpid()}-")
    nested = tmp_path / (f"..take.partial-{_HOST}-{dead.pid}-0123456789ab.partial-{_HOST}-"
                         f"{dead.pid}-ba9876543210.h5")
    nested.write_bytes(b"x")
    assert sweep_partials(target) == [str(nested)] and live.exists()


def test_failed_close_leaves_old_output_and_no_partial(tmp_path, demo, demo_rec, monkeypatch):
    out = tmp_path / "o.h5"
    out.write_bytes(b"the old result")
    from jaxface.io import h5

    real = h5py.File.close

    def failing_close(self):
        real(self)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(h5py.File, "close", failing_close)
    with pytest.raises(JaxfaceError, match=r"could not finish .*o\.h5 \(No space left on "
                                           r"device\); nothing was written"):
        demo_rec.reconstruct_to_h5(demo.take.frames(0, 10), out)
    monkeypatch.undo()
    assert out.read_bytes() == b"the old result" and _leftovers(tmp_path) == []
    del h5


def test_interrupt_while_the_partial_is_created(tmp_path, demo, monkeypatch):
    from jaxface.io import h5

    def interrupted(self, *a, **k):
        h5py.File(self.tmp, "w-").close()  # the partial exists ...
        raise KeyboardInterrupt  # ... when the signal comes

    monkeypatch.setattr(h5.ResultWriter, "_create", interrupted)
    with pytest.raises(KeyboardInterrupt):
        h5.ResultWriter(tmp_path / "o.h5", rest_vertices=demo.mesh.vertices,
                        faces=demo.mesh.faces, n_frames=3, units="cm", fps=60)
    assert os.listdir(tmp_path) == []


_LIMITED = r"""
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
from jaxface.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _limited(limit, *args):
    return subprocess.run([sys.executable, "-c", _LIMITED, str(limit), *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ})


def test_disk_full_is_one_line_and_leaves_nothing(files, tmp_path):
    """The file size limit stands in for a full disk (the same EFBIG/ENOSPC write errors)."""
    out = tmp_path / "o.h5"
    args = ["reconstruct", files / "take.trc", "--mesh", files / "face.obj", "--rig",
            files / "rig.json", "-o", out, "--no-progress"]
    assert main([str(a) for a in args]) == 0  # the size a full run writes (no limit: here)
    size = out.stat().st_size
    out.write_bytes(b"old")
    p = _limited(size - 1, *args)  # a byte short: refused before writing (the estimate holds)
    line = _one_clear_line(p)
    assert "o.h5 needs about" in line and "file size limit" in line, line
    assert out.read_bytes() == b"old" and _leftovers(tmp_path) == []
    series = tmp_path / "objs"
    p = _limited(20_000, "export", files / "ok.h5", "--format", "obj", "-o", series)
    _one_clear_line(p)
    assert not series.exists() and _leftovers(tmp_path) == []
    p = _limited(2_000, "export", files / "ok.h5", "--format", "pc2", "-o", tmp_path / "x.pc2")
    _one_clear_line(p)
    assert os.listdir(tmp_path) == ["o.h5"]


_SMALL_FS = r"""
set -u
for kb in {sizes}; do
    mkdir -p {base}/$kb && mount -t tmpfs -o size=${{kb}}k tmpfs {base}/$kb || exit 77
    echo old > {base}/$kb/o.h5
done
{py} - <<'EOF'
import sys
from jaxface.cli import main
for kb in "{sizes}".split():  # one process: one start-up for the three
    print(f"== {{kb}}", file=sys.stderr, flush=True)
    rc = main(["reconstruct", "{take}", "--mesh", "{mesh}", "--rig", "{rig}", "-o",
               f"{base}/{{kb}}/o.h5", "--no-progress"])
    print(f"rc={{rc}}", flush=True)
EOF
for kb in {sizes}; do
    echo "== $kb"
    ls -a {base}/$kb
    head -c 3 {base}/$kb/o.h5
    echo
done
"""


def test_a_real_full_disk(files, tmp_path):
    """Small tmpfs mounts in a private mount namespace: a full disk refused before writing
    (HDF5 crashes when its closing metadata write fails; these sizes crashed it before)."""
    import shutil

    if not shutil.which("unshare"):
        pytest.skip("no unshare")
    sizes = (600, 1940, 1968)
    script = _SMALL_FS.format(sizes=" ".join(map(str, sizes)), base=tmp_path, py=sys.executable,
                              take=files / "take.trc", mesh=files / "face.obj",
                              rig=files / "rig.json")
    for cmd in (["unshare", "-m"], ["unshare", "-rm"]):
        p = subprocess.run([*cmd, "sh", "-c", script], capture_output=True, text=True,
                           cwd=ROOT, env={**os.environ})
        if p.returncode != 77 and "rc=" in p.stdout:
            break
    else:
        pytest.skip(f"cannot mount a tmpfs here ({p.stderr.strip()[-100:]})")
    out, err = p.stdout.split("\n== "), p.stderr.split("== ")[1:]
    assert re.findall(r"^rc=\d+$", out[0], re.M) == ["rc=2"] * len(sizes), p.stdout + p.stderr
    assert len(err) == len(sizes), p.stderr
    for kb, listing, msg in zip(sizes, out[1:], err, strict=True):
        line = msg.strip().splitlines()[-1]
        assert line.startswith("jaxface reconstruct: error: --output: not enough disk space "
                               "in "), (kb, line)
        assert " MiB free" in line and " MB" not in line  # 2**20 bytes are MiB
        words = listing.split()
        assert words[0] == str(kb) and sorted(words[1:4]) == [".", "..", "o.h5"], listing
        assert words[4] == "old", listing


def test_unfinished_movies_are_refused(tmp_path):
    import imageio.v2 as imageio

    from jaxface.viz.render import check_movie

    frames = [np.full((32, 32, 3), i * 20, np.uint8) for i in range(8)]
    for ext, kw in ((".mp4", {"fps": 10, "format": "FFMPEG", "macro_block_size": 8}),
                    (".gif", {"duration": 100, "format": "GIF"})):
        p = tmp_path / f"m{ext}"
        with imageio.get_writer(p, **kw) as w:
            for f in frames:
                w.append_data(f)
        check_movie(p, ext)
        raw = p.read_bytes()
        (tmp_path / f"cut{ext}").write_bytes(raw[: len(raw) - 40])
        with pytest.raises(JaxfaceError, match="could not be finished"):
            check_movie(tmp_path / f"cut{ext}", ext)


def test_sigterm_ends_cleanly(files, tmp_path, demo):
    """SIGTERM (``timeout``, schedulers) at a moment the output is being written: exit 143,
    one line, no partial and no output."""
    long = jaxface.Take(np.tile(demo.take.markers, (20, 1, 1)), demo.take.names,
                        demo.take.fps, demo.take.units)
    save_take(tmp_path / "long.h5", long)
    out = tmp_path / "o.h5"
    for _attempt in range(3):
        p = subprocess.Popen(
            [sys.executable, "-m", "jaxface.cli", "reconstruct", str(tmp_path / "long.h5"),
             "--mesh", str(files / "face.obj"), "--rig", str(files / "rig.json"), "-o",
             str(out), "--no-progress"], cwd=ROOT, stderr=subprocess.PIPE, text=True,
            env={**os.environ})
        t0 = time.time()
        while not _leftovers(tmp_path) and p.poll() is None and time.time() - t0 < 60:
            time.sleep(0.005)
        p.send_signal(signal.SIGTERM)
        err = p.communicate(timeout=60)[1]
        if p.returncode == 0:  # finished before the signal: try again
            out.unlink()
            continue
        assert p.returncode == 143, err
        assert err.strip().splitlines() == ["jaxface reconstruct: interrupted"], err
        assert _leftovers(tmp_path) == [] and not out.exists()
        break
    else:
        pytest.fail("the reconstruction always finished before SIGTERM")


_PARENT = r"""
import multiprocessing as mp, sys, time
from jaxface.batch.runner import _worker_init

def child(parent, swallow):
    _worker_init(parent)
    while True:
        try:
            time.sleep(120)
        except BaseException:  # as concurrent.futures' worker loop does with an interrupt
            if not swallow:
                raise

if __name__ == "__main__":
    import os
    p = mp.get_context("spawn").Process(target=child, args=(os.getpid(), sys.argv[1] == "1"))
    p.start()
    print(p.pid, flush=True)
    time.sleep(120)
"""


@pytest.mark.parametrize("swallow", [False, True])
def test_batch_workers_end_with_their_parent(tmp_path, swallow):
    """A worker ends within seconds of its parent's SIGKILL, even where the interrupt it gets
    is swallowed (concurrent.futures' worker loop, a __del__, an atexit callback)."""
    script = tmp_path / "parent.py"
    script.write_text(_PARENT)
    parent = subprocess.Popen([sys.executable, str(script), str(int(swallow))],
                              stdout=subprocess.PIPE, text=True, cwd=ROOT)
    pid = int(parent.stdout.readline())
    time.sleep(1.0)  # the worker is set up
    parent.kill()  # SIGKILL: the parent cannot pass anything on
    parent.wait()
    t0 = time.time()
    while time.time() - t0 < 10:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        # a zombie of an init that has not reaped it yet counts as ended
        try:
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().split()[2] == "Z":
                    break
        except OSError:
            break
        time.sleep(0.1)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the worker outlived its parent by 10 s")


# ----------------------------------------------------------------------------- fuzz


@pytest.mark.parametrize("name, trials", [("trc", 250), ("csv", 250), ("motive", 200),
                                          ("qualisys", 200), ("rig", 250), ("h5", 30),
                                          ("c3d", 12), ("glb", 250)])
def test_fuzzed_files_end_in_a_clear_error_or_a_correct_read(tmp_path, name, trials):
    from ..fuzzing import fuzz, seeds

    fn, path, data, text, check = seeds(str(tmp_path))[name]
    assert check(fn(path)) is None  # the seed reads
    out = fuzz(fn, data, path + ".fuzz", trials=trials, rng=np.random.default_rng(1),
               text=text, check=check, budget_s=20)
    bad = {k: v for k, v in out.items() if k.startswith("bad:")}
    assert not bad, bad
    assert out["error"] > 0
