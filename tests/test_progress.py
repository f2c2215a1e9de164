"""Progress bars of long work (`locus replay`, its `--out` exports, `locus plan`): drawn on a
terminal (a real pseudo-terminal here), never with --quiet or when stderr is not a terminal."""

from __future__ import annotations

import io
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.cli.common import progress
from gcs.tlog import TlogWriter
from mavlink_sim import wire

M = wire.mavlink
LOCUS = Path(sys.executable).with_name("locus")
BAR = "━"  # rich's bar


def _tlog(path: Path, seconds: int = 120, vehicles: int = 3) -> Path:
    """A small log: each vehicle's heartbeat, position and CO2 at 1 Hz."""
    t0 = 1_790_000_000.0
    codecs = {s: wire.new_codec(s, 1) for s in range(1, vehicles + 1)}
    w = TlogWriter(path)
    for t in range(seconds):
        for s, codec in codecs.items():
            hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             M.MAV_MODE_FLAG_SAFETY_ARMED, 4, M.MAV_STATE_ACTIVE, 3)
            pos = M.MAVLink_global_position_int_message(
                t * 1000, int((35.195 + s * 1e-5 + t * 1e-6) * 1e7), int(-106.596 * 1e7),
                1_548_000, 20_000, 100, 0, 0, 0)
            co2 = M.MAVLink_named_value_float_message(t * 1000, b"CO2", 420.0 + t % 7 + s)
            for msg in (hb, pos, co2):
                w.write(wire.pack(msg, codec), t0 + t + s * 0.01, wall_s=time.monotonic())
    w.close()
    return path


def _on_a_terminal(args: list[str], cwd: Path) -> tuple[int, str]:
    """Run ``locus ARGS`` with stdout and stderr on a pseudo-terminal; its exit status and
    everything it wrote there."""
    master, slave = os.openpty()
    env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "100"}
    env.pop("NO_COLOR", None)
    proc = subprocess.Popen([str(LOCUS), *args], stdin=subprocess.DEVNULL, stdout=slave,
                            stderr=slave, cwd=cwd, env=env)
    os.close(slave)
    out = bytearray()
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            readable, _, _ = select.select([master], [], [], 0.5)
            if readable:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # the child closed the terminal
                    break
                if not chunk:
                    break
                out += chunk
            elif proc.poll() is not None:
                break
        return proc.wait(timeout=30), out.decode("utf-8", "replace")
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)


@pytest.mark.integration
def test_replay_and_its_exports_show_a_bar_on_a_terminal(tmp_path):
    log = _tlog(tmp_path / "f.tlog")
    status, text = _on_a_terminal(["replay", str(log), "--no-fit", "--out", "out"], tmp_path)
    assert status == 0, text
    assert "reading f.tlog" in text and BAR in text and "100%" in text
    assert "writing " in text  # the exports' bar names the file being written
    assert (tmp_path / "out" / "map.png").is_file()


@pytest.mark.integration
def test_replay_is_silent_with_quiet_or_without_a_terminal(tmp_path):
    log = _tlog(tmp_path / "f.tlog")
    status, text = _on_a_terminal(["replay", str(log), "--no-fit", "--quiet", "--out", "q"], tmp_path)
    assert status == 0, text
    assert BAR not in text and "reading f.tlog" not in text
    piped = subprocess.run([str(LOCUS), "replay", str(log), "--no-fit", "--out", "p"],
                           capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert piped.returncode == 0, piped.stderr
    assert piped.stderr == "" and BAR not in piped.stdout


@pytest.mark.integration
def test_plan_stays_silent_when_its_export_is_quick_and_with_quiet(tmp_path):
    args = ["plan", "--home", "35.195,-106.596,1528", "--drones", "3", "--search-radius", "100"]
    status, text = _on_a_terminal([*args, "--out", "a"], tmp_path)
    assert status == 0, text
    assert BAR not in text  # under a second: no bar
    status, text = _on_a_terminal([*args, "--out", "b", "--quiet"], tmp_path)
    assert status == 0, text
    assert BAR not in text


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.unit
def test_a_bar_with_a_delay_appears_only_once_the_work_took_that_long():
    now = [0.0]
    quick, slow = _Tty(), _Tty()
    with progress("quick", total=3, after_s=1.0, clock=lambda: now[0], stream=quick) as update:
        for k in range(3):
            now[0] += 0.2
            update(k + 1)
    assert quick.getvalue() == ""
    now[0] = 0.0
    with progress("slow work", total=3, after_s=1.0, clock=lambda: now[0], stream=slow) as update:
        for k in range(3):
            now[0] += 0.6
            update(k + 1)
    assert "slow work" in slow.getvalue() and BAR in slow.getvalue()
    quiet = _Tty()
    with progress("hidden", total=1, quiet=True, stream=quiet) as update:
        update(1)
    assert quiet.getvalue() == ""
    piped = io.StringIO()  # not a terminal
    with progress("hidden", total=1, stream=piped) as update:
        update(1)
    assert piped.getvalue() == ""
