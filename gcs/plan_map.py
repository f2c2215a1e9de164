"""The map of a plan (matplotlib): fence, swarm-centre spiral, vehicle tracks, formation.

matplotlib is imported only when a map is drawn, so the command line stays quick.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcs.plan import Plan

__all__ = ["plot_plan"]


def plot_plan(plan: Plan, path: str | Path, *, dpi: int = 90) -> Path:
    """Draw ``plan`` in local metres about home (x east, y north) to ``path`` (.png/.svg/.pdf).

    Returns:
        The path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    req, frame = plan.request, plan.frame
    fig, (ax, inset) = plt.subplots(1, 2, figsize=(10, 5), gridspec_kw={"width_ratios": [3, 2]})
    t = np.linspace(0, 2 * np.pi, 200)
    if req.fence.radius_m is not None:
        r = req.fence.radius_m
        ax.plot(r * np.cos(t), r * np.sin(t), color="tab:green", lw=1.2, ls="--",
                label=f"fence {r:g} m")
    for z in req.fence.zones:
        lat = np.array([v[0] for v in z.vertices_deg])
        lon = np.array([v[1] for v in z.vertices_deg])
        x, y, _ = frame.to_local(lat, lon, np.full(len(lat), req.home.alt_amsl_m))
        x, y = np.atleast_1d(x), np.atleast_1d(y)
        colour = "tab:green" if z.inclusion else "tab:red"
        if z.kind == "circle":
            ax.plot(x[0] + z.radius_m * np.cos(t), y[0] + z.radius_m * np.sin(t), color=colour, lw=1)
        else:
            ax.fill(x, y, facecolor="none", edgecolor=colour, lw=1)
    cmap = matplotlib.colormaps["tab10"]
    for v in plan.vehicles:
        ax.plot(v.xy_m[:, 0], v.xy_m[:, 1], lw=0.4, alpha=0.5, color=cmap(v.level % 10))
    c = plan.centre_xy_m
    ax.plot(c[:, 0], c[:, 1], color="black", lw=1.0, label=f"swarm centre ({len(c)} waypoints)")
    ax.scatter(c[plan.n_fixed:, 0], c[plan.n_fixed:, 1], s=4, color="black", zorder=3)
    ax.plot([0], [0], marker="^", ms=10, color="tab:orange", ls="none", label="home")
    reach = plan.coverage["radius_reached_m"]
    sx, sy = c[plan.n_fixed]
    ax.plot(sx + req.search_radius_m * np.cos(t), sy + req.search_radius_m * np.sin(t),
            color="tab:blue", lw=0.8, ls=":", label=f"search radius {req.search_radius_m:g} m")
    if plan.battery_radius_m is not None:
        rb = plan.battery_radius_m
        ax.plot(sx + rb * np.cos(t), sy + rb * np.sin(t), color="tab:red", lw=1.0,
                label=f"battery limit {rb:.0f} m")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    worst = plan.worst
    ax.set_title(f"{req.drones} vehicles, spiral to {reach:.0f} m, "
                 f"{worst.flight_s / 60:.0f} of {req.battery_s / 60:.0f} min", fontsize=9)
    # below the axes, never over the paths, the fence or home
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, frameon=False)

    # the formation at the first spiral waypoint, with its tree
    f = plan.formation
    pos = {v.drone: v.offset_m for v in plan.vehicles}
    for link in f.links():
        a, b = pos[link.parent], pos[link.child]
        inset.plot([a[0], b[0]], [a[1], b[1]], color="0.6", lw=0.8, zorder=1)
    for v in plan.vehicles:
        inset.scatter(*v.offset_m, s=120, color=cmap(v.level % 10), edgecolors="black",
                      linewidths=0.5, zorder=2)
        inset.text(*v.offset_m, str(v.sysid), ha="center", va="center", fontsize=6, zorder=3)
    inset.set_aspect("equal")
    inset.set_title(f"formation (sysids), levels {list(f.layout.counts[: f.height() + 1])}",
                    fontsize=9)
    inset.set_xlabel("east (m)")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out
