"""``jaxface rig``: rig tools (rig fit)."""

from __future__ import annotations

from ..registry import MESH_FORMATS, take_extensions
from ._args import NONNEG_INT, POS_FLOAT, _Parser, _sub, _take_args
from ._common import read_take_args


def add_parser(sub) -> None:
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


def run(a) -> int:

    import numpy as np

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
    from ..face.checks import rig_fit

    fit = rig_fit(take, rig, mesh, a.neutral_frame)
    print(f"{a.output}: {rig.n_markers} markers fitted (similarity scale {rep['scale']:.4g}, "
          f"{rep['iterations']} iterations); rig fit at frame {a.neutral_frame} (its markers "
          f"fitted by a similarity onto their control points): mean {fit['mean_mm']:.2f} mm, "
          f"max {fit['max_mm']:.2f} mm")
    dist = fit["distances"]  # the same rig fit, marker by marker
    suspects = [n for n, d in dist.items() if d > a.suspect_mm]
    for n, d in sorted(dist.items(), key=lambda kv: -kv[1])[:10]:
        flag = "  SUSPECT" if n in suspects else ""
        print(f"  {n:20s} {d:7.2f} mm{flag}")
    if suspects:
        print(f"  {len(suspects)} suspect marker(s) farther than {a.suspect_mm:g} mm: "
              + ", ".join(suspects))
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
