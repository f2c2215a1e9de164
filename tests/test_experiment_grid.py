"""Experiment grids: size and probability parsing, the paper's defaults, stable points."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavlink_sim.experiments.grid import (
    define_experiments,
    parse_experiment_names,
    parse_probabilities,
    parse_sizes,
    plan_specs,
)

pytestmark = pytest.mark.unit


def test_probability_range_has_nine_values_per_decade():
    values = parse_probabilities("1e-1..1e-6")
    assert len(values) == 46
    assert values[:11] == (0.1, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01, 0.009)
    assert values[-3:] == (3e-06, 2e-06, 1e-06)
    assert [repr(v) for v in values[8:12]] == ["0.02", "0.01", "0.009", "0.008"]
    assert all(float(repr(v)) == v for v in values)  # CSV values read back equal
    assert parse_probabilities("1e-6..1e-1") == values
    assert parse_probabilities("1..1e-2")[:2] == (1.0, 0.9)
    assert parse_probabilities("5e-3..2e-3") == (0.005, 0.004, 0.003, 0.002)


def test_probability_lists_and_single_values():
    assert parse_probabilities("1e-3,1e-4") == (1e-3, 1e-4)
    assert parse_probabilities("1e-4, 1e-3, 1e-3") == (1e-3, 1e-4)  # sorted, once each
    assert parse_probabilities("0.25") == (0.25,)
    assert parse_probabilities("0") == (0.0,)
    assert parse_probabilities("1") == (1.0,)
    assert parse_probabilities("1e-2..1e-3,0.5") == (0.5, *parse_probabilities("1e-2..1e-3"))


@pytest.mark.parametrize("text, message", [
    ("1.5", "outside"), ("-0.1", "outside"), ("nan", "outside"), ("abc", "not a number"),
    ("", "not a number"), ("1e-1..2.5e-3", "one digit"), ("0..1e-3", "one digit"),
    ("1e-1..2", "outside"), ("1e-3,", "not a number"),
])
def test_bad_probabilities_are_refused(text, message):
    with pytest.raises(ValueError, match=message):
        parse_probabilities(text)


@given(st.integers(-8, -1), st.integers(1, 9), st.integers(-8, -1), st.integers(1, 9))
def test_any_range_holds_the_grid_values_between_its_ends(e1, m1, e2, m2):
    lo, hi = sorted([float(f"{m1}e{e1}"), float(f"{m2}e{e2}")])
    values = parse_probabilities(f"{m1}e{e1}..{m2}e{e2}")
    assert values[0] == hi and values[-1] == lo
    assert list(values) == sorted(set(values), reverse=True)
    assert all(float(f"{v:.0e}") == v for v in values)  # one digit times a power of ten


def test_sizes_lists_and_ranges():
    assert parse_sizes("5,10,20") == (5, 10, 20)
    assert parse_sizes("2-20") == tuple(range(2, 21))
    assert parse_sizes("20,2-4, 3") == (2, 3, 4, 20)
    assert parse_sizes("1") == (1,)


@pytest.mark.parametrize("text, message", [
    ("0", "below 1"), ("-3", "below 1"), ("0-5", "below 1"), ("20-2", "backwards"),
    ("a", "whole number"), ("1.5", "whole number"), ("5,,6", "whole number"),
])
def test_bad_sizes_are_refused(text, message):
    with pytest.raises(ValueError, match=message):
        parse_sizes(text)


def test_experiment_names():
    assert parse_experiment_names(["all"]) == ["exp1", "exp2", "exp3", "exp4"]
    assert parse_experiment_names(["exp3", "exp1", "exp3"]) == ["exp1", "exp3"]
    assert parse_experiment_names(["exp2,EXP4"]) == ["exp2", "exp4"]
    with pytest.raises(ValueError, match="unknown experiment 'exp9'"):
        parse_experiment_names(["exp1", "exp9"])


def test_paper_defaults():
    exp1, exp2, exp3, exp4 = define_experiments(parse_experiment_names(["all"]))
    assert (exp1.plume, exp2.plume, exp3.plume, exp4.plume) == (
        "smooth", "perturbed", "smooth", "smooth")
    assert exp1.sizes == tuple(range(2, 21)) and exp1.p_values == (0.0,)
    assert [v.label for v in exp1.variants] == ["LoCUS-heal", "MoBS"]
    assert len(exp1.points()) == 38 and exp1.trials == 100
    assert [v.label for v in exp3.variants] == ["LoCUS-heal", "LoCUS-none", "LoCUS-freeze",
                                                "MoBS"]
    assert exp3.sizes == (20,) and len(exp3.p_values) == 46 and len(exp3.points()) == 184
    assert all(pt.p_f == p and pt.p_p == 0.0 for pt, p in zip(
        exp3.points(), [p for p in exp3.p_values for _ in range(4)]))
    assert all(pt.p_p > 0 and pt.p_f == 0.0 for pt in exp4.points())
    assert all(pt.algorithm == "mobs" and pt.healing == "-" for pt in exp1.points()[1::2])
    assert len(plan_specs([exp1, exp2, exp3, exp4], seed=0)) == 44_400


def test_points_are_numbered_in_a_stable_order():
    (exp1,) = define_experiments(["exp1"], trials=3, sizes=(10, 5))
    points = exp1.points()
    assert [(p.index, p.n_drones, p.label) for p in points] == [
        (0, 5, "LoCUS-heal"), (1, 5, "MoBS"), (2, 10, "LoCUS-heal"), (3, 10, "MoBS")]
    assert points == define_experiments(["exp1"], trials=3, sizes=(5, 10))[0].points()
    specs = exp1.specs(seed=9)
    assert [s.key for s in specs[:4]] == [("exp1", 0, 0), ("exp1", 0, 1), ("exp1", 0, 2),
                                         ("exp1", 1, 0)]
    assert all(s.seed == 9 for s in specs)


def test_overrides():
    exp1, exp3 = define_experiments(["exp1", "exp3"], trials=7, sizes=(5,), p_values=(1e-3,),
                                    plume="perturbed")
    assert exp1.plume == exp3.plume == "perturbed"
    assert exp1.sizes == (5,) and exp3.p_values == (1e-3,) and exp3.sizes == (20,)
    assert exp1.trials == exp3.trials == 7
    with pytest.raises(ValueError, match="exp1 and exp2 only"):
        define_experiments(["exp3"], sizes=(5,))
    with pytest.raises(ValueError, match="exp3 and exp4 only"):
        define_experiments(["exp2"], p_values=(1e-3,))
    with pytest.raises(ValueError, match="at least 1"):
        define_experiments(["exp1"], trials=0)
    with pytest.raises(ValueError, match="at least 1"):
        define_experiments(["exp1"], sizes=(0, 5))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        define_experiments(["exp3"], p_values=(2.0,))
    with pytest.raises(ValueError, match="unknown plume"):
        define_experiments(["exp1"], plume="windy")
