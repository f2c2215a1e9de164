"""The tlog is stamped with the wall clock (UNIX microseconds), as MAVProxy, QGroundControl
and pymavlink stamp theirs, also in a flight at speed-up; the journal keeps the flight
clock, and the replay of the flight is back on it (heartbeat gaps in simulated seconds).

One emulated survey at speed-up 10, vehicle 1 failed at 30 s: its tlog spans about the
wall time it flew, not the simulated time; the replay finds the loss where the flight did."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from support.processes import ROOT

from gcs.journal import read_journal, tlog_time_scale
from gcs.replay import replay_file
from gcs.tlog import scan_tlog

pytestmark = pytest.mark.integration

SPEEDUP = 10.0


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("tlogtime") / "run"
    before = time.time()
    res = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", "--sim", "3", "--speedup", repr(SPEEDUP),
                          "--quiet", "--out", str(out), "--fail", "1@30", "--set", "mission.max_duration_s=60"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    after = time.time()
    assert res.returncode == 3, res.stderr[-600:]  # flown to its time limit
    return out, before, after


def test_the_tlog_spans_the_wall_time_of_a_flight_at_speed_up(flight):
    out, before, after = flight
    stamps = [s * 1e-6 for s, _, _ in scan_tlog(out / "flight.tlog")]
    assert before <= stamps[0] and stamps[-1] <= after  # UNIX wall time, inside the run
    span = stamps[-1] - stamps[0]
    summary = json.loads((out / "summary.json").read_text())
    flown_s = summary["duration_s"]  # the survey's own (simulated) seconds, >= 60
    assert flown_s >= 60.0
    # the survey alone lasted flown_s / (at most) 10 wall seconds; the log holds it all
    assert span >= flown_s / SPEEDUP * 0.95
    assert span <= after - before < flown_s  # far less than the simulated time
    # the journal keeps the flight clock and joins the two
    start = read_journal(out / "journal.jsonl").entries[0]
    assert start.speedup == SPEEDUP and before <= start.wall_unix_s <= after
    # the replay's rate: the vehicles' clocks against the stamps, the speed-up or less when
    # a busy machine slowed the emulator (the flight clock follows it)
    rate = tlog_time_scale(out / "flight.tlog")
    assert 1.5 < rate <= SPEEDUP * 1.02
    assert span * rate >= flown_s * 0.95  # on the flight clock the log holds the whole survey


def test_the_replay_of_a_sped_up_flight_is_on_its_flight_clock(flight):
    out, _, _ = flight
    rec, _ = replay_file(out / "flight.tlog")
    assert rec.time_scale == tlog_time_scale(out / "flight.tlog") > 1.5
    stamps = [s * 1e-6 for s, _, _ in scan_tlog(out / "flight.tlog")]
    assert rec.end_s == pytest.approx((stamps[-1] - stamps[0]) * rec.time_scale, rel=1e-6)
    # the failed root is LOST in the replay too (5 simulated s without a heartbeat: half a
    # wall second), about when the live flight declared it
    summary = json.loads((out / "summary.json").read_text())
    [live] = [x for x in summary["losses"] if x["sysid"] == 1]
    lost = [t for t, s in rec.losses if s == 1]
    assert len(lost) == 1
    offset = summary["log"]["mission_start_in_log_s"] if "mission_start_in_log_s" in summary.get("log", {}) \
        else summary["mission_start_in_log_s"]
    assert lost[0] == pytest.approx(live["t_s"] + offset, abs=2.0)
    # ... and the same tlog read on its stamps (as without the journal) would see it only
    # 5 wall seconds (up to 50 simulated) after its last heartbeat, if at all
    raw, _ = replay_file(out / "flight.tlog", time_scale=1.0)
    assert all(t * rec.time_scale > lost[0] + 20.0 for t, s in raw.losses if s == 1)
