"""Fake trial functions for the experiment runner: deterministic functions of each trial's
seed, with the signature of :func:`mavlink_sim.batch.run_trials`.

They live at module level so that worker processes (``spawn``) and ``locus experiment``
subprocesses (with ``tests/`` on ``PYTHONPATH``) can load them by name, as
``support.trials:fake_trials``; the orchestration is what the tests check, not the trials.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import fields

import numpy as np

from mavlink_sim.experiments.trials import SimConfig, TrialRecord, TrialSpec, trial_seed

__all__ = ["FAKE", "fake_record", "fake_trials", "gated_fake_trials", "slow_fake_trials"]

FAKE = "support.trials:fake_trials"
SPEC_FIELDS = [f.name for f in fields(TrialSpec)]


def fake_record(spec: TrialSpec, config: SimConfig) -> TrialRecord:
    """A plausible, deterministic outcome drawn from the trial's own seed."""
    rng = np.random.default_rng(trial_seed(spec))
    p_loss = min(1.0, 3000 * spec.p_f + 30 * spec.p_p)
    found = bool(rng.random() >= p_loss)
    scale_s = 300.0 if spec.algorithm == "locus" else 200.0 + 40.0 * spec.n_drones
    t_contact_s = float(rng.exponential(scale_s))
    t_max_flux_s = t_contact_s + float(rng.exponential(scale_s / 2)) if found else math.nan
    return TrialRecord(
        **{name: getattr(spec, name) for name in SPEC_FIELDS},
        found=found,
        t_contact_s=t_contact_s,
        t_max_flux_s=t_max_flux_s,
        drones_lost=int(rng.integers(0, spec.n_drones + 1)),
        heals=int(rng.integers(0, 5)),
        healing_s=float(rng.random() * 60),
        distance_m=float(rng.random() * 1000 * config.r_max_m),
        end_reason="found" if found else "all lost",
        source_x_m=float(rng.uniform(-100, 100)),
        source_y_m=float(rng.uniform(-100, 100)),
    )


def fake_trials(specs: list[TrialSpec], config: SimConfig) -> list[TrialRecord]:
    """Trial function with the signature of ``mavlink_sim.batch.run_trials``."""
    return [fake_record(spec, config) for spec in specs]


def slow_fake_trials(specs: list[TrialSpec], config: SimConfig) -> list[TrialRecord]:
    """``fake_trials`` taking 50 ms per trial, so a run can be interrupted midway."""
    time.sleep(0.05 * len(specs))
    return fake_trials(specs, config)


def gated_fake_trials(specs: list[TrialSpec], config: SimConfig) -> list[TrialRecord]:
    """``fake_trials``, but the chunks of every point except point 0 wait until the file
    named by ``$LOCUS_TEST_GATE`` exists (when it is set): a run that a test can interrupt
    at a known place, however fast or slow the machine is."""
    gate = os.environ.get("LOCUS_TEST_GATE")
    if gate and any(s.point != 0 for s in specs):
        while not os.path.exists(gate):
            time.sleep(0.01)
    return fake_trials(specs, config)
