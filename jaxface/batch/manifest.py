"""Batch manifests (TOML or JSON): the mesh, the rig, the method and its parameters, the takes
(paths or globs, relative to the manifest) and their preprocessing; see :mod:`jaxface.batch`
for the format."""

from __future__ import annotations

import glob
import hashlib
import json
import os
from dataclasses import dataclass, field

from ..errors import JaxfaceError

KNOWN = {"mesh", "rig", "method", "params", "takes", "defaults", "overrides", "cache_dir",
         "report", "solve"}
TAKE_KEYS = {"neutral_frame", "stabilize", "keep_head_motion", "frames", "fill", "max_gap",
             "model_from", "allow_rig_misfit",
             "filter_hz", "spike_speed", "units", "fps", "stabilize_smooth_hz", "solve"}
#: a solve's options (the manifest's ``[solve]`` table, or a take's ``solve = {...}``)
SOLVE_KEYS = {"blendshapes", "full_mesh", "residual", "smooth", "sparsity", "ranges",
              "iterations", "names", "curves", "livelink", "far_field_mm",
              "residual_smooth_hz"}


@dataclass
class Job:
    name: str
    path: str
    options: dict = field(default_factory=dict)


@dataclass
class Manifest:
    mesh: str
    rig: str
    method: str
    params: dict
    jobs: list
    cache_dir: str
    source: str
    #: sha256 of what every take shares (mesh and rig files, method, parameters)
    shared_sha: str = ""
    #: write an HTML report per take and an index page
    report: bool = True
    #: the manifest's ``[solve]`` table (None: the takes are reconstructed unless they ask)
    solve: dict | None = None


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_manifest(path) -> Manifest:
    from ..utils.files import read_json, read_text

    path = os.fspath(path)
    if path.endswith(".toml"):
        import tomllib

        try:
            d = tomllib.loads(read_text(path, "manifest"))
        except (ValueError, RecursionError) as exc:
            raise JaxfaceError(f"manifest: {path} cannot be parsed ({exc})") from None
    else:
        d = read_json(path, "manifest")
    if not isinstance(d, dict):
        raise JaxfaceError(f"manifest: {path}: expected a table of keys, got "
                           f"{type(d).__name__}")
    unknown = set(d) - KNOWN
    if unknown:
        raise JaxfaceError(f"manifest: unknown key(s) {sorted(unknown)}; expected "
                           f"{sorted(KNOWN)}")
    base = os.path.dirname(os.path.abspath(path))
    rel = lambda p: p if os.path.isabs(p) else os.path.join(base, p)  # noqa: E731
    solve = None
    if "solve" in d:
        solve = _solve_table(d["solve"], "solve", rel)
        if "blendshapes" not in solve:
            raise JaxfaceError("manifest: [solve] needs 'blendshapes' (the model: an .npz, a "
                               ".glb/.gltf character or 'demo')")
    for key in ("rig", "takes") if solve else ("mesh", "rig", "takes"):
        if key not in d:
            raise JaxfaceError(f"manifest: '{key}' is missing")
    mesh, rig = (rel(d["mesh"]) if "mesh" in d else ""), rel(d["rig"])
    for what, p in (("mesh", mesh), ("rig", rig)):
        if p and not os.path.exists(p):
            raise JaxfaceError(f"manifest: {what} file not found: {p}")
    from ..deform.methods import available
    from ..registry import DEFAULT_METHOD

    method = d.get("method", DEFAULT_METHOD)
    if method not in available():
        raise JaxfaceError(f"manifest: unknown method {method!r}; expected one of "
                           f"{', '.join(available())}")
    takes = d["takes"]
    if isinstance(takes, str):
        takes = [takes]
    defaults = dict(d.get("defaults", {}))
    overrides = d.get("overrides", {})
    jobs, seen = [], {}
    for entry in takes:
        if isinstance(entry, dict):
            if "path" not in entry:
                raise JaxfaceError(f"manifest: take entry {entry!r} has no 'path'")
            paths, opts = [rel(entry["path"])], {k: v for k, v in entry.items() if k != "path"}
        else:
            pattern = rel(entry)
            paths = sorted(glob.glob(pattern)) if any(c in entry for c in "*?[") else [pattern]
            if not paths:
                raise JaxfaceError(f"manifest: take pattern {entry!r} matches no file")
            opts = {}
        for p in paths:
            name = os.path.splitext(os.path.basename(p))[0]
            if name in seen:
                raise JaxfaceError(f"manifest: two takes named {name!r} ({seen[name]} and {p})")
            seen[name] = p
            if not os.path.exists(p):
                raise JaxfaceError(f"manifest: take {name!r}: file not found: {p}")
            o = {**defaults, **opts, **overrides.get(name, {})}
            bad = set(o) - TAKE_KEYS
            if bad:
                raise JaxfaceError(f"manifest: take {name!r}: unknown option(s) {sorted(bad)}")
            if "model_from" in o:  # files relative to the manifest, like the takes
                mf = o["model_from"]
                o["model_from"] = [rel(x) for x in ([mf] if isinstance(mf, str) else mf)]
            if "solve" in o:  # true, false or a table over the manifest's [solve]
                sv = o["solve"]
                if isinstance(sv, dict):
                    sv = {**(solve or {}), **_solve_table(sv, f"take {name!r}: solve", rel)}
                    if "blendshapes" not in sv:
                        raise JaxfaceError(f"manifest: take {name!r}: solve needs "
                                           "'blendshapes' (or a [solve] table that has it)")
                elif not isinstance(sv, bool):
                    raise JaxfaceError(f"manifest: take {name!r}: solve: expected true, false "
                                       f"or a table of solve options, got {sv!r}")
                elif sv and solve is None:
                    raise JaxfaceError(f"manifest: take {name!r}: solve = true needs a "
                                       "[solve] table with the model")
                o["solve"] = sv
            if not mesh and not o.get("solve", solve is not None):
                raise JaxfaceError(f"manifest: take {name!r} is reconstructed, which needs "
                                   "'mesh'")
            if "frames" in o:
                from ..capture.preprocess import parse_frame_range

                parse_frame_range(o["frames"], what=f"manifest: take {name!r}: frames")
            jobs.append(Job(name, p, o))
    extra = set(overrides) - set(seen)
    if extra:
        raise JaxfaceError(f"manifest: overrides for unknown take(s) {sorted(extra)}")
    cache = rel(d.get("cache_dir", ".jaxface-cache"))
    params = dict(d.get("params", {}))
    if params.get("far_field_mm") == "off":  # TOML has no null
        params["far_field_mm"] = None
    files = [sha256_file(p) if p and os.path.isfile(p) else p for p in (mesh, rig)]
    if solve:
        files.append(_model_sha(solve["blendshapes"]))
    shared = hashlib.sha256(json.dumps([*files, method, params, solve],
                                       sort_keys=True).encode()).hexdigest()
    report = d.get("report", True)
    if not isinstance(report, bool):
        raise JaxfaceError(f"{path}: report: expected true or false, got {report!r}")
    return Manifest(mesh, rig, method, params, jobs, cache, path, shared, report, solve)


def _model_sha(blendshapes: str) -> str:
    return sha256_file(blendshapes) if os.path.isfile(blendshapes) else blendshapes


def _solve_table(t, what: str, rel) -> dict:
    """A solve table checked: known keys, the model's path relative to the manifest."""
    from ..registry import METHODS

    if not isinstance(t, dict):
        raise JaxfaceError(f"manifest: {what}: expected a table of solve options, got {t!r}")
    bad = set(t) - SOLVE_KEYS
    if bad:
        raise JaxfaceError(f"manifest: {what}: unknown option(s) {sorted(bad)}; expected "
                           f"{sorted(SOLVE_KEYS)}")
    t = dict(t)
    if "blendshapes" in t:
        b = str(t["blendshapes"])
        t["blendshapes"] = b if b == "demo" else rel(b)
        if b != "demo" and not os.path.exists(t["blendshapes"]):
            raise JaxfaceError(f"manifest: {what}: blendshapes file not found: "
                               f"{t['blendshapes']}")
    if t.get("residual", "surface") not in (*METHODS, "none"):
        raise JaxfaceError(f"manifest: {what}: residual: expected one of "
                           f"{', '.join([*METHODS, 'none'])}, got {t['residual']!r}")
    if t.get("names", "model") not in ("model", "arkit"):
        raise JaxfaceError(f"manifest: {what}: names: expected 'model' or 'arkit', got "
                           f"{t['names']!r}")
    for k, positive, expect in (("residual_smooth_hz", True, "a cutoff in Hz > 0"),
                                ("smooth", False, "a number >= 0"),
                                ("sparsity", False, "a number >= 0")):
        v = t.get(k, 1.0)
        if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                and (v > 0 if positive else v >= 0)):
            raise JaxfaceError(f"manifest: {what}: {k}: expected {expect}, got {v!r}")
    if "iterations" in t and not (isinstance(t["iterations"], int) and t["iterations"] > 0):
        raise JaxfaceError(f"manifest: {what}: iterations: expected a positive integer, got "
                           f"{t['iterations']!r}")
    ranges = t.get("ranges", {})
    if not isinstance(ranges, dict) or not all(
            isinstance(v, (list, tuple)) and len(v) == 2
            and all(isinstance(x, (int, float)) for x in v) and v[0] < v[1]
            for v in ranges.values()):
        raise JaxfaceError(f"manifest: {what}: ranges: expected {{name = [lo, hi], ...}} with "
                           f"lo < hi, got {ranges!r}")
    for k in ("curves", "livelink", "full_mesh"):
        if k in t and not isinstance(t[k], bool):
            raise JaxfaceError(f"manifest: {what}: {k}: expected true or false, got {t[k]!r}")
    return t
