"""One flight data model: the tables and events a live flight and its replay both produce.

Theory of operation
-------------------
A flight is two tables and a few short lists of events:

* **samples**: one row per CO2 reading, columns :data:`SAMPLE_FIELDS` (t_s, sysid,
  lat_deg, lon_deg, alt_rel_m, x_m, y_m, co2_ppm, time_boot_ms, waypoint);
* **tracks**: the 1 Hz positions, columns :data:`TRACK_FIELDS` (t_s, sysid, lat_deg,
  lon_deg, alt_amsl_m, alt_rel_m, x_m, y_m, time_boot_ms);
* **events**: vehicles, losses and returns, heals, heir moves, formation snapshots, marked
  points (estimate or best reading, true maximum, fitted maximum and source) and the plume
  fit.

Rows are float64 (NaN where a value is unknown: a reading before the first position fix,
the waypoint of a reading no survey step asked for), by time then sysid; local x/y are ENU
metres around the flight's origin. Tables are :class:`Rows`: read a chunk at a time
(:meth:`Rows.chunks`, one vehicle's :meth:`Rows.of`), so a log of hundreds of
vehicle-hours is written in flat memory (the replay's tables spill to temporary files,
:class:`gcs.replay.Table`).

The tlog is the flight's record of what the vehicles said. So both producers read the
tables from a tlog's reconstruction (:func:`from_log`): ``locus replay`` from the log it is
given, ``locus fly`` from its own ``flight.tlog`` once the flight is over. What only the
live ground station knows (which readings the survey took at which waypoint, the
estimate, the outcome, the formation it commanded) is joined on from its
:class:`~gcs.record.FlightRecord` and its run summary (``run``): the survey's readings are
found in the samples table by (sysid, time_boot_ms) and get their waypoint. A replay of a
run folder of ours reads the same run summary from ``summary.json`` next to the tlog
(:func:`read_run_truth`), so both write the same rows. :func:`from_record` builds the
model from a record alone (a record without a log: tests, tools), with the survey's
readings as the samples and the runner's 1 Hz tracks.

:mod:`gcs.outputs` writes a :class:`FlightData` to files.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from missions.geo import GlobalPoint, LocalFrame

__all__ = [
    "MERGE_ROWS",
    "PLOT_POINTS",
    "SAMPLE_FIELDS",
    "TRACK_FIELDS",
    "ArrayRows",
    "FlightData",
    "LogRows",
    "Rows",
    "choose_origin",
    "from_log",
    "from_record",
    "local_tables",
    "marked_points",
    "read_run_truth",
]

#: Columns of the samples table (and of ``samples.csv``), in order.
SAMPLE_FIELDS: tuple[str, ...] = ("t_s", "sysid", "lat_deg", "lon_deg", "alt_rel_m", "x_m", "y_m",
                                  "co2_ppm", "time_boot_ms", "waypoint")
#: Columns of the tracks table (and of ``tracks.csv``), in order.
TRACK_FIELDS: tuple[str, ...] = ("t_s", "sysid", "lat_deg", "lon_deg", "alt_amsl_m", "alt_rel_m",
                                 "x_m", "y_m", "time_boot_ms")

#: Most samples, and most track points, the map and the time series draw (evenly
#: decimated beyond: on logs of hundreds of vehicle-hours; every file has every row).
PLOT_POINTS = 500_000
#: Rows a merged chunk of :class:`LogRows` holds (about 80 bytes each).
MERGE_ROWS = 1 << 18

_WAYPOINT = SAMPLE_FIELDS.index("waypoint")


# --------------------------------------------------------------------------- tables


class Rows:
    """A table of rows (float64, by time then sysid), read a chunk at a time.

    Subclasses give :meth:`chunks`, :meth:`order`, :meth:`of` and ``count``.
    """

    fields: tuple[str, ...] = ()
    count: int = 0

    def chunks(self) -> Iterator[np.ndarray]:  # pragma: no cover - abstract
        raise NotImplementedError

    def order(self) -> list[int]:  # pragma: no cover - abstract
        """The sysids with rows, in order of their first row."""
        raise NotImplementedError

    def of(self, sysid: int) -> Iterator[np.ndarray]:  # pragma: no cover - abstract
        """One vehicle's rows, chunks in time order."""
        raise NotImplementedError

    def array(self) -> np.ndarray:
        """Every row at once (``count`` x columns)."""
        parts = list(self.chunks())
        if not parts:
            return np.empty((0, len(self.fields)))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def plot_array(self, most: int | None = None) -> np.ndarray:
        """Every row, or every k-th beyond ``most`` (:data:`PLOT_POINTS`), for drawing."""
        most = most or PLOT_POINTS
        stride = max(1, -(-self.count // most))
        out, at = [], 0
        for c in self.chunks():
            out.append(c[(-at) % stride::stride].copy() if stride > 1 else c)  # not a view: the chunk goes
            at += len(c)
        return np.concatenate(out) if out else np.empty((0, len(self.fields)))


class ArrayRows(Rows):
    """Rows held in memory (an array of ``fields`` columns, sorted here by time then sysid)."""

    def __init__(self, rows: np.ndarray, fields: tuple[str, ...]):
        self.fields = fields
        a = np.asarray(rows, dtype=float).reshape(-1, len(fields))
        self._a = a[np.lexsort((a[:, 1], a[:, 0]))] if len(a) else a
        self.count = len(self._a)

    def chunks(self) -> Iterator[np.ndarray]:
        return iter([self._a]) if len(self._a) else iter([])

    def order(self) -> list[int]:
        if not len(self._a):
            return []
        ids, first = np.unique(self._a[:, 1], return_index=True)
        return [int(s) for s in ids[np.argsort(first)]]

    def of(self, sysid: int) -> Iterator[np.ndarray]:
        mine = self._a[self._a[:, 1] == sysid]
        return iter([mine]) if len(mine) else iter([])


# table columns of the replay's Tables -> output columns (x, y: the local position of lat, lon)
_LAYOUTS = {"samples": (SAMPLE_FIELDS, {"t_s": 0, "lat_deg": 2, "lon_deg": 3, "alt_rel_m": 4,
                                        "co2_ppm": 7, "time_boot_ms": 8}),
            "track": (TRACK_FIELDS, {"t_s": 0, "lat_deg": 2, "lon_deg": 3, "alt_amsl_m": 4,
                                     "alt_rel_m": 5, "time_boot_ms": 8})}


def _local(frame: LocalFrame | None, lat, lon) -> tuple[np.ndarray, np.ndarray]:
    lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
    if frame is None or lat.size == 0:
        return np.full(lat.shape, np.nan), np.full(lat.shape, np.nan)
    e, n, _ = frame.to_local(lat, lon, np.full(lat.shape, frame.origin.alt_amsl_m))
    return np.atleast_1d(e), np.atleast_1d(n)


class _Waypoints:
    """The survey's readings: (sysid, time_boot_ms) -> waypoint, looked up a chunk at a time."""

    def __init__(self, readings: dict[tuple[int, int], int]):
        keys = np.array([(s << 32) | (b & 0xFFFFFFFF) for s, b in readings], dtype=np.int64)
        order = np.argsort(keys)
        self.keys = keys[order]
        self.values = np.array(list(readings.values()), dtype=float)[order]

    def lookup(self, sysid: int, boot_ms: np.ndarray) -> np.ndarray:
        out = np.full(len(boot_ms), np.nan)
        if not len(self.keys) or not len(boot_ms):
            return out
        want = (np.int64(sysid) << 32) | boot_ms.astype(np.int64)
        k = np.minimum(np.searchsorted(self.keys, want), len(self.keys) - 1)
        hit = self.keys[k] == want
        out[hit] = self.values[k[hit]]
        return out


def _local_rows(kind: str, tab, rows: np.ndarray, sysid: int, frame: LocalFrame | None,
                waypoints: _Waypoints | None = None) -> np.ndarray:
    """Stored ``rows`` of a vehicle's table as output rows (float, with local x/y)."""
    fields, where = _LAYOUTS[kind]
    t = np.empty((len(rows), len(fields)))
    for name, col in where.items():
        t[:, col] = tab.decode(rows, name)
    t[:, 1] = sysid
    xc, yc = fields.index("x_m"), fields.index("y_m")
    t[:, xc], t[:, yc] = _local(frame, t[:, 2], t[:, 3])
    if kind == "samples":
        t[:, _WAYPOINT] = np.nan if waypoints is None else waypoints.lookup(sysid, rows["time_boot_ms"])
    return t


def _sorted_rows(t: np.ndarray) -> np.ndarray:
    order = np.lexsort((t[:, 1], t[:, 0]))  # stable: a vehicle's rows keep their order
    for c in range(t.shape[1]):  # in place, a column at a time
        t[:, c] = t[order, c]
    return t


class LogRows(Rows):
    """The samples or the tracks of a replay's reconstruction (:class:`gcs.replay.Reconstruction`),
    read a chunk at a time: each vehicle's table is in time order, so they are merged by time
    then sysid, and each chunk holds every row of its times. Memory does not grow with them.

    Args:
        rec: the reconstruction.
        frame: the local frame (None: x/y are NaN).
        kind: "samples" or "track".
        waypoints: the survey's readings, for the samples' waypoint column.
    """

    def __init__(self, rec, frame: LocalFrame | None, kind: str, waypoints: _Waypoints | None = None):
        self.rec, self.frame, self.kind, self._wp = rec, frame, kind, waypoints
        self.fields = _LAYOUTS[kind][0]

    @property
    def count(self) -> int:  # type: ignore[override]
        return sum(len(getattr(v, self.kind)) for v in self.rec.vehicles.values())

    def _parts(self) -> list:
        parts = [(v.sysid, getattr(v, self.kind)) for v in self.rec.vehicles.values()]
        return [(s, tab) for s, tab in parts if len(tab)]

    def _rows(self, tab, rows, sysid) -> np.ndarray:
        return _local_rows(self.kind, tab, rows, sysid, self.frame, self._wp)

    def _all(self, parts) -> np.ndarray:
        t = np.empty((sum(len(tab) for _, tab in parts), len(self.fields)))
        i = 0
        for sysid, tab in parts:
            for rows in tab.chunks():
                t[i:i + len(rows)] = self._rows(tab, rows, sysid)
                i += len(rows)
        return _sorted_rows(t)

    def chunks(self) -> Iterator[np.ndarray]:
        parts = self._parts()
        if not parts:
            return
        if not all(tab.sorted for _, tab in parts):  # pragma: no cover - the replay keeps them sorted
            yield self._all(parts)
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
            pieces = [self._rows(parts[k][1], buf[k][:n], parts[k][0])
                      for k, n in enumerate(take) if n]
            if pieces:
                yield _sorted_rows(np.concatenate(pieces)) if len(pieces) > 1 else pieces[0]
            buf = [b[n:] for b, n in zip(buf, take, strict=True)]
            want = [max(per, w // 2) for w in want]
            if not live:
                return

    def order(self) -> list[int]:
        firsts = [(tab[0][0], s) for s, tab in self._parts()]
        return [s for _, s in sorted(firsts)]

    def of(self, sysid: int) -> Iterator[np.ndarray]:
        tab = getattr(self.rec.vehicles[sysid], self.kind)
        for rows in tab.chunks():
            yield self._rows(tab, rows, sysid)


def local_tables(rec, frame: LocalFrame | None) -> tuple[np.ndarray, np.ndarray]:
    """(samples, tracks) of a reconstruction: float arrays, columns :data:`SAMPLE_FIELDS` and
    :data:`TRACK_FIELDS`, by time then sysid, all in memory (80 bytes a row; the dashboard
    holds them). :class:`LogRows` reads them a chunk at a time."""
    return LogRows(rec, frame, "samples").array(), LogRows(rec, frame, "track").array()


# --------------------------------------------------------------------------- the model


@dataclass
class FlightData:
    """One flight, as every output file is written from it.

    Attributes:
        title: what the flight is called on maps and in KML (e.g. "replay of flight.tlog").
        origin: (lat deg, lon deg, alt AMSL m) of the local frame, or None (unlocated).
        samples, tracks: the tables (:data:`SAMPLE_FIELDS`, :data:`TRACK_FIELDS`).
        vehicles: the sysids, in order of discovery.
        losses, returns: (t_s, sysid), on the tables' clock.
        heals: {"start_s", "end_s", "lost": [sysids]} (the survey's own, on its clock) or
            the replay's heal records (``loss``, ``moves``, ``recovery_s``).
        heir_moves: {"sysid", "from": {lat_deg, lon_deg}, "to": {...}, ...}: from the flight's
            journal when it has one (:func:`gcs.journal.moves_from_journal`: what its strategy
            decided, with ``reason`` heir/rebalance/insert), else found among the guided
            targets (:func:`gcs.replay.heir_moves`).
        snapshots: the formation the survey commanded (:class:`gcs.record.FormationSnapshot`;
            only a live flight has them).
        points: marked points, each {"kind", "lat_deg", "lon_deg", "properties"}: kinds
            "estimate" (the maximum found) or "best_reading", "true_max", "fit_max",
            "fit_source".
        fit: the plume fit (:func:`gcs.plumefit.fit_plume`), or None.
        formation_at: times to draw the formation at on the map (None: losses and heals).
        summary: the ``summary.json`` document.
        subtitle: one line under the map's title (the outcome).
    """

    title: str
    origin: tuple[float, float, float] | None
    samples: Rows
    tracks: Rows
    vehicles: list[int] = field(default_factory=list)
    losses: list[tuple[float, int]] = field(default_factory=list)
    returns: list[tuple[float, int]] = field(default_factory=list)
    heals: list[dict] = field(default_factory=list)
    heir_moves: list[dict] = field(default_factory=list)
    snapshots: list = field(default_factory=list)
    points: list[dict] = field(default_factory=list)
    fit: dict | None = None
    formation_at: list[float] | None = None
    summary: dict = field(default_factory=dict)
    subtitle: str = ""

    @property
    def frame(self) -> LocalFrame | None:
        if self.origin is None:
            return None
        try:
            return LocalFrame(GlobalPoint(*(float(v) for v in self.origin)))
        except ValueError:
            return None


def _finite(v) -> bool:
    try:
        return v is not None and math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def marked_points(run: dict | None, frame: LocalFrame | None, fit: dict | None) -> list[dict]:
    """The points a flight marks: from the run summary (``run``, the document
    :func:`gcs.outputs.summary.build_summary` writes) the estimate when the maximum was found,
    else the best reading, and the true maximum when known; from the plume fit its maximum
    and source."""
    out: list[dict] = []
    if run:
        est = run.get("estimate") if run.get("found") else None
        point, kind = (est, "estimate") if est else (run.get("best_reading"), "best_reading")
        if point and _finite(point.get("lat_deg")) and _finite(point.get("lon_deg")):
            out.append({"kind": kind, "lat_deg": float(point["lat_deg"]), "lon_deg": float(point["lon_deg"]),
                        "properties": {k: v for k, v in point.items() if k != "kind"}})
        tm = run.get("true_max_xy_m")
        if tm and frame is not None and all(_finite(v) for v in tm):
            tx, ty = (float(v) for v in tm)
            lat, lon, _ = frame.to_global(tx, ty, 0.0)
            out.append({"kind": "true_max", "lat_deg": float(lat), "lon_deg": float(lon),
                        "properties": {"x_m": tx, "y_m": ty}})
    if fit is not None and frame is not None:
        for key in ("max", "source"):
            x, y = (float(v) for v in fit[f"{key}_xy_m"])
            lat, lon, _ = frame.to_global(x, y, 0.0)
            out.append({"kind": f"fit_{key}", "lat_deg": float(lat), "lon_deg": float(lon),
                        "properties": {"x_m": x, "y_m": y}})
    return out


def read_run_truth(tlog: Path) -> dict | None:
    """The run folder's ``summary.json`` next to a tlog of ours (origin, estimate, true
    maximum), or None."""
    p = Path(tlog).with_name("summary.json")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or "origin" not in data:
        return None
    return data


def choose_origin(rec, truth: dict | None) -> tuple[float, float, float] | None:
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


def from_log(rec, stats, *, path: Path, run: dict | None = None, fit: bool = True,
             bootstrap: int = 50, segment: dict | None = None,
             formation_at: list[float] | None = None,
             survey: Callable[[], dict[tuple[int, int], int]] | dict | None = None) -> FlightData:
    """The flight a reconstruction holds, with its analysis: heir moves, the plume fit and the
    replay's summary (:func:`gcs.outputs.summary.log_summary`).

    Args:
        rec, stats: :func:`gcs.replay.replay_file` (or a segment's) reconstruction and scan.
        path: the tlog.
        run: the run summary of a flight of ours (the live run's, or ``summary.json`` next
            to the tlog: :func:`read_run_truth`): its origin, estimate and true maximum.
        fit, bootstrap: fit a plume to the samples (``bootstrap`` refits for its spread).
        segment: which segment of the log ``rec`` is (:meth:`gcs.replay.Segment.as_dict`).
        formation_at: times to draw the formation at on the map.
        survey: the survey's readings, (sysid, time_boot_ms) -> waypoint, for the samples'
            waypoint column (a live flight knows them; a replay does not).
    """
    from gcs.outputs.summary import log_summary
    from gcs.plumefit import fit_plume_chunks
    from gcs.replay import heir_moves

    origin = choose_origin(rec, run)
    data = FlightData(title=f"flight of {Path(path).name}", origin=origin,
                      samples=LogRows(rec, None, "samples"), tracks=LogRows(rec, None, "track"))
    frame = data.frame
    if frame is None:
        data.origin = None
    wp = _Waypoints(survey) if survey else None
    data.samples = LogRows(rec, frame, "samples", wp)
    data.tracks = LogRows(rec, frame, "track")
    if fit and frame is not None:
        data.fit = fit_plume_chunks(lambda: ((c[:, 5], c[:, 6], c[:, 7]) for c in data.samples.chunks()),
                                    bootstrap=bootstrap)
    from gcs.journal import JOURNAL_NAME, moves_from_journal

    # a flight of ours: what its strategy decided (journal); any other log: the heuristic
    story = moves_from_journal(Path(path).parent / JOURNAL_NAME, rec.start_unix_s, rec.end_s, frame,
                               rec.time_scale) \
        if frame is not None else None
    moves, heals = story if story is not None else (heir_moves(rec) if rec.targets else ([], []))
    data.vehicles = list(rec.vehicles)
    data.losses, data.returns = list(rec.losses), list(rec.returns)
    data.heals, data.heir_moves = heals, moves
    data.points = marked_points(run, frame, data.fit)
    data.formation_at = formation_at
    data.summary = log_summary(rec, stats, path=path, frame=frame, moves=moves, heals=heals,
                               fit=data.fit, truth=run, segment=segment)
    data.summary["heals_from"] = "journal" if story is not None else "guided targets"
    n = len(data.summary["vehicles"])
    data.subtitle = f"{n} vehicle{'s' if n != 1 else ''}, {data.summary['samples_count']} samples"
    return data


def from_record(record, run: dict) -> FlightData:
    """The flight a :class:`~gcs.record.FlightRecord` holds, without its log: the survey's
    readings are the samples, the runner's 1 Hz tracks the tracks (no time_boot_ms).

    Args:
        record: the record.
        run: its run summary (:func:`gcs.outputs.summary.build_summary`).
    """
    origin = tuple(float(v) for v in record.origin)
    frame = LocalFrame(GlobalPoint(*origin))
    s = np.array([(c.t_s, c.sysid, c.lat_deg, c.lon_deg, c.alt_rel_m, c.x_m, c.y_m, c.co2_ppm,
                   c.time_boot_ms, c.waypoint) for c in record.samples], dtype=float).reshape(-1, len(SAMPLE_FIELDS))
    pts = [p for p in record.tracks if _finite(p.x_m) and _finite(p.y_m) and _finite(p.z_m)]
    t = np.full((len(pts), len(TRACK_FIELDS)), np.nan)
    if pts:
        t[:, 0] = [p.t_s for p in pts]
        t[:, 1] = [p.sysid for p in pts]
        t[:, 6] = [p.x_m for p in pts]
        t[:, 7] = [p.y_m for p in pts]
        t[:, 5] = [p.z_m for p in pts]
        lat, lon, _ = frame.to_global(t[:, 6], t[:, 7], t[:, 5])
        t[:, 2], t[:, 3] = np.atleast_1d(lat), np.atleast_1d(lon)
        t[:, 4] = origin[2] + t[:, 5]
    vehicles = list(dict.fromkeys([int(v) for v in record.sysids] + [int(r) for r in t[:, 1]]
                                  + [int(r) for r in s[:, 1]]))
    return FlightData(
        title=f"{record.algorithm} survey", origin=origin,
        samples=ArrayRows(s, SAMPLE_FIELDS), tracks=ArrayRows(t, TRACK_FIELDS), vehicles=vehicles,
        losses=[(float(a), int(b)) for a, b in record.losses],
        returns=[(float(a), int(b)) for a, b in record.returns],
        heals=[{"start_s": h.start_s, "end_s": h.end_s, "lost": list(h.lost)} for h in record.heals],
        snapshots=list(record.snapshots), points=marked_points(run, frame, None), summary=run)
