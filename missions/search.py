"""Search patterns: the LoCUS Archimedean spiral, MoBS golden-angle spokes and moth steps.

Theory of operation
-------------------
All positions are local horizontal metres ``(x_m, y_m)``; angles are measured
counter-clockwise from the +x axis.

**Archimedean spiral (LoCUS).** While no usable gradient exists the swarm centre visits
``r = b * phi`` about the start point, ``b = R_s / pi``, ``R_s = (2F - 1) * r_max`` with
``F`` the number of completely filled formation levels at start (level 0 counts, so
``F >= 1``). Waypoint ``i = 1, 2, ...`` lies at ``phi_i = i * 12 deg``, so 30 waypoints
make a turn, successive arms are ``2 * pi * b = 2 * R_s`` apart and waypoint ``i`` lies
``i * R_s / 15`` from the centre. The spiral is a plain value; the caller keeps the index
(LoCUS freezes it while following a gradient and resumes where it left off).

**Golden spokes (MoBS).** Spoke ``k = 0, 1, ...`` leaves the centre at heading
``heading + k * 2 * pi / phi`` (``phi`` the golden ratio, a turn of about 222.5 deg, the
same directions as the 137.5 deg golden angle walked the other way round). A spoke is
``n_points`` waypoints ``spacing_m`` apart going out (radii ``1 .. n`` spacings, so the
centre is not repeated), then back (``n - 1 .. 1``), then the centre: every hop is
exactly ``spacing_m`` long. The authors' code went ``0 .. 99`` out, ``100 .. 1`` back,
then the centre, and gave its first spoke ``heading + 2 * pi / phi``; with a uniformly
random heading the spoke directions have the same distribution.

:class:`SpokeCursor` walks the infinite sequence *centre, spoke 0, spoke 1, ...*; it is one
integer of state. A drone that leaves spoke search for moth mode simply stops advancing
it. On reverting it either resumes the interrupted spoke (keep calling
:meth:`SpokeCursor.next_waypoint`) or, as the authors' drones did, gives the spoke up:
:meth:`SpokeCursor.abandon_spoke` makes the next waypoint the centre, then the next spoke.

**Moth chemotaxis (MoBS).** On each moth waypoint the drone reads the plume. A strict
increase over the previous moth reading keeps the direction; an equal or lower reading
draws a new direction, angle uniform in ``[0, 2 pi)``. The drone steps ``step_m`` (1 m).
Readings below the contact threshold count as zero; more than ``max_zero_readings`` (4)
*consecutive* zero readings end moth mode (a non-zero reading resets the count), and a
later contact may start it again (the paper's text; the authors' code counted zeros
cumulatively and allowed one switch only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "GOLDEN_RATIO",
    "SPIRAL_STEP_RAD",
    "SPOKE_TURN_RAD",
    "ArchimedeanSpiral",
    "GoldenSpokes",
    "MothState",
    "SpokeCursor",
    "moth_step",
    "random_direction",
    "spiral_radius_for",
]

GOLDEN_RATIO = (1.0 + math.sqrt(5.0)) / 2.0
SPOKE_TURN_RAD = 2.0 * math.pi / GOLDEN_RATIO
"""Heading change from one MoBS spoke to the next, radians (about 222.5 deg)."""
SPIRAL_STEP_RAD = 2.0 * math.pi / 30.0
"""Spiral angle between successive LoCUS waypoints, radians (12 deg)."""

# Relative slack when counting waypoints to a radius, so that radii that are exact in real
# arithmetic (waypoint 100 of R_s = 15 m lies at exactly 100 m) are not lost to rounding.
_COUNT_EPSILON = 1e-12


def _check_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def spiral_radius_for(full_levels: int, r_max_m: float) -> float:
    """The spiral parameter ``R_s = (2F - 1) * r_max`` of a formation, metres.

    Args:
        full_levels: ``F``, completely filled formation levels at start, level 0 (the
            root) included, so ``>= 1``.
        r_max_m: shell spacing, metres (> 0).

    Raises:
        ValueError: for ``full_levels < 1`` or a non-positive ``r_max_m``.
    """
    if full_levels < 1:
        raise ValueError(f"full_levels must be >= 1 (level 0 counts), got {full_levels!r}")
    _check_positive("r_max_m", r_max_m)
    return (2 * full_levels - 1) * r_max_m


@dataclass(frozen=True, slots=True)
class ArchimedeanSpiral:
    """The LoCUS search spiral ``r = (R_s / pi) * phi`` about ``centre_m``.

    Waypoint ``i`` (``i >= 1``; ``i = 0`` is the centre) lies at angle ``i * step_rad``.

    Attributes:
        centre_m: spiral centre (the start point), local metres.
        r_s_m: spiral parameter ``R_s``, metres (> 0); arms are ``2 * R_s`` apart.
        step_rad: angle between successive waypoints, radians (> 0; default 12 deg).
    """

    centre_m: tuple[float, float]
    r_s_m: float
    step_rad: float = SPIRAL_STEP_RAD

    def __post_init__(self) -> None:
        _check_positive("r_s_m", self.r_s_m)
        _check_positive("step_rad", self.step_rad)

    @classmethod
    def for_formation(
        cls, centre_m: tuple[float, float], full_levels: int, r_max_m: float
    ) -> ArchimedeanSpiral:
        """The spiral of a formation with ``full_levels`` filled levels and shell spacing
        ``r_max_m`` (see :func:`spiral_radius_for`)."""
        return cls(centre_m=centre_m, r_s_m=spiral_radius_for(full_levels, r_max_m))

    @property
    def b_m_per_rad(self) -> float:
        """Spiral growth ``b = R_s / pi``, metres per radian."""
        return self.r_s_m / math.pi

    @property
    def arm_spacing_m(self) -> float:
        """Radial distance between successive arms, ``2 * pi * b = 2 * R_s``, metres."""
        return 2.0 * self.r_s_m

    def angle_rad(self, i: int) -> float:
        """Spiral angle of waypoint ``i`` (not wrapped), radians."""
        return i * self.step_rad

    def radius_m(self, i: int) -> float:
        """Distance of waypoint ``i`` from the centre, metres."""
        return self.b_m_per_rad * self.angle_rad(i)

    def point(self, i: int) -> tuple[float, float]:
        """Waypoint ``i >= 0``, local metres."""
        if i < 0:
            raise ValueError(f"spiral index must be >= 0, got {i}")
        phi_rad = self.angle_rad(i)
        r_m = self.b_m_per_rad * phi_rad
        return (
            self.centre_m[0] + r_m * math.cos(phi_rad),
            self.centre_m[1] + r_m * math.sin(phi_rad),
        )

    def points(self, i_start: int, count: int) -> np.ndarray:
        """Waypoints ``i_start .. i_start + count - 1``, shape ``(count, 2)``, local metres."""
        if i_start < 0 or count < 0:
            raise ValueError(f"need i_start >= 0 and count >= 0, got {i_start}, {count}")
        phi_rad = np.arange(i_start, i_start + count) * self.step_rad
        r_m = self.b_m_per_rad * phi_rad
        return np.column_stack(
            (self.centre_m[0] + r_m * np.cos(phi_rad), self.centre_m[1] + r_m * np.sin(phi_rad))
        )

    def waypoints_to_radius(self, radius_m: float) -> int:
        """The smallest index ``i`` whose waypoint lies at least ``radius_m`` from the
        centre (``0`` for ``radius_m <= 0``); the number of waypoints flown from ``i = 1``.

        Radii are compared to within a relative ``1e-12``, so exact real-arithmetic
        landings count (``R_s = 15`` m reaches 100 m at ``i = 100``, not 101).
        """
        if radius_m <= 0:
            return 0
        per_waypoint_m = self.b_m_per_rad * self.step_rad
        return math.ceil(radius_m / per_waypoint_m * (1.0 - _COUNT_EPSILON))


@dataclass(frozen=True, slots=True)
class GoldenSpokes:
    """The MoBS spoke pattern of one drone.

    Attributes:
        centre_m: hub of the spokes, local metres.
        heading_rad: heading of spoke 0, radians (any value; MoBS draws it uniformly in
            ``[0, 2 pi)``, see :meth:`random`).
        n_points: outward waypoints per spoke (>= 1); the spoke reaches
            ``n_points * spacing_m`` from the centre.
        spacing_m: distance between successive waypoints, metres (> 0).
    """

    centre_m: tuple[float, float]
    heading_rad: float
    n_points: int = 100
    spacing_m: float = 1.0

    def __post_init__(self) -> None:
        if self.n_points < 1:
            raise ValueError(f"n_points must be >= 1, got {self.n_points!r}")
        _check_positive("spacing_m", self.spacing_m)

    @classmethod
    def random(
        cls,
        centre_m: tuple[float, float],
        rng: np.random.Generator,
        n_points: int = 100,
        spacing_m: float = 1.0,
    ) -> GoldenSpokes:
        """Spokes with spoke 0's heading drawn uniformly in ``[0, 2 pi)`` from ``rng``."""
        return cls(centre_m, float(rng.uniform(0.0, 2.0 * math.pi)), n_points, spacing_m)

    @property
    def waypoints_per_spoke(self) -> int:
        """Waypoints of one spoke: out, back and the centre, ``2 * n_points``."""
        return 2 * self.n_points

    def spoke_heading_rad(self, k: int) -> float:
        """Heading of spoke ``k >= 0``, radians in ``[0, 2 pi)``."""
        return (self.heading_rad + k * SPOKE_TURN_RAD) % (2.0 * math.pi)

    def spoke_waypoints(self, k: int) -> np.ndarray:
        """Waypoints of spoke ``k``, shape ``(2 * n_points, 2)``, local metres: radii
        ``1 .. n``, ``n - 1 .. 1`` spacings, then the centre."""
        n = self.n_points
        steps = n - np.abs(n - 1 - np.arange(2 * n))
        heading = self.spoke_heading_rad(k)
        r_m = steps * self.spacing_m
        return np.column_stack(
            (self.centre_m[0] + r_m * math.cos(heading), self.centre_m[1] + r_m * math.sin(heading))
        )

    def waypoint(self, position: int) -> tuple[float, float]:
        """Waypoint ``position`` of the sequence *centre, spoke 0, spoke 1, ...*."""
        if position < 0:
            raise ValueError(f"position must be >= 0, got {position}")
        if position == 0:
            return (float(self.centre_m[0]), float(self.centre_m[1]))
        k, j = divmod(position - 1, self.waypoints_per_spoke)
        steps = self.n_points - abs(self.n_points - 1 - j)
        heading = self.spoke_heading_rad(k)
        r_m = steps * self.spacing_m
        return (
            self.centre_m[0] + r_m * math.cos(heading),
            self.centre_m[1] + r_m * math.sin(heading),
        )

    def cursor(self) -> SpokeCursor:
        """A cursor at the start of the sequence (its first waypoint is the centre)."""
        return SpokeCursor(self)


@dataclass(slots=True)
class SpokeCursor:
    """Where a drone is in its spoke sequence: *centre, spoke 0, spoke 1, ...*.

    The only state is ``position``, the index of the next waypoint; copy with
    :func:`copy.copy` or :func:`dataclasses.replace`.

    Attributes:
        spokes: the pattern walked.
        position: index of the next waypoint in the sequence (>= 0; 0 is the initial
            centre, spoke ``k`` occupies ``1 + k * 2n .. (k + 1) * 2n``).
    """

    spokes: GoldenSpokes
    position: int = 0

    @property
    def spoke_index(self) -> int:
        """The spoke the next waypoint belongs to (``-1`` for the initial centre)."""
        return -1 if self.position == 0 else (self.position - 1) // self.spokes.waypoints_per_spoke

    def peek(self) -> tuple[float, float]:
        """The next waypoint, without advancing."""
        return self.spokes.waypoint(self.position)

    def next_waypoint(self) -> tuple[float, float]:
        """The next waypoint; advances the cursor past it."""
        waypoint = self.peek()
        self.position += 1
        return waypoint

    def abandon_spoke(self) -> None:
        """Give up the current spoke: the next waypoint becomes its final centre, followed by
        the next spoke (what the authors' drones did on leaving moth mode)."""
        if self.position > 0:
            self.position = (self.spoke_index + 1) * self.spokes.waypoints_per_spoke


def random_direction(rng: np.random.Generator) -> tuple[float, float]:
    """A unit vector whose angle is uniform in ``[0, 2 pi)``."""
    angle_rad = rng.uniform(0.0, 2.0 * math.pi)
    return (math.cos(angle_rad), math.sin(angle_rad))


def moth_step(
    position_m: tuple[float, float],
    previous_reading: float,
    reading: float,
    direction: tuple[float, float],
    rng: np.random.Generator,
    step_m: float = 1.0,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """One moth-chemotaxis step.

    Args:
        position_m: where the drone read ``reading``, local metres.
        previous_reading: reading at the previous moth waypoint (any unit).
        reading: reading here (same unit).
        direction: current heading as a unit vector.
        rng: source of the new direction, drawn only when one is needed.
        step_m: step length, metres (default 1 m).

    Returns:
        ``(next_waypoint_m, direction)``: the direction is kept on a strict increase
        (``reading > previous_reading``), otherwise drawn anew; the waypoint lies
        ``step_m`` along it.
    """
    if not reading > previous_reading:
        direction = random_direction(rng)
    return (position_m[0] + step_m * direction[0], position_m[1] + step_m * direction[1]), direction


@dataclass(slots=True)
class MothState:
    """A MoBS drone in moth mode.

    Create one on plume contact (:meth:`outward`), call :meth:`step` on arrival at every
    moth waypoint, and go back to spoke search when it returns ``None``; a later contact
    starts a fresh state. Copy with :func:`copy.copy`.

    Attributes:
        direction: current heading, unit vector.
        previous_reading: reading at the previous moth waypoint (at first, the contact).
        zero_readings: consecutive zero readings so far.
        step_m: step length, metres (> 0; default 1 m).
        max_zero_readings: consecutive zero readings tolerated (default 4; the next one
            ends moth mode).
        contact_threshold: readings below this count as zero (default 0.005, the
            normalised field's floor, so "zero" means exactly zero there; for ppm use
            background plus threshold).
    """

    direction: tuple[float, float]
    previous_reading: float
    zero_readings: int = 0
    step_m: float = 1.0
    max_zero_readings: int = 4
    contact_threshold: float = 0.005

    @classmethod
    def outward(
        cls,
        position_m: tuple[float, float],
        centre_m: tuple[float, float],
        reading: float,
        rng: np.random.Generator,
        **params: Any,
    ) -> MothState:
        """Moth mode entered at ``position_m`` with the contact ``reading``, heading on away
        from ``centre_m`` as the authors' drones did (a random heading at the centre itself).

        ``params`` set the other attributes (``step_m``, ``max_zero_readings``,
        ``contact_threshold``).
        """
        dx_m, dy_m = position_m[0] - centre_m[0], position_m[1] - centre_m[1]
        distance_m = math.hypot(dx_m, dy_m)
        if distance_m > 1e-9:
            direction = (dx_m / distance_m, dy_m / distance_m)
        else:
            direction = random_direction(rng)
        return cls(direction=direction, previous_reading=reading, **params)

    def step(
        self, position_m: tuple[float, float], reading: float, rng: np.random.Generator
    ) -> tuple[float, float] | None:
        """Take the reading at ``position_m`` and choose the next moth waypoint.

        Returns:
            The next waypoint, local metres; ``None`` when this reading makes more than
            ``max_zero_readings`` consecutive zero readings (revert to spoke search).
        """
        self.zero_readings = self.zero_readings + 1 if reading < self.contact_threshold else 0
        if self.zero_readings > self.max_zero_readings:
            return None
        waypoint_m, self.direction = moth_step(
            position_m, self.previous_reading, reading, self.direction, rng, self.step_m
        )
        self.previous_reading = reading
        return waypoint_m
