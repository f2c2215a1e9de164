"""The mission journal: what the strategy was told and what it answered, in the run folder.

Theory of operation
-------------------
A mission strategy (``missions/``) is a pure, seeded state machine, so the sequence of
observations it was given *is* the mission state: a new strategy built from the same
configuration and seed, fed the same observations in the same order, is in the same state
and answers with the same commands. The live flight core appends every call it makes into
the strategy to ``journal.jsonl`` in the run folder; a restarted ground station
(``locus fly --resume``) rebuilds the strategy by replaying it, and ``locus replay`` reads
heals and heirs from what the strategy decided instead of guessing them from the shape of
the guided targets.

Format (JSON lines, one object per line, UTF-8; the first line is the header):

* ``{"k": "header", "version": 1, "created_utc": ..., "strategy": "locus" | "mobs",
  "seed": int, "roster": [sysid, ...], "origin": [lat, lon, alt], "config": {...},
  "links": [url, ...], "speedup": float, ...}``: everything needed to rebuild the
  strategy and reconnect to the vehicles. Extra keys are kept and ignored.
* ``{"k": "start", "n": 0, "t_s": t, "cmds": [...], "unix_s": u, "wall_unix_s": w}``:
  ``strategy.start(t)``; ``unix_s`` is the flight clock's Unix time at mission time 0 (the
  journal's times are that clock's: simulated seconds in a flight at speed-up),
  ``clock_s`` its reading then (with an emulator's shared clock, a restarted ground station
  reads the same clock and knows the mission time exactly), ``wall_unix_s`` the wall clock
  then: the tlog's stamps are the wall clock's, so a replay puts the journal's times on the
  log's with it and ``speedup`` (:func:`tlog_time_scale`). A journal without
  it (older flights, whose tlogs were stamped on the flight clock) uses ``unix_s``.
  ``speedup``: the flight clock's seconds per wall second (:func:`tlog_time_scale`).
* ``{"k": "obs", "n": i, "obs": {...}, "cmds": [...]}``: ``strategy.handle(obs)`` and
  the commands it returned (see :func:`encode_observation`, :func:`encode_command`).
* ``{"k": "note", "t_s": t, "what": ..., ...}``: what the driver did that the strategy did
  not decide (a ground-station restart, vehicles taken back); not replayed.
* ``{"k": "end", "t_s": t, "reason": ...}``: the survey ended; such a journal cannot be
  resumed.

Numbers are written with Python's shortest round-trip ``repr``, so float64 values come back
bit for bit and a rebuilt strategy answers exactly as the recorded one did; the replay
checks that it does (a strategy changed between versions, or a non-deterministic one, is
reported, not silently continued).

Durability: every record is written and flushed to the operating system at once (a
``kill -9`` of the ground station loses nothing written); a background thread fsyncs the
file at least once a second while records are pending, so a power loss loses at most
the last second. A torn last line (the process died mid-write) is ignored when reading.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from missions.protocol import (
    Arrivals,
    Command,
    GoTo,
    Hold,
    Land,
    Losses,
    MissionDone,
    Observation,
    Readings,
    Returns,
    Sample,
    TakeOff,
)

__all__ = [
    "JOURNAL_NAME",
    "JournalData",
    "JournalError",
    "JournalWriter",
    "JournalRecorder",
    "ResumePoint",
    "decisions",
    "mission_start_in_log",
    "moves_from_journal",
    "rebuilt_strategy",
    "decode_command",
    "decode_observation",
    "encode_command",
    "encode_observation",
    "read_journal",
    "replay_into",
    "resume_point",
]

JOURNAL_NAME = "journal.jsonl"
VERSION = 1
FSYNC_EVERY_S = 1.0

_OBSERVATIONS = {c.__name__: c for c in (Arrivals, Readings, Losses, Returns)}
_COMMANDS = {c.__name__: c for c in (TakeOff, GoTo, Sample, Hold, Land, MissionDone)}
_INT_ARRAYS = frozenset({"drones"})


class JournalError(Exception):
    """A journal that cannot be written, read or replayed; the message says why."""


# ------------------------------------------------------------------------ encoding


def _plain(value: Any) -> Any:
    """``value`` as JSON-ready Python values (arrays as nested lists, numpy scalars as
    Python numbers); non-finite floats as the strings ``"inf"``, ``"-inf"``, ``"nan"``."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else repr(x)
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    return value


def _number(x: Any) -> Any:
    if isinstance(x, str) and x in ("inf", "-inf", "nan"):
        return float(x)
    if isinstance(x, list):
        return [_number(v) for v in x]
    return x


def _encode(obj: Any, kinds: dict[str, type]) -> dict:
    name = type(obj).__name__
    if kinds.get(name) is not type(obj):
        raise JournalError(f"not a journalled type: {obj!r}")
    out: dict[str, Any] = {"type": name}
    for f in dataclasses.fields(obj):
        out[f.name] = _plain(getattr(obj, f.name))
    return out


def _decode(data: Any, kinds: dict[str, type], what: str) -> Any:
    if not isinstance(data, dict) or data.get("type") not in kinds:
        raise JournalError(f"not an {what}: {data!r:.80}")
    cls = kinds[data["type"]]
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue  # a default (a field added after the journal was written)
        value = data[f.name]
        if f.type in ("np.ndarray", np.ndarray):
            dtype = np.int64 if f.name in _INT_ARRAYS else np.float64
            value = np.asarray(_number(value), dtype=dtype)
            if dtype is np.float64 and f.name.endswith("xyz_m") and value.size == 0:
                value = value.reshape(0, 3)
            elif dtype is np.float64 and f.name.endswith("xy_m") and value.size == 0:
                value = value.reshape(0, 2)
        elif f.name == "best_xy_m" and value is not None:
            value = tuple(float(v) for v in _number(value))
        elif f.name == "best_value" and value is not None:
            value = float(_number(value))
        kw[f.name] = value
    try:
        return cls(**kw)
    except TypeError as exc:
        raise JournalError(f"a {data['type']} record is incomplete: {exc}") from None


def encode_observation(obs: Observation) -> dict:
    """An observation as a JSON-ready dict (``{"type": "Arrivals", "t_s": ..., ...}``)."""
    return _encode(obs, _OBSERVATIONS)


def decode_observation(data: Any) -> Observation:
    """The observation :func:`encode_observation` wrote."""
    return _decode(data, _OBSERVATIONS, "observation")


def encode_command(cmd: Command) -> dict:
    """A command as a JSON-ready dict (``{"type": "GoTo", "drones": [...], ...}``)."""
    return _encode(cmd, _COMMANDS)


def decode_command(data: Any) -> Command:
    """The command :func:`encode_command` wrote."""
    return _decode(data, _COMMANDS, "command")


def _dumps(record: dict) -> str:
    return json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n"


# ------------------------------------------------------------------------- writing


class JournalWriter:
    """Appends records to a run folder's journal; see the module docstring.

    Args:
        path: the journal file. A new journal (``header`` given) must not exist yet; a
            resumed one (``header=None``) must.
        header: the header fields of a new journal.
        fsync_every_s: the longest a written record waits for its fsync, real seconds.
    """

    def __init__(self, path: str | Path, header: dict | None = None, *,
                 fsync_every_s: float = FSYNC_EVERY_S) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._dirty = False
        self._closed = False
        self._n = 0
        self.last_sync_s = time.monotonic()
        try:
            if header is not None:
                self._file = open(self.path, "x", encoding="utf-8")  # noqa: SIM115
            else:
                data = read_journal(self.path)
                self._n = data.next_n
                if data.torn:
                    # the process died mid-line: that record was never complete; cut it off
                    # so the next record starts on a line of its own
                    with open(self.path, "r+b") as f:
                        f.truncate(data.complete_bytes)
                self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115
        except FileExistsError:
            raise JournalError(f"{self.path} exists already; a flight never overwrites a journal") from None
        except OSError as exc:
            raise JournalError(f"cannot write the journal {self.path}: {exc.strerror or exc}") from None
        if header is not None:
            record = {"k": "header", "version": VERSION,
                      "created_utc": datetime.now(UTC).isoformat(timespec="seconds")}
            record.update(_plain(header))
            self._write(record)
        self._stop = threading.Event()
        self._syncer = threading.Thread(target=self._sync_loop, args=(fsync_every_s,),
                                        name="journal-fsync", daemon=True)
        self._syncer.start()

    # -------------------------------------------------------------------- records
    def started(self, t_s: float, commands: Iterable[Command], **fields: Any) -> None:
        """``strategy.start(t_s)`` returned ``commands``; ``fields`` (e.g. ``unix_s``, the
        flight clock's Unix time at mission time 0) are kept with it."""
        self._write({"k": "start", "n": self._take_n(), "t_s": _plain(t_s),
                     "cmds": [encode_command(c) for c in commands], **_plain(fields)})

    def observed(self, obs: Observation, commands: Iterable[Command]) -> None:
        """``strategy.handle(obs)`` returned ``commands``."""
        self._write({"k": "obs", "n": self._take_n(), "obs": encode_observation(obs),
                     "cmds": [encode_command(c) for c in commands]})

    def note(self, t_s: float, what: str, **fields: Any) -> None:
        """Something the driver did that the strategy did not decide (not replayed)."""
        self._write({"k": "note", "t_s": _plain(t_s), "what": what, **_plain(fields)})

    def ended(self, t_s: float, reason: str) -> None:
        """The survey ended: the journal can no longer be resumed."""
        self._write({"k": "end", "t_s": _plain(t_s), "reason": reason})
        self.sync()

    def _take_n(self) -> int:
        n, self._n = self._n, self._n + 1
        return n

    def _write(self, record: dict) -> None:
        line = _dumps(record)
        with self._lock:
            if self._closed:
                raise JournalError(f"the journal {self.path} is closed")
            self._file.write(line)
            self._file.flush()  # in the OS now: a killed process loses nothing
            self._dirty = True

    # ----------------------------------------------------------------- durability
    def sync(self) -> None:
        """fsync now if anything is pending."""
        with self._lock:
            if self._closed or not self._dirty:
                return
            self._dirty = False
            fd = self._file.fileno()
        os.fsync(fd)
        self.last_sync_s = time.monotonic()

    def _sync_loop(self, every_s: float) -> None:
        while not self._stop.wait(every_s):
            try:
                self.sync()
            except OSError:  # the disk went away: the flight goes on, the next write reports it
                pass

    def close(self) -> None:
        """Sync and close (idempotent)."""
        self._stop.set()
        self.sync()
        with self._lock:
            if not self._closed:
                self._closed = True
                self._file.close()

    def __enter__(self) -> JournalWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------- reading


@dataclass
class JournalEntry:
    """One replayable call into the strategy."""

    n: int
    kind: str  # "start" or "obs"
    t_s: float
    obs: Observation | None
    commands: list[dict]  # as recorded (encoded), for comparison
    unix_s: float | None = None  # the start's: the flight clock's Unix time at mission time 0
    clock_s: float | None = None  # the start's: the flight clock's reading at mission time 0
    wall_unix_s: float | None = None  # the start's: the wall clock (the tlog's) at mission time 0
    speedup: float | None = None  # the start's: the flight clock's seconds per wall second


@dataclass
class JournalData:
    """A journal as read: the header, the replayable entries, notes and the end."""

    path: Path
    header: dict
    entries: list[JournalEntry] = field(default_factory=list)
    notes: list[dict] = field(default_factory=list)
    end: dict | None = None
    torn: bool = False  # the last line was cut off (and ignored)
    complete_bytes: int = 0  # the length of the file up to the end of its last whole line

    @property
    def next_n(self) -> int:
        return self.entries[-1].n + 1 if self.entries else 0

    @property
    def last_t_s(self) -> float:
        """The time of the latest record (the mission clock when the journal stopped)."""
        times = [e.t_s for e in self.entries] + [float(r.get("t_s", 0.0)) for r in self.notes]
        if self.end is not None:
            times.append(float(self.end["t_s"]))
        return max(times, default=0.0)

    def commands(self) -> Iterator[Command]:
        """Every recorded command, decoded, in order."""
        for e in self.entries:
            for c in e.commands:
                yield decode_command(c)


def read_journal(path: str | Path) -> JournalData:
    """Read a journal, ignoring a torn last line; :class:`JournalError` says what is wrong."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise JournalError(f"no journal at {path}") from None
    except OSError as exc:
        raise JournalError(f"cannot read {path}: {exc.strerror or exc}") from None
    lines = raw.split(b"\n")
    torn = False
    if lines and lines[-1] == b"":
        lines.pop()
    elif lines:
        torn = True  # no newline after the last record: it was being written
        lines.pop()
    data: JournalData | None = None
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except (ValueError, UnicodeDecodeError):
            raise JournalError(f"{path}:{lineno}: not a journal record") from None
        if not isinstance(rec, dict) or "k" not in rec:
            raise JournalError(f"{path}:{lineno}: not a journal record")
        kind = rec["k"]
        if data is None:
            if kind != "header":
                raise JournalError(f"{path}: the first record is not a journal header")
            if rec.get("version") != VERSION:
                raise JournalError(f"{path}: journal version {rec.get('version')!r}; this "
                                   f"ground station reads version {VERSION}")
            data = JournalData(path, rec)
            continue
        try:
            if kind == "start":
                data.entries.append(JournalEntry(int(rec["n"]), "start", float(rec["t_s"]),
                                                 None, list(rec["cmds"]),
                                                 float(rec["unix_s"]) if "unix_s" in rec else None,
                                                 float(rec["clock_s"]) if "clock_s" in rec else None,
                                                 float(rec["wall_unix_s"]) if "wall_unix_s" in rec else None,
                                                 float(rec["speedup"]) if "speedup" in rec else None))
            elif kind == "obs":
                obs = decode_observation(rec["obs"])
                data.entries.append(JournalEntry(int(rec["n"]), "obs", float(obs.t_s), obs,
                                                 list(rec["cmds"])))
            elif kind == "note":
                data.notes.append(rec)
            elif kind == "end":
                data.end = rec
            else:
                raise JournalError(f"{path}:{lineno}: unknown record kind {kind!r}")
        except (KeyError, TypeError, ValueError) as exc:
            raise JournalError(f"{path}:{lineno}: a {kind!r} record is malformed ({exc})") from None
        if data.entries and data.entries[-1].n != len(data.entries) - 1:
            raise JournalError(f"{path}:{lineno}: entry {data.entries[-1].n} out of order "
                               f"(expected {len(data.entries) - 1})")
    if data is None:
        raise JournalError(f"{path} is empty: the flight never started")
    data.torn = torn
    data.complete_bytes = raw.rfind(b"\n") + 1
    return data


def replay_into(strategy: Any, data: JournalData, *, verify: bool = True) -> int:
    """Feed the journal's calls into a fresh ``strategy`` (built from the header's
    configuration and seed; :func:`gcs.core.rebuild`); return the number of entries replayed.

    With ``verify``, each answer must equal the recorded one; a difference raises
    :class:`JournalError` naming the first entry that differs (the strategy is not the one
    that flew).
    """
    from gcs.core import rebuild

    if not data.entries:
        return 0
    if data.entries[0].kind != "start" or any(e.kind != "obs" for e in data.entries[1:]):
        raise JournalError(f"{data.path}: the journal does not begin with the mission's start")
    _, answers = rebuild(lambda: strategy, data.entries[0].t_s, [e.obs for e in data.entries[1:]])
    if verify:
        for e, got in zip(data.entries, answers):
            mine = [encode_command(c) for c in got]
            if mine != e.commands:
                raise JournalError(
                    f"{data.path}: entry {e.n} ({e.kind} at t = {e.t_s:.1f} s) does not replay: "
                    f"the strategy now answers {_kinds(mine)} where the flight answered "
                    f"{_kinds(e.commands)}; was the journal written by another version?")
    return len(data.entries)


def _kinds(cmds: list[dict]) -> str:
    return "[" + ", ".join(c.get("type", "?") for c in cmds) + "]" if cmds else "nothing"


class JournalRecorder:
    """The flight core's recorder (:class:`gcs.core.Recorder`) writing to a journal: the
    observation the core gives the strategy, then the commands it got back, as one record;
    commands with no observation before them are the start (at ``start_t_s``, with
    ``start_fields`` such as the clock's ``unix_s``)."""

    def __init__(self, writer: JournalWriter, *, start_t_s: float = 0.0, **start_fields: Any) -> None:
        self.writer = writer
        self.start_t_s = start_t_s
        self.start_fields = start_fields
        self._obs: Observation | None = None

    def observed(self, obs: Observation) -> None:
        self._obs = obs

    def commanded(self, commands: list[Command]) -> None:
        obs, self._obs = self._obs, None
        if obs is None:
            fields = {k: (v() if callable(v) else v) for k, v in self.start_fields.items()}
            self.writer.started(self.start_t_s, commands, **fields)
        else:
            self.writer.observed(obs, commands)


# --------------------------------------------------------------------- resuming


@dataclass
class ResumePoint:
    """Where a journalled mission stood when its ground station stopped.

    Attributes:
        t_s: the mission time of the latest record.
        lost: drones the strategy was told were lost (and not told were back).
        outstanding: the commands a resumed driver must carry out again, because the
            strategy is still waiting for their outcome: each drone's latest target
            (``GoTo``/``TakeOff``, restricted to the drones that had not arrived) and
            every reading asked for and not given (``Sample``).
        done: the strategy's ``MissionDone``, if it had ended the mission.
        ended: the journal's end record says the survey is over.
    """

    t_s: float
    lost: set[int]
    outstanding: list[Command]
    done: MissionDone | None
    ended: bool
    last_targets: dict[int, np.ndarray] = field(default_factory=dict)
    """Each drone's latest ``GoTo`` target, arrived or not (local metres)."""


def resume_point(data: JournalData) -> ResumePoint:
    """What is outstanding at the end of ``data`` (see :class:`ResumePoint`)."""
    lost: set[int] = set()
    # drone -> (sequence number, command) of its latest target and its open sample request
    target: dict[int, tuple[int, Command]] = {}
    sample: dict[int, int] = {}
    done: MissionDone | None = None
    last_targets: dict[int, np.ndarray] = {}
    seq = 0
    for e in data.entries:
        obs = e.obs
        if isinstance(obs, Arrivals):
            for d in obs.drones.tolist():
                target.pop(d, None)
        elif isinstance(obs, Readings):
            for d in obs.drones.tolist():
                sample.pop(d, None)
        elif isinstance(obs, Losses):
            for d in obs.drones.tolist():
                lost.add(d)
                target.pop(d, None)
                sample.pop(d, None)
        elif isinstance(obs, Returns):
            lost.difference_update(obs.drones.tolist())
        for raw in e.commands:
            cmd = decode_command(raw)
            seq += 1
            if isinstance(cmd, (GoTo, TakeOff)):
                for i, d in enumerate(cmd.drones.tolist()):
                    target[d] = (seq, cmd)
                    if isinstance(cmd, GoTo):
                        last_targets[d] = np.asarray(cmd.xyz_m[i], dtype=float)
            elif isinstance(cmd, Sample):
                for d in cmd.drones.tolist():
                    sample[d] = seq
            elif isinstance(cmd, (Hold, Land)):
                for d in cmd.drones.tolist():
                    target.pop(d, None)
            elif isinstance(cmd, MissionDone):
                done = cmd
    outstanding: list[tuple[int, Command]] = []
    by_command: dict[int, tuple[Command, list[int]]] = {}
    for d, (k, cmd) in target.items():
        by_command.setdefault(k, (cmd, []))[1].append(d)
    for k, (cmd, drones) in by_command.items():
        keep = [i for i, d in enumerate(cmd.drones.tolist()) if d in drones]
        if isinstance(cmd, GoTo):
            part: Command = GoTo(cmd.drones[keep].copy(), cmd.xyz_m[keep].copy(), cmd.formation)
        else:
            part = TakeOff(cmd.drones[keep].copy(), cmd.alt_m)
        outstanding.append((k, part))
    by_sample: dict[int, list[int]] = {}
    for d, k in sample.items():
        by_sample.setdefault(k, []).append(d)
    for k, drones in by_sample.items():
        outstanding.append((k, Sample(np.asarray(sorted(drones), dtype=np.int64))))
    outstanding.sort(key=lambda kc: kc[0])
    return ResumePoint(data.last_t_s, lost, [c for _, c in outstanding], done, data.end is not None,
                       last_targets)


# ------------------------------------------------------------------ what was decided


def decisions(strategy: Any, data: JournalData) -> dict:
    """Replay ``data`` into a fresh ``strategy`` (as :func:`replay_into`, verified) and
    collect what it decided: every slot change it flew (heir, rebalance, insert), which loss
    each answered, and the healing episodes, as the live ground station reported them.

    Returns:
        ``{"losses": [{"t_s", "sysid"}], "moves": [{"t_s", "sysid", "reason", "from_slot",
        "to_slot", "loss", "arrived_s", "from_xyz_m", "to_xyz_m"}], "heals": [{"start_s", "end_s",
        "duration_s", "lost", "moves"}]}`` (times in mission seconds; ``loss`` is the loss
        whose slot the move fills, directly (a heir) or down the chain of vacancies the heal
        leaves (a rebalance), else the latest loss; ``arrived_s`` the last arrival of the
        mover before its move was over).
    """
    losses: list[dict] = []
    moves: list[dict] = []
    heals: list[dict] = []
    heal: dict | None = None
    seen_moves = 0
    current: dict | None = None

    def close_move() -> None:
        nonlocal current
        if current is not None:
            moves.append(current)
            current = None

    target: dict[int, list[float]] = {}  # each drone's latest GoTo target (local metres)
    vacancy: dict[int, dict] = {}  # slot -> the loss whose healing fills it
    for e in data.entries:
        st_before = strategy.status()
        before = st_before.phase
        if isinstance(e.obs, Losses):  # the slots these drones leave: filled for their loss
            slot_of = {n.drone: n.slot for n in st_before.tree}
            for d in e.obs.drones.tolist():
                if int(d) in slot_of:
                    vacancy[slot_of[int(d)]] = {"t_s": e.obs.t_s, "sysid": int(d)}
        got = strategy.start(e.t_s) if e.kind == "start" else strategy.handle(e.obs)
        if [encode_command(c) for c in got] != e.commands:
            raise JournalError(f"{data.path}: entry {e.n} does not replay; the strategy is not "
                               f"the one that flew")
        status = strategy.status()
        after = status.phase
        obs = e.obs
        if isinstance(obs, Losses):
            losses.extend({"t_s": obs.t_s, "sysid": int(d)} for d in obs.drones.tolist())
        if isinstance(obs, Arrivals) and current is not None and current["sysid"] in obs.drones.tolist():
            current["arrived_s"] = obs.t_s
        move = status.last_move
        if status.moves != seen_moves and move is not None:
            seen_moves = status.moves
            close_move()
            # the loss it answers: the one whose slot it fills (a heir), or whose chain of
            # vacancies it follows (a rebalance fills the slot a heir left); else the latest
            loss = vacancy.pop(move.to_slot, None) or (dict(losses[-1]) if losses else None)
            if move.from_slot is not None and loss is not None:
                vacancy[move.from_slot] = loss
            current = {"t_s": e.t_s, "sysid": int(move.drone), "reason": move.reason,
                       "from_slot": move.from_slot, "to_slot": move.to_slot,
                       "loss": dict(loss) if loss is not None else None, "arrived_s": None,
                       "from_xyz_m": target.get(int(move.drone)), "to_xyz_m": None}
        for c in got:
            if isinstance(c, GoTo):
                for d, xyz in zip(c.drones.tolist(), c.xyz_m.tolist()):
                    target[int(d)] = xyz
                    if current is not None and int(d) == current["sysid"]:
                        current["to_xyz_m"] = xyz
            if heal is not None:
                heal["moves"].append(int(move.drone))
        if before != after:
            if after == "healing" and heal is None:
                last_end = max((h["end_s"] or 0.0 for h in heals), default=-math.inf)
                heal = {"start_s": e.t_s, "end_s": None, "duration_s": None,
                        "lost": [x["sysid"] for x in losses if x["t_s"] >= last_end], "moves": []}
                if current is not None and current["t_s"] == e.t_s:
                    heal["moves"].append(current["sysid"])
                heals.append(heal)
            elif heal is not None and after != "healing":
                heal["end_s"] = e.t_s
                heal["duration_s"] = e.t_s - heal["start_s"]
                heal = None
                close_move()
    close_move()
    return {"losses": losses, "moves": moves, "heals": heals}


def tlog_time_scale(tlog: str | Path) -> float:
    """Flight clock seconds per tlog stamp second for the replay of ``tlog``.

    For a flight of ours at speed-up, whose journal lies beside the tlog and says it is
    stamped with the wall clock (``wall_unix_s``): the rate its vehicles' clocks ran at
    against the stamps (:func:`gcs.tlog.clock_rate`, the whole log), which is the speed-up
    when the emulator kept it and less when a busy machine slowed it (the flight clock
    follows the emulator); the journal's ``speedup`` when no vehicle clock was heard long
    enough. 1.0 for a flight in real time and any other log (stamps as they are, as every
    tool reads them)."""
    path = Path(tlog).parent / JOURNAL_NAME
    if not path.is_file():
        return 1.0
    try:
        data = read_journal(path)
    except (JournalError, OSError, KeyError, TypeError, ValueError):
        return 1.0
    start = data.entries[0] if data.entries else None
    if start is None or start.wall_unix_s is None or not start.speedup or start.speedup <= 0:
        return 1.0
    if start.speedup == 1.0:
        return 1.0
    from gcs.tlog import clock_rate

    try:
        rate = clock_rate(tlog)
    except OSError:
        rate = None
    return float(start.speedup) if rate is None else rate


def rebuilt_strategy(path: str | Path) -> tuple[JournalData, Any] | None:
    """A flight journal read, and a fresh strategy built from its header (not yet fed).

    Returns None when there is no journal, it has no start record with a time, or its
    header does not build a strategy (a replay then falls back on what works for any log).
    """
    path = Path(path)
    if not path.is_file():
        return None
    from gcs.config import ConfigError, FlyConfig
    from missions.strategies import build_strategy

    try:
        data = read_journal(path)
        h = data.header
        start = data.entries[0] if data.entries else None
        if start is None or start.unix_s is None:
            return None
        cfg = FlyConfig.from_dict(h.get("config", {}), source=str(path))
        strategy = build_strategy(cfg.strategy_config(str(h["strategy"])),
                                  np.random.default_rng(int(h["seed"])), [int(x) for x in h["roster"]])
    except (JournalError, ConfigError, KeyError, TypeError, ValueError):
        return None
    return data, strategy


def mission_start_in_log(start: JournalEntry, log_start_unix_s: float, time_scale: float = 1.0) -> float:
    """Where mission time 0 (the journal's ``start``) falls on a replay's clock: seconds from
    the log's first record ``log_start_unix_s``, at ``time_scale`` flight seconds per stamp
    second (:func:`tlog_time_scale`). Mission time + this = time in the log."""
    if start.wall_unix_s is not None:  # a wall-stamped tlog, replayed at its clock rate
        return (start.wall_unix_s - log_start_unix_s) * time_scale
    return float(start.unix_s) - log_start_unix_s  # an older flight: stamped on the flight clock


def moves_from_journal(path: str | Path, log_start_unix_s: float | None, log_end_s: float,
                       frame: Any, time_scale: float = 1.0) -> tuple[list[dict], list[dict]] | None:
    """The heir, rebalance and insert moves and the heals of a flight of ours, from its
    journal, in the shape of :func:`gcs.replay.heir_moves` (times on the log's clock, from
    ``log_start_unix_s``, at ``time_scale`` vehicle seconds per stamp second as the replay
    reads it; only the moves inside the log, up to ``log_end_s``).

    Returns None when there is no journal, it has no start time, or it does not replay (then
    the caller falls back on the guided-target heuristic, which works for any log).
    """
    if log_start_unix_s is None:
        return None
    from gcs.config import ConfigError

    got = rebuilt_strategy(path)
    if got is None:
        return None
    data, strategy = got
    try:
        story = decisions(strategy, data)
    except (JournalError, ConfigError, KeyError, TypeError, ValueError):
        return None
    off = mission_start_in_log(data.entries[0], log_start_unix_s, time_scale)
    # mission time + off = time in the log

    def where(xyz) -> dict | None:
        if xyz is None:
            return None
        lat, lon, _ = frame.to_global(float(xyz[0]), float(xyz[1]), 0.0)
        return {"lat_deg": float(lat), "lon_deg": float(lon)}

    moves = []
    for m in story["moves"]:
        t = m["t_s"] + off
        if not -1.0 <= t <= log_end_s + 1.0:
            continue
        a, b = m["from_xyz_m"], m["to_xyz_m"]
        moves.append({"sysid": m["sysid"], "reason": m["reason"], "source": "journal",
                      "from_slot": m["from_slot"], "to_slot": m["to_slot"],
                      "loss": None if m["loss"] is None else {"t_s": m["loss"]["t_s"] + off,
                                                               "sysid": m["loss"]["sysid"]},
                      "descend_s": t, "transit_s": None, "climb_s": None,
                      "arrived_s": None if m["arrived_s"] is None else m["arrived_s"] + off,
                      "low_alt_m": None, "alt_m": None if b is None else b[2],
                      "from": where(a) or where(b), "to": where(b) or where(a),
                      "path_m": None if a is None or b is None else float(math.dist(a[:2], b[:2]))})
    heals = []
    for x in story["losses"]:
        t = x["t_s"] + off
        if not -1.0 <= t <= log_end_s + 1.0:
            continue
        mine = [m for m in moves if m["loss"] is not None and m["loss"]["t_s"] == t
                and m["loss"]["sysid"] == x["sysid"]]
        ends = [m["arrived_s"] for m in mine if m["arrived_s"] is not None]
        done = bool(ends) and len(ends) == len(mine)
        heals.append({"loss": {"t_s": t, "sysid": x["sysid"]},
                      "moves": [{"sysid": m["sysid"], "descend_s": m["descend_s"], "arrived_s": m["arrived_s"],
                                 "reason": m["reason"]} for m in mine],
                      "end_s": max(ends) if done else None, "recovery_s": (max(ends) - t) if done else None})
    return [m for m in moves if m["from"] is not None], heals
