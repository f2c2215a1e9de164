"""Replay of our own flights reads heals, heirs and rebalances from the mission journal
(what the strategy decided); other logs keep the guided-target heuristic.

Two vehicles fail in one batch (the root and another), the case the heuristic got wrong:
the replay must name the same heir and rebalances, to the same slots, as the live flight
announced, and attribute each to the loss whose slot it fills.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import pytest
from support.processes import ROOT, run_locus

pytestmark = pytest.mark.integration


ATTEMPTS = 3


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    # Vehicles 1 and 3 stop at the same moment, but the ground station reports the losses
    # its link monitor saw since the last step: on a busy machine a step can fall between
    # the two heartbeat deadlines and split them ("lost: 1", then "lost: 3"). The scenario
    # needs them in one batch, so the flight is flown again (a new folder) when it split.
    losses = []
    for _ in range(ATTEMPTS):
        out = tmp_path_factory.mktemp("journal") / "run"
        res = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", "--sim", "7", "--speedup", "20",
                              "--fail", "1,3@40", "--set", "mission.max_duration_s=150",
                              "--log-style", "json", "--out", str(out)],
                             cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert res.returncode in (0, 3), res.stderr[-600:]
        events = [json.loads(line)["event"] for line in res.stdout.splitlines()
                  if line.startswith('{"t_s"')]
        losses.append([e for e in events if e.startswith("lost: ")])
        if any(e.startswith("lost: 1, 3") for e in events):
            return out, events
    pytest.fail(f"vehicles 1 and 3 were never lost in one batch in {ATTEMPTS} flights: {losses}")


def _announced(events):
    """(sysid, reason, slot) of every slot change the live flight announced."""
    out = []
    for e in events:
        if m := re.match(r"heir (\d+) dispatched to slot (\d+)", e):
            out.append((int(m[1]), "heir", int(m[2])))
        elif m := re.match(r"rebalance: vehicle (\d+) to slot (\d+)", e):
            out.append((int(m[1]), "rebalance", int(m[2])))
        elif m := re.match(r"re-insertion: vehicle (\d+) joins slot (\d+)", e):
            out.append((int(m[1]), "insert", int(m[2])))
    return out


def test_the_replay_names_the_moves_the_strategy_made(flight):
    run, events = flight
    assert any(e.startswith("lost: 1, 3") for e in events), events
    live = _announced(events)
    assert live and live[0][1] == "heir" and live[0][2] == 0  # the root's slot, first
    res = run_locus("replay", str(run / "flight.tlog"), "--json", "--no-fit", timeout=300)
    assert res.returncode == 0, res.stderr[-600:]
    summary = json.loads(res.stdout)
    assert summary["heals_from"] == "journal"
    moves = summary["heir_moves"]
    assert [(m["sysid"], m["reason"], m["to_slot"]) for m in moves] == live
    # the heir fills the root's slot: it answers the loss of 1, not the latest loss of the batch
    assert moves[0]["loss"]["sysid"] == 1
    by_loss = {h["loss"]["sysid"]: [m["sysid"] for m in h["moves"]] for h in summary["heals"]}
    assert set(by_loss) == {1, 3} and sorted(sum(by_loss.values(), [])) == sorted(m[0] for m in live)
    assert moves[0]["sysid"] in by_loss[1]
    text = run_locus("replay", str(run / "flight.tlog"), "--no-fit", timeout=300).stdout
    assert "heals from the flight journal" in text and f"{moves[0]['sysid']} (heir)" in text


def test_a_log_without_its_journal_falls_back_on_the_guided_targets(flight, tmp_path):
    run, _ = flight
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(run / "flight.tlog", alone / "flight.tlog")
    res = run_locus("replay", str(alone / "flight.tlog"), "--json", "--no-fit", timeout=300)
    assert res.returncode == 0, res.stderr[-600:]
    summary = json.loads(res.stdout)
    assert summary["heals_from"] == "guided targets"
    assert all("reason" not in m for m in summary["heir_moves"])
