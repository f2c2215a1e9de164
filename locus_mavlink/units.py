"""MAVLink's integer units (degE7, mm, cm, cdeg) to SI and back; they exist only here and in
the codec adapters."""

from __future__ import annotations

__all__ = ["deg_e7", "from_deg_e7", "from_mm", "to_mm"]


def deg_e7(deg: float) -> int:
    """Degrees to MAVLink's degE7 integers."""
    return int(round(deg * 1e7))


def from_deg_e7(value: int) -> float:
    """MAVLink's degE7 integers to degrees."""
    return value * 1e-7


def to_mm(m: float) -> int:
    """Metres to MAVLink's millimetre integers."""
    return int(round(m * 1000.0))


def from_mm(value: int) -> float:
    """MAVLink's millimetre integers to metres."""
    return value / 1000.0
