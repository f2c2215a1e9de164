"""The paper's four experiments as grids of numbered points, and the parsing of their ranges.

Theory of operation
-------------------
An :class:`Experiment` is a value: a name, a plume, a failure model, the swarm sizes or
failure probabilities it sweeps, the algorithm variants it compares and the number of trials
per point. :meth:`Experiment.points` numbers its parameter points in a fixed order (sizes
ascending, probabilities descending, then variants in the order of :data:`SIZE_VARIANTS` /
:data:`FAILURE_VARIANTS`), so the same configuration always gives the same point indices and
hence the same trial seeds (see :mod:`mavlink_sim.experiments.trials`).

The defaults are the paper's: ``exp1`` (smooth plume) and ``exp2`` (perturbed) compare
LoCUS and MoBS without failures for N = 2..20; ``exp3`` (generic failures, p_f = p) and
``exp4`` (in-plume failures, p_p = p) fly N = 20 on the smooth plume (the paper's text; the
2020 runs used the perturbed one) for p = 1e-1..1e-6, nine values per decade, with LoCUS
healing ``heal``, ``none`` and ``freeze`` against MoBS; 100 trials per point.

``exp5`` (not part of ``all``: the paper's four stay as they were) is the paper's future
work: LoCUS-heal, MoBS and the two hybrids of :mod:`missions.hybrid` (spokes then recruit,
sub-swarms) at N = 10, 20 and 40, under six *conditions* (:data:`EXP5_CONDITIONS`): both
plumes, each without failures, with generic failures (p_f = 1e-4, between MoBS's and
LoCUS-heal's onsets in exp3) and with in-plume failures (p_p = 5e-3, LoCUS-heal's onset in
exp4). Its points run conditions, then sizes, then variants.

Everything here is pure: bad input raises :class:`ValueError` with a message that names
the offending value; the command line adds the option name.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from decimal import Decimal

from mavlink_sim.experiments.trials import TrialSpec
from mavlink_sim.wire import MAX_VEHICLES

__all__ = [
    "EXPERIMENT_NAMES",
    "FAILURE_VARIANTS",
    "PLUMES",
    "SIZE_VARIANTS",
    "EXP5_CONDITIONS",
    "EXTRA_EXPERIMENTS",
    "HYBRID_VARIANTS",
    "Condition",
    "Experiment",
    "Point",
    "Variant",
    "define_experiments",
    "parse_experiment_names",
    "parse_probabilities",
    "parse_sizes",
    "plan_specs",
]

EXPERIMENT_NAMES = ("exp1", "exp2", "exp3", "exp4")
"""The paper's experiments: what ``all`` means."""
EXTRA_EXPERIMENTS = ("exp5",)
"""Experiments beyond the paper's, run only by name."""
SIZE_EXPERIMENTS = ("exp1", "exp2", "exp5")
FAILURE_EXPERIMENTS = ("exp3", "exp4")
PLUMES = ("smooth", "perturbed")
DEFAULT_TRIALS = 100
DEFAULT_SIZES = tuple(range(2, 21))
DEFAULT_FAILURE_SIZE = 20
DEFAULT_P_RANGE = "1e-1..1e-6"


@dataclass(frozen=True, slots=True)
class Variant:
    """An algorithm as the experiments compare it.

    Attributes:
        algorithm: ``"locus"``, ``"mobs"``, ``"spokes-recruit"`` or ``"sub-swarms"``.
        healing: LoCUS healing mode (``"heal"``, ``"none"``, ``"freeze"``); ``"-"`` for MoBS.
    """

    algorithm: str
    healing: str

    @property
    def label(self) -> str:
        """Name used in tables and legends: ``LoCUS-heal``, ``LoCUS-none``, ``MoBS``."""
        return label_of(self.algorithm, self.healing)


def label_of(algorithm: str, healing: str) -> str:
    """Display name of an algorithm and healing mode (``LoCUS-heal``, ``MoBS``,
    ``Spokes-recruit-heal``, ``Sub-swarms-heal``)."""
    if algorithm == "mobs":
        return "MoBS"
    return f"{_HYBRID_LABELS.get(algorithm, 'LoCUS')}-{healing}"


_HYBRID_LABELS = {"spokes-recruit": "Spokes-recruit", "sub-swarms": "Sub-swarms"}


LOCUS_HEAL = Variant("locus", "heal")
MOBS = Variant("mobs", "-")
SIZE_VARIANTS = (LOCUS_HEAL, MOBS)
FAILURE_VARIANTS = (LOCUS_HEAL, Variant("locus", "none"), Variant("locus", "freeze"), MOBS)
HYBRID_VARIANTS = (LOCUS_HEAL, MOBS, Variant("spokes-recruit", "heal"), Variant("sub-swarms", "heal"))
EXP5_SIZES = (10, 20, 40)
EXP5_P_GENERIC = 1e-4
EXP5_P_PLUME = 5e-3


@dataclass(frozen=True, slots=True)
class Condition:
    """A plume and failure model of an experiment with several (exp5)."""

    plume: str
    failure_model: str  # "none", "generic" or "in-plume"
    p: float = 0.0

    @property
    def p_f(self) -> float:
        return self.p if self.failure_model == "generic" else 0.0

    @property
    def p_p(self) -> float:
        return self.p if self.failure_model == "in-plume" else 0.0


EXP5_CONDITIONS = tuple(
    Condition(plume, model, p) for plume in ("smooth", "perturbed")
    for model, p in (("none", 0.0), ("generic", EXP5_P_GENERIC), ("in-plume", EXP5_P_PLUME)))


@dataclass(frozen=True, slots=True)
class Point:
    """One parameter point of an experiment: everything of a trial but its index and seed."""

    experiment: str
    index: int
    algorithm: str
    healing: str
    n_drones: int
    plume: str
    p_f: float
    p_p: float

    @property
    def label(self) -> str:
        return label_of(self.algorithm, self.healing)

    def spec(self, trial: int, seed: int) -> TrialSpec:
        """The :class:`TrialSpec` of trial ``trial`` (0-based) at this point."""
        return TrialSpec(
            experiment=self.experiment,
            point=self.index,
            trial=trial,
            seed=seed,
            algorithm=self.algorithm,
            healing=self.healing,
            n_drones=self.n_drones,
            plume=self.plume,
            p_f=self.p_f,
            p_p=self.p_p,
        )


@dataclass(frozen=True, slots=True)
class Experiment:
    """One experiment: a sweep over sizes (exp1/exp2) or failure probabilities (exp3/exp4).

    Attributes:
        name: ``exp1`` .. ``exp4``.
        failure_model: ``"none"``, ``"generic"`` (p_f = p) or ``"in-plume"`` (p_p = p).
        plume: ``"smooth"`` or ``"perturbed"``.
        sizes: swarm sizes, ascending.
        p_values: failure probabilities per tick, descending (``(0.0,)`` without failures).
        variants: the algorithm variants compared at every size and probability.
        trials: trials per point.
        conditions: (exp5) the plumes and failure models it sweeps; when given, they
            replace ``plume``, ``failure_model`` and ``p_values`` in :meth:`points`.
    """

    name: str
    failure_model: str
    plume: str
    sizes: tuple[int, ...]
    p_values: tuple[float, ...]
    variants: tuple[Variant, ...]
    trials: int
    conditions: tuple[Condition, ...] = ()

    @property
    def title(self) -> str:
        if self.conditions:
            return f"{self.name}: {len(self.conditions)} plume and failure conditions"
        failures = {"none": "no failures", "generic": "generic failures",
                    "in-plume": "in-plume failures"}[self.failure_model]
        return f"{self.name}: {self.plume} plume, {failures}"

    def points(self) -> list[Point]:
        """The experiment's points, numbered 0, 1, ... in a fixed order."""
        if self.conditions:
            combos_c = [(c, n, v) for c in self.conditions for n in self.sizes for v in self.variants]
            return [Point(self.name, i, v.algorithm, v.healing, n, c.plume, c.p_f, c.p_p)
                    for i, (c, n, v) in enumerate(combos_c)]
        combos = [(n, p, v) for p in self.p_values for n in self.sizes for v in self.variants]
        return [
            Point(
                experiment=self.name,
                index=i,
                algorithm=v.algorithm,
                healing=v.healing,
                n_drones=n,
                plume=self.plume,
                p_f=p if self.failure_model == "generic" else 0.0,
                p_p=p if self.failure_model == "in-plume" else 0.0,
            )
            for i, (n, p, v) in enumerate(combos)
        ]

    def specs(self, seed: int) -> list[TrialSpec]:
        """Every trial of the experiment, point by point, trial by trial."""
        return [pt.spec(k, seed) for pt in self.points() for k in range(self.trials)]

    def as_config(self) -> dict:
        """The experiment as plain JSON-able data (part of ``config.json``)."""
        return {
            "name": self.name,
            "failure_model": self.failure_model,
            "plume": self.plume,
            "sizes": list(self.sizes),
            "p_values": list(self.p_values),
            "variants": [v.label for v in self.variants],
            "trials": self.trials,
            **({"conditions": [{"plume": c.plume, "failure_model": c.failure_model, "p": c.p}
                               for c in self.conditions]} if self.conditions else {}),
        }


def plan_specs(experiments: list[Experiment], seed: int) -> list[TrialSpec]:
    """Every trial of the given experiments, in experiment, point, trial order."""
    return [spec for exp in experiments for spec in exp.specs(seed)]


def parse_experiment_names(names: list[str]) -> list[str]:
    """Experiment names (``exp1`` .. ``exp5``, ``all`` = exp1-4; commas allowed) in
    canonical order.

    Raises:
        ValueError: for an unknown name or an empty list.
    """
    wanted: set[str] = set()
    for name in (part.strip().lower() for text in names for part in text.split(",")):
        if name == "all":
            wanted.update(EXPERIMENT_NAMES)
        elif name in EXPERIMENT_NAMES + EXTRA_EXPERIMENTS:
            wanted.add(name)
        else:
            raise ValueError(
                f"unknown experiment {name!r} (choose from "
                f"{', '.join(EXPERIMENT_NAMES + EXTRA_EXPERIMENTS)}, all)"
            )
    if not wanted:
        raise ValueError("no experiment given")
    return [name for name in EXPERIMENT_NAMES + EXTRA_EXPERIMENTS if name in wanted]


def _parse_size(text: str) -> int:
    if not re.fullmatch(r"[+-]?\d+", text):
        raise ValueError(f"{text!r} is not a whole number")
    size = int(text)
    if size < 1:
        raise ValueError(f"swarm size {size} is below 1")
    if size > MAX_VEHICLES:  # checked before a range is expanded: "1-100000000" is refused
        raise ValueError(f"swarm size {size} is above {MAX_VEHICLES} (MAVLink system ids 1..254)")
    return size


def parse_sizes(text: str) -> tuple[int, ...]:
    """Parse swarm sizes: a list ``5,10,20``, an inclusive range ``2-20``, or a mix.

    Returns:
        The distinct sizes, ascending.

    Raises:
        ValueError: for anything that is not a size >= 1 or a range ``lo-hi`` with lo <= hi.
    """
    sizes: set[int] = set()
    for item in (part.strip() for part in text.split(",")):
        lo_text, dash, hi_text = item.partition("-")
        if dash and lo_text:  # "2-20"; a leading "-" is a negative number, refused below
            lo, hi = _parse_size(lo_text.strip()), _parse_size(hi_text.strip())
            if lo > hi:
                raise ValueError(f"range {item!r} runs backwards")
            sizes.update(range(lo, hi + 1))
        else:
            sizes.add(_parse_size(item))
    return tuple(sorted(sizes))


def _parse_probability(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number") from None
    if not 0.0 <= p <= 1.0:  # also refuses nan
        raise ValueError(f"probability {text} is outside [0, 1]")
    return p


def _decade_step(text: str) -> tuple[int, int]:
    """``"9e-2"`` -> (-2, 9): the exponent and the mantissa 1..9 of a range end."""
    _parse_probability(text)
    _, digits, exponent = Decimal(text).normalize().as_tuple()
    if len(digits) != 1 or digits[0] == 0:
        raise ValueError(
            f"range end {text!r} must be one digit times a power of ten (like 1e-1 or 5e-3)"
        )
    return int(exponent), digits[0]


def _probability_range(end_a: str, end_b: str) -> list[float]:
    """Nine values per decade between two ends, both included (``1e-1..1e-6``: 46)."""
    lo, hi = sorted([_decade_step(end_a), _decade_step(end_b)])
    steps = [(e, m) for e in range(lo[0], hi[0] + 1) for m in range(1, 10)]
    # Parsing the decimal string gives the exact-looking float (0.09, not
    # 0.09000000000000001), so the values written to CSV read back equal.
    return [float(f"{m}e{e}") for e, m in steps if lo <= (e, m) <= hi]


def parse_probabilities(text: str) -> tuple[float, ...]:
    """Parse failure probabilities per tick: a list ``1e-3,1e-4``, a single value, or a range
    ``1e-1..1e-6`` meaning nine values per decade (1e-1, 9e-2, ..., 2e-2, 1e-2, 9e-3, ...,
    1e-6: 46 values), or a mix.

    Returns:
        The distinct probabilities, descending.

    Raises:
        ValueError: for values outside [0, 1], non-numbers, or range ends that are not one
            digit times a power of ten.
    """
    values: set[float] = set()
    for item in (part.strip() for part in text.split(",")):
        lo_text, dots, hi_text = item.partition("..")
        if dots:
            values.update(_probability_range(lo_text.strip(), hi_text.strip()))
        else:
            values.add(_parse_probability(item))
    return tuple(sorted(values, reverse=True))


def define_experiments(
    names: list[str],
    *,
    trials: int = DEFAULT_TRIALS,
    sizes: tuple[int, ...] | None = None,
    p_values: tuple[float, ...] | None = None,
    plume: str | None = None,
) -> list[Experiment]:
    """The named experiments with the paper's defaults, overridden where given.

    Args:
        names: experiment names as :func:`parse_experiment_names` returns them.
        trials: trials per point (>= 1).
        sizes: swarm sizes of the size experiments exp1/exp2 (default 2..20; any order)
            and exp5 (default 10, 20, 40).
        p_values: failure probabilities of exp3/exp4 (default 1e-1..1e-6; any order).
        plume: plume of every experiment; by default exp1 and exp3/exp4 fly the smooth plume
            and exp2 the perturbed one.

    Raises:
        ValueError: for ``trials < 1``, an unknown plume, sizes below 1, probabilities
            outside [0, 1], or ``sizes`` / ``p_values`` given while no experiment uses them
            (they would be silently ignored).
    """
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    if plume is not None and plume not in PLUMES:
        raise ValueError(f"unknown plume {plume!r} (choose from {', '.join(PLUMES)})")
    if sizes is not None and not set(names) & set(SIZE_EXPERIMENTS):
        raise ValueError("sizes apply to exp1 and exp2 only (and exp5; exp3/exp4 fly N = 20)")
    if p_values is not None and not set(names) & set(FAILURE_EXPERIMENTS):
        raise ValueError("failure probabilities apply to exp3 and exp4 only")
    if sizes is not None and not (sizes and all(n >= 1 for n in sizes)):
        raise ValueError(f"swarm sizes must be at least 1, got {sizes}")
    if p_values is not None and not (p_values and all(0.0 <= p <= 1.0 for p in p_values)):
        raise ValueError(f"probabilities must lie in [0, 1], got {p_values}")
    exp5_sizes = tuple(sorted(set(sizes))) if sizes is not None else EXP5_SIZES
    sizes = tuple(sorted(set(sizes))) if sizes is not None else DEFAULT_SIZES
    p_values = (tuple(sorted(set(p_values), reverse=True)) if p_values is not None
                else parse_probabilities(DEFAULT_P_RANGE))
    catalogue = {
        "exp1": Experiment("exp1", "none", plume or "smooth", sizes, (0.0,), SIZE_VARIANTS, trials),
        "exp2": Experiment("exp2", "none", plume or "perturbed", sizes, (0.0,), SIZE_VARIANTS,
                           trials),
        "exp3": Experiment("exp3", "generic", plume or "smooth", (DEFAULT_FAILURE_SIZE,),
                           p_values, FAILURE_VARIANTS, trials),
        "exp4": Experiment("exp4", "in-plume", plume or "smooth", (DEFAULT_FAILURE_SIZE,),
                           p_values, FAILURE_VARIANTS, trials),
        "exp5": Experiment("exp5", "mixed", "both", exp5_sizes, (0.0,), HYBRID_VARIANTS, trials,
                           conditions=tuple(c for c in EXP5_CONDITIONS
                                            if plume is None or c.plume == plume)),
    }
    return [catalogue[name] for name in names]
