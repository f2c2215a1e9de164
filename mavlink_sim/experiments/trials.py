"""One Monte-Carlo trial: what to run (:class:`TrialSpec`) and what came out
(:class:`TrialRecord`).

Every trial is reproducible from ``(experiment, point, trial, seed)``: its random streams are
derived with :class:`numpy.random.SeedSequence` from those numbers only, never from the
worker that runs it or the order trials run in. The plume of trial ``k`` of an experiment
depends on ``(seed, experiment, k)`` only, so every algorithm and size at that trial index
meets the same plume (common random numbers make the comparisons paired).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass, fields

import numpy as np

from missions.locus.survey import LocusConfig

__all__ = ["SimConfig", "TrialRecord", "TrialSpec", "plume_seed", "trial_seed", "trial_seeds"]

_LOCUS = LocusConfig()


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Settings shared by every trial of a run (written beside the results).

    Attributes:
        r_min_m, r_max_m: LoCUS safety and shell spacing, metres.
        altitude_m: survey altitude, metres.
        max_speed_m_s, max_accel_m_s2: point-mass limits.
        max_ticks: trial time limit in ticks of 1/16 s (10^6 = 17.4 h, the paper's).
        source_radius_m: plume sources are uniform in a disc of this radius around take-off.
        success_radius_m: a live drone this close (horizontally) to the plume maximum ends
            the trial as found.
        spiral: LoCUS's search spiral, ``"12deg"`` (the paper's) or ``"golden"`` (see
            :mod:`missions.search`); left out of ``config.json`` at its default, so the
            committed runs' configuration reads the same.
    """

    r_min_m: float = _LOCUS.r_min_m  # the LoCUS defaults, written once there
    r_max_m: float = _LOCUS.r_max_m
    altitude_m: float = _LOCUS.altitude_m
    max_speed_m_s: float = 5.0
    max_accel_m_s2: float = 2.5
    max_ticks: int = 1_000_000
    source_radius_m: float = 100.0
    success_radius_m: float = 1.0
    spiral: str = "12deg"


@dataclass(frozen=True, slots=True)
class TrialSpec:
    """What one trial runs.

    Attributes:
        experiment: experiment name (``exp1`` .. ``exp4``, or a custom name).
        point: index of the parameter point within the experiment.
        trial: trial index at that point (0-based).
        seed: the run's base seed.
        algorithm: ``"locus"`` or ``"mobs"``.
        healing: LoCUS healing mode ``"heal"``, ``"none"`` or ``"freeze"``; ``"-"`` for MoBS.
        n_drones: swarm size.
        plume: ``"smooth"`` or ``"perturbed"``.
        p_f: generic failure probability per tick.
        p_p: in-plume failure probability per tick (times the normalised reading).
    """

    experiment: str
    point: int
    trial: int
    seed: int
    algorithm: str
    healing: str
    n_drones: int
    plume: str
    p_f: float = 0.0
    p_p: float = 0.0

    @property
    def key(self) -> tuple[str, int, int]:
        """Identity of the trial within a run."""
        return (self.experiment, self.point, self.trial)


@dataclass(frozen=True, slots=True, kw_only=True)
class TrialRecord(TrialSpec):
    """The outcome of one trial (one CSV row): its spec's fields, then what came out.

    Times are seconds since take-off; ``nan`` where the event never happened.
    ``end_reason`` is one of ``found``, ``all lost``, ``time limit`` (and, for LoCUS
    without healing, ``no active drones`` when the root's loss cut the tree off).

    Two definitions of success:

    * **pass** (``found``, ``t_max_flux_s``, and every column before them): a live drone
      came within ``success_radius_m`` of the maximum, checked continuously, mid-hop
      included. The trial's other columns (contact, losses, distance, heals) are as
      they stood then. This is the definition of the committed full-scale records.
    * **reading** (``found_reading``, ``t_reading_s``, ``t_contact_reading_s``): a live
      drone *took a reading* within ``success_radius_m`` of the maximum (the paper's
      text: samples within 1 m); the trial flies on after a pass until then (or until
      it is lost, times out or the strategy ends it). ``t_contact_reading_s`` is the
      first plume contact of that longer flight: it differs from ``t_contact_s`` only
      where the pass came before any contact (a *fly-through*: ``t_contact_s`` is NaN).
      ``found_reading`` is ``None`` (and the times NaN) in records written before these
      columns existed.
    """

    found: bool
    t_contact_s: float
    t_max_flux_s: float
    drones_lost: int
    heals: int
    healing_s: float
    distance_m: float
    end_reason: str
    source_x_m: float
    source_y_m: float
    found_reading: bool | None = None
    t_reading_s: float = math.nan
    t_contact_reading_s: float = math.nan

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    def as_dict(self) -> dict:
        return asdict(self)


def _experiment_key(name: str) -> int:
    return zlib.crc32(name.encode())  # stable across processes, unlike hash()


def trial_seed(spec: TrialSpec) -> np.random.SeedSequence:
    """Seed of the trial's own streams (mission choices, failures)."""
    return np.random.SeedSequence(
        spec.seed, spawn_key=(_experiment_key(spec.experiment), spec.point, spec.trial)
    )


def trial_seeds(spec: TrialSpec) -> tuple[np.random.SeedSequence, np.random.SeedSequence]:
    """``trial_seed(spec).spawn(2)``: the seeds of the trial's mission choices and of its
    failures, made directly (the children of a fresh sequence, without it)."""
    key = (_experiment_key(spec.experiment), spec.point, spec.trial)
    return (np.random.SeedSequence(spec.seed, spawn_key=(*key, 0)),
            np.random.SeedSequence(spec.seed, spawn_key=(*key, 1)))


def plume_seed(spec: TrialSpec) -> np.random.SeedSequence:
    """Seed of the trial's plume: the same for every point at this trial index."""
    return np.random.SeedSequence(
        spec.seed, spawn_key=(_experiment_key(spec.experiment), 2**31, spec.trial)
    )
