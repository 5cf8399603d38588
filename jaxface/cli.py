"""jaxface: optical facial MoCap to facial mesh animation. Start with ``jaxface demo``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np


def _add_rbf_args(p):
    from .kernels import KERNELS

    p.add_argument("--method", default="rbf", help="reconstruction method (default: rbf)")
    p.add_argument("--kernel", default="linear", help=f"RBF kernel: {', '.join(KERNELS)}")
    p.add_argument("--epsilon", type=float, default=None,
                   help="shape parameter of gaussian/multiquadric/... kernels (1/mesh units)")
    p.add_argument("--smoothing", type=float, default=0.0, help="RBF smoothing >= 0")
    p.add_argument("--neutral-frame", type=_neutral_arg, default=0, metavar="N|auto",
                   help="neutral frame (default 0; auto: the most complete frame closest to "
                        "the take's rest shape, reported)")
    p.add_argument("--no-cross-map", action="store_true",
                   help="markers are already in mesh space: skip the cross-mapping RBF")
    p.add_argument("--reading", choices=["neutral", "current", "smooth"], default=None,
                   help="onering: which motion V_j Eq. 5 subtracts (default neutral)")
    p.add_argument("--iterations", type=int, default=None, help="onering smooth: iterations k")
    p.add_argument("--apply", choices=["auto", "folded", "sparse"], default=None,
                   help="onering: folded dense operator or sparse ring average per frame")
    p.add_argument("--blend-width", type=float, default=None,
                   help="regions: seam blend band width in mesh units (default 0: hard borders)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _neutral_arg(v: str):
    if v == "auto":
        return v
    try:
        n = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frame number or 'auto', got {v!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a frame number >= 0, got {n}")
    return n


def _take_args(p, what="take"):
    p.add_argument("--units", default=None,
                   help=f"the {what}'s units (mm, cm, m): needed where the file has none, and "
                        "overrides what it says")
    p.add_argument("--fps", type=float, default=None,
                   help=f"the {what}'s frame rate: needed where the file has none (a CSV "
                        "without a Time column), and overrides what it says")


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
                **_method_options(a))


def read_take_args(path, a):
    """Read a take with the CLI's ``--units`` and ``--fps`` (which override what the file
    says, with a note when they differ)."""
    from .take import Take, load_take
    from .units import normalize_unit

    ext = os.path.splitext(os.fspath(path))[1].lower()
    kw = {}
    units = getattr(a, "units", None)
    fps = getattr(a, "fps", None)
    if units:
        units = normalize_unit(units, "--units")
        if ext not in (".h5", ".hdf5"):
            kw["units"] = units
    if fps is not None:
        if not fps > 0:
            from .errors import JaxfaceError

            raise JaxfaceError(f"--fps: expected a frame rate > 0, got {fps:g}")
        if ext in (".csv", ".tsv"):
            kw["fps"] = fps
    take = load_take(path, **kw)
    if (units and take.units != units) or (fps is not None and take.fps != fps):
        what = []
        if units and take.units != units:
            what.append(f"units {take.units} -> {units}")
        if fps is not None and take.fps != fps:
            what.append(f"{take.fps:g} -> {fps:g} fps")
        print(f"  {path}: {', '.join(what)} (--units/--fps override the file)")
        take = Take(take.markers, take.names, fps or take.fps, units or take.units,
                    dict(take.meta))
    return take


def cmd_reconstruct(a) -> int:
    from . import Reconstructor, load_mesh, load_rig
    from .preprocess import preprocess

    t0 = time.perf_counter()
    mesh = load_mesh(a.mesh)
    rig = load_rig(a.rig, mesh)
    take = read_take_args(a.take, a)
    take, head, notes, nf = preprocess(
        take, rig=rig, spike_speed=a.spike_speed, fill=a.fill, max_gap=a.max_gap,
        filter_hz=a.filter_hz, stabilize=a.stabilize, keep_head_motion=a.keep_head_motion,
        neutral_frame=a.neutral_frame, frames=a.frames,
        stabilize_smooth_hz=a.stabilize_smooth)
    for n in notes:
        print(f"  {n}")
    a.neutral_frame = nf
    rec = Reconstructor(mesh, rig, **_rec_kwargs(a))
    t1 = time.perf_counter()
    rec.reconstruct_to_h5(take, a.output, progress=not a.no_progress, head=head,
                          extra_attrs={"build_seconds": t1 - t0, "notes": json.dumps(notes)})
    t2 = time.perf_counter()
    print(f"{a.output}: {take.n_frames} frames x {mesh.n_vertices} vertices, method {a.method}, "
          f"kernel {rec.kernel}; build {t1 - t0:.2f} s, reconstruct {t2 - t1:.2f} s "
          f"({take.n_frames / max(t2 - t1, 1e-9):.0f} frames/s, {_apply(rec)} apply)")
    return 0


def _apply(rec) -> str:
    """'native' or 'XLA': which apply kernel ran (jaxface.native)."""
    return "native" if getattr(rec, "native", False) else "XLA"


def cmd_demo(a) -> int:
    from . import Reconstructor, synth
    from .metrics import covered_mask, summarize, vertex_errors

    t0 = time.perf_counter()
    sc = synth.demo_scene(n_frames=a.frames, noise_mm=a.noise_mm, seed=a.seed)
    rec = Reconstructor(sc.mesh, sc.rig, method=a.method, kernel=a.kernel, epsilon=a.epsilon,
                        smoothing=a.smoothing, **_method_options(a))
    t1 = time.perf_counter()
    rec.reconstruct_to_h5(sc.take, a.output, progress=not a.no_progress)
    t2 = time.perf_counter()
    from .io.h5 import open_result

    with open_result(a.output) as r:
        P = r.vertices[()]
    err = vertex_errors(P, sc.truth(), "cm")
    cov = covered_mask(sc.mesh.vertices, rec.control_points, 15.0, "cm")
    s_all, s_cov = summarize(err), summarize(err, cov)
    print(f"jaxface demo: {sc.take.n_frames} frames, {sc.mesh.n_vertices} vertices, "
          f"{sc.rig.n_markers} markers -> {a.output}")
    print(f"  method {a.method}, kernel {rec.kernel}; build {t1 - t0:.2f} s, reconstruct+write "
          f"{t2 - t1:.2f} s ({_apply(rec)} apply)")
    print(f"  error vs ground truth: mean {s_all['mean']:.2f} mm, p95 {s_all['p95']:.2f} mm, "
          f"max {s_all['max']:.2f} mm (all vertices); covered face ({int(cov.sum())} vertices) "
          f"mean {s_cov['mean']:.2f} mm, p95 {s_cov['p95']:.2f} mm")
    return 0


def cmd_regions(a) -> int:

    from . import load_mesh, load_rig
    from .regions import REGION_NAMES, build_regions, region_labels, regions_to_spec

    mesh = load_mesh(a.mesh)
    rig = load_rig(a.rig, mesh)
    regs = build_regions(mesh, rig)
    d = rig.to_dict()
    d["regions"] = regions_to_spec(regs, rig)
    from .io import atomic_output

    with atomic_output(a.output) as tmp, open(tmp, "w") as fh:
        json.dump(d, fh, indent=1)
    for name, r in regs.items():
        print(f"  {name:11s} {r.vertices.size:6d} vertices, driven by {len(r.markers)} markers")
    if a.png:
        from .viz import render_frame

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
    from . import load_rig
    from .blendshapes import load_blendshapes, load_curves_arg, synthesize, write_truth
    from .errors import JaxfaceError
    from .io.h5 import write_take
    from .io.trc import write_trc

    model = load_blendshapes(a.blendshapes, full_mesh=a.full_mesh)
    if a.layout == "demo":
        from .synth import procedural_rig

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
        if a.take_out.lower().endswith(".trc"):
            write_trc(a.take_out, st.take)
        else:
            write_take(a.take_out, st.take)
    print(f"{a.output}: {W.shape[0]} frames of dense truth, {model.mesh.n_vertices} vertices; "
          f"take {a.take_out or '(inside truth file)'}: {rig.n_markers} markers, noise "
          f"{a.noise_mm} mm, head motion {deg} deg / {mm} mm, drop {a.drop:.0%}")
    return 0


def cmd_evaluate(a) -> int:

    from .evaluate import evaluate, format_summary, heatmap, load_region_masks

    masks = load_region_masks(a.region_mask) if a.region_mask else None
    r = evaluate(a.result, a.truth, masks, covered_mm=a.covered_mm)
    print(format_summary(r))
    if a.json:
        from .io import atomic_output

        with atomic_output(a.json) as tmp, open(tmp, "w") as fh:
            json.dump(r, fh, indent=1)
        print(f"wrote {a.json}")
    if a.png:
        heatmap(a.result, a.truth, r["worst_frame"], a.png)
        print(f"heat map of frame {r['worst_frame']}: {a.png}")
    return 0


def cmd_convert(a) -> int:
    from .preprocess import parse_frame_range, trim_empty
    from .take import save_take

    take = read_take_args(a.input, a)
    if a.frames:
        s0, s1 = parse_frame_range(a.frames, take.n_frames, "--frames")
        take = take.frames(s0, s1)
    if not a.no_trim:
        take, first, lead, tail = trim_empty(take)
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

    from . import load_mesh
    from .errors import JaxfaceError
    from .rigfit import fit_rig

    mesh = load_mesh(a.mesh)
    take = read_take_args(a.take, a)
    try:
        with open(a.landmarks) as fh:
            lm = json.load(fh)
    except (OSError, json.JSONDecodeError) as exc:
        raise JaxfaceError(f"landmarks: cannot read {a.landmarks} ({exc})") from None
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
        from .viz import render_frame

        cp = rig.control_points(mesh.vertices)
        fitted = np.asarray(rep["fitted_markers"])
        render_frame(mesh.vertices, mesh.faces, a.png, markers=fitted, points=cp,
                     labels=list(rig.marker_names), view="three-quarter",
                     marker_scalars=[rep["distance_mm"][n] for n in rig.marker_names],
                     caption="fitted markers (coloured by distance) and their surface points")
        print(f"  picture: {a.png}")
    return 0


def cmd_render(a) -> int:
    from .render import render_result

    info = render_result(a.result, a.output, a.frames, a.view, a.markers, a.compare, a.truth,
                         progress=not a.no_progress, color=a.color, framing=a.framing,
                         peaks=a.peaks, labels=a.labels or None, max_mm=a.max_mm)
    fl = info["frames"]
    shown = ", ".join(map(str, fl[:12])) + (" ..." if len(fl) > 12 else "")
    print(f"{a.output}: {len(fl)} frame(s) of {a.result} ({shown})")
    return 0


def cmd_report(a) -> int:
    from .report import build_report

    names = [n.strip() for n in a.markers.split(",") if n.strip()] if a.markers else None
    rep = build_report(a.result, a.output, truth=a.truth, markers=names, peaks=a.peaks)
    print(f"{a.output}: report of {a.result} ({', '.join(rep['sections'])})")
    return 0


def cmd_export(a) -> int:
    from .export import export

    info = export(a.result, a.format, a.output, up=a.up, start_frame=a.start_frame)
    extra = ""
    if a.format == "gltf":
        extra = (f"; {info['targets']} morph targets ({info['basis']} basis), "
                 f"{info['bytes'] / 1e6:.1f} MB vs {info['pc2_bytes'] / 1e6:.1f} MB as PC2, "
                 f"max error {info['max_abs_error']:.2e} mesh units")
    print(f"{a.output}: {a.format}, {info['frames']} frames x {info['vertices']} vertices "
          f"({info['dropped_unused_vertices']} unused vertices left out), up {a.up}{extra}")
    return 0


def cmd_batch(a) -> int:
    from .batch import format_summary, run_batch

    s = run_batch(a.manifest, a.output, workers=a.workers, scheduler=a.scheduler,
                  progress=not a.no_progress, report=False if a.no_report else None)
    print(format_summary(s))
    print(f"summary: {s['outdir']}/batch_summary.json")
    if "index" in s:
        print(f"reports: {s['index']}")
    return 1 if s["failed"] else 0


def cmd_info(a) -> int:
    from .io.h5 import info

    print(info(a.file))
    return 0


def _cli_words(exc) -> str:
    """An error in the CLI's terms: keyword arguments named as the flags that set them."""
    from .errors import MissingInfoError

    msg = str(exc)
    if isinstance(exc, MissingInfoError):
        msg = (msg.replace("pass units='mm' (or cm, m)", "use --units mm (or cm, m)")
               .replace("pass units=", "use --units").replace("pass fps=", "use --fps"))
    return msg


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = argparse.ArgumentParser(prog="jaxface", description=__doc__)
    ap.add_argument("--version", action="version", version=f"jaxface {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True)

    p = sub.add_parser("reconstruct", help="reconstruct a take on a mesh, streamed to HDF5")
    p.add_argument("take", help="take file (.trc, .h5)")
    p.add_argument("--mesh", required=True, help="mesh file (.obj, .ply, .vtk, .vtp, .stl)")
    p.add_argument("--rig", required=True, help="rig JSON file")
    p.add_argument("-o", "--output", required=True, help="output .h5")
    _take_args(p)
    p.add_argument("--frames", default=None, metavar="START:END",
                   help="reconstruct frames [START, END) of the file (leading and trailing "
                        "frames with every marker missing are trimmed in any case)")
    p.add_argument("--stabilize", default=None, metavar="auto|auto:all|rig|NAME,NAME,...",
                   help="remove rigid head motion fitted to these markers (auto: the most rigid "
                        "subset, jaw, chin, lip and cheek markers left out; auto:all: any "
                        "marker; rig: the rig's 'stabilize' list)")
    p.add_argument("--stabilize-smooth", type=float, default=None, metavar="HZ",
                   help="low-pass the fitted head motion at this cutoff (zero-phase)")
    p.add_argument("--keep-head-motion", action="store_true",
                   help="re-apply the removed head motion to the output mesh")
    p.add_argument("--fill", choices=["linear", "cubic", "rigid"], default=None,
                   help="fill gaps before reconstruction")
    p.add_argument("--max-gap", type=float, default=None, metavar="SECONDS",
                   help="longest gap --fill fills (default: any)")
    p.add_argument("--filter-hz", type=float, default=None,
                   help="zero-phase Butterworth low-pass cutoff (gaps respected)")
    p.add_argument("--spike-speed", type=float, default=None, metavar="UNITS_PER_S",
                   help="samples reached and left faster than this become gaps")
    _add_rbf_args(p)
    p.set_defaults(func=cmd_reconstruct)

    p = sub.add_parser("demo", help="reconstruct the embedded procedural demo take")
    p.add_argument("-o", "--output", default="demo.h5")
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--noise-mm", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    _add_rbf_args(p)
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("regions", help="build the model divisions and write them into the rig")
    p.add_argument("--mesh", required=True)
    p.add_argument("--rig", required=True)
    p.add_argument("-o", "--output", required=True, help="rig JSON with vertex lists")
    p.add_argument("--png", default=None, help="draw the regions (PyVista off-screen)")
    p.set_defaults(func=cmd_regions)

    p = sub.add_parser("synth", help="synthetic take + dense truth from blendshapes")
    p.add_argument("--blendshapes", required=True, help="ICT-style .npz, or 'demo'")
    p.add_argument("--curves", default="preset:each",
                   help="CURVES.json, or preset:each / preset:performance")
    p.add_argument("--layout", required=True, help="LAYOUT.json (marker -> vertex), or 'demo'")
    p.add_argument("-o", "--output", required=True, help="truth .h5")
    p.add_argument("--take-out", default=None, help="take file (.trc or .h5)")
    p.add_argument("--noise-mm", type=float, default=0.0)
    p.add_argument("--head-motion", default=None, metavar="DEG,MM")
    p.add_argument("--drop", type=float, default=0.0, help="fraction of samples dropped")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=float, default=60.0)
    p.add_argument("--full-mesh", action="store_true",
                   help="use every vertex of the .npz, not only its face region")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("evaluate", help="errors of a result against dense truth (mm)")
    p.add_argument("result")
    p.add_argument("--truth", required=True)
    p.add_argument("--region-mask", default=None, help="JSON: region name -> vertex list")
    p.add_argument("--covered-mm", type=float, default=15.0)
    p.add_argument("--json", default=None)
    p.add_argument("--png", default=None, help="heat map of the worst frame")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("convert", help="convert a take between TRC, C3D, CSV and HDF5")
    p.add_argument("input")
    p.add_argument("output")
    _take_args(p, "input")
    p.add_argument("--frames", default=None, metavar="START:END",
                   help="keep frames [START, END) of the input")
    p.add_argument("--no-trim", action="store_true",
                   help="keep leading and trailing frames where every marker is missing")
    p.add_argument("--to-units", default=None, help="convert the coordinates to these units")
    p.set_defaults(func=cmd_convert)

    p = sub.add_parser("rig", help="rig tools")
    rs = p.add_subparsers(dest="rig_cmd", required=True)
    q = rs.add_parser("fit", help="fit a marker rig from a take and a few landmark vertices")
    q.add_argument("--mesh", required=True)
    q.add_argument("--take", required=True)
    q.add_argument("--landmarks", required=True, help="JSON: marker name -> vertex index")
    q.add_argument("-o", "--output", required=True)
    q.add_argument("--png", default=None)
    q.add_argument("--mesh-units", default="cm")
    _take_args(q)
    q.add_argument("--neutral-frame", type=int, default=0)
    q.add_argument("--suspect-mm", type=float, default=5.0)
    q.set_defaults(func=cmd_rig_fit)

    p = sub.add_parser("render", help="PyVista off-screen picture or movie of a result")
    p.add_argument("result")
    p.add_argument("-o", "--output", required=True, help="OUT.png | OUT.mp4 | OUT.gif")
    p.add_argument("--frames", default=None,
                   help="N, N,M,... or A:B:STEP (default: the take's motion peaks for a PNG, "
                        "every frame for a movie)")
    p.add_argument("--peaks", type=int, default=5,
                   help="how many motion peaks a PNG strip shows without --frames (default 5)")
    p.add_argument("--view", default="front", choices=["front", "three-quarter", "profile"])
    p.add_argument("--color", default="displacement", choices=["displacement", "skin"],
                   help="displacement: mm from the neutral frame, one range for the take "
                        "(default); skin: plain shading")
    p.add_argument("--max-mm", type=float, default=None,
                   help="top of the colour range in mm (default: the take's largest)")
    p.add_argument("--framing", default="face", choices=["face", "head"],
                   help="frame the marker-covered face (default) or the whole head")
    p.add_argument("--markers", action="store_true",
                   help="draw the measured markers (blue), the surface points they drive "
                        "(orange) and the distance between them (red)")
    p.add_argument("--labels", action="store_true", help="label the markers with their names")
    p.add_argument("--compare", default=None,
                   help="a second result, side by side, with a map of the distance between them")
    p.add_argument("--truth", default=None, help="colour by error against this truth (mm)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("report", help="a self-contained HTML page for checking a take")
    p.add_argument("result")
    p.add_argument("-o", "--output", required=True, help="OUT.html")
    p.add_argument("--truth", default=None, help="dense truth: adds error tables and maps")
    p.add_argument("--markers", default=None, metavar="NAME,NAME,...",
                   help="markers whose trajectories are plotted (default: the 4 that move most)")
    p.add_argument("--peaks", type=int, default=5, help="motion peaks pictured (default 5)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("export", help="export a result: pc2, mdd, obj, obj-mesh, vtk, gltf")
    p.add_argument("result")
    p.add_argument("--format", required=True, choices=["pc2", "mdd", "obj", "obj-mesh", "vtk",
                                                        "gltf"])
    p.add_argument("-o", "--output", required=True, help="file, or folder for obj/vtk series")
    p.add_argument("--up", choices=["y", "z"], default="y",
                   help="axis convention written: y (as stored) or z (x, -z, y)")
    p.add_argument("--start-frame", type=float, default=0.0, help="PC2 start frame")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("batch", help="reconstruct every take of a manifest (resumable)")
    p.add_argument("manifest", help="TOML or JSON manifest")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--workers", type=int, default=None, help="local processes (default: cores)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://host:port")
    p.add_argument("--no-report", action="store_true",
                   help="no HTML report per take and no index.html")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser("info", help="describe a jaxface HDF5 file")
    p.add_argument("file")
    p.set_defaults(func=cmd_info)
    return ap


def enable_compile_cache() -> str | None:
    """Persist compiled XLA code between runs of the CLI (a second ``jaxface reconstruct`` on
    the same mesh skips most of the compile). Directory: ``$JAXFACE_XLA_CACHE`` or
    ``$XDG_CACHE_HOME/jaxface/xla`` (``~/.cache/jaxface/xla``); ``JAXFACE_XLA_CACHE=0`` turns it
    off, and a cache the user configured for JAX is left alone. Returns the directory used."""
    import jax

    setting = os.environ.get("JAXFACE_XLA_CACHE", "")
    if setting == "0" or jax.config.jax_compilation_cache_dir:
        return None
    d = setting or os.path.join(os.environ.get("XDG_CACHE_HOME") or
                                os.path.join(os.path.expanduser("~"), ".cache"), "jaxface", "xla")
    try:
        os.makedirs(d, exist_ok=True)
    except OSError:
        return None  # read-only home: run without the cache
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return d


def main(argv=None) -> int:
    from .errors import JaxfaceError

    ap = build_parser()
    a = ap.parse_args(argv)
    if argv is None:  # the installed command (in-process callers keep their JAX settings)
        enable_compile_cache()
    warnings.simplefilter("default")
    try:
        return int(a.func(a) or 0)
    except JaxfaceError as exc:
        print(f"jaxface {a.cmd}: error: {_cli_words(exc)}", file=sys.stderr)
        return 2
    except (OSError, np.linalg.LinAlgError) as exc:
        print(f"jaxface {a.cmd}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jaxface {a.cmd}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
