"""``jaxface export``: export a result for Blender, Maya, ParaView and glTF viewers."""

from __future__ import annotations

from ..errors import JaxfaceError
from ..registry import EXPORT_FORMATS
from ._args import NONNEG_FLOAT, _listing, _sub
from ._common import write_curves


def add_parser(sub) -> None:
    p = _sub(sub, "export", "export a result for Blender, Maya, ParaView and glTF viewers",
             "jaxface export out.h5 --format pc2 -o out.pc2\n"
             "jaxface export out.h5 --format gltf -o out.glb\n"
             "jaxface export out.h5 --format obj -o frames/\n"
             "jaxface export solve.h5 --format livelink -o take_livelink.csv")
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
    p.add_argument("--frames", default=None, metavar="A:B:STEP",
                   help="obj and vtk: the frames to write, as A:B:STEP (B exclusive, each part "
                        "optional: 0::10 is every tenth frame), N or N,M,...; each file keeps "
                        "its frame number (default: every frame)")
    p.add_argument("--head-units", choices=["rad", "deg"], default="rad",
                   help="livelink: the head angles' unit (default rad)")
    p.set_defaults(func="export")


def run(a) -> int:
    from ..io.export import export

    if a.format in ("curves", "livelink"):
        from ..solve.retarget import read_solve

        if a.format == "curves":
            write_curves(a.output, *read_solve(a.result), a.names)
            return 0
        from ..io.livelink import result_head_angles, result_start_seconds

        if a.result.lower().endswith(".csv"):  # curves: a Live Link file's head comes along
            from ..io.curves import load_curves

            c = load_curves(a.result)
            w, names, fps, head = c.weights, c.names, c.fps, c.head
            start = c.start_seconds
        else:
            w, names, fps = read_solve(a.result)  # checks the file first
            head, start = result_head_angles(a.result), result_start_seconds(a.result)
        write_curves(a.output, w, names, fps, "livelink", head=head, head_units=a.head_units,
                     start_s=start)
        return 0
    frames = None
    if a.frames is not None:
        if a.format not in ("obj", "vtk"):
            raise JaxfaceError(f"--frames: only the obj and vtk series export a choice of "
                               f"frames, not --format {a.format} (its file holds the whole take)")
        from ..io.h5 import open_result
        from ..viz.takeview import parse_frames

        with open_result(a.result) as r:
            T = r.vertices.shape[0]
        frames = sorted(set(parse_frames(a.frames, T)))
    info = export(a.result, a.format, a.output, up=a.up, start_frame=a.start_frame,
                  shapes_only=a.shapes_only, frames=frames)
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
    what = (f"the rest mesh, {info['vertices']} vertices" if a.format == "obj-mesh" else
            f"{info['frames']} frames x {info['vertices']} vertices")
    print(f"{a.output}: {a.format}, {what} ({info['dropped_unused_vertices']} unused vertices "
          f"left out), up {a.up}{extra}")
    return 0
