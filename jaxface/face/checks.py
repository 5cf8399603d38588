"""Checks of a take against its rig and mesh: the names, and whether the rig fits the mesh
(:mod:`jaxface.capture.checks` has the take's own)."""

from __future__ import annotations

import difflib
import re

import numpy as np

from ..capture.checks import Finding, check_take
from ..capture.rigid import umeyama
from ..capture.take import Take
from ..units import scale_factor

#: a rig fits its mesh when the neutral markers, fitted by a similarity onto the control
#: points, land within this of them: mean and worst marker, as a fraction of the markers' span
#: (measured: the AnimFace rigs fitted to the ICT face 1.7-1.8 % / 4.4-4.6 %, the demo's own
#: rig 0.1 % / 0.2 %; the demo's rig on the ICT face 28 % / 54 %)
FIT_MEAN = 0.06
FIT_WORST = 0.15


def _key(name: str) -> str:
    return re.sub(r"[\s_\-.:]+", "", name).lower()


def check_names(take_names, rig_names) -> list[Finding]:
    """The take's marker names against the rig's: missing, extra, the same but for case or
    separators, near misses (with a suggestion)."""
    take_names, rig_names = list(take_names), list(rig_names)
    missing = [n for n in rig_names if n not in take_names]
    extra = [n for n in take_names if n not in rig_names]
    out = []
    by_key = {_key(n): n for n in extra}
    same = [(n, by_key[_key(n)]) for n in missing if _key(n) in by_key]
    if same:
        out.append(Finding(
            "names", f"{len(same)} name(s) differ only in case or separators: " +
            ", ".join(f"rig {a!r} / take {b!r}" for a, b in same[:4]),
            "rename them in the rig or the take (names must match exactly)",
            markers=tuple(a for a, _ in same)))
    done = {a for a, _ in same} | {b for _, b in same}
    near = []
    for n in missing:
        if n in done:
            continue
        hit = difflib.get_close_matches(n, [e for e in extra if e not in done], n=1, cutoff=0.75)
        if hit:
            near.append((n, hit[0]))
            done |= {n, hit[0]}
    if near:
        out.append(Finding("names", f"{len(near)} rig name(s) are near misses of take names: " +
                           ", ".join(f"rig {a!r} ~ take {b!r}" for a, b in near[:4]),
                           "check the spelling; rename one side",
                           markers=tuple(a for a, _ in near)))
    lost = [n for n in missing if n not in done]
    if lost:
        out.append(Finding("names", f"the take lacks {len(lost)} of the rig's "
                           f"{len(rig_names)} markers", "give a take with them, or a rig "
                           "without them (rig.subset)", markers=tuple(lost)))
    spare = [n for n in extra if n not in done]
    if spare:
        out.append(Finding("names", f"the take has {len(spare)} marker(s) the rig does not name "
                           f"({len(take_names)} markers for a {len(rig_names)}-marker rig); "
                           "they are ignored", "add them to the rig if they should drive the "
                           "face", markers=tuple(spare), values={"kind": "extra"}))
    return out


def similarity_residuals(markers, control_points) -> tuple[np.ndarray, np.ndarray, float]:
    """Markers (M, 3) fitted by a similarity (Umeyama) onto their control points (M, 3), the
    rows where both are finite: (distance of each after the fit (M,), NaN where left out;
    the rows used; the scale)."""
    X = np.asarray(markers, np.float64)
    cp = np.asarray(control_points, np.float64)
    ok = np.isfinite(X).all(1) & np.isfinite(cp).all(1)
    d = np.full(len(X), np.nan)
    if ok.sum() < 3:
        return d, ok, 1.0
    s, R, t = umeyama(X[ok], cp[ok])
    d[ok] = np.linalg.norm((s * X[ok] @ R.T + t) - cp[ok], axis=1)
    return d, ok, float(s)


def rig_fit(take: Take, rig, mesh, neutral_frame: int = 0) -> dict:
    """The rig against its mesh: the neutral markers fitted by a similarity (Umeyama) onto
    the rig's control points on the mesh, and each marker's distance from its control point
    after the fit, in mm (``distances``), with ``mean_mm``, ``max_mm``, the worst markers and
    the same as fractions of the markers' span (``mean_rel``, ``max_rel``). The one
    definition of the rig fit that ``check``, ``rig fit`` and the report use."""
    names = [n for n in rig.marker_names if n in take.names]
    sel = take.select(names, what="rig")
    X = sel.markers[neutral_frame].astype(np.float64)
    cp = rig.subset(names).control_points(np.asarray(mesh.vertices, np.float64))
    d, ok, s = similarity_residuals(X, cp)
    if ok.sum() < 4:
        return {"markers": 0}
    d = d[ok]  # mesh units
    to_mm = scale_factor(rig.units, "mm") if rig.units else 1.0  # mesh units to mm
    d_mm = d * to_mm
    P = cp[ok]
    span = float(np.max(np.linalg.norm(P[:, None] - P[None], axis=2)))
    order = np.argsort(-d)
    nm = [n for n, k in zip(names, ok, strict=True) if k]
    return {"markers": int(ok.sum()), "scale": float(s), "mean_mm": float(d_mm.mean()),
            "max_mm": float(d_mm.max()), "mean_rel": float(d.mean() / span),
            "max_rel": float(d.max() / span),
            "worst": [(nm[i], float(d_mm[i])) for i in order[:3]],
            "distances": dict(zip(nm, d_mm.tolist(), strict=True))}


def check_rig_fit(take: Take, rig, mesh, neutral_frame: int = 0) -> list[Finding]:
    fit = rig_fit(take, rig, mesh, neutral_frame)
    if not fit.get("markers"):
        return []
    if fit["mean_rel"] <= FIT_MEAN and fit["max_rel"] <= FIT_WORST:
        return []
    worst = ", ".join(f"{n} {d:.1f} mm" for n, d in fit["worst"])
    return [Finding("rig-fit", f"the rig does not fit the mesh: its neutral markers land "
                    f"{fit['mean_mm']:.1f} mm (mean) and up to {fit['max_mm']:.1f} mm from the "
                    f"control points after a similarity fit ({100 * fit['mean_rel']:.0f} % / "
                    f"{100 * fit['max_rel']:.0f} % of the markers' span; worst: {worst})",
                    "fit a rig for this mesh (jaxface rig fit), or pass --allow-rig-misfit",
                    markers=tuple(n for n, _ in fit["worst"]), values=fit)]


def quick_checks(take: Take, rig, mesh, neutral_frame: int | None, allow_misfit: bool,
                 refuse_as: str, allow_with: str) -> None:
    """What ``reconstruct``, ``solve`` and ``batch`` run before they compute: each finding of
    the cheap checks a one-line warning, and a rig that does not fit the mesh refused
    (:class:`~jaxface.errors.JaxfaceError` named ``refuse_as``, saying how to go on:
    ``allow_with``) unless ``allow_misfit``."""
    import warnings

    from ..errors import JaxfaceError

    for f in check_all(take, rig, mesh, neutral_frame=neutral_frame, cheap=True):
        if f.code == "rig-fit" and not allow_misfit:
            raise JaxfaceError(f"{refuse_as}: {f.message}; fit a rig for this mesh{allow_with}")
        warnings.warn(f"check: {f.line()}", stacklevel=3)


def check_all(take: Take, rig=None, mesh=None, neutral_frame: int | None = 0,
              cheap: bool = False) -> list[Finding]:
    """The take's checks, its names against the rig's, and the rig against the mesh
    (``cheap``: what ``reconstruct`` runs first: no stabilisation, and no word of the take's
    extra markers, which it reports itself)."""
    out = check_take(take, neutral_frame, cheap=cheap)
    if rig is not None:
        out += [f for f in check_names(take.names, rig.marker_names)
                if not (cheap and f.values.get("kind") == "extra")]
        if mesh is not None:
            out += check_rig_fit(take, rig, mesh, neutral_frame or 0)
    return out
