"""``locus fly``: fly a LoCUS (or MoBS) survey over MAVLink and heal it when drones are lost.

``--sim N`` starts the built-in emulator (N ArduCopters, real loopback UDP) and flies the
whole survey against it, with scheduled losses; ``--connect URL`` flies real vehicles or an
emulator / SITL started separately. Outputs go to a new run folder.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import os
import signal
import stat
import sys
import time
from pathlib import Path

from gcs.cli.common import UsageError, new_output_dir

__all__ = ["add_parser", "run"]

#: Exit statuses of ``locus fly`` (documented in docs/user-guide.md, "Exit status").
EXIT_FOUND = 0  # the survey ended by its convergence rule with a live swarm: maximum found
EXIT_FLIGHT = 1  # the flight could not start or failed (links, no vehicle, pre-flight)
EXIT_USAGE = 2  # bad command line or configuration (raised as UsageError)
EXIT_NOT_FOUND = 3  # flown, but ended without finding the maximum (time limit, all lost, abort, ...)
EXIT_KILLED = 4  # the operator killed the vehicles (disarmed in the air)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fly",
        help="fly a LoCUS survey over MAVLink (emulated with --sim, or real with --connect)",
        description=(
            "Fly a CO2 plume survey: pre-flight checks, take-off, Archimedean spiral search, "
            "gradient following to the maximum, heir recovery when a vehicle's heartbeat is "
            "lost, and home. Writes flight.tlog, summary.json, samples.csv, tracks.csv, "
            "flight.geojson, flight.kml, map.png and timeseries.png into the run folder (the "
            "same files `locus replay` writes of the tlog)."
        ),
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument("--sim", type=int, metavar="N", help="start N emulated vehicles and fly them")
    where.add_argument("--connect", action="append", metavar="URL",
                       help="vehicle link as pymavlink, MAVProxy or MAVSDK spell it: udp:HOST:PORT "
                            "or HOST:PORT (listen), udpin:, udpout:, udpbcast:, tcp:, tcpin:, "
                            "/dev/ttyUSB0[,BAUD], COM3, udp://:14540, udpin://, udpout://, tcp://, "
                            "tcpin://, serial:///dev/ttyUSB0:BAUD (docs/user-guide.md, \"Connection "
                            "strings\"; may repeat: one per vehicle, or one shared radio)")
    where.add_argument("--resume", metavar="RUN_DIR",
                       help="carry on the survey of a ground station that died (its run folder: "
                            "links, configuration and mission state come from its journal)")
    p.add_argument("--baud", type=int, metavar="BAUD",
                   help="baud rate of a serial --connect given without one (default 57600)")
    p.add_argument("--config", metavar="FILE", help="mission.toml (see docs/examples/mission.toml)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one configuration key, e.g. survey.healing=none (may repeat)")
    p.add_argument("--algorithm", choices=("locus", "mobs", "spokes-recruit", "sub-swarms"),
                   help="survey strategy (default locus; hybrids: spokes-recruit, sub-swarms)")
    p.add_argument("--healing", choices=("heal", "none", "freeze"), help="LoCUS healing mode")
    p.add_argument("--end", choices=("home", "land"), help="after the survey: RTL (default) or land")
    p.add_argument("--out", metavar="DIR", help="run folder, new or empty (default runs/<timestamp>)")
    p.add_argument("--quiet", action="store_true", help="no live table; only the summary")
    p.add_argument("--log-style", choices=("table", "plain", "json"),
                   help="live table (default on a terminal), plain event lines, or JSON lines")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file")
    p.add_argument("--forward", action="append", metavar="URL",
                   help="also send all vehicle traffic here, e.g. udpout:127.0.0.1:14550 for QGroundControl")
    p.add_argument("--print-config", action="store_true", help="print the default mission.toml and exit")
    p.add_argument("--dashboard", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="serve the web dashboard (default 127.0.0.1:8765; on another address "
                        "actions need the token printed at start)")
    p.add_argument("--tiles", metavar="PATH",
                   help="with --dashboard: an offline basemap (an MBTiles or PMTiles file, or a "
                        "z/x/y folder of PNG/JPEG tiles), served by the ground station itself")
    p.add_argument("--yes", action="store_true",
                   help="with --connect: take off as soon as every expected vehicle is ready, "
                        "without asking (scripted flights); by default the operator says go")
    p.add_argument("--allow-fewer", action="store_true",
                   help="with --yes: take off with the vehicles that are ready when "
                        "preflight.prearm_timeout_s ends, if fewer than expected are")
    p.add_argument("--sim-clock", metavar="PATH",
                   help="with --connect to an emulator started on its own with `locus sim "
                        "--clock-file PATH`: follow its simulated time (at --speedup), so a busy "
                        "machine slowing the emulator does not make its vehicles look lost")
    sim = p.add_argument_group("emulated flights (--sim)")
    sim.add_argument("--speedup", type=float, default=None, metavar="S",
                     help="simulated seconds per wall second (default 10); with --connect, the "
                          "speed-up of an emulator started separately (default 1: real time)")
    sim.add_argument("--fail", action="append", default=[], metavar="SYSID[,SYSID]@T",
                     help="vehicles crash (go silent) at T simulated seconds (may repeat)")
    sim.add_argument("--cut", action="append", default=[], metavar="SYSID@T+D",
                     help="a vehicle's link is down from T for D seconds")
    sim.add_argument("--loss", type=float, default=0.0, metavar="PCT",
                     help="random frame loss on every link, percent (default 0)")
    sim.add_argument("--seed", type=int, default=0, metavar="K", help="emulator and mission seed")
    sim.add_argument("--source", default="40,30", metavar="E,N",
                     help="plume source east,north of vehicle 1's home, m (default 40,30)")
    sim.add_argument("--wind-from", type=float, default=270.0, metavar="DEG",
                     help="wind direction, degrees from north it blows from (default 270)")
    sim.add_argument("--plume", choices=("smooth", "perturbed"), default="smooth", help="plume field")
    p.set_defaults(run=run)


def _faults(args) -> list[str]:
    out: list[str] = []
    for text in args.fail:
        head, sep, t = text.partition("@")
        if not sep or not head:
            raise UsageError(f"--fail {text!r}: expected SYSID[,SYSID]@T")
        for sid in head.split(","):
            if not sid.strip().isdigit():
                raise UsageError(f"--fail {text!r}: {sid!r} is not a system id")
            try:
                if not (math.isfinite(float(t)) and float(t) >= 0):
                    raise ValueError
            except ValueError:
                raise UsageError(f"--fail {text!r}: {t!r} is not a time >= 0") from None
            out += ["--fail", f"{int(sid)}@{t}"]
    for text in args.cut:
        from gcs.cli.sim import parse_fault

        f = parse_fault("cut", text)
        if f.sysid > args.sim:
            raise UsageError(f"--cut {text!r}: no vehicle {f.sysid} (there are {args.sim})")
        out += ["--cut", text]
    for i in range(0, len(out), 2):
        sid = int(out[i + 1].split("@")[0])
        if not 1 <= sid <= args.sim:
            raise UsageError(f"--fail: no vehicle {sid} (there are {args.sim})")
    # the times are mission times: the emulator holds the faults until the session tells it
    # when the mission started (gcs.session, "origin T" on the emulator's standard input)
    return ["--faults-at-origin", *out] if out else out


def _overrides(args) -> dict[str, object]:
    over: dict[str, object] = {}
    for item in args.set:
        key, eq, value = item.partition("=")
        if not eq or "." not in key:
            raise UsageError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        try:
            over[key] = json.loads(value)
        except json.JSONDecodeError:
            over[key] = value
    if args.algorithm:
        over["mission.algorithm"] = args.algorithm
    if args.healing:
        over["survey.healing"] = args.healing
    if args.end:
        over["mission.end"] = args.end
    if args.sim is not None:
        over.setdefault("mission.seed", args.seed)
    return over


def _out_dir(path: str | None) -> Path:
    if path is None:
        base = Path("runs")
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = base / stamp
        k = 1
        while out.exists():
            k += 1
            out = base / f"{stamp}-{k}"
        out.mkdir(parents=True)
        return out
    out = new_output_dir(path)
    out.mkdir(exist_ok=True)
    return out


def _tidy_failed_run(out: Path, *, remove_folder: bool) -> list[str]:
    """A flight that never started leaves no empty run folder behind: empty files go, and
    the folder too if nothing is left; returns the names kept (e.g. the emulator's log)."""
    for f in out.iterdir():
        if f.is_file() and f.stat().st_size == 0:
            f.unlink()
    kept = sorted(f.name for f in out.iterdir())
    if not kept and remove_folder:
        out.rmdir()
    return kept


def _stdin_is_interactive() -> bool:
    """Operator commands come from a terminal or a pipe (not /dev/null or a file)."""
    try:
        mode = os.fstat(sys.stdin.fileno()).st_mode
    except (OSError, ValueError):
        return False
    return sys.stdin.isatty() or stat.S_ISFIFO(mode)


class OperatorControls:
    """Lines typed: before take-off ``go`` (``go fewer`` to take off with fewer vehicles
    than expected); while flying ``pause``, ``resume``, ``abort`` (all RTL) and ``kill``
    (disarm every vehicle at once; asks to type ``kill`` again to confirm)."""

    def __init__(self, holder: dict, display, *, dashboard: bool = False):
        self.holder = holder
        self.display = display
        self.dashboard = dashboard
        self.armed_kill = False
        self._pending = b""

    def on_input(self) -> None:
        """Every complete line waiting on standard input. Read from the descriptor, not
        through ``sys.stdin``'s buffer: a buffered reader would keep the second of two lines
        that arrived together until more input came (the loop is told only of new bytes)."""
        fd = sys.stdin.fileno()
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            return
        if not data:  # end of input: stop listening
            asyncio.get_running_loop().remove_reader(fd)
            gate = self.holder.get("gate")
            if gate is not None and gate.go_sysids is None and not self.dashboard and not self.holder.get("yes"):
                gate.fail("the terminal's input ended before the go, and there is no dashboard: "
                          "nobody is left to say go")
            return
        self._pending += data
        *lines, self._pending = self._pending.split(b"\n")
        for line in lines:
            self.on_line(line.decode("utf-8", "replace"))

    def on_line(self, line: str) -> None:
        """One line typed."""
        word = " ".join(line.strip().lower().split())
        runner = self.holder.get("runner")
        gate = self.holder.get("gate")
        if runner is None and gate is not None and word in ("go", "go fewer", "go-fewer"):
            try:
                result = gate.go(fewer=word != "go", by="terminal")
            except ValueError as exc:
                hint = " (type go fewer)" if "confirm taking off with fewer" in str(exc) else ""
                print(f"locus fly: {exc}{hint}", file=sys.stderr, flush=True)
            else:
                print(f"locus fly: {result['text']}", file=sys.stderr, flush=True)
            return
        if runner is None or not word:
            if word:
                print(f"locus fly: {word!r} before take-off: type go when the vehicles are ready",
                      file=sys.stderr, flush=True)
            return
        if word == "pause":
            runner.pause()
        elif word == "resume":
            runner.resume()
        elif word == "abort":
            print("locus fly: aborting: every vehicle returns home", file=sys.stderr)
            runner.abort("aborted by operator")
        elif word == "kill" and not self.armed_kill:
            self.armed_kill = True
            print("locus fly: KILL disarms every vehicle in the air (they fall). Type kill again "
                  "to confirm, anything else to cancel.", file=sys.stderr, flush=True)
            return
        elif word == "kill":
            print("locus fly: killing: disarming every vehicle", file=sys.stderr)
            asyncio.ensure_future(runner.kill())
        else:
            print(f"locus fly: unknown command {word!r} (pause, resume, abort, kill)", file=sys.stderr)
        self.armed_kill = False


def open_tileset(args):
    """``--tiles PATH`` opened (None without it); a bad one is a usage error (exit 2)."""
    if getattr(args, "tiles", None) is None:
        return None
    if args.dashboard is None:
        raise UsageError("--tiles is the dashboard's basemap: it needs --dashboard")
    from gcs.dashboard.tiles import TilesError, open_tiles

    try:
        return open_tiles(args.tiles)
    except TilesError as exc:
        raise UsageError(str(exc)) from None


def announce_dashboard(server) -> None:
    """Print where the dashboard is (and its token) on stderr, before anything else."""
    print(f"dashboard: {server.operator_url}", file=sys.stderr, flush=True)
    if server.requires_token:
        print(f"dashboard: operator token {server.token} (viewers without it are read-only)",
              file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from gcs.cli.emulator import SimSetup
    from gcs.config import ConfigError, default_toml, load_config
    from gcs.display import Display
    from gcs.outputs import summary_text
    from gcs.session import FlightError, run_flight
    from locus_mavlink.urls import canonical_url

    if args.print_config:
        sys.stdout.write(default_toml())
        return 0
    resume = None
    if args.resume is not None:
        resume, cfg = _resumable(args)
    elif args.sim is None and not args.connect:
        raise UsageError("one of --sim N, --connect URL or --resume RUN_DIR is required")
    if args.dashboard is not None:
        from gcs.dashboard.server import DashboardError, parse_bind

        try:
            parse_bind(args.dashboard)
        except DashboardError as exc:
            raise UsageError(str(exc)) from None
    tileset = open_tileset(args)
    if resume is None:
        try:
            cfg = load_config(args.config, _overrides(args))
        except ConfigError as exc:
            raise UsageError(str(exc)) from None
    else:
        h = resume.header
        args.connect = [str(u) for u in h.get("links", [])]
        args.speedup = float(h.get("speedup", 1.0))
        args.signing_key = h.get("signing_key_file")
        args.forward = [str(u) for u in h.get("forward", [])] or None
        args.sim_clock = h.get("sim_clock")
    sim = None
    if args.speedup is None:
        args.speedup = 10.0 if args.sim is not None else 1.0
    if not (math.isfinite(args.speedup) and 0 < args.speedup <= 100):
        raise UsageError(f"--speedup must be within (0, 100], got {args.speedup:g}")
    if args.sim is not None:
        if not 1 <= args.sim <= 254:
            raise UsageError(f"--sim {args.sim}: between 1 and 254 vehicles")
        try:
            e, n = (float(x) for x in args.source.split(","))
        except ValueError:
            raise UsageError(f"--source {args.source!r}: expected E,N in metres") from None
        if not 0 <= args.seed < 2**32:
            raise UsageError(f"--seed {args.seed}: expected 0 .. 2**32-1")
        sim = SimSetup(vehicles=args.sim, speedup=args.speedup, seed=args.seed, faults=_faults(args),
                       source_m=(e, n), wind_from_deg=args.wind_from, plume=args.plume,
                       loss_pct=args.loss, background_ppm=cfg.survey.background_ppm)
        try:  # what the emulator child would refuse is refused here, before it starts
            sim.validate()
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    elif args.fail or args.cut or args.loss:
        raise UsageError("--fail, --cut and --loss schedule faults in the emulator: use them with --sim")
    clock_factory = None
    if args.sim_clock is not None:
        if not args.connect:
            raise UsageError("--sim-clock follows an emulator started on its own: use it with --connect")
        clock_factory = _following_clock(args.sim_clock, args.speedup)
    if args.baud is not None and args.baud <= 0:
        raise UsageError(f"--baud {args.baud}: a baud rate must be > 0")
    try:  # one parser of connection strings (locus_mavlink.urls); the links get its canonical form
        args.connect = [canonical_url(u, baud=args.baud) for u in args.connect or []] or None
        args.forward = [canonical_url(u, outbound=True)
                        for u in args.forward or list(cfg.links.forward or [])] or None
    except ValueError as exc:
        flag = "--connect" if any(str(exc).startswith(repr(u)) for u in args.connect or []) else "--forward"
        raise UsageError(f"{flag} {exc}") from None
    if args.allow_fewer and not args.yes:
        raise UsageError("--allow-fewer goes with --yes (an operator confirms fewer with go fewer)")
    go = None
    if args.connect is not None and resume is None:
        go = "yes" if args.yes else "operator"
        if go == "operator" and args.dashboard is None and not _stdin_is_interactive():
            raise UsageError("nobody can say go: stdin is not a terminal and there is no --dashboard; "
                             "give --yes for a scripted flight")
    if logging.getLogger().level > logging.INFO:  # the display shows link changes itself
        logging.getLogger("gcs.fleet").setLevel(logging.ERROR)
    if resume is not None:
        existed, out = True, resume.path.parent
    else:
        existed = args.out is not None and Path(args.out).exists()
        out = _out_dir(args.out)
    style = "quiet" if args.quiet else args.log_style or ("table" if sys.stdout.isatty() else "plain")
    display = Display(style)
    holder: dict = {}

    async def main():
        loop = asyncio.get_running_loop()
        presses = {"n": 0}

        def on_sigint() -> None:
            presses["n"] += 1
            runner = holder.get("runner")
            if presses["n"] == 1 and runner is not None:
                print("locus fly: aborting: every vehicle returns home (Ctrl-C again to leave now)",
                      file=sys.stderr)
                runner.abort("aborted by operator")
            else:
                raise KeyboardInterrupt

        loop.add_signal_handler(signal.SIGINT, on_sigint)
        loop.add_signal_handler(signal.SIGTERM, on_sigint)
        holder["yes"] = go != "operator"
        if _stdin_is_interactive():
            controls = OperatorControls(holder, display, dashboard=args.dashboard is not None)
            loop.add_reader(sys.stdin.fileno(), controls.on_input)
        return await run_flight(cfg, out_dir=out, connect=args.connect, sim=sim, display=display,
                                signing_key_file=args.signing_key, forward=args.forward,
                                on_runner=lambda r, _control: holder.__setitem__("runner", r),
                                speedup=args.speedup if args.connect else None,
                                dashboard=args.dashboard, on_dashboard=announce_dashboard,
                                dashboard_tiles=tileset,
                                resume_from=resume, clock_factory=clock_factory,
                                sim_clock=str(Path(args.sim_clock).resolve()) if args.sim_clock else None,
                                go=go, allow_fewer=args.allow_fewer,
                                on_gate=lambda gate: holder.__setitem__("gate", gate))

    try:
        record = asyncio.run(main())
    except FlightError as exc:
        print(f"locus fly: {exc}", file=sys.stderr)
        kept = _tidy_failed_run(out, remove_folder=not existed)
        if kept:
            print(f"locus fly: kept in {out}: {', '.join(kept)}", file=sys.stderr)
        return EXIT_FLIGHT
    text = summary_text(record)
    status = exit_status(record)
    if style == "json":
        print(json.dumps({"event": "summary", "run_folder": str(out), "text": text,
                          "outcome": str(record.outcome), "exit_status": status}))
    else:
        print(text)
        print(f"run folder: {out}")
    return status


#: Real seconds without a tick of a separately started emulator before its clock is
#: taken for gone (then the ground station's clock runs on, and its vehicles go LOST).
SIM_CLOCK_GONE_S = 10.0


def _following_clock(path: str, speedup: float):
    """A factory of clocks that follow the emulator publishing its time into ``path``."""
    from gcs.cli.emulator import EMULATOR_CLOCK_LEAD_S
    from gcs.clock import FollowingClock
    from mavlink_sim.clockshare import ClockFileError, ClockReader, open_clock_file

    try:
        fd = open_clock_file(path, create=False)
    except ClockFileError as exc:
        raise UsageError(f"--sim-clock {exc}") from None
    reader = ClockReader(fd)
    os.close(fd)  # the mapping stays

    def make(start_unix_s: float | None):
        holder: list = []

        def read():
            sample = reader()
            if sample is not None and holder and time.monotonic() - sample[1] > SIM_CLOCK_GONE_S:
                holder[0].release()  # the emulator stopped: vehicle time runs on freely
            return sample

        clock = FollowingClock(speedup, read, max_lead_s=EMULATOR_CLOCK_LEAD_S, start_unix_s=start_unix_s)
        holder.append(clock)
        return clock

    return make


#: What ``--resume`` takes from the journal, so may not be given again.
_FROM_THE_JOURNAL = ("config", "set", "algorithm", "healing", "end", "out", "signing_key", "forward",
                     "speedup", "fail", "cut", "loss", "source", "sim_clock")


def _resumable(args):
    """The journal of ``--resume RUN_DIR`` and the flight's configuration, or a UsageError
    saying why that folder cannot be resumed."""
    from gcs.config import ConfigError, FlyConfig
    from gcs.journal import JOURNAL_NAME, JournalError, read_journal

    defaults = {"set": [], "fail": [], "cut": [], "loss": 0.0, "source": "40,30"}
    given = [name for name in _FROM_THE_JOURNAL
             if getattr(args, name, None) not in (None, defaults.get(name))]
    if given:
        flags = ", ".join("--" + n.replace("_", "-") for n in given)
        raise UsageError(f"--resume takes the flight's links and configuration from its journal; "
                         f"drop {flags}")
    run_dir = Path(args.resume)
    if not run_dir.is_dir():
        raise UsageError(f"--resume {args.resume}: not a run folder")
    path = run_dir / JOURNAL_NAME
    if not path.exists():
        raise UsageError(f"--resume {args.resume}: no {JOURNAL_NAME} in it (a flight of this "
                         f"version writes one; nothing to resume from)")
    try:
        data = read_journal(path)
    except JournalError as exc:
        raise UsageError(f"--resume: {exc}") from None
    if data.end is not None:
        raise UsageError(f"--resume {args.resume}: its survey already ended ({data.end.get('reason')} "
                         f"at t = {float(data.end.get('t_s', 0)):.1f} s); nothing to resume")
    if data.header.get("emulated"):
        raise UsageError(f"--resume {args.resume}: it was flown with --sim, whose emulated vehicles "
                         f"ended with that ground station; nothing to resume")
    if not data.header.get("links"):
        raise UsageError(f"--resume {args.resume}: the journal names no vehicle link")
    try:
        cfg = FlyConfig.from_dict(data.header.get("config", {}), source=str(path))
    except ConfigError as exc:
        raise UsageError(f"--resume: {exc}") from None
    return data, cfg


def exit_status(record) -> int:
    """``locus fly``'s exit status for a flown survey (docs/user-guide.md, "Exit status"):
    0 the maximum was found, 3 the survey ended without finding it, 4 the vehicles were
    killed. (1 is a flight error, 2 bad usage: those never reach a record.)"""
    from gcs.outputs import outcome_of
    from gcs.record import Outcome

    outcome = outcome_of(record)[0]
    if outcome == Outcome.FOUND:
        return EXIT_FOUND
    if outcome == Outcome.KILLED:
        return EXIT_KILLED
    return EXIT_NOT_FOUND
