"""How far heirs fly: heir distance against r_max times the tree height.

The paper claims a heir replacement costs O(sqrt(N / rho)), the bound on the tree height.
For every formation size, spread rho and packing this measures, over every inner node of
the launch formation, the straight horizontal distance from the node's slot to its heir's
slot (the safe route adds 2 * r_min of descent and climb), and compares the longest with
``r_max * height``.

Run: ``python bench/heir_paths.py [--plot docs/img/heir_paths.png]``.
Figures are recorded in docs/performance.md.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from missions.locus import Formation

SIZES = (5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000)
R_MIN_M = 3.0


def heir_distances(f: Formation) -> tuple[np.ndarray, float]:
    """Distances node -> heir over inner nodes, and the root's."""
    lay = f.layout
    out = []
    root = 0.0
    for d, h in f.heirs().items():
        if h is None:
            continue
        dist = lay.distance_m(f.slot_of(d), f.slot_of(h))
        out.append(dist)
        if d == f.root:
            root = dist
    return np.asarray(out), root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", help="also draw the figure to this PNG file")
    args = parser.parse_args()
    rows = []
    print(f"{'packing':>7} {'rho':>4} {'drones':>6} {'height':>6} {'sqrt(N/rho)':>11} "
          f"{'root_m':>7} {'max_m':>7} {'mean_m':>7} {'max/(r_max*h)':>13}")
    for packing in ("paper", "tight"):
        for rho in (1.0, 2.0, 4.0):
            r_max = R_MIN_M * rho
            for n in SIZES:
                f = Formation(n, R_MIN_M, r_max, packing)
                dist, root = heir_distances(f)
                h = f.height()
                ratio = dist.max() / (r_max * h) if h else float("nan")
                rows.append((packing, rho, n, h, root, dist.max(), ratio))
                print(f"{packing:>7} {rho:>4g} {n:>6} {h:>6} {math.sqrt(n / rho):>11.1f} "
                      f"{root:>7.1f} {dist.max():>7.1f} {dist.mean():>7.2f} {ratio:>13.2f}")
    print()
    print("# heir moves during 1,000 random single failures (each recovered and rebalanced,")
    print("# the failed drone rejoining), r_min = 3 m, paper packing")
    print(f"{'rho':>4} {'drones':>6} {'height':>6} {'heir_moves':>10} {'max_m':>7} "
          f"{'mean_m':>7} {'max/(r_max*h)':>13}")
    rng = np.random.default_rng(7)
    for rho in (1.0, 2.0):
        for n in (20, 100, 1000, 10000):
            f = Formation(n, R_MIN_M, R_MIN_M * rho)
            lengths, ratios = [], []
            for _ in range(1000):
                drones = f.drones
                victim = drones[int(rng.integers(len(drones)))]
                h = f.height()
                for m in f.fail([victim]):
                    horizontal = f.layout.distance_m(m.from_slot, m.to_slot)
                    lengths.append(horizontal)
                    ratios.append(horizontal / (R_MIN_M * rho * h))
                f.rebalance()
                f.insert(victim)
            print(f"{rho:>4g} {n:>6} {f.height():>6} {len(lengths):>10} {max(lengths):>7.1f} "
                  f"{np.mean(lengths):>7.2f} {max(ratios):>13.2f}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.5))
        for rho, colour in zip((1.0, 2.0, 4.0), ("tab:blue", "tab:orange", "tab:green")):
            sel = [r for r in rows if r[0] == "paper" and r[1] == rho]
            n = [r[2] for r in sel]
            ax.plot(n, [r[5] for r in sel], "o-", color=colour, label=f"longest heir, rho={rho:g}")
            ax.plot(n, [R_MIN_M * rho * r[3] for r in sel], "--", color=colour,
                    label=f"r_max x height, rho={rho:g}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("drones N")
        ax.set_ylabel("distance (m)")
        ax.set_title(f"Heir distance vs r_max x tree height (paper packing, r_min {R_MIN_M:g} m)")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"plot written to {args.plot}")


if __name__ == "__main__":
    main()
