"""The fast paths of the batch simulator give bit-identical results to the plain ones."""

from __future__ import annotations

import collections
import math
from dataclasses import asdict

import numpy as np
import pytest

from mavlink_sim import batch, kernels
from mavlink_sim.batch import _NEVER, BatchSim, run_trials
from mavlink_sim.experiments.trials import SimConfig, TrialSpec, trial_seed, trial_seeds
from mavlink_sim.failures import FailureModel
from mavlink_sim.plume import (
    PLUME_HALF_WIDTH_M,
    PLUME_LENGTH_M,
    THRESHOLD,
    NormalisedPlume,
    _centreline_max,
    _experiment_field,
    normalised_value_at,
    normalised_value_in_frame,
)
from missions.dynamics import PointMass
from missions.gradient import (
    _CLOSED_FORM_RATIO,
    FitIssue,
    PlaneFit,
    ReadingWindow,
    _fit,
    fit_plane,
)
from missions.mobs import MobsConfig, MobsSurvey
from missions.search import spoke_headings_rad, spoke_waypoints_m


def reference_fit(xy_m, values, collinear_rtol=1e-6, zero_rtol=1e-9):
    """fit_plane as first written (np.mean, element-wise finiteness checks)."""
    xy_m = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    values = np.asarray(values, dtype=float).reshape(-1)
    n = len(values)
    if not (np.all(np.isfinite(xy_m)) and np.all(np.isfinite(values))):
        raise ValueError("positions and values must be finite")
    if n == 0:
        return PlaneFit((math.nan, math.nan), math.nan, (0.0, 0.0), 0, FitIssue.TOO_FEW_READINGS)
    centroid = xy_m.mean(axis=0)
    mean_value = float(values.mean())
    centred = xy_m - centroid
    dv = values - mean_value
    cx, cy = centred[:, 0], centred[:, 1]
    sxx, syy, sxy = float(cx @ cx), float(cy @ cy), float(cx @ cy)
    half_gap = math.hypot((sxx - syy) / 2.0, sxy)
    l_max = (sxx + syy) / 2.0 + half_gap
    det = sxx * syy - sxy * sxy
    l_min = max(det / l_max, 0.0) if l_max > 0 else 0.0
    s_max, s_min = math.sqrt(l_max), math.sqrt(l_min)
    if n >= 3 and s_min > _CLOSED_FORM_RATIO * s_max:
        sxv, syv = float(cx @ dv), float(cy @ dv)
        slope = ((syy * sxv - sxy * syv) / det, (sxx * syv - sxy * sxv) / det)
    else:
        slope, _, _, singular = np.linalg.lstsq(centred, dv, rcond=None)
        s_max = float(singular[0]) if len(singular) else 0.0
        s_min = float(singular[1]) if len(singular) > 1 else 0.0
    resolution_m = n * np.finfo(float).eps * float(np.abs(xy_m).max())
    if n < 3:
        issue = FitIssue.TOO_FEW_READINGS
    elif s_min <= max(collinear_rtol * s_max, resolution_m):
        issue = FitIssue.COLLINEAR
    elif math.hypot(*slope) * s_max / math.sqrt(n) <= zero_rtol * float(np.abs(values).max()):
        issue = FitIssue.ZERO_GRADIENT
    else:
        issue = None
    return PlaneFit((float(centroid[0]), float(centroid[1])), mean_value,
                    (float(slope[0]), float(slope[1])), n, issue)


@pytest.mark.unit
def test_fit_plane_is_bit_identical_to_the_reference():
    rng = np.random.default_rng(5)
    for t in range(3000):
        n = int(rng.integers(0, 45))
        data = (rng.normal(size=(n, 3)) * rng.choice([1, 3, 1e3, 1e-3])
                + rng.normal(size=3) * rng.choice([0, 50, 1e5]))
        if t % 4 == 1 and n:
            data[:, 1] = 2 * data[:, 0] + 1  # collinear
        if t % 4 == 2:
            data[:, 2] = 0.3  # flat
        # Views of a ring buffer's copy, as LoCUS passes them.
        xy, v = data[:, :2], data[:, 2]
        assert repr(fit_plane(xy, v)) == repr(reference_fit(xy, v))


@pytest.mark.unit
def test_reading_window_keeps_the_newest_readings_in_order():
    rng = np.random.default_rng(2)
    cap = 7
    window, kept = ReadingWindow(cap), []
    for _ in range(200):
        m = int(rng.integers(0, 10))
        xy, v = rng.normal(size=(m, 2)), rng.normal(size=m)
        window.add_many(xy, v)
        kept = (kept + [(x, y, z) for (x, y), z in zip(xy.tolist(), v.tolist())])[-cap:]
        assert window._ordered().tolist() == [list(r) for r in kept]
        assert window._ordered().flags.c_contiguous
        if rng.random() < 0.1:
            cap = int(rng.integers(1, 9))
            window.resize(cap)
            kept = kept[-cap:]


@pytest.mark.unit
def test_fit_of_a_window_is_bit_identical_to_the_reference():
    """The survey's fit of its window (three columns centred at once, bounds instead of
    exact maxima where they decide nothing) against the reference."""
    rng = np.random.default_rng(8)
    for t in range(3000):
        n = int(rng.integers(1, 45))
        rows = (rng.normal(size=(n, 3)) * rng.choice([1, 3, 1e3, 1e-3, 1e-7])
                + rng.normal(size=3) * rng.choice([0, 50, 1e5, 1e9]))
        if t % 5 == 1:
            rows[:, 1] = 2 * rows[:, 0] + 1  # collinear
        if t % 5 == 2:
            rows[:, 2] = 0.3  # flat
        if t % 5 == 3:
            rows[:, 2] = rows[0, 2] + 1e-10 * rng.normal(size=n)  # almost flat
        buffer = np.empty((n + 7, 3))  # a window is a slice of its buffer
        buffer[3:3 + n] = rows
        window = buffer[3:3 + n]
        xy, v = window[:, :2], window[:, 2]
        expected = repr(reference_fit(xy, v))
        assert repr(_fit(xy, v, rows=window)) == expected
        assert repr(_fit(xy, v)) == expected


@pytest.mark.unit
def test_reading_window_view_is_its_ordered_copy():
    rng = np.random.default_rng(4)
    window = ReadingWindow(6)
    for _ in range(300):
        m = int(rng.integers(0, 14))
        window.add_many(rng.normal(size=(m, 2)), rng.normal(size=m))
        assert window._view().tolist() == window._ordered().tolist()
        if rng.random() < 0.1:
            window.resize(int(rng.integers(1, 9)))


def reference_normalised(d_m, c_m, perturbed):
    """normalised_value_in_frame as first written: the guarded field on the box's points."""
    inside = (d_m > 0) & (d_m <= PLUME_LENGTH_M) & (np.abs(c_m) <= PLUME_HALF_WIDTH_M)
    out = np.zeros(d_m.shape)
    if inside.any():
        value = _experiment_field(d_m[inside], c_m[inside], perturbed)
        value = np.minimum(value / _centreline_max(perturbed)[1], 1.0)
        out[inside] = np.where(value >= THRESHOLD, value, 0.0)
    return out


@pytest.mark.unit
def test_plume_readings_are_bit_identical_to_the_reference():
    rng = np.random.default_rng(6)
    edges = np.array([0.0, -0.0, 5e-324, 1e-300, 1e-200, PLUME_LENGTH_M,
                      np.nextafter(PLUME_LENGTH_M, 1e3), 1.4, 1.9])
    for t in range(400):
        n = int(rng.integers(1, 40))
        d = rng.uniform(-20, 230, n) if t % 3 else rng.uniform(0, 12, n)
        c = rng.normal(size=n) * rng.choice([0.5, 5, 25])
        if t % 4 == 0:  # boundaries and tiny downwind distances
            d[: min(n, len(edges))] = edges[: min(n, len(edges))]
            c[::3] = rng.choice([PLUME_HALF_WIDTH_M, -PLUME_HALF_WIDTH_M, 0.0, -0.0])
        if t % 7 == 0:  # every point inside the box
            d, c = rng.uniform(0.01, 199, n), rng.uniform(-19, 19, n)
        for perturbed in (False, True):
            expected = reference_normalised(d, c, perturbed)
            assert normalised_value_in_frame(d, c, perturbed).tobytes() == expected.tobytes()
            rel = np.column_stack((d, c))
            assert normalised_value_at(rel, perturbed).tobytes() == expected.tobytes()


@pytest.mark.unit
def test_hop_durations_are_bit_identical_to_the_formula():
    body = PointMass(5.0, 2.5)  # full speed after 10 m
    rng = np.random.default_rng(2)
    for t in range(500):
        d = rng.uniform(0, 20 if t % 2 else 9.9, int(rng.integers(1, 30)))
        expected = np.where(d >= 10.0, d / 5.0 + 5.0 / 2.5, 2.0 * np.sqrt(d / 2.5))
        assert body.duration_s(d).tobytes() == expected.tobytes()
        assert body.longest_duration_s(d) == float(expected.max())
        assert body.longest_duration_s(d, float(d.max())) == float(expected.max())


def reference_spoke_waypoints(centre_m, heading_rad, position, n_points, spacing_m):
    """spoke_waypoints_m as first written."""
    k, j = np.divmod(np.asarray(position, dtype=np.int64) - 1, 2 * n_points)
    r_m = (n_points - np.abs(n_points - 1 - j)) * spacing_m
    heading = spoke_headings_rad(heading_rad, k)
    return np.asarray(centre_m, dtype=float) + np.stack(
        (r_m * np.cos(heading), r_m * np.sin(heading)), axis=-1)


@pytest.mark.unit
def test_spoke_waypoints_are_bit_identical_to_the_reference():
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 60))
        heading = rng.uniform(0, 2 * math.pi, n)
        position = rng.integers(0, 2000, n)
        centre = rng.normal(size=2) * 30
        points, spacing = int(rng.integers(1, 120)), float(rng.choice([1.0, 0.7, 3.0]))
        expected = reference_spoke_waypoints(centre, heading, position, points, spacing)
        got = spoke_waypoints_m(centre, heading, position, points, spacing)
        assert got.tobytes() == expected.tobytes()
        # MoBS's own spoke targets, which keep each drone's spoke direction.
        survey = MobsSurvey(MobsConfig(spoke_points=points, spacing_m=spacing),
                            np.random.default_rng(0), np.arange(n), tuple(centre), heading)
        for step in range(3):
            out = np.empty((n, 2))
            survey._spoke_targets(np.arange(n), position + step, out)
            expected = reference_spoke_waypoints(centre, heading, position + step, points,
                                                 spacing)
            assert out.tobytes() == expected.tobytes()


class _Idle:
    """A formation strategy that commands nothing (the tests set the plans themselves)."""

    independent_drones = False  # the Strategy contract: drivers read it, never probe it

    def start(self, t_s):
        return []

    def handle(self, observation):
        return []


class _PlainSim(BatchSim):
    """The batch simulator without its shortcuts: no clearances, every event looked at,
    every failure candidate drawn with arrays, no switch chains."""

    switch_chains, scalar_paths, few_draws, compiled_paths = False, False, 0, False

    def _push(self, tick, kind, lanes, versions) -> None:
        self._invalidations += 1  # no event is ever known to be valid without a look
        super()._push(tick, kind, lanes, versions)

    def _allocate(self) -> None:
        super()._allocate()
        self._solo = None

    def _next_candidate(self, lanes, tick) -> None:
        self._draw_candidates(lanes, np.full(len(lanes), tick))  # one-drone draws as arrays


@pytest.mark.statistical
def test_simulator_shortcuts_do_not_change_any_record(monkeypatch):
    specs = [TrialSpec("eq", point, k, 4, algorithm, healing, n, plume, p_f, p_p)
             for point, (n, plume, p_f, p_p) in enumerate(
                 ((20, "smooth", 0.0, 0.0), (6, "perturbed", 0.0, 0.0),
                  (10, "smooth", 2e-4, 0.0), (10, "perturbed", 0.0, 3e-2),
                  (20, "smooth", 1e-4, 1e-1)))
             for algorithm, healing in (("locus", "heal"), ("locus", "none"), ("mobs", "-"))
             for k in range(2)]
    config = SimConfig(source_radius_m=40.0)
    fast = [asdict(r) for spec in specs for r in run_trials([spec], config)]
    monkeypatch.setattr(batch, "BatchSim", _PlainSim)
    plain = [asdict(r) for spec in specs for r in run_trials([spec], config)]
    assert repr(fast) == repr(plain)
    assert sum(r["found"] for r in fast) >= len(specs) // 2  # the trials do find maxima


@pytest.mark.unit
@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
def test_switches_made_at_once_leave_every_record_and_stream_as_their_events_do(
        monkeypatch, compiled):
    # In-plume failures: in the plume's box a hop's end switches to a hover rate above 0,
    # out of it to 0.
    specs = [TrialSpec("eq", 0, k, 7, "locus", healing, n, plume, 0.0, p_p)
             for k, (healing, n, plume, p_p) in enumerate(
                 (("heal", 20, "smooth", 1e-1), ("heal", 10, "perturbed", 3e-2),
                  ("freeze", 20, "smooth", 5e-2), ("none", 5, "perturbed", 1e-1),
                  ("heal", 20, "smooth", 1e-3), ("heal", 20, "perturbed", 2e-5)))]
    config = SimConfig(source_radius_m=40.0, max_ticks=60_000)
    run_one, push_chain = BatchSim.run, BatchSim._push_chain
    monkeypatch.setattr(BatchSim, "compiled_paths", compiled)

    def run(at_once: bool):
        monkeypatch.setattr(BatchSim, "switches_at_once", at_once)
        streams, chains = [], []

        def keep_streams(self):
            out = run_one(self)
            streams.append((_next_numbers(self._fail_random), self.fail_ver.tolist()))
            return out

        def counting(self, entries, start=0):
            chains.append(start == 0)  # (a chain queued again: not a new one)
            push_chain(self, entries, start)

        monkeypatch.setattr(BatchSim, "run", keep_streams)
        monkeypatch.setattr(BatchSim, "_push_chain", counting)
        return [asdict(r) for spec in specs for r in run_trials([spec], config)], streams, sum(chains)

    at_once = run(True)
    as_events = run(False)
    assert repr(at_once[0]) == repr(as_events[0])
    assert at_once[1] == as_events[1]  # every lane drew the same numbers, as often
    chains_left, chains = at_once[2], as_events[2]
    assert chains - chains_left >= 100 and chains_left > 0  # made at once often, refused sometimes
    assert sum(r["drones_lost"] for r in at_once[0]) > 0  # failures did happen


@pytest.mark.unit
def test_a_switch_is_made_at_once_only_when_nothing_of_the_trial_can_come_first():
    # The numpy code's switches (the compiled plans' are compared with it below).
    def sim():
        s = BatchSim(SimConfig(max_ticks=10**7))
        s.compiled_paths = False
        trial = s.add_trial(NormalisedPlume((30.0, 0.0)), 3, FailureModel(0.0, 1e-2),
                            np.random.SeedSequence(3))
        s.attach(_Idle(), [trial])
        s._allocate()
        s.hover_p[:] = 0.0
        s.moving[:] = [True, True, False]
        s.fail_tick[:] = [40, 55, _NEVER]  # lanes 0, 1: switches at their hops' ends
        return s

    hop = np.array([0, 1])
    s = sim()
    cursors, versions = s._fail_random._cursor.copy(), s.fail_ver.copy()
    assert s._switch_at_once(hop)
    assert (s._fail_random._cursor[:2] == cursors[:2] + 1).all()  # one number each
    assert s._fail_random._cursor[2] == cursors[2]
    assert (s.fail_ver == versions + [1, 1, 0]).all()
    assert (s.fail_tick[:2] > s.config.max_ticks).all()
    refused = []
    for change in ("lane 2 flies", "lane 2 has a candidate by then",
                   "lane 0 has a candidate by then, hovering",
                   "lane 0 has a candidate at the last switch, hovering"):
        s = sim()
        if change == "lane 2 flies":
            s.moving[2] = True
        elif change == "lane 2 has a candidate by then":
            s.fail_tick[2] = 55  # (at the last switch's tick: it could come first)
        elif change == "lane 0 has a candidate by then, hovering":
            s.hover_p[0] = 0.9  # (its candidate a few ticks after 40, before 55)
        else:  # u = 1 - (its next number) = 0.5 ** 14.5: 15 ticks at a rate of 0.5
            s.hover_p[0] = 0.5
            streams = s._fail_random
            streams.top_up(np.array([0]), 1)
            streams.pool[0, streams.cursor[0]] = 1.0 - 0.5 ** 14.5
        before = (s._fail_random._cursor.copy(), s.fail_ver.copy(), s.fail_tick.copy())
        refused.append(not s._switch_at_once(hop))
        assert all((a == b).all() for a, b in zip(before, (s._fail_random._cursor, s.fail_ver,
                                                            s.fail_tick)))
    assert refused == [True, True, True, True]
    s = sim()
    s.fail_tick[2] = 56  # after the last switch: nothing comes between
    assert s._switch_at_once(hop)
    # A hover rate above 0: the candidate drawn as the switch's event draws it, and queued.
    s = sim()
    s.hover_p[1] = 1e-3
    s._events.clear()
    assert s._switch_at_once(hop)
    assert s.bound[1] == 1e-3 and s.bound_end[1] == _NEVER and not s.switching[1]
    assert 55 < s.fail_tick[1] <= s.config.max_ticks
    queued = [(tick, kind, lanes.tolist(), versions.tolist())
              for tick, kind, _, lanes, versions, _ in s._events]
    assert queued == [(s.fail_tick[1], batch._FAIL, [1], [s.fail_ver[1]])]


@pytest.mark.unit
def test_trial_seeds_are_the_children_of_the_trial_seed():
    for spec in (TrialSpec("exp3", 4, 7, 11, "locus", "heal", 20, "smooth"),
                 TrialSpec("x", 0, 0, 0, "mobs", "-", 1, "perturbed")):
        for made, spawned in zip(trial_seeds(spec), trial_seed(spec).spawn(2)):
            assert made.spawn_key == spawned.spawn_key and made.entropy == spawned.entropy
            assert made.generate_state(8).tolist() == spawned.generate_state(8).tolist()


@pytest.mark.unit
def test_one_drone_failure_draws_match_the_array_ones():
    def sim():
        s = BatchSim(SimConfig(max_ticks=10**7))
        trial = s.add_trial(NormalisedPlume((30.0, 0.0)), 40, FailureModel(1e-3, 1e-2),
                            np.random.SeedSequence(9))
        s.attach(_Idle(), [trial])
        s._allocate()
        rng = np.random.default_rng(1)  # rates from 0 to 1, tiny ones, spans ending anywhere
        s.bound[:] = rng.choice([0.0, 1.0, 1e-300, 1e-12, 0.3, 0.999999], 40)
        s.bound[::3] = rng.random(len(s.bound[::3]))
        s.bound_end[:] = rng.choice([5, 10**6, _NEVER], 40)
        return s

    # One draw in plain floats, the same compiled (draw_one), and with arrays.
    one, compiled, arrays = sim(), sim(), sim()
    one._kernels = None
    assert compiled._kernels is not None
    arrays._few, arrays._kernels = 0, None  # every draw with arrays
    for k in range(600):  # far more draws than a stream's block
        lane = np.array([k % 40])
        tick = int(k // 40 * 37)
        one._next_candidate(lane, tick)
        compiled._next_candidate(lane, tick)
        with np.errstate(over="ignore"):  # a gap beyond any float at a rate of 1e-300
            arrays._draw_candidates(lane, np.full(1, tick))
    for s in (one, compiled):
        for name in ("fail_tick", "fail_ver", "switching"):
            assert getattr(s, name).tobytes() == getattr(arrays, name).tobytes()
        assert [e[:3] for e in s._events] == [e[:3] for e in arrays._events]
        assert all(np.array_equal(a[3], b[3]) and np.array_equal(a[4], b[4])
                   for a, b in zip(s._events, arrays._events))


def _failing_sim(n: int = 40, seed: int = 9) -> BatchSim:
    """A simulator with a trial that can fail, allocated, its lanes' plans set at random
    (hops of every length through and around the plume's box, hovering or not)."""

    s = BatchSim(SimConfig(max_ticks=10**7))
    trial = s.add_trial(NormalisedPlume((30.0, -5.0), 0.0, seed % 2 == 1), n,
                        FailureModel(1e-3, 1e-1), np.random.SeedSequence(seed))
    s.attach(_Idle(), [trial])
    s._allocate()
    rng = np.random.default_rng(seed)
    s.pos[:, :2] = rng.uniform(-50, 280, (n, 2)) * [1, 0.2]
    s.to[:, :2] = s.pos[:, :2] + rng.choice([0.0, 1e-9, 0.5, 3.0, 7.0, 40.0], (n, 1)) * \
        rng.normal(size=(n, 2))
    s.hop_m[:] = np.hypot(*(s.to[:, :2] - s.pos[:, :2]).T)
    s.moving[:] = rng.random(n) < 0.7
    s.t0[:] = rng.integers(0, 1000, n)
    s.t1[:] = s.t0 + rng.integers(0, 400, n)
    s._work_out_clearances(trial)  # of these plans (they touch the box: no shortcut)
    return s


@pytest.mark.unit
def test_one_hop_travel_in_plain_floats_is_the_array_formula():
    body = PointMass(5.0, 2.5)
    rng = np.random.default_rng(3)
    d = np.concatenate([rng.uniform(0, 30, 4000), [0.0, 1e-12, 10.0, 10.0 + 1e-12],
                        rng.uniform(0, 500, 4000)])
    for t in (rng.uniform(-1, 1.2, len(d)) * body.duration_s(d), rng.uniform(-5, 200, len(d))):
        want = body.travelled_m(d, t)
        got = np.array([kernels.hop_travelled_m(a, b, body.max_speed_m_s, body.max_accel_m_s2)
                        for a, b in zip(d.tolist(), t.tolist())])
        assert got.tobytes() == want.tobytes()


@pytest.mark.unit
def test_one_lane_readings_and_plans_are_the_array_ones():
    for seed in (4, 5):
        s = _failing_sim(seed=seed)
        lanes = np.arange(40)
        for tick in (0, 300, 700, 1500):
            want = s._reading(lanes, s._position_at(lanes, np.full(40, tick))[:, :2])
            got = np.array([s._reading_one(lane, tick) for lane in range(40)])
            assert got.tobytes() == want.tobytes()
        assert _count_hits(want) > 3  # some readings in the plume
        arrays, one = _failing_sim(seed=seed), _failing_sim(seed=seed)
        arrays._scalar, arrays._few, arrays._kernels = False, 0, None
        for lane in range(40):
            arrays._replan_failures(np.array([lane]), np.full(1, 50 + lane))
            one._replan_failures(np.array([lane]), 50 + lane)
        for name in ("hover_p", "bound", "bound_end", "fail_tick", "fail_ver", "switching"):
            assert getattr(one, name).tobytes() == getattr(arrays, name).tobytes()
        assert [e[:3] for e in one._events] == [e[:3] for e in arrays._events]


@pytest.mark.unit
def test_one_lane_hops_in_floats_are_the_array_ones():
    # Hops of every length, climbing and descending too (the order the squares are summed
    # in matters only with a vertical leg), from lanes at rest.
    rng = np.random.default_rng(8)
    one, arrays = _failing_sim(seed=4), _failing_sim(seed=4)
    arrays._scalar, arrays._kernels = False, None
    for s in (one, arrays):
        s.moving[:] = False
        s.pos[:, 2] = np.random.default_rng(3).uniform(0, 30, 40)
        s._events.clear()
    for k in range(400):
        lane = int(rng.integers(40))
        target = one.pos[lane] + rng.choice([1e-9, 0.3, 2.0, 9.0, 60.0]) * rng.normal(size=3)
        for s in (one, arrays):
            g = s._groups[0]
            g.clock = 20 * k
            s._fly(g, np.array([lane]), target[None, :], together=True)
            s.moving[lane] = False  # at rest again: the next hop may start from here
    for name in ("to", "hop_m", "t0", "t1", "ver", "hover_p", "bound", "bound_end",
                 "fail_tick", "fail_ver", "switching"):
        assert getattr(one, name).tobytes() == getattr(arrays, name).tobytes(), name
    assert [e[:3] for e in one._events] == [e[:3] for e in arrays._events]
    assert (one._solo.box_clear_m, one._solo.flown_m) == (arrays._solo.box_clear_m,
                                                          arrays._solo.flown_m)


def _count_hits(values: np.ndarray) -> int:
    return int(np.count_nonzero(values))


@pytest.mark.unit
def test_draws_for_a_few_drones_one_by_one_match_the_array_ones():
    # One by one in plain floats, compiled (draw_candidates), and with arrays.
    few, compiled, arrays = _failing_sim(), _failing_sim(), _failing_sim()
    few._kernels = None
    arrays._few, arrays._kernels = 0, None
    rng = np.random.default_rng(2)
    for s in (few, compiled, arrays):
        s.bound[:] = np.random.default_rng(1).choice([0.0, 1.0, 1e-300, 1e-12, 0.3, 0.01], 40)
        s.bound_end[:] = np.random.default_rng(1).choice([5, 900, 10**6, _NEVER], 40)
        s._events.clear()
    for k in range(300):
        lanes = np.sort(rng.choice(40, rng.integers(2, batch._FEW + 1), replace=False))
        tick = np.full(len(lanes), k * 11)
        few._draw_candidates(lanes, tick)
        compiled._draw_candidates(lanes, tick)
        with np.errstate(over="ignore"):
            arrays._draw_candidates(lanes, tick)
    for s in (few, compiled):
        for name in ("fail_tick", "fail_ver", "switching"):
            assert getattr(s, name).tobytes() == getattr(arrays, name).tobytes()
        assert [e[:3] for e in s._events] == [e[:3] for e in arrays._events]


@pytest.mark.unit
def test_failure_fast_paths_do_not_change_a_record(monkeypatch):
    """Switch chains, one-lane failure events and plans, draws one by one: the records of
    trials with in-plume and generic failures are those of the plain array paths."""
    specs = [TrialSpec("eq", point, k, 6, algorithm, healing, n, plume, p_f, p_p)
             for point, (n, plume, p_f, p_p) in enumerate(
                 ((7, "smooth", 0.0, 1e-1), (5, "perturbed", 0.0, 3e-2),
                  (6, "smooth", 1e-4, 1e-2)))
             for algorithm, healing in (("locus", "heal"), ("locus", "none"),
                                        ("spokes-recruit", "heal"), ("sub-swarms", "heal"))
             for k in range(2)]
    config = SimConfig(source_radius_m=30.0, max_ticks=60_000)
    fast = [asdict(r) for spec in specs for r in run_trials([spec], config)]
    monkeypatch.setattr(batch, "BatchSim", _PlainSim)
    plain = [asdict(r) for spec in specs for r in run_trials([spec], config)]
    assert repr(fast) == repr(plain)
    assert sum(r["drones_lost"] for r in fast) > len(specs)  # the trials do lose drones


@pytest.mark.unit
def test_a_lone_survivors_hops_in_floats_are_the_array_ones(monkeypatch):
    """A committed exp4 trial whose lone survivor spirals to the time limit (about 1,900
    hops): the one-lane hops, arrivals and switches in plain floats give its record (the
    distance sums every hop's length) as the array paths do."""
    spec = TrialSpec("exp4", 60, 1, 0, "locus", "heal", 20, "smooth", 0.0, 0.004)
    hops = []
    fly_one = BatchSim._fly_one

    def counting(self, *args):
        hops.append(1)
        return fly_one(self, *args)

    monkeypatch.setattr(BatchSim, "_fly_one", counting)
    (fast,) = run_trials([spec], SimConfig())
    assert fast.end_reason == "time limit" and fast.drones_lost == 19
    n_hops = len(hops)
    assert n_hops > 1_000
    monkeypatch.setattr(BatchSim, "scalar_paths", False)
    monkeypatch.setattr(BatchSim, "compiled_paths", False)
    (arrays,) = run_trials([spec], SimConfig())
    assert len(hops) == n_hops  # the second flight took the array paths
    assert repr(fast) == repr(arrays)


# ---------------------------------------------------------------- compiled kernels


@pytest.mark.unit
def test_numpys_transcendentals_are_the_c_librarys_on_this_machine():
    """The premise of mavlink_sim/kernels.py: numpy's float64 exp, log, log1p and sin give
    the C library's bits (what compiled code calls) over the ranges the simulator uses.
    If this fails, the machine's numpy has its own versions (AVX-512) and the kernels'
    records may differ from the numpy code's in the last bit."""
    rng = np.random.default_rng(11)
    cases = {
        "exp": (np.exp, math.exp, rng.uniform(-745, 5, 200_000)),  # the field's exponent
        "log": (np.log, math.log, np.exp(rng.uniform(-700, 10, 200_000))),  # d, u
        "log1p": (np.log1p, math.log1p, -rng.choice([1.0, 1e-6, 1e-12], 200_000)
                  * rng.random(200_000)),  # -bound
        "sin": (np.sin, math.sin, rng.uniform(0, 4 * PLUME_LENGTH_M, 200_000)),  # the ripple
    }
    for name, (np_fn, c_fn, x) in cases.items():
        got = np_fn(x)
        want = np.array([c_fn(v) for v in x.tolist()])
        assert got.tobytes() == want.tobytes(), name


@pytest.mark.unit
def test_the_compiled_plume_reading_is_numpys():
    peaks = kernels.plume_constants()
    rng = np.random.default_rng(6)
    edges = np.array([0.0, -0.0, 5e-324, 1e-300, 1e-279, 5e-280, 1e-200, PLUME_LENGTH_M,
                      np.nextafter(PLUME_LENGTH_M, 1e3), 1.4, 1.9])
    hits = 0
    for t in range(300):
        n = 40
        d = rng.uniform(-20, 230, n) if t % 3 else rng.uniform(0, 12, n)
        c = rng.normal(size=n) * rng.choice([0.5, 5, 25])
        if t % 4 == 0:
            d[: len(edges)] = edges
            c[::3] = rng.choice([PLUME_HALF_WIDTH_M, -PLUME_HALF_WIDTH_M, 0.0, -0.0])
        for perturbed in (False, True):
            want = normalised_value_at(np.column_stack((d, c)), perturbed)
            got = np.array([kernels.box_reading(a, b, perturbed, peaks[int(perturbed)])
                            for a, b in zip(d.tolist(), c.tolist())])
            assert got.tobytes() == want.tobytes()
            hits += _count_hits(want)
    assert hits > 1000  # most points read the plume


def _plain(x):
    if isinstance(x, batch._SwitchChain):
        return x.entries[x.start:]
    return x.tolist() if isinstance(x, np.ndarray) else x


def _next_numbers(streams, k: int = 64) -> bytes:
    """The next ``k`` numbers of every lane's stream, without drawing them (how a block
    is laid out may differ: a compiled caller tops blocks up early)."""
    out = []
    for row, gen in enumerate(streams._generators):
        twin = np.random.Generator(np.random.PCG64())
        twin.bit_generator.state = gen.bit_generator.state
        rest = streams.pool[row, streams.cursor[row]:]
        out.append(np.concatenate((rest, twin.random(k)))[:k])
    return np.array(out).tobytes()


def _state(s: BatchSim) -> dict:
    names = ("pos", "to", "hop_m", "distance_m", "t0", "t1", "moving", "ver", "hover_p", "bound",
             "bound_end", "fail_tick", "fail_ver", "switching")
    state = {name: getattr(s, name).tobytes() for name in names}
    state["streams"] = _next_numbers(s._fail_random)
    state["events"] = [tuple(_plain(x) for x in e) for e in s._events]
    return state


@pytest.mark.unit
def test_compiled_failure_plans_are_the_numpy_ones():
    for seed in (4, 5):
        compiled, arrays = _failing_sim(seed=seed), _failing_sim(seed=seed)
        assert compiled._kernels is not None
        arrays._kernels = None
        rng = np.random.default_rng(seed)
        inside = rng.random(40) < 0.5  # plans in the plume, near its centreline
        where = compiled.src[inside] + np.column_stack(
            (rng.uniform(0.1, 40, (inside.sum(), 1)), rng.normal(0, 0.3, (inside.sum(), 1))))
        hop = rng.normal(0, 0.5, where.shape) * compiled.moving[inside, None]
        for s in (compiled, arrays):
            s.pos[inside, :2] = where
            s.to[inside, :2] = where + hop
        in_plume = 0
        for k in range(300):  # several blocks of every lane's stream
            lanes = np.sort(rng.choice(40, int(rng.integers(2, 41)), replace=False))
            tick = np.full(len(lanes), 7 * k) if k % 2 else 7 * k
            clear = k % 5 == 0  # a solo trial whose plans are clear of the box: reads 0
            for s in (compiled, arrays):
                s._solo.box_clear_m = 1.0 if clear else -1.0
                s.p_p[lanes[::4]] = 0.0 if k % 3 == 0 else 0.1  # some lanes not fresh
                with np.errstate(over="ignore"):
                    s._replan_failures(lanes, tick)
            in_plume += _count_hits(compiled.hover_p[lanes] > compiled.p_f[lanes])
        assert _state(compiled) == _state(arrays)
        assert in_plume > 1000  # rates from readings in the plume
        assert int(compiled.fail_ver.sum()) > 4000  # the lanes did draw


@pytest.mark.unit
def test_compiled_switches_made_at_once_are_the_numpy_ones():
    # Plans of a trial alone whose hops end in one arrival: hops in the plume's box and
    # upwind of it (a hover rate above 0, or 0), some lanes ending them at one tick, hover
    # candidates after max_ticks, within it, and before a later lane's switch (refused: a
    # chain); other lanes flying, or hovering with candidates before or after the last
    # switch; plans of one lane in plain floats and as arrays.
    rng = np.random.default_rng(12)
    seen: collections.Counter = collections.Counter()
    for case in range(300):
        n = int(rng.integers(1, 9))
        p_p = float(rng.choice([1e-4, 1e-2, 0.2]))
        max_ticks = int(rng.choice([300, 10**6]))
        scalar = bool(rng.random() < 0.5)
        # Some plans of every lane, each flying in the box, whose first switch's hover
        # candidate falls on the last switch's tick (its numbers chosen; the rest drawn
        # past every end): refused, a chain.
        exact = case % 3 == 0 and n > 1
        inside = rng.random(n) < 0.7 if not exact else np.ones(n, dtype=bool)
        to = np.column_stack((np.where(inside, rng.uniform(2, 60, n), rng.uniform(-80, -5, n)),
                              rng.normal(0, 0.5, n), np.full(n, 10.0)))
        frm = to - [3.0, 0.0, 0.0]
        t1 = rng.choice([12, 12, 20, 40], n)
        flying = rng.random(n) < 0.8
        lanes = np.sort(rng.choice(n, int(rng.integers(1, n + 1)), replace=False))
        if exact:
            t1[0], t1[-1], flying[:], lanes = 12, 40, True, np.arange(n)
        others = np.setdiff1d(np.arange(n), lanes)
        other_ticks = rng.choice([11, 25, 45, _NEVER], len(others))  # their candidates
        sims = []
        for compiled in (True, False):
            s = BatchSim(SimConfig(max_ticks=max_ticks))
            s.compiled_paths, s.scalar_paths = compiled, scalar
            trial = s.add_trial(NormalisedPlume((0.0, 0.0)), n, FailureModel(0.0, p_p),
                                np.random.SeedSequence(case))
            s.attach(_Idle(), [trial])
            s._allocate()
            assert (s._kernels is not None) == compiled
            s._events.clear()
            s.pos[:], s.to[:], s.hop_m[:] = frm, to, 3.0
            s.moving[:], s.t0[:], s.t1[:] = flying, 0, t1
            s.fail_tick[others] = other_ticks
            if exact:
                streams = s._fail_random
                streams.top_up(lanes, 2)
                cursor = streams.cursor
                late = np.nextafter(1.0, 0.0)  # (the largest number a draw gives: u = 2**-53)
                streams.pool[lanes, cursor] = streams.pool[lanes, cursor + 1] = late
                hover = s.p_p[0] * s._reading(np.array([0]), to[:1, :2])[0]  # lane 0's
                u = math.exp((40 - 12 - 0.5) * math.log1p(-hover))  # 28 ticks after 12
                streams.pool[0, cursor[0] + 1] = 1.0 - u
            s._at_once = True
            s._replan_failures(lanes, 10)
            sims.append(s)
        assert _state(sims[0]) == _state(sims[1])
        s = sims[0]
        moved = lanes[s.moving[lanes]]
        if exact:
            assert any(e[4] is None for e in s._events)  # refused: a chain
            seen["refused, a candidate at the last switch"] += 1
        elif any(e[4] is None for e in s._events):
            seen["chain"] += 1
        elif len(moved) and (s.bound_end[moved] == _NEVER).all():
            seen["at once, queued" if s._events else "at once"] += 1
    assert min(seen.values()) >= 5 and len(seen) == 4, seen


@pytest.mark.unit
def test_the_packed_lane_state_is_the_simulators_arrays():
    # The packed kernels read row i of a matrix as the array named i-th in kernels.LANE_*.
    s = _failing_sim(n=7)
    for names, matrix in ((kernels.LANE_FLOATS, s._lane_f), (kernels.LANE_INTS, s._lane_i),
                          (kernels.LANE_FLAGS, s._lane_b), (("pos", "to"), s._lane_xyz)):
        assert len(names) == len(matrix)
        for row, name in enumerate(names):
            array = getattr(s, name)
            assert array.base is matrix and array.ctypes.data == matrix[row].ctypes.data, name


@pytest.mark.unit
def test_compiled_first_contacts_are_each_trials_earliest_hit():
    rng = np.random.default_rng(14)
    for _ in range(500):
        n = int(rng.integers(1, 60))
        trial_of = rng.integers(0, 6, 80)
        lanes = rng.choice(80, n, replace=False)
        values = rng.choice([0.0, THRESHOLD, np.nextafter(THRESHOLD, 0), 0.5, np.nan], n)
        ticks = rng.integers(0, 30, n)
        want: dict = {}
        for lane, value, tick in zip(lanes.tolist(), values.tolist(), ticks.tolist()):
            if value >= THRESHOLD:
                t = int(trial_of[lane])
                want[t] = min(want.get(t, tick), tick)
        found = np.empty((2, n), dtype=np.int64)
        k = kernels.first_hits(lanes, values, ticks, trial_of, THRESHOLD, found[0], found[1])
        assert dict(zip(found[0, :k].tolist(), found[1, :k].tolist())) == want
        assert len(set(found[0, :k].tolist())) == k


@pytest.mark.unit
def test_compiled_hops_are_the_numpy_ones():
    # Hops either side of full speed (10 m), climbing and descending, from rest and
    # retargeted in flight, arriving together and one by one.
    # A trial alone (clearances) and one sharing its simulator (every hop's success
    # solved for); some hops to within a few metres of the maximum.
    for solo in (True, False):
        rng = np.random.default_rng(8)
        compiled, arrays = _failing_sim(seed=4), _failing_sim(seed=4)
        arrays._kernels = None
        for s in (compiled, arrays):
            s.pos[:, 2] = np.random.default_rng(3).uniform(0, 30, 40)
            s._events.clear()
            if not solo:
                s._solo = None
        for k in range(300):
            lanes = np.sort(rng.choice(40, int(rng.integers(2, 41)), replace=False))
            step = rng.choice([1e-9, 0.3, 2.0, 9.0, 10.0, 11.0, 60.0], (len(lanes), 1))
            targets = compiled.pos[lanes] + step * rng.normal(size=(len(lanes), 3))
            targets[::5, :2] = compiled.peak[lanes[::5]] + rng.normal(size=(len(targets[::5]), 2))
            for s in (compiled, arrays):
                g = s._groups[0]
                g.clock = 20 * k
                s._fly(g, lanes, targets, together=bool(k % 2))
                if k % 3:
                    s.moving[lanes[::2]] = False  # some at rest, some retargeted in flight
                    s.pos[lanes[::2]] = s.to[lanes[::2]]
        assert _state(compiled) == _state(arrays)
        if solo:
            assert (compiled._solo.box_clear_m, compiled._solo.peak_clear_m) == (
                arrays._solo.box_clear_m, arrays._solo.peak_clear_m)
        successes = sum(1 for e in compiled._events if e[1] == batch._SUCCESS)
        assert successes > 20  # hops that pass near a maximum


@pytest.mark.unit
def test_compiled_kernels_leave_every_record_as_the_numpy_code(monkeypatch):
    """Chunks as the experiments run them (several trials in one simulator: MoBS shares
    one, and no clearances) and trials alone, with in-plume and generic failures: the
    records and every lane's stream with the kernels are those of the numpy code."""
    calls = []
    for name in ("_fly_compiled", "_replan_compiled", "_failure_event_compiled"):
        method = getattr(BatchSim, name)

        def counting(self, *args, _method=method, _name=name):
            calls.append(_name)
            return _method(self, *args)

        monkeypatch.setattr(BatchSim, name, counting)
    chunks = [[TrialSpec("eq", point, k, 7, algorithm, healing, n, plume, p_f, p_p)
               for k in range(trials)]
              for point, (n, plume, p_f, p_p) in enumerate(
                  ((7, "smooth", 0.0, 1e-1), (5, "perturbed", 0.0, 3e-2),
                   (6, "smooth", 1e-4, 1e-2), (8, "perturbed", 0.0, 0.0)))
              for algorithm, healing in (("locus", "heal"), ("locus", "none"), ("mobs", "-"),
                                         ("spokes-recruit", "heal"))
              for trials in (1, 3)]
    config = SimConfig(source_radius_m=30.0, max_ticks=60_000)
    compiled = [repr(run_trials(chunk, config)) for chunk in chunks]
    assert {"_fly_compiled", "_replan_compiled", "_failure_event_compiled"} <= set(calls)
    monkeypatch.setattr(BatchSim, "compiled_paths", False)
    n_calls = len(calls)
    plain = [repr(run_trials(chunk, config)) for chunk in chunks]
    assert len(calls) == n_calls  # the second runs took the numpy paths
    assert compiled == plain


@pytest.mark.unit
def test_compiled_failure_events_are_the_numpy_ones():
    # Candidates due and not, stale ones, switches at a hop's end, thinning on hops through
    # the plume (accepted and rejected), several draws of every lane's stream block.
    for seed in (4, 5):
        compiled, arrays = _failing_sim(seed=seed), _failing_sim(seed=seed)
        arrays._kernels = None
        rng = np.random.default_rng(seed)
        inside = rng.random(40) < 0.6
        where = compiled.src[inside] + np.column_stack(
            (rng.uniform(0.1, 40, inside.sum()), rng.normal(0, 0.3, inside.sum())))
        hop = rng.normal(0, 3.0, where.shape)
        for s in (compiled, arrays):
            s.pos[inside, :2] = where
            s.to[inside, :2] = where + hop
            s.hop_m[:] = np.linalg.norm(s.to - s.pos, axis=1)
            s._events.clear()
        outcomes = collections.Counter()
        for k in range(400):
            tick = 10 * k
            lanes = np.sort(rng.choice(40, int(rng.integers(2, 41)), replace=False))
            due = rng.random(len(lanes)) < 0.7
            switching = rng.random(len(lanes)) < 0.3
            stale = rng.random(len(lanes)) < 0.1
            for s in (compiled, arrays):
                s.alive[:], s.active[:] = True, True
                s.moving[:] = inside  # the drones in the plume fly their hops
                s.t0[:] = tick - 40
                s.t1[:] = tick + 40
                s.fail_tick[lanes[due]] = tick
                s.fail_tick[lanes[~due]] = tick + 5
                s.switching[lanes] = switching
                s.bound[lanes] = np.where(inside[lanes], s.q[lanes], s.hover_p[lanes])
                s.bound_end[lanes] = np.where(inside[lanes], s.t1[lanes], _NEVER)
                versions = s.fail_ver[lanes] - stale
                s._events.clear()
                s._failure_event(tick, lanes, versions)
            lost = ~compiled.alive
            outcomes["lost"] += int(lost.sum())
            outcomes["queued"] += len(compiled._events)
            assert _state(compiled) == _state(arrays), k
        assert outcomes["lost"] > 100 and outcomes["queued"] > 1000  # both happen
