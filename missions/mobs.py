"""MoBS, the baseline: every drone searches alone with golden-angle spokes and moth steps.

Theory of operation
-------------------
MoBS drones never communicate, so :class:`MobsSurvey` keeps one row of numpy state per
drone and does not care which flight (or which simulated trial) a drone belongs to: a
batch simulator can drive the 2,000 drones of 100 trials through one instance, a ground
station the 20 drones of one flight. Every observation is handled with array operations
over its rows; there are no per-drone objects or loops.

Each drone repeats the waypoint cycle of :mod:`missions.protocol`: ``TakeOff`` or
``GoTo`` -> ``Arrivals`` -> ``Sample`` -> ``Readings`` -> ``GoTo`` -> ... A drone is in
one of two modes (:class:`Mode`):

* **spoke**: it walks the sequence *centre, spoke 0, spoke 1, ...* of
  :func:`missions.search.spoke_waypoints_m`: spoke ``k`` heads ``heading + k * 2 pi /
  phi``, goes ``spoke_points`` waypoints ``spacing_m`` apart out, comes back and ends at
  the centre, so every hop is ``spacing_m`` long. The take-off point counts as the first
  centre (drones are assumed to take off at the centre): after take-off a drone flies
  straight to the first waypoint of spoke 0.
* **moth**: it steps ``moth_step_m`` from where it read (:func:`missions.search.moth_step`).

A reading ``r`` below ``contact_threshold`` (or NaN) counts as exactly zero, both for the
zero count and for the increase test, so sub-threshold sensor noise never looks like a
gradient. On each reading:

* spoke, ``r`` non-zero: plume contact, moth mode; the first step is outward from the
  centre (a random direction at the centre itself, as there is no outward there); the
  drone's spoke position is kept.
* spoke, ``r`` zero: the next spoke waypoint.
* moth: a non-zero ``r`` resets the count of consecutive zero readings, a zero adds one.
  More than ``max_zero_readings`` (4) consecutive zeros revert the drone to spoke mode,
  giving the interrupted spoke up as the authors' drones did: it flies to the centre (a
  long hop) and then starts the next spoke. Otherwise it takes a moth step: the direction
  stands on a strict increase over the previous moth reading, else a new one is drawn.
  A later contact starts moth mode afresh (the paper's text; the authors' code allowed one
  switch per drone and never reset its zero count).

Randomness, in the order drawn from the ``numpy.random.Generator`` given:

1. at construction, unless ``headings_rad`` is given, one spoke-0 heading per drone,
   uniform in ``[0, 2 pi)``, in the order of ``drones``;
2. in each ``handle(Readings)``, one angle uniform in ``[0, 2 pi)`` per row that needs a
   new direction (a moth step without strict increase, or contact at the very centre), in
   the row order of the observation. Nothing else draws.

So splitting a batch of readings into smaller batches, handled in the same row order,
changes nothing: per-drone decisions do not depend on batching. They do depend on the
order in which *all* drones of the instance draw: the drones of one simulated trial see
different numbers if other trials share the instance or deliver their readings in another
order. The run as a whole is reproducible from the seed and the call sequence.

Losses and returns: a lost drone is never commanded again and its later arrivals and
readings are ignored (a failed MoBS drone simply stops; nothing else changes). A drone
that returns resumes: it is sent its take-off again if it never arrived anywhere,
otherwise back to its latest target; on arrival it samples and goes on with its state
unchanged.

Observations out of turn (an arrival from a drone that is not flying to a target, a
reading nobody asked for, a return of a drone that is not lost, anything before
:meth:`MobsSurvey.start`) are ignored, so late or repeated reports from a live link do
no harm. Unknown or repeated drone ids within one observation are a driver error and
raise :class:`ValueError`.

MoBS never ends a mission by itself: spokes never run out, and whether a drone is near the
maximum, or time is up, only the driver knows. :attr:`MobsSurvey.best_values` and
:attr:`MobsSurvey.best_xy_m` give what it needs for :class:`~missions.protocol.MissionDone`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike

from missions._numpy import count_nonzero
from missions.protocol import (
    Arrivals,
    Command,
    GoTo,
    Losses,
    Observation,
    Readings,
    Returns,
    Sample,
    StrategyStatus,
    TakeOff,
    ids,
)
from missions.search import (
    end_of_spoke,
    moth_step,
    outward_directions,
    spoke_headings_rad,
    spoke_radii_m,
)
from missions.streams import RandomSource, as_random_source

__all__ = ["MobsConfig", "MobsSurvey", "Mode"]


class Mode(IntEnum):
    """What a MoBS drone is doing (the values of :attr:`MobsSurvey.modes`)."""

    SPOKE = 0
    MOTH = 1


# What each drone waits for (private: drivers see the commands); a lost drone waits for
# nothing (so one look at the phase tells whether a report is due and the drone alive).
_IDLE, _FLYING, _SAMPLING, _LOST = 0, 1, 2, -1
_MOTH = int(Mode.MOTH)  # plain ints compare faster with numpy arrays than IntEnum members
_count = count_nonzero
_FEW_IDS = 100  # rows_of checks this many ids or fewer in plain ints


@dataclass(frozen=True, slots=True)
class MobsConfig:
    """MoBS parameters.

    Attributes:
        altitude_m: flight altitude above take-off, metres (> 0).
        spoke_points: outward waypoints per spoke (>= 1).
        spacing_m: distance between spoke waypoints, metres (> 0).
        moth_step_m: moth step length, metres (> 0).
        contact_threshold: readings ``>=`` this are plume contact, lower ones count as zero
            (reading units: 0.005 for the normalised field, background plus a margin for
            ppm).
        max_zero_readings: consecutive zero readings tolerated in moth mode (>= 0); one
            more reverts the drone to spoke search.
    """

    altitude_m: float = 10.0
    spoke_points: int = 100
    spacing_m: float = 1.0
    moth_step_m: float = 1.0
    contact_threshold: float = 0.005
    max_zero_readings: int = 4

    def __post_init__(self) -> None:
        for key in ("altitude_m", "spacing_m", "moth_step_m"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key} must be a positive finite number, got {value!r}")
        if self.spoke_points < 1:
            raise ValueError(f"spoke_points must be >= 1, got {self.spoke_points!r}")
        if self.max_zero_readings < 0:
            raise ValueError(f"max_zero_readings must be >= 0, got {self.max_zero_readings!r}")
        if not math.isfinite(self.contact_threshold):
            raise ValueError(f"contact_threshold must be finite, got {self.contact_threshold!r}")


def _readonly(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.flags.writeable = False
    return view


class MobsSurvey:
    """The MoBS strategy for a set of independent drones (see the module docstring).

    Args:
        config: parameters.
        rng: the only source of randomness (draw order in the module docstring).
        drones: drone ids, distinct integers, at least one. Per-drone views follow this
            order.
        centre_m: hub of every drone's spokes, local metres.
        headings_rad: spoke-0 heading per drone, radians; drawn uniformly in ``[0, 2 pi)``
            from ``rng`` when ``None``.

    Raises:
        ValueError: for no drones, repeated ids or headings of the wrong shape.
    """

    independent_drones = True
    """Its drones never interact: a driver may hand it observations of drones that
    arrived or read at different times in one batch (each drone's own order kept)."""


    def __init__(
        self,
        config: MobsConfig,
        rng: np.random.Generator | RandomSource,
        drones: ArrayLike,
        centre_m: tuple[float, float] = (0.0, 0.0),
        headings_rad: ArrayLike | None = None,
    ) -> None:
        self._config = config
        self._random = as_random_source(rng)
        self._drones = ids(drones).copy()
        n = self._drones.size
        if self._drones.ndim != 1 or n == 0:
            raise ValueError("drones must be a non-empty 1-D sequence of ids")
        self._sorted_rows = np.argsort(self._drones, kind="stable")
        # Ids 0 .. n-1 in order (a batch simulator's): id i is row i.
        self._identity = self._drones.tolist() == list(range(n))
        self._sorted_ids = self._drones[self._sorted_rows]
        repeated = self._sorted_ids[1:][self._sorted_ids[1:] == self._sorted_ids[:-1]]
        if repeated.size:
            raise ValueError(f"drone ids repeated: {np.unique(repeated).tolist()}")
        self._centre_m = np.array(centre_m, dtype=float)
        if self._centre_m.shape != (2,):
            raise ValueError(f"centre_m must be (x_m, y_m), got {centre_m!r}")
        if headings_rad is None:
            self._heading_rad = 2.0 * math.pi * self._random.random(np.arange(n))
        else:
            self._heading_rad = np.array(headings_rad, dtype=float)
            if self._heading_rad.shape != (n,):
                raise ValueError(f"need one heading per drone, {n}, got {self._heading_rad.shape}")

        self._started = False
        self._mode = np.full(n, Mode.SPOKE, dtype=np.int8)
        self._phase = np.full(n, _IDLE, dtype=np.int8)
        self._alive = np.ones(n, dtype=bool)
        self._airborne = np.zeros(n, dtype=bool)  # arrived somewhere since take-off
        self._spoke_position = np.zeros(n, dtype=np.int64)  # 0: the take-off centre
        # The direction of each drone's current spoke k, kept while it walks it.
        self._spoke_k = np.full(n, -2, dtype=np.int64)  # (-2: none yet; k >= -1)
        self._spoke_cos = np.zeros(n)
        self._spoke_sin = np.zeros(n)
        self._target_xy_m = np.tile(self._centre_m, (n, 1))
        self._direction = np.full((n, 2), np.nan)  # moth heading, unit vector
        self._previous = np.zeros(n)  # previous moth reading, zeroed below threshold
        self._zeros = np.zeros(n, dtype=np.int64)  # consecutive zero moth readings
        self._best_value = np.full(n, -np.inf)
        self._best_xy_m = np.full((n, 2), np.nan)

    # ------------------------------------------------------------------ views

    @property
    def config(self) -> MobsConfig:
        """The parameters."""
        return self._config

    @property
    def drones(self) -> np.ndarray:
        """Drone ids, shape ``(N,)``, in construction order (the row order of every view)."""
        return _readonly(self._drones)

    @property
    def headings_rad(self) -> np.ndarray:
        """Spoke-0 heading per drone, radians."""
        return _readonly(self._heading_rad)

    @property
    def modes(self) -> np.ndarray:
        """:class:`Mode` value per drone, int8."""
        return _readonly(self._mode)

    @property
    def alive(self) -> np.ndarray:
        """True for drones not lost."""
        return _readonly(self._alive)

    @property
    def spoke_positions(self) -> np.ndarray:
        """Position per drone in its spoke sequence (see
        :func:`missions.search.spoke_waypoints_m`): its latest spoke target, kept while in
        moth mode."""
        return _readonly(self._spoke_position)

    @property
    def targets_xy_m(self) -> np.ndarray:
        """Latest target per drone, shape ``(N, 2)``, local metres (the centre before any
        ``GoTo``)."""
        return _readonly(self._target_xy_m)

    @property
    def zero_readings(self) -> np.ndarray:
        """Consecutive zero readings per drone in moth mode (0 in spoke mode)."""
        return _readonly(self._zeros)

    @property
    def best_values(self) -> np.ndarray:
        """Highest reading each drone took (``-inf`` before its first)."""
        return _readonly(self._best_value)

    @property
    def best_xy_m(self) -> np.ndarray:
        """Where each drone took its highest reading, shape ``(N, 2)`` (NaN before its
        first)."""
        return _readonly(self._best_xy_m)

    def rows_of(self, drones: ArrayLike) -> np.ndarray:
        """Rows of the per-drone views for ``drones``, in their order.

        Raises:
            ValueError: for unknown or repeated ids.
        """
        drones = ids(drones)
        if self._identity and drones.size:  # rows are ids: check range and repeats only
            if drones.size <= _FEW_IDS:  # (plain ints: cheaper than numpy calls)
                listed = drones.tolist()
                if (min(listed) >= 0 and max(listed) < self._drones.size
                        and len(set(listed)) == len(listed)):
                    return drones
            elif (int(np.minimum.reduce(drones)) >= 0
                  and int(np.maximum.reduce(drones)) < self._drones.size
                  and int(np.maximum.reduce(np.bincount(drones))) == 1):
                return drones
        found = np.minimum(np.searchsorted(self._sorted_ids, drones), self._sorted_ids.size - 1)
        unknown = self._sorted_ids[found] != drones
        if unknown.any():
            raise ValueError(f"unknown drone ids: {np.unique(drones[unknown]).tolist()}")
        if found.size > 1:
            counts = np.bincount(found)
            if counts.max() > 1:
                repeated = self._sorted_ids[np.flatnonzero(counts > 1)]
                raise ValueError(f"drone ids repeated: {repeated.tolist()}")
        return self._sorted_rows[found]

    def status(self) -> StrategyStatus:
        """What a driver or a display may read now: no phases, no formation; the best
        reading is the swarm's (see :class:`StrategyStatus`)."""
        best = self._best_value
        has = best.size and bool(np.isfinite(best).any())
        k = int(np.argmax(np.where(np.isfinite(best), best, -np.inf))) if has else -1
        return StrategyStatus(
            phase="", independent_drones=True,
            best_value=float(best[k]) if has else None,
            best_xy_m=(float(self._best_xy_m[k, 0]), float(self._best_xy_m[k, 1])) if has else None,
            plume_contact=bool(has and best[k] >= self._config.contact_threshold))

    # -------------------------------------------------------------- protocol

    def start(self, t_s: float) -> list[Command]:
        """Take off every live drone to ``altitude_m`` (call once).

        Args:
            t_s: mission time, seconds (unused: MoBS keeps no time).

        Raises:
            RuntimeError: when already started.
        """
        if self._started:
            raise RuntimeError("MobsSurvey.start() called twice")
        self._started = True
        self._phase[self._alive] = _FLYING
        live = self._drones[self._alive]
        return [TakeOff(live, self._config.altitude_m)] if live.size else []

    def handle(self, obs: Observation) -> list[Command]:
        """Process one observation batch and return the commands it calls for.

        Raises:
            ValueError: for unknown or repeated drone ids, or arrays of the wrong shape.
            TypeError: for something that is not an observation.
        """
        if isinstance(obs, Readings):
            return self._on_readings(obs)
        if isinstance(obs, Arrivals):
            return self._on_arrivals(obs)
        if isinstance(obs, Losses):
            rows = self.rows_of(obs.drones)
            self._alive[rows] = False
            self._phase[rows] = _LOST
            return []
        if isinstance(obs, Returns):
            return self._on_returns(obs)
        raise TypeError(f"not an observation: {obs!r}")

    def _on_arrivals(self, obs: Arrivals) -> list[Command]:
        rows = self.rows_of(obs.drones)
        due = self._phase[rows] == _FLYING  # (and alive)
        if _count(due) < len(due):
            rows = rows[due]
        if rows.size == 0:
            return []
        self._phase[rows] = _SAMPLING
        self._airborne[rows] = True
        return [Sample(self._drones[rows])]

    def _on_readings(self, obs: Readings) -> list[Command]:
        rows = self.rows_of(obs.drones)
        values = np.asarray(obs.values, dtype=float)
        xy_m = np.asarray(obs.xy_m, dtype=float)
        if values.shape != rows.shape or xy_m.shape != (rows.size, 2):
            raise ValueError(
                f"{rows.size} drones need values (n,) and xy_m (n, 2), got "
                f"{values.shape} and {xy_m.shape}"
            )
        due = self._phase[rows] == _SAMPLING  # (and alive)
        if _count(due) < len(due):
            rows, values, xy_m = rows[due], values[due], xy_m[due]
        if rows.size == 0:
            return []
        cfg = self._config

        better = values > self._best_value[rows]
        if _count(better):
            improved = rows[better]
            self._best_value[improved] = values[better]
            self._best_xy_m[improved] = xy_m[better]

        contact = values >= cfg.contact_threshold
        in_moth = self._mode[rows] == _MOTH
        targets_m = np.empty((len(rows), 3))  # the GoTo's targets; xy filled below
        targets_m[:, 2] = cfg.altitude_m
        targets_xy_m = targets_m[:, :2]
        if not (_count(contact) or _count(in_moth)):
            # Every drone walks on along its spoke (the usual case before contact); spoke
            # drones keep their mode and their zero count of 0.
            position = self._spoke_position[rows] + 1
            self._spoke_position[rows] = position
            self._spoke_targets(rows, position, targets_xy_m)
            self._target_xy_m[rows] = targets_xy_m
            self._phase[rows] = _FLYING
            return [GoTo(self._drones[rows], targets_m)]

        values = np.where(contact, values, 0.0)
        zeros = np.where(contact, 0, self._zeros[rows] + 1)
        reverting = in_moth & (zeros > cfg.max_zero_readings)
        # Moth steps: every contact (new or not) and the moth drones that do not revert.
        stepping = contact | (in_moth & ~reverting)
        walking = ~stepping
        if _count(walking):
            walkers = rows[walking]
            position = self._spoke_position[walkers] + 1
            if _count(reverting):
                position = np.where(reverting[walking],
                                    end_of_spoke(position - 1, cfg.spoke_points), position)
            self._spoke_position[walkers] = position
            walk_xy_m = np.empty((len(walkers), 2))
            self._spoke_targets(walkers, position, walk_xy_m)
            targets_xy_m[walking] = walk_xy_m
        if _count(stepping):
            moths = rows[stepping]
            here_m, value = xy_m[stepping], values[stepping]
            entering = ~in_moth[stepping]
            previous = np.where(entering, -np.inf, self._previous[moths])
            direction = self._direction[moths]
            if entering.any():
                direction[entering] = outward_directions(here_m[entering], self._centre_m)
            targets_xy_m[stepping], self._direction[moths] = moth_step(
                here_m, previous, value, direction, self._random, moths, cfg.moth_step_m
            )
            self._previous[moths] = value

        self._mode[rows] = stepping  # Mode.MOTH where stepping, else Mode.SPOKE
        self._zeros[rows] = np.where(stepping, zeros, 0)
        self._target_xy_m[rows] = targets_xy_m
        self._phase[rows] = _FLYING
        return [GoTo(self._drones[rows], targets_m)]

    def _spoke_targets(self, rows: np.ndarray, position: np.ndarray, out: np.ndarray) -> None:
        """``spoke_waypoints_m(centre, headings[rows], position, ...)`` into ``out``, shape
        ``(len(rows), 2)``: the same arithmetic, with each drone's spoke direction (its
        cosine and sine) worked out once per spoke rather than at every waypoint."""
        cfg = self._config
        k, j = np.divmod(position - 1, 2 * cfg.spoke_points)
        new = k != self._spoke_k[rows]
        if _count(new):
            turned, k_new = rows[new], k[new]
            heading = spoke_headings_rad(self._heading_rad[turned], k_new)
            self._spoke_k[turned] = k_new
            self._spoke_cos[turned] = np.cos(heading)
            self._spoke_sin[turned] = np.sin(heading)
        r_m = spoke_radii_m(cfg.spoke_points, cfg.spacing_m)[j]
        np.add(self._centre_m[0], r_m * self._spoke_cos[rows], out=out[:, 0])
        np.add(self._centre_m[1], r_m * self._spoke_sin[rows], out=out[:, 1])

    def _on_returns(self, obs: Returns) -> list[Command]:
        rows = self.rows_of(obs.drones)
        rows = rows[~self._alive[rows]]
        self._alive[rows] = True
        if not self._started or rows.size == 0:
            return []
        self._phase[rows] = _FLYING
        airborne = self._airborne[rows]
        commands: list[Command] = []
        if not airborne.all():
            commands.append(TakeOff(self._drones[rows[~airborne]], self._config.altitude_m))
        if airborne.any():
            back = rows[airborne]
            commands.append(GoTo(self._drones[back], self._at_altitude(self._target_xy_m[back])))
        return commands

    def _at_altitude(self, xy_m: np.ndarray) -> np.ndarray:
        return np.column_stack((xy_m, np.full(len(xy_m), self._config.altitude_m)))
