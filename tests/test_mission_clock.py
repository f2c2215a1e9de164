"""One mission clock: `locus fly --sim` takes --fail times, prints event times and writes the
summary's times all from the mission start, and says so (with the UTC time) in the event log
and the summary."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

LOCUS = Path(sys.executable).with_name("locus")
FAIL_AT_S = 12.0
LOST_S = 5.0  # links.lost_s's default


@pytest.mark.integration
def test_fail_times_events_and_summary_count_from_the_mission_start(tmp_path):
    out = tmp_path / "run"
    res = subprocess.run([str(LOCUS), "fly", "--sim", "3", "--speedup", "20", "--log-style", "json",
                          "--out", str(out), "--fail", f"3@{FAIL_AT_S:g}",
                          "--set", "mission.max_duration_s=40"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 3, res.stderr
    events = [json.loads(line) for line in res.stdout.splitlines() if line.strip()]
    start = [e for e in events if e["event"].startswith("mission start: ")]
    assert len(start) == 1 and start[0]["t_s"] == pytest.approx(0.0, abs=0.5)
    assert re.fullmatch(r"mission start: t = seconds since mission start \(UTC \d{4}-\d\d-\d\d "
                        r"\d\d:\d\d:\d\d\)", start[0]["event"])
    # the vehicle stops at FAIL_AT_S mission seconds; its last heartbeat came at most 1 s
    # before, and it is LOST lost_s after that: in mission time, not the emulator's
    lost = [e["t_s"] for e in events if e["event"] == "vehicle 3 link LOST"]
    assert lost, [e["event"] for e in events]
    assert FAIL_AT_S + LOST_S - 1.5 <= lost[0] <= FAIL_AT_S + LOST_S + 1.5
    summary = json.loads((out / "summary.json").read_text())
    assert summary["time_origin"] == "mission start"
    assert [(round(x["t_s"]), x["sysid"]) for x in summary["losses"]] == [(round(lost[0]), 3)]
    text = events[-1]["text"]
    assert text.splitlines()[0].startswith("t = seconds since mission start (UTC ")
    # the replay counts from the same mission start (its journal says when), and says so
    rep = subprocess.run([str(LOCUS), "replay", str(out / "flight.tlog"), "--no-fit"],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    second = rep.stdout.splitlines()[1]
    assert re.fullmatch(r"  t = seconds since mission start \(UTC [0-9: -]+\), from the flight's journal; "
                        r"the log's first record is at t = -[0-9.]+ s", second), second
    loss = re.search(r"losses \(the flight's, from its journal\): 3 at ([0-9.]+) s", rep.stdout)
    assert loss, rep.stdout
    assert float(loss[1]) == pytest.approx(lost[0], abs=0.5)  # the same moment as the flight's


@pytest.mark.unit
def test_held_faults_count_from_the_origin():
    from gcs.cli.sim import shifted
    from mavlink_sim.swarm import Fault

    faults = shifted([Fault("kill", 3, 12.0), Fault("impair", 2, None, drop_pct=5.0)], 37.5)
    assert [(f.kind, f.sysid, f.at_s) for f in faults] == [("kill", 3, 49.5), ("impair", 2, 37.5)]
    assert faults[1].drop_pct == 5.0


@pytest.mark.integration
def test_sim_holds_its_faults_until_the_origin_line():
    import time

    from pymavlink import mavutil
    from support.loopback import free_udp_port

    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    proc = subprocess.Popen([str(LOCUS), "sim", "--vehicles", "2", "--speedup", "5", "--duration", "20",
                             "--quiet", "--gcs", f"udpout:127.0.0.1:{port}", "--faults-from-stdin",
                             "--faults-at-origin", "--fail", "2@3"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    last_boot_ms = {1: 0, 2: 0}
    sent = False
    try:
        end = time.monotonic() + 40
        while proc.poll() is None and time.monotonic() < end:
            n = gcs.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.2)
            if n is not None:
                last_boot_ms[n.get_srcSystem()] = max(last_boot_ms[n.get_srcSystem()], n.time_boot_ms)
            if not sent and last_boot_ms[1] >= 1000:  # the swarm runs: the mission "starts" at 6 s
                proc.stdin.write("origin 6\n")
                proc.stdin.flush()
                sent = True
        proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        gcs.close()
    assert sent and proc.returncode == 0
    assert last_boot_ms[1] >= 15_000
    assert 8_000 <= last_boot_ms[2] < 9_000  # 6 + 3 s, not 3 s


@pytest.mark.integration
def test_faults_at_origin_needs_the_fault_pipe():
    res = subprocess.run([str(LOCUS), "sim", "--faults-at-origin", "--fail", "1@3", "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "locus sim: error: --faults-at-origin waits for 'origin T' on standard input: add --faults-from-stdin"]
