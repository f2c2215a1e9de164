"""The SBA-5 sensor model (mavlink_sim/sensor.py): its states in time, its lag and noise, what
the emulator sends with it (CO2_STATE, the change texts, no reading unless READY), and the
``locus sim --co2-sensor`` option. Unit tier: virtual time, in process."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.vgcs import VirtualGcs

from locus_mavlink.co2 import SensorState, co2_state
from mavlink_sim import wire
from mavlink_sim.plume import Co2Sensor, NormalisedPlume
from mavlink_sim.sensor import Sba5Config, Sba5Sensor, parse_sensor_option

pytestmark = pytest.mark.unit
M = wire.mavlink


def test_states_follow_warm_up_then_the_zero_then_the_auto_zero_period():
    cfg = Sba5Config(warmup_s=60.0, zero_s=25.0, zero_every_s=300.0)
    assert cfg.state_at(0.0) is SensorState.WARMING and cfg.state_at(59.9) is SensorState.WARMING
    assert cfg.state_at(60.0) is SensorState.ZEROING and cfg.state_at(84.9) is SensorState.ZEROING
    assert cfg.state_at(85.0) is SensorState.READY and cfg.state_at(359.9) is SensorState.READY
    assert cfg.state_at(360.0) is SensorState.ZEROING and cfg.state_at(385.0) is SensorState.READY
    # no warm-up and no zero at all: always ready
    assert Sba5Config(warmup_s=0, zero_s=0).state_at(0.0) is SensorState.READY


def test_first_order_lag_reaches_63_percent_of_a_step_in_one_time_constant():
    s = Sba5Sensor(Sba5Config(warmup_s=0, zero_s=0, tau_s=2.0, noise_ppm=0), np.random.default_rng(0))
    s.update(0.0, 420.0)
    for k in range(1, 41):  # 10 Hz, the air at 520 ppm from t = 0 on (a step just after 0)
        y = s.update(k * 0.1, 520.0)
        if k == 20:
            assert y - 420.0 == pytest.approx(100.0 * (1 - math.exp(-1)), abs=3.5)  # 0.05 s of ramp
    assert y == pytest.approx(520.0 - 100.0 * math.exp(-3.95 / 2.0), abs=0.5)


def test_the_lag_hardly_depends_on_how_often_it_is_updated():
    def run(hz):
        s = Sba5Sensor(Sba5Config(warmup_s=0, zero_s=0, tau_s=2.0, noise_ppm=0), np.random.default_rng(0))
        t = np.arange(0.0, 6.0 + 1e-9, 1.0 / hz)
        air = 420.0 + 30.0 * np.sin(t)  # flying through a plume
        return [s.update(float(a), float(b)) for a, b in zip(t, air)][-1]

    assert run(2.0) == pytest.approx(run(50.0), abs=0.6)
    assert Sba5Sensor(Sba5Config(tau_s=0), np.random.default_rng(0)).update(1.0, 500.0) == 500.0


def test_no_reading_until_ready_and_the_noise_is_seeded():
    cfg = Sba5Config(warmup_s=5.0, zero_s=2.0, tau_s=0.0, noise_ppm=1.5)

    def readings(seed):
        s = Sba5Sensor(cfg, np.random.default_rng(seed))
        return [s.read(k * 0.5, 420.0) for k in range(40)]

    a = readings(1)
    assert a[:14] == [None] * 14  # 7 s: warm-up and the zero
    values = np.array(a[14:])
    assert values.std() == pytest.approx(1.5, rel=0.5) and abs(values.mean() - 420.0) < 1.5
    assert readings(1) == a and readings(2) != a


def test_messages_send_the_state_each_second_and_a_text_on_every_change():
    s = Sba5Sensor(Sba5Config(warmup_s=2.0, zero_s=1.0, tau_s=0.0, noise_ppm=0), np.random.default_rng(0))
    out = []
    for k in range(10):  # 2 Hz for 5 s
        out += [(k * 0.5, m) for m in s.messages(k * 0.5, k * 500, 430.0)]
    states = [(t, co2_state(m)) for t, m in out if m.get_type() == "NAMED_VALUE_INT"]
    texts = [(t, m.text) for t, m in out if m.get_type() == "STATUSTEXT"]
    readings = [(t, m.value) for t, m in out if m.get_type() == "NAMED_VALUE_FLOAT"]
    assert texts == [(0.0, "CO2 sensor: warming up"), (2.0, "CO2 sensor: zeroing"), (3.0, "CO2 sensor: ready")]
    assert [t for t, _ in states] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert [x for _, x in states] == [SensorState.WARMING] * 2 + [SensorState.ZEROING, SensorState.READY,
                                                                   SensorState.READY]
    assert [t for t, _ in readings] == [3.0, 3.5, 4.0, 4.5] and all(v == 430.0 for _, v in readings)
    s.failed = True
    fault = s.messages(5.0, 5000, 430.0)
    assert [m.get_type() for m in fault] == ["STATUSTEXT", "NAMED_VALUE_INT"]
    assert fault[0].text == "CO2 sensor: fault" and co2_state(fault[1]) is SensorState.FAULT


def test_the_emulator_with_the_sba5_model_warms_up_zeroes_and_lags():
    plume = Co2Sensor(NormalisedPlume(source_xy_m=(10.0, 0.0)), ppm_per_unit=200.0)
    g = VirtualGcs(1, sensor=plume)
    g.vehicle(1).co2_sensor = Sba5Sensor(Sba5Config(warmup_s=3.0, zero_s=2.0, tau_s=2.0, noise_ppm=0.0),
                                         np.random.default_rng(4))
    g.run(4.0)
    assert g.received("NAMED_VALUE_FLOAT") == []  # warming, then zeroing
    assert [co2_state(m) for m in g.received("NAMED_VALUE_INT")][:1] == [SensorState.WARMING]
    assert co2_state(g.received("NAMED_VALUE_INT")[-1]) is SensorState.ZEROING
    g.run(2.0)
    assert co2_state(g.received("NAMED_VALUE_INT")[-1]) is SensorState.READY
    assert g.received("NAMED_VALUE_FLOAT")[-1].value == pytest.approx(420.0)
    g.takeoff()
    mx, my = plume.field.max_location_m
    g.send(M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, my, mx, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    g.run(25.0)  # there and hovering: the lag has caught up
    assert g.received("NAMED_VALUE_FLOAT")[-1].value == pytest.approx(620.0, abs=0.5)
    texts = [m.text for m in g.received("STATUSTEXT")]
    assert "CO2 sensor: warming up" in texts and "CO2 sensor: ready" in texts
    g.vehicle(1).fail_co2_sensor()  # the fault injection of locus sim --sensor-fail
    t0 = g.t
    g.run(2.0)
    assert co2_state(g.received("NAMED_VALUE_INT")[-1]) is SensorState.FAULT
    assert g.received("NAMED_VALUE_FLOAT", since=t0 + 0.6) == []


@pytest.mark.parametrize("text, expected", [
    ("ideal", None), ("sba5", Sba5Config()),
    ("sba5:tau_s=4,warmup_s=0", Sba5Config(tau_s=4.0, warmup_s=0.0))])
def test_the_sim_option(text, expected):
    assert parse_sensor_option(text) == expected


@pytest.mark.parametrize("text, words", [
    ("sba6", "unknown CO2 sensor"), ("sba5:tau=3", "expected KEY=VALUE"), ("sba5:tau_s=x", "not a number"),
    ("sba5:tau_s=-1", "tau_s must be a number >= 0"), ("sba5:zero_s=30,zero_every_s=20", "must exceed")])
def test_the_sim_option_refuses_bad_values_in_one_line(text, words):
    with pytest.raises(ValueError, match=words):
        parse_sensor_option(text)


def test_locus_sim_refuses_a_bad_sensor_before_it_starts(capsys):
    from gcs.cli import main

    assert main(["sim", "--co2-sensor", "sba5:tau=1", "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--co2-sensor" in err[0]


# ---------------------------------------------------------------------------- the batch simulator
def _specs(n=6, drones=5):
    from mavlink_sim.experiments.trials import TrialSpec

    return [TrialSpec("lag", 0, k, 2026, "locus", "heal", drones, "smooth") for k in range(n)]


def test_lagged_after_hop_matches_the_sensor_it_approximates():
    from mavlink_sim.sensor import lagged_after_hop

    s = Sba5Sensor(Sba5Config(warmup_s=0, zero_s=0, tau_s=2.0, noise_ppm=0), np.random.default_rng(0))
    s.update(0.0, 0.1)
    for t in np.arange(0.25, 3.0 + 1e-9, 0.25):  # the air linear from 0.1 to 0.7 over the 3 s hop
        s.update(float(t), 0.1 + 0.2 * float(t))
    y = s.update(4.5, 0.7)  # 1.5 s of hover
    got = lagged_after_hop(np.array([0.1]), np.array([0.1]), np.array([0.7]), np.array([3.0]), 1.5, 2.0)
    assert got[0] == pytest.approx(y, abs=1e-9)
    assert lagged_after_hop(np.array([0.0]), np.array([0.0]), np.array([0.4]), np.array([1.0]), 0.0, 0.0)[0] == 0.4


def test_the_batch_sensor_and_settle_are_off_by_default_and_change_results_when_on():
    from mavlink_sim.batch import run_trials
    from mavlink_sim.experiments.trials import SimConfig

    cfg = SimConfig(max_ticks=40_000)
    base = run_trials(_specs(), cfg)
    assert run_trials(_specs(), cfg, settle_s=0.0, sensor=None) == base
    settled = run_trials(_specs(), cfg, settle_s=2.0)
    lagged = run_trials(_specs(), cfg, sensor=Sba5Config(tau_s=4.0, noise_ppm=0.0))
    found = [(a, b) for a, b in zip(base, settled) if a.found and b.found]
    assert found and all(b.t_max_flux_s > a.t_max_flux_s for a, b in found)  # every hover costs time
    assert [r.t_max_flux_s for r in lagged] != [r.t_max_flux_s for r in base]
    assert run_trials(_specs(), cfg, sensor=Sba5Config(tau_s=4.0, noise_ppm=2.0)) == run_trials(
        _specs(), cfg, sensor=Sba5Config(tau_s=4.0, noise_ppm=2.0))  # seeded


def test_the_batch_settle_refuses_what_it_does_not_model():
    from mavlink_sim.batch import BatchSim, run_trials
    from mavlink_sim.experiments.trials import SimConfig, TrialSpec

    with pytest.raises(ValueError, match="event engine"):
        BatchSim(SimConfig(), per_tick=True, settle_s=1.0)
    with pytest.raises(ValueError, match="settle_s must be >= 0"):
        BatchSim(SimConfig(), settle_s=-1.0)
    failing = [TrialSpec("lag", 0, 0, 1, "locus", "heal", 5, "smooth", p_f=1e-4)]
    with pytest.raises(ValueError, match="p_f = p_p = 0"):
        run_trials(failing, SimConfig(max_ticks=1000), settle_s=1.0)

