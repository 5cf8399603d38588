"""jaxface: optical facial motion capture to facial mesh animation (RBF reconstruction in JAX).

    import jaxface
    mesh = jaxface.load_mesh("face.obj")
    rig  = jaxface.load_rig("rig.json")
    take = jaxface.load_take("take.trc")
    rec  = jaxface.Reconstructor(mesh, rig)   # method="surface"; method="rbf": the paper's
    P    = rec.reconstruct(take)              # (T, V, 3) float32, mesh units
    rec.reconstruct_to_h5(take, "out.h5")     # streamed, same numbers
    model = jaxface.load_blendshapes("ict_face.npz")   # or a .glb character
    sol = jaxface.Solver(model, jaxface.load_rig("rig.json", model.mesh)).solve(take)

The names below are imported on first use, so that ``import jaxface`` (and the command line's
help, ``info``, ``convert``, ``export`` and ``render``) does not pay for JAX and SciPy.
"""

from __future__ import annotations

import importlib

from . import _moved

__version__ = "0.4.0"

#: public name -> the module that defines it (a module itself where the value is None)
_LAZY = {
    "FileFormatError": "errors", "JaxfaceError": "errors", "RigError": "errors",
    "SingularSystemError": "errors", "open_result": "io.h5", "load_take": "io.takes",
    "load_curves": "io.curves",
    "KERNELS": "deform.kernels", "get_kernel": "deform.kernels", "Mesh": "face.mesh",
    "load_mesh": "face.mesh", "one_ring_adjacency": "face.mesh",
    "available_methods": "deform.methods", "muscle_weights": "deform.methods.onering",
    "ring_average": "deform.methods.onering", "LinearMuscle": "face.muscle",
    "Reconstructor": "deform.reconstructor", "build_rbf": "deform.rbf",
    "rbf_operator": "deform.rbf", "Rig": "face.rig", "load_rig": "face.rig",
    "Take": "capture.take", "synth": "datasets.synth", "Solver": "solve.solver",
    "BlendshapeModel": "solve.blendshapes", "load_blendshapes": "solve.blendshapes",
}
_ATTR = {"available_methods": "available"}
#: the stages, imported on first use too (``jaxface.capture.take`` after ``import jaxface``)
_PACKAGES = ("utils", "capture", "face", "datasets", "io", "deform", "solve", "evaluate", "viz",
             "batch", "commands")

__all__ = sorted([*_LAZY, "__version__"])

_moved.install()  # the 0.3 module paths keep importing, with a DeprecationWarning


def __getattr__(name: str):
    if name in _PACKAGES:
        return importlib.import_module(f".{name}", __name__)
    if name not in _LAZY:
        raise AttributeError(f"module 'jaxface' has no attribute {name!r}")
    where = _LAZY[name]
    module = importlib.import_module(f".{where}", __name__)
    value = module if name == "synth" else getattr(module, _ATTR.get(name, name))
    globals()[name] = value
    return value


def __dir__():
    return __all__
