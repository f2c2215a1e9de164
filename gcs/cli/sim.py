"""``locus sim``: run N emulated ArduCopters in one process, for any MAVLink GCS.

Either every vehicle talks to one GCS UDP port (``--gcs udpout:127.0.0.1:14550``, as
QGroundControl listens), or each vehicle serves TCP on ``--port-base + 10 k`` (as SITL
instance k does on 5760 + 10 k). ``--companion-port-base P`` gives vehicle k (from 1)
a companion-computer port, TCP P + k - 1, for ``locus co2-bridge``; the vehicles route
MAVLink between it and the GCS as ArduPilot does. Faults are scheduled in simulated seconds.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from dataclasses import replace

import numpy as np

from gcs.cli.common import UsageError, deprecated
from gcs.keys import load_signing_key
from mavlink_sim import wire
from mavlink_sim.plume import Co2Sensor, GaussianPlume, NormalisedPlume
from mavlink_sim.sensor import Sba5Sensor, parse_sensor_option
from mavlink_sim.swarm import EmulatorClock, Fault, Swarm, SwarmConfig
from missions.geo import GlobalPoint

__all__ = ["add_parser", "parse_fail", "parse_fault", "run", "wind_towards_rad"]

PLUME_CHOICES = ("smooth", "perturbed", "dragonfly", "none")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="run an emulated ArduCopter swarm that speaks MAVLink 2",
        description=(
            "Run N emulated ArduCopter vehicles (MAVLink 2, sysids 1..N) with a CO2 sensor "
            "reporting NAMED_VALUE_FLOAT 'CO2' in ppm. Point QGroundControl, MAVProxy, MAVSDK "
            "or `locus fly` at them."
        ),
    )
    p.add_argument("--vehicles", type=int, default=1, metavar="N", help="number of vehicles (default 1)")
    p.add_argument("--speedup", type=float, default=1.0, metavar="S",
                   help="simulated seconds per wall second (default 1)")
    p.add_argument("--home", default="35.195006,-106.596133,1528", metavar="LAT,LON,ALT",
                   help="swarm origin: degrees and metres AMSL (default Balloon Fiesta Park)")
    p.add_argument("--spacing", type=float, default=3.0, metavar="M",
                   help="grid spacing of the launch points, m (default 3)")
    p.add_argument("--first-sysid", type=int, default=1, metavar="ID", help="sysid of vehicle 0 (default 1)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--gcs", action="append", metavar="URL",
                       help="send every vehicle to this GCS port, udpout:HOST:PORT, udp:HOST:PORT, "
                            "HOST:PORT or udpout://HOST:PORT (default udpout:127.0.0.1:14550; may repeat)")
    where.add_argument("--port-base", type=int, metavar="P",
                       help="one TCP server per vehicle on P + 10 k (SITL style, e.g. 5760)")
    p.add_argument("--companion-port-base", type=int, metavar="P",
                   help="give vehicle k (from 1) a companion-computer port, TCP P + k - 1, as a "
                        "Raspberry Pi on a TELEM port (`locus co2-bridge --connect tcp:127.0.0.1:P`); "
                        "each vehicle routes MAVLink between it and the GCS as ArduPilot does")
    p.add_argument("--plume", choices=PLUME_CHOICES, default="smooth",
                   help="CO2 field: the experiments' smooth or perturbed plume scaled to "
                        "--peak-ppm, the Dragonfly virtual plume, or none: no CO2 sensor on the "
                        "autopilot, which sends no CO2 (a companion's locus co2-bridge does; "
                        "--param SIM_CO2_ENABLE=1 sends the background) (default smooth)")
    p.add_argument("--source", default="40,30", metavar="E,N",
                   help="plume source east,north of the origin, m (default 40,30)")
    p.add_argument("--wind-from", type=float, default=270.0, metavar="DEG",
                   help="direction the wind blows from, degrees clockwise from north (default 270)")
    p.add_argument("--peak-ppm", type=float, default=200.0, metavar="PPM",
                   help="smooth/perturbed plume: ppm above background at the maximum (default 200)")
    p.add_argument("--background-ppm", type=float, default=420.0, metavar="PPM",
                   help="ambient CO2 (default 420)")
    p.add_argument("--co2-noise", type=float, default=0.0, metavar="PPM",
                   help="sensor noise standard deviation, ppm (default 0)")
    p.add_argument("--co2-hz", type=float, default=2.0, metavar="HZ", help="CO2 report rate (default 2)")
    p.add_argument("--co2-sensor", default="ideal", metavar="MODEL",
                   help="CO2 sensor behaviour: ideal (default: the plume at once, always) or sba5 "
                        "(an SBA-5: warm-up, auto-zero, response lag, noise; sends CO2_STATE), "
                        "optionally sba5:warmup_s=S,zero_s=S,zero_every_s=S,tau_s=S,noise_ppm=P")
    p.add_argument("--seed", type=int, default=0, metavar="K", help="seed of noise and link faults")
    p.add_argument("--ekf-ready-s", type=float, default=42.0, metavar="S",
                   help="simulated seconds after boot until the EKF uses GPS and a vehicle can "
                        "arm in GUIDED, as ArduCopter SITL (default 42; HOME comes at 20/42 of "
                        "it; 0: as soon as the GPS has its fix, 2 s after boot)")
    p.add_argument("--gps-fix-s", type=float, default=2.0, metavar="S",
                   help="simulated seconds after boot until the GPS has a 3D fix (default 2)")
    p.add_argument("--firmware", choices=("4.7", "4.5"), default="4.7",
                   help="ArduCopter generation whose parameter names the vehicles use: 4.7 "
                        "(MAV_SYSID, MAV_GCS_SYSID; default) or 4.5 (SYSID_THISMAV, SYSID_MYGCS)")
    p.add_argument("--dynamics", choices=("trapezoid", "arducopter"), default="trapezoid",
                   help="horizontal flight model: trapezoid (acceleration changes at once; "
                        "default) or arducopter (jerk-limited at PSC_JERK_XY as ArduCopter's "
                        "position controller: short hops take longer)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="parameter for every vehicle, e.g. FS_GCS_ENABLE=1 (may repeat)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing key file (64 hex digits, 32 bytes, or a passphrase)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--fail", action="append", default=[], metavar="SYSID[,SYSID]@T",
                   help="vehicles go silent and stop at T s, as a crash (as `locus fly --fail`; "
                        "may repeat)")
    p.add_argument("--kill", action="append", default=[], metavar="SYSID@T",
                   help=argparse.SUPPRESS)  # the old name of --fail
    p.add_argument("--cut", action="append", default=[], metavar="SYSID@T+D",
                   help="link down from T for D s (the vehicle keeps flying)")
    p.add_argument("--impair", action="append", default=[], metavar="SYSID[@T]:drop=P,delay=S,dup=P,reorder=P",
                   help="impair a link from T: percentages and a delay in seconds")
    p.add_argument("--sensor-fail", action="append", default=[], metavar="SYSID@T",
                   help="CO2 sensor stops reporting at T")
    p.add_argument("--drain", action="append", default=[], metavar="SYSID@T=PCT",
                   help="battery drops to PCT percent at T")
    p.add_argument("--faults-from-stdin", action="store_true",
                   help="read faults to apply now from standard input, one per line: "
                        "'fail 3', 'fail 5,6' (same tick), 'cut 2 30', 'sensor-fail 4', "
                        "'drain 1 15', 'impair 2 drop=10,delay=0.1'")
    p.add_argument("--quiet", action="store_true", help="no status lines")
    p.add_argument("--stats-json", metavar="FILE",
                   help="write link and vehicle counters here on exit")
    p.add_argument("--clock-file", metavar="PATH",
                   help="publish the simulated time into this small file after every tick, for "
                        "`locus fly --connect ... --sim-clock PATH` (its clock then keeps the "
                        "emulator's pace on a busy machine)")
    parent = p.add_argument_group(
        "for a parent process (locus fly --sim starts the emulator with these)")
    parent.add_argument("--ready-fd", type=int, metavar="FD",
                        help="write one line 'ready' to this inherited file descriptor once "
                             "every link is open and the swarm runs")
    parent.add_argument("--clock-fd", type=int, metavar="FD",
                        help="publish the simulated time into this inherited shared file "
                             "after every tick (mavlink_sim.clockshare)")
    parent.add_argument("--parent-pid", type=int, metavar="PID",
                        help="stop when process PID (the parent) is gone")
    parent.add_argument("--faults-at-origin", action="store_true",
                        help="with --faults-from-stdin: hold the scheduled faults until a line "
                             "'origin T' arrives; their times then count from simulated time T "
                             "(locus fly --sim sends its mission start, so --fail and --cut "
                             "times are mission times)")
    p.set_defaults(run=run)


def wind_towards_rad(wind_from_deg: float) -> float:
    """Meteorological wind direction (from, clockwise from north) to the plume's
    direction of travel (towards, counter-clockwise from east)."""
    return math.radians((90.0 - (wind_from_deg + 180.0)) % 360.0)


def _floats(text: str, n: int, what: str) -> list[float]:
    parts = text.split(",")
    try:
        values = [float(x) for x in parts]
    except ValueError:
        raise UsageError(f"{what} {text!r}: expected {n} comma-separated numbers") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise UsageError(f"{what} {text!r}: expected {n} comma-separated numbers")
    return values


def _sysid_at(text: str, what: str) -> tuple[int, float | None, str]:
    """'SYSID@REST' -> (sysid, None, REST); REST still to be parsed by the caller."""
    head, sep, rest = text.partition("@")
    try:
        sysid = int(head)
    except ValueError:
        raise UsageError(f"--{what} {text!r}: expected SYSID@TIME") from None
    return sysid, None, rest if sep else ""


def _time(text: str, option: str, whole: str) -> float:
    try:
        t = float(text)
    except ValueError:
        raise UsageError(f"--{option} {whole!r}: {text!r} is not a time in seconds") from None
    if not (math.isfinite(t) and t >= 0):
        raise UsageError(f"--{option} {whole!r}: time must be >= 0")
    return t


def parse_fault(option: str, text: str) -> Fault:
    """One fault option's value to a :class:`Fault` (raises UsageError)."""
    if option == "impair":
        head, sep, spec = text.partition(":")
        if not sep:
            raise UsageError(f"--impair {text!r}: expected SYSID[@T]:drop=P,delay=S,dup=P,reorder=P")
        sid_s, _, at_s = head.partition("@")
        try:
            sysid = int(sid_s)
        except ValueError:
            raise UsageError(f"--impair {text!r}: {sid_s!r} is not a system id") from None
        at = _time(at_s, option, text) if at_s else None
        kw = {}
        names = {"drop": "drop_pct", "delay": "delay_s", "dup": "duplicate_pct", "reorder": "reorder_pct"}
        for part in spec.split(","):
            key, eq, value = part.partition("=")
            if not eq or key not in names:
                raise UsageError(f"--impair {text!r}: unknown setting {part!r} (drop, delay, dup, reorder)")
            try:
                kw[names[key]] = float(value)
            except ValueError:
                raise UsageError(f"--impair {text!r}: {value!r} is not a number") from None
        return _fault("impair", sysid, at, option, text, **kw)
    sysid, _, rest = _sysid_at(text, option)
    if not rest:
        raise UsageError(f"--{option} {text!r}: expected SYSID@TIME")
    if option == "cut":
        t_s, plus, d_s = rest.partition("+")
        if not plus:
            raise UsageError(f"--cut {text!r}: expected SYSID@T+D")
        return _fault("cut", sysid, _time(t_s, option, text), option, text,
                      duration_s=_time(d_s, option, text))
    if option == "drain":
        t_s, eq, pct = rest.partition("=")
        if not eq:
            raise UsageError(f"--drain {text!r}: expected SYSID@T=PCT")
        try:
            remaining = float(pct)
        except ValueError:
            raise UsageError(f"--drain {text!r}: {pct!r} is not a percentage") from None
        return _fault("battery", sysid, _time(t_s, option, text), option, text, remaining_pct=remaining)
    kind = {"kill": "kill", "fail": "kill", "sensor-fail": "sensor"}[option]
    return _fault(kind, sysid, _time(rest, option, text), option, text)


def parse_fail(text: str, option: str = "fail") -> list[Fault]:
    """``--fail SYSID[,SYSID]@T`` (``--kill``, its old name): the crashes, all at T."""
    head, sep, t = text.partition("@")
    if not sep or not head:
        raise UsageError(f"--{option} {text!r}: expected SYSID[,SYSID]@T")
    return [parse_fault(option, f"{sid.strip()}@{t}") for sid in head.split(",")]


def _fault(kind: str, sysid: int, at: float | None, option: str, text: str, **kw) -> Fault:
    try:
        return Fault(kind, sysid, at, **kw)
    except ValueError as exc:
        raise UsageError(f"--{option} {text!r}: {exc}") from None


def _params(items: list[str], firmware: str = "4.7") -> dict[str, float]:
    from mavlink_sim.autopilot import param_table, resolve_param

    table = param_table(firmware)
    out = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq:
            raise UsageError(f"--param {item!r}: expected NAME=VALUE")
        real = resolve_param(name, firmware)
        if real is None:
            raise UsageError(f"--param {item!r}: unknown parameter {name}")
        name = real
        try:
            v = float(value)
        except ValueError:
            raise UsageError(f"--param {item!r}: {value!r} is not a number") from None
        lo, hi = table[name][2]
        if not lo <= v <= hi:
            raise UsageError(f"--param {item!r}: {name} must lie within {lo:g}..{hi:g}")
        out[name] = v
    return out


def parse_fault_line(line: str) -> list[Fault]:
    """One line of ``--faults-from-stdin`` to the faults it applies now (UsageError if bad)."""
    words = line.split()
    if not words:
        return []
    verb, rest = words[0], words[1:]

    def sysids(text: str) -> list[int]:
        try:
            return [int(x) for x in text.split(",")]
        except ValueError:
            raise UsageError(f"{line.strip()!r}: {text!r} is not a list of system ids") from None

    try:
        if verb in ("fail", "kill") and len(rest) == 1:
            return [Fault("kill", s) for s in sysids(rest[0])]
        if verb == "sensor-fail" and len(rest) == 1:
            return [Fault("sensor", s) for s in sysids(rest[0])]
        if verb == "cut" and len(rest) == 2:
            return [Fault("cut", s, duration_s=float(rest[1])) for s in sysids(rest[0])]
        if verb == "drain" and len(rest) == 2:
            return [Fault("battery", s, remaining_pct=float(rest[1])) for s in sysids(rest[0])]
        if verb == "impair" and len(rest) == 2:
            return [parse_fault("impair", f"{s}:{rest[1]}") for s in sysids(rest[0])]
    except ValueError as exc:
        raise UsageError(f"{line.strip()!r}: {exc}") from None
    raise UsageError(f"{line.strip()!r}: expected fail IDS | cut IDS SECONDS | sensor-fail IDS | "
                     "drain IDS PCT | impair IDS SETTINGS")


def shifted(faults: list[Fault], origin_s: float) -> list[Fault]:
    """Faults whose times counted from ``origin_s`` (a fault "now" happens at the origin)."""
    return [replace(f, at_s=origin_s + (f.at_s or 0.0)) for f in faults]


def _read_fault_lines(swarm: Swarm, stream, stop: threading.Event,
                      held: list[Fault] | None = None) -> None:
    for line in stream:
        if stop.is_set():
            return
        words = line.split()
        if words[:1] == ["origin"] and held is not None:
            try:
                origin_s = float(words[1]) if len(words) == 2 else math.nan
            except ValueError:
                origin_s = math.nan
            if not (math.isfinite(origin_s) and origin_s >= 0):
                print(f"locus sim: {line.strip()!r}: expected origin SECONDS", file=sys.stderr, flush=True)
                continue
            swarm.schedule_many(shifted(held, origin_s))
            held.clear()
            continue
        try:
            swarm.schedule_many(parse_fault_line(line))
        except (UsageError, ValueError) as exc:
            print(f"locus sim: {exc}", file=sys.stderr, flush=True)


def build_config(args: argparse.Namespace) -> SwarmConfig:
    lat, lon, alt = _floats(args.home, 3, "--home")
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise UsageError(f"--home {args.home!r}: latitude must be within -90..90, longitude -180..180")
    for name in ("speedup", "spacing", "peak_ppm", "background_ppm", "co2_hz"):
        value = getattr(args, name)
        if not (math.isfinite(value) and value > 0):
            raise UsageError(f"--{name.replace('_', '-')} must be > 0, got {value:g}")
    if not (math.isfinite(args.co2_noise) and args.co2_noise >= 0):
        raise UsageError(f"--co2-noise must be >= 0, got {args.co2_noise:g}")
    if args.spacing > 1000:
        raise UsageError(f"--spacing must be at most 1000 m (a launch grid on one field), got {args.spacing:g}")
    if args.speedup > 1000:
        raise UsageError(f"--speedup must be at most 1000, got {args.speedup:g}")
    source = tuple(_floats(args.source, 2, "--source"))
    wind = wind_towards_rad(args.wind_from)
    if args.plume == "none":
        sensor = None
    elif args.plume == "dragonfly":
        sensor = Co2Sensor(GaussianPlume(source_xy_m=source, wind_dir_rad=wind),
                           background_ppm=args.background_ppm)
    else:
        sensor = Co2Sensor(
            NormalisedPlume(source_xy_m=source, wind_dir_rad=wind, perturbed=args.plume == "perturbed"),
            ppm_per_unit=args.peak_ppm, background_ppm=args.background_ppm,
        )
    for name in ("ekf_ready_s", "gps_fix_s"):
        value = getattr(args, name)
        if not (math.isfinite(value) and 0 <= value <= 3600):
            raise UsageError(f"--{name.replace('_', '-')} must be within 0..3600 s, got {value:g}")
    params = _params(args.param, args.firmware)
    params.setdefault("SIM_CO2_HZ", args.co2_hz)
    if args.plume == "none":
        params.setdefault("SIM_CO2_ENABLE", 0)  # as an autopilot with no CO2 sensor
    if args.co2_noise:
        params.setdefault("SIM_CO2_NOISE", args.co2_noise)
    key = None
    if args.signing_key:
        try:
            key = load_signing_key(args.signing_key)
        except (OSError, ValueError) as exc:
            raise UsageError(f"--signing-key: {exc}") from None
    try:
        return SwarmConfig(
            vehicles=args.vehicles, home=GlobalPoint(lat, lon, alt), spacing_m=args.spacing,
            first_sysid=args.first_sysid, sensor=sensor, seed=args.seed, params=params,
            signing_key=key, gps_lock_s=args.gps_fix_s, ekf_ready_s=args.ekf_ready_s,
            firmware=args.firmware, dynamics=args.dynamics,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _check_output_file(path: str, option: str) -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option} {path}: is a directory")
    if not p.parent.is_dir():
        raise UsageError(f"{option} {path}: folder {p.parent} does not exist")
    if p.exists():
        raise UsageError(f"{option} {path}: already exists (not overwritten)")
    if not os.access(p.parent, os.W_OK):
        raise UsageError(f"{option} {path}: folder {p.parent} is not writable")


def _exit_with_parent(parent_pid: int, stop: threading.Event) -> None:
    """Stop when ``parent_pid`` is no longer this process's parent (it died: we were
    re-parented). Linux also sends SIGTERM at once when the parent dies (PR_SET_PDEATHSIG);
    the watch thread is the portable fallback and closes that call's race."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while not stop.wait(0.5):
            if os.getppid() != parent_pid:
                print("locus sim: parent process gone; stopping", file=sys.stderr, flush=True)
                stop.set()
                return

    if os.getppid() != parent_pid:
        stop.set()
        return
    threading.Thread(target=watch, daemon=True, name="parent watch").start()


def _inherited_fd(fd: int | None, option: str) -> int | None:
    if fd is None:
        return None
    try:
        os.fstat(fd)
    except OSError:
        raise UsageError(f"{option} {fd}: not an open file descriptor") from None
    return fd


def run(args: argparse.Namespace) -> int:
    config = build_config(args)
    try:
        sba5 = parse_sensor_option(args.co2_sensor)
    except ValueError as exc:
        raise UsageError(f"--co2-sensor {exc}") from None
    if args.stats_json:
        _check_output_file(args.stats_json, "--stats-json")
    ready_fd = _inherited_fd(args.ready_fd, "--ready-fd")
    clock_fd = _inherited_fd(args.clock_fd, "--clock-fd")
    if args.clock_file is not None:
        if clock_fd is not None:
            raise UsageError("--clock-file and --clock-fd: give one")
        from mavlink_sim.clockshare import ClockFileError, open_clock_file

        try:
            clock_fd = open_clock_file(args.clock_file, create=True)
        except ClockFileError as exc:
            raise UsageError(f"--clock-file {exc}") from None
    if args.kill:
        deprecated("sim", "--kill", "--fail")
    faults = [f for opt in ("fail", "kill") for text in getattr(args, opt) for f in parse_fail(text, opt)]
    faults += [parse_fault(opt, text)
               for opt in ("cut", "impair", "sensor-fail", "drain")
               for text in getattr(args, opt.replace("-", "_"))]
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be > 0, got {args.duration:g}")
    if args.faults_at_origin and not args.faults_from_stdin:
        raise UsageError("--faults-at-origin waits for 'origin T' on standard input: add --faults-from-stdin")
    swarm = Swarm(config, clock=EmulatorClock(args.speedup))
    held: list[Fault] | None = None
    if sba5 is not None and args.plume == "none":
        raise UsageError("--co2-sensor sba5 with --plume none: the autopilot has no CO2 sensor then")
    if sba5 is not None:  # issue 15: each vehicle's own SBA-5 model, seeded from --seed
        seeds = np.random.SeedSequence([args.seed, 15]).spawn(len(swarm.vehicles))
        for v, seed in zip(swarm.vehicles, seeds):
            v.co2_sensor = Sba5Sensor(sba5, np.random.default_rng(seed))
    try:
        for f in faults:
            if f.sysid not in swarm.by_sysid:
                raise ValueError(f"no vehicle with system id {f.sysid}")
        if args.faults_at_origin:
            held = list(faults)  # scheduled when the parent says when its mission started
        else:
            for f in faults:
                swarm.schedule(f)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.companion_port_base is not None and not (
            1 <= args.companion_port_base <= 65535 - (config.vehicles - 1)):
        raise UsageError(f"--companion-port-base {args.companion_port_base}: ports out of range")
    try:
        if args.port_base is not None:
            if not 1 <= args.port_base <= 65535 - 10 * (config.vehicles - 1):
                raise UsageError(f"--port-base {args.port_base}: ports out of range")
            servers = swarm.add_tcp_servers(args.port_base)
            where = ", ".join(f"{v.sysid}: {s.name}" for v, s in zip(swarm.vehicles, servers))
        else:
            for url in args.gcs or ["udpout:127.0.0.1:14550"]:
                try:
                    kind, host, port = wire.parse_link_url(url, outbound=True)
                except ValueError as exc:
                    raise UsageError(f"--gcs {exc}") from None
                if kind != "udpout":
                    raise UsageError(f"--gcs {url!r}: only udpout:HOST:PORT (or udp:HOST:PORT, "
                                     "HOST:PORT, udpout://HOST:PORT) is supported")
                swarm.add_udp_gcs(host, port)
            where = ", ".join(ep.name for ep in swarm.endpoints)
        if args.companion_port_base is not None:
            companions = swarm.add_companion_servers(args.companion_port_base)
            where += "; companions " + ", ".join(
                f"{v.sysid}: {s.name.split()[-1]}" for v, s in zip(swarm.vehicles, companions))
    except OSError as exc:
        swarm.close()
        raise UsageError(f"cannot open sockets: {exc}") from None
    if not args.quiet:
        ids = [v.sysid for v in swarm.vehicles]
        print(f"locus sim: {len(ids)} vehicle(s), sysids {ids[0]}..{ids[-1]}, speed-up {args.speedup:g}, "
              f"plume {args.plume}; links {where}", flush=True)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    if args.parent_pid is not None:
        _exit_with_parent(args.parent_pid, stop)
    on_time = None
    if clock_fd is not None:
        from mavlink_sim.clockshare import ClockPublisher

        on_time = ClockPublisher(clock_fd).publish
    if ready_fd is not None:
        try:
            os.write(ready_fd, b"ready\n")
        except OSError:
            pass  # the parent is gone; the parent watch stops us
    if args.faults_from_stdin:
        threading.Thread(target=_read_fault_lines, args=(swarm, sys.stdin, stop, held), daemon=True,
                         name="fault lines").start()
    try:
        swarm.run(duration_s=args.duration, stop=stop, on_time=on_time)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        stats = swarm.stats()
        swarm.close()
    if args.stats_json:
        from missions import strict_json

        with open(args.stats_json, "x") as fh:
            fh.write(strict_json.dumps(stats, indent=2, nonfinite="null") + "\n")
    if not args.quiet:
        print(f"locus sim: stopped at t = {stats['sim_time_s']:.1f} s simulated "
              f"(slip {stats['slip_s']:.2f} s)", file=sys.stderr)
    return 0
