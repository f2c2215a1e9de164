"""Benchmark: does ``locus replay`` stay flat in memory on multi-gigabyte logs?

For each size (``--sizes``, in GB) builds, in a temporary folder deleted afterwards, a log
of re-stamped copies of ``--tlog`` (each copy follows the previous one, frames unchanged),
then replays it in a fresh subprocess and reports the subprocess's peak resident memory
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``), what it was before the replay (the
interpreter and its imports), the throughput, and what the reconstruction kept. With
``--cli`` it also runs ``locus replay FILE --json --no-fit`` (the summary, no files) and
reports that process's peak; with ``--outputs``, ``locus replay FILE --json --out DIR``
(the plume fit with its bootstrap, and every file: CSV, GeoJSON, KML, the two PNGs).

Run: ``python bench/replay_memory.py --tlog runs/X/flight.tlog [--sizes 0.2,2] [--cli] [--outputs]``.
Figures are recorded in docs/performance.md ("Replay").
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs.replay import ScanStats, scan_tlog

_CHILD = r"""
import json, resource, sys, time
from gcs.replay import replay_file
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
rec, stats = replay_file(sys.argv[1])
s = time.perf_counter() - t
print(json.dumps({
    "frames": stats.frames, "seconds": s,
    "rss_before_kb": before, "rss_peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
    "samples": sum(len(v.samples) for v in rec.vehicles.values()),
    "track_points": sum(len(v.track) for v in rec.vehicles.values()),
    "targets": len(rec.targets), "commands": len(rec.commands), "acks": len(rec.acks),
}))
"""


def build_log(src: Path, dst: Path, size_bytes: int) -> int:
    """Write re-stamped copies of ``src``'s valid frames to ``dst`` until ``size_bytes``.

    Returns:
        the number of frames written (whole copies, the last one cut at a record).
    """
    stamps, frames = [], []
    for s, _, f in scan_tlog(src, ScanStats()):
        stamps.append(s)
        frames.append(f)
    if not frames:
        raise SystemExit(f"{src}: no frames")
    lengths = np.array([len(f) + 8 for f in frames])
    offsets = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    template = np.frombuffer(b"".join(b"\0" * 8 + f for f in frames), dtype=np.uint8).copy()
    stamp_idx = offsets[:, None] + np.arange(8)
    base = np.array(stamps, dtype=np.uint64)
    span = int(base[-1] - base[0]) + 100_000
    written = n = copy = 0
    with open(dst, "wb") as out:
        while written < size_bytes:
            template[stamp_idx] = (base + np.uint64(copy * span)).astype(">u8").view(np.uint8).reshape(-1, 8)
            room = size_bytes - written
            if room >= len(template):
                out.write(template.tobytes())
                written += len(template)
                n += len(frames)
            else:  # the last copy: whole records only
                k = int(np.searchsorted(offsets + lengths, room, "right"))
                out.write(template[:int(offsets[k - 1] + lengths[k - 1])].tobytes() if k else b"")
                written = size_bytes
                n += k
            copy += 1
    return n


def _peak_of(cmd: list[str]) -> tuple[float, int]:
    """Run ``cmd``; its wall seconds and peak RSS (kB)."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit status {p.returncode}")
    return time.perf_counter() - t, usage.ru_maxrss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tlog", required=True, type=Path, help="a real log to multiply")
    parser.add_argument("--sizes", default="0.2,2", help="log sizes in GB, comma-separated")
    parser.add_argument("--cli", action="store_true",
                        help="also measure `locus replay FILE --json --no-fit`")
    parser.add_argument("--outputs", action="store_true",
                        help="also measure `locus replay FILE --json --out DIR` (fit and all files)")
    parser.add_argument("--dir", type=Path, help="build the logs here (default: a temporary folder)")
    args = parser.parse_args()
    try:
        sizes = [float(x) for x in args.sizes.split(",") if x.strip()]
    except ValueError:
        parser.error(f"--sizes {args.sizes!r}: expected GB, comma-separated")
    if not sizes or not all(0 < s < 1000 for s in sizes):
        parser.error("--sizes: each between 0 and 1000 GB")
    if not args.tlog.is_file():
        parser.error(f"--tlog {args.tlog}: no such file")
    tmp = Path(tempfile.mkdtemp(prefix="replay-memory-", dir=args.dir))
    try:
        print(f"source: {args.tlog} ({args.tlog.stat().st_size / 1e6:.1f} MB); logs in {tmp}")
        print(f"{'log':>9} {'frames':>11} {'replay s':>9} {'frames/s':>10} {'RSS before':>11} "
              f"{'peak RSS':>9} {'kept rows':>10}" + ("  CLI s  CLI peak" if args.cli else "")
              + ("  --out s  --out peak  files" if args.outputs else ""))
        for gb in sizes:
            big = tmp / f"{gb:g}GB.tlog"
            n = build_log(args.tlog, big, int(gb * 1e9))
            out = subprocess.run([sys.executable, "-c", _CHILD, str(big)], check=True,
                                 capture_output=True, text=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            if r["frames"] != n:
                raise SystemExit(f"{big}: replayed {r['frames']} frames of {n}")
            kept = r["samples"] + r["track_points"] + r["targets"]
            line = (f"{big.stat().st_size / 1e9:7.2f}GB {n:11,d} {r['seconds']:9.1f} "
                    f"{n / r['seconds']:10,.0f} {r['rss_before_kb'] / 1024:9.0f}MB "
                    f"{r['rss_peak_kb'] / 1024:7.0f}MB {kept:10,d}")
            if args.cli:
                cli_s, cli_kb = _peak_of([sys.executable, "-m", "gcs.cli", "replay", str(big),
                                          "--json", "--no-fit"])
                line += f"  {cli_s:5.0f}  {cli_kb / 1024:6.0f}MB"
            if args.outputs:
                folder = tmp / f"{gb:g}GB-out"
                out_s, out_kb = _peak_of([sys.executable, "-m", "gcs.cli", "replay", str(big),
                                          "--json", "--out", str(folder)])
                files = sum(f.stat().st_size for f in folder.iterdir())
                line += f"  {out_s:7.0f}  {out_kb / 1024:8.0f}MB  {files / 1e9:4.2f}GB"
                shutil.rmtree(folder)
            print(line, flush=True)
            big.unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"(this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB peak)")


if __name__ == "__main__":
    main()
