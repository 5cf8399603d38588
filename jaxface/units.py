"""Length units. Takes and rigs declare their unit; jaxface converts takes to mesh units."""

from __future__ import annotations

from .errors import JaxfaceError

#: metres per unit
UNITS: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0, "in": 0.0254}
_ALIASES = {
    "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
    "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm",
    "meter": "m", "meters": "m", "metre": "m", "metres": "m", "inch": "in", "inches": "in",
}


def normalize_unit(unit: str, what: str = "units") -> str:
    """Return the canonical spelling of ``unit`` or raise naming ``what``."""
    if not isinstance(unit, str):
        raise JaxfaceError(f"{what}: expected a unit string such as 'mm', got {unit!r}")
    u = unit.strip().lower()
    u = _ALIASES.get(u, u)
    if u not in UNITS:
        raise JaxfaceError(
            f"{what}: unknown unit {unit!r}; expected one of {', '.join(sorted(UNITS))}"
        )
    return u


def scale_factor(from_unit: str, to_unit: str) -> float:
    """Multiply a length in ``from_unit`` by this to get it in ``to_unit``."""
    return UNITS[normalize_unit(from_unit)] / UNITS[normalize_unit(to_unit)]
