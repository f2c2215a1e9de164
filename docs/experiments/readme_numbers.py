"""Print the numbers README.md cites that report.md does not list directly.

    python docs/experiments/readme_numbers.py docs/experiments

Reads the folder's trials.csv.gz (or trials.csv) with the report's own functions; every
figure in the README's analysis is either in report.md or printed here.
"""

from __future__ import annotations

import gzip
import math
import sys
from pathlib import Path

from mavlink_sim.experiments.report import PointSummary, as_reading, select
from mavlink_sim.experiments.store import TRIALS_FILE, _split_rows


def load(folder: Path):
    plain = folder / TRIALS_FILE
    path = plain if plain.exists() else folder / (TRIALS_FILE + ".gz")
    data = path.read_bytes() if path == plain else gzip.decompress(path.read_bytes())
    return _split_rows(data, path)[0]


def _minutes(seconds: float) -> float | None:
    return None if math.isnan(seconds) else round(seconds / 60, 1)


def main(folder: Path) -> None:
    records = load(folder)
    print(f"{len(records)} records")
    print("\n# pass but never read (found, not found_reading), per experiment and variant")
    groups: dict = {}
    for r in records:
        groups.setdefault((r.experiment, r.algorithm, r.healing), []).append(r)
    for key, group in sorted(groups.items()):
        s, rd = PointSummary.of(group), PointSummary.of(as_reading(group))
        never = sum(r.found and not r.found_reading for r in group)
        late = sum(bool(r.found_reading) and not r.found for r in group)
        print(f"{key}: trials {s.trials}, pass {s.found} (fly-throughs {s.fly_through}), "
              f"reading {rd.found}, passed never read {never}, read without pass {late}")

    print("\n# exp1/exp2 failures (either definition), by trial")
    for exp in ("exp1", "exp2"):
        for label in ("LoCUS-heal", "MoBS"):
            bad = [r for r in select(records, (exp,), label=label)
                   if not (r.found and r.found_reading)]
            by_trial: dict = {}
            for r in bad:
                by_trial.setdefault(r.trial, []).append(r)
            for trial, rs in sorted(by_trial.items()):
                print(f"{exp} {label} trial {trial}: N = {[r.n_drones for r in rs]}, "
                      f"pass {[r.found for r in rs]}, reading {[r.found_reading for r in rs]}, "
                      f"contact {[_minutes(r.t_contact_reading_s) for r in rs]}, "
                      f"end {sorted({r.end_reason for r in rs})}, source "
                      f"({rs[0].source_x_m:.1f}, {rs[0].source_y_m:.1f})")

    print("\n# exp4 LoCUS-heal at p_p >= 0.02")
    high = [r for r in select(records, ("exp4",), label="LoCUS-heal") if r.p_p >= 0.02]
    s, rd = PointSummary.of(high), PointSummary.of(as_reading(high))
    print(f"trials {s.trials}: pass {s.found} ({s.found / max(1, s.trials):.1%}), fly-throughs "
          f"{s.fly_through}; reading {rd.found} ({rd.found / max(1, rd.trials):.1%})")

    print("\n# exp1 median time to first contact (min), pass (fly-throughs left out) / reading")
    for n in sorted({r.n_drones for r in select(records, ("exp1",))}):
        row = []
        for label in ("LoCUS-heal", "MoBS"):
            g = select(records, ("exp1",), label=label, n_drones=n)
            a, b = PointSummary.of(g).contact, PointSummary.of(as_reading(g)).contact
            row.append(f"{label} {a.median_s / 60:.2f} / {b.median_s / 60:.2f}")
        print(f"N = {n}: " + ", ".join(row))


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent))
