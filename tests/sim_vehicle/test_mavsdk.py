"""Conformance with MAVSDK 4.x (the native in-process binding, a real third-party client):
vehicle 2 of a 3-vehicle sim, exactly as a MAVSDK user would fly PX4 SITL."""

from __future__ import annotations

import time

import pytest

from mavclient import API_OUT
from polling import wait_or_fail

from testdeps import require_module  # noqa: E402
mavsdk = require_module("mavsdk", "MAVSDK conformance")  # a test dependency: missing = fail, not skip
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

pytestmark = pytest.mark.timeout(120)
OFFSET = 200


def wait_for(pred, timeout_s: float, what: str):
    return wait_or_fail(pred, timeout_s, what)


@pytest.fixture
def mavsdk_vehicle2(sim_factory):
    st = sim_factory(3, OFFSET, "--speedup", "4")
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(m.add_any_connection(f"udpin://0.0.0.0:{API_OUT + OFFSET + 1}")) == 0
        system = m.first_autopilot(10.0)
        assert system is not None, "MAVSDK found no autopilot"
        yield st, system
    finally:
        m.destroy()


def test_mavsdk_flies_vehicle_2(mavsdk_vehicle2):
    st, system = mavsdk_vehicle2
    assert system.get_system_id() == 2
    tel, action, offboard = Telemetry(system), Action(system), Offboard(system)

    # position, health, battery, flight mode, landed state
    pos = wait_for(lambda: (p := tel.position()) and p.latitude_deg == p.latitude_deg and p, 5, "position")
    assert 47.39 < pos.latitude_deg < 47.41 and 8.54 < pos.longitude_deg < 8.56
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.1)
    health = wait_for(lambda: (h := tel.health()) and h.is_global_position_ok and h.is_home_position_ok and h, 5, "health")
    assert health.is_armable and health.is_local_position_ok and health.is_gyrometer_calibration_ok
    bat = wait_for(lambda: (b := tel.battery()) and b.remaining_percent > 0 and b, 5, "battery")
    assert bat.remaining_percent == pytest.approx(100.0, abs=1.0) and bat.voltage_v > 14
    assert tel.flight_mode() == FlightMode.HOLD
    assert tel.landed_state() == LandedState.ON_GROUND
    assert not tel.armed()

    # parameters through MAVSDK (PX4 bytewise INT32 encoding)
    param = Param(system)
    assert param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
    assert param.get_param_int("MAV_SYS_ID") == 2
    param.set_param_int("COM_OBL_RC_ACT", 5)
    assert st.call(lambda s: s.core.vehicles[1].params["COM_OBL_RC_ACT"]) == 5

    # arm, take off to 5 m
    action.arm()
    wait_for(tel.armed, 3, "armed")
    action.set_takeoff_altitude(5.0)
    action.takeoff()
    wait_for(lambda: tel.position().relative_altitude_m > 4.6, 20, "takeoff to 5 m")
    wait_for(lambda: tel.landed_state() == LandedState.IN_AIR, 10, "in air")

    # offboard velocity: 2 m/s east -> moves east (x grows), not north
    start = st.call(lambda s: s.core.vehicles[1].truth_pos.copy())
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 2.0, 0.0, 90.0))
    offboard.start()
    wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5, "OFFBOARD")
    wait_for(lambda: tel.velocity_ned().east_m_s > 1.7, 10, "eastward velocity")
    time.sleep(0.5)
    moved = st.call(lambda s: s.core.vehicles[1].truth_pos.copy()) - start
    assert moved[0] > 2.0 and abs(moved[1]) < 0.5 * moved[0]
    assert abs(tel.velocity_ned().north_m_s) < 0.4

    # stop: zero velocity, leave offboard (MAVSDK switches to Hold)
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
    wait_for(lambda: abs(tel.velocity_ned().east_m_s) < 0.3, 10, "stopped")
    offboard.stop()
    wait_for(lambda: tel.flight_mode() == FlightMode.HOLD, 5, "HOLD after offboard stop")

    # land, then PX4-style auto-disarm
    action.land()
    wait_for(lambda: tel.flight_mode() == FlightMode.LAND, 5, "LAND")
    wait_for(lambda: tel.landed_state() == LandedState.ON_GROUND, 30, "on ground")
    wait_for(lambda: not tel.armed(), 15, "auto-disarm")

    # the other vehicles never moved
    others = st.call(lambda s: [v.truth_pos.copy() for v in (s.core.vehicles[0], s.core.vehicles[2])])
    assert all(p[2] == 0.0 for p in others)
