"""The operator's alarms, from what the ground station already knows about each vehicle.

Theory of operation
-------------------
:class:`AlarmWatch` is given, as often as its owner likes (the dashboard at each snapshot,
the terminal display at each refresh), the vehicle rows (``gcs.session._View.vehicle_rows``)
and each vehicle's recent STATUSTEXT lines, and returns the alarms that are *new*: a
condition that was not active at the previous look. A condition that clears and comes
back is a new alarm (a new id). Alarms are, as QGroundControl and MAVProxy raise them:

* ``lost``: the vehicle's link is LOST (no heartbeat for ``links.lost_s``);
* ``link``: the vehicle's link is STALE: the GCS link is in trouble;
* ``battery``: the battery is below :data:`LOW_BATTERY_PCT`;
* ``failsafe``: the vehicle's own failsafe fired: a STATUSTEXT naming a failsafe
  (ArduCopter's "Failsafe..." / "... Failsafe" messages), or the vehicle left GUIDED for
  RTL, LAND or SMART_RTL without being told (what a failsafe does).

Nothing here has a clock or does I/O: times are given.
"""

from __future__ import annotations

import math
import re

__all__ = ["LOW_BATTERY_PCT", "AlarmWatch"]

LOW_BATTERY_PCT = 25.0
"""Battery percentage under which a flying vehicle raises an alarm (ArduCopter's own
BATT_LOW_* failsafe is configured on the vehicle; this warns the operator first)."""

FAILSAFE_MODES = frozenset({"RTL", "LAND", "SMART_RTL"})
_FAILSAFE_TEXT = re.compile(r"failsafe", re.IGNORECASE)


class AlarmWatch:
    """New alarms since the last look (see the module docstring)."""

    def __init__(self, low_battery_pct: float = LOW_BATTERY_PCT) -> None:
        self.low_battery_pct = low_battery_pct
        self.raised: list[dict] = []  # every alarm raised, oldest first
        self._active: dict[tuple[str, int], str] = {}  # (kind, sysid) -> id of the active alarm
        self._count = 0
        self._texts_seen: dict[int, float] = {}
        self._guided: set[int] = set()
        self.commanded: set[int] = set()  # vehicles the ground station itself sent home (not a failsafe)

    def look(self, t_s: float | None, rows: list[dict],
             statustexts: dict[int, list[tuple[float, str]]] | None = None) -> list[dict]:
        """The alarms raised by this look.

        Args:
            t_s: mission time (None before the mission).
            rows: vehicle rows (``sysid``, ``link``, ``battery``, ``mode``, ``armed``, ...).
            statustexts: per vehicle, its recent STATUSTEXT lines as ``(clock_s, text)``
                (``VehicleState.statustexts``); only those newer than the last look are read.
        """
        now: dict[tuple[str, int], str] = {}
        for r in rows:
            sid = r["sysid"]
            link = r.get("link")
            if link == "LOST":
                now[("lost", sid)] = f"vehicle {sid} lost: no heartbeat for {_num(r.get('age'))} s"
            elif link == "STALE":
                now[("link", sid)] = f"vehicle {sid}: GCS link in trouble (no heartbeat for {_num(r.get('age'))} s)"
            batt = r.get("battery")
            if (isinstance(batt, (int, float)) and math.isfinite(batt) and batt < self.low_battery_pct
                    and r.get("armed")):
                now[("battery", sid)] = (f"vehicle {sid}: low battery {batt:.0f} %"
                                         + (f" ({r['battery_v']:.1f} V)" if _finite(r.get("battery_v")) else ""))
            mode = r.get("mode")
            if mode == "GUIDED" and r.get("armed"):
                self._guided.add(sid)
            elif sid in self._guided and mode in FAILSAFE_MODES and sid not in self.commanded:
                self._guided.discard(sid)
                self._raise(t_s, "failsafe", sid, f"vehicle {sid}: its own failsafe fired (switched to {mode})")
        for sid, texts in (statustexts or {}).items():
            seen = self._texts_seen.get(sid, -math.inf)
            for at, text in list(texts):
                if at > seen and _FAILSAFE_TEXT.search(text):
                    self._raise(t_s, "failsafe", sid, f"vehicle {sid} says: {text}")
                seen = max(seen, at)
            self._texts_seen[sid] = seen
        for key, text in now.items():
            if key not in self._active:
                self._active[key] = self._raise(t_s, key[0], key[1], text)["id"]
        for key in list(self._active):
            if key not in now:
                del self._active[key]
        new = [a for a in self.raised if a.pop("_new", False)]
        return new

    def _raise(self, t_s: float | None, kind: str, sysid: int, text: str) -> dict:
        self._count += 1
        alarm = {"id": f"{kind}-{sysid}-{self._count}", "kind": kind, "sysid": sysid, "text": text,
                 "t_s": None if t_s is None else round(float(t_s), 1), "_new": True}
        self.raised.append(alarm)
        return alarm

    def public(self) -> list[dict]:
        """Every alarm raised so far, as the dashboard sends them."""
        return [{k: v for k, v in a.items() if not k.startswith("_")} for a in self.raised]


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _num(v) -> str:
    return f"{v:.1f}" if _finite(v) else "?"
