"""The formation tree: the authors' worked example, heirs, OLF recovery, rebalance, insertion."""

import math

import pytest

from missions.locus import Formation, FormationError, MoveReason, SlotLayout

pytestmark = pytest.mark.unit


@pytest.fixture
def argos2020():
    """N = 20, rho = 1 with the 2020 code's level sizes (11 slots on level 2)."""
    return Formation(20, layout=SlotLayout.from_counts([1, 4, 11, 18], 3, 3))


def test_worked_example_of_the_2020_code(argos2020):
    # original-implementation.md, section 1.2: parents and heirs of the authors' code.
    f = argos2020
    assert f.children(0) == [1, 2, 3, 4]
    assert f.children(1) == [5, 6, 15]
    assert f.children(2) == [7, 8, 9]
    assert f.children(3) == [10, 11]
    assert f.children(4) == [12, 13, 14]
    assert [f.parent(d) for d in (16, 17, 18, 19)] == [5, 6, 6, 7]
    expected = {0: 19, 1: 17, 2: 8, 3: 11, 4: 13, 5: 16, 6: 18, 7: 19}
    heirs = f.heirs()
    for d in range(20):
        assert heirs[d] == expected.get(d)
        assert f.heir(d) == expected.get(d)


def test_exact_layout_for_the_papers_setting():
    f = Formation(20, 3, 3)
    assert f.layout.counts == (1, 4, 12, 18)
    assert f.children(0) == [1, 2, 3, 4]
    assert f.children(1) == [5, 6, 16]
    assert f.children(3) == [10, 11, 12]
    assert f.heirs()[0] == 7  # second child 2, then first children: 7 is a leaf


def test_single_root_and_two_drones():
    f = Formation(1, 3, 3)
    assert f.drones == [0] and f.heir(0) is None and f.parent(0) is None
    assert f.fail([0]) == [] and len(f) == 0 and f.root is None
    assert f.rebalance() == []
    g = Formation(2, 3, 3)
    assert g.heir(0) == 1
    (move,) = g.fail([0])
    assert (move.drone, move.from_slot, move.to_slot, move.reason) == (1, 1, 0, MoveReason.HEIR)
    assert move.path_m == pytest.approx(3 + 2 * 3)  # 3 m across, down and up by r_min
    assert g.drones == [1] and g.root == 1


def test_failed_leaf_leaves_its_slot_empty(argos2020):
    f = argos2020
    assert f.fail([12]) == []
    assert f.drone_at(12) is None and 12 not in f
    assert f.children(4) == [13, 14]


def test_failed_inner_node_is_replaced_by_its_heir(argos2020):
    f = argos2020
    (move,) = f.fail([6])
    assert (move.drone, move.from_slot, move.to_slot) == (18, 18, 6)
    assert move.path_m == pytest.approx(f.layout.distance_m(18, 6) + 6.0)
    assert f.slot_of(18) == 6 and f.drone_at(18) is None
    assert f.children(18) == [17]  # takes over the failed node's children
    assert f.parent(18) == 1
    assert f.heir(1) == 17  # second child (now 18), then first children down to a leaf
    assert f.heir(18) == 17  # the heir took over the failed node's subtree and gets its own heir


def test_olf_gives_a_live_heir_when_the_heir_fails_too(argos2020):
    f = argos2020
    # Root's heir is 19 and 7's heir is 19: all three fail at once.
    moves = f.fail([0, 19, 7])
    # 19 (level 3) goes first as a leaf, then 7 (level 2) becomes a leaf too, then the root
    # gets a fresh heir.
    assert [m.reason for m in moves] == [MoveReason.HEIR]
    (m,) = moves
    assert m.to_slot == 0 and m.drone not in (0, 7, 19)
    assert f.root == m.drone
    for d in f.drones:
        assert d == f.root or f.parent(d) is not None
    assert sorted(f.children(f.root)) == [1, 2, 3, 4]


def test_olf_processes_deepest_level_first():
    f = Formation(20, 3, 3)
    # Heir of 1 is 18 (slot 18, level 3), heir of 6 is 19: failing 1 and 6 together.
    assert f.heir(1) == 18 and f.heir(6) == 19
    moves = f.fail([1, 6])
    # 6 (level 2) is handled before 1 (level 1).
    assert moves[0].to_slot == 6 and moves[1].to_slot == 1
    assert moves[0].drone == 19


def test_fail_rejects_unknown_and_repeated_ids_without_changing_anything():
    f = Formation(10, 3, 3)
    before = f.drones
    with pytest.raises(FormationError, match="not in the formation"):
        f.fail([3, 42])
    with pytest.raises(FormationError, match="twice"):
        f.fail([3, 3])
    assert f.drones == before


def test_rebalance_moves_deepest_leaves_to_the_first_vacancy():
    f = Formation(20, 3, 3)
    f.fail([2])  # heir 8 (a leaf on level 2) takes slot 2, leaving slot 8 empty
    assert not f.is_balanced()
    (move,) = f.rebalance()
    assert (move.from_slot, move.to_slot, move.reason) == (19, 8, MoveReason.REBALANCE)
    assert f.is_balanced()
    assert f.rebalance() == []


def test_rebalance_after_many_losses_fills_all_but_the_last_level():
    f = Formation(40, 3, 3)
    f.fail([1, 2, 5, 9, 20, 33, 0])
    f.rebalance()
    levels = [f.level_of(d) for d in f.drones]
    deepest = max(levels)
    for k in range(deepest):
        assert levels.count(k) == f.layout.counts[k]


def test_insert_takes_the_first_empty_slot_and_grows_a_shell_when_full():
    f = Formation(5, 3, 3)  # levels 0 and 1 exactly full
    move = f.insert()
    assert (move.drone, move.from_slot, move.to_slot, move.reason) == (5, None, 5,
                                                                        MoveReason.INSERT)
    assert move.path_m is None and f.layout.n_levels == 3
    f.fail([2])  # drone 2 has no children at N = 6: a leaf, its slot empties
    move = f.insert(2, from_xy_m=(0.0, 10.0))  # the returning drone takes slot 2 back
    assert move.to_slot == 2
    assert move.path_m == pytest.approx(7.0 + 6.0)
    with pytest.raises(FormationError, match="already"):
        f.insert(2)


def test_rotation_moves_positions_not_the_tree():
    f = Formation(12, 3, 3)
    tree = {d: (f.parent(d), f.children(d), f.heir(d)) for d in f.drones}
    off = f.offsets(rotation_rad=math.pi / 2, centre_m=(10.0, 20.0))
    assert off[0] == pytest.approx((10.0, 20.0))
    assert off[1] == pytest.approx((10.0, 23.0))  # slot 1 at (3, 0) turned to (0, 3)
    assert tree == {d: (f.parent(d), f.children(d), f.heir(d)) for d in f.drones}


def test_longest_link_of_the_papers_setting_exceeds_r_max():
    link = Formation(20, 3, 3).longest_link()
    # Level 1 at 3 m, level 2 at 6 m, 30 degrees apart: sqrt(45 - 36 cos 30deg).
    assert link.length_m == pytest.approx(math.sqrt(45 - 36 * math.cos(math.pi / 6)))
    assert link.length_m > 3.7
    assert Formation(1, 3, 3).longest_link() is None


def test_copy_is_independent():
    f = Formation(10, 3, 3)
    g = f.copy()
    g.fail([0])
    assert f.root == 0 and g.root != 0 and len(f) == 10 and len(g) == 9


def test_bad_counts_are_refused():
    for bad in (0, -3, 2.5, True, "7"):
        with pytest.raises(FormationError):
            Formation(bad, 3, 3)
