"""Per-hop pace of a real ArduCopter from its tlog, and the emulator flying the same hops.

A *hop* is a new horizontal position target while the vehicle is in GUIDED or AUTO: a
SET_POSITION_TARGET_GLOBAL_INT / _LOCAL_NED from a ground station, a guided MISSION_ITEM
(current = 2), a DO_REPOSITION, or a change of the POSITION_TARGET_GLOBAL_INT the vehicle
reports (which also catches targets sent by other means, such as DDS). For each hop the
vehicle's GLOBAL_POSITION_INT samples give: the hop's horizontal length, the speed the
vehicle had towards the target when it was given, the time until it was first within
``--radius`` (0.3 m, the ground station's reading radius), the time until it had also
settled (below 0.1 m/s), the peak speed and the overshoot (how far past the target it went
along the hop). A hop cut short by the next target or the end of the log says so. The
position and speed limits the log holds (PARAM_VALUE) are printed too.

With ``--emulator`` each hop is also flown by the emulator's ``arducopter`` dynamics
(:class:`mavlink_sim.poscontrol.JerkLimitedFlight`, in virtual time, from the same length,
starting speed and WPNAV_SPEED / WPNAV_ACCEL / PSC_JERK_XY as the log). For each hop that
arrives, a second table gives the braking: seconds from 30 m out to 10, 3, 1 and 0.3 m.
Usage::

    .venv/bin/python bench/ardupilot_hops.py --tlog ../shared/data/tlogs/ahmadkhanfar_test.tlog --emulator
"""

from __future__ import annotations

import argparse
import bisect
import math
import os
import sys
from dataclasses import dataclass, field

_EARTH_M = 6378137.0
GUIDED, AUTO = 4, 3
PARAMS = ("WPNAV_SPEED", "WPNAV_ACCEL", "WPNAV_JERK", "WPNAV_RADIUS", "PSC_JERK_XY", "PSC_POSXY_P",
          "PSC_VELXY_P", "PSC_VELXY_I", "PSC_VELXY_D", "GUID_OPTIONS", "ANGLE_MAX", "SIM_SPEEDUP")
SETTLED_M_S = 0.1


@dataclass
class Hop:
    t0: float  # log seconds when the target was given
    target_ne: tuple[float, float]
    source: str
    start_ne: tuple[float, float] = (0.0, 0.0)
    length_m: float = 0.0
    v0_along: float = 0.0  # speed towards the target when it was given, m/s
    v0_across: float = 0.0
    t_within: float | None = None
    t_settled: float | None = None
    peak_m_s: float = 0.0
    overshoot_m: float = 0.0
    ended: str = ""  # "next target" / "end of log" / "mode change" / "" (flown out)
    duration_s: float = 0.0
    sample_s: float = 0.0
    track: list[tuple[float, float, float]] = field(default_factory=list)  # t, distance, speed


@dataclass
class Log:
    params: dict[str, float] = field(default_factory=dict)
    hops: list[Hop] = field(default_factory=list)
    samples: int = 0
    vehicle: str = ""


def _ne(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    n = math.radians(lat - lat0) * _EARTH_M
    e = math.radians(lon - lon0) * _EARTH_M * math.cos(math.radians(lat0))
    return n, e


def read_tlog(path: str, radius_m: float = 0.3) -> Log:
    """Hops and parameters of the autopilot (component 1) in the tlog at ``path``."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(path, dialect="ardupilotmega", robust_parsing=True)
    out = Log()
    sysid = None
    mode = None
    origin = None  # (lat, lon) degrees
    raw_targets: list[tuple[float, float, float, str]] = []  # t, lat, lon, source
    mode_changes: list[tuple[float, int]] = []
    ts: list[float] = []
    pos: list[tuple[float, float]] = []
    vel: list[tuple[float, float]] = []
    last_pt = None
    local_targets: list[tuple[float, float, float]] = []
    t_end = 0.0
    while True:
        msg = conn.recv_match()
        if msg is None:
            break
        ty = msg.get_type()
        if ty == "BAD_DATA":
            continue
        t = msg._timestamp
        t_end = max(t_end, t)
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if ty == "HEARTBEAT" and comp == 1 and msg.type not in (6, 18):  # not a GCS / onboard computer
            if sysid is None:
                sysid = src
                out.vehicle = f"system {src}, autopilot {msg.autopilot}, type {msg.type}"
            if src == sysid and msg.custom_mode != mode:
                mode = msg.custom_mode
                mode_changes.append((t, mode))
            continue
        if ty == "PARAM_VALUE" and msg.param_id in PARAMS:
            out.params[msg.param_id] = float(msg.param_value)
            continue
        if ty == "HOME_POSITION" and origin is None and (msg.latitude or msg.longitude):
            origin = (msg.latitude * 1e-7, msg.longitude * 1e-7)
            continue
        if src == sysid and comp == 1:
            if ty == "GLOBAL_POSITION_INT":
                if msg.lat == 0 and msg.lon == 0:  # no position yet
                    continue
                if origin is None:
                    origin = (msg.lat * 1e-7, msg.lon * 1e-7)
                ts.append(t)
                pos.append(_ne(msg.lat * 1e-7, msg.lon * 1e-7, *origin))
                vel.append((msg.vx / 100.0, msg.vy / 100.0))
            elif ty == "POSITION_TARGET_GLOBAL_INT" and not (msg.type_mask & 0b11):
                key = (msg.lat_int, msg.lon_int)
                if key != last_pt:
                    last_pt = key
                    raw_targets.append((t, msg.lat_int * 1e-7, msg.lon_int * 1e-7, "POSITION_TARGET_GLOBAL_INT"))
            continue
        # commands from a ground station to the vehicle
        if ty == "SET_POSITION_TARGET_GLOBAL_INT" and not (msg.type_mask & 0b11):
            raw_targets.append((t, msg.lat_int * 1e-7, msg.lon_int * 1e-7, ty))
        elif ty == "SET_POSITION_TARGET_LOCAL_NED" and not (msg.type_mask & 0b11) and msg.coordinate_frame == 1:
            local_targets.append((t, msg.x, msg.y))
        elif ty in ("MISSION_ITEM_INT", "MISSION_ITEM") and msg.current == 2:
            k = 1e-7 if ty == "MISSION_ITEM_INT" else 1.0
            raw_targets.append((t, msg.x * k, msg.y * k, ty + " (guided)"))
        elif ty in ("COMMAND_INT", "COMMAND_LONG") and msg.command == 192:  # DO_REPOSITION
            k = 1e-7 if ty == "COMMAND_INT" else 1.0
            raw_targets.append((t, msg.x * k if ty == "COMMAND_INT" else msg.param5,
                                msg.y * k if ty == "COMMAND_INT" else msg.param6, "DO_REPOSITION"))
    out.samples = len(ts)
    if not ts or origin is None:
        return out
    targets = [(t, _ne(la, lo, *origin), s) for t, la, lo, s in raw_targets]
    targets += [(t, (x, y), "SET_POSITION_TARGET_LOCAL_NED") for t, x, y in local_targets]
    targets.sort(key=lambda r: r[0])
    # one hop per new target point: the vehicle's own report echoes a command sent just before
    hops: list[Hop] = []
    for t, ne, s in targets:
        if hops and math.dist(hops[-1].target_ne, ne) < 0.05:
            continue
        m = _mode_at(mode_changes, t)
        if m not in (GUIDED, AUTO):
            continue
        hops.append(Hop(t, ne, s))
    dts = sorted(b - a for a, b in zip(ts, ts[1:], strict=False))
    sample_s = dts[len(dts) // 2] if dts else 0.0
    for k, h in enumerate(hops):
        t_stop = hops[k + 1].t0 if k + 1 < len(hops) else t_end
        ended = "next target" if k + 1 < len(hops) else "end of log"
        for tm, m in mode_changes:
            if h.t0 < tm < t_stop and m not in (GUIDED, AUTO):
                t_stop, ended = tm, "mode change"
                break
        i0 = max(0, bisect.bisect_left(ts, h.t0) - 1)
        # the vehicle's state when the target was given, interpolated between samples
        i1 = min(i0 + 1, len(ts) - 1)
        f = 0.0 if i1 == i0 else min(1.0, max(0.0, (h.t0 - ts[i0]) / (ts[i1] - ts[i0])))
        p0 = tuple(a + f * (b - a) for a, b in zip(pos[i0], pos[i1], strict=True))
        v0 = tuple(a + f * (b - a) for a, b in zip(vel[i0], vel[i1], strict=True))
        h.start_ne = p0
        dn, de = h.target_ne[0] - p0[0], h.target_ne[1] - p0[1]
        h.length_m = math.hypot(dn, de)
        un, ue = (dn / h.length_m, de / h.length_m) if h.length_m > 0 else (1.0, 0.0)
        h.v0_along = v0[0] * un + v0[1] * ue
        h.v0_across = -v0[0] * ue + v0[1] * un
        h.sample_s = sample_s
        h.duration_s = t_stop - h.t0
        for i in range(i0 + 1, len(ts)):
            if ts[i] > t_stop:
                break
            p, v = pos[i], vel[i]
            d = math.dist(p, h.target_ne)
            sp = math.hypot(*v)
            h.track.append((ts[i] - h.t0, d, sp))
            h.peak_m_s = max(h.peak_m_s, sp)
            past = (p[0] - h.target_ne[0]) * un + (p[1] - h.target_ne[1]) * ue
            h.overshoot_m = max(h.overshoot_m, past)
            if h.t_within is None and d < radius_m:
                h.t_within = ts[i] - h.t0
            if h.t_settled is None and d < radius_m and sp < SETTLED_M_S:
                h.t_settled = ts[i] - h.t0
        if h.t_settled is None:
            h.ended = ended
    out.hops = hops
    return out


def _mode_at(changes: list[tuple[float, int]], t: float) -> int | None:
    m = None
    for tm, mode in changes:
        if tm > t:
            break
        m = mode
    return m


def model_hop(length_m: float, v0_along: float, v0_across: float, *, dynamics: str = "arducopter",
              speed_m_s: float, accel_m_s2: float, jerk_m_s3: float = 5.0, alt_m: float = 10.0,
              dt: float = 0.02, limit_s: float = 120.0, **model_kw):
    """A hop of ``length_m`` along +x (east in ENU), started at the given velocity, flown by
    the emulator's flight model (``"arducopter"``: JerkLimitedFlight; ``"trapezoid"``:
    FleetFlight) in virtual time at ``dt``: yields ``(t, x, d, speed)`` after each tick, ``d``
    the distance to the target. The caller stops iterating when it has what it measures."""
    import numpy as np

    from mavlink_sim.flight import FleetFlight
    from mavlink_sim.poscontrol import JerkLimitedFlight

    common = {"speed_m_s": speed_m_s, "accel_m_s2": accel_m_s2, "climb_m_s": 2.5, "descent_m_s": 1.5,
              "accel_z_m_s2": 1.0}
    if dynamics == "arducopter":
        fl = JerkLimitedFlight(1, np.array([0.0, 0.0, alt_m]), jerk_m_s3=jerk_m_s3, **common, **model_kw)
    else:
        fl = FleetFlight(1, np.array([0.0, 0.0, alt_m]), **common)
    fl.go_to(0, (length_m, 0.0, alt_m))
    fl.vel[0, :2] = (v0_along, v0_across)
    t = 0.0
    while t < limit_s:
        fl.step(dt)
        t += dt
        x, y = fl.pos[0, 0], fl.pos[0, 1]
        yield t, x, math.hypot(x - length_m, y), math.hypot(fl.vel[0, 0], fl.vel[0, 1])


def emulate(hop: Hop, params: dict[str, float], radius_m: float = 0.3, limit_s: float = 120.0,
            dt: float = 0.02) -> dict[str, float | None]:
    """The same hop flown by the emulator's arducopter dynamics, in virtual time."""
    within, settled, peak, over, left = None, None, 0.0, 0.0, None
    track = []
    for t, x, d, sp in model_hop(hop.length_m, hop.v0_along, hop.v0_across, dt=dt, limit_s=limit_s,
                                 speed_m_s=params.get("WPNAV_SPEED", 500.0) / 100.0,
                                 accel_m_s2=params.get("WPNAV_ACCEL", 250.0) / 100.0,
                                 jerk_m_s3=params.get("PSC_JERK_XY", 5.0)):
        peak = max(peak, sp)
        track.append((t, d, sp))
        over = max(over, x - hop.length_m)
        if left is None and t >= hop.duration_s:
            left = d
        if within is None and d < radius_m:
            within = t
        if d < radius_m and sp < SETTLED_M_S:
            settled = t
            break
    return {"within": within, "settled": settled, "peak": peak, "overshoot": max(over, 0.0), "left": left,
            "track": track}


MILESTONES_M = (10.0, 3.0, 1.0, 0.3)


def approach_times(track: list[tuple[float, float, float]], start_m: float = 30.0) -> dict[float, float] | None:
    """Seconds from passing ``start_m`` from the target to passing each of MILESTONES_M
    (first crossing, interpolated between samples); None if the track never gets there."""

    def cross(dist: float, after: float) -> float | None:
        for (t1, d1, _), (t2, d2, _) in zip(track, track[1:], strict=False):
            if t2 > after and d1 >= dist > d2:
                return t1 + (d1 - dist) / (d1 - d2) * (t2 - t1)
        return None

    t0 = cross(start_m, 0.0)
    if t0 is None:
        return None
    out = {}
    for m in MILESTONES_M:
        t = cross(m, t0)
        if t is None:
            return None
        out[m] = t - t0
    return out


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tlog", required=True, help="a MAVLink telemetry log (.tlog)")
    ap.add_argument("--radius", type=float, default=0.3, help="arrival radius, m (default 0.3)")
    ap.add_argument("--emulator", action="store_true", help="also fly each hop in the emulator")
    args = ap.parse_args(argv)
    if not os.path.isfile(args.tlog):
        print(f"ardupilot_hops: no such file: {args.tlog}", file=sys.stderr)
        return 2
    try:
        log = read_tlog(args.tlog, args.radius)
    except OSError as e:
        print(f"ardupilot_hops: cannot read {args.tlog}: {e.strerror}", file=sys.stderr)
        return 2
    print(f"{args.tlog}: {log.vehicle or 'no autopilot heartbeat'}; {log.samples} GLOBAL_POSITION_INT samples")
    print("parameters: " + (", ".join(f"{k} {v:g}" for k, v in sorted(log.params.items())) or "none logged"))
    if not log.hops:
        print("no hops: no horizontal position target while in GUIDED or AUTO")
        return 0
    r = f"{args.radius:g}"
    head = (f"| # | source | hop, m | start speed to target, m/s | within {r} m, s | settled, s "
            f"| peak, m/s | overshoot, m | note |")
    if args.emulator:
        head += f" emulator within {r} m / settled, s | emulator peak, m/s / overshoot, m | emulator at the cut |"
    print(head)
    print("|" + " ---: |" * (head.count("|") - 1))
    for k, h in enumerate(log.hops, 1):
        left = h.track[-1][1] if h.track else h.length_m
        note = f"cut short after {h.duration_s:.1f} s ({h.ended}), {left:.2f} m left" if h.ended else ""
        row = (f"| {k} | {h.source} | {h.length_m:.1f} | {h.v0_along:+.2f} | {_f(h.t_within)} | "
               f"{_f(h.t_settled)} | {h.peak_m_s:.2f} | {h.overshoot_m:.2f} | {note} |")
        if args.emulator:
            e = emulate(h, log.params, args.radius)
            row += f" {_f(e['within'])} / {_f(e['settled'])} | {e['peak']:.2f} / {e['overshoot']:.2f} |"
            row += f" {e['left']:.2f} m left |" if h.ended and e["left"] is not None else " |"
        print(row)
    print(f"(position samples every {log.hops[0].sample_s:.2f} s: times are to the first sample inside)")
    rows = []
    for k, h in enumerate(log.hops, 1):
        lt = approach_times(h.track)
        if lt is None:
            continue
        row = f"| {k} | " + " / ".join(f"{lt[m]:.2f}" for m in MILESTONES_M) + " |"
        if args.emulator:
            et = approach_times(emulate(h, log.params, args.radius)["track"])
            row += (" " + " / ".join(f"{et[m]:.2f}" for m in MILESTONES_M) + " |") if et else " - |"
        rows.append(row)
    if rows:
        ms = " / ".join(f"{m:g}" for m in MILESTONES_M)
        print()
        print(f"| # | logged: seconds from 30 m out to {ms} m |" + (" emulator, same |" if args.emulator else ""))
        print("| ---: | ---: |" + (" ---: |" if args.emulator else ""))
        print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
