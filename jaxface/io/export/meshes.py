"""Mesh series: the OBJ mesh alone, OBJ sequences and VTK series with a ParaView ``.pvd``."""

from __future__ import annotations

import os

import numpy as np

from ...face.mesh import vertex_normals
from .source import _Source, _triangles


def _obj_faces(faces) -> str:
    """The ``f`` lines of an OBJ (1-based, -1 padding dropped), each corner with the normal of
    its vertex (``v//v``), made once per export."""
    f = np.asarray(faces, np.int64) + 1
    if (f > 0).all():  # one polygon size: formatted in one call
        return ("f" + " %d//%d" * f.shape[1] + "\n") * f.shape[0] % tuple(np.repeat(f.ravel(), 2))
    return "".join("f " + " ".join(f"{i}//{i}" for i in row[row > 0]) + "\n" for row in f)


def _obj_vertices(vertices, tris) -> str:
    """``v`` and ``vn`` lines: the positions and their area-weighted vertex normals (so that
    Blender and other viewers shade the face smooth)."""
    v = np.asarray(vertices, np.float64)
    n = vertex_normals(v, tris)
    return (("v %.9g %.9g %.9g\n" * v.shape[0]) % tuple(v.ravel())
            + ("vn %.6f %.6f %.6f\n" * n.shape[0]) % tuple(n.ravel()))


def _obj_text(vertices, faces):
    return _obj_vertices(vertices, _triangles(faces)) + _obj_faces(faces)


def write_obj_mesh(src: _Source, path):
    with open(path, "w") as fh:
        fh.write("# jaxface rest mesh (the vertex order of the exported caches)\n")
        fh.write(f"# units {src.r.units}\n")  # scripts/blender_import.py scales by it
        fh.write(_obj_text(src.rest, src.faces))


def write_obj_sequence(src: _Source, folder, stem="frame", frames=None):
    """One OBJ per frame, ``NAME_00000.obj`` = take frame 0 (numbered from 0, as the VTK
    series and the result file count frames), each with its own vertex normals; ``frames``:
    the frame numbers to write (increasing; all by default)."""
    n = 0
    ftext = _obj_faces(src.faces)
    tris = _triangles(src.faces)
    for t, P in src.numbered(frames):
        with open(os.path.join(folder, f"{stem}_{t:05d}.obj"), "w") as fh:
            fh.write(f"# frame {t}, t = {t / src.fps:.6g} s\n# units {src.r.units}\n")
            fh.write(_obj_vertices(P, tris))
            fh.write(ftext)
        n += 1
    return n


def write_vtk_series(src: _Source, folder, stem="frame", frames=None):
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    from ...face.mesh import to_polydata

    entries = []
    poly = to_polydata(src.rest, src.faces)
    # float32 points (what the result holds) as raw appended binary: what every VTK XML reader
    # reads, about 5x faster to write than VTK's default zlib (and 1.7x the size)
    writer = vtkXMLPolyDataWriter()
    writer.SetInputData(poly)
    writer.SetDataModeToAppended()
    writer.EncodeAppendedDataOff()
    writer.SetCompressorTypeToNone()
    for t, P in src.numbered(frames):
        name = f"{stem}_{t:05d}.vtp"
        poly.points = np.asarray(P, np.float32)
        writer.SetFileName(os.path.join(folder, name))
        writer.Modified()
        if not writer.Write():
            raise OSError(f"could not write {os.path.join(folder, name)}")
        entries.append(f'    <DataSet timestep="{t / src.fps:.9g}" part="0" file="{name}"/>')
    with open(os.path.join(folder, f"{stem}.pvd"), "w") as fh:
        fh.write('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n'
                 "  <Collection>\n" + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    return len(entries)


# ------------------------------------------------------------------------------------- glTF
