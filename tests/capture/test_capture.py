"""Real capture data: readers, conversion, stabilisation, gaps, filtering, rig fitting."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaxface
from jaxface.capture.gaps import despike, fill_gaps, lowpass, repair_sparse_frames
from jaxface.capture.rigid import kabsch, umeyama
from jaxface.capture.stabilize import auto_stabilizers, stabilize
from jaxface.cli import main
from jaxface.face.rigfit import closest_point_triangles, fit_rig
from jaxface.io import save_take
from jaxface.io.csv import read_csv

from ..conftest import RENDER_PROBLEM, needs_animface, needs_ict


def _take(T=50, M=6, seed=0, gaps=True):
    rng = np.random.default_rng(seed)
    m = (rng.normal(size=(1, M, 3)) * 50 + 0.3 * np.cumsum(rng.normal(size=(T, M, 3)), 0))
    m = m.astype(np.float32)
    if gaps:
        m[5:9, 2] = np.nan
    return jaxface.Take(m, tuple(f"M{i}" for i in range(M)), 120.0, "mm")


@pytest.mark.parametrize("ext", ["trc", "c3d", "csv", "h5"])
def test_convert_round_trip_exact(tmp_path, ext):
    t = _take()
    p = tmp_path / f"t.{ext}"
    save_take(p, t)
    kw = {"units": "mm"} if ext == "csv" else {}
    r = jaxface.load_take(p, **kw) if kw else jaxface.load_take(p)
    assert r.names == t.names and r.fps == t.fps and r.units == "mm"
    np.testing.assert_array_equal(np.isnan(r.markers), np.isnan(t.markers))
    np.testing.assert_array_equal(np.nan_to_num(r.markers), np.nan_to_num(t.markers))


def test_the_header_says_how_long_a_take_is(tmp_path):
    """C3D and TRC headers give a take's length before it is read (the labeller starts its
    workers on it); other formats, and a file that is no take, say nothing."""
    from jaxface.io.takes import declared_seconds

    t = _take(T=300)  # 2.5 s at 120 fps
    for ext in ("c3d", "trc", "csv", "h5"):
        save_take(tmp_path / f"t.{ext}", t)
        got = declared_seconds(tmp_path / f"t.{ext}")
        assert got == (pytest.approx(2.5) if ext in ("c3d", "trc") else None), ext
    (tmp_path / "bad.c3d").write_bytes(b"\x02\x50" + bytes(100))
    (tmp_path / "bad.trc").write_text("PathFileType\t4\nDataRate\nx\n")
    for name in ("bad.c3d", "bad.trc", "missing.c3d"):
        assert declared_seconds(tmp_path / name) is None


def test_a_c3d_keeps_its_own_clock(tmp_path, capsys):
    """A C3D cut from a longer capture (its first frame is not 1) reads with its frames' times;
    a cut of it keeps its place, in C3D (header and TRIAL:ACTUAL_START_FIELD) and in TRC; one
    that starts at frame 1 has no clock of its own. A clock past the header's 65,535 frames
    travels in the TRIAL parameter alone."""
    ezc3d = pytest.importorskip("ezc3d")
    t = _take()
    save_take(tmp_path / "plain.c3d", t)
    assert jaxface.load_take(tmp_path / "plain.c3d").clock() is None
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [120.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = t.names
    p = np.ones((4, t.n_markers, t.n_frames))
    p[:3] = np.nan_to_num(t.markers).transpose(2, 1, 0)
    c["data"]["points"] = p
    c.add_parameter("POINT", "UNITS", "mm")
    c["header"]["points"]["first_frame"] = 240  # 0-based: the file's frame 241, at 2 s
    c.write(str(tmp_path / "cut.c3d"))
    r = jaxface.load_take(tmp_path / "cut.c3d")
    np.testing.assert_allclose(r.clock()[[0, -1]], [2.0, 2.0 + (t.n_frames - 1) / 120.0])
    assert main(["convert", str(tmp_path / "cut.c3d"), str(tmp_path / "cut2.c3d"),
                 "--frames", "3:"]) == 0
    again = jaxface.load_take(tmp_path / "cut2.c3d")
    assert again.clock()[0] == pytest.approx(2.0 + 3 / 120.0)
    assert ezc3d.c3d(str(tmp_path / "cut2.c3d"))["header"]["points"]["first_frame"] == 243
    save_take(tmp_path / "cut.trc", again)
    assert jaxface.load_take(tmp_path / "cut.trc").clock()[0] == pytest.approx(2.0 + 3 / 120.0)
    late = t.with_meta(times=1000.0 + np.arange(t.n_frames) / 120.0)  # frame 120,000
    save_take(tmp_path / "late.c3d", late)
    assert jaxface.load_take(tmp_path / "late.c3d").clock()[0] == pytest.approx(1000.0)


def test_convert_cli_chain(tmp_path, capsys):
    t = _take()
    save_take(tmp_path / "a.trc", t)
    assert main(["convert", str(tmp_path / "a.trc"), str(tmp_path / "b.c3d")]) == 0
    assert main(["convert", str(tmp_path / "b.c3d"), str(tmp_path / "c.csv")]) == 0
    assert main(["convert", str(tmp_path / "c.csv"), str(tmp_path / "d.h5"), "--units",
                 "mm"]) == 0
    r = jaxface.load_take(tmp_path / "d.h5")
    np.testing.assert_array_equal(np.nan_to_num(r.markers), np.nan_to_num(t.markers))


def test_motive_and_qualisys_csv(tmp_path):
    mot = tmp_path / "motive.csv"
    mot.write_text(
        "Format Version,1.23,Take Name,t1,Export Frame Rate,120.000000,Length Units,Millimeters\n"
        "\n"
        ",Type,Marker,Marker,Marker,Rigid Body,Rigid Body,Rigid Body\n"
        ",Name,Actor:Chin,Actor:Chin,Actor:Chin,Head,Head,Head\n"
        ",ID,1,1,1,2,2,2\n"
        ",,Position,Position,Position,Rotation,Rotation,Rotation\n"
        "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n"
        "0,0.000,1.5,2.5,3.5,0,0,0\n"
        "1,0.008,1.6,,3.6,0,0,0\n")
    t = read_csv(mot)
    assert t.names == ("Chin",) and t.fps == 120.0 and t.units == "mm"
    np.testing.assert_allclose(t.markers[0, 0], [1.5, 2.5, 3.5])
    assert np.isnan(t.markers[1, 0]).all()
    q = tmp_path / "qtm.csv"
    q.write_text("NO_OF_FRAMES\t2\nFREQUENCY\t100\nMARKER_NAMES\tA\tB\n"
                 "1.0\t2.0\t3.0\t0\t0\t0\n4.0\t5.0\t6.0\t7\t8\t9\n")
    t = read_csv(q)
    assert t.names == ("A", "B") and t.fps == 100.0
    assert np.isnan(t.markers[0, 1]).all() and t.markers[1, 1, 2] == 9.0


def test_reader_errors(tmp_path):
    (tmp_path / "bad.c3d").write_bytes(b"not a c3d file at all" * 10)
    with pytest.raises(jaxface.FileFormatError, match="not a C3D file"):
        jaxface.load_take(tmp_path / "bad.c3d")
    (tmp_path / "a.csv").write_text("Frame,Time,A_X,A_Y\n1,0,1,2\n")
    with pytest.raises(ValueError, match="marker 'A' lacks a Y or Z column|does not follow"):
        read_csv(tmp_path / "a.csv", units="mm")
    (tmp_path / "b.csv").write_text("Frame,Time,A_X,A_Y,A_Z\n1,0,1,2,3\n2,0.01,1,2,3\n")
    with pytest.raises(ValueError, match="CSV has no units"):
        read_csv(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("Frame,Time,A_X,A_Y,A_Z,A_X,A_Y,A_Z\n1,0,1,2,3,1,2,3\n"
                                    "2,0.01,1,2,3,1,2,3\n")
    with pytest.raises(ValueError, match="duplicate marker names"):
        read_csv(tmp_path / "c.csv", units="mm")
    (tmp_path / "d.csv").write_text("Frame,Time,A_X,A_Y,A_Z\n1,0,1,2\n")
    with pytest.raises(jaxface.FileFormatError, match="truncated row"):
        read_csv(tmp_path / "d.csv", units="mm")
    with pytest.raises(ValueError, match="unknown unit 'parsec'"):
        read_csv(tmp_path / "b.csv", units="parsec")
    # a C3D without labels: unlabelled slots, named for jaxface label
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [60]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("",)
    p = np.ones((4, 1, 3))
    c["data"]["points"] = p
    c.add_parameter("POINT", "UNITS", "mm")
    c.write(str(tmp_path / "nolabel.c3d"))
    with pytest.warns(UserWarning, match="1 of 1 point slots have no label"):
        assert jaxface.load_take(tmp_path / "nolabel.c3d").names == ("Unlabeled 1",)


def test_corrupt_files_give_messages_not_tracebacks(tmp_path, capsys):
    for ext, data in [("trc", b"PathFileType\t4\n\x00\x01garbage"), ("c3d", b"\x00" * 64),
                      ("csv", b"\xff\xfe\x00junk"), ("h5", b"\x89HDF\r\n\x1a\n broken")]:
        p = tmp_path / f"x.{ext}"
        p.write_bytes(data)
        rc = main(["convert", str(p), str(tmp_path / "y.trc")])
        err = capsys.readouterr().err
        assert rc == 2 and "error:" in err and "Traceback" not in err, (ext, err)


def test_kabsch_exact_on_rigid_motion():
    rng = np.random.default_rng(3)
    for _ in range(20):
        P = rng.normal(size=(7, 3))
        R = Rotation.random(random_state=rng.integers(1e9)).as_matrix()
        t = rng.normal(size=3) * 10
        R2, t2 = kabsch(P, P @ R.T + t)
        np.testing.assert_allclose(R2, R, atol=1e-10)
        np.testing.assert_allclose(t2, t, atol=1e-9)
    s, R3, t3 = umeyama(P, 2.5 * P @ R.T + t)
    assert s == pytest.approx(2.5) and np.allclose(R3, R)


def _rigid_take(T=40, outlier=False):
    rng = np.random.default_rng(1)
    A0 = rng.normal(size=(8, 3)) * 40
    R = Rotation.from_euler("xyz", rng.normal(size=(T, 3)) * 3, degrees=True).as_matrix()
    R[0] = np.eye(3)
    t = rng.normal(size=(T, 3)) * 5
    t[0] = 0
    A = np.einsum("tij,mj->tmi", R, A0) + t[:, None]
    # markers 6 and 7 move with expression on top of the head motion
    A[:, 6:] += np.sin(np.arange(T) / 5.0)[:, None, None] * 4.0
    if outlier:
        A[10:20, 2] += 8.0  # one stabiliser misbehaves
    return jaxface.Take(A.astype(np.float32), tuple(f"M{i}" for i in range(8)), 60.0, "mm"), R, t


def test_stabilize_removes_head_motion_and_is_robust():
    take, R, t = _rigid_take(outlier=True)
    st = stabilize(take, ["M0", "M1", "M2", "M3", "M4", "M5"])
    A0 = take.markers[0].astype(np.float64)
    # smooth robust weights: the misbehaving marker keeps a tiny weight (no on/off switch)
    np.testing.assert_allclose(st.take.markers[:, :2], A0[None, :2].repeat(40, 0), atol=5e-3)
    np.testing.assert_allclose(st.rotation, R, atol=1e-4)
    assert (st.weights[10:20, 2] < 0.01).all() and (st.weights[:10, 2] > 0.9).all()
    assert set(np.nonzero(st.rejected >= 0)[0]) == set(range(10, 20))
    assert (st.rejected[10:20] == 2).all()
    picked = auto_stabilizers(take, k=4)
    assert "M6" not in picked and "M7" not in picked


def test_stabilize_has_no_jumps_when_a_marker_drifts():
    """A stabiliser that drifts away gradually is down-weighted gradually: the head transform
    changes smoothly (the old one-marker-left-out refit jumped when it switched on)."""
    take, R, t = _rigid_take(T=60)
    A = take.markers.astype(np.float64)
    A[:, 2] += np.clip((np.arange(60) - 10) * 0.4, 0, None)[:, None] * np.array([1.0, 0, 0])
    st = stabilize(jaxface.Take(A.astype(np.float32), take.names, 60.0, "mm"),
                   ["M0", "M1", "M2", "M3", "M4", "M5"])
    clean = st.take.markers[:, [0, 1, 3, 4, 5]].astype(np.float64)
    jump = np.linalg.norm(np.diff(clean, axis=0), axis=-1).max()
    assert jump < 0.12, jump  # mm (the old switching refit: 0.27); the drift is 0.4 mm a frame
    assert st.weights[-1, 2] < 0.05 and st.weights[5, 2] > 0.9


def test_stabilize_with_gaps_in_the_neutral_frame():
    take, R, t = _rigid_take(T=60)
    A = take.markers.astype(np.float64)
    A[0, [0, 3]] = np.nan  # two stabilisers missing in the neutral frame
    A[20:25, :5] = np.nan  # too few stabilisers: the transform is interpolated, with a warning
    with pytest.warns(UserWarning, match="interpolated"):
        st = stabilize(jaxface.Take(A.astype(np.float32), take.names, 60.0, "mm"),
                       ["M0", "M1", "M2", "M3", "M4", "M5"])
    A0 = take.markers[0].astype(np.float64)
    ok = np.r_[0:20, 25:60]
    np.testing.assert_allclose(st.take.markers[ok][:, [1, 2, 4, 5]],
                               A0[None, [1, 2, 4, 5]].repeat(ok.size, 0), atol=1e-3)
    np.testing.assert_allclose(st.rotation[ok], R[ok], atol=1e-5)
    assert st.interpolated[20:25].all() and not st.interpolated[ok].any()


def test_auto_stabilizers_leave_moving_markers_out():
    take, _, _ = _rigid_take()
    named = jaxface.Take(take.markers, ("ForeHead_M", "ForeHead_L", "ForeHead_R", "NoseTop",
                                        "Lcheek_Up", "Chin", "Mouth_Up", "Jaw_L"), 60.0, "mm")
    picked = auto_stabilizers(named)
    assert not {"Lcheek_Up", "Chin", "Mouth_Up", "Jaw_L"} & set(picked)
    assert "Lcheek_Up" in auto_stabilizers(named, include_moving=True)
    # a row of brow markers that rises together is rigid to itself, but not to the head
    # markers, which stay rigid to each other; and a collinear pick is spread
    rng = np.random.default_rng(4)
    T = 80
    head = rng.normal(size=(4, 3)) * 40
    brows = np.stack([np.linspace(-40, 40, 6), np.full(6, 30.0), np.full(6, 20.0)], 1)
    raise_ = np.sin(np.arange(T) / 6.0)[:, None, None] * np.array([0, 6.0, 0])
    A = np.concatenate([np.repeat(head[None], T, 0), brows[None] + raise_], axis=1)
    names = ("ForeHead_M", "NoseTop", "Temple_L", "Temple_R") + tuple(f"Brow{i}" for i in
                                                                      range(6))
    pick = auto_stabilizers(jaxface.Take(A.astype(np.float32), names, 60.0, "mm"), k=4)
    assert set(pick) == {"ForeHead_M", "NoseTop", "Temple_L", "Temple_R"}
    line = np.stack([np.linspace(-40, 40, 5), np.zeros(5), np.zeros(5)], 1)
    B = np.concatenate([line, [[0.0, 30.0, 10.0]]])  # five on a line, one off it
    pick = auto_stabilizers(jaxface.Take(np.repeat(B[None], 10, 0).astype(np.float32),
                                         tuple("ABCDEF"), 60.0, "mm"), k=3)
    assert "F" in pick  # not three collinear markers


def test_stabilize_errors():
    take, _, _ = _rigid_take()
    with pytest.raises(ValueError, match="the take lacks marker"):
        stabilize(take, ["M0", "M1", "Nope"])
    with pytest.raises(ValueError, match="at least 3 stabilising markers"):
        stabilize(take, ["M0", "M1"])


def test_keep_head_motion_reapplies_rigid_motion(demo):
    """Head motion removed and re-applied: the mesh moves rigidly with the head."""
    T = demo.take.n_frames
    R = Rotation.from_euler("y", np.linspace(0, 8, T)[:, None], degrees=True).as_matrix()
    t = np.zeros((T, 3))
    t[:, 0] = np.linspace(0, 20.0, T)
    A = demo.take.markers.astype(np.float64)
    c = A[0].mean(0)
    moved = np.einsum("tij,tmj->tmi", R, A - c) + c + t[:, None]
    take = jaxface.Take(moved.astype(np.float32), demo.take.names, 60.0, "mm")
    # markers that no demo expression moves (the forehead moves with the brows)
    stab_names = ["Temple_L", "Temple_R", "NoseBridge", "NoseTip", "EyeDown_L", "EyeDown_R",
                  "Cheekbone_L", "Cheekbone_R", "ForeHead_M"]
    st = stabilize(take, stab_names)
    rec = jaxface.Reconstructor(demo.mesh, demo.rig, method="rbf")
    still = rec.reconstruct(demo.take)
    P = rec.reconstruct(st.take, head=st.keeping(True))
    Q = rec.reconstruct(st.take)
    np.testing.assert_allclose(Q, still, atol=2e-3)  # stabilised == the unmoved take
    # with the motion kept, every frame is a rigid motion of the stabilised result
    for f in (T // 2, T - 1):
        Rk, tk = kabsch(Q[f], P[f])
        np.testing.assert_allclose(Q[f] @ Rk.T + tk, P[f], atol=2e-3)
        ang = np.degrees(np.arccos((np.trace(Rk) - 1) / 2))
        assert abs(ang - 8 * f / (T - 1)) < 0.2


def test_fill_filter_despike():
    t = _take(T=200, gaps=False)
    m = t.markers.copy()
    m[50:60, 1] = np.nan
    m[120:160, 3] = np.nan  # a long gap
    g = jaxface.Take(m, t.names, t.fps, t.units)
    for method in ("linear", "cubic", "rigid"):
        f, rep = fill_gaps(g, method, max_gap_s=0.2)
        assert not f.missing[50:60, 1].any()
        assert f.missing[120:160, 3].all()  # longer than max gap: left
        assert rep["left_missing"] == 40
        err = np.abs(f.markers[50:60, 1] - t.markers[50:60, 1]).max()
        assert err < 6.0, (method, err)
    lin, _ = fill_gaps(g, "linear")
    np.testing.assert_allclose(lin.markers[55, 1], (m[49, 1] * 5 + m[60, 1] * 6) / 11,
                               rtol=1e-5)
    # low-pass: a 50 Hz wiggle on a 1 Hz motion is removed, gaps stay gaps
    time_ = np.arange(240) / 120.0
    x = np.sin(2 * np.pi * time_)[:, None, None] * np.ones((1, 1, 3))
    noisy = x + 0.1 * np.sin(2 * np.pi * 50 * time_)[:, None, None]
    noisy[100:110] = np.nan
    lp, _ = lowpass(jaxface.Take(noisy, ("A",), 120.0, "mm"), 6.0)
    assert np.isnan(lp.markers[100:110]).all()
    inner = np.r_[20:80, 130:220]  # away from the run ends (filtfilt edge transients)
    assert np.abs(lp.markers[inner] - x[inner]).max() < 0.02
    with pytest.raises(ValueError, match="Nyquist"):
        lowpass(jaxface.Take(noisy, ("A",), 120.0, "mm"), 80.0)
    # spikes become gaps
    sp = t.markers.copy()
    sp[30, 0] += 100.0
    d, rep = despike(jaxface.Take(sp, t.names, t.fps, t.units), max_speed=2000.0)
    assert rep["spikes"] == 1 and np.isnan(d.markers[30, 0]).all()


def test_repair_sparse_frames():
    t = _take(T=20, M=6, gaps=False)
    m = t.markers.copy()
    m[7, 2:] = np.nan
    r, bad = repair_sparse_frames(jaxface.Take(m, t.names, t.fps, t.units), need=4)
    assert bad == [7]
    np.testing.assert_allclose(r.markers[7, 3], (m[6, 3] + m[8, 3]) / 2, rtol=1e-5)


def test_project_to_mesh_and_closest_point():
    a, b, c = np.array([[0, 0, 0.0]]), np.array([[1, 0, 0.0]]), np.array([[0, 1, 0.0]])
    q, bary = closest_point_triangles(np.array([[0.2, 0.2, 1.0]]), a, b, c)
    np.testing.assert_allclose(q, [[0.2, 0.2, 0]])
    np.testing.assert_allclose(bary, [[0.6, 0.2, 0.2]])
    q, bary = closest_point_triangles(np.array([[2.0, -1.0, 0.0]]), a, b, c)
    np.testing.assert_allclose(q, [[1, 0, 0]])


def test_rig_fit_recovers_a_known_rig(demo, tmp_path):
    """Markers = a scaled, rotated, shifted copy of the rig's points: the fit finds them."""
    rig = demo.rig
    cp = rig.control_points(demo.mesh.vertices)
    R = Rotation.from_euler("xyz", [5, -10, 3], degrees=True).as_matrix()
    A0 = (cp @ R.T) * 10.0 * 1.1 + [100, 1500, 40]  # mm, actor 10 % larger
    take = jaxface.Take(np.repeat(A0[None], 3, 0).astype(np.float32), rig.marker_names,
                        60.0, "mm")
    lm = {n: int(rig.marker_vertices[rig.index(n), 0]) for n in
          ["NoseTip", "MouthCorner_L", "MouthCorner_R", "Chin_M", "EyeOut_L", "EyeOut_R"]}
    fitted, rep = fit_rig(demo.mesh, take, lm)
    fp = fitted.control_points(demo.mesh.vertices)
    assert np.linalg.norm(fp - cp, axis=1).max() < 0.05  # cm
    assert rep["scale"] == pytest.approx(0.1 / 1.1, rel=1e-3) and not rep["suspects"]
    with pytest.raises(ValueError, match="the take lacks marker"):
        fit_rig(demo.mesh, take, {**lm, "Nope": 3})
    with pytest.raises(ValueError, match="at least 4"):
        fit_rig(demo.mesh, take, {"NoseTip": 1})
    # CLI
    (tmp_path / "lm.json").write_text(json.dumps(lm))
    from jaxface.face.mesh import save_obj
    from jaxface.io.trc import write_trc

    write_trc(tmp_path / "t.trc", take)
    save_obj(tmp_path / "f.obj", demo.mesh.vertices, demo.mesh.faces)
    png = [] if RENDER_PROBLEM else ["--png", str(tmp_path / "fit.png")]  # no EGL: no picture
    assert main(["rig", "fit", "--mesh", str(tmp_path / "f.obj"), "--take",
                 str(tmp_path / "t.trc"), "--landmarks", str(tmp_path / "lm.json"), "-o",
                 str(tmp_path / "rig.json"), *png]) == 0
    if png:
        import imageio.v2 as imageio

        img = imageio.imread(tmp_path / "fit.png")[..., :3].astype(float)
        r_, g_, b_ = img[..., 0], img[..., 1], img[..., 2]
        # markers coloured by their residual over the whole range: blue (small), red (large)
        assert ((b_ > r_ + 60) & (b_ > 120)).sum() > 50
        assert ((r_ > b_ + 90) & (r_ > g_ + 60)).sum() > 20
    r2 = jaxface.load_rig(tmp_path / "rig.json", demo.mesh)
    assert np.linalg.norm(r2.control_points(demo.mesh.vertices) - cp, axis=1).max() < 0.05


def test_stabilize_from_rig_list(tmp_path, demo, capsys):
    from jaxface.face.mesh import save_obj
    from jaxface.io.trc import write_trc

    write_trc(tmp_path / "t.trc", demo.take)
    save_obj(tmp_path / "f.obj", demo.mesh.vertices, demo.mesh.faces)
    d = demo.rig.to_dict()
    args = ["reconstruct", str(tmp_path / "t.trc"), "--mesh", str(tmp_path / "f.obj"), "--rig",
            str(tmp_path / "rig.json"), "-o", str(tmp_path / "o.h5"), "--stabilize", "rig",
            "--no-progress"]
    (tmp_path / "rig.json").write_text(json.dumps(d))
    assert main(args) == 2
    assert "the rig has no 'stabilize' marker list" in capsys.readouterr().err
    d["stabilize"] = ["Temple_L", "Temple_R", "NoseBridge", "NoseTip"]
    (tmp_path / "rig.json").write_text(json.dumps(d))
    assert main(args) == 0
    assert "stabilized on 4 markers" in capsys.readouterr().out


def test_reconstruct_cli_with_preprocessing(tmp_path, demo, capsys):
    from jaxface.face.mesh import save_obj
    from jaxface.io.trc import write_trc

    m = demo.take.markers.copy()
    m[20:25, 5] = np.nan
    write_trc(tmp_path / "t.trc", jaxface.Take(m, demo.take.names, 60.0, "mm"))
    save_obj(tmp_path / "f.obj", demo.mesh.vertices, demo.mesh.faces)
    (tmp_path / "rig.json").write_text(json.dumps(demo.rig.to_dict()))
    rc = main(["reconstruct", str(tmp_path / "t.trc"), "--mesh", str(tmp_path / "f.obj"),
               "--rig", str(tmp_path / "rig.json"), "-o", str(tmp_path / "o.h5"),
               "--stabilize", "auto", "--keep-head-motion", "--fill", "cubic", "--max-gap",
               "0.5", "--filter-hz", "12", "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0 and "stabilize auto: picked" in out and "fill (cubic): 5 samples" in out
    with jaxface.open_result(tmp_path / "o.h5") as r:
        assert r.file["take/head_rotation"].shape == (demo.take.n_frames, 3, 3)
        assert r.file["take/head_translation"].shape == (demo.take.n_frames, 3)


@needs_ict
@needs_animface
def test_real_animface_take_end_to_end():
    from ..conftest import ANIMFACE, ICT, ROOT

    d = np.load(ICT / "ict_face.npz")
    mesh = jaxface.Mesh(d["neutral"][:9409], d["faces"][:9230])
    take = jaxface.load_take(ANIMFACE / "JawMoCap.trc").frames(0, 300)
    lm = json.loads((ROOT / "docs" / "examples" / "animface_landmarks.json").read_text())
    rig, rep = fit_rig(mesh, take, lm["markers"])
    assert rep["mean_distance_mm"] < 5.0 and 0.08 < rep["scale"] < 0.11
    st = stabilize(take, auto_stabilizers(take))
    assert np.nanmean(st.rms) < 1.0  # mm
    P = jaxface.Reconstructor(mesh, rig, method="rbf").reconstruct(st.take)
    assert np.isfinite(P).all()
    # the mouth opens: lower-lip markers move down in mesh space by centimetres
    i = rig.index("Mouth_Down")
    pos = np.einsum("k,tkd->td", rig.marker_weights[i], P[:, rig.marker_vertices[i]])
    assert np.ptp(pos[:, 1]) > 1.0


def _blenderface_csv(path, take, lead=5, tail=3):
    """The glue-dot CSV layout of another lab: ';' separated, NA for missing, NAME_x/_y/_z,
    a Frame column but no time and no units, a trailing text column, empty leading and trailing
    frames."""
    T, M = take.n_frames, take.n_markers
    head = ["Frame"] + [f"{n}_{a}" for n in take.names for a in "xyz"] + ["Stimulustype"]
    rows = [";".join(head)]
    for t in range(lead + T + tail):
        k = t - lead
        if 0 <= k < T:
            vals = ["NA" if np.isnan(v) else f"{v:.6f}" for v in take.markers[k].ravel()]
        else:
            vals = ["NA"] * (3 * M)
        rows.append(";".join([str(t)] + vals + ["smile" if t % 2 else "neutral"]))
    path.write_text("\n".join(rows) + "\n")


def test_other_labs_csv_trimmed_with_flags(tmp_path, demo, capsys):
    take = demo.take.frames(0, 30)
    m = take.markers.copy()
    m[3, 2] = np.nan
    take = jaxface.Take(m, take.names, 60.0, take.units)
    _blenderface_csv(tmp_path / "g.csv", take)
    with pytest.warns(UserWarning, match="'Stimulustype'"):
        t = read_csv(tmp_path / "g.csv", units="mm", fps=60.0)
    assert t.n_frames == 38 and np.isnan(t.markers[8, 2]).all()
    # the CLI names its flags, not keyword arguments
    assert main(["convert", str(tmp_path / "g.csv"), str(tmp_path / "g.trc")]) == 2
    err = capsys.readouterr().err
    assert "use --fps" in err and "fps=" not in err
    assert main(["convert", str(tmp_path / "g.csv"), str(tmp_path / "g.trc"), "--fps", "60"]) == 2
    assert "use --units mm" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "g.csv"), str(tmp_path / "g.trc"), "--fps", "60",
                 "--units", "mm"]) == 0
    assert "trimmed 5 leading and 3 trailing" in capsys.readouterr().out
    back = jaxface.load_take(tmp_path / "g.trc")
    assert back.n_frames == 30 and back.fps == 60.0
    np.testing.assert_allclose(back.markers, take.markers, atol=1e-5)
    # --frames START:END, --units overriding a header, bad values named
    assert main(["convert", str(tmp_path / "g.trc"), str(tmp_path / "h.h5"), "--frames",
                 "10:20", "--units", "cm", "--fps", "120"]) == 0
    h = jaxface.load_take(tmp_path / "h.h5")
    assert (h.n_frames, h.units, h.fps) == (10, "cm", 120.0)
    np.testing.assert_array_equal(h.markers, back.markers[10:20])
    for bad, msg in ((["--frames", "abc"], "--frames: expected START:END"),
                     (["--frames", "20:10"], "0 <= START < END"),
                     (["--fps", "0"], "--fps: expected a number > 0"),
                     (["--units", "furlong"], "--units")):
        assert main(["convert", str(tmp_path / "g.trc"), str(tmp_path / "x.h5"), *bad]) == 2
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()


def test_gappy_neutral_frame_end_to_end(tmp_path, demo, capsys):
    """30 % of the samples missing, the neutral frame included, with head motion:
    stabilisation, fill and the cross map all work; --neutral-frame auto is reported."""
    from jaxface.face.mesh import save_obj
    from jaxface.io.trc import write_trc

    T = demo.take.n_frames
    R = Rotation.from_euler("y", np.linspace(0, 6, T)[:, None], degrees=True).as_matrix()
    A = demo.take.markers.astype(np.float64)
    c = A[0].mean(0)
    A = np.einsum("tij,tmj->tmi", R, A - c) + c
    rng = np.random.default_rng(0)
    A[rng.random(A.shape[:2]) < 0.3] = np.nan
    A[0, :10] = np.nan
    write_trc(tmp_path / "g.trc", jaxface.Take(A.astype(np.float32), demo.take.names, 60.0,
                                              demo.take.units))
    save_obj(tmp_path / "f.obj", demo.mesh.vertices, demo.mesh.faces)
    (tmp_path / "rig.json").write_text(json.dumps(demo.rig.to_dict()))
    base = ["reconstruct", str(tmp_path / "g.trc"), "--mesh", str(tmp_path / "f.obj"), "--rig",
            str(tmp_path / "rig.json"), "--no-progress", "--stabilize", "auto"]
    ref = demo.truth()
    for extra in (["--fill", "none"], ["--fill", "cubic"], ["--neutral-frame", "5", "--fill",
                  "none"], ["--neutral-frame", "auto", "--fill", "linear"]):
        out = tmp_path / "o.h5"
        assert main(base + ["-o", str(out)] + extra) == 0, extra
        text = capsys.readouterr().out
        with jaxface.open_result(out) as r:
            P = r.vertices[()]
        assert np.isfinite(P).all()
        if extra[:2] == ["--neutral-frame", "auto"]:
            assert "neutral frame auto: frame" in text
        else:  # the expression is recovered, head motion removed (cm; truth at rest pose)
            err = np.linalg.norm(P - ref, axis=-1).mean()
            assert err < 0.15, (extra, err)  # complete take 0.05-0.10; here 0.06-0.12
