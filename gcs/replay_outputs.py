"""What ``locus replay`` writes: the summary, CSV, GeoJSON (RFC 7946), KML and two PNGs.

:func:`build_summary` turns a :class:`~gcs.replay.Reconstruction` into plain JSON data
(times in seconds from the log's start, local x/y in ENU metres around the origin);
:func:`write_replay_folder` writes, into a new or empty folder, never overwriting:

``summary.json``    the summary (the document ``--json`` prints)
``samples.csv``     one row per CO2 sample: t_s, sysid, lat/lon, alt_rel_m, x/y, co2_ppm, time_boot_ms
``tracks.csv``      the 1 Hz tracks: t_s, sysid, lat/lon, alt_amsl_m, alt_rel_m, x/y, time_boot_ms
``replay.geojson``  samples (Points), tracks (LineStrings), the source estimate and true maximum
``replay.kml``      the same for Google Earth (written with xml.etree)
``map.png``         tracks, samples coloured by ppm, the formation at chosen times, losses,
                    heir moves, the fitted source with its bootstrap cloud, the true maximum
``timeseries.png``  altitude and CO2 per vehicle over time

The tables are numpy arrays (one row per sample or track point) and the files are written
row by row, so a long log's outputs need no more memory than its samples and tracks.
matplotlib is imported only when drawing.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from gcs.outputs import _jsonable
from gcs.replay import Reconstruction, ScanStats
from mavlink_sim.wire import mavlink as M
from missions.geo import GlobalPoint, LocalFrame

__all__ = ["FILE_NAMES", "build_summary", "choose_origin", "read_run_truth", "summary_text",
           "write_replay_folder"]

FILE_NAMES = {"summary": "summary.json", "samples": "samples.csv", "tracks": "tracks.csv",
              "geojson": "replay.geojson", "kml": "replay.kml", "map": "map.png",
              "timeseries": "timeseries.png"}
SAMPLE_FIELDS = ("t_s", "sysid", "lat_deg", "lon_deg", "alt_rel_m", "x_m", "y_m", "co2_ppm",
                 "time_boot_ms")
TRACK_FIELDS = ("t_s", "sysid", "lat_deg", "lon_deg", "alt_amsl_m", "alt_rel_m", "x_m", "y_m",
                "time_boot_ms")
KML_NS = "http://www.opengis.net/kml/2.2"


def read_run_truth(tlog: Path) -> dict | None:
    """The run folder's ``summary.json`` next to a tlog of ours (origin, true maximum), or None."""
    p = Path(tlog).with_name("summary.json")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or "origin" not in data:
        return None
    return data


def choose_origin(rec: Reconstruction, truth: dict | None) -> tuple[float, float, float] | None:
    """The local frame's origin: the run's, else the first vehicle's home, else its first fix."""
    if truth is not None:
        o = truth.get("origin") or {}
        try:
            return float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_amsl_m"])
        except (KeyError, TypeError, ValueError):
            pass
    for v in rec.vehicles.values():
        if v.home is not None and not (v.home[0] == 0 and v.home[1] == 0):
            return v.home
    for v in rec.vehicles.values():
        if len(v.track):
            t = v.track[0]
            return t[1], t[2], t[3] - t[4]
    return None


def _local(frame: LocalFrame | None, lat, lon) -> tuple[np.ndarray, np.ndarray]:
    lat, lon = np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
    if frame is None or lat.size == 0:
        return np.full(lat.shape, np.nan), np.full(lat.shape, np.nan)
    e, n, _ = frame.to_local(lat, lon, np.full(lat.shape, frame.origin.alt_amsl_m))
    return np.atleast_1d(e), np.atleast_1d(n)


def _name(enum: str, value: int) -> str:
    e = M.enums.get(enum, {}).get(value)
    return e.name if e is not None else str(value)


def local_tables(rec: Reconstruction, frame: LocalFrame | None) -> tuple[np.ndarray, np.ndarray]:
    """(samples, tracks): float arrays, one row per CO2 sample / track point, columns as in
    the CSV files (:data:`SAMPLE_FIELDS`, :data:`TRACK_FIELDS`) with local x/y, by time
    then sysid."""
    # table columns -> output columns (x, y: the local position of lat, lon)
    layouts = (("samples", SAMPLE_FIELDS, {"t_s": 0, "lat_deg": 2, "lon_deg": 3, "alt_rel_m": 4,
                                           "co2_ppm": 7, "time_boot_ms": 8}),
               ("track", TRACK_FIELDS, {"t_s": 0, "lat_deg": 2, "lon_deg": 3, "alt_amsl_m": 4,
                                        "alt_rel_m": 5, "time_boot_ms": 8}))
    out = []
    for attr, fields, where in layouts:
        tables = [(v.sysid, getattr(v, attr)) for v in rec.vehicles.values()]
        t = np.empty((sum(len(tab) for _, tab in tables), len(fields)))
        i = 0
        for sysid, tab in tables:
            j = i + len(tab)
            for name, col in where.items():
                t[i:j, col] = tab.column(name)
            t[i:j, 1] = sysid
            xc, yc = fields.index("x_m"), fields.index("y_m")
            for a in range(i, j, 1 << 16):  # bounded temporaries
                b = min(a + (1 << 16), j)
                t[a:b, xc], t[a:b, yc] = _local(frame, t[a:b, 2], t[a:b, 3])
            i = j
        order = np.lexsort((t[:, 1], t[:, 0]))  # stable: a vehicle's rows keep their order
        for c in range(t.shape[1]):  # in place, a column at a time
            t[:, c] = t[order, c]
        out.append(t)
    return out[0], out[1]


def _max_co2(rows: np.ndarray, mask: np.ndarray | None = None) -> dict | None:
    """The highest reading of ``rows`` (of those ``mask`` selects), the first of equals."""
    ok = np.isfinite(rows[:, 7]) & np.isfinite(rows[:, 2]) & np.isfinite(rows[:, 3])
    if mask is not None:
        ok &= mask
    if not ok.any():
        return None
    k = np.flatnonzero(ok)
    r = rows[k[int(np.argmax(rows[k, 7]))]]
    return {"ppm": float(r[7]), "t_s": float(r[0]), "sysid": int(r[1]), "lat_deg": float(r[2]),
            "lon_deg": float(r[3]), "alt_rel_m": float(r[4]), "x_m": float(r[5]), "y_m": float(r[6])}


def _rows(a: np.ndarray, block: int = 8192) -> Iterator[list]:
    """The rows of ``a`` as lists of Python numbers, a block at a time (bounded memory)."""
    for i in range(0, len(a), block):
        yield from a[i:i + block].tolist()


def _by_sysid(rows: np.ndarray) -> dict[int, np.ndarray]:
    """Rows grouped by their sysid column (in order of first appearance)."""
    if not len(rows):
        return {}
    ids, first = np.unique(rows[:, 1], return_index=True)
    return {int(s): rows[rows[:, 1] == s] for s in ids[np.argsort(first)]}


def build_summary(rec: Reconstruction, stats: ScanStats, *, path: Path, frame: LocalFrame | None,
                  samples: np.ndarray, moves: list[dict], heals: list[dict], fit: dict | None,
                  truth: dict | None) -> dict:
    """The replay's summary as plain JSON data (see the module docstring)."""
    by_name: dict[str, int] = {}
    for c in rec.commands:
        by_name[c[4]] = by_name.get(c[4], 0) + 1
    vehicles = []
    for v in rec.vehicles.values():
        mine = samples[:, 1] == v.sysid
        vehicles.append({
            "sysid": v.sysid, "type": _name("MAV_TYPE", v.mav_type),
            "autopilot": _name("MAV_AUTOPILOT", v.autopilot),
            "first_s": v.first_s, "last_s": v.last_s, "duration_s": v.duration_s,
            "frames": v.frames, "distance_m": v.distance_m, "track_points": len(v.track),
            "samples": int(np.count_nonzero(mine)), "max_co2": _max_co2(samples, mine),
            "modes": [{"t_s": t, "mode": m} for t, m in v.modes],
            "arming": [{"t_s": t, "armed": a} for t, a in v.arming],
            "link_gaps": v.gaps,
            "losses": [t for t, s in rec.losses if s == v.sysid],
            "returns": [t for t, s in rec.returns if s == v.sysid],
            "home": None if v.home is None else {"lat_deg": v.home[0], "lon_deg": v.home[1],
                                                 "alt_amsl_m": v.home[2]},
            "statustexts": len(v.statustexts),
        })
    start = rec.start_unix_s
    out = {
        "file": str(path), "bytes": stats.bytes_total,
        "start_unix_s": start,
        "start": None if not start else datetime.fromtimestamp(start, tz=UTC).isoformat(
            timespec="milliseconds"),
        "duration_s": rec.end_s - rec.window_s[0] if rec.frames else 0.0,
        "window": {"from_s": rec.window_s[0], "to_s": rec.window_s[1]},
        "frames": rec.frames, "decoded": rec.messages, "damage": stats.as_dict(),
        "origin": None if frame is None else {"lat_deg": frame.origin.lat_deg,
                                              "lon_deg": frame.origin.lon_deg,
                                              "alt_amsl_m": frame.origin.alt_amsl_m},
        "vehicles": vehicles,
        "gcs_sysids": sorted(rec.gcs_sysids),
        "duplicates": rec.duplicates,
        "commands": {"count": len(rec.commands), "by_command": by_name,
                     "guided_targets": len(rec.targets),
                     "acks": len(rec.acks)},
        "losses": [{"t_s": t, "sysid": s} for t, s in rec.losses],
        "returns": [{"t_s": t, "sysid": s} for t, s in rec.returns],
        "heals": heals, "heir_moves": moves,
        "samples_count": len(samples), "max_co2": _max_co2(samples),
        "source_estimate": None, "truth": None,
    }
    if fit is not None:
        est = {k: v for k, v in fit.items() if k != "bootstrap_max_xy_m"}
        if frame is not None:
            for key in ("max", "source"):
                la, lo, _ = frame.to_global(*fit[f"{key}_xy_m"], 0.0)
                est[f"{key}_lat_deg"], est[f"{key}_lon_deg"] = float(la), float(lo)
        out["source_estimate"] = est
    if truth is not None and truth.get("true_max_xy_m"):
        tx, ty = (float(v) for v in truth["true_max_xy_m"])
        t = {"true_max_xy_m": [tx, ty], "from": "summary.json of the run folder",
             "run_estimate": truth.get("estimate"), "fit_max_to_true_m": None,
             "best_sample_to_true_m": None}
        if fit is not None:
            t["fit_max_to_true_m"] = math.hypot(fit["max_xy_m"][0] - tx, fit["max_xy_m"][1] - ty)
        mx = out["max_co2"]
        if mx is not None and math.isfinite(mx["x_m"]):
            t["best_sample_to_true_m"] = math.hypot(mx["x_m"] - tx, mx["y_m"] - ty)
        out["truth"] = t
    return _jsonable(out)


def summary_text(s: dict) -> str:
    """A few human lines about a replay summary."""
    lines = [f"{s['file']}: {s['frames']} frames, {s['duration_s']:.1f} s from {s['start'] or '?'}"]
    for v in s["vehicles"]:
        gaps = v["link_gaps"]
        lost = sum(1 for g in gaps if g["state"] == "LOST")
        mx = v["max_co2"]
        modes = " > ".join(m["mode"] for m in v["modes"][:6]) + (" ..." if len(v["modes"]) > 6 else "")
        lines.append(
            f"  vehicle {v['sysid']} ({v['type']}, {v['autopilot']}): {v['duration_s']:.1f} s, "
            f"{v['distance_m']:.0f} m flown, {v['samples']} samples"
            + (f", max {mx['ppm']:.1f} ppm" if mx else "")
            + f", {len(gaps)} link gaps ({lost} LOST); modes {modes or '-'}")
    c = s["commands"]
    lines.append(f"  commands sent: {c['count']} ({', '.join(f'{k} {n}' for k, n in c['by_command'].items()) or '-'})"
                 f", {c['guided_targets']} guided targets")
    if s["losses"]:
        lines.append("  losses: " + ", ".join(f"{x['sysid']} at {x['t_s']:.1f} s" for x in s["losses"]))
    for h in s["heals"]:
        movers = ", ".join(str(m["sysid"]) for m in h["moves"]) or "none (nothing to heal)"
        rec = "n/a" if h["recovery_s"] is None else f"{h['recovery_s']:.1f} s"
        lines.append(f"  heal after loss of {h['loss']['sysid']}: heir moves by {movers}; recovery {rec}")
    mx = s["max_co2"]
    if mx:
        lines.append(f"  max CO2 {mx['ppm']:.1f} ppm by {mx['sysid']} at {mx['lat_deg']:.7f}, "
                     f"{mx['lon_deg']:.7f} (t {mx['t_s']:.1f} s)")
    e = s["source_estimate"]
    if e:
        sd = e.get("std") or {}
        lines.append(f"  plume fit: maximum at x {e['max_xy_m'][0]:.1f} m, y {e['max_xy_m'][1]:.1f} m"
                     f" (+-{sd.get('max_x_m', float('nan')):.1f}, {sd.get('max_y_m', float('nan')):.1f}),"
                     f" wind from {e['wind_from_deg']:.0f} deg, background {e['background_ppm']:.1f} ppm")
    t = s["truth"]
    if t and t["fit_max_to_true_m"] is not None:
        lines.append(f"  true maximum at x {t['true_max_xy_m'][0]:.1f}, y {t['true_max_xy_m'][1]:.1f}: "
                     f"fit {t['fit_max_to_true_m']:.2f} m away, best sample "
                     f"{t['best_sample_to_true_m']:.2f} m away")
    return "\n".join(lines)


# --------------------------------------------------------------------------- files


def _cell(v) -> str:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.8f}".rstrip("0").rstrip(".")
    return str(v)


def _write_csv(f, fields: tuple[str, ...], rows: np.ndarray) -> None:
    w = csv.writer(f, lineterminator="\n")
    w.writerow(fields)
    for r in _rows(rows):
        w.writerow([_cell(x) for x in r])


def _pos(lon, lat, alt=None) -> list[float] | None:
    if not (math.isfinite(lon) and math.isfinite(lat)):
        return None
    p = [round(lon, 8), round(lat, 8)]
    if alt is not None and math.isfinite(alt):
        p.append(round(alt, 3))
    return p


def _geojson_features(samples: np.ndarray, tracks: np.ndarray, summary: dict) -> Iterator[dict]:
    alt0 = (summary.get("origin") or {}).get("alt_amsl_m")
    for r in _rows(samples):
        p = _pos(r[3], r[2], None if alt0 is None else alt0 + r[4])
        yield {"type": "Feature", "geometry": None if p is None else {"type": "Point", "coordinates": p},
               "properties": {"kind": "sample", "t_s": r[0], "sysid": int(r[1]), "co2_ppm": r[7],
                              "alt_rel_m": r[4]}}
    for sysid, pts in _by_sysid(tracks).items():
        coords = [c for c in (_pos(p[3], p[2], p[4]) for p in _rows(pts)) if c is not None]
        if not coords:
            continue
        geom = ({"type": "LineString", "coordinates": coords} if len(coords) >= 2
                else {"type": "Point", "coordinates": coords[0]})
        yield {"type": "Feature", "geometry": geom,
               "properties": {"kind": "track", "sysid": sysid, "points": len(coords),
                              "t_start_s": float(pts[0, 0]), "t_end_s": float(pts[-1, 0])}}
    e = summary.get("source_estimate")
    if e and "max_lat_deg" in e:
        for key in ("max", "source"):
            yield {"type": "Feature",
                   "geometry": {"type": "Point", "coordinates": _pos(e[f"{key}_lon_deg"], e[f"{key}_lat_deg"])},
                   "properties": {"kind": f"fit_{key}", "x_m": e[f"{key}_xy_m"][0], "y_m": e[f"{key}_xy_m"][1]}}


def _geojson_text(samples: np.ndarray, tracks: np.ndarray, summary: dict) -> Iterator[str]:
    yield '{"type":"FeatureCollection","features":['
    for k, feat in enumerate(_geojson_features(samples, tracks, summary)):
        yield ("," if k else "") + json.dumps(_jsonable(feat), allow_nan=False, separators=(",", ":"))
    yield "]}\n"


def build_geojson(samples: np.ndarray, tracks: np.ndarray, summary: dict) -> dict:
    """RFC 7946 FeatureCollection: samples, tracks, the fitted maximum/source."""
    return {"type": "FeatureCollection",
            "features": [_jsonable(f) for f in _geojson_features(samples, tracks, summary)]}


def _kml_text(samples: np.ndarray, tracks: np.ndarray, summary: dict) -> Iterator[str]:
    """KML 2.2 document: a folder of tracks (absolute altitude) and one of samples."""
    yield f'<?xml version="1.0" encoding="utf-8"?>\n<kml xmlns="{KML_NS}"><Document>'
    yield f"<name>{escape('locus replay: ' + Path(summary['file']).name)}</name>"
    yield "<Folder><name>tracks</name>"
    for sysid, pts in _by_sysid(tracks).items():
        coords = " ".join(f"{p[3]:.8f},{p[2]:.8f},{p[4]:.2f}" for p in _rows(pts) if math.isfinite(p[2]))
        yield (f"<Placemark><name>vehicle {sysid}</name><LineString><altitudeMode>absolute</altitudeMode>"
               f"<coordinates>{coords}</coordinates></LineString></Placemark>")
    yield "</Folder><Folder><name>CO2 samples</name>"
    alt0 = (summary.get("origin") or {}).get("alt_amsl_m") or 0.0
    for r in _rows(samples):
        if not (math.isfinite(r[2]) and math.isfinite(r[3])):
            continue
        data = "".join(f"<Data name={quoteattr(k)}><value>{val}</value></Data>" for k, val in (
            ("sysid", int(r[1])), ("t_s", f"{r[0]:.3f}"), ("co2_ppm", f"{r[7]:.3f}")))
        yield (f"<Placemark><name>{r[7]:.1f} ppm</name><ExtendedData>{data}</ExtendedData>"
               f"<Point><altitudeMode>absolute</altitudeMode>"
               f"<coordinates>{r[3]:.8f},{r[2]:.8f},{alt0 + r[4]:.2f}</coordinates></Point></Placemark>")
    yield "</Folder>"
    e = summary.get("source_estimate")
    if e and "max_lat_deg" in e:
        yield (f"<Placemark><name>fitted plume maximum</name><Point>"
               f"<coordinates>{e['max_lon_deg']:.8f},{e['max_lat_deg']:.8f},0</coordinates></Point></Placemark>")
    yield "</Document></kml>\n"


def build_kml(samples: np.ndarray, tracks: np.ndarray, summary: dict) -> bytes:
    """KML 2.2 document: a folder of tracks (absolute altitude) and one of samples."""
    return "".join(_kml_text(samples, tracks, summary)).encode("utf-8")


def _formation_times(summary: dict, chosen: list[float] | None) -> list[float]:
    if chosen:
        return chosen
    times = [x["t_s"] for x in summary["losses"]]
    times += [h["end_s"] for h in summary["heals"] if h["end_s"] is not None]
    return times[:8]


def _position_at(tracks_by: dict[int, np.ndarray], t: float) -> list[tuple[int, float, float]]:
    out = []
    for sysid, a in tracks_by.items():
        if a[0, 0] - 1.5 <= t <= a[-1, 0] + 1.5:
            k = int(np.argmin(np.abs(a[:, 0] - t)))
            out.append((sysid, a[k, 6], a[k, 7]))
    return out


def _write_map(f, samples, tracks, summary, fit, formation_at) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(9.0, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    by = _by_sysid(tracks)
    for sysid, a in by.items():
        ax.plot(a[:, 6], a[:, 7], color="0.55", lw=0.8, alpha=0.8, zorder=2)
        ax.annotate(str(sysid), (a[-1, 6], a[-1, 7]), fontsize=7, color="0.3")
    handles = [Line2D([], [], color="0.55", lw=0.8, label="tracks (1 Hz)")]
    ok = samples[np.isfinite(samples[:, 5]) & np.isfinite(samples[:, 7])]
    ok = ok[np.argsort(ok[:, 7], kind="stable")]  # the highest drawn last, on top
    if len(ok):
        sc = ax.scatter(ok[:, 5], ok[:, 6], c=ok[:, 7], cmap="viridis",
                        s=6 if len(ok) > 1000 else 10, linewidths=0, zorder=3, rasterized=True)
        fig.colorbar(sc, ax=ax, label="CO2 (ppm)", shrink=0.8)
    times = _formation_times(summary, formation_at)
    for t in times:
        pts = _position_at(by, t)
        if len(pts) >= 2:
            xy = np.array([p[1:] for p in pts])
            ax.scatter(xy[:, 0], xy[:, 1], s=28, facecolors="none", edgecolors="tab:orange", zorder=4)
            ax.annotate(f"{t:.0f} s", (xy[:, 0].mean(), xy[:, 1].max()), fontsize=7, color="tab:orange")
    if times:
        handles.append(Line2D([], [], marker="o", ls="", markerfacecolor="none", color="tab:orange",
                              label="formation at " + ", ".join(f"{t:.0f}" for t in times) + " s"))
    for x in summary["losses"]:
        a = by.get(x["sysid"])
        if a is not None:
            k = int(np.searchsorted(a[:, 0], x["t_s"]) - 1)
            k = max(0, min(k, len(a) - 1))
            ax.plot(a[k, 6], a[k, 7], marker="X", ms=10, color="tab:red", markeredgecolor="k", ls="", zorder=6)
    if summary["losses"]:
        handles.append(Line2D([], [], marker="X", ls="", color="tab:red", markeredgecolor="k", label="lost"))
    frame_o = summary.get("origin")
    if summary["heir_moves"] and frame_o:
        fr = LocalFrame(GlobalPoint(frame_o["lat_deg"], frame_o["lon_deg"], frame_o["alt_amsl_m"]))
        for m in summary["heir_moves"]:
            (x0,), (y0,) = _local(fr, [m["from"]["lat_deg"]], [m["from"]["lon_deg"]])
            (x1,), (y1,) = _local(fr, [m["to"]["lat_deg"]], [m["to"]["lon_deg"]])
            ax.annotate("", (x1, y1), (x0, y0), arrowprops={"arrowstyle": "->", "color": "tab:purple", "lw": 1.5},
                        zorder=7)
        handles.append(Line2D([], [], color="tab:purple", lw=1.5, label="heir move"))
    if fit is not None:
        cloud = np.array(fit.get("bootstrap_max_xy_m") or [], dtype=float).reshape(-1, 2)
        if len(cloud):
            ax.scatter(cloud[:, 0], cloud[:, 1], s=4, color="gold", alpha=0.6, zorder=7)
        ax.plot(*fit["max_xy_m"], marker="*", ms=16, color="gold", markeredgecolor="k", ls="", zorder=8)
        ax.plot(*fit["source_xy_m"], marker="s", ms=6, color="gold", markeredgecolor="k", ls="", zorder=8)
        th = math.radians(fit["wind_towards_deg"])
        sx, sy = fit["source_xy_m"]
        ax.annotate("", (sx + 10 * math.cos(th), sy + 10 * math.sin(th)), (sx, sy),
                    arrowprops={"arrowstyle": "->", "color": "k", "lw": 1}, zorder=8)
        handles += [Line2D([], [], marker="*", ls="", color="gold", markeredgecolor="k", ms=11,
                           label=f"fitted maximum ({fit.get('bootstrap', 0)} bootstrap fits)"),
                    Line2D([], [], marker="s", ls="", color="gold", markeredgecolor="k", ms=6,
                           label="fitted source, wind arrow")]
    t = summary.get("truth")
    if t:
        ax.plot(*t["true_max_xy_m"], marker="+", ms=16, mew=2, color="tab:red", ls="", zorder=9)
        handles.append(Line2D([], [], marker="+", ls="", color="tab:red", mew=2, ms=11, label="true maximum"))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(True, color="0.92", lw=0.6, zorder=0)
    ax.set_title(f"replay of {Path(summary['file']).name}: {len(summary['vehicles'])} vehicles, "
                 f"{summary['samples_count']} samples", fontsize=10)
    ax.legend(handles=handles, fontsize=7, loc="best", framealpha=0.8)
    fig.savefig(f, format="png", dpi=90)


def _write_timeseries(f, samples, tracks, summary) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 5.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for v in summary["vehicles"]:
        sid = v["sysid"]
        tr = tracks[tracks[:, 1] == sid]
        if len(tr):
            line, = ax1.plot(tr[:, 0], tr[:, 5], lw=0.9, label=f"{sid}")
            colour = line.get_color()
        else:
            colour = None
        sm = samples[samples[:, 1] == sid]
        if len(sm):
            ax2.plot(sm[:, 0], sm[:, 7], lw=0.7, color=colour, label=f"{sid}")
    for x in summary["losses"]:
        for ax in (ax1, ax2):
            ax.axvline(x["t_s"], color="tab:red", lw=0.8, ls="--")
    ax1.set_ylabel("altitude above home (m)")
    ax2.set_ylabel("CO2 (ppm)")
    ax2.set_xlabel("time from log start (s); dashed: losses")
    for ax in (ax1, ax2):
        ax.grid(True, color="0.92")
    if summary["vehicles"]:
        ax1.legend(title="sysid", fontsize=7, ncol=min(10, len(summary["vehicles"])), loc="best")
    fig.savefig(f, format="png", dpi=90)


def write_replay_folder(out_dir: Path, summary: dict, samples: np.ndarray, tracks: np.ndarray,
                        fit: dict | None, formation_at: list[float] | None = None) -> dict[str, Path]:
    """Write the replay's files into the existing folder ``out_dir``; never overwrite.

    Args:
        samples, tracks: the tables of :func:`local_tables`.

    Raises:
        FileExistsError: one of the files is already there (nothing is written then).
    """
    paths = {k: Path(out_dir) / n for k, n in FILE_NAMES.items()}
    for p in paths.values():
        if p.exists() or p.is_symlink():
            raise FileExistsError(f"{p} already exists; not overwriting it")
    writers = {
        "summary": lambda f: f.write(json.dumps(summary, indent=2, allow_nan=False) + "\n"),
        "samples": lambda f: _write_csv(f, SAMPLE_FIELDS, samples),
        "tracks": lambda f: _write_csv(f, TRACK_FIELDS, tracks),
        "geojson": lambda f: f.writelines(_geojson_text(samples, tracks, summary)),
        "kml": lambda f: f.writelines(_kml_text(samples, tracks, summary)),
    }
    for key, write in writers.items():
        with open(paths[key], "x", encoding="utf-8", newline="") as f:
            write(f)
    for key, draw in (("map", lambda f: _write_map(f, samples, tracks, summary, fit, formation_at)),
                      ("timeseries", lambda f: _write_timeseries(f, samples, tracks, summary))):
        f = open(paths[key], "xb")  # noqa: SIM115 - removed if drawing fails
        try:
            with f:
                draw(f)
        except BaseException:
            paths[key].unlink(missing_ok=True)
            raise
    return paths
