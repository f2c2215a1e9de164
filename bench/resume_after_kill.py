"""The ground station killed with SIGKILL mid-survey, and a new one resuming from the journal.

Each trial starts an emulated swarm on its own (``locus sim``: real vehicles outlive their
ground station, a ``--sim`` child would die with it), flies it with ``locus fly --connect``,
kills that process with SIGKILL at a seeded random moment of one of three kinds, and starts
``locus fly --resume RUN_DIR``:

* ``search``: during the spiral search, before plume contact;
* ``gradient``: after plume contact, while the swarm climbs the gradient;
* ``heal``: a few seconds after a vehicle the emulator crashed was declared LOST, while
  its heir is on its way.

By default the new ground station starts at once, inside the vehicles' GCS-failsafe window
(``--fs-gcs-timeout``, vehicle seconds); with ``--late`` it waits until every vehicle's
failsafe has fired (all in RTL) and must take them back from RTL.

Per trial it records: the kind and moment of the kill, how long the journal was behind the
killed process (the age of its last record), the gap until the new ground station was
flying, the end of the survey, the vehicles live at the end, and any vehicle lost that the
emulator did not crash ("lost to the restart"). Prints a Markdown table.

    python bench/resume_after_kill.py --trials 10 --seed 1
    python bench/resume_after_kill.py --trials 3 --late

Exit status: 0 when every trial's survey completed (converged) with no vehicle lost to the
restart, else 1.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

KINDS = ("search", "gradient", "heal")
LOCUS = [sys.executable, "-m", "gcs.cli"]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Events:
    """The JSON event lines of a ``locus fly --log-style json`` process, read in a thread."""

    def __init__(self, proc: subprocess.Popen, copy_to: Path):
        self.lines: list[dict] = []
        self.cond = threading.Condition()
        self._copy = open(copy_to, "a", encoding="utf-8")  # noqa: SIM115
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc: subprocess.Popen) -> None:
        for raw in proc.stdout:
            self._copy.write(raw)
            self._copy.flush()
            try:
                rec = json.loads(raw)
            except ValueError:
                continue
            with self.cond:
                self.lines.append(rec)
                self.cond.notify_all()
        with self.cond:
            self.lines.append({"event": "<eof>"})
            self.cond.notify_all()

    def wait(self, match, timeout_s: float) -> dict | None:
        """The first event (old or new) for which ``match(event)`` is true."""
        end = time.monotonic() + timeout_s
        seen = 0
        with self.cond:
            while True:
                for rec in self.lines[seen:]:
                    if match(rec):
                        return rec
                    if rec.get("event") == "<eof>":
                        return None
                seen = len(self.lines)
                left = end - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(left)


def starts(text: str):
    return lambda rec: str(rec.get("event", "")).startswith(text)


def journal_time(path: Path) -> float:
    """The mission time of a journal's latest record (0 before any)."""
    from gcs.journal import JournalError, read_journal

    try:
        return read_journal(path).last_t_s
    except JournalError:
        return 0.0


def wait_journal(path: Path, until, proc: subprocess.Popen, timeout_s: float) -> bool:
    """Until the journal's latest mission time satisfies ``until`` (polled: the journal is
    a file another process appends to), while ``proc`` runs."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        if path.exists() and until(journal_time(path)):
            return True
        time.sleep(0.2)
    return False


def trial(k: int, kind: str, rng: np.random.Generator, args, work: Path) -> dict:
    port = free_udp_port()
    run = work / f"trial{k:02d}"
    crash = None
    clock = work / f"trial{k:02d}.clock"
    sim_cmd = LOCUS + ["sim", "--vehicles", str(args.vehicles), "--speedup", str(args.speedup),
                       "--gcs", f"udpout:127.0.0.1:{port}", "--seed", str(args.seed + k), "--quiet",
                       "--clock-file", str(clock),
                       "--ekf-ready-s", "0"]  # armable at the GPS fix (FLY_SIM_EKF_READY_S)
    if kind == "heal":
        crash = int(rng.integers(1, args.vehicles + 1))
        sim_cmd += ["--kill", f"{crash}@{float(rng.uniform(140, 260)):.0f}"]
    fly_cmd = LOCUS + ["fly", "--connect", f"udpin:127.0.0.1:{port}", "--speedup", str(args.speedup),
                       "--sim-clock", str(clock),
                       "--seed", str(args.seed + k), "--log-style", "json", "--out", str(run),
                       "--set", f"preflight.fs_gcs_timeout_s={args.fs_gcs_timeout:g}"]
    row: dict = {"trial": k, "kind": kind, "crashed": crash}
    sim = subprocess.Popen(sim_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                           stderr=open(work / f"trial{k:02d}-sim.log", "w"))  # noqa: SIM115
    try:
        deadline = time.monotonic() + 60
        while not clock.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        fly = subprocess.Popen(fly_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        ev = Events(fly, work / f"trial{k:02d}-fly1.jsonl")
        journal = run / "journal.jsonl"
        if kind == "search":  # a moment of the spiral, before contact
            moment = float(rng.uniform(30, 200))
            reached = wait_journal(journal, lambda t: t >= moment, fly, 900)
            if any(starts("plume contact")(r) for r in ev.lines):
                row["note"] = "contact came first"
        elif kind == "gradient":
            contact = ev.wait(starts("plume contact"), 900)
            if contact is None:
                raise RuntimeError("no plume contact before the end")
            moment = contact["t_s"] + float(rng.uniform(5, 120))
            reached = wait_journal(journal, lambda t: t >= moment, fly, 900)
        else:
            # the crash shows as a LOST heartbeat, or first as a reading that never came
            if ev.wait(lambda r: starts("lost:")(r) or "no CO2 reading" in str(r.get("event", "")), 900) is None:
                raise RuntimeError("the crashed vehicle was never declared lost")
            moment = None
            reached = wait_journal(journal, lambda t: True, fly, 60)
            time.sleep(float(rng.uniform(0.5, 3.0)) / args.speedup)
        if not reached:
            raise RuntimeError(f"the first ground station never reached the moment ({moment})")
        if fly.poll() is not None:
            raise RuntimeError(f"the first ground station ended by itself (exit {fly.returncode})")
        fly.send_signal(signal.SIGKILL)
        killed_at = time.time()
        fly.wait()
        row["killed_at_s"] = round(journal_time(journal), 1)
        row["journal_age_s"] = round(killed_at - journal.stat().st_mtime, 2) if journal.exists() else None
        if args.late:  # until every vehicle's own failsafe has fired: they are flying home
            time.sleep((args.fs_gcs_timeout + 5.0) / args.speedup)
        resumed = subprocess.Popen(LOCUS + ["fly", "--resume", str(run), "--log-style", "json"],
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        ev2 = Events(resumed, work / f"trial{k:02d}-fly2.jsonl")
        back = ev2.wait(starts("resumed at"), 120)
        row["restart_s"] = round(time.time() - killed_at, 1)  # from the kill to flying again
        row["resumed"] = back is not None
        try:
            resumed.wait(timeout=1800)
        except subprocess.TimeoutExpired:
            resumed.kill()
            resumed.wait()
        row["exit"] = resumed.returncode
        row["taken_back"] = ", ".join(sorted({str(r["event"]).split("(")[1].split(" ")[0]
                                              for r in ev2.lines if "taken back" in str(r.get("event", ""))}))
        summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
        row["end"] = summary.get("end_reason")
        row["live_at_end"] = len(summary.get("live_at_end", []))
        lost = {int(x["sysid"]) for x in summary.get("losses", []) if isinstance(x, dict)}
        row["lost_to_restart"] = sorted(lost - ({crash} if crash else set()))
        row["distance_m"] = summary.get("distance_to_true_max_m")
    except RuntimeError as exc:
        row["error"] = str(exc)
    finally:
        for p in (locals().get("fly"), locals().get("resumed")):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--vehicles", type=int, default=10)
    p.add_argument("--speedup", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--fs-gcs-timeout", type=float, default=60.0,
                   help="FS_GCS_TIMEOUT set on the vehicles, vehicle seconds (default 60: 6 s of "
                        "real time at speed-up 10, for the restart)")
    p.add_argument("--late", action="store_true", help="resume after the vehicles' failsafe fired")
    p.add_argument("--keep", help="keep the run folders here (default: a temporary folder)")
    p.add_argument("--kinds", default=",".join(KINDS),
                   help=f"the kinds of moment, in turn (default {','.join(KINDS)})")
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="resume-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    if not kinds or any(k not in KINDS for k in kinds):
        p.error(f"--kinds: choose from {', '.join(KINDS)}")
    for k in range(args.trials):
        kind = kinds[k % len(kinds)]
        row = trial(k, kind, rng, args, work)
        rows.append(row)
        print(json.dumps(row), flush=True)
    cols = ["trial", "kind", "killed_at_s", "crashed", "journal_age_s", "restart_s", "taken_back", "exit",
            "end", "live_at_end", "lost_to_restart", "error"]
    print("\n| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(str(r.get(c, "")) for c in cols) + " |")
    ok = all(r.get("end") == "converged" and not r.get("lost_to_restart") and "error" not in r for r in rows)
    print(f"\n{sum(1 for r in rows if r.get('end') == 'converged')}/{len(rows)} completed; "
          f"{'late' if args.late else 'within the failsafe window'}; speed-up {args.speedup:g}; "
          f"run folders in {work}")
    if not args.keep and ok:
        shutil.rmtree(work, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
