"""``locus fly`` through the installed script: bad input, JSON events, Ctrl-C abort."""

from __future__ import annotations

import json
import signal
import subprocess
import time
import tomllib

import pytest
from support.processes import LOCUS, run_locus

pytestmark = pytest.mark.integration


@pytest.mark.parametrize(
    "args, message",
    [
        (["--sim", "0"], "between 1 and 254"),
        (["--sim", "3", "--speedup", "0"], "--speedup"),
        (["--sim", "3", "--loss", "100"], "--loss"),
        (["--sim", "3", "--fail", "x@3"], "is not a system id"),
        (["--sim", "3", "--fail", "2@later"], "is not a time"),
        (["--sim", "3", "--fail", "9@10"], "no vehicle 9"),
        (["--sim", "3", "--cut", "2@10"], "SYSID@T+D"),
        (["--sim", "3", "--source", "1"], "--source"),
        (["--connect", "udpin:127.0.0.1:14999", "--fail", "1@3"], "use them with --sim"),
        (["--sim", "3", "--set", "survey.healing=heel"], "healing"),
        (["--sim", "3", "--set", "nodot=1"], "SECTION.KEY=VALUE"),
        (["--sim", "3", "--config", "/nonexistent/mission.toml"], "mission.toml"),
        ([], "one of --sim N, --connect URL or --resume RUN_DIR is required"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, message, tmp_path):
    res = run_locus("fly", *args, "--out", str(tmp_path / "run"))
    assert res.returncode == 2, res.stderr
    assert message in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr


def test_bad_config_key_names_file_section_and_key(tmp_path):
    cfg = tmp_path / "mission.toml"
    cfg.write_text("[survey]\nr_min_m = -1\n")
    res = run_locus("fly", "--sim", "2", "--config", str(cfg), "--out", str(tmp_path / "run"))
    assert res.returncode == 2
    assert "mission.toml" in res.stderr and "[survey] r_min_m" in res.stderr


def test_a_non_empty_run_folder_is_never_reused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "precious.txt").write_text("mine")
    res = run_locus("fly", "--sim", "2", "--out", str(out))
    assert res.returncode == 2 and "not empty" in res.stderr
    assert (out / "precious.txt").read_text() == "mine"


def test_unreachable_link_is_one_line_and_exit_1(tmp_path):
    res = run_locus("fly", "--connect", "tcp:127.0.0.1:1", "--yes", "--out", str(tmp_path / "run"))
    assert res.returncode == 1
    assert res.stderr.strip().startswith("locus fly: tcp:127.0.0.1:1")
    assert "Traceback" not in res.stderr


def test_print_config_is_valid_toml_with_every_section():
    res = run_locus("fly", "--print-config")
    assert res.returncode == 0
    doc = tomllib.loads(res.stdout)
    assert set(doc) == {"mission", "survey", "links", "preflight", "battery", "legs"}


def test_json_events_and_outputs_of_a_short_flight(tmp_path):
    out = tmp_path / "run"
    res = run_locus("fly", "--sim", "3", "--speedup", "20", "--log-style", "json", "--out", str(out),
                    "--set", "mission.max_duration_s=40", timeout=120)
    assert res.returncode == 3, res.stderr  # flown, but the time limit is not a maximum found
    events = [json.loads(line) for line in res.stdout.splitlines() if line.strip()]
    names = [e["event"] for e in events]
    assert any(n.startswith("pre-flight vehicle 1: ok") for n in names)
    assert "survey ended: time limit" in names
    assert events[-1]["event"] == "summary" and events[-1]["run_folder"] == str(out)
    assert (events[-1]["outcome"], events[-1]["exit_status"]) == ("not found", 3)
    assert "Plume maximum not found: time limit" in events[-1]["text"]
    assert any(n.startswith("pre-flight: FS_GCS_TIMEOUT 7 s: >= LOST after 5 s + 2 s margin") for n in names)
    for name in ("flight.tlog", "summary.json", "samples.csv", "tracks.csv", "flight.geojson",
                 "flight.kml", "map.png", "timeseries.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["end_reason"] == "time limit"
    assert summary["found"] is False and summary["outcome"] == "not found"
    assert summary["estimate"] is None and summary["best_reading"]["sysid"] in (1, 2, 3)
    assert summary["preflight"]["params"]["FS_GCS_TIMEOUT"]["value_s"] == 7
    assert summary["vehicles"] == [1, 2, 3]


def test_ctrl_c_aborts_and_brings_everyone_home(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([LOCUS, "fly", "--sim", "3", "--speedup", "10", "--log-style", "plain",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 60
        for line in proc.stdout:
            if "take-off:" in line or time.monotonic() > end:
                break
        time.sleep(3.0)  # take-off under way
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 3, stderr  # aborted: ended without finding the maximum
    assert "aborting" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["end_reason"] == "aborted by operator"


def test_operator_commands_pause_resume_and_abort_from_standard_input(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([LOCUS, "fly", "--sim", "3", "--speedup", "10", "--log-style", "plain",
                             "--out", str(out)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    seen = []
    try:
        end = time.monotonic() + 90
        for line in proc.stdout:
            seen.append(line)
            if "take-off:" in line:
                time.sleep(2.0)
                proc.stdin.write("pause\n")
                proc.stdin.flush()
            elif "paused: all holding" in line:
                proc.stdin.write("resume\n")
                proc.stdin.flush()
            elif "resumed" in line:
                proc.stdin.write("abort\n")
                proc.stdin.flush()
            if "survey ended" in line or time.monotonic() > end:
                break
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(seen)
    assert "paused: all holding" in text and "resumed" in text
    assert proc.returncode == 3, stderr
    assert json.loads((out / "summary.json").read_text())["end_reason"] == "aborted by operator"


def test_mobs_baseline_can_be_flown_live(tmp_path):
    out = tmp_path / "run"
    res = run_locus("fly", "--sim", "3", "--speedup", "20", "--algorithm", "mobs", "--quiet",
                    "--out", str(out), "--set", "mission.max_duration_s=60", timeout=120)
    assert res.returncode == 3, res.stderr  # MoBS has no convergence rule: only the time limit ends it
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algorithm"] == "mobs" and summary["found"] is False
    assert summary["samples_count"] > 10

