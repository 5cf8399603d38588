"""``jaxface batch``: reconstruct or solve every take of a manifest (resumable)."""

from __future__ import annotations

from ..utils.progress import cli_progress
from ._args import POS_INT, _sub, add_progress


def add_parser(sub) -> None:
    p = _sub(sub, "batch", "reconstruct or solve every take of a manifest (resumable)",
             "jaxface batch day.toml -o out/ --workers 4")
    p.add_argument("manifest", help="TOML or JSON manifest: mesh, rig, method, takes (globs), "
                        "[solve]")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--workers", type=POS_INT, default=None, help="local processes (default: cores)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask distributed scheduler instead")
    p.add_argument("--no-report", action="store_true",
                   help="no HTML report per take and no index.html")
    add_progress(p)
    p.set_defaults(func="batch")


def run(a) -> int:
    from ..batch.runner import format_summary, run_batch

    s = run_batch(a.manifest, a.output, workers=a.workers, scheduler=a.scheduler,
                  progress=cli_progress(a), report=False if a.no_report else None)
    print(format_summary(s))
    print(f"summary: {s['outdir']}/batch_summary.json")
    if "index" in s:
        print(f"reports: {s['index']}")
    return 1 if s["failed"] else 0
