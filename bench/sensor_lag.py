"""The effect of the CO2 sensor's response lag and of a settle time after each arrival on the
time to the plume's maximum (issue 15), with the batch simulator at small scale.

Every condition flies the same trials (same plumes, same mission seeds: the trial index
picks them), LoCUS with healing, no failures (the batch settle does not model failures),
smooth plume. Conditions: the sensor's first-order time constant ``tau_s`` (0: the ideal
sensor) times the hover before each reading ``settle_s``. Reported per condition: trials
found within the time limit, the median time to the maximum and its paired change against
the ideal sensor without settle (median of per-trial differences over trials found in
both), and the CPU time.

Run: ``python bench/sensor_lag.py [--trials 60] [--drones 5]``; the write-up is
docs/experiments/sensor-lag.md.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mavlink_sim.batch import run_trials
from mavlink_sim.experiments.trials import SimConfig, TrialSpec
from mavlink_sim.sensor import Sba5Config

TAUS_S = (0.0, 2.0, 5.0)
SETTLES_S = (0.0, 1.0, 3.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=60, help="trials per condition (default 60)")
    ap.add_argument("--drones", type=int, default=5, help="swarm size (default 5)")
    ap.add_argument("--seed", type=int, default=2026, help="base seed (default 2026)")
    ap.add_argument("--limit-s", type=float, default=3600.0, help="trial time limit, s (default 3600)")
    args = ap.parse_args()
    if args.trials < 1 or args.drones < 1 or args.limit_s <= 0:
        ap.error("--trials, --drones and --limit-s must be positive")
    config = SimConfig(max_ticks=int(args.limit_s * 16))
    specs = [TrialSpec("sensor-lag", 0, k, args.seed, "locus", "heal", args.drones, "smooth")
             for k in range(args.trials)]
    results = {}
    cpu0 = time.process_time()
    for tau in TAUS_S:
        for settle in SETTLES_S:
            sensor = None if tau == 0 else Sba5Config(tau_s=tau, noise_ppm=0.0)
            t0 = time.process_time()
            records = run_trials(specs, config, settle_s=settle, sensor=sensor)
            results[(tau, settle)] = (np.array([r.t_max_flux_s for r in records]), time.process_time() - t0)
    base, _ = results[(0.0, 0.0)]
    print(f"{args.trials} trials per condition, {args.drones} drones, LoCUS heal, smooth plume, no failures, "
          f"limit {args.limit_s:g} s, seed {args.seed}")
    print(f"{'tau_s':>6} {'settle_s':>8} {'found':>7} {'median t_max s':>15} {'paired change s':>16} "
          f"{'(IQR)':>16} {'CPU s':>6}")
    for (tau, settle), (t, cpu) in results.items():
        found = np.isfinite(t)
        both = found & np.isfinite(base)
        d = t[both] - base[both]
        med = np.median(t[found]) if found.any() else float("nan")
        q1, q2, q3 = np.percentile(d, [25, 50, 75]) if len(d) else (float("nan"),) * 3
        print(f"{tau:6.1f} {settle:8.1f} {found.sum():3d}/{len(t):<3d} {med:15.1f} {q2:+16.1f} "
              f"{f'[{q1:+.1f}, {q3:+.1f}]':>16} {cpu:6.1f}")
    print(f"total CPU {time.process_time() - cpu0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
