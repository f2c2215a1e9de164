"""The ground station on a busy machine: clocks that follow the emulator, a watchdog that
reads what is waiting before it declares a loss, start-up in real seconds from a readiness
handshake, and an emulator child that dies with its parent.

The flight tests here do not depend on how fast the machine is: they wait for events, and
their time limits are hang guards, never the thing tested.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest
from support.fakes import run, until
from support.loopback import free_udp_port
from support.processes import LOCUS, run_locus

from gcs.cli.emulator import SimSetup
from gcs.clock import FollowingClock, ScaledClock, wait_future
from gcs.config import load_config
from gcs.fleet import Fleet, LinkState
from gcs.link import Link
from gcs.session import FlightError, run_flight
from mavlink_sim import wire
from mavlink_sim.clockshare import ClockPublisher, ClockReader, new_clock_file

M = wire.mavlink


# ---------------------------------------------------------------- the following clock
class Source:
    """A sample source the test sets by hand: (sim_s, mono_s) or None."""

    def __init__(self):
        self.sample = None

    def __call__(self):
        return self.sample


@pytest.mark.unit
def test_following_clock_stops_when_its_emulator_stops():
    src = Source()
    clock = FollowingClock(10.0, src, max_lead_s=0.5)
    assert clock.now() == 0.0  # nothing published yet: time has not started
    src.sample = (100.0, time.monotonic() - 60.0)  # published a minute ago, nothing since
    assert clock.now() == pytest.approx(100.5)  # ran on for max_lead_s, then stopped
    assert clock.now() == pytest.approx(100.5)


@pytest.mark.unit
def test_following_clock_runs_on_between_samples_and_never_goes_back():
    src = Source()
    clock = FollowingClock(10.0, src, max_lead_s=0.5)
    src.sample = (50.0, time.monotonic())
    t1 = clock.now()
    assert 50.0 <= t1 <= 50.5
    src.sample = (49.0, time.monotonic())  # an older time: the clock does not go back
    assert clock.now() >= t1


@pytest.mark.unit
def test_a_released_following_clock_runs_freely():
    src = Source()
    clock = FollowingClock(100.0, src, max_lead_s=0.5)
    src.sample = (10.0, time.monotonic() - 60.0)
    assert clock.now() == pytest.approx(10.5)
    clock.release()  # the emulator is gone: vehicles must still time out
    time.sleep(0.05)
    assert clock.now() >= 10.5 + 0.05 * 100.0 * 0.9


@pytest.mark.unit
def test_wait_future_counts_clock_seconds_not_wall_seconds():
    src = Source()
    clock = FollowingClock(10.0, src, max_lead_s=0.5)

    async def main():
        src.sample = (0.0, time.monotonic() - 60.0)  # a stalled emulator: clock stuck at 0.5
        fut = asyncio.get_running_loop().create_future()
        waiter = asyncio.ensure_future(wait_future(clock, fut, 1.0))
        await asyncio.sleep(0.3)  # 3 s at speed-up 10 on a scaled clock; 0 s here
        assert not waiter.done()
        src.sample = (5.0, time.monotonic())  # the emulator moves on: the wait ends
        return await asyncio.wait_for(waiter, 5.0)

    assert run(main()) is False


@pytest.mark.unit
def test_clock_file_round_trip_between_writer_and_reader():
    fd = new_clock_file()
    try:
        reader = ClockReader(fd)
        assert reader() is None
        pub = ClockPublisher(fd)
        pub.publish(12.5, 1000.0)
        assert reader() == (12.5, 1000.0)
        pub.publish(12.52, 1000.002)
        assert reader() == (12.52, 1000.002)
        pub.close()
        reader.close()
    finally:
        os.close(fd)


# ---------------------------------------------------------------- the watchdog
def _burst_sender(port: int, stop: threading.Event, sysids=(1, 2, 3)) -> None:
    """Heartbeats at 1 Hz (simulated, speed-up 10) behind bursts of position messages,
    as a swarm's streams arrive."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    codecs = {s: wire.new_codec(s, wire.COMPONENT_AUTOPILOT) for s in sysids}
    try:
        while not stop.is_set():
            for codec in codecs.values():
                for _ in range(30):
                    pos = M.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0)
                    sock.sendto(wire.pack(pos, codec), ("127.0.0.1", port))
                hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                 0, 0, M.MAV_STATE_ACTIVE, 3)
                sock.sendto(wire.pack(hb, codec), ("127.0.0.1", port))
            time.sleep(0.05)
    finally:
        sock.close()


@pytest.mark.integration
def test_a_stalled_ground_station_does_not_declare_live_vehicles_lost():
    """The ground station's loop is blocked for longer than the LOST threshold while the
    vehicles keep sending: when it runs again, the heartbeats are in its socket, and it
    must read them before it judges any vehicle."""

    async def main():
        port = free_udp_port()
        clock = ScaledClock(10.0)  # LOST after 5 simulated s = 0.5 wall s
        fleet = Fleet(clock, streams={}, passive=True)
        link = Link(f"udpin:127.0.0.1:{port}", clock, fleet.on_message)
        await link.open()
        fleet.add_link(link)
        changes = []
        fleet.on_link_state.append(lambda v, state: changes.append((v.sysid, state)))
        stop = threading.Event()
        sender = threading.Thread(target=_burst_sender, args=(port, stop), daemon=True)
        sender.start()
        task = asyncio.ensure_future(fleet.run())
        try:
            await until(lambda: len(fleet.vehicles) == 3, 20, "three vehicles")
            for _ in range(3):
                time.sleep(1.5)  # the whole loop stalls: 15 simulated seconds, 3 x LOST
                await asyncio.sleep(0.5)
        finally:
            stop.set()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            await fleet.close()
        return changes

    changes = run(main(), timeout_s=60)
    assert [c for c in changes if c[1] is LinkState.LOST] == []


# ---------------------------------------------------------------- start-up
def _cfg(**over):
    return load_config(None, {"mission.max_duration_s": 60, **over})


@pytest.mark.integration
def test_an_emulator_that_rejects_its_arguments_stops_the_flight_at_once_with_its_own_words(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    sim = SimSetup(vehicles=2, params=["NO_SUCH_PARAM=1"])
    cfg = _cfg(**{"mission.discover_timeout_s": 3600})  # discovery is never what ends it

    async def main():
        with pytest.raises(FlightError) as err:
            await run_flight(cfg, out_dir=out, sim=sim)
        return str(err.value)

    text = run(main(), timeout_s=300)  # a hang guard, far below the discovery timeout
    assert "emulator exited (status 2)" in text
    assert "unknown parameter NO_SUCH_PARAM" in text


@pytest.mark.integration
@pytest.mark.parametrize("args, message", [
    (["--source", "nan,0"], "--source"),
    (["--source", "inf,0"], "--source"),
    (["--source", "1e9,0"], "at most 10 km"),
    (["--wind-from", "nan"], "--wind-from"),
    (["--fail", "1@inf"], "is not a time"),
    (["--seed", "-1"], "seed must be >= 0"),
])
def test_fly_validates_what_it_passes_to_the_emulator(args, message, tmp_path):
    res = run_locus("fly", "--sim", "2", *args, "--out", str(tmp_path / "run"))
    assert res.returncode == 2, res.stderr
    assert message in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.integration
def test_a_bad_link_url_leaves_no_run_folder(tmp_path):
    res = subprocess.run([LOCUS, "fly", "--connect", "bogus://1"], capture_output=True, text=True,
                         timeout=60, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert "bogus://1" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


@pytest.mark.integration
def test_an_unreachable_link_leaves_no_empty_run_folder(tmp_path):
    res = run_locus("fly", "--connect", "tcp:127.0.0.1:1", "--yes", "--out", str(tmp_path / "run"))
    assert res.returncode == 1
    assert not (tmp_path / "run").exists()


@pytest.mark.integration
def test_discovery_waits_real_seconds_and_says_so(tmp_path):
    """At speed-up 10 a 3 s discovery timeout is still 3 s of real time."""
    port = free_udp_port()
    t0 = time.monotonic()
    res = run_locus("fly", "--connect", f"udpin:127.0.0.1:{port}", "--yes", "--speedup", "10",
                    "--set", "mission.discover_timeout_s=3", "--out", str(tmp_path / "run"), timeout=120)
    took = time.monotonic() - t0
    assert res.returncode == 1
    assert f"no vehicle heard in 3 s of real time on udpin:127.0.0.1:{port}" in res.stderr
    assert took >= 3.0  # a lower bound: a busy machine only makes it longer


# ---------------------------------------------------------------- nothing left behind
def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; only its parent's reaping is pending


@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the child")
def test_kill_9_of_fly_takes_its_emulator_with_it(tmp_path):
    proc = subprocess.Popen([LOCUS, "fly", "--sim", "2", "--quiet", "--out", str(tmp_path / "run")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120  # hang guard: the child starts in seconds
        emulator = []
        while not emulator and time.monotonic() < deadline and proc.poll() is None:
            emulator = [c for c in _children(proc.pid)
                        if b"sim" in Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")]
            time.sleep(0.1)
        assert emulator, "the emulator child never started"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 30
        while _alive(emulator[0]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(emulator[0]), "the emulator outlived locus fly"
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.integration
@pytest.mark.parametrize("make, message", [
    (lambda d: str(d), "is a directory"),
    (lambda d: str(d / "no" / "such" / "stats.json"), "does not exist"),
    (lambda d: (d / "mine.json").write_text("keep") and str(d / "mine.json"), "already exists"),
])
def test_sim_checks_its_stats_file_before_it_runs(make, message, tmp_path):
    path = make(tmp_path)
    res = run_locus("sim", "--vehicles", "1", "--duration", "100000", "--stats-json", path, timeout=60)
    assert res.returncode == 2, res.stderr
    assert message in res.stderr and "Traceback" not in res.stderr
    if path.endswith("mine.json"):
        assert Path(path).read_text() == "keep"


# ---------------------------------------------------------------- what counts as heard
class ManualClock:
    speedup = 1.0

    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def unix_s(self) -> float:
        return 1.7e9 + self.t


def _frame(codec, msg):
    parser = wire.new_codec(0, 0)
    return parser.parse_buffer(wire.pack(msg, codec))[0]


@pytest.mark.unit
def test_any_frame_from_the_autopilot_keeps_a_vehicle_connected_but_a_companion_s_do_not():
    clock = ManualClock()
    fleet = Fleet(clock, streams={}, passive=True)
    link = Link("udpin:127.0.0.1:9", clock, fleet.on_message)
    link.peers[7] = ("127.0.0.1", 5000)
    changes = []
    fleet.on_link_state.append(lambda v, state: changes.append((round(clock.t, 1), state)))
    autopilot = wire.new_codec(7, wire.COMPONENT_AUTOPILOT)
    companion = wire.new_codec(7, 191)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
    fleet.on_message(link, _frame(autopilot, hb))  # discovered
    pos = M.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0)
    co2 = M.MAVLink_named_value_float_message(0, b"CO2", 500.0)
    for _ in range(100):  # 10 s of position frames, no heartbeat at all
        clock.t += 0.1
        fleet.on_message(link, _frame(autopilot, pos))
        fleet.check_links()
    assert changes == []
    for _ in range(60):  # 6 s of the companion computer's CO2 only
        clock.t += 0.1
        fleet.on_message(link, _frame(companion, co2))
        fleet.check_links()
    assert [s for _, s in changes] == [LinkState.STALE, LinkState.LOST]
    assert changes[-1][0] == pytest.approx(15.0, abs=0.11)  # 5 s after the last autopilot frame
