#!/usr/bin/env python
"""Throughput of whole-take reconstruction against the named baselines, in one run.

    python benchmarks/throughput.py [--quick] [--json benchmarks/results/throughput.json]

For V ~ 5,000 and ~25,000 vertices (procedural face), M = 60 markers, T = 3,600 frames:
  (a) scipy RBFInterpolator refitted per frame (timed on a subset of frames, per frame)
  (b) scipy RBFInterpolator fitted once with all frames as columns
  (c) numpy: precomputed W, one GEMM into a preallocated (V, 3T) output (BLAS natural layout)
  (c2) the same GEMM into a freshly allocated output (page faults included, like (d))
  (d) jaxface in memory: Reconstructor.reconstruct -> (T, V, 3) numpy, fresh output and out=
  (d3) jaxface whole take in one jitted call into a reused (donated) device buffer
       (Reconstructor.reconstruct_device), the JAX analogue of (c)'s preallocated output
  (dx, dx3) the same two through the pure-XLA apply (native=False), the path without the
       native kernel (jaxface.deform.native)
  (e) jaxface streamed to HDF5 (T = 3,600, and T = 36,000 in a child process for peak RSS)
      against plain h5py writing the same bytes into a contiguous dataset: alternating pairs,
      each into a new file after os.sync()
and a large square float32 matmul for this machine's GEMM peak. Medians of several runs;
compile time reported separately; every JAX result is block_until_ready'd (np.asarray).
Ratios marked "paired" alternate baseline and candidate and take the median of the per-pair
ratios: on a shared VM whose speed drifts by 1.5-4x this is far steadier than a ratio of
medians taken minutes apart.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np


def median_time(fn, repeat=3, sync=False):
    ts = []
    for _ in range(repeat):
        if sync:  # start every write from a clean page cache (no dirty pages from the last)
            os.sync()
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def paired(base_fn, fn, n=7, gap=0.25):
    """Alternate ``base_fn`` and ``fn`` n times; the median of the per-pair time ratios (robust
    to the drift of a shared VM, which moves both members of a pair alike).

    ``gap`` seconds of sleep separate the runs: OpenBLAS's worker threads spin for about 0.1 s
    after a GEMM, and on 2 cores they would take CPU from whatever runs next (measured: the
    V = 5k candidate 1.6x slower right after the numpy GEMM than 0.25 s later)."""
    r = []
    for _ in range(n):
        time.sleep(gap)
        t = time.perf_counter()
        base_fn()
        tb = time.perf_counter() - t
        time.sleep(gap)
        t = time.perf_counter()
        fn()
        r.append((time.perf_counter() - t) / tb)
    return float(np.median(r))


def gemm_peak(n=4096, repeat=3):
    a = np.random.rand(n, n).astype(np.float32)
    b = np.random.rand(n, n).astype(np.float32)
    a @ b
    t = median_time(lambda: a @ b, repeat)
    return 2 * n**3 / t / 1e9


def scene(V_target, T, M=60, seed=0):
    import jaxface
    from jaxface.datasets.synth import procedural_face, procedural_rig

    spacing = 0.3 * np.sqrt(3054 / V_target)
    mesh = procedural_face(spacing)
    rig = procedural_rig(mesh)
    assert rig.n_markers == M
    rng = np.random.default_rng(seed)
    cp = rig.control_points(mesh.vertices)
    t = np.arange(T)[:, None, None] / 60.0
    phase = rng.uniform(0, 2 * np.pi, (1, M, 3))
    freq = rng.uniform(0.2, 2.0, (1, M, 3))
    disp = 0.3 * np.sin(2 * np.pi * freq * t + phase)
    disp[0] = 0
    markers = jaxface.synth.to_capture((cp[None] + disp).reshape(-1, 3)).reshape(T, M, 3)
    take = jaxface.Take(markers.astype(np.float32), rig.marker_names, 60.0, "mm")
    return mesh, rig, take


def rss_mb():
    """Peak resident set of this process (VmHWM: unlike ru_maxrss, not inherited across exec)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def bench_size(V_target, T, peak, quick, tmpdir):
    import jax
    from scipy.interpolate import RBFInterpolator

    import jaxface

    mesh, rig, take = scene(V_target, T)
    V, M = mesh.n_vertices, rig.n_markers
    flops = 2.0 * V * M * 3 * T
    rows = {}
    t0 = time.perf_counter()
    rec = jaxface.Reconstructor(mesh, rig, method="rbf")
    build = time.perf_counter() - t0
    # mesh-space control-point motion for the baselines: the cross map in float64
    pt = rec.prepare(take)
    C = rec.control_points
    A = pt.markers.astype(np.float64)
    cm = jaxface.build_rbf(A[0], "linear")
    coef = cm.solve(C)
    Ct = np.stack([cm.evaluate(a, coef) for a in A])  # (T,M,3)
    X = mesh.vertices

    # (a) refit per frame (a subset of frames; reported per frame and scaled to T)
    n_a = 5 if quick else 20
    def run_a():
        for t in range(n_a):
            RBFInterpolator(C, Ct[t] - C, kernel="linear")(X)
    ta = median_time(run_a, 1 if quick else 3) / n_a * T
    rows["a_scipy_refit_per_frame"] = ta

    # (b) scipy fitted once, all frames as columns
    if not quick or V < 10000:
        D = (Ct - C[None]).transpose(1, 0, 2).reshape(M, 3 * T)
        def run_b():
            RBFInterpolator(C, D, kernel="linear")(X)
        rows["b_scipy_fit_once"] = median_time(run_b, 1 if quick else 2)

    # (c) numpy precomputed W (float32), preallocated (V, 3T) output
    W32 = rec.W.astype(np.float32)
    D32 = np.ascontiguousarray((Ct - Ct[0:1]).transpose(1, 0, 2).reshape(M, 3 * T), np.float32)
    outc = np.empty((V, 3 * T), np.float32)
    np.matmul(W32, D32, out=outc)
    rows["c_numpy_gemm_preallocated"] = median_time(lambda: np.matmul(W32, D32, out=outc), 5)
    outc = None
    rows["c2_numpy_gemm_fresh_output"] = median_time(lambda: W32 @ D32, 5)

    # (d) jaxface in memory
    t0 = time.perf_counter()
    first = rec.reconstruct(take)
    first_call = time.perf_counter() - t0
    rows["d_jaxface_in_memory"] = median_time(lambda: rec.reconstruct(take), 5)
    outd = np.empty_like(first)
    rows["d_jaxface_in_memory_out"] = median_time(lambda: rec.reconstruct(take, out=outd), 5)
    compile_s = max(0.0, first_call - rows["d_jaxface_in_memory"])
    buf = rec.output_buffer(T)
    t0 = time.perf_counter()
    buf = rec.reconstruct_device(take, buf)
    buf.block_until_ready()
    compile_d3 = time.perf_counter() - t0
    box = [buf]

    def run_d3():
        box[0] = rec.reconstruct_device(take, box[0])
        box[0].block_until_ready()
    rows["d3_jaxface_device_buffer"] = median_time(run_d3, 5)
    compile_d3 = max(0.0, compile_d3 - rows["d3_jaxface_device_buffer"])
    err_d3 = float(np.abs(np.asarray(box[0]) - outd).max())
    # the pure-XLA apply (the path without the native kernel) as a named baseline
    xla = jaxface.Reconstructor(mesh, rig, method="rbf", native=False)
    xla.reconstruct(take, out=outd)
    xbox = [xla.reconstruct_device(take)]

    def run_x3():
        xbox[0] = xla.reconstruct_device(take, xbox[0])
        xbox[0].block_until_ready()
    run_x3()
    rows["dx_xla_path_in_memory_out"] = median_time(lambda: xla.reconstruct(take, out=outd), 5)
    rows["dx3_xla_path_device_buffer"] = median_time(run_x3, 5)
    # paired ratios against (c): alternate baseline and candidate, median of the ratios
    outc = np.empty((V, 3 * T), np.float32)
    gemm = lambda: np.matmul(W32, D32, out=outc)  # noqa: E731
    ratios = {"d_out_vs_c": paired(gemm, lambda: rec.reconstruct(take, out=outd)),
              "d3_vs_c": paired(gemm, run_d3),
              "xla_out_vs_c": paired(gemm, lambda: xla.reconstruct(take, out=outd)),
              "xla3_vs_c": paired(gemm, run_x3)}
    outc = box = buf = xbox = xla = None
    err = float(np.abs(first - (X[None] + np.einsum("vm,tmk->tvk", rec.W,
                                                    Ct - Ct[0:1]))).max())
    first = outd = None

    # (e) streamed to HDF5 vs plain h5py contiguous write of the same bytes; alternating pairs,
    # each into a new file from a clean page cache (os.sync), median of the per-pair ratios
    e = stream_pairs(rec, take, V, T, tmpdir, 3)
    rows["e_jaxface_streamed_h5"] = e["stream_s"]
    rows["e_h5py_plain_contiguous"] = e["plain_h5py_s"]
    ratios["e_plain_over_stream"] = e["plain_over_stream"]
    jax.clear_caches()
    return {
        "V": V, "M": M, "T": T, "build_s": build, "compile_s": compile_s,
        "chunk_frames": rec.chunk_frames, "max_abs_vs_f64_cm": err, "flops": flops,
        "times_s": rows, "gemm_peak_gflops": peak, "paired_ratios": ratios,
        "compile_d3_s": compile_d3, "max_abs_d3_vs_d": err_d3, "native": rec.native,
    }


def plain_write(path, T, V, chunk_frames):
    block = np.ones((chunk_frames, V, 3), np.float32)
    import h5py

    with h5py.File(path, "w") as f:
        d = f.create_dataset("v", shape=(T, V, 3), dtype=np.float32)
        for s in range(0, T, chunk_frames):
            n = min(chunk_frames, T - s)
            d[s : s + n] = block[:n]


def stream_pairs(rec, take, V, T, tmpdir, pairs):
    """Alternate jaxface streaming and a plain h5py contiguous write of the same bytes, each
    into a new file after os.sync(); medians and the median per-pair speed ratio."""
    ours, plain, ratio = [], [], []
    for _ in range(pairs):
        ts = []
        for kind in ("plain", "ours"):
            path = os.path.join(tmpdir, kind + ".h5")
            os.sync()
            t = time.perf_counter()
            if kind == "ours":
                rec.reconstruct_to_h5(take, path)
            else:
                plain_write(path, T, V, rec.chunk_frames)
            ts.append(time.perf_counter() - t)
            os.remove(path)
        plain.append(ts[0])
        ours.append(ts[1])
        ratio.append(ts[0] / ts[1])
    return {"stream_s": float(np.median(ours)), "plain_h5py_s": float(np.median(plain)),
            "plain_over_stream": float(np.median(ratio)), "pairs": pairs}


def stream_child(V_target, T, tmpdir, pairs):
    """Run in a child: stream a long take to HDF5 (alternating with plain h5py) and report
    wall times and peak RSS."""
    import jaxface

    mesh, rig, take = scene(V_target, T)
    rec = jaxface.Reconstructor(mesh, rig, method="rbf")
    rec.reconstruct(take.frames(0, 64))  # compile
    base = rss_mb()
    r = stream_pairs(rec, take, mesh.n_vertices, T, tmpdir, pairs)
    r.update({"V": mesh.n_vertices, "T": T, "peak_rss_mb": rss_mb(),
              "rss_before_stream_mb": base, "bytes": T * mesh.n_vertices * 12})
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    ap.add_argument("--json", default="benchmarks/results/throughput.json")
    ap.add_argument("--child", nargs=4, metavar=("V", "T", "DIR", "PAIRS"),
                    help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(stream_child(int(a.child[0]), int(a.child[1]), a.child[2],
                                      int(a.child[3]))))
        return 0
    sizes = [(2000, 600)] if a.quick else [(5000, 3600), (25000, 3600)]
    long_T = 3000 if a.quick else 36000
    long_V = 2000 if a.quick else 25000
    peak = gemm_peak(1024 if a.quick else 4096)
    results = {"gemm_peak_gflops": peak, "sizes": [], "env": {
        "cpus": os.cpu_count(), "numpy": np.__version__}}
    import jax

    results["env"]["jax"] = jax.__version__
    results["env"]["device"] = str(jax.devices()[0])
    from jaxface.deform import native

    results["env"]["apply"] = native.status()
    with tempfile.TemporaryDirectory(dir=os.environ.get("JAXFACE_BENCH_TMP")) as tmp:
        for V, T in sizes:
            results["sizes"].append(bench_size(V, T, peak, a.quick, tmp))
        out = subprocess.run(
            [sys.executable, __file__, "--child", str(long_V), str(long_T), tmp,
             "1" if a.quick else "3"], capture_output=True, text=True, check=True)
        results["long_stream"] = json.loads(out.stdout.strip().splitlines()[-1])

    print(f"\nGEMM peak (numpy float32 square matmul): {peak:.1f} GFLOP/s; "
          f"device {results['env']['device']}, {os.cpu_count()} CPUs; apply: "
          f"{results['env']['apply']}\n")
    print("| V | T | baseline | time (s) | frames/s | GFLOP/s | % peak | vs (c) numpy |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results["sizes"]:
        c = r["times_s"]["c_numpy_gemm_preallocated"]
        for k, t in r["times_s"].items():
            gf = r["flops"] / t / 1e9
            print(f"| {r['V']} | {r['T']} | {k} | {t:.3f} | {r['T'] / t:,.0f} | {gf:.1f} | "
                  f"{100 * gf / peak:.0f}% | {t / c:.2f}x |")
    print("\n| V | build (s) | compile (s) | chunk (frames) | jaxface (d3) vs (a) | (d) vs (c) | "
          "(d, out=) vs (c), paired | (d3) vs (c), paired | XLA path: (d, out=) / (d3) vs (c), "
          "paired | streamed vs plain h5py | max abs vs f64 (cm) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results["sizes"]:
        ts = r["times_s"]
        print(f"| {r['V']} | {r['build_s']:.2f} | {r['compile_s']:.2f} | {r['chunk_frames']} | "
              f"{ts['a_scipy_refit_per_frame'] / ts['d3_jaxface_device_buffer']:.0f}x faster | "
              f"{ts['d_jaxface_in_memory'] / ts['c_numpy_gemm_preallocated']:.2f}x | "
              f"{r['paired_ratios']['d_out_vs_c']:.2f}x | {r['paired_ratios']['d3_vs_c']:.2f}x | "
              f"{r['paired_ratios']['xla_out_vs_c']:.2f}x / "
              f"{r['paired_ratios']['xla3_vs_c']:.2f}x | "
              f"{r['paired_ratios']['e_plain_over_stream']:.0%} of plain "
              f"speed | {r['max_abs_vs_f64_cm']:.2e} |")
    ls = results["long_stream"]
    gb = ls["bytes"] / 1e9
    print(f"\nLong take streamed to HDF5: V={ls['V']}, T={ls['T']} ({gb:.1f} GB): "
          f"{ls['stream_s']:.1f} s ({ls['T'] / ls['stream_s']:,.0f} frames/s, "
          f"{gb / ls['stream_s']:.2f} GB/s) vs plain h5py {ls['plain_h5py_s']:.1f} s (medians "
          f"of {ls['pairs']} alternating pairs) -> {ls['plain_over_stream']:.0%} of plain h5py "
          "speed (median per-pair ratio); "
          f"peak RSS {ls['peak_rss_mb']:.0f} MB")
    os.makedirs(os.path.dirname(a.json) or ".", exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump(results, fh, indent=1)
    print(f"\nwrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
