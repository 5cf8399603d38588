"""``jaxface check``: what is wrong with a take (and its rig and mesh) before it is computed."""

from __future__ import annotations

from ..registry import MESH_FORMATS, take_extensions
from ._args import _sub, _take_args


def add_parser(sub) -> None:
    p = _sub(sub, "check", "check a take (and its rig and mesh) before it is trusted: frame "
             "rate, units, names, frozen, noisy and spiking markers, swaps, the neutral frame, "
             "the stabilisers, the rig's fit to the mesh",
             "jaxface check take.trc\n"
             "jaxface check take.c3d --rig rig.json --mesh face.obj --json > findings.json")
    p.add_argument("take", help=f"take file ({take_extensions()})")
    p.add_argument("--rig", default=None, help="rig JSON file: check the take's names against "
                                               "it (and, with --mesh, its fit to the mesh)")
    p.add_argument("--mesh", default=None, help=f"mesh file ({', '.join(MESH_FORMATS)}), with "
                                                "--rig")
    p.add_argument("--neutral-frame", type=int, default=0, metavar="N",
                   help="the neutral frame to check (default 0)")
    p.add_argument("--json", action="store_true",
                   help="print the findings as JSON (the same findings, for scripts)")
    _take_args(p)
    p.set_defaults(func="check")


def run(a) -> int:
    """Exit status 0: nothing found; 1: findings; 2: an error."""
    import json

    from .. import load_mesh, load_rig
    from ..errors import JaxfaceError
    from ..face.checks import check_all
    from ._common import read_take_args

    if a.mesh and not a.rig:
        raise JaxfaceError("--mesh: checks the rig's fit to the mesh; give --rig too")
    mesh = load_mesh(a.mesh) if a.mesh else None
    rig = load_rig(a.rig, mesh) if a.rig else None
    take = read_take_args(a.take, a)
    found = check_all(take, rig, mesh, neutral_frame=a.neutral_frame)
    if a.json:
        print(json.dumps({"take": a.take, "frames": take.n_frames, "markers": take.n_markers,
                          "findings": [f.to_dict() for f in found]}, default=_plain))
    else:
        for f in found:
            print(f.line())
        print(f"{a.take}: {take.n_frames} frames, {take.n_markers} markers: " +
              (f"{len(found)} finding(s)" if found else "no findings"))
    return 1 if found else 0


def _plain(v):
    """JSON for numpy numbers in a finding's values."""
    import numpy as np

    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)
