"""Configuration of a live survey flight (``locus fly``): defaults, a TOML file, flags.

Theory of operation
-------------------
A flight is configured in three layers, each overriding the one before:

1. defaults in code: the frozen dataclasses below (:class:`FlyConfig` and its sections);
2. a TOML file (read with the standard library's :mod:`tomllib`), sections ``[mission]``,
   ``[survey]``, ``[links]``, ``[preflight]``, ``[battery]`` and ``[legs]``; every key is optional;
3. command-line overrides: a dict of dotted keys, ``{"survey.healing": "none"}``
   (:func:`parse_override` turns ``--set survey.healing=none`` into one entry).

Every value is checked as it is read, and the message of the :class:`ConfigError` names
where it came from, its section and its key, on one line::

    mission.toml: [survey] r_min_m must be > 0, got -1
    mission.toml: unknown key [links] stale_ss (did you mean stale_s?)
    mission.toml: [survey] healing must be one of heal, none, freeze, got "heel"
    mission.toml: line 3, column 9: invalid TOML: Expected '=' after a key in a key/value pair: r_min_m 4
    command line: [links] lost_s must be > stale_s (2.5), got 2

Values are shown as TOML literals (strings in double quotes). Unknown sections and keys
are errors, so that a typo cannot silently fly the default. Checks that tie several
keys together (``lost_s > stale_s``, the return altitudes against the fence) run once all
layers are in, and blame the layer of highest precedence that set one of the keys.

TOML has no null: an optional key (``origin``, ``descent_m``, ``signing_key_file``) is
left out for its default; in an overrides dict ``None`` means the same. A relative
``signing_key_file`` in a file is taken relative to that file's folder.

Ranges follow what the autopilot accepts (ArduCopter ``FS_GCS_TIMEOUT`` 2-120 s,
``FENCE_RADIUS`` 30-10000 m, ``FENCE_ALT_MAX`` 10-1000 m, ``RTL_ALT`` 2-3000 m), so that a
configuration that loads can be written to the vehicles at preflight.

Constructing the dataclasses directly runs the same checks (the message then has no
source prefix). :meth:`FlyConfig.to_dict` gives the effective configuration as JSON-able
data and :meth:`FlyConfig.from_dict` reads it back; :func:`default_toml` is a fully
commented example file with every key at its default (``docs/examples/mission.toml``).
"""

from __future__ import annotations

import difflib
import math
import re
import textwrap
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from gcs.core import BatterySettings
from gcs.runner import PreflightSettings, RunnerSettings
from gcs.thresholds import LOST_AFTER_S, STALE_AFTER_S
from missions.hybrid import HybridConfig
from missions.locus.slots import Packing
from missions.locus.survey import Healing, LocusConfig
from missions.mobs import MobsConfig
from missions.strategies import ALGORITHMS, StrategyConfig

__all__ = [
    "OVERRIDE_SOURCE",
    "ConfigError",
    "FlyConfig",
    "LinksSection",
    "MissionSection",
    "PreflightSection",
    "SurveySection",
    "default_toml",
    "load_config",
    "parse_override",
]

OVERRIDE_SOURCE = "command line"
"""How error messages name the overrides layer of :func:`load_config`."""

_DEFAULTS_SOURCE = "defaults"


class ConfigError(Exception):
    """A configuration that cannot be flown; the message is one line naming the key."""


class _Invalid(ConfigError):
    """A bad value found by a section's own checks; the loader prefixes its source.

    ``keys`` are the (section, key) pairs involved, the first one the key named."""

    def __init__(self, keys: tuple[tuple[str, str], ...], detail: str) -> None:
        section, key = keys[0]
        super().__init__(f"[{section}] {key} {detail}")
        self.keys = keys


class _Bad(Exception):
    """Raised by a value checker: the message is what is wrong, without the key."""


# -- value checkers: value in, normalised value out, or _Bad --------------------------


def _fmt(value: object) -> str:
    """``value`` as a TOML literal, for messages and the example file."""
    if value is None:
        return "nothing"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, float):
        return repr(value)  # 3.0, 0.1, inf, nan: all valid TOML
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return "a table"
    return str(value)


def _bound(x: float) -> str:
    return f"{x:g}"


def _number(*, gt: float | None = None, ge: float | None = None,
            le: float | None = None) -> Callable[[object], float]:
    def check(value: object) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Bad(f"expected a number, got {_fmt(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise _Bad(f"must be a finite number, got {_fmt(value)}")
        _check_range(x, value, gt=gt, ge=ge, le=le)
        return x

    return check


def _integer(*, ge: int | None = None, le: int | None = None) -> Callable[[object], int]:
    def check(value: object) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Bad(f"expected an integer, got {_fmt(value)}")
        _check_range(value, value, gt=None, ge=ge, le=le)
        return value

    return check


def _check_range(x: float, shown: object, *, gt: float | None, ge: float | None,
                 le: float | None) -> None:
    if ge is not None and le is not None:
        if not ge <= x <= le:
            raise _Bad(f"must be in [{_bound(ge)}, {_bound(le)}], got {_fmt(shown)}")
    elif gt is not None and not x > gt:
        raise _Bad(f"must be > {_bound(gt)}, got {_fmt(shown)}")
    elif ge is not None and not x >= ge:
        raise _Bad(f"must be >= {_bound(ge)}, got {_fmt(shown)}")
    elif le is not None and not x <= le:
        raise _Bad(f"must be <= {_bound(le)}, got {_fmt(shown)}")


def _choice(*choices: str) -> Callable[[object], str]:
    def check(value: object) -> str:
        if not isinstance(value, str):
            raise _Bad(f"expected a string, got {_fmt(value)}")
        if value not in choices:
            raise _Bad(f"must be one of {', '.join(choices)}, got {_fmt(value)}")
        return value

    return check


def _boolean(value: object) -> bool:
    if not isinstance(value, bool):
        raise _Bad(f"expected true or false, got {_fmt(value)}")
    return value


def _optional(check: Callable[[object], Any]) -> Callable[[object], Any]:
    def optional(value: object) -> Any:
        return None if value is None else check(value)

    return optional


def _list(value: object, what: str) -> list:
    if not isinstance(value, (list, tuple)):
        raise _Bad(f"expected a list of {what}, got {_fmt(value)}")
    return list(value)


def _sysids(value: object) -> tuple[int, ...]:
    out: list[int] = []
    for v in _list(value, "system ids"):
        if isinstance(v, bool) or not isinstance(v, int):
            raise _Bad(f"expected a list of system ids, got {_fmt(v)} in {_fmt(value)}")
        if not 1 <= v <= 254:
            raise _Bad(f"must list system ids in [1, 254] (255 is the ground station), got {v}")
        if v in out:
            raise _Bad(f"lists system id {v} twice")
        out.append(v)
    return tuple(out)


def _origin(value: object) -> tuple[float, float, float]:
    items = _list(value, "numbers [lat_deg, lon_deg, alt_amsl_m]")
    if len(items) != 3:
        raise _Bad(f"must be [lat_deg, lon_deg, alt_amsl_m], got {_fmt(value)}")
    lat, lon, alt = (_number()(v) for v in items)
    if not -90 <= lat <= 90:
        raise _Bad(f"latitude must be in [-90, 90], got {_fmt(items[0])}")
    if not -180 <= lon <= 180:
        raise _Bad(f"longitude must be in [-180, 180], got {_fmt(items[1])}")
    return (lat, lon, alt)


def _path(value: object) -> str:
    if not isinstance(value, (str, Path)):
        raise _Bad(f"expected a file path (a string), got {_fmt(value)}")
    if not str(value).strip():
        raise _Bad("must not be empty")
    return str(value)


def _link_urls(value: object) -> tuple[str, ...]:
    from gcs.link import LinkError, parse_link_url

    out: list[str] = []
    for url in _list(value, "link URLs"):
        if not isinstance(url, str):
            raise _Bad(f"expected a list of link URLs, got {_fmt(url)} in {_fmt(value)}")
        try:
            parse_link_url(url)
        except LinkError as exc:
            raise _Bad(f"has a bad link URL: {exc}") from None
        out.append(url)
    return tuple(out)


def _key(default: object, check: Callable[[object], Any], doc: str, *,
         example: object = None) -> Any:
    """A section field: its default, checker, documentation and (for optional keys, whose
    default TOML cannot write) an example value for the commented-out line."""
    return field(default=default, metadata={"check": check, "doc": doc, "example": example})


# -- the sections -------------------------------------------------------------------

# The defaults of the domain dataclasses: each section key that is also a domain
# parameter takes its default from there, so that each default is written once.
_LOCUS = LocusConfig()
_RUN = RunnerSettings()
_PRE = PreflightSettings()
_HYBRID = HybridConfig()
_BAT = BatterySettings()


class _Section:
    """Shared checks of the section dataclasses; subclasses set ``NAME``."""

    NAME = ""
    DOC = ""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            try:
                value = f.metadata["check"](getattr(self, f.name))
            except _Bad as exc:
                raise _Invalid(((self.NAME, f.name),), str(exc)) from None
            object.__setattr__(self, f.name, value)
        self._cross_check()

    def _cross_check(self) -> None:
        pass

    def _fail(self, keys: tuple[str, ...], detail: str) -> None:
        raise _Invalid(tuple((self.NAME, k) for k in keys), detail)


@dataclass(frozen=True)
class MissionSection(_Section):
    """``[mission]``: which strategy flies which vehicles, from where, for how long."""

    NAME = "mission"
    DOC = "What is flown, by which vehicles, from where and for how long."

    algorithm: str = _key("locus", _choice(*ALGORITHMS),
                          'Survey strategy: "locus" (a swarm in formation), "mobs" '
                          '(independent moth-inspired drones), or a hybrid: "spokes-recruit" '
                          "(golden spokes; the first plume contact calls every drone into a "
                          'LoCUS formation there) or "sub-swarms" (sub_swarms LoCUS '
                          "sub-swarms, each on its own golden spokes).")
    sub_swarms: int = _key(_HYBRID.sub_swarms, _integer(ge=1),
                           'How many LoCUS sub-swarms algorithm = "sub-swarms" flies (the '
                           "vehicles in launch order, split in contiguous groups; the first "
                           "of each is its root).")
    vehicles: tuple[int, ...] = _key((), _sysids,
                                     "System ids of the vehicles to fly, in launch order "
                                     "(the first is the LoCUS root); [] = every vehicle "
                                     "discovered.")
    expect_vehicles: int = _key(0, _integer(ge=0),
                                "How many vehicles to wait for before take-off; 0 = all the "
                                "listed vehicles, or, if none are listed, whatever is "
                                "discovered within discover_timeout_s.")
    discover_timeout_s: float = _key(30.0, _number(gt=0),
                                     "How long to listen for vehicles before giving up, "
                                     "seconds.")
    origin: tuple[float, float, float] | None = _key(
        None, _optional(_origin),
        "Start point of the survey [lat_deg, lon_deg, alt_amsl_m] (the first waypoint and "
        "the centre of the search spiral); default: the home of the first vehicle.",
        example=[37.751, 14.9934, 2900.0])
    end: str = _key(_RUN.end, _choice("home", "land"),
                    'How the flight ends: "home" = return to launch at staggered altitudes '
                    '(see [preflight]), "land" = land where each vehicle is.')
    max_duration_s: float = _key(_RUN.max_duration_s, _number(gt=0),
                                 "The survey ends after this long, seconds (keep it under "
                                 "the battery's endurance, about an hour).")
    seed: int = _key(0, _integer(ge=0),
                     "Seed of the strategy's random generator (gradient jitter and "
                     "rotation).")

    def _cross_check(self) -> None:
        if self.vehicles and self.expect_vehicles > len(self.vehicles):
            self._fail(("expect_vehicles", "vehicles"),
                       f"must not exceed the {len(self.vehicles)} listed vehicles, "
                       f"got {self.expect_vehicles}")


@dataclass(frozen=True)
class SurveySection(_Section):
    """``[survey]``: the LoCUS parameters (:class:`~missions.locus.survey.LocusConfig`) and
    what a flight adds (CO2 in ppm, arrival radius, sampling time-out)."""

    NAME = "survey"
    DOC = "Survey parameters (LoCUS; MoBS uses altitude_m and the contact threshold)."

    r_min_m: float = _key(_LOCUS.r_min_m, _number(gt=0), "Safety spacing between drones, metres.")
    r_max_m: float = _key(_LOCUS.r_max_m, _number(gt=0),
                          "Spacing of the formation's shells, metres (>= r_min_m).")
    packing: str = _key(_LOCUS.packing, _choice(*(p.value for p in Packing)),
                        'Slots per shell: "paper" (as published) or "tight".')
    altitude_m: float = _key(_LOCUS.altitude_m, _number(gt=0), "Survey altitude above take-off, metres.")
    healing: str = _key(_LOCUS.healing, _choice(*(h.value for h in Healing)),
                        'After a loss: "heal" (heirs take the empty slots), "none" (nobody '
                        'replaces a lost drone) or "freeze" (the swarm stops at the first '
                        "loss).")
    step_m: float = _key(_LOCUS.step_m, _number(gt=0), "Gradient step of the swarm, metres.")
    jitter_m: float = _key(_LOCUS.jitter_m, _number(ge=0),
                           "Radius of the random offset added to each gradient step, metres.")
    max_rotation_deg: float = _key(_LOCUS.max_rotation_deg, _number(ge=0, le=360),
                                   "Each gradient step turns the formation by a uniform "
                                   "angle in [0, this), degrees.")
    descent_m: float | None = _key(_LOCUS.descent_m, _optional(_number(ge=0)),
                                   "How far below the swarm moving drones fly, metres "
                                   "(< altitude_m); default: r_min_m.", example=3.0)
    stall_waypoints: int = _key(150, _integer(ge=0),
                                "End the survey (converged) when no reading has beaten the "
                                "best by stall_margin_ppm for this many waypoints after "
                                "plume contact; 0 = never.")
    stall_margin_ppm: float = _key(_LOCUS.stall_margin, _number(ge=0), "See stall_waypoints, ppm.")
    returning: str = _key(_LOCUS.returning, _choice("rejoin", "home"),
                          'A lost drone whose link comes back: "rejoin" (at the first empty '
                          'slot) or "home" (sent to launch).')
    background_ppm: float = _key(420.0, _number(ge=0), "CO2 background, ppm.")
    contact_ppm: float = _key(1.0, _number(gt=0),
                              "Plume contact: a reading >= background_ppm + this, ppm.")
    acceptance_m: float = _key(_RUN.acceptance_m, _number(gt=0),
                               "A drone has arrived within this distance of its target, "
                               "metres.")
    sample_timeout_s: float = _key(_RUN.sample_timeout_s, _number(gt=0),
                                   "How long to wait for a CO2 reading at a waypoint, "
                                   "seconds.")
    settle_speed_m_s: float = _key(_RUN.settle_speed_m_s, _number(ge=0),
                                   "Before a reading, wait until the drone's ground speed is "
                                   "at most this, m/s (ArduCopter SITL is still moving at about "
                                   "0.7 m/s when first within 0.3 m; 0.2 suits it, at about "
                                   "0.8 s a waypoint); "
                                   "0 = do not wait.")
    settle_s: float = _key(_RUN.settle_s, _number(ge=0),
                           "Then wait this long more before the reading, seconds (a sensor's "
                           "response time); 0 = none.")
    settle_timeout_s: float = _key(_RUN.settle_timeout_s, _number(gt=0),
                                   "A drone not settled after this long is sampled anyway "
                                   "(with an event), seconds.")

    def _cross_check(self) -> None:
        if self.r_min_m > self.r_max_m:
            self._fail(("r_min_m", "r_max_m"),
                       f"must not exceed r_max_m ({_bound(self.r_max_m)}), "
                       f"got {_bound(self.r_min_m)}")
        if self.descent_m is not None:
            if not self.descent_m < self.altitude_m:
                self._fail(("descent_m", "altitude_m"),
                           f"must be < altitude_m ({_bound(self.altitude_m)}), "
                           f"got {_bound(self.descent_m)}")
        elif not self.r_min_m < self.altitude_m:
            self._fail(("altitude_m", "r_min_m", "descent_m"),
                       f"must exceed descent_m (default r_min_m = {_bound(self.r_min_m)}), "
                       f"got {_bound(self.altitude_m)}")

    @property
    def contact_threshold_ppm(self) -> float:
        """Readings at or above this are plume contact, ppm."""
        return self.background_ppm + self.contact_ppm


@dataclass(frozen=True)
class LinksSection(_Section):
    """``[links]``: link-state thresholds, command retries, signing and forwarding."""

    NAME = "links"
    DOC = "MAVLink links: when a vehicle is stale or lost, command retries, signing."

    stale_s: float = _key(STALE_AFTER_S, _number(gt=0),
                          "A vehicle is STALE after this long without a heartbeat, seconds.")
    lost_s: float = _key(LOST_AFTER_S, _number(gt=0),
                         "A vehicle is LOST (the swarm heals around it) after this long "
                         "without a heartbeat, seconds (> stale_s).")
    command_timeout_s: float = _key(1.0, _number(gt=0),
                                    "How long to wait for each COMMAND_ACK, seconds.")
    command_retries: int = _key(3, _integer(ge=0),
                                "Further tries of an unacknowledged command.")
    signing_key_file: str | None = _key(None, _optional(_path),
                                        "File holding the MAVLink 2 signing key (relative "
                                        "to this file's folder); default: no signing.",
                                        example="swarm.key")
    forward: tuple[str, ...] = _key((), _link_urls,
                                    'Also forward all traffic to these links, e.g. '
                                    '["udpout:127.0.0.1:14550"] for QGroundControl.')

    def _cross_check(self) -> None:
        if not self.lost_s > self.stale_s:
            self._fail(("lost_s", "stale_s"),
                       f"must be > stale_s ({_bound(self.stale_s)}), got {_bound(self.lost_s)}")


@dataclass(frozen=True)
class BatterySection(_Section):
    """``[battery]``: when a flying vehicle is sent home on its battery
    (:class:`gcs.core.BatterySettings`)."""

    NAME = "battery"
    DOC = ("In flight, a vehicle whose charge will not bring it home (from its distance, "
           "altitude and observed consumption) plus the reserve is sent home and healed around.")

    enabled: bool = _key(_BAT.enabled, _boolean, "Watch the battery in flight.")
    reserve_pct: float = _key(_BAT.reserve_pct, _number(ge=0, le=100),
                              "Charge left on landing at home, percent.")
    cruise_speed_m_s: float = _key(_BAT.cruise_speed_m_s, _number(gt=0),
                                   "Speed assumed for the flight home, m/s (ArduCopter's "
                                   "RTL_SPEED or WPNAV_SPEED, less for wind).")
    descent_speed_m_s: float = _key(_BAT.descent_speed_m_s, _number(gt=0),
                                    "Speed assumed for the descent at home, m/s "
                                    "(ArduCopter's LAND_SPEED).")
    assumed_drain_pct_per_min: float = _key(_BAT.assumed_drain_pct_per_min, _number(ge=0),
                                            "Consumption assumed until min_span_s of readings "
                                            "in flight, percent a minute.")
    window_s: float = _key(_BAT.window_s, _number(gt=0),
                           "Consumption = the drop of the charge over this many seconds, "
                           "seconds.")
    min_span_s: float = _key(_BAT.min_span_s, _number(gt=0),
                             "Readings must span this long before the observed consumption "
                             "is used, seconds.")


@dataclass(frozen=True)
class LegsSection(_Section):
    """``[legs]``: the arrival time-out of each leg (ArduCopter drops a GUIDED target
    outside its fence without a word)."""

    NAME = "legs"
    DOC = ("A vehicle that has not reached its target within margin_s + distance / speed_m_s "
           "is reported and sent home.")

    speed_m_s: float = _key(_RUN.leg_speed_m_s, _number(ge=0),
                            "Slowest average speed expected along a leg, m/s; 0 = no time-out.")
    margin_s: float = _key(_RUN.leg_margin_s, _number(ge=0),
                           "Time allowed on top of distance / speed_m_s, seconds.")


@dataclass(frozen=True)
class PreflightSection(_Section):
    """``[preflight]``: checks and autopilot parameters set before take-off."""

    NAME = "preflight"
    DOC = "Preflight checks and the failsafe parameters written to every vehicle."

    min_battery_pct: float = _key(_PRE.min_battery_pct, _number(ge=0, le=100),
                                  "Refuse to take off below this battery charge, percent.")
    fs_gcs_enable: int = _key(_PRE.fs_gcs_enable, _integer(ge=0, le=7),
                              "FS_GCS_ENABLE: what a vehicle does when it stops hearing the "
                              "ground station (0 = nothing, 1 = RTL, 5 = land; see ArduCopter).")
    fs_gcs_timeout_s: float = _key(_PRE.fs_gcs_timeout_s, _number(ge=2, le=120),
                                   "FS_GCS_TIMEOUT: after this long without the ground "
                                   "station, seconds; raised to links.lost_s + 2 s when shorter, "
                                   "so a vehicle's own failsafe never fires before the ground "
                                   "station would declare it LOST.")
    fence_enable: bool = _key(_PRE.fence_enable, _boolean, "FENCE_ENABLE: a circular and altitude fence.")
    fence_radius_m: float = _key(_PRE.fence_radius_m, _number(ge=30, le=10000),
                                 "FENCE_RADIUS: around home, metres.")
    fence_alt_max_m: float = _key(_PRE.fence_alt_max_m, _number(ge=10, le=1000),
                                  "FENCE_ALT_MAX: above home, metres.")
    rtl_alt_base_m: float = _key(_PRE.rtl_alt_base_m, _number(ge=2, le=3000),
                                 "RTL_ALT of the first vehicle, metres (above the survey "
                                 "altitude, so every return climbs to its own altitude).")
    rtl_alt_step_m: float = _key(_PRE.rtl_alt_step_m, _number(ge=1, le=100),
                                 "Vehicle k returns at rtl_alt_base_m + k * this, metres, so "
                                 "that a mass RTL cannot collide.")

    rtl_cone_slope: float = _key(_PRE.rtl_cone_slope, _number(ge=-1, le=10),
                                 "RTL_CONE_SLOPE set on every vehicle (-1: left as it is, for "
                                 "an autopilot without it): 0 (below 0.5) turns "
                                 "ArduCopter's RTL cone off, so a return that starts near home "
                                 "still climbs to its own staggered RTL_ALT (with the cone, "
                                 "ArduCopter's default 3, it climbs no higher than 3 x its "
                                 "distance from home: returns near home flatten to one "
                                 "altitude).")
    prearm_timeout_s: float = _key(_PRE.prearm_timeout_s, _number(gt=0, le=3600),
                                   "How long to wait for each vehicle's pre-arm checks to pass "
                                   "(ArduCopter's EKF takes about 40 s after boot to use GPS), "
                                   "and to keep trying an arm the autopilot refuses, seconds.")

    def rtl_alt_m(self, k: int) -> float:
        """Return altitude (RTL_ALT) of the ``k``-th vehicle (0-based launch order), m."""
        return self.rtl_alt_base_m + k * self.rtl_alt_step_m


_SECTIONS: dict[str, type[_Section]] = {
    "mission": MissionSection,
    "survey": SurveySection,
    "links": LinksSection,
    "preflight": PreflightSection,
    "battery": BatterySection,
    "legs": LegsSection,
}


@dataclass(frozen=True)
class FlyConfig:
    """The configuration of one ``locus fly``; see the module docstring."""

    mission: MissionSection = field(default_factory=MissionSection)
    survey: SurveySection = field(default_factory=SurveySection)
    links: LinksSection = field(default_factory=LinksSection)
    preflight: PreflightSection = field(default_factory=PreflightSection)
    battery: BatterySection = field(default_factory=BatterySection)
    legs: LegsSection = field(default_factory=LegsSection)

    def __post_init__(self) -> None:
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"[{name}] must be a {cls.__name__}")
        pre, survey = self.preflight, self.survey
        if not pre.rtl_alt_base_m > survey.altitude_m:
            raise _Invalid((("preflight", "rtl_alt_base_m"), ("survey", "altitude_m")),
                           f"must be above [survey] altitude_m ({_bound(survey.altitude_m)}) "
                           "so that every return climbs to its own altitude, "
                           f"got {_bound(pre.rtl_alt_base_m)}")
        if pre.fence_enable:
            if not survey.altitude_m < pre.fence_alt_max_m:
                raise _Invalid((("preflight", "fence_alt_max_m"), ("survey", "altitude_m")),
                               f"must be above [survey] altitude_m "
                               f"({_bound(survey.altitude_m)}), got {_bound(pre.fence_alt_max_m)}")
            # at least one vehicle flies, even when the fleet size is not known yet
            n = max(1, len(self.mission.vehicles), self.mission.expect_vehicles)
            top = pre.rtl_alt_m(n - 1)
            if not top < pre.fence_alt_max_m:
                what = (f"the highest return altitude of {n} vehicles, "
                        f"rtl_alt_base_m + {n - 1} * rtl_alt_step_m = {_bound(top)}"
                        if n > 1 else f"rtl_alt_base_m ({_bound(top)})")
                raise _Invalid(
                    (("preflight", "fence_alt_max_m"), ("preflight", "rtl_alt_base_m"),
                     ("preflight", "rtl_alt_step_m"), ("mission", "vehicles"),
                     ("mission", "expect_vehicles")),
                    f"must be above {what}, got {_bound(pre.fence_alt_max_m)}")

    def locus_config(self) -> LocusConfig:
        """The survey parameters as the LoCUS strategy takes them (readings in ppm): every
        ``[survey]`` key named as a :class:`LocusConfig` field, and the ppm keys."""
        s = self.survey
        return LocusConfig(**{**_same(LocusConfig, s), "contact_threshold": s.contact_threshold_ppm,
                              "stall_waypoints": s.stall_waypoints or None,
                              "stall_margin": s.stall_margin_ppm})

    def mobs_config(self) -> MobsConfig:
        """The MoBS parameters: altitude and contact threshold from ``[survey]``, the rest
        MoBS's defaults."""
        return MobsConfig(altitude_m=self.survey.altitude_m,
                          contact_threshold=self.survey.contact_threshold_ppm)

    def strategy_config(self, algorithm: str | None = None) -> StrategyConfig:
        """What :func:`missions.strategies.build_strategy` takes: ``algorithm`` (default
        ``[mission] algorithm``) and both strategies' parameters."""
        return StrategyConfig(algorithm or self.mission.algorithm, self.locus_config(), self.mobs_config(),
                              HybridConfig(sub_swarms=self.mission.sub_swarms))

    def runner_settings(self) -> RunnerSettings:
        """How the runner flies: ``[survey]`` acceptance and sampling, ``[mission]`` end and
        duration, the contact threshold in ppm; the rest the runner's defaults."""
        s, m = self.survey, self.mission
        return RunnerSettings(**_same(RunnerSettings, s, m, self.preflight), contact_ppm=s.contact_threshold_ppm,
                              leg_speed_m_s=self.legs.speed_m_s, leg_margin_s=self.legs.margin_s,
                              battery=BatterySettings(**_same(BatterySettings, self.battery)))

    def preflight_settings(self) -> PreflightSettings:
        """What pre-flight checks and sets: every ``[preflight]`` key, and LOST after
        ``[links] lost_s`` (FS_GCS_TIMEOUT must not be shorter)."""
        return PreflightSettings(**_same(PreflightSettings, self.preflight), gcs_lost_s=self.links.lost_s)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """``{section: {key: value}}``, JSON-able (tuples as lists, unset options as None);
        :meth:`from_dict` reads it back."""
        return {
            name: {f.name: _jsonable(getattr(getattr(self, name), f.name))
                   for f in fields(getattr(self, name))}
            for name in _SECTIONS
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "config") -> FlyConfig:
        """A configuration from ``{section: {key: value}}`` (e.g. :meth:`to_dict`, or a
        parsed JSON file), over the defaults, checked as a TOML file is; ``source`` names
        it in error messages."""
        layers = _Layers()
        layers.add_document(data, source, rank=1)
        return layers.build()


def _same(cls, *sections: _Section) -> dict[str, Any]:
    """The fields of dataclass ``cls`` that ``sections`` have under the same name (the
    ``contact_*`` keys are in ppm in the sections, in reading units in the domain: named
    apart, converted by the caller)."""
    out: dict[str, Any] = {}
    for section in sections:
        names = {f.name for f in fields(section)}  # type: ignore[arg-type]
        out.update({f.name: getattr(section, f.name) for f in fields(cls)
                    if f.name in names and not f.name.startswith("contact_")})
    return out


def _jsonable(value: object) -> object:
    return list(value) if isinstance(value, tuple) else value


# -- loading ------------------------------------------------------------------------


def _hint(word: str, choices: object) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1)  # type: ignore[call-overload]
    return f" (did you mean {close[0]}?)" if close else ""


class _Layers:
    """Values by section and key, each remembering the layer that set it last."""

    def __init__(self) -> None:
        self.values: dict[str, dict[str, Any]] = {name: {} for name in _SECTIONS}
        self.source: dict[tuple[str, str], tuple[int, str]] = {}

    def add_document(self, doc: Mapping[str, Any], label: str, rank: int,
                     base_dir: Path | None = None) -> None:
        if not isinstance(doc, Mapping):
            raise ConfigError(f"{label}: expected a table of sections, got {_fmt(doc)}")
        for section, table in doc.items():
            self._section(section, label)
            if not isinstance(table, Mapping):
                raise ConfigError(f"{label}: [{section}] must be a table, got {_fmt(table)}")
            for key, value in table.items():
                self.set(section, key, value, label, rank, base_dir)

    def _section(self, section: str, label: str) -> type[_Section]:
        if section not in _SECTIONS:
            raise ConfigError(f"{label}: unknown section [{section}]{_hint(section, _SECTIONS)}")
        return _SECTIONS[section]

    def set(self, section: str, key: str, value: object, label: str, rank: int,
            base_dir: Path | None = None) -> None:
        known = {f.name: f for f in fields(self._section(section, label))}  # type: ignore[arg-type]
        if key not in known:
            raise ConfigError(f"{label}: unknown key [{section}] {key}{_hint(key, known)}")
        try:
            value = known[key].metadata["check"](value)
        except _Bad as exc:
            raise ConfigError(f"{label}: [{section}] {key} {exc}") from None
        if key == "signing_key_file" and value is not None and base_dir is not None:
            value = str(base_dir / Path(value).expanduser())
        self.values[section][key] = value
        self.source[(section, key)] = (rank, label)

    def build(self) -> FlyConfig:
        try:
            return FlyConfig(**{name: cls(**self.values[name])  # type: ignore[arg-type]
                                for name, cls in _SECTIONS.items()})
        except _Invalid as exc:
            set_by = [self.source[k] for k in exc.keys if k in self.source]
            label = max(set_by)[1] if set_by else _DEFAULTS_SOURCE
            raise ConfigError(f"{label}: {exc}") from None


_TOML_POSITION = re.compile(r"\s*\((?:at line (\d+), column (\d+)|at end of document)\)$")


def _read_toml(path: Path, label: str) -> dict[str, Any]:
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigError(f"{label}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{label}: not UTF-8 text (byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        match = _TOML_POSITION.search(message)
        if match is None:
            raise ConfigError(f"{label}: invalid TOML: {message}") from None
        reason = message[: match.start()]
        lines = text.splitlines()
        if match.group(1):
            line, where = int(match.group(1)), f"line {match.group(1)}, column {match.group(2)}"
        else:
            line = max(len(lines), 1)
            where = f"line {line} (end of file)"
        quoted = lines[line - 1].strip() if 0 < line <= len(lines) else ""
        if len(quoted) > 80:
            quoted = quoted[:77] + "..."
        raise ConfigError(
            f"{label}: {where}: invalid TOML: {reason}" + (f": {quoted}" if quoted else "")
        ) from None


def load_config(path: str | Path | None,
                overrides: Mapping[str, object] | None = None) -> FlyConfig:
    """The configuration of a flight: defaults, then the TOML file at ``path`` (None: no
    file), then ``overrides`` by dotted key (``{"survey.healing": "none"}``; ``None``
    resets an optional key to its default).

    Raises:
        ConfigError: a one-line message naming the file (or ``command line``), the
            section and the key.
    """
    layers = _Layers()
    if path is not None:
        label = str(path)
        doc = _read_toml(Path(path), label)
        layers.add_document(doc, label, rank=1, base_dir=Path(path).parent)
    for dotted, value in (overrides or {}).items():
        section, dot, key = str(dotted).partition(".")
        if not (dot and section and key):
            raise ConfigError(f"{OVERRIDE_SOURCE}: expected SECTION.KEY, got {dotted!r}")
        layers.set(section, key, value, OVERRIDE_SOURCE, rank=2)
    return layers.build()


def parse_override(text: str) -> tuple[str, object]:
    """``"survey.r_min_m=4"`` to ``("survey.r_min_m", 4)``, for ``--set`` flags: the value
    is read as a TOML value (``4``, ``true``, ``[1, 2]``, ``"x"``), or else taken as a bare
    string (``survey.healing=none``).

    Raises:
        ConfigError: no ``=`` or no key.
    """
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key:
        raise ConfigError(f"{OVERRIDE_SOURCE}: expected SECTION.KEY=VALUE, got {text!r}")
    try:
        value: object = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


# -- the example file ---------------------------------------------------------------

_HEADER = """\
# Configuration of a live survey flight: locus fly --config mission.toml
#
# Every key is optional: the values below are the defaults. Keys shown commented out have
# no default that TOML can write (remove the "# " to set them). Unknown sections and keys
# are errors. Command-line flags override this file.
"""


def default_toml() -> str:
    """A commented example configuration file with every key at its default."""
    out = [_HEADER]
    for name, cls in _SECTIONS.items():
        out.append(f"\n[{name}]\n# {cls.DOC}\n")
        for f in fields(cls):  # type: ignore[arg-type]
            out.append("\n")
            for line in textwrap.wrap(f.metadata["doc"], width=86):
                out.append(f"# {line}\n")
            if f.default is None:
                out.append(f"# {f.name} = {_fmt(f.metadata['example'])}\n")
            else:
                out.append(f"{f.name} = {_fmt(f.default)}\n")
    return "".join(out)
