"""jaxface: optical facial motion capture to facial mesh animation (RBF reconstruction in JAX).

    import jaxface
    mesh = jaxface.load_mesh("face.obj")
    rig  = jaxface.load_rig("rig.json")
    take = jaxface.load_take("take.trc")
    rec  = jaxface.Reconstructor(mesh, rig, method="rbf", kernel="linear")
    P    = rec.reconstruct(take)              # (T, V, 3) float32, mesh units
    rec.reconstruct_to_h5(take, "out.h5")     # streamed, same numbers
"""

__version__ = "0.2.0"

from . import synth
from .errors import FileFormatError, JaxfaceError, RigError, SingularSystemError
from .io.h5 import open_result
from .io.takes import load_take
from .kernels import KERNELS, get_kernel
from .mesh import Mesh, load_mesh, one_ring_adjacency
from .methods import available as available_methods
from .methods.onering import muscle_weights, ring_average
from .muscle import LinearMuscle
from .pipeline import Reconstructor
from .rbf import build_rbf, rbf_operator
from .rig import Rig, load_rig
from .take import Take

__all__ = [
    "FileFormatError", "JaxfaceError", "KERNELS", "LinearMuscle", "Mesh", "Reconstructor", "Rig",
    "RigError", "SingularSystemError", "Take", "__version__", "available_methods", "build_rbf",
    "get_kernel", "load_mesh", "load_rig", "load_take", "muscle_weights", "one_ring_adjacency",
    "open_result", "rbf_operator", "ring_average", "synth",
]
