"""The ``.tlog`` format, and the fast splitter that reads one (no files: bytes in).

A tlog is a sequence of records, each an 8-byte big-endian count of microseconds since the
Unix epoch followed by one raw MAVLink frame. pymavlink (``mavutil.mavlink_connection``),
MAVProxy and QGroundControl read it. :func:`record` makes one; :func:`split_records` splits
a stream of them into valid frames with their stamps (:class:`FrameBatch`), skipping and
reporting damage (:class:`ScanStats`). Opening, writing and flushing files is the ground
station's (``gcs.tlog``).
"""

from __future__ import annotations

import functools
import struct
from array import array
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from locus_mavlink.codec import mavlink

__all__ = [
    "CHUNK_BYTES",
    "MAGIC_V1",
    "MAGIC_V2",
    "STAMP",
    "STAMP_BYTES",
    "STAMP_SLACK_US",
    "FrameBatch",
    "ScanStats",
    "crc16",
    "crc_extras",
    "frame_sysid",
    "record",
    "split_records",
]

STAMP = struct.Struct(">Q")
"""A record's stamp: microseconds since the Unix epoch, big-endian."""


def record(frame: bytes, unix_s: float) -> bytes:
    """One tlog record: ``frame`` stamped at ``unix_s`` (seconds since the Unix epoch)."""
    return STAMP.pack(int(unix_s * 1e6)) + frame


def frame_sysid(frame: bytes) -> int:
    """The source system id of a raw MAVLink 1 or 2 frame."""
    return frame[5] if frame[0] == MAGIC_V2 else frame[3]


MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
STAMP_BYTES = 8
STAMP_SLACK_US = 3 * 24 * 3600 * 10**6  # pymavlink's mavlogfile accepts stamps within 3 days
CHUNK_BYTES = 1 << 22
MAX_DAMAGE_REPORTED = 100
_MAX_RECORD = STAMP_BYTES + 12 + 255 + 13  # stamp, MAVLink 2 header + CRC, payload, signature
_LOOKAHEAD = 600  # a whole record and the next one's header

try:  # pymavlink's x25crc uses fastcrc when it is installed; so do we
    from fastcrc.crc16 import mcrf4xx as crc16
except ImportError:  # pragma: no cover - the same CRC from the standard library
    import binascii

    _REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
    _REV16 = [int(f"{i:016b}"[::-1], 2) for i in range(1 << 16)]

    def crc16(data: bytes) -> int:
        """CRC-16/MCRF4XX (MAVLink's X.25) = bit-reversed CRC-16/XMODEM of bit-reversed bytes."""
        return _REV16[binascii.crc_hqx(bytes(data).translate(_REV8), 0xFFFF)]


@functools.cache
def crc_extras() -> dict[int, bytes]:
    """Per message id of the dialect, its CRC extra byte (read-only: shared)."""
    return {mid: bytes((cls.crc_extra,)) for mid, cls in mavlink.mavlink_map.items()}


@dataclass
class ScanStats:
    """What reading a tlog found: frames, and the damage skipped (byte offsets in the file).

    Attributes:
        bytes_total: bytes read.
        frames: valid frames of known message types.
        unknown_frames: frames of message ids the dialect does not know (skipped).
        bad_crc_frames: well-formed frames whose CRC was wrong (skipped).
        skipped_bytes: bytes that belonged to no valid frame (garbage, cut frames, bad CRCs,
            a truncated tail).
        damage: (offset, length, what) of skipped stretches (the first 100).
        damage_count: how many stretches there were.
        bad_stamps: valid frames whose stamp was more than 3 days from the previous one
            (kept, with the previous stamp).
        truncated_tail_bytes: bytes of an incomplete last record.
        segment_starts: where the log's later recordings start, when it holds several
            (set by the reader that cuts it, e.g. ``gcs.replay.replay_segments``).
    """

    bytes_total: int = 0
    frames: int = 0
    unknown_frames: int = 0
    bad_crc_frames: int = 0
    skipped_bytes: int = 0
    damage: list[tuple[int, int, str]] = field(default_factory=list)
    damage_count: int = 0
    bad_stamps: int = 0
    truncated_tail_bytes: int = 0
    segment_starts: list[dict] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        return bool(self.skipped_bytes or self.bad_stamps)

    def _skip(self, offset: int, length: int, what: str) -> None:
        if length <= 0:
            return
        self.skipped_bytes += length
        self.damage_count += 1
        if len(self.damage) < MAX_DAMAGE_REPORTED:
            self.damage.append((offset, length, what))

    def as_dict(self) -> dict:
        return {
            "bytes_total": self.bytes_total, "frames": self.frames,
            "unknown_frames": self.unknown_frames, "bad_crc_frames": self.bad_crc_frames,
            "skipped_bytes": self.skipped_bytes, "damage_count": self.damage_count,
            "damage": [{"offset": o, "bytes": n, "what": w} for o, n, w in self.damage],
            "bad_stamps": self.bad_stamps, "truncated_tail_bytes": self.truncated_tail_bytes,
        }

    def warning(self) -> str | None:
        """One line about the damage and the segments, or None for a clean, single log."""
        parts = []
        if self.segment_starts:
            first = self.segment_starts[0]
            back = sum("goes back" in b["reason"] and "time stamp" in b["reason"]
                       for b in self.segment_starts)
            parts.append(f"{len(self.segment_starts) + 1} recordings in one log, replayed as "
                         f"separate segments, never merged (segment 2 starts at frame "
                         f"{first['first_frame']}: {first['reason']})")
            if back > 10 and back > len(self.segment_starts) // 2:
                parts.append(f"time goes back {back} times: are the records in reverse order?")
        if not self.damaged:
            return "; ".join(parts) or None
        parts.append(f"skipped {self.skipped_bytes} bytes in {self.damage_count} place"
                     f"{'s' if self.damage_count != 1 else ''}")
        if self.damage:
            o, n, w = self.damage[0]
            parts.append(f"first at byte {o} ({n} bytes, {w})")
        if self.bad_crc_frames:
            parts.append(f"{self.bad_crc_frames} frame{'s' if self.bad_crc_frames != 1 else ''} "
                         "with a bad CRC")
        if self.truncated_tail_bytes:
            parts.append(f"truncated last record ({self.truncated_tail_bytes} bytes)")
        if self.bad_stamps:
            parts.append(f"{self.bad_stamps} implausible time stamps")
        return "; ".join(parts)


@dataclass
class FrameBatch:
    """The valid frames found in one stretch of a tlog, in file order.

    Attributes:
        buf: the bytes they lie in.
        base: the file offset of ``buf[0]``.
        stamps: each frame's record stamp (µs since the Unix epoch).
        msgids: each frame's message id.
        starts, ends: where each frame (from its magic byte to its last CRC or signature
            byte) lies in ``buf``.
    """

    buf: bytes
    base: int
    stamps: array = field(default_factory=lambda: array("q"))
    msgids: array = field(default_factory=lambda: array("q"))
    starts: array = field(default_factory=lambda: array("q"))
    ends: array = field(default_factory=lambda: array("q"))

    def __len__(self) -> int:
        return len(self.stamps)


def split_records(read: Callable[[int], bytes], stats: ScanStats | None = None, *,
                  chunk_bytes: int = CHUNK_BYTES) -> Iterator[FrameBatch]:
    """Split a tlog's bytes into its valid frames, one :class:`FrameBatch` per chunk read.

    Theory of operation: a record is an 8-byte big-endian stamp and one raw MAVLink 1 or 2
    frame. The splitter finds frames with offsets (no per-byte Python) and checks each
    frame's CRC (X.25 with the message's CRC extra, as pymavlink does). What it cannot read
    it skips and reports (:class:`ScanStats`): garbage between records, cuts in the middle
    of a frame, bad CRCs, a truncated tail. After damage it resynchronises on the next
    record whose magic byte, CRC and stamp (within 3 days of the last good one, as
    pymavlink's own tlog reader requires) agree. Frames of message ids the dialect does not
    know are skipped and counted; their length is trusted when the next record starts where
    it says.

    No I/O of its own: the bytes come from ``read`` (``read(n)`` returns up to ``n`` bytes,
    ``b""`` at the end, as a binary file's ``read`` does).

    Args:
        read: where the bytes come from.
        stats: filled in as the bytes are read (frames, damage); up to date for every batch
            yielded so far.
        chunk_bytes: read size.

    Yields:
        batches of the frames of known message types whose CRC is right, in order (none is
        empty).
    """
    st = ScanStats() if stats is None else stats
    crc_extra = crc_extras()
    crc = crc16
    unpack_stamp = STAMP.unpack_from
    last_us: int | None = None
    bad_from: int | None = None  # file offset where the current damaged stretch began
    bad_what = ""
    buf = b""
    base = 0  # file offset of buf[0]
    eof = False
    p = 0
    batch = FrameBatch(buf, base)
    while True:
        n = len(buf)
        if not eof and n - p <= _LOOKAHEAD:
            if len(batch):
                st.frames += len(batch)
                yield batch
            chunk = read(chunk_bytes)
            st.bytes_total += len(chunk)
            if not chunk:
                eof = True
            buf = buf[p:] + chunk
            base += p
            p = 0
            n = len(buf)
            batch = FrameBatch(buf, base)
        if p >= n:
            break
        if bad_from is None:
            # the fast path: whole, clean records, one per iteration, nothing to report
            lim = n - (_MAX_RECORD if eof else _LOOKAHEAD)
            add_stamp, add_id = batch.stamps.append, batch.msgids.append
            add_start, add_end = batch.starts.append, batch.ends.append
            while p < lim:
                magic = buf[p + 8]
                if magic == MAGIC_V2:
                    sig = 13 if buf[p + 10] & 1 else 0
                    end = p + 20 + buf[p + 9] + sig
                    msgid = buf[p + 15] | (buf[p + 16] << 8) | (buf[p + 17] << 16)
                elif magic == MAGIC_V1:
                    sig = 0
                    end = p + 16 + buf[p + 9]
                    msgid = buf[p + 13]
                else:
                    break
                extra = crc_extra.get(msgid)
                if extra is None:
                    break
                c_end = end - 2 - sig
                if crc(buf[p + 9:c_end] + extra) != buf[c_end] | (buf[c_end + 1] << 8):
                    break
                stamp = unpack_stamp(buf, p)[0]
                if last_us is not None and abs(stamp - last_us) > STAMP_SLACK_US:
                    break
                last_us = stamp
                add_stamp(stamp)
                add_id(msgid)
                add_start(p + 8)
                add_end(end)
                p = end
            if p >= lim and not eof:
                continue  # read more
            # else a record the fast path does not take (or the file's last ones)
        # the general step: one record, damaged or not
        if n - p < STAMP_BYTES + 8:
            if not eof:
                continue
            got: tuple[int, int, int] | int = -2
        else:
            magic = buf[p + 8]
            if magic == MAGIC_V2:
                got = (12 + buf[p + 9] + (13 if buf[p + 10] & 1 else 0), 10,
                       buf[p + 15] | (buf[p + 16] << 8) | (buf[p + 17] << 16)
                       ) if n - p >= STAMP_BYTES + 10 else -2
            elif magic == MAGIC_V1:
                got = (8 + buf[p + 9], 6, buf[p + 13])
            else:
                got = -1
        if got == -2 or (got != -1 and p + STAMP_BYTES + got[0] > n):
            if not eof:
                continue  # read more
            if bad_from is None:
                st.truncated_tail_bytes = n - p
                st._skip(base + p, n - p, "truncated record at the end")
            else:
                st._skip(bad_from, base + n - bad_from, bad_what)
            bad_from = None
            break
        ok = False
        if got != -1:
            flen, hlen, msgid = got
            start = p + STAMP_BYTES
            end = start + flen
            stamp = unpack_stamp(buf, p)[0]
            plausible = last_us is None or abs(stamp - last_us) <= STAMP_SLACK_US
            extra = crc_extra.get(msgid)
            if extra is None:
                # unknown id: trust the length only if the next record starts there
                if plausible and (end == n and eof or end + 8 < n and buf[end + 8] in (MAGIC_V1, MAGIC_V2)):
                    st.unknown_frames += 1
                    ok = True
            else:
                sig = 13 if hlen == 10 and buf[start + 2] & 1 else 0
                c_end = end - 2 - sig
                if crc(buf[start + 1:c_end] + extra) == (buf[c_end] | (buf[c_end + 1] << 8)):
                    if plausible or bad_from is None:
                        ok = True
                        if not plausible:
                            st.bad_stamps += 1
                            stamp = last_us
                        last_us = stamp
                        if bad_from is not None:
                            st._skip(bad_from, base + p - bad_from, bad_what)
                            bad_from = None
                        batch.stamps.append(stamp)
                        batch.msgids.append(msgid)
                        batch.starts.append(start)
                        batch.ends.append(end)
                elif bad_from is None and (end == n and eof or end + 8 < n and buf[end + 8] in (
                        MAGIC_V1, MAGIC_V2)):
                    # a whole frame, but damaged: skip it as a unit
                    st.bad_crc_frames += 1
                    st._skip(base + p, end - p, "bad CRC")
                    p = end
                    continue
            if ok:
                if bad_from is not None:  # an unknown frame after damage
                    st._skip(bad_from, base + p - bad_from, bad_what)
                    bad_from = None
                p = end
                continue
        # not a valid record here: resynchronise on the next magic byte
        if bad_from is None:
            bad_from = base + p
            bad_what = "garbage or a cut frame"
        q1 = buf.find(b"\xfd", p + 9)
        q2 = buf.find(b"\xfe", p + 9)
        cands = [q for q in (q1, q2) if q >= 0]
        if cands:
            p = min(cands) - STAMP_BYTES
        else:
            p = max(p + 1, n - STAMP_BYTES - 1) if not eof else n
            if eof:
                st._skip(bad_from, base + n - bad_from, bad_what)
                bad_from = None
    if bad_from is not None:
        st._skip(bad_from, base + len(buf) - bad_from, bad_what)
    if len(batch):
        st.frames += len(batch)
        yield batch
