"""The landing watch: a pure state machine fed wall time, 'agents done' and landed states."""
from __future__ import annotations

from pymavlink import mavutil

from groundstation.launch import ON_GROUND, LandingConfig, LandingPhase, LandingWatch

GROUND = mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
AIR = mavutil.mavlink.MAV_LANDED_STATE_IN_AIR
UNKNOWN = mavutil.mavlink.MAV_LANDED_STATE_UNDEFINED


def _watch(deadline_s=10.0, settle_s=0.5):
    return LandingWatch(LandingConfig(deadline_s=deadline_s, settle_s=settle_s))


def test_on_ground_is_pymavlinks_enum():
    assert ON_GROUND == GROUND == 1


def test_nothing_happens_while_agents_fly():
    w = _watch()
    for t in range(100):
        d = w.update(float(t), False, {1: AIR, 2: GROUND})
        assert d.land == () and d.events == ()
    assert w.phase is LandingPhase.FLYING and not w.over


def test_agents_done_lands_the_vehicles_still_up_then_waits_for_ground():
    w = _watch()
    d = w.update(100.0, True, {1: GROUND, 2: AIR, 3: UNKNOWN})
    assert d.land == (2, 3)                       # not heard as ON_GROUND counts as up
    assert d.events == (("warning", "agents done; vehicles [2, 3] still in the air: LAND sent by the ground station"),)
    assert w.phase is LandingPhase.LANDING
    assert w.update(101.0, True, {1: GROUND, 2: AIR, 3: AIR}).land == ()     # LAND is sent once
    assert w.update(102.0, True, {1: GROUND, 2: GROUND, 3: GROUND}).events == ()   # down, settling
    d = w.update(102.6, True, {1: GROUND, 2: GROUND, 3: GROUND})
    assert d.events == (("info", "every vehicle on the ground"),) and w.phase is LandingPhase.LANDED and w.over
    assert w.update(103.0, True, {1: AIR}) == type(d)()                       # over: no more decisions


def test_all_down_already_sends_no_land():
    w = _watch()
    d = w.update(50.0, True, {1: GROUND, 2: GROUND})
    assert d.land == () and d.events == ()
    assert w.update(50.6, True, {1: GROUND, 2: GROUND}).events == (("info", "every vehicle on the ground"),)


def test_settling_restarts_when_a_vehicle_bounces():
    w = _watch(settle_s=0.5)
    w.update(0.0, True, {1: GROUND})
    w.update(0.4, True, {1: AIR})                 # bounced: the 0.5 s start again
    assert w.update(0.7, True, {1: GROUND}).events == ()
    assert w.update(1.1, True, {1: GROUND}).events == ()
    assert w.update(1.3, True, {1: GROUND}).events == (("info", "every vehicle on the ground"),)


def test_no_vehicle_heard_is_not_landed_and_the_deadline_ends_it():
    w = _watch(deadline_s=10.0)
    assert w.update(0.0, True, {}).events == ()
    assert w.update(10.0, True, {}).events == ()
    d = w.update(10.1, True, {})
    assert d.events == (("warning", "vehicles did not all report ON_GROUND in time after the agents finished"),)
    assert w.phase is LandingPhase.GAVE_UP and w.over


def test_deadline_is_counted_from_the_agents_finishing():
    w = _watch(deadline_s=5.0)
    w.update(0.0, False, {1: AIR})
    w.update(100.0, True, {1: AIR})
    assert not w.update(104.9, True, {1: AIR}).events and not w.over
    assert w.update(105.1, True, {1: AIR}).events and w.phase is LandingPhase.GAVE_UP


def test_deadline_scales_with_speedup():
    assert LandingConfig.for_speedup(1.0).deadline_s == 180.0
    assert LandingConfig.for_speedup(6.0).deadline_s == 80.0
