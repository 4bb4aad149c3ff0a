"""Unit tests of the pure vehicle state machine on the sim core: no sockets, virtual time."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from comms.dialect import FootprintAssembler, load_mavlink
from sim_vehicle.config import VehicleConfig
from sim_vehicle.modes import FlightMode
from sim_vehicle.simcore import SimConfig, SimCore
from sim_vehicle.world import load_scenario

m = load_mavlink()
SCEN = load_scenario()
GCS = (245, 190)


def make_sim(n=1, **vc) -> SimCore:
    cfgs = [VehicleConfig(sysid=i + 1, start_pos_m=tuple(SCEN.start_positions_m[i]),
                          fence_extent_m=SCEN.field.extent, uid=100 + i, **vc) for i in range(n)]
    return SimCore(SimConfig(), SCEN.field, cfgs)


def _src(msg):
    msg._header = m.MAVLink_header(msg.id, srcSystem=GCS[0], srcComponent=GCS[1])
    return msg


def cmd(v, c, *p, target=None):
    p = list(p) + [0.0] * (7 - len(p))
    v.handle(_src(m.MAVLink_command_long_message(v.sysid if target is None else target, 1, c, 0, *p)), "api", v.now_s)
    out = v.take()
    acks = [o.msg for o in out if o.msg.get_type() == "COMMAND_ACK"]
    return (acks[0].result if acks else None), out


def sp_vel(v, north, east, down, mask=0x0DC7):
    v.handle(_src(m.MAVLink_set_position_target_local_ned_message(
        0, v.sysid, 1, 1, mask, 0, 0, 0, north, east, down, 0, 0, 0, 0, 0)), "api", v.now_s)


def fly_to_hover(sim, v, alt=None):
    assert cmd(v, 400, 1)[0] == 0
    assert cmd(v, 22, *([math.nan] * 7))[0] == 0
    sim.run_for(6.0)
    assert v.mode == FlightMode.HOLD and not v.landed
    v.take()


def test_takeoff_nan_uses_mis_takeoff_alt_and_amsl_param7():
    sim = make_sim(2)
    v, w = sim.vehicles
    v.params.set("MIS_TAKEOFF_ALT", 4.0)
    fly_to_hover(sim, v)
    assert v.truth_pos[2] == pytest.approx(4.0, abs=0.2)
    # PX4: COMMAND_LONG NAV_TAKEOFF param7 is AMSL
    assert cmd(w, 400, 1)[0] == 0
    assert cmd(w, 22, math.nan, 0, 0, math.nan, math.nan, math.nan, 488.0 + 7.0)[0] == 0
    sim.run_for(8.0)
    assert w.truth_pos[2] == pytest.approx(7.0, abs=0.2)


def test_prearm_checks_refuse_and_disarm_refused_in_air():
    sim = make_sim()
    v = sim.vehicles[0]
    v.prearm_fail_reason = "test says no"
    res, out = cmd(v, 400, 1)
    assert res == m.MAV_RESULT_TEMPORARILY_REJECTED and not v.armed
    assert any(o.msg.get_type() == "STATUSTEXT" and "test says no" in o.msg.text for o in out)
    v.prearm_fail_reason = None
    v.battery.used_mah = 0.95 * v.battery.capacity_mah
    sim.run_for(0.1)
    assert cmd(v, 400, 1)[0] == m.MAV_RESULT_TEMPORARILY_REJECTED
    v.battery.used_mah = 0.0
    v.battery.warning_level = 0
    assert cmd(v, 400, 1, 21196)[0] == 0  # force arm skips the checks
    assert cmd(v, 22, *([math.nan] * 7))[0] == 0
    sim.run_for(3.0)
    assert cmd(v, 400, 0)[0] == m.MAV_RESULT_DENIED and v.armed


def test_offboard_requires_fresh_setpoints_and_failsafe_timing_exact():
    sim = make_sim()
    v = sim.vehicles[0]
    fly_to_hover(sim, v)
    assert cmd(v, 176, 1, 6, 0)[0] == m.MAV_RESULT_TEMPORARILY_REJECTED
    sp_vel(v, 1.0, 0.0, 0.0)
    assert cmd(v, 176, 1 | 128 | 64, 6, 0)[0] == 0  # only bit 0 of param1 is read
    assert v.mode == FlightMode.OFFBOARD
    for _ in range(20):
        sp_vel(v, 1.0, 0.0, 0.0)
        sim.run_for(0.2)
    t_last = sim.now_s
    sp_vel(v, 1.0, 0.0, 0.0)
    while v.mode == FlightMode.OFFBOARD:
        sim.step()
    assert 1.0 <= sim.now_s - t_last <= 1.0 + 2 * sim.dt_s
    assert v.mode == FlightMode.HOLD
    texts = [o.msg.text for o in v.take() if o.msg.get_type() == "STATUSTEXT"]
    assert any("Offboard lost" in t for t in texts)
    # stale setpoints cannot re-enter OFFBOARD
    assert cmd(v, 176, 1, 6, 0)[0] == m.MAV_RESULT_TEMPORARILY_REJECTED
    assert cmd(v, 176, 0, 6, 0)[0] == m.MAV_RESULT_DENIED  # custom-mode bit clear


def test_offboard_loss_action_param_land():
    sim = make_sim()
    v = sim.vehicles[0]
    v.params.set("COM_OBL_RC_ACT", 4)
    fly_to_hover(sim, v)
    sp_vel(v, 0.0, 0.0, 0.0)
    assert cmd(v, 176, 1, 6, 0)[0] == 0
    sim.run_for(1.1)
    assert v.mode == FlightMode.LAND
    sim.run_for(12.0)
    assert v.landed and not v.armed  # COM_DISARM_LAND


def test_velocity_limit_and_body_frame():
    sim = make_sim()
    v = sim.vehicles[0]
    fly_to_hover(sim, v)
    v.params.set("MPC_XY_VEL_MAX", 3.0)
    sp_vel(v, 20.0, 0.0, 0.0)
    assert cmd(v, 176, 1, 6, 0)[0] == 0
    speeds = []
    for _ in range(40):
        sp_vel(v, 20.0, 0.0, 0.0)
        sim.run_for(0.2)
        speeds.append(math.hypot(*v.truth_vel[:2]))
    assert max(speeds) <= 3.0 + 0.05 and speeds[-1] > 2.8
    # yaw to east (90 deg) with 0x09C7, then BODY_NED forward -> east
    for _ in range(30):
        v.handle(_src(m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0x09C7, 0, 0, 0, 0, 0, 0, 0, 0, 0, math.pi / 2, 0)), "api", v.now_s)
        sim.run_for(0.2)
    assert v.yaw_rad == pytest.approx(math.pi / 2, abs=0.05)
    for _ in range(30):
        v.handle(_src(m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 8, 0x05C7, 0, 0, 0, 2.0, 0, 0, 0, 0, 0, 0, 0)), "api", v.now_s)
        sim.run_for(0.2)
    assert v.truth_vel[0] == pytest.approx(2.0, abs=0.2) and abs(v.truth_vel[1]) < 0.2


def test_position_setpoint_and_geofence_hold_at_boundary():
    sim = make_sim()
    v = sim.vehicles[0]
    fly_to_hover(sim, v)
    # position setpoint in LOCAL_NED: north 40, east 30, 6 m up
    for _ in range(3):
        v.handle(_src(m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0x0DF8, 40.0, 30.0, -6.0, 0, 0, 0, 0, 0, 0, 0, 0)), "api", v.now_s)
    assert cmd(v, 176, 1, 6, 0)[0] == 0
    for _ in range(100):
        v.handle(_src(m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0x0DF8, 40.0, 30.0, -6.0, 0, 0, 0, 0, 0, 0, 0, 0)), "api", v.now_s)
        sim.run_for(0.2)
    np.testing.assert_allclose(v.truth_pos, [30.0, 40.0, 6.0], atol=0.3)
    # fly west (out of the field at x = 0): Hold at the boundary + STATUSTEXT
    v.take()
    for _ in range(60):
        if v.mode != FlightMode.OFFBOARD:
            break
        sp_vel(v, 0.0, -5.0, 0.0)
        sim.run_for(0.2)
    assert v.mode == FlightMode.HOLD
    texts = [o.msg.text for o in v.take() if o.msg.get_type() == "STATUSTEXT"]
    assert any("Geofence" in t for t in texts)
    sim.run_for(10.0)
    assert 0.0 <= v.truth_pos[0] <= 3.0 and math.hypot(*v.truth_vel[:2]) < 0.2
    # back to OFFBOARD and out again: the fence acts again
    sp_vel(v, 0.0, -5.0, 0.0)
    assert cmd(v, 176, 1, 6, 0)[0] == 0
    for _ in range(30):
        if v.mode != FlightMode.OFFBOARD:
            break
        sp_vel(v, 0.0, -5.0, 0.0)
        sim.run_for(0.2)
    assert v.mode == FlightMode.HOLD
    sim.run_for(10.0)
    assert 0.0 <= v.truth_pos[0] <= 3.0


def test_battery_failsafe_returns_home_and_lands():
    sim = make_sim()
    v = sim.vehicles[0]
    fly_to_hover(sim, v)
    sp_vel(v, 0.0, 0.0, 0.0)
    assert cmd(v, 176, 1, 6, 0)[0] == 0
    for _ in range(25):
        sp_vel(v, 3.0, 3.0, 0.0)
        sim.run_for(0.2)
    away = v.truth_pos.copy()
    assert math.hypot(away[0] - v.home_m[0], away[1] - v.home_m[1]) > 10
    v.battery.used_mah = 0.935 * v.battery.capacity_mah  # just above critical (7 %)
    for _ in range(100):
        sp_vel(v, 0.0, 0.0, 0.0)
        sim.run_for(0.2)
        if v.mode == FlightMode.RTL:
            break
    assert v.mode == FlightMode.RTL and v.battery.warning_level >= 2
    sim.run_for(60.0)
    assert v.landed and not v.armed
    assert math.hypot(v.truth_pos[0] - v.home_m[0], v.truth_pos[1] - v.home_m[1]) < 1.0


def test_preflight_auto_disarm():
    sim = make_sim()
    v = sim.vehicles[0]
    assert cmd(v, 400, 1)[0] == 0
    sim.run_for(9.5)
    assert v.armed
    sim.run_for(1.0)
    assert not v.armed


def test_streams_request_message_params_and_sensor():
    sim = make_sim()
    v = sim.vehicles[0]
    sim.run_for(1.0)
    v.take()
    # SET_MESSAGE_INTERVAL: ATTITUDE at 2 Hz on the API link (sim time); GCS link unchanged
    assert cmd(v, 511, m.MAVLINK_MSG_ID_ATTITUDE, 500000)[0] == 0
    sim.run_for(5.0)
    out = v.take()
    api_att = [o for o in out if o.link == "api" and o.msg.get_type() == "ATTITUDE"]
    gcs_att = [o for o in out if o.link == "gcs" and o.msg.get_type() == "ATTITUDE"]
    assert 9 <= len(api_att) <= 11 and 9 <= len(gcs_att) <= 11
    res, out = cmd(v, 511, m.MAVLINK_MSG_ID_ATTITUDE, -1)
    sim.run_for(2.0)
    assert not [o for o in v.take() if o.link == "api" and o.msg.get_type() == "ATTITUDE"]
    # REQUEST_MESSAGE: the ACK first, then the message, on the asking link only
    res, out = cmd(v, 512, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    types = [o.msg.get_type() for o in out]
    assert res == 0 and types.index("COMMAND_ACK") < types.index("AUTOPILOT_VERSION")
    assert out[types.index("AUTOPILOT_VERSION")].msg.uid == 100
    assert cmd(v, 512, 9999)[0] == m.MAV_RESULT_DENIED
    # parameters: bytewise INT32 encoding round trip
    assert v.params.encode("MAV_SYS_ID") == struct.unpack("<f", struct.pack("<i", 1))[0]
    assert v.params.decode("COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 3))[0], 6) == 3
    # GAS_FOOTPRINT: one frame per SIM_GAS_DT (0.2 s) of sim time, from the true state
    sim.run_for(2.0)
    fp = [o.msg for o in v.take() if o.msg.get_type() == "GAS_FOOTPRINT"]
    asm = FootprintAssembler()
    for f in fp:  # attach a header like the wire would
        f._header = m.MAVLink_header(f.id, srcSystem=1, srcComponent=1)
    frames = [f for f in (asm.add(x) for x in fp) if f is not None]
    assert 9 <= len(frames) <= 11
    assert all(f.offsets_m.shape == (16, 2) for f in frames)
    assert all(np.hypot(*f.offsets_m.T).max() <= 10.0 + 1e-4 for f in frames)
    seqs = [f.frame_seq for f in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    truth = SCEN.field.value_at(v.truth_pos[:2] + frames[-1].offsets_m)
    assert np.corrcoef(truth, frames[-1].values)[0, 1] > 0.5 or truth.std() < 1e-7


@settings(max_examples=60, deadline=None)
@given(hs.lists(hs.tuples(hs.integers(0, 0xFFFF), hs.sampled_from([0, 1, 7, 8, 9, 12]),
                          hs.lists(hs.floats(allow_nan=True, allow_infinity=True, width=32), min_size=7, max_size=7)),
                min_size=1, max_size=8))
def test_any_setpoint_keeps_state_finite_and_limited(msgs):
    sim = make_sim()
    v = sim.vehicles[0]
    v.armed = True
    v.mode = FlightMode.OFFBOARD
    for mask, frame, f in msgs:
        v.handle(_src(m.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, mask, f[0], f[1], f[2], f[3], f[4], f[5], 0, 0, 0, f[6], 0)), "api", v.now_s)
        sim.run_for(0.4)
        assert np.all(np.isfinite(v.truth_pos)) and np.all(np.isfinite(v.truth_vel))
        assert math.hypot(*v.truth_vel[:2]) <= v.params["MPC_XY_VEL_MAX"] + 0.05
        assert math.isfinite(v.yaw_rad)


def test_global_int_position_setpoint():
    sim = make_sim()
    v = sim.vehicles[0]
    fly_to_hover(sim, v)
    lat, lon, _ = v.cfg.origin.to_geodetic(50.0, 60.0, 0.0)  # x east 50, y north 60

    def send():
        v.handle(_src(m.MAVLink_set_position_target_global_int_message(
            0, 1, 1, 6, 0x0DF8, int(lat * 1e7), int(lon * 1e7), 8.0, 0, 0, 0, 0, 0, 0, 0, 0)), "api", v.now_s)
    send()
    assert cmd(v, 176, 1, 6, 0)[0] == 0
    for _ in range(150):
        send()
        sim.run_for(0.2)
    np.testing.assert_allclose(v.truth_pos, [50.0, 60.0, 8.0], atol=0.3)
    before = v.counters["rejected_setpoint"]
    v.handle(_src(m.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 6, 0x0DF8, 1_000_000_000, int(lon * 1e7), 8.0, 0, 0, 0, 0, 0, 0, 0, 0)), "api", v.now_s)
    assert v.counters["rejected_setpoint"] == before + 1


def test_gps_noise_is_bounded_and_only_in_reported_position():
    sim = make_sim(gps_noise_m=1.0)
    v = sim.vehicles[0]
    fly_to_hover(sim, v)
    errs, truths = [], []
    for _ in range(300):
        sim.run_for(0.2)
        errs.append(v.est_pos[:2] - v.truth_pos[:2])
        truths.append(v.truth_pos[:2].copy())
    errs = np.array(errs)
    assert 0.3 < errs.std() < 2.0 and np.abs(errs).max() < 6.0
    lp = [o.msg for o in v.take() if o.msg.get_type() == "LOCAL_POSITION_NED"][-1]
    assert lp.y == pytest.approx(v.est_pos[0], abs=0.3)  # NED y = east = est x
    # Hold controls on the estimate: the true position wanders by about the estimate error
    assert np.ptp(np.array(truths), axis=0).max() < 8.0
