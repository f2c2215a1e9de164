-- locus_plume.lua: a virtual CO2 plume for LoCUS rehearsals on ArduPilot SITL or a bench
-- autopilot (SCR_ENABLE = 1; copy this file into the autopilot's scripts/ folder).
--
-- Sends NAMED_VALUE_FLOAT "CO2" (ppm) from the autopilot itself (component 1, stamped by
-- ArduPilot with its own time_boot_ms), read from Dragonfly's Gaussian plume at the
-- vehicle's position (ahrs:get_location()):
--
--   C = Q / (2 pi K d) * exp(-U (c^2 + H^2) / (4 K d))  downwind (d > 0), 0 upwind
--   CO2 = PLUME_BG + C
--
-- with d the downwind and c the crosswind distance from the source in metres. It is the
-- same model as `locus sim --plume dragonfly` and `locus co2-bridge --sensor virtual`
-- (mavlink_sim/plume.py, GaussianPlume); tests/test_lua_plume.py checks the values against
-- it. Not for flight with a real sensor: the numbers are made up.
--
-- Parameters (PLUME_*):
--   PLUME_ENABLE     1: send readings, 0: silent
--   PLUME_LAT/_LON   source position, degrees; both 0: use PLUME_OFS_N/_E from home
--   PLUME_OFS_N/_E   source north/east of home, metres (default 30 north, 40 east)
--   PLUME_WIND_FROM  direction the wind blows from, degrees clockwise from north (270)
--   PLUME_WIND_SPD   wind speed U, m/s (1)
--   PLUME_Q, _K      source strength (5000) and diffusivity (2)
--   PLUME_HEIGHT     source height H above the sensor, m (2)
--   PLUME_BG         ambient CO2, ppm (420)
--   PLUME_RATE_HZ    readings a second (2; 0.1..20)
-- Parameters are floats in ArduPilot: a latitude in PLUME_LAT keeps about 0.5 m; use the
-- offsets from home where that matters.

local PARAM_TABLE_KEY = 72
local PARAM_PREFIX = "PLUME_"
local PARAMS = {
  {"ENABLE", 1}, {"LAT", 0}, {"LON", 0}, {"OFS_N", 30}, {"OFS_E", 40},
  {"WIND_FROM", 270}, {"WIND_SPD", 1}, {"Q", 5000}, {"K", 2}, {"HEIGHT", 2},
  {"BG", 420}, {"RATE_HZ", 2},
}

assert(param:add_table(PARAM_TABLE_KEY, PARAM_PREFIX, #PARAMS), "locus_plume: cannot add the PLUME_ parameter table")
for i, p in ipairs(PARAMS) do
  assert(param:add_param(PARAM_TABLE_KEY, i, p[1], p[2]), "locus_plume: cannot add PLUME_" .. p[1])
end

local function get(name)
  return param:get(PARAM_PREFIX .. name)
end

-- Concentration above background, ppm, at `east`, `north` metres from the source.
local function plume_ppm(east, north, wind_from_deg, u, q, k, h)
  -- the direction the plume travels (towards), counter-clockwise from east
  local towards = math.rad((90.0 - (wind_from_deg + 180.0)) % 360.0)
  local cos_t, sin_t = math.cos(towards), math.sin(towards)
  local d = east * cos_t + north * sin_t      -- downwind
  local c = north * cos_t - east * sin_t      -- crosswind
  if d <= 0 then
    return 0.0
  end
  return q / (2.0 * math.pi * k * d) * math.exp(-u * (c * c + h * h) / (4.0 * k * d))
end

-- The source's Location, or nil while home is unknown (offsets from home).
local function source_location()
  local lat, lon = get("LAT"), get("LON")
  if lat ~= 0 or lon ~= 0 then
    local src = Location()
    src:lat(math.floor(lat * 1e7 + 0.5))
    src:lng(math.floor(lon * 1e7 + 0.5))
    return src
  end
  local home = ahrs:get_home()
  if not home or (home:lat() == 0 and home:lng() == 0) then
    return nil
  end
  home:offset(get("OFS_N"), get("OFS_E"))
  return home
end

local function interval_ms()
  local hz = get("RATE_HZ") or 2
  if hz < 0.1 then hz = 0.1 elseif hz > 20 then hz = 20 end
  return math.floor(1000 / hz)
end

local function update()
  if get("ENABLE") ~= 1 then
    return update, 1000
  end
  local here = ahrs:get_location()
  local src = source_location()
  if here and src then
    local ne = src:get_distance_NE(here)  -- metres from the source: x north, y east
    local ppm = get("BG") + plume_ppm(ne:y(), ne:x(), get("WIND_FROM"), get("WIND_SPD"),
                                      get("Q"), get("K"), get("HEIGHT"))
    gcs:send_named_float("CO2", ppm)
  end
  return update, interval_ms()
end

gcs:send_text(6, "locus_plume: virtual CO2 plume running")
return update, 1000
