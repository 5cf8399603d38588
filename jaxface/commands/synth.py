"""``jaxface synth``: a synthetic take and its dense truth from blendshapes."""

from __future__ import annotations

from ..registry import take_extensions
from ._args import NONNEG_FLOAT, POS_FLOAT, _sub


def add_parser(sub) -> None:
    p = _sub(sub, "synth", "a synthetic take and its dense truth from blendshapes",
             "jaxface synth --blendshapes ict_face.npz --layout docs/examples/ict_landmarks68.json"
             " \\\n    -o truth.h5 --take-out take.trc --noise-mm 0.2 --drop 0.1")
    p.add_argument("--blendshapes", required=True,
                   help="ICT-FaceKit-style .npz (neutral, deltas, names, faces), or 'demo'")
    p.add_argument("--curves", default="preset:each",
                   help="weight curves: CURVES.json, preset:each (each shape in turn, the "
                        "default) or preset:performance (a mixed performance)")
    p.add_argument("--layout", required=True,
                   help="LAYOUT.json (marker name -> vertex), or 'demo' with --blendshapes demo")
    p.add_argument("-o", "--output", required=True, help="truth file (.h5)")
    p.add_argument("--take-out", default=None,
                   help=f"also write the take ({take_extensions(writable=True)}); else it "
                        "sits in the truth file")
    p.add_argument("--noise-mm", type=NONNEG_FLOAT, default=0.0,
                   help="marker noise in mm (default 0)")
    p.add_argument("--head-motion", default=None, metavar="DEG,MM",
                   help="rigid head motion: rotation amplitude in degrees, translation in mm")
    p.add_argument("--drop", type=NONNEG_FLOAT, default=0.0,
                   help="fraction of marker samples dropped as gaps (default 0)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--fps", type=POS_FLOAT, default=60.0, help="frame rate (default 60)")
    p.add_argument("--full-mesh", action="store_true",
                   help="use every vertex of the .npz, not only its face region")
    p.set_defaults(func="synth")


def run(a) -> int:
    from .. import load_rig
    from ..errors import JaxfaceError
    from ..solve.blendshapes import load_blendshapes, load_curves_arg, synthesize, write_truth

    model = load_blendshapes(a.blendshapes, full_mesh=a.full_mesh)
    if a.layout == "demo":
        from ..datasets.synth import procedural_rig

        if a.blendshapes != "demo":
            raise JaxfaceError("layout: 'demo' only fits --blendshapes demo")
        rig = procedural_rig(model.mesh)
    else:
        rig = load_rig(a.layout, model.mesh)
    W, segs, fps = load_curves_arg(model, a.curves, a.fps)
    deg, mm = 0.0, 0.0
    if a.head_motion:
        try:
            deg, mm = (float(x) for x in a.head_motion.split(","))
        except ValueError:
            raise JaxfaceError(f"--head-motion: expected DEG,MM, got {a.head_motion!r}") from None
    st = synthesize(model, rig, W, fps=fps, noise_mm=a.noise_mm, head_deg=deg, head_mm=mm,
                    drop=a.drop, seed=a.seed, segments=segs)
    write_truth(a.output, model, st, rig)
    if a.take_out:
        from ..io import save_take

        save_take(a.take_out, st.take)  # by extension (.trc, .c3d, .csv, .h5), atomically
    print(f"{a.output}: {W.shape[0]} frames of dense truth, {model.mesh.n_vertices} vertices; "
          f"take {a.take_out or '(inside truth file)'}: {rig.n_markers} markers, noise "
          f"{a.noise_mm} mm, head motion {deg} deg / {mm} mm, drop {a.drop:.0%}")
    return 0
