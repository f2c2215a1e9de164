"""The autopilot's clock (``time_boot_ms``) as seen from the companion computer, sans-IO.

Theory of operation
-------------------
A ground station pairs a CO2 reading with the vehicle's position of nearest
``time_boot_ms``, so the reading must carry the *autopilot's* boot time, not the Pi's.
Every message the autopilot sends with a ``time_boot_ms`` field (ATTITUDE,
GLOBAL_POSITION_INT, SYSTEM_TIME, ... several a second) is a sample ``(t_s, boot_ms)``:
``t_s`` the local monotonic time it arrived, ``boot_ms`` the autopilot's time when it was
sent. Transport delay only makes a sample late, so each sample's offset
``boot_ms - rate * t_s * 1000`` is at most the true one, and the largest offset over a
recent window is the best estimate (the minimum-delay filter of NTP-like schemes).

The rate is 1 on a real autopilot but not on SITL or our emulator run at a speed-up
(``SIM_SPEEDUP``, ``locus sim --speedup``), where boot time runs S times faster than the
Pi's: it is estimated from the samples themselves (the slope between the oldest and newest
samples of the window once they span ``min_span_s``).

A TIMESYNC reply gives a sample with a known round trip: ``tc1`` is the autopilot's time
in ns (ArduPilot answers from its boot clock) at about the middle of the round trip.

A reboot of the autopilot (boot time going back by more than a second) starts over. The
estimate never goes backwards between two calls (a reading is never stamped earlier than
the one before).
"""

from __future__ import annotations

from collections import deque

__all__ = ["AutopilotClock"]


class AutopilotClock:
    """Estimate of the autopilot's ``time_boot_ms`` at a local monotonic time.

    Args:
        window_s: samples older than this (local seconds) are forgotten.
        min_span_s: the rate is estimated once the window spans this long; 1.0 before.
    """

    def __init__(self, *, window_s: float = 10.0, min_span_s: float = 2.0) -> None:
        self.window_s = window_s
        self.min_span_s = min_span_s
        self._samples: deque[tuple[float, float]] = deque()
        self._last_out = -1
        self.reboots = 0

    @property
    def known(self) -> bool:
        """True once a sample has arrived."""
        return bool(self._samples)

    def sample(self, t_s: float, boot_ms: float) -> None:
        """The autopilot said its time was ``boot_ms`` in a message that arrived at ``t_s``."""
        if self._samples and boot_ms < self._samples[-1][1] - 1000.0:
            self._samples.clear()  # the autopilot rebooted
            self._last_out = -1
            self.reboots += 1
        self._samples.append((t_s, float(boot_ms)))
        while self._samples and self._samples[0][0] < t_s - self.window_s:
            self._samples.popleft()

    def rate(self) -> float:
        """Autopilot milliseconds per local millisecond (1 unless sped up)."""
        (t0, b0), (t1, b1) = self._samples[0], self._samples[-1]
        if t1 - t0 < self.min_span_s or b1 <= b0:
            return 1.0
        return (b1 - b0) / ((t1 - t0) * 1000.0)

    def boot_ms(self, t_s: float) -> int | None:
        """The autopilot's ``time_boot_ms`` at local time ``t_s``, or None before any sample
        and when the last one is older than the window (the autopilot is not heard: it may
        be rebooting, and a guess would pair readings with the wrong positions)."""
        if not self._samples or t_s - self._samples[-1][0] > self.window_s:
            return None
        rate = self.rate()
        offset = max(b - rate * t * 1000.0 for t, b in self._samples)
        out = int(offset + rate * t_s * 1000.0)
        out = max(out, self._last_out)
        self._last_out = out
        return out % (1 << 32)
