"""What drawing the dashboard costs the browser: a 20-vehicle flight pushed at 4 Hz, in
Chromium, with and without the offline basemap, and the page as it was before the
basemap (the hand-written canvas map) for comparison.

The page is served by the real dashboard server from a stand-in source
(``tests/support/dashfake.py``: 20 vehicles circling with two-minute trails, readings
accumulating at ``--sample-hz``, starting ``--start-s`` into the flight), advanced 0.25 s per
push. In the page, every map draw (``drawMap``) and every snapshot handled
(``renderState``: headline, table, alarms) is timed with ``performance.now()``.

    python bench/dashboard_page.py --vehicles 20 --seconds 20
    python bench/dashboard_page.py --before 6f9bf25   # also the page of that commit
"""

from __future__ import annotations

import argparse
import asyncio
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from support.dashfake import ORIGIN, FakeConsole  # noqa: E402
from support.tilesets import write_tilesets  # noqa: E402

import gcs.dashboard.server as server_mod  # noqa: E402
from gcs.dashboard.tiles import open_tiles  # noqa: E402

TIMING = """
window.__times = {draw: [], state: []};
window.addEventListener('load', () => {
  for (const [name, key] of [['drawMap', 'draw'], ['renderState', 'state']]) {
    const f = window[name];
    window[name] = function (...a) { const t = performance.now(); const r = f.apply(this, a);
      window.__times[key].push(performance.now() - t); return r; };
  }
});
"""


def run(static: Path, tiles, vehicles: int, seconds: float, sample_hz: float, start_s: float) -> dict:
    from playwright.sync_api import sync_playwright

    server_mod.STATIC = static
    src = FakeConsole(vehicles, sample_hz=sample_hz)
    src.t_s = start_s
    loop = asyncio.new_event_loop()
    threading.Thread(target=loop.run_forever, daemon=True).start()
    srv = server_mod.DashboardServer(src, "127.0.0.1", 0, rate_hz=4.0, tiles=tiles)
    url = asyncio.run_coroutine_threadsafe(srv.start(), loop).result(30)

    async def advance():
        while True:
            await asyncio.sleep(0.25)
            src.t_s += 0.25

    ticker = asyncio.run_coroutine_threadsafe(advance(), loop)
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=chromium, args=["--no-sandbox", "--disable-gpu"])
            page = b.new_page(viewport={"width": 1500, "height": 900})
            page.add_init_script(TIMING)
            page.goto(url)
            page.wait_for_function("window.__times.draw.length > 4", timeout=30_000)
            page.evaluate("window.__times = {draw: [], state: []}")
            page.wait_for_timeout(seconds * 1000)
            times = page.evaluate("window.__times")
            tiles_loaded = page.evaluate("document.querySelectorAll('.leaflet-tile-loaded').length")
            fits = page.evaluate("window.dashboardPerf ? window.dashboardPerf.fits : null")
            print(f"  {static.name}: refits {fits}", file=sys.stderr)
            b.close()
    finally:
        ticker.cancel()
        asyncio.run_coroutine_threadsafe(srv.close(), loop).result(30)
        loop.call_soon_threadsafe(loop.stop)
    return {"times": times, "tiles": tiles_loaded, "samples": len(src.samples())}


def summary(label: str, r: dict, seconds: float) -> str:
    d, s = sorted(r["times"]["draw"]), sorted(r["times"]["state"])
    p99 = d[int(0.99 * (len(d) - 1))] if d else float("nan")
    busy = (sum(d) + sum(s)) / (seconds * 1000) * 100
    return (f"| {label} | {len(d) / seconds:.1f} | {statistics.median(d):.1f} / {p99:.1f} / {d[-1]:.1f} ms | "
            f"{statistics.median(s):.1f} ms | {busy:.1f} % | {r['tiles']} | {r['samples']} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=20.0, help="wall seconds measured per page")
    ap.add_argument("--sample-hz", type=float, default=10.0, help="readings per second, whole swarm")
    ap.add_argument("--start-s", type=float, default=300.0, help="flight seconds already flown")
    ap.add_argument("--before", metavar="COMMIT", help="also measure the page of this commit (git)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sets = write_tilesets(tmp / "tiles", ORIGIN["lat_deg"], ORIGIN["lon_deg"], zooms=range(12, 20),
                              half_deg=0.004)
        static = Path(server_mod.STATIC)
        if args.before:
            old = tmp / "before"
            old.mkdir()
            for name in ("index.html", "app.js", "style.css"):
                (old / name).write_bytes(subprocess.run(
                    ["git", "show", f"{args.before}:gcs/dashboard/static/{name}"], cwd=ROOT,
                    capture_output=True, check=True).stdout)
            rows.append(summary(f"before ({args.before}, canvas map)",
                                run(old, None, args.vehicles, args.seconds, args.sample_hz, args.start_s),
                                args.seconds))
        rows.append(summary("Leaflet, no basemap (grid)",
                            run(static, None, args.vehicles, args.seconds, args.sample_hz, args.start_s),
                            args.seconds))
        rows.append(summary("Leaflet + MBTiles basemap",
                            run(static, open_tiles(sets["mbtiles"]), args.vehicles, args.seconds, args.sample_hz,
                                args.start_s), args.seconds))
    print(f"{args.vehicles} vehicles, 4 pushes/s, {args.seconds:g} s per page")
    print("| page | draws/s | map draw median / p99 / max | snapshot handled, median | main thread busy "
          "(draw + snapshot) | tiles shown | readings on the map |")
    print("|---|---:|---|---:|---:|---:|---:|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
