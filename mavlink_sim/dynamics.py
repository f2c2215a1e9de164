"""Moved to :mod:`missions.dynamics` (the ground station's planner uses it too); the old name
stays for the simulator's users."""

from missions.dynamics import PointMass

__all__ = ["PointMass"]
