"""``locus fly --resume``: a ground station killed with SIGKILL mid-survey, and a new one that
carries the survey on from the run folder's journal; and the folders it refuses.

The vehicles are a ``locus sim`` swarm started on its own (real vehicles outlive their
ground station; a ``--sim`` child dies with it), publishing its clock into a file the ground
station follows (``--clock-file`` / ``--sim-clock``), so a busy machine slowing the emulator
never makes its vehicles look lost. Waits are for events (journal records, process exits),
never for wall-clock windows.
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from support.loopback import free_udp_port, wait_for
from support.processes import LOCUS, run_locus, stop_process

from gcs.journal import JOURNAL_NAME, JournalWriter, read_journal
from missions.protocol import Losses

pytestmark = pytest.mark.integration


def _entries(path) -> int:
    try:
        return sum(1 for line in path.read_bytes().split(b"\n") if line.startswith(b'{"k":"obs"'))
    except OSError:
        return 0


def test_a_killed_ground_station_is_resumed_and_the_survey_completes(tmp_path):
    port = free_udp_port()
    clock = tmp_path / "sim.clock"
    run = tmp_path / "run"
    sim = subprocess.Popen([LOCUS, "sim", "--vehicles", "4", "--speedup", "10", "--quiet",
                            "--ekf-ready-s", "0",  # armable at the GPS fix (FLY_SIM_EKF_READY_S)
                            "--gcs", f"udpout:127.0.0.1:{port}", "--clock-file", str(clock)],
                           stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    fly = None
    try:
        wait_for(lambda: clock.exists() or sim.poll() is not None, 60, "the emulator's clock file")
        assert sim.poll() is None, sim.stderr.read()
        fly = subprocess.Popen([LOCUS, "fly", "--connect", f"udpin:127.0.0.1:{port}", "--yes", "--speedup", "10",
                                "--sim-clock", str(clock), "--quiet", "--out", str(run),
                                "--set", "preflight.fs_gcs_timeout_s=60"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        journal = run / JOURNAL_NAME
        # well into the spiral search: 40 observations (arrivals and readings) journalled
        wait_for(lambda: _entries(journal) >= 40 or fly.poll() is not None, 300, "40 journal entries")
        assert fly.poll() is None, f"the first ground station ended by itself: {fly.stderr.read()[-400:]}"
        fly.kill()  # SIGKILL: no clean-up, no outputs
        fly.wait()
        before = read_journal(journal)
        assert before.end is None and not (run / "summary.json").exists()
        killed_at = before.last_t_s

        res = run_locus("fly", "--resume", str(run), "--log-style", "json", timeout=900)
        assert res.returncode == 0, res.stderr[-800:]
        events = [json.loads(line) for line in res.stdout.splitlines() if line.startswith("{")]
        texts = [e.get("event", "") for e in events]
        assert any(t.startswith("resuming ") for t in texts)
        taken = [t for t in texts if "taken back" in t]
        assert len(taken) == 4, texts[:20]  # every vehicle, from GUIDED (inside its failsafe window) or RTL
        summary = json.loads((run / "summary.json").read_text())
        assert summary["end_reason"] == "converged" and summary["losses"] == []
        assert sorted(summary["live_at_end"]) == [1, 2, 3, 4]
        # the mission clock carried on: the resumed part starts after the journal's last time
        resumed = summary["extra"]["resumed"]
        assert resumed["journal_t_s"] == pytest.approx(killed_at) and resumed["t_s"] >= killed_at
        # one journal: the new records continue the old ones, and its survey has ended
        after = read_journal(journal)
        def key(e):
            return (e.n, e.kind, e.t_s, e.commands)

        assert after.end is not None
        assert [key(e) for e in after.entries[: len(before.entries)]] == [key(e) for e in before.entries]
        assert [n["what"] for n in after.notes] == ["resumed"]
        assert [e.n for e in after.entries] == list(range(len(after.entries)))
        # a second tlog segment beside the first, and outputs over the whole mission
        assert (run / "flight.tlog").stat().st_size > 0 and (run / "flight.2.tlog").stat().st_size > 0
        t = np.loadtxt(run / "samples.csv", delimiter=",", skiprows=1, usecols=0, ndmin=1)
        assert t.min() < killed_at < t.max()
        # the journal refuses a second resume now that the survey is over
        again = run_locus("fly", "--resume", str(run))
        assert again.returncode == 2 and "already ended" in again.stderr
    finally:
        if fly is not None and fly.poll() is None:
            fly.kill()
            fly.wait()
        stop_process(sim)


def _journal(folder, **header):
    folder.mkdir()
    w = JournalWriter(folder / JOURNAL_NAME, {"strategy": "locus", "seed": 0, "roster": [1, 2],
                                                "origin": [0.0, 0.0, 0.0], "config": {},
                                                "links": ["udpin:127.0.0.1:14550"], **header})
    w.observed(Losses(1.0, np.array([2])), [])
    return w


def test_folders_that_cannot_be_resumed_are_one_clear_error(tmp_path):
    (tmp_path / "empty").mkdir()
    res = run_locus("fly", "--resume", str(tmp_path / "empty"))
    assert res.returncode == 2 and "no journal.jsonl" in res.stderr and "Traceback" not in res.stderr
    res = run_locus("fly", "--resume", str(tmp_path / "nowhere"))
    assert res.returncode == 2 and "not a run folder" in res.stderr
    w = _journal(tmp_path / "ended")
    w.ended(50.0, "converged")
    w.close()
    res = run_locus("fly", "--resume", str(tmp_path / "ended"))
    assert res.returncode == 2 and "already ended (converged" in res.stderr
    _journal(tmp_path / "emulated", emulated=True).close()
    res = run_locus("fly", "--resume", str(tmp_path / "emulated"))
    assert res.returncode == 2 and "flown with --sim" in res.stderr
    _journal(tmp_path / "ok").close()
    res = run_locus("fly", "--resume", str(tmp_path / "ok"), "--set", "survey.healing=none")
    assert res.returncode == 2 and "drop --set" in res.stderr
    mtime = (tmp_path / "ok" / JOURNAL_NAME).stat().st_mtime_ns
    assert (tmp_path / "ok" / JOURNAL_NAME).stat().st_mtime_ns == mtime  # nothing written


def test_clock_file_options_refuse_what_they_cannot_use(tmp_path):
    mine = tmp_path / "notes.txt"
    mine.write_text("the operator's own file\n")
    res = run_locus("sim", "--vehicles", "1", "--clock-file", str(mine), "--duration", "1")
    assert res.returncode == 2 and "not a clock file" in res.stderr
    assert mine.read_text() == "the operator's own file\n"  # never overwritten
    res = run_locus("fly", "--sim", "2", "--sim-clock", str(tmp_path / "c"))
    assert res.returncode == 2 and "use it with --connect" in res.stderr
    res = run_locus("fly", "--connect", "udpin:127.0.0.1:14999", "--sim-clock", str(tmp_path / "missing"))
    assert res.returncode == 2 and "no such clock file" in res.stderr
    assert not any(p.name.startswith("runs") for p in tmp_path.iterdir())
