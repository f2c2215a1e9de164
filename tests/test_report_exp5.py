"""exp5's report section and figures: the cells' counts and quartiles, the censored median
comparisons and their verdicts, the table rows, and the figures' axes and series."""

from __future__ import annotations

import gzip
import json
import math

import pytest
from support.trials import fake_trials

from mavlink_sim.experiments.figures import (
    FIGURE_FILES,
    draw_exp5_success,
    draw_exp5_times,
    write_figures,
)
from mavlink_sim.experiments.grid import define_experiments, plan_specs
from mavlink_sim.experiments.report import (
    DEFAULT_TIME_LIMIT_S,
    INCONCLUSIVE,
    NOT_SUPPORTED,
    SUPPORTED,
    Quartiles,
    exp5_cells,
    exp5_verdicts,
    render_report,
    rewrite_report,
)
from mavlink_sim.experiments.store import ResultStore
from mavlink_sim.experiments.trials import SimConfig, TrialRecord

pytestmark = pytest.mark.unit

ALGORITHMS = {"LoCUS-heal": ("locus", "heal"), "MoBS": ("mobs", "-"),
              "Spokes-recruit-heal": ("spokes-recruit", "heal"),
              "Sub-swarms-heal": ("sub-swarms", "heal")}


def rec(label, n=10, plume="smooth", *, flux_min=5.0, reading_min=None, found=True,
        found_reading=None, contact_min=2.0, lost=0, p_f=0.0, p_p=0.0, trial=0):
    algorithm, healing = ALGORITHMS[label]
    found_reading = found if found_reading is None else found_reading
    reading_min = flux_min if reading_min is None else reading_min
    return TrialRecord(
        experiment="exp5", point=0, trial=trial, seed=0, algorithm=algorithm,
        healing=healing, n_drones=n, plume=plume, p_f=p_f, p_p=p_p, found=found,
        t_contact_s=contact_min * 60, t_max_flux_s=flux_min * 60 if found else math.nan,
        drones_lost=lost, heals=0, healing_s=0.0, distance_m=0.0,
        end_reason="found" if found else "all lost", source_x_m=0.0, source_y_m=0.0,
        found_reading=found_reading,
        t_reading_s=reading_min * 60 if found_reading else math.nan,
        t_contact_reading_s=contact_min * 60 if found_reading else math.nan)


def group(label, flux_min, **kw):
    return [rec(label, flux_min=f, trial=k, **kw) for k, f in enumerate(flux_min)]


def test_cells_count_both_definitions_quartiles_and_losses():
    records = (group("LoCUS-heal", [4, 6, 8, 10], lost=2)
               + [rec("LoCUS-heal", found=False, found_reading=False, lost=10, trial=4)]
               + [rec("MoBS", flux_min=3, found_reading=False, trial=k) for k in range(3)]
               + [rec("MoBS", flux_min=7, reading_min=9, contact_min=math.nan, trial=3)]
               + group("LoCUS-heal", [1], n=20)
               + group("MoBS", [2], plume="perturbed", p_p=5e-3))
    cells = exp5_cells(records)
    assert list(cells) == [(("smooth", "none", 0.0), 10), (("smooth", "none", 0.0), 20),
                           (("perturbed", "in-plume", 5e-3), 10)]
    c = cells[("smooth", "none", 0.0), 10]
    assert list(c) == ["LoCUS-heal", "MoBS"]
    heal, mobs = c["LoCUS-heal"], c["MoBS"]
    assert (heal.trials, heal.found, heal.found_reading) == (5, 4, 4)
    assert heal.max_flux == Quartiles(4, 5.5 * 60, 7.0 * 60, 8.5 * 60)
    assert heal.lost_mean == pytest.approx((4 * 2 + 10) / 5)
    assert (mobs.trials, mobs.found, mobs.found_reading, mobs.fly_through) == (4, 4, 1, 1)
    assert mobs.reading == Quartiles(1, 540.0, 540.0, 540.0)
    assert mobs.contact.n == 3  # the fly-through is left out of the pass contact times
    assert mobs.contact_reading.n == 0  # ... and no trial found by reading had a contact


def test_a_hybrid_faster_than_both_supports_the_hypothesis():
    fast, slow = [2 + 0.1 * k for k in range(30)], [6 + 0.1 * k for k in range(30)]
    records = (group("LoCUS-heal", slow) + group("MoBS", slow)
               + group("Spokes-recruit-heal", fast) + group("Sub-swarms-heal", slow))
    verdicts = exp5_verdicts(records)
    assert [(v.definition, v.n) for v in verdicts] == [("pass", 10), ("reading", 10)]
    for v in verdicts:
        assert len(v.comparisons) == 4
        assert v.hybrid_verdict("Spokes-recruit-heal") == SUPPORTED
        assert v.hybrid_verdict("Sub-swarms-heal") == INCONCLUSIVE  # same times: contains 0
        assert v.verdict == SUPPORTED
        spokes_heal = next(c for c in v.comparisons
                           if (c.hybrid, c.baseline) == ("Spokes-recruit-heal", "LoCUS-heal"))
        assert spokes_heal.difference_s == pytest.approx(-4 * 60)
        assert spokes_heal.low_s <= spokes_heal.difference_s <= spokes_heal.high_s < 0


def test_slower_hybrids_do_not_support_it_and_unfound_trials_count_at_the_limit():
    times = [3 + 0.1 * k for k in range(30)]
    # Spokes-recruit finds only 10 of 30, fast: its found trials alone would flatter it.
    spokes = group("Spokes-recruit-heal", [1.0] * 10) + [
        rec("Spokes-recruit-heal", found=False, trial=10 + k) for k in range(20)]
    records = (group("LoCUS-heal", times) + group("MoBS", times) + spokes
               + group("Sub-swarms-heal", [t + 5 for t in times]))
    (v, reading) = exp5_verdicts(records)
    by = {(c.hybrid, c.baseline): c for c in v.comparisons}
    spokes_heal = by["Spokes-recruit-heal", "LoCUS-heal"]
    assert spokes_heal.median_hybrid_s == DEFAULT_TIME_LIMIT_S
    assert spokes_heal.verdict == NOT_SUPPORTED
    assert by["Sub-swarms-heal", "MoBS"].verdict == NOT_SUPPORTED
    assert v.verdict == reading.verdict == NOT_SUPPORTED
    # The reading definition is its own: a hybrid whose passes are never read loses there.
    late = [rec("Sub-swarms-heal", flux_min=1, found_reading=False, trial=k) for k in range(30)]
    records = group("LoCUS-heal", times) + group("MoBS", times) + late
    (v, reading) = exp5_verdicts(records)
    assert v.verdict == SUPPORTED and reading.verdict == NOT_SUPPORTED


def test_records_without_reading_columns_get_pass_verdicts_only():
    records = [rec(label, flux_min=5 + k % 3, trial=k) for label in ALGORITHMS
               for k in range(5)]
    old = [TrialRecord(**{**r.as_dict(), "found_reading": None, "t_reading_s": math.nan,
                          "t_contact_reading_s": math.nan}) for r in records]
    assert [v.definition for v in exp5_verdicts(old)] == ["pass"]
    assert exp5_cells(old)[("smooth", "none", 0.0), 10]["MoBS"].found_reading is None


def small_exp5(trials=3):
    (exp,) = define_experiments(["exp5"], trials=trials)
    return exp, fake_trials(plan_specs([exp], seed=0), SimConfig())


def test_the_report_of_an_exp5_run_has_its_tables_verdicts_and_no_paper_claims():
    exp, records = small_exp5()
    text = render_report([exp], records, command="locus experiment exp5 --out x")
    assert "## The paper's claims" not in text and "### C1" not in text
    section = text[text.index("## exp5"):text.index("### The hypothesis")]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "|---" not in line]
    assert len(rows) == 1 + 6 * 3 * 4  # a header, then conditions x sizes x variants
    assert sum(line.startswith("| perturbed, in-plume p = 0.005 | 40 | Sub-swarms-heal | 3 |")
               for line in rows) == 1
    verdict = text[text.index("### The hypothesis"):text.index("## Results per point")]
    vrows = [line for line in verdict.splitlines()
             if line.startswith("| ") and "|---" not in line]
    # fake records lack the reading columns: one row per condition and size, pass only
    assert len(vrows) == 1 + 18 and all(" | pass | " in line for line in vrows[1:])
    assert "reading: no data" in verdict or "- reading: no data" in verdict
    assert "the hypothesis at 18 cells" in verdict
    points = text[text.index("## Results per point"):]
    assert points.count("| Spokes-recruit-heal | 20 | perturbed |") == 3  # three conditions
    # and a report of exp1-4 has no exp5 section
    (exp1,) = define_experiments(["exp1"], trials=2, sizes=(5,))
    assert "## exp5" not in render_report([exp1], fake_trials(plan_specs([exp1], 0),
                                                              SimConfig()))


def test_rewrite_report_reads_an_exp5_folder(tmp_path):
    exp, records = small_exp5(trials=2)
    records = [TrialRecord(**{**r.as_dict(), "found_reading": r.found,
                              "t_reading_s": r.t_max_flux_s,
                              "t_contact_reading_s": r.t_contact_s}) for r in records]
    with ResultStore(tmp_path, {"experiments": [exp.as_config()],
                                "sim": {"max_ticks": 16 * 3600}}) as store:
        store.append(records)
    csv = tmp_path / "trials.csv"
    (tmp_path / "trials.csv.gz").write_bytes(gzip.compress(csv.read_bytes()))
    csv.unlink()
    assert json.loads((tmp_path / "config.json").read_text())["experiments"][0]["plume"] == "both"
    text = rewrite_report(tmp_path, command="CMD").read_text()
    assert "time limit (1.0 h" in text  # the run's own limit, from config.json
    assert " | reading | " in text and "### exp5: 6 plume and failure conditions" in text


def test_figures_of_exp5_have_a_panel_per_condition_and_both_definitions():
    records = []
    for k, label in enumerate(ALGORITHMS):
        for n in (10, 20, 40):
            records += group(label, [k + n / 10, k + n / 10 + 2, k + n / 10 + 4], n=n)
            records += group(label, [1.0], n=n, p_f=1e-4, found_reading=False)
            records += [rec(label, n=n, p_f=1e-4, found=False, trial=5)]
    fig = draw_exp5_times(records)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == ["smooth, no failures", "smooth, generic p = 0.0001"]
    for ax in axes:
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("swarm size N", "time to max (min)")
        assert ax.get_xscale() == "log"
        assert [t.get_text() for t in ax.get_xticklabels()] == ["10", "20", "40"]
    lines = {line.get_label(): line for line in axes[0].get_lines()
             if not line.get_label().startswith("_")}
    assert set(lines) == {f"{label} ({d})" for label in ALGORITHMS for d in ("pass", "reading")}
    heal = lines["LoCUS-heal (pass)"]
    assert list(heal.get_ydata()) == pytest.approx([3.0, 4.0, 6.0])  # medians, minutes
    assert [round(x, -1) for x in heal.get_xdata()] == [10, 20, 40]  # nudged, not moved
    assert heal.get_linestyle() == "-" and lines["LoCUS-heal (reading)"].get_linestyle() == "--"
    # the IQR bars: of 3.0, 5.0, 7.0 min (N = 20: 4, 6, 8) the quartiles are 1 min either side
    from matplotlib.collections import LineCollection
    bars = [c for c in axes[0].collections if isinstance(c, LineCollection)]
    assert len(bars) == 8  # one per series
    spans = {round(float(seg[1][1] - seg[0][1]), 6) for c in bars for seg in c.get_segments()}
    assert spans == {2.0}
    # generic panel: no trial found by reading, so no reading series there
    generic = {line.get_label() for line in axes[1].get_lines()
               if not line.get_label().startswith("_")}
    assert generic == {f"{label} (pass)" for label in ALGORITHMS}
    legend = fig.legends[0]
    assert len(legend.get_texts()) == 8

    success = draw_exp5_success(records)
    axes = [ax for ax in success.axes if ax.get_visible()]
    assert axes[1].get_ylabel() == "found (% of trials)"
    got = {line.get_label(): list(line.get_ydata()) for line in axes[1].get_lines()
           if not line.get_label().startswith("_")}
    assert got["MoBS (pass)"] == pytest.approx([50.0] * 3)  # 1 of 2 at every size
    assert got["MoBS (reading)"] == pytest.approx([0.0] * 3)
    assert got["Sub-swarms-heal (pass)"] == pytest.approx([50.0] * 3)


def test_write_figures_draws_exp5_only_for_exp5(tmp_path):
    _, records = small_exp5(trials=2)
    written = [p.name for p in write_figures(tmp_path, records)]
    assert written == ["exp5_times.png", "exp5_success.png"] == list(FIGURE_FILES[3:])
    assert draw_exp5_times([r for r in records if r.experiment != "exp5"]) is None
