"""The agent with its sensor adapters, in memory against the simulator core (Agent.run: exit
codes, run folders): streams asked only for the adapter, a refused stream logged once and not
asked again, the loud no-readings warning (log, status on the wire, ground-station alert),
--require-sensor refusing to arm and bringing the vehicle home when readings stop in flight."""
from __future__ import annotations

import logging

import pytest

from comms import DecodeLimits, Inbox, Keys, MemoryTransport
from groundstation.state import SwarmState
from memsim import MemWorld
from onboard.agent import EXIT_ABORTED
from onboard.flight import Phase
from onboard.sensors import SensorConfig
from sensor_world import refuse_stream, run_agent, stream_requests
from sim_vehicle.modes import FlightMode

pytestmark = pytest.mark.timeout(200)

GAS_FOOTPRINT = 44100
LOCAL_POSITION_NED = 32


def _status_recorder(world):
    keys, inbox, got = Keys("sim"), Inbox(DecodeLimits(), Keys("sim")), []
    tr = MemoryTransport(world.bus)
    tr.subscribe(keys.status(1), lambda k, p: got.append(inbox.receive(k, p)))
    return got


def test_refused_footprint_stream_is_logged_once_never_asked_again_and_silence_is_loud(caplog):
    caplog.set_level(logging.INFO)
    w = MemWorld(n=1, agent_kw=dict(steps=2000, n_agents=1,
                                    sensor=SensorConfig(no_readings_warn_s=3.0)))
    refuse_stream(w, 0, GAS_FOOTPRINT, result=3)
    statuses = _status_recorder(w)

    def hook(conn):  # no positions for the first 10 s (an EKF without origin): streams asked again
        if conn.w.core.now_s >= 10.0:
            conn.drop_in.discard("LOCAL_POSITION_NED")
    code, conn = run_agent(w, max_s=30.0, hook=hook, drop_in={"LOCAL_POSITION_NED"})
    a = w.agents[0]
    assert len(stream_requests(w, 0, LOCAL_POSITION_NED)) >= 3      # re-asked every 3 s until positions flow
    assert len(stream_requests(w, 0, GAS_FOOTPRINT)) == 1           # the refused one: never again
    refusals = [r.getMessage() for r in caplog.records if "vehicle 1 refused stream" in r.getMessage()]
    assert refusals == ["sysid 1: vehicle 1 refused stream GAS_FOOTPRINT (id 44100): MAV_RESULT_UNSUPPORTED; "
                        "not asking again"]
    assert a.flight.refused_streams == {GAS_FOOTPRINT: "MAV_RESULT_UNSUPPORTED"}
    loud = [r for r in caplog.records if "NO GAS READINGS" in r.getMessage()]
    assert loud and loud[0].levelno == logging.WARNING and "the vehicle refused GAS_FOOTPRINT (MAV_RESULT_UNSUPPORTED)" in loud[0].getMessage()
    texts = [m.text for _, m in w.sent_by_agent[0] if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("D2OC: NO GAS READINGS") for t in texts)
    # the status on the wire carries it, and the ground station raises an alert
    silent = [s.no_readings_s for s in statuses if s is not None and s.no_readings_s is not None]
    assert silent and max(silent) >= 15.0
    assert statuses[0].no_readings_s is None  # not before the warning time
    gs = SwarmState()
    for s in statuses:
        gs.on_status(s, 0.0)
    alerts = [al for al in gs.alerts if "NO GAS READINGS" in al.text]
    assert len(alerts) == 1 and alerts[0].level == "warning"
    assert gs.snapshot(0.0)["agents"][0]["no_readings_s"] >= 15.0
    # without --require-sensor it flies on the prior alone (stopped by the test's deadline)
    assert a.flight.phase == Phase.MISSION and a.mission.k > 0 and a.mission.counters["births"] == 0
    assert code == 143


def test_require_sensor_refuses_to_arm_without_readings(tmp_path):
    out = tmp_path / "run"
    w = MemWorld(n=1, transport=False, agent_kw=dict(
        steps=200, n_agents=1, out_dir=out,
        sensor=SensorConfig(no_readings_warn_s=2.0, require=True, require_wait_s=5.0)))
    refuse_stream(w, 0, GAS_FOOTPRINT)
    code, _ = run_agent(w, max_s=120.0)
    a = w.agents[0]
    assert code == 1 and a.flight.phase == Phase.FAILED
    assert a.flight.reason == "no gas readings after 5 s: not arming (--require-sensor)"
    arms = [m for _, m in w.sent_by_agent[0] if m.get_type() == "COMMAND_LONG" and m.command == 400]
    assert arms == [] and not w.vehicle().armed
    assert (out / "summary.json").is_file()


def test_require_sensor_arms_with_readings_and_returns_home_when_they_stop(tmp_path):
    out = tmp_path / "run"
    w = MemWorld(n=1, transport=False, agent_kw=dict(
        steps=2000, n_agents=1, out_dir=out, sensor=SensorConfig(no_readings_warn_s=2.0, require=True)))
    cut = []

    def hook(conn):
        if not cut and conn.w.agents[0].mission.k >= 30:
            cut.append(conn.w.core.now_s)
            conn.w.core.vehicles[0].sensor_fn = None  # the payload dies in flight
    code, _ = run_agent(w, max_s=300.0, hook=hook)
    a, v = w.agents[0], w.vehicle()
    assert cut and code == EXIT_ABORTED and a.flight.phase == Phase.ABORTED
    assert "gas readings stopped in flight (--require-sensor): returned home" in a.flight.reason
    t_rtl = next(t.vehicle_time_s for t in a.flight.transitions if t.new == "end_action")
    assert 2.0 - 0.25 <= t_rtl - cut[0] <= 2.0 + 0.25  # warning time after the last frame (every 0.2 s)
    assert a.flight.end_action == "rtl" and not v.armed and v.landed
    assert v.mode in (FlightMode.RTL, FlightMode.LAND)
    assert a.mission.counters["births"] > 0  # readings reached the map before the cut


def test_a_line_sensor_gets_no_footprint_stream_request(tmp_path):
    w = MemWorld(n=1, transport=False, agent_kw=dict(
        steps=10, n_agents=1, sensor=SensorConfig(url="udp://127.0.0.1:0", no_readings_warn_s=2.0)))
    run_agent(w, max_s=8.0)
    assert stream_requests(w, 0, GAS_FOOTPRINT) == []
    assert len(stream_requests(w, 0, LOCAL_POSITION_NED)) >= 1
    w.agents[0].close()
