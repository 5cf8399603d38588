"""Take clean-up before reconstruction, in a fixed order: spikes -> gap fill -> low-pass ->
head stabilisation (shared by ``jaxface reconstruct`` and ``jaxface batch``)."""

from __future__ import annotations

import numpy as np

from .errors import JaxfaceError
from .gaps import despike, fill_gaps, lowpass
from .stabilize import auto_stabilizers
from .stabilize import stabilize as stabilize_take


def preprocess(take, *, rig=None, spike_speed=None, fill=None, max_gap=None, filter_hz=None,
               stabilize=None, keep_head_motion=False, neutral_frame=0):
    """Apply the asked steps; returns (take, stabilisation or None, notes).

    ``stabilize``: ``"auto"`` (the most rigid subset of the rig's markers), ``"rig"`` (the
    rig's ``stabilize`` list) or comma-separated marker names."""
    notes = []
    if spike_speed:
        take, r = despike(take, spike_speed)
        notes.append(f"spikes: {r['spikes']} samples above {spike_speed:g} {take.units}/s "
                     "treated as gaps")
    if fill:
        take, r = fill_gaps(take, fill, max_gap)
        notes.append(f"fill ({fill}): {r['filled_samples']} samples filled, "
                     f"{r['left_missing']} left missing")
    if filter_hz:
        take, r = lowpass(take, filter_hz)
        notes.append(f"low-pass {filter_hz:g} Hz (zero-phase Butterworth order {r['order']})")
    head = None
    if stabilize:
        if stabilize == "auto":
            names = [n for n in (rig.marker_names if rig is not None else take.names)
                     if n in take.names]
            markers = auto_stabilizers(take, candidates=names)
            notes.append(f"stabilize auto: picked {', '.join(markers)}")
        elif stabilize == "rig":
            if rig is None or not rig.stabilize:
                raise JaxfaceError("--stabilize rig: the rig has no 'stabilize' marker list")
            markers = list(rig.stabilize)
        else:
            markers = [m.strip() for m in stabilize.split(",") if m.strip()]
        st = stabilize_take(take, markers, neutral_frame)
        notes.append(f"stabilized on {len(markers)} markers: rigid-fit RMS "
                     f"{np.nanmean(st.rms):.3f} {take.units}, one marker left out in "
                     f"{int((st.rejected >= 0).sum())} frames")
        take = st.take
        head = st.keeping(bool(keep_head_motion))
    return take, head, notes
