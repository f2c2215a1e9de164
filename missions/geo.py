"""Local <-> global frames: the mission's local ENU metres around a start point.

Missions plan in a local East-North-Up frame in metres whose origin is the start point on
the ground; vehicles fly in WGS-84 latitude, longitude and altitude above mean sea level.
The conversion is pymap3d's exact ENU <-> geodetic transform (through ECEF), so it stays
right at any distance and latitude; nothing here is flat-earth. Inputs may be scalars or
numpy arrays (vectorised: converting a whole swarm costs about one call).

Pure: no I/O, no clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d
from numpy.typing import ArrayLike

__all__ = ["GlobalPoint", "LocalFrame"]


@dataclass(frozen=True, slots=True)
class GlobalPoint:
    """A WGS-84 position: degrees, and metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass(frozen=True, slots=True)
class LocalFrame:
    """ENU metres around ``origin`` (x east, y north, z up from the origin's altitude).

    Raises:
        ValueError: the origin is not a valid latitude/longitude.
    """

    origin: GlobalPoint

    def __post_init__(self) -> None:
        o = self.origin
        if not (-90.0 <= o.lat_deg <= 90.0) or not (-180.0 <= o.lon_deg <= 180.0):
            raise ValueError(f"origin {o.lat_deg}, {o.lon_deg} is not a latitude, longitude")
        if not np.isfinite(o.alt_amsl_m):
            raise ValueError(f"origin altitude {o.alt_amsl_m} is not finite")

    def to_global(
        self, x_m: ArrayLike, y_m: ArrayLike, z_m: ArrayLike = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Local (east, north, up) metres to (lat deg, lon deg, alt AMSL m)."""
        o = self.origin
        return pymap3d.enu2geodetic(
            np.asarray(x_m, dtype=float),
            np.asarray(y_m, dtype=float),
            np.asarray(z_m, dtype=float),
            o.lat_deg,
            o.lon_deg,
            o.alt_amsl_m,
        )

    def to_local(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_amsl_m: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lat deg, lon deg, alt AMSL m) to local (east, north, up) metres."""
        o = self.origin
        return pymap3d.geodetic2enu(
            np.asarray(lat_deg, dtype=float),
            np.asarray(lon_deg, dtype=float),
            np.asarray(alt_amsl_m, dtype=float),
            o.lat_deg,
            o.lon_deg,
            o.alt_amsl_m,
        )

    def point(self, x_m: float, y_m: float, z_m: float = 0.0) -> GlobalPoint:
        """One local point as a :class:`GlobalPoint`."""
        lat, lon, alt = self.to_global(x_m, y_m, z_m)
        return GlobalPoint(float(lat), float(lon), float(alt))
