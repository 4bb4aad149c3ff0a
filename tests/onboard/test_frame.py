"""The agent's mission frame: built from the vehicle's own reference, checked, refused when wrong."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comms.dialect import load_mavlink
from comms.geodesy import (ARDUPILOT_PROJECTION, PX4_PROJECTION, TANGENT_PLANE, Geodetic,
                           enu_to_geodetic, geodetic_to_enu)
from comms.missionfile import load_mission
from onboard.errors import OnboardError
from onboard.frame import (REQUEST_HOME, REQUEST_ORIGIN, FrameConfig, MissionFrame, MissionFrameError,
                           projection_for_autopilot)
from onboard.link import LinkConfig, VehicleLink

mavlink = load_mavlink()
PARSER = mavlink.MAVLink(None)
MISSION = load_mission()  # the shipped landfill mission: 200 x 200 m box at the origin
AREA = MISSION.area.vertices_m


def enc(sysid):
    return mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)


def wire(msg, sysid=1):
    return PARSER.parse_buffer(msg.pack(enc(sysid)))[0]


def geodetic_at(x, y, z=0.0) -> Geodetic:
    lat, lon, alt = enu_to_geodetic(np.array([x, y, z], float), MISSION.origin)
    return Geodetic(float(lat), float(lon), float(alt))


class FakeVehicle:
    """What a PX4/ArduPilot reports about itself: an EKF origin (quantized to 1e-7 deg / mm as on
    the wire), local NED through the stack's own projection, and GLOBAL_POSITION_INT."""

    def __init__(self, sysid, origin: Geodetic, autopilot=12):
        self.sysid, self.autopilot = sysid, autopilot
        self.proj = projection_for_autopilot(autopilot)
        self.lat_e7, self.lon_e7 = round(origin.lat_deg * 1e7), round(origin.lon_deg * 1e7)
        self.alt_mm = round(origin.alt_m * 1e3)
        self.origin = Geodetic.from_mavlink_int(self.lat_e7, self.lon_e7, self.alt_mm)

    def heartbeat(self):
        return wire(mavlink.MAVLink_heartbeat_message(2, self.autopilot, 1, 0, 3, 3), self.sysid)

    def origin_msg(self):
        return wire(mavlink.MAVLink_gps_global_origin_message(self.lat_e7, self.lon_e7, self.alt_mm, 0), self.sysid)

    def ned_of(self, g: Geodetic):
        return self.proj.to_local(self.origin, g.lat_deg, g.lon_deg, g.alt_m)

    def local(self, ned, t_ms=1000, vel=(0.0, 0.0, 0.0)):
        return wire(mavlink.MAVLink_local_position_ned_message(t_ms, *map(float, ned), *map(float, vel)), self.sysid)

    def global_int(self, ned, t_ms=1000, shift_m=(0.0, 0.0)):
        lat, lon, alt = self.proj.to_geodetic(self.origin, [ned[0] + shift_m[0], ned[1] + shift_m[1], ned[2]])
        return wire(mavlink.MAVLink_global_position_int_message(
            t_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), round((-ned[2]) * 1e3), 0, 0, 0, 0), self.sysid)

    def home(self, ned, shift_m=(0.0, 0.0)):
        lat, lon, alt = self.proj.to_geodetic(self.origin, [ned[0] + shift_m[0], ned[1] + shift_m[1], ned[2]])
        return wire(mavlink.MAVLink_home_position_message(
            round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), *map(float, ned), [1, 0, 0, 0], 0, 0, 0, 0),
            self.sysid)

    def all_msgs(self, at: Geodetic, home_at: Geodetic | None = None):
        ned = self.ned_of(at)
        out = [self.heartbeat(), self.origin_msg(), self.local(ned), self.global_int(ned)]
        if home_at is not None:
            out.append(self.home(self.ned_of(home_at)))
        return out


def frame(sysid=1, **kw) -> MissionFrame:
    return MissionFrame(FrameConfig.from_mission(MISSION, sysid, **kw))


def fed(f: MissionFrame, msgs):
    for m in msgs:
        f.feed(m)
    return f


def test_two_ekf_origins_40_m_apart_give_one_mission_frame():
    # vehicle 1 (PX4) got GPS 20 m west of the south-west corner, vehicle 2 (ArduPilot) 20 m east
    # of it: origins 40 m apart. Both hover over the same physical point P.
    v1 = FakeVehicle(1, geodetic_at(-20.0, 0.0, 0.0), autopilot=12)
    v2 = FakeVehicle(2, geodetic_at(20.0, 0.0, 0.0), autopilot=3)
    p = geodetic_at(60.0, 80.0, 10.0)
    links, frames = [], []
    for v in (v1, v2):
        link, f = VehicleLink(LinkConfig(sysid=v.sysid)), frame(v.sysid)
        for m in v.all_msgs(p, home_at=v.origin):
            link.feed(m, 0.0)
            f.feed(m)
        assert f.check().ok, f.check().problem
        links.append(link)
        frames.append(f)
    naive = [lk.state.pos_m for lk in links]  # today's behaviour: local frame = mission frame
    assert np.linalg.norm(naive[0][:2] - naive[1][:2]) == pytest.approx(40.0, abs=0.2)
    mission = [f.to_mission_position(lk.state.pos_m) for f, lk in zip(frames, links)]
    assert np.abs(mission[0] - mission[1]).max() < 1e-3  # float32 LOCAL_POSITION_NED on the wire only
    assert np.allclose(mission[0], [60.0, 80.0, 10.0], atol=0.02)
    # and a mission-frame setpoint comes back into each vehicle's own frame the same way
    v_cmd = np.array([3.0, -4.0, 0.0])
    for f, lk in zip(frames, links):
        v_local = f.to_local_velocity(v_cmd, lk.state.pos_m)
        assert np.allclose(f.to_mission_velocity(v_local, lk.state.pos_m), v_cmd, atol=1e-12)
        assert np.allclose(v_local, v_cmd, atol=1e-4)  # the tangent planes are 60 m apart


def test_check_reports_offsets_and_errors():
    v = FakeVehicle(1, geodetic_at(15.0, -10.0, 2.0))
    f = fed(frame(), v.all_msgs(geodetic_at(15.0, -10.0, 2.0), home_at=geodetic_at(15.0, -10.0, 2.0)))
    c = f.require()
    assert c.ok and c.problem is None and c.waiting_for == ()
    assert np.allclose(c.ekf_origin_mission_m, [15.0, -10.0, 2.0], atol=0.02)
    assert c.global_error_m < 0.05 and c.home_error_m < 0.05
    assert c.distance_to_area_m == pytest.approx(10.0, abs=0.05)  # 10 m south of the box
    assert f.ekf_origin == v.origin and f.counters["origins"] == 1


def test_missing_reference_is_refused_with_one_line():
    v = FakeVehicle(1, geodetic_at(0.0, 0.0))
    msgs = [m for m in v.all_msgs(geodetic_at(5.0, 5.0)) if m.get_type() != "GPS_GLOBAL_ORIGIN"]
    f = fed(frame(), msgs)
    c = f.check()
    assert not c.ok and c.waiting_for == ("GPS_GLOBAL_ORIGIN",)
    assert "GPS_GLOBAL_ORIGIN" in c.problem and "\n" not in c.problem
    with pytest.raises(MissionFrameError, match=r"^sysid 1: no mission frame: the vehicle has not sent its "
                                                r"reference GPS_GLOBAL_ORIGIN") as exc:
        f.require()
    assert isinstance(exc.value, OnboardError) and isinstance(exc.value, ValueError)
    with pytest.raises(MissionFrameError, match="no mission frame yet"):
        f.to_mission_position([0.0, 0.0, 0.0])
    f.feed(wire(mavlink.MAVLink_gps_global_origin_message(0, 0, 0, 0)))  # "not set"
    assert not f.has_origin and f.check().waiting_for == ("GPS_GLOBAL_ORIGIN",)
    f.feed(v.origin_msg())
    assert f.check().ok


def test_nothing_yet_names_every_missing_message():
    c = frame().check()
    assert c.waiting_for == ("HEARTBEAT", "GPS_GLOBAL_ORIGIN", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")


def test_other_systems_are_ignored():
    v = FakeVehicle(2, geodetic_at(0.0, 0.0))
    f = fed(frame(sysid=1), v.all_msgs(geodetic_at(1.0, 1.0)))
    assert not f.has_origin and f.transform is None


def test_global_position_disagreeing_with_the_origin_is_refused():
    v = FakeVehicle(1, geodetic_at(0.0, 0.0))
    ned = v.ned_of(geodetic_at(50.0, 50.0))
    f = fed(frame(), [v.heartbeat(), v.origin_msg(), v.local(ned), v.global_int(ned, shift_m=(30.0, 0.0))])
    c = f.check()
    assert not c.ok and c.waiting_for == ()
    assert c.global_error_m == pytest.approx(30.0, abs=0.1)
    assert c.problem.startswith("sysid 1: local position and GLOBAL_POSITION_INT disagree by 30.0 m horizontally")
    # a looser tolerance lets it through (configurable)
    assert fed(frame(position_tolerance_m=40.0), [v.heartbeat(), v.origin_msg(), v.local(ned),
                                                  v.global_int(ned, shift_m=(30.0, 0.0))]).check().ok


def test_home_position_is_checked_when_its_local_position_is_filled_in():
    v = FakeVehicle(1, geodetic_at(0.0, 0.0))
    at = geodetic_at(40.0, 30.0)
    hned = v.ned_of(geodetic_at(10.0, 10.0))
    base = [v.heartbeat(), v.origin_msg(), v.local(v.ned_of(at)), v.global_int(v.ned_of(at))]
    good = fed(frame(), base + [v.home(hned)]).check()
    assert good.ok and good.home_error_m < 0.05
    bad = fed(frame(), base + [v.home(hned, shift_m=(0.0, 12.0))]).check()
    assert not bad.ok and bad.home_error_m == pytest.approx(12.0, abs=0.1)
    assert "HOME_POSITION's local x, y, z and its latitude/longitude disagree by 12.0 m" in bad.problem


def test_home_without_local_coordinates_is_not_checked():
    # a stack that leaves HOME_POSITION x, y, z at zero: only its geodetic fields mean anything
    v = FakeVehicle(1, geodetic_at(0.0, 0.0))
    at = geodetic_at(40.0, 30.0)
    h = geodetic_at(70.0, 70.0)
    home = wire(mavlink.MAVLink_home_position_message(round(h.lat_deg * 1e7), round(h.lon_deg * 1e7),
                                                      round(h.alt_m * 1e3), 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0))
    c = fed(frame(), [v.heartbeat(), v.origin_msg(), v.local(v.ned_of(at)), v.global_int(v.ned_of(at)), home]).check()
    assert c.ok and c.home_error_m is None


def test_vehicle_implausibly_far_from_the_area_is_refused():
    far = geodetic_at(3100.0, 100.0)  # origin and vehicle 2.9 km east of the box
    v = FakeVehicle(1, far)
    c = fed(frame(), v.all_msgs(far)).check()
    assert not c.ok and c.distance_to_area_m == pytest.approx(2900.0, abs=0.5)
    assert c.problem == ("sysid 1: the vehicle is 2900 m from the survey area (limit 1000 m): "
                         "wrong mission file, wrong vehicle or a bad GPS fix")
    assert fed(frame(max_distance_from_area_m=5000.0), v.all_msgs(far)).check().ok


def test_inside_the_area_has_negative_distance():
    v = FakeVehicle(1, geodetic_at(100.0, 100.0))
    c = fed(frame(), v.all_msgs(geodetic_at(100.0, 100.0))).check()
    assert c.ok and c.distance_to_area_m == pytest.approx(-100.0, abs=0.05)


def test_time_skew_is_bridged_by_velocity_or_waited_out():
    v = FakeVehicle(1, geodetic_at(0.0, 0.0))
    ned0 = v.ned_of(geodetic_at(50.0, 50.0))
    vel = np.array([4.0, -3.0, 0.0])  # NED m/s
    later = ned0 + 0.3 * vel
    msgs = [v.heartbeat(), v.origin_msg(), v.local(ned0, t_ms=1000, vel=vel), v.global_int(later, t_ms=1300)]
    c = fed(frame(), msgs).check()
    assert c.ok and c.global_error_m < 0.05  # 1.5 m travelled in 0.3 s, compensated
    msgs[-1] = v.global_int(ned0 + 0.8 * vel, t_ms=1800)
    c = fed(frame(), msgs).check()
    assert not c.ok and c.waiting_for and "0.80 s apart" in c.problem


def test_origin_change_rebuilds_the_transform():
    v = FakeVehicle(1, geodetic_at(0.0, 0.0))
    f = fed(frame(), v.all_msgs(geodetic_at(5.0, 5.0)))
    before = f.to_mission_position([0.0, 0.0, 0.0])
    v2 = FakeVehicle(1, geodetic_at(25.0, 0.0))
    f.feed(v2.origin_msg())
    after = f.to_mission_position([0.0, 0.0, 0.0])
    assert f.counters["origin_changes"] == 1
    assert after - before == pytest.approx([25.0, 0.0, 0.0], abs=0.02)
    # positions reported about the old origin are not paired with the new one
    c = f.check()
    assert not c.ok and c.waiting_for == ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT")
    assert fed(f, v2.all_msgs(geodetic_at(5.0, 5.0))[2:]).check().ok


@pytest.mark.parametrize("autopilot, proj", [(12, PX4_PROJECTION), (3, ARDUPILOT_PROJECTION), (0, TANGENT_PLANE)])
def test_projection_follows_the_flight_stack(autopilot, proj):
    v = FakeVehicle(1, geodetic_at(0.0, 0.0), autopilot=autopilot)
    f = fed(frame(), [v.heartbeat(), v.origin_msg()])
    assert f.transform.projection == proj
    forced = fed(frame(projection=TANGENT_PLANE), [v.heartbeat(), v.origin_msg()])
    assert forced.transform.projection == TANGENT_PLANE


def test_position_round_trip_in_the_link_convention():
    v = FakeVehicle(1, geodetic_at(-30.0, 12.0, 1.5))
    f = fed(frame(), v.all_msgs(geodetic_at(0.0, 0.0)))
    rng = np.random.default_rng(3)
    for p in rng.uniform([-50, -50, 0], [250, 250, 40], (30, 3)):
        local = f.to_local_position(p)
        assert np.allclose(f.to_mission_position(local), p, atol=1e-6)
    # the link's local x east / y north / z up about the EKF origin, offset by the origin
    assert np.allclose(f.to_mission_position([0.0, 0.0, 0.0]), [-30.0, 12.0, 1.5], atol=0.02)
    assert np.allclose(f.to_mission_position([10.0, 0.0, 3.0]), [-20.0, 12.0, 4.5], atol=0.05)


def test_request_messages_go_through_the_link():
    link = VehicleLink(LinkConfig(sysid=1))
    link.command(512, REQUEST_ORIGIN, 0.0)
    link.command(512, REQUEST_HOME, 0.0)
    sent = [m for m in link.poll(0.0) if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, m.param1) for m in sent] == [(512, 49.0), (512, 242.0)]
    assert link.command_status(512) is None  # keyed by param1: neither request replaces the other


@pytest.mark.parametrize("kw, match", [
    (dict(sysid=0), "sysid must be in 1..255"),
    (dict(area_m=((0.0, 0.0), (1.0, 0.0))), "needs >= 3 vertices"),
    (dict(max_distance_from_area_m=0.0), "max_distance_from_area_m must be a positive number"),
    (dict(position_tolerance_m=math.nan), "position_tolerance_m must be a positive number"),
])
def test_frame_config_is_validated(kw, match):
    args = dict(sysid=1, mission_origin=MISSION.origin, area_m=AREA) | kw
    with pytest.raises(MissionFrameError, match=match):
        FrameConfig(**args)


def test_landfill_start_positions_pass_the_plausibility_check():
    # the simulator's default starts (15 m inside the south edge) with per-vehicle EKF origins there
    for i, x in enumerate([15.0, 27.0, 39.0, 51.0, 63.0]):
        g = geodetic_at(x, 15.0)
        v = FakeVehicle(i + 1, g)
        c = fed(frame(sysid=i + 1), v.all_msgs(g, home_at=g)).check()
        assert c.ok and c.distance_to_area_m == pytest.approx(-15.0, abs=0.05)
        e, n, _ = geodetic_to_enu(v.origin.lat_deg, v.origin.lon_deg, v.origin.alt_m, MISSION.origin)
        assert np.allclose(c.ekf_origin_mission_m[:2], [e, n], atol=1e-6)


def test_frame_config_from_the_mission_file():
    cfg = FrameConfig.from_mission(MISSION, 4, max_distance_from_area_m=250.0)
    assert cfg.mission_origin == MISSION.origin and cfg.area_m == MISSION.area.vertices_m
    assert (cfg.sysid, cfg.max_distance_from_area_m, cfg.position_tolerance_m) == (4, 250.0, 5.0)


def test_setpoint_keeps_mission_horizontal_and_local_vertical():
    # EKF origin 3 km from the mission origin: the verticals differ by ~5e-4 rad, so a plain
    # rotation would leak the climb rate into the horizontal command (and vice versa)
    v = FakeVehicle(1, geodetic_at(3000.0, -2000.0, 4.0))
    f = fed(frame(max_distance_from_area_m=5000.0), v.all_msgs(geodetic_at(3000.0, -2000.0, 4.0)))
    at = np.array([5.0, -7.0, 10.0])
    for cmd_xy, up in (([3.0, -4.0], 0.0), ([0.0, 0.0], 2.0), ([-1.5, 2.5], -1.0)):
        local = f.to_local_setpoint(cmd_xy, up, at)
        assert local[2] == up
        assert np.allclose(f.to_mission_velocity(local, at)[:2], cmd_xy, atol=1e-12)
    plain = f.to_local_velocity([0.0, 0.0, 2.0], at)
    assert np.hypot(*f.to_mission_velocity(plain, at)[:2]) < 1e-12  # a pure mission-frame climb ...
    assert np.hypot(*plain[:2]) > 5e-4  # ... is not a pure local climb 3.6 km away


@settings(max_examples=60, deadline=None)
@given(o1=st.tuples(st.floats(-500, 500), st.floats(-500, 500), st.floats(-10, 10)),
       o2=st.tuples(st.floats(-500, 500), st.floats(-500, 500), st.floats(-10, 10)),
       p=st.tuples(st.floats(-100, 300), st.floats(-100, 300), st.floats(0, 60)),
       aps=st.tuples(st.sampled_from([12, 3, 0]), st.sampled_from([12, 3, 0])))
def test_any_two_ekf_origins_agree_on_a_physical_point(o1, o2, p, aps):
    point = geodetic_at(*p)
    got = []
    for sysid, (o, ap) in enumerate(((o1, aps[0]), (o2, aps[1])), 1):
        v = FakeVehicle(sysid, geodetic_at(*o), autopilot=ap)
        f = fed(frame(sysid), [v.heartbeat(), v.origin_msg()])
        lpn = v.local(v.ned_of(point))  # float32 on the wire
        got.append(f.to_mission_position([lpn.y, lpn.x, -lpn.z]))
    assert np.abs(got[0] - got[1]).max() < 1e-3
    assert np.abs(got[0] - np.array(p)).max() < 1e-3
