"""Point-mass flight: rest-to-rest straight hops under speed and acceleration limits.

Theory of operation
-------------------
The batch simulator flies every drone as a point mass that moves between waypoints in
straight lines, starting and ending each hop at rest, with a trapezoidal speed profile:
accelerate at ``max_accel_m_s2`` to ``max_speed_m_s``, cruise, decelerate at the same rate.
A hop too short to reach full speed has a triangular profile. The defaults (5 m/s,
2.5 m/s^2) are ArduCopter's ``WPNAV_ACCEL`` and a moderate ``WPNAV_SPEED``; horizontal and
vertical legs share them.

For a hop of length ``d`` with ``d_full = v^2 / a`` (the distance needed to reach and shed
full speed):

* ``d >= d_full``: duration ``d / v + v / a``;
* ``d < d_full``: duration ``2 sqrt(d / a)``.

Everything is closed form and vectorised over hops, so the simulator can jump from event to
event instead of integrating every tick. The authors' ARGoS point mass had no speed cap and
settled every hop in 0.7-2 s whatever its length; absolute times therefore differ from the
paper's (see docs/design.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["PointMass"]

_max, _min = np.maximum.reduce, np.minimum.reduce


@dataclass(frozen=True, slots=True)
class PointMass:
    """Speed and acceleration limits of a drone.

    Attributes:
        max_speed_m_s: cruise speed, m/s (> 0).
        max_accel_m_s2: acceleration and deceleration, m/s^2 (> 0).
    """

    max_speed_m_s: float = 5.0
    max_accel_m_s2: float = 2.5

    def __post_init__(self) -> None:
        for name in ("max_speed_m_s", "max_accel_m_s2"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")

    def duration_s(self, distance_m: ArrayLike) -> np.ndarray:
        """Time to fly a rest-to-rest hop of ``distance_m`` metres, seconds."""
        d = np.asarray(distance_m, dtype=float)
        v, a = self.max_speed_m_s, self.max_accel_m_s2
        d_full = v * v / a
        if d.ndim == 1 and len(d):  # hops of one kind (the usual case): that formula only
            if _max(d) < d_full:
                return 2.0 * np.sqrt(d / a)
            if _min(d) >= d_full:
                return d / v + v / a
        return np.where(d >= d_full, d / v + v / a, 2.0 * np.sqrt(d / a))

    def longest_duration_s(self, distance_m: np.ndarray, longest_m: float | None = None
                           ) -> float:
        """``max(duration_s(distance_m))`` for a non-empty 1-D array of hops, seconds
        (``longest_m``: its maximum, when the caller has it).

        When every hop takes the same formula, the longest hop takes longest (each formula
        is a chain of correctly rounded, non-decreasing operations), so only that one is
        timed; otherwise every hop is.
        """
        v, a = self.max_speed_m_s, self.max_accel_m_s2
        d_full = v * v / a
        longest = float(_max(distance_m)) if longest_m is None else longest_m
        if longest < d_full:
            return 2.0 * math.sqrt(longest / a)
        if float(_min(distance_m)) >= d_full:
            return longest / v + v / a
        return float(_max(self.duration_s(distance_m)))

    def travelled_m(self, distance_m: ArrayLike, t_s: ArrayLike) -> np.ndarray:
        """Distance covered ``t_s`` seconds into a hop of ``distance_m`` metres (clipped to
        the hop), broadcast together."""
        d, t = _broadcast(distance_m, t_s)
        v, a = self.max_speed_m_s, self.max_accel_m_s2
        total = self.duration_s(d)
        t = t.clip(0.0, total)  # np.clip without its dispatch
        t_acc = np.minimum(v / a, total / 2.0)  # end of the acceleration phase
        d_acc = 0.5 * a * t_acc**2
        accelerating = 0.5 * a * t**2
        cruising = d_acc + a * t_acc * (t - t_acc)
        decelerating = d - 0.5 * a * (total - t) ** 2
        return np.where(t < t_acc, accelerating,
                        np.where(t <= total - t_acc, cruising, decelerating))

    def time_to_travel_s(self, distance_m: ArrayLike, s_m: ArrayLike) -> np.ndarray:
        """Time at which ``s_m`` metres of a hop of ``distance_m`` metres are covered
        (the inverse of :meth:`travelled_m`), seconds."""
        d, s = _broadcast(distance_m, s_m)
        v, a = self.max_speed_m_s, self.max_accel_m_s2
        total = self.duration_s(d)
        s = s.clip(0.0, d)
        t_acc = np.minimum(v / a, total / 2.0)
        d_acc = 0.5 * a * t_acc**2
        peak = a * t_acc
        with np.errstate(invalid="ignore", divide="ignore"):
            accelerating = np.sqrt(2.0 * s / a)
            cruising = t_acc + (s - d_acc) / peak
            decelerating = total - np.sqrt(np.maximum(2.0 * (d - s) / a, 0.0))
        return np.where(s <= d_acc, accelerating,
                        np.where(s <= d - d_acc, cruising, decelerating))


def _broadcast(a: ArrayLike, b: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """``np.broadcast_arrays`` of two float arrays (without its cost when the shapes agree)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return (a, b) if a.shape == b.shape else tuple(np.broadcast_arrays(a, b))
