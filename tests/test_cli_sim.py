"""``locus sim`` through the installed script: bad input, a real run with a scheduled fault."""

from __future__ import annotations

import json
import socket
import subprocess
import time

import pytest
from pymavlink import mavutil
from support.loopback import free_tcp_port_base as free_tcp_base
from support.loopback import free_udp_port
from support.processes import LOCUS, run_locus

pytestmark = pytest.mark.integration


@pytest.mark.parametrize(
    "args, message",
    [
        (["--home", "100,0,0"], "latitude"),
        (["--home", "1,2"], "--home"),
        (["--vehicles", "0"], "at least one vehicle"),
        (["--vehicles", "300"], "1..254"),
        (["--speedup", "0"], "--speedup"),
        (["--param", "NOPE=1"], "unknown parameter NOPE"),
        (["--param", "FS_GCS_TIMEOUT=1"], "FS_GCS_TIMEOUT must lie within"),
        (["--fail", "x@3"], "--fail"),
        (["--fail", "1@-3"], "time must be >= 0"),
        (["--fail", "1,2"], "expected SYSID[,SYSID]@T"),
        (["--cut", "1@5"], "SYSID@T+D"),
        (["--impair", "1:foo=3"], "unknown setting"),
        (["--impair", "1:drop=300"], "drop_pct must be within 0..100"),
        (["--drain", "1@5"], "SYSID@T=PCT"),
        (["--fail", "9@1"], "no vehicle with system id 9"),
        (["--fail", "1,9@1"], "no vehicle with system id 9"),
        (["--signing-key", "/nonexistent/key"], "--signing-key"),
        (["--gcs", "tcp:1.2.3.4:5"], "only udpout"),
        (["--gcs", "udpout:host:notaport"], "not a number"),
        (["--source", "1,2,3"], "--source"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, message):
    res = run_locus("sim", *args, "--duration", "1")
    assert res.returncode == 2, res.stderr
    assert message in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert "Traceback" not in res.stderr


def test_the_old_kill_spelling_still_works_with_one_deprecation_line():
    res = run_locus("sim", "--kill", "9@1", "--duration", "1")
    assert res.returncode == 2
    warning, error = res.stderr.strip().splitlines()
    assert warning == "locus sim: warning: --kill is deprecated; use --fail (same meaning)"
    assert "no vehicle with system id 9" in error  # the same check as --fail's


@pytest.mark.parametrize("url", ["udp:127.0.0.1:{p}", "127.0.0.1:{p}", "udpout://127.0.0.1:{p}"])
def test_gcs_takes_the_mavproxy_and_mavsdk_output_forms(url):
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    proc = subprocess.Popen([LOCUS, "sim", "--speedup", "10", "--duration", "30", "--quiet",
                             "--gcs", url.format(p=port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
        assert hb is not None and hb.get_srcSystem() == 1
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
        gcs.close()


def test_busy_port_base_is_reported():
    base = free_tcp_base(1)
    with socket.socket() as s:
        s.bind(("127.0.0.1", base))
        s.listen(1)
        res = run_locus("sim", "--port-base", str(base), "--duration", "1")
    assert res.returncode == 2
    assert "cannot open sockets" in res.stderr


def test_sim_runs_flies_and_applies_a_scheduled_kill(tmp_path):
    port = free_udp_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    stats_file = tmp_path / "stats.json"
    proc = subprocess.Popen(
        [LOCUS, "sim", "--vehicles", "2", "--speedup", "10", "--duration", "20", "--quiet",
         "--gcs", f"udpout:127.0.0.1:{port}", "--fail", "2@5", "--stats-json", str(stats_file)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    last_boot_ms = {1: 0, 2: 0}
    try:
        end = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < end:
            # heartbeats carry no time: the CO2 reports' time_boot_ms shows when each stopped
            n = gcs.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.2)
            if n is not None:
                last_boot_ms[n.get_srcSystem()] = max(last_boot_ms[n.get_srcSystem()], n.time_boot_ms)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        gcs.close()
    assert proc.returncode == 0, err
    assert last_boot_ms[1] >= 15_000
    assert 4_000 <= last_boot_ms[2] < 5_000
    stats = json.loads(stats_file.read_text())
    assert stats["sim_time_s"] == pytest.approx(20.0, abs=0.05)
    assert stats["errors"] == 0
