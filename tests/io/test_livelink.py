"""Live Link Face CSV (jaxface.io.livelink): the app's layout written and read back, the
variants found in the wild, the head angles, and the commands that write and read it."""

import csv
import json

import numpy as np
import pytest

import jaxface
from jaxface.errors import FileFormatError
from jaxface.io.curves import load_curves
from jaxface.io.livelink import (
    ANGLES,
    HEADER,
    LIVELINK_52,
    format_timecode,
    head_angles,
    head_rotation,
    parse_timecode,
    read_livelink,
    write_livelink,
)

#: the header line of a recording made with the Live Link Face app (as its files carry it)
APP_HEADER = (
    "Timecode,BlendShapeCount,EyeBlinkLeft,EyeLookDownLeft,EyeLookInLeft,EyeLookOutLeft,"
    "EyeLookUpLeft,EyeSquintLeft,EyeWideLeft,EyeBlinkRight,EyeLookDownRight,EyeLookInRight,"
    "EyeLookOutRight,EyeLookUpRight,EyeSquintRight,EyeWideRight,JawForward,JawRight,JawLeft,"
    "JawOpen,MouthClose,MouthFunnel,MouthPucker,MouthRight,MouthLeft,MouthSmileLeft,"
    "MouthSmileRight,MouthFrownLeft,MouthFrownRight,MouthDimpleLeft,MouthDimpleRight,"
    "MouthStretchLeft,MouthStretchRight,MouthRollLower,MouthRollUpper,MouthShrugLower,"
    "MouthShrugUpper,MouthPressLeft,MouthPressRight,MouthLowerDownLeft,MouthLowerDownRight,"
    "MouthUpperUpLeft,MouthUpperUpRight,BrowDownLeft,BrowDownRight,BrowInnerUp,BrowOuterUpLeft,"
    "BrowOuterUpRight,CheekPuff,CheekSquintLeft,CheekSquintRight,NoseSneerLeft,NoseSneerRight,"
    "TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,"
    "RightEyePitch,RightEyeRoll")


def _arkit_weights(T=90, seed=0):
    from jaxface.face.shapenames import ARKIT_52

    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1, (T, 52)), list(ARKIT_52)


def test_header_is_the_apps(tmp_path):
    assert ",".join(HEADER) == APP_HEADER
    w, names = _arkit_weights(3)
    write_livelink(tmp_path / "a.csv", w, names, 60.0)
    first = (tmp_path / "a.csv").read_text().splitlines()[0]
    assert first == APP_HEADER


def test_round_trip_names_count_timecode_weights_head(tmp_path):
    w, names = _arkit_weights()
    T = w.shape[0]
    head = np.stack([np.linspace(-0.3, 0.3, T), 0.1 * np.sin(np.arange(T) / 9),
                     np.full(T, -0.05)], 1)
    info = write_livelink(tmp_path / "a.csv", w, names, 60.0, head=head)
    assert info["missing"] == [] and info["unused"] == []
    c = read_livelink(tmp_path / "a.csv")
    assert c.names == LIVELINK_52 and c.count == 61 and c.fps == 60.0
    assert c.timecode_rate == 60.0 and c.start_seconds == 0.0
    # the columns are matched by name: Live Link's JawRight, JawLeft order is not Apple's
    order = [[n.lower() for n in names].index(p.lower()) for p in LIVELINK_52]
    np.testing.assert_allclose(c.weights, w[:, order], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(c.head, head, atol=1e-6)
    np.testing.assert_array_equal(c.eyes, 0.0)
    np.testing.assert_allclose(c.times, np.arange(T) / 60.0, atol=1e-9)
    # and through load_curves, the reader retarget uses
    lc = load_curves(tmp_path / "a.csv")
    assert lc.format == "livelink" and lc.fps == 60.0 and lc.names == LIVELINK_52


def test_timecodes_read_by_an_independent_parser(tmp_path):
    """The `timecode` package (PyPI) counts the same frames in every row's HH:MM:SS:FF."""
    Timecode = pytest.importorskip("timecode", reason="needs the timecode package "
                                   "(pip install timecode)").Timecode
    w, names = _arkit_weights(200)
    start = 10 * 3600 + 59 * 60 + 58.5  # 10:59:58 and 30 frames: the rows cross an hour
    write_livelink(tmp_path / "a.csv", w, names, 60.0, start_seconds=start)
    with open(tmp_path / "a.csv", newline="") as fh:
        rows = list(csv.reader(fh))[1:]
    first = Timecode(60, rows[0][0][:11]).frame_number
    for t, r in enumerate(rows):
        assert r[0].endswith(".000") and r[1] == "61"
        assert Timecode(60, r[0][:11]).frame_number == first + t
    assert rows[0][0] == "10:59:58:30.000" and rows[-1][0] == "11:00:01:49.000"
    assert read_livelink(tmp_path / "a.csv").start_seconds == pytest.approx(start)


def test_names_match_an_independent_reader():
    """PyLiveLinkFace (PyPI) names the same 61 values; its enum orders the jaw and mouth
    pairs as Apple does, the app's CSV as LIVELINK_52 does: the reader goes by name."""
    pll = pytest.importorskip("pylivelinkface", reason="needs PyLiveLinkFace "
                              "(pip install PyLiveLinkFace)")
    theirs = [s.name for s in pll.FaceBlendShape]
    assert len(theirs) == 61 and set(theirs) == set(LIVELINK_52) | set(ANGLES)


def _write_rows(path, header, rows):
    with open(path, "w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(header)
        out.writerows(rows)


def test_variants_in_the_wild(tmp_path):
    T = 12
    rng = np.random.default_rng(1)
    vals = rng.uniform(0, 1, (T, 52))
    # 1. a count of 52, no angle columns, integer frames instead of timecode
    _write_rows(tmp_path / "frames.csv", ["Timecode", "BlendShapeCount", *LIVELINK_52],
                [[100 + t, 52, *vals[t]] for t in range(T)])
    c = read_livelink(tmp_path / "frames.csv")
    assert c.fps == 60.0 and c.head is None and c.count == 52 and c.timecode_rate is None
    np.testing.assert_allclose(c.weights, vals)
    assert read_livelink(tmp_path / "frames.csv", fps=30).times[-1] == pytest.approx(11 / 30)
    # 2. plain HH:MM:SS:FF, a count of 51, lower-case names, a BOM and CRLF line ends
    lines = ["\ufefftimecode,blendshapecount," + ",".join(n.lower() for n in LIVELINK_52)]
    lines += [f"01:02:03:{t:02d},51," + ",".join(f"{v:.6f}" for v in vals[t]) for t in range(T)]
    (tmp_path / "plain.csv").write_bytes("\r\n".join(lines).encode("utf-8"))
    c = read_livelink(tmp_path / "plain.csv", timecode_rate=30)
    assert c.names == LIVELINK_52 and c.count == 51 and c.fps == 30.0
    assert c.start_seconds == pytest.approx(3723.0)
    # 3. data at 60 Hz on a 30 fps timecode: half frames as .500
    codes = [f"00:00:00:{t // 2:02d}.{500 * (t % 2):03d}" for t in range(T)]
    _write_rows(tmp_path / "sub.csv", HEADER, [[codes[t], 61, *vals[t], *np.zeros(9)]
                                               for t in range(T)])
    c = read_livelink(tmp_path / "sub.csv", timecode_rate=30)
    assert c.fps == 60.0 and c.timecode_rate == 30
    np.testing.assert_allclose(c.times, np.arange(T) / 60.0, atol=1e-9)
    # 4. degrees, as some tools write them
    deg = np.tile([10.0, -5.0, 2.0], (T, 1))
    _write_rows(tmp_path / "deg.csv", HEADER, [[format_timecode(t / 60, 60), 61, *vals[t],
                                                *deg[t], *np.zeros(6)] for t in range(T)])
    c = read_livelink(tmp_path / "deg.csv", head_units="deg")
    np.testing.assert_allclose(c.head, np.radians(deg))


def test_bad_files_say_what_and_where(tmp_path):
    bad = tmp_path / "bad.csv"
    _write_rows(bad, HEADER, [["00:00:00:00.000", 61, *[0] * 61], ["00:00:00:0x", 61,
                                                                     *[0] * 61]])
    with pytest.raises(FileFormatError, match=r"Timecode '00:00:00:0x': expected HH:MM:SS"):
        read_livelink(bad)
    _write_rows(bad, HEADER, [["00:00:00:05.000", 61, *[0] * 61], ["00:00:00:04.000", 61,
                                                                     *[0] * 61]])
    with pytest.raises(FileFormatError, match="timecode goes back or repeats at line 3"):
        read_livelink(bad)
    _write_rows(bad, HEADER, [["00:00:00:00.000", 61, *[0] * 10]])
    with pytest.raises(FileFormatError, match="line 2 has fewer than the header's 63"):
        read_livelink(bad)
    _write_rows(bad, ["frame", "time_s", "a"], [[0, 0.0, 1.0]])
    with pytest.raises(FileFormatError, match="expected a Live Link Face header"):
        read_livelink(bad)
    _write_rows(bad, HEADER, [["00:00:00:00.000", 61, "nan?", *[0] * 60]])
    with pytest.raises(FileFormatError, match="not a number"):
        read_livelink(bad)


def test_timecode_formatting_and_parsing():
    assert format_timecode(0, 60) == "00:00:00:00.000"
    assert format_timecode(3661 + 59 / 60, 60) == "01:01:01:59.000"
    assert format_timecode(1 / 60, 30) == "00:00:00:00.500"
    assert format_timecode(86399 + 29 / 30, 30) == "23:59:59:29.000"
    for s in (0.0, 12.345, 3599.99, 40000.5):
        assert parse_timecode(format_timecode(s, 60), 60) == pytest.approx(s, abs=1e-4)
    with pytest.raises(ValueError):
        parse_timecode("1:2:3", 60)


def test_head_angles_axes_and_signs():
    """Yaw about +Y (up), pitch about +X (the face's left), roll about +Z (out of the face),
    right-handed, composed R = Ry Rx Rz; the inverse recovers the angles."""
    rng = np.random.default_rng(0)
    a = rng.uniform(-1.2, 1.2, (50, 3))
    np.testing.assert_allclose(head_angles(head_rotation(a)), a, atol=1e-12)
    fwd = np.array([0.0, 0.0, 1.0])
    turn = head_rotation([[0.2, 0, 0]])[0]
    assert (turn @ fwd)[0] > 0  # yaw > 0: the face turns toward +X, its own left
    nod = head_rotation([[0, 0.2, 0]])[0]
    assert (nod @ fwd)[1] < 0  # pitch > 0: the face tips down
    tilt = head_rotation([[0, 0, 0.2]])[0]
    assert (tilt @ np.array([0.0, 1, 0]))[0] < 0  # roll > 0: the top toward its right
    with pytest.raises(Exception, match=r"rotation: expected \(T, 3, 3\)"):
        head_angles(np.eye(3))


def test_solve_writes_livelink_with_the_head_angles(model, rig, tmp_path, capsys):
    """A stabilised solve's head angles are the synthetic head motion's (relative to the
    neutral frame); retarget reads the file back onto a character."""
    from jaxface.capture.stabilize import auto_stabilizers, stabilize
    from jaxface.cli import main
    from jaxface.solve.blendshapes import synthesize
    from jaxface.solve.solver import Solver

    T = 90
    W = np.zeros((T, len(model.names)), np.float32)
    W[:, 0] = np.sin(np.linspace(0, np.pi, T)) ** 2
    st = synthesize(model, rig, W, fps=60.0, head_deg=8.0, head_mm=5.0, seed=3)
    take = st.take
    head = stabilize(take, auto_stabilizers(take, neutral_frame=0), neutral_frame=0)
    out = tmp_path / "s.h5"
    Solver(model, rig).solve_to_h5(head.take, out, head=head)
    assert main(["export", str(out), "--format", "livelink", "-o", str(tmp_path / "ll.csv")]
                ) == 0
    assert "head angles in radians" in capsys.readouterr().out
    c = read_livelink(tmp_path / "ll.csv")
    truth = head_angles(st.rotation @ st.rotation[0].T)
    assert np.abs(truth).max() > np.radians(3)  # the head does turn
    np.testing.assert_allclose(c.head, truth, atol=np.radians(0.25))
    jaw = LIVELINK_52.index("JawOpen")
    assert abs(c.weights[:, jaw].max() - 1.0) < 0.05
    # retarget reads the Live Link file onto the model (names matched through ARKit's)
    assert main(["retarget", str(tmp_path / "ll.csv"), "--blendshapes", "demo", "-o",
                 str(tmp_path / "r.h5")]) == 0
    assert "matched by name" in capsys.readouterr().out


def test_the_timecode_rate_from_the_second_boundary(tmp_path):
    """The frame field before the seconds roll over gives the timecode's rate; a file shorter
    than a second is taken at the app's 60 fps, with a note."""
    vals = np.zeros(52)
    for rate, T in ((24, 40), (25, 40), (30, 45), (60, 90)):
        codes = [format_timecode(3600 + 0.3 + t / rate, rate) for t in range(T)]
        _write_rows(tmp_path / "r.csv", ["Timecode", "BlendShapeCount", *LIVELINK_52],
                    [[c, 52, *vals] for c in codes])
        c = read_livelink(tmp_path / "r.csv")
        assert c.timecode_rate == rate and c.fps == rate and not c.notes, (rate, c.notes)
    w, names = _arkit_weights(30)
    write_livelink(tmp_path / "short.csv", w, names, 60.0)  # half a second: frames 0-29
    c = read_livelink(tmp_path / "short.csv")
    assert c.fps == 60.0 and "assumed 60 fps" in c.notes[0]
    assert read_livelink(tmp_path / "short.csv", timecode_rate=30).fps == 30.0


def test_info_describes_curves_and_take_readers_refuse_them(tmp_path, capsys):
    from jaxface.cli import main
    from jaxface.io.curves import write_curves

    w, names = _arkit_weights(120)
    head = np.tile([0.1, -0.05, 0.02], (120, 1))
    write_livelink(tmp_path / "ll.csv", w, names, 60.0, head=head)
    write_curves(tmp_path / "c.csv", w[:, :3], names[:3], 60.0)
    assert main(["info", str(tmp_path / "ll.csv")]) == 0
    out = capsys.readouterr().out
    assert "Live Link Face curves, 120 frames x 52 shapes, 60 fps" in out
    assert "yaw/pitch/roll up to 5.7/2.9/1.1 deg" in out
    assert main(["info", str(tmp_path / "c.csv")]) == 0
    assert "weight curves, 120 frames x 3 shapes, 60 fps" in capsys.readouterr().out
    assert main(["convert", str(tmp_path / "ll.csv"), str(tmp_path / "x.trc")]) == 2
    err = capsys.readouterr().err
    assert "Live Link Face weight curves, not a take of marker positions" in err
    # export: a Live Link file's head angles come along; a missing result is one clear line
    assert main(["export", str(tmp_path / "ll.csv"), "--format", "livelink", "-o",
                 str(tmp_path / "again.csv")]) == 0
    assert "head angles in radians" in capsys.readouterr().out
    np.testing.assert_allclose(read_livelink(tmp_path / "again.csv").head, head, atol=1e-6)
    assert main(["export", str(tmp_path / "none.h5"), "--format", "livelink", "-o",
                 str(tmp_path / "n.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "file not found" in err[0] and "Traceback" not in err[0]
    assert not (tmp_path / "n.csv").exists()


def test_the_timecode_starts_at_the_takes_own_clock(model, rig, tmp_path, capsys):
    """A take whose Time column starts at 20.5 s (cut from a longer capture) keeps its place:
    `solve --livelink` and `export --format livelink` start the timecode there, the result
    keeps the start (/take start_s), re-exporting a Live Link file keeps its timecode, and a
    take without a clock starts at 0."""
    from jaxface.cli import main
    from jaxface.io import save_take
    from jaxface.solve.blendshapes import synthesize

    W = np.zeros((700, len(model.names)), np.float32)
    take = synthesize(model, rig, W, fps=60.0, seed=1).take  # 1,400 frames saved, 170 kept
    save_take(tmp_path / "full.trc", jaxface.Take(
        np.concatenate([take.markers] * 2), take.names, take.fps, take.units))
    assert main(["convert", str(tmp_path / "full.trc"), str(tmp_path / "cut.trc"),
                 "--frames", "1230:"]) == 0
    cut = jaxface.load_take(tmp_path / "cut.trc")
    assert cut.meta["times"][0] == pytest.approx(20.5)
    (tmp_path / "rig.json").write_text(json.dumps(rig.to_dict()))
    assert main(["solve", str(tmp_path / "cut.trc"), "--blendshapes", "demo", "--rig",
                 str(tmp_path / "rig.json"), "-o", str(tmp_path / "s.h5"), "--residual", "none",
                 "--livelink", str(tmp_path / "a.csv")]) == 0
    capsys.readouterr()
    import h5py

    with h5py.File(tmp_path / "s.h5") as f:
        assert f["take"].attrs["start_s"] == pytest.approx(20.5)
    a = read_livelink(tmp_path / "a.csv")
    assert a.start_seconds == pytest.approx(20.5)
    rows = (tmp_path / "a.csv").read_text().splitlines()
    assert rows[1].startswith("00:00:20:30.000,61,") and rows[2].startswith("00:00:20:31.")
    assert main(["export", str(tmp_path / "s.h5"), "--format", "livelink", "-o",
                 str(tmp_path / "b.csv")]) == 0
    assert (tmp_path / "b.csv").read_text().splitlines()[1].split(",")[0] == \
        rows[1].split(",")[0]
    assert main(["export", str(tmp_path / "a.csv"), "--format", "livelink", "-o",
                 str(tmp_path / "c.csv")]) == 0  # a Live Link file keeps its timecode
    assert read_livelink(tmp_path / "c.csv").start_seconds == pytest.approx(20.5)
    out = tmp_path / "nc.h5"  # no clock (the take made in memory): from 0
    from jaxface.solve.solver import Solver

    Solver(model, rig, residual=None).solve_to_h5(take.frames(0, 60), out)
    assert main(["export", str(out), "--format", "livelink", "-o", str(tmp_path / "d.csv")]) == 0
    assert (tmp_path / "d.csv").read_text().splitlines()[1].startswith("00:00:00:00.000,")
