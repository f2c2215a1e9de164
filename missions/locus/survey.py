"""The LoCUS survey: spiral search, gradient following and healing, as a pure state machine.

Theory of operation
-------------------
:class:`LocusSurvey` flies a swarm in a LoCUS :class:`~missions.locus.Formation` and speaks
the batches of :mod:`missions.protocol`. Phases:

``TAKEOFF``  every drone climbs to the survey altitude above its take-off point;
``ASSEMBLE`` the drones fly to their slots around the start point (the first waypoint);
``SAMPLING`` at a waypoint: one reading per drone of the tree is asked for and awaited;
``MOVING``   the swarm flies to the next waypoint (waypoint + rotated slot offset each);
``HEALING``  at a waypoint, after losses: heirs, rebalance and joining drones move one at
             a time along the safe route (descend ``descent_m``, fly under the swarm,
             climb), the rest of the swarm holding;
``FROZEN``   healing mode ``freeze`` after the first loss: everybody holds, for good;
``DONE``     the mission ended (:attr:`LocusSurvey.done` says why).

Waypoint cycle: when every live drone of the tree has arrived, the swarm first heals any
losses (and takes in returning drones), then samples. The readings join a window of the
last ``2 * N_alive``; a least-squares plane is fitted in local metres. With a well-posed,
non-zero fit and a plume contact in the window, the next waypoint is ``step_m`` (2 m) up
the gradient plus a random offset in a 0.1 m disc, and the formation turns by a uniform
angle in [0, 45) degrees. Otherwise the swarm takes the next point of the Archimedean
spiral about the start point (``R_s = (2F - 1) r_max``, F the levels full at start); the
spiral index is kept while the swarm follows the gradient.

Losses (:class:`~missions.protocol.Losses`) are taken in at once but acted on when the
swarm stands at a waypoint: it holds (no new waypoint) until every heir has arrived, so
healing starts only at a waypoint, as in the paper. Outer-Level First order, heir
look-up after each step and rebalance come from the formation itself. Healing modes:

* ``heal``: as above;
* ``none``: nobody replaces a lost drone; the live drones below it lose their relay and
  drop out (they are told to hold and are no longer commanded);
* ``freeze``: the authors' "healing disabled" runs: the swarm stops at the first loss.

The strategy never reads a clock or a global random generator: time comes in with each
observation and randomness from the generator passed at construction.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import ArrayLike

from missions.gradient import ReadingWindow, _fit, gradient_step
from missions.locus.formation import Formation, Move
from missions.locus.slots import FormationError, Packing
from missions.protocol import (
    Arrivals,
    Command,
    GoTo,
    Hold,
    Land,
    Losses,
    MissionDone,
    Observation,
    Readings,
    Returns,
    Sample,
    SlotChange,
    StrategyStatus,
    TakeOff,
    TreeNode,
    ids,
)
from missions.search import ArchimedeanSpiral, spiral_shift_rad

__all__ = ["Healing", "LocusConfig", "LocusSurvey", "Phase"]


class Healing(str, Enum):
    """What the swarm does about lost drones."""

    HEAL = "heal"
    NONE = "none"
    FREEZE = "freeze"


class Phase(str, Enum):
    """Where a LoCUS survey is (see the module docstring)."""

    TAKEOFF = "takeoff"
    ASSEMBLE = "assemble"
    SAMPLING = "sampling"
    MOVING = "moving"
    HEALING = "healing"
    FROZEN = "frozen"
    DONE = "done"


@dataclass(frozen=True, slots=True)
class LocusConfig:
    """Parameters of a LoCUS survey (defaults: the paper's, as LOCUS_SPEC.md says).

    Attributes:
        r_min_m: safety spacing, metres.
        r_max_m: shell spacing, metres.
        packing: slot packing, ``"paper"`` or ``"tight"``.
        altitude_m: survey altitude above take-off, metres.
        healing: ``"heal"``, ``"none"`` or ``"freeze"``.
        step_m: gradient step of the swarm waypoint, metres.
        jitter_m: radius of the random offset added to each gradient step, metres.
        max_rotation_deg: each gradient step turns the formation by U[0, this), degrees.
        contact_threshold: readings at or above this are plume contact (0.005 normalised;
            background + threshold in ppm).
        descent_m: how far below the swarm moving drones fly, metres (default ``r_min_m``).
        stall_waypoints: real flights, where the source is unknown: end the survey
            ("converged") once no reading has beaten the best by more than
            ``stall_margin`` for this many waypoints after plume contact. ``None``
            (default, the experiments): never.
        stall_margin: see ``stall_waypoints``, in reading units (1 ppm in flights).
        returning: a lost drone whose link comes back ``"rejoin"``s at the first empty
            slot or is sent ``"home"``.
        spiral: the search spiral's angles (:data:`missions.search.SPIRAL_ANGLES`):
            ``"12deg"``, the paper's, or ``"golden"``, each revolution turned a further
            12 deg / phi so that no direction is blind.
    """

    r_min_m: float = 3.0
    r_max_m: float = 3.0
    packing: str = Packing.PAPER.value
    altitude_m: float = 10.0
    healing: str = Healing.HEAL.value
    step_m: float = 2.0
    jitter_m: float = 0.1
    max_rotation_deg: float = 45.0
    contact_threshold: float = 0.005
    descent_m: float | None = None
    stall_waypoints: int | None = None
    stall_margin: float = 1.0
    returning: str = "rejoin"
    spiral: str = "12deg"

    def __post_init__(self) -> None:
        spiral_shift_rad(self.spiral)  # raises for an unknown schedule
        Healing(self.healing)
        Packing(self.packing)
        if self.returning not in ("rejoin", "home"):
            raise ValueError(f"returning must be 'rejoin' or 'home', got {self.returning!r}")
        for name in ("altitude_m", "step_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        descent = self.r_min_m if self.descent_m is None else self.descent_m
        if not 0 <= descent < self.altitude_m:
            raise ValueError(
                f"descent_m ({descent:g} m) must lie in [0, altitude_m = {self.altitude_m:g} m)"
            )


class LocusSurvey:
    """A LoCUS survey of one swarm.

    Args:
        config: survey parameters.
        rng: the survey's only source of randomness (gradient jitter and rotation).
        drones: vehicle ids in launch order; the first is the root.
        centre_m: start point (local metres): the first waypoint and the spiral's centre.

    Raises:
        FormationError: for an impossible formation geometry.
    """

    def __init__(
        self,
        config: LocusConfig,
        rng: np.random.Generator,
        drones: ArrayLike,
        centre_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.config = config
        self._rng = rng
        self._vehicle = ids(drones)
        vehicles = self._vehicle.tolist()
        if len(set(vehicles)) != len(vehicles) or not vehicles:
            raise FormationError("a survey needs one or more distinct drone ids")
        n = len(vehicles)
        self._index = {v: i for i, v in enumerate(vehicles)}
        self._all_indices = list(range(n))
        # Vehicle ids 0 .. n-1 in order (the batch simulator's): id i is index i.
        self._identity = self._vehicle.ndim == 1 and vehicles == self._all_indices
        self.formation = Formation(
            n, config.r_min_m, config.r_max_m, config.packing, descent_m=config.descent_m
        )
        self._descent_m = self.formation.descent_m
        full = _full_levels(self.formation)
        self.spiral = ArchimedeanSpiral.for_formation(centre_m, full, config.r_max_m,
                                                      config.spiral)
        self.spiral_index = 0
        self.waypoint_m = np.array(centre_m, dtype=float)
        self.rotation_rad = 0.0
        self._max_rotation_rad = math.radians(config.max_rotation_deg)
        self._pos = np.zeros((n, 3))
        self._pos[:, :2] = centre_m
        self._alive = np.ones(n, dtype=bool)
        # The live tree (slot order), its vehicle ids and slot offsets, kept between
        # waypoints; _tree_changed() drops them whenever the formation or _alive changes.
        self._tree_cache: list[int] | None = None
        self._tree_vehicle: np.ndarray | None = None
        self._tree_xy: tuple[np.ndarray, np.ndarray] | None = None
        self._tree_set: frozenset[int] | None = None
        # The tree's slot offsets as (sx, sx, 0) and (sy, sy, 1) rows, and the terms of
        # its targets at one rotation (see _slot_targets).
        self._tree_rows: tuple[np.ndarray, ...] | None = None
        self._tree_terms: tuple[float, np.ndarray, np.ndarray] | None = None
        self._waypoint3 = np.zeros(3)  # (x, y, 0) of the waypoint
        self._pending: set[int] = set()  # drones whose latest target is not reached yet
        self._awaiting: set[int] = set()  # drones whose reading is not in yet
        self._cycle_xy: list[np.ndarray] = []
        self._cycle_values: list[np.ndarray] = []
        self._cycle_drones: list[list[int]] = []  # the drones of each batch of the cycle
        self._sample_order: list[int] = []  # the drones asked for a reading, Sample order
        self._window = ReadingWindow(2 * n)
        self._unprocessed: list[int] = []  # lost, not yet healed around
        self._joining: list[int] = []  # returned, waiting to be inserted
        self._queue: deque[Move] = deque()
        self._legs: deque[np.ndarray] = deque()
        self._mover: int | None = None
        self._rebalanced = True
        self._heal_start_s = 0.0
        self.phase = Phase.TAKEOFF
        self.done: MissionDone | None = None
        self.best_value = -math.inf
        self.best_xy_m: tuple[float, float] | None = None
        self._contact = False
        self._stall = 0
        # Statistics a driver may report.
        self.last_move: Move | None = None  # the slot change flown last (heir, rebalance, insert)
        self.heals = 0  # heir replacements flown
        self.heal_episodes = 0
        self.healing_s = 0.0
        self.waypoints = 0
        self.moves = 0  # slot changes flown (last_move is the latest)

    independent_drones = False
    """Its drones fly as one formation: every observation batch is of one time."""

    # ------------------------------------------------------------------ queries

    @property
    def vehicle_ids(self) -> np.ndarray:
        """The drone ids the survey flies, by the formation's drone index."""
        return self._vehicle

    @property
    def plume_contact(self) -> bool:
        """A reading of the swarm has reached the contact threshold (the spiral is over)."""
        return self._contact

    @property
    def tree_drones(self) -> np.ndarray:
        """Vehicle ids of the live drones in the formation, slot order."""
        return self._vehicle[self._tree()]

    @property
    def alive_drones(self) -> np.ndarray:
        """Vehicle ids of the drones not reported lost."""
        return self._vehicle[self._alive]

    def status(self) -> StrategyStatus:
        """What a driver or a display may read now (see :class:`StrategyStatus`)."""
        vehicle = self._vehicle.tolist()
        f = self.formation
        tree = []
        for i in self._tree():
            p, h = f.parent(i), f.heir(i)
            tree.append(TreeNode(vehicle[i], f.slot_of(i), f.level_of(i),
                                 None if p is None else vehicle[p], None if h is None else vehicle[h]))
        move = self.last_move
        last = None if move is None else SlotChange(
            vehicle[move.drone], move.from_slot, move.to_slot, move.reason.value)
        has_best = self.best_xy_m is not None and math.isfinite(self.best_value)
        return StrategyStatus(
            phase=self.phase.value, independent_drones=False, waypoints=self.waypoints,
            waypoint_m=(float(self.waypoint_m[0]), float(self.waypoint_m[1])),
            spiral=self.spiral, spiral_index=self.spiral_index, plume_contact=self._contact,
            best_value=float(self.best_value) if has_best else None,
            best_xy_m=self.best_xy_m if has_best else None,
            last_move=last, moves=self.moves, heals=self.heals,
            heal_episodes=self.heal_episodes, healing_s=float(self.healing_s),
            tree=tuple(tree), done=self.done)

    # ------------------------------------------------------------------ driving

    def start(self, t_s: float) -> list[Command]:
        """Begin: every drone takes off to the survey altitude."""
        del t_s  # the take-off needs no time of its own
        self._pending = set(range(len(self._vehicle)))
        return [TakeOff(self._vehicle.copy(), self.config.altitude_m)]

    def handle(self, obs: Observation) -> list[Command]:
        """Take in one observation; return the commands it leads to."""
        if self.phase is Phase.DONE:
            return []
        if isinstance(obs, Arrivals):
            return self._on_arrivals(obs)
        if isinstance(obs, Readings):
            return self._on_readings(obs)
        if isinstance(obs, Losses):
            return self._on_losses(obs)
        if isinstance(obs, Returns):
            return self._on_returns(obs)
        raise TypeError(f"not an observation: {obs!r}")

    # ---------------------------------------------------------- observations

    def _indices(self, drones: np.ndarray) -> list[int]:
        return self._rows(drones)[0]

    def _rows(self, drones: np.ndarray) -> tuple[list[int], np.ndarray | list[int] | slice]:
        """Indices of ``drones``, as a list and as an index for numpy arrays."""
        if (self._identity and isinstance(drones, np.ndarray) and drones.ndim == 1
                and drones.dtype == np.int64):
            idx = drones.tolist()
            if idx == self._all_indices:
                return idx, slice(None)
            if not idx or (min(idx) >= 0 and max(idx) < len(self._vehicle)):
                return idx, drones
        try:
            idx = [self._index[int(d)] for d in drones]
        except KeyError as exc:
            raise ValueError(f"drone {exc.args[0]} is not part of this survey") from None
        return idx, idx

    def _on_arrivals(self, obs: Arrivals) -> list[Command]:
        idx, rows = self._rows(obs.drones)
        self._pos[rows] = obs.xyz_m
        self._pending.difference_update(idx)
        if self._mover is not None and self._mover in idx:
            if self._legs:  # next leg of the safe route
                self._pending.add(self._mover)
                return [GoTo(self._vehicle[[self._mover]], self._legs.popleft()[None, :])]
            self._mover = None  # in its new slot
        if self._pending or self.phase is Phase.SAMPLING or self.phase is Phase.FROZEN:
            return []
        return self._advance(obs.t_s)

    def _on_readings(self, obs: Readings) -> list[Command]:
        if self.phase is not Phase.SAMPLING:
            return []
        idx = self._indices(obs.drones)
        awaiting = self._awaiting
        if idx and awaiting.issuperset(idx):  # every reading is awaited (the usual case)
            keep: range | list[int] = range(len(idx))
        else:
            keep = [k for k, i in enumerate(idx) if i in awaiting]
        if keep:
            xy = np.asarray(obs.xy_m, dtype=float).reshape(-1, 2)
            values = np.asarray(obs.values, dtype=float).reshape(-1)
            kept = idx if len(keep) == len(idx) else [idx[k] for k in keep]
            awaiting.difference_update(kept)
            if len(keep) == len(xy) == len(values):  # all of them
                if not awaiting and not self._cycle_values and idx == self._sample_order:
                    # The waypoint's readings in one batch, in Sample order (the
                    # simulator's): they are used before this call returns, so no copies.
                    return self._decide(obs.t_s, xy, values)
                xy, values = xy.copy(), values.copy()
            else:
                xy, values = xy[keep], values[keep]
            self._cycle_xy.append(xy)
            self._cycle_values.append(values)
            self._cycle_drones.append(list(kept))
        if self._awaiting:
            return []
        return self._decide(obs.t_s)

    def _on_losses(self, obs: Losses) -> list[Command]:
        lost = [i for i in self._indices(obs.drones) if self._alive[i]]
        if not lost:
            return []
        self._alive[lost] = False
        self._tree_changed()
        for i in lost:
            self._pending.discard(i)
            self._awaiting.discard(i)
        if not self._alive.any():
            return self._finish("all lost")
        mode = Healing(self.config.healing)
        if mode is Healing.FREEZE:
            if self.phase is Phase.FROZEN:
                return []
            self.phase = Phase.FROZEN
            return [Hold(self.alive_drones)]
        commands: list[Command] = []
        if mode is Healing.NONE:
            in_tree = [i for i in lost if i in self.formation]
            cut = self.formation.drop(in_tree) if in_tree else []
            self._tree_changed()
            for i in cut:
                self._pending.discard(i)
                self._awaiting.discard(i)
            if cut:
                commands.append(Hold(self._vehicle[cut]))
            if len(self.formation) == 0:
                return commands + self._finish("no active drones")
        else:
            self._unprocessed.extend(i for i in lost if i in self.formation)
            if self._mover in lost:  # the drone in flight to its new slot is gone
                self._mover = None
                self._legs.clear()
        return commands + self._resume_if_idle(obs.t_s)

    def _on_returns(self, obs: Returns) -> list[Command]:
        idx = self._indices(obs.drones)
        rows = [k for k, i in enumerate(idx) if not self._alive[i]]
        if not rows:
            return []
        back = [idx[k] for k in rows]
        self._alive[back] = True
        self._tree_changed()
        self._pos[back] = np.asarray(obs.xyz_m, dtype=float).reshape(-1, 3)[rows]
        if self.config.returning == "home" or self.phase is Phase.FROZEN:
            return [Land(self._vehicle[back], home=True)]
        self._joining.extend(back)
        return self._resume_if_idle(obs.t_s)

    def _resume_if_idle(self, t_s: float) -> list[Command]:
        """After a loss, the swarm may have nobody left to wait for."""
        if self.phase is Phase.SAMPLING and not self._awaiting:
            return self._decide(t_s)
        if self.phase is Phase.HEALING and self._mover is None:
            return self._continue_healing(t_s)
        if self.phase in (Phase.MOVING, Phase.ASSEMBLE, Phase.TAKEOFF) and not self._pending:
            return self._advance(t_s)
        return []

    # ------------------------------------------------------------------ phases

    def _tree_changed(self) -> None:
        """Forget the cached tree: the formation or the live set changed."""
        self._tree_cache = self._tree_vehicle = self._tree_xy = self._tree_set = None
        self._tree_rows = self._tree_terms = None

    def _tree(self) -> list[int]:
        """The live drones of the formation, slot order (cached; do not modify)."""
        tree = self._tree_cache
        if tree is None:
            alive = self._alive
            tree = self._tree_cache = [i for i in self.formation.drones if alive[i]]
        return tree

    def _tree_members(self) -> set[int]:
        """The drones of :meth:`_tree`, a fresh set."""
        if self._tree_set is None:
            self._tree_set = frozenset(self._tree())
        return set(self._tree_set)

    def _tree_vehicles(self) -> np.ndarray:
        """Vehicle ids of :meth:`_tree`, a fresh array."""
        if self._tree_vehicle is None:
            self._tree_vehicle = self._vehicle[self._tree()]
        return self._tree_vehicle.copy()

    def _slot_targets(self, drones: list[int]) -> np.ndarray:
        """Where ``drones`` go: their slots turned by the rotation about the waypoint, at
        the survey altitude; ``(x + c sx - s sy, y + s sx + c sy, altitude)`` for a slot
        offset ``(sx, sy)``, ``c`` and ``s`` the rotation's cosine and sine."""
        tree = drones is self._tree_cache
        if tree and self._tree_xy is not None:
            x, y = self._tree_xy
        else:
            slots = [self.formation.slot_of(i) for i in drones]
            lay = self.formation.layout
            x, y = lay.x_m[slots], lay.y_m[slots]
            if tree:
                self._tree_xy = (x, y)
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        if not tree:
            out = np.empty((len(drones), 3))
            out[:, 0] = self.waypoint_m[0] + c * x - s * y
            out[:, 1] = self.waypoint_m[1] + s * x + c * y
            out[:, 2] = self.config.altitude_m
            return out
        # The whole tree, every waypoint: the same sums, (waypoint + (c sx, s sx, 0)) +
        # (-s sy, c sy, altitude), with the terms kept while the rotation stays (on the
        # spiral).
        terms = self._tree_terms
        if terms is None or terms[0] != self.rotation_rad:
            if self._tree_rows is None:
                n = len(drones)
                self._tree_rows = (np.column_stack((x, x, np.zeros(n))),
                                   np.column_stack((y, y, np.ones(n))), np.empty((n, 3)),
                                   np.empty((n, 3)), np.zeros(3), np.empty(3))
            rows_x, rows_y, turned_x, turned_y, factors_x, factors_y = self._tree_rows
            factors_x[0], factors_x[1] = c, s
            factors_y[0], factors_y[1], factors_y[2] = -s, c, self.config.altitude_m
            terms = self._tree_terms = (self.rotation_rad,
                                        np.multiply(rows_x, factors_x, out=turned_x),
                                        np.multiply(rows_y, factors_y, out=turned_y))
        waypoint = self._waypoint3
        waypoint[:2] = self.waypoint_m
        out = terms[1] + waypoint
        out += terms[2]
        return out

    def _fly_swarm(self, phase: Phase) -> list[Command]:
        tree = self._tree()
        self.phase = phase
        self._pending = self._tree_members()
        return [GoTo(self._tree_vehicles(), self._slot_targets(tree), formation=True)]

    def _advance(self, t_s: float) -> list[Command]:
        """Everybody the swarm waited for has arrived."""
        if self.phase is Phase.TAKEOFF:
            return self._fly_swarm(Phase.ASSEMBLE)
        if self.phase is Phase.HEALING:
            return self._continue_healing(t_s)
        return self._at_waypoint(t_s)

    def _at_waypoint(self, t_s: float) -> list[Command]:
        if self._unprocessed or self._joining:
            self.phase = Phase.HEALING
            self._heal_start_s = t_s
            return self._continue_healing(t_s)
        tree = self._tree()
        if not tree:
            return self._finish("no active drones")
        self.phase = Phase.SAMPLING
        self._awaiting = self._tree_members()
        self._sample_order = list(tree)
        self._cycle_xy.clear()
        self._cycle_values.clear()
        self._cycle_drones.clear()
        return [Sample(self._tree_vehicles())]

    def _continue_healing(self, t_s: float) -> list[Command]:
        """Fly the next heir, rebalance or joining move; resume the survey when none is left."""
        f = self.formation
        while True:
            if self._unprocessed:
                group = [i for i in dict.fromkeys(self._unprocessed) if i in f]
                self._unprocessed.clear()
                # A lost drone's own pending move is void: the formation already counts
                # it in its new slot, where its heir now replaces it.
                self._queue = deque(m for m in self._queue if self._alive[m.drone])
                moves = f.fail(group)
                self._tree_changed()
                self.heals += len(moves)
                self._queue.extend(moves)
                self._rebalanced = False
            if self._joining:
                for i in self._joining:
                    if i not in f:
                        self._queue.append(f.insert(i))
                        self._tree_changed()
                self._joining.clear()
                self._rebalanced = False
            while self._queue:
                move = self._queue.popleft()
                if self._alive[move.drone]:
                    return self._fly_move(move)
            if not self._rebalanced:
                self._rebalanced = True
                self._queue.extend(f.rebalance())
                self._tree_changed()
                if self._queue:
                    continue
            break
        self.healing_s += t_s - self._heal_start_s
        self.heal_episodes += 1
        self._window.resize(max(2 * len(self._tree()), 1))
        return self._at_waypoint(t_s)

    def _fly_move(self, move: Move) -> list[Command]:
        """Send one drone along the safe route to its new slot at the current waypoint."""
        i = move.drone
        target = self._slot_targets([i])[0]
        low = self.config.altitude_m - self._descent_m
        x, y = self._pos[i, 0], self._pos[i, 1]
        self._legs = deque([np.array([target[0], target[1], low]), target])
        self._mover = i
        self.last_move = move
        self.moves += 1
        self._pending = {i}
        return [GoTo(self._vehicle[[i]], np.array([[x, y, low]]))]

    def _decide(self, t_s: float, xy: np.ndarray | None = None,
                values: np.ndarray | None = None) -> list[Command]:
        """All readings of this waypoint are in (``xy`` and ``values`` when they came in
        one batch, else the cycle's batches): choose the next waypoint and fly there."""
        if self._unprocessed or self._joining:
            return self._at_waypoint(t_s)  # heal first, then sample again
        self.waypoints += 1
        if values is None and self._cycle_values:
            xy, values = self._cycle_in_sample_order()
        window = self._window
        if values is not None:
            if 2 * len(values) != window.capacity:
                window.resize(2 * len(values))
            window._append(xy, values)
            k = int(values.argmax())
            best = float(values[k])  # the maximum (NaN if any reading is NaN)
            improved = best > self.best_value + self.config.stall_margin
            if best > self.best_value:
                self.best_value = best
                self.best_xy_m = (float(xy[k, 0]), float(xy[k, 1]))
            self._contact = self._contact or best >= self.config.contact_threshold
            if self.config.stall_waypoints is not None and self._contact:
                self._stall = 0 if improved else self._stall + 1
                if self._stall >= self.config.stall_waypoints:
                    return [Land(self.alive_drones, home=True), *self._finish("converged")]
        readings = window._view()
        in_plume = (len(readings) > 0 and float(np.maximum.reduce(readings[:, 2]))
                    >= self.config.contact_threshold)
        if in_plume and len(readings) >= 3:
            fit = _fit(readings[:, :2], readings[:, 2], rows=readings)
            well_posed = fit.well_posed
        else:  # no contact in the window, or too few readings: no gradient to follow
            well_posed = False
            _check_finite(readings)  # as the fit would
        if well_posed and in_plume:
            (x, y), turn = gradient_step(
                (float(self.waypoint_m[0]), float(self.waypoint_m[1])), fit, self._rng,
                step_m=self.config.step_m, jitter_m=self.config.jitter_m,
                max_rotation_rad=self._max_rotation_rad,
            )
            self.waypoint_m = np.array([x, y])
            self.rotation_rad = (self.rotation_rad + turn) % (2 * math.pi)
        else:
            self.spiral_index += 1
            self.waypoint_m = np.array(self.spiral.point(self.spiral_index))
        return self._fly_swarm(Phase.MOVING)

    def _cycle_in_sample_order(self) -> tuple[np.ndarray, np.ndarray]:
        """The cycle's readings (several batches, or one short of the waypoint's), in the
        order of the Sample command, as one batch would bring them.

        The window keeps the newest ``2 * N_alive`` readings and drops the oldest when it
        shrinks (after a loss): in arrival order, which readings of a waypoint survive would
        depend on how the radio and the ground station's steps happened to split them."""
        xy, values = self._cycle_xy, self._cycle_values
        drones = [i for batch in self._cycle_drones for i in batch]
        rank = {i: k for k, i in enumerate(self._sample_order)}
        order = sorted(range(len(drones)), key=lambda k: rank.get(drones[k], len(rank)))
        if len(values) == 1 and order == list(range(len(drones))):
            return xy[0], values[0]
        return np.concatenate(xy)[order], np.concatenate(values)[order]

    def _finish(self, reason: str) -> list[Command]:
        self.phase = Phase.DONE
        self.done = MissionDone(reason, self.best_xy_m,
                                None if self.best_xy_m is None else self.best_value)
        return [self.done]


def _check_finite(readings: np.ndarray) -> None:
    """Raise as :func:`~missions.gradient.fit_plane` does for non-finite readings."""
    if (not math.isfinite(float(np.add.reduce(readings, axis=None)))  # inf or nan in a sum
            and not np.isfinite(readings).all()):
        raise ValueError("positions and values must be finite")


def _full_levels(formation: Formation) -> int:
    """Levels completely filled by the formation (level 0 counts), at least 1."""
    lay = formation.layout
    full = 0
    for k in range(lay.n_levels):
        if all(formation.drone_at(s) is not None for s in lay.slots_of_level(k)):
            full += 1
        else:
            break
    return max(full, 1)
