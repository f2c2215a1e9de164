"""Where is the source? A Gaussian plume fitted to CO2 samples, with a bootstrap uncertainty.

The model is the Gaussian form of :mod:`mavlink_sim.plume` in the plume frame of a source
at (x0, y0) with the wind blowing towards ``theta`` (radians counter-clockwise from east),
``d`` downwind and ``c`` crosswind::

    C = b + q / d * exp(-(c^2 + h^2) / (a d))      (d > 0; b upwind)

(``a = 4 k / u`` is the spread, ``h`` the stack height). It peaks on the centreline at
``d* = h^2 / a`` with ``q / (e d*)`` above the background ``b``. The fit is parametrised by
that maximum (x, y), ``theta``, log peak, log ``d*``, log ``a`` and ``b``, started from the
highest reading in eight wind directions, solved with :func:`scipy.optimize.least_squares`
(soft L1 loss), and its spread estimated by refitting bootstrap resamples of the samples.

Pure: arrays in (or chunks of them, :func:`fit_plume_chunks`), a dict out.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

import numpy as np
from scipy.optimize import least_squares

__all__ = ["MAX_FIT_SAMPLES", "fit_plume", "fit_plume_chunks", "plume_model"]

MAX_FIT_SAMPLES = 2000


def _unpack(p: np.ndarray) -> tuple[float, ...]:
    xm, ym, theta, log_peak, log_dstar, log_a, b = p
    dstar, a, peak = math.exp(log_dstar), math.exp(log_a), math.exp(log_peak)
    q = peak * dstar * math.e
    x0, y0 = xm - dstar * math.cos(theta), ym - dstar * math.sin(theta)
    h2 = a * dstar
    return x0, y0, theta, q, a, h2, b


def plume_model(p: np.ndarray, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    """Modelled ppm at (x, y) for fit parameters ``p`` (see the module docstring)."""
    x0, y0, theta, q, a, h2, b = _unpack(np.asarray(p, dtype=float))
    cos, sin = math.cos(theta), math.sin(theta)
    dx, dy = x_m - x0, y_m - y0
    d = dx * cos + dy * sin
    c = dy * cos - dx * sin
    down = d > 1e-6
    ds = np.where(down, d, 1.0)
    with np.errstate(over="ignore", under="ignore"):
        val = q / ds * np.exp(-(c * c + h2) / (a * ds))
    return b + np.where(down, val, 0.0)


def _solve(p0: np.ndarray, x: np.ndarray, y: np.ndarray, z: np.ndarray, scale: float, nfev: int):
    lo = [-np.inf, -np.inf, -np.inf, math.log(1e-3), math.log(0.05), math.log(1e-3), -np.inf]
    hi = [np.inf, np.inf, np.inf, math.log(1e7), math.log(1e3), math.log(1e4), np.inf]
    p0 = np.clip(p0, np.array(lo) + 1e-9, np.array(hi) - 1e-9)
    return least_squares(lambda p: plume_model(p, x, y) - z, p0, bounds=(lo, hi), loss="soft_l1",
                         f_scale=scale, max_nfev=nfev, x_scale="jac")


def fit_plume(x_m, y_m, ppm, *, bootstrap: int = 50, seed: int = 0) -> dict | None:
    """Fit the plume to samples at local (x, y) metres.

    Args:
        x_m, y_m, ppm: the samples (finite ones are used).
        bootstrap: resamples for the uncertainty (0: none).
        seed: of the resampling (and of the subsample of a very large set).

    Returns:
        None when there are fewer than 20 samples or no contrast; else a dict: ``max_xy_m``
        (fitted plume maximum), ``source_xy_m``, ``wind_towards_deg`` (counter-clockwise
        from east), ``wind_from_deg`` (compass, where it blows from), ``peak_ppm`` above
        ``background_ppm``, ``strength`` (q, ppm m), ``spread_m`` (a), ``rms_ppm``,
        ``samples``, and with a bootstrap ``std`` (1-sigma of max x/y, source x/y, wind,
        background), ``bootstrap_max_xy_m`` (the resampled maxima) and ``bootstrap``.
    """
    x, y, z = (np.asarray(v, dtype=float) for v in (x_m, y_m, ppm))
    return fit_plume_chunks(lambda: iter([(x, y, z)]), bootstrap=bootstrap, seed=seed)


def fit_plume_chunks(chunks: Callable[[], Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]]], *,
                     bootstrap: int = 50, seed: int = 0) -> dict | None:
    """:func:`fit_plume` of samples read a chunk at a time (the same fit, in bounded memory).

    Args:
        chunks: called (twice) for the samples, in the same order each time: (x_m, y_m,
            ppm) arrays per chunk.
        bootstrap, seed: as for :func:`fit_plume`.
    """
    # first pass: how many finite samples, and where the highest is (the first of equals)
    n, top, top_at = 0, -math.inf, -1
    for cx, cy, cz in chunks():
        cz = np.asarray(cz, dtype=float)
        ok = np.isfinite(cx) & np.isfinite(cy) & np.isfinite(cz)
        zz = cz[ok]
        if len(zz):
            k = int(np.argmax(zz))
            if zz[k] > top:
                top, top_at = float(zz[k]), n + k
        n += len(zz)
    rng = np.random.default_rng(seed)
    keep = None  # all of them
    if n > MAX_FIT_SAMPLES:
        keep = np.sort(rng.choice(n, MAX_FIT_SAMPLES, replace=False))
        keep = np.union1d(keep, [top_at])
    # second pass: gather those kept
    xs, ys, zs, at = [], [], [], 0
    for cx, cy, cz in chunks():
        cx, cy, cz = (np.asarray(v, dtype=float) for v in (cx, cy, cz))
        ok = np.isfinite(cx) & np.isfinite(cy) & np.isfinite(cz)
        cx, cy, cz = cx[ok], cy[ok], cz[ok]
        if keep is not None:
            lo, hi = np.searchsorted(keep, (at, at + len(cz)))
            pick = keep[lo:hi] - at
            cx, cy, cz = cx[pick], cy[pick], cz[pick]
        at += int(np.count_nonzero(ok))
        xs.append(cx)
        ys.append(cy)
        zs.append(cz)
    x, y, z = (np.concatenate(v) if v else np.empty(0) for v in (xs, ys, zs))
    return _fit(x, y, z, rng, bootstrap)


def _fit(x: np.ndarray, y: np.ndarray, z: np.ndarray, rng: np.random.Generator,
         bootstrap: int) -> dict | None:
    if len(z) < 20:
        return None
    b0 = float(np.percentile(z, 20))
    k = int(np.argmax(z))
    contrast = float(z[k] - b0)
    if not contrast > 1e-6:
        return None
    scale = max(contrast * 0.05, 1e-3)
    best = None
    for theta in np.radians(np.arange(0, 360, 45)):
        p0 = np.array([x[k], y[k], theta, math.log(contrast), math.log(1.5), 0.0, b0])
        r = _solve(p0, x, y, z, scale, 200)
        if best is None or r.cost < best.cost:
            best = r
    best = _solve(best.x, x, y, z, scale, 400)
    p = best.x
    out = _describe(p)
    out["rms_ppm"] = float(np.sqrt(np.mean((plume_model(p, x, y) - z) ** 2)))
    out["samples"] = len(z)
    if bootstrap > 0:
        rows = []
        for _ in range(bootstrap):
            idx = rng.integers(0, len(z), len(z))
            r = _solve(p, x[idx], y[idx], z[idx], scale, 50)
            d = _describe(r.x)
            rows.append([*d["max_xy_m"], *d["source_xy_m"], d["wind_towards_deg"],
                         d["background_ppm"]])
        a = np.array(rows)
        # wind: spread of the angle difference to the best fit, wrapped to +-180
        dw = (a[:, 4] - out["wind_towards_deg"] + 180.0) % 360.0 - 180.0
        out["std"] = {"max_x_m": float(a[:, 0].std()), "max_y_m": float(a[:, 1].std()),
                      "source_x_m": float(a[:, 2].std()), "source_y_m": float(a[:, 3].std()),
                      "wind_deg": float(dw.std()), "background_ppm": float(a[:, 5].std())}
        out["bootstrap"] = bootstrap
        out["bootstrap_max_xy_m"] = a[:, :2].tolist()
    return out


def _describe(p: np.ndarray) -> dict:
    x0, y0, theta, q, a, _h2, b = _unpack(p)
    towards = math.degrees(theta) % 360.0
    return {
        "max_xy_m": [float(p[0]), float(p[1])],
        "source_xy_m": [float(x0), float(y0)],
        "wind_towards_deg": towards,
        "wind_from_deg": (90.0 - towards + 180.0) % 360.0,
        "peak_ppm": math.exp(p[3]),
        "background_ppm": float(b),
        "strength": float(q),
        "spread_m": float(a),
    }
