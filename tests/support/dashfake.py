"""A stand-in dashboard source for page tests and the page benchmark: no flight, no fleet.

:class:`FakeConsole` answers the dashboard server's source protocol (``static``,
``snapshot``, ``samples``, ``events``, ``generation``, ``actions``, ``act``) with a swarm
of N vehicles circling a plume in the survey's local frame, at a time the test sets
(:attr:`t_s`), or, in ``preflight`` mode, the pre-flight snapshots the live source gives
before the mission (``headline.phase`` and ``preflight``) and the ``go`` action.
"""

from __future__ import annotations

import math

__all__ = ["ORIGIN", "FakeConsole"]

ORIGIN = {"lat_deg": 11.984, "lon_deg": -86.161, "alt_amsl_m": 600.0}


class FakeConsole:
    def __init__(self, vehicles: int = 6, *, preflight: bool = False, expected: int | None = None,
                 sample_hz: float = 2.0):
        self.n = vehicles
        self.sample_hz = sample_hz
        self.t_s = 30.0
        self.unix0 = 1_797_500_000.0
        self.generation = 1
        self.preflight = preflight
        self.expected = expected
        self.ready: set[int] = set(range(1, vehicles + 1))
        self.failure: str | None = None
        self.alarms: list[dict] = []
        self.kill: dict | None = None
        self.went: list[dict] = []
        self._samples: list[list] = []
        self._events: list[dict] = [{"t_s": 0.0, "kind": "takeoff", "text": "take-off: 6 vehicles", "x": 0.0,
                                     "y": 0.0, "sysids": []}]
        self.actions = frozenset({"pause", "resume", "abort", "kill", "go"})

    # the swarm: vehicle k on a ring around (60, 40), turning
    def position(self, sid: int, t: float) -> tuple[float, float]:
        a = 2 * math.pi * (sid - 1) / self.n + t / 40.0
        r = 35.0 + 3.0 * (sid % 3)
        return 60.0 + r * math.cos(a), 40.0 + r * math.sin(a)

    def static(self) -> dict:
        outline = [[[60 + 45 * math.cos(a / 20 * 2 * math.pi) * 1.6, 40 + 45 * math.sin(a / 20 * 2 * math.pi)]
                    for a in range(21)]]
        return {"mode": "live", "algorithm": "locus", "fence": {"radius_m": 250.0, "alt_max_m": 60.0},
                "truth": {"max_xy_m": [70.0, 45.0], "source_xy_m": [55.0, 38.0], "outline_m": outline},
                "sysids": list(range(1, self.n + 1)), "origin": dict(ORIGIN)}

    def samples(self) -> list[list]:
        while len(self._samples) < int(self.t_s * self.sample_hz):
            k = len(self._samples)
            t = k / self.sample_hz
            sid = k % self.n + 1
            x, y = self.position(sid, t)
            ppm = 420 + 300 * math.exp(-((x - 70) ** 2 + (y - 45) ** 2) / 800)
            self._samples.append([round(t, 2), sid, round(x, 2), round(y, 2), round(ppm, 2)])
        return self._samples

    def events(self) -> list[dict]:
        return self._events

    def snapshot(self) -> dict:
        if self.preflight:
            return self._preflight_snapshot()
        t = self.t_s
        rows, trails = [], {}
        for sid in range(1, self.n + 1):
            x, y = self.position(sid, t)
            rows.append({"sysid": sid, "slot": sid - 1, "level": 0 if sid == 1 else 1 + (sid - 2) // 3,
                         "parent": None if sid == 1 else 1 + (sid - 2) // 3, "heir": 2 if sid == 1 else None,
                         "mode": "GUIDED", "armed": True, "battery": 80.0 - sid, "battery_v": 15.9,
                         "link": "CONNECTED", "age": 0.2, "co2": 430.0 + sid, "alt_m": 20.0, "speed_m_s": 2.5,
                         "gps_fix": 3, "sats": 14, "x": round(x, 2), "y": round(y, 2), "z": 20.0,
                         "heading_deg": (math.degrees(t / 40.0) + 360 * sid / self.n) % 360, "lost": False})
            trails[str(sid)] = [[round(c, 2) for c in self.position(sid, t - k)] for k in range(120, 0, -1)]
        return {"t_s": t, "unix_s": self.unix0 + t,
                "headline": {"phase": "searching", "waypoints": int(t / 5), "best_ppm": 700.0, "losses": 0,
                             "heals": 0},
                "paused": False, "vehicles": rows, "trails": trails, "waypoint": [80.0, 50.0],
                "spiral": [[80 + 5 * k * math.cos(k), 50 + 5 * k * math.sin(k)] for k in range(16)],
                "estimate": {"x": 68.0, "y": 44.0, "ppm": 700.0}, "alarms": list(self.alarms), "kill": self.kill}

    def _preflight_snapshot(self) -> dict:
        vs = []
        for sid in range(1, self.n + 1):
            ok = sid in self.ready
            checks = {"heartbeat": "ok", "gps": "ok" if ok else "no GPS fix (fix 1, 4 satellites)",
                      "battery": "ok" if ok else "battery 41 % < 60 %", "ekf": "ok"}
            vs.append({"sysid": sid, "ready": ok, "waiting_s": 12.0, "checks": checks,
                       "autopilot_says": [] if ok else ["PreArm: GPS 1: Bad fix"]})
        fewer = self.expected is not None and len(self.ready) < self.expected
        phase = "pre-flight failed" if self.failure else "awaiting go" if self.ready else "pre-flight"
        return {"t_s": None, "unix_s": self.unix0, "headline": {"phase": phase}, "paused": False,
                "vehicles": [], "trails": {}, "waypoint": None, "spiral": [], "estimate": None,
                "preflight": {"expected": self.expected, "awaiting_go": bool(self.ready) and not self.failure,
                              "fewer_than_expected": fewer, "failure": self.failure, "vehicles": vs}}

    async def act(self, name: str, msg: dict) -> dict:
        if name == "go":
            if not self.preflight:
                raise ValueError("the mission has already started")
            ready = len(self.ready)
            if self.expected is not None and ready < self.expected and msg.get("fewer") is not True:
                raise ValueError(f"only {ready} of {self.expected} vehicles are ready: "
                                 "confirm taking off with fewer")
            self.went.append(dict(msg))
            return {"text": f"go: taking off with {ready} vehicles",
                    "vehicles": {str(s): "taking off" for s in sorted(self.ready)}}
        return {"text": name, "vehicles": {}}
