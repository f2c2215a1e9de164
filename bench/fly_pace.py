"""One emulated `locus fly --sim` survey per flight model: simulated time to contact and to
the end of the survey, and the median time per survey waypoint, for docs/performance.md.

    .venv/bin/python bench/fly_pace.py [--vehicles 5] [--speedup 10] [--out /tmp/fly_pace]
"""

from __future__ import annotations

import argparse
import asyncio
import io
import re
from pathlib import Path

from gcs.cli.emulator import SimSetup
from gcs.config import load_config
from gcs.display import Display
from gcs.session import run_flight


def one(dynamics: str, vehicles: int, speedup: float, out: Path) -> dict:
    cfg = load_config(None, {"mission.max_duration_s": 1500.0})
    out.mkdir(parents=True)
    log = io.StringIO()
    record = asyncio.run(run_flight(cfg, out_dir=out, sim=SimSetup(vehicles=vehicles, speedup=speedup,
                                                                   dynamics=dynamics),
                                    display=Display("plain", stream=log)))
    text = log.getvalue()

    def at(pattern: str) -> float | None:
        m = re.search(r"^\s*([0-9.]+) s  " + pattern, text, re.M)
        return float(m.group(1)) if m else None

    contact, ended = at("plume contact"), at("survey ended")
    waypoints = record.extra.get("waypoints")
    return {"dynamics": dynamics, "contact_s": contact, "survey_end_s": ended,
            "losses": len(record.losses), "waypoints": waypoints,
            "per_waypoint_s": (ended / waypoints) if ended and waypoints else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=5)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--out", default="/tmp/fly_pace")
    args = ap.parse_args()
    for dyn in ("trapezoid", "arducopter"):
        print(one(dyn, args.vehicles, args.speedup, Path(args.out) / dyn), flush=True)


if __name__ == "__main__":
    main()
