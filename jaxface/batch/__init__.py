"""Capture-day batches (``jaxface batch``): manifests, one operator for many takes, resumable
outputs with checksums, per-take reports and an index. The names of 0.3's ``jaxface.batch``
module are re-exported here.

A manifest (TOML or JSON; paths relative to it) names the mesh, the rig, the method and the
takes, with their preprocessing::

    mesh = "face.obj"
    rig = "rig.json"
    method = "surface"                  # the default; any Reconstructor parameter in [params]
    takes = ["day1/*.c3d", "extra/t7.trc"]
    [params]
    far_field_mm = 60.0
    [defaults]                          # preprocessing for every take
    stabilize = "auto"
    fill = "auto"
    [overrides."t7"]                    # per take (by file stem)
    neutral_frame = 12
    frames = [0, 900]                   # frame range [start, stop) (or "0:900")
    fps = 120                           # and units = "mm": override what the file says

Take options: ``neutral_frame``, ``frames``, ``stabilize``, ``keep_head_motion``,
``stabilize_smooth_hz``, ``fill``, ``max_gap``, ``model_from``, ``filter_hz``,
``spike_speed``, ``units``, ``fps``, ``allow_rig_misfit`` and ``solve``.

**Solves.** A ``[solve]`` table solves every take to a blendshape model, as ``jaxface solve``
does (the result's ``/solve`` holds the weights), with the curves beside each result::

    [solve]
    blendshapes = "ict_face.npz"        # required: an .npz, a .glb/.gltf character, or "demo"
    full_mesh = false                   # an .npz without a mesh: its whole head
    residual = "surface"                # or any method, or "none": the model alone
    smooth = 2.0                        # sparsity = 0.5, iterations = 1000, far_field_mm,
                                        # residual_smooth_hz
    ranges = {jawOpen = [0, 1.5]}       # a shape's weight bounds
    curves = true                       # OUTDIR/<stem>.csv, columns named by names =
    names = "arkit"                     # "model" (default) or "arkit"
    livelink = true                     # OUTDIR/<stem>_livelink.csv (Live Link Face)
    [overrides."t7"]
    solve = {smooth = 5.0}              # this take's options over [solve]
    [overrides."t8"]
    solve = false                       # this take is reconstructed instead

With a ``[solve]`` table ``mesh`` is optional (the model's own mesh; when given, the rig's
mesh with the model's vertices). Without one, a take may still solve with its own
``solve = {blendshapes = ..., ...}``. The model and every solve option are part of the
checksum: changing them redoes the takes.
"""

from .._lazy import attach

__getattr__, __dir__, __all__ = attach(
    __name__, ["manifest", "runner"],
    {**dict.fromkeys(["KNOWN", "TAKE_KEYS", "Job", "Manifest", "load_manifest"], "manifest"),
     **dict.fromkeys(["input_checksum", "sidecar", "record_output", "is_done", "process_take",
                      "run_batch", "format_summary"], "runner")})
