"""Face meshes: vertices (V,3) float, polygon faces (F,K) int with -1 padding.

Everything here is built once per mesh in float64 with numpy/scipy: the fan triangulation,
the one-ring CSR adjacency, boundary loops and connected components.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import FileFormatError, JaxfaceError
from ..registry import MESH_FORMATS

if TYPE_CHECKING:  # jaxtyping's shape aliases: annotations only (its import costs 0.2 s)
    import scipy.sparse as sp

    from ..utils._typing import Faces, Triangles, Vertices


def _as_faces(faces, n_vertices: int | None, what: str = "faces") -> np.ndarray:
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] < 3:
        raise JaxfaceError(f"{what}: expected an (F, K>=3) integer array, got shape {f.shape}")
    if f.size and not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise JaxfaceError(f"{what}: expected integer vertex indices, got dtype {f.dtype}")
    f = f.astype(np.int64)
    if f.size and f.min() < -1:
        raise JaxfaceError(f"{what}: indices must be >= 0 (or -1 as padding), got {f.min()}")
    if n_vertices is not None and f.size and f.max() >= n_vertices:
        raise JaxfaceError(
            f"{what}: index {f.max()} out of range for {n_vertices} vertices"
        )
    nvalid = (f >= 0).sum(axis=1)
    if f.size and nvalid.min() < 3:
        bad = int(np.argmin(nvalid))
        raise JaxfaceError(f"{what}: face {bad} has {nvalid[bad]} corners, expected at least 3")
    # padding must be trailing
    if f.size:
        pad = f < 0
        if np.any(pad[:, :-1] & ~pad[:, 1:]):
            raise JaxfaceError(f"{what}: -1 padding must come after the valid corners of a face")
    return f


@dataclass(frozen=True, eq=False)
class Mesh:
    """A polygon mesh. ``vertices`` (V,3) float64, ``faces`` (F,K) int64, -1 pads short faces."""

    vertices: Vertices
    faces: Faces

    def __post_init__(self):
        v = np.asarray(self.vertices)
        if v.ndim != 2 or v.shape[1] != 3:
            raise JaxfaceError(f"vertices: expected a (V, 3) float array, got shape {v.shape}")
        if not np.issubdtype(v.dtype, np.number):
            raise JaxfaceError(f"vertices: expected a float array, got dtype {v.dtype}")
        v = v.astype(np.float64)
        if not np.all(np.isfinite(v)):
            raise JaxfaceError("vertices: expected finite coordinates, got NaN or inf")
        f = _as_faces(self.faces, v.shape[0])
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    @property
    def n_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def n_faces(self) -> int:
        return self.faces.shape[0]

    def __repr__(self) -> str:
        return f"Mesh(V={self.n_vertices}, F={self.n_faces}, K={self.faces.shape[1]})"

    @functools.cached_property
    def triangles(self) -> Triangles:
        """Fan triangulation (T,3) of the polygon faces."""
        return triangulate(self.faces)[0]

    @functools.cached_property
    def triangle_face(self) -> np.ndarray:
        """For each triangle of :attr:`triangles`, the polygon face it came from."""
        return triangulate(self.faces)[1]

    @functools.cached_property
    def adjacency(self) -> sp.csr_matrix:
        """One-ring adjacency (V,V) CSR, symmetric, no diagonal (polygon edges only)."""
        return one_ring_adjacency(self.faces, self.n_vertices)

    @functools.cached_property
    def boundary_loops(self) -> list[np.ndarray]:
        return boundary_loops(self.faces, self.n_vertices)

    @functools.cached_property
    def components(self) -> np.ndarray:
        """Connected component label of every vertex (isolated vertices get their own)."""
        from scipy.sparse.csgraph import connected_components

        return connected_components(self.adjacency, directed=False)[1]

    def referenced(self) -> np.ndarray:
        """Boolean (V,) mask of vertices used by at least one face."""
        m = np.zeros(self.n_vertices, bool)
        f = self.faces
        m[f[f >= 0]] = True
        return m


def triangulate(faces: Faces) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate padded polygons (F,K); returns (triangles (T,3), source face (T,))."""
    f = np.asarray(faces, dtype=np.int64)
    tris, src = [], []
    for j in range(1, f.shape[1] - 1):
        ok = f[:, j + 1] >= 0
        idx = np.nonzero(ok)[0]
        tris.append(np.stack([f[idx, 0], f[idx, j], f[idx, j + 1]], axis=1))
        src.append(idx)
    t = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    s = np.concatenate(src) if src else np.zeros(0, np.int64)
    order = np.argsort(s, kind="stable")
    return t[order], s[order]


def vertex_normals(vertices, tris) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) float64 of a triangle mesh (a vertex that no
    triangle uses gets +Y)."""
    P = np.asarray(vertices, np.float64)
    t = np.asarray(tris, np.int64)
    fn = np.cross(P[t[:, 1]] - P[t[:, 0]], P[t[:, 2]] - P[t[:, 0]])
    n = np.zeros_like(P)
    for j in range(3):  # bincount: what np.add.at does, 10x faster
        for c in range(3):
            n[:, c] += np.bincount(t[:, j], weights=fn[:, c], minlength=len(P))
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.where(ln > 0, n / np.where(ln > 0, ln, 1.0), np.array([0.0, 1.0, 0.0]))
    return out


def face_edges(faces: Faces) -> np.ndarray:
    """Directed edges (E,2) of every polygon (corner j -> corner j+1, the last back to 0)."""
    f = np.asarray(faces, dtype=np.int64)
    nvalid = (f >= 0).sum(axis=1)
    rows = np.arange(f.shape[0])
    a, b = [], []
    for j in range(f.shape[1]):
        has = j < nvalid
        nxt = np.where(j + 1 < nvalid, j + 1, 0)
        a.append(f[has, j])
        b.append(f[rows[has], nxt[has]])
    return np.stack([np.concatenate(a), np.concatenate(b)], axis=1)


def one_ring_adjacency(faces: Faces, n_vertices: int) -> sp.csr_matrix:
    """One-ring adjacency of a polygon mesh as a (V,V) CSR matrix.

    Two vertices are neighbours when they share a polygon *edge* (so the diagonals of a quad are
    not links). The matrix is symmetric, binary (float64 ones) and has no diagonal; vertices that
    no face uses have empty rows.
    """
    import scipy.sparse as sp  # imported on use: 0.1 s that the rbf method never needs

    f = _as_faces(faces, n_vertices)
    e = face_edges(f)
    e = e[e[:, 0] != e[:, 1]]
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([e[:, 1], e[:, 0]])
    a = sp.csr_matrix(
        (np.ones(rows.size), (rows, cols)), shape=(n_vertices, n_vertices)
    )
    a.sum_duplicates()
    a.data[:] = 1.0
    a.sort_indices()
    return a


def boundary_loops(faces: Faces, n_vertices: int) -> list[np.ndarray]:
    """Closed boundary loops (edges used by exactly one face), longest first."""
    e = face_edges(faces)
    key = np.sort(e, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    bnd = e[counts[inv.ravel()] == 1]
    nxt: dict[int, list[int]] = {}
    for a, b in bnd:
        nxt.setdefault(int(a), []).append(int(b))
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v][0] if len(nxt[v]) == 1 else next(
                (w for w in nxt[v] if w not in seen), nxt[v][0]
            )
        if len(loop) >= 3:
            loops.append(np.asarray(loop, np.int64))
    loops.sort(key=len, reverse=True)
    return loops


# --------------------------------------------------------------------------- reading / writing


def _read_obj(path: str) -> Mesh:
    verts, faces = [], []
    nv = 0
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            for lineno, line in enumerate(fh, 1):
                if line.startswith("v "):
                    parts = line.split()
                    if len(parts) < 4:
                        raise FileFormatError(f"{path}:{lineno}: vertex line needs 3 coordinates")
                    verts.append(parts[1:4])  # parsed by numpy below, all at once
                    nv += 1
                elif line.startswith("f "):
                    toks = line.split()[1:]
                    if "/" in line:
                        toks = [t.split("/")[0] for t in toks]
                    idx = [int(t) for t in toks]
                    if 0 in idx:
                        raise FileFormatError(f"{path}:{lineno}: face index 0 (OBJ counts "
                                              "vertices from 1)")
                    if min(idx) < 0:  # relative to the vertices read so far
                        idx = [i if i > 0 else nv + i + 1 for i in idx]
                    if len(idx) < 3:
                        raise FileFormatError(f"{path}:{lineno}: face needs at least 3 corners")
                    faces.append(idx)
        verts = np.array(verts, np.float64) if verts else []
    except ValueError as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"{path}: not a readable OBJ file ({exc})") from None
    if not nv or not faces:
        raise FileFormatError(f"{path}: OBJ has {nv} vertices and {len(faces)} faces")
    k = max(len(f) for f in faces)
    if all(len(f) == k for f in faces):
        F = np.array(faces, np.int64) - 1
    else:
        F = np.full((len(faces), k), -1, np.int64)
        for i, f in enumerate(faces):
            F[i, : len(f)] = np.asarray(f) - 1
    try:
        return Mesh(np.asarray(verts), F)
    except JaxfaceError as exc:
        raise FileFormatError(f"{path}: {exc}") from None


_VTK_READER = r"""
import sys
import numpy as np
import pyvista as pv
data = pv.read(sys.argv[1])
if not isinstance(data, pv.PolyData):
    data = data.extract_surface()
np.savez(sys.argv[2], points=np.asarray(data.points, np.float64),
         faces=np.asarray(data.faces, np.int64))
"""


def _read_pyvista(path: str) -> Mesh:
    """Read a PLY / VTK / VTP / STL file with PyVista in a child process: VTK's readers can
    crash (a binary PLY cut short is a segmentation fault) or fill the terminal with log lines
    on a corrupt file; here either ends as one :class:`FileFormatError`."""
    from ..utils.files import check_input, read_in_child

    check_input(path, "mesh")
    z = read_in_child(_VTK_READER, path, "mesh", timeout=60.0 + os.path.getsize(path) / 1e7)
    points, flat = z["points"], z["faces"]
    if points.size == 0:
        raise FileFormatError(f"{path}: not a readable mesh (no points)")
    try:
        return mesh_from_arrays(points, flat)
    except JaxfaceError as exc:
        raise FileFormatError(f"{path}: {exc}") from None


def mesh_from_polydata(data) -> Mesh:
    """Convert a ``pyvista.PolyData`` (polygon cells) into a :class:`Mesh`."""
    return mesh_from_arrays(np.asarray(data.points, np.float64), np.asarray(data.faces))


def mesh_from_arrays(points, flat) -> Mesh:
    """A :class:`Mesh` from points and VTK's flat cell array ``[n, i0, ..., n, ...]``."""
    flat = np.asarray(flat, np.int64)
    polys, i = [], 0
    while i < flat.size:
        n = int(flat[i])
        if n < 1 or i + 1 + n > flat.size:
            raise FileFormatError("mesh: the polygon list is corrupt")
        polys.append(flat[i + 1 : i + 1 + n])
        i += n + 1
    if not polys:
        raise FileFormatError("mesh has no polygon faces")
    k = max(len(p) for p in polys)
    F = np.full((len(polys), k), -1, np.int64)
    for j, p in enumerate(polys):
        F[j, : len(p)] = p
    return Mesh(np.asarray(points, np.float64), F)


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Read a face mesh. OBJ is parsed directly (vertex order kept exactly, including vertices
    that no face uses); PLY, VTK/VTP and STL go through PyVista."""
    from ..utils.files import check_input

    path = os.fspath(path)
    check_input(path, "mesh")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".obj":
        return _read_obj(path)
    if ext in MESH_FORMATS:
        return _read_pyvista(path)
    raise JaxfaceError(f"mesh: unsupported extension {ext!r}; expected {', '.join(MESH_FORMATS)}")


def save_obj(path: str | os.PathLike, vertices, faces) -> None:
    """Write an OBJ with the given vertex order (1-based faces, -1 padding dropped)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    with open(path, "w") as fh:
        np.savetxt(fh, v, fmt="v %.9g %.9g %.9g")
        for row in f:
            row = row[row >= 0] + 1
            fh.write("f " + " ".join(map(str, row)) + "\n")


def to_polydata(vertices, faces):
    """Build a ``pyvista.PolyData`` from vertices and padded polygon faces."""
    import pyvista as pv

    f = np.asarray(faces, np.int64)
    n = (f >= 0).sum(axis=1)
    cells = np.concatenate([np.concatenate([[c], r[:c]]) for c, r in zip(n, f, strict=True)])
    return pv.PolyData(np.asarray(vertices, np.float64), cells.astype(np.int64))
