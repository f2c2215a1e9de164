"""Wall and CPU time of the full-scale experiment grid, and its records against a reference.

Runs every trial of ``locus experiment all`` (or the experiments named) at full scale, in
chunks as the runner cuts them, on ``--workers`` processes of the runner's pool
(:func:`mavlink_sim.experiments.runner.run_chunks`), keeping the records in memory (no
results folder is written). It prints the wall time, the CPU time of this process and of
its workers, and how many records differ from a reference CSV, field by field (floats by
``repr``, as the results store writes them).

``--pass-only`` ends every trial at its pass (``run_trials(..., until_reading=False)``):
the work the experiments did before they flew each passed trial on to a reading, which is
what the code of the issue's "8 min 30 s" run did. Only the columns such a run writes are
compared then (the "reading" columns are unknown in it). The reference may be the
committed run (the default) or a ``trials.csv`` of any other run, for example one made by
an older commit: only the columns both have are compared.

Usage::

    python bench/experiment_full.py                       # exp1-exp4, as the experiments run
    python bench/experiment_full.py --pass-only           # the same trials, ended at the pass
    python bench/experiment_full.py --pass-only --against OLD_RUN/trials.csv
    python bench/experiment_full.py exp5 --against docs/experiments/exp5/trials.csv.gz
    python bench/experiment_full.py exp1 --trials 1 --workers 1   # a quick check: 38 trials

Exits 1 when a record differs from the reference or is missing from it.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import resource
import sys
import time
from dataclasses import asdict
from pathlib import Path

from mavlink_sim import batch
from mavlink_sim.experiments.grid import define_experiments, parse_experiment_names
from mavlink_sim.experiments.runner import make_chunks, run_chunks
from mavlink_sim.experiments.trials import SimConfig, TrialSpec

COMMITTED = Path(__file__).resolve().parent.parent / "docs" / "experiments" / "trials.csv.gz"
READING_COLUMNS = ("found_reading", "t_reading_s", "t_contact_reading_s")


def run_trials_pass_only(specs: list[TrialSpec], config: SimConfig) -> list:
    """:func:`mavlink_sim.batch.run_trials`, every trial ended at its pass."""
    return batch.run_trials(specs, config, until_reading=False)


def _read_rows(path: Path) -> list[dict[str, str]]:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as f:
        return list(csv.DictReader(f))


def _text(value: object) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def compare(records: list, rows: list[dict[str, str]], skip: tuple[str, ...]) -> tuple[int, int]:
    """Records that differ from the reference rows (by experiment, point and trial) in a
    column both have, outside ``skip``; and records the reference does not have."""
    wanted = {(r["experiment"], r["point"], r["trial"]): r for r in rows}
    differing = missing = shown = 0
    for record in records:
        got = {k: _text(v) for k, v in asdict(record).items()}
        row = wanted.get((got["experiment"], got["point"], got["trial"]))
        if row is None:
            missing += 1
            continue
        diff = [name for name, text in row.items()
                if name in got and name not in skip and got[name] != text]
        if diff:
            differing += 1
            if shown < 10:
                shown += 1
                print(f"DIFF {got['experiment']} p{got['point']} t{got['trial']}: "
                      + ", ".join(f"{n} {row[n]} != {got[n]}" for n in diff[:4]))
    return differing, missing


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiments", nargs="*", default=["exp1", "exp2", "exp3", "exp4"])
    parser.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    parser.add_argument("--trials", type=int, default=100, metavar="N",
                        help="trials per point (default 100, the full scale): the first N "
                             "trials of each point, the same trials as at full scale")
    parser.add_argument("--pass-only", action="store_true",
                        help="end every trial at its pass, as before trials flew on to a reading")
    parser.add_argument("--against", type=Path, default=COMMITTED, metavar="CSV",
                        help="reference trials.csv or trials.csv.gz (default: the committed run)")
    args = parser.parse_args()
    if args.workers < 1:
        parser.error("--workers must be at least 1")
    if args.trials < 1:
        parser.error("--trials must be at least 1")
    if not args.against.is_file():
        parser.error(f"no reference file {args.against}")
    try:
        experiments = define_experiments(parse_experiment_names(args.experiments),
                                         trials=args.trials)
    except ValueError as exc:
        parser.error(str(exc))
    try:
        rows = _read_rows(args.against)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        parser.error(f"cannot read {args.against}: {exc}")
    if not rows or not {"experiment", "point", "trial"} <= rows[0].keys():
        parser.error(f"{args.against} is not a trials.csv: no experiment, point and trial columns")
    chunks = [c for exp in experiments for c in make_chunks(exp.specs(seed=0))]
    trial_fn = run_trials_pass_only if args.pass_only else "mavlink_sim.batch:run_trials"
    records: list = []
    wall0, cpu0 = time.perf_counter(), time.process_time()
    run_chunks(chunks, SimConfig(), trial_fn=trial_fn, workers=args.workers,
               on_chunk=records.extend)
    wall = time.perf_counter() - wall0
    cpu_self = time.process_time() - cpu0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_workers = children.ru_utime + children.ru_stime
    differing, missing = compare(records, rows, READING_COLUMNS if args.pass_only else ())
    mode = "ended at the pass" if args.pass_only else "flown on to a reading"
    print(f"{len(records)} trials ({mode}) on {args.workers} worker(s): wall "
          f"{int(wall // 60)} min {wall % 60:.0f} s, CPU {cpu_self + cpu_workers:.0f} s "
          f"(workers {cpu_workers:.0f} s)")
    print(f"against {args.against}: {len(records) - differing - missing} identical, "
          f"{differing} differing, {missing} not in it")
    return 1 if differing or missing else 0


if __name__ == "__main__":
    sys.exit(main())
