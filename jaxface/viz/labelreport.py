"""``jaxface label --report``: one self-contained HTML page about a labelling (every image
embedded, opens from disk with no server): what was labelled, left out, missing, uncertain,
mended and withdrawn, frame by frame and marker by marker, and the frames to look at."""

from __future__ import annotations

import os

import numpy as np

from .report import _plt, _png, _table, write_page


def _runs(mask):
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def label_report(out, take, report: dict, *, title: str | None = None,
                 template: str | None = None) -> dict:
    """Write the page to ``out`` for ``take`` (the labelled take) and ``report`` (from
    :func:`jaxface.capture.label.label_take`). Returns what it holds (``sections``,
    ``path``)."""
    plt = _plt()
    T, M = take.n_frames, take.n_markers
    fps = float(take.fps)
    tot = report["totals"]
    seen = np.asarray(report["source"]) >= 0
    t = np.arange(T) / fps
    sections = []
    kept = "kept" if report.get("uncertain_kept") else "left as gaps"
    rows = [("frames", f"{T:,} ({T / fps:.1f} s at {fps:g} Hz)"), ("markers", M),
            ("points in the capture", f"{tot['points']:,}"),
            ("labelled", f"{tot['labelled']:,} ({tot['labelled'] / max(tot['points'], 1):.1%}"
                         " of the points)"),
            ("left out as no marker (ghosts, reflections)", f"{tot['ghosts']:,}"),
            (f"uncertain ({kept})", f"{tot['uncertain']:,}"),
            ("marker samples missing (gaps)",
             f"{tot['missing']:,} ({tot['missing'] / max(T * M, 1):.1%})"),
            ("mended by tracklets or the take's own model", f"{tot['relabelled']:,}"),
            ("withdrawn by the take's own model", f"{tot.get('withdrawn', 0):,}"),
            ("frames registered afresh", f"{tot['registered']:,}")]
    if template:
        rows.insert(0, ("template", template))
    sections.append(("Summary", _table(rows) + "<p class=muted>A point that is no marker is "
                     "left out; a marker without its point is a gap, for the gap fill "
                     "(<code>--fill auto</code>). A wrong label is worse than a gap.</p>"))

    fig, ax = plt.subplots(figsize=(11, 3.2))
    ax.plot(t, report["labelled"], lw=1, color="#2a7", label="labelled")
    ax.plot(t, report["ghosts"], lw=1, color="#888", label="left out (no marker)")
    ax.plot(t, report["missing"], lw=1, color="#c33", label="markers missing")
    ax.plot(t, report["uncertain"], lw=1, color="#e90", label="uncertain")
    changed = np.asarray(report["relabelled"]) + np.asarray(report.get("withdrawn", 0))
    ax.plot(t, changed, lw=1, color="#36c", label="mended or withdrawn")
    reg = np.flatnonzero(report["registered"])
    if len(reg):
        ax.plot(t[reg], np.zeros(len(reg)), "kv", ms=5, label="registered afresh")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("count per frame")
    ax.set_xlim(0, max(t[-1], 1 / fps))
    ax.legend(fontsize=7, ncol=6, loc="upper center", bbox_to_anchor=(0.5, -0.22))
    sections.append(("Frame by frame", f'<img alt="counts per frame" src="{_png(fig)}">'))

    fig, ax = plt.subplots(figsize=(11, max(2.5, 0.16 * M + 1)))
    ax.imshow(~seen.T, aspect="auto", interpolation="nearest", cmap="Reds", vmin=0, vmax=1,
              extent=(-0.5, T - 0.5, M - 0.5, -0.5))
    ax.set_yticks(range(M))
    ax.set_yticklabels(take.names, fontsize=6)
    ax.set_xlabel("frame")
    ax.set_title(f"markers without a label (red): {(~seen).mean():.1%} of all samples")
    per = []
    for m, name in enumerate(take.names):
        a, b = _runs(~seen[:, m])
        longest = int((b - a).max()) if len(a) else 0
        per.append((name, f"{seen[:, m].mean():.1%}", len(a), f"{longest / fps:.2f}"))
    per.sort(key=lambda r: (float(r[1][:-1]), -float(r[3])))
    sections.append(("Markers", f'<img alt="labels per marker" src="{_png(fig)}">' +
                     _table(per, ("marker", "frames labelled", "gaps", "longest gap (s)"))))

    miss = np.asarray(report["missing"])
    worst = np.argsort(-miss, kind="stable")[:8]
    look = [(int(f), f"{f / fps:.2f}", int(miss[f]), int(report["ghosts"][f]),
             "yes" if report["registered"][f] else "") for f in worst if miss[f] > 0]
    sections.append(("Frames to look at", (_table(look, ("frame", "time (s)", "markers "
                     "missing", "left out", "registered afresh")) if look else
                     "<p>Every marker is labelled in every frame.</p>")))

    write_page(out, title or os.path.basename(os.fspath(out)), "labelling",
               "jaxface labelling report", sections)
    return {"sections": [h for h, _ in sections], "path": os.fspath(out)}
