"""bench/experiment_full.py: the full-grid timing tool compares records with a reference,
and says so when they differ (run here on the first trial of each exp1 point)."""

from __future__ import annotations

import csv
import gzip
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = [sys.executable, str(ROOT / "bench" / "experiment_full.py")]
COMMITTED = ROOT / "docs" / "experiments" / "trials.csv.gz"

pytestmark = pytest.mark.integration


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*SCRIPT, *args], capture_output=True, text=True, timeout=600, cwd=ROOT)


def test_the_first_trial_of_each_exp1_point_matches_the_committed_run_and_a_changed_one_is_caught(tmp_path):
    same = _run("exp1", "--trials", "1", "--workers", "1")
    assert same.returncode == 0, same.stdout + same.stderr
    assert "38 identical, 0 differing, 0 not in it" in same.stdout

    with gzip.open(COMMITTED, "rt", newline="") as f:
        rows = list(csv.DictReader(f))
    target = next(r for r in rows if r["experiment"] == "exp1" and r["trial"] == "0")
    target["distance_m"] = repr(float(target["distance_m"]) + 1e-9)
    changed = tmp_path / "trials.csv"
    with changed.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    differ = _run("exp1", "--trials", "1", "--workers", "1", "--against", str(changed))
    assert differ.returncode == 1
    assert "37 identical, 1 differing, 0 not in it" in differ.stdout
    assert f"p{target['point']} t0: distance_m" in differ.stdout


def test_pass_only_leaves_the_reading_columns_out_of_the_comparison():
    out = _run("exp1", "--trials", "1", "--workers", "1", "--pass-only")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "(ended at the pass)" in out.stdout and "38 identical" in out.stdout


def test_bad_input_gets_one_message_and_exit_2(tmp_path):
    junk = tmp_path / "junk.csv"
    junk.write_text("a,b\n1,2\n")
    for args, words in ((["exp9"], "unknown experiment"),
                        (["--trials", "0"], "--trials must be at least 1"),
                        (["--against", str(tmp_path / "none.csv")], "no reference file"),
                        (["--against", str(junk)], "is not a trials.csv")):
        out = _run(*args)
        assert out.returncode == 2 and words in out.stderr, (args, out.stderr)
        assert "Traceback" not in out.stderr
