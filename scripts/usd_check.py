"""Check a jaxface USD export in Blender 4.2's USD importer (the PyPI ``bpy`` module).

    .ci/bpy/bin/python scripts/usd_check.py TAKE.usd EXPECTED.f32 FRAMES FPS METRES_PER_UNIT

EXPECTED.f32: raw little-endian float32 (K, V, 3), the result's vertices at the frames FRAMES
(comma-separated 0-based frame indices, the last one the take's last frame), Y up, in mesh
units. Imports the stage through scripts/blender_import.py (scene rate = the stage's
timeCodesPerSecond, importer scale = metersPerUnit) and checks the scene's rate and frame
range, the object's size in metres and every vertex at every sampled frame in world space.
Exits non-zero on any failure.
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.realpath(__file__)))
import blender_import  # noqa: E402
import bpy  # noqa: E402

usd_path, exp_path, frames_s, fps_s, m_s = sys.argv[1:6]
frames = [int(f) for f in frames_s.split(",")]
fps, to_m = float(fps_s), float(m_s)
expected = np.fromfile(exp_path, "<f4").reshape(len(frames), -1, 3)
failures = []
bpy.ops.wm.read_factory_settings(use_empty=True)
obj, T, got_fps = blender_import.import_usd(usd_path)
sc = bpy.context.scene
rate = blender_import.scene_fps(sc)
print(f"USD: Blender {bpy.app.version_string}, {len(obj.data.vertices)} vertices, scene "
      f"{rate:.6g} fps, frames {sc.frame_start}-{sc.frame_end}, modifiers "
      f"{[m.type for m in obj.modifiers]}")
if abs(rate - fps) > 1e-6 * fps or sc.frame_start != 0 or sc.frame_end != max(frames):
    failures.append(f"timing: scene {rate:g} fps, frames {sc.frame_start}-{sc.frame_end}; "
                    f"expected {fps:g} fps, frames 0-{max(frames)}")


def world(o):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = o.evaluated_get(dg)
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    M = np.array(o.matrix_world, np.float64)
    co = co.reshape(-1, 3).astype(np.float64)
    return co @ M[:3, :3].T + M[:3, 3]


worst = 0.0
for k, f in enumerate(frames):
    sc.frame_set(f)
    e = expected[k].astype(np.float64)
    want = np.stack([e[:, 0], -e[:, 2], e[:, 1]], 1) * to_m  # Y up -> Z up, metres
    got = world(obj)
    if got.shape != want.shape:
        failures.append(f"frame {f}: {got.shape[0]} vertices, expected {want.shape[0]}")
        break
    worst = max(worst, float(np.abs(got - want).max()))
sc.frame_set(frames[0])
got_size = np.ptp(world(obj), axis=0)
want_size = np.ptp(np.stack([expected[0][:, 0], -expected[0][:, 2], expected[0][:, 1]], 1)
                   * to_m, axis=0)
print(f"USD: frames {frames}: max |world - expected| = {worst:.3g} m; size "
      f"{' x '.join(f'{v:.4f}' for v in got_size)} m (mesh: "
      f"{' x '.join(f'{v:.4f}' for v in want_size)} m)")
if worst > 1e-6:
    failures.append(f"positions off by {worst:.3g} m")
if np.any(np.abs(got_size - want_size) > 0.01 * np.maximum(want_size, 1e-9)):
    failures.append(f"size {got_size} m, expected {want_size} m")
if failures:
    print("USD CHECK FAILED: " + "; ".join(failures))
    sys.exit(1)
print("USD CHECK OK")
