"""The emulator over real sockets: shared UDP port, TCP per vehicle, signing, bad input."""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
from pymavlink import mavutil
from support.loopback import free_tcp_port_base as free_tcp_base
from support.loopback import free_udp_port
from support.vgcs import VirtualGcs

from locus_mavlink.parser import FrameParser
from mavlink_sim import wire
from mavlink_sim.links import LinkStats, parse_frames
from mavlink_sim.swarm import EmulatorClock, Swarm, SwarmConfig

M = wire.mavlink


def wait_for(conn, mtype: str, *, sysid: int | None = None, timeout: float = 10.0, cond=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.2)
        if m is None:
            continue
        if sysid is not None and m.get_srcSystem() != sysid:
            continue
        if cond is not None and not cond(m):
            continue
        return m
    return None


@pytest.fixture
def udp_swarm():
    made = []

    def make(n=2, speedup=5.0, **kw):
        port = free_udp_port()
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                         source_component=190)
        kw.setdefault("ekf_ready_s", 0.0)  # EKF ready at the GPS fix (not what these tests study)
        swarm = Swarm(SwarmConfig(vehicles=n, **kw), clock=EmulatorClock(speedup))
        swarm.add_udp_gcs("127.0.0.1", port)
        swarm.start()
        made.append((swarm, gcs))
        return swarm, gcs

    yield make
    for swarm, gcs in made:
        swarm.close()
        gcs.close()


@pytest.mark.integration
def test_shared_udp_port_carries_every_vehicle_and_commands_reach_only_their_target(udp_swarm):
    swarm, gcs = udp_swarm(3)
    seen = set()
    end = time.monotonic() + 10
    while len(seen) < 3 and time.monotonic() < end:
        m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None:
            seen.add((m.get_srcSystem(), m.get_srcComponent()))
    assert seen == {(1, 1), (2, 1), (3, 1)}
    gcs.mav.command_long_send(2, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                              M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    ack = wait_for(gcs, "COMMAND_ACK")
    assert ack is not None and ack.get_srcSystem() == 2 and ack.result == M.MAV_RESULT_ACCEPTED
    version = wait_for(gcs, "AUTOPILOT_VERSION")
    assert version.get_srcSystem() == 2 and version.uid == 2
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert swarm.vehicles[0].counters["received"] == 0  # vehicle 1 never saw it
    assert swarm.vehicles[2].counters["received"] == 0


@pytest.mark.integration
def test_tcp_server_per_vehicle_like_sitl():
    base = free_tcp_base(2)
    swarm = Swarm(SwarmConfig(vehicles=2), clock=EmulatorClock(5.0))
    swarm.add_tcp_servers(base)
    swarm.start()
    try:
        a = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10}", source_system=255)
        b = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10}", source_system=254)
        for conn in (a, b):
            hb = wait_for(conn, "HEARTBEAT")
            assert hb is not None and hb.get_srcSystem() == 2
        a.mav.param_request_read_send(2, 1, b"MAV_SYSID", -1)
        pv = wait_for(a, "PARAM_VALUE")
        assert pv.param_id == "MAV_SYSID" and pv.param_value == 2
        a.close()
        time.sleep(0.3)
        assert wait_for(b, "HEARTBEAT") is not None  # the other client keeps its link
        b.close()
    finally:
        swarm.close()


@pytest.mark.unit
def test_signing_rejects_unsigned_and_wrongly_signed_frames_and_signs_its_own():
    key = bytes(range(32))
    wrong = bytes(reversed(range(32)))
    g = VirtualGcs(1, key=key)
    g.run(0.5)
    arm = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                         M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    # unsigned
    unsigned = wire.new_codec(255, 190)
    stats = LinkStats()
    parser = g.swarm.endpoints[0].parser  # memory endpoint's parser has the key
    assert parse_frames(parser, arm.pack(unsigned), stats) == []
    # wrong key
    forged = wire.new_codec(255, 190, wrong)
    assert parse_frames(parser, arm.pack(forged), stats) == []
    assert parser.signing.reject_count >= 1 and parser.signing.badsig_count >= 1
    # the right key gets an answer, and the answer is signed
    assert g.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == (
        M.MAV_RESULT_ACCEPTED)
    frames = [f for _, f in g.mem.frames]
    g.run(0.1)
    raw = b"".join(f for _, f in g.mem.frames) or b"".join(frames)
    check = FrameParser(wrong)
    assert parse_frames(check, raw, LinkStats()) == []  # nothing verifies with another key


@pytest.mark.unit
def test_signing_counts_unsigned_and_bad_signatures_apart_over_every_tcp_client():
    """Real frames: unsigned, signed with another key, signed with ours, from two clients
    whose parsers feed one LinkStats (each client has its own codec)."""
    key = bytes(range(32))
    heartbeat = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    stats = LinkStats()
    parsers = [FrameParser(key), FrameParser(key)]
    for sysid, parser in zip((5, 6), parsers):
        assert parse_frames(parser, wire.pack(heartbeat, wire.new_codec(sysid, 1)), stats) == []
        assert parse_frames(parser, wire.pack(heartbeat, wire.new_codec(sysid, 1)), stats) == []
        forged = wire.pack(heartbeat, wire.new_codec(sysid, 1, bytes(reversed(range(32)))))
        assert parse_frames(parser, forged, stats) == []
        good = parse_frames(parser, wire.pack(heartbeat, wire.new_codec(sysid, 1, key)), stats)
        assert [m.get_srcSystem() for m in good] == [sysid]
    assert (stats.rejected_unsigned, stats.rejected_bad_signature) == (4, 2)
    assert stats.bad_data == 0 and stats.frames_in == 2  # a refused frame is not bad data
    assert wire.signing_rejections(parsers[0]) == (2, 1)
    # all in one read: the same counts again
    again = LinkStats()
    blob = b"".join([wire.pack(heartbeat, wire.new_codec(7, 1)),
                     wire.pack(heartbeat, wire.new_codec(7, 1, bytes(32))),
                     wire.pack(heartbeat, wire.new_codec(7, 1, key))])
    assert len(parse_frames(FrameParser(key), blob, again)) == 1
    assert (again.rejected_unsigned, again.rejected_bad_signature, again.bad_data) == (1, 1, 0)


@pytest.mark.integration
def test_signing_over_udp_counts_rejected_frames(udp_swarm):
    key = bytes(range(1, 33))
    swarm, gcs = udp_swarm(1, signing_key=key)
    hb = wait_for(gcs, "HEARTBEAT")
    assert hb is not None
    # after the first frame: mavutil makes a new MAVLink 2 codec on it, dropping the signing
    gcs.setup_signing(key, sign_outgoing=True)
    gcs.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                              M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    assert wait_for(gcs, "COMMAND_ACK") is not None
    # a forged, unsigned heartbeat and command from another codec: rejected and counted
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port = swarm.endpoints[0].local_port
    forged = wire.new_codec(255, 190)
    for _ in range(5):
        sock.sendto(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                                                   wire.FORCE_ARM_MAGIC, 0, 0, 0, 0, 0).pack(forged),
                    ("127.0.0.1", port))
    time.sleep(0.5)
    sock.close()
    stats = swarm.stats()["links"][swarm.endpoints[0].name]
    assert stats["rejected_unsigned"] >= 5 and stats["rejected_bad_signature"] == 0
    assert not swarm.vehicles[0].armed


def _random_message(rng: np.random.Generator, classes: list):
    cls = classes[rng.integers(len(classes))]
    values = {}
    for name, ftype, alen in zip(cls.ordered_fieldnames, _types_in_order(cls), cls.array_lengths):
        def one():
            if ftype == "float" or ftype == "double":
                r = rng.random()
                if r < 0.1:
                    return math.nan
                if r < 0.15:
                    return math.inf * (1 if rng.random() < 0.5 else -1)
                return float(rng.normal(0, 10 ** rng.integers(0, 8)))
            if ftype == "char":
                return bytes(rng.integers(32, 127, size=int(rng.integers(0, alen + 1))).astype(np.uint8))
            bits = int("".join(c for c in ftype if c.isdigit()))
            signed = not ftype.startswith("u")
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
            if rng.random() < 0.3:
                return int(rng.choice([lo, hi, 0, 1]))
            return int(rng.integers(lo, hi, endpoint=True, dtype=np.int64)) if bits < 64 else 0
        if ftype == "char":
            values[name] = one()
        elif alen:
            values[name] = [one() for _ in range(alen)]
        else:
            values[name] = one()
    if "target_system" in values and rng.random() < 0.8:
        values["target_system"] = 1
    if "target_component" in values and rng.random() < 0.8:
        values["target_component"] = 1
    if "command" in values and rng.random() < 0.7:
        values["command"] = int(rng.choice(list(_COMMANDS)))
    return cls(*[values[n] for n in cls.fieldnames])


def _types_in_order(cls):
    by_name = dict(zip(cls.fieldnames, cls.fieldtypes))
    return [by_name[n] for n in cls.ordered_fieldnames]


_COMMANDS = [
    M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_DO_REPOSITION,
    M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL,
    M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_MISSION_START, M.MAV_CMD_DO_SET_MISSION_CURRENT,
    M.MAV_CMD_GET_HOME_POSITION, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 31010,
]

_FUZZ_TYPES = [
    "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_POSITION_TARGET_LOCAL_NED", "REQUEST_DATA_STREAM", "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ", "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
    "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT", "MISSION_ACK", "HEARTBEAT", "GLOBAL_POSITION_INT", "STATUSTEXT",
]


@pytest.mark.statistical
def test_fuzz_hundred_thousand_random_and_mutated_frames_never_stop_the_vehicle():
    rng = np.random.default_rng(2026)
    g = VirtualGcs(1, heartbeat=False)
    g.takeoff(alt=10)
    v = g.vehicle()
    classes = [M.mavlink_map[getattr(M, f"MAVLINK_MSG_ID_{t}")] for t in _FUZZ_TYPES]
    codec = wire.new_codec(255, 190)
    parser = FrameParser()
    stats = LinkStats()
    sent = 0
    batch = []
    while sent < 100_000:
        r = rng.random()
        if r < 0.45:  # a well-formed frame with random (often absurd) field values
            frame = bytearray(_random_message(rng, classes).pack(codec))
        elif r < 0.9:  # a mutated frame: flipped bytes, truncation, or spliced garbage
            frame = bytearray(_random_message(rng, classes).pack(codec))
            kind = rng.integers(3)
            if kind == 0:
                for _ in range(int(rng.integers(1, 4))):
                    frame[int(rng.integers(len(frame)))] = int(rng.integers(256))
            elif kind == 1:
                frame = frame[: int(rng.integers(1, len(frame)))]
            else:
                at = int(rng.integers(len(frame)))
                frame[at:at] = rng.integers(0, 256, size=int(rng.integers(1, 20)), dtype=np.uint8).tobytes()
        else:  # noise, sometimes with a start-of-frame marker
            frame = bytearray(rng.integers(0, 256, size=int(rng.integers(1, 64)), dtype=np.uint8).tobytes())
            if rng.random() < 0.5:
                frame[0] = 0xFD
        batch.append(bytes(frame))
        sent += 1
        if len(batch) == 500:
            for m in parse_frames(parser, b"".join(batch), stats):
                g.swarm.deliver(None, m)
            batch.clear()
            g.swarm.advance(g.swarm.dt)
            g.mem.frames.clear()
    assert stats.bad_data > 1000  # the mutations really produced malformed input
    assert all(math.isfinite(x) for x in v.flight.pos[0])
    g.log.clear()
    g.run(1.0)
    # still answers, still reports
    assert g.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    assert g.received("HEARTBEAT")
    assert v.counters["received"] > 10_000


@pytest.mark.integration
def test_fuzz_over_the_real_udp_socket(udp_swarm):
    swarm, gcs = udp_swarm(1, speedup=2.0, gps_lock_s=0.0)
    assert wait_for(gcs, "HEARTBEAT") is not None
    rng = np.random.default_rng(1)
    port = swarm.endpoints[0].local_port
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for _ in range(3000):
        sock.sendto(rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes(),
                    ("127.0.0.1", port))
    truncated = M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(wire.new_codec(255, 190))
    for n in range(1, len(truncated)):
        sock.sendto(truncated[:n], ("127.0.0.1", port))
    sock.sendto(struct.pack("<B", 0xFD) * 400, ("127.0.0.1", port))
    sock.close()
    time.sleep(0.5)
    gcs.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION,
                              0, 0, 0, 0, 0, 0)
    ack = wait_for(gcs, "COMMAND_ACK", cond=lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, (ack, swarm.vehicles[0].gps_ok)
    assert swarm.errors == 0
    assert swarm.stats()["links"][swarm.endpoints[0].name]["bad_data"] > 100
