"""Model divisions (seed paper §4.2): lower lip, left eye, right eye, upper face.

Region spec (the rig's ``regions`` key, or ``Reconstructor(..., regions=...)``)::

    {"lower_lip":  {"markers": ["LowerLip_M", ...], "vertices": [...], "radius": 1.6},
     "left_eye":   {"markers": "all", "around": ["EyeUp_L", ...], "radius_factor": 1.6},
     "right_eye":  {"markers": "all", "around": [...]},
     "upper_face": {"markers": "all"}}

``markers`` drive the region (``"all"`` allowed). ``vertices`` is optional; without it the region is
built from the mesh:

* lower lip: with an open mouth slit (a boundary loop between the lips) the region is the part of
  the mesh on the lower side of the slit, within geodesic ``radius`` (mesh units; default 1.6 x the
  slit's half width) of the lower-lip markers, grown over the surface so it never crosses the slit;
  with connected lips, the paper's fallback: the face's oriented bounding box gives the width and
  height axes, and the cut surface runs through the mouth corners and the lip line
  (``cut_markers``: markers on the lip line; without them the cut runs ``lip_offset`` above
  the lower-lip markers, default 0.15 x their half width).
* eyes: a geodesic disc around the ``around`` markers (default: ``markers``) with radius
  ``radius_factor`` x the markers' spread (or ``radius`` in mesh units).
* upper face: every vertex in no other region.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ..errors import RigError
from .mesh import Mesh

REGION_NAMES = ("lower_lip", "left_eye", "right_eye", "upper_face")


def edge_graph(mesh: Mesh) -> sp.csr_matrix:
    """The one-ring adjacency weighted by rest edge length (for graph geodesics)."""
    A = mesh.adjacency.tocoo()
    X = mesh.vertices
    w = np.linalg.norm(X[A.row] - X[A.col], axis=1)
    return sp.csr_matrix((np.maximum(w, 1e-12), (A.row, A.col)), shape=A.shape)


def geodesic_from(mesh: Mesh, seeds, graph=None, limit=np.inf) -> np.ndarray:
    """Graph-geodesic distance (V,) from the nearest seed vertex (inf where unreachable)."""
    g = edge_graph(mesh) if graph is None else graph
    seeds = np.unique(np.asarray(seeds, np.int64))
    return dijkstra(g, directed=False, indices=seeds, min_only=True, limit=limit)


@dataclass(frozen=True)
class MouthFrame:
    """Width axis ``u``, up axis ``up``, origin, and the lip midline (piecewise linear in u)."""

    origin: np.ndarray
    u: np.ndarray
    up: np.ndarray
    mid_u: np.ndarray  # sorted u samples
    mid_h: np.ndarray  # height of the midline at mid_u
    slit: np.ndarray | None  # slit loop vertices (or None: connected lips)

    def height_above(self, points) -> np.ndarray:
        """Signed height of points above the lip midline (negative = lower side)."""
        d = np.asarray(points) - self.origin
        pu, ph = d @ self.u, d @ self.up
        return ph - np.interp(pu, self.mid_u, self.mid_h)


def slit_arcs(mesh: Mesh, frame: MouthFrame) -> tuple[np.ndarray, np.ndarray]:
    """Split the slit loop at the mouth corners (extremes along u): (upper arc, lower arc)."""
    lp = frame.slit
    X = mesh.vertices
    u = (X[lp] - frame.origin) @ frame.u
    a, b = sorted((int(np.argmin(u)), int(np.argmax(u))))
    arc1, arc2 = lp[a : b + 1], np.concatenate([lp[b:], lp[: a + 1]])
    h1 = frame.height_above(X[arc1]).mean() + ((X[arc1] - frame.origin) @ frame.up).mean()
    h2 = frame.height_above(X[arc2]).mean() + ((X[arc2] - frame.origin) @ frame.up).mean()
    return (arc1, arc2) if h1 > h2 else (arc2, arc1)


def lower_side(mesh: Mesh, frame: MouthFrame, graph=None) -> np.ndarray:
    """(V,) bool: vertices on the lower-lip side of the mouth.

    With a slit, a vertex is on the lower side when the surface path to the slit's lower arc is
    shorter than to its upper arc (robust for lips that curl inward); without a slit (connected
    lips), when it lies below the cut surface through the mouth corners and the lip line.
    """
    X = mesh.vertices
    if frame.slit is None:
        return frame.height_above(X) < 0
    up, lo = slit_arcs(mesh, frame)
    g = edge_graph(mesh) if graph is None else graph
    # the corners belong to both arcs: leave them out of the seeds
    d_up = geodesic_from(mesh, up[1:-1], g)
    d_lo = geodesic_from(mesh, lo[1:-1], g)
    far = ~np.isfinite(d_up) & ~np.isfinite(d_lo)
    return np.where(far, frame.height_above(X) < 0, d_lo < d_up)


def find_mouth_slit(mesh: Mesh, lip_points: np.ndarray) -> np.ndarray | None:
    """The boundary loop between the lips, chosen by where the lip markers are (not by loop
    length: on a full head the mouth slit can be the longest loop): the loop that passes
    closest to the lip points (the median over them of the distance to the loop), and whose
    size is that of a mouth (at most three times the lip points' span: not the face's outer
    border). None when no loop is near."""
    loops = mesh.boundary_loops
    if not loops:
        return None
    from scipy.spatial import cKDTree

    X = mesh.vertices
    lip_points = np.asarray(lip_points, np.float64)
    span = np.ptp(lip_points, axis=0).max() + 1e-12
    best, best_d = None, np.inf
    for lp in loops:
        size = np.ptp(X[lp], axis=0).max()
        if size > 3.0 * span or len(lp) < 3:
            continue
        d = float(np.median(cKDTree(X[lp]).query(lip_points)[0]))
        if d < best_d:
            best, best_d = lp, d
    if best is None or best_d > span:
        return None
    return best


def _face_axes(mesh: Mesh):
    """Oriented bounding box axes of the face: (width, height, depth) unit vectors by PCA."""
    X = mesh.vertices[mesh.referenced()]
    c = X.mean(axis=0)
    _, _, vt = np.linalg.svd(X - c, full_matrices=False)
    return c, vt  # rows: largest to smallest extent


def mouth_frame(mesh: Mesh, lower_pts: np.ndarray, upper_hint: np.ndarray | None = None,
                cut_pts: np.ndarray | None = None) -> MouthFrame:
    """The lip frame from the mouth slit (or the fallback cut surface when lips are connected)."""
    X = mesh.vertices
    slit = find_mouth_slit(mesh, lower_pts)
    c, axes = _face_axes(mesh)
    if slit is not None:
        P = X[slit]
        # width axis: the slit's principal direction
        pc = P.mean(axis=0)
        _, _, vt = np.linalg.svd(P - pc, full_matrices=False)
        u = vt[0]
        # up: from the lower-lip markers toward the slit, orthogonal to u
        up = pc - lower_pts.mean(axis=0)
        up -= (up @ u) * u
        if np.linalg.norm(up) < 1e-12:
            up = axes[1] - (axes[1] @ u) * u
        up /= np.linalg.norm(up)
        pu = (P - pc) @ u
        ph = (P - pc) @ up
        # midline: mean height of the slit at each u bin (upper and lower chain averaged)
        nb = max(4, len(slit) // 4)
        edges = np.linspace(pu.min(), pu.max(), nb + 1)
        idx = np.clip(np.digitize(pu, edges) - 1, 0, nb - 1)
        mu = np.array([pu[idx == i].mean() for i in range(nb) if np.any(idx == i)])
        mh = np.array([ph[idx == i].mean() for i in range(nb) if np.any(idx == i)])
        return MouthFrame(pc, u, up, mu, mh, slit)
    # connected lips: the paper's OBB + a cut surface through corners and lip line. Of the
    # box's two in-plane axes, the width axis is the one along which the lip markers spread.
    k = int(np.argmax([np.ptp(lower_pts @ axes[i]) for i in (0, 1)]))
    u, up = axes[k], axes[1 - k]
    if ((X.mean(0) - lower_pts.mean(0)) @ up) < 0:  # the face's bulk lies above the mouth
        up = -up
    if upper_hint is not None and (upper_hint.mean(0) - lower_pts.mean(0)) @ up < 0:
        up = -up
    cut = lower_pts if cut_pts is None else cut_pts
    pc = cut.mean(axis=0)
    pu = (cut - pc) @ u
    ph = (cut - pc) @ up
    order = np.argsort(pu)
    return MouthFrame(pc, u, up, pu[order], ph[order], None)


@dataclass(frozen=True)
class Region:
    name: str
    markers: tuple[str, ...]  # driving markers (resolved, rig order)
    vertices: np.ndarray  # (n,) vertex indices
    spec: dict


def _marker_list(spec_markers, rig, region: str, key: str = "markers") -> tuple[str, ...]:
    if spec_markers == "all":
        return tuple(rig.marker_names)
    if isinstance(spec_markers, str) or not isinstance(spec_markers, list | tuple):
        raise RigError(
            f"region {region!r}: {key!r} must be a list of marker names or \"all\", "
            f"got {spec_markers!r}"
        )
    unknown = [m for m in spec_markers if m not in rig.marker_names]
    if unknown:
        raise RigError(f"region {region!r}: unknown marker(s) {', '.join(map(str, unknown))}")
    if len(set(spec_markers)) != len(spec_markers):
        raise RigError(f"region {region!r}: {key!r} lists a marker twice")
    keep = set(spec_markers)
    return tuple(m for m in rig.marker_names if m in keep)


def build_regions(mesh: Mesh, rig, spec: dict | None = None) -> dict[str, Region]:
    """Resolve a region spec against the mesh and rig (building vertex sets where absent)."""
    spec = rig.regions if spec is None else spec
    if not spec:
        raise RigError(
            "regions: the rig has no 'regions' key; add one (see docs/regions.md) or pass "
            "regions=... to the Reconstructor"
        )
    if not isinstance(spec, dict):
        raise RigError(f"regions: expected an object of region name -> spec, got {spec!r}")
    unknown = [k for k in spec if k not in REGION_NAMES]
    if unknown:
        raise RigError(
            f"regions: unknown region(s) {unknown}; expected {', '.join(REGION_NAMES)}"
        )
    V = mesh.n_vertices
    cp = rig.control_points(mesh.vertices)
    anchor = rig.marker_vertices[np.arange(rig.n_markers),
                                 np.argmax(rig.marker_weights, axis=1)]
    pos = {n: i for i, n in enumerate(rig.marker_names)}
    graph = None
    out: dict[str, Region] = {}
    taken = np.full(V, "", dtype=object)
    for name in ("lower_lip", "left_eye", "right_eye"):
        if name not in spec:
            continue
        s = dict(spec[name])
        markers = _marker_list(s.get("markers", "all"), rig, name)
        if "vertices" in s and s["vertices"] is not None:
            vid = np.asarray(s["vertices"])
            if vid.ndim != 1 or not np.issubdtype(vid.dtype, np.integer) and vid.size:
                raise RigError(f"region {name!r}: 'vertices' must be a list of vertex indices")
            vid = vid.astype(np.int64)
            if vid.size and (vid.min() < 0 or vid.max() >= V):
                bad = int(vid.max() if vid.max() >= V else vid.min())
                raise RigError(
                    f"region {name!r}: vertex index {bad} out of range for a mesh of {V} vertices"
                )
        else:
            around = _marker_list(s.get("around", s.get("markers", "all")), rig, name, "around")
            if len(around) == rig.n_markers and s.get("markers", "all") == "all" and \
                    "around" not in s:
                raise RigError(
                    f"region {name!r}: driven by all markers, so 'around' must name the markers "
                    "the region is built around (or give 'vertices')"
                )
            ai = np.array([pos[m] for m in around])
            if graph is None:
                graph = edge_graph(mesh)
            if name == "lower_lip":
                vid = _auto_lower_lip(mesh, rig, s, cp, anchor, ai, graph, spec)
            else:
                spread = np.linalg.norm(cp[ai] - cp[ai].mean(0), axis=1).max()
                radius = float(s.get("radius", s.get("radius_factor", 0.6) * spread))
                d = geodesic_from(mesh, anchor[ai], graph, limit=radius * 1.01)
                vid = np.nonzero(d <= radius)[0]
        vid = np.unique(vid)
        explicit = "vertices" in s and s["vertices"] is not None
        if not explicit:
            # automatic regions never overlap: vertices already in a region stay there
            vid = vid[taken[vid] == ""]
        clash = [t for t in np.unique(taken[vid]) if t]
        if clash:
            raise RigError(
                f"region {name!r} overlaps region {clash[0]!r} "
                f"({int(np.sum(taken[vid] == clash[0]))} shared vertices)"
            )
        taken[vid] = name
        if not explicit:
            _check_size(name, vid, anchor, around, rig)
        out[name] = Region(name, markers, vid, s)
    up = dict(spec.get("upper_face", {"markers": "all"}))
    if "vertices" in up:
        raise RigError("region 'upper_face': is every vertex in no other region; "
                       "it takes no 'vertices'")
    markers = _marker_list(up.get("markers", "all"), rig, "upper_face")
    out["upper_face"] = Region("upper_face", markers, np.nonzero(taken == "")[0], up)
    return out


def _check_size(name, vid, anchor, around, rig) -> None:
    """Warn when a built region is implausibly small for the markers it is built around."""
    import warnings

    own = [rig.marker_names.index(m) for m in around]
    held = int(np.isin(anchor[own], vid).sum())
    if vid.size < max(8, 2 * len(own)) or held < len(own) / 2:
        warnings.warn(
            f"region {name!r}: only {vid.size} vertices were built, holding {held} of the "
            f"{len(own)} markers it is built around"
            + "; the mesh may not match the rig (check the mouth slit / eye holes, or give "
            "'vertices' in the rig)", stacklevel=3)


def _auto_lower_lip(mesh, rig, s, cp, anchor, ai, graph, spec):
    lower_pts = cp[ai]
    cut = s.get("cut_markers")
    cut_pts = None
    if cut is not None:
        ci = [rig.marker_names.index(m) for m in _marker_list(cut, rig, "lower_lip", "cut_markers")]
        cut_pts = cp[ci]
    frame = mouth_frame(mesh, lower_pts, None, cut_pts=cut_pts)
    X = mesh.vertices
    if frame.slit is None and cut_pts is None:
        # connected lips and no lip-line markers: the cut runs a little above the lower-lip
        # markers (lip_offset, default 0.15 x their half width), between the lips
        hw = 0.5 * np.ptp((lower_pts - frame.origin) @ frame.u)
        off = float(s.get("lip_offset", 0.15 * hw))
        frame = MouthFrame(frame.origin, frame.u, frame.up, frame.mid_u, frame.mid_h + off, None)
    if frame.slit is not None:
        P = X[frame.slit]
        half_width = 0.5 * np.ptp((P - frame.origin) @ frame.u)
    else:
        half_width = 0.5 * np.ptp((lower_pts - frame.origin) @ frame.u)
    radius = float(s.get("radius", s.get("radius_factor", 0.5) * half_width))
    d = geodesic_from(mesh, anchor[ai], graph, limit=radius * 1.01)
    return np.nonzero((d <= radius) & lower_side(mesh, frame, graph))[0]


def region_labels(mesh: Mesh, regions: dict[str, Region]) -> np.ndarray:
    """(V,) int label: index into REGION_NAMES of each vertex's region."""
    lab = np.full(mesh.n_vertices, REGION_NAMES.index("upper_face"), np.int64)
    for name, r in regions.items():
        lab[r.vertices] = REGION_NAMES.index(name)
    return lab


def regions_to_spec(regions: dict[str, Region], rig) -> dict:
    """The rig ``regions`` JSON with the built vertex lists written in."""
    out = {}
    for name, r in regions.items():
        s = dict(r.spec)
        s["markers"] = "all" if len(r.markers) == rig.n_markers else list(r.markers)
        if name != "upper_face":
            s["vertices"] = [int(v) for v in r.vertices]
        out[name] = s
    return out
