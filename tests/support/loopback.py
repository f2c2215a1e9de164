"""Real sockets on 127.0.0.1: free ports, the emulator serving them from a thread, polling.

The integration and interop tests drive the emulator (:mod:`mavlink_sim`) with our ground
station or with real third-party clients (MAVSDK, MAVProxy, pymavlink) over real sockets on
127.0.0.1. Nothing here is a mock: it only finds free ports, starts and stops the swarm in a
background thread, and polls.
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable, Iterator

from mavlink_sim.swarm import EmulatorClock, Swarm, SwarmConfig

__all__ = ["free_tcp_port_base", "free_udp_port", "running_swarm", "wait_for"]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody was bound to a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port_base(vehicles: int = 1, attempts: int = 50) -> int:
    """A port P such that P, P+10, ... P+10(n-1) are free TCP ports on 127.0.0.1."""
    for _ in range(attempts):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + 10 * (vehicles - 1) > 65535:
            continue
        ok = True
        for k in range(1, vehicles):
            with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
                try:
                    s.bind(("127.0.0.1", base + 10 * k))
                except OSError:
                    ok = False
                    break
        if ok:
            return base
    raise RuntimeError("no free TCP port range found")


@contextlib.contextmanager
def running_swarm(
    *,
    vehicles: int = 1,
    speedup: float = 5.0,
    udp_gcs_port: int | None = None,
    tcp_port_base: int | None = None,
    **config,
) -> Iterator[Swarm]:
    """A swarm running in a background thread on a :class:`EmulatorClock` for the duration
    (``config``: any further :class:`SwarmConfig` field, e.g. ``params`` or ``gps_lock_s``)."""
    config.setdefault("ekf_ready_s", 0.0)  # EKF ready at the GPS fix (test_emulator_ardupilot studies the wait)
    swarm = Swarm(SwarmConfig(vehicles=vehicles, **config), clock=EmulatorClock(speedup))
    try:
        if udp_gcs_port is not None:
            swarm.add_udp_gcs("127.0.0.1", udp_gcs_port)
        if tcp_port_base is not None:
            swarm.add_tcp_servers(tcp_port_base)
        swarm.start()
        yield swarm
    finally:
        swarm.close()


def wait_for(predicate: Callable[[], object], timeout_s: float, what: str, poll_s: float = 0.05):
    """Poll ``predicate`` until it returns something truthy; fail with ``what`` on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(poll_s)

