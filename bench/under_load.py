"""Run a command while CPU-bound processes compete for the machine, then stop them.

A field laptop runs a browser, a tile server and a radio bridge beside the ground station;
this is the repeatable stand-in. It starts ``--hogs`` busy-looping Python processes at
normal priority, runs the command, stops the hogs (also when the command fails or this
script is interrupted) and prints one line: exit status, wall time, load average.

    python bench/under_load.py -- locus fly --sim 6 --quiet
    python bench/under_load.py --hogs 2 --repeat 5 -- locus fly --sim 10 --speedup 10 --quiet
    python bench/under_load.py -- python -m pytest -q

Exit status: 0 if every run of the command exited 0, else 1.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

HOG = "while True: pass"


def start_hogs(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", HOG], stdin=subprocess.DEVNULL) for _ in range(n)]


def stop_hogs(hogs: list[subprocess.Popen]) -> None:
    for h in hogs:
        if h.poll() is None:
            h.terminate()
    for h in hogs:
        try:
            h.wait(timeout=5)
        except subprocess.TimeoutExpired:
            h.kill()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hogs", type=int, default=2, help="CPU-bound processes beside the command (default 2)")
    p.add_argument("--repeat", type=int, default=1, help="run the command this many times (default 1)")
    p.add_argument("--out", help="append one line per run to this file")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND ...")
    args = p.parse_args(argv)
    cmd = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not cmd:
        p.error("no command given (put it after --)")
    hogs = start_hogs(args.hogs)
    failures = 0
    try:
        time.sleep(1.0)  # let the hogs get going
        for k in range(args.repeat):
            t0 = time.monotonic()
            rc = subprocess.call(cmd)
            wall = time.monotonic() - t0
            load = os.getloadavg()
            line = (f"run {k + 1}/{args.repeat}: exit {rc}, {wall:.1f} s wall, {args.hogs} hogs, "
                    f"load {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}: {' '.join(cmd)}")
            print(line, flush=True)
            if args.out:
                with open(args.out, "a") as fh:
                    fh.write(line + "\n")
            failures += rc != 0
    except KeyboardInterrupt:
        failures += 1
    finally:
        stop_hogs(hogs)
    return 1 if failures else 0


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    sys.exit(main())
