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
