"""The shared world of an emulated swarm: one flight model, one frame, one plume.

:class:`SwarmWorld` owns the vectorised :class:`~mavlink_sim.flight.FleetFlight` of every
vehicle, the local frame around the swarm's origin and the CO2 sensor model. Vehicles
(:mod:`mavlink_sim.autopilot`) read their position from it. Converting positions to
latitude/longitude is the one costly step (pymap3d is exact but costs ~0.1 ms a call
whatever the array size), so the world converts the whole swarm at once, at most once per
tick, and only when some vehicle is about to report a global position; vehicles report on
tick-aligned schedules, so all of them share that one conversion.

Pure: no clock (time is passed in), no sockets, randomness only from generators passed in.
"""

from __future__ import annotations

import numpy as np

from mavlink_sim.flight import FleetFlight
from mavlink_sim.plume import Co2Sensor
from mavlink_sim.poscontrol import JerkLimitedFlight
from missions.geo import LocalFrame

__all__ = ["DYNAMICS", "SwarmWorld"]

DYNAMICS = ("trapezoid", "arducopter")
"""Horizontal flight models: FleetFlight's trapezoid, or the jerk-limited ArduCopter-like one
(:mod:`mavlink_sim.poscontrol`)."""


class SwarmWorld:
    """Flight, frame and sensor for N vehicles.

    Args:
        frame: local ENU frame around the swarm's origin (on the ground).
        homes_enu_m: (n, 3) launch points in that frame.
        sensor: CO2 sensor over a plume in the same frame, or None for no plume
            (the sensor then reads the background only).
        background_ppm: reading when there is no sensor.
        dynamics: "trapezoid" (FleetFlight) or "arducopter" (JerkLimitedFlight).
    """

    def __init__(
        self,
        frame: LocalFrame,
        homes_enu_m: np.ndarray,
        sensor: Co2Sensor | None,
        *,
        background_ppm: float = 420.0,
        dynamics: str = "trapezoid",
    ) -> None:
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {', '.join(DYNAMICS)}, got {dynamics!r}")
        self.frame = frame
        self.homes = np.array(homes_enu_m, dtype=float).reshape(-1, 3)
        self.n = len(self.homes)
        self.flight = (JerkLimitedFlight if dynamics == "arducopter" else FleetFlight)(self.n, self.homes)
        self.sensor = sensor
        self.background_ppm = background_ppm
        self.tick = 0
        self._geo_tick = -1
        self._geo: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        homes_geo = frame.to_global(self.homes[:, 0], self.homes[:, 1], self.homes[:, 2])
        self.homes_geo = np.column_stack([np.atleast_1d(a) for a in homes_geo])

    def step(self, dt: float) -> None:
        self.flight.step(dt)
        self.tick += 1

    def geodetic(self, i: int) -> tuple[float, float, float]:
        """Vehicle ``i``'s (lat deg, lon deg, alt AMSL m) this tick."""
        if self._geo_tick != self.tick:
            p = self.flight.pos
            lat, lon, alt = self.frame.to_global(p[:, 0], p[:, 1], p[:, 2])
            self._geo = (np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(alt))
            self._geo_tick = self.tick
        lat, lon, alt = self._geo  # type: ignore[misc]
        return float(lat[i]), float(lon[i]), float(alt[i])

    def to_local(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
        x, y, z = self.frame.to_local(lat_deg, lon_deg, alt_amsl_m)
        return float(x), float(y), float(z)

    def co2_ppm(self, i: int, rng: np.random.Generator | None) -> float:
        """The CO2 reading at vehicle ``i``'s position, ppm."""
        if self.sensor is None:
            return self.background_ppm
        x, y = self.flight.pos[i, 0], self.flight.pos[i, 1]
        return float(self.sensor.co2_ppm(x, y, rng if self.sensor.noise_std_ppm > 0 else None))
