"""CO2 plume fields: the normalised experiment plume and a ppm sensor for flights.

Theory of operation
-------------------
Every field is a Gaussian plume evaluated in the *plume frame* of its source: ``d`` is the
downwind distance and ``c`` the crosswind offset, both in metres, obtained by translating a
world point by the source position and rotating it by the wind direction (the direction the
wind blows *towards*, radians counter-clockwise from +x). Upwind of the source (``d <= 0``)
every field is zero. The common form is

    C(d, c) = q / (2 pi k d) * exp(-u (c^2 + h^2) / (4 k d)).

:class:`NormalisedPlume` is the field of the simulation experiments, reproducing the
authors' ``SimplePlume.cpp``: the form above in scaled coordinates ``x' = d / 5``,
``y' = c / 5`` with Q = 2, K = 1000, u = 50000, H = 0.15, optionally rippled by
``0.8 + 0.2 sin(4 d)``, cut to 200 m downwind and 20 m crosswind, divided by its maximum and
set to 0 below 0.005. The maximum lies on the centreline (the crosswind factor peaks at
``c = 0`` and the ripple does not depend on ``c``) a metre or two downwind; it is found once
per variant by a 1 mm scan of ``d`` in (0, 10] m refined with a bounded Brent search, rather
than read off the authors' 0.1 m grid. Values are in [0, 1].

:class:`GaussianPlume` is the Dragonfly virtual plume (q = 5000, k = 2, u = 1 m/s, stack
height 2 m), whose value is taken directly as ppm above background as in Dragonfly's
``virtualco2publisher.py``. :class:`Co2Sensor` turns either field into the ppm a drone
reports: ``background + ppm_per_unit * field``, plus optional Gaussian noise drawn from a
generator passed to each read.

Everything here is pure and vectorised: positions may be scalars or broadcastable arrays,
and the only randomness comes from a ``numpy.random.Generator`` supplied by the caller.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from missions._numpy import count_nonzero

__all__ = [
    "PLUME_HALF_WIDTH_M",
    "PLUME_LENGTH_M",
    "THRESHOLD",
    "Co2Sensor",
    "GaussianPlume",
    "NormalisedPlume",
    "PlumeField",
    "normalised_value_at",
    "normalised_value_in_frame",
    "plume_frame",
]

# The authors' field (SimplePlume.cpp); not the paper's Q = 2, K = 1, u = 50, H = 10.
_Q = 2.0
_K = 1000.0
_U = 50_000.0
_H = 0.15
_METRES_PER_SCALED_UNIT = 5.0
PLUME_LENGTH_M = 200.0
PLUME_HALF_WIDTH_M = 20.0
_MAX_SEARCH_M = 10.0  # the maximum lies well inside; 10 m downwind the field is down to 1/3

THRESHOLD = 0.005
"""Normalised values below this are set to 0 (so any non-zero reading is plume contact)."""


class PlumeField(Protocol):
    """Anything a :class:`Co2Sensor` can read: a field over world positions in metres."""

    def value(self, x_m: ArrayLike, y_m: ArrayLike) -> np.ndarray:
        """Field value at world positions (broadcast together)."""
        ...


def plume_frame(
    x_m: ArrayLike,
    y_m: ArrayLike,
    source_xy_m: tuple[float, float],
    wind_dir_rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """World positions to plume-frame coordinates.

    Args:
        x_m, y_m: world positions, metres; broadcast together.
        source_xy_m: source position (x, y), metres.
        wind_dir_rad: direction the wind blows towards, radians counter-clockwise from +x.

    Returns:
        ``(d_m, c_m)``: downwind distance and crosswind offset (positive to the left of the
        wind), metres, of the broadcast shape.
    """
    dx = np.asarray(x_m, dtype=float) - source_xy_m[0]
    dy = np.asarray(y_m, dtype=float) - source_xy_m[1]
    cos, sin = math.cos(wind_dir_rad), math.sin(wind_dir_rad)
    return dx * cos + dy * sin, dy * cos - dx * sin


def _gaussian(d: np.ndarray, c: np.ndarray, q: float, k: float, u: float, h: float) -> np.ndarray:
    """``q / (2 pi k d) * exp(-u (c^2 + h^2) / (4 k d))`` downwind (``d > 0``), 0 elsewhere."""
    downwind = d > 0
    d_safe = np.where(downwind, d, 1.0)
    # 1/d folded into the exponent: tiny d gives exp(-inf) = 0, not inf * 0.
    with np.errstate(over="ignore"):
        exponent = -np.log(d_safe) - u * (c**2 + h**2) / (4 * k * d_safe)
    value = q / (2 * np.pi * k) * np.exp(exponent)
    return np.where(downwind, value, 0.0)


def _experiment_field(d_m: np.ndarray, c_m: np.ndarray, perturbed: bool) -> np.ndarray:
    """The authors' field before range cut, normalisation and threshold."""
    s = _METRES_PER_SCALED_UNIT
    return _rippled(_gaussian(d_m / s, c_m / s, _Q, _K, _U, _H), d_m, perturbed)


def _rippled(value: np.ndarray, d_m: np.ndarray, perturbed: bool) -> np.ndarray:
    return value * (0.8 + 0.2 * np.sin(4 * d_m)) if perturbed else value


def _in_box_field(d_m: np.ndarray, c_m: np.ndarray, perturbed: bool,
                  rel_m: np.ndarray | None = None) -> np.ndarray:
    """:func:`_experiment_field` inside the plume's box (``0 < d_m``, ``|c_m| <= 20``;
    ``rel_m``: the points as ``(d_m, c_m)`` rows, scaled in one operation if given).

    Once every scaled ``d`` exceeds 1e-280, :func:`_gaussian`'s guards change nothing
    there (every point is downwind and the exponent cannot overflow), so the same
    operations run without them.
    """
    s = _METRES_PER_SCALED_UNIT
    if rel_m is None:
        d, c = d_m / s, c_m / s
    else:
        scaled = rel_m / s
        d, c = scaled[:, 0], scaled[:, 1]
    if not np.minimum.reduce(d) > 1e-280:
        return _rippled(_gaussian(d, c, _Q, _K, _U, _H), d_m, perturbed)
    exponent = -np.log(d) - _U * (c**2 + _H**2) / (4 * _K * d)
    return _rippled(_Q / (2 * np.pi * _K) * np.exp(exponent), d_m, perturbed)


@functools.cache
def _centreline_max(perturbed: bool) -> tuple[float, float]:
    """``(d_m, value)`` of the field's maximum, which lies on the centreline."""
    from scipy.optimize import minimize_scalar  # here: `locus fly --connect` loads no scipy

    d = np.linspace(0.0, _MAX_SEARCH_M, 10_001)[1:]
    step = d[1] - d[0]
    best = d[np.argmax(_experiment_field(d, np.zeros_like(d), perturbed))]
    result = minimize_scalar(
        lambda s: -float(_experiment_field(np.asarray(s), np.asarray(0.0), perturbed)),
        bounds=(best - step, best + step),
        method="bounded",
        options={"xatol": 1e-10},
    )
    return float(result.x), float(-result.fun)


@dataclass(frozen=True, slots=True)
class NormalisedPlume:
    """The normalised experiment plume (values in [0, 1], 1 at the maximum).

    Attributes:
        source_xy_m: source position (x, y) in the world frame, metres.
        wind_dir_rad: direction the wind blows towards, radians counter-clockwise from +x
            (0 in the experiments).
        perturbed: multiply by ``0.8 + 0.2 sin(4 d)`` (ripples every ~1.57 m downwind)
            before normalising.
    """

    source_xy_m: tuple[float, float] = (0.0, 0.0)
    wind_dir_rad: float = 0.0
    perturbed: bool = False

    @classmethod
    def random(
        cls,
        rng: np.random.Generator,
        radius_m: float = 100.0,
        perturbed: bool = False,
        centre_m: tuple[float, float] = (0.0, 0.0),
        wind_dir_rad: float = 0.0,
    ) -> NormalisedPlume:
        """A plume whose source is uniform in a disc, as in the experiments.

        Args:
            rng: the only source of randomness (two uniforms are drawn).
            radius_m: disc radius, metres (100 around the take-off point in the experiments).
            perturbed: see the class attribute.
            centre_m: disc centre (x, y), metres.
            wind_dir_rad: see the class attribute.
        """
        u_radius, u_angle = rng.random(2)
        r = radius_m * math.sqrt(u_radius)  # sqrt: uniform in area, not in radius
        theta = 2 * math.pi * u_angle
        source = (centre_m[0] + r * math.cos(theta), centre_m[1] + r * math.sin(theta))
        return cls(source_xy_m=source, wind_dir_rad=wind_dir_rad, perturbed=perturbed)

    @property
    def max_downwind_m(self) -> float:
        """Downwind distance of the maximum from the source on the centreline, metres."""
        return _centreline_max(self.perturbed)[0]

    @property
    def max_location_m(self) -> tuple[float, float]:
        """World position (x, y) of the maximum (value 1), metres."""
        d = self.max_downwind_m
        return (
            self.source_xy_m[0] + d * math.cos(self.wind_dir_rad),
            self.source_xy_m[1] + d * math.sin(self.wind_dir_rad),
        )

    def value(self, x_m: ArrayLike, y_m: ArrayLike) -> np.ndarray:
        """Normalised concentration at world positions.

        Args:
            x_m, y_m: world positions, metres; scalars or arrays broadcast together.

        Returns:
            Values in [0, 1] of the broadcast shape (a numpy scalar for scalar inputs): 0
            upwind, beyond 200 m downwind, beyond 20 m crosswind and below
            :data:`THRESHOLD`.
        """
        d, c = np.broadcast_arrays(*plume_frame(x_m, y_m, self.source_xy_m, self.wind_dir_rad))
        return normalised_value_in_frame(d, c, self.perturbed)[()]


def normalised_value_in_frame(d_m: np.ndarray, c_m: np.ndarray, perturbed: bool) -> np.ndarray:
    """:meth:`NormalisedPlume.value` at plume-frame coordinates: ``d_m`` downwind and
    ``c_m`` crosswind of the source, metres, float arrays of one shape. Returns a new array.
    """
    inside = (d_m > 0) & (d_m <= PLUME_LENGTH_M) & (np.abs(c_m) <= PLUME_HALF_WIDTH_M)
    n_inside = count_nonzero(inside)
    if not n_inside:  # evaluate only inside the plume's box (most points of a survey lie
        return np.zeros(d_m.shape)  # outside it)
    if n_inside == inside.size:
        return _normalised_in_box(d_m, c_m, perturbed).reshape(d_m.shape)
    out = np.zeros(d_m.shape)
    out[inside] = _normalised_in_box(d_m[inside], c_m[inside], perturbed)
    return out


def normalised_value_at(rel_m: np.ndarray, perturbed: bool) -> np.ndarray:
    """:func:`normalised_value_in_frame` of plume-frame offsets ``rel_m``, shape ``(n, 2)``
    (downwind, crosswind), metres: the same values, in fewer array operations (the batch
    simulator's readings). Returns a new array of shape ``(n,)``."""
    d_m, c_m = rel_m[:, 0], rel_m[:, 1]
    inside = (d_m > 0) & (d_m <= PLUME_LENGTH_M) & (np.abs(c_m) <= PLUME_HALF_WIDTH_M)
    n_inside = count_nonzero(inside)
    if not n_inside:
        return np.zeros(len(rel_m))
    if n_inside == len(rel_m):
        return _normalised_in_box(d_m, c_m, perturbed, rel_m)
    rel_in = rel_m[inside]
    out = np.zeros(len(rel_m))
    out[inside] = _normalised_in_box(rel_in[:, 0], rel_in[:, 1], perturbed, rel_in)
    return out


def _normalised_in_box(d_m: np.ndarray, c_m: np.ndarray, perturbed: bool,
                       rel_m: np.ndarray | None = None) -> np.ndarray:
    """The normalised value at points inside the plume's box (``rel_m``: the points as
    rows, when the caller has them)."""
    value = _in_box_field(d_m, c_m, perturbed, rel_m)
    # min: keep round-off at the peak from reading a hair above 1.
    value = np.minimum(value / _centreline_max(perturbed)[1], 1.0)
    return np.where(value >= THRESHOLD, value, 0.0)


@dataclass(frozen=True, slots=True)
class GaussianPlume:
    """The Dragonfly virtual plume; its value is ppm above background.

    As in Dragonfly's ``virtualco2publisher.py`` the Gaussian form is evaluated in metres
    and its result taken directly as ppm; the parameters are tuning knobs rather than
    physical quantities in consistent units.

    Attributes:
        source_xy_m: source position (x, y) in the world frame, metres.
        wind_dir_rad: direction the wind blows towards, radians counter-clockwise from +x.
            (Dragonfly's service takes degrees the wind comes *from*, clockwise from north.)
        q: source strength (Dragonfly default 5000).
        k: diffusivity (default 2).
        u_m_s: wind speed, m/s (default 1).
        stack_height_m: source height above the sensor, metres (default 2).
    """

    source_xy_m: tuple[float, float] = (0.0, 0.0)
    wind_dir_rad: float = 0.0
    q: float = 5000.0
    k: float = 2.0
    u_m_s: float = 1.0
    stack_height_m: float = 2.0

    def value(self, x_m: ArrayLike, y_m: ArrayLike) -> np.ndarray:
        """CO2 above background at world positions, ppm (0 upwind).

        Args:
            x_m, y_m: world positions, metres; scalars or arrays broadcast together.
        """
        d, c = plume_frame(x_m, y_m, self.source_xy_m, self.wind_dir_rad)
        return _gaussian(d, c, self.q, self.k, self.u_m_s, self.stack_height_m)[()]


@dataclass(frozen=True, slots=True)
class Co2Sensor:
    """A CO2 sensor over a plume field: ``background + ppm_per_unit * field + noise``.

    Use ``Co2Sensor(GaussianPlume(...))`` for the Dragonfly plume (already in ppm) or
    ``Co2Sensor(NormalisedPlume(...), ppm_per_unit=peak_ppm)`` to report the experiment
    plume as ``background + peak_ppm * normalised``.

    Attributes:
        field: the plume read.
        ppm_per_unit: ppm per unit of field value (1 for a field already in ppm).
        background_ppm: ambient CO2, ppm (default 420).
        noise_std_ppm: standard deviation of additive Gaussian noise, ppm (0: noiseless).
    """

    field: PlumeField
    ppm_per_unit: float = 1.0
    background_ppm: float = 420.0
    noise_std_ppm: float = 0.0

    def __post_init__(self) -> None:
        if not self.noise_std_ppm >= 0:
            raise ValueError(f"noise_std_ppm must be >= 0, got {self.noise_std_ppm!r}")

    def co2_ppm(
        self, x_m: ArrayLike, y_m: ArrayLike, rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """Sensor reading at world positions.

        Args:
            x_m, y_m: world positions, metres; scalars or arrays broadcast together.
            rng: noise source, one normal draw per position; required when
                ``noise_std_ppm > 0``, unused otherwise.

        Returns:
            CO2 in ppm, of the broadcast shape (a numpy scalar for scalar inputs).

        Raises:
            ValueError: noise is configured but no generator was given.
        """
        co2_ppm = self.background_ppm + self.ppm_per_unit * np.asarray(self.field.value(x_m, y_m))
        if self.noise_std_ppm > 0:
            if rng is None:
                raise ValueError("noise_std_ppm > 0 needs a numpy.random.Generator")
            co2_ppm = co2_ppm + rng.normal(0.0, self.noise_std_ppm, size=co2_ppm.shape)
        return co2_ppm[()]
