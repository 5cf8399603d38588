"""``jaxface report``: a self-contained HTML page for checking a take."""

from __future__ import annotations

from ._args import POS_INT, _sub


def add_parser(sub) -> None:
    p = _sub(sub, "report", "a self-contained HTML page for checking a take",
             "jaxface report out.h5 -o out.html --truth truth.h5")
    p.add_argument("result", help="result file (.h5)")
    p.add_argument("-o", "--output", required=True, help="page written (.html)")
    p.add_argument("--truth", default=None, help="dense truth: adds error tables and maps")
    p.add_argument("--markers", default=None, metavar="NAME,NAME,...",
                   help="markers whose trajectories are plotted (default: the 4 that move most)")
    p.add_argument("--peaks", type=POS_INT, default=5, help="motion peaks pictured (default 5)")
    p.set_defaults(func="report")


def run(a) -> int:
    import os

    from ..errors import JaxfaceError
    from ..viz.report import build_report

    ext = os.path.splitext(os.fspath(a.result))[1].lower()
    if ext not in (".h5", ".hdf5"):
        raise JaxfaceError(f"result: expected a jaxface result (.h5, written by reconstruct, "
                           f"solve or batch), got {os.fspath(a.result)!r}; reconstruct the "
                           "take first (jaxface reconstruct TAKE --mesh ... --rig ... -o out.h5)")
    names = [n.strip() for n in a.markers.split(",") if n.strip()] if a.markers else None
    rep = build_report(a.result, a.output, truth=a.truth, markers=names, peaks=a.peaks)
    print(f"{a.output}: report of {a.result} ({', '.join(rep['sections'])})")
    return 0
