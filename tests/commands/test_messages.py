"""What the command line prints besides its results: one-line warnings, progress bars only on a
terminal, usage errors on one line with the command's name and the closest flag."""

import io
import json

import numpy as np
import pytest

import jaxface
from jaxface.cli import main
from jaxface.face.mesh import save_obj
from jaxface.io.trc import write_trc
from jaxface.utils.progress import progress_bar


@pytest.fixture
def files(tmp_path, demo):
    save_obj(tmp_path / "face.obj", demo.mesh.vertices, demo.mesh.faces)
    (tmp_path / "rig.json").write_text(json.dumps(demo.rig.to_dict()))
    t = demo.take.frames(0, 40)
    stray = jaxface.Take(np.concatenate([t.markers, t.markers[:, :1] + 5], 1),
                         t.names + ("Stray",), t.fps, t.units)
    write_trc(tmp_path / "take.trc", stray)
    return ["reconstruct", str(tmp_path / "take.trc"), "--mesh", str(tmp_path / "face.obj"),
            "--rig", str(tmp_path / "rig.json"), "-o", str(tmp_path / "o.h5")]


def test_warnings_and_progress(files, capsys):
    assert main(files) == 0  # stderr is not a terminal here: no bar
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if "Stray" in x]
    assert lines == [lines[0]] and lines[0].startswith("jaxface: warning: ")
    assert "ignored: Stray" in lines[0]
    assert "UserWarning" not in err and ".py:" not in err and "\r" not in err
    assert main(files + ["--progress"]) == 0  # asked for: drawn anyway
    err = capsys.readouterr().err
    assert "\r" in err and "frame/s" in err
    assert main(files + ["--no-progress"]) == 0
    assert "\r" not in capsys.readouterr().err
    assert main(files + ["--progress", "--no-progress"]) == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_progress_bar_on_a_terminal(monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr("sys.stderr", Terminal())
    assert not progress_bar("auto", 10, "x").disable
    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert progress_bar("auto", 10, "x").disable
    assert not progress_bar("always", 10, "x").disable
    for progress in (None, False, "never"):
        assert progress_bar(progress, 10, "x") is None
    with pytest.raises(ValueError, match="progress: expected None, False, True, 'auto'"):
        progress_bar("sometimes", 10, "x")


def test_usage_errors_name_the_command_and_the_closest_flag(capsys):
    assert main(["reconstruct", "t.trc", "--mesh", "m.obj", "--rig", "r.json", "-o", "o.h5",
                 "--stablize", "auto"]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        "jaxface reconstruct: error: unrecognized arguments: --stablize auto; did you mean "
        "--stabilize? (see 'jaxface reconstruct --help')"]
    assert main(["reconstruct", "t.trc", "--mesh", "m.obj", "--rig", "r.json", "-o", "o.h5",
                 "--smoothing", "nan"]) == 2
    err = capsys.readouterr().err
    assert "usage:" not in err and len(err.splitlines()) == 1
    assert "argument --smoothing: expected a number >= 0, got nan" in err
    assert main(["reconstrct", "t.trc"]) == 2
    assert "did you mean reconstruct?" in capsys.readouterr().err
    assert main(["info", "a.h5", "b.h5"]) == 2
    assert "jaxface info: error: unrecognized argument: b.h5 (see" in capsys.readouterr().err


def test_control_bytes_of_a_file_never_reach_the_terminal(tmp_path, capsys):
    bad = tmp_path / "c.csv"
    bad.write_bytes(b"Frame,Time,Nose_X (mm),UR\x0bp\x1b[31m_Y (mm),Nose_Z (mm)\n"
                    b"0,0,1,2,3\n1,0.1,1,2,3\n")
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "\x1b" not in err and "\\x1b" in err, err
