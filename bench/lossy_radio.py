"""Fly emulated surveys over a lossy radio and tabulate what the ground station made of it.

For each seed, ``locus fly --sim N --loss PCT --seed K`` (no vehicle is made to fail), and
from its JSON events and summary.json: STALE and LOST declarations (all of them false: no
fault was scheduled), how the survey ended, how many vehicles were still in it, and the
distance of the estimate (or of the best reading) from the true maximum.

    python bench/lossy_radio.py --loss 10 --seeds 1-10
    python bench/lossy_radio.py --loss 20 --seeds 1-10 --vehicles 6 --out /tmp/lossy

Prints a Markdown table (the one in docs/performance.md) and a verdict line per criterion
of issue 12: no false LOST at 10 %; at 20 %, the survey completes with at least N-1 of N
vehicles in at least 9 of 10 runs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LOCUS = shutil.which("locus") or str(Path(sys.executable).with_name("locus"))


def seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def fly(vehicles: int, loss: float, seed: int, speedup: float, out: Path) -> dict:
    t0 = time.monotonic()
    res = subprocess.run([LOCUS, "fly", "--sim", str(vehicles), "--loss", repr(loss), "--seed", str(seed),
                          "--speedup", repr(speedup), "--log-style", "json", "--out", str(out)],
                         capture_output=True, text=True)
    wall = time.monotonic() - t0
    events = []
    for line in res.stdout.splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    names = [e.get("event", "") for e in events]
    row = {"seed": seed, "exit": res.returncode, "wall_s": wall,
           "stale": sum(n.endswith("link STALE") for n in names),
           "lost": sum(n.endswith("link LOST") for n in names)}
    summary_path = out / "summary.json"
    if summary_path.exists():
        s = json.loads(summary_path.read_text())
        row.update(end=s.get("end_reason"), outcome=s.get("outcome"), live=len(s.get("live_at_end") or []),
                   dist=s.get("distance_to_true_max_m"),
                   best_dist=(s.get("best_reading") or {}).get("distance_to_true_max_m"))
    else:
        row.update(end=res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "?", outcome=None,
                   live=0, dist=None, best_dist=None)
    return row


def fmt(x, nd=1):
    return "-" if x is None else f"{x:.{nd}f}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--loss", type=float, required=True, help="frame loss on every link, percent")
    p.add_argument("--seeds", type=seeds, default=seeds("1-10"), help="e.g. 1-10 (default)")
    p.add_argument("--vehicles", type=int, default=6)
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--out", help="keep the run folders here (default: a temporary folder)")
    args = p.parse_args(argv)
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="lossy-"))
    base.mkdir(parents=True, exist_ok=True)
    rows = []
    print("| seed | false STALE | false LOST | end | outcome | vehicles at end | distance to true max (m) | wall (s) |")
    print("|---:|---:|---:|---|---|---:|---:|---:|")
    for seed in args.seeds:
        r = fly(args.vehicles, args.loss, seed, args.speedup, base / f"loss{args.loss:g}-seed{seed}")
        rows.append(r)
        dist = fmt(r["dist"]) if r["dist"] is not None else (f"({fmt(r['best_dist'])}, best reading)"
                                                             if r["best_dist"] is not None else "-")
        print(f"| {r['seed']} | {r['stale']} | {r['lost']} | {r['end']} | {r['outcome']} | "
              f"{r['live']} of {args.vehicles} | {dist} | {r['wall_s']:.0f} |", flush=True)
    n = len(rows)
    no_false_lost = sum(r["lost"] == 0 for r in rows)
    complete = sum(r["end"] == "converged" and r["live"] >= args.vehicles - 1 for r in rows)
    print(f"\nloss {args.loss:g} %: {no_false_lost} of {n} runs without a false LOST; "
          f"{complete} of {n} converged with at least {args.vehicles - 1} of {args.vehicles} vehicles "
          f"(run folders in {base})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
