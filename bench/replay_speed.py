"""Benchmark: ``locus replay`` reconstruction throughput against pymavlink's mavlogdump.py.

Builds a big synthetic tlog by concatenating copies of ``--tlog`` (each copy re-stamped to
follow the previous one, frames unchanged) up to ``--frames`` frames, then on that same
file, in one run, measures

* ours: :func:`gcs.replay.replay_file` (scan and CRC-check every frame; heartbeats, home,
  status texts and commands decoded by pymavlink's classes and fed one by one through the
  fleet; positions, CO2 readings and guided targets decoded per chunk with numpy and
  reconstructed vectorised; no plume fit, no files) in this process, frames per wall second;
* mavlogdump: ``mavlogdump.py FILE`` printing every message to /dev/null (a subprocess,
  whose interpreter start-up is included: under a second here);

and prints both and their ratio (goal >= 5).

Run: ``python bench/replay_speed.py --tlog runs/X/flight.tlog [--frames 500000]``.
Figures are recorded in docs/performance.md ("Replay").
"""

from __future__ import annotations

import argparse
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gcs.replay import ScanStats, replay_file, scan_tlog

_STAMP = struct.Struct(">Q")


def build_log(src: Path, dst: Path, frames: int) -> int:
    """Write copies of ``src``'s valid frames, re-stamped end to end, until ``frames``."""
    records = [(s, f) for s, _, f in scan_tlog(src, ScanStats())]
    if not records:
        raise SystemExit(f"{src}: no frames")
    span = records[-1][0] - records[0][0] + 100_000
    n = 0
    with open(dst, "wb") as out:
        copy = 0
        while n < frames:
            shift = copy * span
            for s, f in records:
                out.write(_STAMP.pack(s + shift))
                out.write(f)
                n += 1
                if n >= frames:
                    break
            copy += 1
    return n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tlog", required=True, type=Path, help="a real log to multiply")
    parser.add_argument("--frames", type=int, default=500_000)
    parser.add_argument("--keep", type=Path, help="keep the big log here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        big = args.keep or Path(tmp) / "big.tlog"
        n = build_log(args.tlog, big, args.frames)
        size_mb = big.stat().st_size / 1e6
        t = time.perf_counter()
        rec, stats = replay_file(big)
        ours_s = time.perf_counter() - t
        assert stats.frames == n, (stats.frames, n)
        dump = Path(sys.executable).with_name("mavlogdump.py")
        t = time.perf_counter()
        with open("/dev/null", "w") as null:
            subprocess.run([sys.executable, str(dump), str(big)], stdout=null, check=True)
        dump_s = time.perf_counter() - t
    ours, theirs = n / ours_s, n / dump_s
    print(f"log: {n} frames, {size_mb:.1f} MB (copies of {args.tlog.name}); "
          f"{rec.messages} decoded ({100 * rec.messages / n:.0f} %), {len(rec.vehicles)} vehicles")
    print(f"ours (replay + reconstruction): {ours_s:6.2f} s  {ours:10,.0f} frames/s")
    print(f"mavlogdump.py (printing):       {dump_s:6.2f} s  {theirs:10,.0f} frames/s")
    print(f"ratio: {ours / theirs:.1f}x (goal >= 5x)")


if __name__ == "__main__":
    main()
