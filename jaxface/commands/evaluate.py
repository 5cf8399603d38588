"""``jaxface evaluate``: errors of a result against dense truth, in mm."""

from __future__ import annotations

import json

from ._args import POS_FLOAT, _sub


def add_parser(sub) -> None:
    p = _sub(sub, "evaluate", "errors of a result against dense truth, in mm",
             "jaxface evaluate out.h5 --truth truth.h5 --json errors.json --png heat.png")
    p.add_argument("result", help="result file (.h5)")
    p.add_argument("--truth", required=True, help="truth file (.h5, from synth or demo --out-dir)")
    p.add_argument("--region-mask", default=None,
                   help="JSON: region name -> vertex list, for a row per region")
    p.add_argument("--covered-mm", type=POS_FLOAT, default=15.0,
                   help="the covered face: vertices within this distance of a marker "
                        "(default 15)")
    p.add_argument("--far-mm", type=POS_FLOAT, default=30.0,
                   help="the far field: vertices farther than this from every marker (scalp, "
                        "neck, back of the head; default 30)")
    p.add_argument("--json", default=None, help="write the figures into this JSON file")
    p.add_argument("--png", default=None, help="heat map of the worst frame")
    p.set_defaults(func="evaluate")


def run(a) -> int:

    from ..evaluate.truth import evaluate, format_summary, load_region_masks
    from ..viz.render import heatmap

    masks = load_region_masks(a.region_mask) if a.region_mask else None
    r = evaluate(a.result, a.truth, masks, covered_mm=a.covered_mm, far_mm=a.far_mm)
    print(format_summary(r))
    if a.json:
        from ..io import atomic_output

        with atomic_output(a.json) as tmp, open(tmp, "w") as fh:
            json.dump(r, fh, indent=1)
        print(f"wrote {a.json}")
    if a.png:
        heatmap(a.result, a.truth, r["worst_frame"], a.png)
        print(f"heat map of frame {r['worst_frame']}: {a.png}")
    return 0
