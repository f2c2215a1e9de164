"""Telemetry logs in the standard ``.tlog`` format: writing and reading.

A tlog is a sequence of records, each an 8-byte big-endian count of microseconds since the
Unix epoch (the wall clock when the frame was received or sent, as MAVProxy, QGroundControl
and pymavlink stamp theirs, also in a flight at speed-up) followed by one raw MAVLink frame
(the format and its splitter are :mod:`locus_mavlink.tlog`; this module holds the file
I/O). pymavlink (``mavutil.mavlink_connection``), MAVProxy and QGroundControl read it.
:class:`TlogWriter` appends frames and flushes at least once a second, so a ground station
that is killed loses at most the last second.

A replay of a flight of ours at speed-up puts its times back on the flight's clock (a
heartbeat gap is five *simulated* seconds) at the rate its vehicles' clocks ran against
the stamps (:func:`clock_rate`, :func:`gcs.journal.tlog_time_scale`).

:func:`scan_batches` reads one: it streams the file in chunks and splits each into valid
frames with their stamps (:class:`FrameBatch`), skipping and reporting damage
(:class:`ScanStats`); :func:`scan_tlog` gives the same frames one by one.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Self

from locus_mavlink.tlog import (
    CHUNK_BYTES,
    MAGIC_V1,
    MAGIC_V2,
    STAMP,
    STAMP_BYTES,
    STAMP_SLACK_US,
    FrameBatch,
    ScanStats,
    split_records,
)

__all__ = [
    "CHUNK_BYTES", "MAGIC_V1", "MAGIC_V2", "STAMP_BYTES", "STAMP_SLACK_US", "FrameBatch",
    "ScanStats", "TlogWriter", "clock_rate", "scan_batches", "scan_tlog",
]


class TlogWriter:
    """Append-only tlog writer.

    Args:
        path: the file; it must not exist (nothing the user made is overwritten).
        flush_interval_s: flush to the OS at least this often (wall seconds, checked on
            every write and by :meth:`maybe_flush`).

    Raises:
        FileExistsError: ``path`` exists.
    """

    def __init__(self, path: str | Path, *, flush_interval_s: float = 1.0):
        self.path = Path(path)
        self._fh = open(self.path, "xb")  # noqa: SIM115 - long-lived, closed in close()
        self._interval = flush_interval_s
        self._last_flush = 0.0
        self.frames = 0

    def write(self, frame: bytes, unix_s: float, *, wall_s: float) -> None:
        """Record one frame with its time stamp (``unix_s``: the wall clock, ``time.time()``)."""
        self._fh.write(STAMP.pack(int(unix_s * 1e6)))
        self._fh.write(frame)
        self.frames += 1
        self.maybe_flush(wall_s)

    def maybe_flush(self, wall_s: float) -> None:
        if wall_s - self._last_flush >= self._interval:
            self.flush(wall_s)

    def flush(self, wall_s: float | None = None) -> None:
        self._fh.flush()
        if wall_s is not None:
            self._last_flush = wall_s

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------- reading


def scan_batches(path: str | Path, stats: ScanStats | None = None, *,
                 chunk_bytes: int = CHUNK_BYTES) -> Iterator[FrameBatch]:
    """Stream the valid frames of a tlog, one :class:`FrameBatch` per chunk read
    (:func:`locus_mavlink.tlog.split_records` on the file).

    Args:
        path: the tlog.
        stats: filled in as the file is read (frames, damage); up to date for every batch
            yielded so far.
        chunk_bytes: read size.

    Yields:
        batches of the frames of known message types whose CRC is right, in file order
        (none is empty).

    Raises:
        OSError: the file cannot be opened or read.
    """
    with open(path, "rb") as f:
        yield from split_records(f.read, stats, chunk_bytes=chunk_bytes)


def scan_tlog(path: str | Path, stats: ScanStats | None = None, *,
              chunk_bytes: int = CHUNK_BYTES) -> Iterator[tuple[int, int, bytes]]:
    """Stream the valid frames of a tlog, one by one.

    The splitting is :func:`locus_mavlink.tlog.split_records` (its theory of operation
    says how damage is skipped and reported).

    Args:
        path: the tlog.
        stats: filled in as the file is read (frames, damage).
        chunk_bytes: read size.

    Yields:
        (stamp in µs since the Unix epoch, message id, the raw frame) for every frame of a
        known message type whose CRC is right, in file order.

    Raises:
        OSError: the file cannot be opened or read.
    """
    for b in scan_batches(path, stats, chunk_bytes=chunk_bytes):
        buf = b.buf
        for stamp, msgid, s, e in zip(b.stamps, b.msgids, b.starts, b.ends, strict=True):
            yield stamp, msgid, buf[s:e]



#: GLOBAL_POSITION_INT: every vehicle streams it, and ``time_boot_ms`` is its first field.
_POSITION_MSGID = 33
RATE_CHUNK_BYTES = 1 << 16


def clock_rate(path: str | Path, *, min_span_s: float = 2.0) -> float | None:
    """Vehicle clock seconds per stamp second over a whole tlog, or None when no vehicle's
    clock was heard for ``min_span_s`` of stamps.

    For each vehicle, the rise of its GLOBAL_POSITION_INT ``time_boot_ms`` over the rise of
    the stamps between its first and last position (taken again from where its clock or
    the stamps went back: a reboot, or a log joined to itself); the median over the
    vehicles. A wall-stamped flight at speed-up S gives S when the simulator kept its
    requested rate, less when a busy machine slowed it: the vehicles' clock is the truth.

    Raises:
        OSError: the file cannot be opened or read.
    """
    first: dict[int, tuple[int, int]] = {}
    last: dict[int, tuple[int, int]] = {}
    for b in scan_batches(path, chunk_bytes=RATE_CHUNK_BYTES):  # small reads: flat memory
        buf = b.buf
        for stamp, msgid, start in zip(b.stamps, b.msgids, b.starts, strict=True):
            if msgid != _POSITION_MSGID or buf[start + 1] < 4:  # no clock in a cut payload
                continue
            v2 = buf[start] == MAGIC_V2
            sysid = buf[start + 5] if v2 else buf[start + 3]
            head = start + (10 if v2 else 6)
            boot = int.from_bytes(buf[head:head + 4], "little")
            prev = last.get(sysid)
            if prev is None or boot < prev[1] or stamp < prev[0]:
                first[sysid] = (stamp, boot)
            last[sysid] = (stamp, boot)
    rates = []
    for sysid, (s0, b0) in first.items():
        s1, b1 = last[sysid]
        if s1 - s0 >= min_span_s * 1e6 and b1 > b0:
            rates.append((b1 - b0) * 1e3 / (s1 - s0))
    if not rates:
        return None
    rates.sort()
    return rates[len(rates) // 2]
