"""The run folder: what a survey flight leaves on disk (CSV, GeoJSON, summary JSON, PNG map).

:func:`write_run_folder` writes a :class:`~gcs.record.FlightRecord` into an existing folder:

``co2.csv``
    one row per CO2 sample (plain CSV; empty cells for values that are not finite).
``co2.geojson``
    an RFC 7946 FeatureCollection ([lon, lat, alt AMSL] positions): one Point per sample
    (``kind="sample"``), one Point for the estimate (``kind="estimate"``, only when the
    maximum was found; otherwise ``kind="best_reading"``), one Point for the
    true maximum when it is known (``kind="true_max"``) and one LineString per vehicle track
    (``kind="track"``; a Point when the vehicle has a single track point).
``summary.json``
    the outcome: ``found`` (true only when the survey ended by its convergence rule with a
    live swarm, see :func:`gcs.record.judge`), ``outcome`` and ``outcome_reason``,
    ``end_reason``, the estimate (null unless found), the best reading (always, with where
    and by whom), distance to the true maximum, times, losses, heals, the kill report,
    the pre-flight section (per vehicle, and the parameters set with why), ...
``map.png``
    tracks, samples coloured by ppm, formation snapshots, losses, estimate, true maximum.

Nothing is ever overwritten: if any of the files is already there, :class:`FileExistsError`
is raised (naming it) before anything is written, and every file is created exclusively.
:func:`summary_text` gives a few human lines about the same outcome for the command line.

matplotlib is imported only when the map is drawn (Agg canvas, no pyplot state).
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import io
import math
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from gcs.record import Co2Sample, FlightRecord, FormationSnapshot, Outcome, TrackPoint, judge
from missions import strict_json
from missions.geo import GlobalPoint, LocalFrame

__all__ = [
    "CSV_FIELDS",
    "FILE_NAMES",
    "build_geojson",
    "build_summary",
    "outcome_of",
    "summary_text",
    "write_run_folder",
]

#: The files of a run folder, by the key :func:`write_run_folder` returns them under.
FILE_NAMES: dict[str, str] = {
    "csv": "co2.csv",
    "geojson": "co2.geojson",
    "summary": "summary.json",
    "map": "map.png",
}

#: Columns of ``co2.csv``, in order.
CSV_FIELDS: tuple[str, ...] = (
    "t_s", "sysid", "lat_deg", "lon_deg", "alt_rel_m", "x_m", "y_m", "co2_ppm",
    "time_boot_ms", "waypoint",
)

# Decimals written for each float column (lat/lon 1e-8 deg is about 1 mm).
_CSV_DECIMALS = {"t_s": 3, "lat_deg": 8, "lon_deg": 8, "alt_rel_m": 3, "x_m": 3, "y_m": 3,
                 "co2_ppm": 3}
_GEO_DEG_DECIMALS = 8
_GEO_ALT_DECIMALS = 3


# --- helpers ------------------------------------------------------------------------------


def _finite(v) -> bool:
    try:
        return v is not None and math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _num(v) -> float | None:
    """``v`` as a float, or None when it is missing or not finite."""
    return float(v) if _finite(v) else None


def _jsonable(obj):
    """``obj`` as plain JSON data: NaN/inf -> None, numpy -> Python, tuples/sets -> lists."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, enum.Enum):
        return _jsonable(obj.value)
    if isinstance(obj, (int, np.integer)) and not isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, Mapping):
        return {str(_jsonable(k)) if not isinstance(k, str) else k: _jsonable(v)
                for k, v in obj.items()}
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})
    if isinstance(obj, (set, frozenset)):
        items = [_jsonable(v) for v in obj]
        try:
            return sorted(items)
        except TypeError:
            return items
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


def _dumps(data) -> str:
    return strict_json.dumps(_jsonable(data), indent=2) + "\n"


def _frame(record: FlightRecord) -> LocalFrame:
    return LocalFrame(GlobalPoint(*(float(v) for v in record.origin)))


def _vehicles(record: FlightRecord) -> list[int]:
    """The vehicles: ``record.sysids`` first, then any others met in tracks or samples."""
    seen = list(dict.fromkeys(int(s) for s in record.sysids))
    for s in [p.sysid for p in record.tracks] + [c.sysid for c in record.samples]:
        if int(s) not in seen:
            seen.append(int(s))
    return seen


def _tracks_by_vehicle(record: FlightRecord) -> dict[int, list[TrackPoint]]:
    """Each vehicle's finite track points, in time order."""
    out: dict[int, list[TrackPoint]] = {}
    for p in record.tracks:
        if _finite(p.x_m) and _finite(p.y_m) and _finite(p.z_m):
            out.setdefault(int(p.sysid), []).append(p)
    for pts in out.values():
        pts.sort(key=lambda p: p.t_s)
    return out


def _estimate_xy(record: FlightRecord, est: dict | None = None) -> tuple[float, float] | None:
    """The estimate's (or ``est``'s) local (x, y) metres: from x_m/y_m, else from lat/lon;
    None if unknown."""
    est = record.estimate if est is None else est
    if not est:
        return None
    x, y = _num(est.get("x_m")), _num(est.get("y_m"))
    if x is not None and y is not None:
        return x, y
    lat, lon = _num(est.get("lat_deg")), _num(est.get("lon_deg"))
    if lat is None or lon is None:
        return None
    e, n, _ = _frame(record).to_local(lat, lon, record.origin[2])
    return float(e), float(n)


def _estimate_latlon(record: FlightRecord, est: dict | None = None) -> tuple[float, float] | None:
    """The estimate's (or ``est``'s) (lat, lon) degrees: from lat_deg/lon_deg, else from x/y;
    or None."""
    est = record.estimate if est is None else est
    if not est:
        return None
    lat, lon = _num(est.get("lat_deg")), _num(est.get("lon_deg"))
    if lat is not None and lon is not None:
        return lat, lon
    x, y = _num(est.get("x_m")), _num(est.get("y_m"))
    if x is None or y is None:
        return None
    la, lo, _ = _frame(record).to_global(x, y, 0.0)
    return float(la), float(lo)


def _distance_to_true_max(record: FlightRecord, est: dict | None = None) -> float | None:
    xy = _estimate_xy(record, est)
    if xy is None or record.true_max_xy_m is None:
        return None
    tx, ty = record.true_max_xy_m
    if not (_finite(tx) and _finite(ty)):
        return None
    return math.hypot(xy[0] - float(tx), xy[1] - float(ty))


def _healing_time_s(record: FlightRecord) -> float:
    """Total time spent healing; an episode still open counts until the mission's end."""
    total = 0.0
    for h in record.heals:
        d = h.duration_s
        if d is None and _finite(record.duration_s) and record.duration_s >= h.start_s:
            d = record.duration_s - h.start_s
        if _finite(d):
            total += float(d)
    return total


def _started_iso(started_unix_s: float) -> str | None:
    """ISO 8601 UTC, or None when the start time is unset (0) or not finite."""
    if not _finite(started_unix_s) or started_unix_s <= 0:
        return None
    return datetime.fromtimestamp(float(started_unix_s), tz=UTC).isoformat(
        timespec="milliseconds")


def outcome_of(record: FlightRecord) -> tuple[str, str]:
    """(outcome, why) of a flight (an :class:`~gcs.record.Outcome` value and one sentence):
    as the runner judged it, else judged now by the same rule."""
    if record.outcome is not None:
        return str(record.outcome), record.outcome_reason or ""
    outcome, why = judge(record)
    return str(outcome), why


def _found(record: FlightRecord) -> bool:
    return outcome_of(record)[0] == Outcome.FOUND


def _best_reading(record: FlightRecord) -> dict | None:
    """The highest reading of the flight: ppm, where (local E/N and lat/lon), by whom, when;
    the estimate's point when there are no samples; None when there is neither."""
    ok = [s for s in record.samples if _finite(s.co2_ppm)]
    if ok:
        b = max(ok, key=lambda s: s.co2_ppm)
        best = {"co2_ppm": b.co2_ppm, "x_m": b.x_m, "y_m": b.y_m, "lat_deg": b.lat_deg,
                "lon_deg": b.lon_deg, "sysid": b.sysid, "t_s": b.t_s}
    elif record.estimate:
        best = {k: record.estimate.get(k) for k in ("co2_ppm", "x_m", "y_m", "lat_deg", "lon_deg",
                                                      "sysid", "t_s")}
    else:
        return None
    xy, ll = _estimate_xy(record, best), _estimate_latlon(record, best)
    if xy is not None:
        best["x_m"], best["y_m"] = xy
    if ll is not None:
        best["lat_deg"], best["lon_deg"] = ll
    best["distance_to_true_max_m"] = _distance_to_true_max(record, best)
    return best


def _where(record: FlightRecord, point: dict) -> str:
    ll, xy = _estimate_latlon(record, point), _estimate_xy(record, point)
    where = "n/a" if ll is None else f"{ll[0]:.7f}, {ll[1]:.7f}"
    if xy is not None:
        where += f" (x {xy[0]:.1f} m, y {xy[1]:.1f} m)"
    return where


# --- CSV ----------------------------------------------------------------------------------


def _csv_cell(name: str, value) -> str | int:
    if name in _CSV_DECIMALS:
        return "" if not _finite(value) else f"{float(value):.{_CSV_DECIMALS[name]}f}"
    return int(value)


def _csv_text(samples: list[Co2Sample]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    for s in samples:
        w.writerow([_csv_cell(name, getattr(s, name)) for name in CSV_FIELDS])
    return buf.getvalue()


# --- GeoJSON ------------------------------------------------------------------------------


def _position(lon, lat, alt=None) -> list[float] | None:
    if not (_finite(lon) and _finite(lat)):
        return None
    pos = [round(float(lon), _GEO_DEG_DECIMALS), round(float(lat), _GEO_DEG_DECIMALS)]
    if _finite(alt):
        pos.append(round(float(alt), _GEO_ALT_DECIMALS))
    return pos


def _feature(geometry: dict | None, properties: dict) -> dict:
    return {"type": "Feature", "geometry": geometry, "properties": properties}


def build_geojson(record: FlightRecord) -> dict:
    """The run's FeatureCollection (RFC 7946; positions are [lon, lat, alt AMSL m]).

    Samples sit at origin altitude + ``alt_rel_m``; track points at origin altitude + z. A
    sample without a finite position has a null geometry (an unlocated Feature).
    """
    frame = _frame(record)
    alt0 = float(record.origin[2])
    features: list[dict] = []
    for s in record.samples:
        alt = alt0 + s.alt_rel_m if _finite(s.alt_rel_m) else None
        pos = _position(s.lon_deg, s.lat_deg, alt)
        features.append(_feature(
            None if pos is None else {"type": "Point", "coordinates": pos},
            {"kind": "sample", "t_s": _num(s.t_s), "sysid": int(s.sysid),
             "co2_ppm": _num(s.co2_ppm), "alt_rel_m": _num(s.alt_rel_m),
             "waypoint": int(s.waypoint)},
        ))
    found = _found(record)
    point = record.estimate if found else _best_reading(record)
    est_ll = None if point is None else _estimate_latlon(record, point)
    if point is not None and est_ll is not None:
        props = {"kind": "estimate" if found else "best_reading"}
        props.update(_jsonable({k: v for k, v in point.items() if k != "kind"}))
        features.append(_feature({"type": "Point", "coordinates": _position(est_ll[1], est_ll[0])},
                                 props))
    if record.true_max_xy_m is not None and all(_finite(v) for v in record.true_max_xy_m):
        tx, ty = (float(v) for v in record.true_max_xy_m)
        lat, lon, _ = frame.to_global(tx, ty, 0.0)
        features.append(_feature({"type": "Point", "coordinates": _position(lon, lat)},
                                 {"kind": "true_max", "x_m": tx, "y_m": ty}))
    for sysid, pts in _tracks_by_vehicle(record).items():
        x = np.array([p.x_m for p in pts], dtype=float)
        y = np.array([p.y_m for p in pts], dtype=float)
        z = np.array([p.z_m for p in pts], dtype=float)
        lat, lon, _ = frame.to_global(x, y, z)
        coords = [_position(lo, la, alt0 + zz) for lo, la, zz in
                  zip(np.atleast_1d(lon), np.atleast_1d(lat), z)]
        geometry = ({"type": "LineString", "coordinates": coords} if len(coords) >= 2
                    else {"type": "Point", "coordinates": coords[0]})
        features.append(_feature(geometry, {
            "kind": "track", "sysid": sysid, "points": len(pts),
            "t_start_s": _num(pts[0].t_s), "t_end_s": _num(pts[-1].t_s)}))
    return {"type": "FeatureCollection", "features": features}


# --- summary ------------------------------------------------------------------------------


def build_summary(record: FlightRecord) -> dict:
    """The content of ``summary.json`` (plain JSON data; NaN and inf already None)."""
    o = record.origin
    outcome, why = outcome_of(record)
    found = outcome == Outcome.FOUND
    summary = {
        "found": found,
        "outcome": outcome,
        "outcome_reason": why,
        "end_reason": record.end_reason,
        "estimate": record.estimate if found else None,
        "best_reading": _best_reading(record),
        "distance_to_true_max_m": _distance_to_true_max(record) if found else None,
        "true_max_xy_m": record.true_max_xy_m,
        "time_to_contact_s": record.first_contact_s,
        "time_to_max_s": None if record.estimate is None or not found else record.estimate.get("t_s"),
        "live_at_end": record.live_at_end,
        "kill": record.kill,
        "duration_s": record.duration_s,
        "algorithm": record.algorithm,
        "origin": {"lat_deg": o[0], "lon_deg": o[1], "alt_amsl_m": o[2]},
        "vehicles": list(record.sysids),
        "losses": [{"t_s": t, "sysid": s} for t, s in record.losses],
        "returns": [{"t_s": t, "sysid": s} for t, s in record.returns],
        "heals": [{"start_s": h.start_s, "end_s": h.end_s, "duration_s": h.duration_s,
                   "lost": list(h.lost)} for h in record.heals],
        "heals_count": len(record.heals),
        "healing_time_s": _healing_time_s(record),
        "samples_count": len(record.samples),
        "preflight": {"vehicles": record.preflight, "params": record.preflight_params},
        "started": _started_iso(record.started_unix_s),
        "started_unix_s": record.started_unix_s,
        "extra": record.extra,
    }
    return _jsonable(summary)


def _fmt(v, spec: str = ".1f", unit: str = " s") -> str:
    return "n/a" if not _finite(v) else f"{float(v):{spec}}{unit}"


def summary_text(record: FlightRecord) -> str:
    """A few human lines about the flight's outcome, for the command line."""
    lines: list[str] = []
    est = record.estimate
    outcome, why = outcome_of(record)
    found = outcome == Outcome.FOUND
    best = _best_reading(record)
    if record.kill is not None:
        k = record.kill
        acked = ", ".join(str(s) for s in k.get("disarmed", [])) or "none"
        lines.append(f"KILLED at {_fmt(k.get('t_s'))}: disarmed (acknowledged) {acked}")
        missing = k.get("not_acknowledged") or {}
        if missing:
            lines.append("No disarm acknowledgement from: "
                         + ", ".join(f"{s} ({r})" for s, r in missing.items()))
    if found:
        who = f" by vehicle {est['sysid']}" if est.get("sysid") is not None else ""
        lines.append(f"Plume maximum found: {_fmt(est.get('co2_ppm'), '.1f', ' ppm')} at "
                     f"{_where(record, est)}{who}")
    else:
        lines.append(f"Plume maximum not found: {why}")
        if best is not None:
            who = f" by vehicle {best['sysid']}" if best.get("sysid") is not None else ""
            lines.append(f"Best reading: {_fmt(best.get('co2_ppm'), '.1f', ' ppm')} at "
                         f"{_where(record, best)}{who} at {_fmt(best.get('t_s'))}")
        else:
            lines.append("Best reading: none (no reading taken)")
    dist = _distance_to_true_max(record) if found else (None if best is None else best["distance_to_true_max_m"])
    if dist is not None:
        lines.append(f"Distance to the true maximum{'' if found else ' (best reading)'}: {dist:.1f} m")
    lines.append(f"Time to contact: {_fmt(record.first_contact_s)}; time to max: "
                 f"{_fmt(None if est is None or not found else est.get('t_s'))}")
    vehicles = ", ".join(str(s) for s in record.sysids) or "none"
    lines.append(f"Vehicles ({record.algorithm}): {vehicles}; {len(record.samples)} samples; "
                 f"duration {_fmt(record.duration_s)}")
    if record.losses:
        lines.append("Losses: " + ", ".join(f"{s} at {_fmt(t)}" for t, s in record.losses))
    else:
        lines.append("Losses: none")
    if record.heals:
        parts = []
        for h in record.heals:
            lost = ",".join(str(s) for s in h.lost) or "-"
            end = "open" if h.end_s is None else _fmt(h.end_s, ".1f", "")
            parts.append(f"{_fmt(h.start_s, '.1f', '')}-{end} s "
                         f"({_fmt(h.duration_s)}, lost {lost})")
        lines.append(f"Heals: {len(record.heals)}, total {_fmt(_healing_time_s(record))}: "
                     + "; ".join(parts))
    if record.returns:
        lines.append("Returned: " + ", ".join(f"{s} at {_fmt(t)}" for t, s in record.returns))
    fs = (record.preflight_params or {}).get("FS_GCS_TIMEOUT")
    if fs and fs.get("why"):
        lines.append(f"Pre-flight: {fs['why']}")
    lines.append(f"End: {record.end_reason or 'unknown'}")
    return "\n".join(lines)


# --- map ----------------------------------------------------------------------------------


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points (Andrew's monotone chain), closed; the points if < 3."""
    pts = sorted(set(map(tuple, points.tolist())))
    if len(pts) < 3:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    ring = lower[:-1] + upper[:-1]
    return np.array(ring + [ring[0]], dtype=float)


def _snapshots_to_draw(record: FlightRecord, most: int = 10) -> tuple[list, list]:
    """(regular, around-heal) snapshots: first, last, every k-th, and those bracketing heals."""
    snaps = sorted(record.snapshots, key=lambda s: s.t_s)
    if not snaps:
        return [], []
    k = max(1, -(-len(snaps) // most))
    regular = set(range(0, len(snaps), k)) | {0, len(snaps) - 1}
    healing: set[int] = set()
    times = [s.t_s for s in snaps]
    for h in record.heals:
        before = [i for i, t in enumerate(times) if t <= h.start_s]
        if before:
            healing.add(before[-1])
        if h.end_s is not None:
            after = [i for i, t in enumerate(times) if t >= h.end_s]
            if after:
                healing.add(after[0])
    regular -= healing
    return [snaps[i] for i in sorted(regular)], [snaps[i] for i in sorted(healing)]


def _vehicle_colours(vehicles: list[int]) -> dict[int, tuple]:
    import matplotlib

    n = len(vehicles)
    if n <= 10:
        cmap = matplotlib.colormaps["tab10"]
        return {s: cmap(i) for i, s in enumerate(vehicles)}
    if n <= 20:
        cmap = matplotlib.colormaps["tab20"]
        return {s: cmap(i) for i, s in enumerate(vehicles)}
    cmap = matplotlib.colormaps["turbo"]
    return {s: cmap(i / max(1, n - 1)) for i, s in enumerate(vehicles)}


def _draw_snapshot(ax, snap: FormationSnapshot, colour, alpha: float) -> None:
    xy = np.array([p for p in snap.xy_m if _finite(p[0]) and _finite(p[1])],
                  dtype=float).reshape(-1, 2)
    if not len(xy):
        return
    ring = _hull(xy)
    if len(ring) >= 2:
        ax.plot(ring[:, 0], ring[:, 1], color=colour, lw=0.6, alpha=alpha * 0.8, zorder=1)
    ax.scatter(xy[:, 0], xy[:, 1], s=14, facecolors="none", edgecolors=[colour],
               linewidths=0.7, alpha=alpha, zorder=2)


def _write_map(record: FlightRecord, f) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    vehicles = _vehicles(record)
    colours = _vehicle_colours(vehicles)
    tracks = _tracks_by_vehicle(record)

    fig = Figure(figsize=(11.0, 8.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    handles: list = []

    # Formation snapshots: light grey outlines, the ones around heals in orange.
    regular, healing = _snapshots_to_draw(record)
    for snap in regular:
        _draw_snapshot(ax, snap, "0.45", 0.55)
    for snap in healing:
        _draw_snapshot(ax, snap, "tab:orange", 0.9)
    if regular:
        handles.append(Line2D([], [], marker="o", ls="-", lw=0.6, color="0.45",
                              markerfacecolor="none", markersize=4, label="formation slots"))
    if healing:
        handles.append(Line2D([], [], marker="o", ls="-", lw=0.6, color="tab:orange",
                              markerfacecolor="none", markersize=4, label="formation at heal"))

    # Tracks.
    many = len(vehicles) > 10
    for sysid in vehicles:
        pts = tracks.get(sysid)
        if not pts:
            continue
        ax.plot([p.x_m for p in pts], [p.y_m for p in pts], color=colours[sysid],
                lw=0.7 if many else 1.0, alpha=0.75, zorder=3, label=f"sysid {sysid}")

    # Samples, coloured by ppm.
    ok = [s for s in record.samples if _finite(s.x_m) and _finite(s.y_m) and _finite(s.co2_ppm)]
    if ok:
        ppm = np.array([s.co2_ppm for s in ok], dtype=float)
        size = 9 if len(ok) < 1000 else 5
        sc = ax.scatter([s.x_m for s in ok], [s.y_m for s in ok], c=ppm, cmap="viridis",
                        s=size, linewidths=0, alpha=0.9, zorder=4, rasterized=True)
        fig.colorbar(sc, ax=ax, label="CO2 (ppm)", shrink=0.8, pad=0.02)

    # Losses: an X at the vehicle's last track point before (or at) its loss.
    lost_marked = False
    for t, sysid in record.losses:
        pts = tracks.get(int(sysid))
        if not pts:
            continue
        before = [p for p in pts if p.t_s <= t] or pts
        p = before[-1]
        ax.plot(p.x_m, p.y_m, marker="X", ms=11, color=colours.get(int(sysid), "k"),
                markeredgecolor="k", markeredgewidth=0.8, ls="", zorder=6)
        lost_marked = True
    if lost_marked:
        handles.append(Line2D([], [], marker="X", ls="", color="0.5", markeredgecolor="k",
                              ms=9, label="lost"))

    # Start point, estimate and true maximum.
    ax.plot(0.0, 0.0, marker="^", ms=8, color="k", ls="", zorder=5)
    handles.append(Line2D([], [], marker="^", ls="", color="k", ms=7, label="start"))
    found = _found(record)
    best = _best_reading(record)
    est = _estimate_xy(record) if found else (None if best is None else _estimate_xy(record, best))
    if est is not None and found:
        ax.plot(*est, marker="*", ms=18, color="gold", markeredgecolor="k", ls="", zorder=7)
        handles.append(Line2D([], [], marker="*", ls="", color="gold", markeredgecolor="k",
                              ms=13, label="estimate"))
    elif est is not None:
        ax.plot(*est, marker="D", ms=10, color="none", markeredgecolor="k", mew=1.5, ls="", zorder=7)
        handles.append(Line2D([], [], marker="D", ls="", color="none", markeredgecolor="k",
                              ms=8, label="best reading (not a maximum)"))
    tm = record.true_max_xy_m
    if tm is not None and all(_finite(v) for v in tm):
        ax.plot(float(tm[0]), float(tm[1]), marker="+", ms=16, mew=2.2, color="tab:red",
                ls="", zorder=8)
        handles.append(Line2D([], [], marker="+", ls="", color="tab:red", mew=2, ms=12,
                              label="true maximum"))

    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, color="0.92", lw=0.6, zorder=0)
    title = f"{record.algorithm} survey: end reason {record.end_reason or 'unknown'}"
    dist = _distance_to_true_max(record) if found else None
    title += "\n" + ("maximum found" if found else f"maximum not found ({outcome_of(record)[1]})")
    if dist is not None:
        title += f", {dist:.1f} m from the true maximum"
    ax.set_title(title, fontsize=11)

    track_handles, _ = ax.get_legend_handles_labels()
    all_handles = track_handles + handles
    if all_handles:
        ncol = 1 if len(all_handles) <= 14 else 2
        fig.legend(handles=all_handles, loc="outside right upper", fontsize=7 if many else 8,
                   ncol=ncol, frameon=False)
    fig.savefig(f, format="png", dpi=120)


# --- the run folder -----------------------------------------------------------------------


def write_run_folder(record: FlightRecord, out_dir: Path) -> dict[str, Path]:
    """Write the run's files into the existing folder ``out_dir``; never overwrite.

    Returns:
        the written files by key: "csv" (co2.csv), "geojson" (co2.geojson), "summary"
        (summary.json) and "map" (map.png).

    Raises:
        NotADirectoryError: ``out_dir`` is not an existing folder.
        FileExistsError: one of the files is already there (nothing is written then).
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise NotADirectoryError(f"{out_dir} is not an existing folder")
    paths = {key: out_dir / name for key, name in FILE_NAMES.items()}
    for path in paths.values():
        if path.exists() or path.is_symlink():
            raise FileExistsError(f"{path} already exists; not overwriting it")

    # Build the text first, so a bad record fails before anything lands on disk.
    texts = {
        "csv": _csv_text(record.samples),
        "geojson": strict_json.dumps(build_geojson(record), compact=True) + "\n",
        "summary": _dumps(build_summary(record)),
    }
    for key, text in texts.items():
        with open(paths[key], "x", encoding="utf-8", newline="") as f:
            f.write(text)
    f = open(paths["map"], "xb")  # noqa: SIM115 - closed below; removed if drawing fails
    try:
        with f:
            _write_map(record, f)
    except BaseException:
        paths["map"].unlink(missing_ok=True)  # ours (created exclusively): no half a PNG
        raise
    return paths
