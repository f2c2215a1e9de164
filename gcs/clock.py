"""The ground station's one injected clock.

Every timeout in the ground station (heartbeat loss, command acknowledgement, arrival) is
measured on a :class:`Clock`. Real vehicles use :class:`WallClock`; an emulated swarm at
speed-up S uses :class:`ScaledClock` with the same S, so a 5 s heartbeat timeout is five
*simulated* seconds whatever the speed-up. ``sleep`` sleeps for simulated seconds.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol

__all__ = ["Clock", "ScaledClock", "WallClock"]


class Clock(Protocol):
    """Seconds since the clock started, and a sleep in the same seconds."""

    speedup: float

    def now(self) -> float: ...

    def unix_s(self) -> float: ...

    async def sleep(self, seconds: float) -> None: ...


class ScaledClock:
    """Clock time = wall time x ``speedup`` since start (1 = real time).

    Args:
        speedup: clock seconds per wall second (> 0).
        start_unix_s: the Unix time the clock reads at start (for tlog stamps);
            default the wall time at start.
    """

    def __init__(self, speedup: float = 1.0, *, start_unix_s: float | None = None):
        if not speedup > 0:
            raise ValueError(f"speed-up must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self._mono0 = time.monotonic()
        self._unix0 = time.time() if start_unix_s is None else start_unix_s

    def now(self) -> float:
        return (time.monotonic() - self._mono0) * self.speedup

    def unix_s(self) -> float:
        """Unix time on this clock: start time plus clock seconds (simulated at speed-up)."""
        return self._unix0 + self.now()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds) / self.speedup)


class WallClock(ScaledClock):
    """Real time."""

    def __init__(self) -> None:
        super().__init__(1.0)
