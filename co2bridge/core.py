"""The bridge's MAVLink side, sans-IO: what it hears from the autopilot, what it sends.

Theory of operation
-------------------
The bridge speaks as a component of the vehicle: the autopilot's system id (learned from
the first autopilot HEARTBEAT heard, i.e. one whose ``autopilot`` is not
MAV_AUTOPILOT_INVALID, or fixed by ``--sysid``) and component 191
(MAV_COMP_ID_ONBOARD_COMPUTER). Until it knows the system id it sends nothing. Every
message of that system's autopilot (component 1) that carries ``time_boot_ms`` is a sample
of the autopilot's clock (:class:`~co2bridge.clock.AutopilotClock`), as is a TIMESYNC reply
to one of ours; GLOBAL_POSITION_INT also gives the position (for the virtual sensor).

Out: a HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID) each second; each
valid reading as ``NAMED_VALUE_FLOAT "CO2"`` stamped with the estimated autopilot
``time_boot_ms`` (:func:`locus_mavlink.co2.co2_message`); the sensor state as
``NAMED_VALUE_INT "CO2_STATE"`` (:func:`locus_mavlink.co2.co2_state_message`) each second of
the autopilot's clock (more often in local time when SITL runs sped up) and at once on a
change, with a STATUSTEXT saying the change in words. Nothing stamped is sent
before the autopilot's clock is known: a reading paired with the wrong position is worse
than none.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from co2bridge.clock import AutopilotClock
from locus_mavlink.co2 import SensorState, co2_message, co2_state_message
from locus_mavlink.codec import mavlink, new_codec, pack

__all__ = ["COMPONENT", "STATE_WORDS", "BridgeCore", "state_text"]

log = logging.getLogger("co2bridge")

COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
STATE_WORDS = {
    SensorState.READY: "ready",
    SensorState.WARMING: "warming up",
    SensorState.ZEROING: "zeroing",
    SensorState.FAULT: "fault",
    SensorState.NO_SENSOR: "no sensor",
}
TIMESYNC_EVERY_S = 5.0
REQUEST_EVERY_S = 5.0
"""A stream the bridge needs but does not hear is asked for again this often."""
WANT_AFTER_S = 3.0
"""A stream unheard this long is asked for (SET_MESSAGE_INTERVAL to the autopilot)."""


def state_text(state: SensorState, detail: str) -> str:
    """The STATUSTEXT of a state change: ``CO2 sensor: warming up (43.1 C)``."""
    words = f"CO2 sensor: {STATE_WORDS[state]}"
    return f"{words} ({detail})" if detail else words


class BridgeCore:
    """What the bridge knows and what it sends; the caller supplies time and the link.

    Args:
        sysid: the vehicle's system id, or None to learn it from the autopilot's heartbeat.
        on_position: called with (lat deg, lon deg) for each GLOBAL_POSITION_INT of the
            autopilot (the virtual sensor's input).
        send: False for ``--status``: the core listens and sends nothing of its own (no
            heartbeat, reading or state); only its requests for the streams it needs
            (SET_MESSAGE_INTERVAL) still go to the autopilot.

    Attributes:
        outbox: frames to send, packed; the caller drains it.
        state, detail: the sensor state last reported.
        sent_readings: CO2 readings sent so far.
    """

    def __init__(self, sysid: int | None = None, *,
                 on_position: Callable[[float, float], None] | None = None, send: bool = True) -> None:
        self.sysid = sysid
        self.on_position = on_position
        self.sending = send
        self.clock = AutopilotClock()
        self.outbox: list[bytes] = []
        self.state = SensorState.NO_SENSOR
        self.detail = "starting"
        self._announced: SensorState | None = None
        self._codec = None if sysid is None else new_codec(sysid, COMPONENT)
        self._next_heartbeat_s = 0.0
        self._next_state_s = 0.0
        self._next_timesync_s = 0.0
        self._timesync: dict[int, float] = {}
        self.sent_readings = 0
        self._warned_no_clock = False
        self._heard_s: dict[str, float] = {}  # message type -> when last heard from the autopilot
        self._asked_s: dict[str, float] = {}
        self._started_s: float | None = None

    # --- in -------------------------------------------------------------------------------

    def handle(self, msg: mavlink.MAVLink_message, now_s: float) -> None:
        """A message heard on the link at local time ``now_s``."""
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        kind = msg.get_type()
        if self.sysid is None:
            if kind == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID \
                    and msg.type != mavlink.MAV_TYPE_GCS and 0 < src < 255:
                self.sysid = src
                self._codec = new_codec(src, COMPONENT)
                log.info("speaking as system %d component %d (the autopilot's heartbeat)", src, COMPONENT)
            else:
                return
        if src != self.sysid or comp != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return
        if kind == "TIMESYNC":
            sent = self._timesync.pop(msg.ts1, None)
            if sent is not None and msg.tc1 > 0:
                self.clock.sample((sent + now_s) / 2, msg.tc1 / 1e6)
            return
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None:
            self.clock.sample(now_s, boot_ms)
            self._heard_s["clock"] = now_s
        self._heard_s[kind] = now_s
        if kind == "GLOBAL_POSITION_INT" and self.on_position is not None and (msg.lat or msg.lon):
            self.on_position(msg.lat / 1e7, msg.lon / 1e7)

    def reading(self, ppm: float, now_s: float) -> int | None:
        """A valid reading: queued with the autopilot's time; returns that time (ms) or None
        when it cannot be stamped yet."""
        boot_ms = self.clock.boot_ms(now_s)
        if boot_ms is None or self._codec is None:
            if not self._warned_no_clock:
                log.warning("the autopilot's clock is not heard: CO2 readings are held until it is")
                self._warned_no_clock = True
            return None
        if self._warned_no_clock:
            log.warning("the autopilot's clock is heard: CO2 readings go out again")
            self._warned_no_clock = False
        self._send(co2_message(boot_ms, ppm))
        self.sent_readings += 1
        return boot_ms

    def sensor(self, state: SensorState, detail: str, now_s: float) -> None:
        """The sensor's state now; a change is announced at once."""
        changed = state != self.state
        self.state, self.detail = state, detail
        if changed:
            level = logging.INFO if state == SensorState.READY else logging.WARNING
            log.log(level, "%s", state_text(state, detail))
        if self._announced != state:
            self._announce(now_s)

    def tick(self, now_s: float) -> None:
        """Time passed: heartbeat, state and TIMESYNC when due."""
        if self._codec is None:
            return
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + 1.0
            self._send(mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE, 3))
        if now_s >= self._next_state_s:
            self._announce(now_s, words=self._announced != self.state)
        self._ask_for_streams(now_s)
        if now_s >= self._next_timesync_s:
            self._next_timesync_s = now_s + TIMESYNC_EVERY_S
            ts1 = int(now_s * 1e9)
            self._timesync = {k: v for k, v in self._timesync.items() if v > now_s - 10}
            self._timesync[ts1] = now_s
            self._send(mavlink.MAVLink_timesync_message(0, ts1))

    # --- out ------------------------------------------------------------------------------

    def _ask_for_streams(self, now_s: float) -> None:
        """ArduPilot streams only what its SRn_ parameters or a client ask for on each port:
        ask for SYSTEM_TIME (the clock) when nothing carrying ``time_boot_ms`` arrives, and
        for GLOBAL_POSITION_INT when the virtual sensor needs the position."""
        if self._started_s is None:
            self._started_s = now_s
        wants = [("clock", mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, 2.0)]
        if self.on_position is not None:
            wants.append(("GLOBAL_POSITION_INT", mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0))
        for key, msg_id, hz in wants:
            heard = self._heard_s.get(key, self._started_s - WANT_AFTER_S / 2)
            if now_s - heard < WANT_AFTER_S or now_s - self._asked_s.get(key, -1e9) < REQUEST_EVERY_S:
                continue
            self._asked_s[key] = now_s
            log.info("asking the autopilot for message %d at %g Hz", msg_id, hz)
            self._send(mavlink.MAVLink_command_long_message(
                self.sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                msg_id, 1e6 / hz, 0, 0, 0, 0, 0), request=True)

    def _announce(self, now_s: float, words: bool = True) -> None:
        boot_ms = self.clock.boot_ms(now_s)
        if boot_ms is None or self._codec is None:
            return
        # once a second of the *autopilot's* clock, which a ground station judges staleness
        # by: SITL or the emulator at a speed-up S runs it S times faster than the Pi's
        rate = self.clock.rate() if self.clock.known else 1.0
        self._next_state_s = now_s + 1.0 / min(max(rate, 1e-3), 1e3)
        self._send(co2_state_message(boot_ms, self.state))
        if words:
            severity = mavlink.MAV_SEVERITY_INFO if self.state == SensorState.READY else mavlink.MAV_SEVERITY_WARNING
            self._send(mavlink.MAVLink_statustext_message(severity, state_text(self.state, self.detail)[:50].encode()))
        self._announced = self.state

    def _send(self, msg: mavlink.MAVLink_message, *, request: bool = False) -> None:
        if (self.sending or request) and self._codec is not None:
            self.outbox.append(pack(msg, self._codec))
