"""Take clean-up before reconstruction (shared by ``jaxface reconstruct`` and ``jaxface batch``).

The steps run in one fixed order, which works for every combination of options:

1. ``frames``: keep frames [start, stop) of the file;
2. trimming: leading and trailing frames where every marker is missing are dropped (noted);
3. ``spike_speed``: samples reached and left too fast become gaps;
4. ``stabilize``: the rigid head motion is removed (per-frame fits on the stabilisers present;
   gaps anywhere, the neutral frame included, are fine);
5. ``fill``: gaps are filled *in the stabilised frame* (head motion removed, so interpolation
   only carries the expression);
6. ``filter_hz``: zero-phase low-pass;
7. ``neutral_frame="auto"``: the most complete frame closest to the take's rest shape.

Frame numbers (``neutral_frame``, the output) count the frames that remain after 1 and 2.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import JaxfaceError
from .gaps import despike, fill_gaps, lowpass
from .stabilize import auto_stabilizers
from .stabilize import stabilize as stabilize_take
from .take import Take


class Preprocessed(NamedTuple):
    take: object  # the cleaned take
    head: object  # the Stabilization, or None
    notes: list  # what was done, one line each
    neutral_frame: int  # the neutral frame (resolved when "auto")
    raw: object = None  # the take as read, on the output's frames (after --frames and the trim)


def trim_empty(take):
    """Drop the leading and trailing frames where every marker is missing; returns
    (take, frames dropped at the start (= the first kept input frame), at the end)."""
    seen = ~take.missing.all(axis=1)
    if not seen.any():
        raise JaxfaceError("take: every marker is missing in every frame")
    first, last = int(np.argmax(seen)), int(len(seen) - np.argmax(seen[::-1]))
    if first == 0 and last == take.n_frames:
        return take, 0, 0
    return take.frames(first, last), first, take.n_frames - last


_FLAGS = {"spike_speed": "--spike-speed", "max_gap": "--max-gap", "filter_hz": "--filter-hz",
          "stabilize_smooth_hz": "--stabilize-smooth"}


def _positive(val, key: str) -> float:
    """``val`` as a finite number > 0, or a :class:`JaxfaceError` naming ``key`` (and its
    command-line flag)."""
    ok = isinstance(val, int | float | np.integer | np.floating) and not isinstance(val, bool)
    if not ok or not (np.isfinite(val) and val > 0):
        raise JaxfaceError(f"{key} ({_FLAGS.get(key, key)}): expected a number > 0, got "
                           f"{val!r}")
    return float(val)


def parse_frame_range(spec, n_frames: int | None = None, what: str = "frames"):
    """``START:END`` (END exclusive, either may be empty) or a [start, stop] pair -> (a, b)."""
    try:
        if isinstance(spec, str):
            a, b = spec.split(":")
            a, b = int(a) if a.strip() else 0, int(b) if b.strip() else None
        else:
            a, b = spec
            a, b = int(a), (None if b is None else int(b))
    except (ValueError, TypeError):
        raise JaxfaceError(f"{what}: expected START:END (END exclusive), got {spec!r}") from None
    if a < 0 or (b is not None and b <= a):
        raise JaxfaceError(f"{what}: expected 0 <= START < END, got {spec!r}")
    if n_frames is not None and a >= n_frames:
        raise JaxfaceError(f"{what}: START {a} is past the take's {n_frames} frames")
    return a, b


def rest_frame(take, candidates=None) -> int:
    """The frame closest to the take's rest shape (each marker's median position) among the
    most complete frames: a neutral frame for takes that start mid-expression or with gaps."""
    A = take.markers.astype(np.float64)
    present = ~take.missing
    count = present.sum(1)
    rows = np.nonzero(count == count.max())[0] if candidates is None else np.asarray(candidates)
    med = np.nanmedian(A, axis=0)
    d = np.linalg.norm(A[rows] - med[None], axis=-1)
    score = np.nanmean(np.where(present[rows], d, np.nan), axis=1)
    return int(rows[int(np.nanargmin(score))])


def preprocess(take, *, rig=None, spike_speed=None, fill=None, max_gap=None, filter_hz=None,
               stabilize=None, keep_head_motion=False, neutral_frame=0, frames=None,
               trim=True, stabilize_smooth_hz=None, model_from=None,
               save_model=None) -> Preprocessed:
    """Apply the asked steps in the order of this module's docstring.

    ``stabilize``: ``"auto"`` (the most rigid subset of the rig's markers, jaw, chin, lip and
    cheek markers left out), ``"auto:all"`` (any marker), ``"rig"`` (the rig's ``stabilize``
    list) or comma-separated marker names. ``neutral_frame``: a frame number or ``"auto"``.
    ``fill``: ``linear``, ``cubic``, ``rigid``, ``model`` or ``auto`` (see
    :func:`jaxface.capture.gaps.fill_gaps`; None or ``"none"``: the reconstruction fills gaps
    per frame; the command line's default is ``auto``); ``model_from``: a
    :class:`~jaxface.capture.model.MarkerModel`, or takes of the same actor and marker set to
    learn it from (stabilised on the same markers), instead of this take; ``save_model``: write
    the model used to this ``.npz``."""
    for key, val in (("spike_speed", spike_speed), ("max_gap", max_gap),
                     ("filter_hz", filter_hz), ("stabilize_smooth_hz", stabilize_smooth_hz)):
        if val is not None:
            _positive(val, key)
    from .gaps import FILLS

    fill = None if fill == "none" else fill
    if fill not in (None, *FILLS):
        raise JaxfaceError(f"fill: expected 'linear', 'cubic', 'rigid', 'model', 'auto' or "
                           f"'none', got {fill!r}")
    if (model_from or save_model) and fill not in ("model", "auto"):
        raise JaxfaceError("model_from/save_model: the marker model fills gaps; give fill "
                           "'model' or 'auto' too (--fill auto)")
    notes = []
    learned = None  # the marker model a stabilisation learned from the take
    if frames is not None:
        a, b = parse_frame_range(frames, take.n_frames)
        take = take.frames(a, b)
        notes.append(f"frames {a}:{b if b is not None else take.n_frames + a} of the file kept")
    if trim:
        take, lead, tail = trim_empty(take)
        if lead or tail:
            notes.append(f"trimmed {lead} leading and {tail} trailing frame(s) where every "
                         f"marker is missing: output frame 0 is input frame {lead}")
    raw = take
    if stabilize_smooth_hz and not stabilize:
        raise JaxfaceError("stabilize_smooth_hz: smooths a stabilisation; give stabilize too "
                           "(--stabilize-smooth needs --stabilize)")
    auto_nf = neutral_frame == "auto"
    if not auto_nf:
        if not isinstance(neutral_frame, int | np.integer) or neutral_frame < 0:
            raise JaxfaceError(f"neutral_frame: expected a frame number >= 0 or 'auto', got "
                               f"{neutral_frame!r}")
        if neutral_frame >= take.n_frames:
            raise JaxfaceError(f"neutral_frame: frame {neutral_frame} requested but the take "
                               f"has only {take.n_frames} frames")
    if spike_speed:
        take, r = despike(take, spike_speed)
        notes.append(f"spikes: {r['spikes']} samples above {spike_speed:g} {take.units}/s "
                     "treated as gaps")
    head = None
    nf = rest_frame(take) if auto_nf else int(neutral_frame)
    if stabilize:
        from ..utils.timing import phase

        with phase("stabilize"):
            if stabilize in ("auto", "auto:all"):
                names = [n for n in (rig.marker_names if rig is not None else take.names)
                         if n in take.names]
                markers = auto_stabilizers(take, candidates=names,
                                           include_moving=stabilize == "auto:all")
                notes.append(f"stabilize {stabilize}: picked {', '.join(markers)}")
            elif stabilize == "rig":
                if rig is None or not rig.stabilize:
                    raise JaxfaceError("--stabilize rig: the rig has no 'stabilize' marker list")
                markers = list(rig.stabilize)
            else:
                markers = [m.strip() for m in stabilize.split(",") if m.strip()]
            st = stabilize_take(take, markers, nf, smooth_hz=stabilize_smooth_hz)
            model = None
            if fill in ("model", "auto"):
                model = _model_for(model_from, take.names, st.markers)
                if st.take.select(list(st.markers)).missing.any():
                    st, learned = _restabilize(take, st, model, nf, stabilize_smooth_hz)
                    notes.append("stabilize: the stabilisers' gaps filled by the marker model "
                                 "and the head pose fitted again on complete sets")
            if auto_nf:  # the rest shape judged with the head motion removed (the stabilised
                nf = rest_frame(st.take)  # take stays in the first pick's head pose: consistent)
            down = int((st.rejected >= 0).sum())
            interp = int(st.interpolated.sum()) if st.interpolated is not None else 0
            notes.append(f"stabilized on {len(markers)} markers: rigid-fit RMS "
                         f"{np.nanmean(st.rms):.3f} {take.units}; a marker down-weighted in {down} "
                         f"frames; {interp} frame(s) with an interpolated head pose"
                         + (f"; head motion low-passed at {stabilize_smooth_hz:g} Hz"
                            if stabilize_smooth_hz else ""))
            take = st.take
            head = st.keeping(bool(keep_head_motion))
    if fill:
        if head is None and model_from:
            model = _model_for(model_from, take.names, None)
        elif head is None or not model_from:
            model = learned  # the one the stabilisation learned from this take, or a new one
        take, r = fill_gaps(take, fill, max_gap, model=model)
        if save_model and r.get("model") is not None:
            r["model"].save(save_model)
            notes.append(f"marker model ({r['model'].rank} components) saved to {save_model}")
        err = r["expected_error"][r["filled"]]
        notes.append(f"fill ({fill}): {r['filled_samples']} samples filled, "
                     f"{r['left_missing']} left missing"
                     + (" (in the stabilised frame)" if head is not None else "")
                     + (f"; expected error {np.nanmean(err):.2g} {take.units} mean"
                        if err.size and np.isfinite(err).any() else ""))
        take = take.with_meta(filled=r["filled"], fill_error=r["expected_error"],
                              filled_names=take.names)
    if filter_hz:
        take, r = lowpass(take, filter_hz)
        notes.append(f"low-pass {filter_hz:g} Hz (zero-phase Butterworth order {r['order']})")
    if auto_nf:
        notes.append(f"neutral frame auto: frame {nf} ({int((~take.missing[nf]).sum())} of "
                     f"{take.n_markers} markers present)")
    missing = int(take.missing[nf].sum())
    if missing:
        notes.append(f"neutral frame {nf}: {missing} marker(s) missing; their neutral "
                     "positions come from the nearest frames where they are present")
    return Preprocessed(take, head, notes, nf, raw)


def _model_for(model_from, names, stabilizers):
    """The marker model of ``model_from`` (a model, or takes stabilised on ``stabilizers``), or
    None (the take's own)."""
    if not model_from:
        return None
    from .model import model_from_sources

    srcs = model_from if isinstance(model_from, list | tuple) else [model_from]
    if stabilizers is not None:  # other takes in their own head frame, on the same markers
        srcs = [stabilize_take(s, stabilizers, 0).take if isinstance(s, Take) else s
                for s in srcs]
    return model_from_sources(srcs, names)


def _restabilize(raw, st, model, nf, smooth_hz, rounds: int = 2):
    """Stabilise again with the stabilisers' gaps filled: the model fills them in the head
    frame of the last fit, they go back into the capture's frame, and every frame's pose is
    fitted on the same complete set (a set that changes from frame to frame moves the pose by
    whatever its members do non-rigidly). The take itself keeps its gaps. Returns the
    stabilisation and the model (``model``, or the one learned from the first head frame: the
    later rounds move the head by a fraction of a millimetre, not the face's modes)."""
    from .model import model_fill, own_model

    idx = [raw.names.index(m) for m in st.markers]
    A = raw.markers.astype(np.float64)
    mdl = model if model is not None else own_model(st.take)
    if mdl is None:
        return st, None
    for _ in range(rounds):
        filled, _, _ = model_fill(st.take, mdl, only=st.markers)
        S = filled.markers[:, idx].astype(np.float64)
        back = np.einsum("tij,tnj->tni", st.rotation, S) + st.translation[:, None]
        B = A.copy()
        B[:, idx] = np.where(np.isnan(A[:, idx]), back, A[:, idx])
        new = stabilize_take(Take(B.astype(np.float32), raw.names, raw.fps, raw.units),
                             st.markers, nf, smooth_hz=smooth_hz)
        out = np.einsum("tmj,tji->tmi", A - new.translation[:, None], new.rotation)
        from dataclasses import replace

        st = replace(new, take=Take(out.astype(np.float32), raw.names, raw.fps, raw.units,
                                    dict(raw.meta)), interpolated=st.interpolated)
    return st, mdl
