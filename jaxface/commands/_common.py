"""What several commands share once their arguments are parsed: the reconstruction's options,
reading and preprocessing a take, the blendshape model and its mesh, weight curves, notes."""

from __future__ import annotations


def method_options(a) -> dict:
    opts = {}
    for key in ("reading", "iterations", "apply", "blend_width"):
        val = getattr(a, key, None)
        if val is not None:
            opts[key] = val
    return opts


def rec_kwargs(a):
    return dict(method=a.method, kernel=a.kernel, epsilon=a.epsilon, smoothing=a.smoothing,
                neutral_frame=a.neutral_frame, cross_map=not a.no_cross_map,
                far_field_mm=a.far_field, **method_options(a))


def read_take_args(path, a):
    """Read a take with the CLI's ``--units`` and ``--fps`` (which override what the file
    says, with a note when they differ)."""
    from ..io.takes import read_take

    take, note = read_take(path, units=getattr(a, "units", None), fps=getattr(a, "fps", None))
    if note:  # in the CLI's words
        print("  " + note.replace("units: the", "--units: the").replace("fps: the", "--fps: the"))
    return take


def pre_checks(take, rig, mesh, a) -> None:
    """The cheap checks of ``jaxface check`` before a take is computed: each finding a one-line
    warning; a rig that does not fit the mesh refused unless ``--allow-rig-misfit``."""
    from ..face.checks import quick_checks

    nf = getattr(a, "neutral_frame", 0)
    nf = nf if isinstance(nf, int) and not getattr(a, "frames", None) else None
    quick_checks(take, rig, mesh, nf, getattr(a, "allow_rig_misfit", False), "--rig",
                 " (jaxface rig fit), or pass --allow-rig-misfit")


def preprocess_args(take, rig, a):
    """:func:`jaxface.capture.preprocess.preprocess` with the preprocessing flags of ``reconstruct``
    and ``solve``; prints its notes. Returns (take, head, notes, neutral frame, raw take)."""
    from ..capture.preprocess import preprocess
    from ..io.models import read_model_sources

    sources = None
    if getattr(a, "model_from", None):
        sources = read_model_sources(a.model_from, units=getattr(a, "units", None))
    out = preprocess(
        take, rig=rig, spike_speed=a.spike_speed, fill=a.fill, max_gap=a.max_gap,
        filter_hz=a.filter_hz, stabilize=a.stabilize, keep_head_motion=a.keep_head_motion,
        neutral_frame=a.neutral_frame, frames=a.frames, stabilize_smooth_hz=a.stabilize_smooth,
        model_from=sources, save_model=getattr(a, "save_model", None))
    for n in out[2]:
        print(f"  {n}")
    return out


def load_model_and_mesh(a):
    """The blendshape model of ``--blendshapes`` on the mesh of ``--mesh`` (when given)."""
    from ..solve.blendshapes import model_on_mesh

    return model_on_mesh(a.blendshapes, a.mesh, full_mesh=getattr(a, "full_mesh", False),
                         what="--mesh")


def write_curves(path, w, names, fps, convention, head=None, head_units="rad", start_s=0.0):
    """Write curves as jaxface CSV (``convention`` "model" or "arkit") or as Live Link Face
    CSV ("livelink", with ``head``: (T, 3) yaw/pitch/roll in radians or None, the timecode
    from ``start_s``, the take's own start) and say so."""
    if convention == "livelink":
        from ..io.livelink import write_livelink

        info = write_livelink(path, w, names, fps, head=head, head_units=head_units,
                              start_seconds=start_s)
        line = (f"{path}: Live Link Face CSV, {info['frames']} frames x 52 shapes, head "
                + (f"angles in {'degrees' if head_units == 'deg' else 'radians'}"
                   if head is not None else "angles 0 (the take was not stabilised)"))
        missing_what = "Live Link shape(s)"
    else:
        from ..io.curves import write_curves

        info = write_curves(path, w, names, fps, convention)
        line = f"{path}: {info['frames']} frames x {info['columns']} curves ({convention} names)"
        missing_what = "ARKit shape(s)"
    if info["missing"]:
        line += (f"; {len(info['missing'])} {missing_what} the model lacks, written as 0: "
                 + ", ".join(info["missing"]))
    if info["unused"]:
        line += ("; model shape(s) without an ARKit name, left out: "
                 + ", ".join(info["unused"]))
    print(line)


def head_motion_note(take, neutral_frame: int) -> str | None:
    """A note when an unstabilised take's head moves: the far field holds still in the take's
    own frame, so a moving head would leave the scalp and neck behind."""
    import warnings

    import numpy as np

    from ..capture.stabilize import auto_stabilizers, stabilize

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            st = stabilize(take, auto_stabilizers(take, neutral_frame=neutral_frame),
                           neutral_frame=neutral_frame)
    except Exception:  # noqa: BLE001 - a hint only: a take the stabiliser cannot read is fine
        return None
    from ..units import scale_factor

    ang = np.degrees(np.arccos(np.clip((np.trace(st.rotation, axis1=1, axis2=2) - 1) / 2,
                                       -1, 1)))
    # how far the head motion carries the markers (raw = stabilised R^T + t)
    x = st.take.markers[neutral_frame].astype(np.float64)
    x = x[~np.isnan(x).any(1)]
    moved = np.einsum("mj,tij->tmi", x, st.rotation) + st.translation[:, None] - x[None]
    mm = float(np.nanmax(np.linalg.norm(moved, axis=-1))) * scale_factor(take.units, "mm")
    if np.nanmax(ang) < 1.0 and mm < 3.0:
        return None
    return (f"--far-field: the head moves the markers up to {mm:.0f} mm ({np.nanmax(ang):.1f} "
            "deg) in this take, and the far field holds still in the take's frame; "
            "--stabilize auto removes the head motion first (--keep-head-motion puts it back)")


def apply_kind(rec) -> str:
    """'native' or 'XLA': which apply kernel ran (jaxface.deform.native)."""
    return "native" if getattr(rec, "native", False) else "XLA"
