"""CPU-seconds of a scaled-down ``locus experiment`` run, by experiment and algorithm.

Runs the trials of ``locus experiment all --trials T`` (or the experiments named) in this
process, chunked as the experiment runner chunks them, and prints the CPU time of each
(experiment, algorithm) and the total (``time.process_time``: CPU, not wall time, so that
other work on a shared machine matters less). Records are not written.

``--every K`` runs instead one chunk in K of the *full-scale* run (100 trials a point,
chunks of 25 as the runner makes them; chunks 0, K, 2K, ...) and projects the full run's
CPU time as K times the sample's: MoBS shares one simulator per chunk, so its cost per
trial at 2 trials a point (chunks of 2) is not its cost at full scale.

Usage::

    python bench/experiment_cpu.py --trials 2                  # exp1-exp4, 888 trials
    python bench/experiment_cpu.py --trials 1 exp4 --algorithm locus
    python bench/experiment_cpu.py --every 20                  # 1/20 of the full exp1-exp4 run
"""

from __future__ import annotations

import argparse
import collections
import time

from mavlink_sim import batch
from mavlink_sim.experiments.grid import define_experiments
from mavlink_sim.experiments.runner import make_chunks
from mavlink_sim.experiments.trials import SimConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiments", nargs="*", default=["exp1", "exp2", "exp3", "exp4"])
    parser.add_argument("--trials", type=int, default=2, help="trials per point")
    parser.add_argument("--algorithm", help="only this algorithm's trials (locus, mobs, ...)")
    parser.add_argument("--min-p-p", type=float, default=0.0,
                        help="only trials with an in-plume failure rate at least this")
    parser.add_argument("--every", type=int, metavar="K",
                        help="one chunk in K of the full-scale run (ignores --trials); "
                             "prints the projected full-run CPU time")
    args = parser.parse_args()
    if args.every is not None and args.every < 1:
        parser.error("--every must be at least 1")
    cpu: collections.Counter = collections.Counter()
    count: collections.Counter = collections.Counter()
    t0 = time.process_time()
    scale = {} if args.every is None else {"trials": 100}
    for exp in define_experiments(args.experiments, **(scale or {"trials": args.trials})):
        specs = [s for s in exp.specs(seed=0)
                 if (args.algorithm is None or s.algorithm == args.algorithm)
                 and s.p_p >= args.min_p_p]
        chunks = make_chunks(specs)
        for chunk in chunks if args.every is None else chunks[::args.every]:
            start = time.process_time()
            batch.run_trials(chunk, SimConfig())
            spent = time.process_time() - start
            for spec in chunk:
                cpu[spec.experiment, spec.algorithm] += spent / len(chunk)
                count[spec.experiment, spec.algorithm] += 1
    for key in sorted(cpu):
        print(f"{key[0]} {key[1]:8} {count[key]:6d} trials {cpu[key]:8.1f} CPU-s")
    total = time.process_time() - t0
    print(f"total {sum(count.values())} trials {total:.1f} CPU-s")
    if args.every is not None:
        print(f"projected full run: {total * args.every:.0f} CPU-s "
              f"({total * args.every / 2 / 60:.1f} min on 2 workers)")


if __name__ == "__main__":
    main()
