"""Where one tlog holds several recordings: the boundaries between its segments.

Theory of operation
-------------------
A tlog is one recording when its record stamps run forward without a long silence and
every vehicle's own clock (``time_boot_ms``) runs forward. ``cat a.tlog b.tlog``, a
recorder restarted, a wall clock stepped back or a vehicle rebooted breaks that, and
replaying the whole as one flight merges two: samples and distances double, a vehicle's
CO2 readings pair with positions of the other flight. So the replay cuts the log into
*segments* and reconstructs each on its own. A new segment starts at a valid frame

* whose stamp is more than :data:`BACK_TOLERANCE_S` (1 s) *before* the latest stamp of the
  segment so far. Smaller steps back stay in the segment (the replay clock never goes
  back for them): frames of two links written by two threads, or a wall clock slewed by
  NTP, are out of order by milliseconds, not seconds;
* whose stamp is more than :data:`GAP_S` (300 s) *after* it. Our ground station records
  its own 1 Hz heartbeat and the vehicles stream positions at several Hz, so a live
  recording is never a second without a frame; ArduPilot's GCS failsafe and our LOST
  state come after 5 s. Five minutes without a single frame means the recorder had
  stopped: what follows is another session. The gap is long because it is needed only
  where nothing else tells (a vehicle that rebooted in between is cut by its clock, a
  file joined to an older one by time going back), and a forward jump alone doubles
  nothing: merged, it reads as a long loss of every link. And our sped-up recordings
  before December 2026 stamped frames on the simulated clock: at speed-up 20 a ground
  station stalled for 3 s by a busy machine left a 60 s hole, which must not cut a flight
  in two (tlogs are now stamped with the wall clock; the cuts are on the stamps);
* a telemetry frame carrying the vehicle's clock (:data:`CLOCKED`: GLOBAL_POSITION_INT,
  NAMED_VALUE_FLOAT, ATTITUDE, LOCAL_POSITION_NED) whose ``time_boot_ms`` is more than
  :data:`BOOT_BACK_TOLERANCE_MS` (10 s) below the latest of that component (sysid and
  component id: a companion computer has its own clock) in the segment: it rebooted, or
  the log was joined to another. A reboot sets the clock back by the vehicle's whole
  uptime, and a copter cannot fly within 10 s of boot (EKF and GPS first). Less is not a
  reboot: a link reorders frames by a fraction of a second (the emulator's reorder fault
  holds a frame back 0.05 to 0.25 s), and ArduPilot SITL's clock steps back by up to
  1.4 s within one message type (UAVLogViewer's vtol.tlog). Such a cut falls on the
  first frame with the new clock; the frames just before it that carry no clock (the
  rebooted vehicle's first heartbeats) stay with the segment before.

:class:`Segmenter` applies these rules to a stream of frames, either a whole
:class:`~gcs.tlog.FrameBatch` at a time (vectorised, :meth:`Segmenter.split`) or one
frame at a time (:meth:`Segmenter.frame`, for pymavlink's reader); both give the same
boundaries. It is pure: it reads stamps and payloads and returns where to cut.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gcs.tlog import MAGIC_V2, FrameBatch
from locus_mavlink.codec import mavlink as M

__all__ = ["BACK_TOLERANCE_S", "BOOT_BACK_TOLERANCE_MS", "CLOCKED", "GAP_S", "Boundary", "Segmenter",
           "boot_ms_of", "frame_fields"]

BACK_TOLERANCE_S = 1.0
GAP_S = 300.0
BOOT_BACK_TOLERANCE_MS = 10_000
#: Vehicle telemetry whose first field on the wire is ``time_boot_ms`` (uint32).
CLOCKED = frozenset({M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
                     M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED})
_CLOCKED_IDS = np.array(sorted(CLOCKED), dtype=np.int64)
_NONE = -(2**62)


@dataclass(frozen=True)
class Boundary:
    """Where a new segment starts.

    Attributes:
        frame: the index of its first valid frame in the log (0-based, file order).
        stamp_us: that frame's stamp (µs since the Unix epoch).
        reason: why, for the operator ("the time stamp goes back 466.6 s").
    """

    frame: int
    stamp_us: int
    reason: str

    def as_dict(self) -> dict:
        return {"first_frame": self.frame, "start_unix_s": self.stamp_us * 1e-6,
                "reason": self.reason}


def boot_ms_of(buf: bytes | np.ndarray, starts: np.ndarray) -> np.ndarray:
    """``time_boot_ms`` of :data:`CLOCKED` frames starting at ``starts`` in ``buf``.

    It is the payload's first field (uint32, little-endian); MAVLink 2 trims trailing zero
    bytes of a payload, so the missing ones are zeros.
    """
    data = np.frombuffer(buf, dtype=np.uint8) if not isinstance(buf, np.ndarray) else buf
    starts = np.asarray(starts, dtype=np.int64)
    header = np.where(data[starts] == MAGIC_V2, 10, 6)
    length = data[starts + 1].astype(np.int64)
    out = np.zeros(len(starts), dtype=np.int64)
    for k in range(4):
        present = length > k
        idx = np.where(present, starts + header + k, 0)
        out |= np.where(present, data[idx].astype(np.int64), 0) << (8 * k)
    return out


def frame_fields(frame: bytes, msgid: int) -> tuple[int, int, int | None]:
    """``(sysid, compid, time_boot_ms or None)`` of one frame, for :meth:`Segmenter.frame`."""
    v2 = frame[0] == MAGIC_V2
    sysid, compid = (frame[5], frame[6]) if v2 else (frame[3], frame[4])
    if msgid not in CLOCKED:
        return sysid, compid, None
    header = 10 if v2 else 6
    payload = bytes(frame[header:header + min(4, frame[1])])
    return sysid, compid, int.from_bytes(payload.ljust(4, b"\0"), "little")


class Segmenter:
    """Cut a stream of frames into segments (see the module docstring).

    Args:
        back_tolerance_s, gap_s, boot_back_tolerance_ms: the rules' thresholds.

    Attributes:
        boundaries: every segment start after the first, in order.
        frames: frames seen so far.
    """

    def __init__(self, *, back_tolerance_s: float = BACK_TOLERANCE_S, gap_s: float = GAP_S,
                 boot_back_tolerance_ms: int = BOOT_BACK_TOLERANCE_MS):
        self.back_us = round(back_tolerance_s * 1e6)
        self.gap_us = round(gap_s * 1e6)
        self.boot_back_ms = int(boot_back_tolerance_ms)
        self.boundaries: list[Boundary] = []
        self.frames = 0
        self._max_us: int | None = None
        self._boot: dict[int, int] = {}

    def _reason_time(self, stamp_us: int) -> str | None:
        if self._max_us is None:
            return None
        if stamp_us < self._max_us - self.back_us:
            return f"the time stamp goes back {(self._max_us - stamp_us) * 1e-6:.1f} s"
        if stamp_us > self._max_us + self.gap_us:
            return f"the time stamp jumps {(stamp_us - self._max_us) * 1e-6:.1f} s forward"
        return None

    def _reason_boot(self, key: int, boot_ms: int) -> str | None:
        last = self._boot.get(key)
        if last is not None and boot_ms < last - self.boot_back_ms:
            return (f"vehicle {key >> 8}'s time_boot_ms goes back {(last - boot_ms) / 1000:.1f} s "
                    "(a reboot, or another flight)")
        return None

    def _cut(self, frame: int, stamp_us: int, reason: str) -> Boundary:
        self._max_us = None
        self._boot = {}
        b = Boundary(frame, stamp_us, reason)
        self.boundaries.append(b)
        return b

    # ------------------------------------------------------------------ one by one
    def frame(self, stamp_us: int, sysid: int, compid: int, msgid: int,
              boot_ms: int | None = None) -> Boundary | None:
        """Take the next frame; returns the boundary it starts, if any.

        ``boot_ms`` (its ``time_boot_ms``) is read only for the :data:`CLOCKED` types.
        """
        index = self.frames
        self.frames += 1
        clocked = msgid in CLOCKED and boot_ms is not None
        key = (sysid << 8) | compid
        reason = self._reason_time(stamp_us)
        if reason is None and clocked:
            reason = self._reason_boot(key, boot_ms)
        cut = self._cut(index, stamp_us, reason) if reason is not None else None
        self._max_us = stamp_us if self._max_us is None else max(self._max_us, stamp_us)
        if clocked:
            self._boot[key] = max(self._boot.get(key, _NONE), boot_ms)
        return cut

    # ------------------------------------------------------------------ a batch at a time
    def split(self, batch: FrameBatch) -> list[tuple[int, int, Boundary | None]]:
        """Pieces ``(lo, hi, boundary)`` of ``batch``'s frames, in order, covering it all.

        ``boundary`` is set when the piece starts a new segment (else it continues the
        segment of the piece before, or of the batch before).
        """
        n = len(batch)
        if not n:
            return []
        stamps = np.frombuffer(batch.stamps, dtype=np.int64)
        msgids = np.frombuffer(batch.msgids, dtype=np.int64)
        starts = np.frombuffer(batch.starts, dtype=np.int64)
        data = np.frombuffer(batch.buf, dtype=np.uint8)
        pos = np.flatnonzero(np.isin(msgids, _CLOCKED_IDS))
        v2 = data[starts[pos]] == MAGIC_V2
        sysids = np.where(v2, data[starts[pos] + 5], data[starts[pos] + 3]).astype(np.int64)
        compids = np.where(v2, data[starts[pos] + 6], data[starts[pos] + 4]).astype(np.int64)
        pos_sys = (sysids << 8) | compids  # the clock's owner: sysid and component
        pos_boot = boot_ms_of(data, starts[pos])
        pieces: list[tuple[int, int, Boundary | None]] = []
        lo, pending = 0, None
        while lo < n:
            s = stamps[lo:]
            carry = int(s[0]) if self._max_us is None else self._max_us
            prev = np.maximum.accumulate(np.concatenate(([carry], s[:-1])))
            np.maximum(prev, carry, out=prev)
            bad = (s < prev - self.back_us) | (s > prev + self.gap_us)
            first = int(np.argmax(bad)) if bad.any() else n - lo
            # reboots among the positions before the first time cut
            k0 = int(np.searchsorted(pos, lo))
            k1 = int(np.searchsorted(pos, lo + first))
            boot_cut = n - lo
            for sid in np.unique(pos_sys[k0:k1]).tolist():
                mine = k0 + np.flatnonzero(pos_sys[k0:k1] == sid)
                b = pos_boot[mine]
                before = np.maximum.accumulate(
                    np.concatenate(([self._boot.get(sid, _NONE)], b[:-1])))
                back = np.flatnonzero(b < before - self.boot_back_ms)
                if len(back):
                    boot_cut = min(boot_cut, int(pos[mine[back[0]]]) - lo)
            cut_at = min(first, boot_cut)
            hi = lo + cut_at
            if hi > lo:
                # what the segment has seen up to the cut (or the batch's end)
                self._max_us = max(carry, int(stamps[lo:hi].max()))
                kk = int(np.searchsorted(pos, hi))
                for sid in np.unique(pos_sys[k0:kk]).tolist():
                    mine = k0 + np.flatnonzero(pos_sys[k0:kk] == sid)
                    self._boot[sid] = max(self._boot.get(sid, _NONE), int(pos_boot[mine].max()))
                pieces.append((lo, hi, pending))
                pending = None
            if hi >= n:
                break
            stamp = int(stamps[hi])
            if cut_at == first:
                reason = self._reason_time(stamp)
            else:
                k = int(np.searchsorted(pos, hi))
                reason = self._reason_boot(int(pos_sys[k]), int(pos_boot[k]))
            pending = self._cut(self.frames + hi, stamp, reason)
            # the first frame of the new segment: its stamp and position start the carries
            self._max_us = stamp
            k = int(np.searchsorted(pos, hi))
            if k < len(pos) and pos[k] == hi:
                self._boot[int(pos_sys[k])] = int(pos_boot[k])
            pieces.append((hi, hi + 1, pending))
            pending = None
            lo = hi + 1
        self.frames += n
        return pieces
