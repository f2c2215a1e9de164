"""A CO2 analyser that behaves like the SBA-5 on a Dragonfly drone, for the emulator and the
batch simulator (issue 15).

The ideal sensor (:class:`mavlink_sim.plume.Co2Sensor` alone) reads the plume at the
vehicle's position at once and always. A real PP Systems SBA-5, read by the companion
computer (``locus co2-bridge``), does not:

* **warm-up**: after power-on it sends ``W,<temperature>`` records and no reading for
  ``warmup_s``;
* **zeroing**: then the zero the Dragonfly software asks for (``Z``), and an auto-zero every
  ``zero_every_s`` after that (the Dragonfly's ``A120``: every 120 minutes; ``A2``, every
  2 minutes, during the warm-up, when nothing is read anyway): ``zero_s`` with ``Z,n of 25``
  records and no reading;
* **lag**: the reading follows the air at the inlet with a first-order response,
  time constant ``tau_s`` (the pump and the optical cell's volume);
* **noise**: Gaussian, ``noise_ppm`` standard deviation, from a seeded generator.

Figures, and where they come from: ``zero_s`` = 25 s from the ``Z,22 of 25`` records the
Dragonfly reads (issue 15; the count taken as seconds); ``zero_every_s`` = 7200 s from its
``A120`` command (read as minutes, as ``A2`` is 2 minutes). ``tau_s`` = 2 s and
``warmup_s`` are **assumptions**: PP Systems' SBA-5 operation manual has the specification
(warm-up time, response time) but we could not consult it when this was written, so check
them against the manual of your unit and pass your own (``--co2-sensor
sba5:tau_s=...,warmup_s=...``). The emulator's default warm-up (60 s) is kept short on
purpose, so that a rehearsal does not wait long; a real cold SBA-5 may well take longer.
Not modelled: the cell's recovery after a zero (the reading resumes at the lagged value of
the air), drift, pressure and temperature effects.

Pure: time is passed in, randomness comes from the generator given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from locus_mavlink.co2 import SensorState, co2_message, co2_state_message
from locus_mavlink.codec import mavlink as M

__all__ = ["SENSOR_MODELS", "Sba5Config", "Sba5Sensor", "lagged_after_hop", "parse_sensor_option"]

SENSOR_MODELS = ("ideal", "sba5")
"""Values of ``locus sim --co2-sensor`` (``sba5`` may carry ``:key=value,...`` overrides)."""

STATE_EVERY_S = 1.0
"""The sensor state is sent at least this often, and at once on every change (as the
co2-bridge does, locus_mavlink.co2.CO2_STATE_NAME)."""

_WORDS = {SensorState.READY: "ready", SensorState.WARMING: "warming up",
          SensorState.ZEROING: "zeroing", SensorState.FAULT: "fault", SensorState.NO_SENSOR: "no sensor"}


@dataclass(frozen=True)
class Sba5Config:
    """The SBA-5 model's figures (seconds, ppm); see the module docstring for their sources."""

    warmup_s: float = 60.0
    zero_s: float = 25.0
    zero_every_s: float = 7200.0
    tau_s: float = 2.0
    noise_ppm: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{f.name} must be a number >= 0, got {value!r}")
        if self.zero_every_s <= self.zero_s and self.zero_s > 0:
            raise ValueError(f"zero_every_s ({self.zero_every_s:g}) must exceed zero_s ({self.zero_s:g})")

    def state_at(self, t_s: float) -> SensorState:
        """The analyser's state ``t_s`` seconds after power-on."""
        if t_s < self.warmup_s:
            return SensorState.WARMING
        since = t_s - self.warmup_s  # the first zero starts as the warm-up ends
        if self.zero_s > 0 and since % self.zero_every_s < self.zero_s:
            return SensorState.ZEROING
        return SensorState.READY


def parse_sensor_option(text: str) -> Sba5Config | None:
    """``ideal`` (None), ``sba5`` or ``sba5:key=value,...`` (an :class:`Sba5Config`).

    Raises:
        ValueError: one clear line naming what is wrong.
    """
    name, _, rest = text.partition(":")
    if name == "ideal" and not rest:
        return None
    if name != "sba5":
        raise ValueError(f"unknown CO2 sensor {text!r} (choose from {', '.join(SENSOR_MODELS)})")
    cfg = Sba5Config()
    known = {f.name for f in fields(Sba5Config)}
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        if not eq or key not in known:
            raise ValueError(f"sba5 option {item!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(known))}")
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"sba5 option {item!r}: {value!r} is not a number") from None
        cfg = replace(cfg, **{key: number})
    return cfg


class Sba5Sensor:
    """One vehicle's SBA-5: its state in time, its lagged and noisy reading.

    Args:
        config: the figures.
        rng: this sensor's own generator (noise).
        start_s: when it was powered on (the vehicle's boot: 0).
    """

    def __init__(self, config: Sba5Config, rng: np.random.Generator, start_s: float = 0.0):
        self.config = config
        self.rng = rng
        self.start_s = start_s
        self.failed = False  # fault injection: the analyser reports an error status
        self._t_s: float | None = None
        self._x = math.nan  # the air at the inlet at _t_s
        self._y = math.nan  # what the cell reads at _t_s (lagged)
        self._sent_state: SensorState | None = None
        self._state_sent_s = -math.inf

    def state(self, now_s: float) -> SensorState:
        if self.failed:
            return SensorState.FAULT
        return self.config.state_at(now_s - self.start_s)

    def update(self, now_s: float, true_ppm: float) -> float:
        """Advance the response to ``now_s`` with the air now at the inlet; the lagged value.

        Exact for air that changed linearly since the last update (first-order hold), so the
        result hardly depends on how often this is called."""
        tau = self.config.tau_s
        if self._t_s is None or tau <= 0:
            self._t_s, self._x, self._y = now_s, true_ppm, true_ppm
            return self._y
        dt = now_s - self._t_s
        if dt > 0:
            a = math.exp(-dt / tau)
            m = (true_ppm - self._x) / dt
            self._y = true_ppm - m * tau + (self._y - self._x + m * tau) * a
            self._t_s, self._x = now_s, true_ppm
        return self._y

    def read(self, now_s: float, true_ppm: float) -> float | None:
        """The reading at ``now_s`` (lag and noise), or None while not READY."""
        lagged = self.update(now_s, true_ppm)
        if self.state(now_s) is not SensorState.READY:
            return None
        noise = self.config.noise_ppm
        return lagged + (float(self.rng.normal(0.0, noise)) if noise > 0 else 0.0)

    def messages(self, now_s: float, time_boot_ms: int, true_ppm: float) -> list:
        """What the vehicle sends at a reading time: the state (every ``STATE_EVERY_S`` and
        on a change, with a STATUSTEXT in words on a change) and the reading when READY."""
        out = []
        state = self.state(now_s)
        if state is not self._sent_state:
            text = f"CO2 sensor: {_WORDS[state]}"
            sev = M.MAV_SEVERITY_ERROR if state in (SensorState.FAULT, SensorState.NO_SENSOR) else M.MAV_SEVERITY_INFO
            out.append(M.MAVLink_statustext_message(sev, text.encode()[:50]))
        if state is not self._sent_state or now_s - self._state_sent_s >= STATE_EVERY_S - 1e-9:
            out.append(co2_state_message(time_boot_ms, state))
            self._sent_state, self._state_sent_s = state, now_s
        ppm = self.read(now_s, true_ppm)
        if ppm is not None:
            out.append(co2_message(time_boot_ms, ppm))
        return out


def lagged_after_hop(y0: np.ndarray, x0: np.ndarray, x1: np.ndarray, hop_s: np.ndarray,
                     settle_s: float, tau_s: float) -> np.ndarray:
    """What a first-order sensor reads after a hop and a settle, vectorised (the batch
    simulator's sensor, which sees the air only at the waypoints).

    The sensor read ``y0`` when the air was ``x0`` (the last waypoint); during the hop of
    ``hop_s`` the air is taken to change linearly in time to ``x1`` (the air at the new
    waypoint), then to stay at ``x1`` for ``settle_s`` of hover. An approximation: a hop
    that crosses a plume's core sees more than the straight line between its ends."""
    if tau_s <= 0:
        return np.array(x1, dtype=float, copy=True)
    hop_s = np.maximum(np.asarray(hop_s, dtype=float), 0.0)
    a = np.exp(-hop_s / tau_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.where(hop_s > 0, (x1 - x0) / np.where(hop_s > 0, hop_s, 1.0), 0.0)
    y = np.where(hop_s > 0, x1 - m * tau_s + (y0 - x0 + m * tau_s) * a, y0)
    return x1 + (y - x1) * math.exp(-max(settle_s, 0.0) / tau_s)
