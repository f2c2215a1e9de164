"""``locus formation``: print (and plot) a LoCUS formation and its recovery from failures.

Drones are named by MAVLink system id, as in every sub-command: the drone launched in slot
``k`` is sysid ``k + 1`` (the formation's own 0-based drone index is internal).
The report is built once as a plain document (:func:`build_report`); the text table and
``--json`` are two renderings of it, and ``--plot`` draws the same states.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any, TextIO

from gcs.cli.common import UsageError, check_formation, new_output_file
from gcs.plots import FormationState
from missions import strict_json
from missions.locus import Formation, FormationError, Move, Packing, SlotLayout
from missions.locus.survey import LocusConfig

__all__ = ["add_parser", "build_report", "parse_fail_group", "run"]

PLOT_SUFFIXES = (".png", ".svg", ".pdf")

#: Bare ``locus formation``: the demo flight's swarm and the survey's default spacings.
DEFAULT_DRONES = 10
FIRST_SYSID = 1  # the sysid of the drone launched in slot 0 (as `locus sim` and `locus fly --sim`)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "formation",
        help="print and plot a LoCUS formation and its recovery from failures",
        description=(
            "Print the LoCUS formation (slots, levels, positions, each drone's slot, parent, "
            "children and heir, drones named by MAVLink system id 1..N), then for each --fail "
            "group the recovery moves (Outer-Level First, then rebalance) and the formation "
            "after them. Without options: 10 drones, r_min = r_max = 3 m."
        ),
    )
    defaults = LocusConfig()
    p.add_argument("--drones", type=int, default=DEFAULT_DRONES, metavar="N",
                   help=f"number of drones, sysids 1..N (default {DEFAULT_DRONES})")
    p.add_argument("--r-min", type=float, default=defaults.r_min_m, metavar="M",
                   help=f"safety spacing, m (default {defaults.r_min_m:g})")
    p.add_argument("--r-max", type=float, default=defaults.r_max_m, metavar="M",
                   help=f"shell spacing, m (default {defaults.r_max_m:g})")
    p.add_argument(
        "--packing", choices=[k.value for k in Packing], default=Packing.PAPER.value,
        help="slots per shell: the paper's rule or the tightest packing (default: paper)",
    )
    p.add_argument(
        "--fail", action="append", default=[], metavar="SYSID[,SYSID]",
        help="comma-separated system ids of drones that fail at the same time (as `locus fly "
             "--fail`); repeat for later groups",
    )
    p.add_argument(
        "--comm-range", type=float, metavar="M",
        help="radio range, m: warn about parent-child links longer than this",
    )
    p.add_argument(
        "--rotation-deg", type=float, default=0.0, metavar="DEG",
        help="rotate the printed and plotted positions (the tree does not change)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON document instead")
    p.add_argument("--plot", metavar="FILE", help="draw the formation(s) to FILE (.png/.svg/.pdf)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --plot file")
    p.set_defaults(run=run)


def parse_fail_group(text: str) -> list[int]:
    """Parse ``"3,7"`` into the system ids ``[3, 7]``; one clear error for anything else.
    (``SYSID@T`` as ``locus fly --fail`` takes it is accepted too; the time is ignored.)"""
    ids = []
    for part in text.split(","):
        part = part.strip().partition("@")[0]
        if not part.isdigit():
            raise UsageError(f"--fail {text!r}: {part!r} is not a system id (a whole number >= 1)")
        if int(part) < FIRST_SYSID:
            raise UsageError(f"--fail {text!r}: drones are named by system id, 1..N (the drone in "
                             f"slot 0 is sysid 1); there is no sysid {part}")
        ids.append(int(part))
    repeated = sorted({d for d in ids if ids.count(d) > 1})
    if repeated:
        raise UsageError(f"--fail {text!r}: sysid {repeated[0]} is listed twice")
    return ids


def _sid(d: int | None) -> int | None:
    """The formation's 0-based drone index to the drone's system id."""
    return None if d is None else d + FIRST_SYSID


def _drones_doc(f: Formation) -> list[dict[str, Any]]:
    heirs = f.heirs()
    return [
        {
            "sysid": _sid(d),
            "slot": f.slot_of(d),
            "level": f.level_of(d),
            "parent": _sid(f.parent(d)),
            "children": [_sid(c) for c in f.children(d)],
            "heir": _sid(heirs[d]),
        }
        for d in f.drones
    ]


def _state_doc(f: Formation, comm_range_m: float | None) -> dict[str, Any]:
    longest = f.longest_link()
    doc: dict[str, Any] = {
        "drones": _drones_doc(f),
        "height": f.height(),
        "balanced": f.is_balanced(),
        "longest_link": None
        if longest is None
        else {"parent": _sid(longest.parent), "child": _sid(longest.child), "length_m": longest.length_m},
    }
    if comm_range_m is not None:
        doc["links_over_range"] = [
            {"parent": _sid(link.parent), "child": _sid(link.child), "length_m": link.length_m}
            for link in f.links()
            if link.length_m > comm_range_m
        ]
    return doc


def _slots_doc(layout: SlotLayout, rotation_rad: float) -> list[dict[str, Any]]:
    pos = layout.positions(rotation_rad)
    return [
        {
            "slot": s,
            "level": int(layout.level[s]),
            "x_m": round(float(pos[s, 0]), 9) + 0.0,  # no "-0.00" from rounding noise
            "y_m": round(float(pos[s, 1]), 9) + 0.0,
            "parent_slot": None if layout.parent[s] < 0 else int(layout.parent[s]),
        }
        for s in range(layout.n_slots)
    ]


def _move_doc(m: Move) -> dict[str, Any]:
    return {
        "sysid": _sid(m.drone),
        "from_slot": m.from_slot,
        "to_slot": m.to_slot,
        "path_m": m.path_m,
        "reason": m.reason.value,
    }


def build_report(
    n_drones: int,
    r_min_m: float,
    r_max_m: float,
    packing: str,
    fail_groups: list[list[int]],
    *,
    comm_range_m: float | None = None,
    rotation_deg: float = 0.0,
) -> tuple[dict[str, Any], list[FormationState]]:
    """The formation, then the recovery from each failure group.

    Args:
        fail_groups: system ids (1..n_drones) failing together, group after group.

    Returns:
        The report document (drones named by system id) and the formation states (initial,
        then after each group; their formations use 0-based drone indices).

    Raises:
        UsageError: for impossible geometry or ids that are not (or no longer) in the
            formation.
    """
    check_formation(n_drones, r_min_m, r_max_m, packing)
    if comm_range_m is not None and not (math.isfinite(comm_range_m) and comm_range_m > 0):
        raise UsageError(f"--comm-range must be a positive number of metres, got {comm_range_m}")
    if not math.isfinite(rotation_deg):
        raise UsageError(f"--rotation-deg must be a finite number, got {rotation_deg}")
    try:
        formation = Formation(n_drones, r_min_m, r_max_m, packing)
    except FormationError as exc:
        raise UsageError(str(exc)) from None
    states = [FormationState(formation.copy(), [], [])]
    layout = formation.layout
    rotation_rad = math.radians(rotation_deg)
    report: dict[str, Any] = {
        "parameters": {
            "drones": n_drones,
            "r_min_m": r_min_m,
            "r_max_m": r_max_m,
            "packing": packing,
            "rotation_deg": rotation_deg,
            "comm_range_m": comm_range_m,
            "descent_m": formation.descent_m,
        },
        "levels": [
            {"level": k, "slots": n, "radius_m": k * r_max_m} for k, n in enumerate(layout.counts)
        ],
        "slots": _slots_doc(layout, rotation_rad),
        **_state_doc(formation, comm_range_m),
        "failures": [],
    }
    for group_no, group in enumerate(fail_groups, start=1):
        index = [s - FIRST_SYSID for s in group]
        missing = [s for s, d in zip(group, index) if d not in formation]
        if missing:
            gone = ("has already failed" if missing[0] - FIRST_SYSID < n_drones
                    else f"is not in the formation (sysids 1..{n_drones})")
            raise UsageError(f"--fail group {group_no}: sysid {missing[0]} {gone}")
        moves = formation.fail(index) + formation.rebalance()
        states.append(FormationState(formation.copy(), index, moves))
        report["failures"].append(
            {"failed": group, "moves": [_move_doc(m) for m in moves], **_state_doc(formation, comm_range_m)}
        )
    return report, states


def _ids(values: list[int]) -> str:
    return ",".join(map(str, values)) if values else "-"


def _print_table(report: dict[str, Any], state: dict[str, Any], out: TextIO) -> None:
    by_slot = {d["slot"]: d for d in state["drones"]}
    deepest = state["height"]
    print(f"{'slot':>5} {'level':>5} {'x_m':>8} {'y_m':>8} {'sysid':>6} {'parent':>6} "
          f"{'heir':>5}  children", file=out)
    for slot in report["slots"]:
        if slot["level"] > deepest:
            break  # levels emptied by the recovery are not listed again
        d = by_slot.get(slot["slot"])
        cells = (
            ("-", "", "", "(empty)")
            if d is None
            else (
                d["sysid"],
                "-" if d["parent"] is None else d["parent"],
                "-" if d["heir"] is None else d["heir"],
                _ids(d["children"]),
            )
        )
        print(f"{slot['slot']:>5} {slot['level']:>5} {slot['x_m']:>8.2f} {slot['y_m']:>8.2f} "
              f"{cells[0]:>6} {cells[1]:>6} {cells[2]:>5}  {cells[3]}", file=out)
    link = state["longest_link"]
    if link is not None:
        print(f"longest parent-child link: {link['length_m']:.2f} m "
              f"(sysid {link['parent']} -> sysid {link['child']})", file=out)
    over = state.get("links_over_range")
    if over:
        worst = max(over, key=lambda x: x["length_m"])
        print(f"WARNING: {len(over)} parent-child link(s) exceed the communication range of "
              f"{report['parameters']['comm_range_m']:g} m (longest {worst['length_m']:.2f} m, "
              f"sysid {worst['parent']} -> sysid {worst['child']})", file=out)


def print_report(report: dict[str, Any], out: TextIO) -> None:
    """Render the report as text tables."""
    prm = report["parameters"]
    print(f"LoCUS formation: {prm['drones']} drones (sysids 1..{prm['drones']}), r_min {prm['r_min_m']:g} m, "
          f"r_max {prm['r_max_m']:g} m, {prm['packing']} packing, "
          f"rotation {prm['rotation_deg']:g} deg", file=out)
    print("slots per level: " + "  ".join(f"{lv['level']}:{lv['slots']}" for lv in report["levels"])
          + f"   (height {report['height']})", file=out)
    print(file=out)
    _print_table(report, report, out)
    for group in report["failures"]:
        print(file=out)
        print(f"failure of sysid(s) {_ids(group['failed'])}: "
              "recovery (Outer-Level First), then rebalance", file=out)
        if not group["moves"]:
            print("  no moves (only leaves failed)", file=out)
        for m in group["moves"]:
            src = "outside" if m["from_slot"] is None else f"slot {m['from_slot']}"
            print(f"  {m['reason']:<9} sysid {m['sysid']:>4}  {src:>9} -> slot {m['to_slot']:<5} "
                  f"route {m['path_m']:.2f} m", file=out)
        print(f"formation after recovery (height {group['height']}, "
              f"{'balanced' if group['balanced'] else 'NOT balanced'}):", file=out)
        _print_table(report, group, out)


def run(args: argparse.Namespace) -> int:
    groups = [parse_fail_group(text) for text in args.fail]
    plot_path = (
        new_output_file(args.plot, force=args.force, suffixes=PLOT_SUFFIXES) if args.plot else None
    )
    report, states = build_report(
        args.drones,
        args.r_min,
        args.r_max,
        args.packing,
        groups,
        comm_range_m=args.comm_range,
        rotation_deg=args.rotation_deg,
    )
    if args.json:
        sys.stdout.write(strict_json.dumps(report, indent=2) + "\n")
    else:
        print_report(report, sys.stdout)
    if plot_path is not None:
        from gcs.plots import plot_formations

        plot_formations(states, plot_path, rotation_rad=math.radians(args.rotation_deg),
                        first_id=FIRST_SYSID)
        if not args.json:
            print(f"\nplot written to {plot_path}")
    return 0
