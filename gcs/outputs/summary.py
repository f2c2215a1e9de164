"""``summary.json`` and the command line's summary: of a survey flight, and of a log's replay.

:func:`build_summary` turns a :class:`~gcs.record.FlightRecord` into the run summary of
``locus fly`` (plain JSON data): ``found`` (true only when the survey ended by its
convergence rule with a live swarm, see :func:`gcs.record.judge`), ``outcome`` and
``outcome_reason``, ``end_reason``, the estimate (null unless found), the best reading
(always, with where and by whom), distance to the true maximum, times, losses, heals, the
kill report, the pre-flight section (per vehicle, and the parameters set with why), ...
:func:`summary_text` gives a few human lines about the same outcome.

:func:`log_summary` turns a replay's :class:`~gcs.replay.Reconstruction` into the summary
of ``locus replay`` (times in seconds from the log's start, local x/y in ENU metres around
the origin): vehicles (modes, arming, link gaps, samples, maximum), commands, losses,
heals, heir moves, the plume fit, the truth of a run of ours; read a chunk at a time, so
memory stays flat however long the log; ``mission_start_s`` and ``clock`` say where a flight
of ours started its mission on those times (:mod:`gcs.replay_clock`).
:func:`log_summary_text` gives its human lines, on that mission clock for a flight of ours.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from gcs.flightdata import LogRows, _local_rows
from gcs.record import FlightRecord, Outcome, judge
from locus_mavlink.codec import mavlink as M
from missions import strict_json
from missions.geo import GlobalPoint, LocalFrame

__all__ = ["build_summary", "clock_origin", "log_summary", "log_summary_text", "outcome_of",
           "summary_text"]

#: The one origin of the times of a flight: events, ``--fail``/``--cut``, the summary.
MISSION_START = "mission start"


def clock_origin(unix_s: float | None, origin: str = MISSION_START) -> str:
    """The line that says what ``t`` counts from: ``t = seconds since mission start (UTC
    2026-12-18 02:13:05)``; without a known time, just the origin."""
    when = _utc_text(unix_s)
    return f"t = seconds since {origin}" + (f" (UTC {when})" if when else "")


def _utc_text(unix_s: float | None) -> str | None:
    if unix_s is None or not _finite(unix_s) or unix_s <= 0:
        return None
    return datetime.fromtimestamp(float(unix_s), tz=UTC).strftime("%Y-%m-%d %H:%M:%S")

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
        "time_origin": MISSION_START,  # every t_s above and in the event log counts from it
        "extra": record.extra,
    }
    return _jsonable(summary)


def _fmt(v, spec: str = ".1f", unit: str = " s") -> str:
    return "n/a" if not _finite(v) else f"{float(v):{spec}}{unit}"


def summary_text(record: FlightRecord) -> str:
    """A few human lines about the flight's outcome, for the command line; the first says
    what the times count from (the mission start, in UTC)."""
    lines: list[str] = [clock_origin(record.started_unix_s or None)]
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



# --- the summary of a replay ---------------------------------------------------------


def _name(kind: str, value: int) -> str:
    e = M.enums.get(kind, {}).get(value)
    return e.name if e is not None else str(value)


def _max_co2(rows: np.ndarray, mask: np.ndarray | None = None) -> dict | None:
    """The highest reading of ``rows`` (of those ``mask`` selects), the first of equals."""
    ok = np.isfinite(rows[:, 7]) & np.isfinite(rows[:, 2]) & np.isfinite(rows[:, 3])
    if mask is not None:
        ok &= mask
    if not ok.any():
        return None
    k = np.flatnonzero(ok)
    r = rows[k[int(np.argmax(rows[k, 7]))]]
    return _max_dict(r)


def _max_dict(r: np.ndarray) -> dict:
    return {"ppm": float(r[7]), "t_s": float(r[0]), "sysid": int(r[1]), "lat_deg": float(r[2]),
            "lon_deg": float(r[3]), "alt_rel_m": float(r[4]), "x_m": float(r[5]), "y_m": float(r[6])}


def _vehicle_max_co2(v, frame: LocalFrame | None) -> dict | None:
    """A vehicle's highest reading (the first of equals), read a chunk at a time."""
    tab = v.samples
    best, row = -math.inf, None
    for rows in tab.chunks():
        ppm = tab.decode(rows, "co2_ppm")
        ok = np.isfinite(ppm) & np.isfinite(tab.decode(rows, "lat_deg")) & np.isfinite(tab.decode(rows, "lon_deg"))
        if not ok.any():
            continue
        k = np.flatnonzero(ok)
        i = k[int(np.argmax(ppm[k]))]
        if row is None or ppm[i] > best:
            best, row = ppm[i], rows[i:i + 1]
    return None if row is None else _max_dict(_local_rows("samples", tab, row, v.sysid, frame)[0])



def log_summary(rec, stats, *, path: Path, frame: LocalFrame | None,
                  moves: list[dict], heals: list[dict], fit: dict | None, truth: dict | None,
                  samples: np.ndarray | None = None, segment: dict | None = None) -> dict:
    """The replay's summary as plain JSON data (see the module docstring).

    Args:
        samples: the samples of :func:`local_tables`, if at hand; else they are read from
            ``rec`` a chunk at a time (the same summary).
        segment: which segment of the log ``rec`` is (:meth:`gcs.replay.Segment.as_dict`);
            kept as the summary's ``segment``.
    """
    by_name: dict[str, int] = {}
    for c in rec.commands:
        by_name[c[4]] = by_name.get(c[4], 0) + 1
    streamed = samples is None and all(v.samples.sorted for v in rec.vehicles.values())
    if samples is None and not streamed:  # pragma: no cover - the replay keeps them sorted
        samples = LogRows(rec, frame, "samples").array()
    vehicles = []
    maxima = []
    for v in rec.vehicles.values():
        if streamed:
            count, best = len(v.samples), _vehicle_max_co2(v, frame)
            if best is not None:
                maxima.append(best)
        else:
            mine = samples[:, 1] == v.sysid
            count, best = int(np.count_nonzero(mine)), _max_co2(samples, mine)
        vehicles.append({
            "sysid": v.sysid, "type": _name("MAV_TYPE", v.mav_type),
            "autopilot": _name("MAV_AUTOPILOT", v.autopilot),
            "first_s": v.first_s, "last_s": v.last_s, "duration_s": v.duration_s,
            "frames": v.frames, "distance_m": v.distance_m, "track_points": len(v.track),
            "samples": count, "max_co2": best,
            "modes": [{"t_s": t, "mode": m} for t, m in v.modes],
            "arming": [{"t_s": t, "armed": a} for t, a in v.arming],
            "link_gaps": v.gaps,
            "losses": [t for t, s in rec.losses if s == v.sysid],
            "returns": [t for t, s in rec.returns if s == v.sysid],
            "home": None if v.home is None else {"lat_deg": v.home[0], "lon_deg": v.home[1],
                                                 "alt_amsl_m": v.home[2]},
            "statustexts": len(v.statustexts),
        })
    start = rec.start_unix_s
    from gcs.replay_clock import replay_origin

    clock = replay_origin(path, rec, truth)
    out = {
        "file": str(path), "bytes": stats.bytes_total,
        "start_unix_s": start,
        "start": None if not start else datetime.fromtimestamp(start, tz=UTC).isoformat(
            timespec="milliseconds"),
        "duration_s": rec.end_s - rec.window_s[0] if rec.frames else 0.0,
        "window": {"from_s": rec.window_s[0], "to_s": rec.window_s[1]},
        "segment": segment or {"index": 1, "of": 1, "first_frame": 0, "frames": stats.frames,
                               "start_unix_s": start, "reason": None},
        "frames": rec.frames, "decoded": rec.messages, "damage": stats.as_dict(),
        "origin": None if frame is None else {"lat_deg": frame.origin.lat_deg,
                                              "lon_deg": frame.origin.lon_deg,
                                              "alt_amsl_m": frame.origin.alt_amsl_m},
        "vehicles": vehicles,
        "gcs_sysids": sorted(rec.gcs_sysids),
        "duplicates": rec.duplicates,
        "commands": {"count": len(rec.commands), "by_command": by_name,
                     "guided_targets": len(rec.targets),
                     "acks": len(rec.acks)},
        "losses": [{"t_s": t, "sysid": s} for t, s in rec.losses],
        "returns": [{"t_s": t, "sysid": s} for t, s in rec.returns],
        "heals": heals, "heir_moves": moves,
        "samples_count": sum(v["samples"] for v in vehicles) if streamed else len(samples),
        "max_co2": (_first_of_highest(maxima) if streamed else _max_co2(samples)),
        "source_estimate": None, "truth": None,
        "time_origin": "log start",  # the first record of this segment: every log has one
        # the clock the replay shows (gcs.replay_clock): a flight of ours counts from its
        # mission start, as it did in flight; mission time = t_s - mission_start_s
        "mission_start_s": clock.offset_s if clock.is_mission else None,
        "clock": {**clock.as_dict(), "shown_as": clock.describe()},
    }
    if fit is not None:
        est = {k: v for k, v in fit.items() if k != "bootstrap_max_xy_m"}
        if frame is not None:
            for key in ("max", "source"):
                la, lo, _ = frame.to_global(*fit[f"{key}_xy_m"], 0.0)
                est[f"{key}_lat_deg"], est[f"{key}_lon_deg"] = float(la), float(lo)
        out["source_estimate"] = est
    if truth is not None and truth.get("true_max_xy_m"):
        tx, ty = (float(v) for v in truth["true_max_xy_m"])
        t = {"true_max_xy_m": [tx, ty], "from": "summary.json of the run folder",
             "run_estimate": truth.get("estimate"), "fit_max_to_true_m": None,
             "best_sample_to_true_m": None}
        if fit is not None:
            t["fit_max_to_true_m"] = math.hypot(fit["max_xy_m"][0] - tx, fit["max_xy_m"][1] - ty)
        mx = out["max_co2"]
        if mx is not None and math.isfinite(mx["x_m"]):
            t["best_sample_to_true_m"] = math.hypot(mx["x_m"] - tx, mx["y_m"] - ty)
        out["truth"] = t
    return _jsonable(out)


def _first_of_highest(maxima: list[dict]) -> dict | None:
    """Of the vehicles' highest readings, the highest; of equals, the first by time then sysid
    (the first in the samples' order)."""
    if not maxima:
        return None
    top = max(m["ppm"] for m in maxima)
    return min((m for m in maxima if m["ppm"] == top), key=lambda m: (m["t_s"], m["sysid"]))


def log_summary_text(s: dict) -> str:
    """A few human lines about a replay summary (:func:`log_summary`); the second says what
    its times count from, in UTC: for a flight of ours the mission start (the same clock as
    its events, ``--fail``/``--cut`` times and live dashboard), for any other log its first
    record."""
    lines = [f"{s['file']}: {s['frames']} frames, {s['duration_s']:.1f} s from {s['start'] or '?'}"]
    m0 = s.get("mission_start_s")
    clock = s.get("clock") or {}
    if m0 is not None:
        where = {"journal": "the flight's journal", "summary.json": "the run's summary.json"}.get(
            clock.get("source"), "the run folder")
        lines.append("  " + clock_origin(clock.get("unix_s")) + f", from {where}; the log's first "
                     f"record is at t = {-m0:.1f} s")
    else:
        m0 = 0.0
        lines.append("  " + clock_origin(s.get("start_unix_s"), "the log's first record")
                     + " (no mission start known: no flight journal or run summary beside the log)")

    def at(t: float) -> str:
        return f"{t - m0:.1f} s"

    seg = s.get("segment")
    if seg and seg["of"] > 1:
        lines[0] = (f"segment {seg['index']} of {seg['of']} (frames {seg['first_frame']}-"
                    f"{seg['first_frame'] + seg['frames'] - 1}"
                    + (f", starts where {seg['reason']}" if seg["reason"] else "") + f") of {lines[0]}")
    for v in s["vehicles"]:
        gaps = v["link_gaps"]
        lost = sum(1 for g in gaps if g["state"] == "LOST")
        mx = v["max_co2"]
        modes = " > ".join(m["mode"] for m in v["modes"][:6]) + (" ..." if len(v["modes"]) > 6 else "")
        lines.append(
            f"  vehicle {v['sysid']} ({v['type']}, {v['autopilot']}): {v['duration_s']:.1f} s, "
            f"{v['distance_m']:.0f} m flown, {v['samples']} samples"
            + (f", max {mx['ppm']:.1f} ppm" if mx else "")
            + f", {len(gaps)} link gaps ({lost} LOST); modes {modes or '-'}")
    c = s["commands"]
    lines.append(f"  commands sent: {c['count']} ({', '.join(f'{k} {n}' for k, n in c['by_command'].items()) or '-'})"
                 f", {c['guided_targets']} guided targets")
    own = [h["loss"] for h in s["heals"]] if s.get("heals_from") == "journal" else None
    if own:  # a flight of ours: its own losses (what its strategy was told), then the log's
        lines.append("  losses (the flight's, from its journal): " + ", ".join(
            f"{x['sysid']} at {at(x['t_s'])}" for x in own))
    if s["losses"]:
        lines.append(("  link losses in the log: " if own is not None else "  losses: ") + ", ".join(
            f"{x['sysid']} at {at(x['t_s'])}" for x in s["losses"]))
    for h in s["heals"]:
        movers = ", ".join(str(m["sysid"]) + (f" ({m['reason']})" if m.get("reason") else "")
                           for m in h["moves"]) or "none (nothing to heal)"
        rec = "n/a" if h["recovery_s"] is None else f"{h['recovery_s']:.1f} s"
        lines.append(f"  heal after loss of {h['loss']['sysid']}: heir moves by {movers}; recovery {rec}")
    if s.get("heals") and s.get("heals_from"):
        source = ("the flight journal: what the strategy decided" if s["heals_from"] == "journal"
                  else "the shape of the guided targets")
        lines.append(f"  (heals from {source})")
    mx = s["max_co2"]
    if mx:
        lines.append(f"  max CO2 {mx['ppm']:.1f} ppm by {mx['sysid']} at {mx['lat_deg']:.7f}, "
                     f"{mx['lon_deg']:.7f} (t {at(mx['t_s'])})")
    e = s["source_estimate"]
    if e:
        sd = e.get("std") or {}
        lines.append(f"  plume fit: maximum at x {e['max_xy_m'][0]:.1f} m, y {e['max_xy_m'][1]:.1f} m"
                     f" (+-{sd.get('max_x_m', float('nan')):.1f}, {sd.get('max_y_m', float('nan')):.1f}),"
                     f" wind from {e['wind_from_deg']:.0f} deg, background {e['background_ppm']:.1f} ppm")
    t = s["truth"]
    if t and t["fit_max_to_true_m"] is not None:
        lines.append(f"  true maximum at x {t['true_max_xy_m'][0]:.1f}, y {t['true_max_xy_m'][1]:.1f}: "
                     f"fit {t['fit_max_to_true_m']:.2f} m away, best sample "
                     f"{t['best_sample_to_true_m']:.2f} m away")
    return "\n".join(lines)

