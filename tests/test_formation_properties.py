"""Property tests: the formation's invariants hold over random geometries and random
sequences of single and simultaneous failures, insertions and rebalances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import pdist

from missions.locus import Formation, Move, Packing, SlotLayout

pytestmark = pytest.mark.unit

PROFILE = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)

geometries = st.tuples(
    st.integers(1, 500),  # drones
    st.floats(0.5, 10.0),  # r_min, m
    st.floats(1.0, 4.0),  # rho = r_max / r_min
    st.sampled_from(list(Packing)),
)


def reference_heir(f: Formation, d: int) -> int | None:
    """The heir rule of the spec, written against the public tree queries only."""
    kids = f.children(d)
    if not kids:
        return None
    if len(kids) >= 2:
        v = kids[1]
        while f.children(v):
            v = f.children(v)[0]
        return v
    v = kids[0]
    while kids := f.children(v):
        v = kids[1] if len(kids) >= 2 else kids[0]
    return v


def is_ancestor(f: Formation, a: int, d: int) -> bool:
    while (p := f.parent(d)) is not None:
        if p == a:
            return True
        d = p
    return False


def check_invariants(f: Formation, failed: set[int]) -> None:
    drones = f.drones
    lay = f.layout
    # Every live drone holds exactly one slot; failed drones are gone.
    slots = [f.slot_of(d) for d in drones]
    assert len(set(slots)) == len(drones) == len(f)
    assert all(f.drone_at(s) == d for s, d in zip(slots, drones))
    assert not failed & set(drones)
    if drones:
        assert f.root is not None and f.slot_of(f.root) == 0
    heirs = f.heirs()
    assert set(heirs) == set(drones)
    for d in drones:
        p = f.parent(d)
        # No live drone is cut off from the root, and each parent lies one level in.
        if d != f.root:
            assert p is not None
            assert f.level_of(p) == f.level_of(d) - 1
            assert lay.parent[f.slot_of(d)] == f.slot_of(p)
        # Heirs are leaves of their node's own subtree (and both heir paths agree).
        h = heirs[d]
        assert h == f.heir(d) == reference_heir(f, d)
        if h is not None:
            assert f.children(h) == [] and is_ancestor(f, d, h)


def check_balanced(f: Formation) -> None:
    assert f.is_balanced()
    if len(f):
        deepest = f.height()
        for k in range(deepest):
            assert all(f.drone_at(s) is not None for s in f.layout.slots_of_level(k))


def apply_moves(before: dict[int, int], failed: list[int], moves: list[Move]) -> dict[int, int]:
    """Replay moves on a slot -> drone map: the moves must explain the new assignment."""
    state = {s: d for s, d in before.items() if d not in failed}
    for m in moves:
        if m.from_slot is not None:
            assert state.pop(m.from_slot) == m.drone
        assert m.to_slot not in state
        state[m.to_slot] = m.drone
    return state


def assignment(f: Formation) -> dict[int, int]:
    return {f.slot_of(d): d for d in f.drones}


def check_move_lengths(f: Formation, moves: list[Move]) -> None:
    for m in moves:
        if m.from_slot is not None:
            horizontal = f.layout.distance_m(m.from_slot, m.to_slot)
            assert abs(m.path_m - (horizontal + 2 * f.descent_m)) < 1e-9


@PROFILE
@given(geometries)
def test_slots_keep_r_min_apart_and_parents_one_level_in(geometry):
    n, r_min, rho, packing = geometry
    lay = SlotLayout.build(r_min, r_min * rho, packing, min_slots=n)
    pos = np.column_stack([lay.x_m, lay.y_m])
    if lay.n_slots > 1:
        assert pdist(pos).min() >= r_min * (1 - 1e-9)
    assert lay.n_slots >= n
    for s in range(1, lay.n_slots):
        assert lay.level[lay.parent[s]] == lay.level[s] - 1


@PROFILE
@given(geometries, st.data())
def test_random_operation_sequences_keep_every_invariant(geometry, data):
    n, r_min, rho, packing = geometry
    f = Formation(n, r_min, r_min * rho, packing)
    failed: set[int] = set()
    check_invariants(f, failed)
    check_balanced(f)
    for _ in range(data.draw(st.integers(1, 12), label="steps")):
        op = data.draw(st.sampled_from(["single", "group", "heir chain", "insert", "return",
                                        "rebalance", "drop"]), label="op")
        before = assignment(f)
        if op in ("single", "group", "heir chain") and len(f):
            live = f.drones
            if op == "single":
                group = [data.draw(st.sampled_from(live), label="failed")]
            elif op == "group":
                group = data.draw(st.lists(st.sampled_from(live), min_size=1,
                                           max_size=min(len(live), 8), unique=True))
            else:  # a node together with its heir and its heir's heir: the OLF case
                group = [data.draw(st.sampled_from(live), label="chain start")]
                while (h := f.heir(group[-1])) is not None and len(group) < 3:
                    group.append(h)
            was_balanced = f.is_balanced()
            moves = f.fail(group)
            failed |= set(group)
            assert apply_moves(before, group, moves) == assignment(f)
            assert len(moves) <= len(group)
            check_move_lengths(f, moves)
            if op == "single":
                rebalance = f.rebalance()
                check_move_lengths(f, rebalance)
                if was_balanced:
                    # O(1) slot changes: the heir, plus at most one rebalance move.
                    assert len(moves) <= 1 and len(rebalance) <= 1
                    changed = {d for s, d in assignment(f).items() if before.get(s) != d}
                    assert len(changed) <= 2
                check_balanced(f)
        elif op == "insert":
            move = f.insert()
            assert move.to_slot == min(set(range(f.layout.n_slots)) - set(before))
            assert apply_moves(before, [], [move]) == assignment(f)
        elif op == "return" and failed:
            drone = data.draw(st.sampled_from(sorted(failed)), label="returning")
            move = f.insert(drone, from_xy_m=(0.0, 0.0))
            failed.discard(drone)
            assert move.to_slot == min(set(range(f.layout.n_slots)) - set(before))
            assert move.path_m >= 2 * f.descent_m
        elif op == "drop" and len(f):
            group = data.draw(st.lists(st.sampled_from(f.drones), min_size=1,
                                       max_size=min(len(f), 4), unique=True))
            below = set().union(*(f.subtree(d) for d in group)) - set(group)
            cut = f.drop(group)
            assert set(cut) == below  # exactly the live drones below the lost ones
            failed |= set(group) | below
            assert not set(f.drones) & failed
        elif op == "rebalance":
            moves = f.rebalance()
            assert apply_moves(before, [], moves) == assignment(f)
            assert all(m.drone not in failed for m in moves)
            check_balanced(f)
        check_invariants(f, failed)


def test_long_seeded_soak_on_large_formations():
    """Hundreds of random operations on formations of 500 and 2,000 drones."""
    rng = np.random.default_rng(20201)
    for n, packing in ((500, Packing.PAPER), (2000, Packing.TIGHT)):
        f = Formation(n, 3.0, 3.0 * rng.uniform(1, 2), packing)
        failed: set[int] = set()
        for step in range(300):
            live = f.drones
            op = rng.integers(4)
            if op == 0 and live:
                group = [int(d) for d in rng.choice(live, size=min(len(live), 5), replace=False)]
                f.fail(group)
                failed |= set(group)
            elif op == 1 and live:
                d = int(rng.choice(live))
                balanced = f.is_balanced()
                moves = f.fail([d]) + f.rebalance()
                failed.add(d)
                assert not balanced or len(moves) <= 2
            elif op == 2 and failed:
                d = int(rng.choice(sorted(failed)))
                f.insert(d)
                failed.discard(d)
            else:
                f.rebalance()
                check_balanced(f)
            if step % 50 == 0:
                check_invariants(f, failed)
        check_invariants(f, failed)
