"""Point-mass flight of a whole swarm, one vectorised step per tick.

Theory of operation
-------------------
Every vehicle is a point in the swarm's local ENU frame (metres east, north, up; up is
height above the launch ground, which is flat). Each has a control mode:

* ``IDLE``: on the ground (or frozen); nothing moves.
* ``POSITION``: fly to a target point. Horizontal and vertical axes are controlled apart,
  like ArduCopter's WPNAV: the commanded speed is ``min(v_max, sqrt(2 a d))`` towards the
  target, in its discrete form for the tick (so the vehicle brakes in time to stop on it,
  overshooting by well under a millimetre, and a hop takes the trapezoid's time), and the velocity moves towards the
  commanded one by at most ``a * dt`` per tick. ``v_max`` is the horizontal speed
  (WPNAV_SPEED) or the climb/descent rate (WPNAV_SPEED_UP / _DN).
* ``VELOCITY``: hold a commanded velocity (GUIDED velocity targets, LAND's descent),
  acceleration limited the same way.
* ``FALLING``: motors off in flight (a forced disarm): free fall to the ground.

The ground is a floor: nothing goes below ``z = 0``; a vehicle that reaches it while
descending is reported in ``touched_down`` after the step. A POSITION target is snapped to
exactly once the vehicle is within a millimetre and nearly still, so "arrived" is exact.

All arrays are numpy, one row per vehicle, so a step costs the same few dozen numpy calls
for 5 or 500 vehicles. Pure: no clock, no randomness.
"""

from __future__ import annotations

import numpy as np

__all__ = ["FALLING", "IDLE", "POSITION", "VELOCITY", "FleetFlight"]

IDLE, POSITION, VELOCITY, FALLING = 0, 1, 2, 3
_G = 9.80665
_SNAP_M = 1e-3
_SNAP_M_S = 0.05


def _braking_speed(d: np.ndarray, a: np.ndarray, dt: float) -> np.ndarray:
    """The fastest speed from which braking at ``a``, one tick of ``dt`` at a time, stops
    within ``d``: the discrete form of ``sqrt(2 a d)`` (which overshoots by ~a dt^2)."""
    h = 0.5 * a * dt
    return np.sqrt(h * h + 2.0 * a * d) - h


def _rows(mask: np.ndarray) -> np.ndarray | slice:
    """``mask`` as an index: a plain slice when it selects every row, so indexing gives
    views, not copies (the usual case, every vehicle flying; same values either way)."""
    return slice(None) if mask.all() else mask


class FleetFlight:
    """Positions, velocities and targets of N point-mass vehicles.

    Args:
        n: number of vehicles.
        home_enu_m: (n, 3) launch points, metres (z is normally 0).
        speed_m_s: horizontal speed limit per vehicle (WPNAV_SPEED).
        accel_m_s2: horizontal acceleration limit (WPNAV_ACCEL).
        climb_m_s, descent_m_s: vertical speed limits (WPNAV_SPEED_UP / _DN).
        accel_z_m_s2: vertical acceleration limit.
    """

    def __init__(
        self,
        n: int,
        home_enu_m: np.ndarray,
        *,
        speed_m_s: float = 5.0,
        accel_m_s2: float = 2.5,
        climb_m_s: float = 2.5,
        descent_m_s: float = 1.5,
        accel_z_m_s2: float = 2.5,
    ) -> None:
        self.n = n
        self.pos = np.array(home_enu_m, dtype=float).reshape(n, 3)
        self.vel = np.zeros((n, 3))
        self.target = self.pos.copy()
        self.target_vel = np.zeros((n, 3))
        self.mode = np.full(n, IDLE, dtype=np.int8)
        self.speed = np.full(n, float(speed_m_s))
        self.accel = np.full(n, float(accel_m_s2))
        self.climb = np.full(n, float(climb_m_s))
        self.descent = np.full(n, float(descent_m_s))
        self.accel_z = np.full(n, float(accel_z_m_s2))
        self.touched_down = np.zeros(n, dtype=bool)

    # -- commands ----------------------------------------------------------------------
    def go_to(self, i: int, target_enu_m: tuple[float, float, float]) -> None:
        """Fly vehicle ``i`` to a point (z clipped to the ground)."""
        self.target[i] = target_enu_m
        self.target[i, 2] = max(self.target[i, 2], 0.0)
        self.mode[i] = POSITION

    def hold(self, i: int) -> None:
        """Stop where the vehicle is (braking from its current velocity)."""
        self.go_to(i, self.stopping_point(i))

    def set_velocity(self, i: int, vel_enu_m_s: tuple[float, float, float]) -> None:
        self.target_vel[i] = vel_enu_m_s
        self.mode[i] = VELOCITY

    def stop(self, i: int) -> None:
        """Motors off on the ground: no motion."""
        self.mode[i] = IDLE
        self.vel[i] = 0.0

    def fall(self, i: int) -> None:
        self.mode[i] = FALLING

    def stopping_point(self, i: int) -> tuple[float, float, float]:
        """Where vehicle ``i`` comes to rest if it brakes now."""
        v = self.vel[i]
        h = float(np.hypot(v[0], v[1]))
        p = self.pos[i]
        if h > 0:
            d = h * h / (2 * self.accel[i])
            x, y = p[0] + v[0] / h * d, p[1] + v[1] / h * d
        else:
            x, y = p[0], p[1]
        z = p[2] + v[2] * abs(v[2]) / (2 * self.accel_z[i])
        return float(x), float(y), max(float(z), 0.0)

    # -- physics -----------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """Advance every vehicle by ``dt`` seconds."""
        mode = self.mode
        self.touched_down[:] = False
        moving = mode != IDLE
        if not moving.any():
            return
        pos, vel = self.pos, self.vel
        desired = np.zeros((self.n, 3))
        mv = _rows(moving)

        pm = mode == POSITION
        if pm.any():
            rows = _rows(pm)
            err = self.target[rows] - pos[rows]
            dh = np.hypot(err[:, 0], err[:, 1])
            vh = np.minimum(np.minimum(self.speed[rows], _braking_speed(dh, self.accel[rows], dt)), dh / dt)
            scale = np.divide(vh, dh, out=np.zeros_like(dh), where=dh > 0)
            dz = err[:, 2]
            vz_max = np.where(dz > 0, self.climb[rows], self.descent[rows])
            adz = np.abs(dz)
            vz = np.minimum(np.minimum(vz_max, _braking_speed(adz, self.accel_z[rows], dt)), adz / dt)
            d = desired[rows]
            d[:, 0] = err[:, 0] * scale
            d[:, 1] = err[:, 1] * scale
            d[:, 2] = np.sign(dz) * vz
            desired[rows] = d
        vm = mode == VELOCITY
        if vm.any():
            tv = self.target_vel[vm].copy()
            th = np.hypot(tv[:, 0], tv[:, 1])
            lim = np.minimum(1.0, np.divide(self.speed[vm], th, out=np.ones_like(th), where=th > 0))
            tv[:, 0] *= lim
            tv[:, 1] *= lim
            tv[:, 2] = np.clip(tv[:, 2], -self.descent[vm], self.climb[vm])
            desired[vm] = tv

        controlled = pm | vm
        if controlled.any():
            rows = _rows(controlled)
            dv = desired[rows] - vel[rows]
            dvh = np.hypot(dv[:, 0], dv[:, 1])
            max_h = self.accel[rows] * dt
            k = np.minimum(1.0, np.divide(max_h, dvh, out=np.ones_like(dvh), where=dvh > 0))
            dv[:, 0] *= k
            dv[:, 1] *= k
            max_z = self.accel_z[rows] * dt
            dv[:, 2] = np.minimum(np.maximum(dv[:, 2], -max_z), max_z)  # np.clip, minus its overhead
            vel[rows] += dv
        fm = mode == FALLING
        if fm.any():
            vel[fm, 2] -= _G * dt
            vel[fm, :2] *= 0.98
        pos[mv] += vel[mv] * dt

        if pm.any():  # snap onto reached targets so "arrived" is exact
            idx = np.flatnonzero(pm)
            err = self.target[idx] - pos[idx]
            near = (np.abs(err).max(axis=1) < _SNAP_M) & (np.abs(vel[idx]).max(axis=1) < _SNAP_M_S)
            if near.any():
                j = idx[near]
                pos[j] = self.target[j]
                vel[j] = 0.0
        below = moving & (pos[:, 2] <= 0.0) & (vel[:, 2] < 0.0)
        if below.any():
            pos[below, 2] = 0.0
            vel[below] = 0.0
            self.touched_down |= below

    # -- queries -----------------------------------------------------------------------
    def at_target(self, i: int, radius_m: float = 0.0) -> bool:
        err = self.target[i] - self.pos[i]
        if radius_m <= 0:
            return bool(not err.any())
        return float(err @ err) <= radius_m * radius_m

    def horizontal_speed(self, i: int) -> float:
        return float(np.hypot(self.vel[i, 0], self.vel[i, 1]))
