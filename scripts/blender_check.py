"""Run inside Blender (headless) to check jaxface exports against the result they came from.

    env -i PATH=/usr/bin:/bin HOME="$HOME" blender -b --factory-startup --python-exit-code 1 \\
        --python scripts/blender_check.py -- MESH.obj CACHE.pc2 CACHE.mdd TAKE.glb EXPECTED.npy \\
        FRAMES FPS METRES_PER_UNIT

EXPECTED.f32: raw little-endian float32 (K, V, 3), the result's vertices at the frames FRAMES
(comma-separated 0-based frame indices), in the exported vertex order and axis convention (Y up
as stored). Pure Python (Blender's bundled Python may lack numpy).
Imports the OBJ with axes kept, reads the PC2 then the MDD through a Mesh Cache modifier, and
imports the glTF (in metres: METRES_PER_UNIT of the result's units) with its shape-key animation;
compares every vertex at every sampled frame and exits non-zero when any differs by more than
1e-5 mesh units, or when the glTF face's size in Blender is not the mesh's in metres (1 %), or
its shading is flat.
"""

import os
import sys
from array import array

import bpy

argv = sys.argv[sys.argv.index("--") + 1 :]
obj_path, pc2_path, mdd_path, glb_path, exp_path, frames_s, fps_s, m_s = argv
to_m = float(m_s)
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
        # glTF is Y up, Blender Z up: the importer maps (x, y, z) -> (x, -z, y); metres
        worst = max(worst, maxdiff(array("f", [c / to_m for c in yup(got)]), expected[k]))
    if best is None or worst < best[0]:
        best = (worst, offset)
print(f"glTF shape keys: max |blender - jaxface| = {best[0]:.3g} (frame offset {best[1]})")
# the face's size in Blender (metres) against the mesh's own (its units times METRES_PER_UNIT)
rest_g = [v.co[:] for v in g.data.vertices]
size_b = [max(p[i] for p in rest_g) - min(p[i] for p in rest_g) for i in range(3)]
e0 = expected[0]
size_m = [(max(e0[i::3]) - min(e0[i::3])) * to_m for i in range(3)]
size_m = [size_m[0], size_m[2], size_m[1]]  # Y up -> Blender's Z up
print(f"glTF size in Blender: {size_b[0]:.4f} x {size_b[1]:.4f} x {size_b[2]:.4f} m "
      f"(mesh: {size_m[0]:.4f} x {size_m[1]:.4f} x {size_m[2]:.4f} m)")
if any(abs(a - b) > 0.01 * max(b, 1e-9) for a, b in zip(size_b, size_m, strict=True)):
    failures.append(f"glTF: size {size_b} m in Blender, expected {size_m} m")
smooth = sum(p.use_smooth for p in g.data.polygons) / max(1, len(g.data.polygons))
print(f"glTF shading: {smooth:.0%} of the polygons smooth")
if smooth < 0.99:
    failures.append(f"glTF: only {smooth:.0%} of the polygons smooth-shaded (normals lost?)")
if best[0] > TOL_GLTF:
    failures.append(f"glTF: max error {best[0]:.3g} > {TOL_GLTF}")

# ------------------------------------------------------------------ scripts/blender_import.py
# what a user runs: the mesh with Blender's default axes and scaled to metres, the cache or the
# glTF at the take's rate over scene frames 0 .. T-1; positions checked in world space
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import blender_import  # noqa: E402

T = max(frames) + 1
units_m = blender_import.UNIT_M.get(blender_import.obj_units(obj_path) or "", None)
if units_m is None or abs(units_m - to_m) > 1e-12:
    failures.append(f"OBJ: the export records units worth {units_m} m, the result {to_m} m")


def world(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    M = obj.matrix_world
    out = array("f", [0.0]) * (len(me.vertices) * 3)
    for i, v in enumerate(me.vertices):
        w = M @ v.co
        out[3 * i : 3 * i + 3] = array("f", (w.x, w.y, w.z))
    ev.to_mesh_clear()
    return out


def zup_m(a):
    """jaxface (Y up, mesh units) -> Blender world (Z up, metres): (x, y, z) -> (x, -z, y)."""
    out = array("f", [c * to_m for c in a])
    y = out[1::3]
    out[1::3], out[2::3] = array("f", (-v for v in out[2::3])), y
    return out


picks = [0, len(frames) // 2, len(frames) - 1]  # frames 0, middle and last
for label, setup in (
        ("PC2 via blender_import", lambda: blender_import.import_cache(obj_path, pc2_path, fps)),
        ("MDD via blender_import", lambda: blender_import.import_cache(obj_path, mdd_path)),
        ("glTF via blender_import", lambda: blender_import.import_gltf(glb_path))):
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o, do_unlink=True)
    o, n_frames, got_fps = setup()
    sc = bpy.context.scene
    timing = (f"scene {blender_import.scene_fps(sc):.6g} fps, frames {sc.frame_start}-"
              f"{sc.frame_end}")
    if abs(blender_import.scene_fps(sc) - fps) > 1e-6 * fps or sc.frame_start != 0 or \
            sc.frame_end != T - 1 or n_frames != T:
        failures.append(f"{label}: {timing}, expected {fps:g} fps, frames 0-{T - 1}")
    worst = 0.0
    for k in picks:
        sc.frame_set(frames[k])
        worst = max(worst, maxdiff(world(o), zup_m(expected[k])))
    size = tuple(o.dimensions)
    print(f"{label}: {timing}; frames {[frames[k] for k in picks]}: max |world - expected| = "
          f"{worst:.3g} m; size {size[0]:.4f} x {size[1]:.4f} x {size[2]:.4f} m")
    if worst > 5 * TOL_GLTF * to_m:
        failures.append(f"{label}: positions off by {worst:.3g} m")

if failures:
    print("BLENDER CHECK FAILED: " + "; ".join(failures))
    sys.exit(1)
print("BLENDER CHECK OK")
