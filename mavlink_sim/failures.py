"""Drone failure models: the per-tick reference, and samplers that skip the ticks.

Theory of operation
-------------------
Time runs in ticks of :data:`TICK_S` (1/16 s, the ARGoS step of the authors' runs). On
every tick each live drone fails independently of the others and of the past:

* generic failure with probability ``p_f`` (``p_generic_per_tick``);
* in-plume failure with probability ``p_p * r`` (``p_plume_per_tick``), ``r`` in [0, 1]
  the normalised plume reading at the drone's position. One draw: the 2020 code drew twice,
  which nearly doubled the in-plume rate.

The two are independent events, so a drone survives a tick with probability
``(1 - p_f)(1 - p_p r)`` and fails with ``p = p_f + (1 - p_f) p_p r``
(:meth:`FailureModel.p_per_tick`). :meth:`FailureModel.step` is the literal reference: two
uniforms per drone per tick.

While ``p`` stays constant (a drone hovering at a waypoint, or generic failures alone), the
tick of failure is geometric: ``P(T = t) = (1 - p)^(t-1) p`` for t = 1, 2, ..., and
because the geometric law is memoryless a piecewise-constant hazard can be handled
interval by interval. The batch simulator (:mod:`mavlink_sim.batch`) draws failures that
way, with geometric gaps thinned during hops; ``tests/test_failures.py`` checks its draws
against :meth:`FailureModel.step` statistically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["TICK_S", "FailureModel"]

TICK_S = 1 / 16
"""Duration of one simulation tick, seconds."""


def _checked_probability(p: ArrayLike, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if not np.all((p >= 0) & (p <= 1)):
        raise ValueError(f"{name} must lie in [0, 1]")
    return p


@dataclass(frozen=True, slots=True)
class FailureModel:
    """Per-tick failure probabilities (a tick is :data:`TICK_S`).

    Attributes:
        p_generic_per_tick: ``p_f``, probability that a live drone fails on a tick, in [0, 1].
        p_plume_per_tick: ``p_p``, in [0, 1]; a drone reading ``r`` fails on a tick from the
            plume with probability ``p_p * r``.
    """

    p_generic_per_tick: float = 0.0
    p_plume_per_tick: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p_generic_per_tick", "p_plume_per_tick"):
            p = getattr(self, name)
            if not (isinstance(p, (float, int)) and 0 <= p <= 1):  # plain numbers: no numpy
                _checked_probability(p, name)

    def p_per_tick(self, readings: ArrayLike) -> np.ndarray:
        """Probability of failing on one tick, ``1 - (1 - p_f)(1 - p_p r)``.

        Args:
            readings: normalised plume readings ``r`` in [0, 1], any shape.

        Returns:
            Probabilities in [0, 1], the shape of ``readings``.
        """
        r = _checked_probability(readings, "readings")
        p_f = self.p_generic_per_tick
        return (p_f + (1 - p_f) * self.p_plume_per_tick * r)[()]

    def step(
        self, alive: ArrayLike, readings: ArrayLike, rng: np.random.Generator
    ) -> np.ndarray:
        """One tick of the reference model: which live drones fail now.

        Draws two uniforms per drone (generic, then in-plume), dead drones included, so the
        generator advances the same way whatever the outcome.

        Args:
            alive: boolean mask of live drones.
            readings: normalised plume reading ``r`` in [0, 1] at each drone; broadcast
                with ``alive``.
            rng: the only source of randomness.

        Returns:
            Boolean mask of drones failing on this tick (a subset of ``alive``).
        """
        alive = np.asarray(alive, dtype=bool)
        r = _checked_probability(readings, "readings")
        shape = np.broadcast_shapes(alive.shape, r.shape)
        generic = rng.random(shape) < self.p_generic_per_tick
        in_plume = rng.random(shape) < self.p_plume_per_tick * r
        return alive & (generic | in_plume)
