"""The ``jaxface`` subcommands: one function per command, taking the parsed arguments
(:mod:`jaxface.cli` builds the parser and runs them)."""

from __future__ import annotations

import json
import time

import numpy as np


def _method_options(a) -> dict:
    opts = {}
    for key in ("reading", "iterations", "apply", "blend_width"):
        val = getattr(a, key, None)
        if val is not None:
            opts[key] = val
    return opts


def _rec_kwargs(a):
    return dict(method=a.method, kernel=a.kernel, epsilon=a.epsilon, smoothing=a.smoothing,
                neutral_frame=a.neutral_frame, cross_map=not a.no_cross_map,
                far_field_mm=a.far_field, **_method_options(a))


def read_take_args(path, a):
    """Read a take with the CLI's ``--units`` and ``--fps`` (which override what the file
    says, with a note when they differ)."""
    from ..io.takes import read_take

    take, note = read_take(path, units=getattr(a, "units", None), fps=getattr(a, "fps", None))
    if note:  # in the CLI's words
        print("  " + note.replace("units: the", "--units: the").replace("fps: the", "--fps: the"))
    return take


def preprocess_args(take, rig, a):
    """:func:`jaxface.capture.preprocess.preprocess` with the preprocessing flags of ``reconstruct``
    and ``solve``; prints its notes. Returns (take, head, notes, neutral frame, raw take)."""
    from ..capture.preprocess import preprocess

    out = preprocess(
        take, rig=rig, spike_speed=a.spike_speed, fill=a.fill, max_gap=a.max_gap,
        filter_hz=a.filter_hz, stabilize=a.stabilize, keep_head_motion=a.keep_head_motion,
        neutral_frame=a.neutral_frame, frames=a.frames, stabilize_smooth_hz=a.stabilize_smooth)
    for n in out[2]:
        print(f"  {n}")
    return out


def cmd_reconstruct(a) -> int:
    from ..utils.timing import Phases

    with Phases(getattr(a, "started", None)) as ph:
        code = _reconstruct(a, ph)
    if a.verbose:
        print("phases (seconds; 'start' is Python, JAX and jaxface imported):")
        print(ph.table())
    return code


def _reconstruct(a, ph) -> int:
    from ..utils.timing import phase

    with phase("start"):
        from .. import Reconstructor, load_mesh, load_rig
        from ..capture import preprocess as _preprocess  # noqa: F401 - its import counts as start-up

    t0 = time.perf_counter()
    with phase("read"):
        mesh = load_mesh(a.mesh)
        rig = load_rig(a.rig, mesh)
        take = read_take_args(a.take, a)
    with phase("preprocess"):
        take, head, notes, nf, raw = preprocess_args(take, rig, a)
    a.neutral_frame = nf
    if head is None and a.far_field is not None:
        note = _head_motion_note(take, nf)
        if note:
            print(f"  {note}")
    with phase("build"):
        rec = Reconstructor(mesh, rig, **_rec_kwargs(a))
    t1 = time.perf_counter()
    rec.reconstruct_to_h5(take, a.output, progress=not a.no_progress, head=head, raw=raw,
                          extra_attrs={"build_seconds": t1 - t0, "notes": json.dumps(notes)})
    t2 = time.perf_counter()
    print(f"{a.output}: {take.n_frames} frames x {mesh.n_vertices} vertices, method {a.method}, "
          f"kernel {rec.kernel}; build {t1 - t0:.2f} s, reconstruct {t2 - t1:.2f} s "
          f"({take.n_frames / max(t2 - t1, 1e-9):.0f} frames/s, {_apply(rec)} apply)")
    return 0


def load_model_and_mesh(a):
    """The blendshape model of ``--blendshapes`` on the mesh of ``--mesh`` (when given: the
    model must have its vertices; the mesh's topology and vertices are used) and the model."""
    from .. import load_mesh
    from ..errors import JaxfaceError
    from ..solve.blendshapes import BlendshapeModel, load_blendshapes

    if a.mesh:
        mesh = load_mesh(a.mesh)
        model = load_blendshapes(a.blendshapes, n_vertices=mesh.n_vertices)
        gap = float(np.abs(mesh.vertices - model.mesh.vertices).max())
        size = float(np.ptp(mesh.vertices, axis=0).max())
        if gap > 1e-3 * size:
            raise JaxfaceError(f"--mesh: its vertices are not the model's neutral (up to "
                               f"{gap:.3g} apart, {gap / size:.1%} of the mesh); the rig, mesh "
                               "and model must share one vertex order")
        model = BlendshapeModel(mesh, model.deltas, model.names, model.units, model.ranges,
                                model.source)
    else:
        model = load_blendshapes(a.blendshapes, full_mesh=getattr(a, "full_mesh", False))
    return model


def cmd_solve(a) -> int:
    from .. import load_rig
    from ..solve.solver import ITERATIONS, SMOOTH, SPARSITY, Solver, parse_ranges

    t0 = time.perf_counter()
    model = load_model_and_mesh(a)
    rig = load_rig(a.rig, model.mesh)
    take = read_take_args(a.take, a)
    take, head, notes, nf, raw = preprocess_args(take, rig, a)
    residual = None if a.residual == "none" else a.residual
    if head is None and residual is not None and a.far_field is not None:
        note = _head_motion_note(take, nf)
        if note:
            print(f"  {note}")
    solver = Solver(model, rig, residual=residual, ranges=parse_ranges(a.range),
                    smooth=SMOOTH if a.smooth is None else a.smooth,
                    sparsity=SPARSITY if a.sparsity is None else a.sparsity,
                    iterations=a.solver_iterations or ITERATIONS, neutral_frame=nf,
                    far_field_mm=a.far_field, cross_map=not a.no_cross_map)
    t1 = time.perf_counter()
    sol = solver.solve_to_h5(take, a.output, progress=not a.no_progress, head=head, raw=raw,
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
        _write_curves(a.curves, w, sol.names, take.fps, a.names)
    return 0


def _write_curves(path, w, names, fps, convention):
    from ..io.curves import write_curves

    info = write_curves(path, w, names, fps, convention)
    line = f"{path}: {info['frames']} frames x {info['columns']} curves ({convention} names)"
    if info["missing"]:
        line += (f"; {len(info['missing'])} ARKit shape(s) the model lacks, written as 0: "
                 + ", ".join(info["missing"]))
    if info["unused"]:
        line += ("; model shape(s) without an ARKit name, left out: "
                 + ", ".join(info["unused"]))
    print(line)


def cmd_retarget(a) -> int:
    from ..solve.retarget import retarget

    info = retarget(a.result, a.blendshapes, a.output, full_mesh=a.full_mesh,
                    progress=not a.no_progress)
    print(f"{a.output}: {info['frames']} frames of {info['shapes']} shapes on "
          f"{info['vertices']} vertices ({info['matched']} matched by name)")
    if info["missing"]:
        print(f"  {len(info['missing'])} shape(s) of the character with no curve in the solve "
              "(held at 0): " + ", ".join(info["missing"]))
    if info["unused"]:
        print(f"  {len(info['unused'])} curve(s) of the solve with no shape on the character "
              "(dropped): " + ", ".join(info["unused"]))
    if a.curves:
        _write_curves(a.curves, info["weights"], info["names"], info["fps"], a.names)
    return 0


def _head_motion_note(take, neutral_frame: int) -> str | None:
    """A note when an unstabilised take's head moves: the far field holds still in the take's
    own frame, so a moving head would leave the scalp and neck behind."""
    import warnings

    import numpy as np

    from ..capture.stabilize import auto_stabilizers, stabilize

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            st = stabilize(take, auto_stabilizers(take, neutral_frame=neutral_frame),
                           neutral_frame=neutral_frame)
    except Exception:  # noqa: BLE001 - a hint only: a take the stabiliser cannot read is fine
        return None
    from ..units import scale_factor

    ang = np.degrees(np.arccos(np.clip((np.trace(st.rotation, axis1=1, axis2=2) - 1) / 2,
                                       -1, 1)))
    # how far the head motion carries the markers (raw = stabilised R^T + t)
    x = st.take.markers[neutral_frame].astype(np.float64)
    x = x[~np.isnan(x).any(1)]
    moved = np.einsum("mj,tij->tmi", x, st.rotation) + st.translation[:, None] - x[None]
    mm = float(np.nanmax(np.linalg.norm(moved, axis=-1))) * scale_factor(take.units, "mm")
    if np.nanmax(ang) < 1.0 and mm < 3.0:
        return None
    return (f"--far-field: the head moves the markers up to {mm:.0f} mm ({np.nanmax(ang):.1f} "
            "deg) in this take, and the far field holds still in the take's frame; "
            "--stabilize auto removes the head motion first (--keep-head-motion puts it back)")


def _apply(rec) -> str:
    """'native' or 'XLA': which apply kernel ran (jaxface.deform.native)."""
    return "native" if getattr(rec, "native", False) else "XLA"


def cmd_demo(a) -> int:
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
                        **_method_options(a))
    t1 = time.perf_counter()
    rec.reconstruct_to_h5(sc.take, a.output, progress=not a.no_progress)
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
          f"{t2 - t1:.2f} s ({_apply(rec)} apply)")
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


def cmd_regions(a) -> int:

    from .. import load_mesh, load_rig
    from ..face.regions import REGION_NAMES, build_regions, region_labels, regions_to_spec

    mesh = load_mesh(a.mesh)
    rig = load_rig(a.rig, mesh)
    regs = build_regions(mesh, rig)
    d = rig.to_dict()
    d["regions"] = regions_to_spec(regs, rig)
    from ..io import atomic_output

    with atomic_output(a.output) as tmp, open(tmp, "w") as fh:
        json.dump(d, fh, indent=1)
    for name, r in regs.items():
        print(f"  {name:11s} {r.vertices.size:6d} vertices, driven by {len(r.markers)} markers")
    if a.png:
        from ..viz.scene import render_frame

        lab = region_labels(mesh, regs)
        colours = ["#e41a1c", "#377eb8", "#4daf4a", "#984ea3"][:len(REGION_NAMES)]
        names = ("red", "blue", "green", "purple")
        render_frame(mesh.vertices, mesh.faces, a.png, scalars=lab.astype(float),
                     clim=(-0.5, len(REGION_NAMES) - 0.5), scalar_title="region",
                     markers=rig.control_points(mesh.vertices), cmap=colours,
                     caption=", ".join(f"{c}: {n.replace('_', ' ')}"
                                       for c, n in zip(names, REGION_NAMES, strict=False)))
        print(f"  picture: {a.png}")
    print(f"{a.output}: rig with built regions")
    return 0


def cmd_synth(a) -> int:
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


def cmd_evaluate(a) -> int:

    from ..evaluate.truth import evaluate, format_summary, load_region_masks
    from ..viz.render import heatmap

    masks = load_region_masks(a.region_mask) if a.region_mask else None
    r = evaluate(a.result, a.truth, masks, covered_mm=a.covered_mm, far_mm=a.far_mm)
    print(format_summary(r))
    if a.json:
        from ..io import atomic_output

        with atomic_output(a.json) as tmp, open(tmp, "w") as fh:
            json.dump(r, fh, indent=1)
        print(f"wrote {a.json}")
    if a.png:
        heatmap(a.result, a.truth, r["worst_frame"], a.png)
        print(f"heat map of frame {r['worst_frame']}: {a.png}")
    return 0


def cmd_convert(a) -> int:
    from ..capture.preprocess import parse_frame_range, trim_empty
    from ..io import save_take

    take = read_take_args(a.input, a)
    if a.frames:
        s0, s1 = parse_frame_range(a.frames, take.n_frames, "--frames")
        take = take.frames(s0, s1)
    if not a.no_trim:
        take, lead, tail = trim_empty(take)
        if lead or tail:
            print(f"  trimmed {lead} leading and {tail} trailing frame(s) where every marker "
                  f"is missing (--no-trim keeps them)")
    if a.to_units:
        take = take.to_units(a.to_units)
    save_take(a.output, take)
    print(f"{a.input} -> {a.output}: {take.n_frames} frames, {take.n_markers} markers, "
          f"{take.fps:g} fps, {take.units}, {int(take.missing.sum())} missing samples")
    return 0


def cmd_rig_fit(a) -> int:

    from .. import load_mesh
    from ..face.rigfit import fit_rig

    mesh = load_mesh(a.mesh)
    take = read_take_args(a.take, a)
    from ..utils.files import read_json

    lm = read_json(a.landmarks, "landmarks")
    lm = lm.get("markers", lm) if isinstance(lm, dict) else lm
    rig, rep = fit_rig(mesh, take, lm, mesh_units=a.mesh_units, neutral_frame=a.neutral_frame,
                       suspect_mm=a.suspect_mm)
    rig.save(a.output)
    print(f"{a.output}: {rig.n_markers} markers fitted (similarity scale {rep['scale']:.4g}, "
          f"{rep['iterations']} iterations); distance to the surface mean "
          f"{rep['mean_distance_mm']:.2f} mm, max {rep['max_distance_mm']:.2f} mm")
    for n, d in sorted(rep["distance_mm"].items(), key=lambda kv: -kv[1])[:10]:
        flag = "  SUSPECT" if n in rep["suspects"] else ""
        print(f"  {n:20s} {d:7.2f} mm{flag}")
    if rep["suspects"]:
        print(f"  {len(rep['suspects'])} suspect marker(s) farther than {a.suspect_mm:g} mm: "
              + ", ".join(rep["suspects"]))
    if a.png:
        from ..viz.scene import render_frame

        cp = rig.control_points(mesh.vertices)
        fitted = np.asarray(rep["fitted_markers"])
        render_frame(mesh.vertices, mesh.faces, a.png, markers=fitted, points=cp,
                     labels=list(rig.marker_names), view="three-quarter",
                     marker_scalars=[rep["distance_mm"][n] for n in rig.marker_names],
                     caption="fitted markers (coloured by distance) and their surface points")
        print(f"  picture: {a.png}")
    return 0


def cmd_render(a) -> int:
    from ..viz.render import render_result

    info = render_result(a.result, a.output, a.frames, a.view, a.markers, a.compare, a.truth,
                         progress=not a.no_progress, color=a.color, framing=a.framing,
                         peaks=a.peaks, labels=a.labels or None, max_mm=a.max_mm)
    fl = info["frames"]
    shown = ", ".join(map(str, fl[:12])) + (" ..." if len(fl) > 12 else "")
    print(f"{a.output}: {len(fl)} frame(s) of {a.result} ({shown})")
    return 0


def cmd_report(a) -> int:
    from ..viz.report import build_report

    names = [n.strip() for n in a.markers.split(",") if n.strip()] if a.markers else None
    rep = build_report(a.result, a.output, truth=a.truth, markers=names, peaks=a.peaks)
    print(f"{a.output}: report of {a.result} ({', '.join(rep['sections'])})")
    return 0


def cmd_export(a) -> int:
    from ..io.export import export

    if a.format == "curves":
        from ..solve.retarget import read_solve

        _write_curves(a.output, *read_solve(a.result), a.names)
        return 0
    info = export(a.result, a.format, a.output, up=a.up, start_frame=a.start_frame,
                  shapes_only=a.shapes_only)
    extra = ""
    if a.format == "gltf":
        extra = (f"; in metres; {info['targets']} morph targets ({info['basis']} basis), "
                 f"{info['bytes'] / 1e6:.1f} MB vs {info['pc2_bytes'] / 1e6:.1f} MB as PC2, "
                 f"max error {info['max_abs_error']:.2e} mesh units")
        if info.get("residual_dropped"):
            extra += (" (the model's shapes with the solved weights: the dense frames' "
                      "interpolated residual and gate are left out)")
    elif a.format == "usd":
        extra = f"; {info['metres_per_unit']:g} m per unit, {info['bytes'] / 1e6:.1f} MB"
    print(f"{a.output}: {a.format}, {info['frames']} frames x {info['vertices']} vertices "
          f"({info['dropped_unused_vertices']} unused vertices left out), up {a.up}{extra}")
    return 0


def cmd_batch(a) -> int:
    from ..batch.runner import format_summary, run_batch

    s = run_batch(a.manifest, a.output, workers=a.workers, scheduler=a.scheduler,
                  progress=not a.no_progress, report=False if a.no_report else None)
    print(format_summary(s))
    print(f"summary: {s['outdir']}/batch_summary.json")
    if "index" in s:
        print(f"reports: {s['index']}")
    return 1 if s["failed"] else 0


def cmd_info(a) -> int:
    from ..io.h5 import info

    print(info(a.file))
    return 0
