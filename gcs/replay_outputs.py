"""What ``locus replay`` writes: the summary, CSV, GeoJSON (RFC 7946), KML and two PNGs.

:func:`build_summary` turns a :class:`~gcs.replay.Reconstruction` into plain JSON data
(times in seconds from the log's start, local x/y in ENU metres around the origin);
:func:`write_replay_folder` writes, into a new or empty folder, never overwriting:

``summary.json``    the summary (the document ``--json`` prints)
``samples.csv``     one row per CO2 sample: t_s, sysid, lat/lon, alt_rel_m, x/y, co2_ppm, time_boot_ms
``tracks.csv``      the 1 Hz tracks: t_s, sysid, lat/lon, alt_amsl_m, alt_rel_m, x/y, time_boot_ms
``replay.geojson``  samples (Points), tracks (LineStrings), the source estimate and true maximum
``replay.kml``      the same for Google Earth (written with xml.etree)
``map.png``         tracks, samples coloured by ppm, the formation at chosen times, losses,
                    heir moves, the fitted source with its bootstrap cloud, the true maximum
``timeseries.png``  altitude and CO2 per vehicle over time

Memory stays flat however long the log: :class:`ReplayRows` reads the reconstruction's
tables a chunk at a time, merging the vehicles' rows by time then sysid (each vehicle's
rows are in time order), so the summary (per-vehicle counts and maxima), the CSV, GeoJSON
and KML files (written as text, a chunk at a time, no document tree) and the plume fit's
subsample never hold all rows; the two PNGs draw at most :data:`PLOT_POINTS` samples and
track points (every k-th beyond; only logs of hundreds of vehicle-hours have more).
:func:`local_tables` gives all rows at once as arrays (72 bytes a row; the dashboard uses
them). matplotlib is imported only when drawing.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from gcs.outputs import _jsonable
from gcs.replay import Reconstruction, ScanStats, Table
from locus_mavlink.codec import mavlink as M
from missions import strict_json
from missions.geo import GlobalPoint, LocalFrame

__all__ = ["FILE_NAMES", "PLOT_POINTS", "ReplayRows", "build_summary", "choose_origin",
           "local_tables", "read_run_truth", "summary_text", "write_replay_folder"]

FILE_NAMES = {"summary": "summary.json", "samples": "samples.csv", "tracks": "tracks.csv",
              "geojson": "replay.geojson", "kml": "replay.kml", "map": "map.png",
              "timeseries": "timeseries.png"}
SAMPLE_FIELDS = ("t_s", "sysid", "lat_deg", "lon_deg", "alt_rel_m", "x_m", "y_m", "co2_ppm",
                 "time_boot_ms")
TRACK_FIELDS = ("t_s", "sysid", "lat_deg", "lon_deg", "alt_amsl_m", "alt_rel_m", "x_m", "y_m",
                "time_boot_ms")
KML_NS = "http://www.opengis.net/kml/2.2"


def read_run_truth(tlog: Path) -> dict | None:
    """The run folder's ``summary.json`` next to a tlog of ours (origin, true maximum), or None."""
    p = Path(tlog).with_name("summary.json")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or "origin" not in data:
        return None
    return data


def choose_origin(rec: Reconstruction, truth: dict | None) -> tuple[float, float, float] | None:
    """The local frame's origin: the run's, else the first vehicle's home, else its first fix."""
    if truth is not None:
        o = truth.get("origin") or {}
        try:
            return float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_amsl_m"])
        except (KeyError, TypeError, ValueError):
            pass
    for v in rec.vehicles.values():
        if v.home is not None and not (v.home[0] == 0 and v.home[1] == 0):
            return v.home
    for v in rec.vehicles.values():
        if len(v.track):
            t = v.track[0]
            return t[1], t[2], t[3] - t[4]
    return None


def _local(frame: LocalFrame | None, lat, lon) -> tuple[np.ndarray, np.ndarray]:
    lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
    if frame is None or lat.size == 0:
        return np.full(lat.shape, np.nan), np.full(lat.shape, np.nan)
    e, n, _ = frame.to_local(lat, lon, np.full(lat.shape, frame.origin.alt_amsl_m))
    return np.atleast_1d(e), np.atleast_1d(n)


def _name(enum: str, value: int) -> str:
    e = M.enums.get(enum, {}).get(value)
    return e.name if e is not None else str(value)


#: Most samples, and most track points, the map and the time series draw (evenly
#: decimated beyond: on logs of hundreds of vehicle-hours; every file has every row).
PLOT_POINTS = 500_000
#: Rows a merged chunk of :class:`ReplayRows` holds (about 72 bytes each).
MERGE_ROWS = 1 << 18

# table columns -> output columns (x, y: the local position of lat, lon)
_LAYOUTS = {"samples": (SAMPLE_FIELDS, {"t_s": 0, "lat_deg": 2, "lon_deg": 3, "alt_rel_m": 4,
                                        "co2_ppm": 7, "time_boot_ms": 8}),
            "track": (TRACK_FIELDS, {"t_s": 0, "lat_deg": 2, "lon_deg": 3, "alt_amsl_m": 4,
                                     "alt_rel_m": 5, "time_boot_ms": 8})}


def _local_rows(kind: str, tab: Table, rows: np.ndarray, sysid: int,
                frame: LocalFrame | None) -> np.ndarray:
    """Stored ``rows`` of a vehicle's table as output rows (float, with local x/y)."""
    fields, where = _LAYOUTS[kind]
    t = np.empty((len(rows), len(fields)))
    for name, col in where.items():
        t[:, col] = tab.decode(rows, name)
    t[:, 1] = sysid
    xc, yc = fields.index("x_m"), fields.index("y_m")
    t[:, xc], t[:, yc] = _local(frame, t[:, 2], t[:, 3])
    return t


def _sorted_rows(t: np.ndarray) -> np.ndarray:
    order = np.lexsort((t[:, 1], t[:, 0]))  # stable: a vehicle's rows keep their order
    for c in range(t.shape[1]):  # in place, a column at a time
        t[:, c] = t[order, c]
    return t


def _all_rows(rec: Reconstruction, frame: LocalFrame | None, kind: str) -> np.ndarray:
    """Every row of ``kind`` at once, by time then sysid (any table order)."""
    fields, _ = _LAYOUTS[kind]
    parts = [(v.sysid, getattr(v, kind)) for v in rec.vehicles.values()]
    t = np.empty((sum(len(tab) for _, tab in parts), len(fields)))
    i = 0
    for sysid, tab in parts:
        for rows in tab.chunks():
            t[i:i + len(rows)] = _local_rows(kind, tab, rows, sysid, frame)
            i += len(rows)
    return _sorted_rows(t)


def _merged(rec: Reconstruction, frame: LocalFrame | None, kind: str) -> Iterator[np.ndarray]:
    """The rows of ``kind`` by time then sysid, a chunk at a time: each vehicle's table is
    in time order, so they are merged, and each chunk holds every row of its times."""
    parts = [(v.sysid, getattr(v, kind)) for v in rec.vehicles.values()]
    parts = [(s, tab) for s, tab in parts if len(tab)]
    if not parts:
        return
    if not all(tab.sorted for _, tab in parts):  # pragma: no cover - the replay keeps them sorted
        yield _all_rows(rec, frame, kind)
        return
    per = max(1, MERGE_ROWS // len(parts))
    want = [per] * len(parts)
    cursor = [0] * len(parts)
    buf = [tab.new_block(0) for _, tab in parts]
    while True:
        for k, (_, tab) in enumerate(parts):
            need = want[k] - len(buf[k])
            if need > 0 and cursor[k] < len(tab):
                more = tab.read(cursor[k], cursor[k] + need)
                cursor[k] += len(more)
                buf[k] = np.concatenate((buf[k], more)) if len(buf[k]) else more
        live = [k for k, (_, tab) in enumerate(parts) if cursor[k] < len(tab)]
        if live:  # rows before the earliest last time buffered of a table not yet all read
            cut = min(buf[k]["t_s"][-1] for k in live)
            take = [int(np.searchsorted(b["t_s"], cut, "left")) for b in buf]
            if not any(take):  # a run of equal times longer than the buffer: read more of it
                for k in live:
                    if buf[k]["t_s"][-1] == cut:
                        want[k] *= 2
                continue
        else:
            take = [len(b) for b in buf]
        pieces = [_local_rows(kind, parts[k][1], buf[k][:n], parts[k][0], frame)
                  for k, n in enumerate(take) if n]
        if pieces:
            yield _sorted_rows(np.concatenate(pieces)) if len(pieces) > 1 else pieces[0]
        buf = [b[n:] for b, n in zip(buf, take, strict=True)]
        want = [max(per, w // 2) for w in want]
        if not live:
            return


class ReplayRows:
    """The samples and tracks of a reconstruction in the CSV files' columns, read a chunk at
    a time (memory does not grow with them): rows by time then sysid, local x/y.

    Args:
        rec: the reconstruction.
        frame: the local frame (None: x/y are NaN).
    """

    def __init__(self, rec: Reconstruction, frame: LocalFrame | None):
        self.rec, self.frame = rec, frame

    @property
    def samples_count(self) -> int:
        return sum(len(v.samples) for v in self.rec.vehicles.values())

    @property
    def tracks_count(self) -> int:
        return sum(len(v.track) for v in self.rec.vehicles.values())

    def samples(self) -> Iterator[np.ndarray]:
        """The samples (:data:`SAMPLE_FIELDS`), chunks of rows."""
        return _merged(self.rec, self.frame, "samples")

    def tracks(self) -> Iterator[np.ndarray]:
        """The track points (:data:`TRACK_FIELDS`), chunks of rows."""
        return _merged(self.rec, self.frame, "track")

    def track_order(self) -> list[int]:
        """The sysids with a track, in order of their first point (as in :meth:`tracks`)."""
        firsts = [(v.track[0][0], v.sysid) for v in self.rec.vehicles.values() if len(v.track)]
        return [s for _, s in sorted(firsts)]

    def track_of(self, sysid: int) -> Iterator[np.ndarray]:
        """One vehicle's track points, chunks of rows (in time order)."""
        tab = self.rec.vehicles[sysid].track
        for rows in tab.chunks():
            yield _local_rows("track", tab, rows, sysid, self.frame)

    def plot_arrays(self, most: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(samples, tracks) for drawing: every row, or every k-th beyond ``most``
        (:data:`PLOT_POINTS`) of each."""
        most = most or PLOT_POINTS
        return (_decimated(self.samples(), self.samples_count, most, len(SAMPLE_FIELDS)),
                _decimated(self.tracks(), self.tracks_count, most, len(TRACK_FIELDS)))


class _ArrayRows(ReplayRows):
    """:class:`ReplayRows` of arrays (:func:`local_tables`)."""

    def __init__(self, samples: np.ndarray, tracks: np.ndarray):
        self._s = np.asarray(samples, dtype=float).reshape(-1, len(SAMPLE_FIELDS))
        self._t = np.asarray(tracks, dtype=float).reshape(-1, len(TRACK_FIELDS))
        self._by = _by_sysid(self._t)

    samples_count = property(lambda self: len(self._s))
    tracks_count = property(lambda self: len(self._t))

    def samples(self) -> Iterator[np.ndarray]:
        return iter([self._s]) if len(self._s) else iter([])

    def tracks(self) -> Iterator[np.ndarray]:
        return iter([self._t]) if len(self._t) else iter([])

    def track_order(self) -> list[int]:
        return list(self._by)

    def track_of(self, sysid: int) -> Iterator[np.ndarray]:
        return iter([self._by[sysid]])


def _decimated(chunks: Iterator[np.ndarray], n: int, most: int, width: int) -> np.ndarray:
    stride = max(1, -(-n // most))
    out, at = [], 0
    for c in chunks:
        out.append(c[(-at) % stride::stride].copy() if stride > 1 else c)  # not a view: the chunk goes
        at += len(c)
    return np.concatenate(out) if out else np.empty((0, width))


def local_tables(rec: Reconstruction, frame: LocalFrame | None) -> tuple[np.ndarray, np.ndarray]:
    """(samples, tracks): float arrays, one row per CO2 sample / track point, columns as in
    the CSV files (:data:`SAMPLE_FIELDS`, :data:`TRACK_FIELDS`) with local x/y, by time
    then sysid. All in memory (72 bytes a row): :class:`ReplayRows` reads them a chunk at
    a time."""
    rows = ReplayRows(rec, frame)
    out = []
    for chunks, width in ((rows.samples(), len(SAMPLE_FIELDS)), (rows.tracks(), len(TRACK_FIELDS))):
        parts = list(chunks)
        out.append(np.concatenate(parts) if len(parts) > 1 else parts[0] if parts
                   else np.empty((0, width)))
    return out[0], out[1]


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


def _rows(a: np.ndarray, block: int = 8192) -> Iterator[list]:
    """The rows of ``a`` as lists of Python numbers, a block at a time (bounded memory)."""
    for i in range(0, len(a), block):
        yield from a[i:i + block].tolist()


def _by_sysid(rows: np.ndarray) -> dict[int, np.ndarray]:
    """Rows grouped by their sysid column (in order of first appearance)."""
    if not len(rows):
        return {}
    ids, first = np.unique(rows[:, 1], return_index=True)
    return {int(s): rows[rows[:, 1] == s] for s in ids[np.argsort(first)]}


def build_summary(rec: Reconstruction, stats: ScanStats, *, path: Path, frame: LocalFrame | None,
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
        samples = _all_rows(rec, frame, "samples")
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


def summary_text(s: dict) -> str:
    """A few human lines about a replay summary."""
    lines = [f"{s['file']}: {s['frames']} frames, {s['duration_s']:.1f} s from {s['start'] or '?'}"]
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
    if s["losses"]:
        lines.append("  losses: " + ", ".join(f"{x['sysid']} at {x['t_s']:.1f} s" for x in s["losses"]))
    for h in s["heals"]:
        movers = ", ".join(str(m["sysid"]) for m in h["moves"]) or "none (nothing to heal)"
        rec = "n/a" if h["recovery_s"] is None else f"{h['recovery_s']:.1f} s"
        lines.append(f"  heal after loss of {h['loss']['sysid']}: heir moves by {movers}; recovery {rec}")
    mx = s["max_co2"]
    if mx:
        lines.append(f"  max CO2 {mx['ppm']:.1f} ppm by {mx['sysid']} at {mx['lat_deg']:.7f}, "
                     f"{mx['lon_deg']:.7f} (t {mx['t_s']:.1f} s)")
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


# --------------------------------------------------------------------------- files


def _cell(v) -> str:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.8f}".rstrip("0").rstrip(".")
    return str(v)


def _write_csv(f, fields: tuple[str, ...], chunks: Iterator[np.ndarray]) -> None:
    w = csv.writer(f, lineterminator="\n")
    w.writerow(fields)
    for rows in chunks:
        for r in _rows(rows):
            w.writerow([_cell(x) for x in r])


def _pos(lon, lat, alt=None) -> list[float] | None:
    if not (math.isfinite(lon) and math.isfinite(lat)):
        return None
    p = [round(lon, 8), round(lat, 8)]
    if alt is not None and math.isfinite(alt):
        p.append(round(alt, 3))
    return p


def _as_rows(samples, tracks) -> ReplayRows:
    return samples if isinstance(samples, ReplayRows) else _ArrayRows(samples, tracks)


def _dumps(obj) -> str:
    return strict_json.dumps(_jsonable(obj), compact=True)


def _track_feature_text(rows: ReplayRows, sysid: int) -> Iterator[str]:
    """One vehicle's track as a GeoJSON Feature's text, its coordinates written a chunk at a
    time (the text ``json.dumps`` gives the whole feature)."""
    points, first_t, last_t, single = 0, None, None, None
    for pts in rows.track_of(sysid):  # how many coordinates: LineString, Point or nothing
        ok = np.isfinite(pts[:, 3]) & np.isfinite(pts[:, 2])
        points += int(np.count_nonzero(ok))
        if first_t is None and len(pts):
            first_t = float(pts[0, 0])
        if len(pts):
            last_t = float(pts[-1, 0])
        if single is None and ok.any():
            p = pts[np.flatnonzero(ok)[0]]
            single = _pos(p[3], p[2], p[4])
    if not points:
        return
    if points == 1:
        yield '{"type":"Feature","geometry":' + _dumps({"type": "Point", "coordinates": single})
    else:
        yield '{"type":"Feature","geometry":{"type":"LineString","coordinates":['
        sep = ""
        for pts in rows.track_of(sysid):
            coords = [c for c in (_pos(p[3], p[2], p[4]) for p in _rows(pts)) if c is not None]
            if coords:
                yield sep + ",".join(_dumps(c) for c in coords)
                sep = ","
        yield "]}"
    yield ',"properties":' + _dumps({"kind": "track", "sysid": sysid, "points": points,
                                     "t_start_s": first_t, "t_end_s": last_t}) + "}"


def _geojson_text(samples, tracks, summary: dict) -> Iterator[str]:
    """The GeoJSON document's text: samples (Points), tracks (LineStrings), the fit."""
    rows = _as_rows(samples, tracks)
    yield '{"type":"FeatureCollection","features":['
    sep = ""
    alt0 = (summary.get("origin") or {}).get("alt_amsl_m")
    for chunk in rows.samples():
        for r in _rows(chunk):
            p = _pos(r[3], r[2], None if alt0 is None else alt0 + r[4])
            yield sep + _dumps({"type": "Feature",
                                "geometry": None if p is None else {"type": "Point", "coordinates": p},
                                "properties": {"kind": "sample", "t_s": r[0], "sysid": int(r[1]),
                                               "co2_ppm": r[7], "alt_rel_m": r[4]}})
            sep = ","
    for sysid in rows.track_order():
        first = True
        for part in _track_feature_text(rows, sysid):
            yield (sep if first else "") + part
            first = False
        if not first:
            sep = ","
    e = summary.get("source_estimate")
    if e and "max_lat_deg" in e:
        for key in ("max", "source"):
            yield sep + _dumps({"type": "Feature",
                                "geometry": {"type": "Point", "coordinates": _pos(e[f"{key}_lon_deg"], e[f"{key}_lat_deg"])},
                                "properties": {"kind": f"fit_{key}", "x_m": e[f"{key}_xy_m"][0],
                                               "y_m": e[f"{key}_xy_m"][1]}})
            sep = ","
    yield "]}\n"


def build_geojson(samples: np.ndarray, tracks: np.ndarray, summary: dict) -> dict:
    """RFC 7946 FeatureCollection: samples, tracks, the fitted maximum/source (in memory)."""
    return json.loads("".join(_geojson_text(samples, tracks, summary)))


def _kml_text(samples, tracks, summary: dict) -> Iterator[str]:
    """KML 2.2 document: a folder of tracks (absolute altitude) and one of samples."""
    rows = _as_rows(samples, tracks)
    yield f'<?xml version="1.0" encoding="utf-8"?>\n<kml xmlns="{KML_NS}"><Document>'
    yield f"<name>{escape('locus replay: ' + Path(summary['file']).name)}</name>"
    yield "<Folder><name>tracks</name>"
    for sysid in rows.track_order():
        yield (f"<Placemark><name>vehicle {sysid}</name><LineString><altitudeMode>absolute</altitudeMode>"
               f"<coordinates>")
        sep = ""
        for pts in rows.track_of(sysid):
            coords = " ".join(f"{p[3]:.8f},{p[2]:.8f},{p[4]:.2f}" for p in _rows(pts) if math.isfinite(p[2]))
            if coords:
                yield sep + coords
                sep = " "
        yield "</coordinates></LineString></Placemark>"
    yield "</Folder><Folder><name>CO2 samples</name>"
    alt0 = (summary.get("origin") or {}).get("alt_amsl_m") or 0.0
    for chunk in rows.samples():
        for r in _rows(chunk):
            if not (math.isfinite(r[2]) and math.isfinite(r[3])):
                continue
            data = "".join(f"<Data name={quoteattr(k)}><value>{val}</value></Data>" for k, val in (
                ("sysid", int(r[1])), ("t_s", f"{r[0]:.3f}"), ("co2_ppm", f"{r[7]:.3f}")))
            yield (f"<Placemark><name>{r[7]:.1f} ppm</name><ExtendedData>{data}</ExtendedData>"
                   f"<Point><altitudeMode>absolute</altitudeMode>"
                   f"<coordinates>{r[3]:.8f},{r[2]:.8f},{alt0 + r[4]:.2f}</coordinates></Point></Placemark>")
    yield "</Folder>"
    e = summary.get("source_estimate")
    if e and "max_lat_deg" in e:
        yield (f"<Placemark><name>fitted plume maximum</name><Point>"
               f"<coordinates>{e['max_lon_deg']:.8f},{e['max_lat_deg']:.8f},0</coordinates></Point></Placemark>")
    yield "</Document></kml>\n"


def build_kml(samples: np.ndarray, tracks: np.ndarray, summary: dict) -> bytes:
    """KML 2.2 document: a folder of tracks (absolute altitude) and one of samples."""
    return "".join(_kml_text(samples, tracks, summary)).encode("utf-8")


def _formation_times(summary: dict, chosen: list[float] | None) -> list[float]:
    if chosen:
        return chosen
    times = [x["t_s"] for x in summary["losses"]]
    times += [h["end_s"] for h in summary["heals"] if h["end_s"] is not None]
    return times[:8]


def _position_at(tracks_by: dict[int, np.ndarray], t: float) -> list[tuple[int, float, float]]:
    out = []
    for sysid, a in tracks_by.items():
        if a[0, 0] - 1.5 <= t <= a[-1, 0] + 1.5:
            k = int(np.argmin(np.abs(a[:, 0] - t)))
            out.append((sysid, a[k, 6], a[k, 7]))
    return out


def _write_map(f, samples, tracks, summary, fit, formation_at) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(9.0, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    by = _by_sysid(tracks)
    for sysid, a in by.items():
        ax.plot(a[:, 6], a[:, 7], color="0.55", lw=0.8, alpha=0.8, zorder=2)
        ax.annotate(str(sysid), (a[-1, 6], a[-1, 7]), fontsize=7, color="0.3")
    handles = [Line2D([], [], color="0.55", lw=0.8, label="tracks (1 Hz)")]
    ok = samples[np.isfinite(samples[:, 5]) & np.isfinite(samples[:, 7])]
    ok = ok[np.argsort(ok[:, 7], kind="stable")]  # the highest drawn last, on top
    if len(ok):
        sc = ax.scatter(ok[:, 5], ok[:, 6], c=ok[:, 7], cmap="viridis",
                        s=6 if len(ok) > 1000 else 10, linewidths=0, zorder=3, rasterized=True)
        fig.colorbar(sc, ax=ax, label="CO2 (ppm)", shrink=0.8)
    times = _formation_times(summary, formation_at)
    for t in times:
        pts = _position_at(by, t)
        if len(pts) >= 2:
            xy = np.array([p[1:] for p in pts])
            ax.scatter(xy[:, 0], xy[:, 1], s=28, facecolors="none", edgecolors="tab:orange", zorder=4)
            ax.annotate(f"{t:.0f} s", (xy[:, 0].mean(), xy[:, 1].max()), fontsize=7, color="tab:orange")
    if times:
        handles.append(Line2D([], [], marker="o", ls="", markerfacecolor="none", color="tab:orange",
                              label="formation at " + ", ".join(f"{t:.0f}" for t in times) + " s"))
    for x in summary["losses"]:
        a = by.get(x["sysid"])
        if a is not None:
            k = int(np.searchsorted(a[:, 0], x["t_s"]) - 1)
            k = max(0, min(k, len(a) - 1))
            ax.plot(a[k, 6], a[k, 7], marker="X", ms=10, color="tab:red", markeredgecolor="k", ls="", zorder=6)
    if summary["losses"]:
        handles.append(Line2D([], [], marker="X", ls="", color="tab:red", markeredgecolor="k", label="lost"))
    frame_o = summary.get("origin")
    if summary["heir_moves"] and frame_o:
        fr = LocalFrame(GlobalPoint(frame_o["lat_deg"], frame_o["lon_deg"], frame_o["alt_amsl_m"]))
        for m in summary["heir_moves"]:
            (x0,), (y0,) = _local(fr, [m["from"]["lat_deg"]], [m["from"]["lon_deg"]])
            (x1,), (y1,) = _local(fr, [m["to"]["lat_deg"]], [m["to"]["lon_deg"]])
            ax.annotate("", (x1, y1), (x0, y0), arrowprops={"arrowstyle": "->", "color": "tab:purple", "lw": 1.5},
                        zorder=7)
        handles.append(Line2D([], [], color="tab:purple", lw=1.5, label="heir move"))
    if fit is not None:
        cloud = np.array(fit.get("bootstrap_max_xy_m") or [], dtype=float).reshape(-1, 2)
        if len(cloud):
            ax.scatter(cloud[:, 0], cloud[:, 1], s=4, color="gold", alpha=0.6, zorder=7)
        ax.plot(*fit["max_xy_m"], marker="*", ms=16, color="gold", markeredgecolor="k", ls="", zorder=8)
        ax.plot(*fit["source_xy_m"], marker="s", ms=6, color="gold", markeredgecolor="k", ls="", zorder=8)
        th = math.radians(fit["wind_towards_deg"])
        sx, sy = fit["source_xy_m"]
        ax.annotate("", (sx + 10 * math.cos(th), sy + 10 * math.sin(th)), (sx, sy),
                    arrowprops={"arrowstyle": "->", "color": "k", "lw": 1}, zorder=8)
        handles += [Line2D([], [], marker="*", ls="", color="gold", markeredgecolor="k", ms=11,
                           label=f"fitted maximum ({fit.get('bootstrap', 0)} bootstrap fits)"),
                    Line2D([], [], marker="s", ls="", color="gold", markeredgecolor="k", ms=6,
                           label="fitted source, wind arrow")]
    t = summary.get("truth")
    if t:
        ax.plot(*t["true_max_xy_m"], marker="+", ms=16, mew=2, color="tab:red", ls="", zorder=9)
        handles.append(Line2D([], [], marker="+", ls="", color="tab:red", mew=2, ms=11, label="true maximum"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, color="0.92", lw=0.6, zorder=0)
    ax.set_title(f"replay of {Path(summary['file']).name}: {len(summary['vehicles'])} vehicles, "
                 f"{summary['samples_count']} samples", fontsize=10)
    ax.legend(handles=handles, fontsize=7, loc="best", framealpha=0.8)
    fig.savefig(f, format="png", dpi=90)


def _write_timeseries(f, samples, tracks, summary) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 5.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for v in summary["vehicles"]:
        sid = v["sysid"]
        tr = tracks[tracks[:, 1] == sid]
        if len(tr):
            line, = ax1.plot(tr[:, 0], tr[:, 5], lw=0.9, label=f"{sid}")
            colour = line.get_color()
        else:
            colour = None
        sm = samples[samples[:, 1] == sid]
        if len(sm):
            ax2.plot(sm[:, 0], sm[:, 7], lw=0.7, color=colour, label=f"{sid}")
    for x in summary["losses"]:
        for ax in (ax1, ax2):
            ax.axvline(x["t_s"], color="tab:red", lw=0.8, ls="--")
    ax1.set_ylabel("altitude above home (m)")
    ax2.set_ylabel("CO2 (ppm)")
    ax2.set_xlabel("time from log start (s); dashed: losses")
    for ax in (ax1, ax2):
        ax.grid(True, color="0.92")
    if summary["vehicles"]:
        ax1.legend(title="sysid", fontsize=7, ncol=min(10, len(summary["vehicles"])), loc="best")
    fig.savefig(f, format="png", dpi=90)


def write_replay_folder(out_dir: Path, summary: dict, samples: ReplayRows | np.ndarray,
                        tracks: np.ndarray | None, fit: dict | None,
                        formation_at: list[float] | None = None) -> dict[str, Path]:
    """Write the replay's files into the existing folder ``out_dir``; never overwrite.

    Args:
        samples, tracks: a :class:`ReplayRows` (the files are written a chunk at a time;
            ``tracks`` is then None) or the arrays of :func:`local_tables`. The two PNGs draw
            at most :data:`PLOT_POINTS` samples and track points (every k-th beyond).

    Raises:
        FileExistsError: one of the files is already there (nothing is written then).
    """
    paths = {k: Path(out_dir) / n for k, n in FILE_NAMES.items()}
    for p in paths.values():
        if p.exists() or p.is_symlink():
            raise FileExistsError(f"{p} already exists; not overwriting it")
    rows = _as_rows(samples, tracks)
    writers = {
        "summary": lambda f: f.write(strict_json.dumps(summary, indent=2) + "\n"),
        "samples": lambda f: _write_csv(f, SAMPLE_FIELDS, rows.samples()),
        "tracks": lambda f: _write_csv(f, TRACK_FIELDS, rows.tracks()),
        "geojson": lambda f: f.writelines(_geojson_text(rows, None, summary)),
        "kml": lambda f: f.writelines(_kml_text(rows, None, summary)),
    }
    for key, write in writers.items():
        with open(paths[key], "x", encoding="utf-8", newline="") as f:
            write(f)
    shown_samples, shown_tracks = rows.plot_arrays()
    for key, draw in (("map", lambda f: _write_map(f, shown_samples, shown_tracks, summary, fit, formation_at)),
                      ("timeseries", lambda f: _write_timeseries(f, shown_samples, shown_tracks, summary))):
        f = open(paths[key], "xb")  # noqa: SIM115 - removed if drawing fails
        try:
            with f:
                draw(f)
        except BaseException:
            paths[key].unlink(missing_ok=True)
            raise
    return paths
