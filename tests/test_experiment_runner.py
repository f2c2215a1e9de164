"""Experiment runner: chunks, resume, worker independence, the process pool and Dask.

The trial functions are fakes (deterministic functions of the trial's seed, in
``support.trials``): the orchestration is what is tested.
"""

from __future__ import annotations

import time

import pytest
from support.trials import FAKE, fake_trials

from mavlink_sim.experiments.grid import define_experiments, plan_specs
from mavlink_sim.experiments.runner import (
    ExperimentRun,
    RunnerError,
    load_trial_fn,
    make_chunks,
    run_chunk,
    run_chunks,
)
from mavlink_sim.experiments.store import read_records
from mavlink_sim.experiments.trials import SimConfig, TrialRecord, TrialSpec


class CountingTrials:
    """In-process fake that remembers every trial it was asked to run."""

    def __init__(self, interrupt_after_chunks: int | None = None) -> None:
        self.keys: list[tuple[str, int, int]] = []
        self.chunks = 0
        self.interrupt_after_chunks = interrupt_after_chunks

    def __call__(self, specs: list[TrialSpec], config: SimConfig) -> list[TrialRecord]:
        if self.chunks == self.interrupt_after_chunks:
            raise KeyboardInterrupt
        self.chunks += 1
        self.keys += [s.key for s in specs]
        return fake_trials(specs, config)


def small_experiments(trials: int = 10):
    return define_experiments(["exp1", "exp3"], trials=trials, sizes=(2, 3),
                              p_values=(1e-3, 1e-4))


def sorted_rows(folder) -> list[str]:
    return sorted(repr(r) for r in read_records(folder))  # repr: nan compares equal


@pytest.mark.unit
def test_chunks_group_by_point_and_split_evenly():
    exp = define_experiments(["exp1"], trials=30, sizes=(2, 3))
    specs = plan_specs(exp, seed=0)
    chunks = make_chunks(specs, chunk_trials=25)
    assert [len(c) for c in chunks] == [15, 15] * 4
    assert all(len({(s.experiment, s.point) for s in c}) == 1 for c in chunks)
    assert [s for c in chunks for s in c] == specs  # order kept, nothing lost
    assert [len(c) for c in make_chunks(specs[:7], 25)] == [7]
    assert [len(c) for c in make_chunks(specs[:26], 25)] == [13, 13]
    assert make_chunks([], 25) == []
    with pytest.raises(ValueError):
        make_chunks(specs, 0)


@pytest.mark.unit
def test_chunks_of_a_resumed_point_hold_only_its_missing_trials():
    specs = plan_specs(define_experiments(["exp1"], trials=100, sizes=(5,)), seed=0)
    missing = [s for s in specs if s.point == 1 and s.trial >= 40]
    chunks = make_chunks(missing)
    assert [len(c) for c in chunks] == [20, 20, 20]
    assert [c[0].trial for c in chunks] == [40, 60, 80]


@pytest.mark.unit
def test_resume_computes_only_the_missing_trials(tmp_path):
    exps, config = small_experiments(), SimConfig()
    interrupted = CountingTrials(interrupt_after_chunks=3)
    with ExperimentRun(tmp_path, exps, config, trial_fn=interrupted) as run:
        assert run.total == 4 * 10 + 8 * 10 and run.already_done == 0
        with pytest.raises(KeyboardInterrupt):
            run.run(workers=1, chunk_trials=5)
        assert run.ran_now == 15
    assert len(read_records(tmp_path)) == 15

    again = CountingTrials()  # the same trial function, so the same configuration
    with ExperimentRun(tmp_path, exps, config, trial_fn=again) as run:
        assert run.already_done == 15 and len(run.missing()) == 105
        assert run.run(workers=1) == 105
        assert len(run.records()) == 120
    assert set(interrupted.keys).isdisjoint(again.keys)
    assert len(again.keys) == len(set(again.keys)) == 105
    keys = [(r.experiment, r.point, r.trial) for r in read_records(tmp_path)]
    assert sorted(keys) == sorted(s.key for s in plan_specs(exps, 0))

    nothing = CountingTrials()
    with ExperimentRun(tmp_path, exps, config, trial_fn=nothing) as run:
        assert run.run(workers=1) == 0 and run.already_done == 120
    assert nothing.chunks == 0


@pytest.mark.integration
def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    exps, config = small_experiments(trials=6), SimConfig()
    for workers in (1, 2):
        with ExperimentRun(tmp_path / f"w{workers}", exps, config, trial_fn=FAKE) as run:
            run.run(workers=workers, chunk_trials=4)
    one, two = sorted_rows(tmp_path / "w1"), sorted_rows(tmp_path / "w2")
    assert len(one) == 12 * 6 and one == two
    assert (tmp_path / "w1" / "config.json").read_text() == (
        tmp_path / "w2" / "config.json").read_text()


@pytest.mark.integration
def test_pool_reports_every_chunk_once():
    specs = plan_specs(small_experiments(trials=3), seed=4)
    chunks = make_chunks(specs, 2)
    seen: list[TrialRecord] = []
    run_chunks(chunks, SimConfig(), trial_fn=fake_trials, workers=2, on_chunk=seen.extend)
    assert sorted(repr(r) for r in seen) == sorted(repr(r) for r in fake_trials(specs, SimConfig()))


@pytest.mark.integration
def test_dask_local_cluster_gives_the_same_results(tmp_path):
    distributed = pytest.importorskip("distributed")
    exps, config = small_experiments(trials=4), SimConfig()
    with ExperimentRun(tmp_path / "local", exps, config, trial_fn=FAKE) as run:
        run.run(workers=1)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with ExperimentRun(tmp_path / "dask", exps, config, trial_fn=FAKE) as run:
            seen = []
            assert run.run(scheduler=cluster.scheduler_address, chunk_trials=3,
                           on_chunk=seen.append) == 48
            assert len(seen) == 12 * 2  # 4 trials per point in chunks of at most 3: 2 + 2
    assert sorted_rows(tmp_path / "dask") == sorted_rows(tmp_path / "local")


@pytest.mark.integration
def test_unreachable_scheduler_is_one_clear_error():
    dask = pytest.importorskip("dask")
    chunks = make_chunks(plan_specs(small_experiments(trials=1), seed=0))
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(RunnerError, match="cannot connect to the Dask scheduler"):
            run_chunks(chunks, SimConfig(), trial_fn=FAKE, scheduler="tcp://127.0.0.1:9",
                       on_chunk=lambda records: None)


@pytest.mark.unit
def test_trial_function_by_import_path():
    assert load_trial_fn(FAKE) is fake_trials
    for bad, message in (("no_colon", "module:function"), ("no_such_module_xyz:f", "cannot load"),
                         ("test_experiment_runner:missing", "cannot load"),
                         ("test_experiment_runner:FAKE", "not callable")):
        with pytest.raises(RunnerError, match=message):
            load_trial_fn(bad)


@pytest.mark.unit
def test_records_that_do_not_match_their_chunk_are_refused():
    specs = plan_specs(small_experiments(trials=2), seed=0)[:2]
    assert [r.trial for r in run_chunk(FAKE, specs, SimConfig())] == [0, 1]
    with pytest.raises(RuntimeError, match="do not match"):
        run_chunk(lambda s, c: fake_trials(s[::-1], c), specs, SimConfig())
    with pytest.raises(RuntimeError, match="do not match"):
        run_chunk(lambda s, c: fake_trials(s[:1], c), specs, SimConfig())


@pytest.mark.unit
def test_bad_trial_function_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(RunnerError):
        ExperimentRun(tmp_path / "out", small_experiments(), SimConfig(), trial_fn="nope:f")
    assert not (tmp_path / "out").exists()


@pytest.mark.unit
def test_config_records_the_effective_configuration(tmp_path):
    import json

    config = SimConfig(r_min_m=2.0, r_max_m=4.0)
    with ExperimentRun(tmp_path, small_experiments(), config, seed=7, trial_fn=FAKE):
        pass
    doc = json.loads((tmp_path / "config.json").read_text())
    assert doc["seed"] == 7 and doc["trial_fn"] == FAKE
    assert doc["sim"]["r_min_m"] == 2.0 and doc["sim"]["r_max_m"] == 4.0
    assert doc["sim"]["max_ticks"] == 1_000_000
    exp1, exp3 = doc["experiments"]
    assert exp1 == {"name": "exp1", "failure_model": "none", "plume": "smooth",
                    "sizes": [2, 3], "p_values": [0.0], "variants": ["LoCUS-heal", "MoBS"],
                    "trials": 10}
    assert exp3["p_values"] == [1e-3, 1e-4] and exp3["sizes"] == [20]
    assert exp3["variants"] == ["LoCUS-heal", "LoCUS-none", "LoCUS-freeze", "MoBS"]
    assert "locus_version" in doc


# --------------------------------------------------------------------------- killed parent


def _gone(process) -> bool:
    """Exited (a zombie waiting for a reaper that is not us counts as exited)."""
    import psutil

    try:
        return not process.is_running() or process.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _wait_until(predicate, deadline_s: float, poll_s: float = 0.2) -> bool:
    end = time.monotonic() + deadline_s  # a hang guard, not a timing claim
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(poll_s)
    return True


def _kill_leftovers(processes) -> None:
    import psutil

    for p in processes:
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass


@pytest.mark.integration
def test_sigkilled_locus_experiment_leaves_no_process_behind(tmp_path):
    """The real command, two workers busy with real trials; kill -9; every child exits."""
    import subprocess
    import sys
    from pathlib import Path

    psutil = pytest.importorskip("psutil")
    locus = Path(sys.executable).with_name("locus")
    proc = subprocess.Popen(
        [str(locus), "experiment", "exp1", "--sizes", "20", "--trials", "2000",
         "--workers", "2", "--out", str(tmp_path / "out")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    parent = psutil.Process(proc.pid)
    children: list = []
    try:
        def workers_busy() -> bool:
            children[:] = parent.children(recursive=True)
            workers = [c for c in children if "spawn_main" in " ".join(c.cmdline())]
            return len(workers) == 2 and all(c.cpu_times().user > 0.5 for c in workers)

        assert _wait_until(workers_busy, 120), f"no busy workers: {proc.poll()=}"
        children[:] = parent.children(recursive=True)  # workers and multiprocessing's helpers
        assert len(children) >= 2
        proc.kill()
        proc.wait(timeout=30)
        def left() -> list:
            return [c for c in children if not _gone(c)]

        assert _wait_until(lambda: not left(), 30), (
            f"still running after the parent's SIGKILL: {[(c.pid, c.cmdline()) for c in left()]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        _kill_leftovers(children)
        proc.stderr.close()


_ORPHAN = """
import os, sys, time
import mavlink_sim.experiments.runner as runner
if sys.argv[1] == "fallback":
    runner._die_with_parent_linux = lambda sig: False  # the portable watcher alone
runner.die_with_parent(os.getppid(), poll_s=0.1)
print("ready", flush=True)
time.sleep(600)
"""

_MIDDLE = """
import subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]], stdout=subprocess.PIPE)
assert child.stdout.readline() == b"ready\\n"
print(child.pid, flush=True)
time.sleep(600)
"""


@pytest.mark.integration
@pytest.mark.parametrize("how", ["prctl", "fallback"])
def test_die_with_parent_ends_a_process_whose_parent_is_killed(how):
    import subprocess
    import sys

    psutil = pytest.importorskip("psutil")
    if how == "prctl" and not sys.platform.startswith("linux"):
        pytest.skip("PR_SET_PDEATHSIG is Linux's")
    middle = subprocess.Popen([sys.executable, "-c", _MIDDLE, _ORPHAN, how], stdout=subprocess.PIPE)
    orphan = None
    try:
        orphan = psutil.Process(int(middle.stdout.readline()))
        assert not _gone(orphan)
        middle.kill()
        middle.wait(timeout=30)
        assert _wait_until(lambda: _gone(orphan), 30), f"{how}: the orphan lives on"
    finally:
        if middle.poll() is None:
            middle.kill()
            middle.wait()
        middle.stdout.close()
        if orphan is not None:
            _kill_leftovers([orphan])


@pytest.mark.unit
def test_a_folder_of_an_earlier_version_is_reported_on_but_not_extended(tmp_path):
    import csv

    from mavlink_sim.experiments.store import READING_COLUMNS

    exps = small_experiments(trials=2)
    with ExperimentRun(tmp_path, exps, SimConfig(), trial_fn=FAKE) as run:
        run.run(workers=1)
        made = run.records()
    # Rewrite trials.csv as an earlier version wrote it: without the reading columns,
    # and one trial short.
    names = [n for n in TrialRecord.field_names() if n not in READING_COLUMNS]
    with open(tmp_path / "trials.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(names)
        for r in made[:-1]:
            w.writerow([repr(v) if isinstance(v, float) else str(v)
                        for v in (getattr(r, n) for n in names)])
    before = (tmp_path / "trials.csv").read_bytes()
    with ExperimentRun(tmp_path, exps, SimConfig(), trial_fn=FAKE) as run:
        assert len(run.records()) == len(made) - 1
        assert all(r.found_reading is None for r in run.records())
        with pytest.raises(RunnerError, match="earlier version.*lacks 1 trials"):
            run.run(workers=1)
    assert (tmp_path / "trials.csv").read_bytes() == before
    with open(tmp_path / "trials.csv", "a", newline="") as f:  # complete: nothing to run
        r = made[-1]
        csv.writer(f, lineterminator="\n").writerow(
            [repr(v) if isinstance(v, float) else str(v) for v in (getattr(r, n) for n in names)])
    with ExperimentRun(tmp_path, exps, SimConfig(), trial_fn=FAKE) as run:
        assert run.run(workers=1) == 0 and len(run.records()) == len(made)
