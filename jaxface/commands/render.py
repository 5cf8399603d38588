"""``jaxface render``: a picture or movie of a result (PyVista, off-screen)."""

from __future__ import annotations

from ..registry import RENDER_FORMATS
from ..utils.progress import cli_progress
from ._args import POS_FLOAT, POS_INT, _sub, add_progress


def add_parser(sub) -> None:
    p = _sub(sub, "render", "a picture or movie of a result (PyVista, off-screen)",
             "jaxface render out.h5 -o strip.png\n"
             "jaxface render out.h5 -o f.png --frames 120 --markers --labels\n"
             "jaxface render out.h5 -o take.mp4 --frames 0::2 --compare other.h5")
    p.add_argument("result", help="result file (.h5)")
    p.add_argument("-o", "--output", required=True,
                   help="picture or movie (" + ", ".join(RENDER_FORMATS) + ")")
    p.add_argument("--frames", default=None, metavar="N|N,M,...|A:B:STEP",
                   help="frames, counted from 0 (default: the take's motion peaks for a PNG, "
                        "every frame for a movie)")
    p.add_argument("--peaks", type=POS_INT, default=5,
                   help="how many motion peaks a PNG strip shows without --frames (default 5)")
    p.add_argument("--view", default="front", choices=["front", "three-quarter", "profile"],
                   help="camera (default front)")
    p.add_argument("--color", default="displacement", choices=["displacement", "skin"],
                   help="displacement: mm from the neutral frame, one range for the take "
                        "(default); skin: plain shading")
    p.add_argument("--max-mm", type=POS_FLOAT, default=None,
                   help="top of the colour range in mm (default: the take's largest)")
    p.add_argument("--framing", default="face", choices=["face", "head"],
                   help="frame the marker-covered face (default) or the whole head")
    p.add_argument("--markers", action="store_true",
                   help="draw the measured markers (blue), the surface points they drive "
                        "(orange) and the distance between them (red)")
    p.add_argument("--labels", action="store_true", help="label the markers with their names")
    p.add_argument("--compare", default=None, metavar="RESULT",
                   help="a second result, side by side, with a map of the distance between them")
    p.add_argument("--truth", default=None, help="colour by error against this truth (mm)")
    add_progress(p)
    p.set_defaults(func="render")


def run(a) -> int:
    from ..viz.render import render_result

    info = render_result(a.result, a.output, a.frames, a.view, a.markers, a.compare, a.truth,
                         progress=cli_progress(a), color=a.color, framing=a.framing,
                         peaks=a.peaks, labels=a.labels, max_mm=a.max_mm)
    fl = info["frames"]
    shown = ", ".join(map(str, fl[:12])) + (" ..." if len(fl) > 12 else "")
    print(f"{a.output}: {len(fl)} frame(s) of {a.result} ({shown})")
    return 0
