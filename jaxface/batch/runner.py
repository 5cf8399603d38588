"""Capture-day batch processing (``jaxface batch``): many takes, one operator, resumable.
The manifest's format is in :mod:`jaxface.batch`.

Each take also gets an HTML report (``OUTDIR/<stem>.html``, see :mod:`jaxface.viz.report`) and the
folder an ``index.html``; ``report = false`` at the top (or ``jaxface batch --no-report``)
leaves them out. A report that fails is noted in the summary; it never fails the take.

Paths are relative to the manifest. The operator is built once and cached on disk (keyed by a
hash of mesh, rig, method and parameters), so a second run or a second worker loads it. Each take
is written to ``OUTDIR/<stem>.h5`` under a temporary name and renamed when complete, with the
sha256 of its inputs (take file, manifest entry, operator key) in the file: a take whose complete
output exists with the same checksum is skipped, a half-written one (only a temporary file) is
redone. A failing take is reported in ``OUTDIR/batch_summary.json`` and does not stop the others.

Runs on a local process pool (each worker one JAX process, threads capped so the workers share
the cores) or, with ``scheduler="tcp://..."``, on a Dask distributed cluster.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from .manifest import Job, Manifest, load_manifest, sha256_file

# ----------------------------------------------------------------------------- one take


_STATE: dict = {}


def _earlier(out) -> dict:
    """What an earlier run wrote into a result that is skipped now: its frames and the time it
    took (for the index, which lists every take of the folder)."""
    try:
        from ..io.h5 import open_result

        with open_result(out) as r:
            a = r.attrs
            took = float(a.get("build_seconds", 0.0)) + float(a.get("apply_seconds", 0.0))
            return {"frames": int(r.vertices.shape[0]), "earlier_seconds": took}
    except Exception:  # noqa: BLE001 - the index then says less
        return {"frames": 0}


def _reconstructor(man: Manifest):
    key = (man.mesh, man.rig, man.method, json.dumps(man.params, sort_keys=True))
    if _STATE.get("key") != key:
        from .. import load_mesh, load_rig

        mesh = load_mesh(man.mesh)
        rig = load_rig(man.rig, mesh)
        _STATE["mesh"], _STATE["rig"] = mesh, rig
        _STATE["rec"] = None
        _STATE["key"] = key
    return _STATE


def input_checksum(man: Manifest, job: Job) -> str:
    h = hashlib.sha256()
    h.update(sha256_file(job.path).encode())
    h.update(json.dumps(job.options, sort_keys=True).encode())
    h.update(man.shared_sha.encode())
    return h.hexdigest()


def sidecar(out_path: str) -> str:
    """``NAME.h5.sha256`` beside an output: its sha256 in ``sha256sum`` format (check it
    with ``sha256sum -c NAME.h5.sha256``)."""
    return out_path + ".sha256"


def record_output(out_path: str) -> str:
    """Write the sidecar checksum of a completed output; returns the digest."""
    from ..utils.outputs import atomic_output

    digest = sha256_file(out_path)
    with atomic_output(sidecar(out_path)) as tmp, open(tmp, "w") as fh:
        fh.write(f"{digest}  {os.path.basename(out_path)}\n")
    return digest


def is_done(out_path: str, checksum: str) -> bool:
    """True when ``out_path`` is complete for these inputs (``checksum``) and unchanged since
    it was written: its sidecar checksum matches its bytes. A damaged or altered output (or
    one without a sidecar) is redone."""
    if not os.path.exists(out_path) or not os.path.exists(sidecar(out_path)):
        return False
    try:  # the bytes first: a damaged file never reaches the HDF5 library
        with open(sidecar(out_path)) as fh:
            recorded = fh.read().split()[:1]
        if recorded != [sha256_file(out_path)]:
            return False
        import h5py

        with h5py.File(out_path, "r") as f:
            return f["animation/vertices"].attrs.get("input_sha256") == checksum
    except (OSError, KeyError, ValueError):
        return False


def _report(result: str, html_path: str, name: str) -> dict:
    try:
        from ..viz.report import build_report

        build_report(result, html_path, title=name)
        return {"report": html_path}
    except Exception as exc:  # noqa: BLE001 - a report never fails the take
        return {"report_error": f"{type(exc).__name__}: {exc}"}


def process_take(man: Manifest, job: Job, outdir: str) -> dict:
    """Reconstruct one take into OUTDIR/<name>.h5 (skipped when already complete)."""
    t0 = time.perf_counter()
    out = os.path.join(outdir, f"{job.name}.h5")
    try:
        checksum = input_checksum(man, job)
        if is_done(out, checksum):
            from .solving import curves_beside, solve_options

            r = {"take": job.name, "status": "skipped", "output": out,
                 **_earlier(out), **curves_beside(out, solve_options(man, job)),
                 "seconds": time.perf_counter() - t0}
            html_path = os.path.join(outdir, f"{job.name}.html")
            if man.report and not os.path.exists(html_path):
                r.update(_report(out, html_path, job.name))
            elif os.path.exists(html_path):
                r["report"] = html_path
            return r
        import warnings

        from ..capture.preprocess import preprocess
        from ..face.checks import quick_checks
        from ..io.takes import read_take
        from .solving import model_and_rig, solve_job, solve_options, solver_for

        # a killed run's temporary file (allocated at full size) is swept by the writer
        o = dict(job.options)
        sopts = solve_options(man, job)
        # the manifest's units and fps give what the file lacks and override what it says
        take, _ = read_take(job.path, units=o.get("units"), fps=o.get("fps"))
        nf = o.get("neutral_frame", 0)
        if sopts is not None:  # a solve: the model's mesh (or the manifest's)
            model, rig = model_and_rig(man, sopts)
            st = {"mesh": model.mesh, "rig": rig}
        else:
            st = _reconstructor(man)
        if sopts is None and st["rec"] is None:
            from .. import Reconstructor

            st["rec"] = Reconstructor(st["mesh"], st["rig"], method=man.method,
                                      cache_dir=man.cache_dir, **man.params)
        steps = {k: o.get(k) for k in ("spike_speed", "fill", "max_gap", "filter_hz",
                                       "stabilize", "keep_head_motion", "frames",
                                       "stabilize_smooth_hz")}
        # as the command line: a reconstruction fills with auto unless fill = "none"; a
        # solve masks its gaps unless the manifest asks for a fill
        steps["fill"] = o.get("fill", "auto" if sopts is None else None)
        if o.get("model_from"):
            from ..io.models import read_model_sources

            steps["model_from"] = read_model_sources(o["model_from"], units=o.get("units"))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            quick_checks(take, st["rig"], st["mesh"],
                         nf if isinstance(nf, int) and not o.get("frames") else None,
                         bool(o.get("allow_rig_misfit")), "rig", ", or set allow_rig_misfit = true")
            take, head, notes, nf, raw = preprocess(take, rig=st["rig"], neutral_frame=nf,
                                                    **steps)
            attrs = {"input_sha256": checksum, "source": os.path.abspath(job.path),
                     "notes": json.dumps(notes)}
            extra = {}
            if sopts is not None:
                _, _, solver = solver_for(man, sopts, nf)
                extra = solve_job(solver, take, out, head, raw, attrs, sopts, take.fps)
                cached = solver.rec.cache_hit
            else:
                rec = st["rec"].with_neutral_frame(nf)
                rec.reconstruct_to_h5(take, out, head=head, raw=raw, extra_attrs=attrs)
                cached = rec.cache_hit
        record_output(out)
        r = {"take": job.name, "status": "done", "output": out, "frames": take.n_frames,
             "seconds": time.perf_counter() - t0, "notes": notes,
             "warnings": [str(w.message) for w in caught], "operator_cached": cached, **extra}
        if man.report:
            r.update(_report(out, os.path.join(outdir, f"{job.name}.html"), job.name))
        return r
    except Exception as exc:  # noqa: BLE001 - one failing take must not stop the batch
        return {"take": job.name, "status": "failed",
                "error": f"take {job.name!r} ({job.path}): {type(exc).__name__}: {exc}",
                "frames": 0, "seconds": time.perf_counter() - t0}


# ----------------------------------------------------------------------------- the batch


#: an orphaned pool worker exits this long after its interrupt, whatever caught it
ORPHAN_EXIT_S = 3.0


def _worker_init(parent: int) -> None:
    """A pool worker ends with its parent: SIGTERM when the parent dies (Linux
    ``PR_SET_PDEATHSIG``, and a watchdog thread elsewhere), handled like SIGINT so that the
    worker's writer removes its partial file."""
    import signal
    import threading

    def stop(signum, frame):
        if os.getppid() != parent:  # orphaned: the interrupt lets the writer remove its
            # partial, but a library may swallow it (concurrent.futures' worker loop sends it
            # back as a result and waits for more work): end for sure a little later
            threading.Timer(ORPHAN_EXIT_S, os._exit, args=(128 + signum,)).start()
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:  # the parent died before the prctl
        os.kill(os.getpid(), signal.SIGTERM)

    def watch():
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os.kill(os.getpid(), signal.SIGTERM)
                return

    threading.Thread(target=watch, name="jaxface-parent-watch", daemon=True).start()


def _thread_env(workers: int) -> dict:
    per = max(1, (os.cpu_count() or 1) // max(1, workers))
    flags = os.environ.get("XLA_FLAGS", "")
    if per == 1 and "multi_thread_eigen" not in flags:
        flags = (flags + " --xla_cpu_multi_thread_eigen=false "
                 "intra_op_parallelism_threads=1").strip()
    return {"XLA_FLAGS": flags, "OMP_NUM_THREADS": str(per), "OPENBLAS_NUM_THREADS": str(per),
            "MKL_NUM_THREADS": str(per), "JAXFACE_NATIVE_THREADS": str(per)}


def _prebuild(man: Manifest) -> str:
    """Build (or load) the operator once in this process so that workers find it cached."""
    from .. import Reconstructor, load_mesh, load_rig

    if not man.mesh or (man.solve is not None and all(
            j.options.get("solve", True) is not False for j in man.jobs)):
        from .solving import solve_options, solver_for

        job = next(j for j in man.jobs if solve_options(man, j) is not None)
        return solver_for(man, solve_options(man, job), 0)[2].rec.cache_key
    mesh = load_mesh(man.mesh)
    rig = load_rig(man.rig, mesh)
    rec = Reconstructor(mesh, rig, method=man.method, cache_dir=man.cache_dir, **man.params)
    return rec.cache_key


def run_batch(manifest, outdir, workers: int | None = None, scheduler: str | None = None,
              progress: bool | str = "auto", cluster=None, report: bool | None = None) -> dict:
    """Process every take of ``manifest`` into ``outdir``; returns the summary dict.
    ``report``: write the HTML reports and index (default: the manifest's ``report``)."""
    man = load_manifest(manifest) if not isinstance(manifest, Manifest) else manifest
    if report is not None:
        from dataclasses import replace

        man = replace(man, report=bool(report))
    os.makedirs(outdir, exist_ok=True)
    t0 = time.perf_counter()
    key = _prebuild(man)
    build_s = time.perf_counter() - t0
    # never more workers than takes (one take runs here, without a pool to start)
    workers = max(1, min(workers or os.cpu_count() or 1, len(man.jobs)))
    from tqdm import tqdm

    from ..utils.progress import progress_bar

    bar = (progress_bar(progress, len(man.jobs), "batch", unit="take", leave=True)
           or tqdm(disable=True))
    results, frames = [], 0

    def record(r):
        nonlocal frames
        results.append(r)
        frames += r.get("frames", 0)
        el = max(time.perf_counter() - t0, 1e-9)
        done = sum(x["status"] == "done" for x in results)
        failed = sum(x["status"] == "failed" for x in results)
        bar.set_postfix(done=done, failed=failed, skipped=len(results) - done - failed,
                        fps=f"{frames / el:,.0f}")
        bar.update(1)

    if scheduler is not None or cluster is not None:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed

        client = Client(cluster if cluster is not None else scheduler)
        try:
            futs = [client.submit(process_take, man, j, os.path.abspath(outdir), pure=False,
                                  key=f"jaxface-{j.name}-{key[:8]}") for j in man.jobs]
            for f in dask_completed(futs):
                record(f.result())
        finally:
            client.close()
        mode = f"dask {scheduler or 'LocalCluster'}"
    elif workers == 1:
        for j in man.jobs:
            record(process_take(man, j, outdir))
        mode = "serial"
    else:
        import multiprocessing as mp

        env = _thread_env(workers)
        old = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        try:
            ex = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                                     initializer=_worker_init, initargs=(os.getpid(),))
            try:
                futs = [ex.submit(process_take, man, j, outdir) for j in man.jobs]
                for f in as_completed(futs):
                    record(f.result())
            except BaseException:  # interrupted: the workers stop now and clear their partials
                for proc in list((getattr(ex, "_processes", None) or {}).values()):
                    proc.terminate()
                ex.shutdown(wait=False, cancel_futures=True)
                raise
            ex.shutdown()
        finally:
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        mode = f"process pool x{workers}"
    bar.close()
    wall = time.perf_counter() - t0
    results.sort(key=lambda r: r["take"])
    summary = {
        "manifest": man.source, "outdir": os.path.abspath(outdir), "mode": mode,
        "workers": workers, "operator_key": key, "operator_build_s": build_s,
        "wall_s": wall, "frames": frames, "frames_per_s": frames / max(wall, 1e-9),
        "done": sum(r["status"] == "done" for r in results),
        "skipped": sum(r["status"] == "skipped" for r in results),
        "failed": sum(r["status"] == "failed" for r in results), "takes": results,
    }
    if man.report:
        from ..viz.report import write_index

        summary["index"] = write_index(outdir, results)
    from ..utils.outputs import atomic_output

    with atomic_output(os.path.join(outdir, "batch_summary.json")) as tmp, open(tmp, "w") as fh:
        json.dump(summary, fh, indent=1)
    return summary


def format_summary(s: dict) -> str:
    lines = [f"batch: {len(s['takes'])} takes in {s['wall_s']:.1f} s ({s['mode']}): "
             f"{s['done']} done, {s['skipped']} skipped, {s['failed']} failed; "
             f"{s['frames_per_s']:,.0f} frames/s",
             "| take | status | frames | seconds | note |", "|---|---|---|---|---|"]
    for r in s["takes"]:
        note = r.get("error", "")
        lines.append(f"| {r['take']} | {r['status']} | {r['frames']} | {r['seconds']:.2f} | "
                     f"{note} |")
    return "\n".join(lines)
