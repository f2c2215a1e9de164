"""``map.png`` and ``timeseries.png`` of a flight (matplotlib's Agg canvas, no pyplot state).

The map: each vehicle's track (its own colour), samples coloured by ppm (the highest on
top), the formation (the survey's own snapshots when the flight data has them, else the
vehicles' positions at the losses and heals, or at ``formation_at``), losses (X), heir
moves (purple arrows), the estimate (gold star) or best reading (diamond), the fitted
plume maximum with its bootstrap cloud and the fitted source with the wind, the true
maximum (red +). The time series: altitude above home and CO2 per vehicle, losses dashed.

Both draw the arrays they are given (at most :data:`gcs.flightdata.PLOT_POINTS` rows of
each table: the caller decimates); matplotlib is imported only here, when drawing.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.flightdata import FlightData

__all__ = ["write_map", "write_timeseries"]


def _by_sysid(rows: np.ndarray) -> dict[int, np.ndarray]:
    """Rows grouped by their sysid column (in order of first appearance)."""
    if not len(rows):
        return {}
    ids, first = np.unique(rows[:, 1], return_index=True)
    return {int(s): rows[rows[:, 1] == s] for s in ids[np.argsort(first)]}


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points (Andrew's monotone chain), closed; the points if < 3."""
    pts = sorted(set(map(tuple, points.tolist())))
    if len(pts) < 3:
        return np.array(pts, dtype=float).reshape(-1, 2)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    ring = lower[:-1] + upper[:-1]
    return np.array(ring + [ring[0]], dtype=float)


def _snapshots_to_draw(data: FlightData, most: int = 10) -> tuple[list, list]:
    """(regular, around-heal) snapshots: first, last, every k-th, and those bracketing heals."""
    snaps = sorted(data.snapshots, key=lambda s: s.t_s)
    if not snaps:
        return [], []
    k = max(1, -(-len(snaps) // most))
    regular = set(range(0, len(snaps), k)) | {0, len(snaps) - 1}
    healing: set[int] = set()
    times = [s.t_s for s in snaps]
    for h in data.heals:
        start, end = h.get("start_s"), h.get("end_s")
        if start is None:
            continue
        before = [i for i, t in enumerate(times) if t <= start]
        if before:
            healing.add(before[-1])
        if end is not None:
            after = [i for i, t in enumerate(times) if t >= end]
            if after:
                healing.add(after[0])
    regular -= healing
    return [snaps[i] for i in sorted(regular)], [snaps[i] for i in sorted(healing)]


def _draw_snapshot(ax, snap, colour, alpha: float) -> None:
    xy = np.array([p for p in snap.xy_m if math.isfinite(p[0]) and math.isfinite(p[1])],
                  dtype=float).reshape(-1, 2)
    if not len(xy):
        return
    ring = _hull(xy)
    if len(ring) >= 2:
        ax.plot(ring[:, 0], ring[:, 1], color=colour, lw=0.6, alpha=alpha * 0.8, zorder=1)
    ax.scatter(xy[:, 0], xy[:, 1], s=14, facecolors="none", edgecolors=[colour],
               linewidths=0.7, alpha=alpha, zorder=2)


def _vehicle_colours(vehicles: list[int]) -> dict[int, tuple]:
    import matplotlib

    n = len(vehicles)
    if n <= 10:
        cmap = matplotlib.colormaps["tab10"]
        return {s: cmap(i) for i, s in enumerate(vehicles)}
    if n <= 20:
        cmap = matplotlib.colormaps["tab20"]
        return {s: cmap(i) for i, s in enumerate(vehicles)}
    cmap = matplotlib.colormaps["turbo"]
    return {s: cmap(i / max(1, n - 1)) for i, s in enumerate(vehicles)}


def _formation_times(data: FlightData) -> list[float]:
    if data.formation_at:
        return list(data.formation_at)
    times = [t for t, _ in data.losses]
    times += [h["end_s"] for h in data.heals if h.get("end_s") is not None]
    return times[:8]


def _position_at(tracks_by: dict[int, np.ndarray], t: float) -> list[tuple[int, float, float]]:
    out = []
    for sysid, a in tracks_by.items():
        if a[0, 0] - 1.5 <= t <= a[-1, 0] + 1.5:
            k = int(np.argmin(np.abs(a[:, 0] - t)))
            out.append((sysid, a[k, 6], a[k, 7]))
    return out


def _local_xy(data: FlightData, lat: float, lon: float) -> tuple[float, float] | None:
    frame = data.frame
    if frame is None:
        return None
    e, n, _ = frame.to_local(lat, lon, frame.origin.alt_amsl_m)
    return float(e), float(n)


def write_map(f, samples: np.ndarray, tracks: np.ndarray, data: FlightData) -> None:
    """Draw the map of ``data`` (``samples``, ``tracks``: the rows to draw) as PNG into ``f``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    by = _by_sysid(tracks)
    vehicles = list(dict.fromkeys(list(data.vehicles) + list(by)))
    colours = _vehicle_colours(vehicles)
    many = len(vehicles) > 10
    fig = Figure(figsize=(11.0, 8.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    handles: list = []

    # the formation: the survey's snapshots (grey, orange around heals), else at chosen times
    regular, healing = _snapshots_to_draw(data)
    for snap in regular:
        _draw_snapshot(ax, snap, "0.45", 0.55)
    for snap in healing:
        _draw_snapshot(ax, snap, "tab:orange", 0.9)
    if regular:
        handles.append(Line2D([], [], marker="o", ls="-", lw=0.6, color="0.45",
                              markerfacecolor="none", markersize=4, label="formation slots"))
    if healing:
        handles.append(Line2D([], [], marker="o", ls="-", lw=0.6, color="tab:orange",
                              markerfacecolor="none", markersize=4, label="formation at heal"))
    if not data.snapshots:
        times = _formation_times(data)
        drawn = False
        for t in times:
            pts = _position_at(by, t)
            if len(pts) >= 2:
                xy = np.array([p[1:] for p in pts])
                ax.scatter(xy[:, 0], xy[:, 1], s=28, facecolors="none", edgecolors="tab:orange", zorder=4)
                ax.annotate(f"{t:.0f} s", (xy[:, 0].mean(), xy[:, 1].max()), fontsize=7, color="tab:orange")
                drawn = True
        if drawn:
            handles.append(Line2D([], [], marker="o", ls="", markerfacecolor="none", color="tab:orange",
                                  label="formation at " + ", ".join(f"{t:.0f}" for t in times) + " s"))

    for sysid in vehicles:
        a = by.get(sysid)
        if a is None:
            continue
        a = a[np.isfinite(a[:, 6]) & np.isfinite(a[:, 7])]
        if len(a):
            ax.plot(a[:, 6], a[:, 7], color=colours[sysid], lw=0.7 if many else 1.0, alpha=0.75,
                    zorder=3, label=f"sysid {sysid}")

    ok = samples[np.isfinite(samples[:, 5]) & np.isfinite(samples[:, 6]) & np.isfinite(samples[:, 7])]
    ok = ok[np.argsort(ok[:, 7], kind="stable")]  # the highest drawn last, on top
    if len(ok):
        sc = ax.scatter(ok[:, 5], ok[:, 6], c=ok[:, 7], cmap="viridis", s=5 if len(ok) > 1000 else 9,
                        linewidths=0, alpha=0.9, zorder=4, rasterized=True)
        fig.colorbar(sc, ax=ax, label="CO2 (ppm)", shrink=0.8, pad=0.02)

    lost = False
    for t, sysid in data.losses:  # an X at the vehicle's last track point before (or at) its loss
        a = by.get(int(sysid))
        if a is None or not len(a):
            continue
        k = max(0, min(int(np.searchsorted(a[:, 0], t, "right")) - 1, len(a) - 1))
        ax.plot(a[k, 6], a[k, 7], marker="X", ms=11, color=colours.get(int(sysid), "k"),
                markeredgecolor="k", markeredgewidth=0.8, ls="", zorder=6)
        lost = True
    if lost:
        handles.append(Line2D([], [], marker="X", ls="", color="0.5", markeredgecolor="k", ms=9, label="lost"))

    if data.heir_moves and data.frame is not None:
        for m in data.heir_moves:
            a0 = _local_xy(data, m["from"]["lat_deg"], m["from"]["lon_deg"])
            a1 = _local_xy(data, m["to"]["lat_deg"], m["to"]["lon_deg"])
            ax.annotate("", a1, a0, arrowprops={"arrowstyle": "->", "color": "tab:purple", "lw": 1.5},
                        zorder=7)
        handles.append(Line2D([], [], color="tab:purple", lw=1.5, label="heir move"))

    ax.plot(0.0, 0.0, marker="^", ms=8, color="k", ls="", zorder=5)
    handles.append(Line2D([], [], marker="^", ls="", color="k", ms=7, label="start"))
    fit = data.fit
    if fit is not None:
        cloud = np.array(fit.get("bootstrap_max_xy_m") or [], dtype=float).reshape(-1, 2)
        if len(cloud):
            ax.scatter(cloud[:, 0], cloud[:, 1], s=4, color="gold", alpha=0.6, zorder=7)
        ax.plot(*fit["max_xy_m"], marker="*", ms=14, color="khaki", markeredgecolor="k", ls="", zorder=8)
        ax.plot(*fit["source_xy_m"], marker="s", ms=6, color="khaki", markeredgecolor="k", ls="", zorder=8)
        th = math.radians(fit["wind_towards_deg"])
        sx, sy = fit["source_xy_m"]
        ax.annotate("", (sx + 10 * math.cos(th), sy + 10 * math.sin(th)), (sx, sy),
                    arrowprops={"arrowstyle": "->", "color": "k", "lw": 1}, zorder=8)
        handles += [Line2D([], [], marker="*", ls="", color="khaki", markeredgecolor="k", ms=11,
                           label=f"fitted maximum ({fit.get('bootstrap', 0)} bootstrap fits)"),
                    Line2D([], [], marker="s", ls="", color="khaki", markeredgecolor="k", ms=6,
                           label="fitted source, wind arrow")]
    for m in data.points:
        xy = _local_xy(data, m["lat_deg"], m["lon_deg"])
        if xy is None:
            continue
        if m["kind"] == "estimate":
            ax.plot(*xy, marker="*", ms=18, color="gold", markeredgecolor="k", ls="", zorder=9)
            handles.append(Line2D([], [], marker="*", ls="", color="gold", markeredgecolor="k", ms=13,
                                  label="estimate"))
        elif m["kind"] == "best_reading":
            ax.plot(*xy, marker="D", ms=10, color="none", markeredgecolor="k", mew=1.5, ls="", zorder=9)
            handles.append(Line2D([], [], marker="D", ls="", color="none", markeredgecolor="k", ms=8,
                                  label="best reading (not a maximum)"))
        elif m["kind"] == "true_max":
            ax.plot(*xy, marker="+", ms=16, mew=2.2, color="tab:red", ls="", zorder=10)
            handles.append(Line2D([], [], marker="+", ls="", color="tab:red", mew=2, ms=12,
                                  label="true maximum"))

    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, color="0.92", lw=0.6, zorder=0)
    ax.set_title(data.title + ("\n" + data.subtitle if data.subtitle else ""), fontsize=11)
    track_handles, _ = ax.get_legend_handles_labels()
    all_handles = track_handles + handles
    if all_handles:
        fig.legend(handles=all_handles, loc="outside right upper", fontsize=7 if many else 8,
                   ncol=1 if len(all_handles) <= 14 else 2, frameon=False)
    fig.savefig(f, format="png", dpi=100)


def write_timeseries(f, samples: np.ndarray, tracks: np.ndarray, data: FlightData) -> None:
    """Draw altitude above home and CO2 per vehicle over time as PNG into ``f``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 5.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    by_t, by_s = _by_sysid(tracks), _by_sysid(samples)
    vehicles = list(dict.fromkeys(list(data.vehicles) + list(by_t) + list(by_s)))
    for sid in vehicles:
        colour = None
        tr = by_t.get(sid)
        if tr is not None and len(tr):
            line, = ax1.plot(tr[:, 0], tr[:, 5], lw=0.9, label=f"{sid}")
            colour = line.get_color()
        sm = by_s.get(sid)
        if sm is not None and len(sm):
            ax2.plot(sm[:, 0], sm[:, 7], lw=0.7, color=colour, label=f"{sid}")
    for t, _ in data.losses:
        for ax in (ax1, ax2):
            ax.axvline(t, color="tab:red", lw=0.8, ls="--")
    ax1.set_ylabel("altitude above home (m)")
    ax2.set_ylabel("CO2 (ppm)")
    ax2.set_xlabel("time (s); dashed: losses")
    for ax in (ax1, ax2):
        ax.grid(True, color="0.92")
    if vehicles and by_t:
        # outside the axes ("best" still lands on the curves when they fill the plot)
        handles, labels = ax1.get_legend_handles_labels()
        fig.legend(handles, labels, title="sysid", fontsize=7, loc="outside right upper",
                   ncol=1 if len(vehicles) <= 20 else 2, frameon=False)
    fig.savefig(f, format="png", dpi=90)
