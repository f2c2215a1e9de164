"""Compiled kernels of the batch simulator's hot paths (numba).

Theory of operation
-------------------
The batch simulator's cost is not arithmetic but the fixed cost of numpy calls on arrays
of 1-20 elements: a failure plan for a formation's hop is some 40 of them. Each kernel here
does the work of one such stretch of :mod:`mavlink_sim.batch` in one compiled call, on the
simulator's own arrays (in place), and must leave every bit as the numpy code does:

* the same operations in the same order on the same numbers: ``+ - * /``, ``sqrt``,
  ``floor`` and comparisons are correctly rounded either way; ``x**2`` is ``x * x``
  (what numpy's ``**2`` computes); constants numpy folds from Python scalars
  (``_Q / (2 * np.pi * _K)``) are folded the same way, in Python, and passed in;
* ``exp``, ``log``, ``log1p`` and ``sin`` are the C library's here (numba calls it), and
  numpy's float64 loops gave the same bits as the C library's on this machine (AVX2, no
  AVX-512; numpy 2.4.6; millions of arguments over the ranges the simulator uses,
  ``tests/test_speed_equivalence.py``). On a machine where numpy uses its own SIMD
  versions (AVX-512) the two can differ in the last bit, as numpy's own results differ
  between such machines;
* no fast-math: numba does not fuse ``a * b + c`` into one rounding unless asked.

Only the strategy-free parts of the simulator are compiled: the strategies in
``missions/`` stay the Python code that flies live. ``BatchSim.compiled_paths = False``
runs the numpy code instead (the tests compare the two).

The kernels are compiled on first use and cached beside this file (numba's ``cache``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mavlink_sim.plume import (
    _H,
    _K,
    _METRES_PER_SCALED_UNIT,
    _Q,
    _U,
    PLUME_HALF_WIDTH_M,
    PLUME_LENGTH_M,
    THRESHOLD,
    _centreline_max,
)

__all__ = [
    "box_reading",
    "by_arrival_tick",
    "draw_candidates",
    "draw_one",
    "failure_event",
    "failure_event_packed",
    "first_hits",
    "fly_hops",
    "fly_hops_packed",
    "hop_travelled_m",
    "plan_failures",
    "plan_failures_packed",
    "plume_constants",
    "readings",
    "soon_candidates",
    "stop_hops",
]

# Python-folded constants, as the numpy code's expressions fold them.
_AMPLITUDE = _Q / (2 * np.pi * _K)  # _in_box_field's and _gaussian's q / (2 pi k)
_H_SQ = _H**2
_FOUR_K = 4 * _K

_options = {"cache": True, "error_model": "numpy", "nogil": True}

# The simulator's per-lane state as the packed kernels take it (BatchSim._allocate): rows
# of one float, one int and one flag matrix, and the positions (pos, to) of a 2 x n x 3 one.
LANE_FLOATS = ("hop_m", "distance_m", "p_f", "p_p", "q", "bound", "hover_p")
LANE_INTS = ("t0", "t1", "ver", "bound_end", "fail_ver", "fail_tick")
LANE_FLAGS = ("moving", "alive", "active", "perturbed", "switching")
_HOP_M, _DISTANCE_M, _P_F, _P_P, _Q, _BOUND, _HOVER_P = range(len(LANE_FLOATS))
_T0, _T1, _VER, _BOUND_END, _FAIL_VER, _FAIL_TICK = range(len(LANE_INTS))
_MOVING, _ALIVE, _ACTIVE, _PERTURBED, _SWITCHING = range(len(LANE_FLAGS))


def plume_constants() -> np.ndarray:
    """``[maximum of the smooth field, maximum of the perturbed field]`` (the divisors of
    ``_normalised_in_box``), for the kernels."""
    return np.array([_centreline_max(False)[1], _centreline_max(True)[1]])


@njit(**_options)
def box_reading(dx: float, dy: float, perturbed: bool, peak: float) -> float:
    """``normalised_value_at`` of one plume-frame offset ``(dx, dy)`` (metres downwind and
    crosswind of the source; ``peak``: the field's maximum, from :func:`plume_constants`):
    0 outside the plume's box, else ``_normalised_in_box`` of the point."""
    if not (dx > 0 and dx <= PLUME_LENGTH_M and abs(dy) <= PLUME_HALF_WIDTH_M):
        return 0.0
    d = dx / _METRES_PER_SCALED_UNIT
    c = dy / _METRES_PER_SCALED_UNIT
    # _in_box_field's formula; its guards (_gaussian: a tiny d, where numpy takes them)
    # give the same value at every d > 0, and 0 where d underflows to 0.
    if d > 0:
        value = _AMPLITUDE * math.exp(-math.log(d) - _U * (c * c + _H_SQ) / (_FOUR_K * d))
    else:
        value = 0.0
    if perturbed:  # _rippled, on the metres
        value = value * (0.8 + 0.2 * math.sin(4 * dx))
    value = min(value / peak, 1.0)
    return value if value >= THRESHOLD else 0.0


@njit(**_options)
def _replan(lanes, ticks, box_clear, moving, pos, to, src, perturbed, p_f, p_p, q, t1,
            hover_p, bound, bound_end, fail_ver, switching, fail_tick, pool, cursor, peaks,
            never, out):
    """``BatchSim._replan_failures`` of several lanes (windless), up to the queueing of
    their candidates: the fresh lanes' rates (reading where each plan ends, hover rate,
    hop bound) and each one's next candidate drawn from its stream (``pool``/``cursor``:
    :class:`~missions.streams.DroneStreams`' blocks; each fresh lane's holds a number).

    ``ticks``: one tick per lane; ``box_clear``: every plan is clear of the plume's box
    (a solo trial's clearance), so every reading is 0. Writes the fresh lanes, in order,
    to ``out`` and returns their number."""
    n = 0
    for i in range(len(lanes)):
        lane = lanes[i]
        if not (p_p[lane] > 0 or fail_ver[lane] == 0):
            continue
        out[n] = lane
        n += 1
        ax = pos[lane, 0]
        ay = pos[lane, 1]
        if moving[lane]:
            bx = to[lane, 0]
            by = to[lane, 1]
        else:
            bx = ax
            by = ay
        sx = src[lane, 0]
        sy = src[lane, 1]
        if box_clear:
            r = 0.0
        else:
            r = box_reading(bx - sx, by - sy, perturbed[lane], peaks[1] if perturbed[lane] else peaks[0])
        hp = 1.0 - (1.0 - p_f[lane]) * (1.0 - p_p[lane] * r)
        hover_p[lane] = hp
        if moving[lane]:  # _plan_near_plume
            a0 = ax - sx
            a1 = ay - sy
            b0 = bx - sx
            b1 = by - sy
            far = ((a0 <= 0 and b0 <= 0) or (a0 > PLUME_LENGTH_M and b0 > PLUME_LENGTH_M)
                   or (a1 > PLUME_HALF_WIDTH_M and b1 > PLUME_HALF_WIDTH_M)
                   or (a1 < -PLUME_HALF_WIDTH_M and b1 < -PLUME_HALF_WIDTH_M))
            b = p_f[lane] if far else q[lane]
            end = t1[lane]
        else:
            b = hp
            end = never
        bound[lane] = b
        bound_end[lane] = end
        _draw(lane, ticks[i], b, end, fail_ver, switching, fail_tick, pool, cursor, never)
    return n


@njit(**_options)
def fly_hops(lanes, target, ticks, pos, to, hop_m, t0, moving, ver, t1, set_t1, peak, radius,
             max_speed, max_accel, tick_s, eps, d_out, at_out, versions_out):
    """``BatchSim._fly``'s new hops of several lanes at rest or retargeted (their stops
    made): each hop's length (``d_out``) and arrival tick (``at_out``: the first tick at or
    after :meth:`~missions.dynamics.PointMass.duration_s`), the lanes' plans set (``to``,
    ``hop_m``, ``t0``, ``moving``, ``ver`` and, with ``set_t1``, ``t1``) and their new
    versions (``versions_out``). ``ticks``: each lane's tick now.

    Returns ``(longest hop, last arrival tick, near)``, ``near`` False when no hop can come
    within ``radius`` of its lane's maximum (``_predict_success``'s first test)."""
    d_full = max_speed * max_speed / max_accel
    v_over_a = max_speed / max_accel
    longest = -np.inf
    last = np.int64(-1)
    near = False
    for i in range(len(lanes)):
        lane = lanes[i]
        fx = pos[lane, 0]
        fy = pos[lane, 1]
        dx = target[i, 0] - fx
        dy = target[i, 1] - fy
        dz = target[i, 2] - pos[lane, 2]
        d = math.sqrt((dx * dx + dy * dy) + dz * dz)  # numpy's add.reduce of the squares
        if d >= d_full:
            duration = d / max_speed + v_over_a
        else:
            duration = 2.0 * math.sqrt(d / max_accel)
        tick = ticks[i]
        at = tick + np.int64(np.ceil(duration / tick_s - eps))
        d_out[i] = d
        at_out[i] = at
        if d > longest or i == 0:
            longest = d
        if at > last:
            last = at
        to[lane, 0] = target[i, 0]
        to[lane, 1] = target[i, 1]
        to[lane, 2] = target[i, 2]
        hop_m[lane] = d
        t0[lane] = tick
        moving[lane] = True
        version = ver[lane] + 1
        ver[lane] = version
        versions_out[i] = version
        if set_t1:
            t1[lane] = at
        px = fx - peak[lane, 0]
        py = fy - peak[lane, 1]
        reach = d + radius
        if not (px * px + py * py > reach * reach):
            near = True
    return longest, last, near


@njit(**_options)
def readings(lanes, xy, src, perturbed, peaks, out):
    """``BatchSim._reading`` (windless): each lane's normalised reading at its row of
    ``xy`` (world metres), into ``out``."""
    for i in range(len(lanes)):
        lane = lanes[i]
        flag = perturbed[lane]
        out[i] = box_reading(xy[i, 0] - src[lane, 0], xy[i, 1] - src[lane, 1], flag,
                             peaks[1] if flag else peaks[0])


@njit(**_options)
def draw_candidates(lanes, ticks, bound, bound_end, fail_ver, switching, fail_tick, pool,
                    cursor, never, out):
    """``BatchSim._draw_candidates``' draws for several lanes at their current rates
    (``bound``; every lane's stream block holding a number: else, touching nothing,
    returns ``-k`` after writing to ``out`` the ``k`` lanes to refill). Returns 0."""
    block = pool.shape[1]
    spent = 0
    for i in range(len(lanes)):
        if cursor[lanes[i]] >= block:
            out[spent] = lanes[i]
            spent += 1
    if spent:
        return -spent
    for i in range(len(lanes)):
        lane = lanes[i]
        _draw(lane, ticks[i], bound[lane], bound_end[lane], fail_ver, switching, fail_tick,
              pool, cursor, never)
    return 0


@njit(**_options)
def _draw(lane, tick, b, end, fail_ver, switching, fail_tick, pool, cursor, never):
    """One lane's next candidate from ``tick`` at the rate ``b`` until ``end``, as the
    vector code of ``_draw_candidates`` draws it (u in (0, 1], geometric gaps)."""
    u = 1.0 - pool[lane, cursor[lane]]
    cursor[lane] += 1
    gaps = np.floor(np.log(u) / np.log1p(-b)) + 1.0
    if not (np.isfinite(gaps) and b > 0):
        gaps = float(never)
    left = float(never - tick)
    at = tick + np.int64(gaps if gaps < left else left)
    fail_ver[lane] += 1
    switching[lane] = at > end
    fail_tick[lane] = at if at < end else end


@njit(**_options)
def hop_travelled_m(d, t, max_speed, max_accel):
    """``PointMass.travelled_m(d, t)`` of one hop: the same operations in plain floats
    (``x**2`` as ``x * x``, which numpy's ``**2`` computes). Also called from Python
    (``BatchSim._reading_one``)."""
    v = max_speed
    a = max_accel
    if d >= v * v / a:
        total = d / v + v / a
    else:
        total = 2.0 * math.sqrt(d / a)
    t = min(max(t, 0.0), total)
    t_acc = min(v / a, total / 2.0)
    if t < t_acc:
        return 0.5 * a * (t * t)
    if t <= total - t_acc:
        return 0.5 * a * (t_acc * t_acc) + a * t_acc * (t - t_acc)
    return d - 0.5 * a * ((total - t) * (total - t))


@njit(**_options)
def stop_hops(lanes, ticks, moving, t0, hop_m, pos, to, distance_m, max_speed, max_accel,
              tick_s):
    """``BatchSim._stop``: the hops of the moving ``lanes`` cut short at their ``ticks``,
    each drone left where it is then (``_along_hops``) and the distance flown counted."""
    for i in range(len(lanes)):
        lane = lanes[i]
        if not moving[lane]:
            continue
        d = hop_m[lane]
        flown = hop_travelled_m(d, (ticks[i] - t0[lane]) * tick_s, max_speed, max_accel)
        frac = flown / d if d > 0 else 1.0
        for axis in range(3):
            start = pos[lane, axis]
            pos[lane, axis] = start + frac * (to[lane, axis] - start)
        distance_m[lane] += flown


@njit(**_options)
def first_hits(lanes, values, ticks, trial_of, threshold, trials_out, ticks_out):
    """``BatchSim._note_contact``'s search: each trial's earliest tick (``ticks``, one per
    lane) among the readings ``values`` of ``lanes`` at or above ``threshold``. Writes the
    trials, in the order first seen, to ``trials_out`` and their ticks to ``ticks_out``;
    returns their number."""
    k = 0
    for i in range(len(lanes)):
        if not values[i] >= threshold:
            continue
        trial = trial_of[lanes[i]]
        tick = ticks[i]
        for j in range(k + 1):
            if j == k:  # a trial not seen yet
                trials_out[k] = trial
                ticks_out[k] = tick
                k += 1
                break
            if trials_out[j] == trial:
                if tick < ticks_out[j]:
                    ticks_out[j] = tick
                break
    return k


@njit(**_options)
def _candidate_valid(lane, version, alive, active, fail_ver):
    """Is the failure candidate of ``version`` still the lane's, the lane live and active?"""
    return alive[lane] and active[lane] and fail_ver[lane] == version


@njit(**_options)
def failure_event(tick, lanes, versions, alive, active, fail_ver, fail_tick, switching, bound,
                  bound_end, hover_p, p_f, p_p, moving, t0, hop_m, pos, to, src, perturbed,
                  peaks, pool, cursor, never, max_speed, max_accel, tick_s, out):
    """``BatchSim._failure_event`` of several lanes at ``tick``, up to its queueing and
    losses: the valid lanes not due (their candidates queued again by the caller), the
    due lanes whose hop ended (hover rate now, next candidate drawn), the candidates
    thinned at the reading where each drone is (rejected: redrawn; accepted: lost).

    ``out`` (at least 4 x ``len(lanes)``) receives the four groups, in lane order, at
    offsets 0, n, 2n and 3n: not due, switched, rejected, accepted; returns their sizes.
    When a lane that may draw has fewer than the two numbers it may need left in its
    stream block, it touches nothing and returns ``(-k, 0, 0, 0)`` after writing the
    ``k`` such lanes to ``out`` (the caller tops them up and calls again)."""
    n = len(lanes)
    block = pool.shape[1]
    short = 0
    for i in range(n):
        lane = lanes[i]
        if not _candidate_valid(lane, versions[i], alive, active, fail_ver):
            continue
        if fail_tick[lane] != tick:
            continue
        may_draw = switching[lane] or (bound_end[lane] != never and bound[lane] > p_f[lane])
        if may_draw and block - cursor[lane] < 2:
            out[short] = lane
            short += 1
    if short:
        return -short, 0, 0, 0
    k_wait = 0
    k_switch = 0
    k_reject = 0
    k_accept = 0
    for i in range(n):
        lane = lanes[i]
        if not _candidate_valid(lane, versions[i], alive, active, fail_ver):
            continue
        if fail_tick[lane] != tick:
            out[k_wait] = lane
            k_wait += 1
            continue
        if switching[lane]:  # the hop ended without a candidate: hover rate now
            bound[lane] = hover_p[lane]
            bound_end[lane] = never
            _draw(lane, tick, bound[lane], never, fail_ver, switching, fail_tick, pool, cursor,
                  never)
            out[n + k_switch] = lane
            k_switch += 1
            continue
        b = bound[lane]
        accept = True
        if bound_end[lane] != never and b > p_f[lane]:  # a bound: thin it
            x = pos[lane, 0]
            y = pos[lane, 1]
            if moving[lane]:  # _position_at: on the hop
                d = hop_m[lane]
                flown = hop_travelled_m(d, (tick - t0[lane]) * tick_s, max_speed, max_accel)
                frac = flown / d if d > 0 else 1.0
                x = x + frac * (to[lane, 0] - x)
                y = y + frac * (to[lane, 1] - y)
            flag = perturbed[lane]
            r = box_reading(x - src[lane, 0], y - src[lane, 1], flag,
                            peaks[1] if flag else peaks[0])
            p = 1.0 - (1.0 - p_f[lane]) * (1.0 - p_p[lane] * r)
            u = pool[lane, cursor[lane]]
            cursor[lane] += 1
            accept = u * b < p
        if accept:
            out[3 * n + k_accept] = lane
            k_accept += 1
        else:
            _draw(lane, tick, b, bound_end[lane], fail_ver, switching, fail_tick, pool, cursor,
                  never)
            out[2 * n + k_reject] = lane
            k_reject += 1
    return k_wait, k_switch, k_reject, k_accept


@njit(**_options)
def draw_one(lane, tick, bound, bound_end, fail_ver, switching, fail_tick, pool, cursor, never):
    """``BatchSim._candidate_one``: one lane's next candidate from ``tick``; returns its
    tick, or -1 (touching nothing) when the lane's stream block is spent."""
    if cursor[lane] >= pool.shape[1]:
        return -1
    _draw(lane, tick, bound[lane], bound_end[lane], fail_ver, switching, fail_tick, pool,
          cursor, never)
    return fail_tick[lane]


@njit(**_options)
def _switch_steps(lanes, n, last, hover_p, bound, bound_end, fail_ver, switching, fail_tick,
                  pool, cursor, never, max_ticks, step_lanes, step_ver, step_ticks, starts):
    """``BatchSim._switch_at_once`` of ``lanes[:n]`` after its look at the other lanes
    (each lane's stream block holding a number): each lane's switch to its hover rate at
    its tick (``fail_tick``, the last of them ``last``), its number and candidate drawn as
    :func:`_draw` draws them, made only if no candidate comes by ``last``. Then the events
    of the chain's steps (one per switch tick, in tick order: the lanes with a candidate
    within ``max_ticks``, in their order, at the earliest of them) go to ``step_lanes``
    (which may be ``lanes`` itself: the lanes are read first), ``step_ver`` (their
    versions), ``step_ticks`` and ``starts`` (each event's first lane, the last event's end
    after it). Returns the number of events, or -1, touching nothing, when a candidate
    comes by ``last``."""
    at = np.empty(n, dtype=np.int64)
    ticks = np.empty(n, dtype=np.int64)
    for i in range(n):
        lane = lanes[i]
        tick = fail_tick[lane]
        ticks[i] = tick
        b = hover_p[lane]
        u = 1.0 - pool[lane, cursor[lane]]
        gaps = np.floor(np.log(u) / np.log1p(-b)) + 1.0
        if not (np.isfinite(gaps) and b > 0):
            gaps = float(never)
        left = float(never - tick)
        at[i] = tick + np.int64(gaps if gaps < left else left)
        if at[i] <= last:
            return -1  # a loss could come before a later switch: the chain
    order = np.argsort(ticks, kind="mergesort")
    sorted_lanes = np.empty(n, dtype=np.int64)
    for j in range(n):
        sorted_lanes[j] = lanes[order[j]]
    steps = 0
    k = 0
    starts[0] = 0
    for j in range(n):
        i = order[j]
        lane = sorted_lanes[j]
        if j == 0 or ticks[i] != ticks[order[j - 1]]:  # a new step
            if k > starts[steps]:
                steps += 1
            starts[steps] = k
        cursor[lane] += 1
        bound[lane] = hover_p[lane]
        bound_end[lane] = never
        fail_ver[lane] += 1
        switching[lane] = at[i] > never
        fail_tick[lane] = at[i] if at[i] < never else never
        if fail_tick[lane] <= max_ticks:
            if k == starts[steps] or fail_tick[lane] < step_ticks[steps]:
                step_ticks[steps] = fail_tick[lane]
            step_lanes[k] = lane
            step_ver[k] = fail_ver[lane]
            k += 1
    if k > starts[steps]:
        steps += 1
    starts[steps] = k
    return steps


# plan_failures' outcomes: what the caller queues
PLAN_NOTHING, PLAN_EVENT, PLAN_CHAIN, PLAN_AT_ONCE = 0, 1, 2, 3


@njit(**_options)
def plan_failures(lanes, ticks, box_clear, moving, pos, to, src, perturbed, p_f, p_p, q, t1,
                  hover_p, bound, bound_end, fail_ver, switching, fail_tick, pool, cursor,
                  peaks, never, max_ticks, chains, at_once, alive, active, all_live,
                  out_lanes, out_ver, out_ticks, starts):
    """``BatchSim._replan_compiled`` whole: :func:`_replan`, then the fresh lanes'
    candidates queued as ``_queue_drawn`` and ``_queue_candidates`` queue them, their
    switches made at once as ``_switch_at_once`` makes them (``at_once``: the plan may;
    ``chains``: switch chains are on; ``all_live``: every lane of the simulator is live and
    active). Returns ``(outcome, k)``:

    * ``PLAN_NOTHING``: nothing to queue;
    * ``PLAN_EVENT``: one failure event at ``out_ticks[0]`` of ``out_lanes[:k]``, versions
      ``out_ver[:k]``;
    * ``PLAN_CHAIN``: a switch chain of ``(out_ticks[i], out_lanes[i], out_ver[i])``,
      ``i < k``, sorted by tick;
    * ``PLAN_AT_ONCE``: the switches made, ``k`` events as :func:`_switch_steps` gives them
      (``out_lanes``, ``out_ver``, ``out_ticks``, ``starts``);
    * ``(-1, k)``, touching nothing: the ``k`` fresh lanes in ``out_lanes`` have fewer than
      the two numbers they may draw left in their stream blocks (the caller tops them up
      and calls again)."""
    block = pool.shape[1]
    short = 0
    for i in range(len(lanes)):
        lane = lanes[i]
        if (p_p[lane] > 0 or fail_ver[lane] == 0) and block - cursor[lane] < 2:
            out_lanes[short] = lane
            short += 1
    if short:
        return -1, short
    n = _replan(lanes, ticks, box_clear, moving, pos, to, src, perturbed, p_f, p_p, q, t1,
                hover_p, bound, bound_end, fail_ver, switching, fail_tick, pool, cursor, peaks,
                never, out_lanes)
    if n == 0:
        return PLAN_NOTHING, 0
    # _queue_candidates: the lanes with a candidate within max_ticks, in order
    k, all_switching, first, last = _soon(out_lanes, n, fail_tick, switching, max_ticks,
                                          out_lanes)
    if k == 0:
        return PLAN_NOTHING, 0
    # A chain (several lanes, all switches) or, from _queue_drawn, one fresh lane's switch:
    # made at once if nothing else of the trial can come first (_switch_at_once).
    chain = chains and k > 1 and all_switching
    if chain or (n == 1 and switching[out_lanes[0]]):
        if at_once and _others_quiet(out_lanes, k, last, alive, active, moving, fail_tick,
                                     all_live):
            steps = _switch_steps(out_lanes, k, last, hover_p, bound, bound_end, fail_ver,
                                  switching, fail_tick, pool, cursor, never, max_ticks,
                                  out_lanes, out_ver, out_ticks, starts)
            if steps >= 0:
                return PLAN_AT_ONCE, steps
        if chain:
            ticks_k = np.empty(k, dtype=np.int64)
            lanes_k = out_lanes[:k].copy()
            for i in range(k):
                ticks_k[i] = fail_tick[lanes_k[i]]
            order = np.argsort(ticks_k, kind="mergesort")
            for j in range(k):
                lane = lanes_k[order[j]]
                out_lanes[j] = lane
                out_ticks[j] = ticks_k[order[j]]
                out_ver[j] = fail_ver[lane]
            return PLAN_CHAIN, k
    for i in range(k):
        out_ver[i] = fail_ver[out_lanes[i]]
    out_ticks[0] = first
    return PLAN_EVENT, k


@njit(**_options)
def _others_quiet(lanes, k, last, alive, active, moving, fail_tick, all_live):
    """``_switch_at_once``'s look at the other lanes: no live lane of the simulator but
    ``lanes[:k]`` is flying or has a candidate due by ``last``."""
    n_sim = len(alive)
    if all_live and k == n_sim:
        return True
    for other in range(n_sim):
        if not (alive[other] and active[other]):
            continue
        mine = False
        for i in range(k):
            if lanes[i] == other:
                mine = True
                break
        if mine:
            continue
        if moving[other] or fail_tick[other] <= last:
            return False
    return True


@njit(**_options)
def fly_hops_packed(lanes, target, ticks, xyz, lf, li, lb, set_t1, peak, radius, max_speed,
                    max_accel, tick_s, eps, d_out, at_out, versions_out):
    """:func:`fly_hops` on the packed lane state (one argument a matrix: cheaper calls)."""
    return fly_hops(lanes, target, ticks, xyz[0], xyz[1], lf[_HOP_M], li[_T0], lb[_MOVING],
                    li[_VER], li[_T1], set_t1, peak, radius, max_speed, max_accel, tick_s, eps,
                    d_out, at_out, versions_out)


@njit(**_options)
def failure_event_packed(tick, lanes, versions, xyz, lf, li, lb, src, peaks, pool, cursor,
                         never, max_speed, max_accel, tick_s, out):
    """:func:`failure_event` on the packed lane state."""
    return failure_event(tick, lanes, versions, lb[_ALIVE], lb[_ACTIVE], li[_FAIL_VER],
                         li[_FAIL_TICK], lb[_SWITCHING], lf[_BOUND], li[_BOUND_END],
                         lf[_HOVER_P], lf[_P_F], lf[_P_P], lb[_MOVING], li[_T0], lf[_HOP_M],
                         xyz[0], xyz[1], src, lb[_PERTURBED], peaks, pool, cursor, never,
                         max_speed, max_accel, tick_s, out)


@njit(**_options)
def plan_failures_packed(lanes, ticks, box_clear, xyz, lf, li, lb, src, peaks, pool, cursor,
                         never, max_ticks, chains, at_once, all_live, out, starts):
    """:func:`plan_failures` on the packed lane state (``out``: its three outputs' rows)."""
    return plan_failures(lanes, ticks, box_clear, lb[_MOVING], xyz[0], xyz[1], src,
                         lb[_PERTURBED], lf[_P_F], lf[_P_P], lf[_Q], li[_T1], lf[_HOVER_P],
                         lf[_BOUND], li[_BOUND_END], li[_FAIL_VER], lb[_SWITCHING],
                         li[_FAIL_TICK], pool, cursor, peaks, never, max_ticks, chains,
                         at_once, lb[_ALIVE], lb[_ACTIVE], all_live, out[0], out[1], out[2],
                         starts)


@njit(**_options)
def soon_candidates(lanes, fail_tick, switching, max_ticks, out):
    """``BatchSim._queue_candidates``' first steps: the lanes whose candidate comes within
    ``max_ticks``, in order, into ``out``. Returns ``(their number, whether every one of
    them is a switch, the earliest candidate's tick)``."""
    k, all_switching, first, _ = _soon(lanes, len(lanes), fail_tick, switching, max_ticks,
                                       out)
    return k, all_switching, first


@njit(**_options)
def _soon(lanes, n, fail_tick, switching, max_ticks, out):
    """:func:`soon_candidates` of ``lanes[:n]`` (``out`` may be ``lanes``: each lane is
    written at or before where it was read), also returning the latest candidate's tick."""
    k = 0
    all_switching = True
    first = np.int64(-1)
    last = np.int64(-1)
    for i in range(n):
        lane = lanes[i]
        at = fail_tick[lane]
        if at <= max_ticks:
            out[k] = lane
            k += 1
            if not switching[lane]:
                all_switching = False
            if first < 0 or at < first:
                first = at
            if at > last:
                last = at
    return k, all_switching, first, last


@njit(**_options)
def by_arrival_tick(lanes, at, versions, lanes_out, versions_out, ticks_out, bounds_out):
    """``BatchSim._fly``'s arrival events of drones flying on their own: the lanes and
    versions ordered by arrival tick (a stable sort: lanes of one tick in their order),
    into ``lanes_out`` and ``versions_out``; each tick's run: its tick into ``ticks_out``,
    its start into ``bounds_out`` (the end of the last run after it). Returns the number
    of runs."""
    n = len(lanes)
    order = np.argsort(at, kind="mergesort")
    runs = 0
    for i in range(n):
        k = order[i]
        lanes_out[i] = lanes[k]
        versions_out[i] = versions[k]
        if i == 0 or at[k] != ticks_out[runs - 1]:
            ticks_out[runs] = at[k]
            bounds_out[runs] = i
            runs += 1
    bounds_out[runs] = n
    return runs
