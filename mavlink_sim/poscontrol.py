"""An ArduCopter-like horizontal position controller for the emulator: jerk-limited.

:class:`~mavlink_sim.flight.FleetFlight` changes acceleration at once (a trapezoidal speed
profile). ArduCopter's position controller (AC_PosControl's ``shape_pos_vel_accel``, fed by
GUIDED's position targets and AC_WPNav's S-curves) also limits the jerk: acceleration ramps
up and down at PSC_JERK_XY (5 m/s^3), so short hops take longer, and the vehicle eases into
its target. :class:`JerkLimitedFlight` keeps FleetFlight's vertical axis, velocity targets
and falling, and shapes the horizontal approach to a POSITION target:

* the commanded speed towards the target is the highest from which a jerk-limited stop (at
  WPNAV_ACCEL and the jerk limit) ends on the target, capped at WPNAV_SPEED;
* the horizontal acceleration moves towards what that speed asks for by at most jerk x dt
  per tick, within WPNAV_ACCEL;
* a target is snapped to once within a millimetre and nearly still, as in FleetFlight.

Selected per swarm (``SwarmConfig.dynamics = "arducopter"``); "trapezoid" is the old model.
Pure and vectorised like FleetFlight: no clock, no randomness.
"""

from __future__ import annotations

import numpy as np

from mavlink_sim.flight import _SNAP_M, _SNAP_M_S, POSITION, FleetFlight

__all__ = ["DEFAULT_JERK_M_S3", "JerkLimitedFlight", "jerk_braking_speed"]

DEFAULT_JERK_M_S3 = 5.0
"""PSC_JERK_XY's default (AC_PosControl), m/s^3."""


def jerk_braking_speed(d: np.ndarray, a: np.ndarray, j: np.ndarray) -> np.ndarray:
    """The highest speed from which a stop with acceleration limit ``a`` and jerk limit
    ``j`` (starting from zero acceleration) fits in ``d``."""
    d = np.maximum(d, 0.0)
    d_star = a ** 3 / (j * j)  # shortest stop that reaches the full deceleration
    short = np.cbrt(d * d * j)  # d = v^1.5 / sqrt(j)
    a2j = a * a / j
    long = 0.5 * (-a2j + np.sqrt(a2j * a2j + 8.0 * a * d))  # d = v^2 / 2a + v a / 2j
    return np.where(d < d_star, short, long)


class JerkLimitedFlight(FleetFlight):
    """FleetFlight with a jerk limit on the horizontal approach to POSITION targets."""

    def __init__(self, n: int, home_enu_m: np.ndarray, *, jerk_m_s3: float = DEFAULT_JERK_M_S3, **kw) -> None:
        super().__init__(n, home_enu_m, **kw)
        self.jerk = np.full(n, float(jerk_m_s3))
        self.acc_h = np.zeros((n, 2))

    def stop(self, i: int) -> None:
        super().stop(i)
        self.acc_h[i] = 0.0

    def step(self, dt: float) -> None:
        pm = self.mode == POSITION
        if not pm.any():
            self.acc_h[:] = 0.0
            super().step(dt)
            return
        idx = np.flatnonzero(pm)
        pos, vel = self.pos, self.vel
        err = self.target[idx, :2] - pos[idx, :2]
        dh = np.hypot(err[:, 0], err[:, 1])
        acc, jerk = self.accel[idx], self.jerk[idx]
        ux = np.divide(err[:, 0], dh, out=np.zeros_like(dh), where=dh > 0)
        uy = np.divide(err[:, 1], dh, out=np.zeros_like(dh), where=dh > 0)
        v_along = vel[idx, 0] * ux + vel[idx, 1] * uy
        a_along = self.acc_h[idx, 0] * ux + self.acc_h[idx, 1] * uy
        # the state once a present positive acceleration has been ramped away at the jerk limit
        ta = np.maximum(a_along, 0.0) / jerk
        v_f = v_along + 0.5 * np.maximum(a_along, 0.0) * ta
        d_f = dh - (v_along * ta + np.maximum(a_along, 0.0) * ta * ta / 3.0)
        v_ok = np.minimum(self.speed[idx], jerk_braking_speed(d_f, acc, jerk))
        # along the path: an acceleration that tracks the jerk-limited braking curve;
        # across it: cancel any sideways velocity
        a_par = np.clip(2.0 * jerk / acc * (v_ok - v_f), -acc, acc)
        v_perp_x = vel[idx, 0] - v_along * ux
        v_perp_y = vel[idx, 1] - v_along * uy
        want_a = np.column_stack([a_par * ux - v_perp_x / dt, a_par * uy - v_perp_y / dt])
        wa = np.hypot(want_a[:, 0], want_a[:, 1])
        want_a *= np.minimum(1.0, np.divide(acc, wa, out=np.ones_like(wa), where=wa > 0))[:, None]
        da = want_a - self.acc_h[idx]
        dan = np.hypot(da[:, 0], da[:, 1])
        da *= np.minimum(1.0, np.divide(jerk * dt, dan, out=np.ones_like(dan), where=dan > 0))[:, None]
        a_new = self.acc_h[idx] + da
        self.acc_h[idx] = a_new
        self.acc_h[~pm] = 0.0
        # let FleetFlight move everything, then replace the horizontal motion it gave these rows
        p0, v0 = pos[idx, :2].copy(), vel[idx, :2].copy()
        super().step(dt)
        v1 = v0 + a_new * dt
        vel[idx, :2] = v1
        pos[idx, :2] = p0 + v1 * dt
        e = self.target[idx] - pos[idx]
        near = (np.abs(e).max(axis=1) < _SNAP_M) & (np.abs(vel[idx]).max(axis=1) < _SNAP_M_S)
        if near.any():
            j = idx[near]
            pos[j] = self.target[j]
            vel[j] = 0.0
            self.acc_h[j] = 0.0
