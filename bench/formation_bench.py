"""Benchmark: building LoCUS formations, and single failures with recovery and rebalance.

For each size (default 20, 1,000 and 10,000 drones, r_min = r_max = 3 m, paper packing):

* build time of the formation (median of several builds);
* 1,000 random single failures, each followed by Outer-Level-First recovery and rebalance,
  timed one by one; the failed drone then rejoins (untimed) so that the size stays fixed.

Run: ``python bench/formation_bench.py [--sizes 20,1000,10000] [--failures 1000]``.
Figures are recorded in docs/performance.md.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

from missions.locus import Formation


def bench_build(n: int, packing: str, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        Formation(n, 3.0, 3.0, packing)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_failures(n: int, packing: str, failures: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = Formation(n, 3.0, 3.0, packing)
    times = np.empty(failures)
    for i in range(failures):
        drones = f.drones
        victim = drones[int(rng.integers(len(drones)))]
        t0 = time.perf_counter()
        f.fail([victim])
        f.rebalance()
        times[i] = time.perf_counter() - t0
        f.insert(victim)  # keep the size constant; not timed
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="20,1000,10000")
    parser.add_argument("--failures", type=int, default=1000)
    parser.add_argument("--packing", default="paper", choices=["paper", "tight"])
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    print(f"# {platform.python_implementation()} {platform.python_version()} on "
          f"{platform.machine()}, packing {args.packing}, {args.failures} failures per size")
    print("# build: median of 5 builds; one failure = fail + recovery + rebalance, in us")
    print(f"{'drones':>7} {'build_ms':>9} {'mean_us':>8} {'median_us':>9} {'p99_us':>8} "
          f"{'max_us':>8}")
    for n in (int(s) for s in args.sizes.split(",")):
        build = bench_build(n, args.packing, repeats=5)
        t = bench_failures(n, args.packing, args.failures, args.seed) * 1e6
        print(f"{n:>7} {build * 1e3:>9.2f} {t.mean():>8.1f} {np.median(t):>9.1f} "
              f"{np.percentile(t, 99):>8.1f} {t.max():>8.1f}")


if __name__ == "__main__":
    main()
