#!/usr/bin/env python
"""Plot marker trajectories and gaps of a take with matplotlib (one PNG).

    python scripts/plot_trajectories.py TAKE.(trc|c3d|csv|h5) -o traj.png [--markers A,B,C]

Top: x, y, z of the chosen markers over time (gaps show as breaks). Bottom: a gap map, one row
per marker, dark where the sample is missing, with the missing fraction per marker.
"""

import argparse
import sys

import numpy as np

import jaxface


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("take")
    ap.add_argument("-o", "--output", default="traj.png")
    ap.add_argument("--markers", default=None, help="comma-separated (default: first 4)")
    ap.add_argument("--units", default=None)
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    take = jaxface.load_take(a.take, **({"units": a.units} if a.units else {}))
    names = a.markers.split(",") if a.markers else list(take.names[:4])
    sel = take.select(names)
    t = np.arange(take.n_frames) / take.fps
    fig, axes = plt.subplots(4, 1, figsize=(11, 9), sharex=True,
                             gridspec_kw={"height_ratios": [1, 1, 1, 1.4]})
    for k, ax in enumerate(axes[:3]):
        for j, n in enumerate(names):
            ax.plot(t, sel.markers[:, j, k], lw=0.8, label=n)
        ax.set_ylabel(f"{'xyz'[k]} ({take.units})")
    axes[0].legend(loc="upper right", fontsize=7, ncol=len(names))
    miss = take.missing.T
    axes[3].imshow(miss, aspect="auto", cmap="Greys", interpolation="nearest",
                   extent=[0, t[-1] if len(t) > 1 else 1, take.n_markers, 0])
    axes[3].set_yticks(np.arange(take.n_markers) + 0.5)
    axes[3].set_yticklabels([f"{n} {100 * m.mean():.0f}%" for n, m in zip(take.names, miss,
                                                                            strict=True)],
                            fontsize=5)
    axes[3].set_xlabel("time (s)")
    axes[3].set_title(f"gaps: {int(take.missing.sum())} missing samples", fontsize=9)
    fig.suptitle(f"{a.take}: {take.n_frames} frames, {take.n_markers} markers, {take.fps:g} Hz")
    fig.tight_layout()
    fig.savefig(a.output, dpi=110)
    print(f"{a.output}: {len(names)} trajectories, gap map of {take.n_markers} markers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
