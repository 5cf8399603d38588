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
         "report"}
TAKE_KEYS = {"neutral_frame", "stabilize", "keep_head_motion", "frames", "fill", "max_gap",
             "model_from", "allow_rig_misfit",
             "filter_hz", "spike_speed", "units", "fps", "stabilize_smooth_hz"}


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
    for key in ("mesh", "rig", "takes"):
        if key not in d:
            raise JaxfaceError(f"manifest: '{key}' is missing")
    mesh, rig = rel(d["mesh"]), rel(d["rig"])
    for what, p in (("mesh", mesh), ("rig", rig)):
        if not os.path.exists(p):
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
    shared = hashlib.sha256(json.dumps([sha256_file(mesh), sha256_file(rig), method, params],
                                       sort_keys=True).encode()).hexdigest()
    report = d.get("report", True)
    if not isinstance(report, bool):
        raise JaxfaceError(f"{path}: report: expected true or false, got {report!r}")
    return Manifest(mesh, rig, method, params, jobs, cache, path, shared, report)
