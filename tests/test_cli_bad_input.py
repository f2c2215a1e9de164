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


@pytest.mark.parametrize("args, fragment", GEOMETRY + [
    (["--drones", "5", "--r-min", "inf", "--r-max", "inf"],
     "--r-min must be a positive number of metres, got inf"),
])
def test_formation_refuses_a_layout_it_cannot_build(args, fragment):
    assert_refused(run_locus("formation", *args), "formation", fragment)


@pytest.mark.parametrize("args, fragment", GEOMETRY + [
    (["--drones", "5", "--r-min", "inf", "--r-max", "inf"], "r_min_m must be a finite number"),
])
def test_plan_refuses_the_same_layouts(tmp_path, args, fragment):
    out = tmp_path / "plan"
    proc = run_locus("plan", *HOME, "--search-radius", "50", "--out", str(out), *args)
    assert_refused(proc, "plan", fragment)
    assert not out.exists()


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
