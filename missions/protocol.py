"""What a mission strategy hears and what it says: observations in, commands out.

Theory of operation
-------------------
A mission strategy (LoCUS, MoBS) is a pure state machine. Its driver (the live ground
station, the replay path or the batch simulator) feeds it :data:`Observation` values and
executes the :data:`Command` values it returns. The strategy never reads a clock, a socket
or a global random generator: time arrives inside observations, randomness through a
``numpy.random.Generator`` given at construction.

Observations and commands are *batches*: each carries arrays with one row per drone, so a
simulator can report twenty arrivals at the same tick in one call and a strategy can answer
with twenty targets at once. A live ground station simply sends batches of one.

A strategy whose drones never interact (MoBS) says so with a class attribute
``independent_drones = True``: its driver may then batch observations of drones that
arrived at different times into one call (``t_s`` is the latest of them), keeping each
drone's own events in order. A formation strategy (LoCUS) gets every batch at one time.

Frames and units: positions are local ENU metres around the survey's start point (x east,
y north, z up, relative to the take-off altitude); time ``t_s`` is seconds since the
mission started on the driver's clock.

The contract, in order of a waypoint cycle:

1. :class:`GoTo` (or :class:`TakeOff`) gives drones targets. The driver reports
   :class:`Arrivals` when each drone is within its acceptance radius of its latest target.
2. :class:`Sample` asks for one reading per listed drone *now*. The driver answers with
   :class:`Readings` (value and the position where it was taken) as soon as it has them.
3. :class:`Losses` reports drones that failed or whose link was lost; :class:`Returns`
   reports lost drones that came back.
4. :class:`Hold` stops drones where they are; :class:`Land` lands them;
   :class:`MissionDone` ends the mission with a reason and the best estimate of the
   maximum.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import numpy as np

__all__ = [
    "Arrivals",
    "Command",
    "GoTo",
    "Hold",
    "Land",
    "Losses",
    "MissionDone",
    "Observation",
    "Readings",
    "Returns",
    "Sample",
    "TakeOff",
    "ids",
]


def ids(drones) -> np.ndarray:
    """Drone ids as a 1-D int64 array (``drones`` itself when it is one)."""
    if type(drones) is np.ndarray and drones.dtype == np.int64 and drones.ndim == 1:
        return drones
    return np.atleast_1d(np.asarray(drones, dtype=np.int64))


# ----------------------------------------------------------------- observations


@dataclass(frozen=True, slots=True, eq=False)
class Arrivals:
    """Drones reached their latest target.

    Attributes:
        t_s: time of arrival, seconds.
        drones: drone ids, shape ``(n,)``.
        xyz_m: where each drone actually is, shape ``(n, 3)``, local metres.
    """

    t_s: float
    drones: np.ndarray
    xyz_m: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class Readings:
    """One sensor reading per drone, with the position it was taken at.

    Attributes:
        t_s: time of the readings, seconds.
        drones: drone ids, shape ``(n,)``.
        xy_m: horizontal positions, shape ``(n, 2)``, local metres.
        values: readings, shape ``(n,)``: normalised in the experiments, ppm in flights.
    """

    t_s: float
    drones: np.ndarray
    xy_m: np.ndarray
    values: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class Losses:
    """Drones failed or lost their link.

    Attributes:
        t_s: time the loss was detected, seconds.
        drones: drone ids, shape ``(n,)``: lost at the same time.
    """

    t_s: float
    drones: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class Returns:
    """Lost drones whose link came back, with where they are.

    Attributes:
        t_s: time, seconds.
        drones: drone ids, shape ``(n,)``.
        xyz_m: their positions, shape ``(n, 3)``, local metres.
    """

    t_s: float
    drones: np.ndarray
    xyz_m: np.ndarray


Observation = Union[Arrivals, Readings, Losses, Returns]

# --------------------------------------------------------------------- commands


@dataclass(frozen=True, slots=True, eq=False)
class TakeOff:
    """Arm and climb to ``alt_m`` above the take-off point; arrival is reported as usual."""

    drones: np.ndarray
    alt_m: float


@dataclass(frozen=True, slots=True, eq=False)
class GoTo:
    """Fly each drone straight to its target.

    Attributes:
        drones: drone ids, shape ``(n,)``.
        xyz_m: targets, shape ``(n, 3)``, local metres (z is altitude above take-off).
        formation: the drones move as one formation: the driver may report their
            :class:`Arrivals` as one batch once the last of them has arrived (each drone
            still holds at its target as soon as it gets there).
    """

    drones: np.ndarray
    xyz_m: np.ndarray
    formation: bool = False


@dataclass(frozen=True, slots=True, eq=False)
class Sample:
    """Take one reading per drone now and report it as :class:`Readings`."""

    drones: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class Hold:
    """Stop and hover where they are."""

    drones: np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class Land:
    """Land where they are (or return home first when ``home`` is true)."""

    drones: np.ndarray
    home: bool = False


@dataclass(frozen=True, slots=True, eq=False)
class MissionDone:
    """The mission ended.

    Attributes:
        reason: why, e.g. ``"converged"``, ``"all lost"``, ``"time limit"``.
        best_xy_m: where the highest reading was taken (the estimate of the maximum), or
            ``None`` when no reading was taken.
        best_value: that reading.
    """

    reason: str
    best_xy_m: tuple[float, float] | None = None
    best_value: float | None = None
    extra: dict = field(default_factory=dict)


Command = Union[TakeOff, GoTo, Sample, Hold, Land, MissionDone]
