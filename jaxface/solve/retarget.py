"""Retargeting (``jaxface retarget``): a solve's weight curves on another character whose
shapes share the names (exactly, or through ARKit's spelling: :func:`jaxface.face.shapenames.
name_map`), written as a dense result (``.h5``: ``neutral + B w`` of the character, with its
weights under /solve) or as the character animated (``.glb``/``.gltf``: its mesh, its named
morph targets and the weights). Weights are clipped to the character's ranges (default [0, 1]).
Nothing here needs JAX."""

from __future__ import annotations

import os

import numpy as np

from ..errors import JaxfaceError


def read_solve(path) -> tuple[np.ndarray, tuple[str, ...], float]:
    """(weights (T, K), names, fps) of a solve result (.h5) or a curves CSV (jaxface's or
    Live Link Face's)."""
    p = os.fspath(path)
    if p.lower().endswith(".csv"):
        from ..io.curves import load_curves

        c = load_curves(p)
        if c.fps is None:
            raise JaxfaceError(f"result: {p} has fewer than two frames; no frame rate")
        return c.weights, c.names, c.fps
    from ..io.h5 import open_result, solve_weights

    with open_result(p, animation=False) as r:
        if "solve/weights" not in r.file:
            raise JaxfaceError(f"result: {p} is not a blendshape solve (no /solve/weights); "
                               "make one with jaxface solve")
        w, names = solve_weights(r.file, p)
        return w, names, r.fps


def retarget_weights(weights, names, model):
    """(weights (T, K_model), matched, missing, unused) for ``model``'s shapes."""
    from ..face.shapenames import name_map

    Mx, missing, unused = name_map(names, model.names)
    w = np.asarray(weights, np.float64) @ Mx.T
    lo, hi = (model.ranges[:, 0], model.ranges[:, 1]) if model.ranges is not None else (0, 1)
    return np.clip(w, lo, hi), len(model.names) - len(missing), missing, unused


def retarget(result, blendshapes, out, *, full_mesh: bool = False, progress=False,
             chunk: int = 256) -> dict:
    from .blendshapes import load_blendshapes

    w0, names, fps = read_solve(result)
    model = load_blendshapes(blendshapes, full_mesh=full_mesh)
    w, matched, missing, unused = retarget_weights(w0, names, model)
    if matched == 0:
        raise JaxfaceError(f"blendshapes: none of the character's {len(model.names)} shapes "
                           f"({', '.join(model.names[:5])}, ...) has a curve in {result} "
                           f"({', '.join(names[:5])}, ...)")
    T, V = w.shape[0], model.mesh.n_vertices
    info = {"frames": T, "shapes": len(model.names), "vertices": V, "matched": matched,
            "missing": missing, "unused": unused, "weights": w.astype(np.float32),
            "names": model.names, "fps": fps}
    o = os.fspath(out)
    if o.lower().endswith((".glb", ".gltf")):
        from ..io import atomic_output
        from ..io.export import unit_weights, write_morph_glb

        targets, ww, tn = unit_weights(model.deltas, w, model.names, keep=set(model.names))
        if o.lower().endswith(".gltf"):
            bin_out = os.path.splitext(o)[0] + ".bin"
            with atomic_output(o) as tmp, atomic_output(bin_out) as tmp_bin:
                write_morph_glb(tmp, model.mesh.vertices, model.mesh.faces, targets, tn, ww,
                                fps, model.units, bin_path=tmp_bin,
                                bin_uri=os.path.basename(bin_out))
        else:
            with atomic_output(o) as tmp:
                write_morph_glb(tmp, model.mesh.vertices, model.mesh.faces, targets, tn, ww,
                                fps, model.units)
        return info
    from ..deform.engines.blocks import progress_bar
    from ..io.h5 import ResultWriter

    extra = {"solve/weights": w.astype(np.float32),
             "solve/names": np.array(model.names, dtype=object).astype("S"),
             "solve/deltas": model.deltas.astype(np.float32)}
    if model.ranges is not None:
        extra["solve/ranges"] = model.ranges.astype(np.float32)
    attrs = {"method": "retarget", "kernel": "",
             "params": {"source": os.fspath(result), "blendshapes": os.fspath(blendshapes),
                        "matched": matched, "missing": missing, "unused": unused}}
    bar = progress_bar(progress, T, "retarget")
    with ResultWriter(o, rest_vertices=model.mesh.vertices, faces=model.mesh.faces,
                      n_frames=T, units=model.units, fps=fps, attrs=attrs, extra=extra) as wr:
        for s in range(0, T, chunk):
            wr.write(s, model.frames(w, s, s + chunk))
            if bar is not None:
                bar.update(min(chunk, T - s))
    if bar is not None:
        bar.close()
    return info
