"""Short GUIDED hops flown by a real ArduCopter (SITL), and the emulator flying the same hops.

Two sub-commands:

* ``fly --connect tcp:127.0.0.1:5760 --out FILE.tlog``: fly an ArduCopter (a SITL instance,
  or any autopilot you may fly) through a fixed sequence of GUIDED position targets at 10 m
  and record a small tlog of what was sent and what came back (LOCAL_POSITION_NED at 20 Hz,
  the targets, the heartbeats, the limits). It waits for ArduCopter's own pre-arm checks
  (it retries the arm until it is accepted), takes off to 10 m, then flies

  - *rest-to-rest* hops of 0.5 to 50 m: the next target once the vehicle has been within
    0.3 m and below 0.05 m/s for 1 s;
  - a *chain* of survey-like hops of 0.5 to 10 m: the next target as soon as the vehicle is
    within 0.3 m (3-D), as the ground station's arrival test does (``acceptance_m``), still
    moving;

  each target is SET_POSITION_TARGET_LOCAL_NED, position only (the mask the ground station
  uses), re-sent every second until arrival as the ground station does. Then it lands.
  Each sent target carries, in its ``time_boot_ms``, the vehicle's clock when it was sent, so
  the analysis needs no wall clock (a SITL that falls behind real time stays exact).

* (default) ``--tlog FILE.tlog``: per hop, the time to within 0.3 m, to settled below 0.2
  and 0.1 m/s (within 0.3 m), the speed when first within 0.3 m, the peak speed and the
  overshoot; beside them, the same hop (same length, same starting velocity) flown in
  virtual time by the emulator's two dynamics, ``arducopter``
  (:class:`mavlink_sim.poscontrol.JerkLimitedFlight`) and the default ``trapezoid``
  (:class:`mavlink_sim.flight.FleetFlight`), with the limits the log holds. Medians at the
  end.

Usage::

    .venv/bin/python bench/ardupilot_sitl_hops.py --tlog tests/data/arducopter_sitl_short_hops.tlog
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from dataclasses import dataclass, field

RADIUS_M = 0.3
SETTLE_M_S = (0.2, 0.1)
ALT_M = 10.0
GCS_SYSID = 255
POS_ONLY = 0b110111111000  # position only: the ground station's mask (gcs.fleet.goto_global)
LOGGED = {"HEARTBEAT", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED", "PARAM_VALUE",
          "STATUSTEXT", "COMMAND_ACK", "HOME_POSITION", "EXTENDED_SYS_STATE"}
PARAMS = ("WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_ACCEL_C", "WPNAV_JERK", "PSC_JERK_XY", "PSC_POSXY_P",
          "PSC_VELXY_P", "PSC_VELXY_I", "PSC_VELXY_D", "GUID_OPTIONS", "ANGLE_MAX", "SIM_SPEEDUP",
          "FRAME_CLASS", "SYSID_THISMAV", "MAV_SYSID")
GUIDED = 4

# the fixed flight plan: rest-to-rest lengths, then the survey-like chain
REST_M = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 15.0, 20.0, 30.0, 50.0,
          0.5, 1.0, 2.0, 3.0, 5.0, 10.0)
CHAIN_M = (1.0, 2.0, 3.0, 5.0, 1.5, 8.0, 2.5, 4.0, 10.0, 0.5, 6.0, 3.5, 1.0, 2.0, 7.0, 1.5,
           3.0, 4.5, 2.0, 9.0, 1.0, 5.0, 2.5, 3.0, 0.5, 6.5, 2.0, 4.0, 1.0, 3.0, 8.0, 2.0,
           1.5, 5.5, 3.0, 1.0, 4.0, 2.0, 10.0, 3.0)
GOLDEN_DEG = 137.50776405


# ---------------------------------------------------------------------------------------
# flying (pymavlink, real sockets)
# ---------------------------------------------------------------------------------------
class _Flight:
    def __init__(self, url: str, out: str) -> None:
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.conn = mavutil.mavlink_connection(url, source_system=GCS_SYSID, source_component=190,
                                               dialect="ardupilotmega", autoreconnect=False)
        self.log = open(out, "wb")  # noqa: SIM115 - closed in close()
        self.sysid = 1
        self.boot_ms = 0  # the vehicle's clock, from its latest LOCAL_POSITION_NED
        self.boot_wall = time.monotonic()
        self.ned = (0.0, 0.0, 0.0)
        self.vel = (0.0, 0.0, 0.0)
        self.mode = None
        self.armed = False
        self.texts: list[str] = []
        self.acks: dict[int, int] = {}

    def close(self) -> None:
        self.log.close()
        self.conn.close()

    def _record(self, msg, wall: float) -> None:
        self.log.write(int(wall * 1e6).to_bytes(8, "big") + bytes(msg.get_msgbuf()))

    def pump(self, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while True:
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, min(0.05, end - time.monotonic())))
            if msg is not None:
                self._on(msg)
            elif time.monotonic() >= end:
                return

    def _on(self, msg) -> None:
        ty = msg.get_type()
        if ty == "BAD_DATA" or msg.get_srcSystem() != self.sysid:
            return
        if ty in LOGGED:
            self._record(msg, time.time())
        if ty == "LOCAL_POSITION_NED":
            self.boot_ms, self.boot_wall = msg.time_boot_ms, time.monotonic()
            self.ned, self.vel = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz)
        elif ty == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.mode = msg.custom_mode
            self.armed = bool(msg.base_mode & 128)
        elif ty == "STATUSTEXT":
            self.texts.append(msg.text)
            print(f"  [{msg.text}]", flush=True)
        elif ty == "COMMAND_ACK":
            self.acks[msg.command] = msg.result

    def now_ms(self) -> int:
        return int(self.boot_ms + (time.monotonic() - self.boot_wall) * 1000.0)

    def send(self, msg) -> None:
        self.conn.mav.send(msg)
        if msg.get_type() in LOGGED:
            self._record(msg, time.time())

    def command(self, cmd: int, *p: float, timeout: float = 5.0) -> int | None:
        self.acks.pop(cmd, None)
        args = list(p) + [0.0] * (7 - len(p))
        self.send(self.conn.mav.command_long_encode(self.sysid, 1, cmd, 0, *args))
        end = time.monotonic() + timeout
        while cmd not in self.acks and time.monotonic() < end:
            self.pump(0.1)
        return self.acks.get(cmd)

    def set_mode(self, mode: int) -> None:
        for _ in range(10):
            self.command(176, 1, mode)  # MAV_CMD_DO_SET_MODE, custom mode
            self.pump(0.5)
            if self.mode == mode:
                return
        raise SystemExit(f"the vehicle did not take mode {mode}")

    def target(self, n: float, e: float) -> None:
        m = self.conn.mav.set_position_target_local_ned_encode(
            self.now_ms(), self.sysid, 1, 1, POS_ONLY, n, e, -ALT_M, 0, 0, 0, 0, 0, 0, 0, 0)
        self.send(m)

    def dist(self, n: float, e: float) -> float:
        return math.dist(self.ned, (n, e, -ALT_M))

    def speed(self) -> float:
        return math.hypot(self.vel[0], self.vel[1])


def fly(url: str, out: str, prearm_timeout_s: float = 180.0) -> int:
    f = _Flight(url, out)
    hb = f.conn.wait_heartbeat(timeout=60)
    if hb is None:
        print(f"ardupilot_sitl_hops: no heartbeat on {url}", file=sys.stderr)
        return 1
    f.sysid = hb.get_srcSystem()
    print(f"vehicle {f.sysid}: {hb.autopilot=} {hb.type=}", flush=True)
    for mid, hz in ((32, 20.0), (0, 2.0), (242, 1.0), (245, 1.0)):  # LOCAL_POSITION_NED, HEARTBEAT, HOME, EXT_SYS
        f.command(511, mid, 1e6 / hz)  # MAV_CMD_SET_MESSAGE_INTERVAL
    for name in PARAMS:
        f.send(f.conn.mav.param_request_read_encode(f.sysid, 1, name.encode(), -1))
        f.pump(0.05)
    f.set_mode(GUIDED)
    t0 = time.monotonic()
    while True:  # ArduCopter refuses until its EKF uses GPS: retry, as the ground station does
        if f.command(400, 1) == 0:  # MAV_CMD_COMPONENT_ARM_DISARM
            break
        if time.monotonic() - t0 > prearm_timeout_s:
            print("ardupilot_sitl_hops: the vehicle never armed", file=sys.stderr)
            return 1
        f.pump(2.0)
    print(f"armed after {time.monotonic() - t0:.0f} s of retries", flush=True)
    f.command(22, 0, 0, 0, 0, 0, 0, ALT_M)  # MAV_CMD_NAV_TAKEOFF
    end = time.monotonic() + 60
    while -f.ned[2] < ALT_M - 0.2 and time.monotonic() < end:
        f.pump(0.1)
    home = (f.ned[0], f.ned[1])
    pos = home
    f.target(*pos)  # hold here, then settle
    _wait_settled(f, pos, 30.0)
    k = 0
    for phase, lengths in (("rest", REST_M), ("chain", CHAIN_M)):
        for length in lengths:
            ang = math.radians(k * GOLDEN_DEG)
            k += 1
            nxt = (pos[0] + length * math.cos(ang), pos[1] + length * math.sin(ang))
            if math.dist(nxt, home) > 60.0:  # stay near home: fly the other way
                nxt = (pos[0] - length * math.cos(ang), pos[1] - length * math.sin(ang))
            pos = nxt
            f.target(*pos)
            sent = time.monotonic()
            t_hop = time.monotonic()
            while f.dist(*pos) > RADIUS_M and time.monotonic() - t_hop < 90.0:
                f.pump(0.02)
                if time.monotonic() - sent >= 1.0:  # re-sent every second, as gcs.core does
                    f.target(*pos)
                    sent = time.monotonic()
            if phase == "rest":
                _wait_settled(f, pos, 30.0)
            print(f"{phase} hop {k}: {length} m in {time.monotonic() - t_hop:.2f} s wall", flush=True)
    f.pump(1.0)
    f.set_mode(9)  # LAND
    end = time.monotonic() + 90
    while f.armed and time.monotonic() < end:
        f.pump(0.5)
    f.pump(1.0)
    f.close()
    print(f"wrote {out} ({os.path.getsize(out)} bytes)")
    return 0


def _wait_settled(f: _Flight, pos: tuple[float, float], limit_s: float) -> None:
    still_since = None
    end = time.monotonic() + limit_s
    sent = time.monotonic()
    while time.monotonic() < end:
        f.pump(0.05)
        if time.monotonic() - sent >= 1.0:
            f.target(*pos)
            sent = time.monotonic()
        if f.dist(*pos) <= RADIUS_M and f.speed() < 0.05:
            still_since = still_since or time.monotonic()
            if time.monotonic() - still_since >= 1.0:
                return
        else:
            still_since = None


# ---------------------------------------------------------------------------------------
# analysis (a tlog file in, a table out)
# ---------------------------------------------------------------------------------------
@dataclass
class Hop:
    t0: float  # vehicle seconds when the target was given
    target_ne: tuple[float, float]
    chained: bool = False  # the previous hop ended at arrival (vehicle still moving)
    length_m: float = 0.0
    v0_along: float = 0.0
    v0_across: float = 0.0
    within: float | None = None
    speed_within: float | None = None  # speed when first within RADIUS_M
    settled: dict[float, float | None] = field(default_factory=dict)  # speed threshold -> s
    peak: float = 0.0
    overshoot: float = 0.0
    duration: float = 0.0  # until the next target


@dataclass
class SitlLog:
    params: dict[str, float] = field(default_factory=dict)
    hops: list[Hop] = field(default_factory=list)
    samples: int = 0
    sample_s: float = 0.0


def read_tlog(path: str, radius_m: float = RADIUS_M) -> SitlLog:
    """The hops (targets sent by the ground station, system 255) of the autopilot's flight."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(path, dialect="ardupilotmega", robust_parsing=True)
    out = SitlLog()
    ts, pos, vel, targets = [], [], [], []
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        ty = msg.get_type()
        if ty == "LOCAL_POSITION_NED" and msg.get_srcComponent() == 1:
            t = msg.time_boot_ms / 1000.0
            if ts and t <= ts[-1]:
                continue
            ts.append(t)
            pos.append((msg.x, msg.y))
            vel.append((msg.vx, msg.vy))
        elif ty == "PARAM_VALUE":
            out.params[msg.param_id] = float(msg.param_value)
        elif ty == "SET_POSITION_TARGET_LOCAL_NED" and msg.get_srcSystem() == GCS_SYSID:
            targets.append((msg.time_boot_ms / 1000.0, (msg.x, msg.y)))
    out.samples = len(ts)
    if not ts:
        return out
    hops: list[Hop] = []
    for t, ne in targets:
        if hops and math.dist(hops[-1].target_ne, ne) < 0.05:
            continue  # a re-send
        hops.append(Hop(t, ne))
    hops = [h for h in hops if ts[0] < h.t0 < ts[-1]]
    # (a hop shorter than 0.1 m is the hold at the take-off point: not a hop; dropped below)
    dts = sorted(b - a for a, b in zip(ts, ts[1:], strict=False))
    out.sample_s = dts[len(dts) // 2] if dts else 0.0
    import bisect

    for k, h in enumerate(hops):
        t_stop = hops[k + 1].t0 if k + 1 < len(hops) else ts[-1]
        h.duration = t_stop - h.t0
        i0 = max(0, bisect.bisect_left(ts, h.t0) - 1)
        i1 = min(i0 + 1, len(ts) - 1)
        f = 0.0 if i1 == i0 else min(1.0, max(0.0, (h.t0 - ts[i0]) / (ts[i1] - ts[i0])))
        p0 = tuple(a + f * (b - a) for a, b in zip(pos[i0], pos[i1], strict=True))
        v0 = tuple(a + f * (b - a) for a, b in zip(vel[i0], vel[i1], strict=True))
        dn, de = h.target_ne[0] - p0[0], h.target_ne[1] - p0[1]
        h.length_m = math.hypot(dn, de)
        un, ue = (dn / h.length_m, de / h.length_m) if h.length_m > 0 else (1.0, 0.0)
        h.v0_along = v0[0] * un + v0[1] * ue
        h.v0_across = -v0[0] * ue + v0[1] * un
        h.chained = math.hypot(*v0) > 0.1  # given while still moving: the chain
        h.settled = dict.fromkeys(SETTLE_M_S)
        for i in range(i0 + 1, len(ts)):
            if ts[i] > t_stop:
                break
            d = math.dist(pos[i], h.target_ne)
            sp = math.hypot(*vel[i])
            h.peak = max(h.peak, sp)
            past = (pos[i][0] - h.target_ne[0]) * un + (pos[i][1] - h.target_ne[1]) * ue
            h.overshoot = max(h.overshoot, past)
            if h.within is None and d < radius_m:
                h.within, h.speed_within = ts[i] - h.t0, sp
            for s in SETTLE_M_S:
                if h.settled[s] is None and h.within is not None and d < radius_m and sp < s:
                    h.settled[s] = ts[i] - h.t0
    out.hops = [h for h in hops if h.length_m >= 0.1]
    return out


def limits(params: dict[str, float]) -> dict[str, float]:
    return {"speed_m_s": params.get("WPNAV_SPEED", 1000.0) / 100.0,
            "accel_m_s2": params.get("WPNAV_ACCEL", 250.0) / 100.0,
            "jerk_m_s3": params.get("PSC_JERK_XY", 5.0)}


def emulate(hop: Hop, params: dict[str, float], dynamics: str = "arducopter", radius_m: float = RADIUS_M,
            dt: float = 0.02, limit_s: float = 60.0, **model_kw) -> dict:
    """The hop (same length and starting velocity) flown by the emulator in virtual time,
    at the emulator's 50 Hz tick, to settled below the lowest of SETTLE_M_S."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from ardupilot_hops import model_hop

    within, sp_within, peak, over = None, None, 0.0, 0.0
    settled = dict.fromkeys(SETTLE_M_S)
    for t, x, d, sp in model_hop(hop.length_m, hop.v0_along, hop.v0_across, dynamics=dynamics, alt_m=ALT_M,
                                 dt=dt, limit_s=limit_s, **limits(params), **model_kw):
        peak = max(peak, sp)
        over = max(over, x - hop.length_m)
        if within is None and d < radius_m:
            within, sp_within = t, sp
        for s in SETTLE_M_S:
            if settled[s] is None and within is not None and d < radius_m and sp < s:
                settled[s] = t
        if settled[min(SETTLE_M_S)] is not None:
            break
    return {"within": within, "speed_within": sp_within, "settled": settled, "peak": peak,
            "overshoot": max(over, 0.0)}


def _f(x: float | None, w: int = 2) -> str:
    return "-" if x is None else f"{x:.{w}f}"


def _med(xs: list[float | None]) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def table(log: SitlLog) -> list[str]:
    lines = []
    s1, s2 = SETTLE_M_S
    lines.append(f"| # | kind | hop, m | start speed, m/s | SITL: within {RADIUS_M:g} m, s | speed there, m/s "
                 f"| settled <{s1:g} / <{s2:g} m/s, s | peak, m/s | overshoot, m "
                 f"| arducopter: within / speed / settled <{s1:g} | trapezoid: within / speed / settled <{s1:g} |")
    lines.append("|" + " ---: |" * 11)
    cols: dict[str, list] = {k: [] for k in ("w", "sw", "s1", "s2", "aw", "asw", "as1", "tw", "tsw", "ts1")}
    for k, h in enumerate(log.hops, 1):
        a, tr = emulate(h, log.params, "arducopter"), emulate(h, log.params, "trapezoid")
        kind = "chain" if h.chained else "rest"
        lines.append(
            f"| {k} | {kind} | {h.length_m:.1f} | {math.hypot(h.v0_along, h.v0_across):.2f} | {_f(h.within)} "
            f"| {_f(h.speed_within)} | {_f(h.settled[s1])} / {_f(h.settled[s2])} | {h.peak:.2f} "
            f"| {h.overshoot:.2f} | {_f(a['within'])} / {_f(a['speed_within'])} / {_f(a['settled'][s1])} "
            f"| {_f(tr['within'])} / {_f(tr['speed_within'])} / {_f(tr['settled'][s1])} |")
        if h.length_m <= 10.5:
            for key, v in (("w", h.within), ("sw", h.speed_within), ("s1", h.settled[s1]), ("s2", h.settled[s2]),
                           ("aw", a["within"]), ("asw", a["speed_within"]), ("tw", tr["within"]),
                           ("tsw", tr["speed_within"])):
                cols[key].append(v)
            if h.settled[s1] is not None:  # settling compared only where ArduCopter's was seen
                cols["as1"].append(a["settled"][s1])
                cols["ts1"].append(tr["settled"][s1])
    m = {k: _med(v) for k, v in cols.items()}
    n_out = sum(v is not None for v in cols["s1"])
    lines.append(f"| median, hops up to 10 m ({len(cols['w'])}; settled: the {n_out} flown out) | | | "
                 f"| {_f(m['w'])} | {_f(m['sw'])} "
                 f"| {_f(m['s1'])} / {_f(m['s2'])} | | | {_f(m['aw'])} / {_f(m['asw'])} / {_f(m['as1'])} "
                 f"| {_f(m['tw'])} / {_f(m['tsw'])} / {_f(m['ts1'])} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["fly"]:
        ap = argparse.ArgumentParser(prog="ardupilot_sitl_hops.py fly")
        ap.add_argument("--connect", required=True, help="the autopilot's MAVLink address, e.g. tcp:127.0.0.1:5760")
        ap.add_argument("--out", required=True, help="the tlog to write")
        a = ap.parse_args(argv[1:])
        if os.path.exists(a.out):
            print(f"ardupilot_sitl_hops: {a.out} exists; not overwritten", file=sys.stderr)
            return 2
        return fly(a.connect, a.out)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tlog", required=True, help="a tlog written by the fly sub-command")
    a = ap.parse_args(argv)
    if not os.path.isfile(a.tlog):
        print(f"ardupilot_sitl_hops: no such file: {a.tlog}", file=sys.stderr)
        return 2
    log = read_tlog(a.tlog)
    print(f"{a.tlog}: {log.samples} LOCAL_POSITION_NED samples every {log.sample_s:.3f} s; {len(log.hops)} hops")
    print("parameters: " + (", ".join(f"{k} {v:g}" for k, v in sorted(log.params.items())) or "none logged"))
    if not log.hops:
        print("no hops: no SET_POSITION_TARGET_LOCAL_NED from the ground station")
        return 0
    print("\n".join(table(log)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
