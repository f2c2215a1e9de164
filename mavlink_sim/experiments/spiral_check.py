"""The blind-spot check: LoCUS's paper spiral (12 deg) against the golden-shifted one.

``python -m mavlink_sim.experiments.spiral_check blind`` re-flies the exp2 trials whose
LoCUS swarms never touched the plume with the 12 deg spiral (trial 21 at N = 2-4, trial
74 at N = 5-7, seed 0, the committed run's configurations and seeds) with both spirals.
``python -m mavlink_sim.experiments.spiral_check cost --trials K`` flies the first ``K``
trials of exp1 and exp2 at N = 5, 10 and 20 (LoCUS-heal, no failures) with both and
prints successes and mean times under both success definitions: what the golden shift
costs where the paper's spiral has no blind spot.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from mavlink_sim.batch import run_trials
from mavlink_sim.experiments.grid import define_experiments
from mavlink_sim.experiments.trials import SimConfig, TrialRecord, TrialSpec

BLIND = {21: (2, 3, 4), 74: (5, 6, 7)}
"""exp2 trial -> the sizes at which LoCUS-heal timed out without a plume contact."""
SPIRALS = ("12deg", "golden")


def locus_specs(experiment: str, sizes: tuple[int, ...], trials: list[int], seed: int = 0
                ) -> list[TrialSpec]:
    """The LoCUS-heal specs of ``experiment`` (paper grid) at ``sizes`` and trial indices."""
    (exp,) = define_experiments([experiment])
    return [pt.spec(k, seed) for pt in exp.points()
            if pt.label == "LoCUS-heal" and pt.n_drones in sizes for k in trials]


def blind_specs() -> list[TrialSpec]:
    return [s for trial, sizes in BLIND.items() for s in locus_specs("exp2", sizes, [trial])]


def fly(specs: list[TrialSpec], spiral: str) -> tuple[list[TrialRecord], float]:
    """Records of ``specs`` flown with ``spiral``, and the CPU seconds they took."""
    t0 = time.process_time()
    records = [r for s in specs for r in run_trials([s], SimConfig(spiral=spiral))]
    return records, time.process_time() - t0


def _minutes(seconds: list[float]) -> str:
    values = [s for s in seconds if not math.isnan(s)]
    return f"{statistics.fmean(values) / 60:.2f}" if values else "-"


def blind() -> None:
    specs = blind_specs()
    for spiral in SPIRALS:
        records, cpu_s = fly(specs, spiral)
        print(f"spiral {spiral} ({cpu_s:.0f} CPU-s):")
        for r in records:
            print(f"  exp2 trial {r.trial} N = {r.n_drones}: {r.end_reason}; contact "
                  f"{_minutes([r.t_contact_reading_s])} min, pass {_minutes([r.t_max_flux_s])}"
                  f" min, reading {_minutes([r.t_reading_s])} min")


def cost(trials: int) -> None:
    groups = [(e, n) for e in ("exp1", "exp2") for n in (5, 10, 20)]
    print(f"LoCUS-heal, no failures, trials 0..{trials - 1} of each experiment and size "
          f"({len(groups) * trials} trials per spiral)")
    print("| experiment | N | spiral | found (pass) | found (reading) | mean contact (reading) "
          "| mean pass | mean reading | CPU-s |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for experiment, n in groups:
        specs = locus_specs(experiment, (n,), list(range(trials)))
        for spiral in SPIRALS:
            records, cpu_s = fly(specs, spiral)
            print(f"| {experiment} | {n} | {spiral} | {sum(r.found for r in records)} "
                  f"| {sum(bool(r.found_reading) for r in records)} "
                  f"| {_minutes([r.t_contact_reading_s for r in records if r.found_reading])} "
                  f"| {_minutes([r.t_max_flux_s for r in records])} "
                  f"| {_minutes([r.t_reading_s for r in records])} | {cpu_s:.0f} |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("blind", help="re-fly the blind-spot trials of exp2")
    c = sub.add_parser("cost", help="both spirals on the first K trials, N = 5, 10, 20")
    c.add_argument("--trials", type=int, default=25, metavar="K")
    args = parser.parse_args(argv)
    if args.what == "blind":
        blind()
    else:
        cost(args.trials)


if __name__ == "__main__":
    main()
