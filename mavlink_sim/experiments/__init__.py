"""The paper's experiments: grids of trials, durable results, parallel runs, figures, report.

Public API:

* :mod:`~mavlink_sim.experiments.trials`: :class:`SimConfig`, :class:`TrialSpec`,
  :class:`TrialRecord` and the per-trial seeds.
* :mod:`~mavlink_sim.experiments.grid`: the experiments exp1-exp4 and the parsing of sizes
  and probabilities.
* :mod:`~mavlink_sim.experiments.store`: ``config.json`` and ``trials.csv`` in a folder.
* :mod:`~mavlink_sim.experiments.runner`: chunks of trials on a process pool or Dask.
* :mod:`~mavlink_sim.experiments.report` and :mod:`~mavlink_sim.experiments.figures`.
"""

from mavlink_sim.experiments.grid import (
    EXPERIMENT_NAMES,
    Experiment,
    Point,
    Variant,
    define_experiments,
    parse_experiment_names,
    parse_probabilities,
    parse_sizes,
    plan_specs,
)
from mavlink_sim.experiments.runner import (
    DEFAULT_TRIAL_FN,
    ExperimentRun,
    RunnerError,
    load_trial_fn,
    make_chunks,
    run_chunks,
)
from mavlink_sim.experiments.store import ResultStore, StoreError, read_records
from mavlink_sim.experiments.trials import SimConfig, TrialRecord, TrialSpec

__all__ = [
    "DEFAULT_TRIAL_FN",
    "EXPERIMENT_NAMES",
    "Claim",
    "Experiment",
    "ExperimentRun",
    "Point",
    "ResultStore",
    "RunnerError",
    "SimConfig",
    "StoreError",
    "TrialRecord",
    "TrialSpec",
    "Variant",
    "check_claims",
    "define_experiments",
    "load_trial_fn",
    "make_chunks",
    "parse_experiment_names",
    "parse_probabilities",
    "parse_sizes",
    "plan_specs",
    "read_records",
    "render_report",
    "run_chunks",
    "write_report",
]

_FROM_REPORT = ("Claim", "check_claims", "render_report", "write_report")


def __getattr__(name: str):
    # The report is imported when first asked for, so that ``python -m
    # mavlink_sim.experiments.report`` runs it as a script without a second copy of it.
    if name in _FROM_REPORT:
        from mavlink_sim.experiments import report

        return getattr(report, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
