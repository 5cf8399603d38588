"""Set up a jaxface export in Blender with the take's speed, frame range and size.

Run by Blender (headless or not):

    blender -b --factory-startup --python-exit-code 1 --python scripts/blender_import.py -- \\
        --mesh face.obj --cache take.pc2 --fps 60 --save take.blend
    blender ... --python scripts/blender_import.py -- --mesh face.obj --cache take.mdd
    blender ... --python scripts/blender_import.py -- --gltf take.glb --save take.blend
    python scripts/blender_import.py --usd take.usd --save take.blend   # the PyPI bpy (4.2)

``--mesh`` is the rest mesh (``jaxface export R.h5 --format obj-mesh``) and ``--cache`` a PC2 or
MDD point cache of the same result; ``--gltf`` a ``.glb`` or ``.gltf`` export; ``--usd`` a USD
export (Blender 4.2 or later: Debian's Blender 3.4 is built without USD; the ``bpy`` module
from PyPI has it). The script

* imports the mesh with Blender's default axes (jaxface meshes are Y up; Blender is Z up: the
  importer turns the object) and attaches the cache through a Mesh Cache modifier, so take
  frame N plays at scene frame N;
* scales the object to metres from the units the OBJ export records (``# units cm``); a glTF
  is in metres already;
* sets the scene's frame rate to the take's (MDD, glTF and USD carry it; a PC2 does not, give
  ``--fps``), its start frame to 0 and its end frame to the take's last. For USD that means
  setting the rate before the import and passing ``metersPerUnit`` as the importer's
  ``scale``: Blender's USD importer keeps the scene's rate and ignores ``metersPerUnit``.

Functions ``import_cache`` and ``import_gltf`` are used by ``scripts/blender_check.py``.
"""

from __future__ import annotations

import json
import os
import struct
import sys

import bpy

UNIT_M = {"mm": 0.001, "cm": 0.01, "dm": 0.1, "m": 1.0, "in": 0.0254}


def set_timing(scene, fps: float, frames: int) -> None:
    """Scene rate = ``fps`` (an integer rate and a base, as Blender keeps it), frames 0 to
    ``frames - 1``."""
    scene.render.fps = max(1, int(round(fps)))
    scene.render.fps_base = scene.render.fps / float(fps)
    scene.frame_start = 0
    scene.frame_end = max(0, int(frames) - 1)
    scene.frame_set(0)


def scene_fps(scene) -> float:
    return scene.render.fps / scene.render.fps_base


def obj_units(path: str) -> str | None:
    """The units a jaxface OBJ export records in its header comments (``# units cm``)."""
    with open(path, encoding="utf-8", errors="replace") as fh:
        for _ in range(8):
            line = fh.readline()
            if not line.startswith("#"):
                break
            parts = line[1:].split()
            if len(parts) >= 2 and parts[0] == "units":
                return parts[1]
    return None


def cache_info(path: str) -> tuple[int, float | None]:
    """(frames, frames per second or None) from a PC2 or MDD header."""
    with open(path, "rb") as fh:
        head = fh.read(32)
        if head[:12] == b"POINTCACHE2\0":
            _, _, _, _, _, samples = struct.unpack("<12siiffi", head)
            return samples, None
        frames, _ = struct.unpack(">ii", head[:8])
        fh.seek(8)
        times = struct.unpack(f">{min(frames, 2)}f", fh.read(4 * min(frames, 2)))
        fps = 1.0 / (times[1] - times[0]) if frames > 1 and times[1] > times[0] else None
        return frames, fps


def import_cache(mesh_path: str, cache_path: str, fps: float | None = None):
    """Import the rest mesh and drive it by the PC2/MDD cache; returns (object, frames, fps)."""
    scene = bpy.context.scene
    frames, cache_fps = cache_info(cache_path)
    fps = fps or cache_fps
    if not fps:
        raise SystemExit(f"blender_import: {cache_path} is a PC2, which does not record the "
                         "take's frame rate: give --fps (jaxface info RESULT.h5 shows it)")
    before = set(bpy.data.objects)
    bpy.ops.wm.obj_import(filepath=mesh_path)  # Blender's defaults: -Z forward, Y up
    obj = [o for o in bpy.data.objects if o not in before and o.type == "MESH"][0]
    mod = obj.modifiers.new("jaxface take", "MESH_CACHE")
    mod.cache_format = "PC2" if cache_path.lower().endswith(".pc2") else "MDD"
    mod.filepath = os.path.abspath(cache_path)
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    mod.frame_start = 0.0  # cache frame 0 (the take's frame 0) at scene frame 0
    mod.frame_scale = 1.0
    # the cache holds the OBJ's own coordinates (Y up); the importer turns the object, not its
    # vertices, to Z up, so the cache needs no axis conversion of its own
    mod.forward_axis = "POS_Y"
    mod.up_axis = "POS_Z"
    units = obj_units(mesh_path)
    if units in UNIT_M:
        obj.scale = (UNIT_M[units],) * 3
    set_timing(scene, fps, frames)
    return obj, frames, fps


def gltf_json(path: str) -> dict:
    with open(path, "rb") as fh:
        data = fh.read()
    if data[:4] == b"glTF":
        n = struct.unpack("<I", data[12:16])[0]
        return json.loads(data[20 : 20 + n])
    return json.loads(data)


def import_gltf(path: str):
    """Import a jaxface glTF with its shape-key animation at the take's rate; returns (object,
    frames, fps)."""
    try:  # Blender 3.4's glTF add-on still uses np.bool, which numpy 1.24 removed
        import numpy

        if not hasattr(numpy, "bool"):
            numpy.bool = bool
    except ImportError:
        pass
    scene = bpy.context.scene
    extras = gltf_json(path).get("asset", {}).get("extras", {})
    fps, frames = float(extras.get("fps", 24.0)), int(extras.get("frames", 1))
    set_timing(scene, fps, frames)  # before the import: keys land on the take's frames
    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=path)
    obj = [o for o in bpy.data.objects if o not in before and o.type == "MESH"][0]
    set_timing(scene, fps, frames)
    return obj, frames, fps


def usd_timing(path: str, fps: float | None = None, metres: float | None = None):
    """(timeCodesPerSecond, metersPerUnit, start, end) of a USD stage: read with usd-core's pxr
    where it imports (the PyPI ``bpy`` beside ``usd-core``), or from the text of a ``.usda``;
    ``fps`` and ``metres`` (given) win."""
    tcps = mpu = start = end = None
    try:
        from pxr import Usd, UsdGeom

        st = Usd.Stage.Open(path)
        tcps, mpu = st.GetTimeCodesPerSecond(), UsdGeom.GetStageMetersPerUnit(st)
        start, end = st.GetStartTimeCode(), st.GetEndTimeCode()
    except ImportError:
        import re

        with open(path, "rb") as fh:
            head = fh.read(1 << 16).decode("utf-8", "replace")
        if head.startswith("#usda"):
            def num(key):
                m = re.search(key + r"\s*=\s*([-+0-9.eE]+)", head)
                return float(m.group(1)) if m else None
            tcps, mpu = num("timeCodesPerSecond"), num("metersPerUnit")
            start, end = num("startTimeCode"), num("endTimeCode")
    tcps, mpu = fps or tcps, metres or mpu
    if not tcps or not mpu:
        raise SystemExit(f"blender_import: cannot read the frame rate and scale of {path} "
                         "(install usd-core, export .usda, or give --fps and --metres)")
    return tcps, mpu, start or 0.0, end or 0.0


def import_usd(path: str, fps: float | None = None, metres: float | None = None):
    """Import a jaxface USD export (Blender 4.2+, whose importer drives the mesh by a Mesh
    Sequence Cache) at the stage's rate and scale; returns (object, frames, fps).

    Blender's USD importer sets the frame range but keeps the scene's rate (24 fps by default)
    and ignores ``metersPerUnit``: the scene rate is set to ``timeCodesPerSecond`` before the
    import (so time code N plays at scene frame N) and ``metersPerUnit`` is passed as the
    importer's ``scale``."""
    tcps, mpu, start, end = usd_timing(path, fps, metres)
    scene = bpy.context.scene
    frames = int(round(end - start)) + 1
    set_timing(scene, tcps, frames)
    before = set(bpy.data.objects)
    bpy.ops.wm.usd_import(filepath=path, scale=mpu, set_frame_range=True)
    obj = [o for o in bpy.data.objects if o not in before and o.type == "MESH"][0]
    set_timing(scene, tcps, frames)
    return obj, frames, tcps


def main(argv):
    import argparse

    ap = argparse.ArgumentParser(prog="blender_import.py")
    ap.add_argument("--mesh", help="rest mesh OBJ (jaxface export --format obj-mesh)")
    ap.add_argument("--cache", help="PC2 or MDD point cache")
    ap.add_argument("--fps", type=float, default=None, help="the take's rate (needed for PC2)")
    ap.add_argument("--gltf", help="a .glb or .gltf export instead")
    ap.add_argument("--usd", help="a .usd/.usda/.usdc export instead (Blender 4.2 or later)")
    ap.add_argument("--metres", type=float, default=None,
                    help="USD: metres per unit, where neither usd-core nor a .usda says")
    ap.add_argument("--save", default=None, help="save the scene as this .blend")
    a = ap.parse_args(argv)
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o, do_unlink=True)
    if a.usd:
        obj, frames, fps = import_usd(a.usd, a.fps, a.metres)
    elif a.gltf:
        obj, frames, fps = import_gltf(a.gltf)
    elif a.mesh and a.cache:
        obj, frames, fps = import_cache(a.mesh, a.cache, a.fps)
    else:
        ap.error("give --mesh and --cache, --gltf or --usd")
    scene = bpy.context.scene
    print(f"blender_import: {obj.name}: {len(obj.data.vertices)} vertices, {frames} frames at "
          f"{scene_fps(scene):g} fps (scene frames {scene.frame_start}-{scene.frame_end}), "
          f"{' x '.join(f'{d:.3f}' for d in obj.dimensions)} m")
    if a.save:
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(a.save))
        print(f"blender_import: saved {a.save}")


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
