"""The bridge's CO2 sources: the SBA-5 on a serial port, and a virtual sensor over a plume.

A source calls ``on_reading(ppm)`` for each valid reading and ``on_state(state, detail)``
whenever it has looked at its sensor (the bridge announces only changes). It runs until
cancelled and never raises for a sensor problem: an unplugged or silent sensor is a
state (NO_SENSOR), and the serial port is reopened every second until it is back.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from co2bridge.sba5 import BAUD, Garbage, RecordParser, Sba5Machine
from locus_mavlink.co2 import SensorState

__all__ = ["PlumeSpec", "Sba5Reader", "VirtualSensor"]

log = logging.getLogger("co2bridge.sensor")

OnReading = Callable[[float], None]
OnState = Callable[[SensorState, str], None]

REOPEN_S = 1.0
TICK_S = 0.05


class Sba5Reader:
    """Drives an SBA-5 on ``device`` (19200 8N1) with :class:`~co2bridge.sba5.Sba5Machine`.

    Args:
        device: serial device path (``/dev/ttyUSB1``; better a udev symlink such as
            ``/dev/ttysba5``, which follows the sensor across USB ports).
        machine: the state machine (default settings when None).
        clock: local monotonic clock, seconds.
    """

    def __init__(self, device: str, machine: Sba5Machine | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.device = device
        self.machine = machine or Sba5Machine()
        self.clock = clock
        self.parser = RecordParser()
        self.opens = 0

    async def run(self, on_reading: OnReading, on_state: OnState) -> None:
        import serial  # pyserial

        loop = asyncio.get_running_loop()
        m = self.machine
        lost = False
        on_state(m.state, m.detail)
        while True:
            try:
                port = serial.Serial(self.device, BAUD, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                                     stopbits=serial.STOPBITS_ONE, timeout=0, write_timeout=0.5)
            except (serial.SerialException, OSError, ValueError) as exc:
                if not lost:
                    log.warning("CO2 sensor %s: cannot open (%s); retrying every %g s", self.device, exc, REOPEN_S)
                    lost = True
                    m.disconnect(f"{self.device} not found")
                    on_state(m.state, m.detail)
                await asyncio.sleep(REOPEN_S)
                continue
            self.opens += 1
            if lost:
                log.warning("CO2 sensor %s: reconnected", self.device)
            else:
                log.info("CO2 sensor %s: open", self.device)
            lost = False
            self.parser.reset()
            gone: asyncio.Future[str] = loop.create_future()

            def readable(port=port, gone=gone) -> None:
                try:
                    data = port.read(4096)
                except (serial.SerialException, OSError) as exc:
                    if not gone.done():
                        gone.set_result(str(exc))
                    return
                now = self.clock()
                for rec in self.parser.feed(data):
                    if isinstance(rec, Garbage) and (self.parser.garbage == 1 or self.parser.garbage % 100 == 0):
                        log.warning("CO2 sensor %s: %d line(s) that are no SBA-5 record so far, e.g. %r",
                                    self.device, self.parser.garbage, rec.line)
                    ppm, out = m.record(rec, now)
                    if out:
                        _write(port, out, gone)
                    if ppm is not None:
                        on_reading(ppm)
                    on_state(m.state, m.detail)

            try:
                _write(port, m.connect(self.clock()), gone)
                on_state(m.state, m.detail)
                loop.add_reader(port.fileno(), readable)
                try:
                    while not gone.done():
                        out = m.tick(self.clock())
                        if out:
                            _write(port, out, gone)
                        on_state(m.state, m.detail)
                        await asyncio.wait([gone], timeout=TICK_S)
                finally:
                    loop.remove_reader(port.fileno())
                reason = gone.result() if gone.done() else "closed"
            finally:
                try:
                    port.close()
                except (serial.SerialException, OSError):
                    pass
            log.warning("CO2 sensor %s: lost (%s); reopening every %g s", self.device, reason, REOPEN_S)
            lost = True
            m.disconnect("unplugged")
            on_state(m.state, m.detail)
            await asyncio.sleep(REOPEN_S)


def _write(port, data: bytes, gone: asyncio.Future) -> None:
    import serial

    try:
        port.write(data)
    except (serial.SerialException, OSError) as exc:
        if not gone.done():
            gone.set_result(str(exc))


@dataclass(frozen=True)
class PlumeSpec:
    """The virtual plume of ``--sensor virtual``: Dragonfly's Gaussian plume
    (:class:`mavlink_sim.plume.GaussianPlume`) at a source given by latitude and longitude,
    or by metres east and north of the first position heard when ``source_latlon`` is None.

    Attributes:
        source_latlon: (lat deg, lon deg) of the source, or None.
        source_en_m: (east, north) of the source from the first position, metres (used when
            ``source_latlon`` is None).
        wind_from_deg: the direction the wind blows from, degrees clockwise from north.
        q, k, u_m_s, stack_height_m: the plume's parameters (Dragonfly's defaults).
        background_ppm: ambient CO2, ppm.
    """

    source_latlon: tuple[float, float] | None = None
    source_en_m: tuple[float, float] = (40.0, 30.0)
    wind_from_deg: float = 270.0
    q: float = 5000.0
    k: float = 2.0
    u_m_s: float = 1.0
    stack_height_m: float = 2.0
    background_ppm: float = 420.0


EARTH_RADIUS_M = 6_378_100.0  # the radius of ArduPilot's flat-earth Location arithmetic (AP_Math)


def offset_en_m(origin_latlon: tuple[float, float], lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(east, north) metres of a point from ``origin_latlon``, flat-earth (exact to well
    under a metre over a survey's few hundred metres)."""
    lat0, lon0 = origin_latlon
    north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
    east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians((lat_deg + lat0) / 2))
    return east, north


class VirtualSensor:
    """A CO2 reading from a plume model at the autopilot's reported position.

    The bridge calls :meth:`position` for every GLOBAL_POSITION_INT of its autopilot;
    :meth:`run` reads the plume there ``rate_hz`` times a second. With no position yet (or
    none for ``stale_s``) the state is NO_SENSOR, READY otherwise. The plume model is
    :mod:`mavlink_sim.plume`, imported when the sensor starts (a bridge driving a real
    SBA-5 never loads it, nor numpy).
    """

    def __init__(self, spec: PlumeSpec = PlumeSpec(), *, rate_hz: float = 2.0, stale_s: float = 3.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.spec = spec
        self.rate_hz = rate_hz
        self.stale_s = stale_s
        self.clock = clock
        self._pos: tuple[float, float] | None = None
        self._pos_t = -math.inf
        self.origin: tuple[float, float] | None = spec.source_latlon
        self._plume = None

    def position(self, lat_deg: float, lon_deg: float) -> None:
        self._pos = (lat_deg, lon_deg)
        self._pos_t = self.clock()
        if self.origin is None:
            self.origin = (lat_deg, lon_deg)  # the source is placed from here

    def _model(self):
        if self._plume is None:
            from mavlink_sim.plume import GaussianPlume  # the emulator's own model

            s = self.spec
            towards = math.radians((90.0 - (s.wind_from_deg + 180.0)) % 360.0)
            source = (0.0, 0.0) if s.source_latlon is not None else s.source_en_m
            self._plume = GaussianPlume(source_xy_m=source, wind_dir_rad=towards, q=s.q, k=s.k,
                                        u_m_s=s.u_m_s, stack_height_m=s.stack_height_m)
        return self._plume

    def ppm_at(self, lat_deg: float, lon_deg: float) -> float:
        """The reading at a position (the origin must be known)."""
        assert self.origin is not None
        east, north = offset_en_m(self.origin, lat_deg, lon_deg)
        return self.spec.background_ppm + float(self._model().value(east, north))

    async def run(self, on_reading: OnReading, on_state: OnState) -> None:
        self._model()
        period = 1.0 / self.rate_hz
        while True:
            now = self.clock()
            if self._pos is None or now - self._pos_t > self.stale_s:
                on_state(SensorState.NO_SENSOR, "no position from the autopilot")
            else:
                on_state(SensorState.READY, "virtual plume")
                on_reading(self.ppm_at(*self._pos))
            await asyncio.sleep(period)
