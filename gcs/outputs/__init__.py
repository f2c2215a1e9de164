"""The one set of outputs: what a flight leaves on disk, live (``locus fly``) or replayed
(``locus replay``), and the GeoJSON and KML of a plan (``locus plan``).

A flight is written from its :class:`~gcs.flightdata.FlightData` by :func:`write_outputs`,
into an existing folder, never overwriting:

``summary.json``    the summary (:mod:`gcs.outputs.summary`): of a live flight its outcome,
                    with the analysis of its log under ``"log"``; of a replay that analysis
``samples.csv``     one row per CO2 reading (:data:`~gcs.flightdata.SAMPLE_FIELDS`)
``tracks.csv``      the 1 Hz tracks (:data:`~gcs.flightdata.TRACK_FIELDS`)
``flight.geojson``  RFC 7946: samples, tracks, estimate or best reading, true maximum, fit
``flight.kml``      KML 2.2 (Google Earth, QGIS): tracks, samples, the same points
``map.png``         the map (:mod:`gcs.outputs.maps`)
``timeseries.png``  altitude and CO2 per vehicle over time

A live flight and the replay of its ``flight.tlog`` write the same files with the same
names, and the same rows: both read the tables from the log (:func:`gcs.flightdata.from_log`;
see there for what only the live flight knows). If any of the files is already there,
:class:`FileExistsError` is raised (naming it) before anything is written, and every file is
created exclusively; a PNG whose drawing fails is removed.

Modules: :mod:`~gcs.outputs.csv`, :mod:`~gcs.outputs.geojson`, :mod:`~gcs.outputs.kml`,
:mod:`~gcs.outputs.maps`, :mod:`~gcs.outputs.summary`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

from gcs.flightdata import SAMPLE_FIELDS, TRACK_FIELDS, FlightData, from_log, from_record
from gcs.outputs import csv as _csv
from gcs.outputs import geojson as _geojson
from gcs.outputs import kml as _kml
from gcs.outputs import maps
from gcs.outputs.summary import (
    _dumps,
    build_summary,
    log_summary,
    log_summary_text,
    outcome_of,
    summary_text,
)

__all__ = [
    "CSV_FIELDS",
    "FILE_NAMES",
    "build_summary",
    "log_summary",
    "log_summary_text",
    "outcome_of",
    "summary_text",
    "write_outputs",
    "write_run_folder",
]

log = logging.getLogger("gcs.outputs")

#: The files of a flight's folder, by the key :func:`write_outputs` returns them under.
FILE_NAMES: dict[str, str] = {
    "summary": "summary.json",
    "samples": "samples.csv",
    "tracks": "tracks.csv",
    "geojson": "flight.geojson",
    "kml": "flight.kml",
    "map": "map.png",
    "timeseries": "timeseries.png",
}

#: Columns of ``samples.csv``, in order.
CSV_FIELDS = SAMPLE_FIELDS


def _refuse_existing(out_dir: Path) -> dict[str, Path]:
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise NotADirectoryError(f"{out_dir} is not an existing folder")
    paths = {key: out_dir / name for key, name in FILE_NAMES.items()}
    for path in paths.values():
        if path.exists() or path.is_symlink():
            raise FileExistsError(f"{path} already exists; not overwriting it")
    return paths


def write_outputs(data: FlightData, out_dir: Path, *,
                  on_file: Callable[[str, int, int], None] | None = None) -> dict[str, Path]:
    """Write the flight's files into the existing folder ``out_dir``; never overwrite.

    The tables are read a chunk at a time (memory stays flat however long the flight); the
    two PNGs draw at most :data:`gcs.flightdata.PLOT_POINTS` samples and track points
    (every k-th beyond).

    Args:
        on_file: called with (file name, files written so far, files in all) before each file
            (the command line's progress bar).

    Returns:
        the written files by key (:data:`FILE_NAMES`).

    Raises:
        NotADirectoryError: ``out_dir`` is not an existing folder.
        FileExistsError: one of the files is already there (nothing is written then).
    """
    paths = _refuse_existing(out_dir)
    summary = _dumps(data.summary)  # a bad summary fails before anything lands on disk
    writers = {
        "summary": lambda f: f.write(summary),
        "samples": lambda f: _csv.write_csv(f, SAMPLE_FIELDS, data.samples.chunks()),
        "tracks": lambda f: _csv.write_csv(f, TRACK_FIELDS, data.tracks.chunks()),
        "geojson": lambda f: _geojson.write_flight_geojson(f, data),
        "kml": lambda f: _kml.write_flight_kml(f, data),
    }
    drawings = (("map", maps.write_map), ("timeseries", maps.write_timeseries))
    count = len(writers) + len(drawings)

    def starting(key: str, k: int) -> None:
        if on_file is not None:
            on_file(paths[key].name, k, count)

    for k, (key, write) in enumerate(writers.items()):
        starting(key, k)
        with open(paths[key], "x", encoding="utf-8", newline="") as f:
            write(f)
    shown_samples, shown_tracks = data.samples.plot_array(), data.tracks.plot_array()
    for k, (key, draw) in enumerate(drawings, start=len(writers)):
        starting(key, k)
        f = open(paths[key], "xb")  # noqa: SIM115 - closed below; removed if drawing fails
        try:
            with f:
                draw(f, shown_samples, shown_tracks, data)
        except BaseException:
            paths[key].unlink(missing_ok=True)  # ours (created exclusively): no half a PNG
            raise
    return paths


def run_flight_data(record, tlog: Path | None = None, *, fit: bool = True,
                    bootstrap: int = 50) -> FlightData:
    """The :class:`FlightData` of a live flight: read from its tlog (as its replay reads it)
    with what only the live flight knows joined on; from the record alone when there is no
    readable log.

    Args:
        record: the flight's :class:`~gcs.record.FlightRecord`.
        tlog: the flight's log (``flight.tlog``), closed.
        fit, bootstrap: the plume fit, as ``locus replay`` does it by default.
    """
    run = build_summary(record)
    if tlog is not None and Path(tlog).is_file():
        from gcs.replay import replay_file

        quiet = _Quiet()  # the flight's link changes were logged as they happened
        fleet_log = logging.getLogger("gcs.fleet")
        fleet_log.addFilter(quiet)
        try:
            rec, stats = replay_file(tlog)
        except (OSError, IndexError) as exc:
            log.warning("%s: %s; the outputs hold the survey's readings only", tlog, exc)
            rec = None
        finally:
            fleet_log.removeFilter(quiet)
        if rec is not None and stats.frames:
            survey = {(int(s.sysid), int(s.time_boot_ms)): int(s.waypoint) for s in record.samples}
            data = from_log(rec, stats, path=Path(tlog), run=run, fit=fit, bootstrap=bootstrap,
                            survey=survey)
            if rec.start_unix_s and record.started_unix_s:
                # both wall clock; the log's times are on the flight clock (x its speed-up)
                run["mission_start_in_log_s"] = (record.started_unix_s - rec.start_unix_s) * rec.time_scale
            run["log"] = data.summary
            data.summary = run
            data.title = f"{record.algorithm} survey ({Path(tlog).name})"
            data.subtitle = _subtitle(record)
            return data
    data = from_record(record, run)
    data.subtitle = _subtitle(record)
    return data


class _Quiet(logging.Filter):
    """Drops every record (the replay of a flight's own log must not repeat its events)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return False


def _subtitle(record) -> str:
    outcome, why = outcome_of(record)
    end = record.end_reason or "unknown"
    return f"end reason {end}: " + ("maximum found" if outcome == "found" else f"maximum not found ({why})")


def write_run_folder(record, out_dir: Path, *, tlog: Path | None = None, fit: bool = True,
                     bootstrap: int = 50) -> dict[str, Path]:
    """Write a live flight's files (:data:`FILE_NAMES`) into the existing folder ``out_dir``.

    Args:
        record: the flight's :class:`~gcs.record.FlightRecord`.
        tlog: its closed ``flight.tlog``; the tables are read from it (as ``locus replay``
            reads them). None: from the record (the survey's readings, the runner's tracks).
        fit, bootstrap: the plume fit of the samples.

    Raises:
        NotADirectoryError, FileExistsError: as :func:`write_outputs` (checked before the
            log is read).
    """
    _refuse_existing(out_dir)
    return write_outputs(run_flight_data(record, tlog, fit=fit, bootstrap=bootstrap), out_dir)
