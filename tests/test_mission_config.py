"""`gcs.config`: layered flight configuration (defaults, TOML file, overrides) and its
one-line errors naming file, section and key."""

from __future__ import annotations

import json
import tomllib
from dataclasses import FrozenInstanceError, fields
from pathlib import Path

import pytest

from gcs.config import (
    OVERRIDE_SOURCE,
    ConfigError,
    FlyConfig,
    LinksSection,
    MissionSection,
    PreflightSection,
    SurveySection,
    default_toml,
    load_config,
    parse_override,
)
from gcs.thresholds import LOST_AFTER_S, STALE_AFTER_S
from missions.locus.survey import LocusConfig

pytestmark = pytest.mark.unit

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "mission.toml"


def write(tmp_path: Path, text: str, name: str = "mission.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_defaults():
    cfg = load_config(None)
    assert cfg == FlyConfig()
    m, s, li, p = cfg.mission, cfg.survey, cfg.links, cfg.preflight
    assert (m.algorithm, m.vehicles, m.expect_vehicles, m.discover_timeout_s) == ("locus", (), 0, 30)
    assert (m.origin, m.end, m.max_duration_s, m.seed) == (None, "home", 3000, 0)
    assert (s.r_min_m, s.r_max_m, s.packing, s.altitude_m, s.healing) == (3, 3, "paper", 10, "heal")
    assert (s.step_m, s.jitter_m, s.max_rotation_deg, s.descent_m) == (2, 0.1, 45, None)
    assert (s.stall_waypoints, s.stall_margin_ppm, s.returning) == (150, 1.0, "rejoin")
    assert (s.background_ppm, s.contact_ppm, s.acceptance_m, s.sample_timeout_s) == (420, 1, 0.3, 5)
    assert (li.stale_s, li.lost_s) == (STALE_AFTER_S, LOST_AFTER_S) == (2.5, 5.0)
    assert (li.command_timeout_s, li.command_retries, li.signing_key_file, li.forward) == (
        1.0, 3, None, ())
    assert (p.min_battery_pct, p.fs_gcs_enable, p.fs_gcs_timeout_s, p.fence_enable) == (
        60, 1, 5, True)
    assert (p.fence_radius_m, p.fence_alt_max_m, p.rtl_alt_base_m, p.rtl_alt_step_m) == (
        300, 100, 15, 2)
    assert [p.rtl_alt_m(k) for k in range(3)] == [15, 17, 19]


def test_config_is_frozen():
    cfg = FlyConfig()
    with pytest.raises(FrozenInstanceError):
        cfg.survey.r_min_m = 4  # type: ignore[misc]


def test_file_overrides_some_keys_and_keeps_the_rest(tmp_path):
    path = write(tmp_path, """
[mission]
algorithm = "mobs"
vehicles = [3, 1, 2]
origin = [37.75, 14.99, 2900]

[survey]
r_min_m = 2          # an int for a float key is fine
healing = "freeze"
descent_m = 1.5

[links]
forward = ["udpout:127.0.0.1:14550", "tcp:localhost:5760"]
signing_key_file = "keys/swarm.key"

[preflight]
fence_enable = false
""")
    cfg = load_config(path)
    assert cfg.mission.algorithm == "mobs"
    assert cfg.mission.vehicles == (3, 1, 2)
    assert cfg.mission.origin == (37.75, 14.99, 2900.0)
    assert cfg.survey.r_min_m == 2.0 and isinstance(cfg.survey.r_min_m, float)
    assert (cfg.survey.healing, cfg.survey.descent_m) == ("freeze", 1.5)
    assert cfg.links.forward == ("udpout:127.0.0.1:14550", "tcp:localhost:5760")
    assert cfg.links.signing_key_file == str(tmp_path / "keys" / "swarm.key")  # beside the file
    assert cfg.preflight.fence_enable is False
    # untouched keys keep their defaults
    assert cfg.survey.r_max_m == 3.0 and cfg.links.stale_s == 2.5 and cfg.mission.seed == 0
    assert cfg.preflight.fence_radius_m == 300.0


def test_overrides_beat_the_file(tmp_path):
    path = write(tmp_path, '[survey]\nhealing = "freeze"\nr_max_m = 4\n[links]\nstale_s = 1\n')
    cfg = load_config(path, {"survey.healing": "none", "links.lost_s": 2.0,
                             "mission.vehicles": [5, 6]})
    assert cfg.survey.healing == "none"  # the override wins
    assert cfg.survey.r_max_m == 4.0  # the file's value stays
    assert (cfg.links.stale_s, cfg.links.lost_s) == (1.0, 2.0)
    assert cfg.mission.vehicles == (5, 6)
    assert load_config(None, {"survey.step_m": 1}).survey.step_m == 1.0


def test_none_override_resets_an_optional_key(tmp_path):
    path = write(tmp_path, "[survey]\ndescent_m = 1.0\n")
    assert load_config(path).survey.descent_m == 1.0
    assert load_config(path, {"survey.descent_m": None}).survey.descent_m is None


@pytest.mark.parametrize("toml, key, detail", [
    # negative, zero
    ("[survey]\nr_min_m = -1", "[survey] r_min_m", "must be > 0, got -1"),
    ("[survey]\nr_max_m = 0", "[survey] r_max_m", "must be > 0, got 0"),
    ("[survey]\naltitude_m = 0.0", "[survey] altitude_m", "must be > 0, got 0.0"),
    ("[survey]\nstep_m = -2", "[survey] step_m", "must be > 0"),
    ("[survey]\njitter_m = -0.1", "[survey] jitter_m", "must be >= 0, got -0.1"),
    ("[survey]\ncontact_ppm = 0", "[survey] contact_ppm", "must be > 0"),
    ("[survey]\nacceptance_m = 0", "[survey] acceptance_m", "must be > 0"),
    ("[survey]\nsample_timeout_s = -5", "[survey] sample_timeout_s", "must be > 0"),
    ("[survey]\nbackground_ppm = -1", "[survey] background_ppm", "must be >= 0"),
    ("[survey]\nstall_waypoints = -1", "[survey] stall_waypoints", "must be >= 0"),
    ("[survey]\nmax_rotation_deg = 400", "[survey] max_rotation_deg", "must be in [0, 360]"),
    ("[survey]\ndescent_m = -1", "[survey] descent_m", "must be >= 0"),
    ("[mission]\ndiscover_timeout_s = 0", "[mission] discover_timeout_s", "must be > 0"),
    ("[mission]\nmax_duration_s = -1", "[mission] max_duration_s", "must be > 0"),
    ("[mission]\nseed = -1", "[mission] seed", "must be >= 0"),
    ("[mission]\nexpect_vehicles = -2", "[mission] expect_vehicles", "must be >= 0"),
    ("[links]\nstale_s = 0", "[links] stale_s", "must be > 0"),
    ("[links]\ncommand_timeout_s = 0", "[links] command_timeout_s", "must be > 0"),
    ("[links]\ncommand_retries = -1", "[links] command_retries", "must be >= 0"),
    ("[preflight]\nmin_battery_pct = 101", "[preflight] min_battery_pct", "must be in [0, 100]"),
    ("[preflight]\nfs_gcs_enable = 8", "[preflight] fs_gcs_enable", "must be in [0, 7]"),
    ("[preflight]\nfs_gcs_timeout_s = 1", "[preflight] fs_gcs_timeout_s", "must be in [2, 120]"),
    ("[preflight]\nfence_radius_m = 10", "[preflight] fence_radius_m", "must be in [30, 10000]"),
    ("[preflight]\nrtl_alt_step_m = 0", "[preflight] rtl_alt_step_m", "must be in [1, 100]"),
    # not finite
    ("[survey]\nr_min_m = inf", "[survey] r_min_m", "must be a finite number, got inf"),
    ("[survey]\nstep_m = nan", "[survey] step_m", "must be a finite number, got nan"),
    # wrong type
    ('[survey]\nr_min_m = "abc"', "[survey] r_min_m", 'expected a number, got "abc"'),
    ("[survey]\naltitude_m = true", "[survey] altitude_m", "expected a number, got true"),
    ("[survey]\nstep_m = [1, 2]", "[survey] step_m", "expected a number, got [1, 2]"),
    ("[mission]\nseed = 1.5", "[mission] seed", "expected an integer, got 1.5"),
    ("[links]\ncommand_retries = true", "[links] command_retries", "expected an integer, got true"),
    ("[preflight]\nfence_enable = 1", "[preflight] fence_enable", "expected true or false, got 1"),
    ("[survey]\nhealing = 1", "[survey] healing", "expected a string, got 1"),
    ("[links]\nsigning_key_file = 3", "[links] signing_key_file", "expected a file path"),
    ("[links]\nsigning_key_file = ''", "[links] signing_key_file", "must not be empty"),
    ('[links]\nforward = "udpout:127.0.0.1:14550"', "[links] forward", "expected a list of link URLs"),
    ("[mission]\nvehicles = 3", "[mission] vehicles", "expected a list of system ids, got 3"),
    ('[mission]\nvehicles = [1, "2"]', "[mission] vehicles", 'expected a list of system ids, got "2"'),
    # bad enum
    ('[survey]\nhealing = "heel"', "[survey] healing",
     'must be one of heal, none, freeze, got "heel"'),
    ('[survey]\npacking = "loose"', "[survey] packing", "must be one of paper, tight"),
    ('[survey]\nreturning = "away"', "[survey] returning", "must be one of rejoin, home"),
    ('[mission]\nalgorithm = "LoCUS"', "[mission] algorithm", "must be one of locus, mobs"),
    ('[mission]\nend = "crash"', "[mission] end", "must be one of home, land"),
    # bad lists
    ("[mission]\norigin = [37.7, 15.0]", "[mission] origin",
     "must be [lat_deg, lon_deg, alt_amsl_m], got [37.7, 15.0]"),
    ("[mission]\norigin = [37.7, 15.0, 3000, 1]", "[mission] origin", "must be [lat_deg"),
    ("[mission]\norigin = [91, 15.0, 3000]", "[mission] origin", "latitude must be in [-90, 90]"),
    ("[mission]\norigin = [37, 181, 3000]", "[mission] origin", "longitude must be in [-180, 180]"),
    ('[mission]\norigin = [37, "x", 3000]', "[mission] origin", 'expected a number, got "x"'),
    ("[mission]\nvehicles = [1, 255]", "[mission] vehicles", "system ids in [1, 254]"),
    ("[mission]\nvehicles = [0]", "[mission] vehicles", "system ids in [1, 254]"),
    ("[mission]\nvehicles = [1, 2, 1]", "[mission] vehicles", "lists system id 1 twice"),
    ('[links]\nforward = ["http://127.0.0.1:14550"]', "[links] forward", "has a bad link URL"),
    ('[links]\nforward = ["udpout:127.0.0.1"]', "[links] forward", "has a bad link URL"),
    ('[links]\nforward = ["udpout:127.0.0.1:99999"]', "[links] forward", "out of range"),
    ("[links]\nforward = [14550]", "[links] forward", "expected a list of link URLs, got 14550"),
    # keys that must agree
    ("[links]\nlost_s = 2.5", "[links] lost_s", "must be > stale_s (2.5), got 2.5"),
    ("[links]\nstale_s = 6", "[links] lost_s", "must be > stale_s (6), got 5"),
    ("[survey]\nr_min_m = 4", "[survey] r_min_m", "must not exceed r_max_m (3), got 4"),
    ("[survey]\ndescent_m = 10", "[survey] descent_m", "must be < altitude_m (10), got 10"),
    ("[survey]\nr_min_m = 5\nr_max_m = 5\naltitude_m = 4", "[survey] altitude_m",
     "must exceed descent_m"),
    ("[mission]\nvehicles = [1, 2]\nexpect_vehicles = 3", "[mission] expect_vehicles",
     "must not exceed the 2 listed vehicles, got 3"),
    ("[survey]\naltitude_m = 20", "[preflight] rtl_alt_base_m",
     "must be above [survey] altitude_m (20)"),
    ("[preflight]\nfence_alt_max_m = 12", "[preflight] fence_alt_max_m",
     "must be above rtl_alt_base_m (15), got 12"),
    ("[mission]\nvehicles = [1, 2, 3]\n[preflight]\nfence_alt_max_m = 19",
     "[preflight] fence_alt_max_m",
     "highest return altitude of 3 vehicles, rtl_alt_base_m + 2 * rtl_alt_step_m = 19, got 19"),
    ("[mission]\nexpect_vehicles = 50", "[preflight] fence_alt_max_m",
     "highest return altitude of 50 vehicles, rtl_alt_base_m + 49 * rtl_alt_step_m = 113"),
    ("[survey]\naltitude_m = 100\n[preflight]\nrtl_alt_base_m = 110", "[preflight] fence_alt_max_m",
     "must be above [survey] altitude_m (100), got 100"),
])
def test_bad_value_names_file_section_and_key(tmp_path, toml, key, detail):
    path = write(tmp_path, toml + "\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {key} ")
    assert detail in message
    assert "\n" not in message


def test_error_uses_the_path_as_given(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write(tmp_path, "[survey]\nr_min_m = -1\n")
    with pytest.raises(ConfigError, match=r"^mission\.toml: \[survey\] r_min_m must be > 0, got -1$"):
        load_config("mission.toml")


@pytest.mark.parametrize("toml, expected", [
    ("[links]\nstale_ss = 2", "unknown key [links] stale_ss (did you mean stale_s?)"),
    ("[survey]\nhealng = 'heal'", "unknown key [survey] healng (did you mean healing?)"),
    ("[survey]\nzzz = 1", "unknown key [survey] zzz"),
    ("[survey.extra]\nx = 1", "unknown key [survey] extra"),
    ("[survy]\nr_min_m = 3", "unknown section [survy] (did you mean survey?)"),
    ("[fleet]\nsize = 3", "unknown section [fleet]"),
    ("r_min_m = 3", "unknown section [r_min_m]"),  # a key outside any section
    ("survey = 3", "[survey] must be a table, got 3"),
])
def test_unknown_section_or_key(tmp_path, toml, expected):
    path = write(tmp_path, toml + "\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(err.value) == f"{path}: {expected}"


@pytest.mark.parametrize("overrides, expected", [
    ({"survey.healing": "heel"},
     '[survey] healing must be one of heal, none, freeze, got "heel"'),
    ({"links.lost_s": 1.0}, "[links] lost_s must be > stale_s (2.5), got 1"),
    ({"links.stale_ss": 1.0}, "unknown key [links] stale_ss (did you mean stale_s?)"),
    ({"survy.r_min_m": 1.0}, "unknown section [survy] (did you mean survey?)"),
    ({"healing": "none"}, "expected SECTION.KEY, got 'healing'"),
    ({"survey.": "none"}, "expected SECTION.KEY, got 'survey.'"),
    ({"survey.r_min_m": None}, "[survey] r_min_m expected a number, got nothing"),
])
def test_bad_override_names_the_command_line(overrides, expected):
    with pytest.raises(ConfigError) as err:
        load_config(None, overrides)
    assert str(err.value) == f"{OVERRIDE_SOURCE}: {expected}"


def test_agreement_error_blames_the_layer_that_set_a_key(tmp_path):
    path = write(tmp_path, "[links]\nstale_s = 3\n")
    # the file set stale_s, the command line set lost_s: the command line is blamed
    with pytest.raises(ConfigError, match=rf"^{OVERRIDE_SOURCE}: \[links\] lost_s must be > stale_s \(3\), got 3$"):
        load_config(path, {"links.lost_s": 3})
    assert load_config(path, {"links.lost_s": 4}).links.lost_s == 4.0
    # the file alone is blamed when only it took part (lost_s is the default, 5)
    path = write(tmp_path, "[links]\nstale_s = 6\n")
    with pytest.raises(ConfigError, match=r"mission\.toml: \[links\] lost_s must be > stale_s \(6\)"):
        load_config(path, {"survey.step_m": 1})


@pytest.mark.parametrize("toml, line, text", [
    ("[survey]\nr_min_m = 3\nr_max_m 4\n", 3, "r_max_m 4"),
    ("[survey]\nr_min_m = 3\nr_min_m = 4\n", 3, "r_min_m = 4"),
    ('[survey]\nhealing = "heal\n', 2, 'healing = "heal'),
    ("[links]\nforward = [\n", 2, "forward = ["),
])
def test_toml_syntax_error_is_one_line_with_the_line(tmp_path, toml, line, text):
    path = write(tmp_path, toml)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    message = str(err.value)
    assert message.startswith(f"{path}: line {line}")
    assert "invalid TOML" in message
    assert message.endswith(f": {text}")
    assert "\n" not in message


def test_unreadable_files(tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.toml: cannot read: No such file"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match=r": cannot read"):
        load_config(tmp_path)  # a folder
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"# caf\xe9\n")
    with pytest.raises(ConfigError, match=r"latin1\.toml: not UTF-8 text"):
        load_config(bad)


def test_example_file_is_default_toml_and_loads_to_the_defaults():
    assert EXAMPLE.read_text(encoding="utf-8") == default_toml(), (
        "docs/examples/mission.toml is stale: rewrite it from gcs.config.default_toml()")
    assert load_config(EXAMPLE) == FlyConfig()


def test_default_toml_lists_every_key_commented():
    text = default_toml()
    assert tomllib.loads(text)  # valid TOML
    for name, cls in [("mission", MissionSection), ("survey", SurveySection),
                      ("links", LinksSection), ("preflight", PreflightSection)]:
        assert f"\n[{name}]\n" in text
        for f in fields(cls):
            lines = [ln for ln in text.splitlines()
                     if ln.startswith((f"{f.name} = ", f"# {f.name} = "))]
            assert len(lines) == 1, f.name
            at = text.splitlines().index(lines[0])
            assert text.splitlines()[at - 1].startswith("# "), f"{f.name} has no comment"


def test_commented_out_examples_are_valid_values(tmp_path):
    # uncommenting an optional key's example line gives a loadable file
    text = "\n".join(ln[2:] if ln.startswith(("# origin = ", "# descent_m = ", "# signing_key_file = "))
                     else ln for ln in default_toml().splitlines())
    cfg = load_config(write(tmp_path, text))
    assert cfg.mission.origin is not None and cfg.survey.descent_m is not None
    assert cfg.links.signing_key_file == str(tmp_path / "swarm.key")


def test_to_dict_round_trips_through_json(tmp_path):
    path = write(tmp_path, """
[mission]
vehicles = [1, 2, 3]
origin = [37.75, 14.99, 2900.5]
seed = 7
[survey]
descent_m = 2
healing = "none"
[links]
forward = ["udpout:127.0.0.1:14550"]
signing_key_file = "/etc/locus/swarm.key"
""")
    for cfg in (FlyConfig(), load_config(path)):
        data = cfg.to_dict()
        assert set(data) == {"mission", "survey", "links", "preflight", "battery", "legs"}
        again = json.loads(json.dumps(data))
        assert again == data
        assert FlyConfig.from_dict(again) == cfg
    assert data["mission"]["origin"] == [37.75, 14.99, 2900.5]
    assert data["mission"]["vehicles"] == [1, 2, 3]
    assert data["survey"]["descent_m"] == 2.0
    assert data["links"]["signing_key_file"] == "/etc/locus/swarm.key"
    assert FlyConfig().to_dict()["survey"]["descent_m"] is None


def test_from_dict_checks_like_a_file():
    with pytest.raises(ConfigError, match=r"^config\.json: \[survey\] healing must be one of"):
        FlyConfig.from_dict({"survey": {"healing": "heel"}}, source="config.json")


def test_locus_config_values():
    assert FlyConfig().locus_config() == LocusConfig(
        r_min_m=3.0, r_max_m=3.0, packing="paper", altitude_m=10.0, healing="heal",
        step_m=2.0, jitter_m=0.1, max_rotation_deg=45.0, contact_threshold=421.0,
        descent_m=None, stall_waypoints=150, stall_margin=1.0, returning="rejoin")
    cfg = load_config(None, {
        "survey.r_min_m": 2, "survey.r_max_m": 4, "survey.packing": "tight",
        "survey.altitude_m": 12, "survey.healing": "freeze", "survey.step_m": 1.5,
        "survey.jitter_m": 0, "survey.max_rotation_deg": 30, "survey.descent_m": 3,
        "survey.stall_waypoints": 0, "survey.stall_margin_ppm": 0.5,
        "survey.returning": "home", "survey.background_ppm": 400, "survey.contact_ppm": 2.5,
        "preflight.rtl_alt_base_m": 20})
    lc = cfg.locus_config()
    assert (lc.r_min_m, lc.r_max_m, lc.packing, lc.altitude_m, lc.healing) == (
        2.0, 4.0, "tight", 12.0, "freeze")
    assert (lc.step_m, lc.jitter_m, lc.max_rotation_deg, lc.descent_m) == (1.5, 0.0, 30.0, 3.0)
    assert lc.contact_threshold == 402.5  # background + contact
    assert lc.stall_waypoints is None  # 0 = never
    assert (lc.stall_margin, lc.returning) == (0.5, "home")


def test_mobs_config_values():
    mc = load_config(None, {"mission.algorithm": "mobs", "survey.altitude_m": 8,
                            "survey.background_ppm": 410}).mobs_config()
    assert (mc.altitude_m, mc.contact_threshold) == (8.0, 411.0)


def test_direct_construction_is_checked():
    with pytest.raises(ConfigError, match=r"^\[survey\] r_min_m must be > 0, got -1$"):
        SurveySection(r_min_m=-1)
    with pytest.raises(ConfigError, match=r"^\[links\] lost_s must be > stale_s"):
        LinksSection(stale_s=5, lost_s=5)
    with pytest.raises(ConfigError, match=r"^\[preflight\] rtl_alt_base_m must be above"):
        FlyConfig(survey=SurveySection(altitude_m=30))
    assert MissionSection(vehicles=[1, 2]).vehicles == (1, 2)  # lists become tuples
    assert hash(FlyConfig()) == hash(FlyConfig())


@pytest.mark.parametrize("text, expected", [
    ("survey.r_min_m=4", ("survey.r_min_m", 4)),
    ("survey.healing=none", ("survey.healing", "none")),
    ('survey.healing="none"', ("survey.healing", "none")),
    ("preflight.fence_enable=false", ("preflight.fence_enable", False)),
    ("mission.vehicles=[1, 2]", ("mission.vehicles", [1, 2])),
    ("links.signing_key_file=keys/a.key", ("links.signing_key_file", "keys/a.key")),
    (" survey.step_m = 1.5 ", ("survey.step_m", 1.5)),
])
def test_parse_override(text, expected):
    assert parse_override(text) == expected


@pytest.mark.parametrize("text", ["survey.r_min_m", "=4", ""])
def test_parse_override_needs_key_and_value(text):
    with pytest.raises(ConfigError, match="expected SECTION.KEY=VALUE"):
        parse_override(text)
