"""``jaxface demo``: reconstruct the embedded procedural demo take."""

from __future__ import annotations

import time

from ..utils.progress import cli_progress
from ._args import NONNEG_FLOAT, POS_INT, _add_rbf_args, _sub
from ._common import apply_kind, method_options


def add_parser(sub) -> None:
    p = _sub(sub, "demo", "reconstruct the embedded procedural demo take",
             "jaxface demo -o demo.h5 --out-dir demo/")
    p.add_argument("-o", "--output", default="demo.h5", help="result file (default demo.h5)")
    p.add_argument("--out-dir", default=None, metavar="DIR",
                   help="also write the demo's inputs and truth into DIR: mesh.obj, rig.json, "
                        "take.trc and truth.h5, to try the other commands on")
    p.add_argument("--frames", type=POS_INT, default=600, help="frames (default 600)")
    p.add_argument("--noise-mm", type=NONNEG_FLOAT, default=0.1,
                   help="marker noise in mm (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    _add_rbf_args(p)
    p.set_defaults(func="demo")


def run(a) -> int:
    from .. import Reconstructor
    from ..datasets import synth
    from ..evaluate.metrics import covered_mask, summarize, vertex_errors

    t0 = time.perf_counter()
    if a.out_dir:  # made first: the result may go into it
        import os

        os.makedirs(a.out_dir, exist_ok=True)
    sc = synth.demo_scene(n_frames=a.frames, noise_mm=a.noise_mm, seed=a.seed)
    rec = Reconstructor(sc.mesh, sc.rig, method=a.method, kernel=a.kernel, epsilon=a.epsilon,
                        smoothing=a.smoothing, neutral_frame=_demo_neutral(a),
                        cross_map=not a.no_cross_map, far_field_mm=a.far_field,
                        **method_options(a))
    t1 = time.perf_counter()
    rec.reconstruct_to_h5(sc.take, a.output, progress=cli_progress(a))
    t2 = time.perf_counter()
    from ..io.h5 import open_result

    with open_result(a.output) as r:
        P = r.vertices[()]
    truth = sc.truth()
    err = vertex_errors(P, truth, "cm")
    cov = covered_mask(sc.mesh.vertices, rec.control_points, 15.0, "cm")
    s_all, s_cov = summarize(err), summarize(err, cov)
    print(f"jaxface demo: {sc.take.n_frames} frames, {sc.mesh.n_vertices} vertices, "
          f"{sc.rig.n_markers} markers -> {a.output}")
    print(f"  method {a.method}, kernel {rec.kernel}; build {t1 - t0:.2f} s, reconstruct+write "
          f"{t2 - t1:.2f} s ({apply_kind(rec)} apply)")
    print(f"  error vs ground truth: mean {s_all['mean']:.2f} mm, p95 {s_all['p95']:.2f} mm, "
          f"max {s_all['max']:.2f} mm (all vertices); covered face ({int(cov.sum())} vertices) "
          f"mean {s_cov['mean']:.2f} mm, p95 {s_cov['p95']:.2f} mm")
    if a.out_dir:
        for line in write_demo_inputs(a.out_dir, sc, truth, rec.control_points):
            print(f"  {line}")
    return 0

def _demo_neutral(a) -> int:
    if a.neutral_frame == "auto":
        from ..errors import JaxfaceError

        raise JaxfaceError("neutral_frame: the demo's neutral frame is 0 ('auto' is for takes "
                           "read from a file)")
    return int(a.neutral_frame)

def write_demo_inputs(folder, sc, truth, control_points) -> list[str]:
    """The demo's mesh (OBJ), rig (JSON), take (TRC) and dense truth (HDF5) in ``folder``, so
    that every other command can be tried on them; returns a line per file."""
    import os

    from ..face.mesh import save_obj
    from ..io import atomic_output, save_take
    from ..io.h5 import write_arrays

    os.makedirs(folder, exist_ok=True)
    paths = {k: os.path.join(folder, n) for k, n in
             (("mesh", "mesh.obj"), ("rig", "rig.json"), ("take", "take.trc"),
              ("truth", "truth.h5"))}
    with atomic_output(paths["mesh"]) as tmp:
        save_obj(tmp, sc.mesh.vertices, sc.mesh.faces)
    sc.rig.save(paths["rig"])
    save_take(paths["take"], sc.take)
    T = truth.shape[0]
    write_arrays(paths["truth"], vertices=truth, rest_vertices=sc.mesh.vertices,
                 faces=sc.mesh.faces, units=sc.rig.units, fps=sc.take.fps, take=sc.take,
                 control_points=control_points,
                 attrs={"method": "truth", "kernel": "", "params": {"source": "demo"}})
    return [f"{paths['mesh']}: the mesh ({sc.mesh.n_vertices} vertices, {sc.rig.units})",
            f"{paths['rig']}: the rig ({sc.rig.n_markers} markers)",
            f"{paths['take']}: the take ({T} frames, {sc.take.units}, {sc.take.fps:g} fps)",
            f"{paths['truth']}: the dense truth, for jaxface evaluate and render --truth"]
