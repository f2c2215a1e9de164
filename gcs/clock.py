"""The ground station's one injected clock.

Every timeout in the ground station that measures the *vehicles* (heartbeat loss, command
acknowledgement, arrival) is measured on a :class:`Clock`. Real vehicles use
:class:`WallClock`; an emulator started separately at speed-up S uses :class:`ScaledClock`
with the same S, so a 5 s heartbeat timeout is five *simulated* seconds whatever the
speed-up. The built-in emulator of ``locus fly --sim`` publishes its own simulated time,
and the ground station follows it with :class:`FollowingClock`: when a busy machine makes
the emulator fall behind its requested rate, the ground station's clock falls behind with
it, so a starved emulator never makes a healthy vehicle look lost.

What depends on how fast this computer is (starting a process, the first heartbeat) is
*machine time*, real seconds from ``time.monotonic()``, and is never measured here.

``sleep`` and :func:`wait_future` wait for clock seconds: on a clock that can slow down or
stop they wake, look at the clock again and wait for what is left.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Protocol

__all__ = ["Clock", "FollowingClock", "ScaledClock", "WallClock", "wait_future"]

_MIN_WAIT_WALL_S = 0.002  # shortest wall wait while a following clock is behind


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


class FollowingClock:
    """The simulated time of an emulator that publishes it (``locus sim --clock-fd``).

    ``read()`` returns the emulator's last published sample ``(sim_s, mono_s)``: its
    simulated time and the ``time.monotonic()`` at which it held (or None before the first).
    Between samples the clock runs on at ``speedup``, but never more than ``max_lead_s``
    ahead of the last sample: an emulator that is not running (starved by a busy machine)
    stops this clock too, after at most ``max_lead_s``. It never goes backwards.

    Args:
        speedup: the emulator's requested simulated seconds per wall second.
        read: the sample source.
        max_lead_s: clock seconds the estimate may run ahead of the last sample; at least
            the emulator's own catch-up allowance, so that a healthy emulator never has to
            wait for it.
        start_unix_s: Unix time at clock 0 (tlog stamps); default now.
    """

    def __init__(self, speedup: float, read: Callable[[], tuple[float, float] | None], *,
                 max_lead_s: float = 0.5, start_unix_s: float | None = None):
        if not speedup > 0:
            raise ValueError(f"speed-up must be > 0, got {speedup}")
        if not max_lead_s > 0:
            raise ValueError(f"max_lead_s must be > 0, got {max_lead_s}")
        self.speedup = float(speedup)
        self.max_lead_s = float(max_lead_s)
        self._read = read
        self._last = 0.0
        self._released: tuple[float, float] | None = None
        self._unix0 = time.time() if start_unix_s is None else start_unix_s

    def release(self) -> None:
        """The emulator is gone: from now on run freely at ``speedup`` (so a vehicle that
        has stopped talking is declared lost in the usual time, not never)."""
        if self._released is None:
            self._released = (self.now(), time.monotonic())

    @property
    def released(self) -> bool:
        return self._released is not None

    def now(self) -> float:
        if self._released is not None:
            t0, mono0 = self._released
            return t0 + (time.monotonic() - mono0) * self.speedup
        sample = self._read()
        if sample is not None:
            sim_s, mono_s = sample
            lead = min(max(0.0, time.monotonic() - mono_s) * self.speedup, self.max_lead_s)
            if sim_s + lead > self._last:
                self._last = sim_s + lead
        return self._last

    def unix_s(self) -> float:
        return self._unix0 + self.now()

    async def sleep(self, seconds: float) -> None:
        end = self.now() + max(0.0, seconds)
        while True:
            left = end - self.now()
            if left <= 0:
                return
            await asyncio.sleep(max(_MIN_WAIT_WALL_S, left / self.speedup))


async def wait_future(clock: Clock, fut: asyncio.Future, timeout_s: float) -> bool:
    """Wait until ``fut`` is done or ``timeout_s`` clock seconds pass; True if done.

    The future is not cancelled on timeout (the caller owns it)."""
    end = clock.now() + timeout_s
    while not fut.done():
        left = end - clock.now()
        if left <= 0:
            return False
        await asyncio.wait({fut}, timeout=max(_MIN_WAIT_WALL_S, left / clock.speedup))
    return True
