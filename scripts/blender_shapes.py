"""Run inside Blender (headless): import a jaxface glTF of a blendshape solve and print its
shape keys' animated values, to check that a rig in Blender gets the named curves.

    env -i PATH=/usr/bin:/bin HOME="$HOME" blender -b --factory-startup --python-exit-code 1 \\
        --python scripts/blender_shapes.py -- SOLVE.glb FRAMES

FRAMES: comma-separated take frames (from 0). Prints ``KEY NAME FRAME VALUE`` for every shape
key but the basis and every frame, after scripts/blender_import.py has set the scene to the
take's rate and range. Exits non-zero when the file has no shape keys or no animation.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import blender_import  # noqa: E402
import bpy  # noqa: E402

argv = sys.argv[sys.argv.index("--") + 1 :]
path, frames_s = argv
frames = [int(f) for f in frames_s.split(",")]
for o in list(bpy.data.objects):
    bpy.data.objects.remove(o, do_unlink=True)
obj, n, fps = blender_import.import_gltf(path)
sk = obj.data.shape_keys
if sk is None or sk.animation_data is None:
    print("no shape keys or no animation")
    sys.exit(1)
scene = bpy.context.scene
print(f"scene {scene.render.fps / scene.render.fps_base:g} fps, frames "
      f"{scene.frame_start}-{scene.frame_end}, {len(sk.key_blocks) - 1} shape keys")
for f in frames:
    scene.frame_set(f)
    for kb in sk.key_blocks[1:]:
        print(f"KEY {kb.name} {f} {kb.value:.6f}")
