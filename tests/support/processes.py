"""Our own programs and third-party ones as child processes: ``locus`` through its installed
script, a short recorded flight, MAVProxy's script, and stopping a child cleanly.

A test that uses anything here starts a process, so it is not a ``unit`` test.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

__all__ = ["LOCUS", "ROOT", "fly_short_survey", "mavproxy_script", "run_locus", "stop_process"]

ROOT = Path(__file__).resolve().parents[2]
LOCUS = shutil.which("locus") or str(Path(sys.executable).with_name("locus"))


def run_locus(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([LOCUS, *args], capture_output=True, text=True, timeout=timeout)


def fly_short_survey(out: Path) -> Path:
    """``locus fly`` a 3-vehicle emulated survey into ``out`` (about 10 s); vehicle 1, the
    formation's root, fails at 40 s so a heir flies. It ends by its time limit (80 s), so
    ``locus fly`` exits 3 (flown, maximum not found). Returns its tlog."""
    res = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", "--sim", "3", "--speedup", "20", "--quiet",
                          "--out", str(out), "--fail", "1@40", "--set", "mission.max_duration_s=80"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    if res.returncode != 3 or not (out / "summary.json").exists():
        raise AssertionError(f"the short survey did not fly to its time limit (exit {res.returncode}): "
                             f"{res.stderr.strip()[-500:]}")
    return out / "flight.tlog"


def mavproxy_script() -> str:
    """The path of ``mavproxy.py`` beside this Python, or on PATH; skips the test without it."""
    exe = Path(sys.executable).with_name("mavproxy.py")
    if exe.exists():
        return str(exe)
    found = shutil.which("mavproxy.py")
    if found is None:
        pytest.skip("MAVProxy is not installed (pip install MAVProxy)")
    return found


def stop_process(proc: subprocess.Popen, timeout_s: float = 15.0) -> None:
    """SIGTERM, then SIGKILL if it has not exited within ``timeout_s``."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
