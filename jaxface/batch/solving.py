"""A batch take solved to a blendshape model (the manifest's ``[solve]`` table, or a take's
``solve = {...}``): the model and its solver built once per worker and reused, the result
written as ``jaxface solve`` writes it, with the curves beside it when asked."""

from __future__ import annotations

import json
import os

#: per worker: the model and rig by (file, mesh, full_mesh, rig), the solvers by their options
_MODELS: dict = {}
_SOLVERS: dict = {}


def solve_options(man, job) -> dict | None:
    """The solve options of ``job`` (None: it is reconstructed)."""
    sv = job.options.get("solve", man.solve is not None)
    if sv is False:
        return None
    return dict(sv) if isinstance(sv, dict) else dict(man.solve)


def model_and_rig(man, opts):
    """The model of these options and the manifest's rig on its mesh (loaded once)."""
    from ..face.rig import load_rig
    from ..solve.blendshapes import model_on_mesh

    key = (opts["blendshapes"], man.mesh, bool(opts.get("full_mesh")), man.rig)
    if key not in _MODELS:
        _MODELS.clear()
        _SOLVERS.clear()
        model = model_on_mesh(opts["blendshapes"], man.mesh or None,
                              full_mesh=bool(opts.get("full_mesh")), what="manifest: mesh")
        _MODELS[key] = (model, load_rig(man.rig, model.mesh))
    return _MODELS[key]


def solver_for(man, opts, neutral_frame: int):
    """The (model, rig, solver) of these options and neutral frame, built once."""
    from ..solve.solver import ITERATIONS, SMOOTH, SPARSITY, Solver

    model, rig = model_and_rig(man, opts)
    key = (json.dumps(opts, sort_keys=True), neutral_frame)
    if key not in _SOLVERS:
        residual = opts.get("residual", "surface")
        far = opts.get("far_field_mm", "auto")
        _SOLVERS[key] = Solver(
            model, rig, residual=None if residual == "none" else residual,
            ranges={k: tuple(v) for k, v in opts.get("ranges", {}).items()},
            smooth=opts.get("smooth", SMOOTH), sparsity=opts.get("sparsity", SPARSITY),
            iterations=opts.get("iterations", ITERATIONS), neutral_frame=neutral_frame,
            far_field_mm=None if far == "off" else far, cache_dir=man.cache_dir,
            residual_smooth_hz=opts.get("residual_smooth_hz"))
    return model, rig, _SOLVERS[key]


def solve_job(solver, take, out: str, head, raw, attrs: dict, opts: dict, fps: float) -> dict:
    """Solve ``take`` into ``out`` (.h5) and write the curves asked for beside it; returns
    what the summary and the index record."""
    import numpy as np

    sol = solver.solve_to_h5(take, out, head=head, raw=raw, extra_attrs=attrs)
    stem = os.path.splitext(out)[0]
    r = {"solve": {"shapes": len(sol.names),
                   "marker_rms_mm": float(np.mean(sol.marker_rms)),
                   "residual": opts.get("residual", "surface")}}
    if opts.get("curves"):
        from ..io.curves import write_curves

        info = write_curves(stem + ".csv", sol.weights, sol.names, fps,
                            opts.get("names", "model"))
        r["curves"] = info["path"]
    if opts.get("livelink"):
        from ..io.livelink import result_head_angles, write_livelink

        info = write_livelink(stem + "_livelink.csv", sol.weights, sol.names, fps,
                              head=result_head_angles(out))
        r["livelink"] = info["path"]
    return r


def curves_beside(out: str, opts: dict | None) -> dict:
    """For a solve skipped as complete: the curves it asks for, written again from the result
    where they are missing (deleted since); returns the paths, as the summary records them."""
    if not opts or not (opts.get("curves") or opts.get("livelink")):
        return {}
    stem = os.path.splitext(out)[0]
    want = {"curves": stem + ".csv" if opts.get("curves") else None,
            "livelink": stem + "_livelink.csv" if opts.get("livelink") else None}
    if all(p is None or os.path.exists(p) for p in want.values()):
        return {k: p for k, p in want.items() if p}
    from ..solve.retarget import read_solve

    w, names, fps = read_solve(out)
    if want["curves"] and not os.path.exists(want["curves"]):
        from ..io.curves import write_curves

        write_curves(want["curves"], w, names, fps, opts.get("names", "model"))
    if want["livelink"] and not os.path.exists(want["livelink"]):
        from ..io.livelink import result_head_angles, write_livelink

        write_livelink(want["livelink"], w, names, fps, head=result_head_angles(out))
    return {k: p for k, p in want.items() if p}
