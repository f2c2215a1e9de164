"""Battery in flight (gcs/core.py): a vehicle whose charge will not bring it home from where
it is, plus the reserve, is sent home and the swarm heals around it; in virtual time, with
scripted battery readings (no sockets, no clock)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.vtime import ORIGIN, ScriptedFleet

from gcs.core import BatterySettings, CoreSettings, Event, FlightCore, SetMode, charge_needed_pct
from gcs.record import FlightRecord
from mavlink_sim.plume import NormalisedPlume
from missions.geo import GlobalPoint, LocalFrame
from missions.locus.survey import LocusConfig
from missions.protocol import Losses
from missions.strategies import StrategyConfig, build_strategy

pytestmark = pytest.mark.unit

SYSIDS = [1, 2, 3, 4, 5]
field = NormalisedPlume((14.0, 9.0)).value


class Tape:
    def __init__(self):
        self.observations = []

    def observed(self, obs):
        self.observations.append(obs)

    def commanded(self, commands):
        pass


class BatteryFleet(ScriptedFleet):
    """A ScriptedFleet whose vehicles report a charge: ``charge[sid](t_s)`` percent (100
    when not scripted), and their distance to a home at the local origin."""

    def __init__(self, core, charge, **kw):
        super().__init__(core, field, **kw)
        self.charge = charge

    def snapshot(self):
        snap = super().snapshot()
        for sid, v in list(snap.vehicles.items()):
            pct = self.charge[sid](self.t_s) if sid in self.charge else 100.0
            d = math.hypot(float(v.xyz_m[0]), float(v.xyz_m[1]))
            snap.vehicles[sid] = type(v)(**{**{k: getattr(v, k) for k in v.__slots__},
                                            "battery_pct": float(pct), "home_dist_m": d})
        return snap


def core_for(tape=None, **battery):
    strategy = build_strategy(StrategyConfig("locus", locus=LocusConfig()), np.random.default_rng(3), SYSIDS)
    return FlightCore(strategy, SYSIDS, LocalFrame(GlobalPoint(*ORIGIN)),
                      CoreSettings(battery=BatterySettings(**battery)), FlightRecord(origin=ORIGIN), tape)


def test_the_charge_needed_grows_with_distance_altitude_and_consumption():
    b = BatterySettings(reserve_pct=15.0, cruise_speed_m_s=5.0, descent_speed_m_s=0.5)
    assert charge_needed_pct(0.0, 0.0, 0.1, b) == pytest.approx(15.0)
    # 500 m at 5 m/s = 100 s, 20 m at 0.5 m/s = 40 s: 140 s at 0.1 %/s = 14 %
    assert charge_needed_pct(500.0, 20.0, 0.1, b) == pytest.approx(29.0)
    assert charge_needed_pct(1000.0, 20.0, 0.1, b) > charge_needed_pct(500.0, 20.0, 0.1, b)
    assert charge_needed_pct(500.0, 40.0, 0.1, b) > charge_needed_pct(500.0, 20.0, 0.1, b)
    assert charge_needed_pct(500.0, 20.0, 0.2, b) > charge_needed_pct(500.0, 20.0, 0.1, b)


def test_a_draining_vehicle_is_sent_home_when_its_charge_no_longer_brings_it_home():
    tape = Tape()
    core = core_for(tape)
    drain = 0.5  # percent a second on vehicle 1, the root
    fleet = BatteryFleet(core, {1: lambda t: max(0.0, 100.0 - drain * t)})
    fleet.run(until=lambda: 1 in core.lost, limit_s=400)
    assert 1 in core.lost and 1 in core.sent_home and SetMode(1, "RTL") in fleet.actions
    assert core.lost == {1}  # the others' charge stays full: nobody else is sent home
    [event] = [a for a in fleet.actions if isinstance(a, Event) and a.kind == "battery"]
    assert event.sysids == (1,) and event.text.startswith("vehicle 1: battery ")
    # when sent home its charge was at or below the charge the model says it needs, and a
    # second earlier it was above it
    t = fleet.t_s
    snap = fleet.snapshot().vehicles[1]
    rate = core.drain_pct_per_s(1)
    assert rate == pytest.approx(drain, rel=0.02)  # the observed consumption, not the assumed one
    need = charge_needed_pct(snap.home_dist_m, snap.alt_rel_m, rate, core.settings.battery)
    assert snap.battery_pct <= need < 100.0 - drain * (t - 1.0)
    assert f"needs {need:.1f} %" in event.text and f"{snap.battery_pct:.0f} %" in event.text
    # ... reported to the strategy as a loss, and the swarm heals around it
    losses = [o for o in tape.observations if isinstance(o, Losses)]
    assert [o.drones.tolist() for o in losses] == [[1]]
    fleet.run(until=lambda: any(h.end_s is not None for h in core.record.heals), limit_s=t + 200)
    assert core.record.heals and core.record.heals[0].end_s is not None
    assert any(isinstance(a, Event) and a.kind == "heir" for a in fleet.actions)


def test_before_enough_readings_the_assumed_consumption_decides():
    # 20 % left from the start: 600 m out needs 15 + 5/60 * (120 + ~20/0.5) > 20: home at once;
    # near home 20 % is enough
    far = core_for(assumed_drain_pct_per_min=5.0)
    fleet = BatteryFleet(far, {2: lambda t: 20.0})
    base = fleet.snapshot

    def far_away():
        snap = base()
        v = snap.vehicles[2]
        snap.vehicles[2] = type(v)(**{**{k: getattr(v, k) for k in v.__slots__}, "home_dist_m": 600.0})
        return snap

    fleet.snapshot = far_away
    fleet.run(until=lambda: 2 in far.lost, limit_s=60)
    assert 2 in far.lost and fleet.t_s < far.settings.battery.min_span_s + 5
    near = core_for(assumed_drain_pct_per_min=5.0)
    fleet = BatteryFleet(near, {2: lambda t: 20.0})
    fleet.run(until=lambda: len(near.record.samples) >= 20, limit_s=200)
    assert not near.lost


def test_the_battery_watch_can_be_turned_off():
    core = core_for(enabled=False)
    fleet = BatteryFleet(core, {3: lambda t: 5.0})
    fleet.run(until=lambda: len(core.record.samples) >= 20, limit_s=200)
    assert not core.lost
