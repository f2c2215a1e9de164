"""One mission clock in replay: a flight of ours is replayed on its mission time (the journal's
start, else the run summary's), any other log on its first record; the terminal, the replay
dashboard's clock, scrubber and events all say which, with UTC."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from gcs.replay_clock import LOG_START, MISSION_START, replay_origin

LOCUS = Path(sys.executable).with_name("locus")
LOG_T0 = 1_797_000_000.0  # the log's first stamp (wall clock)


def _journal(folder: Path, **start) -> None:
    """A journal beside ``folder/flight.tlog`` with a header and its start record."""
    lines = [{"k": "header", "version": 1, "strategy": "locus", "seed": 1, "roster": [1, 2],
              "origin": [35.0, -106.0, 1500.0], "config": {}},
             {"k": "start", "n": 0, "t_s": 0.0, "cmds": [], **start}]
    (folder / "journal.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))


def _rec(scale: float = 1.0, start: float | None = LOG_T0):
    return SimpleNamespace(start_unix_s=start, time_scale=scale)


@pytest.mark.unit
def test_a_journal_puts_the_origin_at_the_mission_start_on_the_wall_clock(tmp_path):
    # a flight at speed-up 20: the tlog is stamped with the wall clock, replayed at 20x
    _journal(tmp_path, unix_s=LOG_T0 + 300.0, wall_unix_s=LOG_T0 + 2.5, speedup=20.0)
    o = replay_origin(tmp_path / "flight.tlog", _rec(scale=20.0))
    assert (o.label, o.source) == (MISSION_START, "journal") and o.is_mission
    assert o.offset_s == pytest.approx(50.0)  # 2.5 wall seconds into the log, 20x
    assert o.unix_s == pytest.approx(LOG_T0 + 2.5)  # the UTC the live flight printed
    assert o.shown(50.0) == pytest.approx(0.0) and o.shown(0.0) == pytest.approx(-50.0)
    assert o.log_time(o.shown(73.25)) == pytest.approx(73.25)
    assert o.utc_of(70.0) == pytest.approx(LOG_T0 + 3.5)  # 20 s of mission later = 1 s of wall
    assert "journal" in o.describe()


@pytest.mark.unit
def test_an_older_journal_is_on_the_flight_clock(tmp_path):
    _journal(tmp_path, unix_s=LOG_T0 + 7.0)  # no wall_unix_s: the tlog was stamped on the flight clock
    o = replay_origin(tmp_path / "flight.tlog", _rec())
    assert o.source == "journal" and o.offset_s == pytest.approx(7.0) and o.unix_s == pytest.approx(LOG_T0 + 7.0)


@pytest.mark.unit
def test_without_a_journal_the_run_summary_gives_the_mission_start(tmp_path):
    o = replay_origin(tmp_path / "flight.tlog", _rec(scale=4.0), {"started_unix_s": LOG_T0 + 3.0})
    assert (o.label, o.source) == (MISSION_START, "summary.json")
    assert o.offset_s == pytest.approx(12.0) and o.unix_s == pytest.approx(LOG_T0 + 3.0)


@pytest.mark.unit
def test_a_foreign_log_counts_from_its_first_record(tmp_path):
    for folder, truth in ((tmp_path, None), (tmp_path, {"started_unix_s": 0})):
        o = replay_origin(folder / "qgc.tlog", _rec(), truth)
        assert (o.label, o.source, o.offset_s, o.unix_s) == (LOG_START, "log", 0.0, LOG_T0)
        assert not o.is_mission and "not a LoCUS flight" in o.describe()
    (tmp_path / "journal.jsonl").write_text("not a journal\n")  # a damaged journal is not trusted
    assert replay_origin(tmp_path / "x.tlog", _rec()).label == LOG_START
    assert replay_origin(tmp_path / "x.tlog", _rec(start=None)).unix_s is None  # an empty log


@pytest.mark.unit
def test_the_replay_dashboard_shows_and_seeks_on_the_chosen_clock(tmp_path):
    import numpy as np

    from gcs.dashboard.replay_source import ReplaySource
    from gcs.replay import Reconstruction

    class Wall:
        t = 100.0

        def __call__(self):
            return self.t

    rec = Reconstruction(start_unix_s=LOG_T0, end_s=120.0, time_scale=20.0)
    _journal(tmp_path, unix_s=LOG_T0 + 300.0, wall_unix_s=LOG_T0 + 2.5, speedup=20.0)
    origin = replay_origin(tmp_path / "flight.tlog", rec)
    src = ReplaySource(rec, None, np.empty((0, 9)), np.empty((0, 9)), [], [], clock=Wall(), origin=origin)
    clock = src.static()["clock"]
    assert clock["label"] == MISSION_START and clock["start_s"] == -50.0 and clock["end_s"] == 70.0
    snap = src.snapshot()
    assert snap["t_s"] == -50.0 and snap["replay"]["start_s"] == -50.0 and snap["replay"]["end_s"] == 70.0
    assert snap["unix_s"] == pytest.approx(LOG_T0)
    import asyncio

    assert asyncio.run(src.act("seek", {"t_s": 10.0}))["text"] == "at 10.0 s"  # mission seconds
    snap = src.snapshot()
    assert snap["t_s"] == 10.0 and snap["replay"]["t_s"] == 10.0
    assert snap["unix_s"] == pytest.approx(LOG_T0 + 3.0)  # 60 log s at 20x = 3 wall s
    assert [e["t_s"] for e in src.events()] == []  # "end of the log" comes at its end
    asyncio.run(src.act("seek", {"t_s": 1e9}))
    src.snapshot()
    assert [(e["t_s"], e["kind"]) for e in src.events()] == [(70.0, "done")]
    plain = ReplaySource(rec, None, np.empty((0, 9)), np.empty((0, 9)), [], [], clock=Wall())
    assert plain.static()["clock"]["label"] == LOG_START and plain.snapshot()["t_s"] == 0.0


@pytest.mark.integration
def test_a_replayed_run_folder_counts_from_the_journals_mission_start(tmp_path):
    """A real short emulated flight: its replay (the terminal and the dashboard's events) gives
    the journal's mission times, not the log's."""
    from support.processes import fly_short_survey

    from gcs.cli.replay import dashboard_source
    from gcs.flightdata import from_log, read_run_truth
    from gcs.journal import read_journal
    from gcs.replay import replay_segments

    tlog = fly_short_survey(tmp_path / "run")
    journal = read_journal(tlog.parent / "journal.jsonl")
    loss_t = next(e.t_s for e in journal.entries if e.kind == "obs" and type(e.obs).__name__ == "Losses")
    segments, stats = replay_segments(tlog)
    truth = read_run_truth(tlog)
    data = from_log(segments[0].rec, stats, path=tlog, run=truth, fit=False)
    src = dashboard_source(tlog, segments[0].rec, data, truth)
    assert src.static()["clock"]["label"] == MISSION_START and src.static()["clock"]["start_s"] < 0
    src._set_time(src.duration_s)
    src.snapshot()
    events = src.events()
    heir = [e["t_s"] for e in events if e["kind"] == "heir"]
    assert heir and heir[0] == pytest.approx(loss_t, abs=0.01)  # the strategy's answer to the loss
    healed = [e["t_s"] for e in events if e["kind"] == "healed"]
    heal_end = data.heals[0]["end_s"] - data.summary["mission_start_s"]
    assert healed and healed[0] == pytest.approx(heal_end, abs=0.01)
    # the arrival that ended the heal is a journal record at that mission time
    assert any(abs(e.t_s - healed[0]) < 0.01 for e in journal.entries)
    lost = [e["t_s"] for e in events if e["kind"] == "loss"]
    assert lost == [pytest.approx(loss_t, abs=0.01)]  # the flight's own loss, from its journal
    takeoff = [e["t_s"] for e in events if e["kind"] == "takeoff"]
    assert takeoff and all(0.0 <= t < 10.0 for t in takeoff)  # armed just after the mission start
    # the terminal, given the run folder itself
    res = subprocess.run([str(LOCUS), "replay", str(tlog.parent), "--no-fit", "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    second = res.stdout.splitlines()[1]
    assert re.fullmatch(r"  t = seconds since mission start \(UTC \d{4}-\d\d-\d\d \d\d:\d\d:\d\d\), from the "
                        r"flight's journal; the log's first record is at t = -[0-9.]+ s", second), second
    m = re.search(r"losses \(the flight's, from its journal\): 1 at (-?[0-9.]+) s", res.stdout)
    assert m and float(m[1]) == pytest.approx(loss_t, abs=0.06), res.stdout
    link = re.search(r"link losses in the log: 1 at (-?[0-9.]+) s", res.stdout)  # the replay's judgement
    assert link and float(link[1]) == pytest.approx(loss_t, abs=1.5), res.stdout


@pytest.mark.integration
def test_a_foreign_log_is_replayed_from_its_first_record(tmp_path):
    logs = sorted(Path("/work/shared/data/tlogs").glob("*.tlog"))
    if not logs:
        pytest.skip("no foreign tlog at /work/shared/data/tlogs")
    small = min(logs, key=lambda p: p.stat().st_size)
    res = subprocess.run([str(LOCUS), "replay", str(small), "--no-fit", "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    second = res.stdout.splitlines()[1]
    assert second.startswith("  t = seconds since the log's first record (UTC ")
    assert second.endswith("(no mission start known: no flight journal or run summary beside the log)")
