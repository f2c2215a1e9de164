"""The emulator's arducopter dynamics against hops a real ArduCopter flew (issue 14, "Pace").

Long hops come from ArduCopter 4.5.5 SITL's own tlog (../shared/data/tlogs, not part of this
repository: those tests skip without it), read by bench/ardupilot_hops.py; short survey-like
hops from ArduCopter 4.7-dev SITL built and flown here (tests/data/arducopter_sitl_short_hops.tlog,
committed; tests/data/README.md), read by bench/ardupilot_sitl_hops.py. The emulator flies
each hop from the same length, starting velocity and WPNAV_SPEED / WPNAV_ACCEL / PSC_JERK_XY.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TLOGS = ROOT.parent / "shared" / "data" / "tlogs"
SITL_45 = TLOGS / "ahmadkhanfar_test.tlog"
SWARM_47 = TLOGS / "galfy1_swarm_mav.tlog"

# the stated tolerances (docs/performance.md, "Emulator pace")
WITHIN_TOLERANCE_S = 0.5  # time to come within 0.3 m of the target
LEFT_AT_CUT_TOLERANCE_M = 5.0  # distance left when the next target cut a hop short
OVERSHOOT_MIN_M = 0.15  # the model's overshoot at the end of the 10 m/s hop (ArduCopter: 0.86 m)
APPROACH_TOLERANCE_S = 0.3  # each time from 30 m out to 10 / 3 / 1 / 0.3 m

needs_tlogs = pytest.mark.skipif(not SITL_45.is_file(), reason=f"no ArduCopter tlogs in {TLOGS}")


def _hops_module():
    spec = importlib.util.spec_from_file_location("ardupilot_hops", ROOT / "bench" / "ardupilot_hops.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("ardupilot_hops", mod)  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def sitl():
    ah = _hops_module()
    return ah, ah.read_tlog(str(SITL_45))


@needs_tlogs
@pytest.mark.statistical
def test_the_sitl_log_holds_two_guided_hops_with_arducopter_s_default_limits(sitl):
    _, log = sitl
    assert log.params["WPNAV_SPEED"] == 1000 and log.params["WPNAV_ACCEL"] == 250
    assert log.params["PSC_JERK_XY"] == 5 and log.params["GUID_OPTIONS"] == 0
    assert [h.source for h in log.hops] == ["SET_POSITION_TARGET_GLOBAL_INT"] * 2
    first, second = log.hops
    assert 300 < first.length_m < 312 and first.ended == "next target"
    assert 320 < second.length_m < 332 and second.v0_along < -7  # flying away when re-targeted
    assert 10.0 < first.peak_m_s < 10.5
    assert second.t_within is not None and 0.5 < second.overshoot_m < 1.2


@needs_tlogs
@pytest.mark.statistical
def test_the_emulator_flies_the_logged_hops_within_the_stated_tolerance(sitl):
    ah, log = sitl
    first, second = log.hops
    e = ah.emulate(second, log.params)
    assert e["within"] is not None
    assert abs(e["within"] - second.t_within) <= WITHIN_TOLERANCE_S, (e["within"], second.t_within)
    # since the short-hop calibration the model runs past by less than ArduCopter did at the end
    # of a 10 m/s hop (a stated gap, docs/performance.md): it still runs past, by under the log
    assert OVERSHOOT_MIN_M < e["overshoot"] < second.overshoot_m, (e["overshoot"], second.overshoot_m)
    assert 9.9 < e["peak"] < 10.5
    # the braking: from 30 m out to 10, 3, 1 and 0.3 m, as long as ArduCopter took
    logged, flown = ah.approach_times(second.track), ah.approach_times(e["track"])
    for m in ah.MILESTONES_M:
        assert abs(flown[m] - logged[m]) <= APPROACH_TOLERANCE_S, (m, flown, logged)
    # the first hop was cut short while braking: as far from its target as ArduCopter was
    e1 = ah.emulate(first, log.params)
    logged_left = first.track[-1][1]
    assert abs(e1["left"] - logged_left) <= LEFT_AT_CUT_TOLERANCE_M, (e1["left"], logged_left)


@pytest.mark.skipif(not SWARM_47.is_file(), reason=f"no ArduCopter tlogs in {TLOGS}")
@pytest.mark.statistical
def test_a_log_with_no_guided_hops_says_so_and_the_script_refuses_a_missing_file(tmp_path):
    script = [sys.executable, str(ROOT / "bench" / "ardupilot_hops.py")]
    out = subprocess.run([*script, "--tlog", str(SWARM_47)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "no hops" in out.stdout and "WPNAV_SPEED 1000" in out.stdout
    missing = tmp_path / "absent.tlog"
    bad = subprocess.run([*script, "--tlog", str(missing)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip() == f"ardupilot_hops: no such file: {missing}"
    assert "Traceback" not in bad.stderr


# -- short hops: ArduCopter SITL built here, tlog committed (tests/data/README.md) -------------
SHORT = ROOT / "tests" / "data" / "arducopter_sitl_short_hops.tlog"
SHORT_WITHIN_TOLERANCE_S = 0.35  # per hop up to 10 m, time to within 0.3 m
SHORT_MEDIAN_TOLERANCE_S = 0.15  # median of those hops
SHORT_SPEED_TOLERANCE_M_S = 0.35  # median speed when first within 0.3 m (the model: about 0.3 faster)


def _sitl_module():
    spec = importlib.util.spec_from_file_location("ardupilot_sitl_hops", ROOT / "bench" / "ardupilot_sitl_hops.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("ardupilot_sitl_hops", mod)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def short():
    sh = _sitl_module()
    log = sh.read_tlog(str(SHORT))
    hops = [h for h in log.hops if h.length_m <= 10.5 and h.within is not None]
    return sh, log, hops, [sh.emulate(h, log.params, "arducopter") for h in hops]


@pytest.mark.statistical
def test_the_committed_sitl_log_holds_the_short_hops_with_arducopter_s_default_limits(short):
    _, log, hops, _ = short
    assert log.params["WPNAV_SPEED"] == 1000 and log.params["WPNAV_ACCEL"] == 250
    assert log.params["PSC_JERK_XY"] == 5
    assert log.sample_s <= 0.06  # LOCAL_POSITION_NED at 20 Hz
    assert len(hops) >= 50
    assert sum(h.chained for h in hops) >= 30 and sum(not h.chained for h in hops) >= 15


@pytest.mark.statistical
def test_the_emulator_reaches_0_3_m_on_short_hops_as_soon_as_arducopter_sitl(short):
    sh, _, hops, flown = short
    late = [(round(h.length_m, 1), h.within, e["within"]) for h, e in zip(hops, flown, strict=True)
            if e["within"] is None or abs(e["within"] - h.within) > SHORT_WITHIN_TOLERANCE_S]
    assert not late, late
    logged = sh._med([h.within for h in hops])
    model = sh._med([e["within"] for e in flown])
    assert abs(model - logged) <= SHORT_MEDIAN_TOLERANCE_S, (model, logged)
    # ArduCopter is still moving when it comes within 0.3 m: so is the model, about as fast
    sp_logged = sh._med([h.speed_within for h in hops])
    sp_model = sh._med([e["speed_within"] for e in flown])
    assert abs(sp_model - sp_logged) <= SHORT_SPEED_TOLERANCE_M_S, (sp_model, sp_logged)


@pytest.mark.statistical
def test_the_trapezoid_is_faster_than_arducopter_sitl_on_short_hops(short):
    """The default dynamics stay the quicker, kinder model: documented, not hidden."""
    sh, log, hops, _ = short
    trap = sh._med([sh.emulate(h, log.params, "trapezoid")["within"] for h in hops])
    assert trap < sh._med([h.within for h in hops]) - 0.3


@pytest.mark.integration
def test_the_sitl_hops_script_refuses_a_missing_log_and_will_not_overwrite_a_recording(tmp_path):
    script = [sys.executable, str(ROOT / "bench" / "ardupilot_sitl_hops.py")]
    missing = tmp_path / "absent.tlog"
    bad = subprocess.run([*script, "--tlog", str(missing)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.strip() == f"ardupilot_sitl_hops: no such file: {missing}"
    kept = tmp_path / "kept.tlog"
    kept.write_bytes(b"recorded")
    out = subprocess.run([*script, "fly", "--connect", "tcp:127.0.0.1:1", "--out", str(kept)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "exists; not overwritten" in out.stderr and "Traceback" not in out.stderr
    assert kept.read_bytes() == b"recorded"
