"""``jaxface convert``: convert a take between TRC, C3D, CSV and HDF5."""

from __future__ import annotations

from ..registry import take_extensions
from ._args import POS_FLOAT, _sub, _take_args
from ._common import read_take_args


def add_parser(sub) -> None:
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
    g = p.add_argument_group("gap fill (the take is written back in its own coordinates)")
    g.add_argument("--fill", choices=["linear", "cubic", "rigid", "model", "auto"], default=None,
                   help="fill gaps in the head frame (see reconstruct --help); the samples "
                        "present are written unchanged")
    g.add_argument("--max-gap", type=POS_FLOAT, default=None, metavar="SECONDS",
                   help="longest gap --fill fills (default: any)")
    g.add_argument("--stabilize", default="auto", metavar="auto|auto:all|NAME,NAME,...",
                   help="the markers whose rigid motion is the head's, for --fill (default "
                        "auto)")
    g.add_argument("--model-from", nargs="+", default=None, metavar="FILE",
                   help="--fill model/auto: takes of the same actor to learn the marker model "
                        "from, or a saved model (.npz)")
    g.add_argument("--save-model", default=None, metavar="NPZ",
                   help="--fill model/auto: save the marker model used")
    p.set_defaults(func="convert")


def run(a) -> int:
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
    if a.fill:
        take = _filled(take, a)
    elif a.model_from or a.save_model:
        from ..errors import JaxfaceError

        raise JaxfaceError("--model-from/--save-model: the marker model fills gaps; give "
                           "--fill model or --fill auto too")
    if a.to_units:
        take = take.to_units(a.to_units)
    save_take(a.output, take)
    print(f"{a.input} -> {a.output}: {take.n_frames} frames, {take.n_markers} markers, "
          f"{take.fps:g} fps, {take.units}, {int(take.missing.sum())} missing samples")
    return 0


def _filled(take, a):
    """The take with its gaps filled in the head frame, back in its own coordinates (the
    samples present unchanged)."""
    import numpy as np

    from ..capture.preprocess import preprocess
    from ..capture.take import Take
    from ..io.models import read_model_sources

    sources = read_model_sources(a.model_from, units=a.units) if a.model_from else None
    pp = preprocess(take, fill=a.fill, max_gap=a.max_gap, stabilize=a.stabilize, trim=False,
                    model_from=sources, save_model=a.save_model)
    for n in pp.notes:
        print(f"  {n}")
    R, t = pp.head.rotation, pp.head.translation  # a = R s + t
    back = np.einsum("tij,tmj->tmi", R, pp.take.markers.astype(np.float64)) + t[:, None]
    raw = take.markers
    out = np.where(np.isnan(raw), back, raw).astype(np.float32)
    return Take(out, take.names, take.fps, take.units, dict(take.meta))
