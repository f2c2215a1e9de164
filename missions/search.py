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

*Blind spots and the golden shift.* 12 deg divides 360 deg, so every waypoint of the
paper's spiral lies on one of 30 fixed rays from the centre: a narrow plume between two
rays is never sampled, however far the spiral goes. :data:`SPIRAL_ANGLES` ``"golden"``
turns each revolution ``k`` by a further ``k * 12 deg / phi`` (``phi`` the golden
ratio): waypoint ``i`` lies at ``i * 12 deg + (i // 30) * 12 deg / phi`` and still at
``i * R_s / 15`` from the centre, so the hops, the arm spacing and the number of
waypoints to any radius are the paper's (one hop a turn, the first of a revolution, is
turned a further 7.4 deg). The offsets ``k / phi mod 1`` of the revolutions are the
golden-ratio Weyl sequence: every direction is approached ever closer, the widest gap
between the rays of the first ``K`` revolutions shrinking like ``12 deg / K``. The default
stays the paper's ``"12deg"``.

**Golden spokes (MoBS).** Spoke ``k = 0, 1, ...`` leaves the centre at heading
``heading + k * 2 * pi / phi`` (``phi`` the golden ratio, a turn of about 222.5 deg, the
same directions as the 137.5 deg golden angle walked the other way round). A spoke is
``n_points`` waypoints ``spacing_m`` apart going out (radii ``1 .. n`` spacings, so the
centre is not repeated), then back (``n - 1 .. 1``), then the centre: every hop is
exactly ``spacing_m`` long. The authors' code went ``0 .. 99`` out, ``100 .. 1`` back,
then the centre, and gave its first spoke ``heading + 2 * pi / phi``; with a uniformly
random heading the spoke directions have the same distribution.

:func:`spoke_waypoints_m` gives waypoint ``position`` of the infinite sequence *centre,
spoke 0, spoke 1, ...* for a whole batch of drones at once (one heading and one position
per row), so a strategy keeps one integer per drone. A drone that leaves spoke search for
moth mode stops advancing its position; on reverting it may resume the interrupted spoke
or, as the authors' drones did, give it up: :func:`end_of_spoke` is the position of the
centre that ends the spoke, followed by the next spoke. :class:`GoldenSpokes` is the same
pattern for one drone, for plotting and reasoning.

**Moth chemotaxis (MoBS).** :func:`moth_step` moves a batch of drones ``step_m`` (1 m)
from where they read: a strict increase over the previous moth reading keeps a drone's
direction, an equal or lower reading draws a new one, angle uniform in ``[0, 2 pi)``. The
first direction after a plume contact is outward from the centre
(:func:`outward_directions`). When moth mode starts and ends (contact threshold,
consecutive zero readings) is the strategy's business: see :mod:`missions.mobs`.

All batch functions draw from the ``numpy.random.Generator`` they are given, one draw per
row that needs one, in row order (:func:`random_directions`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from missions._numpy import count_nonzero
from missions.streams import RandomSource

__all__ = [
    "AT_CENTRE_M",
    "GOLDEN_RATIO",
    "SPIRAL_ANGLES",
    "SPIRAL_STEP_RAD",
    "SPOKE_TURN_RAD",
    "ArchimedeanSpiral",
    "GoldenSpokes",
    "end_of_spoke",
    "moth_step",
    "outward_directions",
    "random_directions",
    "spiral_radius_for",
    "spiral_shift_rad",
    "spoke_headings_rad",
    "spoke_radii_m",
    "spoke_waypoints_m",
]

GOLDEN_RATIO = (1.0 + math.sqrt(5.0)) / 2.0
SPOKE_TURN_RAD = 2.0 * math.pi / GOLDEN_RATIO
"""Heading change from one MoBS spoke to the next, radians (about 222.5 deg)."""
SPIRAL_STEP_RAD = 2.0 * math.pi / 30.0
"""Spiral angle between successive LoCUS waypoints, radians (12 deg)."""
SPIRAL_ANGLES = ("12deg", "golden")
"""The spiral's angle schedules: the paper's (every waypoint on one of 30 rays), or each
revolution turned a further ``step / phi`` (no blind direction)."""
AT_CENTRE_M = 1e-9
"""Positions this close to the centre have no outward direction, metres."""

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

    Waypoint ``i`` (``i >= 1``; ``i = 0`` is the centre) lies ``b * i * step_rad`` from
    the centre at angle ``i * step_rad + (i // per_turn) * shift_rad``, ``per_turn`` the
    waypoints of a turn (``2 pi / step_rad``).

    Attributes:
        centre_m: spiral centre (the start point), local metres.
        r_s_m: spiral parameter ``R_s``, metres (> 0); arms are ``2 * R_s`` apart.
        step_rad: angle between successive waypoints, radians (> 0; default 12 deg).
        shift_rad: further turn of each revolution, radians (default 0: the paper's
            spiral); non-zero needs a ``step_rad`` that divides a turn.
    """

    centre_m: tuple[float, float]
    r_s_m: float
    step_rad: float = SPIRAL_STEP_RAD
    shift_rad: float = 0.0

    def __post_init__(self) -> None:
        _check_positive("r_s_m", self.r_s_m)
        _check_positive("step_rad", self.step_rad)
        if not math.isfinite(self.shift_rad):
            raise ValueError(f"shift_rad must be finite, got {self.shift_rad!r}")
        if self.shift_rad and abs(self.per_turn * self.step_rad - 2 * math.pi) > 1e-9:
            raise ValueError("a per-revolution shift needs a step that divides a turn, got "
                             f"{math.degrees(self.step_rad):g} deg")

    @classmethod
    def for_formation(
        cls, centre_m: tuple[float, float], full_levels: int, r_max_m: float,
        angles: str = "12deg",
    ) -> ArchimedeanSpiral:
        """The spiral of a formation with ``full_levels`` filled levels and shell spacing
        ``r_max_m`` (see :func:`spiral_radius_for`); ``angles`` one of
        :data:`SPIRAL_ANGLES`."""
        return cls(centre_m=centre_m, r_s_m=spiral_radius_for(full_levels, r_max_m),
                   shift_rad=spiral_shift_rad(angles))

    @property
    def per_turn(self) -> int:
        """Waypoints of one turn, ``round(2 pi / step_rad)`` (30)."""
        return max(1, round(2 * math.pi / self.step_rad))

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
        if self.shift_rad:
            return i * self.step_rad + (i // self.per_turn) * self.shift_rad
        return i * self.step_rad

    def radius_m(self, i: int) -> float:
        """Distance of waypoint ``i`` from the centre, metres."""
        return self.b_m_per_rad * (i * self.step_rad)

    def point(self, i: int) -> tuple[float, float]:
        """Waypoint ``i >= 0``, local metres."""
        if i < 0:
            raise ValueError(f"spiral index must be >= 0, got {i}")
        phi_rad = i * self.step_rad
        r_m = self.b_m_per_rad * phi_rad
        if self.shift_rad:
            phi_rad += (i // self.per_turn) * self.shift_rad
        return (
            self.centre_m[0] + r_m * math.cos(phi_rad),
            self.centre_m[1] + r_m * math.sin(phi_rad),
        )

    def points(self, i_start: int, count: int) -> np.ndarray:
        """Waypoints ``i_start .. i_start + count - 1``, shape ``(count, 2)``, local metres."""
        if i_start < 0 or count < 0:
            raise ValueError(f"need i_start >= 0 and count >= 0, got {i_start}, {count}")
        index = np.arange(i_start, i_start + count)
        phi_rad = index * self.step_rad
        r_m = self.b_m_per_rad * phi_rad
        if self.shift_rad:
            phi_rad = phi_rad + (index // self.per_turn) * self.shift_rad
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


def spiral_shift_rad(angles: str, step_rad: float = SPIRAL_STEP_RAD) -> float:
    """The per-revolution shift of an angle schedule of :data:`SPIRAL_ANGLES`, radians:
    0 for ``"12deg"``, ``step_rad / phi`` for ``"golden"``.

    Raises:
        ValueError: for another name.
    """
    if angles == "12deg":
        return 0.0
    if angles == "golden":
        return step_rad / GOLDEN_RATIO
    raise ValueError(f"spiral angles must be one of {', '.join(SPIRAL_ANGLES)}, got {angles!r}")


# ----------------------------------------------------------------- golden spokes


def spoke_headings_rad(heading_rad: ArrayLike, k: ArrayLike) -> np.ndarray:
    """Heading of spoke ``k`` for drones whose spoke 0 heads ``heading_rad``.

    Args:
        heading_rad: heading of spoke 0, radians (any value).
        k: spoke index (``>= 0``); broadcast against ``heading_rad``.

    Returns:
        ``heading_rad + k * 2 pi / phi`` wrapped into ``[0, 2 pi)``, radians.
    """
    return np.mod(np.add(heading_rad, np.multiply(k, SPOKE_TURN_RAD)), 2.0 * math.pi)


def spoke_waypoints_m(
    centre_m: ArrayLike,
    heading_rad: ArrayLike,
    position: ArrayLike,
    n_points: int = 100,
    spacing_m: float = 1.0,
) -> np.ndarray:
    """Waypoint ``position`` of the spoke sequence *centre, spoke 0, spoke 1, ...*.

    Position 0 is the centre; spoke ``k`` occupies positions ``1 + 2kn .. 2(k + 1)n``:
    radii ``1 .. n`` spacings out, ``n - 1 .. 1`` back, then the centre.

    Args:
        centre_m: hub of the spokes, local metres, shape ``(2,)`` (or one per row).
        heading_rad: heading of spoke 0 per row, radians.
        position: sequence position per row (``>= 0``); broadcast against ``heading_rad``.
        n_points: outward waypoints per spoke (``>= 1``).
        spacing_m: distance between successive waypoints, metres (> 0).

    Returns:
        Waypoints, shape ``broadcast(heading_rad, position).shape + (2,)``, local metres.

    Raises:
        ValueError: for a negative position.
    """
    position = np.asarray(position, dtype=np.int64)
    if count_nonzero(position < 0):
        raise ValueError("spoke sequence positions must be >= 0")
    # Position 0 gives k = -1, j = 2n - 1 and so a radius of 0: the centre, no special case.
    k, j = np.divmod(position - 1, 2 * n_points)
    r_m = spoke_radii_m(n_points, spacing_m)[j]
    heading = spoke_headings_rad(heading_rad, k)
    centre_m = np.asarray(centre_m, dtype=float)
    x_m, y_m = r_m * np.cos(heading), r_m * np.sin(heading)
    shape = x_m.shape if centre_m.ndim == 1 else np.broadcast_shapes(x_m.shape,
                                                                     centre_m.shape[:-1])
    out = np.empty(shape + (2,))
    np.add(centre_m[..., 0], x_m, out=out[..., 0])  # centre + (x, y), column by column
    np.add(centre_m[..., 1], y_m, out=out[..., 1])
    return out


@functools.lru_cache(maxsize=16)
def spoke_radii_m(n_points: int, spacing_m: float) -> np.ndarray:
    """Distance from the centre of place ``j = (position - 1) mod 2n`` of a spoke (out
    and back), for ``j = 0 .. 2n - 1``, metres (read-only; kept per geometry)."""
    j = np.arange(2 * n_points)
    radii = (n_points - np.abs(n_points - 1 - j)) * spacing_m
    radii.setflags(write=False)
    return radii


def end_of_spoke(position: ArrayLike, n_points: int = 100) -> np.ndarray:
    """The sequence position of the centre that ends the spoke ``position`` lies on.

    Giving a spoke up means flying there next, then on to the next spoke (what the authors'
    drones did on leaving moth mode). Position 0 (the initial centre) and the final centre
    of a spoke map to themselves.

    Args:
        position: sequence positions (``>= 0``).
        n_points: outward waypoints per spoke (``>= 1``).
    """
    per_spoke = 2 * n_points
    return -(-np.asarray(position, dtype=np.int64) // per_spoke) * per_spoke


@dataclass(frozen=True, slots=True)
class GoldenSpokes:
    """The MoBS spoke pattern of one drone (a scalar view of :func:`spoke_waypoints_m`).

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
        return float(spoke_headings_rad(self.heading_rad, k))

    def spoke_waypoints(self, k: int) -> np.ndarray:
        """Waypoints of spoke ``k``, shape ``(2 * n_points, 2)``, local metres: radii
        ``1 .. n``, ``n - 1 .. 1`` spacings, then the centre."""
        first = 1 + k * self.waypoints_per_spoke
        positions = np.arange(first, first + self.waypoints_per_spoke)
        return self._waypoints(positions)

    def waypoint(self, position: int) -> tuple[float, float]:
        """Waypoint ``position`` of the sequence *centre, spoke 0, spoke 1, ...*."""
        x_m, y_m = self._waypoints(position)
        return (float(x_m), float(y_m))

    def _waypoints(self, position: ArrayLike) -> np.ndarray:
        return spoke_waypoints_m(
            self.centre_m, self.heading_rad, position, self.n_points, self.spacing_m
        )


# ------------------------------------------------------------------ moth steps


def random_directions(source: RandomSource, rows: np.ndarray) -> np.ndarray:
    """One unit vector per row, angle uniform in ``[0, 2 pi)``, shape ``(len(rows), 2)``.

    One draw per row from ``source`` (:mod:`missions.streams`): with a per-drone source
    each drone's directions are its own, whatever else is drawn in the same call.
    """
    angle_rad = 2.0 * math.pi * source.random(rows)
    return np.column_stack((np.cos(angle_rad), np.sin(angle_rad)))


def outward_directions(xy_m: ArrayLike, centre_m: ArrayLike) -> np.ndarray:
    """Unit vectors pointing away from ``centre_m``, shape ``(n, 2)``.

    Rows within :data:`AT_CENTRE_M` of the centre have no outward direction and are NaN;
    :func:`moth_step` draws a random direction for them.

    Args:
        xy_m: positions, shape ``(n, 2)``, local metres.
        centre_m: the centre, shape ``(2,)``, local metres.
    """
    offset_m = np.asarray(xy_m, dtype=float) - np.asarray(centre_m, dtype=float)
    distance_m = np.hypot(offset_m[:, 0], offset_m[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        direction = offset_m / distance_m[:, np.newaxis]
    direction[distance_m <= AT_CENTRE_M] = np.nan
    return direction


def moth_step(
    xy_m: ArrayLike,
    previous_reading: ArrayLike,
    reading: ArrayLike,
    direction: ArrayLike,
    source: RandomSource,
    rows: np.ndarray,
    step_m: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """One moth-chemotaxis step for a batch of drones.

    A row keeps its direction on a strict increase, ``reading > previous_reading``.
    Otherwise (same or lower), or when its direction is NaN (none defined), it gets a new
    direction from :func:`random_directions`: one draw per such row, in row order, and
    none for the other rows. Pass ``previous_reading = -inf`` for the first step after a
    plume contact, which has nothing to compare with and keeps the given direction.

    Args:
        xy_m: where each drone read ``reading``, shape ``(n, 2)``, local metres.
        previous_reading: reading at each drone's previous moth waypoint, shape ``(n,)``.
        reading: reading here, shape ``(n,)``, same unit.
        direction: current headings as unit vectors, shape ``(n, 2)`` (NaN rows allowed).
        source: source of the new directions (:mod:`missions.streams`).
        rows: the drones' rows in ``source``, shape ``(n,)``.
        step_m: step length, metres (default 1 m).

    Returns:
        ``(next_waypoints_m, directions)``, both new arrays of shape ``(n, 2)``: each
        waypoint lies ``step_m`` along its row's direction.
    """
    direction = np.array(direction, dtype=float)
    redraw = ~(np.asarray(reading) > np.asarray(previous_reading)) | np.isnan(direction[:, 0])
    count = int(count_nonzero(redraw))
    if count:
        direction[redraw] = random_directions(source, np.asarray(rows)[redraw])
    return np.asarray(xy_m, dtype=float) + step_m * direction, direction
