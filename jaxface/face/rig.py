"""Marker rigs: which point of the mesh each marker belongs to.

A marker sits on a vertex or at barycentric coordinates on a polygon face. Internally every
marker is an *anchor*: up to K mesh vertices with weights that sum to one, so a control point is
``C[m] = sum_k weights[m, k] * X[vertices[m, k]]``.

Rig file (JSON)::

    {"format": "jaxface-rig", "version": 1, "units": "cm",
     "markers": {"Chin": 1234, "Lcheek": {"face": 77, "bary": [0.2, 0.3, 0.5]}}}

``bary`` holds one weight per corner of face ``face`` (3 for a triangle, 4 for a quad).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import RigError
from ..units import normalize_unit

RIG_FORMAT = "jaxface-rig"
RIG_VERSION = 1


@dataclass(frozen=True, eq=False)
class Rig:
    """Marker names and their anchors on the mesh.

    ``marker_vertices`` is (M,) int for markers on vertices, or (M,K) int together with
    ``marker_weights`` (M,K) for barycentric anchors (unused slots: weight 0).
    """

    marker_names: tuple[str, ...]
    marker_vertices: np.ndarray
    marker_weights: np.ndarray | None = None
    units: str = "cm"
    regions: dict[str, Any] | None = None
    stabilize: list[str] | None = None
    pinned: dict[str, Any] | None = None
    #: rigid parts {name: {"vertices": [...], "follow": "head" | [marker names]}} (far field)
    rigid: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    #: face anchors {name: (face, bary)} not yet resolved against a mesh (see :meth:`resolve`)
    face_anchors: dict[str, tuple[int, list[float]]] = field(default_factory=dict)

    def __post_init__(self):
        names = tuple(str(n) for n in self.marker_names)
        if len(names) == 0:
            raise RigError("rig: expected at least one marker, got none")
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise RigError(f"rig: duplicate marker names {dup}")
        idx = np.asarray(self.marker_vertices)
        if idx.ndim == 1:
            idx = idx[:, None]
        if idx.ndim != 2 or idx.shape[0] != len(names):
            raise RigError(
                f"rig.marker_vertices: expected ({len(names)},) or ({len(names)}, K) ints, "
                f"got shape {np.shape(self.marker_vertices)}"
            )
        if not np.issubdtype(idx.dtype, np.integer):
            raise RigError(f"rig.marker_vertices: expected integers, got dtype {idx.dtype}")
        if self.marker_weights is None:
            w = np.zeros(idx.shape, np.float64)
            w[:, 0] = 1.0
        else:
            if np.iscomplexobj(self.marker_weights):
                raise RigError("rig.marker_weights: expected real weights, got complex")
            w = np.asarray(self.marker_weights, np.float64)
            if w.shape != idx.shape:
                raise RigError(
                    f"rig.marker_weights: expected shape {idx.shape} like marker_vertices, "
                    f"got {w.shape}"
                )
            if not np.all(np.isfinite(w)):
                raise RigError("rig.marker_weights: expected finite weights, got NaN or inf")
            s = w.sum(axis=1)
            bad = np.nonzero(np.abs(s - 1.0) > 1e-6)[0]
            if bad.size:
                raise RigError(
                    f"rig: barycentric weights of marker {names[bad[0]]!r} sum to {s[bad[0]]:.6g},"
                    " expected 1"
                )
        if idx.min() < 0:
            bad = names[int(np.nonzero((idx < 0).any(axis=1))[0][0])]
            raise RigError(f"rig: marker {bad!r} has a negative vertex index")
        idx = idx.astype(np.int64)
        idx.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, "marker_names", names)
        object.__setattr__(self, "marker_vertices", idx)
        object.__setattr__(self, "marker_weights", w)
        object.__setattr__(self, "units", normalize_unit(self.units, "rig.units"))

    @property
    def n_markers(self) -> int:
        return len(self.marker_names)

    def __repr__(self) -> str:
        return f"Rig(M={self.n_markers}, units={self.units!r})"

    def index(self, name: str) -> int:
        try:
            return self.marker_names.index(name)
        except ValueError:
            raise RigError(f"rig: no marker named {name!r}") from None

    def resolve(self, faces) -> Rig:
        """Resolve ``{"face", "bary"}`` anchors against the polygon ``faces`` of a mesh."""
        if not self.face_anchors:
            return self
        faces = np.asarray(faces)
        rows = []
        for name, idx, w in zip(
            self.marker_names, self.marker_vertices, self.marker_weights, strict=True
        ):
            if name in self.face_anchors:
                fi, bary = self.face_anchors[name]
                rows.append(_face_anchor(name, fi, bary, faces, "rig"))
            else:
                rows.append((list(idx), list(w)))
        idx, w = _pack(rows)
        return Rig(self.marker_names, idx, w, units=self.units, regions=self.regions,
                   stabilize=self.stabilize, pinned=self.pinned, rigid=self.rigid,
                   extra=self.extra)

    def check_mesh(self, n_vertices: int) -> None:
        """Raise when an anchor vertex is out of range for a mesh of ``n_vertices``."""
        used = self.marker_weights != 0
        bad = np.nonzero(((self.marker_vertices >= n_vertices) & used).any(axis=1))[0]
        if bad.size:
            m = int(bad[0])
            raise RigError(
                f"rig: marker {self.marker_names[m]!r} refers to vertex "
                f"{int(self.marker_vertices[m].max())}, out of range for a mesh of "
                f"{n_vertices} vertices"
            )

    def control_points(self, vertices: np.ndarray) -> np.ndarray:
        """Control points (M,3) on a mesh with rest ``vertices`` (V,3)."""
        if self.face_anchors:
            raise RigError(
                "rig: face anchors are not resolved; call rig.resolve(mesh.faces) first"
            )
        vertices = np.asarray(vertices, np.float64)
        self.check_mesh(vertices.shape[0])
        return np.einsum("mk,mkd->md", self.marker_weights, vertices[self.marker_vertices])

    def subset(self, names) -> Rig:
        sel = [self.index(n) for n in names]
        return Rig(
            tuple(self.marker_names[i] for i in sel),
            self.marker_vertices[sel],
            self.marker_weights[sel],
            units=self.units,
            regions=self.regions,
            stabilize=self.stabilize,
            pinned=self.pinned,
            rigid=self.rigid,
            extra=self.extra,
            face_anchors={n: self.face_anchors[n] for n in names if n in self.face_anchors},
        )

    # ------------------------------------------------------------------ JSON
    def to_dict(self) -> dict:
        markers: dict[str, Any] = {}
        for name, idx, w in zip(
            self.marker_names, self.marker_vertices, self.marker_weights, strict=True
        ):
            nz = w != 0
            if name in self.face_anchors:
                fi, bary = self.face_anchors[name]
                markers[name] = {"face": int(fi), "bary": [float(b) for b in bary]}
            elif nz.sum() == 1 and np.isclose(w[nz][0], 1.0):
                markers[name] = int(idx[nz][0])
            else:
                entry = {"vertices": [int(i) for i in idx], "weights": [float(x) for x in w]}
                markers[name] = entry
        d: dict[str, Any] = {
            "format": RIG_FORMAT,
            "version": RIG_VERSION,
            "units": self.units,
            "markers": markers,
        }
        if self.regions is not None:
            d["regions"] = self.regions
        if self.stabilize is not None:
            d["stabilize"] = list(self.stabilize)
        if self.pinned is not None:
            d["pinned"] = self.pinned
        if self.rigid is not None:
            d["rigid"] = self.rigid
        d.update(self.extra)
        return d

    def save(self, path: str | os.PathLike) -> None:
        from ..utils.outputs import atomic_output

        with atomic_output(path) as tmp, open(tmp, "w") as fh:
            json.dump(self.to_dict(), fh, indent=1)


def rig_from_dict(d: dict, faces: np.ndarray | None = None, source: str = "rig") -> Rig:
    """Build a :class:`Rig` from the JSON structure. ``faces`` resolves ``{"face", "bary"}``."""
    if not isinstance(d, dict):
        raise RigError(f"{source}: expected a JSON object, got {type(d).__name__}")
    fmt = d.get("format", RIG_FORMAT)
    if fmt not in (RIG_FORMAT, "jaxface-layout"):
        raise RigError(f"{source}: format is {fmt!r}, expected {RIG_FORMAT!r}")
    ver = d.get("version", RIG_VERSION)
    if ver != RIG_VERSION:
        raise RigError(f"{source}: version {ver!r} not supported, expected {RIG_VERSION}")
    if "units" not in d:
        raise RigError(f"{source}: 'units' is missing (expected 'mm', 'cm' or 'm')")
    markers = d.get("markers")
    if not isinstance(markers, dict) or not markers:
        raise RigError(f"{source}: 'markers' must be a non-empty object of name -> anchor")
    names, rows, pending = [], [], {}
    for name, a in markers.items():
        names.append(name)
        if isinstance(a, bool) or not isinstance(a, int | dict):
            raise RigError(
                f"{source}: marker {name!r}: expected a vertex index or "
                f'{{"face": F, "bary": [...]}}, got {_short(a)}'
            )
        if isinstance(a, int):
            rows.append(([_index(a, source, name, "vertex index")], [1.0]))
        elif "face" in a:
            bary = _numbers(a.get("bary"), source, name, "bary")
            if not bary:
                raise RigError(f"{source}: marker {name!r}: 'bary' must list the face corners' "
                               "weights, got none")
            fi = a["face"]
            if faces is None:
                pending[name] = (_index(fi, source, name, "face"), bary)
                rows.append(([0] * len(bary), [1.0 / len(bary)] * len(bary)))
            else:
                rows.append(_face_anchor(name, fi, bary, faces, source))
        elif "vertices" in a:
            if "weights" not in a:
                raise RigError(f"{source}: marker {name!r}: 'vertices' needs 'weights' "
                               "(one per vertex)")
            vs = a["vertices"]
            if not isinstance(vs, list) or not vs:
                raise RigError(f"{source}: marker {name!r}: 'vertices' must be a non-empty list "
                               f"of vertex indices, got {_short(vs)}")
            rows.append(([_index(i, source, name, "vertices") for i in vs],
                         _numbers(a["weights"], source, name, "weights")))
        else:
            raise RigError(f"{source}: marker {name!r}: expected 'face'+'bary' or a vertex index")
    regions = d.get("regions")
    if regions is not None and not (isinstance(regions, dict)
                                    and all(isinstance(v, dict) for v in regions.values())):
        raise RigError(f"{source}: 'regions' must be an object of region name -> object, got "
                       f"{_short(regions)}")
    stab = d.get("stabilize")
    if stab is not None and not (isinstance(stab, list)
                                 and all(isinstance(v, str) for v in stab)):
        raise RigError(f"{source}: 'stabilize' must be a list of marker names, got "
                       f"{_short(stab)}")
    pinned = d.get("pinned")
    if pinned is not None:
        if not isinstance(pinned, dict):
            raise RigError(f"{source}: 'pinned' must be an object such as "
                           f'{{"still": [vertex, ...]}}, got {_short(pinned)}')
        still = pinned.get("still", [])
        if not isinstance(still, list):
            raise RigError(f"{source}: 'pinned.still' must be a list of vertex indices, got "
                           f"{_short(still)}")
        for i in still:
            _index(i, source, "pinned.still", "vertex index")
    rigid = d.get("rigid")
    if rigid is not None:
        _check_rigid(rigid, source)
    idx, w = _pack(rows)
    known = {"format", "version", "units", "markers", "regions", "stabilize", "pinned", "mesh",
             "rigid"}
    return Rig(
        tuple(names),
        idx,
        w,
        units=d["units"],
        regions=regions,
        stabilize=stab,
        pinned=pinned,
        rigid=rigid,
        extra={k_: v for k_, v in d.items() if k_ not in known},
        face_anchors=pending,
    )


def _check_rigid(rigid, source) -> None:
    example = '{"lower_teeth": {"vertices": [...], "follow": ["Chin", ...]}}'
    if not isinstance(rigid, dict):
        raise RigError(f"{source}: 'rigid' must be an object such as {example}, got "
                       f"{_short(rigid)}")
    for name, part in rigid.items():
        if not isinstance(part, dict) or "vertices" not in part:
            raise RigError(f"{source}: rigid part {name!r} must be an object with 'vertices' "
                           f"(and 'follow'), got {_short(part)}")
        vs = part["vertices"]
        if not isinstance(vs, list) or not vs:
            raise RigError(f"{source}: rigid part {name!r}: 'vertices' must be a non-empty "
                           f"list of vertex indices, got {_short(vs)}")
        for i in vs:
            _index(i, source, f"rigid.{name}", "vertex index")
        fol = part.get("follow", "head")
        if fol != "head" and not (isinstance(fol, list) and fol
                                  and all(isinstance(n, str) for n in fol)):
            raise RigError(f"{source}: rigid part {name!r}: 'follow' must be \"head\" or a "
                           f"list of marker names, got {_short(fol)}")
        unknown = sorted(set(part) - {"vertices", "follow"})
        if unknown:
            raise RigError(f"{source}: rigid part {name!r}: unknown key(s) {unknown}")


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


#: vertex and face indices above this are refused (they would not fit the int32 layouts)
MAX_INDEX = 2**31 - 1


def _index(v, source, name, what) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_INDEX:
        raise RigError(f"{source}: marker {name!r}: {what} must be an integer from 0 to "
                       f"{MAX_INDEX}, got {_short(v)}")
    return v


def _numbers(v, source, name, what) -> list[float]:
    if not isinstance(v, list) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in v):
        raise RigError(f"{source}: marker {name!r}: {what!r} must be a list of numbers, got "
                       f"{_short(v)}")
    try:
        out = [float(x) for x in v]
    except OverflowError:
        out = [float("inf")]
    if not all(np.isfinite(out)):
        raise RigError(f"{source}: marker {name!r}: {what!r} holds a value that is not finite")
    return out


def _face_anchor(name, fi, bary, faces, source):
    if isinstance(fi, bool) or not isinstance(fi, int | np.integer) or not 0 <= fi < len(faces):
        raise RigError(
            f"{source}: marker {name!r}: face {fi!r} out of range for {len(faces)} faces"
        )
    corners = [int(c) for c in faces[fi] if c >= 0]
    if len(bary) != len(corners):
        raise RigError(
            f"{source}: marker {name!r}: face {fi} has {len(corners)} corners, "
            f"bary has {len(bary)} weights"
        )
    return corners, list(bary)


def _pack(rows):
    k = max(len(r[0]) for r in rows)
    idx = np.zeros((len(rows), k), np.int64)
    w = np.zeros((len(rows), k))
    for i, (ii, ww) in enumerate(rows):
        if len(ii) != len(ww):
            raise RigError(f"rig: anchor {i} has {len(ii)} vertices but {len(ww)} weights")
        idx[i, : len(ii)] = ii
        w[i, : len(ww)] = ww
    return idx, w


def load_rig(path: str | os.PathLike, mesh=None) -> Rig:
    """Read a rig JSON file. Pass ``mesh`` when markers use ``{"face", "bary"}`` anchors."""
    from ..utils.files import read_text

    path = os.fspath(path)
    text = read_text(path, "rig")
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RigError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise RigError(f"{path}: not a rig (JSON nested too deeply)") from None
    rig = rig_from_dict(d, None if mesh is None else mesh.faces, source=path)
    if mesh is not None:
        rig.check_mesh(mesh.n_vertices)
    return rig
