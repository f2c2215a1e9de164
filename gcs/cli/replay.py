"""``locus replay``: replay and analyse a telemetry log (ours, MAVProxy's, QGroundControl's...).

The log is streamed through the same fleet code the live ground station runs (see
:mod:`gcs.replay`); the summary goes to stdout (``--json``: one JSON document), the files
to ``--out DIR``. ``--play URL`` re-sends the frames at the recorded pace instead.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

from gcs.cli.common import UsageError, input_file, new_output_dir, progress
from missions import strict_json

__all__ = ["add_parser", "dashboard_source", "run"]

EXIT_UNREADABLE = 1


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="replay and analyse a telemetry log (.tlog), or re-send it to a ground station",
        description=(
            "Stream a .tlog (MAVLink 1 and 2) through the ground station's fleet code and "
            "reconstruct the vehicles, tracks, modes, link gaps, CO2 samples, commands, losses "
            "and heir moves; fit a Gaussian plume to the samples. Damaged logs are replayed as "
            "far as they are readable (a warning says what was skipped)."
        ),
    )
    p.add_argument("tlog", metavar="FLIGHT.tlog", help="the telemetry log (or a run folder of ours: its "
                   "flight.tlog); times count from the mission start of a flight of ours (its "
                   "journal says when), from the log's first record for any other log")
    p.add_argument("--from", dest="from_s", type=float, default=0.0, metavar="T",
                   help="start at T seconds from the log's start (of each segment; default 0)")
    p.add_argument("--to", dest="to_s", type=float, default=None, metavar="T",
                   help="stop at T seconds from the log's start (of each segment; default: the end)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON document")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (there is none either when stderr is not a terminal)")
    p.add_argument("--out", metavar="DIR", help="write the outputs into DIR (new or empty)")
    p.add_argument("--play", metavar="URL", help="re-send the frames instead, e.g. udpout:127.0.0.1:14550 (or "
                        "udp:HOST:PORT, HOST:PORT, udpout://HOST:PORT)")
    p.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="with --play: X times the recorded pace (default 1)")
    p.add_argument("--formation-at", metavar="T[,T...]",
                   help="draw the formation on the map at these times (default: losses and heals)")
    p.add_argument("--no-fit", action="store_true", help="skip the plume fit")
    p.add_argument("--bootstrap", type=int, default=50, metavar="N",
                   help="bootstrap resamples for the fit's uncertainty (default 50)")
    p.add_argument("--dashboard", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="show the flight in the web dashboard with play/pause, speed and a time "
                        "scrubber (default 127.0.0.1:8765), until Ctrl-C")
    p.add_argument("--tiles", metavar="PATH",
                   help="with --dashboard: an offline basemap (an MBTiles or PMTiles file, or a "
                        "z/x/y folder of PNG/JPEG tiles)")
    p.add_argument("--full-decode", action="store_true",
                   help="read with pymavlink's own reader, decoding every message (slower; a check)")
    p.add_argument("--segment", type=int, metavar="K",
                   help="a log holding several recordings (joined logs, time going back, a "
                        "reboot) is replayed as segments: only the K-th (default: all; the "
                        "dashboard shows the first)")
    p.set_defaults(run=run)


def _times(text: str | None) -> list[float] | None:
    if not text:
        return None
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"--formation-at {text!r}: expected seconds, comma-separated") from None


def _check(args) -> Path:
    folder = Path(args.tlog)
    if folder.is_dir() and (folder / "flight.tlog").is_file():  # a run folder of ours
        args.tlog = str(folder / "flight.tlog")
    path = input_file(args.tlog, what="telemetry log", empty="is empty: no MAVLink frames")
    for name, v in (("--from", args.from_s), ("--to", args.to_s)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise UsageError(f"{name} must be a time >= 0 s, got {v:g}")
    if args.to_s is not None and args.to_s <= args.from_s:
        raise UsageError(f"--to ({args.to_s:g}) must be after --from ({args.from_s:g})")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise UsageError(f"--speed must be > 0, got {args.speed:g}")
    if args.bootstrap < 0:
        raise UsageError(f"--bootstrap must be >= 0, got {args.bootstrap}")
    if args.segment is not None and args.segment < 1:
        raise UsageError(f"--segment must be at least 1, got {args.segment}")
    if args.dashboard is not None:
        from gcs.dashboard.server import DashboardError, parse_bind

        if args.play:
            raise UsageError("--dashboard and --play: choose one")
        try:
            parse_bind(args.dashboard)
        except DashboardError as exc:
            raise UsageError(str(exc)) from None
    if args.tiles is not None:
        from gcs.cli.fly import open_tileset

        open_tileset(args).close()  # a bad tile set is a usage error before the log is read
    return path


def _play(args, path: Path) -> int:
    from gcs.link import LinkError, parse_link_url
    from gcs.replay import ScanStats, play

    try:
        kind, host, port = parse_link_url(args.play, outbound=True)
    except LinkError as exc:
        raise UsageError(f"--play {exc}") from None
    if kind != "udpout":
        raise UsageError(f"--play {args.play}: only udpout:HOST:PORT (or udp:HOST:PORT, "
                         "HOST:PORT, udpout://HOST:PORT) is supported")
    stats = ScanStats()
    try:
        sent = play(path, host, port, speed=args.speed, from_s=args.from_s, to_s=args.to_s, stats=stats)
    except OSError as exc:
        print(f"locus replay: {exc}", file=sys.stderr)
        return EXIT_UNREADABLE
    if stats.frames == 0:
        print(f"locus replay: {path}: no MAVLink frame could be read", file=sys.stderr)
        return EXIT_UNREADABLE
    warning = stats.warning()
    if warning:
        print(f"locus replay: warning: {path}: {warning}", file=sys.stderr)
    print(f"sent {sent} frames to {host}:{port} at {args.speed:g}x")
    return 0


def run(args: argparse.Namespace) -> int:
    path = _check(args)
    if args.play:
        return _play(args, path)
    formation_at = _times(args.formation_at)
    out = new_output_dir(args.out) if args.out else None
    if logging.getLogger().level >= logging.WARNING:  # link changes are the replay's output
        logging.getLogger("gcs.fleet").setLevel(logging.ERROR)

    from gcs.flightdata import from_log, read_run_truth
    from gcs.outputs import FILE_NAMES, log_summary_text, write_outputs
    from gcs.replay import replay_segments

    try:
        with progress(f"reading {path.name}", total=path.stat().st_size, quiet=args.quiet) as update:
            segments, stats = replay_segments(path, from_s=args.from_s, to_s=args.to_s,
                                              full_decode=args.full_decode,
                                              on_progress=lambda done, total: update(done, total))
    except OSError as exc:
        print(f"locus replay: {path}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_UNREADABLE
    if stats.frames == 0:
        print(f"locus replay: {path}: no MAVLink frame could be read", file=sys.stderr)
        return EXIT_UNREADABLE
    if args.segment is not None and args.segment > len(segments):
        raise UsageError(f"--segment {args.segment}: {path} has {len(segments)} segment"
                         f"{'s' if len(segments) != 1 else ''}")
    chosen = segments if args.segment is None else [segments[args.segment - 1]]
    truth = read_run_truth(path)
    warning = stats.warning()
    if warning:
        print(f"locus replay: warning: {path}: {warning}", file=sys.stderr)
    done = []  # (segment, flight data) of each one replayed
    steps = 1 + (len(FILE_NAMES) if out is not None else 0)  # the analysis, then each file
    try:
        if out is not None:
            out.mkdir(exist_ok=True)
        with progress("analysing", total=steps * len(chosen), quiet=args.quiet) as update:
            for k, seg in enumerate(chosen):
                # samples and tracks are read from the reconstruction a chunk at a time: memory
                # stays flat however long the log (the tables spill to temporary files)
                where = f"segment {seg.index}: " if len(chosen) > 1 else ""
                update(k * steps, what=f"{where}analysing" + ("" if args.no_fit else ", fitting the plume"))
                data = from_log(seg.rec, stats, path=path, run=truth, fit=not args.no_fit,
                                bootstrap=args.bootstrap, segment=seg.as_dict(len(segments)),
                                formation_at=formation_at)
                data.title = f"replay of {path.name}"
                if out is not None:
                    folder = out if len(chosen) == 1 else out / f"segment-{seg.index}"
                    folder.mkdir(exist_ok=True)
                    write_outputs(data, folder, on_file=lambda name, i, _n, k=k, where=where: update(
                        k * steps + 1 + i, what=f"{where}writing {name}"))
                done.append((seg, data))
        if out is not None and len(chosen) > 1:
            index = {"file": str(path), "segments": [
                {**seg.as_dict(len(segments)), "folder": f"segment-{seg.index}"} for seg, *_ in done]}
            with open(out / "segments.json", "x", encoding="utf-8") as f:
                f.write(strict_json.dumps(index, indent=2) + "\n")
    except FileExistsError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:  # the outputs or the rows spilled to disk
        print(f"locus replay: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_UNREADABLE
    if args.json:
        doc = (done[0][1].summary if len(done) == 1
               else {"file": str(path), "segments": [d[1].summary for d in done]})
        sys.stdout.write(strict_json.dumps(doc) + "\n")
    else:
        print("\n".join(log_summary_text(d[1].summary) for d in done))
        if out is not None:
            print(f"outputs: {out}" + (f" (one folder per segment, {len(done)})" if len(done) > 1 else ""))
    if args.dashboard is not None:
        seg, data = done[0]
        if len(segments) > 1:
            print(f"locus replay: the dashboard shows segment {seg.index} of {len(segments)} "
                  "(--segment K for another)", file=sys.stderr)
        from gcs.cli.fly import open_tileset

        return _serve(dashboard_source(path, seg.rec, data, truth), args.dashboard, open_tileset(args))
    return 0


def journal_losses(data) -> list[tuple[float, int]] | None:
    """A flight of ours: its own losses from its journal (log seconds), else None."""
    if data.summary.get("heals_from") != "journal":
        return None
    return [(float(h["loss"]["t_s"]), int(h["loss"]["sysid"])) for h in data.heals]


def dashboard_source(path: Path, rec, data, truth: dict | None):
    """The replay dashboard's source for one replayed segment ``rec`` of ``path`` and its
    analysis ``data`` (:func:`gcs.flightdata.from_log`): its clock counts from the flight's
    mission start when the run folder says when (:func:`gcs.replay_clock.replay_origin`)."""
    from gcs.dashboard.replay_source import ReplaySource, battery_series, contact_threshold_ppm, journal_roles
    from gcs.flightdata import local_tables
    from gcs.journal import JOURNAL_NAME
    from gcs.replay_clock import replay_origin

    samples, tracks = local_tables(rec, data.frame)  # the dashboard holds them in memory
    return ReplaySource(rec, data.frame, samples, tracks, data.heir_moves, data.heals, truth=truth, fit=data.fit,
                        contact_ppm=contact_threshold_ppm(truth),
                        roles=journal_roles(path.parent / JOURNAL_NAME, rec.start_unix_s, rec.time_scale),
                        battery=battery_series(path, rec.start_unix_s, rec.time_scale),
                        origin=replay_origin(path, rec, truth),
                        losses=journal_losses(data))


def _serve(source, bind: str, tiles=None) -> int:
    """Serve the replay dashboard until Ctrl-C or SIGTERM."""
    import asyncio
    import signal

    from gcs.cli.fly import announce_dashboard
    from gcs.dashboard.server import DashboardError, DashboardServer, parse_bind

    async def main() -> int:
        server = DashboardServer(source, *parse_bind(bind), tiles=tiles)
        try:
            await server.start()
        except DashboardError as exc:
            print(f"locus replay: {exc}", file=sys.stderr)
            return EXIT_UNREADABLE
        announce_dashboard(server)
        print("locus replay: serving the dashboard; Ctrl-C to stop", file=sys.stderr, flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            await stop.wait()
        finally:
            await server.close("the replay has stopped")
        return 0

    return asyncio.run(main())
