"""``locus plan``: plan a LoCUS survey offline and export it for QGroundControl, Mission
Planner, MAVProxy, MAVSDK and map viewers.

The plan is computed once (:func:`gcs.plan.build_plan`); the text summary and ``--json``
(the fleet manifest) are two renderings of it, and the files in ``--out`` are written from
the same plan. Defaults come from ``--config`` (or the built-in mission.toml defaults),
flags override them, as for ``locus fly``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from gcs.cli.common import UsageError, check_formation, input_file, new_output_dir, progress
from gcs.outputs.geojson import plan_geojson
from gcs.outputs.kml import plan_kml
from gcs.plan import BATTERY_FAILSAFE, Fence, Plan, PlanError, PlanRequest, build_plan
from gcs.plan_formats import (
    PlanFileError,
    fence_items,
    manifest_doc,
    mission_items,
    parse_fence,
    parse_rally,
    parse_waypoints,
    qgc_plan_doc,
    rally_items,
    vehicle_file_stem,
    wpl_text,
)
from missions import strict_json
from missions.geo import GlobalPoint
from missions.locus import Packing

__all__ = ["add_parser", "parse_home", "parse_rally_point", "run", "write_outputs"]

MANIFEST = "manifest.json"
FENCE = "fence.waypoints"
RALLY = "rally.waypoints"
GEOJSON = "plan.geojson"
KML = "plan.kml"
MAP = "map.png"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="plan a survey offline: formation, spiral waypoints, flight time, exports",
        description=(
            "Plan a LoCUS survey without flying: the formation, the spiral search waypoints "
            "of every vehicle in global coordinates, the area covered and the flight time "
            "per vehicle against the battery, with warnings (battery, fence, radio range). "
            "Writes per-vehicle QGC WPL 110 and QGroundControl .plan files, a fleet manifest, "
            "GeoJSON and KML to --out (a new or empty folder)."
        ),
    )
    p.add_argument("--home", metavar="LAT,LON,ALT",
                   help="launch point: degrees and metres above mean sea level "
                        "(default: [mission] origin of --config)")
    p.add_argument("--drones", type=int, metavar="N",
                   help="number of vehicles (default: the [mission] vehicles of --config)")
    p.add_argument("--r-min", type=float, metavar="M", help="safety spacing, m (default 3)")
    p.add_argument("--r-max", type=float, metavar="M", help="shell spacing, m (default 3)")
    p.add_argument("--packing", choices=[k.value for k in Packing],
                   help="slots per shell (default: paper)")
    p.add_argument("--altitude", type=float, metavar="M", help="survey altitude above home, m")
    p.add_argument("--search-radius", type=float, required=True, metavar="M",
                   help="the spiral goes out this far from its start, m")
    p.add_argument("--speed", type=float, default=5.0, metavar="M_S",
                   help="cruise speed (WPNAV_SPEED), m/s (default 5)")
    p.add_argument("--battery-s", type=float, default=3600.0, metavar="S",
                   help="battery endurance, s (default 3600, the Dragonfly's hour)")
    p.add_argument("--sample-s", type=float, default=1.0, metavar="S",
                   help="hover time for the CO2 reading at every spiral waypoint, s (default 1)")
    p.add_argument("--reserve-pct", type=float, default=20.0, metavar="PCT",
                   help="warn when less than this much battery is left on landing (default 20)")
    p.add_argument("--fence-radius", type=float, metavar="M",
                   help="FENCE_RADIUS about home, m (default 300)")
    p.add_argument("--fence-alt", type=float, metavar="M",
                   help="FENCE_ALT_MAX above home, m (default 100)")
    p.add_argument("--no-fence", action="store_true",
                   help="no fence circle and ceiling (zones of --fence-file still apply)")
    p.add_argument("--fence-file", metavar="F",
                   help="geofence zones from a QGroundControl .plan or a WPL 110 fence file")
    p.add_argument("--waypoints-file", metavar="F",
                   help="fixed swarm-centre waypoints (.plan or WPL 110) flown before the "
                        "spiral, which starts at the last of them")
    p.add_argument("--rally", action="append", default=[], metavar="LAT,LON[,ALT]",
                   help="a rally point (may repeat): RTL goes to the nearest one within 300 m "
                        "instead of home; ALT above home, m (default: --rtl-alt)")
    p.add_argument("--rally-file", metavar="F",
                   help="rally points from a QGroundControl .plan, a WPL 110 file or a "
                        "MAVProxy rally file (before those of --rally)")
    p.add_argument("--rtl-alt", type=float, metavar="M",
                   help="RTL_ALT of the first vehicle, m above home (default 15; vehicle k "
                        "returns 2 m higher per k), above --altitude")
    p.add_argument("--radio-range", type=float, metavar="M",
                   help="warn about parent-child links longer than this, m")
    p.add_argument("--config", metavar="FILE", help="mission.toml (see docs/examples/mission.toml)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder, new or empty")
    p.add_argument("--map", action="store_true", help=f"also draw the plan to DIR/{MAP}")
    p.add_argument("--json", action="store_true", help="print the fleet manifest as JSON")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (one appears on a terminal when the export takes over a second)")
    p.set_defaults(run=run)


def parse_home(text: str) -> GlobalPoint:
    """``"37.75,14.99,2900"`` to a :class:`GlobalPoint`; one clear error for anything else."""
    parts = [s.strip() for s in text.split(",")]
    if len(parts) != 3:
        raise UsageError(f"--home {text!r}: expected LAT,LON,ALT (degrees, degrees, metres AMSL)")
    try:
        lat, lon, alt = (float(s) for s in parts)
    except ValueError:
        raise UsageError(f"--home {text!r}: LAT, LON and ALT must be numbers") from None
    if not -90 <= lat <= 90:
        raise UsageError(f"--home {text!r}: latitude must be in [-90, 90]")
    if not -180 <= lon <= 180:
        raise UsageError(f"--home {text!r}: longitude must be in [-180, 180]")
    if not math.isfinite(alt):
        raise UsageError(f"--home {text!r}: altitude must be a finite number")
    return GlobalPoint(lat, lon, alt)


def parse_rally_point(text: str, default_alt_m: float) -> tuple[float, float, float]:
    """``"37.75,14.99[,25]"`` to ``(lat, lon, alt above home)``; one clear error otherwise."""
    parts = [s.strip() for s in text.split(",")]
    if len(parts) not in (2, 3):
        raise UsageError(f"--rally {text!r}: expected LAT,LON or LAT,LON,ALT (degrees, degrees, "
                         "metres above home)")
    try:
        values = [float(s) for s in parts]
    except ValueError:
        raise UsageError(f"--rally {text!r}: LAT, LON and ALT must be numbers") from None
    lat, lon = values[0], values[1]
    alt = values[2] if len(values) == 3 else default_alt_m
    if not -90 <= lat <= 90:
        raise UsageError(f"--rally {text!r}: latitude must be in [-90, 90]")
    if not -180 <= lon <= 180:
        raise UsageError(f"--rally {text!r}: longitude must be in [-180, 180]")
    if not (math.isfinite(alt) and alt > 0):
        raise UsageError(f"--rally {text!r}: altitude must be > 0 m above home")
    return lat, lon, alt


def _positive(value: float | None, flag: str, *, zero_ok: bool = False) -> None:
    if value is None:
        return
    ok = math.isfinite(value) and (value >= 0 if zero_ok else value > 0)
    if not ok:
        raise UsageError(f"{flag} must be a {'non-negative' if zero_ok else 'positive'} "
                         f"number, got {value:g}")


def _read(path: str, flag: str) -> tuple[str, str]:
    input_file(path, flag=flag, what="plan or waypoint file")
    try:
        return Path(path).read_text(encoding="utf-8"), path
    except FileNotFoundError:
        raise UsageError(f"{flag} {path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot read: {exc.strerror or exc}") from None


def build_request(args: argparse.Namespace) -> PlanRequest:
    """The plan request of the command line: config file, then flags.

    Raises:
        UsageError: one line for any bad flag, configuration or input file.
    """
    from gcs.config import ConfigError, load_config

    for value, flag in ((args.altitude, "--altitude"), (args.search_radius, "--search-radius"),
                        (args.speed, "--speed"), (args.battery_s, "--battery-s"),
                        (args.fence_radius, "--fence-radius"), (args.fence_alt, "--fence-alt"),
                        (args.radio_range, "--radio-range"), (args.rtl_alt, "--rtl-alt")):
        _positive(value, flag)
    _positive(args.sample_s, "--sample-s", zero_ok=True)
    if not 0.2 <= args.speed <= 20.0:
        raise UsageError(f"--speed must be in [0.2, 20] m/s (ArduCopter WPNAV_SPEED), got {args.speed:g}")
    if not (math.isfinite(args.reserve_pct) and 0 <= args.reserve_pct < 100):
        raise UsageError(f"--reserve-pct must be in [0, 100), got {args.reserve_pct:g}")
    if args.no_fence and (args.fence_radius is not None or args.fence_alt is not None):
        raise UsageError("--no-fence cannot be combined with --fence-radius or --fence-alt")
    home = parse_home(args.home) if args.home is not None else None

    over: dict[str, object] = {}
    for value, key in ((args.r_min, "survey.r_min_m"), (args.r_max, "survey.r_max_m"),
                       (args.packing, "survey.packing"), (args.altitude, "survey.altitude_m"),
                       (args.fence_radius, "preflight.fence_radius_m"),
                       (args.fence_alt, "preflight.fence_alt_max_m"),
                       (args.rtl_alt, "preflight.rtl_alt_base_m")):
        if value is not None:
            over[key] = value
    if args.no_fence:
        over["preflight.fence_enable"] = False
    elif args.fence_radius is not None or args.fence_alt is not None:
        over["preflight.fence_enable"] = True
    if home is not None:
        over["mission.origin"] = [home.lat_deg, home.lon_deg, home.alt_amsl_m]
    try:
        cfg = load_config(args.config, over)
    except ConfigError as exc:
        hint = " (set it with --rtl-alt)" if "rtl_alt_base_m" in str(exc) else ""
        raise UsageError(f"{exc}{hint}") from None
    if cfg.mission.origin is None:
        raise UsageError("--home LAT,LON,ALT is required (or [mission] origin in --config)")
    home = GlobalPoint(*cfg.mission.origin)
    listed = cfg.mission.vehicles
    drones = args.drones if args.drones is not None else (
        cfg.mission.expect_vehicles or len(listed))
    if not drones and args.drones is None:
        raise UsageError("--drones N is required (or [mission] vehicles in --config)")
    sysids = tuple(listed) if len(listed) == drones else None
    check_formation(drones, cfg.survey.r_min_m, cfg.survey.r_max_m, cfg.survey.packing)

    zones = ()
    if args.fence_file:
        text, name = _read(args.fence_file, "--fence-file")
        try:
            zones = tuple(parse_fence(text, name))
        except PlanFileError as exc:
            raise UsageError(str(exc)) from None
    fixed = ()
    if args.waypoints_file:
        text, name = _read(args.waypoints_file, "--waypoints-file")
        try:
            fixed = tuple(parse_waypoints(text, name))
        except PlanFileError as exc:
            raise UsageError(str(exc)) from None
    pre, sv = cfg.preflight, cfg.survey
    rally: list[tuple[float, float, float]] = []
    if args.rally_file:
        text, name = _read(args.rally_file, "--rally-file")
        try:
            rally += [(lat, lon, pre.rtl_alt_base_m if alt is None else alt)
                      for lat, lon, alt in parse_rally(text, name)]
        except PlanFileError as exc:
            raise UsageError(str(exc)) from None
    rally += [parse_rally_point(t, pre.rtl_alt_base_m) for t in args.rally]
    fence = Fence(
        radius_m=pre.fence_radius_m if pre.fence_enable else None,
        alt_max_m=pre.fence_alt_max_m if pre.fence_enable else None,
        zones=zones,
    )
    try:
        return PlanRequest(
            home=home, drones=drones, r_min_m=sv.r_min_m, r_max_m=sv.r_max_m,
            packing=sv.packing, altitude_m=sv.altitude_m, search_radius_m=args.search_radius,
            speed_m_s=args.speed, battery_s=args.battery_s, sample_s=args.sample_s,
            reserve_fraction=args.reserve_pct / 100.0, fence=fence,
            radio_range_m=args.radio_range, fixed_waypoints_deg=fixed,
            rtl_alt_base_m=pre.rtl_alt_base_m, rtl_alt_step_m=pre.rtl_alt_step_m, sysids=sysids,
            rally_points_deg=tuple(rally),
        )
    except PlanError as exc:
        raise UsageError(str(exc)) from None


def _write(path: Path, text: str) -> None:
    with open(path, "x", encoding="utf-8", newline="\n") as f:  # "x": never overwrite
        f.write(text)


def write_outputs(plan: Plan, out: Path, *, draw_map: bool = False,
                  on_file: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """Write every export of ``plan`` into the new or empty folder ``out``.

    Args:
        on_file: called with (file name, files written so far, files in all) before each
            file (the command line's progress bar).

    Returns:
        The fleet manifest (as written to ``manifest.json``).
    """
    out.mkdir(exist_ok=True)
    files: dict[int, dict[str, str]] = {}
    count = 2 * len(plan.vehicles) + 5 + (1 if draw_map else 0)  # an upper bound for the bar
    written = [0]

    def starting(name: str) -> None:
        if on_file is not None:
            on_file(name, written[0], count)
        written[0] += 1

    for v in plan.vehicles:
        stem = vehicle_file_stem(v)
        starting(f"{stem}.waypoints")
        _write(out / f"{stem}.waypoints", wpl_text(mission_items(plan, v)))
        starting(f"{stem}.plan")
        _write(out / f"{stem}.plan", strict_json.dumps(qgc_plan_doc(plan, v), indent=2) + "\n")
        files[v.sysid] = {"waypoints": f"{stem}.waypoints", "plan": f"{stem}.plan"}
    fleet_files = {"manifest": MANIFEST, "geojson": GEOJSON, "kml": KML}
    for key, name, items in (("fence", FENCE, fence_items(plan)), ("rally", RALLY, rally_items(plan))):
        if items:  # for MAVProxy's `fence load` / `rally load`
            starting(name)
            _write(out / name, wpl_text(items))
            fleet_files[key] = name
    starting(GEOJSON)
    _write(out / GEOJSON, strict_json.dumps(plan_geojson(plan)) + "\n")
    starting(KML)
    _write(out / KML, plan_kml(plan))
    manifest = manifest_doc(plan, files)
    manifest["files"] = fleet_files
    if draw_map:
        from gcs.plan_map import plot_plan

        starting(MAP)
        plot_plan(plan, out / MAP)
        manifest["files"]["map"] = MAP
    starting(MANIFEST)
    _write(out / MANIFEST, strict_json.dumps(manifest, indent=2) + "\n")
    return manifest


def _minutes(s: float) -> str:
    return f"{s / 60:.1f} min"


def print_summary(plan: Plan, manifest: dict[str, Any], out_dir: Path, out: TextIO) -> None:
    """The short human summary."""
    req, f = plan.request, plan.formation
    home = req.home
    print(f"LoCUS plan: {req.drones} vehicles from {home.lat_deg:.6f}, {home.lon_deg:.6f} "
          f"({home.alt_amsl_m:g} m AMSL), altitude {req.altitude_m:g} m, "
          f"speed {req.speed_m_s:g} m/s", file=out)
    levels = "  ".join(f"{k}:{n}" for k, n in enumerate(f.layout.counts[: f.height() + 1]))
    link = f.longest_link()
    print(f"formation: {req.packing} packing, r_min {req.r_min_m:g} m, r_max {req.r_max_m:g} m; "
          f"slots per level {levels} (full levels {plan.full_levels})"
          + ("" if link is None else f"; longest link {link.length_m:.2f} m"), file=out)
    cov = plan.coverage
    fixed = f"{plan.n_fixed} fixed + " if plan.n_fixed else ""
    print(f"search: spiral R_s {plan.spiral.r_s_m:g} m (arms {plan.spiral.arm_spacing_m:g} m "
          f"apart), {fixed}{plan.spiral_waypoints + 1} waypoints to {cov['radius_reached_m']:.0f} m; "
          f"centre path {cov['path_m']:.0f} m, swept {cov['swept_m2'] / 1e4:.2f} ha "
          f"(swath {cov['width_m']:g} m) of a {cov['disc_m2'] / 1e4:.2f} ha disc", file=out)
    print(f"flight per vehicle against a {req.battery_s:g} s battery:", file=out)
    print(f"{'sysid':>5} {'slot':>4} {'level':>5} {'parent':>6} {'heir':>4} {'RTL_ALT':>7} "
          f"{'take-off':>8} {'assembly':>8} {'route':>7} {'sampling':>8} {'rtl':>6} "
          f"{'total':>7} {'margin':>7}", file=out)
    by_sysid = {v["sysid"]: v for v in manifest["vehicles"]}
    for v in plan.vehicles:
        m = by_sysid[v.sysid]
        t = v.times_s
        margin = req.battery_s - v.flight_s
        dash = "-"
        print(f"{v.sysid:>5} {v.slot:>4} {v.level:>5} "
              f"{m['parent_sysid'] if m['parent_sysid'] is not None else dash:>6} "
              f"{m['heir_sysid'] if m['heir_sysid'] is not None else dash:>4} "
              f"{v.rtl_alt_m:>6g}m {t['takeoff']:>7.0f}s {t['assembly']:>7.0f}s "
              f"{t['route']:>6.0f}s {t['sampling']:>7.0f}s {t['rtl']:>5.0f}s "
              f"{v.flight_s:>6.0f}s {margin:>6.0f}s", file=out)
    if req.rally_points_deg:
        print("rally points: " + "; ".join(f"{k}: {lat:.6f}, {lon:.6f}, {alt:g} m"
                                          for k, (lat, lon, alt) in enumerate(req.rally_points_deg, 1)),
              file=out)
        to: dict[str, list[str]] = {}
        for v in plan.vehicles:
            where = "home" if v.returns_to is None else f"rally point {v.returns_to + 1}"
            to.setdefault(where, []).append(str(v.sysid))
        print("after the search, RTL goes to " + "; ".join(f"{w} (vehicles {','.join(ids)})"
                                                            for w, ids in to.items()), file=out)
    worst = plan.worst
    margin = req.battery_s - worst.flight_s
    print(f"longest flight: vehicle {worst.sysid}, {_minutes(worst.flight_s)} of "
          f"{_minutes(req.battery_s)}: margin {margin:.0f} s ({100 * margin / req.battery_s:.0f} %)",
          file=out)
    for w in plan.warnings:
        print(f"WARNING: {w.message}", file=out)
    print(BATTERY_FAILSAFE, file=out)
    n = len(plan.vehicles)
    fleet = manifest["files"]
    extra = "".join(f", {fleet[k]}{note}" for k, note in (
        ("fence", " (MAVProxy fence load)"), ("rally", " (MAVProxy rally load)"), ("map", ""))
        if k in fleet)
    print(f"wrote {2 * n + len(fleet)} files to {out_dir}: {n} x .waypoints (QGC WPL 110), "
          f"{n} x .plan (QGroundControl), {MANIFEST}, {GEOJSON}, {KML}{extra}", file=out)


def run(args: argparse.Namespace) -> int:
    out_dir = new_output_dir(args.out)
    request = build_request(args)
    try:
        plan = build_plan(request)
    except PlanError as exc:
        raise UsageError(str(exc)) from None
    with progress("writing the plan", quiet=args.quiet, after_s=1.0) as update:
        manifest = write_outputs(plan, out_dir, draw_map=args.map, on_file=lambda name, k, n: update(
            k, n, what=f"writing {name}"))
    if args.json:
        sys.stdout.write(strict_json.dumps({**manifest, "out_dir": str(out_dir)}, indent=2) + "\n")
    else:
        print_summary(plan, manifest, out_dir, sys.stdout)
    return 0
