"""Fuzz jaxface's take, rig and blendshape-model readers: mutated TRC, CSV (wide, Motive,
Qualisys), C3D, HDF5, rig JSON and glTF (GLB) files, each read in a fresh child process per
reader so that a crash is counted, not fatal. Prints a markdown table of outcomes and writes JSON.

    python scripts/fuzz_readers.py --trials 4000 [--only trc,csv] [--json fuzz.json]

Outcomes: ``error`` (a clear jaxface error), ``read`` (a take with finite-or-missing markers,
or a valid rig), anything else is a finding (listed below the table).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

CHILD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from tests.fuzzing import fuzz, seeds
name, trials, folder, seed = sys.argv[2], int(sys.argv[3]), sys.argv[4], int(sys.argv[5])
fn, path, data, text, check = seeds(folder)[name]
out = fuzz(fn, data, path + ".fuzz", trials=trials, rng=np.random.default_rng(seed),
           text=text, check=check)
print(json.dumps(dict(out)))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--only", default="trc,csv,motive,qualisys,rig,h5,c3d")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rows, findings = {}, {}
    for name in a.only.split(","):
        with tempfile.TemporaryDirectory() as d:
            p = subprocess.run([sys.executable, "-c", CHILD, ROOT, name, str(a.trials), d,
                                str(a.seed)], capture_output=True, text=True)
        if p.returncode != 0:
            rows[name] = {"crash": f"exit {p.returncode}: {p.stderr.strip()[-300:]}"}
            continue
        res = json.loads(p.stdout.strip().splitlines()[-1])
        rows[name] = res
        findings[name] = {k: v for k, v in res.items() if k.startswith("bad:")}
    print("| reader | trials | clear error | correct read | findings |\n|---|---|---|---|---|")
    for name, r in rows.items():
        if "crash" in r:
            print(f"| {name} | {a.trials} | – | – | CRASH {r['crash']} |")
            continue
        bad = sum(v for k, v in r.items() if k.startswith("bad:"))
        print(f"| {name} | {sum(r.values())} | {r.get('error', 0)} | {r.get('read', 0)} | "
              f"{bad} |")
    for name, f in findings.items():
        for k, v in f.items():
            print(f"- {name}: {v} x {k}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"trials": a.trials, "seed": a.seed, "results": rows}, fh, indent=1)
    return 1 if any(findings.values()) or any("crash" in r for r in rows.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
