"""Slot layout of a LoCUS formation: shells of slots and the fixed parent of every slot.

Theory of operation
-------------------
A LoCUS formation is a set of *slots* (positions in the formation's own frame, metres)
arranged in concentric shells:

* level 0 is one slot at the origin;
* level ``k >= 1`` is a circle of radius ``k * r_max`` holding ``n_k`` slots, slot ``j`` of
  the level at angle ``2*pi*j / n_k``;
* slots are numbered level by level, then by ``j``; drone ``i`` (launch order) starts in
  slot ``i``.

``n_k`` comes from a *packing rule* (:class:`Packing`):

* ``paper``: ``n_k = floor(2*pi / asin(r_min / (k * r_max)))``, the authors' rule. The
  authors' code lost one slot to rounding where the quotient is an exact integer (11
  instead of 12 for ``r_min == r_max``, ``k == 2``); we add a relative epsilon before the
  floor so exact integers stay exact.
* ``tight``: ``n_k = floor(pi / asin(r_min / (2 * k * r_max)))``, the most slots whose
  neighbour chord ``2 * R_k * sin(pi / n_k)`` is still ``>= r_min``.

Both keep every pair of slots at least ``r_min`` apart (neighbours on a shell by the rule,
slots on different shells by the ``r_max >= r_min`` shell spacing).

The parent of a slot on level ``k >= 1`` is the nearest slot of level ``k - 1`` in the
unrotated frame, ties to the lower slot index. For two circles the Euclidean distance is a
monotone function of the wrapped angle difference, and slot angles are rational fractions
of a turn, so the nearest parent is found with exact integer arithmetic: ties are real ties,
never floating-point accidents. The layout depends only on ``(r_min, r_max, packing)`` and
the number of levels; a layout with more levels extends one with fewer, slot for slot.

What is built is bounded by what is flown: a layout for ``N`` drones holds at most
:data:`SLOTS_PER_DRONE` slots per drone (:func:`check_layout_size`, counted before anything
is built). Only the outermost shell has empty slots, and it grows with ``r_max / r_min``
(level 1 alone holds about ``2 * pi * r_max / r_min``); past that budget nearly all of it
would stay empty -- the drones bunched ``r_min`` apart on a sliver of one shell -- while
every formation operation pays for every slot (``r_max / r_min = 1e6`` is 6.3 million
slots for any swarm).

The layout is a plain value: it never changes once built. Rotating or translating the
formation (:meth:`SlotLayout.positions`) moves the slots in the world without touching the
tree.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

__all__ = [
    "SLOTS_PER_DRONE",
    "FormationError",
    "Packing",
    "SlotLayout",
    "check_layout_size",
    "level_size",
    "max_layout_slots",
]

# Relative slack added before flooring a slot count, so that quotients that are exact
# integers in real arithmetic (2*pi / asin(1/2) == 12) are not lost to rounding.
_COUNT_EPSILON = 1e-9

SLOTS_PER_DRONE = 256
"""Most slots a layout may hold per drone flown (see the module docstring): 254 drones
(every MAVLink system id) get 65,024 slots, built in well under a second; ``r_max / r_min``
up to about 80 is always accepted, and up to about 40 * N for N drones."""


class FormationError(ValueError):
    """A formation was asked for something impossible (bad geometry, unknown drone, ...)."""


class Packing(str, Enum):
    """Rule for the number of slots on a shell."""

    PAPER = "paper"
    TIGHT = "tight"


def _check_geometry(r_min_m: float, r_max_m: float) -> None:
    for name, value in (("r_min", r_min_m), ("r_max", r_max_m)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise FormationError(f"{name} must be a positive number of metres, got {value!r}")
    if r_min_m > r_max_m:
        raise FormationError(
            f"r_min ({r_min_m:g} m) must not exceed r_max ({r_max_m:g} m): "
            "the shell spacing must be at least the safety spacing"
        )


def level_size(level: int, r_min_m: float, r_max_m: float, packing: Packing | str) -> int:
    """Number of slots on ``level`` for the given geometry and packing rule.

    Args:
        level: shell index, ``>= 0``.
        r_min_m: safety spacing between any two drones, metres (> 0).
        r_max_m: shell spacing, metres (``>= r_min_m``).
        packing: ``"paper"`` or ``"tight"``.

    Returns:
        The slot count: 1 for level 0; for ``r_min == r_max == 3`` the paper packing gives
        1, 4, 12, 18, 24, 31 and the tight packing 1, 6, 12, 18, 25, 31.
    """
    _check_geometry(r_min_m, r_max_m)
    packing = Packing(packing)
    if level < 0:
        raise FormationError(f"level must be >= 0, got {level}")
    count = _level_count(level, r_min_m, r_max_m, packing)
    if count is None:
        raise FormationError(
            f"r_max / r_min = {r_max_m / r_min_m:g} is too large: level {level} would hold "
            "more slots than a float can count"
        )
    return count


def _level_count(level: int, r_min_m: float, r_max_m: float, packing: Packing) -> int | None:
    """:func:`level_size` for checked arguments; ``None`` when the count is beyond floats
    (``r_min / radius`` underflows to 0 or the quotient overflows)."""
    if level == 0:
        return 1
    radius = level * r_max_m
    ratio = r_min_m / radius if packing is Packing.PAPER else r_min_m / (2.0 * radius)
    if not ratio > 0 or not math.isfinite(radius):
        return None
    if packing is Packing.PAPER:
        quotient = 2.0 * math.pi / math.asin(min(1.0, ratio))
        return math.floor(quotient * (1.0 + _COUNT_EPSILON)) if math.isfinite(quotient) else None
    quotient = math.pi / math.asin(ratio)
    if not math.isfinite(quotient):
        return None
    count = math.floor(quotient * (1.0 + _COUNT_EPSILON))
    # The epsilon may only restore an exact integer: never accept a chord visibly short.
    while count > 1 and 2.0 * radius * math.sin(math.pi / count) < r_min_m * (1.0 - 1e-12):
        count -= 1
    return count


def max_layout_slots(n_drones: int) -> int:
    """Most slots a layout for ``n_drones`` drones may hold: :data:`SLOTS_PER_DRONE` each."""
    return SLOTS_PER_DRONE * max(1, int(n_drones))


def check_layout_size(
    n_drones: int, r_min_m: float, r_max_m: float, packing: Packing | str = Packing.PAPER
) -> int:
    """Check, before building anything, that the layout for ``n_drones`` drones fits
    :func:`max_layout_slots`; the levels are counted one by one and the count stops as soon
    as it exceeds the budget, so this is quick however absurd the geometry.

    Args:
        n_drones: drones flown (>= 1).
        r_min_m, r_max_m, packing: the geometry (see :func:`level_size`).

    Returns:
        The number of slots the layout holds (the fewest whole shells for ``n_drones``).

    Raises:
        FormationError: bad geometry, or a layout over the budget; the message names
            ``r_max / r_min``, the slots it would need and the limit.
    """
    _check_geometry(r_min_m, r_max_m)
    packing = Packing(packing)
    limit = max_layout_slots(n_drones)
    total, level = 1, 0
    while total < n_drones:
        level += 1
        count = _level_count(level, r_min_m, r_max_m, packing)
        total = None if count is None else total + count
        if total is None or total > limit:
            need = ("more slots than a float can count" if total is None
                    else f"{total} slots" if total < 10**9 else f"about {float(total):.2g} slots")
            raise FormationError(
                f"r_max / r_min = {r_max_m / r_min_m:g} would need {need} for {n_drones} "
                f"drones; at most {SLOTS_PER_DRONE} slots per drone ({limit}) are built: "
                "bring r_max closer to r_min"
            )
    return total


def _nearest_parents(n_child: int, n_parent: int, parent_start: int) -> np.ndarray:
    """Slot index of the nearest parent for every slot of a child level (exact arithmetic).

    Child slot ``j`` sits at ``j / n_child`` of a turn, parent slot ``i`` at ``i / n_parent``.
    In units of ``1 / (n_child * n_parent)`` turn these are the integers ``j * n_parent``
    and ``i * n_child``.
    """
    j = np.arange(n_child, dtype=np.int64)
    a = j * n_parent  # child angle in integer units
    below = a // n_child  # parent slot at or before the child's angle
    d_below = a - below * n_child
    d_above = (below + 1) * n_child - a
    above = (below + 1) % n_parent
    pick_above = (d_above < d_below) | ((d_above == d_below) & (above < below))
    return parent_start + np.where(pick_above, above, below)


@dataclass(frozen=True, eq=False)
class SlotLayout:
    """Immutable slot geometry and parent structure for ``levels`` shells.

    Build with :meth:`build` (geometry and packing rule) or :meth:`from_counts` (explicit
    slot counts per level, e.g. to reproduce the authors' 2020 runs).

    Attributes:
        r_min_m: safety spacing, metres.
        r_max_m: shell spacing, metres.
        packing: the packing rule, or ``None`` for explicit counts.
        counts: slots per level, ``counts[0] == 1``.
        level_start: index of the first slot of each level, plus the total at the end.
        level: level of each slot, shape ``(n_slots,)``.
        x_m, y_m: slot positions in the unrotated formation frame, metres.
        parent: parent slot of each slot (``-1`` for slot 0).
        child_slots: child slots of each slot, in slot order.
    """

    r_min_m: float
    r_max_m: float
    packing: Packing | None
    counts: tuple[int, ...]
    level_start: tuple[int, ...] = field(repr=False)
    level: np.ndarray = field(repr=False)
    x_m: np.ndarray = field(repr=False)
    y_m: np.ndarray = field(repr=False)
    parent: np.ndarray = field(repr=False)
    child_slots: tuple[tuple[int, ...], ...] = field(repr=False)

    @classmethod
    def build(
        cls,
        r_min_m: float,
        r_max_m: float,
        packing: Packing | str = Packing.PAPER,
        *,
        levels: int | None = None,
        min_slots: int = 1,
    ) -> SlotLayout:
        """Layout with ``levels`` shells, or the fewest shells holding ``min_slots`` slots."""
        _check_geometry(r_min_m, r_max_m)
        return _built(cls, r_min_m, r_max_m, Packing(packing), levels, min_slots)

    @classmethod
    def _build(cls, r_min_m: float, r_max_m: float, packing: Packing, levels: int | None,
               min_slots: int) -> SlotLayout:
        counts = [1]
        total = 1
        while (levels is not None and len(counts) < levels) or (
            levels is None and total < min_slots
        ):
            n = level_size(len(counts), r_min_m, r_max_m, packing)
            counts.append(n)
            total += n
        return cls._from_counts(r_min_m, r_max_m, packing, counts)

    @classmethod
    def from_counts(cls, counts: Sequence[int], r_min_m: float, r_max_m: float) -> SlotLayout:
        """Layout with explicit slot counts per level (``counts[0]`` must be 1).

        The counts must keep neighbours on every shell at least ``r_min_m`` apart.
        """
        _check_geometry(r_min_m, r_max_m)
        counts = [int(c) for c in counts]
        if not counts or counts[0] != 1 or any(c < 1 for c in counts):
            raise FormationError(f"level counts must start with 1 and be positive: {counts}")
        for k, n in enumerate(counts[1:], start=1):
            if n > 1 and 2 * k * r_max_m * math.sin(math.pi / n) < r_min_m * (1 - 1e-12):
                raise FormationError(
                    f"{n} slots on level {k} would be closer than r_min = {r_min_m:g} m"
                )
        return cls._from_counts(r_min_m, r_max_m, None, counts)

    @classmethod
    def _from_counts(
        cls, r_min_m: float, r_max_m: float, packing: Packing | None, counts: list[int]
    ) -> SlotLayout:
        starts = [0]
        for n in counts:
            starts.append(starts[-1] + n)
        n_slots = starts[-1]
        level = np.repeat(np.arange(len(counts), dtype=np.int64), counts)
        x = np.zeros(n_slots)
        y = np.zeros(n_slots)
        parent = np.full(n_slots, -1, dtype=np.int64)
        for k in range(1, len(counts)):
            lo, hi, n = starts[k], starts[k + 1], counts[k]
            angle = 2.0 * np.pi * np.arange(n) / n
            x[lo:hi] = k * r_max_m * np.cos(angle)
            y[lo:hi] = k * r_max_m * np.sin(angle)
            parent[lo:hi] = _nearest_parents(n, counts[k - 1], starts[k - 1])
        children: list[list[int]] = [[] for _ in range(n_slots)]
        for s, p in enumerate(parent.tolist()):
            if p >= 0:
                children[p].append(s)
        for arr in (level, x, y, parent):
            arr.setflags(write=False)
        return cls(
            r_min_m=float(r_min_m),
            r_max_m=float(r_max_m),
            packing=packing,
            counts=tuple(counts),
            level_start=tuple(starts),
            level=level,
            x_m=x,
            y_m=y,
            parent=parent,
            child_slots=tuple(tuple(c) for c in children),
        )

    def extended(self, levels: int) -> SlotLayout:
        """A layout with at least ``levels`` shells whose first slots are this layout's."""
        if levels <= len(self.counts):
            return self
        if self.packing is None:
            raise FormationError(
                f"this layout has explicit counts for {len(self.counts)} levels and cannot grow"
            )
        return SlotLayout.build(self.r_min_m, self.r_max_m, self.packing, levels=levels)

    @property
    def n_slots(self) -> int:
        """Total number of slots."""
        return self.level_start[-1]

    @property
    def n_levels(self) -> int:
        """Number of shells, level 0 included."""
        return len(self.counts)

    def slots_of_level(self, level: int) -> range:
        """Slot indices of one level."""
        return range(self.level_start[level], self.level_start[level + 1])

    def distance_m(self, slot_a: int, slot_b: int) -> float:
        """Horizontal distance between two slots, metres."""
        return math.hypot(
            float(self.x_m[slot_a] - self.x_m[slot_b]), float(self.y_m[slot_a] - self.y_m[slot_b])
        )

    def positions(
        self, rotation_rad: float = 0.0, centre_m: tuple[float, float] = (0.0, 0.0)
    ) -> np.ndarray:
        """Slot positions rotated by ``rotation_rad`` (counter-clockwise) about the formation
        centre and translated to ``centre_m``, shape ``(n_slots, 2)``, metres.

        The tree (levels, parents, who holds which slot) does not depend on either.
        """
        c, s = math.cos(rotation_rad), math.sin(rotation_rad)
        out = np.empty((self.n_slots, 2))
        out[:, 0] = centre_m[0] + c * self.x_m - s * self.y_m
        out[:, 1] = centre_m[1] + s * self.x_m + c * self.y_m
        return out


@functools.lru_cache(maxsize=256)
def _built(cls: type[SlotLayout], r_min_m: float, r_max_m: float, packing: Packing,
           levels: int | None, min_slots: int) -> SlotLayout:
    """:meth:`SlotLayout.build`'s layouts, kept: a layout is immutable, so one built for
    a geometry serves every formation of it (the batch simulator builds thousands)."""
    return cls._build(r_min_m, r_max_m, packing, levels, min_slots)
