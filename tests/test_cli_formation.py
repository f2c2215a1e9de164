"""`locus formation`: text and JSON output, plots, and one-line errors for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.cli import main

LOCUS = Path(sys.executable).with_name("locus")


def run_locus(*args: str) -> subprocess.CompletedProcess:
    """Run the installed console script, as a user would."""
    return subprocess.run([str(LOCUS), *args], capture_output=True, text=True, timeout=120)


def run_json(capsys, *args: str) -> dict:
    assert main(["formation", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.unit
def test_json_document_has_slots_drones_and_failure_groups(capsys):
    doc = run_json(capsys, "--drones", "20", "--r-min", "3", "--r-max", "3",
                   "--fail", "1", "--fail", "4,8")
    assert [lv["slots"] for lv in doc["levels"]] == [1, 4, 12, 18]
    assert len(doc["slots"]) == 35
    assert doc["slots"][1] == {"slot": 1, "level": 1, "x_m": 3.0, "y_m": 0.0, "parent_slot": 0}
    drones = {d["sysid"]: d for d in doc["drones"]}  # named by MAVLink system id, 1..N
    assert sorted(drones) == list(range(1, 21))
    assert drones[1] == {"sysid": 1, "slot": 0, "level": 0, "parent": None,
                         "children": [2, 3, 4, 5], "heir": 8}
    first, second = doc["failures"]
    assert first["failed"] == [1]
    assert [(m["sysid"], m["from_slot"], m["to_slot"], m["reason"]) for m in first["moves"]] == [
        (8, 7, 0, "heir"), (20, 19, 7, "rebalance")]
    assert first["moves"][0]["path_m"] == pytest.approx(6.0 + 2 * 3.0)
    assert {d["sysid"] for d in first["drones"]} == set(range(1, 21)) - {1}
    assert second["failed"] == [4, 8]
    assert {d["sysid"] for d in second["drones"]} == set(range(1, 21)) - {1, 4, 8}
    assert second["balanced"] is True
    assert {d["sysid"]: d["slot"] for d in second["drones"]}[20] == 0  # the root's new heir
    assert doc["longest_link"]["parent"] in drones and doc["longest_link"]["child"] in drones


@pytest.mark.unit
def test_longest_link_and_communication_range_warning(capsys):
    doc = run_json(capsys, "--drones", "20", "--r-min", "3", "--r-max", "3",
                   "--comm-range", "3.5")
    assert doc["longest_link"]["length_m"] == pytest.approx(3.718, abs=1e-3)
    assert doc["links_over_range"] and all(
        link["length_m"] > 3.5 for link in doc["links_over_range"])
    assert main(["formation", "--drones", "20", "--r-min", "3", "--r-max", "3",
                 "--comm-range", "3.5"]) == 0
    out = capsys.readouterr().out
    assert "WARNING: 8 parent-child link(s) exceed the communication range of 3.5 m" in out
    assert main(["formation", "--drones", "20", "--r-min", "3", "--r-max", "3",
                 "--comm-range", "4"]) == 0
    assert "WARNING" not in capsys.readouterr().out


@pytest.mark.unit
def test_rotation_changes_positions_not_the_tree(capsys):
    base = run_json(capsys, "--drones", "12", "--r-min", "2", "--r-max", "3")
    turned = run_json(capsys, "--drones", "12", "--r-min", "2", "--r-max", "3",
                      "--rotation-deg", "90")
    assert base["drones"] == turned["drones"]
    assert turned["slots"][1]["x_m"] == pytest.approx(0.0, abs=1e-9)
    assert turned["slots"][1]["y_m"] == pytest.approx(3.0)


@pytest.mark.unit
def test_text_output_lists_slots_moves_and_the_recovered_formation(capsys):
    assert main(["formation", "--drones", "10", "--r-min", "3", "--r-max", "3",
                 "--packing", "tight", "--fail", "1,2"]) == 0
    out = capsys.readouterr().out
    assert "tight packing" in out
    assert "slots per level: 0:1  1:6  2:12" in out
    assert "failure of sysid(s) 1,2" in out
    assert "sysid parent" in out.replace("  ", " ").replace("  ", " ")
    assert "heir" in out and "formation after recovery" in out


@pytest.mark.unit
def test_plot_is_written_and_never_overwritten_without_force(tmp_path, capsys):
    plot = tmp_path / "f.png"
    args = ["formation", "--drones", "20", "--r-min", "3", "--r-max", "3", "--fail", "1",
            "--plot", str(plot)]
    assert main(args) == 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()
    plot.write_bytes(b"mine")
    assert main(args) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert plot.read_bytes() == b"mine"
    assert main([*args, "--force"]) == 0
    assert plot.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.integration
@pytest.mark.parametrize(
    "args, message",
    [
        (["--drones", "5", "--r-min", "4", "--r-max", "3"], "must not exceed r_max"),
        (["--drones", "0", "--r-min", "3", "--r-max", "3"], "at least 1 drone"),
        (["--drones", "five", "--r-min", "3", "--r-max", "3"], "invalid int value"),
        (["--drones", "5", "--r-min", "x", "--r-max", "3"], "invalid float value"),
        (["--drones", "5", "--r-min", "nan", "--r-max", "3"], "positive number"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--fail", "9"],
         "sysid 9 is not in the formation (sysids 1..5)"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--fail", "0"],
         "drones are named by system id, 1..N"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--fail", "1,1"], "listed twice"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--fail", "1", "--fail", "1"],
         "sysid 1 has already failed"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--fail", "1,a"], "not a system id"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--fail", "-1"], "not a system id"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--packing", "hex"],
         "invalid choice"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--comm-range", "-2"],
         "--comm-range"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--plot", "f.txt"], "ending in"),
        (["--drones", "5", "--r-min", "3", "--r-max", "3", "--plot", "/no/such/dir/f.png"],
         "does not exist"),
    ],
)
def test_bad_input_gets_one_line_and_a_nonzero_exit(args, message):
    proc = run_locus("formation", *args)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert message in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.integration
def test_installed_console_script_prints_json():
    proc = run_locus("formation", "--drones", "7", "--r-min", "3", "--r-max", "3", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert [d["sysid"] for d in doc["drones"]] == list(range(1, 8))


@pytest.mark.unit
def test_bare_formation_prints_the_default_formation(capsys):
    assert main(["formation"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("LoCUS formation: 10 drones (sysids 1..10), r_min 3 m, r_max 3 m")
    assert "(empty)" in out or " 10 " in out


@pytest.mark.unit
def test_fail_names_the_same_vehicle_as_locus_fly(capsys):
    """`locus fly --fail 3@T` crashes sysid 3; `locus formation --fail 3` fails the same drone,
    the one launched in slot 2 (and takes the fly spelling with its time as well)."""
    doc = run_json(capsys, "--drones", "10", "--fail", "3@120")
    assert doc["failures"][0]["failed"] == [3]
    assert {d["sysid"]: d["slot"] for d in doc["drones"]}[3] == 2
    assert 3 not in {d["sysid"] for d in doc["failures"][0]["drones"]}
