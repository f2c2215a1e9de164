"""Replay a telemetry log through the live fleet code: a transport, not a second implementation.

Theory of operation
-------------------
:func:`gcs.tlog.scan_batches` streams the ``.tlog`` in chunks and splits each into its
valid frames (stamp, message id, where the frame lies), skipping and reporting damage.
Only the message types the reconstruction needs (:data:`NEEDED_TYPES`) are decoded; every
other frame is CRC-checked, counted and dropped.

:class:`Replay` feeds the frames, in log order, to the very :class:`gcs.fleet.Fleet` the
live ground station uses (``passive=True``: it never sends), on a :class:`ReplayClock`
whose time is the record's stamp. Heartbeats, modes, home, status texts, commands and their
acknowledgements go one by one through ``Fleet.on_message``, decoded by pymavlink's own
message classes. The fleet's link monitors are advanced at each threshold crossing, as its
watchdog does live, so a heartbeat gap is STALE or LOST exactly when the live ground
station would have called it so. Listeners on the fleet collect the reconstruction
(:class:`Reconstruction`): vehicles, mode and arming changes, link gaps, the commands the
ground station sent, and, for flights of our own, losses and the heir moves that healed them
(:func:`heir_moves`).

The bulk of a log is telemetry samples: positions (GLOBAL_POSITION_INT), CO2 readings
(NAMED_VALUE_FLOAT) and the guided targets the ground station streams
(SET_POSITION_TARGET_GLOBAL_INT). These change nothing the fleet's other messages depend
on, so :meth:`Replay.feed_batch` takes them per chunk, vectorised: their payloads are read
with numpy straight from the chunk (:func:`decode_payloads`, pymavlink's wire layout), and
each vehicle's block goes to :meth:`VehicleLog.add_block`, which keeps the 1 Hz track and
the distance flown and pairs every CO2 reading with the position of nearest
``time_boot_ms`` among the vehicle's last 200, as the live runner pairs them. What stays
per message is what the per-sample path could disturb: a sample counts only after its
vehicle's discovery, and a sample's time can be the one that crosses a link threshold; both
are honoured. Fed one message at a time (:meth:`Replay.feed`, as :func:`replay_file`
does with ``full_decode``), the same samples are buffered and go through the same
:meth:`VehicleLog.add_block`, so the two paths give the same reconstruction (the tests
check this against pymavlink's full decode).

A log can hold several recordings (``cat a.tlog b.tlog``, time going back, a long
silence, a vehicle rebooted): :func:`replay_segments` cuts it where :mod:`gcs.segments`
says and gives each segment a :class:`Replay` of its own, so nothing is merged across a cut.

:func:`play` re-sends the recorded frames to a UDP address at the recorded pace (scaled),
so QGroundControl or MAVProxy can watch an old flight (segment after segment).

Everything is streamed, and what the reconstruction keeps is compact: tracks, samples,
guided targets, the commands sent and their acknowledgements are numpy blocks of 22 to 80
bytes a row (:class:`Table`, :class:`RowLog`), and memory stays flat however long the log:
beyond :data:`MEMORY_BUDGET_BYTES` (64 MB for all tables together) the largest tables spill
their rows to unnamed temporary files, and everything that reads them (the outputs of
:mod:`gcs.outputs`, :func:`heir_moves`, the plume fit) reads a chunk at a time. What
stays in memory grows only with the events (modes, arming, link gaps, losses, moves), which
the summary lists one by one.
"""

from __future__ import annotations

import bisect
import functools
import itertools
import math
import os
import socket
import tempfile
import time
import weakref
from array import array
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.mavutil import mode_string_v10

from gcs.fleet import Fleet, LinkState, VehicleState
from gcs.thresholds import LOST_AFTER_S, STALE_AFTER_S
from gcs.tlog import CHUNK_BYTES, MAGIC_V2, FrameBatch, ScanStats, scan_batches, scan_tlog
from locus_mavlink.co2 import CO2_NAME_FIELD, co2_ppm
from locus_mavlink.codec import GCS_COMPONENT, GCS_SYSID, configure_mavutil, new_codec
from locus_mavlink.codec import mavlink as M
from locus_mavlink.payloads import FastDecoder, decode_payloads, payload_dtype
from locus_mavlink.units import from_deg_e7

__all__ = [
    "MEMORY_BUDGET_BYTES",
    "NEEDED_TYPES",
    "FrameBatch",
    "Reconstruction",
    "Replay",
    "ReplayClock",
    "RowLog",
    "ScanStats",
    "Segment",
    "Table",
    "VehicleLog",
    "decode_payloads",
    "fast_messages",
    "full_messages",
    "heir_moves",
    "payload_dtype",
    "play",
    "replay_file",
    "replay_segments",
    "scan_batches",
    "scan_tlog",
]

#: Message types the reconstruction reads; every other frame is CRC-checked and skipped.
NEEDED_TYPES: tuple[str, ...] = (
    "HEARTBEAT", "GLOBAL_POSITION_INT", "NAMED_VALUE_FLOAT", "HOME_POSITION", "STATUSTEXT",
    "COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT",
)
#: Messages a ground station sends to command a vehicle.
COMMAND_TYPES = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT"})

POSITIONS_KEPT = 200  # the fleet's VehicleState.positions: CO2 readings pair among these
PENDING_ROWS = 4096  # samples buffered per vehicle when fed one message at a time
_NO_POSITION = -(2**31)  # lat/lon/alt of a sample taken before the vehicle's first position

# kinds of frame in a batch
_SKIP, _ONE_BY_ONE, _POSITION, _NAMED_FLOAT, _TARGET = range(5)
_CO2_NAME = CO2_NAME_FIELD


# --------------------------------------------------------------------------- decoding


def fast_messages(path: str | Path, stats: ScanStats | None = None,
                  types: Iterable[str] = NEEDED_TYPES,
                  on_frame: Callable[[int, int], None] | None = None) -> Iterator[tuple[float, object]]:
    """(stamp in Unix seconds, message) for every frame of ``types`` in the log, decoded
    by pymavlink's own message classes (the messages equal a full decode's).

    Args:
        path: the tlog.
        stats: filled in with what the scan found.
        types: the message types to decode (the others are checked and skipped).
        on_frame: called with the stamp (µs) and source sysid of every valid frame, decoded
            or not.
    """
    dec = FastDecoder(types)
    plans = dec.plans
    decode = dec.decode
    for stamp_us, msgid, frame in scan_tlog(path, stats):
        if on_frame is not None:
            on_frame(stamp_us, frame[5] if frame[0] == MAGIC_V2 else frame[3])
        if msgid in plans:
            m = decode(msgid, frame)
            m._timestamp = stamp_us * 1e-6
            yield stamp_us * 1e-6, m


def full_messages(path: str | Path) -> Iterator[tuple[float, object]]:
    """(stamp, message) for every message pymavlink's own tlog reader decodes (reference)."""
    from pymavlink import mavutil

    configure_mavutil()  # mavutil reads MAVLINK20 when it loads the dialect
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
    try:
        while True:
            m = log.recv_msg()
            if m is None:
                break
            if m.get_type() in ("BAD_DATA",) or m.get_type().startswith("UNKNOWN"):
                continue
            yield m._timestamp, m
    finally:
        log.close()


# --------------------------------------------------------------------------- tables


def _deg(c: np.ndarray) -> np.ndarray:
    return c * 1e-7  # from_deg_e7


def _m(c: np.ndarray) -> np.ndarray:
    return c / 1000.0  # mm, as the fleet converts them


def _deg_or_nan(c: np.ndarray) -> np.ndarray:
    return np.where(c == _NO_POSITION, math.nan, c * 1e-7)


def _m_or_nan(c: np.ndarray) -> np.ndarray:
    return np.where(c == _NO_POSITION, math.nan, c / 1000.0)


def _float(c: np.ndarray) -> np.ndarray:
    return c.astype(np.float64)


Column = tuple[str, str, Callable[[np.ndarray], np.ndarray] | None]

TRACK_COLUMNS: tuple[Column, ...] = (
    ("t_s", "<f8", None), ("lat_deg", "<i4", _deg), ("lon_deg", "<i4", _deg),
    ("alt_amsl_m", "<i4", _m), ("alt_rel_m", "<i4", _m), ("time_boot_ms", "<u4", None))
SAMPLE_COLUMNS: tuple[Column, ...] = (
    ("t_s", "<f8", None), ("lat_deg", "<i4", _deg_or_nan), ("lon_deg", "<i4", _deg_or_nan),
    ("alt_rel_m", "<i4", _m_or_nan), ("co2_ppm", "<f4", _float), ("time_boot_ms", "<u4", None))
TARGET_COLUMNS: tuple[Column, ...] = (
    ("t_s", "<f8", None), ("sysid", "u1", None), ("lat_deg", "<i4", _deg), ("lon_deg", "<i4", _deg),
    ("alt_m", "<f4", _float), ("frame", "u1", None))


#: Bytes the tables of all replays may hold in memory together; beyond, the largest spill
#: their rows to unnamed temporary files (:class:`Table`). ``LOCUS_REPLAY_MEMORY_MB``
#: sets it (MB; 0 spills every block).
MEMORY_BUDGET_BYTES = int(float(os.environ.get("LOCUS_REPLAY_MEMORY_MB", "64")) * (1 << 20))
#: Rows per chunk when a table is read a piece at a time (:meth:`Table.chunks`).
CHUNK_ROWS = 1 << 16

_LIVE_TABLES: weakref.WeakValueDictionary = weakref.WeakValueDictionary()  # id -> table


def _spill_over_budget() -> None:
    """Spill the largest in-memory tables until they hold half the budget or less."""
    tables = list(_LIVE_TABLES.values())
    held = sum(t._mem_bytes for t in tables)
    if held <= MEMORY_BUDGET_BYTES:
        return
    for t in sorted(tables, key=lambda t: t._mem_bytes, reverse=True):
        if held <= MEMORY_BUDGET_BYTES // 2 or not t._mem_bytes:
            break
        held -= t._mem_bytes
        t.spill()


class Table:
    """Rows of numbers kept compact: numpy record blocks, appended a block at a time.

    Rows are stored as they came off the wire (degE7, mm, float32, ...) and read in SI
    units, each column through its decoder: :meth:`column`, :meth:`array` (rows x columns,
    float), iteration and indexing (tuples of Python numbers, as a list of tuples would
    give), ``len``. Two tables are equal when their stored rows are bitwise equal.

    Memory is bounded: when the tables together hold more than
    :data:`MEMORY_BUDGET_BYTES`, the largest write their rows to an unnamed temporary file
    each (``tempfile.TemporaryFile``, in ``$TMPDIR``: nothing is left behind, even if the
    process is killed) and keep only what comes after in memory. Read big tables a piece
    at a time (:meth:`chunks`, :meth:`read`, :meth:`take`, :meth:`decode`); :meth:`raw`,
    :meth:`column` and :meth:`array` of a whole table load it all.

    Args:
        columns: (name, numpy storage type, decoder or None) per column.
    """

    __hash__ = None  # type: ignore[assignment]

    def __init__(self, columns: tuple[Column, ...]):
        self.names = tuple(c[0] for c in columns)
        self.dtype = np.dtype([(c[0], c[1]) for c in columns])
        self._decoders = {c[0]: c[2] for c in columns}
        self._blocks: list[np.ndarray] = []  # the rows after those on disk
        self._n = 0
        self._mem_bytes = 0
        self._file = None  # the spilled rows, or None
        self._disk_rows = 0
        #: whether the first column never decreases (the merge of :class:`gcs.flightdata.LogRows`)
        self.sorted = True
        self._last_key = -math.inf
        _LIVE_TABLES[id(self)] = self

    def new_block(self, n: int) -> np.ndarray:
        """An empty block of ``n`` rows to fill and :meth:`append`."""
        return np.empty(n, self.dtype)

    def append(self, block: np.ndarray) -> None:
        if block.dtype != self.dtype:
            raise TypeError(f"block of {block.dtype}, table of {self.dtype}")
        if not len(block):
            return
        key = block[self.names[0]]
        if self.sorted and not (key[0] >= self._last_key and bool(np.all(key[1:] >= key[:-1]))):
            self.sorted = False
        self._last_key = key[-1]
        self._blocks.append(block)
        self._n += len(block)
        self._mem_bytes += block.nbytes
        if len(self._blocks) >= 64:
            self._blocks = [np.concatenate(self._blocks)]
        _spill_over_budget()

    @property
    def spilled(self) -> bool:
        """Whether some rows are on disk."""
        return self._disk_rows > 0

    def spill(self) -> None:
        """Move the rows held in memory to the table's temporary file.

        Raises:
            OSError: the temporary folder cannot take them (full, not writable).
        """
        if not self._blocks:
            return
        try:
            if self._file is None:
                self._file = tempfile.TemporaryFile(prefix="locus-replay-")  # noqa: SIM115 - closed in close()
            f = self._file
            f.seek(0, os.SEEK_END)
            for b in self._blocks:
                f.write(memoryview(np.ascontiguousarray(b)).cast("B"))
            f.flush()
        except OSError as exc:
            raise OSError(exc.errno, f"cannot keep the replay's rows in {tempfile.gettempdir()} "
                                     f"(set TMPDIR): {exc.strerror or exc}") from exc
        self._disk_rows += sum(len(b) for b in self._blocks)
        self._blocks = []
        self._mem_bytes = 0

    def close(self) -> None:
        """Drop the rows (and the temporary file)."""
        if self._file is not None:
            self._file.close()
            self._file = None
        self._blocks, self._n, self._mem_bytes, self._disk_rows = [], 0, 0, 0

    def read(self, start: int, stop: int) -> np.ndarray:
        """Rows ``start`` to ``stop`` (clipped to the table) as stored, a new record array."""
        start, stop = max(0, start), min(stop, self._n)
        out = self.new_block(max(0, stop - start))
        if not len(out):
            return out
        at = 0
        if start < self._disk_rows:  # from the file
            k = min(stop, self._disk_rows) - start
            size = self.dtype.itemsize
            view = out[:k].view(np.uint8)
            got = os.preadv(self._file.fileno(), [view], start * size)
            if got != k * size:  # pragma: no cover - the file is ours
                raise OSError(f"replay table file: read {got} of {k * size} bytes")
            at = k
        pos = self._disk_rows
        for b in self._blocks:
            if at >= len(out):
                break
            lo, hi = max(start + at - pos, 0), min(stop - pos, len(b))
            if lo < hi:
                out[at:at + hi - lo] = b[lo:hi]
                at += hi - lo
            pos += len(b)
        return out

    def chunks(self, rows: int | None = None, start: int = 0) -> Iterator[np.ndarray]:
        """The rows as stored, ``rows`` (:data:`CHUNK_ROWS`) at a time, from row ``start``."""
        rows = rows or CHUNK_ROWS
        for a in range(start, self._n, rows):
            yield self.read(a, a + rows)

    def take(self, index: np.ndarray) -> np.ndarray:
        """The rows at ``index`` (increasing row numbers), as stored."""
        index = np.asarray(index, dtype=np.int64)
        out = self.new_block(len(index))
        for a in range(0, len(index), CHUNK_ROWS):  # runs of nearby rows read together
            part = index[a:a + CHUNK_ROWS]
            lo = int(part[0])
            if int(part[-1]) - lo < 4 * CHUNK_ROWS:
                out[a:a + len(part)] = self.read(lo, int(part[-1]) + 1)[part - lo]
            else:
                for k, i in enumerate(part.tolist()):
                    out[a + k] = self.read(i, i + 1)[0]
        return out

    def decode(self, rows: np.ndarray, name: str) -> np.ndarray:
        """Column ``name`` of stored ``rows`` (from :meth:`read`, :meth:`chunks`) in SI units."""
        dec = self._decoders[name]
        return rows[name] if dec is None else dec(rows[name])

    def raw(self) -> np.ndarray:
        """All rows as stored (one record array; read from disk if spilled)."""
        if self._disk_rows:
            return self.read(0, self._n)
        if len(self._blocks) != 1:
            self._blocks = [np.concatenate(self._blocks) if self._blocks else self.new_block(0)]
        return self._blocks[0]

    def column(self, name: str, rows: slice | np.ndarray | None = None) -> np.ndarray:
        """One column in SI units (of ``rows`` only, if given)."""
        if isinstance(rows, slice) and rows.step in (None, 1) and self._disk_rows:
            a, b, _ = rows.indices(self._n)
            return self.decode(self.read(a, b), name)
        c = self.raw()[name] if rows is None else self.raw()[name][rows]
        dec = self._decoders[name]
        return c if dec is None else dec(c)

    def array(self) -> np.ndarray:
        """All rows, rows x columns, as float64."""
        out = np.empty((self._n, len(self.names)))
        a = 0
        for rows in self.chunks():
            for j, name in enumerate(self.names):  # one decoded column at a time
                out[a:a + len(rows), j] = self.decode(rows, name)
            a += len(rows)
        return out

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> Iterator[tuple]:
        for rows in self.chunks():
            yield from zip(*(self.decode(rows, n).tolist() for n in self.names), strict=True)

    def __getitem__(self, i: int) -> tuple:
        k = range(self._n)[i]
        rows = self.read(k, k + 1)
        return tuple(self.decode(rows, n).tolist()[0] for n in self.names)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Table):
            return NotImplemented
        if self.dtype != other.dtype or len(self) != len(other):
            return False
        return all(a.tobytes() == b.tobytes() for a, b in zip(self.chunks(), other.chunks(), strict=True))

    def __repr__(self) -> str:
        return f"Table({self._n} rows: {', '.join(self.names)}{', spilled' if self._disk_rows else ''})"


# --------------------------------------------------------------------------- reconstruction


class ReplayClock:
    """The fleet's clock during a replay: time is the stamp of the record being replayed.

    ``now()`` is seconds since the log's first record; ``unix_s()`` the stamp itself.
    """

    speedup = 1.0

    def __init__(self) -> None:
        self.t0_unix_s: float | None = None
        self.t_s = 0.0

    def now(self) -> float:
        return self.t_s

    def unix_s(self) -> float:
        return (self.t0_unix_s or 0.0) + self.t_s

    async def sleep(self, seconds: float) -> None:  # pragma: no cover - a replay never sleeps
        raise RuntimeError("the replay clock does not sleep")


class _ReplayLink:
    """What the fleet needs of a link: a name, the sender table and our identity."""

    def __init__(self, name: str):
        self.url = name
        self.peers: dict[int, object] = {}
        self.codec = new_codec(GCS_SYSID, GCS_COMPONENT)

    def send(self, msg, target_system: int | None = None) -> None:  # pragma: no cover - passive
        pass

    send_raw = send


_RECENT = np.dtype([("boot", "<i8"), ("lat", "<i4"), ("lon", "<i4"), ("rel", "<i4")])


def _nearest_in_window(boot: np.ndarray, count: np.ndarray, want: np.ndarray) -> np.ndarray:
    """For each reading, the index of the position of nearest ``time_boot_ms`` among the
    (up to) :data:`POSITIONS_KEPT` positions before it, the oldest of equally near ones
    (:meth:`gcs.fleet.VehicleState.nearest_position_at`).

    Args:
        boot: the positions' time_boot_ms, in log order (int64).
        count: per reading, how many positions came before it (>= 1).
        want: per reading, its time_boot_ms (int64).
    """
    lo = np.maximum(count - POSITIONS_KEPT, 0)
    if len(boot) < 2 or bool(np.all(boot[1:] >= boot[:-1])):
        # sorted (no reboot): the nearest is the last at or below, or the first at or above
        below = np.minimum(np.searchsorted(boot, want, "right") - 1, count - 1)
        has_below = below >= lo
        v1 = boot[np.maximum(below, 0)]
        first_v1 = np.maximum(np.searchsorted(boot, v1, "left"), lo)
        above = np.maximum(np.searchsorted(boot, want, "left"), lo)
        has_above = above < count
        v2 = boot[np.minimum(above, len(boot) - 1)]
        take_below = has_below & (~has_above | (want - v1 <= v2 - want))
        return np.where(take_below, first_v1, above)
    out = np.empty(len(count), dtype=np.int64)
    span = np.arange(POSITIONS_KEPT)
    for a in range(0, len(count), 1024):  # bounded memory: 1024 x 200 at a time
        c, w = count[a:a + 1024], want[a:a + 1024]
        idx = (c - POSITIONS_KEPT)[:, None] + span
        valid = idx >= 0
        np.maximum(idx, 0, out=idx)
        d = np.abs(boot[idx] - w[:, None])
        d[~valid] = np.iinfo(np.int64).max
        out[a:a + 1024] = idx[np.arange(len(c)), np.argmin(d, axis=1)]
    return out


@dataclass
class VehicleLog:
    """One vehicle as the replay saw it (times in seconds from the log's start).

    ``track`` (1 Hz: t_s, lat_deg, lon_deg, alt_amsl_m, alt_rel_m, time_boot_ms) and
    ``samples`` (t_s, lat_deg, lon_deg, alt_rel_m, co2_ppm, time_boot_ms) are
    :class:`Table` s; both paths of the replay feed them through :meth:`add_block`.
    """

    sysid: int
    mav_type: int
    autopilot: int
    first_s: float
    last_s: float
    frames: int = 0
    distance_m: float = 0.0
    modes: list[tuple[float, str]] = field(default_factory=list)
    arming: list[tuple[float, bool]] = field(default_factory=list)
    gaps: list[dict] = field(default_factory=list)
    statustexts: list[tuple[float, str]] = field(default_factory=list)
    home: tuple[float, float, float] | None = None
    track_every_s: float = 1.0
    _track: Table = field(default_factory=lambda: Table(TRACK_COLUMNS), repr=False)
    _samples: Table = field(default_factory=lambda: Table(SAMPLE_COLUMNS), repr=False)
    # carried from block to block
    _recent: np.ndarray = field(default_factory=lambda: np.empty(0, _RECENT), repr=False, compare=False)
    _last_fix: tuple[float, float, float] | None = field(default=None, repr=False, compare=False)
    _last_track_s: float = field(default=-math.inf, repr=False, compare=False)
    _pending_pos: list[tuple] = field(default_factory=list, repr=False, compare=False)
    _pending_co2: list[tuple] = field(default_factory=list, repr=False, compare=False)

    @property
    def duration_s(self) -> float:
        return self.last_s - self.first_s

    @property
    def track(self) -> Table:
        self.flush()
        return self._track

    @property
    def samples(self) -> Table:
        self.flush()
        return self._samples

    def buffer_position(self, seq: int, now: float, msg) -> None:
        """One GLOBAL_POSITION_INT (fed one message at a time), for :meth:`add_block`."""
        self._pending_pos.append((seq, now, msg.time_boot_ms, msg.lat, msg.lon, msg.alt,
                                  msg.relative_alt))
        if len(self._pending_pos) + len(self._pending_co2) >= PENDING_ROWS:
            self.flush()

    def buffer_co2(self, seq: int, now: float, boot_ms: int, ppm: float) -> None:
        """One CO2 reading (fed one message at a time), for :meth:`add_block`."""
        self._pending_co2.append((seq, now, boot_ms, ppm))
        if len(self._pending_pos) + len(self._pending_co2) >= PENDING_ROWS:
            self.flush()

    def flush(self) -> None:
        """Reconstruct what is buffered."""
        if not (self._pending_pos or self._pending_co2):
            return
        pos, co2 = self._pending_pos, self._pending_co2
        self._pending_pos, self._pending_co2 = [], []
        p = np.array(pos, dtype=np.float64).reshape(-1, 7)
        c = np.array(co2, dtype=np.float64).reshape(-1, 4)
        self.add_block(p[:, 0].astype(np.int64), p[:, 1], p[:, 2].astype(np.int64),
                       p[:, 3].astype(np.int32), p[:, 4].astype(np.int32), p[:, 5].astype(np.int32),
                       p[:, 6].astype(np.int32), c[:, 0].astype(np.int64), c[:, 1],
                       c[:, 2].astype(np.int64), c[:, 3].astype(np.float32))

    def add_block(self, pos_seq: np.ndarray, pos_t: np.ndarray, pos_boot: np.ndarray,
                  lat_e7: np.ndarray, lon_e7: np.ndarray, alt_mm: np.ndarray, rel_mm: np.ndarray,
                  co2_seq: np.ndarray, co2_t: np.ndarray, co2_boot: np.ndarray,
                  co2_ppm: np.ndarray) -> None:
        """Reconstruct a block of this vehicle's positions and CO2 readings.

        ``*_seq`` say the order the two kinds came in (increasing, unique); ``*_t`` are the
        replay clock's times. Positions as GLOBAL_POSITION_INT has them (degE7, mm);
        readings: time_boot_ms and ppm (only valid CO2 readings). What a block leaves
        (the last positions, the last fix, the track's last time) carries to the next, so
        the result does not depend on how the samples are cut into blocks.
        """
        self.flush()
        # CO2 readings: the position of nearest time_boot_ms among the last 200
        if len(co2_seq):
            recent = self._recent
            boot = np.concatenate((recent["boot"], pos_boot))
            count = len(recent) + np.searchsorted(pos_seq, co2_seq)
            s = self._samples.new_block(len(co2_seq))
            s["t_s"], s["co2_ppm"], s["time_boot_ms"] = co2_t, co2_ppm, co2_boot
            s["lat_deg"] = s["lon_deg"] = s["alt_rel_m"] = _NO_POSITION
            has = count > 0
            if has.any():
                pick = _nearest_in_window(boot, count[has], co2_boot[has])
                s["lat_deg"][has] = np.concatenate((recent["lat"], lat_e7))[pick]
                s["lon_deg"][has] = np.concatenate((recent["lon"], lon_e7))[pick]
                s["alt_rel_m"][has] = np.concatenate((recent["rel"], rel_mm))[pick]
            self._samples.append(s)
        if not len(pos_seq):
            return
        keep = min(POSITIONS_KEPT, len(pos_seq))
        r = np.empty(keep, _RECENT)
        r["boot"], r["lat"], r["lon"], r["rel"] = (pos_boot[-keep:], lat_e7[-keep:], lon_e7[-keep:],
                                                   rel_mm[-keep:])
        self._recent = np.concatenate((self._recent, r))[-POSITIONS_KEPT:]
        # distance and track: positions with a fix (0, 0 is "none yet")
        fix = (lat_e7 != 0) | (lon_e7 != 0)
        if not fix.any():
            return
        t, boot = pos_t[fix], pos_boot[fix]
        la, lo, al, re_ = lat_e7[fix], lon_e7[fix], alt_mm[fix], rel_mm[fix]
        lat, lon, rel = _deg(la), _deg(lo), _m(re_)
        if self._last_fix is None:
            plat, plon, prel = lat[:-1], lon[:-1], rel[:-1]
            clat, clon, crel = lat[1:], lon[1:], rel[1:]
        else:
            plat = np.concatenate(([self._last_fix[0]], lat[:-1]))
            plon = np.concatenate(([self._last_fix[1]], lon[:-1]))
            prel = np.concatenate(([self._last_fix[2]], rel[:-1]))
            clat, clon, crel = lat, lon, rel
        dn = (clat - plat) * 111_194.9
        de = (clon - plon) * 111_194.9 * np.cos(np.radians(clat))
        seg = np.sqrt(dn * dn + de * de + (crel - prel) ** 2)
        # summed in order, one addition at a time: the same total however it is cut
        self.distance_m = float(np.add.accumulate(np.concatenate(([self.distance_m], seg)))[-1])
        self._last_fix = (float(lat[-1]), float(lon[-1]), float(rel[-1]))
        kept = []
        last = self._last_track_s
        every = self.track_every_s
        for k, tk in enumerate(t.tolist()):
            if tk - last >= every:
                kept.append(k)
                last = tk
        self._last_track_s = last
        if kept:
            tr = self._track.new_block(len(kept))
            tr["t_s"], tr["lat_deg"], tr["lon_deg"] = t[kept], la[kept], lo[kept]
            tr["alt_amsl_m"], tr["alt_rel_m"], tr["time_boot_ms"] = al[kept], re_[kept], boot[kept]
            self._track.append(tr)


class RowLog:
    """An append-only list of tuples kept compact: rows of a :class:`Table`, buffered a few
    thousand at a time, turned back into the same tuples when read (iteration, indexing,
    ``len``; equal when the stored rows are).

    Args:
        columns: of the table.
        to_tuple: a stored row (Python numbers, in column order) -> the tuple.
    """

    __hash__ = None  # type: ignore[assignment]

    def __init__(self, columns: tuple[Column, ...], to_tuple: Callable[[tuple], tuple]):
        self._table = Table(columns)
        self._to_tuple = to_tuple
        self._pending: list[tuple] = []

    def add(self, *row) -> None:
        """Append a row (its values in column order, as stored)."""
        self._pending.append(row)
        if len(self._pending) >= PENDING_ROWS:
            self.flush()

    def flush(self) -> None:
        if self._pending:
            rows, self._pending = self._pending, []
            b = self._table.new_block(len(rows))
            for name, col in zip(self._table.names, zip(*rows, strict=True), strict=True):
                b[name] = col
            self._table.append(b)

    @property
    def table(self) -> Table:
        self.flush()
        return self._table

    def __len__(self) -> int:
        return len(self._table) + len(self._pending)

    def __iter__(self) -> Iterator[tuple]:
        to_tuple = self._to_tuple
        for row in self.table:
            yield to_tuple(row)

    def __getitem__(self, i: int) -> tuple:
        return self._to_tuple(self.table[i])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RowLog):
            return NotImplemented
        return self.table == other.table

    def __repr__(self) -> str:
        return f"RowLog({len(self)} rows)"


_COMMAND_KINDS = ("SET_MODE", "COMMAND_LONG", "COMMAND_INT")
COMMAND_COLUMNS: tuple[Column, ...] = (
    ("t_s", "<f8", None), ("src", "u1", None), ("target", "u1", None), ("kind", "u1", None),
    ("command", "<u4", None), *((f"p{i}", "<f8", None) for i in range(1, 8)))
ACK_COLUMNS: tuple[Column, ...] = (
    ("t_s", "<f8", None), ("sysid", "u1", None), ("command", "<u4", None), ("result", "u1", None))


def _command_tuple(r: tuple) -> tuple:
    t, src, target, kind, command, *p = r
    if kind == 0:
        return (t, src, target, "SET_MODE", "SET_MODE", (int(p[0]), int(p[1])))
    if kind == 1:
        return (t, src, target, "COMMAND_LONG", _enum_name("MAV_CMD", command), tuple(p))
    return (t, src, target, "COMMAND_INT", _enum_name("MAV_CMD", command),
            (p[0], p[1], p[2], p[3], int(p[4]), int(p[5]), p[6]))


def _ack_tuple(r: tuple) -> tuple:
    return (r[0], r[1], _enum_name("MAV_CMD", r[2]), _enum_name("MAV_RESULT", r[3]))


def _command_log() -> RowLog:
    return RowLog(COMMAND_COLUMNS, _command_tuple)


def _ack_log() -> RowLog:
    return RowLog(ACK_COLUMNS, _ack_tuple)


@dataclass
class Reconstruction:
    """What a replay reconstructs (times in seconds from the log's first record).

    Attributes:
        start_unix_s, end_s: the log's first stamp and its length.
        frames: frames replayed (in the window); messages: those decoded.
        vehicles: by sysid, in order of discovery.
        commands: (t_s, source sysid, target sysid, type, command name, params) of every
            command sent to a vehicle (COMMAND_LONG/INT, SET_MODE), in order (a
            :class:`RowLog`: a compact list of these tuples).
        targets: every guided target (SET_POSITION_TARGET_GLOBAL_INT): a :class:`Table`
            of t_s, target sysid, lat_deg, lon_deg, alt_m, frame.
        acks: (t_s, sysid, command name, result name) (a :class:`RowLog`).
        losses: (t_s, sysid) of every vehicle the fleet declared LOST.
        returns: (t_s, sysid) of every LOST vehicle whose heartbeat came back.
        gcs_sysids: the ground stations heard (HEARTBEAT of type GCS).
        duplicates: heartbeats refused as duplicate system ids.
        time_scale: flight clock seconds per stamp second
            (:func:`gcs.journal.tlog_time_scale`): the times above are the stamps' times this
            many times over, so a flight of ours at speed-up is replayed on its simulated clock.
    """

    start_unix_s: float | None = None
    end_s: float = 0.0
    frames: int = 0
    messages: int = 0
    vehicles: dict[int, VehicleLog] = field(default_factory=dict)
    commands: RowLog = field(default_factory=_command_log)
    _targets: Table = field(default_factory=lambda: Table(TARGET_COLUMNS), repr=False)
    acks: RowLog = field(default_factory=_ack_log)
    losses: list[tuple[float, int]] = field(default_factory=list)
    returns: list[tuple[float, int]] = field(default_factory=list)
    gcs_sysids: set[int] = field(default_factory=set)
    duplicates: int = 0
    window_s: tuple[float, float | None] = (0.0, None)
    time_scale: float = 1.0
    _pending_targets: list[tuple] = field(default_factory=list, repr=False, compare=False)

    @property
    def targets(self) -> Table:
        self.flush()
        return self._targets

    def buffer_target(self, now: float, msg) -> None:
        """One guided target (fed one message at a time)."""
        self._pending_targets.append((now, msg.target_system, msg.lat_int, msg.lon_int, msg.alt,
                                      msg.coordinate_frame))
        if len(self._pending_targets) >= PENDING_ROWS:
            self.flush()

    def flush(self) -> None:
        """Store what is buffered (targets, and each vehicle's samples)."""
        if self._pending_targets:
            rows = self._pending_targets
            self._pending_targets = []
            b = self._targets.new_block(len(rows))
            for name, col in zip(self._targets.names, zip(*rows, strict=True), strict=True):
                b[name] = col
            self._targets.append(b)
        self.commands.flush()
        self.acks.flush()
        for v in self.vehicles.values():
            v.flush()


def _enum_name(enum: str, value: int) -> str:
    e = M.enums.get(enum, {}).get(value)
    return e.name if e is not None else str(value)


@functools.cache
def _needed_decoder() -> FastDecoder:
    """One decoder of :data:`NEEDED_TYPES` for every replay (it is immutable): a log of
    many segments makes a :class:`Replay` each, which must stay cheap."""
    return FastDecoder(NEEDED_TYPES)


@functools.cache
def _kind_table() -> np.ndarray:
    """Per message id, how a batch treats the frame (shared, read-only)."""
    kinds = np.zeros(max(M.mavlink_map) + 1, dtype=np.uint8)
    bulk = {M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _POSITION,
            M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: _NAMED_FLOAT,
            M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: _TARGET}
    for mid, cls in M.mavlink_map.items():
        if cls.msgname in NEEDED_TYPES:
            kinds[mid] = bulk.get(mid, _ONE_BY_ONE)
    kinds.flags.writeable = False
    return kinds


class Replay:
    """Feed messages through a passive :class:`Fleet` on a :class:`ReplayClock`.

    Two ways in, with the same result: :meth:`feed_batch` (a scanned chunk, samples
    vectorised; what :func:`replay_file` uses) or :meth:`feed_frame_time` and :meth:`feed`
    (one decoded message at a time, e.g. from pymavlink).

    Args:
        stale_s, lost_s: the fleet's link thresholds (the live defaults).
        from_s, to_s: replay only records within this window (seconds from the log start).
        track_every_s: track decimation (the live runner records 1 Hz tracks).
    """

    def __init__(self, *, stale_s: float = STALE_AFTER_S, lost_s: float = LOST_AFTER_S,
                 from_s: float = 0.0, to_s: float | None = None, track_every_s: float = 1.0,
                 time_scale: float = 1.0):
        self.clock = ReplayClock()
        self.scale = float(time_scale)  # flight clock seconds per stamp second
        # heartbeat gaps: the bulk telemetry below never passes through on_message one by one
        self.fleet = Fleet(self.clock, stale_s=stale_s, lost_s=lost_s, passive=True, heard_on="heartbeat")
        self.link = _ReplayLink("replay")
        self.fleet.add_link(self.link)
        self.rec = Reconstruction(window_s=(from_s, to_s), time_scale=self.scale)
        self.from_s = from_s
        self.to_s = to_s
        self.track_every_s = track_every_s
        self._next_check_s = math.inf
        self._t_unix0: float | None = None
        self._last_t = 0.0
        self.fleet.listeners.append(self._on_vehicle_message)
        self.fleet.on_link_state.append(self._on_link_state)
        self.fleet.on_discovered.append(self._on_discovered)
        self._pending_type: tuple[int, int] = (0, 0)
        self._modes: dict[tuple[int, int, int, int], str] = {}
        self._decoder = _needed_decoder()
        self._kinds = _kind_table()
        self._dtypes = {k: payload_dtype(mid) for mid, k in (
            (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, _POSITION),
            (M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, _NAMED_FLOAT),
            (M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, _TARGET))}
        self._seq = 0  # frames fed by batches so far: the order of samples across batches
        self._batch_index = -1  # the frame of the batch being fed one by one
        self._discovered_at: dict[int, int] = {}

    # ---------------------------------------------------------------- driving
    def feed_frame_time(self, stamp_us: int, sysid: int) -> None:
        """Count a valid frame from ``sysid`` (decoded or not) at its stamp."""
        t_unix = stamp_us * 1e-6
        self._start(t_unix)
        t = (t_unix - self._t_unix0) * self.scale
        if self.from_s <= t and (self.to_s is None or t <= self.to_s):
            self.rec.frames += 1
            self._last_t = max(self._last_t, t)
            lv = self.rec.vehicles.get(sysid)
            if lv is not None:
                lv.last_s = max(lv.last_s, t)
                lv.frames += 1

    def feed(self, t_unix: float, msg) -> None:
        """Replay one message recorded at ``t_unix``."""
        self._start(t_unix)
        t = (t_unix - self._t_unix0) * self.scale
        if t < self.from_s or (self.to_s is not None and t > self.to_s):
            return
        self.clock.t_s = max(self.clock.t_s, t)
        now = self.clock.t_s
        if now >= self._next_check_s:
            self._advance_links()
        self.rec.messages += 1
        mtype = msg.get_type()
        if mtype in COMMAND_TYPES:
            self._on_command(now, mtype, msg)
        elif mtype == "HEARTBEAT" and msg.type == M.MAV_TYPE_GCS:
            self.rec.gcs_sysids.add(msg.get_srcSystem())
        elif mtype == "HEARTBEAT":
            self._pending_type = (msg.type, msg.autopilot)
        self.fleet.on_message(self.link, msg)

    def feed_batch(self, batch: FrameBatch) -> None:
        """Replay a chunk of scanned frames (:func:`gcs.tlog.scan_batches`).

        Frames of the one-by-one types are decoded and fed in order (:meth:`feed`);
        positions, CO2 readings and guided targets are then taken together, each as fed
        one by one would have taken it: a vehicle's samples only after its discovery, and
        a link check wherever a sample's time crosses the next threshold.
        """
        n = len(batch)
        if not n:
            return
        stamps = np.frombuffer(batch.stamps, dtype=np.int64)
        msgids = np.frombuffer(batch.msgids, dtype=np.int64)
        starts = np.frombuffer(batch.starts, dtype=np.int64)
        data = np.frombuffer(batch.buf, dtype=np.uint8)
        t_unix = stamps * 1e-6
        self._start(float(t_unix[0]))
        t = (t_unix - self._t_unix0) * self.scale
        win = t >= self.from_s
        if self.to_s is not None:
            win &= t <= self.to_s
        kind = self._kinds[msgids]
        fed = win & (kind != _SKIP)
        sysid = np.where(data[starts] == MAGIC_V2, data[starts + 5], data[starts + 3])
        # the replay clock at each frame: the latest time of the frames fed so far
        now = np.maximum.accumulate(np.where(fed, t, -math.inf))
        np.maximum(now, self.clock.t_s, out=now)

        # one by one: heartbeats, home, status texts, commands, acknowledgements
        self._discovered_at = {}
        one = np.flatnonzero(fed & (kind == _ONE_BY_ONE)).tolist()
        if one:
            now_l = now.tolist()
            stamps_l = stamps.tolist()
            decode = self._decoder.decode
            buf, b_starts, b_ends = batch.buf, batch.starts, batch.ends
            for i in one:
                before = now_l[i - 1] if i else self.clock.t_s
                if before >= self._next_check_s:
                    self._checks_before(now, i)
                self.clock.t_s = before
                self._batch_index = i
                m = decode(int(msgids[i]), buf[b_starts[i]:b_ends[i]])
                m._timestamp = t_unix_i = stamps_l[i] * 1e-6
                self.feed(t_unix_i, m)
        self._batch_index = -1
        self._checks_before(now, n)
        self.clock.t_s = float(now[-1])

        # frames counted per vehicle: those after its discovery
        after = np.full(256, -1, dtype=np.int64)
        for s in range(256):
            if s not in self.rec.vehicles:
                after[s] = n
        for s, i in self._discovered_at.items():
            after[s] = i
        counted = win & (np.arange(n) > after[sysid])
        nwin = int(np.count_nonzero(win))
        if nwin:
            self.rec.frames += nwin
            self._last_t = max(self._last_t, float(t[win].max()))
        if counted.any():
            cs, ct = sysid[counted], t[counted]
            frames = np.bincount(cs, minlength=256)
            last = np.full(256, -math.inf)
            np.maximum.at(last, cs, ct)
            for s in np.flatnonzero(frames).tolist():
                lv = self.rec.vehicles[s]
                lv.frames += int(frames[s])
                lv.last_s = max(lv.last_s, float(last[s]))

        # samples, vectorised
        bulk = fed & (kind >= _POSITION)
        self.rec.messages += int(np.count_nonzero(bulk))
        seq0 = self._seq
        self._seq += n
        tg = np.flatnonzero(bulk & (kind == _TARGET))
        if len(tg):
            p = decode_payloads(data, starts[tg], self._dtypes[_TARGET])
            b = self.rec._targets.new_block(len(tg))
            b["t_s"], b["sysid"], b["lat_deg"], b["lon_deg"] = now[tg], p["target_system"], p["lat_int"], p["lon_int"]
            b["alt_m"], b["frame"] = p["alt"], p["coordinate_frame"]
            self.rec.flush()
            self.rec._targets.append(b)
        mine = bulk & counted
        ps = np.flatnonzero(mine & (kind == _POSITION))
        ns = np.flatnonzero(mine & (kind == _NAMED_FLOAT))
        pos = decode_payloads(data, starts[ps], self._dtypes[_POSITION])
        nvf = decode_payloads(data, starts[ns], self._dtypes[_NAMED_FLOAT])
        co2 = (nvf["name"] == _CO2_NAME) & np.isfinite(nvf["value"])
        ns, nvf = ns[co2], nvf[co2]
        psys, nsys = sysid[ps], sysid[ns]
        for s in np.union1d(psys, nsys).tolist():
            pk, nk = psys == s, nsys == s
            p, q = pos[pk], nvf[nk]
            lv = self.rec.vehicles[s]
            lv.add_block(seq0 + ps[pk], now[ps[pk]], p["time_boot_ms"].astype(np.int64), p["lat"],
                         p["lon"], p["alt"], p["relative_alt"], seq0 + ns[nk], now[ns[nk]],
                         q["time_boot_ms"].astype(np.int64), q["value"])
            self._update_vehicle(self.fleet.vehicles[s], p, q)

    @staticmethod
    def _update_vehicle(v: VehicleState, pos: np.ndarray, co2: np.ndarray) -> None:
        """Leave the fleet's vehicle state as the samples, fed one by one, would have."""
        if len(pos):
            last = pos[-1]
            v.lat_deg, v.lon_deg = from_deg_e7(int(last["lat"])), from_deg_e7(int(last["lon"]))
            v.alt_amsl_m, v.alt_rel_m = int(last["alt"]) / 1000.0, int(last["relative_alt"]) / 1000.0
            v.vel_ned_m_s = (int(last["vx"]) / 100.0, int(last["vy"]) / 100.0, int(last["vz"]) / 100.0)
            v.position_boot_ms = int(last["time_boot_ms"])
            tail = pos[-POSITIONS_KEPT:]
            v.positions.extend(zip(tail["time_boot_ms"].tolist(), _deg(tail["lat"]).tolist(),
                                   _deg(tail["lon"]).tolist(), _m(tail["relative_alt"]).tolist(),
                                   strict=True))
        if len(co2):
            v.co2_ppm, v.co2_boot_ms = float(co2["value"][-1]), int(co2["time_boot_ms"][-1])

    def _checks_before(self, now: np.ndarray, i: int) -> None:
        """The link checks the batch's frames before ``i`` trigger, each at its frame's time."""
        while True:
            j = int(np.searchsorted(now, self._next_check_s, "left"))
            if j >= i:
                return
            self.clock.t_s = float(now[j])
            self._advance_links()

    def finish(self) -> Reconstruction:
        """Close the replay at the last record's time; returns the reconstruction."""
        end = max(self.clock.t_s, self._last_t)
        self.clock.t_s = end
        self._advance_links()
        self.rec.end_s = end
        self.rec.duplicates = self.fleet.duplicates
        self.rec.flush()
        for v in self.rec.vehicles.values():
            for g in v.gaps:
                if g["end_s"] is None:
                    g["open"] = True
                    g["duration_s"] = end - g["start_s"]
        return self.rec

    def _start(self, t_unix: float) -> None:
        if self._t_unix0 is None:
            self._t_unix0 = t_unix
            self.clock.t0_unix_s = t_unix
            self.rec.start_unix_s = t_unix

    def _advance_links(self) -> None:
        self.fleet.check_links()
        self._next_check_s = self.fleet._next_deadline_s()

    # ---------------------------------------------------------------- listeners
    def _on_discovered(self, v: VehicleState) -> None:
        now = self.clock.t_s
        mav_type, autopilot = self._pending_type
        self.rec.vehicles[v.sysid] = VehicleLog(v.sysid, mav_type, autopilot, now, now,
                                                track_every_s=self.track_every_s)
        self._discovered_at[v.sysid] = self._batch_index
        self._next_check_s = min(self._next_check_s, now + self.fleet.stale_s)

    def _on_link_state(self, v: VehicleState, state: LinkState) -> None:
        log_v = self.rec.vehicles.get(v.sysid)
        if log_v is None:
            return
        # a crossing is dated at its threshold, not at the record that revealed it
        last_hb = v.monitor.last_heartbeat_s
        if state is LinkState.CONNECTED:
            if log_v.gaps and log_v.gaps[-1]["end_s"] is None:
                g = log_v.gaps[-1]
                g["end_s"] = self.clock.t_s
                g["duration_s"] = g["end_s"] - g["start_s"]
                if g["state"] == LinkState.LOST.value:
                    self.rec.returns.append((self.clock.t_s, v.sysid))
            return
        if state is LinkState.STALE or not log_v.gaps or log_v.gaps[-1]["end_s"] is not None:
            log_v.gaps.append({"start_s": last_hb, "end_s": None, "duration_s": None,
                               "state": state.value, "stale_at_s": last_hb + self.fleet.stale_s,
                               "lost_at_s": None})
        g = log_v.gaps[-1]
        if state is LinkState.LOST:
            g["state"] = LinkState.LOST.value
            g["lost_at_s"] = last_hb + self.fleet.lost_s
            self.rec.losses.append((last_hb + self.fleet.lost_s, v.sysid))

    def _mode_name(self, msg) -> str:
        key = (msg.autopilot, msg.type, msg.base_mode, msg.custom_mode)
        name = self._modes.get(key)
        if name is None:
            name = self._modes[key] = mode_string_v10(msg)
        return name

    def _on_vehicle_message(self, v: VehicleState, msg) -> None:
        lv = self.rec.vehicles.get(v.sysid)
        if lv is None:
            return
        now = self.clock.t_s
        mtype = msg.get_type()
        if mtype == "GLOBAL_POSITION_INT":
            lv.buffer_position(self.rec.messages, now, msg)
        elif mtype == "NAMED_VALUE_FLOAT":
            ppm = co2_ppm(msg)
            if ppm is not None:
                lv.buffer_co2(self.rec.messages, now, msg.time_boot_ms, ppm)
        elif mtype == "HEARTBEAT":
            name = self._mode_name(msg)
            if not lv.modes or lv.modes[-1][1] != name:
                lv.modes.append((now, name))
            if not lv.arming or lv.arming[-1][1] != v.armed:
                lv.arming.append((now, v.armed))
        elif mtype == "HOME_POSITION":
            lv.home = v.home
        elif mtype == "STATUSTEXT":
            if len(lv.statustexts) < 1000:
                lv.statustexts.append(v.statustexts[-1])
        elif mtype == "COMMAND_ACK":
            self.rec.acks.add(now, v.sysid, msg.command, msg.result)

    def _on_command(self, now: float, mtype: str, msg) -> None:
        src = msg.get_srcSystem()
        if mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            self.rec.buffer_target(now, msg)
        elif mtype == "SET_MODE":
            self.rec.commands.add(now, src, msg.target_system, 0, 0, msg.base_mode, msg.custom_mode,
                                  0.0, 0.0, 0.0, 0.0, 0.0)
        elif mtype == "COMMAND_LONG":
            self.rec.commands.add(now, src, msg.target_system, 1, msg.command, msg.param1, msg.param2,
                                  msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            self.rec.commands.add(now, src, msg.target_system, 2, msg.command, msg.param1, msg.param2,
                                  msg.param3, msg.param4, msg.x, msg.y, msg.z)


@dataclass
class Segment:
    """One recording of a tlog, reconstructed on its own (:mod:`gcs.segments`).

    Attributes:
        index: 1 for the log's first segment, 2 for the next, ...
        rec: its reconstruction (times in seconds from the segment's first record).
        first_frame: the index of its first valid frame in the log.
        frames: its valid frames (in the window or not).
        reason: why it starts (None for the first: the log's start).
    """

    index: int
    rec: Reconstruction
    first_frame: int
    frames: int
    reason: str | None

    def as_dict(self, of: int) -> dict:
        return {"index": self.index, "of": of, "first_frame": self.first_frame,
                "frames": self.frames, "start_unix_s": self.rec.start_unix_s,
                "reason": self.reason}


def _piece(batch: FrameBatch, lo: int, hi: int) -> FrameBatch:
    if lo == 0 and hi == len(batch):
        return batch
    return FrameBatch(batch.buf, batch.base, batch.stamps[lo:hi], batch.msgids[lo:hi],
                      batch.starts[lo:hi], batch.ends[lo:hi])


_MEAN_RECORD_BYTES = 40  # a tlog record (8-byte stamp + a frame), for full_decode's progress


def replay_segments(path: str | Path, *, from_s: float = 0.0, to_s: float | None = None,
                    full_decode: bool = False, stale_s: float = STALE_AFTER_S,
                    lost_s: float = LOST_AFTER_S,
                    chunk_bytes: int | None = None,
                    on_progress: Callable[[int, int], None] | None = None,
                    time_scale: float | None = None,
                    ) -> tuple[list[Segment], ScanStats]:
    """Replay a whole tlog, each of its segments on its own; returns them and the scan.

    A tlog made of several recordings (``cat a.tlog b.tlog``, time going back, a long
    silence, a vehicle rebooted: :mod:`gcs.segments`) is never merged: each segment gets
    a fresh :class:`Replay`, and ``stats.segment_starts`` lists the boundaries.

    Args:
        path: the tlog.
        from_s, to_s: the window, seconds from each segment's first record.
        full_decode: read with pymavlink's own reader (every message decoded and fed one
            by one) instead of the fast path; the reconstruction is the same (slower, for
            checking).
        stale_s, lost_s: link thresholds.
        chunk_bytes: read size (default :data:`gcs.tlog.CHUNK_BYTES`, 4 MB; the fast path's
            working set is a few times this).
        on_progress: called with (bytes replayed, bytes in the file) after every chunk (the
            command line's progress bar); every few thousand frames with ``full_decode``.
        time_scale: flight clock seconds per stamp second; default
            :func:`gcs.journal.tlog_time_scale` (tlogs are stamped with the wall clock: a
            flight of ours at speed-up S, whose journal lies beside its tlog, is replayed on
            its simulated clock, S times its stamps; any other log on its stamps).

    Raises:
        OSError: the file cannot be read.
    """
    from gcs.journal import tlog_time_scale
    from gcs.segments import CLOCKED, Segmenter

    size = os.path.getsize(path)
    scale = tlog_time_scale(path) if time_scale is None else float(time_scale)

    cutter = Segmenter()
    stats = ScanStats()
    done: list[tuple[Reconstruction, int, str | None]] = []
    opened: list[tuple[Replay, int, str | None]] = []  # the one being fed

    def close() -> None:
        # finish the segment now and let its fleet go (the listeners are a reference
        # cycle: without this, a log of many segments would hold every fleet until the
        # garbage collector ran)
        rep, first, reason = opened.pop()
        done.append((rep.finish(), first, reason))
        rep.fleet.listeners.clear()
        rep.fleet.on_link_state.clear()
        rep.fleet.on_discovered.clear()

    def start(first: int, reason: str | None) -> Replay:
        if opened:
            close()
        r = Replay(stale_s=stale_s, lost_s=lost_s, from_s=from_s, to_s=to_s, time_scale=scale)
        opened.append((r, first, reason))
        return r

    r: Replay | None = None
    if full_decode:
        for t, m in full_messages(path):
            stamp_us = round(t * 1e6)
            msgid, sysid = m.get_msgId(), m.get_srcSystem()
            cut = cutter.frame(stamp_us, sysid, m.get_srcComponent(), msgid,
                               m.time_boot_ms if msgid in CLOCKED else None)
            if r is None or cut is not None:
                r = start(cut.frame if cut else 0, cut.reason if cut else None)
            r.feed_frame_time(stamp_us, sysid)
            r.feed(t, m)
            if on_progress is not None and cutter.frames % 4096 == 0:
                on_progress(min(size, cutter.frames * _MEAN_RECORD_BYTES), size)
        stats.bytes_total = size
        stats.frames = cutter.frames
    else:
        for batch in scan_batches(path, stats, chunk_bytes=chunk_bytes or CHUNK_BYTES):
            for lo, hi, cut in cutter.split(batch):
                if r is None or cut is not None:
                    r = start(cut.frame if cut else 0, cut.reason if cut else None)
                r.feed_batch(_piece(batch, lo, hi))
            if on_progress is not None:
                on_progress(min(stats.bytes_total, size), size)
    if on_progress is not None:
        on_progress(size, size)
    if r is None:
        start(0, None)
    del r
    close()
    stats.segment_starts = [b.as_dict() for b in cutter.boundaries]
    ends = [first for _, first, _ in done[1:]] + [cutter.frames]
    return [Segment(i + 1, rec, first, end - first, reason)
            for i, ((rec, first, reason), end) in enumerate(zip(done, ends))], stats


def replay_file(path: str | Path, *, from_s: float = 0.0, to_s: float | None = None,
                full_decode: bool = False, stale_s: float = STALE_AFTER_S,
                lost_s: float = LOST_AFTER_S, chunk_bytes: int | None = None,
                segment: int = 1, time_scale: float | None = None) -> tuple[Reconstruction, ScanStats]:
    """Replay one segment of a tlog (the first by default): its reconstruction and the scan.

    Most logs are one segment, the whole log. For one made of several recordings
    ``stats.segment_starts`` is not empty and ``stats.warning()`` says so; use
    :func:`replay_segments` to have them all (each is reconstructed on its own either way).

    Args:
        segment: which one (1-based).
        others: as :func:`replay_segments`.

    Raises:
        OSError: the file cannot be read.
        IndexError: the log has fewer segments.
    """
    segments, stats = replay_segments(path, from_s=from_s, to_s=to_s, full_decode=full_decode,
                                      stale_s=stale_s, lost_s=lost_s, chunk_bytes=chunk_bytes,
                                      time_scale=time_scale)
    if not 1 <= segment <= len(segments):
        raise IndexError(f"{path}: segment {segment} of {len(segments)}")
    return segments[segment - 1].rec, stats


# --------------------------------------------------------------------------- heir moves


_DISTINCT_COLUMNS: tuple[Column, ...] = (("t_s", "<f8", None), ("lat", "<f8", None),
                                        ("lon", "<f8", None), ("alt", "<f8", None))


def _distinct_targets(rec: Reconstruction) -> dict[int, Table]:
    """Per vehicle, each guided target when it changed: (t_s, lat, lon, alt) rows.

    The targets are read a chunk at a time and the kept ones stored in tables (32 bytes a
    row, spilled to disk like the others), not as Python objects.
    """
    out: dict[int, Table] = {}
    last: dict[int, tuple[float, float, float]] = {}
    tg = rec.targets
    for rows in tg.chunks():
        kept: dict[int, array] = {}
        for t, sysid, lat, lon, alt in zip(*(tg.decode(rows, n).tolist() for n in (
                "t_s", "sysid", "lat_deg", "lon_deg", "alt_m")), strict=True):
            prev = last.get(sysid)
            if prev is None or (abs(prev[0] - lat) > 2e-7 or abs(prev[1] - lon) > 2e-7
                                or abs(prev[2] - alt) > 0.05):
                last[sysid] = (lat, lon, alt)
                kept.setdefault(sysid, array("d")).extend((t, lat, lon, alt))
        for sysid, a in kept.items():
            tab = out.setdefault(sysid, Table(_DISTINCT_COLUMNS))
            tab.append(np.frombuffer(a, dtype=np.float64).view(tab.dtype).reshape(-1))
    return out


def _m_between(a: tuple[float, float], b: tuple[float, float]) -> float:
    dn = (a[0] - b[0]) * 111_194.9
    de = (a[1] - b[1]) * 111_194.9 * math.cos(math.radians(a[0]))
    return math.hypot(dn, de)


class _TrackReader:
    """A vehicle's track read a chunk at a time from a given time on (the track is in
    time order; the first time of each chunk is kept to find where to start)."""

    def __init__(self, track: Table):
        self.track = track
        self.rows = CHUNK_ROWS
        self.starts = np.array([track.read(a, a + 1)["t_s"][0] for a in range(0, len(track), self.rows)])

    def arrival(self, climb: tuple[float, float, float, float], until_s: float | None,
                arrive_m: float) -> float | None:
        """The first track time from the climb on (to ``until_s``) within ``arrive_m`` of it."""
        tab = self.track
        first = 0
        if tab.sorted:
            first = max(int(np.searchsorted(self.starts, climb[0], "left")) - 1, 0) * self.rows
        for rows in tab.chunks(self.rows, start=first):
            t = tab.decode(rows, "t_s")
            lat, lon = tab.decode(rows, "lat_deg"), tab.decode(rows, "lon_deg")
            ok = t >= climb[0]
            if until_s is not None:
                ok &= t <= until_s
            dn = (lat - climb[1]) * 111_194.9
            de = (lon - climb[2]) * 111_194.9 * np.cos(np.radians(lat))
            ok &= (np.hypot(dn, de) <= arrive_m) & (np.abs(tab.decode(rows, "alt_rel_m") - climb[3]) <= arrive_m)
            k = np.flatnonzero(ok)
            if len(k):
                return float(t[k[0]])
            if tab.sorted and until_s is not None and len(t) and t[-1] > until_s:
                return None
        return None


def heir_moves(rec: Reconstruction, *, window_s: float = 300.0, min_drop_m: float = 0.5,
               arrive_m: float = 1.0) -> tuple[list[dict], list[dict]]:
    """The moves that healed the formation after each loss, and each loss's recovery.

    A heir (or rebalance) move is a guided-target sequence descend -> transit -> climb: a
    target lower than the previous one at the same place, then targets at that lower
    altitude elsewhere, then one back up. Each starts after a loss (within ``window_s``)
    and is attributed to the latest loss before it. The move is done when the vehicle's
    track comes within ``arrive_m`` of the climb target (or at the next target).

    Returns:
        (moves, heals): moves with sysid, loss (t_s, sysid), descend/transit/climb/arrived
        times and the route length; heals with the loss, its moves, and the recovery
        duration from the loss to the last move's arrival.
    """
    losses = sorted(rec.losses)
    if not losses:
        return [], []
    loss_t = [x[0] for x in losses]
    targets = _distinct_targets(rec)
    tracks: dict[int, _TrackReader] = {}
    moves: list[dict] = []
    for sysid, seq in targets.items():
        n = len(seq)
        skip_to = 0
        for a in range(1, n, CHUNK_ROWS):
            blk = seq.read(a - 1, a + CHUNK_ROWS)
            # where a move can start: a target lower than the previous one at the same place
            lat_a, lon_a, alt_a = blk["lat"], blk["lon"], blk["alt"]
            dn = (lat_a[1:] - lat_a[:-1]) * 111_194.9
            de = (lon_a[1:] - lon_a[:-1]) * 111_194.9 * np.cos(np.radians(lat_a[1:]))
            starts = a + np.flatnonzero((alt_a[1:] < alt_a[:-1] - min_drop_m)
                                        & (np.hypot(dn, de) < arrive_m * 1.001))
            for i in starts.tolist():
                if i < skip_to:
                    continue
                prev, (t, lat, lon, alt) = seq.read(i - 1, i + 1).tolist()
                lo, hi = bisect.bisect_left(loss_t, t - window_s - 1.0), bisect.bisect_right(loss_t, t)
                loss = [x for x in losses[lo:hi] if x[0] <= t and t - x[0] <= window_s and x[1] != sysid]
                if not (alt < prev[3] - min_drop_m and _m_between((lat, lon), prev[1:3]) < arrive_m and loss):
                    continue
                low = alt
                j = i + 1
                while j < n:  # the transit: targets at the low altitude
                    run = seq.read(j, j + 256)["alt"]
                    off = np.flatnonzero(~(np.abs(run - low) <= 0.05))
                    if len(off):
                        j += int(off[0])
                        break
                    j += len(run)
                if j >= n or j == i + 1:
                    continue
                route_rows = seq.read(i, j + 2).tolist()
                climb = route_rows[j - i]
                if climb[3] <= low + min_drop_m:
                    continue
                route = [(prev[1], prev[2], prev[3])] + [r[1:] for r in route_rows[:j - i + 1]]
                path_m = sum(_m_between(a[:2], b[:2]) + abs(a[2] - b[2]) for a, b in itertools.pairwise(route))
                nxt = route_rows[j - i + 1][0] if j + 1 < n else None
                arrived = None
                v = rec.vehicles.get(sysid)
                if v is not None:
                    if sysid not in tracks:
                        tracks[sysid] = _TrackReader(v.track)
                    arrived = tracks[sysid].arrival(climb, nxt, arrive_m)
                if arrived is None:
                    arrived = nxt
                moves.append({"sysid": sysid, "loss": {"t_s": loss[-1][0], "sysid": loss[-1][1]},
                              "descend_s": t, "transit_s": route_rows[1][0], "climb_s": climb[0],
                              "arrived_s": arrived, "low_alt_m": low, "alt_m": climb[3],
                              "from": {"lat_deg": prev[1], "lon_deg": prev[2]},
                              "to": {"lat_deg": climb[1], "lon_deg": climb[2]}, "path_m": path_m})
                skip_to = j + 1
    moves.sort(key=lambda m: m["descend_s"])
    heals = []
    for t, sysid in losses:
        mine = [m for m in moves if m["loss"]["t_s"] == t and m["loss"]["sysid"] == sysid]
        ends = [m["arrived_s"] for m in mine if m["arrived_s"] is not None]
        heals.append({"loss": {"t_s": t, "sysid": sysid},
                      "moves": [{"sysid": m["sysid"], "descend_s": m["descend_s"],
                                 "arrived_s": m["arrived_s"]} for m in mine],
                      "end_s": max(ends) if ends and len(ends) == len(mine) else None,
                      "recovery_s": (max(ends) - t) if ends and len(ends) == len(mine) else None})
    return moves, heals


# --------------------------------------------------------------------------- play


def play(path: str | Path, host: str, port: int, *, speed: float = 1.0, from_s: float = 0.0,
         to_s: float | None = None, stats: ScanStats | None = None,
         sleep: Callable[[float], None] = time.sleep,
         monotonic: Callable[[], float] = time.monotonic) -> int:
    """Send the log's valid frames to ``host:port`` (UDP) at the recorded pace / ``speed``.

    The pace and the window are the replay's (a flight of ours at speed-up on its flight
    clock, :func:`gcs.journal.tlog_time_scale`): ``speed`` 1 plays it as it would have
    flown in real time. A log holding several recordings (:mod:`gcs.segments`) is played one segment after the
    other, each at its own pace (not in a burst where time goes back); the window
    ``from_s``, ``to_s`` applies to each, and ``stats.segment_starts`` lists the cuts.

    Returns:
        the number of frames sent.

    Raises:
        OSError: the file cannot be read or the socket not opened.
    """
    from gcs.journal import tlog_time_scale
    from gcs.segments import Segmenter, frame_fields

    scale = tlog_time_scale(path)
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    sent = 0
    first_us: int | None = None
    wall0 = 0.0
    t_first_sent: float | None = None
    cutter = Segmenter()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for stamp_us, msgid, frame in scan_tlog(path, stats):
            sysid, compid, boot_ms = frame_fields(frame, msgid)
            if cutter.frame(stamp_us, sysid, compid, msgid, boot_ms) is not None or first_us is None:
                first_us = stamp_us  # a new segment: its own clock, paced from now
                t_first_sent = None
            t = (stamp_us - first_us) * 1e-6 * scale
            if t < from_s or (to_s is not None and t > to_s):
                continue
            if t_first_sent is None:
                t_first_sent = t
                wall0 = monotonic()
            due = wall0 + (t - t_first_sent) / speed
            delay = due - monotonic()
            if delay > 0.0005:
                sleep(delay)
            sock.sendto(frame, (host, port))
            sent += 1
    if stats is not None:
        stats.segment_starts = [b.as_dict() for b in cutter.boundaries]
    return sent
