"""Is each vehicle ready to take off, and has the operator said go?

Theory of operation
-------------------
Readiness follows the autopilot's own pre-arm state, as ArduCopter publishes it:

* SYS_STATUS's ``MAV_SYS_STATUS_PREARM_CHECK`` bit (0x10000000). ArduPilot sets it
  *present* always, *enabled* when any arming check is enabled (``ARMING_CHECK`` not 0),
  and *healthy* when its pre-arm checks pass or it is armed (GCS_MAVLink/GCS.cpp,
  ``update_sensor_status_flags``). Present and enabled: its health is the verdict.
* EKF_STATUS_REPORT's flags: the estimator has an attitude, velocities and an absolute
  position (ArduCopter refuses GUIDED without one: "Need Position Estimate").
* The "PreArm: ..." texts: ArduCopter repeats each failing check every 30 s while it is
  disarmed (AP_Arming.cpp, ``PREARM_DISPLAY_PERIOD``), and a refused arm says "Arm: ...".
  They are the reasons shown to the operator, never the verdict (a text can be lost).

The ground station adds what it needs itself: a link, a 3D GPS fix, a home position (its
frame's origin) and the battery's charge. An autopilot that sends no pre-arm bit (older
firmware, other emulators), or whose arming checks are off, is judged by those alone, and
the report says so (``basis``). A CO2 reader that reports its sensor's state (CO2_STATE) holds
the vehicle while the sensor warms up, zeroes, faults or is missing (``co2_sensor``).

:func:`assess` is pure: a vehicle's state and the time in, its checks out.
:class:`PreflightGate` holds the pre-flight table and the operator's decision to take off
(the terminal's ``go``, the dashboard's Go action, ``--yes``); taking off with fewer
vehicles than expected needs its own confirmation.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

from gcs.fleet import LinkState, VehicleState, co2_not_ready

__all__ = ["BASIS_AUTOPILOT", "BASIS_FALLBACK", "BASIS_NO_CHECKS", "EKF_NEEDED", "PREARM_TEXT_FRESH_S",
           "PreflightGate", "Readiness", "assess", "ekf_reason"]

PREARM_TEXT_FRESH_S = 35.0
"""A "PreArm:" text is current for this many clock seconds: ArduCopter repeats a failing
check every 30 s, plus a margin for a slow link."""

# EKF_STATUS_FLAGS (common.xml)
_EKF_BITS = {
    0x001: "attitude",
    0x002: "horizontal velocity",
    0x004: "vertical velocity",
    0x010: "absolute horizontal position",
    0x020: "absolute vertical position",
}
EKF_NEEDED = sum(_EKF_BITS)
_EKF_CONST_POS_MODE = 0x080
_EKF_UNINITIALIZED = 0x400
_EKF_GPS_GLITCHING = 0x8000

BASIS_AUTOPILOT = "the autopilot's pre-arm checks"
BASIS_FALLBACK = "no pre-arm state from the autopilot: GPS fix + home + battery"
BASIS_NO_CHECKS = "the autopilot's arming checks are off (ARMING_CHECK = 0): GPS fix + home + battery"


def ekf_reason(flags: int) -> str:
    """``"ok"`` when EKF_STATUS_REPORT.flags show what a GUIDED take-off needs, else why not."""
    if flags & _EKF_UNINITIALIZED:
        return f"EKF not initialised (flags 0x{flags:04x})"
    missing = [name for bit, name in _EKF_BITS.items() if not flags & bit]
    notes = []
    if missing:
        notes.append("no " + ", ".join(missing))
    if flags & _EKF_CONST_POS_MODE:
        notes.append("constant position mode")
    if flags & _EKF_GPS_GLITCHING:
        notes.append("GPS glitching")
    return "ok" if not notes else f"EKF: {'; '.join(notes)} (flags 0x{flags:04x})"


@dataclass(frozen=True)
class Readiness:
    """One vehicle's pre-flight state.

    Attributes:
        sysid: the vehicle.
        checks: check name -> ``"ok"`` or the reason it fails.
        autopilot_says: the autopilot's current "PreArm:" / "Arm:" texts, oldest first.
        basis: what the verdict rests on (:data:`BASIS_AUTOPILOT` or a fallback).
    """

    sysid: int
    checks: dict[str, str]
    autopilot_says: tuple[str, ...] = ()
    basis: str = BASIS_AUTOPILOT

    @property
    def ready(self) -> bool:
        return all(v == "ok" for v in self.checks.values())

    def reasons(self) -> list[str]:
        return [v for v in self.checks.values() if v != "ok"]


def assess(v: VehicleState | None, sysid: int, now_s: float, min_battery_pct: float,
           extra: dict[str, str] | None = None) -> Readiness:
    """The checks of vehicle ``sysid`` (``v`` None: never heard) at clock time ``now_s``;
    ``extra`` adds checks of the ground station's own (the parameters pre-flight set)."""
    if v is None:
        return Readiness(sysid, {"link": "not heard"}, (), BASIS_FALLBACK)
    checks: dict[str, str] = {}
    checks["link"] = "ok" if v.link_state is LinkState.CONNECTED else f"link {v.link_state.value}"
    checks["gps"] = "ok" if v.has_position else f"no GPS fix (fix {v.gps_fix}, {v.satellites} satellites)"
    checks["home"] = "ok" if v.home is not None else "no home position"
    if not math.isfinite(v.battery_pct):
        checks["battery"] = "battery not reported"
    else:
        checks["battery"] = "ok" if v.battery_pct >= min_battery_pct else (
            f"battery {v.battery_pct:.0f} % < {min_battery_pct:.0f} %")
    if v.ekf_flags is not None:
        checks["ekf"] = ekf_reason(v.ekf_flags)
    if v.co2_sensor is not None:  # a CO2 reader that says what its sensor does (CO2_STATE)
        checks["co2_sensor"] = co2_not_ready(v, now_s) or "ok"
    says = tuple(t for t, at in sorted(v.autopilot_says.items(), key=lambda kv: kv[1])
                 if now_s - at <= PREARM_TEXT_FRESH_S)
    if v.prearm_reported and v.prearm_enabled:
        basis = BASIS_AUTOPILOT
        if v.prearm_healthy:
            checks["prearm"] = "ok"
        else:
            pre = [t for t in says if t.startswith("PreArm:")]
            checks["prearm"] = pre[-1] if pre else "the autopilot's pre-arm checks fail (no reason heard yet)"
    else:
        basis = BASIS_NO_CHECKS if v.prearm_reported else BASIS_FALLBACK
    checks.update(extra or {})
    return Readiness(sysid, checks, says, basis)


@dataclass
class _Waiting:
    first_s: float
    ready_s: float | None = None


@dataclass
class PreflightGate:
    """The pre-flight table and the go, between discovery and take-off.

    Args:
        expected: how many vehicles the flight expects (None: whatever is heard).
        phase: one of ``"waiting for vehicles"``, ``"pre-flight"``, ``"awaiting go"``,
            ``"pre-flight failed"`` (the dashboard's ``headline.phase``).
    """

    expected: int | None
    phase: str = "waiting for vehicles"
    failure: str | None = None
    rows: list[Readiness] = field(default_factory=list)
    go_sysids: list[int] | None = None
    go_by: str | None = None
    go_fewer: bool = False
    _waiting: dict[int, _Waiting] = field(default_factory=dict)
    _now_s: float = 0.0
    _event: asyncio.Event = field(default_factory=asyncio.Event)

    # ------------------------------------------------------------------ state
    def update(self, rows: list[Readiness], now_s: float) -> None:
        """The latest checks of every vehicle (clock time ``now_s``)."""
        self.rows = list(rows)
        self._now_s = now_s
        for r in rows:
            w = self._waiting.setdefault(r.sysid, _Waiting(now_s))
            if r.ready and w.ready_s is None:
                w.ready_s = now_s
            elif not r.ready:
                w.ready_s = None
        if self.phase in ("pre-flight", "awaiting go"):
            self.phase = "awaiting go" if self.ready_sysids() else "pre-flight"

    def waiting_s(self, sysid: int) -> float:
        """How long the vehicle has waited to be ready (until it was), clock seconds."""
        w = self._waiting.get(sysid)
        if w is None:
            return 0.0
        return (w.ready_s if w.ready_s is not None else self._now_s) - w.first_s

    def ready_sysids(self) -> list[int]:
        return [r.sysid for r in self.rows if r.ready]

    @property
    def want(self) -> int:
        """How many vehicles taking off without "fewer" needs."""
        return self.expected if self.expected else len(self.rows)

    @property
    def fewer_than_expected(self) -> bool:
        return len(self.ready_sysids()) < self.want

    @property
    def awaiting_go(self) -> bool:
        return self.phase == "awaiting go" and self.go_sysids is None

    def fail(self, text: str) -> None:
        self.phase, self.failure = "pre-flight failed", text

    def state(self) -> dict:
        """The dashboard's ``preflight`` object."""
        return {
            "expected": self.expected,
            "awaiting_go": self.awaiting_go,
            "fewer_than_expected": self.fewer_than_expected,
            "failure": self.failure,
            "vehicles": [{"sysid": r.sysid, "ready": r.ready, "waiting_s": round(self.waiting_s(r.sysid), 1),
                          "checks": dict(r.checks), "autopilot_says": list(r.autopilot_says),
                          "basis": r.basis} for r in self.rows],
        }

    # ------------------------------------------------------------------ the decision
    def go(self, fewer: bool = False, *, by: str = "operator") -> dict:
        """Take off with the vehicles ready now. Raises ValueError (the reason, one line)
        when there is none, the go was already given, or fewer than expected are ready
        and ``fewer`` is not true."""
        if self.go_sysids is not None:
            raise ValueError("go was already given: the vehicles are taking off")
        if self.phase == "pre-flight failed":
            raise ValueError(f"pre-flight failed: {self.failure}")
        if self.phase == "waiting for vehicles":
            raise ValueError("still waiting for the vehicles: their pre-flight has not started")
        ready = self.ready_sysids()
        if not ready:
            raise ValueError("no vehicle is ready: nothing can take off yet")
        if len(ready) < self.want and not fewer:
            raise ValueError(f"only {len(ready)} of {self.want} vehicles are ready: confirm taking off "
                             f"with fewer")
        self.go_sysids, self.go_by, self.go_fewer = ready, by, len(ready) < self.want
        self._event.set()
        return {"text": f"go: taking off with vehicle{'s' if len(ready) > 1 else ''} "
                        f"{', '.join(map(str, ready))}",
                "vehicles": {str(s): "go" for s in ready}}

    async def wait_go(self, timeout_s: float) -> bool:
        """Until the go is given or ``timeout_s`` wall seconds pass."""
        try:
            await asyncio.wait_for(self._event.wait(), timeout_s)
        except TimeoutError:
            pass
        return self.go_sysids is not None
