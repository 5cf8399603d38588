"""The native CPU apply kernel (jaxface.deform.native) against the XLA path."""

import os
import subprocess
import sys

import numpy as np
import pytest

import jaxface
from jaxface.deform import native

pytestmark = [pytest.mark.skipif(not native.available(),
                                reason=f"native kernel unavailable: {native.status()}"),
              # one worker, in order: the compile counts depend on the shapes the module's
              # reconstructors compiled before (README's test command: --dist loadgroup)
              pytest.mark.xdist_group("native")]

# the two paths sum the 60 marker terms in another order: float32 rounding, in cm
ATOL = 2e-5


@pytest.fixture(scope="module")
def recs(demo):
    kw = dict(chunk_bytes=8 * demo.mesh.n_vertices * 12)  # blocks of 128 frames
    return (jaxface.Reconstructor(demo.mesh, demo.rig, native=True, **kw),
            jaxface.Reconstructor(demo.mesh, demo.rig, native=False, **kw))


def test_default_uses_native_where_it_can(demo, demo_rec):
    assert demo_rec.native and native.status().startswith("native (")
    ring = jaxface.Reconstructor(demo.mesh, demo.rig, method="onering", reading="smooth",
                                 iterations=2, apply="sparse")
    assert not ring.native  # a sparse per-frame operator: XLA
    with pytest.raises(ValueError, match=r"native=True: the native kernel cannot be used: "
                       r"method 'onering' applies a sparse per-frame operator"):
        jaxface.Reconstructor(demo.mesh, demo.rig, method="onering", reading="smooth",
                              iterations=2, apply="sparse", native=True)
    with pytest.raises(ValueError, match=r"native: expected None, True or False, got 'yes'"):
        jaxface.Reconstructor(demo.mesh, demo.rig, native="yes", method="rbf")


def test_native_equals_xla_every_entry_point(tmp_path, demo, recs):
    nat, xla = recs
    assert demo.mesh.n_vertices % 16 != 0  # the last 16-vertex panel is partial
    ref = xla.reconstruct(demo.take)
    P = nat.reconstruct(demo.take)
    assert P.dtype == np.float32 and P.shape == ref.shape
    np.testing.assert_allclose(P, ref, atol=ATOL)
    # f32 kernel against the float64 operator
    pt = nat.prepare(demo.take)
    D = np.asarray(jaxface.deform.reconstructor.marker_motion(
        pt.cm, nat._fill, pt.markers, pt.present, kernel=nat.cross_kernel, cross=True,
        masked=False), np.float64)
    P64 = np.asarray(pt.base, np.float64)[None] + np.einsum("vm,tmk->tvk", nat.W, D)
    np.testing.assert_allclose(P, P64, atol=ATOL)
    # into a caller's array (written in place), and a non-contiguous one (copied in blocks)
    out = np.full(ref.shape, np.nan, np.float32)
    assert nat.reconstruct(demo.take, out=out) is out
    np.testing.assert_array_equal(out, P)
    wide = np.zeros((ref.shape[0], ref.shape[1], 6), np.float32)
    nat.reconstruct(demo.take, out=wide[:, :, :3])
    np.testing.assert_array_equal(wide[:, :, :3], P)
    # streamed, with the marker motion stored beside
    nat.reconstruct_to_h5(demo.take, tmp_path / "n.h5")
    with jaxface.open_result(tmp_path / "n.h5") as r:
        np.testing.assert_array_equal(r.vertices[:], P)
        np.testing.assert_allclose(r.file["animation/marker_motion"][:], D, atol=1e-5)
    # the device buffer (donated, written in place by the kernel)
    buf = nat.reconstruct_device(demo.take)
    np.testing.assert_array_equal(np.asarray(buf), P)


def test_native_gaps_head_motion_and_short_takes(demo, demo_head, recs):
    from jaxface.deform.reconstructor import deform_take, deform_take_host

    nat, xla = recs
    m = demo.take.markers.copy()
    m[30:40, [3, 17]] = np.nan
    gap = jaxface.Take(m, demo.take.names, 60.0, "mm")
    # the masked gap solves (condition ~1e3) amplify the rounding of the two cross maps
    np.testing.assert_allclose(nat.reconstruct(gap), xla.reconstruct(gap), atol=1e-4)
    T = demo.take.n_frames
    head = demo_head
    ref = xla.reconstruct(demo.take, head=head)
    np.testing.assert_allclose(nat.reconstruct(demo.take, head=head), ref, atol=ATOL)
    np.testing.assert_allclose(np.asarray(nat.reconstruct_device(demo.take, head=head)), ref,
                               atol=ATOL)
    # takes of other lengths (one frame, an odd count, several blocks) compile nothing new
    nat.reconstruct(demo.take.frames(0, 7))
    buf = nat.output_buffer(T)
    buf = nat.reconstruct_device(demo.take, buf)
    n_host, n_dev = deform_take_host._cache_size(), deform_take._cache_size()
    for n in (1, 3, 77, T):
        short = demo.take.frames(0, n)
        P = nat.reconstruct(short)
        np.testing.assert_allclose(P, xla.reconstruct(short), atol=ATOL)
        buf = nat.reconstruct_device(short, buf)
        np.testing.assert_array_equal(np.asarray(buf)[:n], P)
    assert (deform_take_host._cache_size(), deform_take._cache_size()) == (n_host, n_dev)


def test_kernel_checks_its_operands(demo, recs):
    """The kernel refuses a destination with fewer rows than frames (no write past it)."""
    nat, _ = recs
    pt = nat.prepare(demo.take)
    small = np.zeros((3, nat.n_vertices, 3), np.float32)
    A, pres, R, tr = nat._block_inputs(pt, 0, 10, nat.block_frames)
    with pytest.raises(Exception, match="frame count out of range"):
        jaxface.deform.reconstructor.deform_take_host(
            native.host_address(small), nat._Wp, pt.base, pt.cm, nat._fill, A, pres,
            np.int32(10), kernel=nat.cross_kernel, cross=True, masked=False, head=False,
            n_vertices=nat.n_vertices)[0].block_until_ready()
    assert not small.any()


def test_native_can_be_switched_off():
    code = ("import jaxface, jaxface.deform.native as n\n"
            "sc = jaxface.synth.demo_scene(n_frames=5)\n"
            "print(n.status(), jaxface.Reconstructor(sc.mesh, sc.rig, method='rbf').native)\n")
    env = {**os.environ, "JAXFACE_NATIVE": "0"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip() == "xla (disabled by JAXFACE_NATIVE=0) False"


def test_build_is_cached_and_keyed(tmp_path, monkeypatch):
    """A fresh cache directory gets one library, linked from every source; a second build
    reuses it, and another source is another library. (Small sources: the real ones build in
    every test that uses the kernel.)"""
    import ctypes

    srcs = [tmp_path / "a.cc", tmp_path / "b.cc"]
    for i, src in enumerate(srcs):
        src.write_text(f'extern "C" int jaxface_test_{i}() {{ return {i + 40}; }}\n')
    monkeypatch.setattr(native, "SOURCES", tuple(srcs))
    tmp_path = tmp_path / "cache"
    monkeypatch.setenv("JAXFACE_NATIVE_CACHE", str(tmp_path))
    lib = native._build()
    so = ctypes.CDLL(str(lib))
    assert so.jaxface_test_0() == 40 and so.jaxface_test_1() == 41
    assert lib.parent == tmp_path and lib.suffix == ".so"
    mtime = lib.stat().st_mtime_ns
    assert native._build() == lib and lib.stat().st_mtime_ns == mtime
    # no temporary left behind: the library and the lock its builders share
    assert sorted(p.name for p in tmp_path.iterdir()) == [lib.stem + ".lock", lib.name]
    srcs[1].write_text('extern "C" int jaxface_test_1() { return 7; }\n')
    assert native._build() != lib


def test_concurrent_builds_compile_once(tmp_path, monkeypatch):
    """Builders that need the same library at once (a test run's workers) compile it once:
    the others wait on the lock and take the library the first one wrote."""
    import threading
    import time

    monkeypatch.setenv("JAXFACE_NATIVE_CACHE", str(tmp_path))
    calls = []

    def compile_(cxx, lib):
        calls.append(lib)
        time.sleep(0.3)
        lib.write_bytes(b"built")

    monkeypatch.setattr(native, "_compile", compile_)
    out = []
    threads = [threading.Thread(target=lambda: out.append(native._build())) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1 and len(set(out)) == 1 and out[0].read_bytes() == b"built"


def test_a_source_that_does_not_compile_is_named(tmp_path, monkeypatch):
    bad = tmp_path / "broken.cc"
    bad.write_text("this is not C++;\n")
    monkeypatch.setenv("JAXFACE_NATIVE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(native, "SOURCES", (bad,))
    with pytest.raises(RuntimeError, match="compiling broken.cc failed"):
        native._build()
    assert [p.suffix for p in (tmp_path / "cache").iterdir()] == [".lock"]  # nothing half-built


def test_streamed_blocks_survive_an_early_stop(demo):
    """A consumer that stops after the first block (an error while writing HDF5) leaves no
    write in flight: the generator waits for the worker before the blocks are dropped."""
    import threading

    nat = jaxface.Reconstructor(demo.mesh, demo.rig, native=True,
                                chunk_bytes=2 * demo.mesh.n_vertices * 12,
                                method="rbf")  # 4 blocks of 32
    pt = nat.prepare(demo.take)
    it = nat._iter_blocks(pt)
    s, first = next(it)
    assert s == 0 and first.shape == (nat.block_frames, nat.n_vertices, 3)
    it.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("jaxface-apply")]
    np.testing.assert_array_equal(first, nat.reconstruct(demo.take)[: first.shape[0]])


def test_build_refuses_other_cpus_with_a_reason(tmp_path, monkeypatch):
    import platform

    monkeypatch.setenv("JAXFACE_NATIVE_CACHE", str(tmp_path))
    monkeypatch.setattr(platform, "machine", lambda: "arm64")
    with pytest.raises(RuntimeError, match=r"written for x86-64 \(AVX2, FMA\); this CPU is arm64"):
        native._build()
    monkeypatch.undo()
    monkeypatch.setenv("JAXFACE_NATIVE_CACHE", str(tmp_path))
    monkeypatch.setenv("CXX", "/nonexistent/c++")
    monkeypatch.setattr(native, "_compiler", lambda: None)
    with pytest.raises(RuntimeError, match="no C\\+\\+ compiler found"):
        native._build()


def test_native_cross_map_equals_xla(demo, recs):
    """The linear-kernel cross map of the kernel matches XLA's, is exactly zero for a marker
    at its neutral position, and leaves rows >= n zero."""
    from functools import partial

    import jax

    from jaxface.deform.reconstructor import _take_motion

    nat, _ = recs
    pt = nat.prepare(demo.take)
    A = np.array(pt.markers)
    A[7, 4] = A[0, 4]  # back at the neutral position
    f = partial(_take_motion, pt.cm, nat._fill, kernel="linear", cross=True, masked=False)
    ref = np.asarray(jax.jit(partial(f, native=False))(A, pt.present, 100))
    got = np.asarray(jax.jit(partial(f, native=True))(A, pt.present, 100))
    assert np.abs(ref).max() > 0.1
    np.testing.assert_allclose(got[:100], ref[:100], atol=1e-6)
    assert (got[7, 4] == 0).all() and (got[0] == 0).all()
    assert (got[100:] == 0).all()


def test_bad_thread_count_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("JAXFACE_NATIVE_THREADS", "two")
    with pytest.raises(ValueError, match=r"JAXFACE_NATIVE_THREADS: expected a thread count, "
                                         r"got 'two'"):
        native.threads()
    monkeypatch.setenv("JAXFACE_NATIVE_THREADS", "3")
    assert native.threads() == 3
