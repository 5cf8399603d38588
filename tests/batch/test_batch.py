import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

import jaxface
from jaxface.batch.runner import load_manifest, run_batch
from jaxface.face.mesh import save_obj
from jaxface.io import save_take
from jaxface.utils.outputs import _HOST

from ..conftest import RENDER_PROBLEM


@pytest.fixture(scope="module")
def day(tmp_path_factory, demo):
    d = tmp_path_factory.mktemp("day")
    save_obj(d / "face.obj", demo.mesh.vertices, demo.mesh.faces)
    (d / "rig.json").write_text(json.dumps(demo.rig.to_dict()))
    (d / "takes").mkdir()
    for i in range(3):
        save_take(d / "takes" / f"t{i}.trc", demo.take.frames(0, 40 + 10 * i))
    (d / "m.toml").write_text(
        'mesh = "face.obj"\nrig = "rig.json"\nmethod = "rbf"\ntakes = ["takes/*.trc"]\n'
        '[params]\nkernel = "linear"\n[overrides.t1]\nneutral_frame = 3\nframes = [0, 30]\n')
    return d


def test_manifest_validation(day, tmp_path):
    m = load_manifest(day / "m.toml")
    assert [j.name for j in m.jobs] == ["t0", "t1", "t2"]
    assert m.jobs[1].options == {"neutral_frame": 3, "frames": [0, 30]}
    bad = tmp_path / "b.json"
    for d, msg in [
        ({"mesh": str(day / "face.obj"), "rig": str(day / "rig.json"), "takes": ["nope.trc"]},
         "take 'nope': file not found"),
        ({"mesh": str(day / "nope.obj"), "rig": str(day / "rig.json"), "takes": []},
         "mesh file not found"),
        ({"mesh": str(day / "face.obj"), "rig": str(day / "rig.json"), "method": "magic",
          "takes": []}, "unknown method 'magic'"),
        ({"mesh": str(day / "face.obj"), "rig": str(day / "rig.json"),
          "takes": [str(day / "takes" / "*.trc")], "overrides": {"t0": {"speed": 2}}},
         "take 't0': unknown option"),
    ]:
        bad.write_text(json.dumps(d))
        with pytest.raises(ValueError, match=msg):
            load_manifest(bad)


def test_batch_runs_resumes_and_reports_failures(day, tmp_path, demo):
    out = tmp_path / "out"
    s = run_batch(day / "m.toml", out, workers=1, progress=False)
    assert s["done"] == 3 and s["failed"] == 0
    with jaxface.open_result(out / "t1.h5") as r:
        assert r.vertices.shape[0] == 30 and r.attrs["params"]["neutral_frame"] == 3
    with jaxface.open_result(out / "t0.h5") as r:
        ref = jaxface.Reconstructor(demo.mesh, demo.rig,
                                    method="rbf").reconstruct(demo.take.frames(0, 40))
        np.testing.assert_allclose(r.vertices[()], ref, atol=1e-5)
    # one HTML report per take and an index linking them (a report needs off-screen GL)
    index = (out / "index.html").read_text()
    for r in s["takes"]:
        if RENDER_PROBLEM:
            assert "off-screen rendering is not available" in r["report_error"]
            continue
        assert f'href="{r["take"]}.html"' in index
        assert "data:image/png;base64," in (out / f"{r['take']}.html").read_text()
    # second run: everything skipped, the operator came from the cache
    s2 = run_batch(day / "m.toml", out, workers=1, progress=False)
    assert s2["skipped"] == 3 and s2["done"] == 0
    # the rerun's index still shows what the first run made
    index = (out / "index.html").read_text()
    assert "Batch: 3 takes" in index and index.count("done (earlier run)") == 3
    assert "<td>30</td>" in index and "<td>40</td>" in index and "<td>0</td>" not in index
    assert [r["frames"] for r in s2["takes"]] == [40, 30, 60]
    assert any(n.startswith("operator-") for n in os.listdir(day / ".jaxface-cache"))
    # a half-written take (killed run: only a temp file, or a stale output) is redone
    os.remove(out / "t2.h5")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a process id that no longer runs: a killed writer's partial is stale
    stale = out / f".t2.partial-{_HOST}-{dead.pid}-0123456789ab.h5"
    stale.write_bytes(b"half")
    live = out / f".t2.partial-{_HOST}-{os.getpid()}-0123456789ab.h5"
    live.write_bytes(b"being written")  # a running writer's partial stays
    with h5py.File(out / "t0.h5", "r+") as f:
        f["animation/vertices"].attrs["input_sha256"] = "stale"
    # t1's data bytes damaged after it completed: the sidecar checksum no longer matches
    with h5py.File(out / "t1.h5", "r") as f:
        at = f["animation/vertices"].id.get_chunk_info(0).byte_offset + 100
    with open(out / "t1.h5", "r+b") as fh:
        fh.seek(at)
        b = fh.read(1)
        fh.seek(at)
        fh.write(bytes([b[0] ^ 0xFF]))
    with h5py.File(out / "t1.h5", "r") as f:  # still a readable file, with a changed vertex
        f["animation/vertices"][0]
    s3 = run_batch(day / "m.toml", out, workers=1, progress=False, report=False)
    assert {r["take"]: r["status"] for r in s3["takes"]} == {"t0": "done", "t1": "done",
                                                           "t2": "done"}
    assert not stale.exists() and live.exists()
    live.unlink()
    assert (out / "t1.h5.sha256").read_text().split()[1] == "t1.h5"
    # a take whose markers the rig lacks fails alone, named in the summary
    t = demo.take.frames(0, 20)
    save_take(day / "takes" / "t9.trc", t.select(t.names[:-3]))
    try:
        s4 = run_batch(day / "m.toml", out, workers=1, progress=False, report=False)
    finally:
        os.remove(day / "takes" / "t9.trc")
    bad = [r for r in s4["takes"] if r["status"] == "failed"]
    assert len(bad) == 1 and "take 't9'" in bad[0]["error"] and "lacks" in bad[0]["error"]
    summary = json.loads((out / "batch_summary.json").read_text())
    assert summary["failed"] == 1 and summary["skipped"] == 3


def test_process_pool_and_dask_give_the_same_files(day, tmp_path):
    pytest.importorskip("dask.distributed")
    from dask.distributed import LocalCluster

    # the reports are the resume test's; here only the reconstructions are compared
    a = run_batch(day / "m.toml", tmp_path / "pool", workers=2, progress=False, report=False)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        b = run_batch(day / "m.toml", tmp_path / "dask", cluster=cluster, progress=False,
                      report=False)
    assert a["done"] == b["done"] == 3 and "dask" in b["mode"]
    for t in ("t0", "t1", "t2"):
        with jaxface.open_result(tmp_path / "pool" / f"{t}.h5") as r1, \
                jaxface.open_result(tmp_path / "dask" / f"{t}.h5") as r2:
            np.testing.assert_array_equal(r1.vertices[()], r2.vertices[()])


def test_sharded_equals_unsharded_on_two_cpu_devices():
    code = (
        "import numpy as np, jax, jaxface\n"
        "sc = jaxface.synth.demo_scene(n_frames=70)\n"
        # the single-device XLA path (the native kernel sums in another order)
        "a = jaxface.Reconstructor(sc.mesh, sc.rig, devices=1, native=False, method='rbf')"
        ".reconstruct(sc.take)\n"
        "rec = jaxface.Reconstructor(sc.mesh, sc.rig, method='rbf')\n"
        "b = rec.reconstruct(sc.take)\n"
        "assert len(jax.devices()) == 2 and rec.n_devices == 2, jax.devices()\n"
        "print('maxdiff', float(np.abs(a - b).max()))\n"
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert float(p.stdout.split("maxdiff")[1]) < 1e-6


def test_batch_checks_each_take_first(tmp_path, demo):
    """The cheap checks run on every take: findings become the take's warnings; a rig that
    does not fit the mesh fails the take unless the manifest allows it."""
    d = tmp_path
    save_obj(d / "face.obj", demo.mesh.vertices, demo.mesh.faces)
    (d / "rig.json").write_text(json.dumps(demo.rig.to_dict()))
    rng = np.random.default_rng(0)
    m = demo.take.frames(0, 40).markers + rng.normal(scale=0.1, size=(40, demo.rig.n_markers, 3))
    m[:, 2] = m[0, 2]  # a frozen channel
    save_take(d / "frozen.trc", jaxface.Take(m, demo.take.names, 60.0, demo.take.units))
    wrong = jaxface.Rig(demo.rig.marker_names,
                        rng.permutation(demo.mesh.n_vertices)[:demo.rig.n_markers][:, None],
                        np.ones((demo.rig.n_markers, 1)), units=demo.rig.units)
    (d / "wrong.json").write_text(json.dumps(wrong.to_dict()))
    for rig, extra in (("rig.json", ""), ("wrong.json", ""),
                       ("wrong.json", "[defaults]\nallow_rig_misfit = true\n")):
        (d / "m.toml").write_text(f'mesh = "face.obj"\nrig = "{rig}"\nmethod = "rbf"\n'
                                  f'takes = ["frozen.trc"]\nreport = false\n{extra}')
        s = run_batch(d / "m.toml", d / f"out-{rig}-{bool(extra)}", workers=1, progress=False)
        r = s["takes"][0]
        if rig == "wrong.json" and not extra:
            assert r["status"] == "failed" and "rig does not fit the mesh" in r["error"], r
        else:
            assert r["status"] == "done", r
            assert any(w.startswith("check: dead: 1 marker(s) never move") for w in
                       r["warnings"]), r["warnings"]
