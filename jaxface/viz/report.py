"""``jaxface report``: one self-contained HTML page per take for the people checking a capture
day (every image embedded, opens from disk with no server).

The page holds the run's settings and timings, a marker x frame gap chart, the stabilisation
residual over time, the rig-fit residual per marker, trajectories of chosen markers, the motion
over the take with its peaks, a strip of the peaks with displacement maps and, with a truth,
error tables and error maps. Plots are matplotlib (Agg), pictures PyVista off-screen."""

from __future__ import annotations

import base64
import html
import io
import json
import os
import tempfile

import numpy as np

from ..errors import JaxfaceError

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;
max-width:1200px;color:#222;padding:0 1em}
h1{font-size:1.5em;margin-bottom:.2em}h2{font-size:1.15em;margin-top:1.8em;
border-bottom:1px solid #ddd;padding-bottom:.2em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;
text-align:left;font-size:.9em}th{background:#f3f3f3}
img{max-width:100%;height:auto;border:1px solid #eee}.muted{color:#777}
.warn{color:#a40}code{background:#f5f5f5;padding:0 .2em}
"""


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _img_file(path) -> str:
    with open(path, "rb") as fh:
        return "data:image/png;base64," + base64.b64encode(fh.read()).decode()


def _table(rows, head=None) -> str:
    h = "" if head is None else "<tr>" + "".join(f"<th>{html.escape(str(c))}</th>"
                                                  for c in head) + "</tr>"
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                   for r in rows)
    return f"<table>{h}{body}</table>"


def write_page(out, name: str, kind: str, subtitle: str, sections) -> None:
    """Write a self-contained page to ``out`` (atomically): ``name`` its heading (the title:
    ``name: jaxface kind``), ``sections`` (heading, HTML) pairs."""
    from ..io import atomic_output

    page = (f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8>"
            f"<title>{html.escape(name)}: jaxface {kind}</title><style>{CSS}</style></head>"
            f"<body><h1>{html.escape(name)}</h1><p class=muted>{html.escape(subtitle)}</p>" +
            "".join(f"<h2>{html.escape(h)}</h2>{b}" for h, b in sections) + "</body></html>")
    with atomic_output(out) as t, open(t, "w", encoding="utf-8") as fh:
        fh.write(page)


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def rig_fit_residual(view) -> dict[str, float] | None:
    """Per marker, mm: the neutral-frame markers aligned to the control points by the best
    similarity (Umeyama), and each one's distance to its control point (how well the rig's
    layout matches the actor's markers)."""
    f = view.r.file
    if view.cp is None or "take/markers" not in f or view.names is None:
        return None
    from ..face.checks import similarity_residuals

    A0 = f["take/markers"][view.neutral_frame].astype(np.float64)
    if len(A0) != len(view.cp):
        return None
    d, ok, _ = similarity_residuals(A0, view.cp)  # the rig fit of rig fit and check
    if ok.sum() < 3:
        return None
    d = d * view.mm
    return {n: float(x) for n, x, k in zip(view.names, d, ok, strict=True) if k}


def _checks(f, v) -> list[str] | None:
    """The quick checks of ``jaxface check`` on the take as it was read (the raw markers where
    the file keeps them), one line each; None without a take."""
    key = "take/raw_markers" if "take/raw_markers" in f else "take/markers"
    if key not in f or not v.names or f[key].shape[1] != len(v.names):
        return None
    import warnings

    from ..capture.checks import check_take
    from ..capture.take import Take

    take = Take(f[key][()], tuple(v.names), v.fps, v.units)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [x.line() for x in check_take(take, v.neutral_frame, cheap=True)]


def build_report(result, out, *, truth=None, markers=None, peaks=5, size=(420, 480),
                 title=None) -> dict:
    """Write the HTML report of ``result`` to ``out``; returns what it holds.

    ``markers``: names of the markers whose trajectories are plotted (default: the four that
    move most). ``truth``: a dense truth file; adds the error tables and error maps."""
    from ..io.h5 import open_result
    from .render import render_result
    from .takeview import ResultView

    if not isinstance(peaks, int | np.integer) or peaks < 1:
        raise JaxfaceError(f"peaks: expected an int >= 1, got {peaks!r}")
    if not os.fspath(out).lower().endswith((".html", ".htm")):
        raise JaxfaceError(f"output: expected an .html file, got {os.fspath(out)!r}")
    folder = os.path.dirname(os.path.abspath(os.fspath(out)))
    if not os.path.isdir(folder):
        raise JaxfaceError(f"output: folder does not exist: {folder}")
    from .scene import ensure_offscreen

    ensure_offscreen()  # before any work: the page needs its pictures
    plt = _plt()
    sections, held = [], {}
    with open_result(result) as r:
        v = ResultView(r)
        f = r.file
        T, M = v.T, len(v.names or [])
        a = r.attrs
        params = a.get("params", {})
        rows = [("file", os.path.abspath(os.fspath(result))), ("method", v.method),
                ("kernel", a.get("kernel", "")), ("frames", f"{T} ({T / v.fps:.2f} s at "
                                                            f"{v.fps:g} fps)"),
                ("vertices", v.V), ("markers", M), ("units", v.units),
                ("neutral frame", v.neutral_frame),
                ("jaxface", f.attrs.get("jaxface_version", "?"))]
        rows += [(f"param {k}", json.dumps(x)) for k, x in sorted(params.items())]
        for k, label in (("build_seconds", "build (s)"), ("apply_seconds",
                                                          "reconstruct + write (s)")):
            if k in a:
                rows.append((label, f"{float(a[k]):.3f}"))
        notes = json.loads(a["notes"]) if "notes" in a else []
        if "take" in f and "stabilizers" in f["take"].attrs:
            rows.append(("stabilised on", ", ".join(json.loads(f["take"].attrs["stabilizers"]))))
        rows.append(("head motion kept", bool(a.get("head_motion_kept", False))))
        sections.append(("Run", _table(rows, ("setting", "value")) + "".join(
            f"<p class=muted>{html.escape(n)}</p>" for n in notes)))
        held["settings"] = dict(rows)
        checks = _checks(f, v)
        if checks is not None:
            sections.append(("Checks", "<p>No findings (the checks of <code>jaxface check"
                             "</code> on the take as read).</p>" if not checks else
                             "<ul>" + "".join(f"<li>{html.escape(c)}</li>" for c in checks) +
                             "</ul>"))
            held["checks"] = checks

        # gaps
        if v.present is not None and M:
            miss = ~v.present
            fig, ax = plt.subplots(figsize=(11, max(2.5, 0.16 * M + 1)))
            ax.imshow(miss.T, aspect="auto", interpolation="nearest", cmap="Reds",
                      vmin=0, vmax=1, extent=(-0.5, T - 0.5, M - 0.5, -0.5))
            ax.set_yticks(range(M))
            ax.set_yticklabels(v.names, fontsize=6)
            ax.set_xlabel("frame")
            ax.set_title(f"missing samples (red): {miss.mean():.1%} of all, "
                         f"{miss.any(axis=1).mean():.1%} of frames have a gap")
            per = miss.mean(axis=0)
            worst = [(n, f"{p:.1%}") for n, p in sorted(zip(v.names, per, strict=True),
                                                       key=lambda x: -x[1])[:8] if p > 0]
            if miss.any():
                sections.append(("Gaps", f'<img alt="gap chart" src="{_png(fig)}">' +
                                 _table(worst, ("marker", "missing"))))
            else:
                plt.close(fig)
                sections.append(("Gaps", f"<p>No gaps: all {M} markers in all {T} frames."
                                 "</p>"))
            held["missing_fraction"] = float(miss.mean())

        # stabilisation
        if "take/head_residual" in f:
            res = f["take/head_residual"][()].astype(np.float64) * v.mm
            fig, ax = plt.subplots(figsize=(11, 2.6))
            ax.plot(np.arange(T) / v.fps, res, lw=1)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("rigid-fit RMS (mm)")
            ax.set_title("stabilisation residual")
            ax.grid(alpha=0.3)
            txt = (f"mean {np.nanmean(res):.3f} mm, max {np.nanmax(res):.3f} mm at frame "
                   f"{int(np.nanargmax(res))}" if np.isfinite(res).any() else "no fit")
            sections.append(("Stabilisation", f'<img alt="stabilisation residual" '
                             f'src="{_png(fig)}"><p>{txt}</p>'))
        else:
            sections.append(("Stabilisation", "<p class=muted>The take was not stabilised "
                             "(no head motion removed).</p>"))

        # rig fit
        fit = rig_fit_residual(v)
        if fit:
            fig, ax = plt.subplots(figsize=(11, 3))
            names = list(fit)
            ax.bar(range(len(names)), [fit[n] for n in names], color="#4a7bd0")
            ax.set_xticks(range(len(names)))
            ax.set_xticklabels(names, rotation=90, fontsize=6)
            ax.set_ylabel("mm")
            ax.set_title(f"rig fit at frame {v.neutral_frame}: its markers fitted by a "
                         "similarity onto their control points")
            sections.append(("Rig fit", f'<img alt="rig fit residual" src="{_png(fig)}">'
                             f"<p>rig fit at frame {v.neutral_frame} (the neutral frame; the "
                             "markers fitted by a similarity onto their control points, as in "
                             "<code>jaxface rig fit</code> and <code>jaxface check</code>): "
                             f"mean {np.mean(list(fit.values())):.2f} mm, max "
                             f"{max(fit.values()):.2f} mm ({max(fit, key=fit.get)})</p>"))
            held["rig_fit_mm"] = fit

        # trajectories and motion
        sig = v.motion_signal()
        pk = v.peaks(peaks)
        held["peaks"] = pk
        fig, ax = plt.subplots(figsize=(11, 2.6))
        ax.plot(np.arange(T) / v.fps, sig, lw=1)
        ax.plot(np.array(pk) / v.fps, sig[pk], "o", color="#c33")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("mean marker motion (mm)")
        ax.set_title("motion from the neutral frame (red: the peaks pictured below)")
        ax.grid(alpha=0.3)
        motion_html = f'<img alt="motion" src="{_png(fig)}">'
        if "take/markers" in f and v.names:
            A = f["take/markers"][()].astype(np.float64)
            D = (A - A[v.neutral_frame]) * v.mm
            if markers:
                unknown = [n for n in markers if n not in v.names]
                if unknown:
                    raise JaxfaceError(f"markers: no marker named {unknown} in the take")
                chosen = list(markers)
            else:
                rng = np.nanmax(np.linalg.norm(D, axis=-1), axis=0)
                chosen = [v.names[i] for i in np.argsort(-np.nan_to_num(rng))[:4]]
            fig, axes = plt.subplots(len(chosen), 1, figsize=(11, 1.9 * len(chosen)),
                                     sharex=True, squeeze=False)
            for ax, n in zip(axes[:, 0], chosen, strict=True):
                j = v.names.index(n)
                for k, c in enumerate("xyz"):
                    ax.plot(np.arange(T) / v.fps, D[:, j, k], lw=1, label=c)
                ax.set_ylabel(f"{n}\n(mm)", fontsize=8)
                ax.grid(alpha=0.3)
            axes[0, 0].legend(loc="upper right", ncol=3, fontsize=8)
            axes[-1, 0].set_xlabel("time (s)")
            axes[0, 0].set_title("marker trajectories from the neutral frame (as reconstructed)")
            motion_html += f'<img alt="trajectories" src="{_png(fig)}">'
            held["trajectories"] = chosen
        sections.append(("Motion", motion_html))
        has_cp = v.cp is not None

        # a blendshape solve: its largest curves, and how well each frame's weights fit
        if "solve/weights" in f:
            from ..io.h5 import solve_weights

            w, names = solve_weights(f, r.path)
            top = [int(k) for k in np.argsort(-w.max(axis=0))[:8] if w[:, k].max() > 0]
            t = np.arange(T) / v.fps
            rows = 2 if "solve/marker_rms" in f else 1
            fig, axes = plt.subplots(rows, 1, figsize=(11, 2.8 * rows), sharex=True,
                                     squeeze=False)
            for k in top:
                axes[0, 0].plot(t, w[:, k], lw=1, label=names[k])
            axes[0, 0].set_ylabel("weight")
            axes[0, 0].set_title(f"the {len(top)} largest of {len(names)} weight curves")
            axes[0, 0].legend(loc="upper right", ncol=4, fontsize=7)
            axes[0, 0].grid(alpha=0.3)
            txt = ""
            if rows == 2:
                rms = f["solve/marker_rms"][()].astype(np.float64)
                ax = axes[1, 0]
                ax.plot(t, rms, lw=1, color="#c33", label="markers missed by the weights (RMS)")
                ax.set_ylabel("mm")
                ax.grid(alpha=0.3)
                if "solve/confidence" in f:
                    ax2 = ax.twinx()
                    ax2.plot(t, f["solve/confidence"][()], lw=1, color="#4a7bd0",
                             label="gate: the model's share of the dense frame")
                    ax2.set_ylim(0, 1.05)
                    ax2.legend(loc="upper right", fontsize=7)
                ax.legend(loc="upper left", fontsize=7)
                txt = (f"<p>The weights miss the markers by {np.mean(rms):.2f} mm RMS on "
                       f"average (largest {np.max(rms):.2f} mm at frame {int(np.argmax(rms))})"
                       ".</p>")
            axes[-1, 0].set_xlabel("time (s)")
            sections.append(("Blendshape weights", f'<img alt="weight curves" '
                             f'src="{_png(fig)}">' + txt))
            held["solve_shapes"] = [names[k] for k in top]

    with tempfile.TemporaryDirectory() as tmp:
        strip = os.path.join(tmp, "strip.png")
        frames = ",".join(map(str, pk))
        render_result(result, strip, frames, markers=has_cp, size=size, progress=False,
                      labels=False)
        sections.append(("Peaks", f"<p>Frames {frames}: displacement from the neutral frame "
                         "(mm, one range for the take); blue: measured markers, orange: the "
                         "surface points they drive, red: the distance between them.</p>"
                         f'<img alt="peaks" src="{_img_file(strip)}">'))
        if truth is not None:
            from ..evaluate.truth import evaluate

            ev = evaluate(result, truth)
            rows = [(k, ev["mask_sizes"][k], *(f"{s[q]:.3f}" for q in ("mean", "rms", "p95",
                                                                        "max")))
                    for k, s in ev["summary_mm"].items() if s["mean"] is not None]
            worst = ev["worst_frame"]
            err = os.path.join(tmp, "err.png")
            efr = ",".join(map(str, sorted({worst, *pk})))
            render_result(result, err, efr, truth=truth, size=size, progress=False)
            sections.append(("Error against the truth", _table(
                rows, ("vertices", "count", "mean", "RMS", "p95", "max (mm)")) +
                f"<p>Worst frame {worst} (covered mean "
                f"{ev['worst_frame_covered_mean_mm']:.3f} mm). Error maps at frames {efr}:</p>"
                f'<img alt="error maps" src="{_img_file(err)}">'))
            held["error_mm"] = ev["summary_mm"]
        write_page(out, title or os.path.basename(os.fspath(result)), "report",
                   "jaxface capture report", sections)
    held["sections"] = [h for h, _ in sections]
    held["path"] = os.fspath(out)
    return held


def write_index(outdir, takes: list[dict], out="index.html") -> str:
    """An index page for a batch's output folder: one row per take, linking its report."""
    from ..io import atomic_output

    rows = []
    for t in takes:
        rep = t.get("report")
        link = (f'<a href="{html.escape(os.path.basename(rep))}">report</a>' if rep else
                html.escape(t.get("report_error", "")))
        note = html.escape(t.get("error", "")) if t["status"] == "failed" else ""
        status, seconds = t["status"], t.get("seconds", 0.0)
        if status == "skipped":  # done by an earlier run: what that run made
            status, seconds = "done (earlier run)", t.get("earlier_seconds", seconds)
        rows.append(f"<tr><td>{html.escape(t['take'])}</td><td>{html.escape(status)}</td>"
                    f"<td>{t.get('frames', 0)}</td><td>{seconds:.2f}</td>"
                    f"<td>{link}</td><td class=warn>{note}</td></tr>")
    n = f"{len(takes)} take" + ("" if len(takes) == 1 else "s")
    page = (f"<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>jaxface batch"
            f"</title><style>{CSS}</style></head><body><h1>Batch: {n}</h1>"
            "<table><tr><th>take</th><th>status</th><th>frames</th><th>seconds</th>"
            "<th>report</th><th>error</th></tr>" + "".join(rows) + "</table></body></html>")
    path = os.path.join(outdir, out)
    with atomic_output(path) as t, open(t, "w", encoding="utf-8") as fh:
        fh.write(page)
    return path


def screenshot(page, png, window=(1100, 2600)) -> bool:
    """A PNG of the top of an HTML page (a report), drawn by Debian's headless Chromium;
    False where no ``chromium`` is installed (nothing is downloaded)."""
    import shutil
    import subprocess
    import tempfile

    chromium = shutil.which("chromium")
    if not chromium:
        return False
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu",
                        "--disable-background-networking", "--disable-component-update",
                        "--disable-sync", "--no-first-run", "--hide-scrollbars",
                        f"--user-data-dir={profile}", f"--window-size={window[0]},{window[1]}",
                        f"--screenshot={os.path.abspath(os.fspath(png))}",
                        "file://" + os.path.abspath(os.fspath(page))],
                       capture_output=True, timeout=120, check=True)
    return True
