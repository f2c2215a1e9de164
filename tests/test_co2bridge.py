"""``locus co2-bridge``: the SBA-5's records and states, the autopilot's clock, the MAVLink it
sends, a fake SBA-5 on a real pseudo-terminal (warm-up, zeroing, garbage, silence, unplug and
replug), and the bridge against our emulator over real UDP sockets."""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import math
import os
import socket
import subprocess
import sys
import time
import tty
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.loopback import free_udp_port
from support.processes import LOCUS, ROOT, stop_process

from co2bridge.clock import AutopilotClock
from co2bridge.core import COMPONENT, BridgeCore, state_text
from co2bridge.sba5 import (
    Garbage,
    Measurement,
    RecordParser,
    Sba5Machine,
    Warming,
    Zeroing,
    parse_line,
    startup_commands,
)
from co2bridge.sensors import PlumeSpec, Sba5Reader, VirtualSensor, offset_en_m
from gcs.cli import main as locus_main
from locus_mavlink.co2 import SensorState, co2_ppm, co2_state
from locus_mavlink.codec import mavlink, new_codec, pack
from locus_mavlink.parser import FrameParser

M_LINE = "M 50885 48094 500.96 55.0 0.0 0.0 829 55.0 55.0 00"


# --- the record stream -----------------------------------------------------------------------


@pytest.mark.unit
def test_parse_line_reads_the_three_records_and_calls_the_rest_garbage():
    assert parse_line(M_LINE) == Measurement(co2_ppm=500.96, status=0, irga_temp_c=55.0, pressure_mbar=829)
    assert parse_line("M 50885 48094 421.50 55.0 0.0 0.0 829 03") == Measurement(421.5, 3, 55.0, 829)
    assert parse_line("Z,22 of 25") == Zeroing(22, 25)
    assert parse_line("W,43.1") == Warming(43.1)
    assert parse_line("") is None
    for junk in [",", " , ,", "M 1 2 nan 55 0 0 829 55 55 00", "M 1 2 3", "Z,30 of 25", "W,", "hello",
                 "M 1 2 x 4 5 6 7 8 9 00"]:
        assert isinstance(parse_line(junk), Garbage), junk


@pytest.mark.unit
def test_record_parser_joins_lines_split_across_reads_and_any_line_end():
    p = RecordParser()
    stream = f"W,43.1\r\nZ,1 of 25\r{M_LINE}\n".encode()
    records = []
    for i in range(0, len(stream), 7):
        records += p.feed(stream[i:i + 7])
    assert records == [Warming(43.1), Zeroing(1, 25), Measurement(500.96, 0, 55.0, 829)]
    assert p.garbage == 0


@pytest.mark.unit
@settings(max_examples=300, deadline=None)
@given(junk=st.lists(st.binary(max_size=400), max_size=8), split=st.integers(1, 50))
def test_record_parser_survives_garbage_and_still_reads_the_next_good_line(junk, split):
    p = RecordParser()
    stream = b"".join(junk) + b"\r\n" + M_LINE.encode() + b"\r\n"
    records = []
    for i in range(0, len(stream), split):
        records += p.feed(stream[i:i + split])  # never raises
    assert records[-1] == Measurement(500.96, 0, 55.0, 829)
    assert all(isinstance(r, Garbage | Measurement | Zeroing | Warming) for r in records)


# --- the sensor's state machine --------------------------------------------------------------


@pytest.mark.unit
def test_machine_follows_warm_up_zeroing_and_readings_and_polls_only_when_it_should():
    m = Sba5Machine(poll_s=0.1, silence_s=3.0)
    assert m.state == SensorState.NO_SENSOR
    assert m.connect(0.0) == b"!C2\rP1\rA2\rZ" == startup_commands()
    assert m.record(Warming(43.1), 0.5) == (None, b"")
    assert (m.state, m.detail) == (SensorState.WARMING, "43.1 C")
    assert m.tick(0.6) == b""  # it reports by itself while warming: no poll
    m.record(Zeroing(3, 25), 1.0)
    assert (m.state, m.detail) == (SensorState.ZEROING, "step 3 of 25")
    assert m.tick(1.1) == b""
    assert m.record(Zeroing(25, 25), 2.0) == (None, b"")
    assert m.state == SensorState.READY and m.zero_cycles == 1
    assert m.tick(2.1) == b"M"
    assert m.tick(2.15) == b""  # not before poll_s has passed
    assert m.record(parse_line(M_LINE), 2.2) == (500.96, b"")
    assert m.last_ppm == 500.96


@pytest.mark.unit
def test_machine_sets_the_long_zero_interval_after_the_second_zero_cycle():
    m = Sba5Machine()
    m.connect(0.0)
    writes = []
    for cycle in range(3):
        t = 10.0 * cycle
        m.record(Zeroing(1, 25), t)
        writes.append(m.record(Measurement(420.0, 0, 55.0, 829), t + 1)[1])  # zero ended, reading back
    assert writes == [b"", b"A120\r", b""]


@pytest.mark.unit
def test_machine_reports_faults_by_name_and_silence_as_no_sensor_then_reinitialises():
    m = Sba5Machine(silence_s=2.0)
    m.connect(0.0)
    m.record(Measurement(420.0, 0, 55.0, 829), 0.1)
    assert m.record(Measurement(420.0, 3, 55.0, 829), 0.2) == (None, b"")
    assert (m.state, m.detail) == (SensorState.FAULT, "status 3: too hot")
    out = m.tick(2.3)
    assert m.state == SensorState.NO_SENSOR and m.detail == "no answer for 2 s"
    assert out.startswith(startup_commands())  # a power-cycled sensor gets its set-up again
    assert m.tick(2.5) == b"M"  # and is still polled
    assert not m.tick(2.6).startswith(b"!")  # the set-up once per silence, not every tick
    m.record(Measurement(421.0, 0, 55.0, 829), 3.0)
    assert m.state == SensorState.READY
    m.disconnect()
    assert m.state == SensorState.NO_SENSOR and m.tick(10.0) == b""


# --- the autopilot's clock -------------------------------------------------------------------


@pytest.mark.unit
def test_clock_takes_the_least_delayed_sample_and_never_goes_back():
    c = AutopilotClock()
    assert c.boot_ms(0.0) is None
    # autopilot time = 5000 ms + local ms; each message arrives 0..80 ms late
    for i, delay_ms in enumerate([80, 10, 50, 0, 30]):
        c.sample(0.2 * i + delay_ms / 1000, 5000 + 200 * i)
    assert abs(c.boot_ms(1.0) - 6000) <= 1
    first = c.boot_ms(1.5)
    c.sample(1.5, 6400)  # a very late sample cannot pull the estimate back
    assert c.boot_ms(1.5) >= first


@pytest.mark.unit
def test_clock_learns_a_sped_up_autopilot_and_starts_over_after_a_reboot():
    c = AutopilotClock()
    for i in range(40):  # SITL at speed-up 3: 300 ms of boot time per 100 ms here
        c.sample(0.1 * i, 1000 + 300 * i)
    assert c.rate() == pytest.approx(3.0, rel=1e-6)
    assert abs(c.boot_ms(3.9 + 0.5) - (1000 + 300 * 39 + 1500)) <= 2
    c.sample(5.0, 200)  # rebooted
    assert c.reboots == 1 and c.boot_ms(5.0) == 200
    assert c.boot_ms(15.5) is None  # not heard for longer than the window: no guess


# --- the MAVLink side ------------------------------------------------------------------------


def _from_autopilot(msg, sysid: int = 7) -> mavlink.MAVLink_message:
    frame = pack(msg, new_codec(sysid, 1))
    return FrameParser().feed(frame)[0][0]


def _decode(frames: list[bytes]) -> list:
    return FrameParser().feed(b"".join(frames))[0]


def _heartbeat(autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, type_=mavlink.MAV_TYPE_QUADROTOR):
    return mavlink.MAVLink_heartbeat_message(type_, autopilot, 0, 0, mavlink.MAV_STATE_STANDBY, 3)


@pytest.mark.unit
def test_core_learns_the_sysid_and_sends_co2_state_and_heartbeat_as_component_191():
    core = BridgeCore()
    core.sensor(SensorState.WARMING, "43.1 C", 0.0)
    core.tick(0.0)
    assert core.outbox == []  # no vehicle heard: nothing to speak as
    core.handle(_from_autopilot(_heartbeat(mavlink.MAV_AUTOPILOT_INVALID, mavlink.MAV_TYPE_GCS), 255), 0.1)
    assert core.sysid is None  # a GCS heartbeat is not the vehicle's
    core.handle(_from_autopilot(_heartbeat()), 0.2)
    assert core.sysid == 7
    core.tick(0.3)
    assert core.reading(430.0, 0.3) is None  # the autopilot's clock is not known yet
    core.handle(_from_autopilot(mavlink.MAVLink_attitude_message(12_000, 0, 0, 0, 0, 0, 0)), 0.4)
    core.tick(0.5)
    msgs = _decode(core.outbox)
    core.outbox.clear()
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(7, COMPONENT)} and COMPONENT == 191
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"][0]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID)
    states = [m for m in msgs if co2_state(m) is not None]
    assert [co2_state(m) for m in states] == [SensorState.WARMING]
    assert states[0].time_boot_ms == 12_100
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts == ["CO2 sensor: warming up (43.1 C)"]
    # a change goes out at once, with its words
    core.sensor(SensorState.READY, "", 0.6)
    assert [co2_state(m) for m in _decode(core.outbox) if co2_state(m) is not None] == [SensorState.READY]
    assert [m.text for m in _decode(core.outbox) if m.get_type() == "STATUSTEXT"] == ["CO2 sensor: ready"]
    core.outbox.clear()
    assert core.reading(501.25, 0.7) == 12_300
    (co2,) = _decode(core.outbox)
    assert co2_ppm(co2) == pytest.approx(501.25) and co2.time_boot_ms == 12_300
    core.outbox.clear()
    # the state again each second, without words; heartbeat each second
    core.tick(1.6)
    kinds = sorted(m.get_type() for m in _decode(core.outbox))
    assert "NAMED_VALUE_INT" in kinds and "HEARTBEAT" in kinds and "STATUSTEXT" not in kinds


@pytest.mark.unit
def test_core_with_a_given_sysid_ignores_other_vehicles_and_status_mode_sends_nothing():
    core = BridgeCore(4, send=False)
    core.handle(_from_autopilot(mavlink.MAVLink_attitude_message(99_000, 0, 0, 0, 0, 0, 0), sysid=5), 0.0)
    assert not core.clock.known
    core.handle(_from_autopilot(mavlink.MAVLink_system_time_message(0, 1_000), sysid=4), 0.0)
    assert core.reading(420.0, 0.5) == 1_500
    core.tick(1.0)
    assert core.outbox == []
    core.on_position = lambda lat, lon: None  # a virtual sensor: the position is asked for, nothing else
    core.handle(_from_autopilot(mavlink.MAVLink_system_time_message(0, 5_900), sysid=4), 4.9)
    core.tick(5.0)
    (ask,) = _decode(core.outbox)
    assert ask.get_type() == "COMMAND_LONG" and ask.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (ask.target_system, ask.target_component, ask.param1, ask.param2) == (4, 1, 33, 200_000)


@pytest.mark.unit
def test_core_takes_a_timesync_reply_as_a_clock_sample():
    core = BridgeCore(2)
    core.tick(10.0)
    (ts,) = [m for m in _decode(core.outbox) if m.get_type() == "TIMESYNC"]
    assert ts.tc1 == 0
    reply = mavlink.MAVLink_timesync_message(777_000 * 1_000_000, ts.ts1)  # autopilot at 777 s, in ns
    core.handle(_from_autopilot(reply, sysid=2), 10.2)
    assert core.clock.boot_ms(10.1) == 777_000


@pytest.mark.unit
def test_state_text_says_the_state_in_words():
    assert state_text(SensorState.ZEROING, "step 22 of 25") == "CO2 sensor: zeroing (step 22 of 25)"
    assert state_text(SensorState.FAULT, "status 6: low voltage") == "CO2 sensor: fault (status 6: low voltage)"


@pytest.mark.unit
def test_virtual_sensor_reads_the_emulators_plume_at_the_autopilots_position():
    from mavlink_sim.plume import GaussianPlume

    t = [0.0]
    v = VirtualSensor(PlumeSpec(source_en_m=(40.0, 30.0), wind_from_deg=270.0), clock=lambda: t[0])
    v.position(35.195006, -106.596133)  # the first position places the source
    plume = GaussianPlume(source_xy_m=(40.0, 30.0), wind_dir_rad=0.0)  # wind from the west: towards +x
    for east, north in [(50.0, 30.0), (60.0, 33.0), (45.0, 29.0), (10.0, 30.0)]:
        lat = 35.195006 + north / 111_319.0
        lon = -106.596133 + east / (111_319.0 * 0.8171)
        e, n = offset_en_m(v.origin, lat, lon)
        assert v.ppm_at(lat, lon) == pytest.approx(420.0 + float(plume.value(e, n)), rel=1e-9)
    assert v.ppm_at(35.195006 + 30 / 111_319.0, -106.596133 + 50 / (111_319.0 * 0.8171)) > 430


# --- the command line ------------------------------------------------------------------------


@pytest.mark.unit
@pytest.mark.parametrize("argv, says", [
    (["--sensor", "sba5:ttyUSB1", "--connect", "udpin:0.0.0.0:14560"], "device path"),
    (["--sensor", "lidar", "--connect", "udpin:0.0.0.0:14560"], "expected sba5:DEVICE"),
    (["--sensor", "virtual"], "needs --connect"),
    (["--sensor", "sba5:/dev/ttyUSB1"], "--connect URL is needed"),
    (["--sensor", "virtual", "--connect", "bogus://1.2.3.4:5"], "accepted: udp:HOST:PORT"),
    (["--sensor", "virtual", "--connect", "udpbcast:10.0.0.255:14550"], "talks to one autopilot"),
    (["--sensor", "virtual", "--connect", "udpin:0.0.0.0:99999"], "out of range"),
    (["--sensor", "virtual", "--connect", "udpin:0.0.0.0:14560", "--sysid", "0"], "1..254"),
    (["--sensor", "virtual", "--connect", "udpin:0.0.0.0:14560", "--rate", "0"], "must be > 0"),
    (["--sensor", "virtual", "--connect", "udpin:0.0.0.0:14560", "--plume-source", "35.1"], "LAT,LON"),
    (["--connect", "udpin:0.0.0.0:14560"], "--sensor"),
    (["--sensor", "virtual", "--connect", "udpout:127.0.0.1:14560"], "needs --sysid"),
])
def test_bad_input_is_one_line_and_exit_2(argv, says, capsys):
    with pytest.raises(SystemExit) if "--sensor" not in argv else contextlib.nullcontext() as raised:
        status = locus_main(["co2-bridge", *argv])
    if raised is not None and "--sensor" not in argv:
        status = raised.value.code
    err = capsys.readouterr().err.strip()
    assert status == 2
    assert len(err.splitlines()) == 1 and says in err and "Traceback" not in err, err


# --- a fake SBA-5 on a pseudo-terminal -------------------------------------------------------


class FakeSba5:
    """An SBA-5 on the master side of a pty, behind a udev-style symlink: after the set-up
    commands it warms up (``W,``), zeroes (``Z,i of n``), then answers each ``M``; it can
    send garbage, stop answering, and be unplugged (the pty closed) and plugged back (a new
    pty behind the same link)."""

    def __init__(self, link: Path, warm_records: int = 3, zero_steps: int = 4) -> None:
        self.link = link
        self.warm_records = warm_records
        self.zero_steps = zero_steps
        self.master: int | None = None
        self.received = bytearray()
        self.mute = False
        self.ppm = 500.96
        self.plug()

    def plug(self) -> None:
        master, slave = os.openpty()
        path = os.ttyname(slave)
        tty.setraw(slave)  # no echo before the bridge opens it: a real serial line does not echo
        os.close(slave)  # only the bridge holds the device open, as with a real one
        os.set_blocking(master, False)
        tmp = self.link.with_suffix(".new")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(path)
        tmp.replace(self.link)
        self.master = master
        self.stage = "idle"  # waits for the set-up
        self.received.clear()
        asyncio.get_running_loop().add_reader(master, self._readable)

    def unplug(self) -> None:
        asyncio.get_running_loop().remove_reader(self.master)
        os.close(self.master)
        self.master = None

    def send(self, text: str) -> None:
        if self.master is not None:
            os.write(self.master, text.encode() + b"\r\n")

    def _readable(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except OSError:  # the bridge closed its side (EIO): nothing to read
            return
        self.received += data
        if self.stage == "idle" and startup_commands() in self.received:
            self.stage = "starting"
            asyncio.get_running_loop().create_task(self._start_up())
        if self.stage == "measuring" and not self.mute:
            for _ in range(data.count(b"M")):
                self.send(f"M 50885 48094 {self.ppm:.2f} 55.0 0.0 0.0 829 55.0 55.0 00")

    async def _start_up(self) -> None:
        for i in range(self.warm_records):
            self.send(f"W,{40.0 + i:.1f}")
            await asyncio.sleep(0.05)
        self.send("@@ line noise \x07\x7f")
        for i in range(1, self.zero_steps + 1):
            self.send(f"Z,{i} of {self.zero_steps}")
            await asyncio.sleep(0.05)
        self.stage = "measuring"


async def _until(predicate, what: str, timeout_s: float = 20.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not predicate():
            await asyncio.sleep(0.01)
    del what


@pytest.mark.integration
def test_sba5_reader_on_a_pty_warms_zeroes_reads_and_survives_garbage_silence_and_unplugging(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="co2bridge")

    async def scenario() -> None:
        link = tmp_path / "ttysba5"
        fake = FakeSba5(link)
        reader = Sba5Reader(str(link), Sba5Machine(poll_s=0.05, silence_s=1.0))
        states: list[SensorState] = []
        readings: list[float] = []

        def on_state(state, detail):
            if not states or states[-1] != state:
                states.append(state)

        task = asyncio.create_task(reader.run(readings.append, on_state))
        try:
            await _until(lambda: len(readings) >= 3, "first readings")
            assert bytes(fake.received).startswith(b"!C2\rP1\rA2\rZ")
            assert states[:4] == [SensorState.NO_SENSOR, SensorState.WARMING, SensorState.ZEROING,
                                  SensorState.READY]
            assert readings[0] == pytest.approx(500.96)
            assert reader.parser.garbage >= 1
            # the sensor stops answering: NO_SENSOR, then readings again when it answers
            fake.mute = True
            await _until(lambda: states[-1] == SensorState.NO_SENSOR, "silence noticed")
            fake.mute, fake.ppm, fake.stage = False, 612.5, "measuring"
            await _until(lambda: readings[-1] == pytest.approx(612.5), "answers again")
            # unplugged: NO_SENSOR and a log line; plugged back (a new pty behind the link)
            n_before = len(readings)
            fake.unplug()
            await _until(lambda: states[-1] == SensorState.NO_SENSOR, "unplug noticed")
            fake.ppm = 433.0
            fake.plug()
            await _until(lambda: len(readings) > n_before and readings[-1] == pytest.approx(433.0), "replugged")
            assert reader.opens == 2
            assert bytes(fake.received).startswith(b"!C2\rP1\rA2\rZ")  # set up again
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            if fake.master is not None:
                fake.unplug()

    asyncio.run(scenario())
    text = caplog.text
    assert "lost" in text and "reconnected" in text


@pytest.mark.integration
def test_status_prints_what_a_fake_sba5_reads_and_sends_nothing(tmp_path):
    async def scenario() -> str:
        link = tmp_path / "ttysba5"
        fake = FakeSba5(link, warm_records=2, zero_steps=2)
        proc = await asyncio.create_subprocess_exec(
            LOCUS, "co2-bridge", "--sensor", f"sba5:{link}", "--status",
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        lines: list[str] = []
        try:
            async with asyncio.timeout(60):
                while not any("CO2" in ln and "ppm" in ln for ln in lines):
                    line = await proc.stdout.readline()
                    if not line:
                        break
                    lines.append(line.decode())
        finally:
            proc.terminate()
            await proc.wait()
            fake.unplug()
        return "".join(lines)

    out = asyncio.run(scenario())
    assert "CO2 sensor: warming up (40.0 C)" in out
    assert "CO2 sensor: zeroing (step 1 of 2)" in out
    assert "CO2   500.96 ppm" in out


# --- against our emulator over real sockets --------------------------------------------------


@pytest.mark.integration
def test_import_co2bridge_loads_neither_gcs_nor_the_emulator_nor_numpy():
    code = ("import sys, co2bridge, co2bridge.app, co2bridge.sensors, co2bridge.cli; "
            "print([m for m in sys.modules if m.split('.')[0] in ('gcs', 'mavlink_sim', 'missions', 'numpy')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.integration
def test_bridge_against_the_emulator_speaks_as_its_sysid_191_with_the_autopilots_clock(tmp_path):
    """The test is the Pi's mavlink-router: the emulator's vehicle (sysid 3) sends to one UDP
    socket here, which passes every frame to the bridge's udpin port and records what the
    bridge sends back."""
    router = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    router.bind(("127.0.0.1", 0))
    router.settimeout(0.2)
    bridge_port = free_udp_port()
    sim = subprocess.Popen([LOCUS, "sim", "--vehicles", "1", "--first-sysid", "3", "--speedup", "2",
                            "--quiet", "--gcs", f"udpout:127.0.0.1:{router.getsockname()[1]}"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    bridge = subprocess.Popen([LOCUS, "--log-level", "INFO", "co2-bridge", "--sensor", "virtual",
                               "--connect", f"udpin:127.0.0.1:{bridge_port}", "--rate", "5",
                               "--plume-offset=-20,0"],  # the vehicle, on the ground, 20 m downwind
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    parser_sim, parser_bridge = FrameParser(datagrams=True), FrameParser(datagrams=True)
    autopilot_ms: list[int] = []  # the emulator's time_boot_ms, in the order heard
    checked: list[tuple[int, int, int]] = []  # (autopilot ms before, bridge stamp, index)
    pending: list[tuple[int, int]] = []
    states, heartbeats = set(), []
    sim_addr = None
    try:
        deadline = time.monotonic() + 90
        while len(checked) < 10:
            assert time.monotonic() < deadline, "no CO2 from the bridge within 90 s"
            assert sim.poll() is None and bridge.poll() is None, f"a process ended: {bridge.poll()} {sim.poll()}"
            try:
                data, addr = router.recvfrom(65535)
            except TimeoutError:
                continue
            if addr[1] == bridge_port:
                if sim_addr is not None:
                    router.sendto(data, sim_addr)  # as a router does (the bridge asks for positions)
                for m in parser_bridge.feed(data)[0]:
                    assert (m.get_srcSystem(), m.get_srcComponent()) == (3, 191)
                    if m.get_type() == "HEARTBEAT":
                        heartbeats.append(m)
                    if co2_state(m) is not None:
                        states.add(co2_state(m))
                    if co2_ppm(m) is not None and autopilot_ms:
                        # Dragonfly's plume on its centreline 20 m downwind: q/(2 pi k d) exp(-u h^2/(4 k d))
                        assert co2_ppm(m) == pytest.approx(420 + 5000 / (80 * math.pi) * math.exp(-4 / 160), rel=1e-3)
                        pending.append((autopilot_ms[-1], m.time_boot_ms))
                continue
            sim_addr = addr
            router.sendto(data, ("127.0.0.1", bridge_port))
            for m in parser_sim.feed(data)[0]:
                if m.get_srcComponent() == 1 and hasattr(m, "time_boot_ms"):
                    autopilot_ms.append(m.time_boot_ms)
                    # each stamp lies between the autopilot's time before and after it
                    for before, stamp in pending:
                        # (the Pi's clock would be off by the emulator's whole start-up; the margin is for a
                        # busy machine delaying the frames between the three processes)
                        assert before - 1000 <= stamp <= m.time_boot_ms + 1000, (before, stamp, m.time_boot_ms)
                        checked.append((before, stamp, m.time_boot_ms))
                    pending.clear()
    finally:
        stop_process(bridge)
        stop_process(sim)
        router.close()
    assert SensorState.READY in states
    assert heartbeats and heartbeats[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    err = bridge.stderr.read().decode()
    assert "speaking as system 3 component 191" in err, err[-2000:]



@pytest.mark.integration
def test_the_drones_wiring_sba5_and_autopilot_both_on_serial_ports(tmp_path):
    """The real configuration: the SBA-5 on one pty, the autopilot's TELEM port on another
    (``--connect serial:...``). The fake autopilot (sysid 9) sends heartbeats and ATTITUDE
    with its clock; the bridge's readings come back on its serial port as 9/191 with that
    clock, after the sensor's warm-up and zeroing, and the state changes in words."""
    from co2bridge.app import run_bridge

    async def scenario() -> list:
        link = tmp_path / "ttysba5"
        fake = None
        master, slave = os.openpty()
        fc_path = os.ttyname(slave)
        tty.setraw(slave)  # the autopilot talks before the bridge opens the port: no echo
        os.close(slave)
        os.set_blocking(master, False)
        loop = asyncio.get_running_loop()
        fc = new_codec(9, 1)
        parser = FrameParser()
        heard: list = []
        boot0 = time.monotonic()

        def readable() -> None:
            try:
                data = os.read(master, 4096)
            except OSError:
                return
            heard.extend(parser.feed(data)[0])

        loop.add_reader(master, readable)

        async def autopilot() -> None:
            while True:
                boot_ms = int((time.monotonic() - boot0) * 1000) + 50_000
                os.write(master, pack(_heartbeat(), fc) + pack(
                    mavlink.MAVLink_attitude_message(boot_ms, 0, 0, 0, 0, 0, 0), fc))
                await asyncio.sleep(0.1)

        def readings() -> list:
            return [m for m in heard if co2_ppm(m) is not None]

        fc_task = asyncio.create_task(autopilot())
        bridge = asyncio.create_task(run_bridge(Sba5Reader(str(link)), f"serial:{fc_path}:921600",
                                                out=io.StringIO()))
        try:
            # the sensor is plugged in once the bridge speaks on the autopilot's port, so
            # every state change it goes through is on the wire
            await _until(lambda: any(m.get_type() == "NAMED_VALUE_INT" for m in heard), "the bridge's state", 30)
            fake = FakeSba5(link, warm_records=2, zero_steps=2)
            await _until(lambda: len(readings()) >= 3, "readings on the autopilot's port", 30)
        finally:
            bridge.cancel()
            fc_task.cancel()
            for t in (bridge, fc_task):
                with contextlib.suppress(asyncio.CancelledError):
                    await t
            loop.remove_reader(master)
            os.close(master)
            if fake is not None:
                fake.unplug()
        now_ms = int((time.monotonic() - boot0) * 1000) + 50_000
        for m in readings():
            assert 50_000 <= m.time_boot_ms <= now_ms
        return heard

    heard = asyncio.run(scenario())
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in heard} == {(9, 191)}
    texts = [m.text for m in heard if m.get_type() == "STATUSTEXT"]
    assert texts[0].startswith("CO2 sensor: no sensor")
    assert texts[1:] == ["CO2 sensor: warming up (40.0 C)", "CO2 sensor: zeroing (step 1 of 2)", "CO2 sensor: ready"]
    assert co2_ppm([m for m in heard if co2_ppm(m) is not None][0]) == pytest.approx(500.96)


@pytest.mark.integration
def test_status_with_the_virtual_sensor_over_tcp_prints_readings_with_the_autopilots_clock():
    """``--status`` against the emulator's SITL-style TCP port: the bridge asks for the
    position (its one request) and prints readings stamped with the autopilot's time."""
    from support.loopback import free_tcp_port_base

    port = free_tcp_port_base(1)
    sim = subprocess.Popen([LOCUS, "sim", "--vehicles", "1", "--first-sysid", "6", "--quiet", "--port-base", str(port)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    bridge = subprocess.Popen([LOCUS, "co2-bridge", "--sensor", "virtual", "--connect", f"tcp:127.0.0.1:{port}",
                               "--status", "--plume-offset=-20,0"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 60
        while sum("ppm" in ln for ln in lines) < 3:
            assert time.monotonic() < deadline and bridge.poll() is None, "".join(lines) + bridge.stderr.read()
            line = bridge.stdout.readline()  # the bridge prints at 2 Hz once it has a position
            if line:
                lines.append(line)
    finally:
        stop_process(bridge)
        stop_process(sim)
    out = "".join(lines)
    assert "autopilot: system 6" in out
    assert "CO2 sensor: ready (virtual plume)" in out
    assert "CO2   439.40 ppm  (autopilot " in out, out  # 420 + 5000/(80 pi) exp(-1/40)


@pytest.mark.integration
def test_a_udp_port_already_taken_is_one_line_and_exit_2():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        res = subprocess.run([LOCUS, "co2-bridge", "--sensor", "virtual", "--connect", f"udpin:127.0.0.1:{port}"],
                             capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and f"udpin:127.0.0.1:{port}" in err and "in use" in err, err


@pytest.mark.integration
def test_udpout_with_sysid_speaks_first_so_a_router_server_endpoint_learns_it():
    """``--connect udpout:...`` to a UDP server endpoint (mavlink-router ``Mode = Server``),
    played here by a socket that answers only an address it has heard from: the bridge's
    heartbeat comes first, then the autopilot's position and clock, then CO2 readings."""
    from co2bridge.app import run_bridge

    async def scenario() -> list:
        loop = asyncio.get_running_loop()
        server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        server.bind(("127.0.0.1", 0))
        server.setblocking(False)
        fc, parser = new_codec(4, 1), FrameParser(datagrams=True)
        heard: list = []
        sensor = VirtualSensor(PlumeSpec(source_en_m=(-20.0, 0.0)), rate_hz=10)
        bridge = asyncio.create_task(run_bridge(sensor, f"udpout:127.0.0.1:{server.getsockname()[1]}", sysid=4))
        t0 = time.monotonic()
        try:
            async with asyncio.timeout(30):
                while sum(co2_ppm(m) is not None for m in heard) < 3:
                    data, addr = await loop.sock_recvfrom(server, 65535)
                    heard += parser.feed(data)[0]
                    boot_ms = int((time.monotonic() - t0) * 1000) + 7_000
                    reply = pack(_heartbeat(), fc) + pack(mavlink.MAVLink_global_position_int_message(
                        boot_ms, 351950060, -1065961330, 1528000, 0, 0, 0, 0, 0), fc)
                    await loop.sock_sendto(server, reply, addr)
        finally:
            bridge.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await bridge
            server.close()
        return heard

    heard = asyncio.run(scenario())
    assert heard[0].get_type() == "HEARTBEAT" and (heard[0].get_srcSystem(), heard[0].get_srcComponent()) == (4, 191)
    readings = [m for m in heard if co2_ppm(m) is not None]
    assert all(m.time_boot_ms >= 7_000 for m in readings)
    assert co2_ppm(readings[-1]) == pytest.approx(420 + 5000 / (80 * math.pi) * math.exp(-1 / 40), rel=1e-4)
