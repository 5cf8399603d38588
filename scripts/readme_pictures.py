#!/usr/bin/env python
"""Make the README's pictures from the README's own commands, with the current code.

    python scripts/readme_pictures.py [--shared ../shared/data] [--out docs/img]

Runs the commands of the README's "Real capture takes" block (rig fit, reconstruct, render of
the strip) in a scratch folder on the shared ICT face and the JawMoCap take, and keeps:

* ``jawmocap_strip.png``: the strip, exactly as ``jaxface render jaw.h5 -o strip.png
  --markers --peaks 4`` draws it;
* ``jawmocap.mp4``: every fourth frame of the same result;
* ``report.png``: the top of ``jaxface report jaw.h5``, opened in Debian's Chromium;
* ``figures.json``: what the pictures show (the strip's frames, the colour range, the mesh's
  vertices, the neutral frame), for anyone quoting them.

tests/test_readme.py runs the same block and checks that the strip it makes is the one in
docs/img (the pictures come from the current code).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
NEEDED = {"ict_face_neutral.obj": "ict/ict_face_neutral.obj",
          "JawMoCap.trc": "animface/JawMoCap.trc"}


def readme_commands() -> list[str]:
    """The jaxface commands of the README's "Real capture takes" block that make the strip."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Real capture takes", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    keep = ("jaxface rig fit", "jaxface reconstruct", "jaxface render jaw.h5 -o strip.png")
    return [ln.strip() for ln in block.splitlines() if ln.strip().startswith(keep)]


def run(cmd: str, cwd: str) -> str:
    exe = os.path.join(os.path.dirname(sys.executable), "jaxface")
    args = cmd.split()
    args[0] = exe if os.path.exists(exe) else "jaxface"
    args = [a.replace("docs/examples/", str(ROOT / "docs" / "examples") + "/") for a in args]
    p = subprocess.run(args, cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"readme_pictures: {cmd!r} failed:\n{p.stdout}\n{p.stderr}")
    return p.stdout


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"))
    a = ap.parse_args(argv)
    shared = pathlib.Path(a.shared)
    if not all((shared / p).is_file() for p in NEEDED.values()):
        print(f"readme_pictures: {shared} lacks {', '.join(NEEDED.values())}", file=sys.stderr)
        return 2
    os.makedirs(a.out, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name, rel in NEEDED.items():
            shutil.copy(shared / rel, os.path.join(tmp, name))
        said = ""
        for cmd in readme_commands():
            said += run(cmd, tmp)
        shutil.copy(os.path.join(tmp, "strip.png"), os.path.join(a.out, "jawmocap_strip.png"))
        res = os.path.join(tmp, "jaw.h5")
        from jaxface.io.h5 import open_result
        from jaxface.viz.render import render_result
        from jaxface.viz.takeview import ResultView

        render_result(res, os.path.join(a.out, "jawmocap.mp4"), "0::4", size=(384, 432),
                      progress=False)
        frames = [int(x) for x in re.search(r"strip\.png: \d+ frame\(s\) of jaw\.h5 \(([^)]*)\)",
                                            said).group(1).split(",")]
        with open_result(res) as r:
            v = ResultView(r)
            figures = {"strip_frames": frames, "range_mm": round(v.ranges(frames)[1], 1),
                       "vertices": int(v.V), "neutral_frame": int(v.neutral_frame)}
        run("jaxface report jaw.h5 -o jaw.html", tmp)
        from jaxface.viz.report import screenshot

        if not screenshot(os.path.join(tmp, "jaw.html"), os.path.join(a.out, "report.png")):
            print("readme_pictures: no chromium; report.png not made", file=sys.stderr)
    with open(os.path.join(a.out, "figures.json"), "w") as fh:
        json.dump(figures, fh, indent=1)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
