#!/usr/bin/env python
"""Export a result in every format and have the real consumers check them.

    python scripts/check_exports.py RESULT.h5 OUTDIR [--blender blender] [--validator NODE_DIR]
        [--bpy PYTHON] [--strict]

Writes PC2, MDD, OBJ mesh, GLB and USD into OUTDIR, then runs Blender headless
(scripts/blender_check.py, clean environment, --python-exit-code 1: the caches and the glTF,
read back and set up by scripts/blender_import.py), Blender 4.2's USD importer through the PyPI
bpy module (scripts/usd_check.py) and the Khronos glTF validator (npm gltf-validator, via
scripts/validate_gltf.js). Exits non-zero when any finds a problem. A consumer that is not
installed is skipped with a line that names it and how to get it (a failure with --strict).
"""

import argparse
import json
import os
import shutil
import subprocess
import sys

import numpy as np

from jaxface.io.export import _Source, export

HERE = os.path.dirname(os.path.realpath(__file__))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("result")
    ap.add_argument("outdir")
    ap.add_argument("--blender", default=shutil.which("blender") or "/usr/bin/blender")
    ap.add_argument("--validator", default=os.path.join(HERE, "..", ".ci", "node"))
    ap.add_argument("--frames", type=int, default=6, help="frames sampled")
    ap.add_argument("--bpy", default=os.path.join(HERE, "..", ".ci", "bpy", "bin", "python"),
                    help="a Python with the PyPI bpy (Blender 4.2) and usd-core, for the USD "
                         "check (.ci/run makes one in .ci/bpy)")
    ap.add_argument("--strict", action="store_true",
                    help="count a consumer that is not installed as a failure (CI)")
    a = ap.parse_args(argv)
    os.makedirs(a.outdir, exist_ok=True)
    out = {f: os.path.join(a.outdir, f"take.{e}") for f, e in
           [("pc2", "pc2"), ("mdd", "mdd"), ("obj-mesh", "obj"), ("gltf", "glb"),
            ("usd", "usd")]}
    to_m = 1.0
    for fmt, path in out.items():
        info = export(a.result, fmt, path)
        to_m = info.get("metres_per_unit", to_m)
        print(json.dumps({k: v for k, v in info.items()
                          if k not in ("singular_values", "target_names")}))
    src = _Source(a.result)
    T = src.T
    frames = sorted(set(np.linspace(0, T - 1, a.frames).astype(int).tolist()))
    exp = np.stack([src.vset[f][src.keep] for f in frames]).astype(np.float32)
    fps = src.fps
    src.close()
    exp.astype("<f4").tofile(os.path.join(a.outdir, "expected.f32"))
    rc, missing = 0, []

    def consumer(cmd, env=None, keep=None):
        """Run one consumer; print its report lines; 1 when it failed."""
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
        lines = [ln for ln in p.stdout.splitlines() if keep is None or ln.startswith(keep)]
        print("\n".join(lines) or p.stdout[-2000:])
        if p.returncode != 0:
            print(p.stderr[-2000:], file=sys.stderr)
            return 1
        return 0

    if os.path.exists(a.blender):
        rc |= consumer(
            ["env", "-i", "PATH=/usr/bin:/bin", f"HOME={os.environ.get('HOME', '/root')}",
             a.blender, "-b", "--factory-startup", "--python-exit-code", "1", "--python",
             os.path.join(HERE, "blender_check.py"), "--", out["obj-mesh"], out["pc2"],
             out["mdd"], out["gltf"], os.path.join(a.outdir, "expected.f32"),
             ",".join(map(str, frames)), str(fps), repr(to_m)],
            keep=("OBJ", "PC2", "MDD", "glTF", "BLENDER"))
    else:
        missing.append(f"Blender ({a.blender} not found; apt install blender): the OBJ, PC2, "
                       "MDD and glTF imports")
    if os.path.exists(a.bpy):
        rc |= consumer([a.bpy, os.path.join(HERE, "usd_check.py"), out["usd"],
                        os.path.join(a.outdir, "expected.f32"), ",".join(map(str, frames)),
                        str(fps), repr(to_m)], keep=("USD",))
    else:
        missing.append(f"the PyPI bpy ({a.bpy} not found; .ci/run makes it): the USD import")
    node = shutil.which("node")
    modules = os.path.join(a.validator, "node_modules")
    if node and os.path.isdir(os.path.join(modules, "gltf-validator")):
        rc |= consumer([node, os.path.join(HERE, "validate_gltf.js"), out["gltf"]],
                       env={**os.environ, "NODE_PATH": modules})
    elif not node:
        missing.append("node (not on PATH; apt install nodejs npm): the glTF validation")
    else:
        missing.append(f"the npm gltf-validator (not under {a.validator}; npm install --prefix "
                       f"{a.validator} gltf-validator): the glTF validation")
    for what in missing:
        print(f"skipped: {what}")
    print("EXPORT CHECK " + ("FAILED" if rc else "OK") +
          (f" ({len(missing)} consumer(s) not installed, skipped)" if missing else ""))
    return rc or int(bool(missing and a.strict))


if __name__ == "__main__":
    sys.exit(main())
