"""Shape aliases (jaxtyping) used across jaxface, in one place.

V = mesh vertices, F = faces, K = corners per face, M = markers, T = frames.
"""

from jaxtyping import Float, Int
from numpy import ndarray

Vertices = Float[ndarray, "V 3"]
Faces = Int[ndarray, "F K"]
Triangles = Int[ndarray, "F 3"]
Points = Float[ndarray, "N 3"]
Markers = Float[ndarray, "T M 3"]
Frames = Float[ndarray, "T V 3"]
Operator = Float[ndarray, "V M"]
