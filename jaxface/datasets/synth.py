"""The embedded default: a procedural face, marker rig and take with dense ground truth.

Nothing here reads a file. The face (centimetres, Y up, looking toward +Z, actor's left = +X) is a
height field over an oval with two eye openings and an open mouth slit, so the upper and lower
lips are not connected. The ground truth motion is a jaw rotation about a hinge axis for the lower
face, smiles and brow raises made with Waters linear muscles, and blinks. The take holds the
truth at ~60 marker vertices, moved into a capture space (millimetres, a fixed rigid offset) with
a little noise, like an optical system would deliver it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..capture.take import Take
from ..face.mesh import Mesh
from ..face.muscle import LinearMuscle
from ..face.rig import Rig

MOUTH_Y = -4.5
MOUTH_HALF_WIDTH = 2.5
MOUTH_HALF_HEIGHT = 0.22
EYE_Y = 2.5
EYE_X = 3.0


def _height(x, y):
    z = 8.0 * np.sqrt(np.clip(1.0 - (x / 9.5) ** 2 - (y / 14.0) ** 2, 0.0, None))
    z += 2.0 * np.exp(-((x / 0.9) ** 2) - ((y + 0.3) / 2.0) ** 2) * (y < 2.5)
    z -= 0.7 * np.exp(-(((np.abs(x) - EYE_X) / 1.6) ** 2) - ((y - EYE_Y) / 0.9) ** 2)
    z += 0.45 * np.exp(-((x / 2.6) ** 2) - ((y - MOUTH_Y) / 0.6) ** 2)
    z += 0.4 * np.exp(-((x / 2.0) ** 2) - ((y + 8.3) / 1.2) ** 2)
    z += 0.3 * np.exp(-(((np.abs(x) - 4.3) / 1.3) ** 2) - ((y + 0.2) / 1.3) ** 2)
    return z


def _in_holes(x, y, mouth_slit=True):
    eyes = ((np.abs(x) - EYE_X) / 1.3) ** 2 + ((y - EYE_Y) / 0.45) ** 2 < 1.0
    mouth = (x / MOUTH_HALF_WIDTH) ** 2 + ((y - MOUTH_Y) / MOUTH_HALF_HEIGHT) ** 2 < 1.0
    return eyes | (mouth & mouth_slit)


def procedural_face(spacing: float = 0.3, mouth_slit: bool = True) -> Mesh:
    """A quad face mesh (~3,000 vertices at the default spacing) with a smooth outline, elliptic
    eye openings and a mouth slit
    (``mouth_slit=False``: lips connected in topology, as on many production meshes)."""
    xs = np.arange(-8.0, 8.0 + 1e-9, spacing)
    ys = np.arange(-11.0, 11.0 + 1e-9, spacing)
    # put the mouth line between two rows of vertices
    ys = ys + (MOUTH_Y - ys[np.argmin(np.abs(ys - MOUTH_Y))]) + spacing / 2
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    nx, ny = xs.size, ys.size
    inside = (X / 8.0) ** 2 + (Y / 11.0) ** 2 <= 1.0
    vid = np.arange(nx * ny).reshape(ny, nx)
    quads = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            if not inside[j : j + 2, i : i + 2].all():
                continue
            cx, cy = X[j, i] + spacing / 2, Y[j, i] + spacing / 2
            if _in_holes(cx, cy, mouth_slit):
                continue
            # counter-clockwise seen from +Z
            quads.append([vid[j, i], vid[j, i + 1], vid[j + 1, i + 1], vid[j + 1, i]])
    quads = _open_eye_corners(np.asarray(quads), X.ravel(), Y.ravel())
    used = np.unique(quads)
    remap = -np.ones(nx * ny, np.int64)
    remap[used] = np.arange(used.size)
    px, py = X.ravel()[used], Y.ravel()[used]
    px, py = _smooth_borders(px, py, remap[quads])
    verts = np.stack([px, py, _height(px, py)], axis=1)
    return Mesh(verts, remap[quads])


#: the face's outline and eye openings: (centre x, centre y, half width, half height)
_OUTLINE = (0.0, 0.0, 8.0, 11.0)
_EYES = ((EYE_X, EYE_Y, 1.3, 0.45), (-EYE_X, EYE_Y, 1.3, 0.45))


def _open_eye_corners(quads, x, y):
    """Without the quads that have three corners on an eye opening: on the curved opening such
    a quad would fold (its middle corner pushed in past the others)."""
    from ..face.mesh import boundary_loops

    while True:
        loops = boundary_loops(quads, x.size)
        eye = np.zeros(x.size, bool)
        for lp in loops[1:]:
            if abs(y[lp].mean() - EYE_Y) < abs(y[lp].mean() - MOUTH_Y):
                eye[lp] = True
        corner = eye[quads].sum(1) >= 3
        if not corner.any():
            return quads
        quads = quads[~corner]


def _on_ellipse(x, y, ex, ey, a, b):
    """A closed loop of points moved onto the ellipse, evenly spaced along it in the loop's
    order, starting where its first point's ray meets it (radial moves alone bunch points
    where the curve is flat against the grid)."""
    t = np.linspace(0.0, 2 * np.pi, 4097)
    cx, cy = ex + a * np.cos(t), ey + b * np.sin(t)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(cx), np.diff(cy)))])
    th = np.unwrap(np.arctan2((y - ey) / b, (x - ex) / a))
    sign = 1.0 if th[-1] > th[0] else -1.0  # the loop's direction around the centre
    start = np.interp(th[0] % (2 * np.pi), t, s)
    at = (start + sign * s[-1] * np.arange(len(x)) / len(x)) % s[-1]
    tt = np.interp(at, s, t)
    return ex + a * np.cos(tt), ey + b * np.sin(tt)


def _smooth_borders(px, py, quads):
    """The grid's staircase borders moved onto the curves they approximate: each vertex of the
    outer border and of an eye opening slid along the ray from the curve's centre onto the
    ellipse (the mouth slit, one cell high, stays as cut)."""
    from ..face.mesh import boundary_loops

    px, py = px.copy(), py.copy()
    loops = boundary_loops(quads, px.size)  # longest first: the outline
    moved: list[int] = []
    for k, loop in enumerate(loops):
        cx, cy = px[loop].mean(), py[loop].mean()
        if k > 0 and abs(cy - MOUTH_Y) < abs(cy - EYE_Y):
            continue  # the mouth slit
        shape = _OUTLINE if k == 0 else min(_EYES, key=lambda e: abs(e[0] - cx))
        px[loop], py[loop] = _on_ellipse(px[loop], py[loop], *shape)
        moved.extend(loop.tolist())
    # the four rows inside a moved border relaxed towards their neighbours' mean, so that no
    # quad by a moved corner is left folded
    from ..face.mesh import one_ring_adjacency

    A = one_ring_adjacency(quads, px.size).astype(bool).astype(float)
    fixed = np.zeros(px.size, bool)
    fixed[np.concatenate(loops)] = True
    near = np.zeros(px.size, bool)
    near[moved] = True
    for _ in range(4):
        near |= (A @ near.astype(float)) > 0
    free = near & ~fixed
    deg = np.asarray(A.sum(1)).ravel()
    for _ in range(60):
        mx, my = (A @ px) / deg, (A @ py) / deg
        px[free] = 0.5 * px[free] + 0.5 * mx[free]
        py[free] = 0.5 * py[free] + 0.5 * my[free]
    return px, py


#: marker name -> (x, y, side) on the face; side +1 / -1 picks a vertex above / below the mouth
MARKER_LAYOUT: dict[str, tuple[float, float, int]] = {}


def _add(name, x, y, side=0, mirror=True):
    if mirror and x != 0:
        MARKER_LAYOUT[name + "_L"] = (abs(x), y, side)
        MARKER_LAYOUT[name + "_R"] = (-abs(x), y, side)
    else:
        MARKER_LAYOUT[name] = (x, y, side)


_add("ForeHead_M", 0, 8.3)
_add("ForeHead", 3.0, 7.8)
_add("ForeHead2", 5.3, 6.3)
_add("ForeHeadIn", 1.5, 6.6)
_add("BrowIn", 1.3, 4.3)
_add("BrowMid", 3.0, 4.8)
_add("BrowOut", 4.8, 4.3)
_add("EyeUp", 3.0, 3.2)
_add("EyeDown", 3.0, 1.8)
_add("EyeIn", 1.4, 2.5)
_add("EyeOut", 4.6, 2.5)
_add("NoseBridge", 0, 2.5)
_add("NoseTip", 0, -0.5)
_add("Nostril", 1.3, -1.8)
_add("CheekUp", 4.0, 0.0)
_add("CheekIn", 2.5, -1.0)
_add("CheekMid", 5.0, -2.5)
_add("CheekLow", 4.5, -5.2)
_add("Cheekbone", 6.2, 1.0)
_add("Nasolabial", 2.9, -3.0)
_add("Philtrum", 0, -3.1)
_add("UpperLip_M", 0, -4.1, +1)
_add("UpperLip1", 0.9, -4.15, +1)
_add("UpperLip2", 1.8, -4.3, +1)
_add("MouthCorner", 2.65, -4.5)
_add("LowerLip_M", 0, -4.9, -1)
_add("LowerLip1", 0.9, -4.85, -1)
_add("LowerLip2", 1.8, -4.7, -1)
_add("Chin_M", 0, -8.4)
_add("ChinUp", 0, -6.4)
_add("Chin", 2.0, -7.9)
_add("Jaw1", 5.4, -6.6)
_add("Jaw2", 6.6, -3.6)
_add("Temple", 7.0, 3.0)

LOWER_LIP_MARKERS = ("LowerLip_M", "LowerLip1_L", "LowerLip1_R", "LowerLip2_L", "LowerLip2_R")
UPPER_LIP_MARKERS = ("UpperLip_M", "UpperLip1_L", "UpperLip1_R", "UpperLip2_L", "UpperLip2_R")

#: the paper's default divisions for the demo rig: the lower lip driven by the lower-lip, mouth
#: corner and chin markers only; the eyes and the upper face by all markers
DEMO_REGIONS = {
    "lower_lip": {"markers": [*LOWER_LIP_MARKERS, "MouthCorner_L", "MouthCorner_R", "ChinUp",
                              "Chin_M", "Chin_L", "Chin_R"],
                  "around": list(LOWER_LIP_MARKERS)},
    "left_eye": {"markers": "all", "around": ["EyeUp_L", "EyeDown_L", "EyeIn_L", "EyeOut_L"]},
    "right_eye": {"markers": "all", "around": ["EyeUp_R", "EyeDown_R", "EyeIn_R", "EyeOut_R"]},
    "upper_face": {"markers": "all"},
}


def procedural_rig(mesh: Mesh) -> Rig:
    """60 markers on vertices of :func:`procedural_face`, upper and lower lip contours included."""
    V = mesh.vertices
    names, idx = [], []
    for name, (x, y, side) in MARKER_LAYOUT.items():
        d = (V[:, 0] - x) ** 2 + (V[:, 1] - y) ** 2
        if side > 0:
            d = np.where(V[:, 1] > MOUTH_Y, d, np.inf)
        elif side < 0:
            d = np.where(V[:, 1] < MOUTH_Y, d, np.inf)
        names.append(name)
        idx.append(int(np.argmin(d)))
    return Rig(tuple(names), np.asarray(idx), units="cm", regions=DEMO_REGIONS)


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass(frozen=True)
class FaceMotion:
    """Dense procedural expressions of the procedural face (all in mesh units)."""

    rest: np.ndarray
    jaw_weight: np.ndarray  # (V,)
    hinge: np.ndarray  # (3,) a point on the hinge axis (axis = X)
    smile: np.ndarray  # (V,3) per unit contraction, both sides
    brow: np.ndarray
    blink: np.ndarray

    @classmethod
    def build(cls, mesh: Mesh) -> FaceMotion:
        X = mesh.vertices
        x, y = X[:, 0], X[:, 1]
        width = 0.3 + 2.7 * _smoothstep((np.abs(x) - 2.2) / 2.0)
        lower = _smoothstep(0.5 + (MOUTH_Y - y) / width)
        lateral = 1.0 - _smoothstep((np.abs(x) - 5.0) / 2.5)
        jaw_w = lower * lateral
        smile = np.zeros_like(X)
        brow = np.zeros_like(X)
        for s in (1.0, -1.0):
            corner = np.array([s * 2.6, MOUTH_Y, _height(2.6, MOUTH_Y)])
            bone = np.array([s * 6.0, 1.5, _height(6.0, 1.5) - 1.0])
            m = LinearMuscle(bone, corner, np.deg2rad(35), rf=np.linalg.norm(corner - bone) + 2.5)
            smile += m.displacement(X)
            skin = np.array([s * 2.8, 4.6, _height(2.8, 4.6)])
            bone = np.array([s * 2.5, 9.5, _height(2.5, 9.5) - 0.5])
            m = LinearMuscle(bone, skin, np.deg2rad(40), rf=np.linalg.norm(skin - bone) + 2.0)
            brow += m.displacement(X)
        f = np.clip(1.0 - ((np.abs(x) - EYE_X) / 2.0) ** 2 - ((y - EYE_Y) / 1.4) ** 2, 0, None)
        f = f * (y > EYE_Y)
        blink = np.zeros_like(X)
        blink[:, 1] = -0.45 * f
        return cls(X.copy(), jaw_w, np.array([0.0, 1.0, -6.0]), smile, brow, blink)

    def pose(self, jaw_deg=0.0, smile=0.0, brow=0.0, blink=0.0) -> np.ndarray:
        """Vertices (V,3) of one expression: jaw opening in degrees, muscle contractions in cm."""
        X = self.rest
        th = np.deg2rad(jaw_deg) * self.jaw_weight
        c, s = np.cos(th), np.sin(th)
        d = X - self.hinge
        # rotate about the X axis: chin goes down and back for positive jaw_deg
        ny = c * d[:, 1] - s * d[:, 2]
        nz = s * d[:, 1] + c * d[:, 2]
        P = np.stack([X[:, 0], ny + self.hinge[1], nz + self.hinge[2]], axis=1)
        return P + smile * self.smile + brow * self.brow + blink * self.blink


def performance_curves(n_frames: int, fps: float) -> dict[str, np.ndarray]:
    """Smooth weight curves: jaw opening (deg), smile, brow raise (cm), blinks."""
    t = np.arange(n_frames) / fps
    T = max(n_frames / fps, 1e-9)
    u = t / T
    jaw = 14.0 * np.sin(np.pi * np.clip(u / 0.45, 0, 1)) ** 2
    smile = 1.0 * np.sin(np.pi * np.clip((u - 0.35) / 0.4, 0, 1)) ** 2
    brow = 0.6 * np.sin(np.pi * np.clip((u - 0.6) / 0.35, 0, 1)) ** 2
    blink = np.exp(-(((t - 0.55 * T) / 0.08) ** 2)) + np.exp(-(((t - 0.85 * T) / 0.08) ** 2))
    return {"jaw_deg": jaw, "smile": smile, "brow": brow, "blink": blink}


#: capture space of the demo take: millimetres, rotated 12 deg about Y and offset, as a MoCap
#: volume would report the actor's head
CAPTURE_ROTATION_DEG = 12.0
CAPTURE_OFFSET_MM = np.array([140.0, 1520.0, 60.0])


def to_capture(points_cm: np.ndarray) -> np.ndarray:
    a = np.deg2rad(CAPTURE_ROTATION_DEG)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return points_cm * 10.0 @ R.T + CAPTURE_OFFSET_MM


@dataclass(frozen=True)
class DemoScene:
    mesh: Mesh
    rig: Rig
    take: Take
    truth_curves: dict[str, np.ndarray]
    motion: FaceMotion

    def truth(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Dense ground-truth vertices (T,V,3) float32 for frames [start, stop)."""
        stop = self.take.n_frames if stop is None else stop
        c = self.truth_curves
        return np.stack(
            [
                self.motion.pose(c["jaw_deg"][t], c["smile"][t], c["brow"][t], c["blink"][t])
                for t in range(start, stop)
            ]
        ).astype(np.float32)


def demo_scene(
    n_frames: int = 300,
    fps: float = 60.0,
    noise_mm: float = 0.1,
    seed: int = 0,
    spacing: float = 0.3,
    capture_space: bool = True,
) -> DemoScene:
    """The procedural face, its rig, and a take of ``n_frames`` with dense ground truth."""
    mesh = procedural_face(spacing)
    rig = procedural_rig(mesh)
    motion = FaceMotion.build(mesh)
    curves = performance_curves(n_frames, fps)
    cp = rig.control_points(mesh.vertices)
    idx = rig.marker_vertices[:, 0]
    rng = np.random.default_rng(seed)
    marks = np.empty((n_frames, rig.n_markers, 3))
    for t in range(n_frames):
        P = motion.pose(curves["jaw_deg"][t], curves["smile"][t], curves["brow"][t],
                        curves["blink"][t])
        marks[t] = P[idx]
    del cp
    if capture_space:
        marks = to_capture(marks.reshape(-1, 3)).reshape(marks.shape)
        units = "mm"
        noise = noise_mm
    else:
        units = "cm"
        noise = noise_mm / 10.0
    if noise > 0:
        marks = marks + rng.normal(0.0, noise, marks.shape)
    take = Take(marks.astype(np.float32), rig.marker_names, fps, units, {"source": "demo"})
    return DemoScene(mesh, rig, take, curves, motion)
