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
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_sim.experiments.grid import Experiment, label_of
from mavlink_sim.experiments.trials import TrialRecord

__all__ = [
    "CUTOFFS",
    "DEPENDS_ON_COUNTING",
    "DEPENDS_ON_CUTOFF",
    "Claim",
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
        values = [t for t in times_s if not math.isnan(t)]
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
    ``numpy.random.default_rng(seed)``: the same numbers give the same interval).
    ``statistic`` is ``"mean"``, ``"sd"`` (n - 1) or a function of a 2-D array's rows.

    Returns:
        ``(difference, low, high)``; NaN when a sample has fewer than 2 values.
    """
    a = np.asarray([x for x in a if not math.isnan(x)], dtype=float)
    b = np.asarray([x for x in b if not math.isnan(x)], dtype=float)
    if len(a) < 2 or len(b) < 2:
        return math.nan, math.nan, math.nan
    if statistic == "mean":
        def stat(x): return x.mean(axis=-1)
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


def _cell_min(seconds: float) -> str:
    return "–" if math.isnan(seconds) else f"{seconds / 60:.2f}"


def _points_table(experiment: Experiment, summaries: dict[tuple[str, int], PointSummary]
                  ) -> list[str]:
    lines = [
        "| point | variant | N | p_f | p_p | trials | found (pass) | fly-throughs "
        "(found, no contact before the pass) | contact median (fly-throughs left out) | mean "
        "| sd | max flux (pass) median | mean | sd | longest | found (reading) "
        "| reading mean |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for pt in experiment.points():
        s = summaries.get((experiment.name, pt.index))
        if s is None:
            continue
        c, m = s.contact, s.max_flux
        lines.append(
            f"| {pt.index} | {pt.label} | {pt.n_drones} | {pt.p_f:g} | {pt.p_p:g} | {s.trials} "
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
                  command: str | None = None, figures: Sequence[str] = ()) -> str:
    """The report as Markdown text."""
    claims = check_claims(records)
    summaries = summarise_points(records)
    out = ["# LoCUS experiments: measured results and the paper's claims", ""]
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
        "## The paper's claims",
        "",
        "| claim | verdict | verdict (reading) | the paper says |",
        "|---|---|---|---|",
        *(f"| {c.name} | {c.verdict} | {c.reading_verdict} | {c.statement} |" for c in claims),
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
    if figures:
        out += ["## Figures", "", *(f"![{name}]({name})" for name in figures), ""]
    out += ["## Results per point", ""]
    for exp in experiments:
        out += [f"### {exp.title}", "", f"{exp.trials} trials per point.", "",
                *_points_table(exp, summaries), ""]
    return "\n".join(out)


def write_report(path: str | Path, experiments: Sequence[Experiment],
                 records: Sequence[TrialRecord], *, command: str | None = None,
                 figures: Sequence[str] = ()) -> Path:
    """Write ``report.md`` (see :func:`render_report`); returns its path."""
    path = Path(path)
    path.write_text(render_report(experiments, records, command=command, figures=figures))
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
        experiments += define_experiments(
            [e["name"]], trials=e["trials"], plume=e["plume"],
            sizes=tuple(e["sizes"]) if e["name"] in SIZE_EXPERIMENTS else None,
            p_values=tuple(e["p_values"]) if e["name"] in FAILURE_EXPERIMENTS else None)
    plain = folder / TRIALS_FILE
    path = plain if plain.exists() else folder / (TRIALS_FILE + ".gz")
    data = path.read_bytes() if path == plain else gzip.decompress(path.read_bytes())
    records = _split_rows(data, path)[0]
    figures = [name for name in FIGURE_FILES if (folder / name).exists()]
    return write_report(folder / "report.md", experiments, records, command=command,
                        figures=figures)


if __name__ == "__main__":  # python -m mavlink_sim.experiments.report DIR [COMMAND]
    import sys

    print(rewrite_report(sys.argv[1], command=sys.argv[2] if len(sys.argv) > 2 else None))
