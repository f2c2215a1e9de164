"""``locus experiment``: run the paper's experiments, resumably, and report on its claims.

The results folder (``--out``) keeps the effective configuration and one CSV row per
finished trial; running the same command again computes only the missing trials. After the
run the figures and ``report.md`` are (re)written from every stored trial.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from gcs.cli.common import UsageError, check_formation
from mavlink_sim.experiments.grid import (
    DEFAULT_P_RANGE,
    PLUMES,
    define_experiments,
    parse_experiment_names,
    parse_probabilities,
    parse_sizes,
)
from mavlink_sim.experiments.runner import DEFAULT_TRIAL_FN, ExperimentRun, RunnerError
from mavlink_sim.experiments.store import StoreError, read_records
from mavlink_sim.experiments.trials import SimConfig, TrialRecord
from mavlink_sim.failures import TICK_S
from missions.search import SPIRAL_ANGLES

__all__ = ["add_parser", "run"]

EXIT_INTERRUPTED = 130
MAX_TRIALS = 100_000
"""Most trials per point: a thousand times the paper's 100 (beyond it the run is days)."""
MAX_TICKS = 10_000_000
"""Longest trial time limit, ticks of 1/16 s: 7.2 simulated days, ten times the paper's."""
REPORT_FILE = "report.md"


def add_parser(sub: argparse._SubParsersAction) -> None:
    defaults = SimConfig()
    p = sub.add_parser(
        "experiment",
        help="run the LoCUS paper's experiments and check its claims",
        description=(
            "Run exp1 (smooth plume) and exp2 (perturbed) -- LoCUS vs MoBS without failures, "
            "N = 2..20 -- and exp3 (generic failures) and exp4 (in-plume failures) -- N = 20, "
            "LoCUS-heal, LoCUS-none, LoCUS-freeze and MoBS -- writing trials.csv, config.json, "
            "figures and report.md into --out. Running the same command again resumes."
        ),
    )
    p.add_argument("experiments", nargs="+", metavar="EXPERIMENT",
                   help="exp1, exp2, exp3, exp4, all (= exp1-4) or exp5 (LoCUS, MoBS and the hybrids)")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="results folder: new or empty, or the folder of the same command")
    p.add_argument("--trials", type=int, default=100, metavar="N",
                   help="trials per point (default 100)")
    p.add_argument("--sizes", metavar="LIST",
                   help="swarm sizes of exp1/exp2 (default 2-20) and exp5 (default 10,20,40): 5,10,20 or 2-20")
    p.add_argument("--p", metavar="LIST",
                   help="failure probabilities per tick of exp3/exp4: 1e-3,1e-4 or "
                        f"1e-1..1e-6, nine values per decade (default {DEFAULT_P_RANGE})")
    p.add_argument("--plume", choices=PLUMES,
                   help="plume of every experiment (default: exp2 perturbed, others smooth)")
    p.add_argument("--workers", type=int, metavar="K",
                   help="local worker processes (default: one per CPU)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler (tcp://HOST:PORT)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="base seed (default 0)")
    p.add_argument("--r-min", type=float, default=defaults.r_min_m, metavar="M",
                   help=f"LoCUS safety spacing, m (default {defaults.r_min_m:g})")
    p.add_argument("--r-max", type=float, default=defaults.r_max_m, metavar="M",
                   help=f"LoCUS shell spacing, m (default {defaults.r_max_m:g})")
    p.add_argument("--max-ticks", type=int, default=defaults.max_ticks, metavar="T",
                   help=f"trial time limit in ticks of 1/16 s (default {defaults.max_ticks})")
    p.add_argument("--spiral", choices=SPIRAL_ANGLES, default=defaults.spiral,
                   help="LoCUS search spiral: 12deg, the paper's (every waypoint on one of 30 "
                        "rays), or golden (each revolution turned a further 12/phi deg: no "
                        f"blind direction, same hops) (default {defaults.spiral})")
    # Test hook: another trial function, "module:function" (not part of the interface).
    p.add_argument("--trial-fn", default=DEFAULT_TRIAL_FN, help=argparse.SUPPRESS)
    p.set_defaults(run=run)


def _parsed(parse: Callable, text: str, option: str):
    try:
        return parse(text)
    except ValueError as exc:
        raise UsageError(f"{option} {text!r}: {exc}") from None


def _sim_config(args: argparse.Namespace, sizes: list[int]) -> SimConfig:
    """The simulation settings, checked for every swarm size flown (before a trial starts:
    the workers would fail far from the command line)."""
    check_formation(sizes, args.r_min, args.r_max, drones_flag="--sizes")
    if not 1 <= args.max_ticks <= MAX_TICKS:
        raise UsageError(f"--max-ticks must be in 1..{MAX_TICKS} (10^7 ticks of 1/16 s are "
                         f"7.2 simulated days, ten times the paper's limit), got {args.max_ticks}")
    return SimConfig(r_min_m=args.r_min, r_max_m=args.r_max, max_ticks=args.max_ticks,
                     spiral=args.spiral)


def _check_out(path: str) -> None:
    """Before any work: ``--out`` is a folder or a new one in an existing folder (a typo
    never creates a chain of folders); what may be in it the results store checks."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: exists and is not a folder")
    if not out.exists() and not out.parent.is_dir():
        raise UsageError(f"--out {path}: folder {out.parent} does not exist")


def _check_where(args: argparse.Namespace) -> None:
    if args.trials > MAX_TRIALS:  # "at least 1" is the grid's check
        raise UsageError(f"--trials {args.trials}: at most {MAX_TRIALS} per point (the paper "
                         "runs 100)")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers and --scheduler exclude each other (Dask has its own)")
    if args.seed < 0:
        raise UsageError(f"--seed must be a whole number >= 0, got {args.seed}")


def _command(args: argparse.Namespace, names: list[str]) -> str:
    """The command line that makes (and resumes) this run, for the report."""
    words = ["locus", "experiment", *names, "--trials", str(args.trials)]
    for option, value in (("--sizes", args.sizes), ("--p", args.p), ("--plume", args.plume),
                          ("--seed", args.seed), ("--r-min", f"{args.r_min:g}"),
                          ("--r-max", f"{args.r_max:g}"), ("--max-ticks", args.max_ticks)):
        if value is not None:
            words += [option, str(value)]
    if args.spiral != SimConfig().spiral:
        words += ["--spiral", args.spiral]
    if args.trial_fn != DEFAULT_TRIAL_FN:
        words += ["--trial-fn", args.trial_fn]
    return shlex.join([*words, "--out", args.out])


@contextmanager
def _progress_bar(total_trials: int) -> Iterator[Callable[[list[TrialRecord]], None]]:
    """A progress bar on stderr (trials done, rate, time left); silent when not a TTY."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    progress = Progress(
        TextColumn("trials"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        TextColumn("{task.fields[rate]}"), console=console, disable=not console.is_terminal,
    )
    task = progress.add_task("trials", total=total_trials, rate="")
    started_s = time.perf_counter()
    done = 0

    def advance(records: list[TrialRecord]) -> None:
        # The mean rate since the start: chunks finish in bursts, so recent samples mislead.
        nonlocal done
        done += len(records)
        rate = done / max(time.perf_counter() - started_s, 1e-9)
        left_s = (total_trials - done) / rate
        progress.update(task, completed=done,
                        rate=f"{rate:.1f} trials/s, {_duration(left_s)} left")

    with progress:
        yield advance


def _duration(seconds: float) -> str:
    minutes, secs = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}"


def run(args: argparse.Namespace) -> int:
    from mavlink_sim.experiments.figures import write_figures
    from mavlink_sim.experiments.report import write_report

    _check_out(args.out)
    try:
        names = parse_experiment_names(args.experiments)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    sizes = _parsed(parse_sizes, args.sizes, "--sizes") if args.sizes is not None else None
    p_values = _parsed(parse_probabilities, args.p, "--p") if args.p is not None else None
    _check_where(args)
    try:
        experiments = define_experiments(names, trials=args.trials, sizes=sizes,
                                         p_values=p_values, plume=args.plume)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    sim_config = _sim_config(args, sorted({n for e in experiments for n in e.sizes}))
    out = Path(args.out)
    started_s = time.perf_counter()
    try:
        experiment_run = ExperimentRun(out, experiments, sim_config, seed=args.seed,
                                       trial_fn=args.trial_fn)
    except (StoreError, RunnerError) as exc:
        raise UsageError(str(exc)) from None
    with experiment_run:
        try:
            with _progress_bar(len(experiment_run.missing())) as advance:
                experiment_run.run(workers=args.workers or os.cpu_count(),
                                   scheduler=args.scheduler, on_chunk=advance)
        except KeyboardInterrupt:
            records = None
        except RunnerError as exc:
            raise UsageError(str(exc)) from None
        else:
            records = experiment_run.records()
    if records is None:
        # Counted from the closed file: Ctrl-C may land between a chunk's write and its count.
        saved = len(read_records(out))
        print(f"locus experiment: interrupted; {saved} of {experiment_run.total} trials are "
              f"saved in {out}; run the same command again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    figures = write_figures(out, records)
    report = write_report(out / REPORT_FILE, experiments, records,
                          command=_command(args, names), figures=[f.name for f in figures],
                          time_limit_s=sim_config.max_ticks * TICK_S)
    wall_s = time.perf_counter() - started_s
    print(f"{experiment_run.ran_now} trials run now, {experiment_run.already_done} already "
          f"there, {len(records)} of {experiment_run.total} in all; wall time {wall_s:.1f} s")
    print(f"report: {report}")
    print("figures: " + (", ".join(str(f) for f in figures) or "none (no data to draw)"))
    return 0
