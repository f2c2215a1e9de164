"""What the operator sees while flying: a live table (rich), or JSON lines for scripts.

The table has one row per vehicle (sysid, slot, level, parent, heir, mode, armed, battery,
link age, last CO2) under a line with the mission phase, waypoint count, best reading so
far, losses and heals. Events (contact, losses, heals, the end) scroll above it. With
``--log-style json`` every event is one JSON object per line on stdout instead, and
``--quiet`` shows nothing but the final summary.

Alarms (a lost vehicle, a vehicle's own failsafe, a low battery, a GCS link in trouble:
:class:`gcs.alarms.AlarmWatch`, looked for at each refresh) and the kill are one line each
that starts with the terminal bell (``\a``) and ``ALARM``, as MAVProxy rings it; in JSON
they are ``{"t_s", "event": "alarm", "alarm", "kind", "sysid"}`` objects.

Before take-off, :meth:`Display.preflight` shows the pre-flight table: one row per vehicle
with whether it is ready, how long it has waited, and the reason of every check that
fails (the autopilot's own "PreArm:" text among them), printed again whenever a reason
changes.
"""

from __future__ import annotations

import math
import sys
import time
from typing import TextIO

from gcs.alarms import AlarmWatch
from missions import strict_json

__all__ = ["Display"]


class Display:
    """Live view of a flight.

    Args:
        style: "table" (rich live table), "plain" (event lines), "json" (JSON lines) or
            "quiet".
        stream: where to write (default stdout).
        width: table width in characters (default: the terminal's).
    """

    def __init__(self, style: str = "table", stream: TextIO | None = None, *, width: int | None = None):
        if style not in ("table", "plain", "json", "quiet"):
            raise ValueError(f"unknown display style {style!r}")
        self.style = style
        self.stream = stream or sys.stdout
        self.width = width
        self._live = None
        self._console = None
        self._source = None
        self._last_refresh = 0.0
        self._watch = AlarmWatch()
        self._preflight_key: str | None = None

    def start(self, source) -> None:
        """Begin showing ``source`` (the session: fleet, runner, strategy)."""
        self._source = source
        if self.style == "table":
            from rich.console import Console
            from rich.live import Live

            self._console = Console(file=self.stream, width=self.width)
            self._live = Live(self._table(), console=self._console, refresh_per_second=2,
                              transient=False)
            self._live.start()

    def event(self, t_s: float, text: str, **fields) -> None:
        if fields.get("kind") == "kill" and text.startswith("killed") and self.style != "json":
            self.alarm(t_s, "swarm disarmed by the operator (kill): " + text.partition(": ")[2])
            return
        if self.style == "json":
            doc = {"t_s": round(t_s, 3), "event": text, **fields}
            # a missing reading (NaN) is null: every line stays strict JSON for the reader
            self.stream.write(strict_json.dumps(doc, nonfinite="null", default=str) + "\n")
            self.stream.flush()
        elif self.style == "table":
            if self._console is None:  # before the live table: the pre-flight's events
                from rich.console import Console

                self._console = Console(file=self.stream, width=self.width)
            self._console.print(f"[dim]{t_s:8.1f} s[/dim]  {text}")
        elif self.style == "plain":
            self.stream.write(f"{t_s:8.1f} s  {text}\n")
            self.stream.flush()

    def alarm(self, t_s: float, text: str, **fields) -> None:
        """One alarm line, with the terminal bell."""
        if self.style == "json":
            doc = {"t_s": round(t_s, 3), "event": "alarm", "alarm": text, **fields}
            self.stream.write(strict_json.dumps(doc, nonfinite="null", default=str) + "\n")
            self.stream.flush()
        elif self.style == "table" and self._console is not None:
            self.stream.write("\a")
            self._console.print(f"[dim]{t_s:8.1f} s[/dim]  [bold red]ALARM[/bold red]  {text}")
        elif self.style == "plain":
            self.stream.write(f"\a{t_s:8.1f} s  ALARM  {text}\n")
            self.stream.flush()

    def look_for_alarms(self) -> None:
        """Ring for every alarm raised since the last look (see :mod:`gcs.alarms`)."""
        src = self._source
        if self.style == "quiet" or src is None or not hasattr(src, "vehicle_rows"):
            return
        runner = getattr(src, "runner", None)
        fleet = getattr(src, "fleet", None)
        t = runner.t() if runner is not None else 0.0
        self._watch.commanded = set(getattr(getattr(runner, "core", None), "sent_home", ()))
        texts = ({s: v.statustexts for s, v in fleet.vehicles.items()} if fleet is not None else None)
        for a in self._watch.look(t, src.vehicle_rows(), texts):
            self.alarm(t, a["text"], kind=a["kind"], sysid=a["sysid"])

    def preflight(self, phase: str, state: dict) -> None:
        """The pre-flight table (``state``: :meth:`gcs.readiness.PreflightGate.state`),
        shown when a vehicle's readiness or reasons change."""
        key = strict_json.dumps([phase, [(v["sysid"], v["ready"], v["checks"]) for v in state["vehicles"]]],
                                nonfinite="null", default=str)
        if key == self._preflight_key or self.style == "quiet" or not state["vehicles"]:
            return
        self._preflight_key = key
        if self.style == "json":
            doc = {"event": "preflight", "phase": phase, **state}
            self.stream.write(strict_json.dumps(doc, nonfinite="null", default=str) + "\n")
            self.stream.flush()
            return
        rows = [(str(v["sysid"]), "yes" if v["ready"] else "no", f"{v['waiting_s']:.0f}",
                 "; ".join(f"{k}: {r}" for k, r in v["checks"].items() if r != "ok") or "all checks ok")
                for v in state["vehicles"]]
        title = f"pre-flight: {phase}" + (f" ({state['expected']} expected)" if state.get("expected") else "")
        if self.style == "table":
            from rich.console import Console
            from rich.table import Table

            if self._console is None:
                self._console = Console(file=self.stream, width=self.width)
            table = Table(title=title, expand=False)
            for col in ("sysid", "ready", "waited s", "waiting for"):
                table.add_column(col, justify="right" if col != "waiting for" else "left")
            for r in rows:
                table.add_row(*r)
            self._console.print(table)
        else:
            self.stream.write(title + "\n" + "".join(f"  vehicle {a:>3}  ready {b:<3}  waited {c:>4} s  {d}\n"
                                                   for a, b, c, d in rows))
            self.stream.flush()

    def refresh(self) -> None:
        self.look_for_alarms()
        if self._live is not None and time.monotonic() - self._last_refresh > 0.4:
            self._last_refresh = time.monotonic()
            self._live.update(self._table())

    def stop(self) -> None:
        if self._live is not None:
            self._live.update(self._table())
            self._live.stop()
            self._live = None

    def _table(self):
        from rich.table import Table

        src = self._source
        table = Table(expand=False, title=self._headline())
        for col in ("sysid", "slot", "level", "parent", "heir", "mode", "armed", "alt m", "batt %",
                    "link", "age s", "CO2 ppm"):
            table.add_column(col, justify="right" if col not in ("mode", "link") else "left",
                             no_wrap=True)
        if src is None:
            return table
        rows = src.vehicle_rows()
        for r in rows:
            table.add_row(*[_cell(r.get(k)) for k in ("sysid", "slot", "level", "parent", "heir", "mode",
                                                      "armed", "alt_m", "battery", "link", "age")],
                          _cell(r.get("co2_sensor") or r.get("co2")))  # a sensor not ready: why
        return table

    def _headline(self) -> str:
        src = self._source
        if src is None:
            return "LoCUS"
        h = src.headline()
        # the runner's phase wins over the strategy's: after a kill it is "killed"
        phase = getattr(getattr(src, "runner", None), "phase", None) or h.get("phase", "-")
        best = h.get("best_ppm")
        best_s = f"{best:.1f} ppm" if best is not None and math.isfinite(best) else "-"
        return (f"t {h.get('t_s', 0):.0f} s  phase {phase}  waypoints {h.get('waypoints', 0)}  "
                f"best {best_s}  losses {h.get('losses', 0)}  heals {h.get('heals', 0)}")


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "-" if not math.isfinite(value) else f"{value:.1f}"
    return str(value)
