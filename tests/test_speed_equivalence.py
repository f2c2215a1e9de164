"""The fast paths of the batch simulator give bit-identical results to the plain ones."""

from __future__ import annotations

import math

import numpy as np

from missions.gradient import _CLOSED_FORM_RATIO, FitIssue, PlaneFit, ReadingWindow, fit_plane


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
