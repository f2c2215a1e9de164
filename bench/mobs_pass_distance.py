"""How often a MoBS trial's distance at its pass counts hops that ended after the pass.

MoBS's drones are independent, so the batch simulator handles the arrivals of up to
64 ticks together, each drone at its own tick. A hop planned in such a batch can reach
the maximum at a tick before another drone of the same trial, in the same batch, arrived:
when the pass is then taken, that drone's finished hop is already in the trial's
distance (``distance_m``; times and outcomes are not affected). This counts, for the
trials of one chunk, the passes taken with such drones.

Usage::

    python bench/mobs_pass_distance.py                        # exp2 point 11 (a committed chunk)
    python bench/mobs_pass_distance.py --experiment exp4 --point 43 --n-drones 20 --plume smooth \
        --p-p 0.009                                           # a committed exp4 chunk

It also counts losses after the pass tick already handled when the pass was taken (they
would be in the pass's ``drones_lost``).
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
    parser.add_argument("--p-f", type=float, default=0.0, help="generic failures per tick")
    parser.add_argument("--p-p", type=float, default=0.0, help="in-plume failures per tick")
    args = parser.parse_args()

    last_arrival: dict[int, int] = {}  # lane -> latest arrival tick handled
    lost_at: dict[int, int] = {}  # lane -> tick of its loss
    passes: list[int] = []  # per pass: drones whose handled arrival came after it
    losses: list[int] = []  # per pass: losses after it, handled before it
    arrive, fail, pass_ = batch.BatchSim._arrive, batch.BatchSim._fail, batch.BatchSim._pass

    def counting_arrive(self, lanes, ticks):
        for lane, tick in zip(lanes.tolist(), np.broadcast_to(ticks, lanes.shape).tolist()):
            last_arrival[lane] = max(last_arrival.get(lane, -1), tick)
        return arrive(self, lanes, ticks)

    def counting_fail(self, lanes, tick):
        lost_at.update((lane, tick) for lane in lanes.tolist())
        return fail(self, lanes, tick)

    def counting_pass(self, trial, tick):
        lanes = trial.lanes.tolist()
        passes.append(sum(last_arrival.get(lane, -1) > tick for lane in lanes))
        losses.append(sum(lost_at.get(lane, -1) > tick for lane in lanes))
        return pass_(self, trial, tick)

    batch.BatchSim._arrive, batch.BatchSim._fail = counting_arrive, counting_fail
    batch.BatchSim._pass = counting_pass
    specs = [TrialSpec(args.experiment, args.point, k, 0, "mobs", "-", args.n_drones, args.plume,
                       args.p_f, args.p_p) for k in range(args.trials)]
    batch.run_trials(specs, SimConfig())
    late = [n for n in passes if n]
    print(f"{len(passes)} passes in {len(specs)} trials; {len(late)} taken with drones whose "
          f"arrival after the pass was already handled ({sum(late)} drones, at most "
          f"{max(late, default=0)} in one trial); {sum(map(bool, losses))} taken with losses "
          f"after the pass already handled ({sum(losses)} drones)")


if __name__ == "__main__":
    main()
