"""``jaxface convert``: convert a take between TRC, C3D, CSV and HDF5."""

from __future__ import annotations

from ..registry import take_extensions
from ._args import _sub, _take_args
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
    if a.to_units:
        take = take.to_units(a.to_units)
    save_take(a.output, take)
    print(f"{a.input} -> {a.output}: {take.n_frames} frames, {take.n_markers} markers, "
          f"{take.fps:g} fps, {take.units}, {int(take.missing.sum())} missing samples")
    return 0
