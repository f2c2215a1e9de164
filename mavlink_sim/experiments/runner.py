"""Run an experiment's missing trials in chunks, in-process, on a process pool or on Dask.

Theory of operation
-------------------
:class:`ExperimentRun` opens the results folder (:class:`ResultStore`), lists the trials the
configuration plans, and keeps those without a record: a rerun of the same command resumes.
:func:`make_chunks` groups the missing trials by point (a chunk never mixes points, so the
trial function may vectorise across it) into chunks of at most ``chunk_trials`` trials,
split evenly, so the work balances over the workers. Each finished chunk is appended to the
store (and made durable) in the parent process before the next one is reported.

A trial function has the signature of ``mavlink_sim.batch.run_trials``::

    trial_fn(specs: list[TrialSpec], config: SimConfig) -> list[TrialRecord]

It returns one record per spec, in the order given, and must derive every random choice
from the spec (:func:`~mavlink_sim.experiments.trials.trial_seed`), never from the chunk it
came in or the worker running it: that is what makes results independent of the number of
workers and of how a resumed run is chunked. It is named by an import path
``"module:function"`` (picklable, and imported afresh by each worker) or passed as a
module-level callable.

Where chunks run:

* ``workers == 1``: in this process, one chunk after the other.
* ``workers > 1``: a :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` start
  method, so no lock held by a thread of this process is inherited). Workers ignore SIGINT;
  on Ctrl-C the parent cancels the queued chunks, stops the workers and re-raises
  :class:`KeyboardInterrupt`. Chunks already stored stay stored. (A script that calls this
  with ``workers > 1`` needs the usual ``if __name__ == "__main__":`` guard of ``spawn``.)
* ``scheduler`` given: a Dask distributed cluster (``distributed.Client(scheduler)``); its
  workers must be able to import ``locus-gcs`` and the trial function.

Nothing outlives the parent. A parent killed outright (SIGKILL, the OOM killer) cannot
stop its pool, and a pool worker never notices on its own: it waits on a queue whose write
end it holds itself. So each worker, first thing (:func:`_worker_init`), asks Linux to send
it SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``; Linux sends it when the
*thread* that started the worker ends, which is the one blocked in :func:`run_chunks` for
the pool's whole life), checks the parent did not die before that, and starts a daemon
thread that polls ``os.getppid()`` (the portable fallback: an orphan is re-parented). The
only other helper process, multiprocessing's resource tracker, exits when the last
process holding its pipe (parent and workers) is gone. The Dask path starts no process
here: the ``Client`` connects to a scheduler someone else runs, which forgets this client's
chunks when its connection drops.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from itertools import groupby
from pathlib import Path
from typing import Any

from mavlink_sim.experiments.grid import Experiment, plan_specs
from mavlink_sim.experiments.store import ResultStore
from mavlink_sim.experiments.trials import SimConfig, TrialRecord, TrialSpec

__all__ = [
    "DEFAULT_CHUNK_TRIALS",
    "DEFAULT_TRIAL_FN",
    "ExperimentRun",
    "RunnerError",
    "TrialFn",
    "die_with_parent",
    "load_trial_fn",
    "make_chunks",
    "run_chunk",
    "run_chunks",
    "run_config",
]

TrialFn = Callable[[list[TrialSpec], SimConfig], list[TrialRecord]]
DEFAULT_TRIAL_FN = "mavlink_sim.batch:run_trials"
DEFAULT_CHUNK_TRIALS = 25
ChunkCallback = Callable[[list[TrialRecord]], None]


class RunnerError(Exception):
    """The run cannot start: an unknown trial function or an unreachable scheduler."""


def load_trial_fn(path: str) -> TrialFn:
    """Import a trial function named ``"package.module:function"``.

    Raises:
        RunnerError: when the name is malformed, the module does not import, or the
            attribute is missing or not callable.
    """
    module_name, colon, attr = path.partition(":")
    if not (colon and module_name and attr):
        raise RunnerError(f"trial function {path!r} is not of the form module:function")
    try:
        fn = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise RunnerError(f"cannot load the trial function {path}: {exc}") from None
    if not callable(fn):
        raise RunnerError(f"trial function {path} is not callable")
    return fn


def _name_of(trial_fn: TrialFn | str) -> str:
    if isinstance(trial_fn, str):
        return trial_fn
    qualname = getattr(trial_fn, "__qualname__", type(trial_fn).__qualname__)
    return f"{trial_fn.__module__}:{qualname}"


def _version() -> str:
    try:
        return importlib.metadata.version("locus-gcs")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def run_config(
    experiments: Sequence[Experiment], sim_config: SimConfig, *, seed: int,
    trial_fn: TrialFn | str = DEFAULT_TRIAL_FN,
) -> dict[str, Any]:
    """The effective configuration of a run, as written to ``config.json``."""
    return {
        "locus_version": _version(),
        "seed": seed,
        "trial_fn": _name_of(trial_fn),
        "experiments": [exp.as_config() for exp in experiments],
        "sim": _sim_settings(sim_config),
    }


def _sim_settings(sim_config: SimConfig) -> dict[str, Any]:
    """``SimConfig`` as written to ``config.json``: settings added after the committed
    runs are left out at their defaults, so those runs' folders resume."""
    settings = asdict(sim_config)
    if settings["spiral"] == SimConfig().spiral:
        del settings["spiral"]
    return settings


def make_chunks(specs: Sequence[TrialSpec],
                chunk_trials: int = DEFAULT_CHUNK_TRIALS) -> list[list[TrialSpec]]:
    """Group trials by point, keeping their order, into chunks of at most ``chunk_trials``.

    A point's trials are split into equal parts (30 trials and a limit of 25 give 15 + 15),
    so no chunk is a small remainder.
    """
    if chunk_trials < 1:
        raise ValueError(f"chunk_trials must be at least 1, got {chunk_trials}")
    chunks = []
    for _, group in groupby(specs, key=lambda s: (s.experiment, s.point)):
        trials = list(group)
        parts = -(-len(trials) // chunk_trials)
        bounds = [len(trials) * i // parts for i in range(parts + 1)]
        chunks.extend(trials[lo:hi] for lo, hi in zip(bounds, bounds[1:]))
    return chunks


def _key(record: TrialRecord) -> tuple[str, int, int]:
    return (record.experiment, record.point, record.trial)


def run_chunk(trial_fn: TrialFn | str, specs: list[TrialSpec],
              config: SimConfig) -> list[TrialRecord]:
    """Run one chunk (in whatever process this is called) and check the records match."""
    fn = load_trial_fn(trial_fn) if isinstance(trial_fn, str) else trial_fn
    records = list(fn(list(specs), config))
    if [_key(r) for r in records] != [s.key for s in specs]:
        raise RuntimeError(
            f"trial function {_name_of(trial_fn)} returned {len(records)} records that do "
            f"not match the {len(specs)} trials it was given, in order"
        )
    return records


PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
ORPHAN_POLL_S = 0.5  # how often the fallback watcher looks at os.getppid()


def _die_with_parent_linux(sig: int) -> bool:
    """``prctl(PR_SET_PDEATHSIG, sig)`` through libc; False where that is not possible."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent_pid: int, poll_s: float) -> None:
    while os.getppid() == parent_pid:
        time.sleep(poll_s)
    os.kill(os.getpid(), signal.SIGTERM)


def die_with_parent(parent_pid: int, *, poll_s: float = ORPHAN_POLL_S) -> None:
    """End this process (SIGTERM) when ``parent_pid``, its parent, dies, however it dies.

    Linux: the kernel signals at once (``PR_SET_PDEATHSIG``). Everywhere: a daemon thread
    notices the re-parenting within ``poll_s`` seconds. A parent already gone ends this
    process now.
    """
    _die_with_parent_linux(signal.SIGTERM)
    if os.getppid() != parent_pid:  # it died before the kernel was asked to watch it
        os.kill(os.getpid(), signal.SIGTERM)
    threading.Thread(target=_watch_parent, args=(parent_pid, poll_s),
                     name="locus-parent-watch", daemon=True).start()


def _worker_init(parent_pid: int) -> None:
    """A pool worker's first act: die with the parent; leave Ctrl-C to the parent."""
    die_with_parent(parent_pid)
    # Ctrl-C reaches the whole process group; only the parent decides what to do.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel queued chunks and stop running ones now (their trials are recomputed later)."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    # Before 3.14 the executor has no public way to stop a busy worker; without this the
    # interpreter would wait at exit for every running chunk to finish. The processes are
    # taken before shutdown(), which forgets them.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()


def _run_pool(chunks: list[list[TrialSpec]], config: SimConfig, trial_fn: TrialFn | str,
              workers: int, on_chunk: ChunkCallback) -> None:
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(chunks)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_worker_init,
        initargs=(os.getpid(),),
    )
    try:
        futures = [pool.submit(run_chunk, trial_fn, chunk, config) for chunk in chunks]
        for future in as_completed(futures):
            on_chunk(future.result())
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown()


def _run_dask(chunks: list[list[TrialSpec]], config: SimConfig, trial_fn: TrialFn | str,
              scheduler: str, on_chunk: ChunkCallback) -> None:
    from distributed import Client
    from distributed import as_completed as dask_as_completed

    try:
        client = Client(scheduler)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise RunnerError(f"cannot connect to the Dask scheduler {scheduler}: {exc}") from None
    with client:
        futures = [client.submit(run_chunk, trial_fn, chunk, config, pure=False)
                   for chunk in chunks]
        try:
            for future in dask_as_completed(futures):
                on_chunk(future.result())
                future.release()
        except BaseException:
            client.cancel(futures)
            raise


def run_chunks(
    chunks: list[list[TrialSpec]],
    config: SimConfig,
    *,
    trial_fn: TrialFn | str = DEFAULT_TRIAL_FN,
    workers: int | None = None,
    scheduler: str | None = None,
    on_chunk: ChunkCallback,
) -> None:
    """Run every chunk and hand each chunk's records to ``on_chunk`` as it finishes.

    Args:
        chunks: lists of trials, each of one point (see :func:`make_chunks`).
        config: settings shared by every trial.
        trial_fn: the trial function or its import path ``"module:function"``.
        workers: local worker processes (default ``os.cpu_count()``); 1 runs in-process.
        scheduler: address of a Dask scheduler (``tcp://HOST:PORT``); overrides ``workers``.
        on_chunk: called in this process, in completion order, once per finished chunk.

    Raises:
        RunnerError: the Dask scheduler cannot be reached.
        KeyboardInterrupt: after stopping the workers; chunks already handed to
            ``on_chunk`` are kept.
    """
    if not chunks:
        return
    if scheduler is not None:
        _run_dask(chunks, config, trial_fn, scheduler, on_chunk)
        return
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        fn = load_trial_fn(trial_fn) if isinstance(trial_fn, str) else trial_fn
        for chunk in chunks:
            on_chunk(run_chunk(fn, chunk, config))
    else:
        _run_pool(chunks, config, trial_fn, workers, on_chunk)


class ExperimentRun:
    """The trials of a configuration, the ones already stored, and a way to run the rest.

    Use as a context manager; the results folder is locked while the run is open.

    Args:
        out_dir: results folder (see :class:`ResultStore`).
        experiments: the experiments to run.
        sim_config: settings shared by every trial.
        seed: the run's base seed.
        trial_fn: the trial function or its import path (checked here, before any file is
            written).

    Raises:
        RunnerError: the trial function cannot be loaded.
        StoreError: the folder cannot hold this run's results.
    """

    def __init__(
        self,
        out_dir: str | Path,
        experiments: Sequence[Experiment],
        sim_config: SimConfig,
        *,
        seed: int = 0,
        trial_fn: TrialFn | str = DEFAULT_TRIAL_FN,
    ) -> None:
        if isinstance(trial_fn, str):
            load_trial_fn(trial_fn)
        self.experiments = list(experiments)
        self.sim_config = sim_config
        self.trial_fn = trial_fn
        self.config = run_config(self.experiments, sim_config, seed=seed, trial_fn=trial_fn)
        self._planned = plan_specs(self.experiments, seed)
        self.store = ResultStore(out_dir, self.config)
        stored = {_key(r) for r in self.store.records}
        self.already_done = sum(spec.key in stored for spec in self._planned)
        self.ran_now = 0

    @property
    def total(self) -> int:
        """Number of trials the configuration plans."""
        return len(self._planned)

    def missing(self) -> list[TrialSpec]:
        """Planned trials without a stored record, in plan order."""
        stored = {_key(r) for r in self.store.records}
        return [spec for spec in self._planned if spec.key not in stored]

    def records(self) -> list[TrialRecord]:
        """The stored records of planned trials, in plan order."""
        by_key = {_key(r): r for r in self.store.records}
        return [by_key[spec.key] for spec in self._planned if spec.key in by_key]

    def run(
        self,
        *,
        workers: int | None = None,
        scheduler: str | None = None,
        chunk_trials: int = DEFAULT_CHUNK_TRIALS,
        on_chunk: ChunkCallback | None = None,
    ) -> int:
        """Run the missing trials, storing each chunk as it finishes.

        Args:
            workers, scheduler: where to run (see :func:`run_chunks`).
            chunk_trials: most trials per chunk.
            on_chunk: called after each chunk is stored (e.g. to advance a progress bar).

        Returns:
            The number of trials run now (also kept in :attr:`ran_now`, which stays right
            when a :class:`KeyboardInterrupt` ends the run early).
        """

        missing = self.missing()
        if missing and self.store.legacy:
            raise RunnerError(
                f"{self.store.trials_path} was written by an earlier version, without the "
                "\"reading\" success columns, and lacks "
                f"{len(missing)} trials; it cannot be extended: run into a new output folder")

        def store(records: list[TrialRecord]) -> None:
            self.store.append(records)
            self.ran_now += len(records)
            if on_chunk is not None:
                on_chunk(records)

        run_chunks(make_chunks(missing, chunk_trials), self.sim_config,
                   trial_fn=self.trial_fn, workers=workers, scheduler=scheduler, on_chunk=store)
        return self.ran_now

    def close(self) -> None:
        self.store.close()

    def __enter__(self) -> ExperimentRun:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
