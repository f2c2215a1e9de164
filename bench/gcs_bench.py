"""Benchmark: the ground station's three goals (CPU, loss-to-heir latency, survey wall time).

The emulator always runs as its own process (``locus sim``, as ``locus fly --sim`` starts
it), so its CPU is not counted against the ground station measured here.

``--part cpu``
    Ground-station CPU at default stream rates (:data:`gcs.fleet.DEFAULT_STREAMS`), as a
    fraction of one core (``time.process_time`` of this process / wall time).

    * *idle*: ``locus sim --vehicles N --speedup 1 --gcs udpout:127.0.0.1:PORT`` and, in this
      process, what the real ground station runs: a :class:`~gcs.fleet.Fleet` (1 Hz GCS
      heartbeat, 10 Hz link watchdog), a ``udpin`` :class:`~gcs.link.Link` and a tlog. The
      window (``--seconds`` wall) starts once all N vehicles are discovered, every stream
      request is acknowledged and every vehicle has a position and home; the vehicles stay
      on the ground, the streams flowing.
    * *flying*: :func:`gcs.session.run_flight` with ``SimSetup(vehicles=N, speedup=1)``, a
      LoCUS survey; the window is the mission (from the runner's start: take-off, assembly,
      search) for ``--seconds`` wall, then the survey is aborted (``runner.abort``) and the
      swarm sent home without waiting for the landing.

    Also reported per window: the event loop's worst lag (how late a 50 ms sleep wakes),
    datagrams the kernel dropped for the GCS socket (``/proc/net/udp``), and any STALE /
    LOST transitions (all false: nothing is killed). ``--rcvbuf BYTES`` sets ``SO_RCVBUF``
    on the GCS link's socket (an experiment; the ground station keeps the OS default).

``--part latency``
    Time from a vehicle going silent to its heir's first guided target. A LoCUS survey of
    ``--latency-vehicles`` (10) at ``--speedup`` (1) is flown; during the search (waypoint
    >= 2, phase MOVING, no plume contact yet) an inner (level-1) vehicle is killed through
    the emulator's fault channel, as ``tests/test_fly_e2e.py`` does. Hooks on the live
    session record, in wall time (``time.monotonic``) and clock time:

    * the victim's last HEARTBEAT received (a fleet listener);
    * its LOST transition (``fleet.on_link_state``);
    * every guided target sent (``fleet.goto_global`` wrapped); the heir's first target
      after the LOST is the first one at the descent altitude (the safe route's first leg);
    * the strategy's ``handle`` calls (their compute time).

    The heir flies only when the swarm stands at a waypoint: the other vehicles arrive,
    then the formation's arrival waits for the victim until it is LOST (lost_s = 5 s on the
    clock). Reported: *processing* = LOST transition -> heir's first target, and *total* =
    last heartbeat -> heir's first target (goal: lost_s + under 100 ms). ``--repeats``
    flights, seeds 1, 2, ...

``--part wall``
    Wall time of ``locus fly --sim 10 --speedup 10 --seed K --quiet --out DIR`` for
    ``--repeats`` seeds (goal: under 3 minutes), with the outcome from ``summary.json``.

Usage::

    python bench/gcs_bench.py --part cpu --vehicles 50 --seconds 30 --fly-seconds 75
    python bench/gcs_bench.py --part latency --repeats 5
    python bench/gcs_bench.py --part wall --repeats 3
    python bench/gcs_bench.py --part all
    python bench/gcs_bench.py --part cpu --cprofile gcs.prof   # profile the windows

Figures are recorded in docs/performance.md ("Ground station").
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

CPU_GOAL = 0.25  # of one core, 50 vehicles, default streams
LATENCY_GOAL_S = 0.100  # processing on top of lost_s
WALL_GOAL_S = 180.0  # locus fly --sim 10 --speedup 10


def _proc_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of another process (Linux /proc), or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class _Stop(Exception):
    pass


def _udp_rcvbuf_errors() -> int | None:
    """The kernel's UDP receive-buffer drop counter (system-wide; other jobs count too)."""
    try:
        with open("/proc/net/snmp") as f:
            lines = [line.split() for line in f if line.startswith("Udp:")]
        return int(lines[1][lines[0].index("RcvbufErrors")])
    except (OSError, IndexError, ValueError):
        return None


def _udp_socket_drops(port: int) -> int | None:
    """Datagrams the kernel dropped for the local UDP socket on ``port`` (its buffer was full)."""
    try:
        with open("/proc/net/udp") as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if int(cols[1].split(":")[1], 16) == port:
                    return int(cols[-1])
    except (OSError, IndexError, ValueError):
        pass
    return None


class _Probe:
    """Loop lag (how late a 50 ms sleep wakes) and link-state changes, during a window."""

    def __init__(self, fleet):
        self.port = fleet.links[0].number
        self.drops0 = _udp_socket_drops(self.port)
        self.max_lag_s = 0.0
        self.changes: list[tuple[float, int, str]] = []
        self._t0 = time.monotonic()
        self._running = True
        self.rcvbuf0 = _udp_rcvbuf_errors()
        fleet.on_link_state.append(lambda v, st: self._running and self.changes.append(
            (round(time.monotonic() - self._t0, 2), v.sysid, st.value)))
        self._task = asyncio.ensure_future(self._lag())

    async def _lag(self) -> None:
        while True:
            t = time.monotonic()
            await asyncio.sleep(0.05)
            self.max_lag_s = max(self.max_lag_s, time.monotonic() - t - 0.05)

    def stop(self) -> dict:
        self._running = False
        self._task.cancel()
        e1 = _udp_rcvbuf_errors()
        d1 = _udp_socket_drops(self.port)
        return {"gcs_socket_drops": d1 - self.drops0 if d1 is not None and self.drops0 is not None else None,
                "max_loop_lag_ms": self.max_lag_s * 1e3, "link_changes": self.changes,
                "udp_rcvbuf_errors": e1 - self.rcvbuf0 if e1 is not None and self.rcvbuf0 is not None else None}


def _set_rcvbuf(link, nbytes: int | None) -> int | None:
    """Experiment: enlarge the GCS link's UDP receive buffer (the ground station leaves the OS
    default); returns the buffer size in effect (Linux reports twice the request)."""
    import socket

    sock = link._udp.get_extra_info("socket") if link._udp is not None else None
    if sock is None:
        return None
    if nbytes:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def _profiler(path: str | None):
    if not path:
        return None
    import cProfile

    return cProfile.Profile()


# ---------------------------------------------------------------------------- cpu: idle
async def _idle(vehicles: int, seconds: float, seed: int, out: Path, profile_out: str | None,
                rcvbuf: int | None = None) -> dict:
    from gcs.cli.emulator import free_udp_port, stop_emulator
    from gcs.clock import ScaledClock
    from gcs.fleet import Fleet
    from gcs.link import Link
    from gcs.tlog import TlogWriter

    clock = ScaledClock(1.0)
    fleet = Fleet(clock)
    tlog = TlogWriter(out / "flight.tlog")
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}", clock, fleet.on_message, tlog=tlog)
    await link.open()
    fleet.add_link(link)
    result: dict = {"rcvbuf": _set_rcvbuf(link, rcvbuf)}
    cmd = [sys.executable, "-m", "gcs.cli", "sim", "--vehicles", str(vehicles), "--speedup", "1",
           "--gcs", f"udpout:127.0.0.1:{port}", "--seed", str(seed), "--quiet",
           "--duration", str(seconds + 300), "--ekf-ready-s", "0"]
    emu_log = open(out / "emulator.log", "w")  # noqa: SIM115, ASYNC230 - before the loop is busy
    emu = subprocess.Popen(cmd, stdout=emu_log, stderr=subprocess.STDOUT, cwd=ROOT,  # noqa: ASYNC220
                           start_new_session=True)

    def ready() -> bool:
        vs = list(fleet.vehicles.values())
        return (len(vs) >= vehicles and len(fleet._stream_tasks) >= vehicles
                and all(t.done() for t in fleet._stream_tasks.values())
                and all(v.has_position and v.home is not None for v in vs))

    async def measure() -> None:
        t_ready0 = time.monotonic()
        if not await fleet.wait_for(ready, 120.0, poll_s=0.2):
            result["error"] = f"only {len(fleet.vehicles)} vehicles ready"
            raise _Stop()
        result["ready_after_s"] = time.monotonic() - t_ready0
        results = [t.result() for t in fleet._stream_tasks.values()]
        result["stream_requests_ok"] = sum(r.ok for rs in results for r in rs.values())
        result["stream_requests"] = sum(len(rs) for rs in results)
        await asyncio.sleep(2.0)  # let the first stream ticks settle
        prof = _profiler(profile_out)
        f0, t0 = link.stats.frames_in, tlog.frames
        e0 = _proc_cpu_s(emu.pid)
        probe = _Probe(fleet)
        wall0, cpu0 = time.monotonic(), time.process_time()
        if prof:
            prof.enable()
        await asyncio.sleep(seconds)
        if prof:
            prof.disable()
            prof.dump_stats(profile_out + ".idle")
        cpu_s, wall_s = time.process_time() - cpu0, time.monotonic() - wall0
        e1 = _proc_cpu_s(emu.pid)
        result.update(probe.stop())
        result.update(
            wall_s=wall_s, cpu_s=cpu_s, cpu_frac=cpu_s / wall_s,
            frames_in_per_s=(link.stats.frames_in - f0) / wall_s,
            tlog_frames_per_s=(tlog.frames - t0) / wall_s,
            emulator_cpu_frac=(e1 - e0) / wall_s if e0 is not None and e1 is not None else None,
            lost=sum(v.link_state.value == "LOST" for v in fleet.vehicles.values()),
        )
        raise _Stop()

    try:
        try:
            await fleet.run(extra=[measure])
        except* _Stop:
            pass
    finally:
        await fleet.close()
        tlog.close()
        stop_emulator(emu)
        emu_log.close()
    result.update(mode="idle", vehicles=vehicles, loadavg_1m=os.getloadavg()[0])
    return result


# ---------------------------------------------------------------------------- cpu: flying
def _fly_cpu(vehicles: int, seconds: float, seed: int, out: Path, profile_out: str | None,
             rcvbuf: int | None = None) -> dict:
    from gcs.cli.emulator import SimSetup
    from gcs.config import load_config
    from gcs.session import run_flight

    cfg = load_config(None, {"mission.max_duration_s": 1500.0, "mission.seed": seed})
    sim = SimSetup(vehicles=vehicles, speedup=1.0, seed=seed)
    result: dict = {"mode": "flying", "vehicles": vehicles}
    tasks = []

    async def scenario(runner, control) -> None:
        prof = _profiler(profile_out)
        link = runner.fleet.links[0]
        result["rcvbuf"] = _set_rcvbuf(link, rcvbuf)
        f0 = link.stats.frames_in
        emu_pid = control._process.pid if control is not None else None
        e0 = _proc_cpu_s(emu_pid) if emu_pid else None
        probe = _Probe(runner.fleet)
        wall0, cpu0 = time.monotonic(), time.process_time()
        windows = []
        last_w, last_c = wall0, cpu0
        if prof:
            prof.enable()
        while time.monotonic() - wall0 < seconds:
            await asyncio.sleep(min(5.0, seconds - (time.monotonic() - wall0)))
            w, c = time.monotonic(), time.process_time()
            s = runner.strategy
            windows.append({"t_s": round(w - wall0, 1), "cpu_frac": (c - last_c) / (w - last_w),
                            "phase": s.phase.value, "waypoints": s.waypoints})
            last_w, last_c = w, c
        if prof:
            prof.disable()
            prof.dump_stats(profile_out + ".flying")
        cpu_s, wall_s = time.process_time() - cpu0, time.monotonic() - wall0
        e1 = _proc_cpu_s(emu_pid) if emu_pid else None
        result.update(probe.stop())
        result["emulator_cpu_frac"] = (e1 - e0) / wall_s if e0 is not None and e1 is not None else None
        result.update(wall_s=wall_s, cpu_s=cpu_s, cpu_frac=cpu_s / wall_s,
                      frames_in_per_s=(link.stats.frames_in - f0) / wall_s, windows=windows,
                      phases=sorted({w["phase"] for w in windows}),
                      waypoints=runner.strategy.waypoints, losses=len(runner.record.losses),
                      loadavg_1m=os.getloadavg()[0])
        # end here: home, without waiting for the landing
        runner.settings = dataclasses.replace(runner.settings, land_timeout_s=1.0)
        runner.abort("benchmark done")

    def on_runner(runner, control):
        tasks.append(asyncio.ensure_future(scenario(runner, control)))

    record = asyncio.run(run_flight(cfg, out_dir=out, sim=sim, on_runner=on_runner))
    for t in tasks:
        if t.done() and not t.cancelled() and t.exception() is not None:
            raise t.exception()
    result["end_reason"] = record.end_reason
    return result


def part_cpu(args) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="gcs_bench_") as tmp:
        d = Path(tmp) / "idle"
        d.mkdir()
        r = asyncio.run(_idle(args.vehicles, args.seconds, args.seed, d, args.cprofile, args.rcvbuf))
        rows.append(r)
        _print_cpu(r)
        d = Path(tmp) / "fly"
        d.mkdir()
        r = _fly_cpu(args.vehicles, args.fly_seconds, args.seed, d, args.cprofile, args.rcvbuf)
        rows.append(r)
        _print_cpu(r)
        for w in r["windows"]:
            print(f"    t={w['t_s']:>5.1f} s  cpu {w['cpu_frac'] * 100:5.1f} %  {w['phase']:<9} "
                  f"waypoint {w['waypoints']}")
    return rows


def _print_cpu(r: dict) -> None:
    if "error" in r:
        print(f"cpu {r['mode']}: {r['error']}")
        return
    emu = r.get("emulator_cpu_frac")
    print(f"cpu {r['mode']:<6} N={r['vehicles']} wall {r['wall_s']:.1f} s  GCS cpu {r['cpu_s']:.2f} s = "
          f"{r['cpu_frac'] * 100:.1f} % of a core (goal < {CPU_GOAL:.0%}: "
          f"{'met' if r['cpu_frac'] < CPU_GOAL else 'NOT met'})  frames in {r['frames_in_per_s']:.0f}/s"
          + (f"  emulator {emu * 100:.1f} %" if emu is not None else "")
          + f"  load {r['loadavg_1m']:.2f}", flush=True)
    ch = r["link_changes"]
    stale = sorted({sid for _, sid, st in ch if st == "STALE"})
    lost = sorted({sid for _, sid, st in ch if st == "LOST"})
    print(f"    rcvbuf {r.get('rcvbuf')} B  max loop lag {r['max_loop_lag_ms']:.1f} ms  "
          f"GCS socket drops {r['gcs_socket_drops']} (UDP rcvbuf drops system-wide {r['udp_rcvbuf_errors']})  "
          f"false STALE {sum(st == 'STALE' for _, _, st in ch)}x {stale or ''}  "
          f"false LOST {sum(st == 'LOST' for _, _, st in ch)}x {lost or ''}", flush=True)


# ---------------------------------------------------------------------------- latency
def _latency_once(vehicles: int, speedup: float, seed: int, out: Path) -> dict:
    from gcs.cli.emulator import SimSetup
    from gcs.config import load_config
    from gcs.fleet import LinkState
    from gcs.session import run_flight
    from missions.locus.survey import Phase

    cfg = load_config(None, {"mission.max_duration_s": 1500.0, "mission.seed": seed})
    low = cfg.survey.altitude_m - (cfg.survey.descent_m if cfg.survey.descent_m is not None
                                   else cfg.survey.r_min_m)
    sim = SimSetup(vehicles=vehicles, speedup=speedup, seed=seed)
    res: dict = {"seed": seed, "vehicles": vehicles, "speedup": speedup, "lost_s": cfg.links.lost_s}
    last_hb: dict[int, tuple[float, float]] = {}
    lost_at: dict[int, tuple[float, float]] = {}
    targets: list[tuple[float, float, int, float]] = []  # wall, clock, sysid, alt
    handles: list[tuple[float, float, str, int]] = []  # wall start, compute s, obs type, commands
    tasks = []

    async def scenario(runner, control) -> None:
        fleet, clock, s = runner.fleet, runner.clock, runner.strategy

        def on_msg(v, msg) -> None:
            if msg.get_type() == "HEARTBEAT":
                last_hb[v.sysid] = (time.monotonic(), clock.now())

        def on_state(v, state) -> None:
            if state is LinkState.LOST and v.sysid not in lost_at:
                lost_at[v.sysid] = (time.monotonic(), clock.now())

        goto = fleet.goto_global

        def timed_goto(sysid, lat, lon, alt):
            targets.append((time.monotonic(), clock.now(), sysid, alt))
            return goto(sysid, lat, lon, alt)

        handle = s.handle

        def timed_handle(obs):
            w = time.monotonic()
            c = time.perf_counter()
            cmds = handle(obs)
            handles.append((w, time.perf_counter() - c, type(obs).__name__, len(cmds)))
            return cmds

        fleet.listeners.append(on_msg)
        fleet.on_link_state.append(on_state)
        fleet.goto_global = timed_goto
        s.handle = timed_handle
        f = s.formation
        while not (s.waypoints >= 2 and s.phase is Phase.MOVING and runner.record.first_contact_s is None):
            if runner.t() > 1200:
                res["error"] = "search never reached"
                runner.abort("benchmark failed")
                return
            await clock.sleep(0.1)
        inner = [i for i in f.drones if f.level_of(i) == 1]
        i = inner[0]
        victim = int(s._vehicle[i])
        h = f.heir(i)
        res.update(victim=victim, predicted_heir=int(s._vehicle[h]) if h is not None else None,
                   waypoint=s.waypoints)
        kill_wall = time.monotonic()
        control.send(f"kill {victim}")
        t0 = runner.t()
        while True:
            heir = [t for t in targets if victim in lost_at and t[0] >= lost_at[victim][0] and t[2] != victim
                    and abs(t[3] - low) < 1e-6]
            if heir or runner.t() - t0 > 60:
                break
            await clock.sleep(0.05)
        await clock.sleep(0.5)
        res["kill_wall"] = kill_wall
        runner.settings = dataclasses.replace(runner.settings, land_timeout_s=1.0)
        runner.abort("benchmark done")

    def on_runner(runner, control):
        tasks.append(asyncio.ensure_future(scenario(runner, control)))

    asyncio.run(run_flight(cfg, out_dir=out, sim=sim, on_runner=on_runner))
    for t in tasks:
        if t.done() and not t.cancelled() and t.exception() is not None:
            raise t.exception()
    victim = res.get("victim")
    if victim is None or victim not in lost_at:
        res.setdefault("error", "victim never LOST")
        return res
    hb_w, hb_c = last_hb[victim]
    lost_w, lost_c = lost_at[victim]
    after = [t for t in targets if t[0] >= lost_w and t[2] != victim]
    heir = [t for t in after if abs(t[3] - low) < 1e-6]
    if not heir:
        res["error"] = "no heir target"
        return res
    hw, hc, hsid, _ = heir[0]
    # the compute of the observation(s) that led to the heir's target (same _step)
    step = [x for x in handles if lost_w <= x[0] <= hw]
    res.update(
        heir=hsid, heir_as_predicted=hsid == res["predicted_heir"],
        silence_to_lost_clock_s=lost_c - hb_c,
        processing_wall_ms=(hw - lost_w) * 1e3, processing_clock_ms=(hc - lost_c) * 1e3,
        total_wall_s=hw - hb_w, total_clock_s=hc - hb_c,
        kill_to_last_hb_wall_ms=(hb_w - res.pop("kill_wall")) * 1e3,
        handle_ms=sum(x[1] for x in step) * 1e3, handle_calls=[x[2] for x in step],
        first_target_after_lost_wall_ms=(after[0][0] - lost_w) * 1e3 if after else None,
        loadavg_1m=os.getloadavg()[0],
    )
    return res


def part_latency(args) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="gcs_bench_") as tmp:
        for k in range(args.repeats):
            d = Path(tmp) / f"latency{k}"
            d.mkdir()
            r = _latency_once(args.latency_vehicles, args.speedup, args.seed + k, d)
            rows.append(r)
            if "error" in r:
                print(f"latency seed {r['seed']}: {r['error']}", flush=True)
                continue
            print(f"latency seed {r['seed']}: victim {r['victim']} heir {r['heir']} "
                  f"(predicted {r['predicted_heir']})  silence->LOST {r['silence_to_lost_clock_s']:.3f} s clock  "
                  f"LOST->heir target {r['processing_wall_ms']:.1f} ms wall "
                  f"({r['processing_clock_ms']:.1f} ms clock; strategy {r['handle_ms']:.2f} ms "
                  f"{'+'.join(r['handle_calls'])})  total {r['total_clock_s']:.3f} s clock  "
                  f"load {r['loadavg_1m']:.2f}", flush=True)
    ok = [r for r in rows if "error" not in r]
    if ok:
        p = [r["processing_wall_ms"] for r in ok]
        tot = [r["total_clock_s"] for r in ok]
        lost_s = ok[0]["lost_s"]
        print(f"latency over {len(ok)} runs: processing mean {statistics.mean(p):.1f} ms, max {max(p):.1f} ms; "
              f"total mean {statistics.mean(tot):.3f} s, max {max(tot):.3f} s (goal {lost_s:g} s + "
              f"{LATENCY_GOAL_S * 1e3:.0f} ms: {'met' if max(tot) < lost_s + LATENCY_GOAL_S else 'NOT met'})")
    return rows


# ---------------------------------------------------------------------------- wall
def part_wall(args) -> list[dict]:
    rows = []
    locus = os.path.join(os.path.dirname(sys.executable), "locus")
    base = [locus] if os.path.exists(locus) else [sys.executable, "-m", "gcs.cli"]
    with tempfile.TemporaryDirectory(prefix="gcs_bench_") as tmp:
        for k in range(args.repeats):
            seed = args.seed + k
            out = Path(tmp) / f"wall{seed}"
            cmd = base + ["fly", "--sim", str(args.wall_vehicles), "--speedup", "10", "--seed", str(seed),
                          "--quiet", "--out", str(out)]
            t0 = time.monotonic()
            proc = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True)
            wall = time.monotonic() - t0
            r = {"seed": seed, "wall_s": wall, "returncode": proc.returncode, "loadavg_1m": os.getloadavg()[0]}
            try:
                summary = json.loads((out / "summary.json").read_text())
                r.update(end_reason=summary["end_reason"], found=summary["found"],
                         distance_to_true_max_m=summary["distance_to_true_max_m"],
                         duration_s=summary["duration_s"], waypoints=summary["extra"].get("waypoints"),
                         losses=len(summary["losses"]))
            except (OSError, KeyError, ValueError) as exc:
                r["error"] = f"{exc}; stderr: {proc.stderr[-300:]}"
            rows.append(r)
            if "error" in r:
                print(f"wall seed {seed}: {wall:.1f} s, {r['error']}", flush=True)
                continue
            d = r["distance_to_true_max_m"]
            print(f"wall seed {seed}: {wall:.1f} s wall (goal < {WALL_GOAL_S:.0f} s: "
                  f"{'met' if wall < WALL_GOAL_S else 'NOT met'})  end {r['end_reason']}  found {r['found']}  "
                  f"distance {d if d is None else round(d, 2)} m  survey {r['duration_s']:.0f} s clock, "
                  f"{r['waypoints']} waypoints, {r['losses']} losses  load {r['loadavg_1m']:.2f}", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("cpu", "latency", "wall", "all"), default="all")
    parser.add_argument("--vehicles", type=int, default=50, help="cpu: vehicles (default 50)")
    parser.add_argument("--seconds", type=float, default=30.0, help="cpu idle: wall seconds measured")
    parser.add_argument("--fly-seconds", type=float, default=75.0, help="cpu flying: wall seconds measured")
    parser.add_argument("--latency-vehicles", type=int, default=10)
    parser.add_argument("--wall-vehicles", type=int, default=10)
    parser.add_argument("--speedup", type=float, default=1.0, help="latency: speed-up of the flights")
    parser.add_argument("--repeats", type=int, default=None,
                        help="latency flights (default 5) / wall runs (default 3)")
    parser.add_argument("--seed", type=int, default=1, help="first seed")
    parser.add_argument("--cprofile", metavar="FILE",
                        help="cpu: cProfile the windows into FILE.idle and FILE.flying")
    parser.add_argument("--rcvbuf", type=int, metavar="BYTES",
                        help="cpu: experiment: set SO_RCVBUF of the GCS link's socket (default: OS default)")
    parser.add_argument("--out", metavar="FILE", help="write all results to this JSON file")
    args = parser.parse_args()
    results: dict = {}
    parts = ("cpu", "latency", "wall") if args.part == "all" else (args.part,)
    for part in parts:
        a = argparse.Namespace(**vars(args))
        if a.repeats is None:
            a.repeats = 5 if part == "latency" else 3
        results[part] = {"cpu": part_cpu, "latency": part_latency, "wall": part_wall}[part](a)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=1, default=str)


if __name__ == "__main__":
    main()
