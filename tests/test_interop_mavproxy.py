"""MAVProxy, headless and scripted, flies an emulated ArduCopter over SITL-style TCP.

The swarm gives vehicle k a TCP server on ``port_base + 10 k`` as ArduPilot SITL instance
k does; MAVProxy connects to vehicle 2's port as ``--master``, runs ``--non-interactive``
with no terminal (stdin from /dev/null, its own session, no DISPLAY) and only its default
modules (no map, no console), forwards to an ``--out`` UDP port and records a tlog that is
then read back with pymavlink.

MAVProxy runs ``--cmd`` before it has seen a heartbeat, so a command that needs the vehicle
type (``mode GUIDED``: the name is looked up in the mode map of the heartbeat's MAV_TYPE)
is scheduled with ``repeat``, as is the take-off that must follow it. Repeating them is
harmless on ArduCopter: setting the current mode again is a no-op and NAV_TAKEOFF in the
air is refused, so the climb is not interrupted. Parameters are fetched with
PARAM_REQUEST_LIST (``set param_ftp false``): the emulator has no MAVLink FTP.
"""

from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from support.loopback import free_tcp_port_base, free_udp_port, running_swarm, wait_for
from support.processes import mavproxy_script as _mavproxy
from support.processes import stop_process

from mavlink_sim.autopilot import DEFAULT_PARAMS
from mavlink_sim.wire import CopterMode

pytestmark = pytest.mark.interop

M = mavutil.mavlink
SPEEDUP = 5.0


def _printed_rel_alts_mm(text: str) -> list[int]:
    """relative_alt of every GLOBAL_POSITION_INT that MAVProxy's `status` printed."""
    return [int(a) for a in re.findall(r"GLOBAL_POSITION_INT \{.*relative_alt : (-?\d+)", text)]


def _read_tlog(path: Path) -> list:
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    msgs = []
    while True:
        m = log.recv_match(blocking=False)
        if m is None:
            break
        msgs.append(m)
    log.close()
    return msgs


def test_mavproxy_headless_session_sees_mode_and_position_and_records_a_tlog(tmp_path):
    base = free_tcp_port_base(vehicles=2)
    out_port = free_udp_port()
    tlog = tmp_path / "flight.tlog"
    out_txt = tmp_path / "mavproxy.out"
    commands = [
        "set param_ftp false",
        "module list",
        # MAVProxy requests its streams (REQUEST_DATA_STREAM) only for vehicles it has
        # seen, then every 15 s: if the first heartbeat misses its 0.1 s wait, nothing
        # streams for 15 s, with SITL as with the emulator. So ask for the position now.
        "long SET_MESSAGE_INTERVAL 33 250000",
        "arm throttle",  # at once, in STABILIZE (armable; the GPS is locked)
        "repeat add 1 mode GUIDED",  # by name: needs the heartbeat, so after a while
        "repeat add 1 takeoff 20",
        "repeat add 1 status GLOBAL_POSITION_INT",
    ]
    script = "; ".join(commands)
    with running_swarm(vehicles=2, tcp_port_base=base, speedup=SPEEDUP) as swarm:
        v1, v2 = swarm.vehicles
        wait_for(lambda: v2.gps_ok, 10, "GPS lock")
        listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{out_port}", dialect="ardupilotmega")
        env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
        env["MAVLINK20"] = "1"
        env["PYTHONUNBUFFERED"] = "1"  # its console output reaches the file as it is printed
        with open(out_txt, "w") as out:
            proc = subprocess.Popen(
                [_mavproxy(), f"--master=tcp:127.0.0.1:{base + 10}",
                 f"--out=udpout:127.0.0.1:{out_port}", f"--logfile={tlog}",
                 f"--state-basedir={tmp_path}", "--non-interactive", "--cmd", script],
                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path,
                env=env, start_new_session=True,
            )
        forwarded = []
        try:
            def done() -> bool:
                while (m := listener.recv_match(blocking=False)) is not None:
                    forwarded.append(m)
                if proc.poll() is not None:
                    raise AssertionError(f"MAVProxy exited early ({proc.returncode}):\n{out_txt.read_text()}")
                text = out_txt.read_text()
                return (v2.mode == CopterMode.GUIDED and v2.position_enu_m[2] > 19.5
                        and f"Received {len(DEFAULT_PARAMS)} parameters" in text
                        and max(_printed_rel_alts_mm(text), default=0) > 19_500)

            wait_for(done, 40, "MAVProxy to switch to GUIDED, take off to 20 m, print its position "
                     "and fetch the parameters")
            time.sleep(0.5)
        finally:
            stop_process(proc)
            listener.close()
        text = out_txt.read_text()

        # the emulator: vehicle 2 did what the script said; vehicle 1 on its own port did not
        assert v2.armed and not v2.landed
        assert v2.position_enu_m[2] == pytest.approx(20.0, abs=0.3)
        assert not v1.armed and v1.mode == CopterMode.STABILIZE

    # MAVProxy's view (its console output)
    assert "online system 2" in text
    assert "Got COMMAND_ACK: DO_SET_MODE: ACCEPTED" in text
    assert "Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED" in text
    assert "Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED" in text
    assert "ARMED" in text and "Mode GUIDED" in text
    # no false alarm from the geofence bits MAVProxy reads in SYS_STATUS
    assert "fence breach" not in text
    assert "No mode mapping" not in text
    loaded = [ln.split(":")[0] for ln in text.splitlines() if ln.count(":") >= 1]
    assert "map" not in loaded and "console" not in loaded
    gpi = [ln for ln in text.splitlines() if "GLOBAL_POSITION_INT {" in ln]
    assert gpi, "MAVProxy never printed a GLOBAL_POSITION_INT"
    lat, lon, _ = swarm.world.homes_geo[1]
    assert f"lat : {round(lat * 1e7)}" in gpi[-1] and f"lon : {round(lon * 1e7)}" in gpi[-1]
    parm = dict(ln.split()[:2] for ln in (tmp_path / "mav_2_1.parm").read_text().splitlines() if ln.strip())
    assert set(parm) == set(DEFAULT_PARAMS)
    assert float(parm["RTL_ALT"]) == 1500 and float(parm["MAV_SYSID"]) == 2

    # what MAVProxy forwarded to its --out port
    assert any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2 for m in forwarded)
    assert any(m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 2 for m in forwarded)

    # the tlog, read back with pymavlink
    msgs = _read_tlog(tlog)
    vehicle = [m for m in msgs if m.get_srcSystem() == 2 and m.get_srcComponent() == 1]
    assert not [m for m in msgs if m.get_srcSystem() == 1]  # vehicle 1 is on another port
    hbs = [m for m in vehicle if m.get_type() == "HEARTBEAT"]
    assert len(hbs) >= 5
    assert {(m.type, m.autopilot) for m in hbs} == {(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA)}
    assert [m.custom_mode for m in hbs][:1] == [CopterMode.STABILIZE]
    assert hbs[-1].custom_mode == CopterMode.GUIDED
    assert any(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED for m in hbs)
    pos = [m for m in vehicle if m.get_type() == "GLOBAL_POSITION_INT"]
    assert len(pos) >= 10
    assert max(m.relative_alt for m in pos) == pytest.approx(20_000, abs=300)
    assert {m.lat for m in pos} == {round(lat * 1e7)}
    stamps = [m.time_boot_ms for m in pos]
    assert stamps == sorted(stamps)
    # MAVProxy's own commands are in the tlog too, from its GCS identity
    sent = [m for m in msgs if m.get_srcSystem() == 255 and m.get_type() == "COMMAND_LONG"]
    assert {M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_COMPONENT_ARM_DISARM,
            M.MAV_CMD_NAV_TAKEOFF} <= {m.command for m in sent}
