"""Synthetic takes with dense ground truth from a blendshape model (``jaxface synth``).

A dense animation is ``neutral + sum_k w_k(t) deltas[k]``. Weight curves come from keyframes
(``CURVES.json``) interpolated with a monotone cubic (PCHIP: smooth, no overshoot), or from the
presets ``each`` (every expression ramps 0 -> 1 -> 0 alone) and ``performance`` (a mixed take).
Markers are the truth at the layout's anchors, moved into capture millimetres with optional
noise, rigid head motion and random drop-outs (NaN).

CURVES.json::

    {"fps": 60, "duration": 4.0,
     "curves": {"jawOpen": [[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]], "mouthSmile_L": [...]}}
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from ..capture.take import Take
from ..errors import JaxfaceError
from ..face.mesh import Mesh
from ..face.rig import Rig
from ..units import scale_factor

#: the expression groups of the presets (names absent from a model are skipped)
PRESET_GROUPS: dict[str, tuple[str, ...]] = {
    "jawOpen": ("jawOpen",),
    "smile": ("mouthSmile_L", "mouthSmile_R"),
    "blink": ("eyeBlink_L", "eyeBlink_R"),
    "browInnerUp": ("browInnerUp_L", "browInnerUp_R"),
    "mouthPucker": ("mouthPucker",),
    "mouthFunnel": ("mouthFunnel",),
    "cheekPuff": ("cheekPuff_L", "cheekPuff_R"),
}


@dataclass(frozen=True, eq=False)
class BlendshapeModel:
    mesh: Mesh
    deltas: np.ndarray  # (K, V, 3) float32
    names: tuple[str, ...]
    units: str = "cm"
    #: (K, 2) weight bounds of each shape (None: [0, 1])
    ranges: np.ndarray | None = None
    #: where it was read from (recorded in a solve's params)
    source: str = ""

    def __post_init__(self):
        d = np.asarray(self.deltas, np.float32)
        if d.ndim != 3 or d.shape[1:] != (self.mesh.n_vertices, 3):
            raise JaxfaceError(
                f"deltas: expected shape (K, {self.mesh.n_vertices}, 3), got {d.shape}"
            )
        if len(self.names) != d.shape[0]:
            raise JaxfaceError(f"names: expected {d.shape[0]} names, got {len(self.names)}")
        names = tuple(str(n) for n in self.names)
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise JaxfaceError(f"names: duplicate shape names {dup}")
        if not np.isfinite(d).all():
            raise JaxfaceError("deltas: expected finite numbers, got NaN or inf")
        if self.ranges is not None:
            r = np.asarray(self.ranges, np.float64)
            if r.shape != (d.shape[0], 2) or not np.isfinite(r).all() or (r[:, 0] > r[:, 1]).any():
                raise JaxfaceError(f"ranges: expected ({d.shape[0]}, 2) finite [lo, hi] with "
                                   f"lo <= hi, got {r.shape}")
            object.__setattr__(self, "ranges", r)
        object.__setattr__(self, "deltas", d)
        object.__setattr__(self, "names", names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise JaxfaceError(f"blendshapes: no shape named {name!r}") from None

    def subset(self, names) -> BlendshapeModel:
        """The model with only ``names`` (in that order)."""
        idx = [self.index(n) for n in names]
        return BlendshapeModel(self.mesh, self.deltas[idx], tuple(self.names[i] for i in idx),
                               self.units, None if self.ranges is None else self.ranges[idx],
                               self.source)

    def without(self, names) -> BlendshapeModel:
        """The model less ``names`` (names it does not have are ignored)."""
        drop = set(names)
        return self.subset([n for n in self.names if n not in drop])

    def frames(self, weights: np.ndarray, start: int = 0, stop: int | None = None):
        """Dense vertices (n, V, 3) float32 for weight rows [start, stop) of (T, K) weights."""
        w = np.asarray(weights, np.float32)[start:stop]
        X = self.mesh.vertices.astype(np.float32)
        flat = self.deltas.reshape(self.deltas.shape[0], -1)
        return (X.reshape(1, -1) + w @ flat).reshape(w.shape[0], -1, 3)


def load_blendshapes(path: str | os.PathLike, *, full_mesh: bool = False,
                     n_vertices: int | None = None) -> BlendshapeModel:
    """Read a blendshape model: an ICT-style ``.npz`` (neutral, deltas, names, faces; optional
    face region sizes and ``ranges`` (K, 2)), a glTF 2.0 character (``.glb``/``.gltf``) with
    named morph targets (:func:`jaxface.io.gltf.read_morph_targets`), or ``"demo"`` for the
    procedural face with its four expressions as linear shapes.

    ``n_vertices``: the vertex count of the mesh the model must fit (an ICT npz then picks its
    face region or its whole head to match)."""
    if str(path) == "demo":
        return demo_blendshapes()
    path = os.fspath(path)
    if not os.path.exists(path):
        raise JaxfaceError(f"blendshapes: file not found: {path}")
    if path.lower().endswith((".glb", ".gltf")):
        from ..io.gltf import read_morph_targets

        mesh, deltas, names, units, ranges = read_morph_targets(path)
        model = BlendshapeModel(mesh, deltas, names, units, ranges, path)
        if n_vertices is not None and n_vertices != mesh.n_vertices:
            raise JaxfaceError(f"blendshapes: {path} has {mesh.n_vertices} vertices, the mesh "
                               f"{n_vertices}")
        return model
    try:
        d = np.load(path, allow_pickle=False)
        neutral, deltas, names, faces = d["neutral"], d["deltas"], d["names"], d["faces"]
    except (OSError, ValueError, KeyError) as exc:
        raise JaxfaceError(
            f"blendshapes: {path} is not an .npz with neutral, deltas, names, faces ({exc})"
        ) from None
    nv, nf = neutral.shape[0], faces.shape[0]
    region = ("face_region_nverts" in d and "face_region_nfaces" in d)
    if n_vertices is not None:
        if n_vertices == nv:
            pass
        elif region and n_vertices == int(d["face_region_nverts"]):
            nv, nf = int(d["face_region_nverts"]), int(d["face_region_nfaces"])
        else:
            sub = f" (its face region {int(d['face_region_nverts'])})" if region else ""
            raise JaxfaceError(f"blendshapes: {path} has {nv} vertices{sub}, the mesh "
                               f"{n_vertices}: the model must be of the rig's mesh")
    elif not full_mesh and region:
        nv, nf = int(d["face_region_nverts"]), int(d["face_region_nfaces"])
    units = str(d["units"]) if "units" in d else "cm"
    ranges = d["ranges"] if "ranges" in d else None
    return BlendshapeModel(Mesh(neutral[:nv], faces[:nf]), deltas[:, :nv], tuple(names), units,
                           ranges, path)


def demo_blendshapes() -> BlendshapeModel:
    from ..datasets.synth import FaceMotion, procedural_face

    mesh = procedural_face()
    m = FaceMotion.build(mesh)
    X = mesh.vertices
    deltas = np.stack([m.pose(jaw_deg=14.0) - X, m.smile, m.brow, m.blink])
    return BlendshapeModel(mesh, deltas, ("jawOpen", "smile", "browUp", "blink"), "cm",
                           source="demo")


def preset_curves(model: BlendshapeModel, preset: str, fps: float = 60.0,
                  ramp_s: float = 1.0, rest_s: float = 0.25) -> tuple[np.ndarray, list[dict]]:
    """(T, K) weights of a preset and the list of segments {name, start, peak, stop}."""
    groups = {g: tuple(n for n in ns if n in model.names) for g, ns in PRESET_GROUPS.items()}
    groups = {g: ns for g, ns in groups.items() if ns}
    if not groups:  # a model with other names: one group per shape
        groups = {n: (n,) for n in model.names}
    K = len(model.names)
    if preset == "each":
        seg = int(round(ramp_s * fps))
        rest = int(round(rest_s * fps))
        T = rest + len(groups) * (seg + rest)
        W = np.zeros((T, K), np.float32)
        segs = []
        t0 = rest
        ramp = np.sin(np.linspace(0, np.pi, seg)) ** 2
        for g, ns in groups.items():
            for n in ns:
                W[t0 : t0 + seg, model.index(n)] = ramp
            segs.append({"name": g, "start": t0, "peak": t0 + seg // 2, "stop": t0 + seg,
                         "shapes": list(ns)})
            t0 += seg + rest
        # the peak frame has weight exactly 1
        for s in segs:
            for n in groups[s["name"]]:
                W[s["peak"], model.index(n)] = 1.0
        return W, segs
    if preset == "performance":
        # starts at rest, as a take does (frame 0 is the neutral frame): rest_s at 0, then the
        # performance fades in over 0.5 s
        rest = int(round(rest_s * fps))
        T = rest + int(round(6.0 * fps))
        t = np.maximum(np.arange(T) - rest, 0) / fps
        fade = np.clip(t / 0.5, 0.0, 1.0)
        fade = fade * fade * (3 - 2 * fade)
        W = np.zeros((T, K), np.float32)
        rng = np.random.default_rng(7)
        for i, (_g, ns) in enumerate(groups.items()):
            c = 0.5 + 5.0 * (i + 0.5) / len(groups)
            a = 0.8 * np.exp(-(((t - c) / 0.6) ** 2)) + 0.2 * rng.uniform() * (
                1 + np.sin(2 * np.pi * 0.4 * t + i))
            for n in ns:
                W[:, model.index(n)] = np.clip(a * fade, 0, 1)
        return W, [{"name": "performance", "start": 0, "peak": int(np.argmax(W.sum(1))),
                    "stop": T, "shapes": []}]
    raise JaxfaceError(f"curves: unknown preset {preset!r}; expected 'each' or 'performance'")


def curves_from_json(model: BlendshapeModel, spec: dict, fps: float | None = None):
    """(T, K) weights from keyframes ``{"fps", "duration", "curves": {name: [[t, w], ...]}}``."""
    if not isinstance(spec, dict) or not isinstance(spec.get("curves"), dict):
        raise JaxfaceError("curves: expected {\"curves\": {name: [[time_s, weight], ...]}}")
    fps = float(spec.get("fps", fps or 60.0))
    keys = {}
    for name, kf in spec["curves"].items():
        model.index(name)
        a = np.asarray(kf, np.float64)
        if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] < 1:
            raise JaxfaceError(f"curves: {name!r} needs a list of [time_s, weight] pairs")
        if np.any(np.diff(a[:, 0]) <= 0):
            raise JaxfaceError(f"curves: {name!r} keyframe times must increase")
        keys[name] = a
    dur = float(spec.get("duration", max(a[-1, 0] for a in keys.values())))
    T = max(1, int(round(dur * fps)) + 1)
    t = np.arange(T) / fps
    W = np.zeros((T, len(model.names)), np.float32)
    for name, a in keys.items():
        if a.shape[0] == 1:
            W[:, model.index(name)] = a[0, 1]
        else:
            tt = np.clip(t, a[0, 0], a[-1, 0])
            W[:, model.index(name)] = PchipInterpolator(a[:, 0], a[:, 1])(tt)
    return W, [{"name": "curves", "start": 0, "peak": int(np.argmax(np.abs(W).sum(1))),
                "stop": T, "shapes": list(keys)}], fps


def head_motion(T: int, deg: float, mm: float, fps: float, seed: int):
    """Smooth random rigid motion: rotations (T,3,3) within ``deg`` and translations (T,3) within
    ``mm`` (frame 0 is the identity)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / fps
    ph = rng.uniform(0, 2 * np.pi, (2, 3))
    fr = rng.uniform(0.1, 0.5, (2, 3))
    ang = deg * (np.sin(2 * np.pi * fr[0] * t[:, None] + ph[0]) - np.sin(ph[0])) / 2
    tr = mm * (np.sin(2 * np.pi * fr[1] * t[:, None] + ph[1]) - np.sin(ph[1])) / 2
    R = Rotation.from_euler("xyz", ang, degrees=True).as_matrix()
    return R, tr


@dataclass(frozen=True, eq=False)
class SynthTake:
    take: Take
    weights: np.ndarray
    segments: list
    rotation: np.ndarray | None
    translation: np.ndarray | None


def synthesize(model: BlendshapeModel, rig: Rig, weights: np.ndarray, *, fps: float = 60.0,
               noise_mm: float = 0.0, head_deg: float = 0.0, head_mm: float = 0.0,
               drop: float = 0.0, seed: int = 0, segments=None) -> SynthTake:
    """Markers (in mm) at the rig's anchors of the dense animation, with noise, head motion and
    drop-outs. Frame 0 never drops (it is the neutral frame by default)."""
    if noise_mm < 0 or not 0 <= drop < 1:
        raise JaxfaceError(f"synth: need noise_mm >= 0 and 0 <= drop < 1, got {noise_mm}, {drop}")
    rig = rig.resolve(model.mesh.faces)
    rng = np.random.default_rng(seed)
    T = weights.shape[0]
    s = scale_factor(model.units, "mm")
    # markers are linear in the weights: anchor the deltas once
    idx, w = rig.marker_vertices, rig.marker_weights
    X = model.mesh.vertices
    C0 = np.einsum("mk,mkd->md", w, X[idx])
    Cd = np.einsum("mk,smkd->smd", w, model.deltas[:, idx].astype(np.float64))
    marks = (C0[None] + np.einsum("ts,smd->tmd", weights.astype(np.float64), Cd)) * s
    R = tr = None
    if head_deg > 0 or head_mm > 0:
        R, tr = head_motion(T, head_deg, head_mm, fps, seed + 1)
        c = C0.mean(axis=0) * s
        marks = np.einsum("tij,tmj->tmi", R, marks - c) + c + tr[:, None, :]
    if noise_mm > 0:
        marks = marks + rng.normal(0.0, noise_mm, marks.shape)
    if drop > 0:
        gone = rng.uniform(size=marks.shape[:2]) < drop
        gone[0] = False
        marks[gone] = np.nan
    take = Take(marks.astype(np.float32), rig.marker_names, fps, "mm", {"source": "synth"})
    return SynthTake(take, weights, segments or [], R, tr)


def write_truth(path, model: BlendshapeModel, st: SynthTake, rig: Rig, chunk: int = 256):
    """truth.h5: jaxface HDF5 v1 with /animation/vertices the dense truth (streamed)."""
    from ..io.h5 import ResultWriter

    rig = rig.resolve(model.mesh.faces)
    extra = {"truth/weights": st.weights.astype(np.float32),
             "truth/shape_names": np.array(model.names, dtype=object).astype("S")}
    if st.rotation is not None:
        extra["take/head_rotation"] = st.rotation.astype(np.float32)
        extra["take/head_translation"] = (st.translation / scale_factor(model.units, "mm")
                                          ).astype(np.float32)
    T = st.weights.shape[0]
    with ResultWriter(path, rest_vertices=model.mesh.vertices, faces=model.mesh.faces,
                      n_frames=T, units=model.units, fps=st.take.fps, take=st.take,
                      control_points=rig.control_points(model.mesh.vertices),
                      attrs={"method": "truth", "kernel": "",
                             "params": {"segments": st.segments}}, extra=extra) as w:
        for s in range(0, T, chunk):
            w.write(s, model.frames(st.weights, s, s + chunk))


def load_curves_arg(model, arg: str, fps: float):
    if arg.startswith("preset:") or arg in ("each", "performance"):
        W, segs = preset_curves(model, arg.split(":", 1)[-1], fps)
        return W, segs, fps
    if not os.path.exists(arg):
        raise JaxfaceError(f"curves: file not found: {arg} (or use preset:each, "
                           "preset:performance)")
    from ..utils.files import read_json

    spec = read_json(arg, "curves")
    return curves_from_json(model, spec, fps)


def model_on_mesh(blendshapes, mesh=None, full_mesh: bool = False, what: str = "mesh"):
    """The blendshape model ``blendshapes`` (see :func:`load_blendshapes`) on the mesh file
    ``mesh`` when given: the model must have its vertices (one vertex order for the rig, the
    mesh and the model); the mesh's topology and vertices are used."""
    from ..face.mesh import load_mesh

    if not mesh:
        return load_blendshapes(blendshapes, full_mesh=full_mesh)
    m = load_mesh(mesh)
    model = load_blendshapes(blendshapes, n_vertices=m.n_vertices)
    gap = float(np.abs(m.vertices - model.mesh.vertices).max())
    size = float(np.ptp(m.vertices, axis=0).max())
    if gap > 1e-3 * size:
        raise JaxfaceError(f"{what}: its vertices are not the model's neutral (up to "
                           f"{gap:.3g} apart, {gap / size:.1%} of the mesh); the rig, mesh "
                           "and model must share one vertex order")
    return BlendshapeModel(m, model.deltas, model.names, model.units, model.ranges,
                           model.source)
