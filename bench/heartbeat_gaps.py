"""Count the silences of each vehicle in tlogs, by two rules of "heard".

For every vehicle (frames from component 1), the gaps between consecutive heartbeats and
between consecutive frames of any type, as the ground station processed them (tlog
stamps); a gap of at least STALE (2.5 s) or LOST (5 s) is a STALE or LOST that rule would
have declared. Used to compare the heartbeat-only rule with the any-frame rule on the
lossy-radio flights of bench/lossy_radio.py.

    python bench/heartbeat_gaps.py /tmp/lossy/*/flight.tlog
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from pymavlink import mavutil


def gaps(path: str, stale_s: float, lost_s: float) -> dict[str, tuple[int, int]]:
    m = mavutil.mavlink_connection(path)
    hb: dict[int, list[float]] = {}
    anyf: dict[int, list[float]] = {}
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        s = msg.get_srcSystem()
        if s == 255 or msg.get_srcComponent() != 1:
            continue
        anyf.setdefault(s, []).append(msg._timestamp)
        if msg.get_type() == "HEARTBEAT":
            hb.setdefault(s, []).append(msg._timestamp)

    def count(d):
        g = [np.diff(np.asarray(ts)) for ts in d.values()]
        return int(sum((x >= stale_s).sum() for x in g)), int(sum((x >= lost_s).sum() for x in g))

    return {"heartbeat": count(hb), "any frame": count(anyf)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("tlogs", nargs="+")
    p.add_argument("--stale", type=float, default=2.5)
    p.add_argument("--lost", type=float, default=5.0)
    args = p.parse_args(argv)
    print("| tlog | heartbeat-only STALE | heartbeat-only LOST | any-frame STALE | any-frame LOST |")
    print("|---|---:|---:|---:|---:|")
    for path in args.tlogs:
        g = gaps(path, args.stale, args.lost)
        print(f"| {path} | {g['heartbeat'][0]} | {g['heartbeat'][1]} | {g['any frame'][0]} | {g['any frame'][1]} |",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
