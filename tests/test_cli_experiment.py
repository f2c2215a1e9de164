"""`locus experiment`: end to end with a fake trial function, resume after kill -9 and
Ctrl-C, and one-line errors that leave the output folder untouched."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.cli import main
from mavlink_sim.experiments.store import read_records

LOCUS = Path(sys.executable).with_name("locus")
TESTS = Path(__file__).resolve().parent
FAKE = ["--trial-fn", "support.trials:fake_trials"]
SMALL = ["exp1", "exp3", "--trials", "3", "--sizes", "5,10", "--p", "1e-2,1e-3"]


def locus_cmd(*args: str) -> list[str]:
    return [str(LOCUS), "experiment", *args]


def run_env(gate: Path | None = None) -> dict[str, str]:
    """The environment of a `locus` subprocess that can import the fake trial functions
    (with ``gate``: ``gated_fake_trials`` holds every point but the first until it exists)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    if gate is not None:
        env["LOCUS_TEST_GATE"] = str(gate)
    return env


def run_locus(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(locus_cmd(*args), capture_output=True, text=True, timeout=300,
                          env=run_env())


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def keys(folder: Path) -> list[tuple[str, int, int]]:
    return [(r.experiment, r.point, r.trial) for r in read_records(folder)]


@pytest.mark.unit
def test_end_to_end_writes_results_figures_and_report(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["experiment", *SMALL, "--workers", "1", "--out", str(out), *FAKE]) == 0
    stdout = capsys.readouterr().out
    assert "36 trials run now, 0 already there, 36 of 36 in all" in stdout
    assert f"report: {out / 'report.md'}" in stdout
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json", "fig5_times.png", "fig6_failures.png", "report.md", "sizes.png",
        "trials.csv"]
    report = (out / "report.md").read_text()
    assert "### C1: " in report and "### C6: " in report
    assert "locus experiment exp1 exp3 --trials 3 --sizes 5,10 --p 1e-2,1e-3" in report
    assert len(keys(out)) == 36

    assert main(["experiment", *SMALL, "--workers", "1", "--out", str(out), *FAKE]) == 0
    assert "0 trials run now, 36 already there" in capsys.readouterr().out


@pytest.mark.integration
def test_the_installed_command_runs_on_a_process_pool(tmp_path):
    out = tmp_path / "run"
    done = run_locus(*SMALL, "--workers", "2", "--out", str(out), *FAKE)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    expected = sorted(repr(r) for r in read_records(out))
    assert len(expected) == 36
    in_process = tmp_path / "one"
    assert main(["experiment", *SMALL, "--workers", "1", "--out", str(in_process), *FAKE]) == 0
    assert sorted(repr(r) for r in read_records(in_process)) == expected


def wait_for_rows(path: Path, rows: int, proc: subprocess.Popen, timeout_s: float = 60) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        n = len(path.read_bytes().splitlines()) - 1 if path.exists() else 0
        if n >= rows:
            return n
        assert proc.poll() is None, "the run ended before it could be interrupted"
        time.sleep(0.02)
    raise AssertionError(f"fewer than {rows} rows after {timeout_s} s")


GATED = ["--trial-fn", "support.trials:gated_fake_trials"]
KILL_RUN = ["exp1", "--sizes", "2-4", "--trials", "20", "--workers", "2", *GATED]  # 120 trials


@pytest.mark.integration
def test_kill_9_loses_no_finished_trial_and_the_rerun_completes(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(locus_cmd(*KILL_RUN, "--out", str(out)), env=run_env(tmp_path / "gate"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        wait_for_rows(out / "trials.csv", 20, proc)  # point 0 done; the others wait at the gate
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the run and its workers, as a crash would
        proc.wait()
    saved = keys(out)
    assert sorted(saved) == [("exp1", 0, t) for t in range(20)]

    done = run_locus(*KILL_RUN, "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert f"{120 - len(saved)} trials run now, {len(saved)} already there" in done.stdout
    final = keys(out)
    assert sorted(final) == [("exp1", p, t) for p in range(6) for t in range(20)]
    assert final[:len(saved)] == saved  # the rows that were there are kept, untouched
    uninterrupted = tmp_path / "one"  # the slow fake's values are the fake's
    assert main(["experiment", *KILL_RUN, "--workers", "1", "--out", str(uninterrupted),
                 *FAKE]) == 0
    assert sorted(map(repr, read_records(out))) == sorted(map(repr, read_records(uninterrupted)))


@pytest.mark.integration
def test_ctrl_c_keeps_what_is_written_and_says_how_to_resume(tmp_path):
    out = tmp_path / "run"
    # A shell without job control starts background jobs with SIGINT ignored, and a child
    # keeps that: give the run the default disposition, as a terminal's Ctrl-C finds it.
    proc = subprocess.Popen(locus_cmd(*KILL_RUN, "--out", str(out)), env=run_env(tmp_path / "gate"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        wait_for_rows(out / "trials.csv", 20, proc)  # point 0 done; the others wait at the gate
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130
    saved = keys(out)
    assert sorted(saved) == [("exp1", 0, t) for t in range(20)]
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr
    assert lines[0] == (f"locus experiment: interrupted; {len(saved)} of 120 trials are saved "
                        f"in {out}; run the same command again to resume")
    assert not (out / "report.md").exists()
    done = run_locus(*KILL_RUN, "--out", str(out))
    assert done.returncode == 0 and len(set(keys(out))) == len(keys(out)) == 120


@pytest.mark.unit
@pytest.mark.parametrize("args, message", [
    (["exp9"], "unknown experiment 'exp9'"),
    (["exp1", "--sizes", "0-5"], "--sizes '0-5': swarm size 0 is below 1"),
    (["exp1", "--sizes", "ten"], "--sizes 'ten': 'ten' is not a whole number"),
    (["exp3", "--p", "1.5"], "--p '1.5': probability 1.5 is outside [0, 1]"),
    (["exp3", "--p", "1e-1..2.5e-3"], "must be one digit times a power of ten"),
    (["exp1", "--r-min", "5", "--r-max", "3"], "--r-min 5 is larger than --r-max 3"),
    (["exp1", "--r-min", "0"], "--r-min must be a positive number of metres"),
    (["exp1", "--trials", "0"], "trials must be at least 1"),
    (["exp1", "--workers", "0"], "--workers must be at least 1"),
    (["exp1", "--workers", "2", "--scheduler", "tcp://x:1"], "exclude each other"),
    (["exp1", "--seed", "-1"], "--seed must be a whole number >= 0"),
    (["exp3", "--sizes", "5"], "sizes apply to exp1 and exp2 only"),
    (["exp1", "--plume", "windy"], "invalid choice: 'windy'"),
    (["exp1", "--spiral", "spokes"], "invalid choice: 'spokes'"),
    (["exp1", "--trial-fn", "nowhere:fn"], "cannot load the trial function nowhere:fn"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    assert _exit_status(["experiment", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err, err
    assert not out.exists()


def _exit_status(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's own errors
        return exc.code


@pytest.mark.unit
def test_other_configuration_in_the_folder_is_refused_and_untouched(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["experiment", *SMALL, "--workers", "1", "--out", str(out), *FAKE]) == 0
    before = snapshot(out)
    capsys.readouterr()
    assert main(["experiment", *SMALL, "--seed", "5", "--workers", "1", "--out", str(out),
                 *FAKE]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"locus experiment: error: {out} holds results of a different "
                   "configuration (differing: seed); use another output folder or the same options")
    assert snapshot(out) == before


@pytest.mark.unit
def test_the_golden_spiral_is_a_setting_of_the_run(tmp_path, capsys):
    import json

    out = tmp_path / "golden"
    assert main(["experiment", *SMALL, "--spiral", "golden", "--workers", "1", "--out",
                 str(out), *FAKE]) == 0
    assert json.loads((out / "config.json").read_text())["sim"]["spiral"] == "golden"
    assert "--spiral golden" in (out / "report.md").read_text()
    plain = tmp_path / "plain"  # the paper's default is left out: old folders resume
    assert main(["experiment", *SMALL, "--workers", "1", "--out", str(plain), *FAKE]) == 0
    assert "spiral" not in json.loads((plain / "config.json").read_text())["sim"]
    capsys.readouterr()
    assert main(["experiment", *SMALL, "--spiral", "golden", "--workers", "1", "--out",
                 str(plain), *FAKE]) == 2
    assert "differing: sim.spiral" in capsys.readouterr().err


@pytest.mark.integration
def test_foreign_folder_is_refused_in_a_subprocess(tmp_path):
    (tmp_path / "notes.md").write_text("mine")
    done = run_locus("exp1", "--out", str(tmp_path), *FAKE)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert "not an experiment results folder" in done.stderr
    assert snapshot(tmp_path) == {"notes.md": b"mine"}


@pytest.mark.integration
def test_the_test_hook_is_not_advertised():
    done = run_locus("--help")
    assert done.returncode == 0 and "--trial-fn" not in done.stdout
    assert "--scheduler" in done.stdout and "--workers" in done.stdout


@pytest.mark.integration
def test_scheduler_option_runs_on_a_dask_cluster(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert main(["experiment", *SMALL, "--scheduler", cluster.scheduler_address,
                     "--out", str(tmp_path / "dask"), *FAKE]) == 0
    assert "36 trials run now" in capsys.readouterr().out
    assert main(["experiment", *SMALL, "--workers", "1", "--out", str(tmp_path / "local"),
                 *FAKE]) == 0
    assert sorted(map(repr, read_records(tmp_path / "dask"))) == sorted(
        map(repr, read_records(tmp_path / "local")))


@pytest.mark.integration
def test_a_small_real_experiment_end_to_end(tmp_path):
    """The real simulator through the installed command: every experiment, a few trials."""
    out = tmp_path / "real"
    done = subprocess.run(
        [str(LOCUS), "experiment", "all", "--trials", "2", "--sizes", "5", "--p", "1e-2",
         "--workers", "2", "--out", str(out)],
        capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr
    records = read_records(out)
    # exp1 and exp2: 2 points x 2 trials; exp3 and exp4: 4 variants x 1 p x 2 trials.
    assert len(records) == 4 + 4 + 8 + 8
    assert {r.algorithm for r in records} == {"locus", "mobs"}
    assert {r.healing for r in records if r.algorithm == "locus"} == {"heal", "none", "freeze"}
    plain = [r for r in records if r.experiment in ("exp1", "exp2")]
    # (A pass may come before any contact: a fly-through has no contact time.)
    assert all(r.found and not r.t_contact_s > r.t_max_flux_s for r in plain)
    assert all(r.found_reading is not None for r in records)  # both success definitions
    assert all(r.t_max_flux_s <= r.t_reading_s for r in records if r.found_reading)
    assert all(r.end_reason in ("found", "all lost", "no active drones", "time limit")
               for r in records)
    report = (out / "report.md").read_text()
    assert "### C1: " in report and "### C6: " in report
    assert (out / "fig5_times.png").read_bytes()[:4] == b"\x89PNG"
