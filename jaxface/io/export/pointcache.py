"""Point caches: PC2 (Blender / 3ds Max, little-endian) and MDD (LightWave / Blender / Maya,
big-endian), written and read back."""

from __future__ import annotations

import struct

import numpy as np

from ...errors import FileFormatError
from .source import _Source


def write_pc2(src: _Source, path, start_frame: float = 0.0):
    V = src.keep.size
    with open(path, "wb") as fh:
        fh.write(struct.pack("<12siiffi", b"POINTCACHE2\0", 1, V, float(start_frame), 1.0,
                             src.T))
        for _, block in src.frames():
            fh.write(np.ascontiguousarray(block, "<f4").tobytes())


def write_mdd(src: _Source, path):
    V = src.keep.size
    with open(path, "wb") as fh:
        fh.write(struct.pack(">ii", src.T, V))
        fh.write((np.arange(src.T) / src.fps).astype(">f4").tobytes())
        for _, block in src.frames():
            fh.write(np.ascontiguousarray(block, ">f4").tobytes())


def read_pc2(path):
    with open(path, "rb") as fh:
        head = fh.read(32)
        if len(head) < 32 or head[:12] != b"POINTCACHE2\0":
            raise FileFormatError(f"{path}: not a PC2 file")
        _, ver, V, start, rate, T = struct.unpack("<12siiffi", head)
        data = np.frombuffer(fh.read(), "<f4")
    if data.size != T * V * 3:
        raise FileFormatError(f"{path}: PC2 holds {data.size} floats, header says {T * V * 3}")
    return data.reshape(T, V, 3), {"version": ver, "start": start, "rate": rate}


def read_mdd(path):
    with open(path, "rb") as fh:
        T, V = struct.unpack(">ii", fh.read(8))
        times = np.frombuffer(fh.read(4 * T), ">f4")
        data = np.frombuffer(fh.read(), ">f4")
    if data.size != T * V * 3:
        raise FileFormatError(f"{path}: MDD holds {data.size} floats, header says {T * V * 3}")
    return data.reshape(T, V, 3).astype(np.float32), times.astype(np.float32)
