"""How often a MoBS trial's distance at its pass counts hops that ended after the pass.

MoBS's drones are independent, so the batch simulator handles the arrivals of up to
64 ticks together, each drone at its own tick. A hop planned in such a batch can reach
the maximum at a tick before another drone of the same trial, in the same batch, arrived:
when the pass is then taken, that drone's finished hop is already in the trial's
distance (``distance_m``; times and outcomes are not affected). This counts, for the
trials of one chunk, the passes taken with such drones.

Usage::

    python bench/mobs_pass_distance.py                        # exp2 point 11 (a committed chunk)
    python bench/mobs_pass_distance.py --experiment exp1 --point 3 --n-drones 5 --plume smooth
"""

from __future__ import annotations

import argparse

import numpy as np

from mavlink_sim import batch
from mavlink_sim.experiments.trials import SimConfig, TrialSpec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", default="exp2")
    parser.add_argument("--point", type=int, default=11)
    parser.add_argument("--n-drones", type=int, default=7)
    parser.add_argument("--plume", choices=("smooth", "perturbed"), default="perturbed")
    parser.add_argument("--trials", type=int, default=25, help="trials in the chunk")
    args = parser.parse_args()

    last_arrival: dict[int, int] = {}  # lane -> latest arrival tick handled
    passes: list[int] = []  # per pass: drones whose handled arrival came after it
    arrive, pass_ = batch.BatchSim._arrive, batch.BatchSim._pass

    def counting_arrive(self, lanes, ticks):
        for lane, tick in zip(lanes.tolist(), np.broadcast_to(ticks, lanes.shape).tolist()):
            last_arrival[lane] = max(last_arrival.get(lane, -1), tick)
        return arrive(self, lanes, ticks)

    def counting_pass(self, trial, tick):
        passes.append(sum(last_arrival.get(lane, -1) > tick for lane in trial.lanes.tolist()))
        return pass_(self, trial, tick)

    batch.BatchSim._arrive, batch.BatchSim._pass = counting_arrive, counting_pass
    specs = [TrialSpec(args.experiment, args.point, k, 0, "mobs", "-", args.n_drones, args.plume)
             for k in range(args.trials)]
    batch.run_trials(specs, SimConfig())
    late = [n for n in passes if n]
    print(f"{len(passes)} passes in {len(specs)} trials; {len(late)} taken with drones whose "
          f"arrival after the pass was already handled ({sum(late)} drones, at most "
          f"{max(late, default=0)} in one trial)")


if __name__ == "__main__":
    main()
