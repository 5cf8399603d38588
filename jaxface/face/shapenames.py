"""Blendshape names: Apple ARKit's 52 and the matching of one model's names to another's.

Models spell the same shape differently: ARKit's ``eyeBlinkLeft``, ICT-FaceKit's
``eyeBlink_L``, some exporters' ``EyeBlinkLeft`` or ``eye_blink_left``. :func:`arkit_name` maps
a name to ARKit's spelling where it can (side suffixes ``_L``/``_R``, ``Left``/``Right``,
``.L``/``.R``, any case, underscores); :func:`name_map` matches a source model's names to a
target's: exactly first, then but for case and separators, then through the ARKit spelling,
and a shape that one side splits into left and right and the other does not (ICT's
``browInnerUp_L``/``_R`` against ARKit's one ``browInnerUp``) is shared: the one side's weight
goes to both halves, the two halves' mean to the one.
"""

from __future__ import annotations

import re

import numpy as np

#: Apple ARKit's ARFaceAnchor blend shape locations, in Apple's documented order
ARKIT_52: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight",
    "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight", "eyeWideRight", "jawForward",
    "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft",
    "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft",
    "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft",
    "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft",
    "noseSneerRight", "tongueOut",
)

_KEY = {n.lower(): n for n in ARKIT_52}
_SIDE = re.compile(r"^(.*?)[_.\- ]?(l|r|left|right)$", re.IGNORECASE)


def _key(name: str) -> str:
    return re.sub(r"[_.\- ]", "", str(name)).lower()


def split_side(name: str) -> tuple[str, str | None]:
    """(stem, "Left" | "Right" | None): ``eyeBlink_L`` -> ("eyeBlink", "Left")."""
    m = _SIDE.match(str(name))
    if m and m.group(1) and (len(m.group(2)) > 1 or re.search(r"[_.\- ]", name[-2:])
                             or name[-1].isupper()):
        side = "Left" if m.group(2).lower().startswith("l") else "Right"
        return m.group(1), side
    return str(name), None


def arkit_name(name: str) -> str | None:
    """ARKit's spelling of a shape name, or None where ARKit has no such shape."""
    k = _key(name)
    if k in _KEY:
        return _KEY[k]
    stem, side = split_side(name)
    if side is not None:
        k = _key(stem) + side.lower()
        if k in _KEY:
            return _KEY[k]
    return None


#: ARKit shapes whose name ends in a side but that are one shape (they move toward a side)
_DIRECTIONAL = {"jawLeft", "jawRight", "mouthLeft", "mouthRight"}


def _stem_key(name: str) -> tuple[str, str | None]:
    a = arkit_name(name)
    if a in _DIRECTIONAL:
        return _key(a), None
    stem, side = split_side(a if a is not None else name)
    return _key(stem), side


def name_map(source: tuple[str, ...] | list[str], target: tuple[str, ...] | list[str]
             ) -> tuple[np.ndarray, list[str], list[str]]:
    """(matrix (K_target, K_source), target names without a source, source names unused).

    ``target_weights = source_weights @ matrix.T``. A target shape takes an exactly equal
    source name, else the source of the same ARKit name, else (a side of a shape the source
    does not split, or the one shape of a pair the source splits) the shared weight. Names
    equal but for case and the separators ``_ . - space`` match as equal."""
    src, tgt = [str(n) for n in source], [str(n) for n in target]
    Mx = np.zeros((len(tgt), len(src)))
    exact = {n: i for i, n in enumerate(src)}
    by_key: dict[str, int] = {}
    for i, n in enumerate(src):
        by_key.setdefault(_key(n), i)
    by_arkit = {}
    by_stem: dict[str, dict[str | None, int]] = {}
    for i, n in enumerate(src):
        a = arkit_name(n)
        if a is not None:
            by_arkit.setdefault(a, i)
        stem, side = _stem_key(n)
        by_stem.setdefault(stem, {}).setdefault(side, i)
    for j, n in enumerate(tgt):
        if n in exact:
            Mx[j, exact[n]] = 1.0
            continue
        if _key(n) in by_key:  # the same but for case and separators: Smile, smile, SMILE
            Mx[j, by_key[_key(n)]] = 1.0
            continue
        a = arkit_name(n)
        if a is not None and a in by_arkit:
            Mx[j, by_arkit[a]] = 1.0
            continue
        stem, side = _stem_key(n)
        sides = by_stem.get(stem, {})
        if side is not None and None in sides:  # target splits, source does not
            Mx[j, sides[None]] = 1.0
        elif side is None and "Left" in sides and "Right" in sides:  # source splits
            Mx[j, sides["Left"]] = Mx[j, sides["Right"]] = 0.5
        elif side is not None and side in sides:
            Mx[j, sides[side]] = 1.0
    missing = [n for j, n in enumerate(tgt) if not Mx[j].any()]
    unused = [n for i, n in enumerate(src) if not Mx[:, i].any()]
    return Mx, missing, unused
