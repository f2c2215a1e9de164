"""Results store: typed round trip, torn-line recovery, and refusal of foreign folders."""

from __future__ import annotations

import math

import pytest
from support.trials import fake_trials

from mavlink_sim.experiments.grid import define_experiments, parse_probabilities, plan_specs
from mavlink_sim.experiments.store import ResultStore, StoreError, read_records
from mavlink_sim.experiments.trials import SimConfig, TrialRecord

pytestmark = pytest.mark.unit

CONFIG = {"seed": 0, "experiments": ["exp3"], "sim": {"r_min_m": 3.0}}


def records(n: int = 6) -> list[TrialRecord]:
    exps = define_experiments(["exp3"], trials=2, p_values=parse_probabilities("1e-1..1e-6"))
    return fake_trials(plan_specs(exps, seed=3)[:n], SimConfig())


def snapshot(folder) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_round_trip_keeps_types_and_values(tmp_path):
    made = records(40)
    assert any(not r.found for r in made) and any(math.isnan(r.t_max_flux_s) for r in made)
    with ResultStore(tmp_path, CONFIG) as store:
        store.append(made[:25])
        store.append(made[25:])
    back = read_records(tmp_path)
    assert repr(back) == repr(made)  # repr: nan reads back as nan, floats exactly
    for r in back:
        assert type(r.found) is bool and type(r.n_drones) is int and type(r.point) is int
        assert type(r.p_f) is float and type(r.t_max_flux_s) is float
    assert {r.p_f for r in back} <= set(parse_probabilities("1e-1..1e-6"))
    header = (tmp_path / "trials.csv").read_text().splitlines()[0]
    assert header == ",".join(TrialRecord.field_names())


def test_reopening_resumes_with_the_stored_records(tmp_path):
    made = records()
    with ResultStore(tmp_path, CONFIG) as store:
        store.append(made[:2])
    with ResultStore(tmp_path, CONFIG) as store:
        assert repr(store.records) == repr(made[:2])
        store.append(made[2:])
    assert repr(read_records(tmp_path)) == repr(made)


def test_torn_last_line_is_dropped_and_appending_continues(tmp_path):
    made = records()
    with ResultStore(tmp_path, CONFIG) as store:
        store.append(made[:3])
    path = tmp_path / "trials.csv"
    whole = path.read_bytes()
    row = whole.splitlines(keepends=True)[-1]
    path.write_bytes(whole + row[: len(row) // 2])  # killed in the middle of a row
    assert len(read_records(tmp_path)) == 3
    with ResultStore(tmp_path, CONFIG) as store:
        assert len(store.records) == 3
        assert path.read_bytes() == whole
        store.append(made[3:])
    assert repr(read_records(tmp_path)) == repr(made)


def test_torn_header_is_rewritten(tmp_path):
    with ResultStore(tmp_path, CONFIG):
        pass
    path = tmp_path / "trials.csv"
    path.write_bytes(path.read_bytes()[:10])
    with ResultStore(tmp_path, CONFIG) as store:
        assert store.records == []
        store.append(records(1))
    assert len(read_records(tmp_path)) == 1


def test_damaged_middle_line_is_an_error(tmp_path):
    with ResultStore(tmp_path, CONFIG) as store:
        store.append(records(3))
    path = tmp_path / "trials.csv"
    lines = path.read_text().splitlines(keepends=True)
    lines[2] = "exp3,oops\n"
    path.write_text("".join(lines))
    before = snapshot(tmp_path)
    with pytest.raises(StoreError, match="line 3 is damaged"):
        ResultStore(tmp_path, CONFIG)
    assert snapshot(tmp_path) == before


def test_undecodable_file_is_an_error(tmp_path):
    with ResultStore(tmp_path, CONFIG):
        pass
    with open(tmp_path / "trials.csv", "ab") as f:
        f.write(b"\xff\xfe\n")
    with pytest.raises(StoreError, match="is damaged"):
        ResultStore(tmp_path, CONFIG)


def test_other_configuration_is_refused_and_nothing_changes(tmp_path):
    with ResultStore(tmp_path, CONFIG) as store:
        store.append(records(2))
    before = snapshot(tmp_path)
    other = {**CONFIG, "seed": 1, "sim": {"r_min_m": 2.0}}
    with pytest.raises(StoreError, match=r"configuration \(differing: seed, sim.r_min_m\)"):
        ResultStore(tmp_path, other)
    assert snapshot(tmp_path) == before


def test_foreign_folder_and_file_are_refused(tmp_path):
    (tmp_path / "mine.txt").write_text("keep me")
    with pytest.raises(StoreError, match="not an experiment results folder"):
        ResultStore(tmp_path, CONFIG)
    assert snapshot(tmp_path) == {"mine.txt": b"keep me"}
    with pytest.raises(StoreError, match="is not a folder"):
        ResultStore(tmp_path / "mine.txt", CONFIG)


def test_new_folder_is_created_with_its_configuration(tmp_path):
    out = tmp_path / "a" / "b"
    with ResultStore(out, CONFIG):
        pass
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "trials.csv"]


def test_a_folder_in_use_is_refused(tmp_path):
    with ResultStore(tmp_path, CONFIG), pytest.raises(StoreError, match="in use by another run"):
        ResultStore(tmp_path, CONFIG)
    with ResultStore(tmp_path, CONFIG):  # released on close
        pass


def test_duplicate_rows_are_read_once(tmp_path):
    made = records(2)
    with ResultStore(tmp_path, CONFIG) as store:
        store.append(made)
        store.append(made[:1])
    assert repr(read_records(tmp_path)) == repr(made)


def test_records_with_the_reading_columns_round_trip(tmp_path):
    from dataclasses import replace

    made = [replace(r, found_reading=k % 2 == 0, t_reading_s=100.0 + k if k % 2 == 0 else math.nan,
                    t_contact_reading_s=50.0 + k) for k, r in enumerate(records(6))]
    with ResultStore(tmp_path, CONFIG) as store:
        store.append(made)
    back = read_records(tmp_path)
    assert repr(back) == repr(made)
    assert [type(r.found_reading) for r in back] == [bool] * 6


def legacy_csv(folder, rows: list[TrialRecord]) -> None:
    """A trials.csv as versions before the reading columns wrote it."""
    import csv

    from mavlink_sim.experiments.store import READING_COLUMNS

    names = [n for n in TrialRecord.field_names() if n not in READING_COLUMNS]
    with open(folder / "trials.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(names)
        for r in rows:
            w.writerow([repr(v) if isinstance(v, float) else str(v)
                        for v in (getattr(r, n) for n in names)])


def test_records_of_an_earlier_version_are_read_but_never_extended(tmp_path):
    made = records(4)
    with ResultStore(tmp_path, CONFIG):
        pass
    legacy_csv(tmp_path, made)
    back = read_records(tmp_path)
    assert [r.key for r in back] == [r.key for r in made]
    assert all(r.found_reading is None and math.isnan(r.t_reading_s) for r in back)
    assert [r.t_max_flux_s for r in back] == pytest.approx([r.t_max_flux_s for r in made],
                                                          nan_ok=True)
    before = snapshot(tmp_path)
    with ResultStore(tmp_path, CONFIG) as store:
        assert store.legacy and len(store.records) == 4
        with pytest.raises(StoreError, match="earlier version.*new output folder"):
            store.append(records(6)[4:])
    assert snapshot(tmp_path) == before  # nothing the user made is changed
