"""Benchmark: batch-simulator speed in simulated drone-seconds per CPU-second.

For each algorithm and plume, runs ``--trials`` trials of ``--drones`` drones without
failures (one chunk, as the experiment runner would hand a worker) and reports

* simulated drone-seconds: the sum over trials of (time the trial ended x drones);
* CPU seconds of this process;
* their ratio (goal: 10^6, a one-hour 20-drone mission in under 0.1 s of CPU);
* CPU milliseconds per trial.

``--repeat K`` runs each chunk K times and reports the median CPU time (the machine is
shared; one run can be off by tens of percent).

Run: ``python bench/sim_speed.py [--drones 20] [--trials 100] [--repeat 1]``.
Figures are recorded in docs/performance.md.
"""

from __future__ import annotations

import argparse
import statistics
import time

from mavlink_sim.batch import run_trials
from mavlink_sim.experiments.trials import SimConfig, TrialSpec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drones", type=int, default=20)
    parser.add_argument("--trials", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeat", type=int, default=1, help="runs per chunk (median)")
    args = parser.parse_args()
    config = SimConfig()
    print(f"{'algorithm':>9} {'plume':>9} {'trials':>6} {'drone_s':>12} {'cpu_s':>7} "
          f"{'drone_s/cpu_s':>14} {'ms/trial':>9}")
    for algorithm, healing in (("locus", "heal"), ("mobs", "-")):
        for plume in ("smooth", "perturbed"):
            specs = [TrialSpec("bench", 0, k, args.seed, algorithm, healing, args.drones, plume)
                     for k in range(args.trials)]
            times = []
            for _ in range(max(args.repeat, 1)):
                t0 = time.process_time()
                records = run_trials(specs, config)
                times.append(time.process_time() - t0)
            cpu_s = statistics.median(times)
            ended_s = sum(r.t_max_flux_s if r.found else config.max_ticks / 16 for r in records)
            drone_s = ended_s * args.drones
            print(f"{algorithm:>9} {plume:>9} {len(specs):>6} {drone_s:>12.3g} {cpu_s:>7.2f} "
                  f"{drone_s / cpu_s:>14.3g} {cpu_s / len(specs) * 1e3:>9.1f}")


if __name__ == "__main__":
    main()
