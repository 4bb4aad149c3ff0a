"""The simulator's MISSION_TYPE_FENCE protocol and polygon enforcement, in-process (virtual time)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from comms.dialect import load_mavlink
from sim_vehicle.config import VehicleConfig
from sim_vehicle.fence import polygon_field_m, signed_distance_m
from sim_vehicle.modes import FlightMode
from sim_vehicle.simcore import SimConfig, SimCore
from sim_vehicle.world import load_scenario

m = load_mavlink()
SCEN = load_scenario()
GCS = (245, 190)
FENCE = m.MAV_MISSION_TYPE_FENCE
VERTEX = m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
# a 60 m x 60 m square fence around vehicle 1's start (15, 15) in the field frame
SQUARE_M = [(-5.0, -5.0), (55.0, -5.0), (55.0, 55.0), (-5.0, 55.0)]


def make_sim(autopilot: str = "px4") -> SimCore:
    cfg = VehicleConfig(sysid=1, start_pos_m=tuple(SCEN.start_positions_m[0]),
                        fence_extent_m=(-100.0, 300.0, -100.0, 300.0), uid=100)
    return SimCore(SimConfig(autopilot=autopilot), SCEN.field, [cfg])


def _src(msg):
    msg._header = m.MAVLink_header(msg.id, srcSystem=GCS[0], srcComponent=GCS[1])
    return msg


def feed(v, msg):
    v.handle(_src(msg), "api", v.now_s)
    return [o.msg for o in v.take()]


def of(out, kind):
    return [x for x in out if x.get_type() == kind]


def vertices_e7(v, pts_m=SQUARE_M):
    o = v.cfg.origin
    return [tuple(int(round(c * 1e7)) for c in o.to_geodetic(x, y, 0.0)[:2]) for x, y in pts_m]


def item(seq, lat_e7, lon_e7, n, command=VERTEX, frame=m.MAV_FRAME_GLOBAL_INT):
    return m.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, float(n), 0, 0, 0,
                                              lat_e7, lon_e7, 0.0, FENCE)


def upload(v, verts, lose=(), poll=None):
    """Answer the vehicle's MISSION_REQUEST_INTs until its ACK; ``lose``: seqs whose first answer
    is lost (the vehicle must ask again after its retry time)."""
    out = feed(v, m.MAVLink_mission_count_message(1, 1, len(verts), FENCE))
    lost = set(lose)
    for _ in range(50):
        acks = of(out, "MISSION_ACK")
        if acks:
            return acks[0]
        reqs = of(out, "MISSION_REQUEST_INT")
        out = []
        for r in reqs:
            assert r.mission_type == FENCE and (r.target_system, r.target_component) == GCS
            if r.seq in lost:
                lost.discard(r.seq)
                continue
            out += feed(v, item(r.seq, *verts[r.seq], len(verts)))
        if not out:
            v.now_s += 0.3  # the vehicle's retry timer (250 ms)
            out = [o.msg for o in v.geofence.poll(v.now_s)]
    raise AssertionError("no MISSION_ACK")


def download(v):
    out = feed(v, m.MAVLink_mission_request_list_message(1, 1, FENCE))
    n = of(out, "MISSION_COUNT")[0].count
    items = []
    for seq in range(n):
        items += of(feed(v, m.MAVLink_mission_request_int_message(1, 1, seq, FENCE)), "MISSION_ITEM_INT")
    feed(v, m.MAVLink_mission_ack_message(1, 1, m.MAV_MISSION_ACCEPTED, FENCE))
    return items


def test_upload_readback_exact_and_clear():
    v = make_sim().vehicles[0]
    verts = vertices_e7(v)
    assert upload(v, verts).type == m.MAV_MISSION_ACCEPTED
    items = download(v)
    assert [(i.x, i.y) for i in items] == verts
    assert all(i.command == VERTEX and i.param1 == 4 and i.mission_type == FENCE for i in items)
    assert v.geofence.state == "idle" and v.geofence.counters["downloads"] == 1
    poly = v.fence_polygon_m()
    assert np.allclose(poly, SQUARE_M, atol=0.02)
    # the mission list stays empty: only the fence type goes to the fence
    out = feed(v, m.MAVLink_mission_request_list_message(1, 1, 0))
    assert of(out, "MISSION_COUNT")[0].count == 0
    ack = of(feed(v, m.MAVLink_mission_clear_all_message(1, 1, FENCE)), "MISSION_ACK")[0]
    assert ack.type == m.MAV_MISSION_ACCEPTED and v.fence_polygon_m() is None


def test_lost_items_are_requested_again():
    v = make_sim().vehicles[0]
    verts = vertices_e7(v)
    assert upload(v, verts, lose=(0, 2)).type == m.MAV_MISSION_ACCEPTED
    assert v.geofence.counters["re_requests"] >= 2
    assert [(i.x, i.y) for i in download(v)] == verts


def test_wrong_sequence_is_ignored_then_timeout_keeps_old_fence():
    v = make_sim().vehicles[0]
    verts = vertices_e7(v)
    assert upload(v, verts).type == m.MAV_MISSION_ACCEPTED
    version = v.geofence.version
    out = feed(v, m.MAVLink_mission_count_message(1, 1, 3, FENCE))
    assert of(out, "MISSION_REQUEST_INT")[0].seq == 0
    assert feed(v, item(1, *verts[1], 3)) == []  # out of order: ignored, no ACK
    assert v.geofence.counters["ignored_items"] == 1
    v.now_s += 0.3
    again = [o.msg for o in v.geofence.poll(v.now_s)]
    assert of(again, "MISSION_REQUEST_INT")[0].seq == 0
    v.now_s += 5.1
    texts = [o.msg for o in v.geofence.poll(v.now_s)]
    assert "timeout" in of(texts, "STATUSTEXT")[0].text
    assert v.geofence.state == "idle" and v.geofence.version == version  # old fence kept


@pytest.mark.parametrize("bad, result", [
    (dict(command=m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION), m.MAV_MISSION_UNSUPPORTED),
    (dict(frame=m.MAV_FRAME_LOCAL_NED), m.MAV_MISSION_UNSUPPORTED_FRAME),
    (dict(n=5), m.MAV_MISSION_INVALID_PARAM1),
])
def test_bad_items_are_refused_with_their_result(bad, result):
    v = make_sim().vehicles[0]
    verts = vertices_e7(v)
    feed(v, m.MAVLink_mission_count_message(1, 1, 4, FENCE))
    kw = dict(n=4)
    kw.update(bad)
    out = feed(v, item(0, *verts[0], **kw))
    assert of(out, "MISSION_ACK")[0].type == result
    assert v.fence_polygon_m() is None and v.geofence.state == "idle"


def test_home_inside_fence_reports_healthy_geofence_and_no_breach_text():
    sim = make_sim("ardupilot")
    v = sim.vehicles[0]
    texts = []
    for _ in range(100):
        sim.step()
        texts += [o.msg.text for o in v.take() if o.msg.get_type() == "STATUSTEXT"]
    st = v.protocol.build_requested(m.MAVLINK_MSG_ID_SYS_STATUS)
    bit = m.MAV_SYS_STATUS_GEOFENCE
    assert st.onboard_control_sensors_present & bit and st.onboard_control_sensors_enabled & bit
    assert st.onboard_control_sensors_health & bit  # MAVProxy said "fence breach" without it
    assert not any("fence" in t.lower() for t in texts)


def _fly_outward(autopilot: str, stop_after_s: float | None, fence_on: bool = True):
    """Hover at (15, 15, 5), upload the square, then stream 5 m/s east (towards x = 55); with
    ``stop_after_s`` the setpoints stop then (a dead agent). Returns (vehicle, max signed
    distance outside the polygon, statustexts)."""
    sim = make_sim(autopilot)
    v = sim.vehicles[0]
    assert upload(v, vertices_e7(v)).type == m.MAV_MISSION_ACCEPTED
    if not fence_on:
        v.params.set(*(("GF_ACTION", 0) if autopilot == "px4" else ("FENCE_ENABLE", 0)))
    sim.run_for(4.0)  # ArduPilot: ready and EKF
    v.take()
    v.force_mode(FlightMode.OFFBOARD)
    v.arm(force=True)
    v.takeoff_z_m = 5.0
    v.set_mode(FlightMode.TAKEOFF)
    sim.run_for(8.0)
    v.set_mode(FlightMode.OFFBOARD)
    poly = polygon_field_m(v.geofence.vertices, v.cfg.origin)
    worst, texts, t0 = -math.inf, [], sim.now_s
    while sim.now_s < t0 + 25.0:
        if stop_after_s is None or sim.now_s < t0 + stop_after_s:
            feed(v, m.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, m.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, 0.0, 5.0, 0.0, 0, 0, 0, 0, 0))
        sim.step()
        worst = max(worst, signed_distance_m(poly, v.truth_pos))
        texts += [o.msg.text for o in v.take() if o.msg.get_type() == "STATUSTEXT"]
    return v, worst, texts


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_vehicle_commanded_outward_stops_inside_the_polygon(autopilot):
    v, worst, texts = _fly_outward(autopilot, stop_after_s=None)
    assert worst < 0.0, f"left the fence by {worst:.2f} m"
    assert abs(v.truth_vel[0]) < 0.3 and v.truth_pos[0] > 40.0  # it flew towards the edge and stopped
    if autopilot == "px4":  # GF_PREDICT + GF_ACTION Hold: a breach text and a mode change
        assert v.mode == FlightMode.HOLD and any("Geofence breached" in t for t in texts)
    else:  # AC_Avoid caps GUIDED silently, FENCE_MARGIN (2 m) inside
        assert v.mode == FlightMode.OFFBOARD and not any("Geofence" in t for t in texts)
        assert worst == pytest.approx(-2.0, abs=0.6)


@pytest.mark.parametrize("autopilot, stop_s", [("px4", 8.5), ("ardupilot", 7.0)])
def test_dead_agent_near_the_edge_leaves_a_vehicle_inside(autopilot, stop_s):
    # the setpoints stop a few metres before the edge at 5 m/s; the vehicle keeps the last one
    # for COM_OF_LOSS_T (PX4, 1 s) or GUID_TIMEOUT (ArduPilot, 3 s), then brakes
    v, worst, _ = _fly_outward(autopilot, stop_after_s=stop_s)
    assert worst < 0.0, f"left the fence by {worst:.2f} m"
    # the same flight with the fence switched off leaves the polygon: the fence stopped it
    v, worst_off, _ = _fly_outward(autopilot, stop_after_s=stop_s, fence_on=False)
    assert worst_off > 2.0


def test_without_the_fence_action_the_vehicle_leaves_the_polygon():
    v, worst, _ = _fly_outward("px4", stop_after_s=None, fence_on=False)
    assert worst > 10.0  # the enforcement tests above can fail


def test_signed_distance_agrees_with_comms_polygon():
    from comms.polygon import distance_to_polygon_m
    rng = np.random.default_rng(1)
    poly = np.array([(0.0, 0.0), (50.0, 0.0), (50.0, 30.0), (20.0, 10.0), (0.0, 40.0)])  # concave
    pts = rng.uniform(-20, 70, size=(300, 2))
    ours = np.array([signed_distance_m(poly, p) for p in pts])
    assert np.allclose(ours, distance_to_polygon_m(poly, pts), atol=1e-9)
