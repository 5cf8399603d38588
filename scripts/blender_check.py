"""Run inside Blender (headless) to check jaxface exports against the result they came from.

    env -i PATH=/usr/bin:/bin HOME="$HOME" blender -b --factory-startup --python-exit-code 1 \\
        --python scripts/blender_check.py -- MESH.obj CACHE.pc2 CACHE.mdd TAKE.glb EXPECTED.npy \\
        FRAMES FPS

EXPECTED.f32: raw little-endian float32 (K, V, 3), the result's vertices at the frames FRAMES
(comma-separated 0-based frame indices), in the exported vertex order and axis convention (Y up
as stored). Pure Python (Blender's bundled Python may lack numpy).
Imports the OBJ with axes kept, reads the PC2 then the MDD through a Mesh Cache modifier, and
imports the glTF with its shape-key animation; compares every vertex at every sampled frame and
exits non-zero when any differs by more than 1e-5 mesh units.
"""

import sys
from array import array

import bpy

argv = sys.argv[sys.argv.index("--") + 1 :]
obj_path, pc2_path, mdd_path, glb_path, exp_path, frames_s, fps_s = argv
frames = [int(f) for f in frames_s.split(",")]
fps = float(fps_s)
raw = array("f")
with open(exp_path, "rb") as fh:
    raw.frombytes(fh.read())
if sys.byteorder != "little":
    raw.byteswap()
K = len(frames)
NV = len(raw) // (3 * K)
expected = [raw[k * NV * 3 : (k + 1) * NV * 3] for k in range(K)]
TOL = 1e-5  # caches: Blender reads the float32 values back bit for bit
# shape keys: Blender sums 3M+1 weighted keys in float32, ~1e-5 of rounding on a 20 cm face
TOL_GLTF = 5e-5
failures = []

for o in list(bpy.data.objects):
    bpy.data.objects.remove(o, do_unlink=True)
scene = bpy.context.scene
scene.render.fps = int(round(fps))
scene.render.fps_base = scene.render.fps / fps


def coords(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    a = array("f", [0.0]) * (len(me.vertices) * 3)
    me.vertices.foreach_get("co", a)
    ev.to_mesh_clear()
    return a


def maxdiff(a, b):
    return max(abs(x - y) for x, y in zip(a, b, strict=True))


def yup(a):
    """Blender (Z up) -> glTF/jaxface (Y up): (x, y, z) -> (x, z, -y)."""
    out = array("f", a)
    out[1::3], out[2::3] = a[2::3], array("f", (-v for v in a[1::3]))
    return out


bpy.ops.wm.obj_import(filepath=obj_path, forward_axis="Y", up_axis="Z")
obj = [o for o in bpy.context.scene.objects if o.type == "MESH"][-1]
rest = coords(obj)
print(f"OBJ: {len(rest) // 3} vertices (expected {NV})")
if len(rest) != 3 * NV:
    failures.append(f"OBJ vertex count {len(rest) // 3} != {NV}")

mod = obj.modifiers.new("cache", "MESH_CACHE")
for fmt, path in (("PC2", pc2_path), ("MDD", mdd_path)):
    mod.cache_format = fmt
    mod.filepath = path
    mod.frame_start = 0.0
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    worst = 0.0
    for k, f in enumerate(frames):
        scene.frame_set(f)
        got = coords(obj)
        if len(got) != len(expected[k]):
            failures.append(f"{fmt}: frame {f} has {len(got) // 3} vertices")
            break
        worst = max(worst, maxdiff(got, expected[k]))
    print(f"{fmt}: max |blender - jaxface| over {len(frames)} frames = {worst:.3g}")
    if worst > TOL:
        failures.append(f"{fmt}: max error {worst:.3g} > {TOL}")
obj.modifiers.remove(mod)

try:
    # Blender 3.4's glTF add-on still uses np.bool, which Debian 12's numpy 1.24 removed
    import numpy

    if not hasattr(numpy, "bool"):
        numpy.bool = bool
except ImportError:
    failures.append("glTF: Blender's glTF importer needs numpy (apt-get install python3-numpy)")
bpy.ops.import_scene.gltf(filepath=glb_path)
g = [o for o in bpy.context.selected_objects if o.type == "MESH"][0]
keys = g.data.shape_keys.key_blocks if g.data.shape_keys else []
print(f"glTF: {len(g.data.vertices)} vertices, {max(0, len(keys) - 1)} shape keys, "
      f"animation: {bool(g.data.shape_keys and g.data.shape_keys.animation_data)}")
best = None
for offset in (0, 1):  # the importer may start the animation at frame 0 or 1
    worst = 0.0
    for k, f in enumerate(frames):
        scene.frame_set(f + offset)
        got = coords(g)
        if len(got) != len(expected[k]):
            worst = float("inf")
            break
        # glTF is Y up, Blender Z up: the importer maps (x, y, z) -> (x, -z, y)
        worst = max(worst, maxdiff(yup(got), expected[k]))
    if best is None or worst < best[0]:
        best = (worst, offset)
print(f"glTF shape keys: max |blender - jaxface| = {best[0]:.3g} (frame offset {best[1]})")
if best[0] > TOL_GLTF:
    failures.append(f"glTF: max error {best[0]:.3g} > {TOL_GLTF}")

if failures:
    print("BLENDER CHECK FAILED: " + "; ".join(failures))
    sys.exit(1)
print("BLENDER CHECK OK")
