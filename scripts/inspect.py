#!/usr/bin/env python
"""Picture of one frame of a jaxface result, with the markers drawn (PyVista off-screen, EGL).

    python scripts/inspect.py OUT.h5 --frame 120 -o frame.png [--view three-quarter] [--labels]
"""

import os
import sys

if __name__ != "__main__":
    # This file is named like the standard library's ``inspect``; when another script in this
    # folder runs, scripts/ is first on sys.path and ``import inspect`` lands here. Become the
    # real module then, so that numpy & co. keep working.
    import importlib.util
    import sysconfig

    _spec = importlib.util.spec_from_file_location(
        "inspect", os.path.join(sysconfig.get_paths()["stdlib"], "inspect.py"))
    _real = importlib.util.module_from_spec(_spec)
    sys.modules["inspect"] = _real
    _spec.loader.exec_module(_real)
    globals().update({k: v for k, v in _real.__dict__.items() if k != "__name__"})
else:
    # run as a script: keep this folder off sys.path so numpy & co. import the real inspect
    _here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]



def _imports():
    global argparse, np, open_result, VIEWS, render_frame
    import argparse

    import numpy as np

    from jaxface.io.h5 import open_result
    from jaxface.viz import VIEWS, render_frame


def main(argv=None):
    _imports()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("result")
    ap.add_argument("--frame", type=int, default=0)
    ap.add_argument("-o", "--output", default="frame.png")
    ap.add_argument("--view", default="front", choices=list(VIEWS))
    ap.add_argument("--labels", action="store_true", help="label the markers")
    a = ap.parse_args(argv)
    with open_result(a.result) as r:
        T = r.vertices.shape[0]
        if not 0 <= a.frame < T:
            print(f"inspect: --frame {a.frame} out of range (0..{T - 1})", file=sys.stderr)
            return 2
        P = r.vertices[a.frame]
        faces = r.faces
        markers = labels = None
        if "rig/control_points" in r.file and "take/markers" in r.file:
            # draw the control points where the reconstruction put them
            cp = r.file["rig/control_points"][()]
            d = np.linalg.norm(r.rest_vertices[:, None, :] - cp[None], axis=-1)
            markers = P[np.argmin(d, axis=0)]
            labels = [n.decode() if isinstance(n, bytes) else str(n)
                      for n in r.file["take/names"][()]] if a.labels else None
    render_frame(P, faces, a.output, markers=markers, labels=labels, view=a.view)
    print(f"{a.output}: frame {a.frame} of {a.result}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
