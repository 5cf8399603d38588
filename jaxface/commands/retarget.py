"""``jaxface retarget``: a solve's weight curves on another character with the same ."""

from __future__ import annotations

from ..utils.progress import cli_progress
from ._args import _sub, add_progress
from ._common import write_curves


def add_parser(sub) -> None:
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
    add_progress(p)
    p.set_defaults(func="retarget")


def run(a) -> int:
    from ..solve.retarget import retarget

    info = retarget(a.result, a.blendshapes, a.output, full_mesh=a.full_mesh,
                    progress=cli_progress(a))
    print(f"{a.output}: {info['frames']} frames of {info['shapes']} shapes on "
          f"{info['vertices']} vertices ({info['matched']} matched by name)")
    if info["missing"]:
        print(f"  {len(info['missing'])} shape(s) of the character with no curve in the solve "
              "(held at 0): " + ", ".join(info["missing"]))
    if info["unused"]:
        print(f"  {len(info['unused'])} curve(s) of the solve with no shape on the character "
              "(dropped): " + ", ".join(info["unused"]))
    if a.curves:
        write_curves(a.curves, info["weights"], info["names"], info["fps"], a.names)
    return 0
