"""Start-up and end-to-end time of the command line, each run a fresh process.

For a real take on the ICT face (the AnimFace JawMoCap take, 1,590 frames x 41 markers, rig
fitted from docs/examples/animface_landmarks.json, ``--stabilize auto``), in alternating
rounds:

* ``python -c "import jax"``: what any JAX program pays before its first line;
* ``jaxface reconstruct ... --verbose``: the whole command's wall time and its phases;
* ``jaxface --help`` and ``jaxface info``: commands that compute nothing;
* the same commands of another checkout (``--old DIR``, e.g. a ``git worktree`` of an earlier
  commit), run with the same interpreter.

The goal the table checks: the reconstruct command within 1 s of (importing JAX + its own apply
+ write phases). Medians over the rounds; the persistent XLA cache is warmed first (as after a
user's first run). Prints a markdown table and writes JSON (default
benchmarks/results/startup.json). Needs ../shared/data (or $JAXFACE_SHARED/data).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def shared() -> str:
    base = os.environ.get("JAXFACE_SHARED") or os.path.join(ROOT, "..", "shared")
    d = os.path.join(base, "data")
    if not os.path.isdir(d):
        sys.exit(f"startup.py: no shared data at {d}")
    return d


def run(argv, checkout=None, env=None) -> tuple[float, str]:
    """Wall seconds and stdout of one fresh process."""
    e = dict(os.environ, **(env or {}))
    if checkout:
        e["PYTHONPATH"] = checkout
    t = time.perf_counter()
    # run outside any checkout: the current folder comes first on sys.path
    p = subprocess.run(argv, capture_output=True, text=True, env=e, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise SystemExit(f"startup.py: {' '.join(argv)} failed:\n{p.stdout}\n{p.stderr}")
    return wall, p.stdout


def phases(stdout: str) -> dict:
    out = {}
    for ln in stdout.splitlines():
        parts = ln.split()
        if ln.startswith("  ") and not ln.startswith("  (") and len(parts) >= 3 \
                and parts[2] == "s":
            try:
                out[parts[0]] = float(parts[1])
            except ValueError:
                pass
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--old", default=None, help="another checkout to time beside this one")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--json", default=os.path.join(HERE, "results", "startup.json"))
    a = ap.parse_args(argv)
    data = shared()
    take = os.path.join(data, "animface", "JawMoCap.trc")
    mesh = os.path.join(data, "ict", "ict_face_neutral.obj")
    py = sys.executable
    cli = [py, "-m", "jaxface.cli"]
    work = tempfile.mkdtemp(prefix="jaxface-startup-")
    rig = os.path.join(work, "rig.json")
    run(cli + ["rig", "fit", "--mesh", mesh, "--take", take, "--landmarks",
               os.path.join(ROOT, "docs", "examples", "animface_landmarks.json"), "-o", rig])
    out = os.path.join(work, "jaw.h5")
    recon = ["reconstruct", take, "--mesh", mesh, "--rig", rig, "-o", out, "--stabilize",
             "auto", "--no-progress"]
    versions = {"new": None} | ({"old": os.path.abspath(a.old)} if a.old else {})
    for co in versions.values():  # warm the XLA cache and the native kernel's build
        run(cli + recon, co)
        if co:
            _, txt = run([py, "-c", "import jaxface; print(jaxface.__file__)"], co)
            assert txt.strip().startswith(co), f"--old: {txt.strip()} is not inside {co}"
    t: dict[str, list] = {}
    ph: list[dict] = []
    for _ in range(a.rounds):
        t.setdefault("import jax", []).append(run([py, "-c", "import jax"])[0])
        for name, co in versions.items():
            extra = ["--verbose"] if name == "new" else []
            wall, txt = run(cli + recon + extra, co)
            t.setdefault(f"reconstruct ({name})", []).append(wall)
            if name == "new":
                ph.append(phases(txt))
            t.setdefault(f"--help ({name})", []).append(run(cli + ["--help"], co)[0])
            t.setdefault(f"info ({name})", []).append(run(cli + ["info", out], co)[0])
    med = {k: float(np.median(v)) for k, v in t.items()}
    phase_med = {k: float(np.median([p.get(k, 0.0) for p in ph])) for k in ph[0]}
    aw = phase_med.get("apply", 0.0) + phase_med.get("write", 0.0)
    bound = med["import jax"] + aw + 1.0
    print(f"JawMoCap (1,590 frames x 41 markers) on the ICT face (11,248 vertices), "
          f"--stabilize auto; medians of {a.rounds} alternating rounds, each a fresh process\n")
    print("| command | " + " | ".join(versions) + (" | old / new |" if a.old else ""))
    print("|---|" + "---|" * len(versions) + ("---|" if a.old else ""))
    for cmd in ("reconstruct", "--help", "info"):
        cells = [f"{med[f'{cmd} ({n})']:.3f} s" for n in versions]
        ratio = (f" | {med[f'{cmd} (old)'] / med[f'{cmd} (new)']:.2f}x" if a.old else "")
        print(f"| jaxface {cmd} | " + " | ".join(cells) + ratio + " |")
    print(f"| python -c 'import jax' | {med['import jax']:.3f} s |" + (" |  |" if a.old else ""))
    print("\nphases of the new reconstruct (median s): " +
          ", ".join(f"{k} {v:.3f}" for k, v in phase_med.items()))
    verdict = "met" if med["reconstruct (new)"] <= bound else "NOT met"
    print(f"\ngoal: reconstruct <= import jax + apply + write + 1 s = {med['import jax']:.3f} + "
          f"{aw:.3f} + 1 = {bound:.3f} s; measured {med['reconstruct (new)']:.3f} s: {verdict}")
    os.makedirs(os.path.dirname(a.json), exist_ok=True)
    with open(a.json, "w") as fh:
        json.dump({"medians_s": med, "runs_s": t, "phases_median_s": phase_med,
                   "bound_s": bound, "goal_met": verdict == "met", "rounds": a.rounds,
                   "old": a.old}, fh, indent=1)
    print(f"wrote {a.json}")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
