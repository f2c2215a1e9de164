"""The hybrid swarms of the paper's future work: MoBS's dispersed search, LoCUS's gradient.

Theory of operation
-------------------
The paper's discussion observes that MoBS, its drones dispersed on golden-angle spokes,
contacts the plume sooner with many drones, while a LoCUS formation, with its readings
spread in space, follows the gradient to the source faster once in the plume. It proposes
two hybrids; both are pure strategies of :mod:`missions.protocol` built from the existing
pieces, not copies of them:

:class:`SpokesRecruit` (``algorithm = "spokes-recruit"``)
    Every drone walks golden-angle spokes alone (a :class:`~missions.mobs.MobsSurvey`
    whose spoke-0 headings fan out evenly, ``theta0 + 2 pi i / N``, so that the fan, turned
    by the golden angle at every spoke, never repeats a ray). The first reading at or above
    the contact threshold *recruits* every live drone: a
    :class:`~missions.locus.survey.LocusSurvey` is made around the contact point (the
    contact drone is its root, the others take the slots in order of their distance to
    it) and flies on from there: assembly, gradient following, the spiral about the contact
    point if the plume is lost, healing of drones lost on the way to their slots or later,
    rejoining of returning drones, and its stall rule in real flights. The recruits are
    sent straight to their slots (a new target replaces the spoke hop they were flying).

:class:`SubSwarms` (``algorithm = "sub-swarms"``, ``[hybrid] sub_swarms = k``)
    The drones, in launch order, are split into ``k`` contiguous groups of near-equal size
    (``numpy.array_split``); each is an independent :class:`LocusSurvey` (its first drone
    the root) whose search path is a :class:`SpokePath` instead of the Archimedean spiral:
    the sub-swarm assembles at ``assembly_m`` on its first spoke (far enough out that the
    ``k`` formations do not overlap), walks the spoke outward to ``spoke_length_m`` in even
    steps of at most ``R_s`` (the spacing of its own spiral's arms, so that strips touch),
    the last waypoint at ``spoke_length_m``, then starts the
    next spoke, turned by the golden angle. Sub-swarm ``s`` starts at ``theta0 + 2 pi s / k``.
    Once in the plume each sub-swarm follows the gradient and heals its own losses (heirs,
    Outer-Level First, rebalance) exactly as LoCUS does.

Both strategies say ``independent_drones = False``: a driver hands them batches of one
time. Observations are split by drone and handed to the part that flies the drone; the
commands come back unchanged, except the parts' :class:`~missions.protocol.MissionDone`:

* a part whose drones are all lost ends alone; the mission ends (``"all lost"``) when no
  part has a live drone;
* a part that *converges* (the stall rule of real flights) ends the mission: every other
  live drone is sent home (``Land(home=True)``) and the mission ends ``"converged"`` with
  the best reading of the whole swarm.

Randomness: from the generator given, in this order: ``theta0`` (one uniform draw); then
(sub-swarms) ``k`` child generators (``Generator.spawn``), one per sub-swarm; (spokes then
recruit) the generator itself is handed to the recruited formation. The spoke search draws
nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from missions.locus.survey import LocusConfig, LocusSurvey
from missions.mobs import MobsConfig, MobsSurvey
from missions.protocol import (
    Arrivals,
    Command,
    Land,
    Losses,
    MissionDone,
    Observation,
    Readings,
    Returns,
    StrategyStatus,
    ids,
)
from missions.search import SPOKE_TURN_RAD

__all__ = ["HybridConfig", "SpokePath", "SpokesRecruit", "SubSwarms", "split_swarm"]

CONVERGED = "converged"


@dataclass(frozen=True, slots=True)
class HybridConfig:
    """Parameters of the hybrid strategies (the rest is LoCUS's and MoBS's).

    Attributes:
        sub_swarms: ``k``, how many LoCUS sub-swarms ``"sub-swarms"`` flies (>= 1; at most
            the number of drones: extra ones would be empty and are dropped).
        spoke_length_m: how far out a sub-swarm walks each spoke, metres (> 0).
        spoke_step_m: the largest distance between a sub-swarm's spoke waypoints (they
            are spaced evenly), metres; ``None`` (default): its spiral parameter ``R_s``,
            half its spiral's arm spacing.
    """

    sub_swarms: int = 2
    spoke_length_m: float = 100.0
    spoke_step_m: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.sub_swarms, int) and self.sub_swarms >= 1):
            raise ValueError(f"sub_swarms must be an integer >= 1, got {self.sub_swarms!r}")
        if not (math.isfinite(self.spoke_length_m) and self.spoke_length_m > 0):
            raise ValueError(f"spoke_length_m must be > 0, got {self.spoke_length_m!r}")
        if self.spoke_step_m is not None and not (
                math.isfinite(self.spoke_step_m) and self.spoke_step_m > 0):
            raise ValueError(f"spoke_step_m must be > 0, got {self.spoke_step_m!r}")


# ------------------------------------------------------------------ the spoke path


@dataclass(frozen=True, slots=True)
class SpokePath:
    """A sub-swarm's search path: golden-angle spokes walked outward, one after another.

    Waypoint ``i`` lies on spoke ``j = i // per_spoke`` (heading ``heading_rad + j * 2 pi /
    phi``), waypoint ``m = i % per_spoke`` of ``per_spoke`` spaced evenly from ``inner_m``
    to ``outer_m`` from ``centre_m``, no more than ``step_m`` apart: every spoke ends at
    ``outer_m`` (a path whose last waypoint fell short of it left the formation's outer
    drones short of far sources). Waypoint 0 is the assembly point.
    It has the ``point(i)`` of :class:`~missions.search.ArchimedeanSpiral`, so a
    :class:`LocusSurvey` follows it in place of its spiral.
    """

    centre_m: tuple[float, float]
    heading_rad: float
    inner_m: float
    outer_m: float
    step_m: float

    def __post_init__(self) -> None:
        if not (self.step_m > 0 and self.inner_m >= 0 and self.outer_m >= self.inner_m):
            raise ValueError("need step_m > 0 and 0 <= inner_m <= outer_m")

    @property
    def per_spoke(self) -> int:
        """Waypoints on each spoke, the last one at ``outer_m``."""
        return int(math.ceil((self.outer_m - self.inner_m) / self.step_m * (1 - 1e-12))) + 1

    def spoke_of(self, i: int) -> int:
        """The spoke waypoint ``i`` lies on."""
        return i // self.per_spoke

    def point(self, i: int) -> tuple[float, float]:
        """Waypoint ``i >= 0``, local metres."""
        if i < 0:
            raise ValueError(f"path index must be >= 0, got {i}")
        n = self.per_spoke
        j, m = divmod(i, n)
        heading = self.heading_rad + j * SPOKE_TURN_RAD
        r_m = self.inner_m if n == 1 else self.inner_m + m * ((self.outer_m - self.inner_m) / (n - 1))
        return (self.centre_m[0] + r_m * math.cos(heading),
                self.centre_m[1] + r_m * math.sin(heading))

    def points(self, i_start: int, count: int) -> np.ndarray:
        """Waypoints ``i_start .. i_start + count - 1``, shape ``(count, 2)``."""
        return np.array([self.point(i) for i in range(i_start, i_start + count)]).reshape(-1, 2)


def split_swarm(drones: ArrayLike, k: int) -> list[np.ndarray]:
    """``drones`` (launch order) in ``min(k, n)`` contiguous groups of near-equal size."""
    drones = ids(drones)
    return [g for g in np.array_split(drones, max(1, min(k, len(drones)))) if len(g)]


def _formation_radius_m(survey: LocusSurvey) -> float:
    """How far the survey's farthest slot lies from its centre, metres."""
    f = survey.formation
    slots = [f.slot_of(i) for i in f.drones]
    lay = f.layout
    return float(np.hypot(lay.x_m[slots], lay.y_m[slots]).max()) if slots else 0.0


# ------------------------------------------------------------------ common parts


def _merge_best(statuses) -> tuple[float | None, tuple[float, float] | None]:
    best, where = None, None
    for st in statuses:
        if st.best_value is not None and (best is None or st.best_value > best):
            best, where = st.best_value, st.best_xy_m
    return best, where


_PHASE_ORDER = ("healing", "frozen", "sampling", "moving", "assemble", "takeoff", "done")


def _phase_of(phases: list[str]) -> str:
    """The phase a swarm of parts shows: the most pressing of its parts' phases."""
    for p in _PHASE_ORDER:
        if p in phases:
            return p
    return phases[0] if phases else ""


def _split(obs: Observation, rows: np.ndarray) -> Observation:
    """The part of ``obs`` at ``rows``."""
    drones = obs.drones[rows]
    if isinstance(obs, Arrivals):
        return Arrivals(obs.t_s, drones, np.asarray(obs.xyz_m, float).reshape(-1, 3)[rows])
    if isinstance(obs, Readings):
        return Readings(obs.t_s, drones, np.asarray(obs.xy_m, float).reshape(-1, 2)[rows],
                        np.asarray(obs.values, float).reshape(-1)[rows])
    if isinstance(obs, Returns):
        return Returns(obs.t_s, drones, np.asarray(obs.xyz_m, float).reshape(-1, 3)[rows])
    return Losses(obs.t_s, drones)


class _Parts:
    """Observations split by drone among parts (strategies), their MissionDone filtered."""

    independent_drones = False
    """Formations fly here: every observation batch is of one time."""

    def __init__(self, drones: ArrayLike) -> None:
        self._vehicle = ids(drones).copy()
        vehicles = self._vehicle.tolist()
        if not vehicles or len(set(vehicles)) != len(vehicles):
            raise ValueError("a hybrid survey needs one or more distinct drone ids")
        self._alive = dict.fromkeys(vehicles, True)
        self.done: MissionDone | None = None

    def _check(self, obs: Observation) -> np.ndarray:
        drones = ids(obs.drones)
        for d in drones.tolist():
            if d not in self._alive:
                raise ValueError(f"drone {d} is not part of this survey")
        return drones

    def _finish(self, reason: str, best: tuple) -> list[Command]:
        value, xy = best
        self.done = MissionDone(reason, xy, value if xy is not None else None)
        return [self.done]

    def _note(self, obs: Observation) -> None:
        if isinstance(obs, Losses):
            for d in obs.drones.tolist():
                self._alive[int(d)] = False
        elif isinstance(obs, Returns):
            for d in obs.drones.tolist():
                self._alive[int(d)] = True

    def _any_alive(self) -> bool:
        return any(self._alive.values())


# ------------------------------------------------------------------ spokes then recruit


class SpokesRecruit(_Parts):
    """Golden spokes until the first contact, then one LoCUS formation around it.

    Args:
        locus: the formation's parameters (also the contact threshold).
        mobs: the spoke search's parameters (altitude, ``spoke_points``, ``spacing_m``).
        rng: the only source of randomness (see the module docstring).
        drones: drone ids, launch order.
        centre_m: the hub of the spokes, local metres.
    """

    def __init__(self, locus: LocusConfig, mobs: MobsConfig, rng: np.random.Generator,
                 drones: ArrayLike, centre_m: tuple[float, float] = (0.0, 0.0)) -> None:
        super().__init__(drones)
        self._locus_config = locus
        self._rng = rng
        n = len(self._vehicle)
        theta0 = 2.0 * math.pi * float(rng.random())
        self.headings_rad = np.mod(theta0 + 2.0 * math.pi * np.arange(n) / n, 2.0 * math.pi)
        self.spokes = MobsSurvey(mobs, rng, self._vehicle, centre_m, headings_rad=self.headings_rad)
        self.formation: LocusSurvey | None = None
        self.contact_drone: int | None = None
        self.contact_xy_m: tuple[float, float] | None = None
        self.contact_t_s: float | None = None
        self.recruits: tuple[int, ...] = ()

    @property
    def recruited(self) -> bool:
        """The first contact has called the swarm together."""
        return self.formation is not None

    def status(self) -> StrategyStatus:
        spokes = self.spokes.status()
        if self.formation is None:
            return StrategyStatus(phase="spokes" if self.done is None else "done",
                                  independent_drones=False, best_value=spokes.best_value,
                                  best_xy_m=spokes.best_xy_m, plume_contact=False, done=self.done)
        st = self.formation.status()
        best, where = _merge_best((spokes, st))
        return StrategyStatus(
            phase="done" if self.done is not None else st.phase, independent_drones=False,
            waypoints=st.waypoints, waypoint_m=st.waypoint_m, spiral=st.spiral,
            spiral_index=st.spiral_index, plume_contact=True, best_value=best, best_xy_m=where,
            last_move=st.last_move, moves=st.moves, heals=st.heals,
            heal_episodes=st.heal_episodes, healing_s=st.healing_s, tree=st.tree,
            done=self.done)

    def start(self, t_s: float) -> list[Command]:
        return self.spokes.start(t_s)

    def handle(self, obs: Observation) -> list[Command]:
        if self.done is not None:
            return []
        self._check(obs)
        if self.formation is not None:
            return self._after_recruiting(obs)
        if isinstance(obs, Readings):
            values = np.asarray(obs.values, dtype=float).reshape(-1)
            contact = values >= self._locus_config.contact_threshold  # NaN: no contact
            if contact.any():
                return self._recruit(obs, values)
        self._note(obs)
        commands = self.spokes.handle(obs)
        if isinstance(obs, Losses) and not self._any_alive():
            return commands + self._finish("all lost", _merge_best((self.spokes.status(),)))
        return commands

    def _recruit(self, obs: Readings, values: np.ndarray) -> list[Command]:
        """The first contact: every live drone joins a formation around the contact point."""
        rows = self.spokes.rows_of(self._vehicle)
        targets = self.spokes.targets_xy_m[rows].copy()  # where each drone was sent last
        # The spoke search takes the readings in too (each drone's best stays there).
        self.spokes.handle(obs)
        k = int(np.nanargmax(np.where(values >= self._locus_config.contact_threshold, values, -np.inf)))
        xy = np.asarray(obs.xy_m, dtype=float).reshape(-1, 2)
        here = xy[k]
        contact = int(obs.drones[k])
        where = {int(d): xy[r] for r, d in enumerate(obs.drones.tolist())}
        live = [d for d in self._vehicle.tolist() if self._alive[d]]
        pos = {d: where.get(d, targets[r]) for r, d in enumerate(self._vehicle.tolist())}
        # Slots by distance from the contact drone, worked out on the drones' targets (the
        # strategy's own numbers, the same in every driver; ties in launch order).
        aim = {d: targets[r] for r, d in enumerate(self._vehicle.tolist())}
        others = sorted((d for d in live if d != contact),
                        key=lambda d: round(float(np.hypot(*(aim[d] - aim[contact]))), 6))
        order = [contact, *others]
        self.contact_drone, self.contact_t_s = contact, obs.t_s
        self.contact_xy_m = (float(here[0]), float(here[1]))
        self.recruits = tuple(order)
        self._recruit_set = frozenset(order)
        survey = LocusSurvey(self._locus_config, self._rng, order, centre_m=self.contact_xy_m)
        self.formation = survey
        survey.start(obs.t_s)  # its take-off is done: the drones are in the air
        xyz = np.array([[*pos[d], self._locus_config.altitude_m] for d in order])
        return self._from_formation(survey.handle(Arrivals(obs.t_s, ids(order), xyz)))

    def _after_recruiting(self, obs: Observation) -> list[Command]:
        """An observation once the formation flies: its recruits' part goes to it; a drone
        lost before the call that comes back is sent home (the formation was made without
        it), other reports of such drones are stale and ignored."""
        drones = obs.drones.tolist()
        mine = np.array([d in self._recruit_set for d in drones], dtype=bool)
        commands: list[Command] = []
        if not mine.all():
            if isinstance(obs, Returns):
                back = [d for d, m in zip(drones, mine) if not m and not self._alive[d]]
                for d in back:
                    self._alive[d] = True
                if back:
                    commands.append(Land(ids(back), home=True))
            if not mine.any():
                return commands
            obs = _split(obs, np.flatnonzero(mine))
        self._note(obs)
        return commands + self._from_formation(self.formation.handle(obs))

    def _from_formation(self, commands: list[Command]) -> list[Command]:
        out: list[Command] = []
        for c in commands:
            if isinstance(c, MissionDone):
                best = _merge_best((self.spokes.status(), self.formation.status()))
                out.extend(self._finish(c.reason, best))
            else:
                out.append(c)
        return out


# ------------------------------------------------------------------ sub-swarms


class SubSwarms(_Parts):
    """``k`` LoCUS sub-swarms, each on its own golden spokes (see the module docstring).

    Args:
        locus: each sub-swarm's LoCUS parameters.
        hybrid: ``sub_swarms`` (k) and the spoke geometry.
        rng: the only source of randomness (see the module docstring).
        drones: drone ids, launch order (each group's first drone is its root).
        centre_m: the hub of every spoke, local metres.
    """

    def __init__(self, locus: LocusConfig, hybrid: HybridConfig, rng: np.random.Generator,
                 drones: ArrayLike, centre_m: tuple[float, float] = (0.0, 0.0)) -> None:
        super().__init__(drones)
        self.groups = split_swarm(self._vehicle, hybrid.sub_swarms)
        k = len(self.groups)
        theta0 = 2.0 * math.pi * float(rng.random())
        streams = rng.spawn(k)
        self.swarms: list[LocusSurvey] = []
        self.paths: list[SpokePath] = []
        surveys = [LocusSurvey(locus, streams[s], g, centre_m=centre_m) for s, g in enumerate(self.groups)]
        radius = max(_formation_radius_m(sv) for sv in surveys)
        # Assembly points on a circle, adjacent ones 2 (radius + r_min) apart (k = 1: the centre).
        inner = 0.0 if k == 1 else (radius + locus.r_min_m) / math.sin(math.pi / k)
        outer = max(hybrid.spoke_length_m, inner)
        for s, g in enumerate(self.groups):
            heading = theta0 + 2.0 * math.pi * s / k
            step = hybrid.spoke_step_m or surveys[s].spiral.r_s_m
            path = SpokePath(tuple(centre_m), heading, inner, outer, step)
            first = path.point(0)
            sv = LocusSurvey(locus, streams[s], g, centre_m=first)
            sv.spiral = path  # the spoke path replaces the spiral (same point(i))
            self.swarms.append(sv)
            self.paths.append(path)
        self._owner = {int(d): s for s, g in enumerate(self.groups) for d in g.tolist()}
        self._ended: list[bool] = [False] * k

    def status(self) -> StrategyStatus:
        sts = [sv.status() for sv in self.swarms]
        best, where = _merge_best(sts)
        live = [st for st, ended in zip(sts, self._ended) if not ended] or sts
        last = max((st for st in sts if st.last_move is not None), key=lambda st: st.moves,
                   default=None)
        lead = live[0]
        return StrategyStatus(
            phase="done" if self.done is not None else _phase_of([st.phase for st in live]),
            independent_drones=False, waypoints=sum(st.waypoints for st in sts),
            waypoint_m=lead.waypoint_m, spiral=None, spiral_index=0,
            plume_contact=any(st.plume_contact for st in sts), best_value=best, best_xy_m=where,
            last_move=None if last is None else last.last_move, moves=sum(st.moves for st in sts),
            heals=sum(st.heals for st in sts), heal_episodes=sum(st.heal_episodes for st in sts),
            healing_s=float(sum(st.healing_s for st in sts)),
            tree=tuple(n for st in live for n in st.tree), done=self.done)

    def start(self, t_s: float) -> list[Command]:
        return [c for sv in self.swarms for c in sv.start(t_s)]

    def handle(self, obs: Observation) -> list[Command]:
        if self.done is not None:
            return []
        drones = self._check(obs)
        self._note(obs)
        owners = np.array([self._owner[d] for d in drones.tolist()], dtype=np.int64)
        out: list[Command] = []
        for s in dict.fromkeys(owners.tolist()):
            part = obs if (owners == s).all() else _split(obs, np.flatnonzero(owners == s))
            for c in self.swarms[s].handle(part):
                if not isinstance(c, MissionDone):
                    out.append(c)
                    continue
                self._ended[s] = True
                if c.reason == CONVERGED:
                    others = [d for t, g in enumerate(self.groups) if t != s for d in g.tolist()
                              if self._alive[d] and not self._ended[t]]
                    if others:
                        out.append(Land(ids(others), home=True))
                    return out + self._finish(CONVERGED, _merge_best(
                        [sv.status() for sv in self.swarms]))
        if all(self._ended) or not self._any_alive():
            out.extend(self._finish("all lost" if not self._any_alive() else "no active drones",
                                    _merge_best([sv.status() for sv in self.swarms])))
        return out
