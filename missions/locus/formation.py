"""The LoCUS formation tree: who holds which slot, heirs, recovery, rebalance, insertion.

Theory of operation
-------------------
A :class:`Formation` is an occupancy of a :class:`~missions.locus.slots.SlotLayout`: every
live drone holds exactly one slot, a slot holds at most one drone. The tree is the layout's
fixed parent-per-slot structure restricted to occupied slots; the children of a drone are
the drones in its occupied child slots, in slot order.

Invariants kept by every operation (checked by the property tests):

* every occupied slot other than slot 0 has an occupied parent slot: no live drone is ever
  cut off from the root (slot 0 is occupied while any drone lives);
* the heir of a drone is a leaf of its own subtree, or ``None`` for a leaf (rule below);
* after :meth:`Formation.rebalance` only the deepest occupied level has vacancies.

Heir rule (the authors' rule; always a leaf of the node's own subtree): a node with two or
more children starts at its second child and follows first children down to a leaf; a node
with exactly one child starts at that child and repeatedly goes to its second child if it
has two or more children, else its first, down to a leaf. Heirs are never cached: they are
derived from the occupancy on demand, so they are recomputed after every change by
construction (a walk of at most the tree height).

Operations return the :class:`Move` list they imply, so a flight can execute them and the
batch simulator can time them:

* :meth:`Formation.fail` removes simultaneously failed drones Outer-Level First: deepest
  level first (highest slot index first within a level). A failed leaf leaves its slot
  empty; a failed inner node is replaced by its heir, which leaves its leaf slot. Heirs are
  looked up after every step, so a node whose heir failed too gets a live heir: every
  failed drone deeper than it has already been removed, and a heir is always deeper.
* :meth:`Formation.rebalance`: while the deepest occupied slot lies deeper than the
  shallowest empty slot, the deepest leaf (highest occupied slot index) moves into the
  first empty slot.
* :meth:`Formation.insert`: a new or returning drone takes the first empty slot in slot
  order, growing the layout by a shell when every slot is taken.

A move's ``path_m`` is the length of the collision-safe route the paper prescribes relative
to a holding swarm: descend ``descent_m`` (default ``r_min``), fly horizontally under the
swarm to the target slot, climb back.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from enum import Enum

import numpy as np

from missions.locus.slots import FormationError, Packing, SlotLayout, check_layout_size

__all__ = ["Formation", "Link", "Move", "MoveReason", "safe_route_length_m"]

_EMPTY = -1


class MoveReason(str, Enum):
    """Why a drone changes slot."""

    HEIR = "heir"  # replaces a failed inner node
    REBALANCE = "rebalance"  # fills a vacancy on a shallower level
    INSERT = "insert"  # joins (or rejoins) the formation


@dataclass(frozen=True, slots=True)
class Move:
    """One drone changing slot.

    Attributes:
        drone: drone id.
        from_slot: slot it leaves, ``None`` when it joins from outside the formation.
        to_slot: slot it takes.
        path_m: length of the descend-transit-climb route, metres; ``None`` when the
            starting position is unknown (a joining drone with no position given).
        reason: why it moves.
    """

    drone: int
    from_slot: int | None
    to_slot: int
    path_m: float | None
    reason: MoveReason


@dataclass(frozen=True, slots=True)
class Link:
    """A parent-child link of the tree and its length in metres."""

    parent: int
    child: int
    length_m: float


def safe_route_length_m(horizontal_m: float, descent_m: float) -> float:
    """Length of the descend, transit-under-the-swarm, climb route, metres."""
    return horizontal_m + 2.0 * descent_m


class Formation:
    """A LoCUS formation of drones in the slots of a :class:`SlotLayout`.

    Args:
        n_drones: number of drones at launch (>= 1); drone ``i`` takes slot ``i``.
        r_min_m: safety spacing between drones, metres (> 0).
        r_max_m: shell spacing, metres (``>= r_min_m``).
        packing: slot packing rule, ``"paper"`` (default) or ``"tight"``.
        descent_m: how far below the formation a moving drone flies, metres (default
            ``r_min_m``, as in the paper).
        layout: use this layout instead of building one (``r_min_m``/``r_max_m``/
            ``packing`` are then taken from it and must not be given).

    Raises:
        FormationError: for impossible geometry, a non-positive drone count, or a layout
            over the slot budget (:func:`~missions.locus.slots.check_layout_size`).
    """

    def __init__(
        self,
        n_drones: int,
        r_min_m: float | None = None,
        r_max_m: float | None = None,
        packing: Packing | str = Packing.PAPER,
        *,
        descent_m: float | None = None,
        layout: SlotLayout | None = None,
    ) -> None:
        if isinstance(n_drones, bool) or not isinstance(n_drones, (int, np.integer)):
            raise FormationError(f"the number of drones must be an integer, got {n_drones!r}")
        if n_drones < 1:
            raise FormationError(f"a formation needs at least 1 drone, got {n_drones}")
        if layout is None:
            if r_min_m is None or r_max_m is None:
                raise FormationError("give r_min_m and r_max_m, or a layout")
            check_layout_size(int(n_drones), r_min_m, r_max_m, packing)  # before building
            layout = SlotLayout.build(r_min_m, r_max_m, packing, min_slots=int(n_drones))
        elif r_min_m is not None or r_max_m is not None:
            raise FormationError("give either r_min_m/r_max_m or a layout, not both")
        elif layout.n_slots < n_drones:
            layout = layout.extended(_levels_for(layout, int(n_drones)))
        self._layout = layout
        self.descent_m = float(layout.r_min_m if descent_m is None else descent_m)
        n = int(n_drones)
        self._slot_drone: list[int] = list(range(n)) + [_EMPTY] * (layout.n_slots - n)
        self._drone_slot: dict[int, int] = {i: i for i in range(n)}
        self._empty: list[int] = list(range(n, layout.n_slots))  # min-heap, lazily pruned
        self._top = n - 1  # highest occupied slot, -1 when empty
        self._next_id = n

    # ------------------------------------------------------------------ queries

    @property
    def layout(self) -> SlotLayout:
        """The slot layout (grows by whole shells on insertion)."""
        return self._layout

    @property
    def size(self) -> int:
        """Number of live drones in the formation."""
        return len(self._drone_slot)

    def __len__(self) -> int:
        return len(self._drone_slot)

    def __contains__(self, drone: object) -> bool:
        return drone in self._drone_slot

    @property
    def drones(self) -> list[int]:
        """Live drone ids in slot order."""
        return [d for d in self._slot_drone[: self._top + 1] if d != _EMPTY]

    @property
    def root(self) -> int | None:
        """Drone in slot 0, ``None`` when the formation is empty."""
        d = self._slot_drone[0]
        return None if d == _EMPTY else d

    @property
    def next_drone_id(self) -> int:
        """Smallest id never used by this formation (for a drone joining as new)."""
        return self._next_id

    def slot_of(self, drone: int) -> int:
        """Slot held by ``drone``."""
        try:
            return self._drone_slot[drone]
        except KeyError:
            raise FormationError(f"drone {drone} is not in the formation") from None

    def drone_at(self, slot: int) -> int | None:
        """Drone holding ``slot``, or ``None`` for an empty slot."""
        d = self._slot_drone[slot]
        return None if d == _EMPTY else d

    def level_of(self, drone: int) -> int:
        """Level (shell) of the drone's slot."""
        return int(self._layout.level[self.slot_of(drone)])

    def parent(self, drone: int) -> int | None:
        """Parent drone, ``None`` for the root."""
        p = int(self._layout.parent[self.slot_of(drone)])
        return None if p < 0 else self._slot_drone[p]

    def children(self, drone: int) -> list[int]:
        """Child drones in slot order."""
        occ = self._slot_drone
        return [occ[c] for c in self._layout.child_slots[self.slot_of(drone)] if occ[c] != _EMPTY]

    def heir(self, drone: int) -> int | None:
        """The drone that replaces ``drone`` if it fails (a leaf of its subtree), or ``None``."""
        s = self._heir_slot(self.slot_of(drone))
        return None if s is None else self._slot_drone[s]

    def heirs(self) -> dict[int, int | None]:
        """Heir of every live drone, in one bottom-up pass over the tree."""
        occ = self._slot_drone
        kids = self._layout.child_slots
        top = self._top
        leftmost: dict[int, int] = {}
        rightmost: dict[int, int] = {}
        heir_slot: dict[int, int | None] = {}
        for s in range(top, -1, -1):
            if occ[s] == _EMPTY:
                continue
            first = second = -1
            for c in kids[s]:
                if occ[c] != _EMPTY:
                    if first < 0:
                        first = c
                    else:
                        second = c
                        break
            if first < 0:
                leftmost[s] = rightmost[s] = s
                heir_slot[s] = None
            elif second < 0:
                leftmost[s] = leftmost[first]
                rightmost[s] = rightmost[first]
                heir_slot[s] = rightmost[first]
            else:
                leftmost[s] = leftmost[first]
                rightmost[s] = rightmost[second]
                heir_slot[s] = leftmost[second]
        return {
            occ[s]: (None if h is None else occ[h])
            for s, h in sorted(heir_slot.items())
        }

    def subtree(self, drone: int) -> list[int]:
        """The drone and all its descendants, in slot order."""
        occ = self._slot_drone
        kids = self._layout.child_slots
        stack = [self.slot_of(drone)]
        out = []
        while stack:
            s = stack.pop()
            out.append(s)
            stack.extend(c for c in kids[s] if occ[c] != _EMPTY)
        return [occ[s] for s in sorted(out)]

    def height(self) -> int:
        """Deepest occupied level (0 for a lone root, -1 for an empty formation)."""
        return -1 if self._top < 0 else int(self._layout.level[self._top])

    def vacancies(self) -> list[int]:
        """Empty slots on levels up to the deepest occupied one, in slot order."""
        if self._top < 0:
            return []
        end = self._layout.level_start[self.height() + 1]
        return [s for s in range(end) if self._slot_drone[s] == _EMPTY]

    def is_balanced(self) -> bool:
        """True when only the deepest occupied level has vacancies."""
        first_empty = self._first_empty()
        if first_empty is None or self._top < 0:
            return True
        return int(self._layout.level[first_empty]) >= int(self._layout.level[self._top])

    def links(self) -> Iterator[Link]:
        """Every parent-child link of the tree with its length."""
        occ = self._slot_drone
        lay = self._layout
        for s in range(1, self._top + 1):
            if occ[s] != _EMPTY:
                p = int(lay.parent[s])
                yield Link(occ[p], occ[s], lay.distance_m(p, s))

    def longest_link(self) -> Link | None:
        """The longest parent-child link, ``None`` for a lone root."""
        return max(self.links(), key=lambda link: link.length_m, default=None)

    def offsets(
        self, rotation_rad: float = 0.0, centre_m: tuple[float, float] = (0.0, 0.0)
    ) -> dict[int, tuple[float, float]]:
        """Position of every live drone's slot after rotating the formation by
        ``rotation_rad`` and centring it on ``centre_m``, metres. The tree is unchanged."""
        pos = self._layout.positions(rotation_rad, centre_m)
        return {d: (float(pos[s, 0]), float(pos[s, 1])) for d, s in self._drone_slot.items()}

    def copy(self) -> Formation:
        """An independent copy (the layout, being immutable, is shared)."""
        new = object.__new__(Formation)
        new._layout = self._layout
        new.descent_m = self.descent_m
        new._slot_drone = list(self._slot_drone)
        new._drone_slot = dict(self._drone_slot)
        new._empty = list(self._empty)
        new._top = self._top
        new._next_id = self._next_id
        return new

    # --------------------------------------------------------------- operations

    def fail(self, drones: Iterable[int]) -> list[Move]:
        """Remove drones that failed at the same time, Outer-Level First.

        Args:
            drones: ids of the failed drones; each must be in the formation, once.

        Returns:
            The heir moves, in the order they are carried out (deepest failure first).
            A failed leaf implies no move. The tree is not rebalanced: call
            :meth:`rebalance` once the heirs have arrived.

        Raises:
            FormationError: for an unknown or repeated id (the formation is unchanged).
        """
        failed = self._checked_ids(drones)
        level = self._layout.level
        order = sorted(failed, key=lambda d: (-int(level[self._drone_slot[d]]), -self._drone_slot[d]))
        moves: list[Move] = []
        for d in order:
            slot = self._drone_slot.pop(d)
            heir = self._heir_slot(slot)
            if heir is None:
                self._vacate(slot)
                continue
            moves.append(self._move(heir, slot, MoveReason.HEIR))
        return moves

    def drop(self, drones: Iterable[int]) -> list[int]:
        """Remove failed drones *without* replacement (the ``none`` healing mode).

        Each failed drone's slot stays empty, and the live drones below it lose their relay:
        they leave the formation too (their slots empty), so the remaining tree stays
        connected to the root.

        Args:
            drones: ids of the failed drones; each must be in the formation, once.

        Returns:
            The live drones cut off with them (each failed drone's subtree in slot order).
        """
        failed = self._checked_ids(drones)
        cut: list[int] = []
        for d in failed:
            if d not in self._drone_slot:
                continue  # already cut off below an earlier failed drone
            for member in self.subtree(d):
                self._vacate(self._drone_slot.pop(member))
                if member not in failed:
                    cut.append(member)
        return cut

    def rebalance(self) -> list[Move]:
        """Fill vacancies on shallow levels with the deepest leaves until only the deepest
        occupied level has vacancies.

        Returns:
            The rebalance moves in order.
        """
        moves: list[Move] = []
        level = self._layout.level
        while True:
            first_empty = self._first_empty()
            if first_empty is None or self._top < 0 or level[self._top] <= level[first_empty]:
                return moves
            # The highest occupied slot lies on the deepest level, so it has no children.
            moves.append(self._move(self._top, first_empty, MoveReason.REBALANCE))

    def insert(
        self, drone: int | None = None, from_xy_m: tuple[float, float] | None = None
    ) -> Move:
        """Add a new or returning drone at the first empty slot in slot order.

        Args:
            drone: its id; default a fresh id (:attr:`next_drone_id`).
            from_xy_m: where it comes from in the unrotated formation frame, metres, to
                report the route length; unknown when omitted.

        Returns:
            The move that brings it into its slot.

        Raises:
            FormationError: when the id is already in the formation.
        """
        if drone is None:
            drone = self._next_id
        if isinstance(drone, bool) or not isinstance(drone, (int, np.integer)) or drone < 0:
            raise FormationError(f"drone ids are non-negative integers, got {drone!r}")
        drone = int(drone)
        if drone in self._drone_slot:
            raise FormationError(f"drone {drone} is already in the formation")
        slot = self._first_empty()
        if slot is None:
            self._grow()
            slot = self._first_empty()
            assert slot is not None
        heapq.heappop(self._empty)
        self._slot_drone[slot] = drone
        self._drone_slot[drone] = slot
        self._top = max(self._top, slot)
        self._next_id = max(self._next_id, drone + 1)
        path = None
        if from_xy_m is not None:
            lay = self._layout
            horizontal = math.hypot(from_xy_m[0] - lay.x_m[slot], from_xy_m[1] - lay.y_m[slot])
            path = safe_route_length_m(horizontal, self.descent_m)
        return Move(drone, None, slot, path, MoveReason.INSERT)

    # ---------------------------------------------------------------- internals

    def _checked_ids(self, drones: Iterable[int]) -> list[int]:
        """The ids as a list; each must be in the formation, once (else nothing changes)."""
        ids = list(drones)
        seen: set[int] = set()
        for d in ids:
            if d not in self._drone_slot:
                raise FormationError(f"drone {d} is not in the formation")
            if d in seen:
                raise FormationError(f"drone {d} is listed twice")
            seen.add(d)
        return ids

    def _first_children(self, slot: int) -> tuple[int, int]:
        """First and second occupied child slots (``-1`` where absent)."""
        occ = self._slot_drone
        first = -1
        for c in self._layout.child_slots[slot]:
            if occ[c] != _EMPTY:
                if first < 0:
                    first = c
                else:
                    return first, c
        return first, -1

    def _heir_slot(self, slot: int) -> int | None:
        first, second = self._first_children(slot)
        if first < 0:
            return None
        if second >= 0:  # leftmost leaf of the second child
            s = second
            while (nxt := self._first_children(s)[0]) >= 0:
                s = nxt
            return s
        s = first  # rightmost leaf of the only child
        while True:
            a, b = self._first_children(s)
            if a < 0:
                return s
            s = b if b >= 0 else a

    def _first_empty(self) -> int | None:
        empty, occ = self._empty, self._slot_drone
        while empty and occ[empty[0]] != _EMPTY:
            heapq.heappop(empty)  # stale entry: the slot was filled since
        return empty[0] if empty else None

    def _vacate(self, slot: int) -> None:
        self._slot_drone[slot] = _EMPTY
        heapq.heappush(self._empty, slot)
        if slot == self._top:
            occ = self._slot_drone
            top = slot
            while top >= 0 and occ[top] == _EMPTY:
                top -= 1
            self._top = top

    def _move(self, from_slot: int, to_slot: int, reason: MoveReason) -> Move:
        drone = self._slot_drone[from_slot]
        self._slot_drone[to_slot] = drone
        self._drone_slot[drone] = to_slot
        self._vacate(from_slot)
        self._top = max(self._top, to_slot)
        path = safe_route_length_m(self._layout.distance_m(from_slot, to_slot), self.descent_m)
        return Move(drone, from_slot, to_slot, path, reason)

    def _grow(self) -> None:
        old = self._layout.n_slots
        self._layout = self._layout.extended(self._layout.n_levels + 1)
        new = self._layout.n_slots
        self._slot_drone.extend([_EMPTY] * (new - old))
        for s in range(old, new):
            heapq.heappush(self._empty, s)


def _levels_for(layout: SlotLayout, n_slots: int) -> int:
    levels = layout.n_levels
    while layout.extended(levels).n_slots < n_slots:
        levels += 1
    return levels

