"""Report and figures: statistics, the claims logic on hand-made records, and drawing."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from support.trials import fake_trials

from mavlink_sim.experiments.figures import (
    FIGURE_FILES,
    draw_fig5,
    draw_fig6,
    draw_sizes,
    write_figures,
)
from mavlink_sim.experiments.grid import define_experiments, parse_probabilities, plan_specs
from mavlink_sim.experiments.report import (
    CUTOFFS,
    DEPENDS_ON_COUNTING,
    DEPENDS_ON_CUTOFF,
    NO_READING,
    NOT_ENOUGH,
    NOT_SUPPORTED,
    SUPPORTED,
    PointSummary,
    TimeStats,
    as_reading,
    bootstrap_difference,
    check_claims,
    render_report,
    success_onset,
)
from mavlink_sim.experiments.trials import SimConfig, TrialRecord

pytestmark = pytest.mark.unit

LABELS = {"LoCUS-heal": ("locus", "heal"), "LoCUS-none": ("locus", "none"),
          "LoCUS-freeze": ("locus", "freeze"), "MoBS": ("mobs", "-")}


def rec(experiment: str, label: str, n: int = 5, plume: str = "smooth", *, found: bool = True,
        contact_s: float = 60.0, flux_s: float = 120.0, p_f: float = 0.0, p_p: float = 0.0,
        trial: int = 0) -> TrialRecord:
    algorithm, healing = LABELS[label]
    return TrialRecord(
        experiment=experiment, point=0, trial=trial, seed=0, algorithm=algorithm,
        healing=healing, n_drones=n, plume=plume, p_f=p_f, p_p=p_p, found=found,
        t_contact_s=contact_s, t_max_flux_s=flux_s if found else math.nan, drones_lost=0,
        heals=0, healing_s=0.0, distance_m=0.0, end_reason="found" if found else "all lost",
        source_x_m=0.0, source_y_m=0.0)


def times(experiment, label, n, plume, flux_min, contact_min=None):
    """Found trials with the given times to max flux (and contact), minutes."""
    contact_min = contact_min or [t / 2 for t in flux_min]
    return [rec(experiment, label, n, plume, contact_s=c * 60, flux_s=f * 60, trial=k)
            for k, (f, c) in enumerate(zip(flux_min, contact_min))]


def claim(records, name):
    return {c.name: c for c in check_claims(records)}[name]


def test_time_stats_use_found_trials_only():
    group = [rec("exp1", "MoBS", flux_s=60.0), rec("exp1", "MoBS", flux_s=180.0),
             rec("exp1", "MoBS", found=False)]
    s = PointSummary.of(group)
    assert (s.trials, s.found) == (3, 2)
    assert s.max_flux == TimeStats(2, 120.0, 120.0, pytest.approx(84.8528, rel=1e-4), 180.0)
    assert s.contact.n == 2  # the unfound trial's contact time does not count either
    assert TimeStats.of([]).n == 0 and math.isnan(TimeStats.of([5.0]).sd_s)


def test_c1_compares_mean_and_sd_at_five_drones_on_the_smooth_plume():
    locus = times("exp1", "LoCUS-heal", 5, "smooth", [10, 11, 12])
    mobs = times("exp1", "MoBS", 5, "smooth", [5, 20, 35])
    assert claim(locus + mobs, "C1").verdict == SUPPORTED
    slow_locus = times("exp1", "LoCUS-heal", 5, "smooth", [30, 31, 32])
    c1 = claim(slow_locus + mobs, "C1")
    assert c1.verdict == NOT_SUPPORTED  # mean above MoBS's, though sd below
    assert any("mean: LoCUS 31.00 min, MoBS 20.00 min" in e for e in c1.evidence)
    assert claim(locus, "C1").verdict == NOT_ENOUGH
    perturbed = times("exp2", "LoCUS-heal", 5, "perturbed", [10, 11, 12])
    assert claim(perturbed + mobs, "C1").verdict == NOT_ENOUGH


def test_c2_mobs_first_contact_faster_at_ten_and_twenty():
    records = []
    for n in (10, 20):
        records += times("exp1", "LoCUS-heal", n, "smooth", [20, 20], [10, 12])
        records += times("exp1", "MoBS", n, "smooth", [20, 20], [5, 6])
    assert claim(records, "C2").verdict == SUPPORTED
    records += times("exp1", "MoBS", 20, "smooth", [20], [100])
    assert claim(records, "C2").verdict == NOT_SUPPORTED
    assert claim(records[:4], "C2").verdict == SUPPORTED  # N = 10 only: judged on it
    assert claim([], "C2").verdict == NOT_ENOUGH


def test_c3_every_perturbed_size_and_the_paper_outliers():
    records = []
    for n in (2, 5, 10, 20):
        records += times("exp2", "LoCUS-heal", n, "perturbed", [10, 12])
        records += times("exp2", "MoBS", n, "perturbed", [15, 60 * n])
    c3 = claim(records, "C3")
    assert c3.verdict == SUPPORTED
    assert any("N = 5:" in e and "MoBS 300.00 min (paper's MoBS: 344 min)" in e
               for e in c3.evidence)
    records += times("exp2", "LoCUS-heal", 2, "perturbed", [10_000])
    assert claim(records, "C3").verdict == NOT_SUPPORTED


def test_c4_needs_lower_sd_everywhere():
    records = []
    for plume, exp in (("smooth", "exp1"), ("perturbed", "exp2")):
        for n in (5, 10, 20):
            records += times(exp, "LoCUS-heal", n, plume, [10, 11], [5, 6])
            records += times(exp, "MoBS", n, plume, [5, 25], [1, 20])
    assert claim(records, "C4").verdict == SUPPORTED
    records += times("exp1", "LoCUS-heal", 10, "smooth", [100], [1])
    c4 = claim(records, "C4")
    assert c4.verdict == NOT_SUPPORTED
    assert sum("(fails)" in e for e in c4.evidence) == 1


def failure_records(experiment: str, onsets: dict[str, float], field: str = "p_f",
                    soft: dict[str, float] | None = None):
    """20 trials per point; each variant succeeds 20/20 below its onset, 5/20 from it
    (below every cut-off). ``soft``: variants that from that p on succeed 14/20 (70 %:
    failing at the 75 and 90 % cut-offs but not at 50 %)."""
    records = []
    soft = soft or {}
    for p in parse_probabilities("1e-1..1e-6"):
        for label, onset in onsets.items():
            for k in range(20):
                ok = p < onset or k % 4 == 0
                if label in soft and soft[label] <= p < onset:
                    ok = k < 14
                records.append(rec(experiment, label, 20, found=ok, trial=k, **{field: p}))
    return records


def test_success_onset():
    records = failure_records("exp3", {"MoBS": 3e-4})
    onset, tested = success_onset(records, lambda r: r.p_f)
    assert onset == 3e-4 and len(tested) == 46 and tested[0] == 1e-6
    assert success_onset(failure_records("exp3", {"MoBS": 1.0}), lambda r: r.p_f)[0] is None


def test_c5_onsets_in_the_paper_bands():
    paper_like = {"LoCUS-heal": 5e-4, "MoBS": 2e-4, "LoCUS-freeze": 1e-5, "LoCUS-none": 1e-2}
    c5 = claim(failure_records("exp3", paper_like), "C5")
    assert c5.verdict == SUPPORTED  # LoCUS-none is reported, not judged
    assert any(e.startswith("cut-off 90%, LoCUS-none: onset 0.01") and "not judged" in e
               for e in c5.evidence)
    late_freeze = {**paper_like, "LoCUS-freeze": 1e-3}
    assert claim(failure_records("exp3", late_freeze), "C5").verdict == NOT_SUPPORTED
    never = {**paper_like, "MoBS": 2.0}
    assert claim(failure_records("exp3", never), "C5").verdict == NOT_SUPPORTED
    narrow = [r for r in failure_records("exp3", paper_like) if r.p_f >= 1e-2]
    assert claim(narrow, "C5").verdict == NOT_ENOUGH  # fails at the smallest p tested
    assert claim(failure_records("exp3", {"MoBS": 2e-4}), "C5").verdict == NOT_ENOUGH


def test_an_onset_verdict_that_changes_with_the_cut_off_says_so():
    paper_like = {"LoCUS-heal": 5e-4, "MoBS": 2e-4, "LoCUS-freeze": 1e-5, "LoCUS-none": 1e-2}
    # From 2e-6 LoCUS-freeze succeeds 70 %: at 90 % and 75 % it fails from 2e-6 (outside
    # "about 1e-5"), at 50 % from 1e-5 (inside).
    records = failure_records("exp3", paper_like, soft={"LoCUS-freeze": 2e-6})
    c5 = claim(records, "C5")
    assert c5.verdict == DEPENDS_ON_CUTOFF
    assert "cut-off 50%: supported" in c5.evidence
    assert "cut-off 75%: not supported" in c5.evidence
    assert "cut-off 90%: not supported" in c5.evidence
    assert any(e.startswith("cut-off 50%, LoCUS-freeze: onset 1e-05") for e in c5.evidence)
    assert any(e.startswith("cut-off 90%, LoCUS-freeze: onset 2e-06") for e in c5.evidence)
    for cutoff in CUTOFFS:  # every onset at every cut-off
        assert sum(e.startswith(f"cut-off {cutoff:.0%}, ") for e in c5.evidence) == 4
    text = render_report(define_experiments(["exp3"]), records)
    assert f"| C5 | {DEPENDS_ON_CUTOFF} |" in text


def test_c6_uses_in_plume_failures():
    paper_like = {"LoCUS-heal": 1e-2, "MoBS": 2e-2, "LoCUS-freeze": 1e-4, "LoCUS-none": 1e-4}
    assert claim(failure_records("exp4", paper_like, "p_p"), "C6").verdict == SUPPORTED
    assert claim(failure_records("exp3", paper_like), "C6").verdict == NOT_ENOUGH
    early = {**paper_like, "MoBS": 1e-4}
    assert claim(failure_records("exp4", early, "p_p"), "C6").verdict == NOT_SUPPORTED


def synthetic_run(names=("exp1", "exp2", "exp3", "exp4"), sizes=(2, 5, 10, 20), trials=4):
    exps = define_experiments(list(names), trials=trials,
                              sizes=sizes if {"exp1", "exp2"} & set(names) else None,
                              p_values=parse_probabilities("1e-1..1e-4")
                              if {"exp3", "exp4"} & set(names) else None)
    return exps, fake_trials(plan_specs(exps, seed=1), SimConfig())


def test_report_has_tables_definitions_and_verdicts():
    exps, records = synthetic_run()
    text = render_report(exps, records, command="locus experiment all --out x",
                         figures=["fig5_times.png"])
    assert "locus experiment all --out x" in text and "![fig5_times.png](fig5_times.png)" in text
    for name in ("C1", "C2", "C3", "C4", "C5", "C6"):
        assert f"### {name}: " in text
    assert text.count("Check: ") == 6 and "found trials only" in text
    for exp in exps:
        assert f"### {exp.title}" in text
    rows = [line for line in text.splitlines()
            if line.startswith("| ") and "LoCUS-freeze" in line and "| 20 |" in line]
    assert len(rows) == 2 * 28  # exp3 and exp4: 28 probabilities each
    verdicts = {line.split(" | ")[1] for line in text.splitlines() if line.startswith("| C")}
    assert len([line for line in text.splitlines() if line.startswith("| C")]) == 6
    assert verdicts <= {SUPPORTED, NOT_SUPPORTED, NOT_ENOUGH, DEPENDS_ON_CUTOFF,
                        DEPENDS_ON_COUNTING}
    # The fake records have no reading columns: the report says so, plainly.
    assert "lack the reading columns" in text
    assert text.count(f"Under the reading definition: {NO_READING}.") == 6
    assert "contact median (fly-throughs left out)" in text
    assert text.count("Success definition: pass") == 6


def reading(r: TrialRecord, *, found: bool, t_s: float, contact_s: float) -> TrialRecord:
    return replace(r, found_reading=found, t_reading_s=t_s if found else math.nan,
                   t_contact_reading_s=contact_s)


def test_fly_throughs_are_counted_in_the_tables_and_both_ways_in_c2():
    records = []
    for n in (10, 20):
        # MoBS's contacts are faster with LoCUS's fly-through (a pass at 0.5 min before
        # any contact) left out, slower with it counted at its pass time.
        records += times("exp1", "MoBS", n, "smooth", [20, 20], [5, 6])
        records += times("exp1", "LoCUS-heal", n, "smooth", [20, 20, 20], [7, 8, 0])
    flown = [replace(r, t_contact_s=math.nan, t_max_flux_s=30.0)
             if r.algorithm == "locus" and r.trial == 2 else r for r in records]
    c2 = claim(flown, "C2")
    assert c2.verdict == DEPENDS_ON_COUNTING
    assert any(e.startswith("fly-throughs left out, N = 10: mean contact MoBS 5.50 min "
                            "(n = 2), LoCUS 7.50 min (n = 2)") for e in c2.evidence)
    assert any(e.startswith("fly-throughs counted at their pass time, N = 10: mean contact "
                            "MoBS 5.50 min (n = 2), LoCUS 5.17 min (n = 3)")
               for e in c2.evidence)
    summary = PointSummary.of([r for r in flown if r.algorithm == "locus" and r.n_drones == 10])
    assert (summary.found, summary.fly_through, summary.contact.n) == (3, 1, 2)
    exps = define_experiments(["exp1"], sizes=(10, 20), trials=3)
    rows = [line for line in render_report(exps, flown).splitlines()
            if line.startswith("| exp1 | LoCUS-heal |")]
    assert rows == ["| exp1 | LoCUS-heal | 6 | 6 | 2 | n/a |"]  # trials, found, fly-throughs


def test_claims_under_the_reading_definition():
    locus = times("exp1", "LoCUS-heal", 5, "smooth", [10, 11, 12])
    mobs = times("exp1", "MoBS", 5, "smooth", [5, 20, 35])
    # Under the reading definition LoCUS reads within 1 m only much later.
    records = ([reading(r, found=True, t_s=r.t_max_flux_s + 3600, contact_s=r.t_contact_s)
                for r in locus]
               + [reading(r, found=True, t_s=r.t_max_flux_s, contact_s=r.t_contact_s)
                  for r in mobs])
    c1 = claim(records, "C1")
    assert c1.verdict == SUPPORTED and c1.reading_verdict == NOT_SUPPORTED
    assert any("mean: LoCUS 71.00 min, MoBS 20.00 min" in e for e in c1.reading_evidence)
    view = as_reading(records)
    assert [r.t_max_flux_s for r in view[:3]] == [4200.0, 4260.0, 4320.0]
    text = render_report(define_experiments(["exp1"], sizes=(5,), trials=3), records)
    assert "All 6 records have the reading columns." in text
    assert f"| C1 | {SUPPORTED} | {NOT_SUPPORTED} |" in text


def test_bootstrap_interval_is_seeded_and_covers_the_difference():
    rng = np.random.default_rng(5)
    a, b = rng.normal(10.0, 2.0, 200), rng.normal(12.0, 2.0, 150)
    diff, low, high = bootstrap_difference(a, b)
    assert diff == pytest.approx(a.mean() - b.mean())
    assert low < diff < high < 0  # two clearly different means: 0 is outside
    assert bootstrap_difference(a, b) == (diff, low, high)  # the same numbers every time
    # ... in any order: records come in the order the workers finished them
    assert bootstrap_difference(rng.permutation(a), b[::-1]) == (diff, low, high)
    assert high - low == pytest.approx(2 * 1.96 * math.sqrt(4 / 200 + 4 / 150), rel=0.15)
    d_sd, lo_sd, hi_sd = bootstrap_difference(a, a + 0.0, "sd")
    assert d_sd == 0.0 and lo_sd < 0 < hi_sd
    assert all(math.isnan(x) for x in bootstrap_difference([1.0], b))
    c1 = claim(times("exp1", "LoCUS-heal", 5, "smooth", [10, 11, 12])
               + times("exp1", "MoBS", 5, "smooth", [5, 20, 35]), "C1")
    assert any(e.startswith("mean difference LoCUS - MoBS: -9.00 min, 95 % bootstrap "
                            "interval") and "includes 0" in e for e in c1.evidence)


def test_report_of_nothing_does_not_crash():
    text = render_report(define_experiments(["exp1"]), [])
    assert text.count(NOT_ENOUGH) >= 6


def is_png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_figures_of_every_experiment(tmp_path):
    _, records = synthetic_run()
    written = write_figures(tmp_path, records)
    assert [p.name for p in written] == list(FIGURE_FILES[:3])  # exp5's need exp5 records
    assert all(is_png(p) and p.stat().st_size > 10_000 for p in written)


@pytest.mark.parametrize("names, sizes, expected", [
    (("exp1",), (5,), ["fig5_times.png", "sizes.png"]),
    (("exp2",), (3, 4), ["fig5_times.png", "sizes.png"]),  # no paper size: draws what is there
    (("exp4",), None, ["fig6_failures.png"]),
])
def test_figures_draw_only_what_the_data_holds(tmp_path, names, sizes, expected):
    _, records = synthetic_run(names, sizes)
    assert [p.name for p in write_figures(tmp_path, records)] == expected
    assert write_figures(tmp_path, []) == []


def test_figures_survive_points_without_found_trials(tmp_path):
    records = [rec("exp1", "MoBS", 5, found=False), rec("exp1", "LoCUS-heal", 5),
               rec("exp3", "MoBS", 20, found=False, p_f=0.1), rec("exp3", "MoBS", 20, p_f=0.0)]
    assert len(write_figures(tmp_path, records)) == 3


# --- the figures' content: axes, series, counts (the matplotlib objects, not the PNG) ----


def test_fig5_bars_are_the_means_with_sd_and_median_stars():
    records = (times("exp1", "LoCUS-heal", 5, "smooth", [10, 20], [4, 6])
               + times("exp1", "MoBS", 5, "smooth", [30, 50, 70], [2, 4, 12])
               + times("exp1", "MoBS", 10, "smooth", [6, 6], [1, 3]))
    fig = draw_fig5(records)
    flux, contact = fig.axes
    assert flux.get_ylabel() == "time to max flux (min)"
    assert contact.get_ylabel() == "time to first contact (min)"
    assert [t.get_text() for t in contact.get_xticklabels()] == ["N = 5", "N = 10"]
    from matplotlib.container import BarContainer

    def bar_heights(ax):
        return {c.get_label(): [b.get_height() for b in c] for c in ax.containers
                if isinstance(c, BarContainer)}

    bars = bar_heights(flux)
    assert bars == {"LoCUS-heal, smooth (exp1)": [15.0], "MoBS, smooth (exp1)": [50.0, 6.0]}
    assert bar_heights(contact) == {"LoCUS-heal, smooth (exp1)": [5.0], "MoBS, smooth (exp1)": [6.0, 2.0]}
    # Error bars: one sd either side (MoBS at N = 5: sd of 30, 50, 70 is 20 min).
    mobs = next(c for c in flux.containers
                if isinstance(c, BarContainer) and c.get_label().startswith("MoBS"))
    assert mobs.errorbar is not None
    (segments,) = mobs.errorbar.lines[2]
    spans = sorted(abs(seg[1][1] - seg[0][1]) for seg in segments.get_segments())
    assert spans == pytest.approx([0.0, 40.0])  # N = 10: sd 0; N = 5: 2 x 20 min
    stars = [line for line in flux.lines if line.get_marker() == "*"]
    assert sorted(float(y) for line in stars for y in line.get_ydata()) == [6.0, 15.0, 50.0]


def test_fig6_counts_successes_per_probability_and_variant():
    records = failure_records("exp3", {"LoCUS-heal": 5e-4, "MoBS": 2e-4})
    (ax,) = draw_fig6(records).axes
    assert ax.get_xscale() == "log"
    assert ax.get_xlabel() == "p_f (failure probability per tick)"
    assert ax.get_ylabel() == "successes (of 20 trials)"
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert set(lines) == {"LoCUS-heal", "MoBS"}
    heal = lines["LoCUS-heal"]
    xs, ys = list(heal.get_xdata()), list(heal.get_ydata())
    assert len(xs) == 46 and xs == sorted(xs)
    assert all(y == (20 if x < 5e-4 else 5) for x, y in zip(xs, ys))
    assert ax.get_title().startswith("exp3: generic failures, smooth plume")


def test_sizes_figure_has_every_series_and_the_found_counts():
    records = (times("exp1", "LoCUS-heal", 5, "smooth", [10, 20])
               + [rec("exp1", "LoCUS-heal", 5, found=False, trial=9)]
               + times("exp1", "LoCUS-heal", 10, "smooth", [8])
               + times("exp2", "MoBS", 5, "perturbed", [40, 44, 48]))
    top, middle, bottom = draw_sizes(records).axes
    assert (top.get_ylabel(), middle.get_ylabel(), bottom.get_ylabel()) == (
        "time to max flux (min)", "time to first contact (min)", "found (trials)")
    assert bottom.get_xlabel() == "swarm size N"
    found = {line.get_label(): (list(line.get_xdata()), list(line.get_ydata()))
             for line in bottom.get_lines()}
    assert found == {"LoCUS-heal, smooth (exp1)": ([5, 10], [2, 1]),
                     "MoBS, perturbed (exp2)": ([5], [3])}
    means = {line.get_label(): list(line.get_ydata()) for line in top.get_lines()}
    assert means["LoCUS-heal, smooth (exp1) mean"] == [15.0, 8.0]
    assert means["MoBS, perturbed (exp2) median"] == [44.0]


def test_the_report_rewriter_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    from mavlink_sim.experiments.report import main

    (tmp_path / "notes.txt").write_text("mine")
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is not a run folder: no config.json and no trials.csv(.gz)" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]  # nothing written
    (tmp_path / "config.json").write_text("{not json")
    (tmp_path / "trials.csv").write_text("")
    assert main([str(tmp_path)]) == 2
    assert "cannot read the run" in capsys.readouterr().err
    assert not (tmp_path / "report.md").exists()


def test_the_documented_report_command_runs_as_a_script_without_warnings(tmp_path):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "mavlink_sim.experiments.report", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    # One line: the refusal. (The package used to import the report first, and Python
    # warned that the module ran twice.)
    assert done.stderr.count("\n") == 1 and "is not a run folder" in done.stderr, done.stderr
