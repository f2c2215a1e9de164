"""The experiments' figures (matplotlib, PNG), drawn from trial records.

* ``fig5_times.png``: the paper's Fig. 5, time to max flux (top) and to first contact
  (bottom) for N = 5, 10, 20, both plumes, LoCUS vs MoBS: bars at the mean with one standard
  deviation either side, stars at the median, minutes, found trials only.
* ``fig6_failures.png``: the paper's Fig. 6, successes out of the trials against the failure
  probability per tick (log axis), generic (exp3) and in-plume (exp4), each variant.
* ``sizes.png``: every size run, mean and median times and success counts against N.
* ``exp5_times.png``: exp5, time to the maximum against N per variant, one panel per
  condition (plume x failure model): median with the interquartile range, found trials
  only; the pass definition solid with circles, the reading one dashed with squares.
* ``exp5_success.png``: exp5, successes (percent of the trials) against N, the same
  panels and line styles.

Each figure draws only what the records hold (``--sizes 5`` gives a Fig. 5 with one size)
and is skipped when they hold nothing for it. matplotlib is imported only when drawing, and
through :class:`matplotlib.figure.Figure` (no pyplot, no global state, no display needed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from mavlink_sim.experiments.grid import FAILURE_VARIANTS, label_of
from mavlink_sim.experiments.report import (
    DEFINITIONS,
    PointSummary,
    Quartiles,
    TimeStats,
    condition_text,
    exp5_cells,
)
from mavlink_sim.experiments.trials import TrialRecord

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["FIGURE_FILES", "draw_exp5_success", "draw_exp5_times", "draw_fig5", "draw_fig6",
           "draw_sizes", "write_figures"]

FIGURE_FILES = ("fig5_times.png", "fig6_failures.png", "sizes.png", "exp5_times.png",
                "exp5_success.png")
PAPER_SIZES = (5, 10, 20)
COLOURS = {"LoCUS-heal": "tab:blue", "LoCUS-none": "tab:green", "LoCUS-freeze": "tab:red",
           "MoBS": "tab:orange", "Spokes-recruit-heal": "tab:purple",
           "Sub-swarms-heal": "tab:brown"}
DEFINITION_STYLES = {"pass": dict(linestyle="-", marker="o"),
                     "reading": dict(linestyle="--", marker="s", markerfacecolor="none")}
FAILURE_STYLES = {"LoCUS-heal": dict(linestyle="-", linewidth=2.5),
                  "LoCUS-none": dict(linestyle="-", linewidth=1.0),
                  "LoCUS-freeze": dict(linestyle="-.", linewidth=1.0),
                  "MoBS": dict(linestyle="--", linewidth=1.5)}

Series = tuple[str, str, str, str]  # experiment, plume, algorithm, healing


def _figure(**kwargs) -> Figure:
    from matplotlib.figure import Figure

    return Figure(layout="constrained", **kwargs)


def _size_groups(records: Sequence[TrialRecord]) -> dict[tuple[Series, int], PointSummary]:
    """Summaries of the size experiments per (series, N)."""
    groups: dict[tuple[Series, int], list[TrialRecord]] = {}
    for r in records:
        if r.experiment in ("exp1", "exp2"):
            series = (r.experiment, r.plume, r.algorithm, r.healing)
            groups.setdefault((series, r.n_drones), []).append(r)
    return {key: PointSummary.of(group) for key, group in groups.items()}


def _series_label(series: Series) -> str:
    experiment, plume, algorithm, healing = series
    return f"{label_of(algorithm, healing)}, {plume} ({experiment})"


def _minutes(seconds: float) -> float:
    return seconds / 60.0


def draw_fig5(records: Sequence[TrialRecord]) -> Figure | None:
    """Fig. 5: mean +- sd bars with median stars, per size, plume and algorithm."""
    groups = _size_groups(records)
    if not groups:
        return None
    series = sorted({s for s, _ in groups})
    present = sorted({n for _, n in groups})
    sizes = [n for n in PAPER_SIZES if n in present] or present
    fig = _figure(figsize=(max(6.0, 2.2 * len(sizes)), 7.0))
    axes = fig.subplots(2, 1, sharex=True)
    width = 0.8 / len(series)
    for ax, what, title in zip(axes, ("max_flux", "contact"),
                               ("time to max flux", "time to first contact")):
        for j, s in enumerate(series):
            offset = (j - (len(series) - 1) / 2) * width
            stats: list[tuple[int, TimeStats]] = [
                (i, getattr(groups[s, n], what)) for i, n in enumerate(sizes) if (s, n) in groups
            ]
            stats = [(i, t) for i, t in stats if t.n > 0]
            if not stats:
                continue
            xs = [i + offset for i, _ in stats]
            label = label_of(s[2], s[3])
            ax.bar(xs, [_minutes(t.mean_s) for _, t in stats], width * 0.95,
                   yerr=[0.0 if math.isnan(t.sd_s) else _minutes(t.sd_s) for _, t in stats],
                   capsize=3, color=COLOURS.get(label, "tab:gray"), edgecolor="black",
                   hatch="//" if s[1] == "perturbed" else None, label=_series_label(s))
            ax.plot(xs, [_minutes(t.median_s) for _, t in stats], "*", color="black",
                    markersize=9, label="median" if j == 0 else None)
        ax.set_ylabel(f"{title} (min)")
        ax.set_ylim(bottom=0)
        ax.grid(axis="y", alpha=0.3)
    axes[-1].set_xticks(range(len(sizes)), [f"N = {n}" for n in sizes])
    axes[0].legend(fontsize="small")
    axes[0].set_title("mean ± 1 sd (bars), median (stars); found trials only")
    return fig


def draw_fig6(records: Sequence[TrialRecord]) -> Figure | None:
    """Fig. 6: successes against failure probability, one panel per failure model."""
    panels = [(exp, title, field) for exp, title, field in (
        ("exp3", "generic failures", "p_f"), ("exp4", "in-plume failures", "p_p"))
        if any(r.experiment == exp for r in records)]
    if not panels:
        return None
    fig = _figure(figsize=(6.0 * len(panels), 4.5))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (exp, title, field) in zip(axes, panels):
        exp_records = [r for r in records if r.experiment == exp]
        most_trials = 0
        for variant in FAILURE_VARIANTS:
            by_p: dict[float, list[TrialRecord]] = {}
            for r in exp_records:
                if (r.algorithm, r.healing) == (variant.algorithm, variant.healing):
                    by_p.setdefault(getattr(r, field), []).append(r)
            ps = sorted(p for p in by_p if p > 0)  # p = 0 has no place on a log axis
            if not ps:
                continue
            most_trials = max(most_trials, *(len(by_p[p]) for p in ps))
            ax.plot(ps, [sum(r.found for r in by_p[p]) for p in ps], marker="o", markersize=3,
                    color=COLOURS[variant.label], label=variant.label,
                    **FAILURE_STYLES[variant.label])
        plumes = sorted({r.plume for r in exp_records})
        ax.set_xscale("log")
        ax.set_xlabel(f"{field} (failure probability per tick)")
        ax.set_ylabel(f"successes (of {most_trials} trials)")
        ax.set_ylim(-2, most_trials + 2)
        ax.set_title(f"{exp}: {title}, {'/'.join(plumes)} plume, N = 20")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    return fig


def draw_sizes(records: Sequence[TrialRecord]) -> Figure | None:
    """Every size: mean (solid) and median (dashed) times, and successes, against N."""
    groups = _size_groups(records)
    if not groups:
        return None
    series = sorted({s for s, _ in groups})
    sizes = sorted({n for _, n in groups})
    fig = _figure(figsize=(7.0, 9.0))
    axes = fig.subplots(3, 1, sharex=True)
    for k, s in enumerate(series):
        summaries = [(n, groups[s, n]) for n in sizes if (s, n) in groups]
        ns = [n for n, _ in summaries]
        colour = f"C{k}"
        for ax, what in zip(axes[:2], ("max_flux", "contact")):
            stats = [getattr(p, what) for _, p in summaries]
            ax.plot(ns, [_minutes(t.mean_s) for t in stats], "o-", color=colour,
                    label=f"{_series_label(s)} mean")
            ax.plot(ns, [_minutes(t.median_s) for t in stats], "s--", color=colour,
                    markersize=3, label=f"{_series_label(s)} median")
        axes[2].plot(ns, [p.found for _, p in summaries], "o-", color=colour,
                     label=_series_label(s))
    axes[0].set_ylabel("time to max flux (min)")
    axes[1].set_ylabel("time to first contact (min)")
    axes[2].set_ylabel("found (trials)")
    axes[2].set_xlabel("swarm size N")
    axes[2].set_xticks(sizes)
    most_trials = max(p.trials for p in groups.values())
    axes[2].set_ylim(0, most_trials * 1.05 + 0.5)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="x-small", ncol=2)
    axes[2].legend(fontsize="x-small")
    axes[0].set_title("no failures; times over found trials only")
    return fig


def _exp5_panels(records: Sequence[TrialRecord]):
    """exp5 cells grouped per condition: ``[(condition, {N: {label: cell}})]`` and the
    axes grid (rows: plumes, columns: failure models) they go into."""
    panels: dict = {}
    for (condition, n), by_label in exp5_cells(records).items():
        panels.setdefault(condition, {})[n] = by_label
    return list(panels.items())


def _exp5_figure(records: Sequence[TrialRecord], title: str, ylabel: str, values):
    """One panel per exp5 condition; ``values(cell, definition)`` gives ``(y, low, high)``
    (low/high None for no error bar) or None when the cell has nothing to draw."""
    panels = _exp5_panels(records)
    if not panels:
        return None
    plumes = sorted({c[0] for c, _ in panels}, key=lambda p: p != "smooth")
    models = []
    for c, _ in panels:
        if (c[1], c[2]) not in models:
            models.append((c[1], c[2]))
    fig = _figure(figsize=(4.2 * len(models), 3.6 * len(plumes) + 0.6))
    axes = fig.subplots(len(plumes), len(models), squeeze=False)
    sizes = sorted({n for _, by_n in panels for n in by_n})
    for condition, by_n in panels:
        ax = axes[plumes.index(condition[0])][models.index((condition[1], condition[2]))]
        labels = []
        for by_label in by_n.values():
            labels += [x for x in by_label if x not in labels]
        for k, label in enumerate(labels):
            for d, definition in enumerate(DEFINITIONS):
                pts = [(n, values(by_n[n][label], definition)) for n in sorted(by_n)
                       if label in by_n[n]]
                pts = [(n, v) for n, v in pts if v is not None and not math.isnan(v[0])]
                if not pts:
                    continue
                slot = 2 * k + d - (2 * len(labels) - 1) / 2
                shift = 1 + 0.012 * slot  # log x: a multiplicative nudge, series side by side
                xs = [n * shift for n, _ in pts]
                ys = [v[0] for _, v in pts]
                colour = COLOURS.get(label, f"C{k}")
                style = DEFINITION_STYLES[definition]
                ax.plot(xs, ys, color=colour, markersize=4, label=f"{label} ({definition})",
                        **style)
                if all(v[1] is not None for _, v in pts):  # the IQR, as bars without a line
                    ax.errorbar(xs, ys, yerr=[[y - v[1] for y, (_, v) in zip(ys, pts)],
                                              [v[2] - y for y, (_, v) in zip(ys, pts)]],
                                fmt="none", ecolor=colour, capsize=2,
                                linestyle=style["linestyle"])
        ax.set_xscale("log")
        ax.set_xticks(sizes, [str(n) for n in sizes])
        ax.minorticks_off()
        ax.set_xlabel("swarm size N")
        ax.set_ylabel(ylabel)
        ax.set_title(condition_text(condition), fontsize="medium")
        ax.grid(alpha=0.3)
    for row in axes:
        for ax in row:
            if not ax.has_data():
                ax.set_visible(False)
    legend: dict = {}
    for ax in fig.axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, handle)
    fig.legend(list(legend.values()), list(legend), loc="outside lower center", ncol=4,
               fontsize="small")
    fig.suptitle(title)
    return fig


def _exp5_time(cell, definition: str):
    q: Quartiles = cell.max_flux if definition == "pass" else cell.reading
    if not q.n:
        return None
    return q.median_s / 60, q.q1_s / 60, q.q3_s / 60


def _exp5_success(cell, definition: str):
    found = cell.found if definition == "pass" else cell.found_reading
    if found is None or not cell.trials:
        return None
    return 100.0 * found / cell.trials, None, None


def draw_exp5_times(records: Sequence[TrialRecord]) -> Figure | None:
    """exp5: median time to the maximum (IQR bars) against N, per condition and variant,
    both success definitions."""
    fig = _exp5_figure(records, "exp5: time to the maximum, median and interquartile range "
                       "(found trials only); pass solid, reading dashed",
                       "time to max (min)", _exp5_time)
    if fig is not None:
        for ax in fig.axes:
            if ax.get_visible():
                ax.set_ylim(bottom=0)
    return fig


def draw_exp5_success(records: Sequence[TrialRecord]) -> Figure | None:
    """exp5: successes (percent of trials) against N, per condition and variant, both
    success definitions."""
    fig = _exp5_figure(records, "exp5: successes; pass solid, reading dashed",
                       "found (% of trials)", _exp5_success)
    if fig is not None:
        for ax in fig.axes:
            if ax.get_visible():
                ax.set_ylim(-3, 103)
    return fig


def write_figures(folder: str | Path, records: Sequence[TrialRecord]) -> list[Path]:
    """Draw every figure the records allow into ``folder``; returns the files written."""
    written = []
    for name, draw in zip(FIGURE_FILES, (draw_fig5, draw_fig6, draw_sizes, draw_exp5_times,
                                         draw_exp5_success)):
        fig = draw(records)
        if fig is not None:
            path = Path(folder) / name
            fig.savefig(path, dpi=130)
            written.append(path)
    return written
