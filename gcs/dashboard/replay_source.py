"""What the dashboard shows in replay: a reconstructed flight, at a time the operator picks.

:class:`ReplaySource` is the dashboard server's source during ``locus replay --dashboard``.
It holds what the replay reconstructed (:class:`gcs.replay.Reconstruction`, with local
positions from :func:`gcs.flightdata.local_tables` and the heir moves from
:func:`gcs.replay.heir_moves`) and answers "what did the ground station know at time t":
each vehicle's position (the 1 Hz track, interpolated), heading, mode, arming, link state
(by the replay's link gaps, the live STALE/LOST thresholds), last CO2 reading; the samples
and events up to t; the heir moves under way, drawn as arrows to their slots. For a flight
of ours the table also shows, as the live one does, each vehicle's LoCUS role (slot, level,
parent, heir) from the journal beside the tlog (:func:`journal_roles`: the strategy rebuilt
and fed what it was fed in flight), and every log's battery from its SYS_STATUS frames
(:func:`battery_series`).

Its actions are the replay's controls: ``play``, ``pause``, ``speed`` and ``seek``. The
replay clock runs on wall time scaled by the speed; seeking backwards starts a new
generation, so the pages are sent the samples and events again from the start.
"""

from __future__ import annotations

import bisect
import math
import time

import numpy as np

from gcs.flightdata import SAMPLE_FIELDS
from gcs.replay_clock import LOG_START, TimeOrigin

__all__ = ["ReplaySource", "battery_series", "contact_threshold_ppm", "journal_roles", "run_config"]

TRAIL_S = 120.0
MAX_SAMPLES_SHOWN = 20_000
MAX_STATUSTEXTS = 200  # per vehicle
STATUSTEXT_REPEAT_S = 10.0


class _Track:
    """One vehicle's local track as arrays (t, x, y, z), interpolated at any time.

    Args:
        rows: its rows of :func:`gcs.flightdata.local_tables`'s tracks (t, sysid, lat,
            lon, alt AMSL, alt rel, x, y, time_boot_ms).
    """

    def __init__(self, rows: np.ndarray):
        self.t, self.x, self.y, self.z = rows[:, 0], rows[:, 6], rows[:, 7], rows[:, 5]

    def at(self, t: float) -> tuple[float, float, float] | None:
        if not len(self.t) or t < self.t[0]:
            return None
        t = min(t, float(self.t[-1]))
        return (float(np.interp(t, self.t, self.x)), float(np.interp(t, self.t, self.y)),
                float(np.interp(t, self.t, self.z)))

    def heading_deg(self, t: float) -> float | None:
        k = int(np.searchsorted(self.t, t, side="right"))
        for j in range(min(k, len(self.t) - 1), 0, -1):  # the last step that moved
            dx, dy = self.x[j] - self.x[j - 1], self.y[j] - self.y[j - 1]
            if math.hypot(dx, dy) > 0.05:
                return math.degrees(math.atan2(dx, dy)) % 360.0
        return None

    def trail(self, t: float) -> list[list[float]]:
        i, j = np.searchsorted(self.t, [t - TRAIL_S, t], side="right")
        return [[round(float(x), 2), round(float(y), 2)] for x, y in zip(self.x[i:j], self.y[i:j])]


class _Steps:
    """A value that changes at times: (time, value) pairs in time order."""

    def __init__(self, pairs, default=None):
        self.t = [float(p[0]) for p in pairs]
        self.values = [p[1] for p in pairs]
        self.default = default

    def at(self, t: float):
        k = bisect.bisect_right(self.t, t)
        return self.values[k - 1] if k else self.default


class ReplaySource:
    """The dashboard's view of a replayed flight.

    Args:
        rec: the reconstruction.
        frame: the local frame (origin) of the map, or None when the log has no position.
        samples, tracks: :func:`gcs.flightdata.local_tables` of ``rec`` (arrays, one
            row per sample / track point, by time).
        moves, heals: :func:`gcs.replay.heir_moves` of ``rec``.
        truth: the run's ``summary.json`` for a flight of ours (true maximum), or None.
        fit: the plume fit (the estimate drawn at the end), or None.
        clock: wall clock (seconds), for the tests.
        roles: :func:`journal_roles` (the formation over time), or None.
        battery: :func:`battery_series`, or None.
        losses: (t_s, sysid) of the flight's own losses, from its journal (what the
            strategy was told, at the flight's times), for the events; None: the replay's
            link judgement (``rec.losses``), the only one for other logs. With a journal, a
            LOST the replay judged that the flight did not is shown as a link event.
        origin: what the page's times count from (:func:`gcs.replay_clock.replay_origin`:
            a flight of ours from its mission start, as live; any other log from its first
            record, the default). Every time the page is sent or sends (clock, events,
            scrubber, seek) is on it; the source keeps the log's clock inside.
    """

    actions = frozenset({"play", "pause", "speed", "seek"})

    def __init__(self, rec, frame, samples, tracks, moves: list[dict],
                 heals: list[dict], *, truth: dict | None = None, fit: dict | None = None,
                 contact_ppm: float | None = None, clock=time.monotonic,
                 roles: list[tuple[float, dict]] | None = None,
                 battery: dict[int, list[tuple[float, float, float]]] | None = None,
                 origin: TimeOrigin | None = None, losses: list[tuple[float, int]] | None = None):
        self.rec, self.frame = rec, frame
        start = getattr(rec, "start_unix_s", None)
        self.origin = origin or TimeOrigin(0.0, start, LOG_START, "log", start,
                                           float(getattr(rec, "time_scale", 1.0) or 1.0))
        self._roles = _Steps(roles or [], {})
        self._battery = {sid: _Steps([(t, (pct, v)) for t, pct, v in rows], (None, None))
                         for sid, rows in (battery or {}).items()}
        self.duration_s = float(rec.end_s)
        self.generation = 0
        self.playing = False
        self.speed = 10.0
        self._clock = clock
        self._t0, self._anchor = 0.0, clock()
        self._truth = truth
        self._fit = fit
        tracks = np.asarray(tracks, dtype=float).reshape(-1, 9)
        samples = np.asarray(samples, dtype=float).reshape(-1, len(SAMPLE_FIELDS))
        self._tracks = {sid: _Track(tracks[tracks[:, 1] == sid]) for sid in rec.vehicles}
        self._modes = {sid: _Steps(v.modes, "-") for sid, v in rec.vehicles.items()}
        self._armed = {sid: _Steps(v.arming, False) for sid, v in rec.vehicles.items()}
        self._co2 = {sid: _Steps(samples[samples[:, 1] == sid][:, [0, 7]].tolist()) for sid in rec.vehicles}
        cols = np.round(samples[:, [0, 1, 5, 6, 7]], 2)
        # the best reading up to each sample (the running estimate), over every sample
        ok = np.isfinite(cols[:, 2:5]).all(axis=1)  # a reading with a place
        ppm = np.where(ok, cols[:, 4], -np.inf)
        best = np.maximum.accumulate(ppm) if len(ppm) else ppm
        better = ppm > np.concatenate(([-np.inf], best[:-1]))  # the first reading of each new best
        self._best_row = np.maximum.accumulate(np.where(better, np.arange(len(ppm)), 0))
        self._best_ppm = ppm
        # times unrounded: a reading 4 ms before the end (or before a seek) is shown by then
        self._all_t = samples[:, 0].copy()
        self._all = cols
        # the map draws at most MAX_SAMPLES_SHOWN readings: every k-th one of a huge log
        stride = max(1, math.ceil(len(cols) / MAX_SAMPLES_SHOWN))
        self.samples_stride = stride
        self._sample_rows = [[round(self.origin.shown(t), 2), int(s), x, y, v]  # on the page's clock
                             for t, s, x, y, v in cols[::stride].tolist()]
        self._sample_t = samples[::stride, 0].tolist()
        self._moves = moves
        self._losses = losses
        self._events = self._build_events(heals, contact_ppm)
        self._event_t = [self.origin.log_time(e["t_s"]) for e in self._events]  # the log's clock
        self._shown_t = 0.0

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        t = self._t0 + ((self._clock() - self._anchor) * self.speed if self.playing else 0.0)
        if t >= self.duration_s:
            t, self.playing = self.duration_s, False
            self._t0, self._anchor = t, self._clock()
        return max(0.0, t)

    def _set_time(self, t: float) -> None:
        self._t0, self._anchor = min(max(0.0, t), self.duration_s), self._clock()

    # ------------------------------------------------------------------ source protocol
    def static(self) -> dict:
        doc: dict = {"mode": "replay", "algorithm": "-", "sysids": sorted(self.rec.vehicles), "fence": None,
                     "origin": None, "truth": None, "duration_s": self.duration_s,
                     # what the clock, the scrubber and the events count from
                     "clock": {"label": self.origin.label, "source": self.origin.source,
                               "text": self.origin.describe(), "unix_s": self.origin.unix_s,
                               "start_s": round(self.origin.shown(0.0), 2),
                               "end_s": round(self.origin.shown(self.duration_s), 2)}}
        if self.frame is not None:
            o = self.frame.origin
            doc["origin"] = {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_amsl_m": o.alt_amsl_m}
        truth = self._truth or {}
        true_max = truth.get("true_max_xy_m")
        if isinstance(true_max, list) and len(true_max) == 2:
            doc["truth"] = {"max_xy_m": true_max, "outline_m": []}
        cfg = run_config(truth).get("preflight")
        if isinstance(cfg, dict) and cfg.get("fence_enable"):
            doc["fence"] = {"radius_m": cfg.get("fence_radius_m"), "alt_max_m": cfg.get("fence_alt_max_m")}
        return doc

    def samples(self) -> list[list]:
        if self._shown_t >= self.duration_s:  # the end of the log shows every reading
            return self._sample_rows
        return self._sample_rows[:bisect.bisect_right(self._sample_t, self._shown_t)]

    def events(self) -> list[dict]:
        return self._events[:bisect.bisect_right(self._event_t, self._shown_t)]

    def snapshot(self) -> dict:
        t = self.now()
        if t < self._shown_t:  # rewound: the pages start again from the beginning
            self.generation += 1
        self._shown_t = t
        rows = [self._vehicle(sid, t) for sid in sorted(self.rec.vehicles)]
        estimate = None
        if t >= self.duration_s and self._fit and self._fit.get("max_xy_m"):  # the fit, at the end
            x, y = self._fit["max_xy_m"]
            estimate = {"x": x, "y": y, "ppm": self._fit.get("background_ppm", 0.0) + self._fit["peak_ppm"],
                        "fit": True}
        else:
            k = int(np.searchsorted(self._all_t, t, side="right"))
            if k and self._best_ppm[self._best_row[k - 1]] > -np.inf:
                _t, _s, x, y, v = self._all[self._best_row[k - 1]].tolist()
                estimate = {"x": x, "y": y, "ppm": v}
        lost = sum(1 for r in rows if r["lost"])
        heals = sum(1 for e in self.events() if e["kind"] == "healed")
        o = self.origin
        utc = o.utc_of(t)
        return {"t_s": round(o.shown(t), 2), "paused": False,
                "unix_s": None if utc is None else round(utc, 3),  # the wall clock's, as the stamps
                "headline": {"phase": "replay" + (" (playing)" if self.playing else ""),
                             "waypoints": None, "losses": lost, "heals": heals},
                "vehicles": rows,
                "trails": {str(sid): tr.trail(t) for sid, tr in self._tracks.items()},
                "waypoint": None, "spiral": [], "estimate": estimate,
                "replay": {"t_s": round(o.shown(t), 2), "duration_s": round(self.duration_s, 2),
                           "start_s": round(o.shown(0.0), 2), "end_s": round(o.shown(self.duration_s), 2),
                           "origin": o.label, "playing": self.playing, "speed": self.speed}}

    async def act(self, name: str, msg: dict) -> dict:
        if name == "play":
            t = self.now()
            if t >= self.duration_s:
                t = 0.0
            self.playing = True
            self._set_time(t)
            return {"text": f"playing at {self.speed:g}x"}
        if name == "pause":
            self._set_time(self.now())
            self.playing = False
            return {"text": f"paused at {self.origin.shown(self._t0):.1f} s"}
        if name == "speed":
            speed = _number(msg, "speed")
            if not 0 < speed <= 1000:
                raise ValueError(f"speed must be within (0, 1000], got {speed:g}")
            self._set_time(self.now())
            self.speed = speed
            return {"text": f"speed {speed:g}x"}
        if name == "seek":
            t = _number(msg, "t_s")  # on the page's clock
            self._set_time(self.origin.log_time(t))
            return {"text": f"at {self.origin.shown(self._t0):.1f} s"}
        raise ValueError(f"unknown action {name!r}")

    # ------------------------------------------------------------------ helpers
    def _vehicle(self, sid: int, t: float) -> dict:
        v = self.rec.vehicles[sid]
        row: dict = {"sysid": sid, "slot": None, "level": None, "parent": None, "heir": None,
                     "mode": self._modes[sid].at(t), "armed": self._armed[sid].at(t), "battery": None,
                     "link": "CONNECTED", "age": None, "co2": self._co2[sid].at(t), "lost": False}
        role = self._roles.at(t).get(sid)
        if role is not None:
            row.update(slot=role[0], level=role[1], parent=role[2], heir=role[3])
        if sid in self._battery:
            row["battery"], row["battery_v"] = self._battery[sid].at(t)
        if t < v.first_s:
            row["link"] = "-"
        for g in v.gaps:
            end = g["end_s"] if g["end_s"] is not None else math.inf
            if g["stale_at_s"] <= t < end:
                lost = g["lost_at_s"] is not None and t >= g["lost_at_s"]
                row.update(link="LOST" if lost else "STALE", age=round(t - g["start_s"], 1), lost=lost)
        p = self._tracks[sid].at(t)
        if p is not None:
            row.update(x=round(p[0], 2), y=round(p[1], 2), z=round(p[2], 2),
                       heading_deg=round(self._tracks[sid].heading_deg(t) or 0.0, 1))
        for m in self._moves:
            if m["sysid"] == sid and m["descend_s"] <= t < (m["arrived_s"] or self.duration_s):
                to = self._local(m["to"]["lat_deg"], m["to"]["lon_deg"])
                if to is not None:
                    row["heir_to"] = [round(to[0], 2), round(to[1], 2)]
        return row

    def _local(self, lat: float, lon: float) -> tuple[float, float] | None:
        if self.frame is None:
            return None
        x, y, _ = self.frame.to_local(lat, lon, self.frame.origin.alt_amsl_m)
        return float(x), float(y)

    def _at(self, sysids: list[int], t: float) -> tuple[float | None, float | None]:
        ps = [p for p in (self._tracks[s].at(t) for s in sysids if s in self._tracks) if p is not None]
        if not ps:
            ps = [p for p in (tr.at(t) for tr in self._tracks.values()) if p is not None]
        if not ps:
            return None, None
        return round(float(np.mean([p[0] for p in ps])), 2), round(float(np.mean([p[1] for p in ps])), 2)

    def _build_events(self, heals: list[dict], contact_ppm: float | None) -> list[dict]:
        ev: list[tuple[float, str, str, list[int]]] = []
        for v in self.rec.vehicles.values():
            ev.append((v.first_s, "info", f"vehicle {v.sysid} heard", [v.sysid]))
            first_arm = True
            for t, armed in v.arming:
                if armed and first_arm:
                    ev.append((t, "takeoff", f"take-off: vehicle {v.sysid} armed", [v.sysid]))
                    first_arm = False
                elif not armed:
                    ev.append((t, "info", f"vehicle {v.sysid} disarmed", [v.sysid]))
            for t, mode in v.modes:
                ev.append((t, "rtl" if mode == "RTL" else "info", f"vehicle {v.sysid} mode {mode}", [v.sysid]))
            for g in v.gaps:
                ev.append((g["stale_at_s"], "link", f"vehicle {v.sysid} link STALE", [v.sysid]))
            last: dict[str, float] = {}  # an autopilot repeating itself is one event per 10 s
            kept = 0
            for t, text in v.statustexts:
                if t - last.get(text, -math.inf) >= STATUSTEXT_REPEAT_S and kept < MAX_STATUSTEXTS:
                    ev.append((t, "info", f"vehicle {v.sysid}: {text}", [v.sysid]))
                    kept += 1
                last[text] = t
        if self._losses is None:
            for t, sid in self.rec.losses:
                ev.append((t, "loss", f"lost: {sid}", [sid]))
        else:  # the flight's own losses; the replay's link watch beside them
            for t, sid in self._losses:
                ev.append((t, "loss", f"lost: {sid}", [sid]))
            for t, sid in self.rec.losses:
                if not any(s == sid and abs(t - u) < 30.0 for u, s in self._losses):
                    ev.append((t, "link", f"vehicle {sid} link LOST in the log (the flight did not lose it)",
                               [sid]))
        for t, sid in self.rec.returns:
            ev.append((t, "reinsert", f"vehicle {sid} is back", [sid]))
        for m in self._moves:
            loss = m["loss"]["sysid"] if m.get("loss") else "?"
            if m.get("reason"):  # from the flight's journal: what the strategy decided
                text = f"{m['reason']}: vehicle {m['sysid']} to slot {m['to_slot']} (loss of {loss})"
                kind = {"heir": "heir", "rebalance": "rebalance"}.get(m["reason"], "reinsert")
            else:  # other software's log: the shape of its guided targets cannot tell
                text = f"heir or rebalance: vehicle {m['sysid']} moves to a new slot (after the loss of {loss})"
                kind = "heir"
            ev.append((m["descend_s"], kind, text, [m["sysid"]]))
        for h in heals:
            if h.get("end_s") is not None:
                text = f"healed in {h['recovery_s']:.1f} s (loss of {h['loss']['sysid']})"
                ev.append((h["end_s"], "healed", text, [m["sysid"] for m in h["moves"]]))
        if contact_ppm is not None:
            above = np.flatnonzero(self._all[:, 4] >= contact_ppm)
            if len(above):
                t, sid, _x, _y, ppm = self._all[above[0]].tolist()
                ev.append((t, "contact", f"plume contact: {ppm:.1f} ppm at vehicle {int(sid)}", [int(sid)]))
        ev.append((self.duration_s, "done", "end of the log", []))
        ev.sort(key=lambda e: e[0])
        out = []
        for t, kind, text, sysids in ev:
            x, y = self._at(sysids, t)
            out.append({"t_s": round(self.origin.shown(t), 2), "kind": kind, "text": text, "x": x, "y": y,
                        "sysids": sysids})
        return out


def run_config(summary: dict | None) -> dict:
    """The flight's configuration from a run folder's ``summary.json`` ({} if not ours)."""
    extra = (summary or {}).get("extra")
    cfg = extra.get("config") if isinstance(extra, dict) else None
    return cfg if isinstance(cfg, dict) else {}


def contact_threshold_ppm(summary: dict | None) -> float | None:
    """The reading that counted as plume contact in that flight, or None."""
    survey = run_config(summary).get("survey")
    try:
        return float(survey["background_ppm"]) + float(survey["contact_ppm"])
    except (KeyError, TypeError, ValueError):
        return None


def _number(msg: dict, key: str) -> float:
    try:
        value = float(msg[key])
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{key} must be a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{key} must be finite")
    return value


def journal_roles(path, log_start_unix_s: float | None,
                  time_scale: float = 1.0) -> list[tuple[float, dict]] | None:
    """Each vehicle's role in the formation over a flight of ours, from its journal.

    The strategy is rebuilt from the journal's header and fed the journal's calls (as
    :func:`gcs.journal.moves_from_journal` does); after each call its tree is read.

    Returns:
        ``[(t_s, {sysid: (slot, level, parent, heir)}), ...]`` at every change, times on the
        log's clock (seconds from ``log_start_unix_s``); None when there is no journal, it
        has no start time or does not replay. ``time_scale``: the replay's
        (:attr:`gcs.replay.Reconstruction.time_scale`), as for the heir moves.
    """
    from gcs.config import ConfigError
    from gcs.journal import JournalError, encode_command, mission_start_in_log, rebuilt_strategy

    if log_start_unix_s is None:
        return None
    got = rebuilt_strategy(path)
    if got is None or got[0].entries[0].kind != "start":
        return None
    data, strategy = got
    try:
        off = mission_start_in_log(data.entries[0], log_start_unix_s, time_scale)
        out: list[tuple[float, dict]] = []
        last = None
        for e in data.entries:
            cmds = strategy.start(e.t_s) if e.kind == "start" else strategy.handle(e.obs)
            if [encode_command(c) for c in cmds] != e.commands:
                return None  # not the strategy that flew: no roles rather than wrong ones
            tree = {int(n.drone): (n.slot, n.level, n.parent, n.heir) for n in strategy.status().tree}
            if tree != last:
                out.append((e.t_s + off, tree))
                last = tree
        return out
    except (JournalError, ConfigError, KeyError, TypeError, ValueError):
        return None


def battery_series(tlog, log_start_unix_s: float | None,
                   time_scale: float = 1.0) -> dict[int, list[tuple[float, float, float]]]:
    """Each vehicle's battery (percentage, volts) over the log, at every change, from its
    SYS_STATUS frames: ``{sysid: [(t_s, pct, volts), ...]}`` (None where not reported);
    times on the replay's clock (``time_scale`` flight seconds per stamp second)."""
    from gcs.replay import fast_messages

    out: dict[int, list[tuple[float, float, float]]] = {}
    if log_start_unix_s is None:
        return out
    for t, m in fast_messages(tlog, types=("SYS_STATUS",)):
        sid = m.get_srcSystem()
        pct = None if m.battery_remaining < 0 else float(m.battery_remaining)
        volts = None if m.voltage_battery in (0, 65535) else round(m.voltage_battery / 1000.0, 2)
        rows = out.setdefault(sid, [])
        if not rows or rows[-1][1:] != (pct, volts):
            rows.append((round((t - log_start_unix_s) * time_scale, 2), pct, volts))
    return out
