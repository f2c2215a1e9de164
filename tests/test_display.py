"""The operator's view: the live table, plain lines and JSON lines."""

from __future__ import annotations

import io
import json
import math

import pytest

from gcs.display import Display

pytestmark = pytest.mark.unit


class Source:
    def headline(self):
        return {"t_s": 125.0, "phase": "moving", "waypoints": 42, "best_ppm": 512.25, "losses": 1,
                "heals": 2}

    def vehicle_rows(self):
        return [
            {"sysid": 1, "slot": 0, "level": 0, "parent": None, "heir": 4, "mode": "GUIDED",
             "armed": True, "battery": 87.0, "link": "CONNECTED", "age": 0.4, "co2": 431.5},
            {"sysid": 3, "mode": "RTL", "armed": True, "battery": math.nan, "link": "LOST",
             "age": 7.9, "co2": math.nan},
        ]


def test_table_shows_the_headline_and_one_row_per_vehicle():
    out = io.StringIO()
    d = Display("table", stream=out, width=120)
    d.start(Source())
    d.event(12.5, "plume contact: 431.5 ppm at vehicle 1")
    d.stop()
    text = out.getvalue()
    assert "phase moving" in text and "waypoints 42" in text and "best 512.2 ppm" in text
    for cell in ("GUIDED", "CONNECTED", "431.5", "87.0", "LOST", "RTL"):
        assert cell in text
    assert "plume contact" in text


def test_plain_and_json_lines():
    out = io.StringIO()
    Display("plain", stream=out).event(3.25, "lost: 3")
    assert out.getvalue() == "     3.2 s  lost: 3\n"
    out = io.StringIO()
    Display("json", stream=out).event(3.25, "lost: 3", sysid=3)
    assert json.loads(out.getvalue()) == {"t_s": 3.25, "event": "lost: 3", "sysid": 3}


def test_quiet_prints_nothing_and_bad_style_is_refused():
    out = io.StringIO()
    d = Display("quiet", stream=out)
    d.start(Source())
    d.event(1.0, "x")
    d.stop()
    assert out.getvalue() == ""
    with pytest.raises(ValueError):
        Display("fancy")
