"""The PP Systems SBA-5 CO2 analyser, sans-IO: its record stream and its state.

Theory of operation
-------------------
The SBA-5 talks ASCII at 19200 baud 8N1. As the Dragonfly drone software drives it
(``co2publisher.py``), the host sends ``!`` (measurement display off), ``C2\\r`` (two
decimals), ``P1\\r`` (pump on), ``A2\\r`` (auto-zero every 2 minutes while it settles) and
``Z`` (zero now), then polls with ``M`` about ten times a second, except while the analyser
is zeroing or warming up, when it reports by itself. It answers one record a line:

* ``M 50885 48094 500.96 55.0 0.0 0.0 829 55.0 55.0 00``: a measurement, the fourth
  field CO2 in ppm and the last the status (0 no error, 1 low count, 2 too cold, 3 too hot,
  4 low alarm, 5 high humidity, 6 low voltage); a 9-field form without the two IRGA
  temperatures also exists;
* ``Z,22 of 25``: zeroing, step 22 of 25;
* ``W,43.1``: warming up, IRGA at 43.1 C.

:class:`RecordParser` splits bytes into lines and lines into records; a line that is none
of these is a :class:`Garbage` record (counted, never raised). :class:`Sba5Machine` follows
the analyser's state (:class:`~locus_mavlink.co2.SensorState`) from the records and from
time, and says what to write to it: the start-up commands on every (re)connect, ``A120\\r``
once two zero cycles have ended (Dragonfly's schedule: every 2 minutes at first, then
every 2 hours), and the ``M`` polls. Nothing here opens a port or reads a clock: bytes and
``now_s`` go in, records, states and bytes to write come out.

States: NO_SENSOR until a connection and a first record; READY while measurements with
status 0 arrive; WARMING on ``W`` records; ZEROING on ``Z`` records until the last step;
FAULT on a measurement with a non-zero status; NO_SENSOR again when the port closes or
nothing valid has been heard for :attr:`Sba5Machine.silence_s`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from locus_mavlink.co2 import SensorState

__all__ = [
    "BAUD",
    "STATUS_NAMES",
    "Garbage",
    "Measurement",
    "RecordParser",
    "Sba5Machine",
    "Warming",
    "Zeroing",
    "parse_line",
    "startup_commands",
]

BAUD = 19200
"""The SBA-5's serial speed (8 data bits, no parity, one stop bit)."""

STATUS_NAMES = {
    0: "no error",
    1: "low count",
    2: "too cold",
    3: "too hot",
    4: "low alarm",
    5: "high humidity",
    6: "low voltage",
}
"""The SBA-5 status codes (the last field of an ``M`` record), as Dragonfly names them."""

MAX_LINE = 256
"""A line longer than this without an end is garbage (a sensor talking at the wrong speed
sends bytes that never make a line): it is cut and counted."""


@dataclass(frozen=True, slots=True)
class Measurement:
    """An ``M`` record. ``co2_ppm`` is CO2 in ppm, ``status`` the SBA-5 status code,
    ``irga_temp_c`` the average IRGA temperature, ``pressure_mbar`` the cell pressure."""

    co2_ppm: float
    status: int
    irga_temp_c: float
    pressure_mbar: int


@dataclass(frozen=True, slots=True)
class Zeroing:
    """A ``Z,i of n`` record: zeroing step ``index`` of ``count``."""

    index: int
    count: int


@dataclass(frozen=True, slots=True)
class Warming:
    """A ``W,t`` record: warming up, IRGA at ``temp_c`` degrees C."""

    temp_c: float


@dataclass(frozen=True, slots=True)
class Garbage:
    """A line that is no SBA-5 record (kept, cut to 80 characters, for the log)."""

    line: str


Record = Measurement | Zeroing | Warming | Garbage


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def parse_line(line: str) -> Record | None:
    """One SBA-5 line (without its end) to a record; None for an empty line."""
    text = line.strip()
    if not text:
        return None
    fields = text.replace(",", " ").split()
    if not fields:  # commas alone
        return Garbage(text[:80])
    try:
        if fields[0] == "M" and len(fields) in (9, 11):
            status = int(fields[-1])
            if not 0 <= status <= 99:
                raise ValueError(fields[-1])
            return Measurement(co2_ppm=_finite(fields[3]), status=status,
                               irga_temp_c=_finite(fields[4]), pressure_mbar=int(fields[7]))
        if fields[0] == "Z" and len(fields) == 4 and fields[2] == "of":
            index, count = int(fields[1]), int(fields[3])
            if 0 <= index <= count and count > 0:
                return Zeroing(index=index, count=count)
        if fields[0] == "W" and len(fields) == 2:
            return Warming(temp_c=_finite(fields[1]))
    except ValueError:
        pass
    return Garbage(text[:80])


class RecordParser:
    """Bytes from the serial port to records, one a line (``\\r``, ``\\n`` or both end a line).

    Attributes:
        garbage: lines that were no record so far (including over-long ones and bytes that
            are not ASCII).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage = 0

    def feed(self, data: bytes) -> list[Record]:
        """The records completed by ``data`` (a partial line is kept for the next feed)."""
        self._buf += data
        out: list[Record] = []
        while True:
            ends = [i for i in (self._buf.find(b"\r"), self._buf.find(b"\n")) if i >= 0]
            if not ends:
                if len(self._buf) > MAX_LINE:
                    self.garbage += 1
                    out.append(Garbage(self._buf[:80].decode("ascii", "replace")))
                    self._buf.clear()
                break
            end = min(ends)
            raw = bytes(self._buf[:end])
            del self._buf[:end + 1]
            if len(raw) > MAX_LINE:
                record: Record | None = Garbage(raw[:80].decode("ascii", "replace"))
            else:
                try:
                    record = parse_line(raw.decode("ascii"))
                except UnicodeDecodeError:
                    record = Garbage(raw[:80].decode("ascii", "replace"))
            if record is None:
                continue
            if isinstance(record, Garbage):
                self.garbage += 1
            out.append(record)
        return out

    def reset(self) -> None:
        """Forget a partial line (after the port closed)."""
        self._buf.clear()


def startup_commands() -> bytes:
    """What the host writes on every connect: display off, 2 decimals, pump on, auto-zero
    every 2 minutes, zero now (Dragonfly's sequence)."""
    return b"!" + b"C2\r" + b"P1\r" + b"A2\r" + b"Z"


SETTLED_ZERO_COMMAND = b"A120\r"
"""Auto-zero every 120 minutes, sent once the first two zero cycles have ended."""
POLL = b"M"


class Sba5Machine:
    """The SBA-5's state as seen from the host, and what the host should write to it.

    Args:
        poll_s: interval between ``M`` polls, seconds (Dragonfly: 0.1).
        silence_s: no valid record for this long means NO_SENSOR (the port may still be
            open: a sensor powered off behind a USB-serial adapter, or a broken cable).
        initial_zero_cycles: zero cycles after which the auto-zero interval becomes 120
            minutes.

    Attributes:
        state: the current :class:`SensorState`.
        detail: words for the current state ("43.1 C", "step 22 of 25", "status 3: too hot").
        last_ppm: the last valid reading, ppm (None before one).
        zero_cycles: zero cycles ended since the last connect.
    """

    def __init__(self, *, poll_s: float = 0.1, silence_s: float = 3.0, initial_zero_cycles: int = 2) -> None:
        self.poll_s = poll_s
        self.silence_s = silence_s
        self.initial_zero_cycles = initial_zero_cycles
        self.state = SensorState.NO_SENSOR
        self.detail = "not connected"
        self.last_ppm: float | None = None
        self.zero_cycles = 0
        self.connected = False
        self._last_valid_s = -math.inf
        self._next_poll_s = -math.inf
        self._connected_s = -math.inf

    # --- events ---------------------------------------------------------------------------

    def connect(self, now_s: float) -> bytes:
        """The port opened: returns the start-up commands to write."""
        self.connected = True
        self.zero_cycles = 0
        self._connected_s = now_s
        self._last_valid_s = -math.inf
        self._next_poll_s = now_s
        self._set(SensorState.NO_SENSOR, "connected, no answer yet")
        return startup_commands()

    def disconnect(self, reason: str = "port closed") -> None:
        """The port closed (unplugged, error)."""
        self.connected = False
        self._set(SensorState.NO_SENSOR, reason)

    def record(self, rec: Record, now_s: float) -> tuple[float | None, bytes]:
        """A record arrived. Returns (the valid CO2 reading it carries in ppm or None, bytes
        to write)."""
        out = b""
        ppm = None
        if isinstance(rec, Garbage):
            return None, out
        self._last_valid_s = now_s
        if isinstance(rec, Measurement):
            if rec.status == 0:
                if self.state == SensorState.ZEROING:
                    out += self._zero_ended()
                self._set(SensorState.READY, "")
                self.last_ppm = rec.co2_ppm
                ppm = rec.co2_ppm
            else:
                name = STATUS_NAMES.get(rec.status, "unknown status")
                self._set(SensorState.FAULT, f"status {rec.status}: {name}")
        elif isinstance(rec, Zeroing):
            if rec.index >= rec.count:
                out += self._zero_ended()
                self._set(SensorState.READY, "")
            else:
                self._set(SensorState.ZEROING, f"step {rec.index} of {rec.count}")
        elif isinstance(rec, Warming):
            self._set(SensorState.WARMING, f"{rec.temp_c:.1f} C")
        return ppm, out

    def tick(self, now_s: float) -> bytes:
        """Time passed: returns what to write now (an ``M`` poll when one is due) and notes
        a silent sensor."""
        if not self.connected:
            return b""
        out = b""
        silent_since = max(self._last_valid_s, self._connected_s)
        if now_s - silent_since >= self.silence_s:
            detail = f"no answer for {self.silence_s:g} s"
            if self.state != SensorState.NO_SENSOR or self.detail != detail:
                self._set(SensorState.NO_SENSOR, detail)
                # a sensor power-cycled behind its USB adapter keeps the port open but
                # forgets its set-up: send it again (a sensor that was only slow pays one zero cycle)
                out += startup_commands()
        if self.state in (SensorState.ZEROING, SensorState.WARMING):
            return out  # the analyser reports by itself; Dragonfly does not poll then
        if now_s >= self._next_poll_s:
            self._next_poll_s = now_s + self.poll_s
            out += POLL
        return out

    # --- inside ---------------------------------------------------------------------------

    def _zero_ended(self) -> bytes:
        self.zero_cycles += 1
        return SETTLED_ZERO_COMMAND if self.zero_cycles == self.initial_zero_cycles else b""

    def _set(self, state: SensorState, detail: str) -> None:
        self.state = state
        self.detail = detail
