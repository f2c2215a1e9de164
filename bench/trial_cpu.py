"""CPU time of formation trials (LoCUS, the hybrids) by how they ended.

A formation trial runs alone in its simulator (``run_trials``), so its CPU time is its
own. This runs one trial in ``--every`` K of an experiment's full-scale trials of one
algorithm, one at a time, and prints the CPU seconds (``time.process_time``) by healing
mode, end reason and the two success definitions, largest first: which trials the time
goes to.

Usage::

    python bench/trial_cpu.py exp4                    # LoCUS, one trial in 10
    python bench/trial_cpu.py exp3 --every 20
    python bench/trial_cpu.py exp5 --algorithm spokes-recruit
"""

from __future__ import annotations

import argparse
import collections
import sys
import time

from mavlink_sim import batch
from mavlink_sim.experiments.grid import define_experiments, parse_experiment_names
from mavlink_sim.experiments.trials import SimConfig


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiment", help="exp1 .. exp5")
    parser.add_argument("--algorithm", default="locus",
                        help=f"a formation algorithm: {', '.join(batch.FORMATION_ALGORITHMS)} "
                             "(default locus)")
    parser.add_argument("--every", type=int, default=10, metavar="K",
                        help="one trial in K of the full-scale run (default 10)")
    args = parser.parse_args()
    if args.every < 1:
        parser.error("--every must be at least 1")
    if args.algorithm not in batch.FORMATION_ALGORITHMS:
        parser.error(f"--algorithm must be a formation algorithm "
                     f"({', '.join(batch.FORMATION_ALGORITHMS)}): MoBS trials share a simulator")
    try:
        names = parse_experiment_names([args.experiment])
    except ValueError as exc:
        parser.error(str(exc))
    specs = [s for exp in define_experiments(names) for s in exp.specs(seed=0)
             if s.algorithm == args.algorithm][::args.every]
    if not specs:
        parser.error(f"{args.experiment} has no {args.algorithm} trials")
    batch.run_trials(specs[:1], SimConfig())  # imports and compiled kernels loaded: not counted
    cpu: collections.Counter = collections.Counter()
    count: collections.Counter = collections.Counter()
    for spec in specs:
        start = time.process_time()
        (record,) = batch.run_trials([spec], SimConfig())
        key = (spec.healing, record.end_reason, "pass" if record.found else "no pass",
               "reading" if record.found_reading else "no reading")
        cpu[key] += time.process_time() - start
        count[key] += 1
    total = sum(cpu.values())
    print(f"{args.experiment} {args.algorithm}: {len(specs)} trials (one in {args.every}), "
          f"{total:.1f} CPU-s")
    for key, spent in cpu.most_common():
        print(f"  {' / '.join(key):48s} {count[key]:5d} trials ({100 * count[key] / len(specs):4.1f} %) "
              f"{spent:7.1f} CPU-s ({100 * spent / total:4.1f} %), {1000 * spent / count[key]:6.1f} ms each")
    return 0


if __name__ == "__main__":
    sys.exit(main())
