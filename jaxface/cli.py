"""The ``jaxface`` command line. Building the parser imports nothing heavy (no numpy, SciPy or
JAX): a command's module is imported after its arguments are parsed, and only the commands that
compute import JAX."""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings

#: when this process reached jaxface (the phases of ``reconstruct --verbose`` count from here,
#: less the interpreter's own start-up of some 20 ms)
STARTED = time.perf_counter()

from .registry import (  # noqa: E402 - after the start stamp
    DEFAULT_METHOD,
    EXPORT_FORMATS,
    FAR_FIELD_MM,
    KERNELS,
    MESH_FORMATS,
    METHODS,
    RENDER_FORMATS,
    TAKE_FORMATS,
    take_extensions,
)

OVERVIEW = """\
Optical facial motion capture to facial mesh animation: the markers of a take (TRC, C3D, CSV
or HDF5) drive a face mesh, and every frame becomes a deformed mesh, streamed to HDF5.

Start with 'jaxface demo', which builds a procedural face, rig and take and reconstructs it.
'jaxface COMMAND --help' describes a command. Exit status: 0 done, 1 a batch with failed takes,
2 an error in the input or the environment, 3 a bug in jaxface, 130/143 interrupted."""


def _number(kind, lo, strict):
    """An argparse type: a finite ``kind`` >= ``lo`` (> ``lo`` when ``strict``)."""
    def conv(text):
        try:
            v = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(v) or v < lo or (strict and v == lo):
            op = ">" if strict else ">="
            raise argparse.ArgumentTypeError(f"expected a number {op} {lo:g}, got {text}")
        return v
    conv.__name__ = kind.__name__
    return conv


POS_FLOAT = _number(float, 0.0, True)
NONNEG_FLOAT = _number(float, 0.0, False)
POS_INT = _number(int, 0, True)
NONNEG_INT = _number(int, 0, False)


def _far_arg(v: str):
    if v == "off":
        return None
    if v == "auto":
        return v
    try:
        x = float(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a distance in mm, 'auto' or 'off', got "
                                         f"{v!r}") from None
    if not (x > 0 and x < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a distance in mm > 0 or 'off', got {v!r}")
    return x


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


def _kernel_arg(v: str) -> str:
    from .registry import KERNEL_ALIASES

    key = v.strip().lower()
    if key in KERNELS or key in KERNEL_ALIASES:
        return v
    raise argparse.ArgumentTypeError(f"unknown kernel {v!r}; expected one of "
                                     f"{', '.join(KERNELS)}")


def _listing(table: dict) -> str:
    return "; ".join(f"{k}: {v if isinstance(v, str) else v[0]}" for k, v in table.items())


def _neutral_args(g):
    """--neutral-frame and --no-cross-map (reconstruct, demo, solve)."""
    g.add_argument("--neutral-frame", type=_neutral_arg, default=0, metavar="N|auto",
                   help="neutral frame (default 0; auto: the most complete frame closest to "
                        "the take's rest shape, reported)")
    g.add_argument("--no-cross-map", action="store_true",
                   help="the markers are already in mesh space: skip the cross-mapping RBF")


def _add_rbf_args(p):
    g = p.add_argument_group("method")
    g.add_argument("--method", default=DEFAULT_METHOD, choices=list(METHODS), metavar="METHOD",
                   help="reconstruction method, one of " + _listing(METHODS))
    g.add_argument("--kernel", default="linear", metavar="KERNEL", type=_kernel_arg,
                   help="RBF kernel of the rbf, regions and onering methods (default linear): "
                        + ", ".join(KERNELS))
    g.add_argument("--epsilon", type=POS_FLOAT, default=None,
                   help="shape parameter of the gaussian, multiquadric, inverse_*, wendland_c2 "
                        "kernels, in 1/mesh units")
    g.add_argument("--smoothing", type=NONNEG_FLOAT, default=0.0,
                   help="RBF smoothing >= 0 (default 0: exact at the markers)")
    _neutral_args(g)
    g.add_argument("--far-field", type=_far_arg, default="auto", metavar="MM|auto|off",
                   help="beyond this distance from every marker the head holds still, in the "
                        "head frame (stabilise a take whose head moves); auto (default): "
                        + ", ".join(f"{v:g} mm for {k}" for k, v in FAR_FIELD_MM.items())
                        + "; off: every vertex follows the interpolation")
    g.add_argument("--reading", choices=["neutral", "current", "smooth"], default=None,
                   help="onering: which motion V_j the one-ring adjustment subtracts "
                        "(default neutral)")
    g.add_argument("--iterations", type=POS_INT, default=None,
                   help="onering with --reading smooth: smoothing iterations k")
    g.add_argument("--apply", choices=["auto", "folded", "sparse"], default=None,
                   help="onering: one folded dense operator or a sparse ring average per frame "
                        "(default auto)")
    g.add_argument("--blend-width", type=POS_FLOAT, default=None,
                   help="regions: seam blend band width in mesh units (default 0: hard borders)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _take_args(p, what="take"):
    p.add_argument("--units", default=None,
                   help=f"the {what}'s coordinate units (mm, cm, m): needed where the file has "
                        "none; where it has some, its numbers are read as these units instead "
                        "(a relabel, not a conversion, with a note)")
    p.add_argument("--fps", type=POS_FLOAT, default=None,
                   help=f"the {what}'s frame rate: needed where the file has none (a CSV "
                        "without a Time column); where it has one, it is replaced (with a note)")


def _preprocess_args(p):
    g = p.add_argument_group("preprocessing")
    g.add_argument("--frames", default=None, metavar="START:END",
                   help="reconstruct frames [START, END) of the file, counted from 0 (leading "
                        "and trailing frames with every marker missing are trimmed in any case)")
    g.add_argument("--stabilize", default=None, metavar="auto|auto:all|rig|NAME,NAME,...",
                   help="remove rigid head motion fitted to these markers (auto: the most rigid "
                        "subset, jaw, chin, lip and cheek markers left out; auto:all: any "
                        "marker; rig: the rig's 'stabilize' list)")
    g.add_argument("--stabilize-smooth", type=POS_FLOAT, default=None, metavar="HZ",
                   help="low-pass the fitted head motion at this cutoff (zero-phase)")
    g.add_argument("--keep-head-motion", action="store_true",
                   help="re-apply the removed head motion to the output mesh")
    g.add_argument("--fill", choices=["linear", "cubic", "rigid"], default=None,
                   help="fill gaps before reconstruction (default: gaps are filled per frame "
                        "from the markers present)")
    g.add_argument("--max-gap", type=POS_FLOAT, default=None, metavar="SECONDS",
                   help="longest gap --fill fills (default: any)")
    g.add_argument("--filter-hz", type=POS_FLOAT, default=None, metavar="HZ",
                   help="zero-phase Butterworth low-pass cutoff (gaps respected)")
    g.add_argument("--spike-speed", type=POS_FLOAT, default=None, metavar="UNITS_PER_S",
                   help="samples reached and left faster than this become gaps")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog):
        super().__init__(prog, max_help_position=30, width=min(100, _columns()))

    def add_argument(self, action):
        super().add_argument(action)
        if isinstance(action, argparse._SubParsersAction):  # argparse leaves out the commands'
            for sub in action._get_subactions():          # own indent: "reconstruct" wrapped
                self._action_max_length = max(self._action_max_length,
                                              len(sub.dest) + self._current_indent + 4)


def _columns() -> int:
    try:
        return max(60, os.get_terminal_size().columns - 2)
    except OSError:
        return 100


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)


def _sub(sub, name, help, example, **kw):
    return sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".",
                          epilog="example:\n  " + "\n  ".join(example.splitlines()), **kw)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    ap = _Parser(prog="jaxface", description=OVERVIEW)
    ap.add_argument("--version", action="version", version=f"jaxface {__version__}")
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND", title="commands", parser_class=_Parser)

    p = _sub(sub, "reconstruct", "reconstruct a take on a mesh, streamed to HDF5",
             "jaxface reconstruct take.trc --mesh face.obj --rig rig.json -o out.h5 "
             "--stabilize auto")
    p.add_argument("take", help=f"take file ({take_extensions()})")
    p.add_argument("--mesh", required=True, help=f"mesh file ({', '.join(MESH_FORMATS)})")
    p.add_argument("--rig", required=True, help="rig JSON file (markers and their mesh vertices)")
    p.add_argument("-o", "--output", required=True, help="result file (.h5)")
    _take_args(p)
    _preprocess_args(p)
    _add_rbf_args(p)
    p.add_argument("-v", "--verbose", action="store_true",
                   help="print the time of each phase: read, preprocess, build, compile, "
                        "apply, write")
    p.set_defaults(func="reconstruct")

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
    _take_args(p)
    _preprocess_args(p)
    g = p.add_argument_group("solve")
    g.add_argument("--residual", default="surface", metavar="METHOD|none",
                   choices=[*METHODS, "none"],
                   help="add this method's interpolation of what the model leaves at the "
                        "markers (default surface: the markers are met); none: the model alone "
                        "(neutral + B w)")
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
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func="solve")

    p = _sub(sub, "retarget", "a solve's weight curves on another character with the same "
             "shape names",
             "jaxface retarget solve.h5 --blendshapes character.glb -o character.glb\n"
             "jaxface retarget solve.h5 --blendshapes other.npz -o other.h5")
    p.add_argument("result", help="a solve (.h5 from jaxface solve or retarget)")
    p.add_argument("--blendshapes", required=True,
                   help="the character: ICT-FaceKit-style .npz or glTF/GLB with named morph "
                        "targets")
    p.add_argument("--full-mesh", action="store_true",
                   help="an ICT .npz: every vertex, not only its face region")
    p.add_argument("-o", "--output", required=True,
                   help="dense result (.h5) or the character animated (.glb, .gltf)")
    p.add_argument("--curves", default=None, metavar="CSV",
                   help="also write the retargeted curves as CSV")
    p.add_argument("--names", choices=["model", "arkit"], default="model",
                   help="the CSV's columns: the character's names (default) or ARKit's 52")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func="retarget")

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

    p = _sub(sub, "regions", "build the model divisions and write them into the rig",
             "jaxface regions --mesh face.obj --rig rig.json -o rig_regions.json --png r.png")
    p.add_argument("--mesh", required=True, help=f"mesh file ({', '.join(MESH_FORMATS)})")
    p.add_argument("--rig", required=True, help="rig JSON file")
    p.add_argument("-o", "--output", required=True, help="rig JSON written with vertex lists")
    p.add_argument("--png", default=None, help="draw the regions into this PNG")
    p.set_defaults(func="regions")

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

    p = _sub(sub, "evaluate", "errors of a result against dense truth, in mm",
             "jaxface evaluate out.h5 --truth truth.h5 --json errors.json --png heat.png")
    p.add_argument("result", help="result file (.h5)")
    p.add_argument("--truth", required=True, help="truth file (.h5, from synth or demo --out-dir)")
    p.add_argument("--region-mask", default=None,
                   help="JSON: region name -> vertex list, for a row per region")
    p.add_argument("--covered-mm", type=POS_FLOAT, default=15.0,
                   help="the covered face: vertices within this distance of a marker "
                        "(default 15)")
    p.add_argument("--far-mm", type=POS_FLOAT, default=30.0,
                   help="the far field: vertices farther than this from every marker (scalp, "
                        "neck, back of the head; default 30)")
    p.add_argument("--json", default=None, help="write the figures into this JSON file")
    p.add_argument("--png", default=None, help="heat map of the worst frame")
    p.set_defaults(func="evaluate")

    p = _sub(sub, "convert", "convert a take between TRC, C3D, CSV and HDF5",
             "jaxface convert take.c3d take.trc\n"
             "jaxface convert glue_dots.csv take.h5 --fps 50 --units mm")
    p.add_argument("input", help=f"take file ({take_extensions()})")
    p.add_argument("output",
                   help=f"take file ({take_extensions(writable=True)}), chosen by extension")
    _take_args(p, "input")
    p.add_argument("--frames", default=None, metavar="START:END",
                   help="keep frames [START, END) of the input, counted from 0")
    p.add_argument("--no-trim", action="store_true",
                   help="keep leading and trailing frames where every marker is missing")
    p.add_argument("--to-units", default=None, metavar="UNITS",
                   help="convert the coordinates to these units (mm, cm, m)")
    p.set_defaults(func="convert")

    p = _sub(sub, "rig", "rig tools (rig fit)", "jaxface rig fit --help")
    rs = p.add_subparsers(dest="rig_cmd", metavar="RIG_COMMAND", title="rig commands",
                          parser_class=_Parser)
    q = _sub(rs, "fit", "fit a marker rig from a take and a few landmark vertices",
             "jaxface rig fit --mesh face.obj --take take.trc "
             "--landmarks landmarks.json -o rig.json --png fit.png")
    q.add_argument("--mesh", required=True, help=f"mesh file ({', '.join(MESH_FORMATS)})")
    q.add_argument("--take", required=True, help=f"take file ({take_extensions()})")
    q.add_argument("--landmarks", required=True,
                   help="JSON: marker name -> vertex index, for a few markers")
    q.add_argument("-o", "--output", required=True, help="rig JSON file written")
    q.add_argument("--png", default=None, help="draw the fitted markers into this PNG")
    q.add_argument("--mesh-units", default="cm", help="the mesh's units (default cm)")
    _take_args(q)
    q.add_argument("--neutral-frame", type=NONNEG_INT, default=0,
                   help="the take's frame in the neutral pose (default 0)")
    q.add_argument("--suspect-mm", type=POS_FLOAT, default=5.0,
                   help="flag markers farther than this from the surface (default 5)")
    q.set_defaults(func="rig_fit")

    p = _sub(sub, "render", "a picture or movie of a result (PyVista, off-screen)",
             "jaxface render out.h5 -o strip.png\n"
             "jaxface render out.h5 -o f.png --frames 120 --markers --labels\n"
             "jaxface render out.h5 -o take.mp4 --frames 0::2 --compare other.h5")
    p.add_argument("result", help="result file (.h5)")
    p.add_argument("-o", "--output", required=True,
                   help="picture or movie (" + ", ".join(RENDER_FORMATS) + ")")
    p.add_argument("--frames", default=None, metavar="N|N,M,...|A:B:STEP",
                   help="frames, counted from 0 (default: the take's motion peaks for a PNG, "
                        "every frame for a movie)")
    p.add_argument("--peaks", type=POS_INT, default=5,
                   help="how many motion peaks a PNG strip shows without --frames (default 5)")
    p.add_argument("--view", default="front", choices=["front", "three-quarter", "profile"],
                   help="camera (default front)")
    p.add_argument("--color", default="displacement", choices=["displacement", "skin"],
                   help="displacement: mm from the neutral frame, one range for the take "
                        "(default); skin: plain shading")
    p.add_argument("--max-mm", type=POS_FLOAT, default=None,
                   help="top of the colour range in mm (default: the take's largest)")
    p.add_argument("--framing", default="face", choices=["face", "head"],
                   help="frame the marker-covered face (default) or the whole head")
    p.add_argument("--markers", action="store_true",
                   help="draw the measured markers (blue), the surface points they drive "
                        "(orange) and the distance between them (red)")
    p.add_argument("--labels", action="store_true", help="label the markers with their names")
    p.add_argument("--compare", default=None, metavar="RESULT",
                   help="a second result, side by side, with a map of the distance between them")
    p.add_argument("--truth", default=None, help="colour by error against this truth (mm)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func="render")

    p = _sub(sub, "report", "a self-contained HTML page for checking a take",
             "jaxface report out.h5 -o out.html --truth truth.h5")
    p.add_argument("result", help="result file (.h5)")
    p.add_argument("-o", "--output", required=True, help="page written (.html)")
    p.add_argument("--truth", default=None, help="dense truth: adds error tables and maps")
    p.add_argument("--markers", default=None, metavar="NAME,NAME,...",
                   help="markers whose trajectories are plotted (default: the 4 that move most)")
    p.add_argument("--peaks", type=POS_INT, default=5, help="motion peaks pictured (default 5)")
    p.set_defaults(func="report")

    p = _sub(sub, "export", "export a result for Blender, Maya, ParaView and glTF viewers",
             "jaxface export out.h5 --format pc2 -o out.pc2\n"
             "jaxface export out.h5 --format gltf -o out.glb\n"
             "jaxface export out.h5 --format obj -o frames/")
    p.add_argument("result", help="result file (.h5)")
    p.add_argument("--format", required=True, choices=list(EXPORT_FORMATS), metavar="FORMAT",
                   help="one of " + _listing(EXPORT_FORMATS))
    p.add_argument("-o", "--output", required=True,
                   help="file, or folder for the obj and vtk series (frames numbered from 0)")
    p.add_argument("--up", choices=["y", "z"], default="y",
                   help="axis convention of pc2, mdd, obj and vtk: y (as stored, default; "
                        "Blender's OBJ import turns Y up to its Z up itself) or z ((x, y, z) -> "
                        "(x, -z, y)); glTF and USD are always Y up, as their files say")
    p.add_argument("--start-frame", type=NONNEG_FLOAT, default=0.0,
                   help="pc2: the start frame written in the header (default 0; Blender's "
                        "Mesh Cache ignores it, scripts/blender_import.py sets the scene)")
    p.add_argument("--shapes-only", action="store_true",
                   help="gltf of a solve: the model's named shapes only, without the "
                        "interpolated residual's targets (what a rig's shape keys carry)")
    p.add_argument("--names", choices=["model", "arkit"], default="model",
                   help="curves: columns named as the model's shapes (default) or ARKit's 52")
    p.set_defaults(func="export")

    p = _sub(sub, "batch", "reconstruct every take of a manifest (resumable)",
             "jaxface batch day.toml -o out/ --workers 4")
    p.add_argument("manifest", help="TOML or JSON manifest: mesh, rig, method, takes (globs)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--workers", type=POS_INT, default=None, help="local processes (default: cores)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask distributed scheduler instead")
    p.add_argument("--no-report", action="store_true",
                   help="no HTML report per take and no index.html")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func="batch")

    p = _sub(sub, "info", "describe a jaxface HDF5 file (a result, a take or a truth)",
             "jaxface info out.h5")
    p.add_argument("file", help="jaxface HDF5 file")
    p.set_defaults(func="info")
    return ap


def _cli_words(exc, parser=None) -> str:
    """An error in the CLI's terms: keyword arguments named as the flags that set them
    ("pass units='mm'" -> "use --units mm", "smoothing: ..." -> "--smoothing: ...")."""
    import re

    msg = str(exc)
    flags = {}
    for action in getattr(parser, "_actions", ()):
        if action.option_strings:
            flags[action.dest] = max(action.option_strings, key=len)
    msg = re.sub(r"pass (\w+)='([^']*)'", lambda m: f"use {flags.get(m[1], m[1])} {m[2]}", msg)
    msg = re.sub(r"pass (\w+)=", lambda m: f"use {flags.get(m[1], m[1])}", msg)
    head, sep, rest = msg.partition(": ")
    if sep and head in flags:
        msg = flags[head] + sep + rest
    return msg


H5 = (".h5", ".hdf5")


def writes(a) -> tuple[list, list]:
    """What a parsed command writes and reads: ``([(flag, path, extensions)], [(what, path)])``
    for :func:`jaxface.utils.files.check_writes` (run before the command: an output that is one of
    the inputs, or whose extension does not fit, is refused before anything is read)."""
    take_w = tuple(e for e, f in TAKE_FORMATS.items() if f[2] is not None)
    g = lambda k: getattr(a, k, None)  # noqa: E731
    cmd = a.cmd if a.cmd != "rig" else "rig_fit"
    outs = {
        "reconstruct": [("--output", g("output"), H5)],
        "solve": [("--output", g("output"), H5), ("--curves", g("curves"), (".csv",))],
        "retarget": [("--output", g("output"), (*H5, ".glb", ".gltf")),
                     ("--curves", g("curves"), (".csv",))],
        "demo": [("--output", g("output"), H5),
                 ("--out-dir", g("out_dir"),
                  ("folder", r"mesh\.obj|rig\.json|take\.trc|truth\.h5"))],
        "regions": [("--output", g("output"), (".json",)), ("--png", g("png"), (".png",))],
        "synth": [("--output", g("output"), H5), ("--take-out", g("take_out"), take_w)],
        "evaluate": [("--json", g("json"), (".json",)), ("--png", g("png"), (".png",))],
        "convert": [("output", g("output"), take_w)],
        "rig_fit": [("--output", g("output"), (".json",)), ("--png", g("png"), (".png",))],
        "render": [("--output", g("output"), RENDER_FORMATS)],
        "report": [("--output", g("output"), (".html", ".htm"))],
        "export": [("--output", g("output"), _export_exts(a) if cmd == "export" else ())],
        "batch": [("--output", g("output"),
                   ("folder", r".*\.(h5|html|sha256)|batch_summary\.json"))],
        "info": [],
    }[cmd]
    ins = [(what, g(k)) for what, k in (
        ("take", "take"), ("mesh", "mesh"), ("rig", "rig"), ("result", "result"),
        ("truth", "truth"), ("compare", "compare"), ("input", "input"), ("layout", "layout"),
        ("blendshapes", "blendshapes"), ("landmarks", "landmarks"), ("manifest", "manifest"),
        ("region mask", "region_mask"), ("curves", "curves"))]
    if cmd in ("solve", "retarget"):  # --curves is an output there
        ins = [i for i in ins if i[0] != "curves"]
    if cmd == "rig_fit":
        ins.append(("take", g("take")))
    if cmd == "synth" and g("curves") and str(g("curves")).startswith("preset:"):
        ins = [i for i in ins if i[0] != "curves"]
    return outs, [(w, p) for w, p in ins if isinstance(p, str)]


def _export_exts(a):
    exts = EXPORT_FORMATS[a.format][1]
    if exts:
        return exts
    return ("folder", {"obj": r"frame_\d+\.obj", "vtk": r"frame_\d+\.vtp|frame\.pvd"}
            .get(a.format, ".*"))


#: the commands that compute (and import JAX); the others read and write files only
COMPUTES = {"reconstruct", "demo", "regions", "synth", "rig_fit", "batch", "solve"}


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


class _Signals:
    """SIGTERM (what ``timeout``, schedulers and ``kill`` send) handled like SIGINT: both raise
    :class:`KeyboardInterrupt` in the main thread, so that writers remove their partial files.
    ``received`` remembers the signal, so that an interrupt that surfaced inside a library as
    another exception still ends as an interruption."""

    def __init__(self):
        self.received: int | None = None
        self._old = {}

    def _handler(self, signum, frame):
        from .utils.files import note_signal

        self.received = signum
        note_signal(signum)
        raise KeyboardInterrupt

    def _unraisable(self, info):
        if isinstance(info.exc_value, KeyboardInterrupt):
            return  # our own interrupt, swallowed in a __del__: main() reports it
        self._hook(info)

    def __enter__(self):
        import signal
        import threading

        from .utils import files

        files._received.clear()
        self._hook = sys.unraisablehook
        sys.unraisablehook = self._unraisable
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    self._old[sig] = signal.signal(sig, self._handler)
                except (ValueError, OSError):  # pragma: no cover - embedded interpreters
                    pass
        return self

    def __exit__(self, *exc):
        import signal

        from .utils import files

        for sig, old in self._old.items():
            signal.signal(sig, old)
        sys.unraisablehook = self._hook
        files._received.clear()
        return False

    def code(self) -> int:
        import signal

        return 128 + int(self.received or signal.SIGINT)


def main(argv=None) -> int:
    """Run the command line (``argv``: the arguments, default ``sys.argv[1:]``); returns the
    exit status. A reader that closes the pipe early (``jaxface info f | head``) ends the
    command quietly with status 141, as ``cat`` would."""
    try:
        return _main(argv)
    except BrokenPipeError:
        _quiet_stdout()
        return 141


def _quiet_stdout() -> None:
    """Point stdout at /dev/null: the interpreter's final flush into the closed pipe would
    print 'Exception ignored ... BrokenPipeError' otherwise."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # pragma: no cover - stdout without a descriptor
        pass


def _main(argv=None) -> int:
    ap = build_parser()
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        a = ap.parse_args(args)
    except SystemExit as exc:  # --help, --version, a usage error: its exit status
        return exc.code if isinstance(exc.code, int) else 2
    a.started = STARTED  # this module's stamp (python -m jaxface.cli imports it twice)
    if a.cmd is None or (a.cmd == "rig" and a.rig_cmd is None):  # a bare command: its help
        (ap if a.cmd is None else ap._subparsers._group_actions[0].choices["rig"]).print_help()
        return 0
    with _Signals() as sig:
        try:
            from .commands import run as commands
            from .utils.files import check_writes

            check_writes(*writes(a))
            if argv is None and a.func in COMPUTES:  # the installed command (in-process
                enable_compile_cache()               # callers keep their JAX settings)
            warnings.simplefilter("default")
            code = int(getattr(commands, "cmd_" + a.func)(a) or 0)
            if not sig.received:
                return code
        except KeyboardInterrupt:
            pass
        except BrokenPipeError:
            raise
        except Exception as exc:
            # after a signal, whatever surfaced (its KeyboardInterrupt may have been swallowed
            # or turned into another error inside a library) is the interruption
            if not sig.received:
                return _failure(_name(a), exc, _command_parser(ap, a))
        print(f"jaxface {_name(a)}: interrupted", file=sys.stderr)
        return sig.code()


def _name(a) -> str:
    return f"{a.cmd} {a.rig_cmd}" if a.cmd == "rig" else a.cmd


def _command_parser(ap, a):
    sub = ap._subparsers._group_actions[0].choices[a.cmd]
    if a.cmd == "rig":
        sub = sub._subparsers._group_actions[0].choices[a.rig_cmd]
    return sub


def _failure(cmd: str, exc: Exception, parser=None) -> int:
    """Report a failed command on one line; returns its exit status (2: an error in the input
    or the environment, 3: a bug in jaxface)."""
    from .errors import JaxfaceError
    from .utils.files import one_line

    if isinstance(exc, JaxfaceError):
        print(f"jaxface {cmd}: error: {_cli_words(exc, parser)}", file=sys.stderr)
        return 2
    if isinstance(exc, OSError | MemoryError) or type(exc).__name__ == "LinAlgError":
        what = "out of memory" if isinstance(exc, MemoryError) else one_line(exc)
        print(f"jaxface {cmd}: error: {what}", file=sys.stderr)
        return 2
    if os.environ.get("JAXFACE_TRACEBACK"):
        raise exc
    print(f"jaxface {cmd}: internal error: {type(exc).__name__}: {one_line(exc)} "
          "(a bug in jaxface; set JAXFACE_TRACEBACK=1 for the traceback)", file=sys.stderr)
    return 3


if __name__ == "__main__":
    sys.exit(main())
