"""Replay a telemetry log through the live fleet code: a transport, not a second implementation.

Theory of operation
-------------------
A ``.tlog`` is a sequence of records: an 8-byte big-endian count of microseconds since the
Unix epoch, then one raw MAVLink 1 or 2 frame (see :mod:`gcs.tlog`). :func:`scan_tlog`
streams the file in chunks and splits it into frames itself: per record it reads the stamp
and the frame header with :mod:`struct` offsets (no per-byte Python), checks the frame's
CRC (X.25 with the message's CRC extra, as pymavlink does) and yields it. What it cannot
read it skips and reports (:class:`ScanStats`): garbage between records, cuts in the middle
of a frame, bad CRCs, a truncated tail. After damage it resynchronises on the next record
whose magic byte, CRC and stamp (within 3 days of the last good one, as pymavlink's own tlog
reader requires) agree. Frames of message ids the dialect does not know are skipped and
counted; their length is trusted when the next record starts where it says.

:func:`fast_messages` decodes only the message types the reconstruction needs
(:data:`NEEDED_TYPES`) with pymavlink's own message classes and unpackers, exactly as
pymavlink's ``MAVLink.decode`` does, so the messages are identical to a full decode (the
tests check this); :func:`full_messages` reads the log with pymavlink's ``mavutil`` and
decodes everything, as a reference.

:class:`Replay` feeds the messages, in log order, to the very :class:`gcs.fleet.Fleet`
the live ground station uses (``passive=True``: it never sends), on a
:class:`ReplayClock` whose time is the record's stamp. The fleet's link monitors are
advanced at each threshold crossing, as its watchdog does live, so a heartbeat gap is
STALE or LOST exactly when the live ground station would have called it so. Listeners on
the fleet collect the reconstruction (:class:`Reconstruction`): vehicles, decimated tracks,
distance flown, mode and arming changes, link gaps, CO2 samples paired with the position
of nearest ``time_boot_ms`` (as the live runner pairs them), the commands the ground
station sent, and, for flights of our own, losses and the heir moves that healed them
(:func:`heir_moves`).

:func:`play` re-sends the recorded frames to a UDP address at the recorded pace (scaled),
so QGroundControl or MAVProxy can watch an old flight.

Everything is streamed: memory does not grow with the file beyond what the
reconstruction keeps (1 Hz tracks, the samples, the commands).
"""

from __future__ import annotations

import itertools
import math
import os
import socket
import struct
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.mavutil import mode_string_v10

from gcs.fleet import Fleet, LinkState, VehicleState
from mavlink_sim import wire
from mavlink_sim.wire import mavlink as M

__all__ = [
    "NEEDED_TYPES",
    "Reconstruction",
    "Replay",
    "ReplayClock",
    "ScanStats",
    "fast_messages",
    "full_messages",
    "heir_moves",
    "play",
    "replay_file",
    "scan_tlog",
]

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
STAMP_BYTES = 8
STAMP_SLACK_US = 3 * 24 * 3600 * 10**6  # pymavlink's mavlogfile accepts stamps within 3 days
CHUNK_BYTES = 1 << 22
MAX_DAMAGE_REPORTED = 100

#: Message types the reconstruction reads; every other frame is CRC-checked and skipped.
NEEDED_TYPES: tuple[str, ...] = (
    "HEARTBEAT", "GLOBAL_POSITION_INT", "NAMED_VALUE_FLOAT", "SYS_STATUS", "HOME_POSITION",
    "STATUSTEXT", "COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK", "SET_MODE",
    "SET_POSITION_TARGET_GLOBAL_INT",
)
#: Messages a ground station sends to command a vehicle.
COMMAND_TYPES = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_GLOBAL_INT"})

_STAMP = struct.Struct(">Q")

try:  # pymavlink's x25crc uses fastcrc when it is installed; so do we
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - the same CRC from the standard library
    import binascii

    _REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
    _REV16 = [int(f"{i:016b}"[::-1], 2) for i in range(1 << 16)]

    def _crc16(data: bytes) -> int:
        """CRC-16/MCRF4XX (MAVLink's X.25) = bit-reversed CRC-16/XMODEM of bit-reversed bytes."""
        return _REV16[binascii.crc_hqx(bytes(data).translate(_REV8), 0xFFFF)]

_CRC_EXTRA: dict[int, bytes] = {mid: bytes((cls.crc_extra,)) for mid, cls in M.mavlink_map.items()}


# --------------------------------------------------------------------------- scanning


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
        """One line about the damage, or None for a clean file."""
        if not self.damaged:
            return None
        parts = [(f"skipped {self.skipped_bytes} bytes in {self.damage_count} place"
                 f"{'s' if self.damage_count != 1 else ''}")]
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


def scan_tlog(path: str | Path, stats: ScanStats | None = None, *,
              chunk_bytes: int = CHUNK_BYTES) -> Iterator[tuple[int, int, bytes]]:
    """Stream the valid frames of a tlog.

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
    st = ScanStats() if stats is None else stats
    crc_extra = _CRC_EXTRA
    crc16 = _crc16
    unpack_stamp = _STAMP.unpack_from
    last_us: int | None = None
    bad_from: int | None = None  # file offset where the current damaged stretch began
    bad_what = ""
    with open(path, "rb") as f:
        buf = b""
        base = 0  # file offset of buf[0]
        eof = False
        p = 0
        while True:
            n = len(buf)
            if not eof and n - p < 600:  # a record (<= 288 bytes) and the next one's header
                chunk = f.read(chunk_bytes)
                st.bytes_total += len(chunk)
                if not chunk:
                    eof = True
                buf = buf[p:] + chunk
                base += p
                p = 0
                n = len(buf)
            if p >= n:
                break
            # the fast path: one record per iteration
            if n - p < STAMP_BYTES + 8:
                if not eof:
                    continue
                got: tuple[int, int, int] | int = -2
            else:
                magic = buf[p + 8]
                if magic == MAGIC_V2:
                    got = (12 + buf[p + 9] + (13 if buf[p + 10] & 1 else 0), 10,
                           buf[p + 15] | (buf[p + 16] << 8) | (buf[p + 17] << 16))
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
                    if crc16(buf[start + 1:c_end] + extra) == (buf[c_end] | (buf[c_end + 1] << 8)):
                        if plausible or bad_from is None:
                            ok = True
                            if not plausible:
                                st.bad_stamps += 1
                                stamp = last_us
                            last_us = stamp
                            if bad_from is not None:
                                st._skip(bad_from, base + p - bad_from, bad_what)
                                bad_from = None
                            st.frames += 1
                            yield stamp, msgid, buf[start:end]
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


# --------------------------------------------------------------------------- decoding


class _Decoder:
    """pymavlink's ``MAVLink.decode`` for the needed types, without its second CRC pass
    (the scanner checked it) and without signing (a log replay has no key)."""

    __slots__ = ("plans",)

    def __init__(self, types: Iterable[str]):
        names = set(types)
        self.plans: dict[int, tuple] = {}
        for mid, cls in M.mavlink_map.items():
            if cls.msgname not in names:
                continue
            simple = sum(cls.lengths) == len(cls.lengths)
            probe = self._arrange(cls.unpacker.unpack(bytes(cls.unpacker.size)), tuple(cls.orders),
                                  simple, tuple(cls.lengths))
            strings = tuple(i for i, x in enumerate(probe) if isinstance(x, bytes))
            self.plans[mid] = (cls, cls.unpacker.unpack, cls.unpacker.size, tuple(cls.orders),
                               simple, tuple(cls.lengths), strings)

    @staticmethod
    def _arrange(t: tuple, orders: tuple, simple: bool, lengths: tuple) -> list:
        """The unpacked payload in the message's field order (arrays as lists)."""
        if simple:
            return [t[o] for o in orders]
        tlist = []
        for order in orders:
            ln = lengths[order]
            tip = sum(lengths[:order])
            fld = t[tip]
            tlist.append(fld if ln == 1 or isinstance(fld, bytes) else list(t[tip:tip + ln]))
        return tlist

    def wants(self, msgid: int) -> bool:
        return msgid in self.plans

    def decode(self, msgid: int, frame: bytes):
        cls, unpack, csize, orders, simple, lengths, strings = self.plans[msgid]
        if frame[0] == MAGIC_V2:
            hlen = 10
            incompat, compat, seq, src, comp = frame[2], frame[3], frame[4], frame[5], frame[6]
            sig = 13 if incompat & 1 else 0
        else:
            hlen = 6
            incompat = compat = 0
            seq, src, comp = frame[2], frame[3], frame[4]
            sig = 0
        mlen = frame[1]
        mbuf = frame[hlen:hlen + mlen]
        if mlen < csize:
            mbuf = mbuf + bytes(csize - mlen)
        elif mlen > csize:
            mbuf = mbuf[:csize]
        t = unpack(mbuf)
        tlist = [t[o] for o in orders] if simple else self._arrange(t, orders, simple, lengths)
        for i in strings:  # terminate the strings
            tlist[i] = tlist[i].rstrip(b"\x00")
        m = cls(*tlist)
        m._signed = False
        m._msgbuf = buf = bytearray(frame)
        m._payload = buf[6:len(frame) - 2 - sig]
        m._crc = frame[-2 - sig] | (frame[-1 - sig] << 8)
        m._header = M.MAVLink_header(msgid, incompat, compat, mlen, seq, src, comp)
        return m


def fast_messages(path: str | Path, stats: ScanStats | None = None,
                  types: Iterable[str] = NEEDED_TYPES,
                  on_frame: Callable[[int, int], None] | None = None) -> Iterator[tuple[float, object]]:
    """(stamp in Unix seconds, message) for every frame of ``types`` in the log.

    Args:
        path: the tlog.
        stats: filled in with what the scan found.
        types: the message types to decode (the others are checked and skipped).
        on_frame: called with the stamp (µs) and source sysid of every valid frame, decoded
            or not.
    """
    dec = _Decoder(types)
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
        self.codec = wire.new_codec(wire.GCS_SYSID, wire.GCS_COMPONENT)

    def send(self, msg, target_system: int | None = None) -> None:  # pragma: no cover - passive
        pass

    send_raw = send


@dataclass
class VehicleLog:
    """One vehicle as the replay saw it (times in seconds from the log's start)."""

    sysid: int
    mav_type: int
    autopilot: int
    first_s: float
    last_s: float
    frames: int = 0
    distance_m: float = 0.0
    modes: list[tuple[float, str]] = field(default_factory=list)
    arming: list[tuple[float, bool]] = field(default_factory=list)
    # 1 Hz track: (t_s, lat, lon, alt AMSL, alt rel, time_boot_ms)
    track: list[tuple[float, float, float, float, float, int]] = field(default_factory=list)
    # (t_s, lat, lon, alt rel, ppm, time_boot_ms)
    samples: list[tuple[float, float, float, float, float, int]] = field(default_factory=list)
    gaps: list[dict] = field(default_factory=list)
    statustexts: list[tuple[float, str]] = field(default_factory=list)
    home: tuple[float, float, float] | None = None
    _last_pos: tuple[float, float, float] | None = None
    _last_track_s: float = -math.inf
    _last_boot_ms: int = -1
    _unsorted: bool = False

    @property
    def duration_s(self) -> float:
        return self.last_s - self.first_s


@dataclass
class Reconstruction:
    """What a replay reconstructs (times in seconds from the log's first record).

    Attributes:
        start_unix_s, end_s: the log's first stamp and its length.
        frames: frames replayed (in the window); messages: those decoded.
        vehicles: by sysid, in order of discovery.
        commands: (t_s, source sysid, target sysid, type, command name, params) of every
            command sent to a vehicle (COMMAND_LONG/INT, SET_MODE), in order.
        targets: (t_s, target sysid, lat deg, lon deg, alt m, frame) of every guided target
            (SET_POSITION_TARGET_GLOBAL_INT).
        acks: (t_s, sysid, command name, result name).
        losses: (t_s, sysid) of every vehicle the fleet declared LOST.
        returns: (t_s, sysid) of every LOST vehicle whose heartbeat came back.
        gcs_sysids: the ground stations heard (HEARTBEAT of type GCS).
        duplicates: heartbeats refused as duplicate system ids.
    """

    start_unix_s: float | None = None
    end_s: float = 0.0
    frames: int = 0
    messages: int = 0
    vehicles: dict[int, VehicleLog] = field(default_factory=dict)
    commands: list[tuple] = field(default_factory=list)
    targets: list[tuple] = field(default_factory=list)
    acks: list[tuple] = field(default_factory=list)
    losses: list[tuple[float, int]] = field(default_factory=list)
    returns: list[tuple[float, int]] = field(default_factory=list)
    gcs_sysids: set[int] = field(default_factory=set)
    duplicates: int = 0
    window_s: tuple[float, float | None] = (0.0, None)


def _nearest(positions, boot_ms: int) -> tuple[float, float, float] | None:
    """:meth:`VehicleState.position_at` for positions in time order: the same answer (the
    first of equally near ones), searched back from the newest."""
    best = None
    best_d = math.inf
    for p in reversed(positions):
        d = abs(p[0] - boot_ms)
        if d <= best_d:
            best, best_d = p, d
        else:
            break
    return None if best is None else (best[1], best[2], best[3])


def _enum_name(enum: str, value: int) -> str:
    e = M.enums.get(enum, {}).get(value)
    return e.name if e is not None else str(value)


class Replay:
    """Feed messages through a passive :class:`Fleet` on a :class:`ReplayClock`.

    Args:
        stale_s, lost_s: the fleet's link thresholds (the live defaults).
        from_s, to_s: replay only records within this window (seconds from the log start).
        track_every_s: track decimation (the live runner records 1 Hz tracks).
    """

    def __init__(self, *, stale_s: float = wire.STALE_AFTER_S, lost_s: float = wire.LOST_AFTER_S,
                 from_s: float = 0.0, to_s: float | None = None, track_every_s: float = 1.0):
        self.clock = ReplayClock()
        self.fleet = Fleet(self.clock, stale_s=stale_s, lost_s=lost_s, passive=True)
        self.link = _ReplayLink("replay")
        self.fleet.add_link(self.link)
        self.rec = Reconstruction(window_s=(from_s, to_s))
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

    # ---------------------------------------------------------------- driving
    def feed_frame_time(self, stamp_us: int, sysid: int) -> None:
        """Count a valid frame from ``sysid`` (decoded or not) at its stamp."""
        t_unix = stamp_us * 1e-6
        if self._t_unix0 is None:
            self._t_unix0 = t_unix
            self.clock.t0_unix_s = t_unix
            self.rec.start_unix_s = t_unix
        t = t_unix - self._t_unix0
        if self.from_s <= t and (self.to_s is None or t <= self.to_s):
            self.rec.frames += 1
            self._last_t = max(self._last_t, t)
            lv = self.rec.vehicles.get(sysid)
            if lv is not None:
                lv.last_s = max(lv.last_s, t)
                lv.frames += 1

    def feed(self, t_unix: float, msg) -> None:
        """Replay one message recorded at ``t_unix``."""
        if self._t_unix0 is None:
            self._t_unix0 = t_unix
            self.clock.t0_unix_s = t_unix
            self.rec.start_unix_s = t_unix
        t = t_unix - self._t_unix0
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

    def finish(self) -> Reconstruction:
        """Close the replay at the last record's time; returns the reconstruction."""
        end = max(self.clock.t_s, self._last_t)
        self.clock.t_s = end
        self._advance_links()
        self.rec.end_s = end
        self.rec.duplicates = self.fleet.duplicates
        for v in self.rec.vehicles.values():
            for g in v.gaps:
                if g["end_s"] is None:
                    g["open"] = True
                    g["duration_s"] = end - g["start_s"]
        return self.rec

    def _advance_links(self) -> None:
        self.fleet.check_links()
        self._next_check_s = self.fleet._next_deadline_s()

    # ---------------------------------------------------------------- listeners
    def _on_discovered(self, v: VehicleState) -> None:
        now = self.clock.t_s
        mav_type, autopilot = self._pending_type
        self.rec.vehicles[v.sysid] = VehicleLog(v.sysid, mav_type, autopilot, now, now)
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

    def _on_vehicle_message(self, v: VehicleState, msg) -> None:
        lv = self.rec.vehicles.get(v.sysid)
        if lv is None:
            return
        now = self.clock.t_s
        mtype = msg.get_type()
        if mtype == "GLOBAL_POSITION_INT":
            if msg.lat == 0 and msg.lon == 0:
                return  # no fix yet
            lat, lon, alt, rel = v.lat_deg, v.lon_deg, v.alt_amsl_m, v.alt_rel_m
            last = lv._last_pos
            if last is not None:
                dn = (lat - last[0]) * 111_194.9
                de = (lon - last[1]) * 111_194.9 * math.cos(math.radians(lat))
                lv.distance_m += math.sqrt(dn * dn + de * de + (rel - last[2]) ** 2)
            lv._last_pos = (lat, lon, rel)
            if msg.time_boot_ms < lv._last_boot_ms:
                lv._unsorted = True  # a reboot: the nearest position needs the full search
            lv._last_boot_ms = msg.time_boot_ms
            if now - lv._last_track_s >= self.track_every_s:
                lv._last_track_s = now
                lv.track.append((now, lat, lon, alt, rel, msg.time_boot_ms))
        elif mtype == "NAMED_VALUE_FLOAT":
            if v.co2_boot_ms == msg.time_boot_ms and wire.co2_ppm(msg) is not None:
                # nearest time_boot_ms, as the live runner pairs them
                at = v.position_at(v.co2_boot_ms) if lv._unsorted else _nearest(v.positions,
                                                                                 v.co2_boot_ms)
                if at is None:
                    lat, lon, rel = v.lat_deg, v.lon_deg, v.alt_rel_m
                else:
                    lat, lon, rel = at
                lv.samples.append((now, lat, lon, rel, v.co2_ppm, v.co2_boot_ms))
        elif mtype == "HEARTBEAT":
            name = mode_string_v10(msg)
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
            self.rec.acks.append((now, v.sysid, _enum_name("MAV_CMD", msg.command),
                                  _enum_name("MAV_RESULT", msg.result)))

    def _on_command(self, now: float, mtype: str, msg) -> None:
        src = msg.get_srcSystem()
        if mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            self.rec.targets.append((now, msg.target_system, msg.lat_int * 1e-7, msg.lon_int * 1e-7,
                                     float(msg.alt), msg.coordinate_frame))
        elif mtype == "SET_MODE":
            self.rec.commands.append((now, src, msg.target_system, mtype, "SET_MODE",
                                      (msg.base_mode, msg.custom_mode)))
        elif mtype == "COMMAND_LONG":
            self.rec.commands.append((now, src, msg.target_system, mtype,
                                      _enum_name("MAV_CMD", msg.command),
                                      (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                                       msg.param6, msg.param7)))
        else:
            self.rec.commands.append((now, src, msg.target_system, mtype,
                                      _enum_name("MAV_CMD", msg.command),
                                      (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y,
                                       msg.z)))


def replay_file(path: str | Path, *, from_s: float = 0.0, to_s: float | None = None,
                full_decode: bool = False, stale_s: float = wire.STALE_AFTER_S,
                lost_s: float = wire.LOST_AFTER_S) -> tuple[Reconstruction, ScanStats]:
    """Replay a whole tlog; returns the reconstruction and what the scan found.

    Args:
        path: the tlog.
        from_s, to_s: the window, seconds from the log's first record.
        full_decode: read with pymavlink's own reader (every message decoded) instead of the
            fast path; the reconstruction is the same (slower, for checking).
        stale_s, lost_s: link thresholds.

    Raises:
        OSError: the file cannot be read.
    """
    r = Replay(stale_s=stale_s, lost_s=lost_s, from_s=from_s, to_s=to_s)
    stats = ScanStats()
    feed = r.feed
    if full_decode:
        for t, m in full_messages(path):
            r.feed_frame_time(round(t * 1e6), m.get_srcSystem())
            feed(t, m)
        stats.bytes_total = os.path.getsize(path)
        stats.frames = r.rec.frames
    else:
        for t, m in fast_messages(path, stats, on_frame=r.feed_frame_time):
            feed(t, m)
    return r.finish(), stats


# --------------------------------------------------------------------------- heir moves


def _distinct_targets(rec: Reconstruction) -> dict[int, list[tuple[float, float, float, float]]]:
    """Per vehicle, each guided target when it changed: (t_s, lat, lon, alt)."""
    out: dict[int, list[tuple[float, float, float, float]]] = {}
    for t, sysid, lat, lon, alt, _frame in rec.targets:
        seq = out.setdefault(sysid, [])
        if not seq or (abs(seq[-1][1] - lat) > 2e-7 or abs(seq[-1][2] - lon) > 2e-7
                       or abs(seq[-1][3] - alt) > 0.05):
            seq.append((t, lat, lon, alt))
    return out


def _m_between(a: tuple[float, float], b: tuple[float, float]) -> float:
    dn = (a[0] - b[0]) * 111_194.9
    de = (a[1] - b[1]) * 111_194.9 * math.cos(math.radians(a[0]))
    return math.hypot(dn, de)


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
    targets = _distinct_targets(rec)
    moves: list[dict] = []
    for sysid, seq in targets.items():
        i = 1
        while i < len(seq):
            t, lat, lon, alt = seq[i]
            prev = seq[i - 1]
            loss = [x for x in losses if x[0] <= t and t - x[0] <= window_s and x[1] != sysid]
            if not (alt < prev[3] - min_drop_m and _m_between((lat, lon), prev[1:3]) < arrive_m and loss):
                i += 1
                continue
            low = alt
            j = i + 1
            while j < len(seq) and abs(seq[j][3] - low) <= 0.05:
                j += 1
            if j >= len(seq) or seq[j][3] <= low + min_drop_m or j == i + 1:
                i += 1
                continue
            climb = seq[j]
            route = [(prev[1], prev[2], prev[3])] + [(s[1], s[2], s[3]) for s in seq[i:j + 1]]
            path_m = sum(_m_between(a[:2], b[:2]) + abs(a[2] - b[2]) for a, b in itertools.pairwise(route))
            nxt = seq[j + 1][0] if j + 1 < len(seq) else None
            arrived = None
            v = rec.vehicles.get(sysid)
            if v is not None:
                for tp in v.track:
                    if tp[0] >= climb[0] and (nxt is None or tp[0] <= nxt) and (
                            _m_between(tp[1:3], climb[1:3]) <= arrive_m and abs(tp[4] - climb[3]) <= arrive_m):
                        arrived = tp[0]
                        break
            if arrived is None:
                arrived = nxt
            moves.append({"sysid": sysid, "loss": {"t_s": loss[-1][0], "sysid": loss[-1][1]},
                          "descend_s": t, "transit_s": seq[i + 1][0], "climb_s": climb[0],
                          "arrived_s": arrived, "low_alt_m": low, "alt_m": climb[3],
                          "from": {"lat_deg": prev[1], "lon_deg": prev[2]},
                          "to": {"lat_deg": climb[1], "lon_deg": climb[2]}, "path_m": path_m})
            i = j + 1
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

    Returns:
        the number of frames sent.

    Raises:
        OSError: the file cannot be read or the socket not opened.
    """
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    sent = 0
    first_us: int | None = None
    wall0 = 0.0
    t_first_sent: float | None = None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for stamp_us, _msgid, frame in scan_tlog(path, stats):
            if first_us is None:
                first_us = stamp_us
            t = (stamp_us - first_us) * 1e-6
            if t < from_s:
                continue
            if to_s is not None and t > to_s:
                break
            if t_first_sent is None:
                t_first_sent = t
                wall0 = monotonic()
            due = wall0 + (t - t_first_sent) / speed
            delay = due - monotonic()
            if delay > 0.0005:
                sleep(delay)
            sock.sendto(frame, (host, port))
            sent += 1
    return sent
