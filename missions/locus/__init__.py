"""The LoCUS formation: slots, the balanced range-limited tree, heirs and recovery."""

from missions.locus.formation import Formation, Link, Move, MoveReason, safe_route_length_m
from missions.locus.slots import FormationError, Packing, SlotLayout, level_size

__all__ = [
    "Formation",
    "FormationError",
    "Link",
    "Move",
    "MoveReason",
    "Packing",
    "SlotLayout",
    "level_size",
    "safe_route_length_m",
]
