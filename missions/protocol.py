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

The same semantics in every driver
----------------------------------
The live flight core (``gcs.core``), replay and the batch simulator
(``mavlink_sim.batch``) carry the commands out alike; ``tests/test_strategy_contract.py``
flies the same scenarios through two of them and compares what the strategy saw and did.

* **Land** takes drones out of the survey: they land where they are (``home``: return to
  launch first, at staggered altitudes, then land). The driver reports nothing more about
  them (no Arrivals, Readings, Losses or Returns). The live core switches them to RTL
  (``home``) or LAND; the batch simulator, which has no ground, stops them where they are
  and takes them out of its event queue (their failures no longer count).
* **Sample** is answered after every command of the batch it came in has been carried out:
  the driver first executes the whole list the strategy returned, then reports the
  :class:`Readings` (in virtual time at the same ``t_s``; live, with the next CO2 reading
  after the request). A strategy never sees a Readings while its previous ``handle`` call
  is still being carried out.
* **Formation arrivals** (``GoTo(formation=True)``): every drone holds at its target as
  soon as it gets there; the driver reports the formation's :class:`Arrivals` in one batch
  when its last member *still live* has arrived. A member lost on the way is left out (its
  loss is reported first), the others are listed in the order of the GoTo. A new GoTo
  that includes a member takes it out of its old group. :class:`FormationArrivals` is
  that rule (the live core uses it; the batch simulator gets the same from one event per
  formation hop at its longest member's arrival, its lanes in the GoTo's order).

Every driver reads a strategy only through :class:`Strategy`: ``start``, ``handle`` and
``status()``, which returns a :class:`StrategyStatus` (frozen: phase, waypoint, spiral, best
reading, plume contact, last slot change, heals, the formation tree, ...).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Arrivals",
    "Command",
    "FormationArrivals",
    "GoTo",
    "Hold",
    "Land",
    "Losses",
    "MissionDone",
    "Observation",
    "Readings",
    "Returns",
    "Sample",
    "SlotChange",
    "Strategy",
    "StrategyStatus",
    "TakeOff",
    "TreeNode",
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


Observation = Arrivals | Readings | Losses | Returns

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


Command = TakeOff | GoTo | Sample | Hold | Land | MissionDone


# --------------------------------------------------------------------- the contract


@dataclass(frozen=True, slots=True)
class TreeNode:
    """One drone of a formation tree, as a display shows it.

    Attributes:
        drone: its id.
        slot: the slot it holds; ``level``: that slot's level (0 = the root).
        parent: the id of the drone in the parent slot (``None`` for the root or an
            empty parent slot).
        heir: the id of the drone that would take its slot if it were lost (``None``:
            nobody, e.g. a leaf).
    """

    drone: int
    slot: int
    level: int
    parent: int | None
    heir: int | None


@dataclass(frozen=True, slots=True)
class SlotChange:
    """The slot change flown last: an heir dispatched, a rebalance or a (re-)insertion.

    Attributes:
        drone: its id.
        from_slot: the slot it leaves (``None`` when it joins from outside).
        to_slot: the slot it takes.
        reason: ``"heir"``, ``"rebalance"`` or ``"insert"``.
    """

    drone: int
    from_slot: int | None
    to_slot: int
    reason: str


@dataclass(frozen=True, slots=True)
class StrategyStatus:
    """Everything a driver or a display may read of a strategy, at one moment.

    Attributes:
        phase: the mission phase (LoCUS: ``"takeoff"``, ``"moving"``, ``"sampling"``,
            ``"healing"``, ``"frozen"``, ``"done"``; ``""`` for a strategy without phases).
        independent_drones: the drones never interact (MoBS): a driver may batch their
            observations across times (see the module docstring).
        waypoints: waypoints sampled so far.
        waypoint_m: the current waypoint (x, y), local metres, or ``None``.
        spiral: the search spiral (``None`` when the strategy has none); ``spiral_index``
            its current waypoint. A display draws the spiral ahead until ``plume_contact``.
        plume_contact: a reading reached the contact threshold.
        best_value: the highest reading so far and ``best_xy_m`` where it was taken
            (``None`` before the first).
        last_move: the slot change flown last; ``moves`` counts them (a driver sees a new
            one when ``moves`` grows).
        heals: heir replacements flown; ``heal_episodes`` the healings finished;
            ``healing_s`` their total duration, seconds.
        tree: the live drones of the formation in slot order (empty without one).
        done: the :class:`MissionDone` once the strategy ended the mission.
    """

    phase: str = ""
    independent_drones: bool = False
    waypoints: int = 0
    waypoint_m: tuple[float, float] | None = None
    spiral: Any = None
    spiral_index: int = 0
    plume_contact: bool = False
    best_value: float | None = None
    best_xy_m: tuple[float, float] | None = None
    last_move: SlotChange | None = None
    moves: int = 0
    heals: int = 0
    heal_episodes: int = 0
    healing_s: float = 0.0
    tree: tuple[TreeNode, ...] = ()
    done: MissionDone | None = None

    @property
    def tree_drones(self) -> tuple[int, ...]:
        """Ids of the drones in the formation tree, slot order."""
        return tuple(n.drone for n in self.tree)


@runtime_checkable
class Strategy(Protocol):
    """A mission strategy as every driver drives it (see the module docstring).

    A driver calls :meth:`start` once, then :meth:`handle` with each observation, and
    carries out the commands returned; it reads the strategy only through :meth:`status`.
    """

    @property
    def independent_drones(self) -> bool:
        """The drones never interact (a driver may batch their observations)."""
        ...

    def start(self, t_s: float) -> list[Command]:
        """Begin the mission at ``t_s``; returns the first commands (the take-off)."""
        ...

    def handle(self, obs: Observation) -> list[Command]:
        """Take in one observation; returns the commands it leads to."""
        ...

    def status(self) -> StrategyStatus:
        """What a driver or a display may read now."""
        ...


class FormationArrivals:
    """The formation-arrival rule of every driver: a formation's drones are reported in
    one :class:`Arrivals` batch once its last live member has arrived.

    Pure bookkeeping on drone ids: :meth:`sent` after each GoTo, :meth:`arrived` with the
    drones that reached their targets and the drones still live, to get the drones to
    report now: lone drones first, as they arrived, then each complete formation in the
    order of its GoTo.
    """

    __slots__ = ("_arrived", "_groups")

    def __init__(self) -> None:
        self._groups: list[list[int]] = []
        self._arrived: set[int] = set()

    def sent(self, drones, *, formation: bool) -> None:
        """``drones`` were given new targets (a formation when ``formation``): a drone in
        an older formation leaves it."""
        group = [int(d) for d in drones]
        if not group:
            return
        members = set(group)
        self._arrived -= members
        if formation:
            self._groups = [[d for d in g if d not in members] for g in self._groups]
            self._groups = [g for g in self._groups if g]
            self._groups.append(group)

    def forget(self, drones) -> None:
        """``drones`` have no target any more (held, landed, lost)."""
        for d in drones:
            self._arrived.discard(int(d))

    def has_arrived(self, drone: int) -> bool:
        """``drone`` arrived and waits for the rest of its formation."""
        return drone in self._arrived

    def in_group(self, drone: int) -> bool:
        return any(drone in g for g in self._groups)

    def arrived(self, drones, live) -> list[int]:
        """Note ``drones`` as arrived (in that order); returns those to report now, given
        the set of ``live`` drones."""
        self._arrived.update(int(d) for d in drones)
        ready = [int(d) for d in drones if not self.in_group(int(d))]
        for group in list(self._groups):
            members = [d for d in group if d in live]
            if all(d in self._arrived for d in members):
                self._groups.remove(group)
                ready.extend(members)
        for d in ready:
            self._arrived.discard(d)
        return ready
