"""``jaxface solve``: solve a take to the weights of a blendshape model, streamed to HDF5."""

from __future__ import annotations

import json
import time

from ..registry import METHODS, take_extensions
from ..utils.progress import cli_progress
from ._args import (
    NONNEG_FLOAT,
    POS_FLOAT,
    POS_INT,
    _far_arg,
    _neutral_args,
    _preprocess_args,
    _sub,
    _take_args,
    add_progress,
)
from ._common import (
    head_motion_note,
    load_model_and_mesh,
    pre_checks,
    preprocess_args,
    read_take_args,
    write_curves,
)


def add_parser(sub) -> None:
    p = _sub(sub, "solve", "solve a take to the weights of a blendshape model, streamed to HDF5",
             "jaxface solve take.trc --blendshapes ict_face.npz --rig rig.json -o solve.h5 "
             "--stabilize auto\n"
             "jaxface solve take.trc --blendshapes character.glb --rig rig.json -o solve.h5 "
             "--curves curves.csv --names arkit")
    p.add_argument("take", help=f"take file ({take_extensions()})")
    p.add_argument("--blendshapes", required=True,
                   help="the model: ICT-FaceKit-style .npz, a glTF/GLB character with named "
                        "morph targets, or 'demo'")
    p.add_argument("--rig", required=True, help="rig JSON file (markers on the model's mesh)")
    p.add_argument("--mesh", default=None,
                   help="the rig's mesh, if not the model's own (same vertices; an ICT .npz "
                        "then uses its face region or whole head to match)")
    p.add_argument("--full-mesh", action="store_true",
                   help="an ICT .npz without --mesh: every vertex, not only its face region")
    p.add_argument("-o", "--output", required=True, help="result file (.h5): dense frames and "
                                                          "the weights under /solve")
    p.add_argument("--curves", default=None, metavar="CSV",
                   help="also write the weight curves: frame, time and one column per shape")
    p.add_argument("--names", choices=["model", "arkit"], default="model",
                   help="the curves' columns: the model's names (default) or Apple ARKit's 52 "
                        "(the model's shapes mapped to them; absent ones reported)")
    p.add_argument("--livelink", default=None, metavar="CSV",
                   help="also write the weights as Live Link Face CSV (ARKit's 52 shapes, "
                        "timecode, the head angles of --stabilize in radians)")
    _take_args(p)
    _preprocess_args(p, fill="none")
    g = p.add_argument_group("solve")
    g.add_argument("--residual", default="surface", metavar="METHOD|none",
                   choices=[*METHODS, "none"],
                   help="add this method's interpolation of what the model leaves at the "
                        "markers (default surface: the markers are met); none: the model alone "
                        "(neutral + B w)")
    g.add_argument("--residual-smooth", type=POS_FLOAT, default=None, metavar="HZ",
                   help="low-pass the residual in time at HZ before it is spread: with a "
                        "model built for the actor, what is left at the markers is mostly "
                        "their noise (default: off)")
    g.add_argument("--smooth", type=NONNEG_FLOAT, default=None,
                   help="temporal smoothness weight (mm^2 per (unit weight per frame)^2 at 60 "
                        "fps; default 2; 0: off)")
    g.add_argument("--sparsity", type=NONNEG_FLOAT, default=None,
                   help="L1 weight on the weights (mm^2 per unit weight; default 0.5)")
    g.add_argument("--range", action="append", default=[], metavar="NAME=LO:HI",
                   help="a shape's weight bounds (default [0, 1]; also the model's ranges and "
                        "the rig's shape_ranges); repeat for more shapes")
    g.add_argument("--solver-iterations", type=POS_INT, default=None,
                   help="most ADMM iterations (default 1000; the solver stops when converged)")
    _neutral_args(g)
    g.add_argument("--far-field", type=_far_arg, default="auto", metavar="MM|auto|off",
                   help="the residual's far field (see reconstruct --help)")
    add_progress(p)
    p.set_defaults(func="solve")


def run(a) -> int:
    import numpy as np

    from .. import load_rig
    from ..solve.solver import ITERATIONS, SMOOTH, SPARSITY, Solver, parse_ranges

    t0 = time.perf_counter()
    model = load_model_and_mesh(a)
    rig = load_rig(a.rig, model.mesh)
    take = read_take_args(a.take, a)
    pre_checks(take, rig, model.mesh, a)
    take, head, notes, nf, raw = preprocess_args(take, rig, a)
    residual = None if a.residual == "none" else a.residual
    if head is None and residual is not None and a.far_field is not None:
        note = head_motion_note(take, nf)
        if note:
            print(f"  {note}")
    solver = Solver(model, rig, residual=residual, ranges=parse_ranges(a.range),
                    smooth=SMOOTH if a.smooth is None else a.smooth,
                    sparsity=SPARSITY if a.sparsity is None else a.sparsity,
                    iterations=a.solver_iterations or ITERATIONS, neutral_frame=nf,
                    far_field_mm=a.far_field, cross_map=not a.no_cross_map,
                    residual_smooth_hz=a.residual_smooth)
    t1 = time.perf_counter()
    sol = solver.solve_to_h5(take, a.output, progress=cli_progress(a), head=head, raw=raw,
                             extra_attrs={"build_seconds": t1 - t0,
                                          "notes": json.dumps(notes)})
    t2 = time.perf_counter()
    w = sol.weights
    top = np.argsort(-w.max(axis=0))[:4]
    print(f"{a.output}: {take.n_frames} frames x {model.mesh.n_vertices} vertices, "
          f"{len(sol.names)} shapes, residual {a.residual}; build {t1 - t0:.2f} s, solve "
          f"{sol.seconds:.2f} s, in all {t2 - t1:.2f} s ({take.n_frames / max(t2 - t1, 1e-9):.0f}"
          f" frames/s)")
    print(f"  markers from the weights: {np.mean(sol.marker_rms):.2f} mm RMS (mean over "
          f"frames), largest weights " + ", ".join(f"{sol.names[k]} {w[:, k].max():.2f}"
                                                   for k in top))
    if a.curves:
        write_curves(a.curves, w, sol.names, take.fps, a.names)
    if a.livelink:
        from ..io.livelink import result_head_angles, result_start_seconds

        write_curves(a.livelink, w, sol.names, take.fps, "livelink",
                     head=result_head_angles(a.output), start_s=result_start_seconds(a.output))
    return 0
