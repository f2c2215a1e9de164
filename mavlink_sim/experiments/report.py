"""``report.md``: measured statistics per point and the paper's claims C1-C6 checked.

Every number comes from the trial records. Time statistics (median, mean, sample standard
deviation with n - 1, longest) use found trials only, since a trial that never found the
maximum has no time to max flux; success counts use every trial. Absolute times depend on
the speed model (see ``LOCUS_SPEC.md``), so the claims are checked as orderings and bands,
never against the paper's minutes.

Two success definitions (see :class:`~mavlink_sim.experiments.trials.TrialRecord`):
*pass*, a live drone came within the success radius (checked continuously: the committed
records' definition), and *reading*, a live drone took a reading there (the paper's
text). Every claim is checked under *pass*, and under *reading* as well where the records
have its columns (:func:`as_reading` turns records into their *reading* view). A pass
before any plume contact is a *fly-through*: its time to contact is NaN, and contact
statistics leave it out (the tables say so, and count them).

Robustness: the onset claims (C5, C6) are checked at the cut-offs 50, 75 and 90 % of
successes; a verdict that changes with the cut-off is reported as
:data:`DEPENDS_ON_CUTOFF`. The timing claims give a bootstrap interval of each difference
(:func:`bootstrap_difference`, a seeded ``numpy`` Generator, so the report is
reproducible); C2 is checked with the fly-throughs left out and counted at their pass
time, and a verdict that changes with that is :data:`DEPENDS_ON_COUNTING`.

exp5 (the hybrids, :func:`exp5_cells`, :func:`exp5_verdicts`): per condition (plume and
failure model) and size, each variant's successes under both definitions, its time to
the maximum (median and interquartile range of the found trials), time to first contact
and drones lost; and the hypothesis "a hybrid finds the source faster than LoCUS-heal
and than MoBS" checked per condition and size with a bootstrap interval of the
difference of median times to the maximum, an unfound trial counted at the time limit
(so a variant that fails more often is not flattered by its found trials alone).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_sim.experiments.grid import EXPERIMENT_NAMES, Experiment, label_of
from mavlink_sim.experiments.trials import SimConfig, TrialRecord
from mavlink_sim.failures import TICK_S

__all__ = [
    "CUTOFFS",
    "DEPENDS_ON_COUNTING",
    "DEPENDS_ON_CUTOFF",
    "Claim",
    "Comparison",
    "EXP5_BASELINES",
    "EXP5_HYBRIDS",
    "INCONCLUSIVE",
    "Quartiles",
    "VariantCell",
    "exp5_cells",
    "exp5_verdicts",
    "as_reading",
    "bootstrap_difference",
    "has_reading",
    "PointSummary",
    "TimeStats",
    "check_claims",
    "render_report",
    "success_onset",
    "summarise_points",
    "write_report",
]

SUPPORTED = "supported"
NOT_SUPPORTED = "not supported"
NOT_ENOUGH = "not enough data"
DEPENDS_ON_CUTOFF = "depends on the cut-off"
DEPENDS_ON_COUNTING = "depends on how fly-throughs are counted"
NO_READING = "no data: these records lack the reading columns"
SUCCESS_FRACTION = 0.9  # C5/C6: a variant "fails" at p when fewer than 90 % of trials succeed
CUTOFFS = (0.5, 0.75, 0.9)  # C5/C6: the cut-offs every onset verdict is checked at
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 2024  # every interval draws from a fresh Generator of this seed
PASS_TEXT = ("pass: a live drone came within the success radius of the maximum (checked "
             "continuously, mid-hop included)")
READING_TEXT = ("reading: a live drone took a reading within the success radius of the "
                "maximum (the paper's text)")
PAPER_MOBS_LONGEST_MIN = {5: 344, 10: 124, 20: 31}  # C3: the paper's MoBS outliers, perturbed
HALF_DECADE = 10 ** 0.5


def found_times(times_s: Iterable[float]) -> list[float]:
    """The times of the trials that found (an unfound trial's time is NaN), in order."""
    return [t for t in times_s if not math.isnan(t)]


@dataclass(frozen=True, slots=True)
class TimeStats:
    """Statistics of one time over the found trials of a group, seconds (nan if undefined)."""

    n: int
    median_s: float
    mean_s: float
    sd_s: float
    max_s: float

    @classmethod
    def of(cls, times_s: Iterable[float]) -> TimeStats:
        values = found_times(times_s)
        if not values:
            return cls(0, math.nan, math.nan, math.nan, math.nan)
        sd = statistics.stdev(values) if len(values) > 1 else math.nan
        return cls(len(values), statistics.median(values), statistics.fmean(values), sd,
                   max(values))


@dataclass(frozen=True, slots=True)
class PointSummary:
    """What a group of trials (a point, or the pooled trials of a condition) measured."""

    trials: int
    found: int
    contact: TimeStats
    max_flux: TimeStats
    fly_through: int = 0
    """Found trials (pass) without a contact before the pass: left out of ``contact``."""
    found_reading: int | None = None
    """Trials found under the reading definition (None: the records lack the column)."""
    reading: TimeStats = TimeStats(0, math.nan, math.nan, math.nan, math.nan)
    """Time to the reading within the success radius, trials found by reading."""

    @classmethod
    def of(cls, records: Sequence[TrialRecord]) -> PointSummary:
        found = [r for r in records if r.found]
        known = has_reading(records)
        return cls(
            trials=len(records),
            found=len(found),
            contact=TimeStats.of(r.t_contact_s for r in found),
            max_flux=TimeStats.of(r.t_max_flux_s for r in found),
            fly_through=sum(math.isnan(r.t_contact_s) for r in found),
            found_reading=sum(bool(r.found_reading) for r in records) if known else None,
            reading=TimeStats.of(r.t_reading_s for r in records if r.found_reading),
        )


def has_reading(records: Sequence[TrialRecord]) -> bool:
    """Every record has the reading columns (there is at least one record)."""
    return bool(records) and all(r.found_reading is not None for r in records)


def as_reading(records: Iterable[TrialRecord]) -> list[TrialRecord]:
    """The records as the reading definition sees them: found, time to max flux and time
    to contact are ``found_reading``, ``t_reading_s`` and ``t_contact_reading_s``."""
    return [replace(r, found=bool(r.found_reading), t_max_flux_s=r.t_reading_s,
                    t_contact_s=r.t_contact_reading_s) for r in records]


def flythroughs_at_pass(records: Iterable[TrialRecord]) -> list[TrialRecord]:
    """The records with each fly-through's time to contact set to its pass time (it was
    in the plume then, at the latest)."""
    return [replace(r, t_contact_s=r.t_max_flux_s)
            if r.found and math.isnan(r.t_contact_s) else r for r in records]


def bootstrap_difference(a: Sequence[float], b: Sequence[float],
                         statistic: Callable[[np.ndarray], np.ndarray] | str = "mean",
                         *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                         level: float = 0.95) -> tuple[float, float, float]:
    """``statistic(a) - statistic(b)`` and its percentile bootstrap interval.

    Each sample is resampled with replacement on its own (``resamples`` times, from
    ``numpy.random.default_rng(seed)``: the same numbers, in any order, give the same
    interval).
    ``statistic`` is ``"mean"``, ``"median"``, ``"sd"`` (n - 1) or a function of a 2-D
    array's rows.

    Returns:
        ``(difference, low, high)``; NaN when a sample has fewer than 2 values.
    """
    # Sorted: the interval depends on the values, not on the order the trials were written
    # in (which follows the workers' schedule).
    a = np.sort(np.asarray(found_times(a), dtype=float))
    b = np.sort(np.asarray(found_times(b), dtype=float))
    if len(a) < 2 or len(b) < 2:
        return math.nan, math.nan, math.nan
    if statistic == "mean":
        def stat(x): return x.mean(axis=-1)
    elif statistic == "median":
        def stat(x): return np.median(x, axis=-1)
    elif statistic == "sd":
        def stat(x): return x.std(axis=-1, ddof=1)
    else:
        stat = statistic  # type: ignore[assignment]
    rng = np.random.default_rng(seed)
    ra = a[rng.integers(0, len(a), size=(resamples, len(a)))]
    rb = b[rng.integers(0, len(b), size=(resamples, len(b)))]
    diffs = stat(ra) - stat(rb)
    tail = (1.0 - level) / 2 * 100
    low, high = np.percentile(diffs, [tail, 100 - tail])
    return float(stat(a[None])[0] - stat(b[None])[0]), float(low), float(high)


def _interval(what: str, a: Sequence[float], b: Sequence[float], statistic: str) -> str:
    diff, low, high = bootstrap_difference(a, b, statistic)
    if math.isnan(diff):
        return f"{what}: too few found trials for a bootstrap interval"
    side = ("includes 0" if low <= 0 <= high else "excludes 0")
    return (f"{what}: {diff / 60:+.2f} min, 95 % bootstrap interval {low / 60:+.2f} .. "
            f"{high / 60:+.2f} min ({side}; {BOOTSTRAP_RESAMPLES} resamples, seed "
            f"{BOOTSTRAP_SEED})")


def _label(record: TrialRecord) -> str:
    return label_of(record.algorithm, record.healing)


def summarise_points(records: Iterable[TrialRecord]) -> dict[tuple[str, int], PointSummary]:
    """Summary of every ``(experiment, point)`` that has records."""
    groups: dict[tuple[str, int], list[TrialRecord]] = {}
    for r in records:
        groups.setdefault((r.experiment, r.point), []).append(r)
    return {key: PointSummary.of(group) for key, group in sorted(groups.items())}


def select(records: Iterable[TrialRecord], experiments: Sequence[str], **equal: Any
           ) -> list[TrialRecord]:
    """Records of the given experiments whose fields equal ``equal`` (``label`` too)."""
    return [
        r for r in records
        if r.experiment in experiments
        and all((_label(r) if k == "label" else getattr(r, k)) == v for k, v in equal.items())
    ]


@dataclass
class Claim:
    """One of the paper's claims, how we check it, and what our data says."""

    name: str
    statement: str
    definition: str
    verdict: str = NOT_ENOUGH
    evidence: list[str] = field(default_factory=list)
    success: str = PASS_TEXT
    """The success definition ``verdict`` and ``evidence`` use."""
    reading_verdict: str = NO_READING
    """The verdict under the reading definition (where the records have its columns)."""
    reading_evidence: list[str] = field(default_factory=list)


def _min(seconds: float) -> str:
    return "n/a" if math.isnan(seconds) else f"{seconds / 60:.2f} min"


def _conclude(claim: Claim, outcomes: list[bool | None]) -> Claim:
    """All checks true: supported; any false: not supported; else not enough data."""
    if any(o is False for o in outcomes):
        claim.verdict = NOT_SUPPORTED
    elif outcomes and all(o is True for o in outcomes):
        claim.verdict = SUPPORTED
    else:
        claim.verdict = NOT_ENOUGH
    return claim


def _pair(records: list[TrialRecord], plume: str, n: int) -> tuple[PointSummary, PointSummary]:
    """LoCUS-heal and MoBS at one plume and size of the size experiments (pooled)."""
    locus = PointSummary.of(select(records, ("exp1", "exp2"), plume=plume, n_drones=n,
                                   label="LoCUS-heal", p_f=0.0, p_p=0.0))
    mobs = PointSummary.of(select(records, ("exp1", "exp2"), plume=plume, n_drones=n,
                                  label="MoBS", p_f=0.0, p_p=0.0))
    return locus, mobs


def _pair_times(records: list[TrialRecord], plume: str, n: int, what: str
                ) -> tuple[list[float], list[float]]:
    """The times ``what`` of the found LoCUS-heal and MoBS trials of :func:`_pair`."""
    out = []
    for label in ("LoCUS-heal", "MoBS"):
        group = select(records, ("exp1", "exp2"), plume=plume, n_drones=n, label=label,
                       p_f=0.0, p_p=0.0)
        out.append([getattr(r, what) for r in group if r.found])
    return out[0], out[1]


def _less(a: float, b: float) -> bool | None:
    return None if math.isnan(a) or math.isnan(b) else a < b


def _sizes(records: list[TrialRecord], plume: str) -> list[int]:
    return sorted({r.n_drones for r in select(records, ("exp1", "exp2"), plume=plume)})


def _check_c1(records: list[TrialRecord]) -> Claim:
    claim = Claim(
        "C1", "Smooth plume, N = 5: LoCUS mean and standard deviation of time to max flux are "
        "below MoBS's.",
        "On the smooth plume at N = 5 without failures (exp1/exp2 trials pooled), LoCUS-heal's "
        "mean and sample standard deviation of the time to max flux are both below MoBS's "
        "(point estimates, no significance test). Needs at least 2 found trials of each.",
    )
    locus, mobs = _pair(records, "smooth", 5)
    if locus.found < 2 or mobs.found < 2:
        claim.evidence.append(f"found trials: LoCUS {locus.found}, MoBS {mobs.found}")
        return _conclude(claim, [None])
    a, b = _pair_times(records, "smooth", 5, "t_max_flux_s")
    claim.evidence += [
        f"mean: LoCUS {_min(locus.max_flux.mean_s)}, MoBS {_min(mobs.max_flux.mean_s)}",
        f"sd: LoCUS {_min(locus.max_flux.sd_s)}, MoBS {_min(mobs.max_flux.sd_s)}",
        f"found: LoCUS {locus.found}/{locus.trials}, MoBS {mobs.found}/{mobs.trials}",
        _interval("mean difference LoCUS - MoBS", a, b, "mean"),
        _interval("sd difference LoCUS - MoBS", a, b, "sd"),
    ]
    return _conclude(claim, [_less(locus.max_flux.mean_s, mobs.max_flux.mean_s),
                             _less(locus.max_flux.sd_s, mobs.max_flux.sd_s)])


def _check_c2(records: list[TrialRecord]) -> Claim:
    claim = Claim(
        "C2", "Smooth plume, N = 10 and 20: MoBS reaches first plume contact faster on average.",
        "On the smooth plume without failures, MoBS's mean time to first contact is below "
        "LoCUS-heal's at each of N = 10 and N = 20 that has found trials of both (at least "
        "one of the two sizes is needed). Checked twice: with the fly-throughs (found "
        "trials without a contact before the pass) left out, and with each counted at its "
        "pass time; a verdict that differs between the two is reported as "
        f"\"{DEPENDS_ON_COUNTING}\".",
    )
    verdicts = []
    for counting, group in (("fly-throughs left out", records),
                            ("fly-throughs counted at their pass time",
                             flythroughs_at_pass(records))):
        outcomes: list[bool | None] = []
        for n in (10, 20):
            locus, mobs = _pair(group, "smooth", n)
            if not (locus.contact.n and mobs.contact.n):
                claim.evidence.append(f"{counting}, N = {n}: no data")
                continue
            a, b = _pair_times(group, "smooth", n, "t_contact_s")
            claim.evidence.append(
                f"{counting}, N = {n}: mean contact MoBS {_min(mobs.contact.mean_s)} "
                f"(n = {mobs.contact.n}), LoCUS {_min(locus.contact.mean_s)} "
                f"(n = {locus.contact.n}); "
                + _interval("difference MoBS - LoCUS", b, a, "mean"))
            outcomes.append(_less(mobs.contact.mean_s, locus.contact.mean_s))
        verdicts.append(_conclude(Claim("", "", ""), outcomes).verdict)
    claim.verdict = verdicts[0] if verdicts[0] == verdicts[1] else DEPENDS_ON_COUNTING
    return claim


def _check_c3(records: list[TrialRecord]) -> Claim:
    claim = Claim(
        "C3", "Perturbed plume: LoCUS mean time to max flux is below MoBS's for every size; "
        "MoBS has long outliers (paper: up to 344, 124 and 31 min for N = 5, 10, 20).",
        "On the perturbed plume without failures, LoCUS-heal's mean time to max flux is below "
        "MoBS's at every size run. The longest found MoBS (and LoCUS) trial per size is "
        "reported beside the paper's outliers; it is not judged, since absolute times depend "
        "on the speed model.",
    )
    outcomes: list[bool | None] = []
    for n in _sizes(records, "perturbed"):
        locus, mobs = _pair(records, "perturbed", n)
        paper = PAPER_MOBS_LONGEST_MIN.get(n)
        claim.evidence.append(
            f"N = {n}: mean LoCUS {_min(locus.max_flux.mean_s)}, MoBS "
            f"{_min(mobs.max_flux.mean_s)}; longest LoCUS {_min(locus.max_flux.max_s)}, MoBS "
            f"{_min(mobs.max_flux.max_s)}" + (f" (paper's MoBS: {paper} min)" if paper else "")
            + f"; found LoCUS {locus.found}/{locus.trials}, MoBS {mobs.found}/{mobs.trials}; "
            + _interval("mean difference LoCUS - MoBS",
                        *_pair_times(records, "perturbed", n, "t_max_flux_s"), "mean")
        )
        outcomes.append(_less(locus.max_flux.mean_s, mobs.max_flux.mean_s))
    return _conclude(claim, outcomes)


def _check_c4(records: list[TrialRecord]) -> Claim:
    claim = Claim(
        "C4", "LoCUS has less variance than MoBS in time to contact and to max flux.",
        "At each of N = 5, 10, 20 run, on each plume run without failures, LoCUS-heal's sample "
        "standard deviation of the time to first contact and of the time to max flux are both "
        "below MoBS's (contact: fly-throughs left out). Supported when every comparison "
        "holds.",
    )
    outcomes: list[bool | None] = []
    for plume in ("smooth", "perturbed"):
        for n in (5, 10, 20):
            locus, mobs = _pair(records, plume, n)
            if locus.found < 2 or mobs.found < 2:
                continue
            for what, a, b, column in (("contact", locus.contact, mobs.contact, "t_contact_s"),
                                       ("max flux", locus.max_flux, mobs.max_flux,
                                        "t_max_flux_s")):
                holds = _less(a.sd_s, b.sd_s)
                outcomes.append(holds)
                claim.evidence.append(
                    f"{plume}, N = {n}, {what}: sd LoCUS {_min(a.sd_s)}, MoBS {_min(b.sd_s)}"
                    f"{'' if holds else '  (fails)'}; "
                    + _interval("sd difference LoCUS - MoBS",
                                *_pair_times(records, plume, n, column), "sd"))
    return _conclude(claim, outcomes)


def success_onset(records: Sequence[TrialRecord], p_of: Callable[[TrialRecord], float],
                  fraction: float = SUCCESS_FRACTION) -> tuple[float | None, list[float]]:
    """The smallest tested probability at which successes fall below ``fraction``.

    Args:
        records: trials of one variant at several probabilities.
        p_of: the probability of a record (``p_f`` or ``p_p``).
        fraction: the success fraction a point must reach to count as working.

    Returns:
        The onset (``None`` when every tested probability reaches ``fraction``) and the
        tested probabilities, ascending.
    """
    by_p: dict[float, list[TrialRecord]] = {}
    for r in records:
        by_p.setdefault(p_of(r), []).append(r)
    tested = sorted(by_p)
    for p in tested:
        group = by_p[p]
        if sum(r.found for r in group) < fraction * len(group):
            return p, tested
    return None, tested


def _band_outcome(onset: float | None, tested: list[float], band: tuple[float, float]
                  ) -> bool | None:
    """Whether the onset lies in ``band``; None when the tested range cannot tell."""
    lo, hi = band
    if not tested:
        return None
    if onset is None:
        return False if tested[-1] >= hi else None  # it should have failed by hi
    if onset == tested[0] and onset >= lo:
        return None  # it fails at the smallest p tested: the onset may lie lower
    return lo <= onset <= hi


def _fmt_p(p: float | None) -> str:
    return "never (within the tested range)" if p is None else f"{p:g}"


def _check_onsets(name: str, statement: str, experiment: str, field_name: str,
                  bands: dict[str, tuple[float, float]], band_text: str,
                  records: list[TrialRecord]) -> Claim:
    cutoffs = ", ".join(f"{c:.0%}" for c in CUTOFFS)
    claim = Claim(
        name, statement,
        f"For each variant of {experiment} (N = 20), the onset is the smallest tested {field_name}"
        " at which fewer than a cut-off fraction of the trials find the maximum; the claim "
        f"is checked at the cut-offs {cutoffs}, and a verdict that is not the same at all "
        f"three is reported as \"{DEPENDS_ON_CUTOFF}\". "
        f"{band_text} \"About x\" means within half a decade: x / 10^0.5 .. x * 10^0.5. "
        "The paper's \"healing disabled\" runs stopped the swarm at the first failure, so "
        "LoCUS-freeze is judged as LoCUS without healing; LoCUS-none (the subtree drops "
        "out) is reported beside it, not judged. Not enough data when a variant is missing or "
        "the tested range cannot place its onset relative to the band.",
    )
    verdicts = []
    for cutoff in CUTOFFS:
        outcomes: list[bool | None] = []
        for label, band in [*bands.items(), ("LoCUS-none", bands["LoCUS-freeze"])]:
            onset, tested = success_onset(select(records, (experiment,), label=label),
                                          lambda r: getattr(r, field_name), cutoff)
            outcome = _band_outcome(onset, tested, band)
            if label in bands:
                outcomes.append(outcome)
            if not tested:
                claim.evidence.append(f"cut-off {cutoff:.0%}, {label}: no data")
                continue
            verdict = {True: "in band", False: "outside band", None: "cannot tell"}[outcome]
            claim.evidence.append(
                f"cut-off {cutoff:.0%}, {label}: onset {_fmt_p(onset)}; band {band[0]:.2g} .. "
                f"{band[1]:.2g}: {verdict}" + ("" if label in bands else " (not judged)"))
        verdicts.append(_conclude(Claim("", "", ""), outcomes).verdict)
        claim.evidence.append(f"cut-off {cutoff:.0%}: {verdicts[-1]}")
    claim.verdict = verdicts[0] if len(set(verdicts)) == 1 else DEPENDS_ON_CUTOFF
    return claim


def _about(x: float) -> tuple[float, float]:
    return (x / HALF_DECADE, x * HALF_DECADE)


def check_claims(records: Sequence[TrialRecord]) -> list[Claim]:
    """Check the paper's claims C1-C6 against the records (see each claim's definition),
    under the pass definition, and under the reading definition where every record has
    its columns (``reading_verdict``, ``reading_evidence``)."""
    records = list(records)
    claims = _check_all(records)
    if has_reading(records):
        for claim, other in zip(claims, _check_all(as_reading(records))):
            claim.reading_verdict = other.verdict
            claim.reading_evidence = other.evidence
    return claims


def _check_all(records: list[TrialRecord]) -> list[Claim]:
    return [
        _check_c1(records),
        _check_c2(records),
        _check_c3(records),
        _check_c4(records),
        _check_onsets(
            "C5", "Generic failures (N = 20): LoCUS-heal and MoBS start failing between "
            "p_f = 1e-4 and 1e-3; LoCUS without healing from about 1e-5.", "exp3", "p_f",
            {"LoCUS-heal": (1e-4, 1e-3), "MoBS": (1e-4, 1e-3), "LoCUS-freeze": _about(1e-5)},
            "Bands: LoCUS-heal and MoBS 1e-4 .. 1e-3; LoCUS-freeze about 1e-5.", records),
        _check_onsets(
            "C6", "In-plume failures (N = 20): both start failing at about 1e-2; without "
            "healing at about 1e-4.", "exp4", "p_p",
            {"LoCUS-heal": _about(1e-2), "MoBS": _about(1e-2), "LoCUS-freeze": _about(1e-4)},
            "Bands: LoCUS-heal and MoBS about 1e-2; LoCUS-freeze about 1e-4.", records),
    ]


# --- exp5: the hybrids against LoCUS-heal and MoBS ------------------------------------------

EXP5 = "exp5"
EXP5_BASELINES = ("LoCUS-heal", "MoBS")
EXP5_HYBRIDS = ("Spokes-recruit-heal", "Sub-swarms-heal")
EXP5_ORDER = (*EXP5_BASELINES, *EXP5_HYBRIDS)
INCONCLUSIVE = "inconclusive"
DEFINITIONS = ("pass", "reading")
FAILURE_MODEL_ORDER = {"none": 0, "generic": 1, "in-plume": 2}
HYPOTHESIS = "a hybrid finds the source faster than LoCUS-heal and than MoBS"
DEFAULT_TIME_LIMIT_S = SimConfig().max_ticks * TICK_S

Condition5 = tuple[str, str, float]  # plume, failure model, p


def condition_of(record: TrialRecord) -> Condition5:
    """The exp5 condition of a record: plume, failure model and its probability."""
    if record.p_f > 0:
        return record.plume, "generic", record.p_f
    if record.p_p > 0:
        return record.plume, "in-plume", record.p_p
    return record.plume, "none", 0.0


def condition_text(condition: Condition5) -> str:
    plume, model, p = condition
    return f"{plume}, {'no failures' if model == 'none' else f'{model} p = {p:g}'}"


def _condition_order(condition: Condition5) -> tuple:
    plume, model, p = condition
    return (plume != "smooth", FAILURE_MODEL_ORDER.get(model, 9), p)


@dataclass(frozen=True, slots=True)
class Quartiles:
    """Median and interquartile range of one time over the trials found, seconds."""

    n: int
    q1_s: float
    median_s: float
    q3_s: float

    @classmethod
    def of(cls, times_s: Iterable[float]) -> Quartiles:
        values = found_times(times_s)
        if not values:
            return cls(0, math.nan, math.nan, math.nan)
        q1, med, q3 = np.percentile(values, [25, 50, 75])
        return cls(len(values), float(q1), float(med), float(q3))


@dataclass(frozen=True, slots=True)
class VariantCell:
    """What one variant measured at one exp5 condition and size."""

    label: str
    trials: int
    found: int
    """Found under the pass definition."""
    found_reading: int | None
    """Found under the reading definition (None: the records lack the column)."""
    max_flux: Quartiles
    """Time to the maximum, pass definition (its found trials)."""
    reading: Quartiles
    """Time to the maximum, reading definition (its found trials)."""
    contact: Quartiles
    """Time to first contact of the pass flight (fly-throughs left out)."""
    contact_reading: Quartiles
    """Time to first contact of the reading flight (trials found by reading)."""
    fly_through: int
    lost_mean: float
    """Mean drones lost per trial (every trial; counted when the trial ended, pass)."""

    @classmethod
    def of(cls, label: str, records: Sequence[TrialRecord]) -> VariantCell:
        found = [r for r in records if r.found]
        read = [r for r in records if r.found_reading]
        known = has_reading(records)
        return cls(
            label=label, trials=len(records), found=len(found),
            found_reading=len(read) if known else None,
            max_flux=Quartiles.of(r.t_max_flux_s for r in found),
            reading=Quartiles.of(r.t_reading_s for r in read),
            contact=Quartiles.of(r.t_contact_s for r in found),
            contact_reading=Quartiles.of(r.t_contact_reading_s for r in read),
            fly_through=sum(math.isnan(r.t_contact_s) for r in found),
            lost_mean=statistics.fmean(r.drones_lost for r in records) if records else math.nan,
        )


def _exp5_groups(records: Iterable[TrialRecord]
                 ) -> dict[tuple[Condition5, int], dict[str, list[TrialRecord]]]:
    groups: dict[tuple[Condition5, int], dict[str, list[TrialRecord]]] = {}
    for r in records:
        if r.experiment == EXP5:
            groups.setdefault((condition_of(r), r.n_drones), {}).setdefault(
                _label(r), []).append(r)
    order = sorted(groups, key=lambda k: (_condition_order(k[0]), k[1]))
    return {k: {label: groups[k][label] for label in sorted(
        groups[k], key=lambda x: (EXP5_ORDER.index(x) if x in EXP5_ORDER else 99, x))}
        for k in order}


def exp5_cells(records: Iterable[TrialRecord]
               ) -> dict[tuple[Condition5, int], dict[str, VariantCell]]:
    """Per exp5 ``(condition, N)``, in condition then size order, each variant's
    :class:`VariantCell` (variants in the order LoCUS-heal, MoBS, the hybrids)."""
    return {key: {label: VariantCell.of(label, group) for label, group in by_label.items()}
            for key, by_label in _exp5_groups(records).items()}


def censored_times(records: Iterable[TrialRecord], definition: str, limit_s: float
                   ) -> list[float]:
    """Each trial's time to the maximum under ``definition`` (``pass`` or ``reading``),
    ``limit_s`` for a trial that never found it."""
    if definition == "pass":
        return [r.t_max_flux_s if r.found else limit_s for r in records]
    return [r.t_reading_s if r.found_reading else limit_s for r in records]


@dataclass(frozen=True, slots=True)
class Comparison:
    """A hybrid's median time to the maximum against a baseline's at one condition and N."""

    hybrid: str
    baseline: str
    definition: str
    median_hybrid_s: float
    median_baseline_s: float
    difference_s: float
    low_s: float
    high_s: float

    @property
    def verdict(self) -> str:
        """Faster (interval below 0): supported; slower (above 0): not supported; else
        inconclusive (the interval contains 0)."""
        if math.isnan(self.difference_s):
            return NOT_ENOUGH
        if self.high_s < 0:
            return SUPPORTED
        if self.low_s > 0:
            return NOT_SUPPORTED
        return INCONCLUSIVE


def _combine(verdicts: Sequence[str], *, any_of: bool) -> str:
    """All of (a hybrid beats both) or any of (some hybrid does) the verdicts."""
    if not verdicts:
        return NOT_ENOUGH
    if any_of:
        if SUPPORTED in verdicts:
            return SUPPORTED
        if all(v == NOT_SUPPORTED for v in verdicts):
            return NOT_SUPPORTED
    else:
        if NOT_SUPPORTED in verdicts:
            return NOT_SUPPORTED
        if all(v == SUPPORTED for v in verdicts):
            return SUPPORTED
    return NOT_ENOUGH if all(v == NOT_ENOUGH for v in verdicts) else INCONCLUSIVE


@dataclass(frozen=True, slots=True)
class CellVerdict:
    """The hypothesis at one condition, N and success definition."""

    condition: Condition5
    n: int
    definition: str
    comparisons: tuple[Comparison, ...]

    def hybrid_verdict(self, hybrid: str) -> str:
        """This hybrid is faster than both baselines (both intervals below 0)."""
        return _combine([c.verdict for c in self.comparisons if c.hybrid == hybrid],
                        any_of=False)

    @property
    def verdict(self) -> str:
        """Some hybrid is faster than both baselines."""
        hybrids = sorted({c.hybrid for c in self.comparisons})
        return _combine([self.hybrid_verdict(h) for h in hybrids], any_of=True)


def exp5_verdicts(records: Iterable[TrialRecord], *,
                  time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> list[CellVerdict]:
    """The hypothesis per exp5 condition, size and success definition (pass, and reading
    where every record of the cell has its columns): each hybrid's median time to the
    maximum minus each baseline's, unfound trials at ``time_limit_s``, with a 95 %
    bootstrap interval (:func:`bootstrap_difference`)."""
    out = []
    for (condition, n), by_label in _exp5_groups(records).items():
        for definition in DEFINITIONS:
            if definition == "reading" and not all(has_reading(g) for g in by_label.values()):
                continue
            comparisons = []
            for hybrid in EXP5_HYBRIDS:
                for baseline in EXP5_BASELINES:
                    if hybrid not in by_label or baseline not in by_label:
                        continue
                    a = censored_times(by_label[hybrid], definition, time_limit_s)
                    b = censored_times(by_label[baseline], definition, time_limit_s)
                    diff, low, high = bootstrap_difference(a, b, "median")
                    comparisons.append(Comparison(
                        hybrid, baseline, definition,
                        float(np.median(a)) if a else math.nan,
                        float(np.median(b)) if b else math.nan, diff, low, high))
            out.append(CellVerdict(condition, n, definition, tuple(comparisons)))
    return out


def _q(q: Quartiles) -> str:
    if not q.n:
        return "–"
    return f"{q.median_s / 60:.2f} [{q.q1_s / 60:.2f} .. {q.q3_s / 60:.2f}]"


def _short(label: str) -> str:
    return label.removesuffix("-heal") if label in EXP5_HYBRIDS else label


def _censored_min(seconds: float, limit_s: float) -> str:
    return "limit" if seconds >= limit_s else f"{seconds / 60:.2f}"


def render_exp5(records: Sequence[TrialRecord], *,
                time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> list[str]:
    """The exp5 section of the report (Markdown lines); empty without exp5 records."""
    cells = exp5_cells(records)
    if not cells:
        return []
    out = [
        "## exp5: the hybrids against LoCUS-heal and MoBS", "",
        "Per condition (plume and failure model) and swarm size N: successes under both "
        "definitions, time to the maximum (median [interquartile range] of the trials found "
        "under that definition), time to first contact (median [IQR]: pass, fly-throughs "
        "left out; reading, trials found by reading) and the mean number of drones lost per "
        "trial (every trial, counted when its pass or end came). Minutes.", "",
        "| condition | N | variant | trials | found (pass) | found (reading) | time to max, "
        "pass | time to max, reading | contact, pass (fly-throughs left out) | contact, "
        "reading | fly-throughs | drones lost (mean) |",
        "|---|---:|---|---:|---:|---:|---|---|---|---|---:|---:|",
    ]
    for (condition, n), by_label in cells.items():
        for label, c in by_label.items():
            out.append(
                f"| {condition_text(condition)} | {n} | {label} | {c.trials} | {c.found} | "
                f"{'n/a' if c.found_reading is None else c.found_reading} | {_q(c.max_flux)} "
                f"| {_q(c.reading)} | {_q(c.contact)} | {_q(c.contact_reading)} | "
                f"{c.fly_through} | {c.lost_mean:.2f} |")
    verdicts = exp5_verdicts(records, time_limit_s=time_limit_s)
    out += [
        "", f"### The hypothesis: {HYPOTHESIS}", "",
        "Checked per condition, size and success definition. For each hybrid and each "
        "baseline, the difference of their median times to the maximum (hybrid minus "
        "baseline), every trial counted and an unfound one at the time limit "
        f"({time_limit_s / 3600:.1f} h; a median shown as \"limit\" means at least half the "
        "trials did not find the maximum), with its 95 % percentile bootstrap interval "
        f"({BOOTSTRAP_RESAMPLES} resamples, seed {BOOTSTRAP_SEED}). A comparison is "
        f"*{SUPPORTED}* when the interval lies below 0 (the hybrid is faster), *"
        f"{NOT_SUPPORTED}* when it lies above 0 (slower), *{INCONCLUSIVE}* when it "
        "contains 0. A hybrid beats both when both its comparisons are supported (not "
        "supported when either is not supported); the hypothesis holds at a cell when some "
        "hybrid beats both, and is not supported when every hybrid is slower than a "
        "baseline. Median differences say nothing of the tails (see the IQRs above).", "",
        "| condition | N | success | " + " | ".join(
            f"{_short(h)} − {b}" for h in EXP5_HYBRIDS for b in EXP5_BASELINES)
        + " | " + " | ".join(f"{_short(h)} beats both" for h in EXP5_HYBRIDS)
        + " | verdict |",
        "|---|---:|---|" + "---|" * (len(EXP5_HYBRIDS) * (len(EXP5_BASELINES) + 1) + 1),
    ]
    for v in verdicts:
        by = {(c.hybrid, c.baseline): c for c in v.comparisons}
        row = [condition_text(v.condition), str(v.n), v.definition]
        for h in EXP5_HYBRIDS:
            for b in EXP5_BASELINES:
                c = by.get((h, b))
                row.append("–" if c is None or math.isnan(c.difference_s) else
                           f"{c.difference_s / 60:+.2f} [{c.low_s / 60:+.2f} .. "
                           f"{c.high_s / 60:+.2f}] ({_censored_min(c.median_hybrid_s, time_limit_s)}"
                           f" vs {_censored_min(c.median_baseline_s, time_limit_s)}): {c.verdict}")
        row += [v.hybrid_verdict(h) for h in EXP5_HYBRIDS]
        row.append(f"**{v.verdict}**")
        out.append("| " + " | ".join(row) + " |")
    out += ["", "(Each comparison: difference of medians, minutes [95 % interval] (the two "
            "medians): verdict.)", "", "Summary:", ""]
    for definition in DEFINITIONS:
        mine = [v for v in verdicts if v.definition == definition]
        if not mine:
            out.append(f"- {definition}: no data (the records lack the reading columns)")
            continue
        counts = {k: sum(v.verdict == k for v in mine)
                  for k in (SUPPORTED, NOT_SUPPORTED, INCONCLUSIVE, NOT_ENOUGH)}
        out.append(f"- {definition} definition, the hypothesis at {len(mine)} cells: "
                   + ", ".join(f"{k} {c}" for k, c in counts.items() if c))
        for h in EXP5_HYBRIDS:
            for b in EXP5_BASELINES:
                got = [c.verdict for v in mine for c in v.comparisons
                       if (c.hybrid, c.baseline) == (h, b)]
                tally = ", ".join(f"{k} {got.count(k)}" for k in
                                  (SUPPORTED, NOT_SUPPORTED, INCONCLUSIVE, NOT_ENOUGH)
                                  if got.count(k))
                out.append(f"  - {_short(h)} faster than {b}: {tally}")
        held = [f"{condition_text(v.condition)}, N = {v.n}" for v in mine
                if v.verdict == SUPPORTED]
        out.append("  - supported at: " + ("; ".join(held) if held else "none"))
    return [*out, ""]


def _cell_min(seconds: float) -> str:
    return "–" if math.isnan(seconds) else f"{seconds / 60:.2f}"


def _points_table(experiment: Experiment, summaries: dict[tuple[str, int], PointSummary]
                  ) -> list[str]:
    lines = [
        "| point | variant | N | plume | p_f | p_p | trials | found (pass) | fly-throughs "
        "(found, no contact before the pass) | contact median (fly-throughs left out) | mean "
        "| sd | max flux (pass) median | mean | sd | longest | found (reading) "
        "| reading mean |",
        "|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
        "---:|",
    ]
    for pt in experiment.points():
        s = summaries.get((experiment.name, pt.index))
        if s is None:
            continue
        c, m = s.contact, s.max_flux
        lines.append(
            f"| {pt.index} | {pt.label} | {pt.n_drones} | {pt.plume} | {pt.p_f:g} | {pt.p_p:g} | {s.trials} "
            f"| {s.found} | {s.fly_through} "
            f"| {_cell_min(c.median_s)} | {_cell_min(c.mean_s)} | {_cell_min(c.sd_s)} "
            f"| {_cell_min(m.median_s)} | {_cell_min(m.mean_s)} | {_cell_min(m.sd_s)} "
            f"| {_cell_min(m.max_s)} | {'n/a' if s.found_reading is None else s.found_reading} "
            f"| {_cell_min(s.reading.mean_s)} |"
        )
    return lines


def _definitions(records: Sequence[TrialRecord]) -> list[str]:
    known = sum(r.found_reading is not None for r in records)
    out = ["## Success definitions", "",
           f"* **{PASS_TEXT}**. The trial's other columns (contact, losses, distance) are "
           "as they stood then. Every verdict column \"pass\" below uses it.",
           f"* **{READING_TEXT}**. The trial flies on after a pass until then (or until it "
           "ends otherwise). The verdict column \"reading\" uses it: found, time to max "
           "flux and time to contact are those of that longer flight.",
           "",
           "A *fly-through* is a pass before any plume contact (a drone crossed the maximum "
           "between two readings): its time to contact is undefined. Contact statistics "
           "leave fly-throughs out and the tables count them; C2 is also checked with each "
           "counted at its pass time.", ""]
    if not records:
        return out
    if known == len(records):
        out.append(f"All {len(records)} records have the reading columns.")
    elif known == 0:
        out.append(f"**These {len(records)} records lack the reading columns** (they were "
                   "written before the columns existed): every verdict and table here uses "
                   "the pass definition only, and the reading verdicts need a re-run into a "
                   "new output folder.")
    else:
        out.append(f"Only {known} of {len(records)} records have the reading columns: the "
                   "reading verdicts are left out (a mixed set would compare unlike trials).")
    out += ["", "| experiment | variant | trials | found (pass) | fly-throughs | found "
            "(reading) |", "|---|---|---:|---:|---:|---:|"]
    groups: dict[tuple[str, str], list[TrialRecord]] = {}
    for r in records:
        groups.setdefault((r.experiment, _label(r)), []).append(r)
    for (experiment, label), group in sorted(groups.items()):
        s = PointSummary.of(group)
        out.append(f"| {experiment} | {label} | {s.trials} | {s.found} | {s.fly_through} | "
                   f"{'n/a' if s.found_reading is None else s.found_reading} |")
    return [*out, ""]


def render_report(experiments: Sequence[Experiment], records: Sequence[TrialRecord], *,
                  command: str | None = None, figures: Sequence[str] = (),
                  time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> str:
    """The report as Markdown text: the paper's claims when the run has any of exp1-4
    (or names no experiment), the exp5 section when it has exp5 records, the points'
    tables. ``time_limit_s`` is the trials' limit (exp5 counts an unfound trial there)."""
    paper = not experiments or any(e.name in EXPERIMENT_NAMES for e in experiments)
    summaries = summarise_points(records)
    out = ["# LoCUS experiments: measured results" + (" and the paper's claims" if paper else ""),
           ""]
    if command:
        out += ["Made by:", "", "```sh", command, "```", ""]
    out += [
        f"{len(records)} trials. Times are minutes since take-off. Time statistics (median, "
        "mean, sample standard deviation with n - 1, longest) count found trials only; "
        "success counts (found) count every trial. Absolute times depend on our explicit "
        "speed model, so the claims are checked as orderings and bands, not minutes.",
        "",
        "",
        *_definitions(records),
    ]
    if paper:
        claims = check_claims(records)
        out += [
            "## The paper's claims",
            "",
            "| claim | verdict | verdict (reading) | the paper says |",
            "|---|---|---|---|",
            *(f"| {c.name} | {c.verdict} | {c.reading_verdict} | {c.statement} |"
              for c in claims),
            "",
            "(\"verdict\" uses the pass definition, \"verdict (reading)\" the reading one.)",
            "",
        ]
        for c in claims:
            out += [f"### {c.name}: {c.verdict}", "", f"Claim: {c.statement}", "",
                    f"Check: {c.definition}", "", f"Success definition: {c.success}.", "",
                    *(f"- {e}" for e in c.evidence or ["no data"]), "",
                    f"Under the reading definition: {c.reading_verdict}.", ""]
            if c.reading_evidence:
                out += [*(f"- {e}" for e in c.reading_evidence), ""]
    out += render_exp5(records, time_limit_s=time_limit_s)
    if figures:
        out += ["## Figures", "", *(f"![{name}]({name})" for name in figures), ""]
    out += ["## Results per point", ""]
    for exp in experiments:
        out += [f"### {exp.title}", "", f"{exp.trials} trials per point.", "",
                *_points_table(exp, summaries), ""]
    return "\n".join(out)


def write_report(path: str | Path, experiments: Sequence[Experiment],
                 records: Sequence[TrialRecord], *, command: str | None = None,
                 figures: Sequence[str] = (),
                 time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> Path:
    """Write ``report.md`` (see :func:`render_report`); returns its path."""
    path = Path(path)
    path.write_text(render_report(experiments, records, command=command, figures=figures,
                                  time_limit_s=time_limit_s))
    return path


def rewrite_report(folder: str | Path, *, command: str | None = None) -> Path:
    """Write ``report.md`` of a results folder again from its ``config.json`` and its
    ``trials.csv`` (or ``trials.csv.gz``, as committed), with this version's checks;
    the figures named in it are the PNGs the folder holds."""
    import gzip
    import json

    from mavlink_sim.experiments.figures import FIGURE_FILES
    from mavlink_sim.experiments.grid import (
        FAILURE_EXPERIMENTS,
        SIZE_EXPERIMENTS,
        define_experiments,
    )
    from mavlink_sim.experiments.store import TRIALS_FILE, _split_rows

    folder = Path(folder)
    config = json.loads((folder / "config.json").read_text())
    experiments = []
    for e in config["experiments"]:
        plume = e["plume"]
        if e.get("conditions"):  # exp5: "both", or the one plume of its conditions
            plumes = {c["plume"] for c in e["conditions"]}
            plume = plumes.pop() if len(plumes) == 1 else None
        experiments += define_experiments(
            [e["name"]], trials=e["trials"], plume=plume,
            sizes=tuple(e["sizes"]) if e["name"] in SIZE_EXPERIMENTS else None,
            p_values=tuple(e["p_values"]) if e["name"] in FAILURE_EXPERIMENTS else None)
    plain = folder / TRIALS_FILE
    path = plain if plain.exists() else folder / (TRIALS_FILE + ".gz")
    data = path.read_bytes() if path == plain else gzip.decompress(path.read_bytes())
    records = _split_rows(data, path)[0]
    figures = [name for name in FIGURE_FILES if (folder / name).exists()]
    max_ticks = config.get("sim", {}).get("max_ticks", SimConfig().max_ticks)
    return write_report(folder / "report.md", experiments, records, command=command,
                        figures=figures, time_limit_s=max_ticks * TICK_S)


def main(argv: list[str] | None = None) -> int:
    """``python -m mavlink_sim.experiments.report DIR [COMMAND]``: rewrite DIR/report.md from
    the run folder's records and config.json; a folder that is not a run is one line, exit 2."""
    import argparse
    import sys

    from mavlink_sim.experiments.store import TRIALS_FILE

    p = argparse.ArgumentParser(prog="python -m mavlink_sim.experiments.report",
                                description="Rewrite a run folder's report.md from its trials and config.json.")
    p.add_argument("folder", help="a run folder (config.json and trials.csv or trials.csv.gz)")
    p.add_argument("command", nargs="?", help="the command that made the run, shown in the report")
    args = p.parse_args(argv)
    folder = Path(args.folder)
    missing = [n for n in ("config.json",) if not (folder / n).is_file()]
    if not (folder / TRIALS_FILE).is_file() and not (folder / (TRIALS_FILE + ".gz")).is_file():
        missing.append(f"{TRIALS_FILE}(.gz)")
    if missing:
        print(f"error: {folder} is not a run folder: no {' and no '.join(missing)}", file=sys.stderr)
        return 2
    try:
        print(rewrite_report(folder, command=args.command))
    except (ValueError, KeyError) as exc:  # (a JSONDecodeError is a ValueError)
        print(f"error: {folder}: cannot read the run: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
