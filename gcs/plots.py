"""Figures of formations: slots, tree links, heir arrows and recovery moves (matplotlib).

matplotlib is imported only when a figure is drawn, so the command line stays quick.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from missions.locus import Formation, Move, MoveReason

__all__ = ["FormationState", "plot_formations"]


@dataclass
class FormationState:
    """A formation as it stands after the moves that produced it.

    Attributes:
        formation: the formation (a copy, not to be changed).
        failed: the drones whose failure led here (empty for the launch state).
        moves: the heir and rebalance moves that led here.
    """

    formation: Formation
    failed: list[int] = field(default_factory=list)
    moves: list[Move] = field(default_factory=list)


def _draw(ax, state: FormationState, pos: np.ndarray, r_max_m: float, first_id: int = 0) -> None:
    f = state.formation
    lay = f.layout
    # Slots down to the deepest occupied level, or the deepest level a move came from.
    deepest = max([f.height()] + [int(lay.level[m.from_slot]) for m in state.moves
                                  if m.from_slot is not None])
    shown = lay.level_start[deepest + 1]
    cmap = _cmap()
    # Shells, to read levels at a glance.
    t = np.linspace(0, 2 * np.pi, 200)
    for k in range(1, deepest + 1):
        ax.plot(pos[0, 0] + k * r_max_m * np.cos(t), pos[0, 1] + k * r_max_m * np.sin(t),
                color="0.9", lw=0.6, zorder=0)
    for link in f.links():
        a, b = pos[f.slot_of(link.parent)], pos[f.slot_of(link.child)]
        ax.plot([a[0], b[0]], [a[1], b[1]], color="0.55", lw=0.9, zorder=1)
    for drone, heir in f.heirs().items():
        if heir is None:
            continue
        a, b = pos[f.slot_of(drone)], pos[f.slot_of(heir)]
        ax.annotate("", xy=b, xytext=a, zorder=2, arrowprops=dict(
            arrowstyle="->", color="tab:orange", lw=0.8, ls="--",
            connectionstyle="arc3,rad=0.25", shrinkA=6, shrinkB=6))
    for m in state.moves:
        if m.from_slot is None:
            continue
        colour = "tab:red" if m.reason is MoveReason.HEIR else "tab:purple"
        ax.annotate("", xy=pos[m.to_slot], xytext=pos[m.from_slot], zorder=3, arrowprops=dict(
            arrowstyle="-|>", color=colour, lw=1.8, shrinkA=6, shrinkB=6,
            connectionstyle="arc3,rad=-0.12"))
    occupied = [s for s in range(shown) if f.drone_at(s) is not None]
    empty = [s for s in range(shown) if f.drone_at(s) is None]
    ax.scatter(pos[empty, 0], pos[empty, 1], s=60, facecolors="white", edgecolors="0.6",
               zorder=4, label="empty slot")
    levels = lay.level[occupied]
    ax.scatter(pos[occupied, 0], pos[occupied, 1], s=130, c=cmap(levels % 10), zorder=5,
               edgecolors="black", linewidths=0.5)
    if len(occupied) <= 120:
        for s in occupied:
            ax.text(pos[s, 0], pos[s, 1], str(f.drone_at(s) + first_id), ha="center", va="center",
                    fontsize=6, zorder=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    title = f"launch: {len(f)} drones" if not state.failed else (
        f"after failure of {', '.join(str(d + first_id) for d in state.failed)}: {len(f)} drones")
    ax.set_title(title, fontsize=9)


def _cmap():
    import matplotlib

    return matplotlib.colormaps["tab10"]


def plot_formations(
    states: list[FormationState], path: Path | str, *, rotation_rad: float = 0.0,
    first_id: int = 0,
) -> None:
    """Draw each formation state in its own panel and save the figure to ``path``.

    Parent links are grey lines, heir links dashed orange arrows, heir moves red arrows and
    rebalance moves purple arrows; drones are coloured by level and labelled by id plus
    ``first_id`` (1: by MAVLink system id, as ``locus formation`` draws them).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    n = len(states)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 5.2 * rows), squeeze=False)
    for ax, state in zip(axes.flat, states):
        pos = state.formation.layout.positions(rotation_rad)
        _draw(ax, state, pos, state.formation.layout.r_max_m, first_id)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    handles = [
        Line2D([], [], color="0.55", lw=0.9, label="parent link"),
        Line2D([], [], color="tab:orange", lw=0.8, ls="--", label="heir"),
        Line2D([], [], color="tab:red", lw=1.8, label="heir move"),
        Line2D([], [], color="tab:purple", lw=1.8, label="rebalance move"),
        Line2D([], [], marker="o", ls="", markerfacecolor="white", markeredgecolor="0.6",
               label="empty slot"),
    ]
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=5, fontsize=8, frameon=False)
    lay = states[0].formation.layout
    fig.suptitle(f"LoCUS formation (r_min {lay.r_min_m:g} m, r_max {lay.r_max_m:g} m, "
                 f"{lay.packing.value if lay.packing else 'explicit'} packing)", fontsize=11)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    fig.savefig(path, dpi=130)
    plt.close(fig)
