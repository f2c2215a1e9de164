"""One factory for the mission strategies: the live ground station, the batch simulator
and replay build a strategy the same way, from one :class:`StrategyConfig`.

The configuration's defaults are those of the domain dataclasses
(:class:`~missions.locus.survey.LocusConfig`, :class:`~missions.mobs.MobsConfig`); the
flight's configuration sections (``gcs.config``) and the experiments' ``SimConfig`` take
their defaults from there, so each default is written once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from missions.locus.survey import LocusConfig, LocusSurvey
from missions.mobs import MobsConfig, MobsSurvey
from missions.protocol import Strategy
from missions.streams import RandomSource

__all__ = ["ALGORITHMS", "StrategyConfig", "build_strategy"]

ALGORITHMS = ("locus", "mobs")


@dataclass(frozen=True)
class StrategyConfig:
    """Which strategy, with which parameters.

    Attributes:
        algorithm: ``"locus"`` (a swarm in formation) or ``"mobs"`` (independent drones).
        locus: the LoCUS parameters (used when ``algorithm`` is ``"locus"``).
        mobs: the MoBS parameters (used when ``algorithm`` is ``"mobs"``).
    """

    algorithm: str = "locus"
    locus: LocusConfig = field(default_factory=LocusConfig)
    mobs: MobsConfig = field(default_factory=MobsConfig)

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; expected one of {', '.join(ALGORITHMS)}")


def build_strategy(config: StrategyConfig, rng: np.random.Generator | RandomSource,
                   drones: ArrayLike) -> Strategy:
    """The strategy of ``config`` flying ``drones`` (ids, launch order), its randomness from
    ``rng`` (a generator; MoBS also takes per-drone streams)."""
    if config.algorithm == "mobs":
        return MobsSurvey(config.mobs, rng, drones)
    return LocusSurvey(config.locus, rng, drones)
