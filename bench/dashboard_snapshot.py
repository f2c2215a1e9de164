"""What one dashboard snapshot costs the ground station's event loop, during a real flight.

Flies an emulated survey (``run_flight`` with ``--sim``, the emulator in its own process)
with the dashboard on, and times, every 0.25 s of wall time, what the server does for one
push: the snapshot (vehicle rows, positions, tree, geometry), the new samples and events,
encoded once for all pages; a page's increments; and the increments of a page that has
seen nothing yet (every sample and event so far: the largest message).

    python bench/dashboard_snapshot.py --vehicles 20 --speedup 10 --duration 600
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
import time
from pathlib import Path

from gcs.cli.emulator import SimSetup
from gcs.config import load_config
from gcs.dashboard.server import _dumps
from gcs.session import run_flight


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--duration", type=float, default=600.0, help="mission seconds (simulated)")
    args = ap.parse_args()
    cfg = load_config(None, {"mission.max_duration_s": args.duration})
    times_ms: list[float] = []
    sizes: list[tuple[int, int]] = []
    parts: list[tuple[float, float]] = []

    async def fly(out: Path) -> None:
        holder: dict = {}

        async def sample() -> None:
            while True:
                await asyncio.sleep(0.25)
                src = holder["server"].source
                if src.view is None:
                    continue
                t0 = time.perf_counter()
                shared = _dumps(src.snapshot())  # once per push, for every page
                t1 = time.perf_counter()
                _dumps({"samples_add": src.samples()[-10:], "events_add": src.events()[-1:]})
                t2 = time.perf_counter()
                full = _dumps({"samples_add": src.samples(), "events_add": src.events()})
                t3 = time.perf_counter()
                times_ms.append((t1 - t0) * 1e3)
                parts.append(((t2 - t1) * 1e3, (t3 - t2) * 1e3))
                sizes.append((len(shared), len(full)))

        def started(server) -> None:
            holder["server"] = server
            holder["task"] = asyncio.ensure_future(sample())

        sim = SimSetup(vehicles=args.vehicles, speedup=args.speedup, faults=["--kill", "3@150"])
        try:
            await run_flight(cfg, out_dir=out, sim=sim, dashboard="127.0.0.1:0", on_dashboard=started)
        finally:
            holder["task"].cancel()

    with tempfile.TemporaryDirectory() as tmp:
        asyncio.run(fly(Path(tmp)))
    times_ms.sort()
    p99 = times_ms[int(0.99 * (len(times_ms) - 1))]
    print(f"{args.vehicles} vehicles, speed-up {args.speedup:g}, {len(times_ms)} pushes")
    print(f"  snapshot + JSON (once per push): median {statistics.median(times_ms):.2f} ms, "
          f"p99 {p99:.2f} ms, max {times_ms[-1]:.2f} ms, up to {max(s[0] for s in sizes) / 1024:.0f} KiB")
    print(f"  a page's increments: median {statistics.median(p[0] for p in parts):.2f} ms")
    print(f"  a new page's first increments (every sample and event so far): median "
          f"{statistics.median(p[1] for p in parts):.2f} ms, up to {max(s[1] for s in sizes) / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
