"""Per-hop times of the emulator's two flight models, in virtual time (no sockets, one core).

A vehicle at 10 m in GUIDED is sent SET_POSITION_TARGET_LOCAL_NED hops of a given length,
as the survey's moves are; for each hop the script reports the simulated seconds until it
is within 0.3 m of the target (when the ground station asks for a reading) and until it has
settled there (within 0.3 m and below 0.1 m/s), for ``--dynamics trapezoid`` and
``arducopter``. Usage::

    .venv/bin/python bench/emulator_pace.py [--hops 1,1.5,2,3,5,10,20]
"""

from __future__ import annotations

import argparse
import math

from mavlink_sim import wire
from mavlink_sim.swarm import Swarm, SwarmConfig

M = wire.mavlink


def hop_times(dynamics: str, hop_m: float, repeats: int = 5) -> tuple[float, float]:
    swarm = Swarm(SwarmConfig(vehicles=1, ekf_ready_s=0.0, dynamics=dynamics), boot_unix_s=0.0)
    v = swarm.vehicles[0]
    swarm.advance(3.0)
    v.set_mode(wire.CopterMode.GUIDED)
    v.arm()
    v._takeoff_to((0.0, 0.0, 10.0))
    swarm.advance(10.0)
    within, settled = [], []
    north = 0.0
    for _ in range(repeats):
        north += hop_m
        v.handle(M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, north, 0, -10, 0, 0, 0, 0, 0, 0, 0, 0), swarm.t)
        t0 = swarm.t
        t_within = None
        while swarm.t - t0 < 60:
            swarm.advance(swarm.dt)
            x, y, _ = v.position_enu_m
            d = math.hypot(x - 0.0, y - north)
            if t_within is None and d < 0.3:
                t_within = swarm.t - t0
            if d < 0.3 and v.flight.horizontal_speed(0) < 0.1:
                break
        within.append(t_within if t_within is not None else math.nan)
        settled.append(swarm.t - t0)
    return sorted(within)[len(within) // 2], sorted(settled)[len(settled) // 2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hops", default="1,1.5,2,3,5,10,20")
    args = ap.parse_args()
    hops = [float(h) for h in args.hops.split(",")]
    print("| hop, m | trapezoid: within 0.3 m / settled, s | arducopter: within 0.3 m / settled, s |")
    print("| ---: | ---: | ---: |")
    for h in hops:
        a = hop_times("trapezoid", h)
        b = hop_times("arducopter", h)
        print(f"| {h:g} | {a[0]:.2f} / {a[1]:.2f} | {b[0]:.2f} / {b[1]:.2f} |")


if __name__ == "__main__":
    main()
