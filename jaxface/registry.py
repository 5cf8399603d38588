"""What jaxface reads and writes, and the methods and kernels it has: plain data, no imports.

The readers, writers, methods and kernels are registered here once; their modules look their
names and descriptions up here, and the command line builds its help (choices, formats) from
these tables without importing numpy, SciPy or JAX.
"""

#: take file extension -> (module in jaxface.io, reader, writer, description); the readers take
#: ``units=`` (and CSV ``fps=``) for what a file lacks
TAKE_FORMATS = {
    ".trc": ("trc", "read_trc", "write_trc", "TRC (OpenSim / Motion Analysis)"),
    ".c3d": ("c3d", "read_c3d", "write_c3d", "C3D (ezc3d)"),
    ".csv": ("csv", "read_csv", "write_csv",
             "CSV (generic wide, OptiTrack Motive, Qualisys; , ; or tab separated)"),
    ".tsv": ("csv", "read_csv", None, "TSV (as CSV)"),
    ".h5": ("h5", "read_take", "write_take", "jaxface HDF5"),
    ".hdf5": ("h5", "read_take", "write_take", "jaxface HDF5"),
}

#: mesh file extensions (OBJ by jaxface's own reader, the others by VTK)
MESH_FORMATS = (".obj", ".ply", ".vtk", ".vtp", ".vtu", ".stl")

#: default distance (mm) from every marker beyond which the head holds still, per method
#: (``far_field_mm="auto"``; jaxface.deform.farfield): the best of 45/60/75/90 mm on the full
#: ICT head and the real takes (docs/methods.md, "The far field")
FAR_FIELD_MM = {"surface": 75.0, "rbf": 60.0, "regions": 60.0, "onering": 60.0}


def far_field_default(method: str) -> float:
    return FAR_FIELD_MM.get(method, 60.0)

#: the method jaxface reconstructs with unless told otherwise (chosen by measurement:
#: docs/methods.md, "Choosing the default")
DEFAULT_METHOD = "surface"

#: reconstruction method -> one line for the help
METHODS = {
    "rbf": "the paper's global RBF deformation from every control point",
    "regions": "the paper's model divisions: lower lip from the lower-lip markers only, "
               "neutral-frame calibration",
    "onering": "the paper's method without divisions: one-ring adjustment with Waters' "
               "fall-off",
    "surface": "interpolation over the mesh surface (thin plate in tension); the most "
               "accurate on the face and the far field (default)",
}

#: RBF kernel -> its formula (r the distance; eps the shape parameter)
KERNELS = {
    "linear": "-r, the 3-D biharmonic (polyharmonic k=1)",
    "thin_plate_spline": "r^2 log r",
    "cubic": "r^3 (3-D triharmonic)",
    "gaussian": "exp(-(eps r)^2)",
    "multiquadric": "-sqrt(1 + (eps r)^2)",
    "inverse_multiquadric": "1/sqrt(1 + (eps r)^2)",
    "inverse_quadratic": "1/(1 + (eps r)^2)",
    "wendland_c2": "(1-eps r)_+^4 (4 eps r + 1), support 1/eps",
}

#: other names the kernels answer to
KERNEL_ALIASES = {
    "r": "linear", "biharmonic": "linear", "tps": "thin_plate_spline",
    "thin_plate": "thin_plate_spline", "thin-plate": "thin_plate_spline",
    "thinplate": "thin_plate_spline", "triharmonic": "cubic", "mq": "multiquadric",
    "imq": "inverse_multiquadric", "inverse-multiquadric": "inverse_multiquadric",
    "wendland": "wendland_c2", "wendland-c2": "wendland_c2",
}

#: export format -> (what it writes, the file extensions it takes; () for a folder)
EXPORT_FORMATS = {
    "pc2": ("point cache for Blender's Mesh Cache modifier", (".pc2",)),
    "mdd": ("point cache (LightWave MDD) for Blender, Maya, Houdini", (".mdd",)),
    "obj": ("one OBJ per frame, in a folder", ()),
    "obj-mesh": ("the rest mesh as one OBJ", (".obj",)),
    "vtk": ("one VTK PolyData file per frame and a .pvd index for ParaView, in a folder", ()),
    "gltf": ("glTF 2.0 in metres with normals, morph targets and an animation: .glb, or .gltf "
             "with a .bin beside it", (".glb", ".gltf")),
    "usd": ("OpenUSD mesh with time-sampled points and normals, its own rate, scale and up "
            "axis (needs usd-core)", (".usd", ".usda", ".usdc")),
    "curves": ("a solve's weight curves as CSV: frame, time and a column per shape",
               (".csv",)),
    "livelink": ("a solve's weight curves as Live Link Face CSV: timecode, ARKit's 52 shapes "
                 "and the head angles", (".csv",)),
}

#: picture and movie extensions of ``jaxface render``
RENDER_FORMATS = (".png", ".mp4", ".gif")


def take_extensions(writable: bool = False) -> str:
    """'.trc, .c3d, ...' for messages and help (each extension once; .hdf5 as .h5)."""
    return ", ".join(e for e, f in TAKE_FORMATS.items()
                     if e != ".hdf5" and (f[2] is not None or not writable))
