"""ardupilot/scripts/locus_plume.lua, run on a Lua runtime from PyPI (lupa) against stubbed
ArduPilot bindings (ahrs, gcs, param, millis, Location): its readings match our Python plume
model (mavlink_sim.plume.GaussianPlume, as `locus co2-bridge --sensor virtual` reads it) at
several positions, it waits for a position and a home, and it obeys its parameters."""

from __future__ import annotations

import math

import pytest
from support.processes import ROOT

from co2bridge.sensors import PlumeSpec, VirtualSensor

lupa = pytest.importorskip("lupa")

SCRIPT = ROOT / "ardupilot" / "scripts" / "locus_plume.lua"

# ArduPilot's bindings, as libraries/AP_Scripting/docs/docs.lua describes them, stubbed:
# Location keeps lat/lng in 1e-7 degrees; get_distance_NE and offset use ArduPilot's
# flat-earth scaling (LATLON_TO_M, longitude scaled by the cosine of the mean latitude).
STUBS = r"""
sim = {params = {}, tables = {}, texts = {}, named = {}, here = nil, home = nil, now = 0}
local LATLON_TO_M = 6378100.0 * math.pi / 180.0 * 1e-7
local Loc = {}
Loc.__index = Loc
function Location() return setmetatable({_lat = 0, _lng = 0, _alt = 0}, Loc) end
function Loc:lat(v) if v == nil then return self._lat end self._lat = v end
function Loc:lng(v) if v == nil then return self._lng end self._lng = v end
local function lon_scale(lat_e7) return math.cos(math.rad(lat_e7 * 1e-7)) end
function Loc:get_distance_NE(other)
  local n = (other._lat - self._lat) * LATLON_TO_M
  local e = (other._lng - self._lng) * LATLON_TO_M * lon_scale((self._lat + other._lat) / 2)
  return {x = function() return n end, y = function() return e end}
end
function Loc:offset(north, east)
  local dlat = north / LATLON_TO_M
  local dlng = east / LATLON_TO_M / lon_scale(self._lat + dlat / 2)
  self._lat = self._lat + math.floor(dlat + 0.5)
  self._lng = self._lng + math.floor(dlng + 0.5)
end
local function copy(l) if l == nil then return nil end local c = Location() c._lat, c._lng = l._lat, l._lng return c end
function make_location(lat_deg, lon_deg)
  local l = Location() l._lat = math.floor(lat_deg * 1e7 + 0.5) l._lng = math.floor(lon_deg * 1e7 + 0.5) return l
end
ahrs = {}
function ahrs:get_location() return copy(sim.here) end
function ahrs:get_home() return copy(sim.home) end
param = {}
function param:add_table(key, prefix, n) sim.tables[key] = {prefix = prefix, n = n} return true end
function param:add_param(key, idx, name, default)
  local t = sim.tables[key]
  if t == nil or idx < 1 or idx > t.n or #(t.prefix .. name) > 16 then return false end
  if sim.params[t.prefix .. name] == nil then sim.params[t.prefix .. name] = default end
  return true
end
function param:get(name) return sim.params[name] end
function param:set(name, v) sim.params[name] = v return true end
gcs = {}
function gcs:send_text(sev, text) table.insert(sim.texts, text) end
function gcs:send_named_float(name, value) sim.named[#sim.named + 1] = {name = name, value = value} end
function millis() return {toint = function() return sim.now end, tofloat = function() return sim.now end} end
"""

HOME = (35.195006, -106.596133)
M_PER_DEG_LAT = 6378100.0 * math.pi / 180.0


class Autopilot:
    """The script loaded on a stubbed autopilot."""

    def __init__(self, params: dict[str, float] | None = None) -> None:
        self.lua = lupa.LuaRuntime(unpack_returned_tuples=True)
        self.lua.execute(STUBS)
        self.sim = self.lua.globals().sim
        for name, value in (params or {}).items():
            self.sim.params[name] = value
        self.update, self.first_ms = self.lua.execute(SCRIPT.read_text())

    def place(self, lat_deg: float | None, lon_deg: float | None, *, home: bool = True) -> None:
        make = self.lua.globals().make_location
        self.sim.here = None if lat_deg is None else make(lat_deg, lon_deg)
        self.sim.home = make(*HOME) if home else None

    def step(self) -> tuple[float | None, int]:
        """One call of the script's update: (the CO2 it sent or None, next interval ms)."""
        n = len(self.sim.named)
        func, interval = self.update()
        self.update = func
        sent = self.sim.named[n + 1] if len(self.sim.named) > n else None
        if sent is None:
            return None, interval
        assert sent.name == "CO2"
        return float(sent.value), int(interval)


def en_to_latlon(east: float, north: float) -> tuple[float, float]:
    lat = HOME[0] + north / M_PER_DEG_LAT
    return lat, HOME[1] + east / (M_PER_DEG_LAT * math.cos(math.radians((HOME[0] + lat) / 2)))


@pytest.mark.unit
def test_script_registers_its_parameters_and_says_it_runs():
    ap = Autopilot()
    assert ap.first_ms == 1000
    assert ap.sim.tables[72].prefix == "PLUME_"
    names = sorted(k for k in ap.sim.params if k.startswith("PLUME_"))
    assert "PLUME_WIND_FROM" in names and "PLUME_Q" in names and len(names) == 12
    assert ap.sim.texts[1] == "locus_plume: virtual CO2 plume running"


@pytest.mark.unit
@pytest.mark.parametrize("wind_from", [270.0, 200.0])
def test_readings_match_the_python_plume_model_at_several_positions(wind_from):
    """Source 40 m east and 30 m north of home (the defaults); positions downwind, across,
    upwind; the Python side is the virtual sensor of `locus co2-bridge` with its origin at home."""
    ap = Autopilot({"PLUME_WIND_FROM": wind_from})
    python = VirtualSensor(PlumeSpec(source_en_m=(40.0, 30.0), wind_from_deg=wind_from))
    python.position(*HOME)  # the origin
    readings = []
    for east, north in [(45.0, 30.0), (60.0, 33.0), (80.0, 25.0), (41.0, 30.5), (20.0, 10.0), (0.0, 0.0)]:
        lat, lon = en_to_latlon(east, north)
        ap.place(lat, lon)
        lua_ppm, interval = ap.step()
        expected = python.ppm_at(lat, lon)
        # the two flat-earth conversions and the 1e-7 degree grid differ by centimetres
        assert lua_ppm == pytest.approx(expected, rel=2e-3, abs=0.05), (east, north)
        assert interval == 500
        readings.append(lua_ppm)
    assert max(readings) > 500 and min(readings) == pytest.approx(420.0)


@pytest.mark.unit
def test_source_by_latitude_and_longitude_and_the_other_parameters():
    src_lat, src_lon = en_to_latlon(-10.0, 5.0)
    ap = Autopilot({"PLUME_LAT": src_lat, "PLUME_LON": src_lon, "PLUME_Q": 8000.0, "PLUME_K": 3.0,
                    "PLUME_WIND_SPD": 2.0, "PLUME_HEIGHT": 1.0, "PLUME_BG": 410.0, "PLUME_RATE_HZ": 4.0})
    python = VirtualSensor(PlumeSpec(source_latlon=(src_lat, src_lon), q=8000.0, k=3.0, u_m_s=2.0,
                                     stack_height_m=1.0, background_ppm=410.0))
    lat, lon = en_to_latlon(5.0, 7.0)  # 15 m downwind of the source, 2 m across
    ap.place(lat, lon, home=False)  # no home needed when the source is given
    lua_ppm, interval = ap.step()
    assert lua_ppm == pytest.approx(python.ppm_at(lat, lon), rel=2e-3)
    assert lua_ppm > 430 and interval == 250


@pytest.mark.unit
def test_silent_without_a_position_or_a_home_or_when_disabled():
    ap = Autopilot()
    ap.place(None, None)
    assert ap.step() == (None, 500)
    lat, lon = en_to_latlon(50.0, 30.0)
    ap.place(lat, lon, home=False)  # offsets from home, and no home yet
    assert ap.step()[0] is None
    ap.place(lat, lon)
    assert ap.step()[0] > 420
    ap.sim.params["PLUME_ENABLE"] = 0
    assert ap.step() == (None, 1000)
