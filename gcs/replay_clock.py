"""The replay's clock origin: one mission clock for a flight of ours, the log's start otherwise.

A live flight counts every time (its events, ``--fail``/``--cut``, the dashboard, the run's
``summary.json``) in seconds since the mission start: the journal's ``start`` record, mission
time 0 (:mod:`gcs.journal`). A replay reconstructs a tlog on the log's own clock, seconds
since its first record (:class:`gcs.replay.Reconstruction`); what it shows the operator
(the terminal's summary, the replay dashboard's clock, scrubber and events) counts from the
origin :func:`replay_origin` chooses, so a time read in a replay is the time the flight said:

1. the journal beside the tlog (``journal.jsonl`` of the run folder): its ``start`` record,
   placed on the log's clock as the heir moves are (:func:`gcs.journal.mission_start_in_log`);
2. else the run folder's ``summary.json`` (``started_unix_s``, the mission start on the
   wall clock, as the tlog is stamped);
3. else (another program's log, or one of ours whose mission never started) the log's
   first record, and the replay says so.

Each origin has its UTC time (the wall clock's, as the live flight prints it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

__all__ = ["LOG_START", "MISSION_START", "TimeOrigin", "replay_origin"]

MISSION_START = "mission start"
LOG_START = "the log's first record"


@dataclass(frozen=True)
class TimeOrigin:
    """What a replay's shown times count from.

    Attributes:
        offset_s: where t = 0 falls on the reconstruction's clock (seconds from the log's
            first record): shown time = log time - ``offset_s``.
        unix_s: the UTC (Unix seconds, wall clock) of t = 0, or None if unknown.
        label: :data:`MISSION_START` or :data:`LOG_START`.
        source: where it was read: ``"journal"``, ``"summary.json"`` or ``"log"``.
        log_start_unix_s, time_scale: the log's first stamp and the replay's flight seconds
            per stamp second, for :meth:`utc_of`.
    """

    offset_s: float
    unix_s: float | None
    label: str
    source: str
    log_start_unix_s: float | None = None
    time_scale: float = 1.0

    @property
    def is_mission(self) -> bool:
        return self.label == MISSION_START

    def shown(self, log_t_s: float) -> float:
        """A time of the reconstruction (log seconds) on this clock."""
        return log_t_s - self.offset_s

    def log_time(self, shown_s: float) -> float:
        """A time on this clock as the reconstruction's (log seconds)."""
        return shown_s + self.offset_s

    def utc_of(self, log_t_s: float) -> float | None:
        """The wall clock's Unix time at a time of the reconstruction (log seconds)."""
        if not self.log_start_unix_s:
            return None
        return self.log_start_unix_s + log_t_s / (self.time_scale or 1.0)

    def describe(self) -> str:
        """Where t = 0 is, for people: ``mission start (from the flight's journal)``."""
        if not self.is_mission:
            return f"{LOG_START} (not a LoCUS flight with a mission start: no journal or run summary)"
        where = {"journal": "the flight's journal", "summary.json": "the run's summary.json"}[self.source]
        return f"{MISSION_START} (from {where})"

    def as_dict(self) -> dict:
        return {"label": self.label, "source": self.source, "offset_s": self.offset_s, "unix_s": self.unix_s}


def replay_origin(tlog: str | Path, rec, truth: dict | None = None) -> TimeOrigin:
    """The clock origin of a replay of ``tlog`` (see the module docstring).

    Args:
        tlog: the log (its folder may hold the flight's ``journal.jsonl`` and ``summary.json``).
        rec: its reconstruction (or a segment's): ``start_unix_s`` and ``time_scale``.
        truth: the run folder's ``summary.json`` (:func:`gcs.flightdata.read_run_truth`), if any.
    """
    start = getattr(rec, "start_unix_s", None)
    scale = float(getattr(rec, "time_scale", 1.0) or 1.0)
    log = TimeOrigin(0.0, start or None, LOG_START, "log", start, scale)
    if not start:
        return log
    from gcs.journal import JOURNAL_NAME, JournalError, mission_start_in_log, read_journal

    path = Path(tlog).parent / JOURNAL_NAME
    if path.is_file():
        try:
            data = read_journal(path)
            first = data.entries[0] if data.entries else None
            if first is not None and first.kind == "start" and first.unix_s is not None:
                off = mission_start_in_log(first, float(start), scale)
                utc = first.wall_unix_s if first.wall_unix_s is not None else first.unix_s
                if math.isfinite(off):
                    return TimeOrigin(float(off), float(utc), MISSION_START, "journal", start, scale)
        except (JournalError, OSError, KeyError, TypeError, ValueError):
            pass
    try:
        started = float((truth or {}).get("started_unix_s") or 0.0)
    except (TypeError, ValueError):
        started = 0.0
    if math.isfinite(started) and started > 0:
        return TimeOrigin((started - float(start)) * scale, started, MISSION_START, "summary.json", start, scale)
    return log
