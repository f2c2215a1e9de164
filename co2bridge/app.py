"""The bridge program: sensor, link and core in one asyncio task group.

One :class:`asyncio.TaskGroup` owns the link (kept open, streams reopened), the receive
loop, the sensor and the 1 Hz timer; if any of them fails the whole bridge stops and its
heartbeat with it, so a ground station sees the companion computer go rather than a
heartbeat with nothing behind it.
"""

from __future__ import annotations

import asyncio
import logging
import sys
import time
from collections.abc import Callable
from typing import TextIO

from co2bridge.core import BridgeCore, state_text
from co2bridge.links import Link
from co2bridge.sensors import Sba5Reader, VirtualSensor
from locus_mavlink.co2 import SensorState
from locus_mavlink.parser import FrameParser

__all__ = ["run_bridge"]

log = logging.getLogger("co2bridge")

TICK_S = 0.1


async def run_bridge(sensor: Sba5Reader | VirtualSensor, connect: str | None, *, sysid: int | None = None,
                     status: bool = False, out: TextIO = sys.stdout,
                     clock: Callable[[], float] = time.monotonic, duration_s: float | None = None) -> None:
    """Run until cancelled (or for ``duration_s``).

    Args:
        sensor: the CO2 source.
        connect: link URL to the autopilot (None only with ``status`` and an SBA-5).
        sysid: the vehicle's system id, or None to learn it.
        status: print what is read to ``out`` and send nothing.

    Raises:
        OSError: the link's address cannot be used (a UDP port taken, an unknown host).
    """
    t0 = clock()
    on_position = sensor.position if isinstance(sensor, VirtualSensor) else None
    core = BridgeCore(sysid, on_position=on_position, send=not status)
    link = Link(connect) if connect is not None else None

    def flush() -> None:
        if link is not None and core.outbox:
            for frame in core.outbox:
                link.send(frame)
        core.outbox.clear()

    def on_reading(ppm: float) -> None:
        boot_ms = core.reading(ppm, clock())
        if status:
            stamp = "" if boot_ms is None else f"  (autopilot {boot_ms} ms)"
            print(f"{clock() - t0:8.1f} s  CO2 {ppm:8.2f} ppm{stamp}", file=out, flush=True)
        flush()

    printed: list[SensorState] = []

    def on_state(state: SensorState, detail: str) -> None:
        if status and printed[-1:] != [state]:
            printed.append(state)
            print(f"{clock() - t0:8.1f} s  {state_text(state, detail)}", file=out, flush=True)
        core.sensor(state, detail, clock())
        flush()

    async def receive() -> None:
        assert link is not None
        parser = FrameParser(datagrams=link.datagrams)
        while True:
            data = await link.incoming.get()
            msgs, _counts = parser.feed(data)
            now = clock()
            for msg in msgs:
                had = core.sysid
                core.handle(msg, now)
                if status and had is None and core.sysid is not None:
                    print(f"{clock() - t0:8.1f} s  autopilot: system {core.sysid}", file=out, flush=True)
            flush()

    async def timer() -> None:
        while True:
            core.tick(clock())
            flush()
            await asyncio.sleep(TICK_S)

    async def stop_after(seconds: float) -> None:
        await asyncio.sleep(seconds)
        raise _Done

    try:
        async with asyncio.TaskGroup() as tasks:
            if link is not None:
                tasks.create_task(link.run())
                tasks.create_task(receive())
                tasks.create_task(timer())
            tasks.create_task(sensor.run(on_reading, on_state))
            if duration_s is not None:
                tasks.create_task(stop_after(duration_s))
    except* _Done:
        pass


class _Done(Exception):
    """The bridge's ``duration_s`` is up."""
