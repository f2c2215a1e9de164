"""Absurd input to the installed ``locus`` script: one line on stderr, exit status 2, at once.

Every case runs the console script in a subprocess, as a user would. A case that hangs
fails by the subprocess timeout (a few seconds: every refusal comes before any work), not
by a timed assertion.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

LOCUS = Path(sys.executable).with_name("locus")
QUICK_S = 30  # generous for a loaded machine; the refusals take well under a second
HOME = ["--home", "37.7510,14.9934,2900"]


def run_locus(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run the installed console script; raises TimeoutExpired (the test fails) on a hang."""
    return subprocess.run([str(LOCUS), *args], capture_output=True, text=True,
                          timeout=QUICK_S, cwd=cwd)


def assert_refused(proc: subprocess.CompletedProcess, command: str, fragment: str) -> None:
    """Exit status 2, nothing on stdout, one line on stderr holding ``fragment``."""
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"locus {command}: error: "), lines[0]
    assert fragment in lines[0], lines[0]
    assert proc.stdout == ""


# ------------------------------------------------------------- formation geometry

GEOMETRY = [
    (["--drones", "5", "--r-min", "1e-10", "--r-max", "1e10"],
     "r_max / r_min = 1e+20 would need about 6.3e+20 slots for 5 drones; "
     "at most 256 slots per drone (1280) are built"),
    (["--drones", "5", "--r-min", "1e-300", "--r-max", "1e300"],
     "would need more slots than a float can count for 5 drones"),
    (["--drones", "50", "--r-min", "0.001", "--r-max", "1000"],
     "r_max / r_min = 1e+06 would need 6283186 slots for 50 drones; "
     "at most 256 slots per drone (12800) are built"),
    (["--drones", "100000", "--r-min", "3", "--r-max", "3"],
     "--drones 100000: at most 254 vehicles (MAVLink system ids 1..254"),
]


@pytest.mark.integration
@pytest.mark.parametrize("args, fragment", GEOMETRY + [
    (["--drones", "5", "--r-min", "inf", "--r-max", "inf"],
     "--r-min must be a positive number of metres, got inf"),
])
def test_formation_refuses_a_layout_it_cannot_build(args, fragment):
    assert_refused(run_locus("formation", *args), "formation", fragment)


@pytest.mark.integration
@pytest.mark.parametrize("args, fragment", GEOMETRY + [
    (["--drones", "5", "--r-min", "inf", "--r-max", "inf"], "r_min_m must be a finite number"),
])
def test_plan_refuses_the_same_layouts(tmp_path, args, fragment):
    out = tmp_path / "plan"
    proc = run_locus("plan", *HOME, "--search-radius", "50", "--out", str(out), *args)
    assert_refused(proc, "plan", fragment)
    assert not out.exists()


@pytest.mark.integration
@pytest.mark.parametrize("args, fragment", [
    (["exp1", "--r-min", "1e-10", "--r-max", "1e10"],
     "r_max / r_min = 1e+20 would need about 6.3e+20 slots for 2 drones"),
    (["exp3", "--r-min", "0.001", "--r-max", "1000"],
     "r_max / r_min = 1e+06 would need 6283186 slots for 20 drones"),
    (["exp1", "--r-min", "1e-300", "--r-max", "1e300"], "more slots than a float can count"),
    (["exp1", "--sizes", "1-100000000"], "swarm size 100000000 is above 254"),
])
def test_experiment_refuses_the_same_layouts_before_any_trial(tmp_path, args, fragment):
    out = tmp_path / "results"
    assert_refused(run_locus("experiment", *args, "--out", str(out)), "experiment", fragment)
    assert not out.exists()


# ------------------------------------------------------------------------ plan limits

PLAN = ["plan", *HOME, "--drones", "3"]


@pytest.mark.integration
@pytest.mark.parametrize("args, fragment", [
    (["--search-radius", "1e7"], "search radius 1e+07 m is beyond one battery's out-and-back "
                                 "range: 5 m/s x 3600 s / 2 = 9000 m"),
    (["--search-radius", "50", "--sample-s", "1e308"],
     "sampling time 1e+308 s per waypoint is longer than the battery lasts (3600 s)"),
    (["--search-radius", "50", "--battery-s", "1e308"], "battery endurance 1e+308 s is over a day"),
    (["--search-radius", "50", "--sample-s", "nan"], "--sample-s must be a non-negative number"),
    (["--search-radius", "8000", "--r-min", "0.01", "--r-max", "0.01"],
     "needs 12000005 mission items per vehicle (arms 0.02 m apart); MAVLink missions hold at "
     "most 65535"),
])
def test_plan_refuses_what_no_vehicle_can_fly(tmp_path, args, fragment):
    out = tmp_path / "plan"
    assert_refused(run_locus(*PLAN, *args, "--out", str(out)), "plan", fragment)
    assert not out.exists()


@pytest.mark.integration
def test_plan_outputs_are_strict_json(tmp_path):
    """The longest sampling the battery allows still writes strict JSON and GeoJSON."""
    out = tmp_path / "plan"
    proc = run_locus(*PLAN, "--search-radius", "50", "--sample-s", "3600", "--json",
                     "--out", str(out))
    assert proc.returncode == 0, proc.stderr

    def refuse(token):
        raise ValueError(f"non-strict JSON token {token}")

    json.loads(proc.stdout, parse_constant=refuse)
    for f in [*out.glob("*.json"), *out.glob("*.geojson"), *out.glob("*.plan")]:
        json.loads(f.read_text(), parse_constant=refuse)


@pytest.mark.unit
def test_strict_json_names_the_non_finite_value():
    from missions import strict_json

    with pytest.raises(strict_json.NonFiniteError, match=r"\$\.vehicles\[0\]\.t is inf"):
        strict_json.dumps({"vehicles": [{"t": float("inf")}]})
    assert strict_json.dumps({"x": [float("nan")]}, nonfinite="null") == '{"x": [null]}'


# ---------------------------------------------------------------------- replay input

@pytest.mark.integration
@pytest.mark.parametrize("name, fragment", [
    (".", "is a directory, not a telemetry log"),
    ("/dev/null", "/dev/null is not a regular file"),
    ("empty.tlog", "empty.tlog is empty: no MAVLink frames"),
    ("nope.tlog", "nope.tlog: no such file"),
    ("no/x.tlog", "x.tlog: no such file (folder"),
])
def test_replay_says_what_is_wrong_with_its_input(tmp_path, name, fragment):
    (tmp_path / "empty.tlog").write_bytes(b"")
    assert_refused(run_locus("replay", str(tmp_path / name)), "replay", fragment)


# ------------------------------------------------------------------------ link URLs

@pytest.mark.integration
@pytest.mark.parametrize("url, fragment", [
    ("udpout:999.0.0.1:14550", "'999.0.0.1' is not a host (expected udpout:HOST:PORT"),
    ("udpout:127.0.0.1:99999", "port 99999 out of range (1..65535)"),
    ("udpout:/127.0.0.1:14550", "'/127.0.0.1' is not a host"),
    ("udpout:127.0.0.1: 14550", "' 14550' is not a number (expected udpout:HOST:PORT)"),
    ("udpin://0.0.0.0:14550", "--play udpin://0.0.0.0:14550: only udpout:HOST:PORT"),
])
def test_link_urls_are_checked_before_any_socket(tmp_path, url, fragment):
    log = tmp_path / "f.tlog"
    log.write_bytes(b"\x00" * 64)
    assert_refused(run_locus("replay", str(log), "--play", url), "replay", fragment)


@pytest.mark.unit
@pytest.mark.parametrize("url, expected", [
    ("udpin://0.0.0.0:14550", ("udpin", "0.0.0.0", 14550)),
    ("udpout://10.0.0.2:14550", ("udpout", "10.0.0.2", 14550)),
    ("serial:///dev/ttyUSB0:57600", ("serial", "/dev/ttyUSB0", 57600)),
    ("serial:COM3:57600", ("serial", "COM3", 57600)),
])
def test_mavsdk_style_urls_mean_the_same(url, expected):
    from mavlink_sim.wire import parse_link_url

    assert parse_link_url(url) == expected


@pytest.mark.unit
@pytest.mark.parametrize("url, fragment", [
    ("serial:ttyUSB0:57600", "device 'ttyUSB0' is not a device path"),
    ("serial:/dev/ttyUSB0:-5", "baud rate must be > 0"),
    ("udpin:host name:14550", "'host name' is not a host"),
])
def test_bad_devices_and_hosts_are_refused(url, fragment):
    from mavlink_sim.wire import parse_link_url

    with pytest.raises(ValueError, match=fragment):
        parse_link_url(url)


# ------------------------------------------------------------------ experiment --out

@pytest.mark.integration
def test_experiment_checks_its_output_folder_before_any_work(tmp_path):
    missing = tmp_path / "no" / "such" / "results"
    assert_refused(run_locus("experiment", "exp1", "--out", str(missing)), "experiment",
                   f"--out {missing}: folder {missing.parent} does not exist")
    assert not (tmp_path / "no").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("field notes")
    assert_refused(run_locus("experiment", "exp1", "--out", str(mine)), "experiment",
                   "is not empty and holds no config.json")
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
    assert (mine / "notes.txt").read_text() == "field notes"


@pytest.mark.integration
@pytest.mark.parametrize("args, fragment", [
    (["--trials", "1000000000000"], "--trials 1000000000000: at most 100000 per point"),
    (["--max-ticks", "100000000000000000000"], "--max-ticks must be in 1..10000000"),
])
def test_experiment_refuses_runs_that_never_end(tmp_path, args, fragment):
    out = tmp_path / "results"
    assert_refused(run_locus("experiment", "exp1", *args, "--out", str(out)), "experiment",
                   fragment)
    assert not out.exists()
