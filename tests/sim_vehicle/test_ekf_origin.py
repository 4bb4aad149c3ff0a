"""Per-vehicle EKF origins (sim_vehicle.geo.EkfFrame): what each vehicle reports in local
coordinates is about its own GPS_GLOBAL_ORIGIN through its flight stack's projection, geodetic
messages stay consistent, and local setpoints are taken in the same frame. Pure, virtual time."""
from __future__ import annotations

import math

import numpy as np
import pytest

from comms.dialect import load_mavlink
from comms.geodesy import (ARDUPILOT_PROJECTION, PX4_PROJECTION, Geodetic, LocalFrameTransform,
                           geodetic_to_enu)
from sim_vehicle.cli import build_parser, config_from_args
from sim_vehicle.config import VehicleConfig
from sim_vehicle.errors import ConfigError
from sim_vehicle.geo import EkfFrame, GeoOrigin
from sim_vehicle.simcore import SimConfig, SimCore
from sim_vehicle.world import load_scenario

m = load_mavlink()
SCEN = load_scenario()
GCS = (245, 190)
FIELD = GeoOrigin(47.397742, 8.545594, 488.0)


def make_sim(autopilot="px4", origins=((15.0, 15.0), (47.0, 39.0))) -> SimCore:
    cfgs = [VehicleConfig(sysid=i + 1, start_pos_m=(15.0 + 12.0 * i, 15.0), fence_extent_m=SCEN.field.extent,
                          uid=100 + i, ekf_origin_m=o, ekf_wait_s=0.5) for i, o in enumerate(origins)]
    return SimCore(SimConfig(autopilot=autopilot), SCEN.field, cfgs)


def _src(msg):
    msg._header = m.MAVLink_header(msg.id, srcSystem=GCS[0], srcComponent=GCS[1])
    return msg


def latest(out, kind):
    msgs = [o.msg for o in out if o.msg.get_type() == kind]
    return msgs[-1] if msgs else None


def request(v, msg_id):
    v.handle(_src(m.MAVLink_command_long_message(v.sysid, 1, 512, 0, float(msg_id), 0, 0, 0, 0, 0, 0)), "api", v.now_s)
    out = v.take()
    ack = latest(out, "COMMAND_ACK")
    return ack.result, out


@pytest.mark.parametrize("autopilot,proj", [("px4", PX4_PROJECTION), ("ardupilot", ARDUPILOT_PROJECTION)])
def test_local_position_is_about_the_own_origin_and_geodetic_agrees(autopilot, proj):
    sim = make_sim(autopilot)
    sim.run_for(3.0)
    for v in sim.vehicles:
        v.streams["api"].set_rate("LOCAL_POSITION_NED", 10.0, v.now_s)
        v.streams["api"].set_rate("GLOBAL_POSITION_INT", 10.0, v.now_s)
    sim.run_for(0.5)
    for i, v in enumerate(sim.vehicles):
        res, out = request(v, 49)
        assert res == 0
        o = latest(out, "GPS_GLOBAL_ORIGIN")
        origin = Geodetic.from_mavlink_int(o.latitude, o.longitude, o.altitude)
        # the origin is where the config put it: (15, 15) and (47, 39) in the field frame
        want = ((15.0, 15.0), (47.0, 39.0))[i]
        np.testing.assert_allclose(FIELD.to_local(origin.lat_deg, origin.lon_deg, origin.alt_m)[:2], want, atol=0.02)
        sim.run_for(0.2)
        out = v.take()
        lp, gp = latest(out, "LOCAL_POSITION_NED"), latest(out, "GLOBAL_POSITION_INT")
        # the vehicle sits at its spawn point: local = spawn - origin, through the stack's projection
        t = LocalFrameTransform(FIELD.geodetic, origin, proj)
        field = t.position_to_mission([lp.x, lp.y, lp.z])
        np.testing.assert_allclose(field[:2], v.truth_pos[:2], atol=1e-3)
        g = geodetic_to_enu(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3, FIELD.geodetic)
        np.testing.assert_allclose(g[:2], v.truth_pos[:2], atol=0.02)
        res, out = request(v, 242)
        assert res == 0
        h = latest(out, "HOME_POSITION")
        hf = t.position_to_mission([h.x, h.y, h.z])
        hg = geodetic_to_enu(h.latitude * 1e-7, h.longitude * 1e-7, h.altitude * 1e-3, FIELD.geodetic)
        np.testing.assert_allclose(hf[:2], hg[:2], atol=0.02)
    # the two local frames differ by the origins' 40 m
    assert math.dist((15.0, 15.0), (47.0, 39.0)) == pytest.approx(40.0)


def test_origin_is_announced_once_when_the_ekf_has_it():
    sim = make_sim("ardupilot")
    v = sim.vehicles[0]
    v.take()
    assert request(v, 49)[0] != 0  # ArduPilot before its EKF uses GPS: no origin yet
    sim.run_for(3.0)
    sent = [o for o in v.take() if o.msg.get_type() == "GPS_GLOBAL_ORIGIN"]
    assert len(sent) == 1 and sent[0].link is None  # on every link, once
    sim.run_for(2.0)
    assert not [o for o in v.take() if o.msg.get_type() == "GPS_GLOBAL_ORIGIN"]


def test_local_velocity_setpoint_moves_the_vehicle_in_its_own_frame():
    sim = make_sim("px4")
    v = sim.vehicles[1]  # origin 40 m from vehicle 1's, 32 m east and 24 m north of its spawn... frame differs
    v.handle(_src(m.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)), "api", v.now_s)
    v.handle(_src(m.MAVLink_command_long_message(2, 1, 22, 0, *([math.nan] * 7))), "api", v.now_s)
    sim.run_for(6.0)
    target_local = np.array([10.0, -20.0])  # x east, y north about the EKF origin
    for _ in range(300):
        v.handle(_src(m.MAVLink_set_position_target_local_ned_message(
            0, 2, 1, 1, 0x0DF8, target_local[1], target_local[0], -8.0, 0, 0, 0, 0, 0, 0, 0, 0)), "api", v.now_s)
        v.handle(_src(m.MAVLink_command_long_message(2, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)), "api", v.now_s)
        sim.run_for(0.1)
    want = v.ekf.field_pos([target_local[0], target_local[1], 8.0])
    np.testing.assert_allclose(v.truth_pos[:2], want[:2], atol=0.3)
    np.testing.assert_allclose(want[:2], [47.0 + 10.0, 39.0 - 20.0], atol=0.05)  # ~ origin + offset


def test_shared_is_the_old_field_frame_and_the_cli_picks_spawn():
    f = EkfFrame(FIELD, None)
    np.testing.assert_array_equal(f.local_pos([12.5, -3.0, 4.0]), [12.5, -3.0, 4.0])
    cfg, _ = config_from_args(build_parser().parse_args(["--n", "2", "--start", "line"]))
    assert [vc.ekf_origin_m for vc in cfg.vehicles] == [None, None]
    cfg, _ = config_from_args(build_parser().parse_args(["--n", "2", "--start", "line", "--ekf-origin", "spawn"]))
    assert [vc.ekf_origin_m for vc in cfg.vehicles] == [vc.start_pos_m for vc in cfg.vehicles]
    with pytest.raises(ConfigError):
        VehicleConfig(sysid=1, start_pos_m=(0, 0), fence_extent_m=(0, 1, 0, 1), ekf_origin_m=(math.nan, 0.0))


def test_field_geodesy_is_exact_wgs84_enu():
    lat, lon, alt = FIELD.to_geodetic(150.0, -80.0, 12.0)
    np.testing.assert_allclose(geodetic_to_enu(lat, lon, alt, FIELD.geodetic), [150.0, -80.0, 12.0], atol=1e-6)
    np.testing.assert_allclose(FIELD.to_local(lat, lon, alt), [150.0, -80.0, 12.0], atol=1e-6)
