"""``jaxface label``: name the points of an unlabelled capture after a labelled take."""

from __future__ import annotations

from ..registry import take_extensions
from ._args import POS_INT, _sub, _take_args
from ._common import read_take_args


def add_parser(sub) -> None:
    p = _sub(sub, "label", "label an unlabelled capture (ghosts, gaps, shuffled point slots) "
             "from a labelled take of the same actor",
             "jaxface label day1_raw.c3d --template rom_labelled.trc -o day1.trc\n"
             "jaxface label raw.csv --template rom.trc -o take.h5 --json labels.json")
    p.add_argument("input", help=f"the unlabelled take ({take_extensions()}): any number of "
                                 "point slots, any names")
    p.add_argument("--template", required=True, metavar="TAKE",
                   help="a labelled take of the same actor and marker set (a range of motion, "
                        "or the take's first frames labelled by hand)")
    p.add_argument("-o", "--output", required=True,
                   help=f"the labelled take ({take_extensions(writable=True)}): the template's "
                        "names; a marker not seen is a gap, a point that is no marker is left out")
    _take_args(p, "input")
    p.add_argument("--independent", action="store_true",
                   help="register every frame on its own (frames far apart, not a take), and "
                        "label the frames twice: the second time from the template refitted "
                        "with what the first labelling found")
    p.add_argument("--refit", action="store_true",
                   help="label the take twice: the second time from the template refitted with "
                        "what the first labelling found (for a template that lacks the take's "
                        "expressions, such as its first seconds labelled by hand; twice the "
                        "time; --independent always does)")
    p.add_argument("--keep-uncertain", action="store_true",
                   help="keep doubtful labels (default: left as gaps; a wrong label is worse "
                        "than a gap)")
    p.add_argument("--workers", type=POS_INT, default=None, metavar="N",
                   help="processes that track the take side by side (default: the cores; "
                        "the labels are the same with any number)")
    p.add_argument("--json", default=None, metavar="PATH",
                   help="write the per-frame summary (labelled, ghosts, missing, uncertain, "
                        "relabelled, withdrawn) as JSON")
    p.add_argument("--report", default=None, metavar="PAGE.html",
                   help="write a page about the labelling: counts frame by frame, each "
                        "marker's labels and gaps, the frames to look at")
    p.set_defaults(func="label")


def run(a) -> int:
    import json
    import os

    import numpy as np

    from ..capture.label import label_take
    from ..capture.spans import split, warm
    from ..io import load_take, save_take
    from ..io.takes import declared_seconds
    from ..utils.outputs import atomic_output, check_output

    for what, path in (("--output", a.output), ("--json", a.json), ("--report", a.report)):
        if path:  # refused before the labelling, not after it
            check_output(path, what=what)
    # spans to track side by side: the workers start while the takes are read and the
    # template is learnt (known from the header where it says, else from the take)
    secs = declared_seconds(a.input) if a.workers != 1 else None
    early = secs is not None and len(split(int(secs * 1000), 1000.0)) > 1
    if early:
        warm("jaxface.capture.label", a.workers)
    raw = read_take_args(a.input, a)
    if not early and len(split(raw.n_frames, raw.fps)) > 1:
        warm("jaxface.capture.label", a.workers)
    template = load_take(a.template, what="--template")
    take, rep = label_take(raw, template, independent=a.independent,
                           keep_uncertain=a.keep_uncertain, workers=a.workers,
                           refit=True if a.refit else None)
    save_take(a.output, take)
    tot = rep["totals"]
    T = take.n_frames
    print(f"{a.output}: {T} frames, {take.n_markers} markers labelled from {tot['points']:,} "
          f"points: {tot['labelled']:,} labelled, {tot['ghosts']:,} left out as no marker, "
          f"{tot['missing']:,} marker samples missing, {tot['uncertain']:,} uncertain "
          f"({'kept' if a.keep_uncertain else 'left as gaps'}), {tot['relabelled']:,} mended "
          f"by tracklets or the take's own model, {tot['withdrawn']:,} withdrawn by that model, "
          f"{tot['registered']} frame(s) registered afresh")
    worst = np.argsort(-rep["missing"])[:3]
    print("  most markers missing: " + ", ".join(
        f"frame {int(f)} ({int(rep['missing'][f])})" for f in worst))
    if a.report:
        from ..viz.labelreport import label_report

        label_report(a.report, take, rep, title=os.path.basename(os.fspath(a.input)),
                     template=os.fspath(a.template))
        print(f"  report: {a.report}")
    if a.json:
        keys = ("labelled", "ghosts", "missing", "uncertain", "relabelled", "withdrawn",
                "registered")
        doc = {"input": a.input, "template": a.template, "output": a.output,
               "markers": list(take.names), "totals": tot,
               "frames": {k: np.asarray(rep[k]).astype(int).tolist() for k in keys}}
        with atomic_output(a.json) as tmp, open(tmp, "w") as fh:
            json.dump(doc, fh)
    return 0
