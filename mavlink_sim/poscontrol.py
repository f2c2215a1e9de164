"""An ArduCopter-like horizontal position controller for the emulator, fitted to ArduCopter.

:class:`~mavlink_sim.flight.FleetFlight` changes acceleration at once (a trapezoidal speed
profile) and brakes at the full WPNAV_ACCEL. ArduCopter's position controller (AC_PosControl's
``shape_pos_vel_accel_xy``, fed by GUIDED's position targets; libraries/AP_Math/control.cpp)
moves a *shaped target* with a square-root controller on the distance left and a jerk limit
(PSC_JERK_XY, 5 m/s^3), and the vehicle follows that target. :class:`JerkLimitedFlight`
keeps FleetFlight's vertical axis, velocity targets and falling, and models that for the
horizontal approach to a POSITION target (see the class for the two layers and the fitted
constants; bench/ardupilot_hops.py compares it with logged ArduCopter hops, and
bench/ardupilot_sitl_hops.py with the short hops of tests/data/arducopter_sitl_short_hops.tlog).

Selected per swarm (``SwarmConfig.dynamics = "arducopter"``); "trapezoid" is the old model.
Pure and vectorised like FleetFlight: no clock, no randomness.
"""

from __future__ import annotations

import numpy as np

from mavlink_sim.flight import _SNAP_M, _SNAP_M_S, POSITION, FleetFlight

__all__ = ["BRAKE_FRACTION", "DEFAULT_JERK_M_S3", "POSXY_P", "RESPONSE_LAG_S", "SHAPING_RATIO", "JerkLimitedFlight"]

DEFAULT_JERK_M_S3 = 5.0
"""PSC_JERK_XY's default (AC_PosControl), m/s^3."""
BRAKE_FRACTION = 0.5
"""The share of WPNAV_ACCEL the approach's square-root controller brakes with (AP_Math
shape_pos_vel_accel_xy's 0.5; fitted to ArduCopter SITL's long hops before that was read:
AC_PosControl keeps the rest for correcting errors)."""
RESPONSE_LAG_S = 0.2
"""The vehicle's lag behind the shaped target's velocity, s (fitted to ArduCopter SITL's long
and short hops)."""
POSXY_P = 2.0
"""The gain with which the vehicle follows the shaped target's position, 1/s (fitted to
ArduCopter SITL's short and long hops; PSC_POSXY_P is 1, but AC_PosControl's velocity PID
and attitude loops, lumped here into one lag, follow more stiffly than that alone)."""
SHAPING_RATIO = 0.5
"""The shaped target's position gain near the point, as a share of PSC_JERK_XY / WPNAV_ACCEL
(AP_Math shape_pos_vel_accel_xy: KPv = 0.5 x jerk / accel)."""


class JerkLimitedFlight(FleetFlight):
    """FleetFlight with ArduCopter's shaped approach to horizontal POSITION targets.

    Two layers, as AC_PosControl has them: a *shaped target* (``ref_pos``/``ref_vel``/
    ``acc_h``) that moves towards the commanded point, and the vehicle, which follows the
    shaped target with a lag.

    * Shaped target: the speed asked for towards the point is ArduPilot's square-root
      controller of the distance left (AP_Math ``sqrt_controller``: linear with gain
      ``shaping_ratio`` x jerk/accel, 0.5 x 5 / 2.5 = 1/s by default, within ``lim /
      gain^2`` of it; ``sqrt(2 lim d)`` beyond), where ``lim`` is ``brake_fraction`` x
      WPNAV_ACCEL, capped at WPNAV_SPEED; the shaped target's acceleration tracks that speed
      (a square-root controller again, gain jerk/accel, limit PSC_JERK_XY; within
      WPNAV_ACCEL) and changes by at most PSC_JERK_XY x dt per tick.
    * Vehicle: its velocity moves towards ``ref_vel + pos_gain x (ref_pos - pos)`` with
      a first-order lag of ``lag_s``, so it runs a little past a target it arrives at
      quickly, and comes back.

    ``shaping_ratio`` (0.5) and ``brake_fraction`` (0.5) are ArduPilot's own constants
    (``shape_pos_vel_accel_xy``: KPv = 0.5 jerk / accel, limit 0.5 accel). ``lag_s`` (0.2 s)
    and ``pos_gain`` (2/s) were fitted: on ArduCopter 4.5.5 SITL's long GUIDED hops
    (bench/ardupilot_hops.py: braking from 10 m/s starts about 37 m out and takes about 6 s,
    not the 4.5 s a stop at WPNAV_ACCEL would) and on ArduCopter 4.7-dev SITL's short hops
    (bench/ardupilot_sitl_hops.py: 0.5-10 m hops reach 0.3 m within 0.3 s of ArduCopter's,
    median 2.46 s against 2.54 s). Not modelled: ArduCopter's overshoot grows with the speed
    it arrives at (0.8 m after 50 m hops, the model about 0.27 m) and its slow creep back
    (docs/performance.md, "Emulator pace"). A vehicle snaps onto its target once within a
    millimetre and nearly still, as in FleetFlight.
    """

    def __init__(self, n: int, home_enu_m: np.ndarray, *, jerk_m_s3: float = DEFAULT_JERK_M_S3,
                 brake_fraction: float = BRAKE_FRACTION, lag_s: float = RESPONSE_LAG_S,
                 pos_gain: float = POSXY_P, shaping_ratio: float = SHAPING_RATIO, **kw) -> None:
        super().__init__(n, home_enu_m, **kw)
        self.jerk = np.full(n, float(jerk_m_s3))
        self.brake_fraction = np.full(n, float(brake_fraction))
        self.lag_s = np.full(n, float(lag_s))
        self.pos_gain = np.full(n, float(pos_gain))
        self.shaping_ratio = np.full(n, float(shaping_ratio))
        self.acc_h = np.zeros((n, 2))
        self.ref_pos = self.pos[:, :2].copy()
        self.ref_vel = np.zeros((n, 2))
        self.ref_live = np.zeros(n, dtype=bool)

    def stop(self, i: int) -> None:
        super().stop(i)
        self.acc_h[i] = 0.0
        self.ref_live[i] = False

    def step(self, dt: float) -> None:
        pm = self.mode == POSITION
        self.ref_live &= pm  # a shaped target lives while the vehicle stays in POSITION
        if not pm.any():
            self.acc_h[:] = 0.0
            super().step(dt)
            return
        idx = np.flatnonzero(pm)
        pos, vel = self.pos, self.vel
        fresh = idx[~self.ref_live[idx]]
        if fresh.size:  # the shaped target starts from where the vehicle is, as it moves
            self.ref_pos[fresh] = pos[fresh, :2]
            self.ref_vel[fresh] = vel[fresh, :2]
            self.acc_h[fresh] = 0.0
            self.ref_live[fresh] = True
        rp, rv, ra = self.ref_pos[idx], self.ref_vel[idx], self.acc_h[idx]
        acc, jerk = self.accel[idx], self.jerk[idx]
        err = self.target[idx, :2] - rp
        dh = np.hypot(err[:, 0], err[:, 1])
        u = err / np.where(dh > 0, dh, 1.0)[:, None]
        k = jerk / acc
        s = _sqrt_controller(dh, self.shaping_ratio[idx] * k, self.brake_fraction[idx] * acc, dt)
        s = np.minimum(s, self.speed[idx])
        ev = s[:, None] * u - rv
        evn = np.hypot(ev[:, 0], ev[:, 1])
        want_a = ev * (_sqrt_controller(evn, k, jerk, dt) / np.where(evn > 0, evn, 1.0))[:, None]
        _limit(want_a, acc)
        da = want_a - ra
        _limit(da, jerk * dt)
        ra = ra + da
        rv = rv + ra * dt
        rp = rp + rv * dt
        self.acc_h[idx], self.ref_vel[idx], self.ref_pos[idx] = ra, rv, rp
        # let FleetFlight move everything, then replace the horizontal motion it gave these rows
        p0, v0 = pos[idx, :2].copy(), vel[idx, :2].copy()
        super().step(dt)
        v_cmd = rv + self.pos_gain[idx, None] * (rp - p0)
        lag = np.minimum(1.0, dt / np.maximum(self.lag_s[idx], 1e-9))
        v1 = v0 + (v_cmd - v0) * lag[:, None]
        vel[idx, :2] = v1
        pos[idx, :2] = p0 + v1 * dt
        e = self.target[idx] - pos[idx]
        near = (np.abs(e).max(axis=1) < _SNAP_M) & (np.abs(vel[idx]).max(axis=1) < _SNAP_M_S)
        if near.any():
            j = idx[near]
            pos[j] = self.target[j]
            vel[j] = 0.0
            self.acc_h[j] = 0.0
            self.ref_pos[j] = self.target[j, :2]
            self.ref_vel[j] = 0.0


def _sqrt_controller(err: np.ndarray, p: np.ndarray, lim: np.ndarray, dt: float) -> np.ndarray:
    """ArduPilot's square-root controller (AP_Math sqrt_controller), for errors >= 0: linear
    (gain ``p``) within ``lim / p^2``, ``sqrt(2 lim (err - lin / 2))`` beyond, and never more
    than closes the error in one tick."""
    lin = lim / (p * p)
    out = np.where(err <= lin, err * p, np.sqrt(2.0 * lim * np.maximum(err - 0.5 * lin, 0.0)))
    return np.minimum(out, err / dt)


def _limit(v: np.ndarray, n: np.ndarray | float) -> None:
    """Scale the rows of ``v`` (in place) down to length ``n`` where they are longer."""
    ln = np.hypot(v[:, 0], v[:, 1])
    v *= np.minimum(1.0, np.divide(n, ln, out=np.ones_like(ln), where=ln > 0))[:, None]
