"""What an ArduCopter shows from power-on until its EKF uses GPS: a timeline in simulated time.

ArduCopter SITL (master of July 2025, speed-up 2, as recorded in issue 14) gives, in
seconds after boot: a GPS 3D fix within a few seconds, HOME about 20 s, and the EKF using
GPS ("EKF3 IMU0 is using GPS") about 42 s; until then an arm in a mode that needs a
position is refused ("Need Position Estimate"), and early on also "Gyros inconsistent"
(``AP_Arming::ins_gyros_consistent`` wants the gyros consistent for 10 s in a row, and
SITL's gyros still failed that when HOME came).

:class:`BootTimeline` holds those instants. :meth:`BootTimeline.arducopter` derives them
from one figure, the time the EKF uses GPS (``ekf_ready_s``, 42 s by default): HOME comes
at 20/42 of it and the gyros agree at 25/42 of it, never before the GPS fix. 0 makes
everything ready as soon as the GPS has its fix (``gps_fix_s``).

The EKF_STATUS_REPORT flags follow ``NavEKF3_core::updateFilterStatus`` as a GCS sees them
converge: uninitialised, then attitude, velocities and height in constant-position mode (no
horizontal aiding, ``PV_AidingMode == AID_NONE``), then, once GPS is fused, the relative and
absolute horizontal positions together (both come from ``doingNormalGpsNav``) with the
predicted ones. (In EKF3 the predicted positions are set as soon as the GPS is good to align,
a moment before fusion starts; the emulator sets them together.) HOME before the EKF uses
GPS is ArduCopter's AHRS falling back on DCM and the GPS for the vehicle's location.

Pure: no clock (times are passed in).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from locus_mavlink.codec import mavlink as M

__all__ = ["SITL_EKF_READY_S", "SITL_HOME_S", "BootTimeline"]

SITL_EKF_READY_S = 42.0
"""Seconds after boot until ArduCopter SITL's EKF uses GPS (issue 14's recording)."""
SITL_HOME_S = 20.0
"""Seconds after boot until ArduCopter SITL has HOME (issue 14's recording)."""
_SITL_GYROS_S = 25.0  # "Gyros inconsistent" was still reported at the arm attempt made at HOME
_EKF_START_S = 1.0  # EKF3 cores start and align tilt about a second after boot
_SITL_SATS = 10  # SIM_GPS1_NUMSATS default

_CONST_POS = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS
              | M.EKF_CONST_POS_MODE)
_ABS_POS = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL
            | M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS | M.EKF_PRED_POS_HORIZ_REL
            | M.EKF_PRED_POS_HORIZ_ABS)


@dataclass(frozen=True)
class BootTimeline:
    """Simulated seconds after boot at which each stage is reached.

    Attributes:
        gps_fix_s: the GPS reports a 3D fix (before: no GPS, then no fix).
        home_s: the EKF origin and HOME are set (HOME_POSITION is sent).
        gyros_s: the gyros have been consistent long enough ("Gyros inconsistent" before).
        ekf_s: the EKF uses GPS: a position estimate, so arming in GUIDED is possible.
    """

    gps_fix_s: float = 2.0
    home_s: float = SITL_HOME_S
    gyros_s: float = _SITL_GYROS_S
    ekf_s: float = SITL_EKF_READY_S

    def __post_init__(self) -> None:
        for name in ("gps_fix_s", "home_s", "gyros_s", "ekf_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if not self.gps_fix_s <= self.home_s <= self.ekf_s:
            raise ValueError("the GPS fix, HOME and the EKF using GPS must come in that order")

    @classmethod
    def arducopter(cls, ekf_ready_s: float = SITL_EKF_READY_S, gps_fix_s: float = 2.0) -> BootTimeline:
        """ArduCopter SITL's timeline scaled to an EKF ready at ``ekf_ready_s`` (0: at the fix)."""
        if not (math.isfinite(ekf_ready_s) and ekf_ready_s >= 0):
            raise ValueError(f"EKF ready time must be >= 0 s, got {ekf_ready_s}")
        if not (math.isfinite(gps_fix_s) and gps_fix_s >= 0):
            raise ValueError(f"GPS fix time must be >= 0 s, got {gps_fix_s}")
        scale = ekf_ready_s / SITL_EKF_READY_S
        ekf = max(gps_fix_s, ekf_ready_s)
        home = min(ekf, max(gps_fix_s, SITL_HOME_S * scale))
        return cls(gps_fix_s=gps_fix_s, home_s=home, gyros_s=_SITL_GYROS_S * scale, ekf_s=ekf)

    # -- what each stage shows
    def gps_fix_type(self, t: float) -> int:
        if t >= self.gps_fix_s:
            return M.GPS_FIX_TYPE_3D_FIX
        if t >= min(1.0, self.gps_fix_s):
            return M.GPS_FIX_TYPE_NO_FIX  # detected, searching
        return M.GPS_FIX_TYPE_NO_GPS

    def satellites(self, t: float) -> int:
        if t >= self.gps_fix_s:
            return _SITL_SATS
        start = min(1.0, self.gps_fix_s)
        if t < start:
            return 0
        return min(5, int(6 * (t - start) / max(self.gps_fix_s - start, 1e-9)))

    def ekf_started(self, t: float) -> bool:
        return t >= min(_EKF_START_S, self.ekf_s)

    def ekf_flags(self, t: float) -> int:
        if not self.ekf_started(t):
            return M.EKF_UNINITIALIZED
        if t >= self.ekf_s:
            return _ABS_POS
        return _CONST_POS

    def ekf_variance(self, t: float) -> float:
        """The velocity/position variances EKF_STATUS_REPORT carries (test ratios, < 1 good)."""
        if t >= self.ekf_s:
            return 0.02
        if t >= self.home_s:
            return 0.15
        return 0.3
