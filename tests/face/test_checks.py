"""jaxface check: each injected fault found, named and located; quiet on clean takes."""

import json
import pathlib

import numpy as np
import pytest

import jaxface
from jaxface.capture.checks import check_take
from jaxface.cli import main
from jaxface.face.checks import check_all, check_names, rig_fit
from jaxface.face.mesh import save_obj
from jaxface.io.trc import write_trc

SHARED = pathlib.Path(__file__).resolve().parents[3] / "shared" / "data"


@pytest.fixture(scope="module")
def scene():
    return jaxface.synth.demo_scene(n_frames=240, noise_mm=0.1)


def _with(take, markers=None, **meta):
    return jaxface.Take(take.markers if markers is None else markers, take.names, take.fps,
                        take.units, {**take.meta, **meta})


def _codes(found):
    return [f.code for f in found]


def test_clean_take_is_quiet(scene):
    assert check_all(scene.take, scene.rig, scene.mesh) == []


@pytest.mark.skipif(not (SHARED / "animface" / "JawMoCap.trc").is_file(),
                    reason="../shared/data not found")
@pytest.mark.parametrize("name", ["JawMoCap", "CheeksMoCap"])
def test_clean_real_takes_are_quiet(name):
    assert check_take(jaxface.load_take(SHARED / "animface" / f"{name}.trc")) == []


def test_rate_against_the_time_column(scene):
    t = scene.take
    found = check_take(_with(t, times=np.arange(t.n_frames) / 50.0), cheap=True)
    assert _codes(found) == ["rate"]
    assert "declares 60 fps but its Time column advances 0.02 s a frame (50 fps)" in \
        found[0].message and "--fps 50" in found[0].advice
    times = np.arange(t.n_frames) / 60.0
    times[100:] += 0.1  # dropped frames
    assert "steps unevenly at 1 frame(s)" in check_take(_with(t, times=times), cheap=True)[0].line()


def test_units_dead_jitter_and_spikes(scene):
    t = scene.take
    metres = jaxface.Take(t.markers / 1000.0, t.names, t.fps, "mm")  # metres read as mm
    f = check_take(metres, cheap=True)
    assert _codes(f) == ["units"] and "--units m" in f[0].advice, [x.line() for x in f]
    assert "the markers span 0.1" in f[0].message
    m = t.markers.copy()
    m[:, 3] = m[0, 3]  # a frozen channel
    rng = np.random.default_rng(0)
    m[:, 7] += rng.normal(scale=1.5, size=m[:, 7].shape)  # a noisy camera
    m[120, 11] += 15.0  # a spike
    found = {f.code: f for f in check_take(_with(t, m), cheap=True)}
    assert found["dead"].markers == (t.names[3],)
    assert found["jitter"].markers == (t.names[7],)
    assert found["spike"].markers == (t.names[11],) and found["spike"].frames == (120, 120)


def test_swap_found_with_both_names_and_the_frames(scene):
    t = scene.take
    rest = np.nanmedian(t.markers, axis=0)
    D = np.linalg.norm(rest[:, None] - rest[None], axis=2)
    np.fill_diagonal(D, np.inf)
    a = 10
    b = int(np.argmin(np.where(D[a] > 5.0, D[a], np.inf)))  # a neighbour more than 5 mm off
    m = t.markers.copy()
    m[80:150, [a, b]] = m[80:150, [b, a]]
    found = [f for f in check_take(_with(t, m), cheap=True) if f.code == "swap"]
    assert len(found) == 1, [f.line() for f in found]
    assert set(found[0].markers) == {t.names[a], t.names[b]} and found[0].frames == (80, 149)


def test_neutral_frame(scene):
    t = scene.take
    disp = np.linalg.norm(t.markers - t.markers[0], axis=2).mean(1)
    peak = int(np.argmax(disp))  # the strongest expression
    found = [f for f in check_take(t, neutral_frame=peak, cheap=True) if f.code == "neutral"]
    assert len(found) == 1 and f"--neutral-frame {found[0].values['best']}" in found[0].advice
    m = t.markers.copy()
    m[0, :2] = np.nan
    found = [f for f in check_take(_with(t, m), cheap=True) if f.code == "neutral"]
    assert "2 marker(s) are missing in the neutral frame" in found[0].line()


def test_names_against_the_rig():
    rig = ["EyeBlinkLeft", "Jaw_Open", "MouthLeft", "Chin", "Nose"]
    take = ["eyeBlinkLeft", "jaw-open", "MouthLeftt", "Nose", "Stray"]
    lines = [f.line() for f in check_names(take, rig)]
    assert "rig 'EyeBlinkLeft' / take 'eyeBlinkLeft'" in lines[0]
    assert "rig 'Jaw_Open' / take 'jaw-open'" in lines[0]
    assert "rig 'MouthLeft' ~ take 'MouthLeftt'" in lines[1]
    assert "the take lacks 1 of the rig's 5 markers [Chin]" in lines[2]
    assert "the take has 1 marker(s) the rig does not name (5 markers for a 5-marker rig)" \
        in lines[3]


def test_rig_misfit_found_and_refused(scene, tmp_path, capsys):
    good = rig_fit(scene.take, scene.rig, scene.mesh)
    assert good["max_rel"] < 0.01
    rng = np.random.default_rng(1)
    wrong = jaxface.Rig(scene.rig.marker_names,
                        rng.permutation(scene.mesh.n_vertices)[:scene.rig.n_markers][:, None],
                        np.ones((scene.rig.n_markers, 1)), units=scene.rig.units)
    found = check_all(scene.take, wrong, scene.mesh)
    assert _codes(found) == ["rig-fit"] and len(found[0].markers) == 3
    save_obj(tmp_path / "m.obj", scene.mesh.vertices, scene.mesh.faces)
    (tmp_path / "bad.json").write_text(json.dumps(wrong.to_dict()))
    write_trc(tmp_path / "t.trc", scene.take.frames(0, 60))
    cmd = ["reconstruct", str(tmp_path / "t.trc"), "--mesh", str(tmp_path / "m.obj"), "--rig",
           str(tmp_path / "bad.json"), "-o", str(tmp_path / "o.h5"), "--no-progress"]
    assert main(cmd) == 2
    err = capsys.readouterr().err
    assert "--rig: the rig does not fit the mesh" in err and "--allow-rig-misfit" in err
    assert main(cmd + ["--allow-rig-misfit"]) == 0
    err = capsys.readouterr().err
    assert "jaxface: warning: check: rig-fit: the rig does not fit the mesh" in err


def test_check_command(scene, tmp_path, capsys):
    write_trc(tmp_path / "clean.trc", scene.take)
    assert main(["check", str(tmp_path / "clean.trc")]) == 0
    assert "no findings" in capsys.readouterr().out
    m = scene.take.markers.copy()
    m[:, 3] = m[0, 3]
    write_trc(tmp_path / "dead.trc", _with(scene.take, m))
    assert main(["check", str(tmp_path / "dead.trc")]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("dead: 1 marker(s) never move") and "1 finding(s)" in out[-1]
    assert main(["check", str(tmp_path / "dead.trc"), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["findings"][0]["code"] == "dead" and doc["findings"][0]["markers"] == [
        scene.take.names[3]]
    assert main(["check", str(tmp_path / "nope.trc")]) == 2
    assert "jaxface check: error:" in capsys.readouterr().err


def test_one_rig_fit_for_rig_fit_the_report_and_check(scene, tmp_path, capsys):
    """``rig fit``, the report's Rig fit section and ``check`` measure the rig fit the same
    way (a frame's markers fitted by a similarity onto their control points): same numbers."""
    from jaxface.viz.report import rig_fit_residual
    from jaxface.viz.takeview import ResultView

    save_obj(tmp_path / "m.obj", scene.mesh.vertices, scene.mesh.faces)
    t = scene.take
    noise = np.random.default_rng(2).normal(scale=1.0, size=t.markers.shape)
    noisy = jaxface.Take(t.markers + noise, t.names, t.fps, t.units)
    write_trc(tmp_path / "t.trc", noisy)
    idx = scene.rig.marker_vertices[:, 0]
    lm = {n: int(idx[k]) for k, n in enumerate(t.names) if k % 6 == 0}
    (tmp_path / "lm.json").write_text(json.dumps({"markers": lm}))
    assert main(["rig", "fit", "--mesh", str(tmp_path / "m.obj"), "--take", str(tmp_path / "t.trc"),
                 "--landmarks", str(tmp_path / "lm.json"), "-o", str(tmp_path / "rig.json")]) == 0
    out = capsys.readouterr().out
    rig = jaxface.load_rig(tmp_path / "rig.json", scene.mesh)
    fit = rig_fit(noisy, rig, scene.mesh, 0)
    assert f"rig fit at frame 0 (its markers fitted by a similarity onto their control points): " \
           f"mean {fit['mean_mm']:.2f} mm, max {fit['max_mm']:.2f} mm" in out
    jaxface.Reconstructor(scene.mesh, rig, method="rbf").reconstruct_to_h5(noisy, tmp_path / "r.h5")
    with jaxface.open_result(tmp_path / "r.h5") as r:
        rep = rig_fit_residual(ResultView(r))
    np.testing.assert_allclose(np.mean(list(rep.values())), fit["mean_mm"], rtol=1e-4)
    np.testing.assert_allclose(max(rep.values()), fit["max_mm"], rtol=1e-4)
