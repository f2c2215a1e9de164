"""LoCUS gradient estimation: a sliding window of readings, a plane fit and the step rule.

Theory of operation
-------------------
At every swarm waypoint each live drone contributes one reading at its actual position
(local metres, never degrees). :class:`ReadingWindow` keeps the last ``capacity`` of
them; LoCUS uses ``2 * N_alive``, about this waypoint's and the previous one's, and
:meth:`ReadingWindow.resize` follows losses.

:func:`fit_plane` fits ``c = b0 + b1 * x + b2 * y`` by least squares. Positions and values
are centred on their means first: the slope then comes from a two-column problem whose
conditioning depends only on the spread of the positions, not on how far they lie from
the local origin (readings around ``x = 1e5 m`` fit as well as around 0), and the
intercept at the centroid is the mean value. The fit is *well-posed* when

* there are at least 3 readings,
* the positions are not collinear: the smaller singular value of the centred positions is
  more than ``collinear_rtol`` (default ``1e-6``) times the larger, a tolerance relative
  to the spread, and more than the rounding floor ``n * eps * max|xy|`` (positions a few
  ulps off a line far from the origin still count as collinear), and
* the gradient ``(b1, b2)`` is non-zero: the change it predicts across the spread of the
  positions exceeds ``zero_rtol`` (default ``1e-9``) times the largest reading, so a flat
  field fitted through rounding noise counts as zero.

:func:`gradient_step` turns a well-posed fit into the next swarm waypoint: ``step_m``
(2 m) along the unit gradient plus an offset uniform over the disc of radius ``jitter_m``
(0.1 m; radius ``jitter_m * sqrt(U)`` for an area-uniform draw), and a formation rotation
increment uniform in ``[0, max_rotation_rad)`` (45 deg, the paper's text; the authors'
code used 22.5 deg and a non-negative offset in both axes). The caller adds the
increment to the formation's rotation. Otherwise LoCUS continues its spiral.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

__all__ = ["FitIssue", "PlaneFit", "ReadingWindow", "fit_plane", "gradient_step"]

# Below this ratio of singular values the normal equations lose too many digits: use lstsq.
_CLOSED_FORM_RATIO = 1e-3
_FLOAT_EPS = np.finfo(float).eps
_add_reduce = np.add.reduce
_max_reduce = np.maximum.reduce


class FitIssue(str, Enum):
    """Why a plane fit is not well-posed."""

    TOO_FEW_READINGS = "too_few_readings"
    COLLINEAR = "collinear"
    ZERO_GRADIENT = "zero_gradient"


@dataclass(frozen=True, slots=True)
class PlaneFit:
    """A least-squares plane ``c = b0 + b1 * x + b2 * y`` through readings.

    Stored about the centroid of the positions, ``c = value_at_centroid + gradient . (p -
    centroid_m)``, which keeps evaluation accurate far from the local origin.

    Attributes:
        centroid_m: mean reading position, local metres (NaN without readings).
        value_at_centroid: fitted value at the centroid, reading units (NaN without
            readings).
        gradient: ``(b1, b2)``, reading units per metre; for an ill-posed fit the
            minimum-norm least-squares slope, for information only.
        n_readings: number of readings fitted.
        issue: why the fit is not well-posed, ``None`` when it is.
    """

    centroid_m: tuple[float, float]
    value_at_centroid: float
    gradient: tuple[float, float]
    n_readings: int
    issue: FitIssue | None

    @property
    def well_posed(self) -> bool:
        """At least 3 non-collinear readings and a non-zero gradient."""
        return self.issue is None

    @property
    def coefficients(self) -> tuple[float, float, float]:
        """``(b0, b1, b2)`` about the local origin (``b0`` loses precision far from it)."""
        b1, b2 = self.gradient
        b0 = self.value_at_centroid - b1 * self.centroid_m[0] - b2 * self.centroid_m[1]
        return (b0, b1, b2)

    @property
    def gradient_norm(self) -> float:
        """Length of the gradient, reading units per metre."""
        return math.hypot(*self.gradient)

    @property
    def unit_gradient(self) -> tuple[float, float] | None:
        """The gradient's direction as a unit vector; ``None`` unless well-posed."""
        if not self.well_posed:
            return None
        norm = self.gradient_norm
        return (self.gradient[0] / norm, self.gradient[1] / norm)

    def value_at(self, x_m: float, y_m: float) -> float:
        """The fitted value at ``(x_m, y_m)``, reading units."""
        return (
            self.value_at_centroid
            + self.gradient[0] * (x_m - self.centroid_m[0])
            + self.gradient[1] * (y_m - self.centroid_m[1])
        )


def fit_plane(
    xy_m: np.ndarray,
    values: np.ndarray,
    collinear_rtol: float = 1e-6,
    zero_rtol: float = 1e-9,
) -> PlaneFit:
    """Least-squares plane through readings.

    Args:
        xy_m: reading positions, shape ``(n, 2)``, local metres.
        values: readings, shape ``(n,)``, any unit.
        collinear_rtol: positions count as collinear when the smaller singular value of
            the centred positions is at most this times the larger (``0 <= rtol < 1``),
            or at most the rounding floor ``n * eps * max|xy_m|``.
        zero_rtol: the gradient counts as zero when the change it predicts across the
            positions' spread is at most this times the largest ``|value|``.

    Returns:
        The fit; check :attr:`PlaneFit.well_posed` before following its gradient.

    Raises:
        ValueError: for mismatched shapes or non-finite inputs.
    """
    xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    values = np.asarray(values, dtype=float).reshape(-1)
    n = len(values)
    if len(xy_m) != n:
        raise ValueError(f"{len(xy_m)} positions but {n} values")
    if n == 0:
        return PlaneFit((math.nan, math.nan), math.nan, (0.0, 0.0), 0, FitIssue.TOO_FEW_READINGS)
    return _fit(xy_m, values, collinear_rtol, zero_rtol)


def _fit(xy_m: np.ndarray, values: np.ndarray, collinear_rtol: float = 1e-6,
         zero_rtol: float = 1e-9, rows: np.ndarray | None = None) -> PlaneFit:
    """:func:`fit_plane` of checked arrays: ``xy_m`` of shape ``(n, 2)`` and ``values`` of
    shape ``(n,)``, float, ``n >= 1``; ``rows``, when given, an ``(n, 3)`` array whose
    columns are ``xy_m`` and ``values`` (a :class:`ReadingWindow`'s), centred in one go.

    Every sum and product below is the one the first version made, element by element
    and in the same order (a dot product gives the same sum whatever the strides of its
    operands), so the results are the same to the last bit.
    """
    n = len(values)
    # The sums behind the means (the reductions ``mean`` itself does, divided by n below);
    # a non-finite input makes a sum non-finite, so finite sums need no element check.
    sums = _add_reduce(xy_m, axis=0)
    sum_value = float(_add_reduce(values))
    sum_x, sum_y = sums.tolist()
    if not math.isfinite(sum_value + sum_x + sum_y) and not (  # inf or nan in a sum
            np.all(np.isfinite(xy_m)) and np.all(np.isfinite(values))):  # (or too big)
        raise ValueError("positions and values must be finite")

    centroid_x, centroid_y, mean_value = sum_x / n, sum_y / n, sum_value / n
    if rows is None:
        centred = xy_m - sums / n
        dv = values - mean_value
    else:
        centred_rows = rows - (centroid_x, centroid_y, mean_value)
        centred, dv = centred_rows[:, :2], centred_rows[:, 2]
    # The 2 x 2 normal equations of the centred problem, solved in closed form when they
    # are well conditioned (the common case, and much faster than an SVD); otherwise
    # lstsq, which also gives the minimum-norm slope of a degenerate fit.
    cx, cy = centred[:, 0], centred[:, 1]
    sxx, syy, sxy = float(cx.dot(cx)), float(cy.dot(cy)), float(cx.dot(cy))  # as cx @ cx
    half_gap = math.hypot((sxx - syy) / 2.0, sxy)
    l_max = (sxx + syy) / 2.0 + half_gap
    det = sxx * syy - sxy * sxy
    l_min = max(det / l_max, 0.0) if l_max > 0 else 0.0
    s_max, s_min = math.sqrt(l_max), math.sqrt(l_min)
    if n >= 3 and s_min > _CLOSED_FORM_RATIO * s_max:
        sxv, syv = float(cx.dot(dv)), float(cy.dot(dv))
        slope = ((syy * sxv - sxy * syv) / det, (sxx * syv - sxy * sxv) / det)
    else:
        slope, _, _, singular = np.linalg.lstsq(centred, dv, rcond=None)
        slope = (float(slope[0]), float(slope[1]))
        # lstsq returns fewer singular values for fewer rows than columns.
        s_max = float(singular[0]) if len(singular) else 0.0
        s_min = float(singular[1]) if len(singular) > 1 else 0.0

    # Rounding of the coordinates themselves and of their mean leaves up to about
    # n * eps * |xy| of spurious spread: no tolerance may fall below that floor. It is
    # worked out only when it matters: |xy| is at most |centroid| + sqrt(sxx) (or syy),
    # and twice the floor from that bound is well below s_min in any real survey.
    bound_m = max(abs(centroid_x) + math.sqrt(sxx), abs(centroid_y) + math.sqrt(syy))
    if s_min > max(collinear_rtol * s_max, 2.0 * n * _FLOAT_EPS * bound_m):
        resolution_m = 0.0  # below s_min: it decides nothing
    else:
        resolution_m = n * _FLOAT_EPS * float(_max_reduce(np.abs(xy_m), axis=None))

    issue: FitIssue | None = None
    if n < 3:
        issue = FitIssue.TOO_FEW_READINGS
    elif s_min <= max(collinear_rtol * s_max, resolution_m):
        issue = FitIssue.COLLINEAR
    else:
        # s_max / sqrt(n) is the rms spread of the positions along their main axis.
        change = math.hypot(*slope) * s_max / math.sqrt(n)
        # |values| is at most |mean| + sqrt(sum dv^2): a change above twice the tolerance
        # from that bound needs no exact maximum.
        clear = zero_rtol >= 0 and change > 2.0 * zero_rtol * (
            abs(mean_value) + math.sqrt(float(dv.dot(dv))))
        if not clear and change <= zero_rtol * float(_max_reduce(np.abs(values))):
            issue = FitIssue.ZERO_GRADIENT
    return PlaneFit((centroid_x, centroid_y), mean_value, slope, n, issue)


class ReadingWindow:
    """The last ``capacity`` readings, oldest first.

    The readings lie in consecutive rows of a buffer several capacities long; new ones are
    written after the newest, and when the buffer's end is reached the kept readings move
    back to its start (once every few capacities' worth of readings). So the window is
    always one slice of the buffer, oldest first, and fitting it needs no copy.

    Args:
        capacity: readings kept (>= 1); LoCUS uses ``2 * N_alive``.
    """

    _SPARE = 8  # buffer rows per unit of capacity

    def __init__(self, capacity: int) -> None:
        self._capacity = _checked(capacity)
        self._data = np.empty((self._SPARE * capacity, 3))  # x_m, y_m, value
        self._start = 0  # row of the oldest reading
        self._count = 0

    @property
    def capacity(self) -> int:
        """Readings kept."""
        return self._capacity

    def __len__(self) -> int:
        return self._count

    def add(self, x_m: float, y_m: float, value: float) -> None:
        """Add one reading at ``(x_m, y_m)``, dropping the oldest when full."""
        self.add_many(np.array([[x_m, y_m]], dtype=float), np.array([value], dtype=float))

    def add_many(self, xy_m: np.ndarray, values: np.ndarray) -> None:
        """Add readings in order; ``xy_m`` of shape ``(n, 2)`` metres, ``values`` ``(n,)``."""
        xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        values = np.asarray(values, dtype=float).reshape(-1)
        if len(xy_m) != len(values):
            raise ValueError(f"{len(xy_m)} positions but {len(values)} values")
        self._append(xy_m, values)

    def _append(self, xy_m: np.ndarray, values: np.ndarray) -> None:
        """:meth:`add_many` of checked arrays (float, shapes ``(m, 2)`` and ``(m,)``)."""
        m, cap, data = len(values), self._capacity, self._data
        if m >= cap:  # only the newest `cap` survive
            data[:cap, :2] = xy_m[m - cap:]
            data[:cap, 2] = values[m - cap:]
            self._start, self._count = 0, cap
            return
        kept = min(self._count, cap - m)  # older readings that stay
        end = self._start + self._count
        start = end - kept
        if end + m > len(data):  # at the buffer's end: move the kept readings to its start
            data[:kept] = data[start:end]
            start, end = 0, kept
        data[end:end + m, :2] = xy_m
        data[end:end + m, 2] = values
        self._start, self._count = start, kept + m

    def _view(self) -> np.ndarray:
        """The readings, oldest first, shape ``(n, 3)`` (x_m, y_m, value): a view of the
        buffer, valid until the next change; do not modify."""
        return self._data[self._start:self._start + self._count]

    def _ordered(self) -> np.ndarray:
        """A fresh C-ordered copy of the readings, oldest first."""
        return self._view().copy()

    def resize(self, capacity: int) -> None:
        """Keep at most ``capacity`` readings from now on, dropping the oldest extra ones."""
        capacity = _checked(capacity)
        if capacity == self._capacity:
            return
        kept = self._view()[max(self._count - capacity, 0):]
        data = np.empty((self._SPARE * capacity, 3))
        data[: len(kept)] = kept
        self._data, self._capacity = data, capacity
        self._start, self._count = 0, len(kept)

    def clear(self) -> None:
        """Forget every reading."""
        self._start = self._count = 0

    def copy(self) -> ReadingWindow:
        """An independent copy."""
        other = ReadingWindow(self._capacity)
        other._data = self._data.copy()
        other._start, other._count = self._start, self._count
        return other

    @property
    def xy_m(self) -> np.ndarray:
        """Positions, shape ``(n, 2)``, local metres, oldest first."""
        return self._ordered()[:, :2]

    @property
    def values(self) -> np.ndarray:
        """Readings, shape ``(n,)``, oldest first."""
        return self._ordered()[:, 2]

    def fit(self, **tolerances: float) -> PlaneFit:
        """:func:`fit_plane` over the window (``tolerances`` are passed on)."""
        data = self._view()
        return fit_plane(data[:, :2], data[:, 2], **tolerances)


def _checked(capacity: int) -> int:
    if capacity < 1:
        raise ValueError(f"window capacity must be >= 1, got {capacity!r}")
    return capacity


def gradient_step(
    current_m: tuple[float, float],
    fit: PlaneFit,
    rng: np.random.Generator,
    step_m: float = 2.0,
    jitter_m: float = 0.1,
    max_rotation_rad: float = math.pi / 4,
) -> tuple[tuple[float, float], float]:
    """The next swarm waypoint up the fitted gradient and a formation rotation increment.

    Draws, in this order, the jitter radius, the jitter angle and the rotation from
    ``rng``, so a seed fixes the result.

    Args:
        current_m: the swarm's current waypoint, local metres.
        fit: a well-posed plane fit.
        rng: source of the jitter and the rotation.
        step_m: distance along the unit gradient, metres (>= 0; default 2 m).
        jitter_m: radius of the disc the random offset is uniform over, metres (>= 0;
            default 0.1 m).
        max_rotation_rad: the rotation increment is uniform in ``[0, max_rotation_rad)``,
            radians (>= 0; default pi / 4, 45 deg).

    Returns:
        ``(next_waypoint_m, rotation_rad)``; the step's length lies within
        ``step_m +- jitter_m``.

    Raises:
        ValueError: for a fit that is not well-posed (continue the spiral instead).
    """
    unit = fit.unit_gradient
    if unit is None:
        raise ValueError(f"no gradient to follow: the fit is not well-posed ({fit.issue})")
    u_radius, u_angle, u_rotation = rng.random(3).tolist()
    jitter_radius_m = jitter_m * math.sqrt(u_radius)
    jitter_angle_rad = 2.0 * math.pi * u_angle
    next_m = (
        current_m[0] + step_m * unit[0] + jitter_radius_m * math.cos(jitter_angle_rad),
        current_m[1] + step_m * unit[1] + jitter_radius_m * math.sin(jitter_angle_rad),
    )
    return next_m, max_rotation_rad * u_rotation
