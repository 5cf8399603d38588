"""A small mutational fuzzer for jaxface's readers (used by tests/io/test_hostile.py and
scripts/fuzz_readers.py).

Each trial mutates a valid file (byte flips, cuts, deleted or repeated spans, and for text
files tokens such as ``1e30``, ``nan``, ``inf``, ``abc``, separators and line breaks put in)
and reads it. A trial ends as ``error`` (a :class:`jaxface.JaxfaceError`) or ``read`` (a
result that passes the reader's check: for a take, float32 (T, M, 3) markers finite or
missing); anything else is a finding, named ``bad:<what>``.
"""

from __future__ import annotations

import json
import os
import time
import warnings
from collections import Counter

import numpy as np

TOKENS = [b"1e30", b"-1e30", b"1e400", b"nan", b"inf", b"-inf", b"abc", b"", b"\t", b",", b";",
          b"\n", b"\r\n", b"0", b"-1", b"99999999999999999999", b"\x00", b"\xff\xfe", b"\"",
          b"[", b"{", b"}", b"]", b":", b"1.5", b"NaN", b"null", b"true", b"-0"]


def mutate(data: bytes, rng: np.random.Generator, text: bool) -> bytes:
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 5))):
        if not b:
            break
        k = int(rng.integers(0, 6 if text else 4))
        i = int(rng.integers(0, len(b)))
        if k == 0:  # flip a byte
            b[i] = int(rng.integers(0, 256))
        elif k == 1:  # cut the file
            del b[i:]
        elif k == 2:  # delete a span
            del b[i:i + int(rng.integers(1, 64))]
        elif k == 3:  # repeat a span
            j = i + int(rng.integers(1, 256))
            b[i:i] = b[i:j]
        else:  # put a token in (text), replacing what is there or not
            tok = TOKENS[int(rng.integers(0, len(TOKENS)))]
            j = i + (int(rng.integers(0, 8)) if k == 4 else 0)
            b[i:j] = tok
    return bytes(b)


def check_take(t) -> str | None:
    m = t.markers
    if m.dtype != np.float32 or m.ndim != 3 or m.shape[2] != 3:
        return "markers not float32 (T, M, 3)"
    if np.isinf(m).any():
        return "inf in markers"
    if not (np.isfinite(t.fps) and t.fps > 0):
        return "bad fps"
    return None


def check_rig(r) -> str | None:
    if (np.asarray(r.marker_vertices) < 0).any() or not np.isfinite(r.marker_weights).all():
        return "bad anchors"
    return None


def check_model(m) -> str | None:
    if m.deltas.dtype != np.float32 or m.deltas.shape[1:] != (m.mesh.n_vertices, 3):
        return "deltas not float32 (K, V, 3)"
    if not (np.isfinite(m.deltas).all() and np.isfinite(m.mesh.vertices).all()):
        return "not finite"
    return None


def fuzz(read, seed: bytes, path: str, *, trials: int, rng, text: bool, check=check_take,
         budget_s: float | None = None) -> Counter:
    """Run ``trials`` mutations of ``seed`` through ``read(path)``; returns outcome counts."""
    from jaxface.errors import JaxfaceError

    out: Counter = Counter()
    t0 = time.perf_counter()
    for _ in range(trials):
        if budget_s is not None and time.perf_counter() - t0 > budget_s:
            break
        with open(path, "wb") as fh:
            fh.write(mutate(seed, rng, text))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                res = read(path)
            except JaxfaceError:
                out["error"] += 1
                continue
            except Exception as exc:  # noqa: BLE001 - a finding
                out[f"bad:{type(exc).__name__}: {exc}"[:200]] += 1
                continue
        why = check(res)
        out["read" if why is None else f"bad:{why}"] += 1
    return out


def seeds(folder: str) -> dict[str, tuple]:
    """Valid seed files of every reader in ``folder``: name -> (reader, path, bytes, text,
    check)."""
    from jaxface.capture.take import Take
    from jaxface.face.rig import load_rig
    from jaxface.io.c3d import read_c3d, write_c3d
    from jaxface.io.csv import read_csv, write_csv
    from jaxface.io.h5 import read_take, write_take
    from jaxface.io.trc import read_trc, write_trc

    rng = np.random.default_rng(0)
    m = (rng.normal(size=(12, 4, 3)) * 30).astype(np.float32)
    m[3, 1] = np.nan
    take = Take(m, ("Chin", "Nose", "Brow_L", "Brow_R"), 60.0, "mm")
    p = {k: os.path.join(folder, f"seed.{k}") for k in ("trc", "csv", "c3d", "h5")}
    write_trc(p["trc"], take)
    write_csv(p["csv"], take)
    write_c3d(p["c3d"], take)
    write_take(p["h5"], take)
    motive = os.path.join(folder, "seed_motive.csv")
    with open(motive, "w") as fh:
        fh.write("Format Version,1.23,Export Frame Rate,120,Length Units,Millimeters\n\n"
                 ",Type,Marker,Marker,Marker,Marker,Marker,Marker\n"
                 ",Name,A:Chin,A:Chin,A:Chin,A:Nose,A:Nose,A:Nose\n"
                 ",ID,1,1,1,2,2,2\n,,Position,Position,Position,Position,Position,Position\n"
                 "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n"
                 + "".join(f"{i},{i / 120:.4f},1.{i},2,3,4,5.{i},6\n" for i in range(8)))
    qual = os.path.join(folder, "seed_qualisys.csv")
    with open(qual, "w") as fh:
        fh.write("NO_OF_FRAMES\t6\nFREQUENCY\t100\nMARKER_NAMES\tChin\tNose\n"
                 + "".join(f"{i}.5\t2\t3\t4\t5\t{i}\n" for i in range(6)))
    rig = os.path.join(folder, "seed_rig.json")
    with open(rig, "w") as fh:
        json.dump({"format": "jaxface-rig", "version": 1, "units": "cm",
                   "markers": {"Chin": 3, "Nose": {"vertices": [1, 2], "weights": [0.5, 0.5]},
                               "Brow": {"face": 0, "bary": [0.2, 0.3, 0.5]}},
                   "stabilize": ["Nose"], "pinned": {"still": [0]},
                   "regions": {"lower_lip": {"markers": ["Chin"]}}}, fh)

    def wide(path):
        return read_csv(path, units="mm", fps=60.0)

    from jaxface.io.export import write_morph_glb
    from jaxface.io.gltf import read_morph_targets
    from jaxface.solve.blendshapes import BlendshapeModel

    glb = os.path.join(folder, "seed.glb")
    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    T = rng.normal(size=(2, 4, 3)) * 0.1
    write_morph_glb(glb, X, F, T, ["jawOpen", "eyeBlink_L"], rng.uniform(size=(5, 2)), 30.0,
                    "cm")

    def model(path):
        mesh, d, names, units, ranges = read_morph_targets(path)
        return BlendshapeModel(mesh, d, names, units, ranges)

    out = {
        "trc": (read_trc, p["trc"], True, check_take),
        "csv": (wide, p["csv"], True, check_take),
        "motive": (lambda q: read_csv(q), motive, True, check_take),
        "qualisys": (lambda q: read_csv(q), qual, True, check_take),
        "rig": (load_rig, rig, True, check_rig),
        "h5": (read_take, p["h5"], False, check_take),
        "c3d": (read_c3d, p["c3d"], False, check_take),
        "glb": (model, glb, False, check_model),
    }
    return {k: (fn, path, open(path, "rb").read(), text, chk)
            for k, (fn, path, text, chk) in out.items()}
