"""The LoCUS formation: slots, the balanced range-limited tree, heirs and recovery."""

from missions.locus.formation import Formation, Link, Move, MoveReason, safe_route_length_m
from missions.locus.slots import (
    SLOTS_PER_DRONE,
    FormationError,
    Packing,
    SlotLayout,
    check_layout_size,
    level_size,
    max_layout_slots,
)

__all__ = [
    "SLOTS_PER_DRONE",
    "Formation",
    "FormationError",
    "Link",
    "Move",
    "MoveReason",
    "Packing",
    "SlotLayout",
    "check_layout_size",
    "level_size",
    "max_layout_slots",
    "safe_route_length_m",
]
