"""Benchmark: CPU cost of the MAVLink vehicle emulator per vehicle per simulated second.

The emulator (:class:`mavlink_sim.swarm.Swarm`) runs in this process with a real UDP GCS
endpoint. A GCS-like process (this script with ``--gcs-child``, started as a subprocess so
its CPU is not counted against the emulator) reads that endpoint with a plain socket,
counts frames by message id and flies the swarm as a ground station would:

* a GCS HEARTBEAT every simulated second (the GCS follows the vehicles' clock, read from
  the ``time_boot_ms`` of their CO2 readings, so it keeps pace at any speed-up);
* with ``--profile gcs``, one REQUEST_DATA_STREAM (MAV_DATA_STREAM_ALL at 4 Hz) per vehicle
  when the vehicle is first heard (as MAVProxy does); with ``--profile default`` nothing is
  requested, so vehicles send only HEARTBEAT (1 Hz) and the CO2 reading (2 Hz);
* after GPS lock: GUIDED, arm, take off to 10 m (COMMAND_LONG, retried until armed), then a
  new SET_POSITION_TARGET_LOCAL_NED every 5 simulated seconds to a random point within
  40 m of home at 10-20 m, so vehicles keep flying and the physics is exercised.

The run has two phases. A warm-up (``--warmup`` simulated seconds, default 12, at a
speed-up of at least 10) gets every vehicle airborne. Then the measurement window runs for
``--seconds`` wall seconds at ``--speedup``: process CPU time (``time.process_time``, all
threads of this process) and simulated seconds advanced are taken over the window only.
The figure of merit is core-seconds per vehicle per simulated second,
``cpu_s / (vehicles x sim_s)``. Slip is the simulated time the loop gave up because it
could not keep up (``Swarm.stats()['slip_s']``), reported per simulated second.

Usage::

    python bench/emulator_cpu.py --vehicles 20 --speedup 1 --seconds 15 --profile gcs
    python bench/emulator_cpu.py --sweep            # the table in docs/performance.md
    python bench/emulator_cpu.py --sweep --max-only # only the max speed-up search

Figures are recorded in docs/performance.md ("Vehicle emulator").
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import selectors
import socket
import struct
import subprocess
import sys
import threading
import time
from collections import Counter

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

ARDUPILOT_SITL_CORE_S = 0.027  # core-seconds per vehicle per simulated second (for scale)
GOAL_CORE_S = ARDUPILOT_SITL_CORE_S / 10
SLIP_LIMIT = 0.01  # slip per simulated second above which a speed-up is not sustained


# ---------------------------------------------------------------------------- GCS process
def gcs_child(vehicles: int, profile: str, first_sysid: int, seed: int) -> None:
    """The GCS: reads the emulator's frames, counts them, flies the vehicles.

    Prints its UDP port on stdout; on a "mark" line on stdin, zeroes its frame counters (the
    start of the measurement window); on any other line or end of input, prints one JSON
    line of counters and exits.
    """
    from mavlink_sim import wire

    M = wire.mavlink
    codec = wire.new_codec(wire.GCS_SYSID, wire.GCS_COMPONENT)
    rng = random.Random(seed)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    print(sock.getsockname()[1], flush=True)

    sysids = range(first_sysid, first_sysid + vehicles)
    seen: set[int] = set()
    armed: dict[int, bool] = {s: False for s in sysids}
    next_cmd = {s: 2.5 for s in sysids}  # GPS lock is at 2 s
    next_target = {s: float("inf") for s in sysids}
    by_id: Counter = Counter()
    frames = 0
    nbytes = 0
    sent = Counter()
    emu = None
    sim_t = 0.0
    next_hb = 0.0
    buf = bytearray(4096)
    view = memoryview(buf)

    def tx(msg, kind: str) -> None:
        if emu is not None:
            sock.sendto(msg.pack(codec), emu)
            sent[kind] += 1

    sel = selectors.DefaultSelector()
    sel.register(sock, selectors.EVENT_READ, "udp")
    sel.register(sys.stdin, selectors.EVENT_READ, "stdin")
    running = True
    while running:
        for key, _ in sel.select(0.01):
            if key.data == "stdin":
                line = sys.stdin.readline()
                if line.strip() == "mark":  # start of the measurement window
                    by_id.clear()
                    frames = nbytes = 0
                    continue
                running = False
                continue
            for _ in range(4096):
                try:
                    n, addr = sock.recvfrom_into(buf)
                except (BlockingIOError, InterruptedError):
                    break
                frames += 1
                nbytes += n
                emu = addr
                if n < 10 or buf[0] != 0xFD:
                    by_id["non-v2"] += 1
                    continue
                msg_id = buf[7] | buf[8] << 8 | buf[9] << 16
                by_id[msg_id] += 1
                sysid = buf[5]
                plen = buf[1]
                if msg_id == 0:  # HEARTBEAT: base_mode is payload byte 6
                    base_mode = buf[16] if plen > 6 else 0
                    armed[sysid] = bool(base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                    if sysid not in seen:
                        seen.add(sysid)
                        if profile == "gcs":
                            tx(M.MAVLink_request_data_stream_message(
                                sysid, wire.COMPONENT_AUTOPILOT, M.MAV_DATA_STREAM_ALL, 4, 1), "rds")
                elif msg_id == 251:  # NAMED_VALUE_FLOAT: time_boot_ms, the vehicles' clock
                    payload = bytes(view[10:10 + min(plen, 4)]).ljust(4, b"\0")
                    sim_t = max(sim_t, struct.unpack("<I", payload)[0] / 1000.0)
        if emu is None:
            continue
        if sim_t >= next_hb:
            next_hb = sim_t + 1.0
            tx(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 4), "hb")
        for s in sysids:
            if not armed[s]:
                if sim_t >= next_cmd[s]:
                    next_cmd[s] = sim_t + 3.0
                    tx(M.MAVLink_command_long_message(s, 1, M.MAV_CMD_DO_SET_MODE, 0,
                       M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, wire.CopterMode.GUIDED, 0, 0, 0, 0, 0), "cmd")
                    tx(M.MAVLink_command_long_message(s, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                       1, 0, 0, 0, 0, 0, 0), "cmd")
                    tx(M.MAVLink_command_long_message(s, 1, M.MAV_CMD_NAV_TAKEOFF, 0,
                       0, 0, 0, 0, 0, 0, 10.0), "cmd")
                    next_target[s] = sim_t + 6.0
            elif sim_t >= next_target[s]:
                next_target[s] = sim_t + 5.0
                north, east = rng.uniform(-40, 40), rng.uniform(-40, 40)
                down = -rng.uniform(10, 20)
                tx(M.MAVLink_set_position_target_local_ned_message(
                    0, s, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, north, east, down,
                    0, 0, 0, 0, 0, 0, 0, 0), "target")
    ru = resource.getrusage(resource.RUSAGE_SELF)
    print(json.dumps({
        "frames": frames, "bytes": nbytes, "by_id": {str(k): v for k, v in by_id.items()},
        "sent": dict(sent), "seen": len(seen), "armed": sum(armed.values()),
        "sim_t": sim_t, "cpu_s": ru.ru_utime + ru.ru_stime,
    }), flush=True)


# ---------------------------------------------------------------------------- emulator
def run_once(vehicles: int, speedup: float, seconds: float, profile: str, *,
             warmup_s: float = 12.0, seed: int = 1, profile_out: str | None = None) -> dict:
    """One measured run; returns its figures."""
    from mavlink_sim.swarm import EmulatorClock, Swarm, SwarmConfig

    gcs = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--gcs-child", "--vehicles", str(vehicles),
         "--profile", profile, "--seed", str(seed)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT,
    )
    try:
        port = int(gcs.stdout.readline())
        swarm = Swarm(SwarmConfig(vehicles=vehicles, seed=seed))
        ep = swarm.add_udp_gcs("127.0.0.1", port)
        # warm-up: GPS lock, streams requested, every vehicle armed and climbing
        swarm.clock = EmulatorClock(max(speedup, 10.0))
        swarm.run(duration_s=warmup_s)
        airborne0 = sum(1 for v in swarm.vehicles if v.armed and not v.landed)

        # measurement window: fixed wall time at the requested speed-up
        swarm.clock = EmulatorClock(speedup)
        stop = threading.Event()
        timer = threading.Timer(seconds, stop.set)
        frames0 = ep.stats.frames_out
        received0 = sum(v.counters["received"] for v in swarm.vehicles)
        pos0 = swarm.world.flight.pos.copy()
        t0 = swarm.t
        ru0 = resource.getrusage(resource.RUSAGE_SELF)
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        profiler = None
        if profile_out:
            import cProfile

            profiler = cProfile.Profile()
            profiler.enable()
        gcs.stdin.write("mark\n")
        gcs.stdin.flush()
        timer.start()
        swarm.run(stop=stop)
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(profile_out)
        cpu_s = time.process_time() - cpu0
        wall_s = time.monotonic() - wall0
        ru1 = resource.getrusage(resource.RUSAGE_SELF)
        sim_s = swarm.t - t0
        slip_s = swarm.clock.slip_s
        moved = float(((swarm.world.flight.pos - pos0) ** 2).sum(axis=1).mean() ** 0.5)
        airborne = sum(1 for v in swarm.vehicles if v.armed and not v.landed)
        frames_out = ep.stats.frames_out - frames0
        received = sum(v.counters["received"] for v in swarm.vehicles) - received0
        errors = swarm.errors
        swarm.close()
    finally:
        try:
            out, _ = gcs.communicate("stop\n", timeout=10)
        except subprocess.TimeoutExpired:
            gcs.kill()
            out, _ = gcs.communicate()
    gcs_stats = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    per_vehicle = cpu_s / (vehicles * sim_s) if sim_s > 0 else float("inf")
    return {
        "vehicles": vehicles, "speedup": speedup, "profile": profile,
        "wall_s": wall_s, "sim_s": sim_s, "cpu_s": cpu_s,
        "user_s": ru1.ru_utime - ru0.ru_utime, "sys_s": ru1.ru_stime - ru0.ru_stime,
        "core_s_per_vehicle_sim_s": per_vehicle,
        "cores_used": cpu_s / wall_s,
        "achieved_speedup": sim_s / wall_s,
        "slip_s": slip_s, "slip_per_sim_s": slip_s / sim_s if sim_s > 0 else float("inf"),
        "frames_out": frames_out, "frames_per_vehicle_sim_s": frames_out / (vehicles * sim_s),
        "frames_in": received, "airborne_at_start": airborne0, "airborne": airborne,
        "rms_moved_m": moved, "errors": errors,
        "gcs_frames": gcs_stats.get("frames"), "gcs_cpu_s": gcs_stats.get("cpu_s"),
        "gcs_sent": gcs_stats.get("sent"), "gcs_by_id": gcs_stats.get("by_id"), "loadavg_1m": os.getloadavg()[0],
    }


# ---------------------------------------------------------------------------- reporting
HEADER = (f"{'N':>4} {'speedup':>7} {'profile':>7} {'wall_s':>6} {'sim_s':>7} {'cpu_s':>6} "
          f"{'cores':>5} {'core_s/veh/sim_s':>16} {'x SITL':>6} {'slip/sim_s':>10} "
          f"{'frames/veh/s':>12} {'air':>7} {'load':>4}")


def row(r: dict) -> str:
    return (f"{r['vehicles']:>4} {r['speedup']:>7g} {r['profile']:>7} {r['wall_s']:>6.1f} "
            f"{r['sim_s']:>7.1f} {r['cpu_s']:>6.2f} {r['cores_used']:>5.2f} "
            f"{r['core_s_per_vehicle_sim_s']:>16.5f} "
            f"{ARDUPILOT_SITL_CORE_S / r['core_s_per_vehicle_sim_s']:>5.0f}x "
            f"{r['slip_per_sim_s'] * 100:>9.2f}% {r['frames_per_vehicle_sim_s']:>12.1f} "
            f"{r['airborne']:>3}/{r['vehicles']:<3} {r['loadavg_1m']:>4.1f}")


def run_child(args: argparse.Namespace, vehicles: int, speedup: float, profile: str) -> dict:
    """A run in a fresh process, so runs do not share caches or heap."""
    cmd = [sys.executable, os.path.abspath(__file__), "--json", "--vehicles", str(vehicles),
           "--speedup", str(speedup), "--seconds", str(args.seconds), "--profile", profile,
           "--warmup", str(args.warmup), "--seed", str(args.seed)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout
    r = json.loads(out.strip().splitlines()[-1])
    print(row(r), flush=True)
    return r


def sweep(args: argparse.Namespace) -> None:
    results = []
    print(HEADER, flush=True)
    if not args.max_only:
        for vehicles, speedup in ((20, 1), (100, 1), (20, 20)):
            for profile in ("default", "gcs"):
                results.append(run_child(args, vehicles, speedup, profile))
    best = {}
    for profile in ("default", "gcs"):
        best[profile] = None
        for speedup in args.speedups:
            r = run_child(args, 20, speedup, profile)
            results.append(r)
            if r["slip_per_sim_s"] > SLIP_LIMIT:
                break
            best[profile] = speedup
    for profile, s in best.items():
        print(f"max speed-up for 20 vehicles, {profile} streams: {s} (slip <= {SLIP_LIMIT:.0%})")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"results": results, "max_speedup_20": best}, f, indent=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=20)
    parser.add_argument("--speedup", type=float, default=1.0)
    parser.add_argument("--seconds", type=float, default=12.0, help="wall seconds measured")
    parser.add_argument("--warmup", type=float, default=12.0, help="simulated seconds before")
    parser.add_argument("--profile", choices=("default", "gcs"), default="default")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--sweep", action="store_true", help="the whole table and max speed-up")
    parser.add_argument("--max-only", action="store_true", help="with --sweep: max speed-up only")
    parser.add_argument("--speedups", type=lambda s: [float(x) for x in s.split(",")],
                        default=[20, 50, 100, 200, 400, 800, 1600],
                        help="with --sweep: speed-ups tried for 20 vehicles, in order")
    parser.add_argument("--out", help="with --sweep: write all results to this JSON file")
    parser.add_argument("--cprofile", metavar="FILE", help="cProfile the window into FILE")
    parser.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--gcs-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.gcs_child:
        gcs_child(args.vehicles, args.profile, 1, args.seed)
        return
    if args.sweep:
        sweep(args)
        return
    r = run_once(args.vehicles, args.speedup, args.seconds, args.profile,
                 warmup_s=args.warmup, seed=args.seed, profile_out=args.cprofile)
    if args.json:
        print(json.dumps(r))
        return
    print(HEADER)
    print(row(r))
    print(f"goal <= {GOAL_CORE_S:.4f} core-s per vehicle per simulated second: "
          f"{'met' if r['core_s_per_vehicle_sim_s'] <= GOAL_CORE_S else 'NOT met'}; "
          f"GCS received {r['gcs_frames']} frames (emulator sent {r['frames_out']}), "
          f"GCS sent {r['gcs_sent']}, GCS CPU {r['gcs_cpu_s']:.2f} s")


if __name__ == "__main__":
    main()
