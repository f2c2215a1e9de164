"""The emulator's simulated time, shared with the process that started it.

The emulator (``locus sim --clock-fd FD``) writes its simulated time and the
``time.monotonic()`` at which it held into a small shared file after every tick; the
ground station of ``locus fly --sim`` reads it to run its own vehicle clock at the pace the
emulator really keeps (:class:`gcs.clock.FollowingClock`). ``time.monotonic()`` is the
system's monotonic clock, the same in both processes.

Layout (24 bytes, little-endian): ``uint64 seq, float64 sim_s, float64 mono_s``. The writer
makes ``seq`` odd while it writes and even when done (a sequence lock); a reader retries a
sample it saw being written. Standard library only: no sockets, no threads.
"""

from __future__ import annotations

import mmap
import os
import struct
import tempfile

__all__ = ["ClockFileError", "ClockPublisher", "ClockReader", "SIZE", "new_clock_file", "open_clock_file"]

_LAYOUT = struct.Struct("<Qdd")
SIZE = _LAYOUT.size
_SEQ = struct.Struct("<Q")
_DATA = struct.Struct("<dd")


def new_clock_file() -> int:
    """An anonymous shared file for one clock (a file descriptor the child can inherit)."""
    fh = tempfile.TemporaryFile()  # noqa: SIM115 - closed below, once its fd is duplicated
    fd = os.dup(fh.fileno())
    fh.close()
    os.ftruncate(fd, SIZE)
    return fd


class ClockFileError(Exception):
    """A named clock file that cannot be used; the message says why."""


def open_clock_file(path: str, *, create: bool) -> int:
    """A named clock file, for an emulator started on its own (``locus sim --clock-file``)
    and the ground station that follows it (``locus fly --connect ... --sim-clock``).

    ``create``: the emulator's side: a new file, or one that is already a clock file (a
    previous run's); any other file is refused, never overwritten. Otherwise the ground
    station's side: the file must exist and be a clock file. Returns a file descriptor.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise ClockFileError(f"{path}: {exc.strerror or exc}") from None
    if st is not None and not (os.path.isfile(path) and st.st_size == SIZE and _looks_like_clock(path)):
        raise ClockFileError(f"{path} exists and is not a clock file ({SIZE} bytes); not touching it")
    if st is None and not create:
        raise ClockFileError(f"{path}: no such clock file (start `locus sim --clock-file {path}` first)")
    try:
        fd = os.open(path, (os.O_RDWR | os.O_CREAT) if create else os.O_RDONLY, 0o644)
    except OSError as exc:
        raise ClockFileError(f"{path}: {exc.strerror or exc}") from None
    if create and st is None:
        os.ftruncate(fd, SIZE)
    return fd


def _looks_like_clock(path: str) -> bool:
    """What a clock file can hold: all zeros (new), or a sequence number a run could reach
    with times that are finite and not negative."""
    import math

    try:
        with open(path, "rb") as fh:
            seq, sim_s, mono_s = _LAYOUT.unpack(fh.read(SIZE))
    except (OSError, struct.error):
        return False
    return seq < 2**48 and all(math.isfinite(x) and x >= 0.0 for x in (sim_s, mono_s))


class ClockPublisher:
    """Writes samples into the shared file ``fd`` (the emulator's side)."""

    def __init__(self, fd: int):
        if os.fstat(fd).st_size < SIZE:
            os.ftruncate(fd, SIZE)
        self._map = mmap.mmap(fd, SIZE)
        self._seq = _SEQ.unpack_from(self._map, 0)[0] & ~1

    def publish(self, sim_s: float, mono_s: float) -> None:
        self._seq += 1
        _SEQ.pack_into(self._map, 0, self._seq)  # odd: being written
        _DATA.pack_into(self._map, _SEQ.size, sim_s, mono_s)
        self._seq += 1
        _SEQ.pack_into(self._map, 0, self._seq)  # even: complete

    def close(self) -> None:
        self._map.close()


class ClockReader:
    """Reads samples from the shared file ``fd`` (the ground station's side)."""

    def __init__(self, fd: int):
        self._map = mmap.mmap(fd, SIZE, access=mmap.ACCESS_READ)
        self._good: tuple[float, float] | None = None

    def __call__(self) -> tuple[float, float] | None:
        """The newest complete sample ``(sim_s, mono_s)``, or None before the first."""
        for _ in range(4):
            seq, sim_s, mono_s = _LAYOUT.unpack_from(self._map, 0)
            if seq & 1 == 0 and _SEQ.unpack_from(self._map, 0)[0] == seq:
                if seq:
                    self._good = (sim_s, mono_s)
                break
        return self._good

    def close(self) -> None:
        self._map.close()
