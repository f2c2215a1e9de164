"""Telemetry logs in the standard ``.tlog`` format.

A tlog is a sequence of records, each an 8-byte big-endian count of microseconds since the
Unix epoch followed by one raw MAVLink frame. pymavlink (``mavutil.mavlink_connection``),
MAVProxy and QGroundControl read it. :class:`TlogWriter` appends frames and flushes at
least once a second, so a ground station that is killed loses at most the last second.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

__all__ = ["TlogWriter"]

_STAMP = struct.Struct(">Q")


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
        """Record one frame with its time stamp (``unix_s``, on the ground station's clock)."""
        self._fh.write(_STAMP.pack(int(unix_s * 1e6)))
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

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
