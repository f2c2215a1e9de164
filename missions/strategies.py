"""One factory for the mission strategies: the live ground station, the batch simulator
and replay build a strategy the same way, from one :class:`StrategyConfig`.

The configuration's defaults are those of the domain dataclasses
(:class:`~missions.locus.survey.LocusConfig`, :class:`~missions.mobs.MobsConfig`,
:class:`~missions.hybrid.HybridConfig`); the
flight's configuration sections (``gcs.config``) and the experiments' ``SimConfig`` take
their defaults from there, so each default is written once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from missions.hybrid import HybridConfig, SpokesRecruit, SubSwarms
from missions.locus.survey import LocusConfig, LocusSurvey
from missions.mobs import MobsConfig, MobsSurvey
from missions.protocol import Strategy
from missions.streams import RandomSource

__all__ = ["ALGORITHMS", "FORMATION_ALGORITHMS", "StrategyConfig", "build_strategy"]

ALGORITHMS = ("locus", "mobs", "spokes-recruit", "sub-swarms")
"""Every strategy's name; the last two are the hybrids of :mod:`missions.hybrid`."""

FORMATION_ALGORITHMS = ("locus", "spokes-recruit", "sub-swarms")
"""The strategies that fly LoCUS formations (healing modes apply; one generator each)."""


@dataclass(frozen=True)
class StrategyConfig:
    """Which strategy, with which parameters.

    Attributes:
        algorithm: ``"locus"`` (a swarm in formation), ``"mobs"`` (independent drones),
            ``"spokes-recruit"`` or ``"sub-swarms"`` (the hybrids, :mod:`missions.hybrid`).
        locus: the LoCUS parameters (``"locus"`` and both hybrids' formations).
        mobs: the MoBS parameters (``"mobs"``; the spokes of ``"spokes-recruit"``).
        hybrid: the hybrids' own parameters (``sub_swarms``, the spoke geometry).
    """

    algorithm: str = "locus"
    locus: LocusConfig = field(default_factory=LocusConfig)
    mobs: MobsConfig = field(default_factory=MobsConfig)
    hybrid: HybridConfig = field(default_factory=HybridConfig)

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; expected one of {', '.join(ALGORITHMS)}")


def build_strategy(config: StrategyConfig, rng: np.random.Generator | RandomSource,
                   drones: ArrayLike) -> Strategy:
    """The strategy of ``config`` flying ``drones`` (ids, launch order), its randomness from
    ``rng`` (a generator; MoBS also takes per-drone streams)."""
    if config.algorithm == "mobs":
        return MobsSurvey(config.mobs, rng, drones)
    if config.algorithm in ("spokes-recruit", "sub-swarms"):
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"{config.algorithm} takes one numpy Generator, got {type(rng).__name__}")
        if config.algorithm == "spokes-recruit":
            return SpokesRecruit(config.locus, config.mobs, rng, drones)
        return SubSwarms(config.locus, config.hybrid, rng, drones)
    return LocusSurvey(config.locus, rng, drones)
