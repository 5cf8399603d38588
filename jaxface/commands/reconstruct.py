"""``jaxface reconstruct``: reconstruct a take on a mesh, streamed to HDF5."""

from __future__ import annotations

import json
import time

from ..registry import MESH_FORMATS, take_extensions
from ..utils.progress import cli_progress
from ._args import _add_rbf_args, _preprocess_args, _sub, _take_args
from ._common import (
    apply_kind,
    head_motion_note,
    pre_checks,
    preprocess_args,
    read_take_args,
    rec_kwargs,
)


def add_parser(sub) -> None:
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


def run(a) -> int:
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
        pre_checks(take, rig, mesh, a)
        take, head, notes, nf, raw = preprocess_args(take, rig, a)
    a.neutral_frame = nf
    if head is None and a.far_field is not None:
        note = head_motion_note(take, nf)
        if note:
            print(f"  {note}")
    with phase("build"):
        rec = Reconstructor(mesh, rig, **rec_kwargs(a))
    t1 = time.perf_counter()
    rec.reconstruct_to_h5(take, a.output, progress=cli_progress(a), head=head, raw=raw,
                          extra_attrs={"build_seconds": t1 - t0, "notes": json.dumps(notes)})
    t2 = time.perf_counter()
    print(f"{a.output}: {take.n_frames} frames x {mesh.n_vertices} vertices, method {a.method}, "
          f"kernel {rec.kernel}; build {t1 - t0:.2f} s, reconstruct {t2 - t1:.2f} s "
          f"({take.n_frames / max(t2 - t1, 1e-9):.0f} frames/s, {apply_kind(rec)} apply)")
    return 0
