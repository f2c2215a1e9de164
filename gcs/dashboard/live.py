"""What the dashboard shows during a flight, read from the fleet and the mission objects.

:class:`LiveSource` is the dashboard server's source during ``locus fly``. Each snapshot
reads the live objects: the fleet's vehicle states (position, mode, battery, link age),
the mission strategy (phase, formation tree, heirs, current waypoint, the spiral ahead,
best reading) and the runner (losses, samples). Positions are converted to the survey's
local frame in one pymap3d call per snapshot. Nothing is estimated here that the ground
station does not already know; the page only draws.

Its actions are the operator's: ``go`` (take off, before the mission; ``{"fewer": true}``
confirms taking off with fewer vehicles than expected), ``pause`` and ``resume`` (the swarm
holds; no new waypoints), ``abort`` (every vehicle returns home) and ``kill`` (disarm every
vehicle), each answered with a result per vehicle.

Before the mission is attached, :meth:`LiveSource.snapshot` shows the pre-flight: its
``headline.phase`` is ``"waiting for vehicles"``, ``"pre-flight"``, ``"awaiting go"`` or
``"pre-flight failed"``, and its ``preflight`` object is
:meth:`gcs.readiness.PreflightGate.state` (expected, awaiting_go, fewer_than_expected,
failure, and per vehicle its checks, its wait and what the autopilot says).

Each snapshot also carries the operator's alarms (:class:`gcs.alarms.AlarmWatch`: a lost
vehicle, a vehicle's own failsafe, a low battery, a GCS link in trouble), every one raised
so far with an id, so a page keeps each banner until its operator acknowledges it; and,
after a kill, ``kill``: who acknowledged the disarm and who did not.
"""

from __future__ import annotations

import math
import re
import time
from collections import deque

import numpy as np

from gcs.alarms import AlarmWatch

__all__ = ["LiveSource", "event_kind"]

TRAIL_S = 120.0  # seconds of trail per vehicle
TRAIL_EVERY_S = 1.0
SPIRAL_AHEAD = 16  # spiral points drawn ahead of the swarm while it searches

_KINDS = (  # (kind, pattern) for events logged as text only; the first match wins
    ("takeoff", r"^take-off"),
    ("contact", r"^plume contact"),
    ("loss", r"^lost: |out of the survey|no CO2 reading"),
    ("heir", r"^heir "),
    ("healing", r"^healing"),
    ("healed", r"^healed in"),
    ("rebalance", r"^rebalance"),
    ("reinsert", r"^re-insertion|is back"),
    ("done", r"^survey ended"),
    ("kill", r"^KILL|^killed"),
    ("failsafe", r"on its own: out of the survey|[Ff]ailsafe"),
    ("rtl", r"^bringing the swarm"),
    ("operator", r"^operator|^paused|^resumed"),
    ("link", r"^vehicle \d+ link "),
)


def event_kind(text: str) -> str:
    """The timeline's kind of a logged event line."""
    for kind, pattern in _KINDS:
        if re.search(pattern, text):
            return kind
    return "info"


class LiveSource:
    """The dashboard's view of a live flight.

    The source exists from the session's start (the page shows the vehicles being waited
    for and the pre-flight events); :meth:`attach` gives it the mission once it starts.
    """

    actions = frozenset({"go", "pause", "resume", "abort", "kill"})

    #: The pre-flight object before the session has one.
    NO_PREFLIGHT = {"expected": None, "awaiting_go": False, "fewer_than_expected": False, "failure": None,
                    "vehicles": []}

    def __init__(self) -> None:
        self.view = None
        self.preflight = None  # the session's gcs.readiness.PreflightGate, before the mission
        self.frame = None
        self.fence: dict | None = None
        self.truth: dict | None = None
        self.algorithm = "-"
        self.generation = 0
        self._events: list[dict] = []
        self._samples: list[list] = []
        self._trails: dict[int, deque] = {}
        self._last_trail = -math.inf
        self._heading: dict[int, float] = {}
        self._xy: dict[int, tuple[float, float]] = {}
        self.alarms = AlarmWatch()

    def attach(self, view, frame, *, fence: dict | None = None, truth: dict | None = None,
               algorithm: str = "locus") -> None:
        """The mission has started.

        Args:
            view: the session's display view (:class:`gcs.session._View`): fleet,
                strategy, runner and the vehicles flown.
            frame: the survey's local frame.
            fence: ``{"radius_m", "alt_max_m"}`` of the circular fence around home, or None.
            truth: on emulated flights, ``{"max_xy_m": [x, y], "outline_m": [[[x, y], ...]]}``.
        """
        self.view, self.frame, self.fence, self.truth, self.algorithm = view, frame, fence, truth, algorithm
        self._trails = {s: deque(maxlen=int(TRAIL_S / TRAIL_EVERY_S)) for s in view.sysids}
        self.generation += 1

    # ------------------------------------------------------------------ inputs
    @property
    def runner(self):
        return self.view.runner

    def add_event(self, t_s: float, text: str, **fields) -> None:
        """An event of the flight (the session's event log calls this)."""
        kind = fields.pop("kind", None) or event_kind(text)
        sysids = fields.get("sysids") or [int(x) for x in re.findall(r"vehicle (\d+)", text)]
        if kind == "loss" and not sysids:
            sysids = [int(x) for x in re.findall(r"\d+", text.partition(":")[2])]
        at = [self._xy[s] for s in sysids if s in self._xy] or list(self._xy.values())
        x = y = None
        if at:
            x, y = float(np.mean([p[0] for p in at])), float(np.mean([p[1] for p in at]))
        self._events.append({"t_s": round(float(t_s), 2), "kind": kind, "text": text, "x": x, "y": y,
                             "sysids": sysids})

    # ------------------------------------------------------------------ source protocol
    def static(self) -> dict:
        doc = {"mode": "live", "algorithm": self.algorithm, "fence": self.fence, "truth": self.truth,
               "sysids": list(self.view.sysids) if self.view is not None else [], "origin": None}
        if self.frame is not None:
            o = self.frame.origin
            doc["origin"] = {"lat_deg": o.lat_deg, "lon_deg": o.lon_deg, "alt_amsl_m": o.alt_amsl_m}
        return doc

    def samples(self) -> list[list]:
        if self.view is None:
            return self._samples
        rec = self.runner.record.samples
        for s in rec[len(self._samples):]:
            self._samples.append([round(s.t_s, 2), s.sysid, round(s.x_m, 2), round(s.y_m, 2),
                                  round(s.co2_ppm, 2)])
        return self._samples

    def events(self) -> list[dict]:
        return self._events

    def snapshot(self) -> dict:
        view = self.view
        if view is None:
            gate = self.preflight
            return {"t_s": None, "headline": {"phase": gate.phase if gate is not None else "waiting for vehicles"},
                    "paused": False, "vehicles": [], "trails": {}, "waypoint": None, "spiral": [],
                    "estimate": None,
                    "preflight": gate.state() if gate is not None else {**self.NO_PREFLIGHT, "vehicles": []}}
        runner = self.runner
        t = runner.t()
        rows = view.vehicle_rows()
        self._positions(rows)
        lost = runner.lost
        for row in rows:
            row["lost"] = row["sysid"] in lost
            for k, v in row.items():  # no reading yet, no battery report: null, not NaN
                if isinstance(v, float) and not math.isfinite(v):
                    row[k] = None
        if t - self._last_trail >= TRAIL_EVERY_S:
            self._last_trail = t
            for row in rows:
                if row.get("x") is not None and not row["lost"]:
                    self._trails[row["sysid"]].append((round(row["x"], 2), round(row["y"], 2)))
        s = view.strategy
        head = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in view.headline().items()}
        self._look_for_alarms(t, rows)
        if runner.killed:
            head["phase"] = "killed: swarm disarmed"
        doc = {"t_s": round(t, 2), "unix_s": round(time.time(), 3), "headline": head,
               "paused": runner.paused, "vehicles": rows,
               "trails": {str(k): list(v) for k, v in self._trails.items()},
               "alarms": self.alarms.public(), "kill": _kill_doc(runner)}
        doc.update(self._mission_geometry(s))
        return doc

    async def act(self, name: str, msg: dict) -> dict:
        if name == "go":
            if self.view is not None:
                raise ValueError("the vehicles have already taken off")
            if self.preflight is None:
                raise ValueError("no pre-flight yet: nothing to take off")
            return self.preflight.go(fewer=msg.get("fewer") is True, by="dashboard")
        if self.view is None:
            raise ValueError("the survey has not started yet")
        runner = self.runner
        live = [s for s in runner.sysids if s not in runner.lost]
        if name == "pause":
            runner.pause()
            return {"text": "paused: every vehicle holds where it is",
                    "vehicles": {str(s): "holding" for s in live}}
        if name == "resume":
            runner.resume()
            return {"text": "resumed", "vehicles": {str(s): "resumed" for s in live}}
        if name == "abort":
            results = await runner.return_home("aborted by operator")
            return {"text": "abort: every vehicle returns home",
                    "vehicles": {str(k): v.value for k, v in results.items()}}
        if name == "kill":
            results = await runner.kill()
            deaf = sorted(k for k, v in results.items() if not v.ok)
            text = ("kill: every vehicle disarmed" if not deaf else
                    "kill: disarmed " + (", ".join(str(k) for k in sorted(results) if k not in deaf) or "none")
                    + "; no acknowledgement from " + ", ".join(map(str, deaf)))
            return {"text": text, "vehicles": {str(k): v.value for k, v in results.items()}}
        raise ValueError(f"unknown action {name!r}")

    # ------------------------------------------------------------------ helpers
    def _look_for_alarms(self, t: float, rows: list[dict]) -> None:
        core = getattr(self.runner, "core", None)
        self.alarms.commanded = set(getattr(core, "sent_home", ()))  # RTL by our hand: no failsafe
        fleet = self.view.fleet
        texts = {s: fleet.vehicles[s].statustexts for s in self.view.sysids if s in fleet.vehicles}
        self.alarms.look(t, rows, texts)

    def _positions(self, rows: list[dict]) -> None:
        fleet = self.view.fleet
        have = [(row, fleet.vehicles[row["sysid"]]) for row in rows
                if row["sysid"] in fleet.vehicles and math.isfinite(fleet.vehicles[row["sysid"]].lat_deg)]
        if not have:
            return
        lat = np.array([v.lat_deg for _, v in have])
        lon = np.array([v.lon_deg for _, v in have])
        x, y, _ = self.frame.to_local(lat, lon, np.full(len(have), self.frame.origin.alt_amsl_m))
        x, y = np.atleast_1d(x), np.atleast_1d(y)
        for k, (row, v) in enumerate(have):
            sid = row["sysid"]
            vn, ve, _ = v.vel_ned_m_s
            if math.hypot(vn, ve) > 0.3:  # course over ground; kept while hovering
                self._heading[sid] = math.degrees(math.atan2(ve, vn)) % 360.0
            row.update(x=round(float(x[k]), 2), y=round(float(y[k]), 2), z=round(v.alt_rel_m, 2),
                       heading_deg=round(self._heading.get(sid, 0.0), 1))
            self._xy[sid] = (float(x[k]), float(y[k]))

    def _mission_geometry(self, s) -> dict:
        """The current waypoint, the spiral ahead, and the best reading so far (all from
        the strategy's :meth:`~missions.protocol.Strategy.status`)."""
        out: dict = {"waypoint": None, "spiral": [], "estimate": None}
        st = s.status()
        if st.waypoint_m is not None:
            out["waypoint"] = [round(st.waypoint_m[0], 2), round(st.waypoint_m[1], 2)]
        if st.spiral is not None and not st.plume_contact:
            k = st.spiral_index
            out["spiral"] = [[round(c, 2) for c in st.spiral.point(i)] for i in range(k, k + SPIRAL_AHEAD)]
        if st.best_xy_m is not None and st.best_value is not None:
            out["estimate"] = {"x": st.best_xy_m[0], "y": st.best_xy_m[1], "ppm": st.best_value}
        elif self._samples:  # no best from the strategy yet: the best reading recorded
            b = max(self._samples, key=lambda r: r[4])
            out["estimate"] = {"x": b[2], "y": b[3], "ppm": b[4]}
        return out


def _kill_doc(runner) -> dict | None:
    """After a kill: ``{"t_s", "vehicles": {sysid: "disarmed" | why not}}`` (None before)."""
    kill = getattr(runner.record, "kill", None)
    if not kill:
        return None
    per = {str(s): "disarmed" for s in kill.get("disarmed", [])}
    per.update({str(s): f"no acknowledgement ({r})" for s, r in kill.get("not_acknowledged", {}).items()})
    return {"t_s": kill.get("t_s"), "vehicles": per}
