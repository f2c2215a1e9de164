"""Check that the batch simulator's results stay bit-identical to a saved baseline.

Runs a fixed set of trials (about 430) covering every code path of the simulator:

* exp1/exp2 (no failures), smooth and perturbed, LoCUS-heal and MoBS, N = 1, 2, 5, 11, 20;
* exp3 (generic failures) and exp4 (in-plume failures), both plumes, N = 20, LoCUS-heal,
  LoCUS-none, LoCUS-freeze and MoBS, failure rates from 1e-1 to 1e-5;
* small swarms (3 and 7) with generic and in-plume failures together;
* short trials with near sources in the per-tick reference mode and in event mode;
* trials alone in their simulator (MoBS and LoCUS, with and without failures).

For every trial it keeps the :class:`~mavlink_sim.experiments.trials.TrialRecord` and a
SHA-256 digest of the final simulator state of its lanes (positions, distances flown, live
flags, clocks) and of the strategy (waypoints, spiral index, heal episodes, last waypoint).
These runs end every trial at its pass (``until_reading=False``: the simulator as the
committed records were made). The main set is then run again as the experiments run it,
flying each trial on to a reading, and every "pass" column of every record must be the
same as in the first run. Floats are compared exactly (NaN equals NaN, the sign of zero counts): a difference in the
last bit is a difference.

Usage::

    python bench/check_identical.py --save [PATH]   # record the baseline
    python bench/check_identical.py [PATH]          # rerun, compare, exit 1 on a difference
    python bench/check_identical.py --committed 12  # rerun 12 chunks of the committed
                                                    # full-scale run and compare with it
    python bench/check_identical.py --committed 40 --algorithm mobs
    python bench/check_identical.py --committed 100000 --algorithm locus --part 0/2  # and 1/2

PATH defaults to /tmp/speed_baseline/records.pkl. ``--committed N`` reruns N chunks (as
the runner cut them: by point, at most 25 trials) drawn from
``docs/experiments/trials.csv.gz`` and compares every field as it is written (floats by
``repr``, which reads back to the same float).
"""

from __future__ import annotations

import argparse
import csv
import gzip
import hashlib
import json
import math
import pickle
import random
import sys
import time
from dataclasses import asdict
from itertools import groupby
from pathlib import Path

import numpy as np

from mavlink_sim import batch
from mavlink_sim.experiments.grid import define_experiments
from mavlink_sim.experiments.runner import make_chunks
from mavlink_sim.experiments.trials import SimConfig, TrialRecord, TrialSpec

DEFAULT_PATH = Path("/tmp/speed_baseline/records.pkl")
COMMITTED = Path(__file__).resolve().parent.parent / "docs" / "experiments"
_PASS_COLUMNS = [name for name in TrialRecord.field_names()
                 if name not in ("found_reading", "t_reading_s", "t_contact_reading_s")]
CHUNK = 25  # trials per chunk, as the experiment runner hands them out
PARTS = ("main", "tick", "ev", "solo")

_digests: list[tuple[tuple, str]] = []
_plain_record = batch._record


def _recording(sim, trial, status, *args, **kwargs):
    """batch._record, also digesting the trial's final state."""
    record = _plain_record(sim, trial, status, *args, **kwargs)
    lanes = trial.lanes
    h = hashlib.sha256()
    for array in (sim.pos[lanes], sim.distance_m[lanes], sim.alive[lanes], sim.now[lanes]):
        h.update(np.ascontiguousarray(array).tobytes())
    strategy = trial.strategy
    for name in ("waypoints", "spiral_index", "heal_episodes"):
        h.update(repr(getattr(strategy, name, None)).encode())
    waypoint = getattr(strategy, "waypoint_m", None)
    if waypoint is not None:
        h.update(np.asarray(waypoint, float).tobytes())
    key = (record.experiment, record.point, record.trial, record.plume, record.healing)
    _digests.append((key, h.hexdigest()))
    return record


def main_specs() -> list[TrialSpec]:
    specs: list[TrialSpec] = []
    for exp in define_experiments(["exp1", "exp2"], trials=8, sizes=(1, 2, 5, 11, 20)):
        specs += exp.specs(seed=7)
    for plume in ("smooth", "perturbed"):
        for exp in define_experiments(["exp3"], trials=4, p_values=(1e-2, 1e-3, 1e-4),
                                      plume=plume):
            specs += exp.specs(seed=3)
        for exp in define_experiments(["exp4"], trials=4, p_values=(1e-1, 1e-2, 1e-3, 1e-5),
                                      plume=plume):
            specs += exp.specs(seed=5)
    variants = (("locus", "heal"), ("locus", "none"), ("locus", "freeze"), ("mobs", "-"))
    for n in (3, 7):
        for algorithm, healing in variants:
            for k in range(3):
                specs.append(TrialSpec("mixed", n, k, 11, algorithm, healing, n, "smooth",
                                       1e-3, 3e-2))
    return specs


def tick_specs() -> list[TrialSpec]:
    variants = (("locus", "heal"), ("locus", "none"), ("locus", "freeze"), ("mobs", "-"))
    return [TrialSpec("tick", 0, k, 2, algorithm, healing, 5, "perturbed", 2e-3, 5e-2)
            for algorithm, healing in variants for k in range(2)]


def solo_specs() -> list[TrialSpec]:
    variants = (("locus", "heal"), ("locus", "none"), ("mobs", "-"))
    return [TrialSpec("solo", point, k, 13, algorithm, healing, n, plume, p_f, p_p)
            for point, (n, plume, p_f, p_p) in enumerate(
                ((5, "perturbed", 0.0, 0.0), (20, "smooth", 1e-4, 0.0),
                 (20, "smooth", 0.0, 1e-2), (8, "perturbed", 1e-3, 1e-1)))
            for algorithm, healing in variants for k in range(3)]


def collect() -> dict:
    """Run every trial; records as dicts, and the state digests."""
    _digests.clear()
    batch._record = _recording
    try:
        t0 = time.process_time()
        main = []
        for _, group in groupby(main_specs(), key=lambda s: (s.experiment, s.point)):
            group = list(group)
            for i in range(0, len(group), CHUNK):
                main += batch.run_trials(group[i:i + CHUNK], SimConfig(), until_reading=False)
        t1 = time.process_time()
        near = SimConfig(max_ticks=3000, source_radius_m=15.0)
        tick = batch.run_trials(tick_specs(), near, per_tick=True, until_reading=False)
        event = batch.run_trials(tick_specs(), near, until_reading=False)
        solo = [r for spec in solo_specs()
                for r in batch.run_trials([spec], SimConfig(), until_reading=False)]
        t2 = time.process_time()
    finally:
        batch._record = _plain_record
    # The default (flying on to a reading) must leave every "pass" column as it was.
    flown_on = []
    for _, group in groupby(main_specs(), key=lambda s: (s.experiment, s.point)):
        group = list(group)
        for i in range(0, len(group), CHUNK):
            flown_on += batch.run_trials(group[i:i + CHUNK], SimConfig())
    t3 = time.process_time()
    moved = [(a.key, name) for a, b in zip(main, flown_on) for name in _PASS_COLUMNS
             if not same(getattr(a, name), getattr(b, name))]
    for key, name in moved[:20]:
        print(f"DIFF flying on to a reading changed {key} {name}")
    print(f"flown on to a reading: {len(flown_on)} trials in {t3 - t2:.1f} CPU-s, "
          f"{len(moved)} pass columns changed; {sum(bool(r.found_reading) for r in flown_on)} "
          f"found by a reading, {sum(r.found for r in flown_on)} by a pass", file=sys.stderr)
    print(f"ran {len(main)} trials in {t1 - t0:.1f} CPU-s, {2 * len(tick) + len(solo)} "
          f"others in {t2 - t1:.1f} CPU-s", file=sys.stderr)
    return {"main": [asdict(r) for r in main], "tick": [asdict(r) for r in tick],
            "ev": [asdict(r) for r in event], "solo": [asdict(r) for r in solo],
            "extra": list(_digests), "moved": len(moved)}


def same(a, b) -> bool:
    """Exact equality; floats bit for bit (NaN equals NaN, -0.0 differs from 0.0)."""
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    return type(a) is type(b) and a == b


def compare(base: dict, data: dict) -> int:
    """Print the differences; returns how many."""
    bad = 0
    for part in PARTS:
        if part not in base:
            print(f"{part}: not in the baseline")
            bad += 1
            continue
        if len(base[part]) != len(data[part]):
            print(f"{part}: {len(base[part])} records in the baseline, {len(data[part])} now")
            bad += 1
            continue
        for r0, r1 in zip(base[part], data[part]):
            for name in r0:
                if not same(r0[name], r1.get(name)):
                    bad += 1
                    if bad <= 20:
                        print(f"DIFF {part} {r0['experiment']} p{r0['point']} t{r0['trial']} "
                              f"{r0['algorithm']}/{r0['healing']} {r0['plume']} {name}: "
                              f"{r0[name]!r} != {r1.get(name)!r}")
    if base["extra"] != data["extra"]:
        diff = [a[0] for a, b in zip(base["extra"], data["extra"]) if a != b]
        diff += [a[0] for a in base["extra"][len(data["extra"]):]]
        print(f"state digests differ for {len(diff)} trials, e.g. {diff[:5]}")
        bad += 1
    if data.get("moved"):
        print(f"{data['moved']} pass columns changed by flying on to a reading")
        bad += data["moved"]
    return bad


def check_committed(n_chunks: int, seed: int = 0, algorithm: str | None = None,
                    part: tuple[int, int] = (0, 1)) -> int:
    """Rerun ``n_chunks`` chunks of the committed run (of ``algorithm``'s trials only,
    when given); print and return the differences."""
    with gzip.open(COMMITTED / "trials.csv.gz", "rt", newline="") as f:
        rows = list(csv.DictReader(f))
    sim = SimConfig(**json.loads((COMMITTED / "config.json").read_text())["sim"])
    spec_fields = list(TrialSpec.__dataclass_fields__)
    types = {name: type(getattr(TrialSpec("e", 0, 0, 0, "a", "h", 1, "p"), name))
             for name in spec_fields}
    by_point: dict[tuple[str, int], list[dict]] = {}
    for row in rows:
        by_point.setdefault((row["experiment"], int(row["point"])), []).append(row)
    chunks = []
    for point_rows in by_point.values():
        if algorithm is not None and point_rows[0]["algorithm"] != algorithm:
            continue
        point_rows.sort(key=lambda r: int(r["trial"]))
        specs = [TrialSpec(**{k: types[k](r[k]) for k in spec_fields}) for r in point_rows]
        chunks += make_chunks(specs)
    picked = random.Random(seed).sample(chunks, min(n_chunks, len(chunks)))[part[0]::part[1]]
    wanted = {(r["experiment"], r["point"], r["trial"]): r for r in rows}
    bad = compared = 0
    t0 = time.process_time()
    for chunk in picked:
        for record in batch.run_trials(chunk, sim):
            got = {k: repr(v) if isinstance(v, float) else str(v)
                   for k, v in asdict(record).items()}
            row = wanted[(got["experiment"], got["point"], got["trial"])]
            compared += 1
            for name, text in row.items():
                if got[name] != text:
                    bad += 1
                    if bad <= 20:
                        print(f"DIFF committed {got['experiment']} p{got['point']} "
                              f"t{got['trial']} {name}: {text} != {got[name]}")
    kinds = sorted({(c[0].experiment, c[0].algorithm, c[0].healing) for c in picked})
    print(f"compared {compared} committed records in {len(picked)} chunks "
          f"({time.process_time() - t0:.0f} CPU-s): {kinds}")
    return bad


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path", nargs="?", type=Path, default=DEFAULT_PATH)
    parser.add_argument("--save", action="store_true", help="record the baseline at PATH")
    parser.add_argument("--committed", type=int, metavar="N",
                        help="rerun N chunks of the committed full-scale run instead")
    parser.add_argument("--algorithm", help="with --committed: only chunks of this algorithm "
                                            "(locus, mobs)")
    parser.add_argument("--part", default="0/1", metavar="I/K",
                        help="with --committed: the I-th of K parts of the chunks drawn "
                             "(to run them in K processes)")
    args = parser.parse_args()
    if args.committed:
        try:
            i, k = (int(x) for x in args.part.split("/"))
            if not 0 <= i < k:
                raise ValueError
        except ValueError:
            parser.error(f"--part must be I/K with 0 <= I < K, got {args.part!r}")
        bad = check_committed(args.committed, algorithm=args.algorithm, part=(i, k))
        print("IDENTICAL" if bad == 0 else f"MISMATCH ({bad} differences)")
        sys.exit(0 if bad == 0 else 1)
    data = collect()
    if args.save:
        args.path.parent.mkdir(parents=True, exist_ok=True)
        with open(args.path, "wb") as f:
            pickle.dump(data, f)
        print(f"saved {sum(len(data[p]) for p in PARTS)} records to {args.path}")
        return
    with open(args.path, "rb") as f:
        base = pickle.load(f)
    bad = compare(base, data)
    reasons: dict[str, int] = {}
    for r in base["main"]:
        reasons[r["end_reason"]] = reasons.get(r["end_reason"], 0) + 1
    n = sum(len(base.get(p, ())) for p in PARTS)
    print(f"compared {n} records and {len(base['extra'])} state digests with {args.path} "
          f"(end reasons {reasons}; heals {sum(r['heals'] for r in base['main'])}, "
          f"drones lost {sum(r['drones_lost'] for r in base['main'])})")
    print("IDENTICAL" if bad == 0 else f"MISMATCH ({bad} differences)")
    sys.exit(0 if bad == 0 else 1)


if __name__ == "__main__":
    main()
