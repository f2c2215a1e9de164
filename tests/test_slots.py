"""Slot layout: packing counts, positions, exact parents."""

import math

import numpy as np
import pytest

from missions.locus import FormationError, Packing, SlotLayout, level_size

pytestmark = pytest.mark.unit


def test_paper_packing_for_the_papers_setting():
    # The authors' code produced 11 at level 2 through rounding; the exact rule gives 12.
    assert [level_size(k, 3, 3, "paper") for k in range(6)] == [1, 4, 12, 18, 24, 31]


def test_tight_packing_for_the_papers_setting():
    assert [level_size(k, 3, 3, "tight") for k in range(6)] == [1, 6, 12, 18, 25, 31]


def test_paper_packing_keeps_exact_integers_for_rho_2():
    # 2*pi / asin(1/2) == 12 exactly; the 2020 code lost one slot here too.
    assert level_size(1, 1, 2, Packing.PAPER) == 12
    assert level_size(1, 2, 4, Packing.PAPER) == 12


@pytest.mark.parametrize("packing", list(Packing))
@pytest.mark.parametrize("r_min, r_max", [(3, 3), (1, 2), (3, 4), (1, 4), (2.5, 3.1)])
def test_counts_match_their_definitions(packing, r_min, r_max):
    for k in range(1, 12):
        n = level_size(k, r_min, r_max, packing)
        radius = k * r_max
        if packing is Packing.PAPER:
            step = math.asin(r_min / radius)
            # n steps of the rule's angle fit in a turn, n + 1 do not.
            assert n * step <= 2 * math.pi * (1 + 1e-9)
            assert (n + 1) * step > 2 * math.pi
        else:
            chord = lambda m: 2 * radius * math.sin(math.pi / m)  # noqa: E731
            assert chord(n) >= r_min * (1 - 1e-9)
            assert chord(n + 1) < r_min


def test_geometry_is_checked():
    with pytest.raises(FormationError, match="must not exceed"):
        SlotLayout.build(4, 3)
    for bad in (0, -1, float("nan"), float("inf")):
        with pytest.raises(FormationError):
            SlotLayout.build(bad, 3)
    with pytest.raises(ValueError):
        SlotLayout.build(3, 3, "hexagonal")


def test_slots_are_numbered_level_by_level_in_angle_order():
    lay = SlotLayout.build(3, 3, levels=4)
    assert lay.counts == (1, 4, 12, 18)
    assert lay.level_start == (0, 1, 5, 17, 35)
    assert (lay.x_m[0], lay.y_m[0]) == (0.0, 0.0)
    for k in range(1, 4):
        slots = lay.slots_of_level(k)
        radius = np.hypot(lay.x_m[slots.start:slots.stop], lay.y_m[slots.start:slots.stop])
        np.testing.assert_allclose(radius, 3.0 * k)
        angles = np.mod(np.arctan2(lay.y_m[slots.start:slots.stop],
                                   lay.x_m[slots.start:slots.stop]), 2 * np.pi)
        np.testing.assert_allclose(angles, 2 * np.pi * np.arange(len(slots)) / len(slots),
                                   atol=1e-12)


def _brute_force_parents(lay):
    """Nearest previous-level slot by Euclidean distance, ties (to 1e-9) to the lower index."""
    out = [-1]
    for s in range(1, lay.n_slots):
        k = lay.level[s]
        cands = list(lay.slots_of_level(k - 1))
        d = [lay.distance_m(s, c) for c in cands]
        best = min(d)
        out.append(min(c for c, dist in zip(cands, d) if dist <= best + 1e-9))
    return out


@pytest.mark.parametrize("packing", list(Packing))
@pytest.mark.parametrize("r_min, r_max", [(3, 3), (1, 2), (3, 4), (2, 7)])
def test_parents_are_the_nearest_slot_of_the_previous_level(packing, r_min, r_max):
    lay = SlotLayout.build(r_min, r_max, packing, levels=6)
    assert lay.parent.tolist() == _brute_force_parents(lay)


def test_equidistant_parents_tie_to_the_lower_index():
    # Tight packing, r_min == r_max: level 1 has 6 slots (60 deg), level 2 has 12 (30 deg),
    # so every odd level-2 slot lies exactly between two level-1 slots.
    lay = SlotLayout.build(3, 3, "tight", levels=3)
    first_l1, first_l2 = lay.level_start[1], lay.level_start[2]
    for j in range(12):
        p = int(lay.parent[first_l2 + j]) - first_l1
        if j % 2 == 0:
            assert p == (j // 2) % 6
        else:  # equidistant from j//2 and j//2 + 1 (mod 6): the lower index wins
            assert p == min(j // 2, (j // 2 + 1) % 6)


def test_children_are_in_slot_order_and_inverse_of_parent():
    lay = SlotLayout.build(3, 3, levels=5)
    for s, kids in enumerate(lay.child_slots):
        assert list(kids) == sorted(kids)
        for c in kids:
            assert lay.parent[c] == s
    assert sum(len(k) for k in lay.child_slots) == lay.n_slots - 1


def test_rotation_and_centre_move_slots_rigidly():
    lay = SlotLayout.build(3, 3, levels=4)
    base = lay.positions()
    moved = lay.positions(rotation_rad=0.7, centre_m=(100.0, -50.0))
    np.testing.assert_allclose(moved[0], (100.0, -50.0))
    # Distances are preserved, and the rotation is counter-clockwise.
    from scipy.spatial.distance import pdist

    np.testing.assert_allclose(pdist(base), pdist(moved), atol=1e-9)
    rel = moved - (100.0, -50.0)
    ang = np.arctan2(rel[1:, 1], rel[1:, 0]) - np.arctan2(base[1:, 1], base[1:, 0])
    np.testing.assert_allclose(np.mod(ang, 2 * np.pi), 0.7, atol=1e-9)


def test_a_layout_with_more_levels_extends_one_with_fewer():
    small = SlotLayout.build(2, 3, "tight", levels=3)
    big = small.extended(6)
    n = small.n_slots
    assert big.counts[:3] == small.counts
    np.testing.assert_array_equal(big.parent[:n], small.parent)
    np.testing.assert_array_equal(big.x_m[:n], small.x_m)


def test_explicit_counts_are_checked_against_r_min():
    SlotLayout.from_counts([1, 4, 11, 18], 3, 3)  # the 2020 code's layout is valid
    with pytest.raises(FormationError, match="closer than r_min"):
        SlotLayout.from_counts([1, 7], 3, 3)
    with pytest.raises(FormationError):
        SlotLayout.from_counts([2, 4], 3, 3)
