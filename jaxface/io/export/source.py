"""The frames of a result as every export writes them: the vertices used by at least one face,
read chunk by chunk, in the chosen up axis."""

from __future__ import annotations

import os

import numpy as np

from ...errors import FileFormatError, JaxfaceError
from ..h5 import open_result


def _axis(points: np.ndarray, up: str) -> np.ndarray:
    if up == "y":
        return points
    if up == "z":
        out = np.empty_like(points)
        out[..., 0] = points[..., 0]
        out[..., 1] = -points[..., 2]
        out[..., 2] = points[..., 1]
        return out
    raise JaxfaceError(f"up: expected 'y' or 'z', got {up!r}")


class _Source:
    """Frames of a result file restricted to the referenced vertices, read chunk by chunk."""


    def __init__(self, path, up="y", chunk=256):
        self.r = open_result(path)
        try:
            self.vset = self.r.vertices
        except FileFormatError:
            self.r.close()
            raise
        faces = self.r.faces.astype(np.int64)
        used = np.zeros(self.vset.shape[1], bool)
        used[faces[faces >= 0]] = True
        self.keep = np.nonzero(used)[0]
        remap = -np.ones(self.vset.shape[1], np.int64)
        remap[self.keep] = np.arange(self.keep.size)
        self.faces = np.where(faces >= 0, remap[np.maximum(faces, 0)], -1)
        self.rest = _axis(self.r.rest_vertices[self.keep].astype(np.float32), up)
        self.up = up
        self.chunk = chunk
        self.T = self.vset.shape[0]
        self.fps = self.r.fps
        self.all_used = self.keep.size == self.vset.shape[1]

    def frames(self):
        for s in range(0, self.T, self.chunk):
            yield s, self._read(slice(s, s + self.chunk), s)

    def numbered(self, frames=None):
        """``(frame number, vertices)`` for ``frames`` (increasing numbers; all by default),
        read chunk by chunk."""
        if frames is None:
            for s, block in self.frames():
                yield from zip(range(s, s + block.shape[0]), block, strict=True)
            return
        for s in range(0, len(frames), self.chunk):
            idx = list(frames[s : s + self.chunk])
            yield from zip(idx, self._read(idx, idx), strict=True)

    def _read(self, sel, numbers):
        """The frames ``sel`` (a slice or increasing indices; ``numbers``: the first frame's
        number or each one's, for the error a damaged frame gives), used vertices, float32."""
        from ..h5 import finite_frames

        block = finite_frames(self.vset[sel], numbers, f"{self.r.path}: /animation/vertices")
        if not self.all_used:
            block = block[:, self.keep]
        return _axis(block.astype(np.float32), self.up)

    def close(self):
        self.r.close()


def _check_out(path, is_dir=False):
    """The output's folder (for a series: the folder above it) exists and is writable; a
    series folder is created only when the series is complete (see ``atomic_output``)."""
    d = os.path.dirname(os.path.abspath(path)) or "."
    if not os.path.isdir(d) or not os.access(d, os.W_OK):
        raise JaxfaceError(f"output: cannot write to {d}")
    if is_dir and os.path.lexists(path) and not os.path.isdir(path):
        raise JaxfaceError(f"output: {path} is a file, expected a folder for the series")


def _triangles(faces):
    from ...face.mesh import triangulate

    return triangulate(faces)[0]
