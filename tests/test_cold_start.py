"""Issue 14's acceptance: a cold field start.

A `locus sim` swarm and `locus fly --connect` are started at the same moment, both fresh.
The emulated autopilots refuse to arm until their modelled EKF uses GPS (42 simulated
seconds after boot, as ArduCopter SITL); the ground station waits for each vehicle's own
pre-arm state, shows what each waits for, and flies the survey to convergence with no
vehicle lost.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from support.loopback import free_udp_port
from support.processes import LOCUS, stop_process

SPEEDUP = 20
EKF_READY_S = 42.0


@pytest.mark.integration
def test_a_cold_start_waits_for_the_ekf_and_flies_to_convergence_with_no_loss(tmp_path):
    port = free_udp_port()
    clock = tmp_path / "clock"
    sim = subprocess.Popen([LOCUS, "sim", "--vehicles", "3", "--speedup", str(SPEEDUP), "--quiet",
                            "--gcs", f"udpout:127.0.0.1:{port}", "--clock-file", str(clock),
                            "--duration", "4000"])
    out = tmp_path / "run"
    try:
        fly = subprocess.run([LOCUS, "fly", "--connect", f"udpin:127.0.0.1:{port}", "--yes",
                              "--speedup", str(SPEEDUP), "--sim-clock", str(clock), "--out", str(out),
                              "--log-style", "json"],
                             capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    finally:
        stop_process(sim)
    assert fly.returncode == 0, fly.stderr[-2000:]
    docs = [json.loads(line) for line in fly.stdout.splitlines() if line.startswith("{")]
    tables = [d for d in docs if d.get("event") == "preflight"]
    assert tables, "no pre-flight table shown"
    # while the EKF converges every vehicle is shown waiting, with the autopilot's own reason
    waiting = [v for t in tables for v in t["vehicles"] if not v["ready"]]
    assert {v["sysid"] for v in waiting} == {1, 2, 3}
    assert any("EKF" in r for v in waiting for r in v["checks"].values()), waiting[:3]
    # ... and is ready only once its EKF uses GPS (the emulator's clock: 42 s after boot)
    go = next(d for d in docs if "go (--yes)" in str(d.get("text", d.get("event", ""))))
    assert go["t_s"] >= EKF_READY_S * 0.9, go
    summary = json.loads((out / "summary.json").read_text())
    assert summary["losses"] == [], summary["losses"]
    assert summary["end_reason"] == "converged", summary["end_reason"]
    assert summary["found"] is True


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-v"]))
