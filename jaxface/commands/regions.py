"""``jaxface regions``: build the model divisions and write them into the rig."""

from __future__ import annotations

import json

from ..registry import MESH_FORMATS
from ._args import _sub


def add_parser(sub) -> None:
    p = _sub(sub, "regions", "build the model divisions and write them into the rig",
             "jaxface regions --mesh face.obj --rig rig.json -o rig_regions.json --png r.png")
    p.add_argument("--mesh", required=True, help=f"mesh file ({', '.join(MESH_FORMATS)})")
    p.add_argument("--rig", required=True, help="rig JSON file")
    p.add_argument("-o", "--output", required=True, help="rig JSON written with vertex lists")
    p.add_argument("--png", default=None, help="draw the regions into this PNG")
    p.set_defaults(func="regions")


def run(a) -> int:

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
