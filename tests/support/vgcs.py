"""A ground station in virtual time for emulator tests: real MAVLink frames, no sockets.

Frames go through the same codec and the same delivery path as the UDP endpoint (packed,
parsed, offered to every vehicle), but time is stepped with ``Swarm.advance``.
"""

from __future__ import annotations

import math

from mavlink_sim import wire
from mavlink_sim.links import MemoryEndpoint
from mavlink_sim.swarm import Swarm, SwarmConfig

M = wire.mavlink


class VirtualGcs:
    def __init__(self, vehicles: int = 1, *, key: bytes | None = None, gcs_key: bytes | None = None,
                 heartbeat: bool = True, **config):
        config.setdefault("ekf_ready_s", 0.0)  # EKF ready at the GPS fix (test_emulator_ardupilot studies the wait)
        self.swarm = Swarm(SwarmConfig(vehicles=vehicles, signing_key=key, **config),
                           boot_unix_s=1_700_000_000.0)
        self.mem = MemoryEndpoint(key)
        self.swarm.endpoints.append(self.mem)
        self.codec = wire.new_codec(wire.GCS_SYSID, wire.GCS_COMPONENT, gcs_key if gcs_key else key)
        self.parser = wire.new_codec(0, 0, key)
        if key is not None:
            self.parser.signing.sign_outgoing = False
            self.parser.signing.allow_unsigned_callback = lambda *_: False
        self.heartbeat = heartbeat
        self._next_hb = 0.0
        self.log: list[tuple[float, object]] = []  # (sim time, message) received by the GCS

    @property
    def t(self) -> float:
        return self.swarm.t

    def vehicle(self, sysid: int = 1):
        return self.swarm.by_sysid[sysid]

    # -- sending
    def send(self, msg) -> None:
        frame = wire.pack(msg, self.codec)
        for m in self.parser.parse_buffer(frame) or []:
            if m.get_type() != "BAD_DATA":
                self.swarm.deliver(None, m)
        self._collect()

    def send_bytes(self, data: bytes) -> None:
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA":
                self.swarm.deliver(None, m)

    def command(self, sysid: int, command: int, *params: float):
        """Send a COMMAND_LONG and return the ACK's result (None if none came)."""
        p = list(params) + [0.0] * (7 - len(params))
        start = len(self.log)
        self.send(M.MAVLink_command_long_message(sysid, 1, command, 0, *p))
        for _, m in self.log[start:]:
            if m.get_type() == "COMMAND_ACK" and m.command == command and m.get_srcSystem() == sysid:
                return m.result
        return None

    def command_int(self, sysid: int, command: int, frame: int, p1=0.0, p2=0.0, p3=0.0, p4=0.0,
                    x=0, y=0, z=0.0):
        start = len(self.log)
        self.send(M.MAVLink_command_int_message(sysid, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z))
        for _, m in self.log[start:]:
            if m.get_type() == "COMMAND_ACK" and m.command == command and m.get_srcSystem() == sysid:
                return m.result
        return None

    # -- time
    def run(self, seconds: float) -> None:
        end = self.t + seconds
        dt = self.swarm.dt
        while self.t + dt <= end + 1e-9:
            if self.heartbeat and self.t >= self._next_hb:
                self._next_hb += 1.0
                self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            self.swarm.advance(dt)
            self._collect()

    def run_until(self, predicate, timeout_s: float) -> bool:
        end = self.t + timeout_s
        while self.t < end:
            if predicate():
                return True
            self.run(self.swarm.dt)
        return bool(predicate())

    def _collect(self) -> None:
        for m in self.mem.messages():
            self.log.append((self.t, m))

    # -- queries
    def received(self, mtype: str, sysid: int | None = None, since: float = -math.inf) -> list:
        return [m for t, m in self.log
                if t >= since and m.get_type() == mtype and (sysid is None or m.get_srcSystem() == sysid)]

    def statustexts(self, sysid: int = 1) -> list[str]:
        return [m.text for m in self.received("STATUSTEXT", sysid)]

    def set_mode(self, sysid: int, mode: int) -> int | None:
        return self.command(sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def takeoff(self, sysid: int = 1, alt: float = 10.0) -> None:
        """GUIDED, arm, NAV_TAKEOFF and wait until at altitude (after the GPS lock)."""
        self.run_until(lambda: self.vehicle(sysid).gps_ok, 10)
        assert self.set_mode(sysid, wire.CopterMode.GUIDED) == M.MAV_RESULT_ACCEPTED
        assert self.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert self.command(sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
        v = self.vehicle(sysid)
        assert self.run_until(lambda: abs(v.position_enu_m[2] - alt) < 1e-6, 60)

    def request_interval(self, sysid: int, msg_id: int, hz: float) -> int | None:
        return self.command(sysid, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
