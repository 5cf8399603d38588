#!/usr/bin/env python
"""Compare every method at the worst frame of a take against dense truth (one PNG).

    python scripts/compare_methods.py --blendshapes ict_face.npz \\
        --layout docs/examples/ict_landmarks68.json -o compare.png [--methods rbf,regions,surface]

Synthesises the "each" preset, reconstructs it with each method, finds the frame where plain RBF
is worst on the covered face, and renders one panel per method coloured by error (mm), same
colour scale, with the mean covered-face error in the title row printed to stdout.
"""

import argparse
import sys

import numpy as np

import jaxface
from jaxface.evaluate.metrics import covered_mask
from jaxface.solve.blendshapes import load_blendshapes, preset_curves, synthesize
from jaxface.viz.scene import render_frame


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--blendshapes", default="demo")
    ap.add_argument("--layout", default="demo")
    ap.add_argument("-o", "--output", default="compare.png")
    ap.add_argument("--methods", default="rbf,regions,onering,surface")
    a = ap.parse_args(argv)
    model = load_blendshapes(a.blendshapes)
    if a.layout == "demo":
        rig = jaxface.synth.procedural_rig(model.mesh)
    else:
        rig = jaxface.load_rig(a.layout, model.mesh)
    W, segs = preset_curves(model, "each")
    st = synthesize(model, rig, W, segments=segs)
    truth = model.frames(W)
    res = {}
    for m in a.methods.split(","):
        res[m] = jaxface.Reconstructor(model.mesh, rig, method=m).reconstruct(st.take)
    cov = covered_mask(model.mesh.vertices, rig.control_points(model.mesh.vertices))
    first = next(iter(res.values()))
    err0 = np.linalg.norm(first - truth, axis=-1)[:, cov].mean(1)
    f = int(np.argmax(err0))
    errs = {m: np.linalg.norm(P[f] - truth[f], axis=-1) * 10.0 for m, P in res.items()}
    top = max(float(np.percentile(e[cov], 99)) for e in errs.values())
    panels = [render_frame(res[m][f], model.mesh.faces, scalars=errs[m], clim=(0, top),
                           scalar_title=f"{m} error (mm)", window_size=(480, 560))
              for m in res]
    import imageio.v2 as imageio

    imageio.imwrite(a.output, np.concatenate(panels, axis=1))
    print(f"{a.output}: frame {f}; covered-face mean error (mm): " +
          ", ".join(f"{m} {e[cov].mean():.2f}" for m, e in errs.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
