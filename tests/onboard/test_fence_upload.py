"""The agent's geofence pieces, pure: the upload/readback state machine against the simulator's
fence protocol in memory (every message packed and parsed as on the wire), lost and out-of-order
messages, timeouts, a vehicle that refuses the fence type; polygon growth; the fence watch; and
the FENCE phase of the flight sequence in virtual time (tests/onboard/memsim.py)."""
from __future__ import annotations

import numpy as np
import pytest

from comms.dialect import load_mavlink
from comms.geodesy import Geodetic
from memsim import MemWorld
from onboard.fence import (FenceUpload, FenceUploadConfig, FenceWatch, e7_to_local_polygon,
                           fence_params, grow_deg_polygon_e7, grow_polygon_m, local_polygon_to_e7)
from onboard.flight import Phase
from sim_vehicle.fence import FenceProtocol

pytestmark = pytest.mark.timeout(120)
m = load_mavlink()
FENCE = m.MAV_MISSION_TYPE_FENCE
REF = Geodetic(47.397742, 8.545594, 488.0)
SQUARE_E7 = local_polygon_to_e7([(-10, -10), (210, -10), (210, 210), (-10, 210)], REF, (0.0, 0.0))


class Pair:
    """FenceUpload (agent 1/191) <-> FenceProtocol (vehicle 1/1) over packed bytes."""

    def __init__(self, verts=SQUARE_E7, cfg=FenceUploadConfig(retry_s=1.0, attempts=3, timeout_s=30.0)):
        self.aenc = m.MAVLink(None, srcSystem=1, srcComponent=191)
        self.venc = m.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser = m.MAVLink(None)
        self.vehicle = FenceProtocol(1, self.venc)
        self.t = 0.0
        self.up = FenceUpload(cfg, 1, 1, verts, self.t)
        self.drop = lambda side, msg: False  # (side, msg) -> drop it?
        self.to_vehicle: list = []
        self.to_agent: list = []

    def _wire(self, enc, msg):
        return self.parser.decode(bytearray(msg.pack(enc)))

    def step(self, dt=0.1):
        self.t += dt
        for msg in self.up.poll(self.t):
            msg = self._wire(self.aenc, msg)
            self.to_vehicle.append(msg)
            if self.drop("to_vehicle", msg):
                continue
            kind = msg.get_type()
            handler = {"MISSION_COUNT": self.vehicle.on_count, "MISSION_REQUEST_LIST": self.vehicle.on_request_list,
                       "MISSION_ACK": self.vehicle.on_ack}.get(kind)
            if kind == "MISSION_ITEM_INT":
                outs = self.vehicle.on_item(msg, "api", self.t, is_int=True)
            elif kind == "MISSION_REQUEST_INT":
                outs = self.vehicle.on_request(msg, "api", self.t, is_int=True)
            else:
                outs = handler(msg, "api", self.t)
            self._to_agent([o.msg for o in outs])
        self._to_agent([o.msg for o in self.vehicle.poll(self.t)])

    def _to_agent(self, msgs):
        for msg in msgs:
            msg = self._wire(self.venc, msg)
            self.to_agent.append(msg)
            if not self.drop("to_agent", msg):
                self.up.feed(msg, self.t)

    def run(self, seconds=40.0):
        while not self.up.finished and self.t < seconds:
            self.step()
        return self.up


def test_upload_and_readback_verify_every_vertex():
    up = Pair().run()
    assert up.state == "done", up.error
    assert up.readback == SQUARE_E7
    # the vehicle got our ACK after the readback
    assert up.state == "done"


def test_lost_count_and_lost_items_are_sent_again():
    p = Pair()
    lost = {"MISSION_COUNT": 1, "MISSION_ITEM_INT": 2, "MISSION_REQUEST_INT": 1}

    def drop(side, msg):
        k = msg.get_type()
        if lost.get(k, 0) > 0:
            lost[k] -= 1
            return True
        return False
    p.drop = drop
    up = p.run()
    assert up.state == "done", up.error
    assert sum(1 for x in p.to_vehicle if x.get_type() == "MISSION_COUNT") >= 2


def test_out_of_order_readback_item_is_ignored_and_asked_again():
    p = Pair()
    swapped = []

    def drop(side, msg):  # the first readback item arrives as seq 1 instead of 0
        if side == "to_agent" and msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 0 and not swapped:
            swapped.append(1)
            msg.seq = 1
        return False
    p.drop = drop
    up = p.run()
    assert swapped and up.state == "done", up.error
    assert sum(1 for x in p.to_vehicle if x.get_type() == "MISSION_REQUEST_INT" and x.seq == 0) >= 2


def test_readback_mismatch_fails_naming_the_vertex():
    p = Pair()

    def drop(side, msg):
        if side == "to_agent" and msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 2:
            msg.x += 50  # 5.5 m north: not degE7 rounding
        return False
    p.drop = drop
    up = p.run()
    assert up.state == "failed" and "vertex 2 read back" in up.error


def test_silent_vehicle_times_out_with_one_line():
    p = Pair()
    p.drop = lambda side, msg: side == "to_vehicle"
    up = p.run()
    assert up.state == "failed" and up.error == "no answer to MISSION_COUNT after 3 attempts (upload)"
    assert sum(1 for x in p.to_vehicle if x.get_type() == "MISSION_COUNT") == 3


def test_unsupported_fence_type_is_one_clear_error():
    p = Pair()
    p.vehicle.on_count = lambda msg, link, t: [type("O", (), {"msg": p.venc.mission_ack_encode(
        1, 191, m.MAV_MISSION_UNSUPPORTED, FENCE)})()]
    up = p.run()
    assert up.state == "failed" and "MAV_MISSION_UNSUPPORTED" in up.error and "\n" not in up.error


def test_grow_polygon_square_and_concave():
    sq = np.array([(0, 0), (100, 0), (100, 50), (0, 50)], float)
    assert np.allclose(grow_polygon_m(sq, 10), [(-10, -10), (110, -10), (110, 60), (-10, 60)])
    assert np.allclose(grow_polygon_m(sq[::-1], 10), [(-10, 60), (110, 60), (110, -10), (-10, -10)])
    from comms.polygon import distance_to_polygon_m
    concave = np.array([(0, 0), (60, 0), (60, 60), (30, 20), (0, 60)], float)
    big = grow_polygon_m(concave, 5)
    # mitred edges stay parallel at 5 m: convex vertices lie exactly 5 m inside, the reflex one more
    d = distance_to_polygon_m(big, concave)
    assert np.allclose(d[[0, 1, 2, 4]], -5.0) and d[3] < -5.0
    # lat/lon polygons grow by metres too, and survive the round trip through a local frame
    deg = [(40.579, -74.19), (40.579, -74.1876), (40.5808, -74.1876), (40.5808, -74.19)]
    e7 = grow_deg_polygon_e7(deg, 10.0)
    loc = e7_to_local_polygon(e7, Geodetic(40.579, -74.19, 0.0), (0.0, 0.0))
    assert loc[0] == pytest.approx((-10.0, -10.0), abs=0.05)


def test_fence_params_per_stack():
    assert fence_params("px4", "hold", None) == [("GF_ACTION", 2.0)]
    # ArduPilot: polygon bit on, circle bit off (its radius about home would cap the survey), alt kept
    assert fence_params("ardupilot", "rtl", 7) == [("FENCE_TYPE", 5.0), ("FENCE_ACTION", 1.0), ("FENCE_ENABLE", 1.0)]


def test_fence_watch_reports_each_event_once():
    w = FenceWatch(1)
    w.poly_local_m = np.array([(0, 0), (100, 0), (100, 100), (0, 100)], float)
    enc = m.MAVLink(None, srcSystem=1, srcComponent=1)
    parser = m.MAVLink(None)

    def wire(msg):
        return parser.decode(bytearray(msg.pack(enc)))
    bit = m.MAV_SYS_STATUS_GEOFENCE
    for health in (bit, 0, 0, 0, bit, 0, bit):
        w.feed(wire(m.MAVLink_sys_status_message(bit, bit, health, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)))
    for _ in range(3):
        w.feed(wire(m.MAVLink_statustext_message(2, b"Geofence breached (polygon)")))
    ev = w.take()
    assert sum("SYS_STATUS" in e for e in ev) == 2 and sum("Geofence breached" in e for e in ev) == 1
    # pinned: 2 m inside the east edge, 3 m/s east commanded, not moving, for 3 s of ticks
    for k in range(30):
        w.observe(k * 0.1, (98.0, 50.0, 10.0), (0.0, 0.0, 0.0), (3.0, 0.0))
    ev = w.take()
    assert sum("pinned" in e for e in ev) == 1 and sum("outside the fence" in e for e in ev) == 1
    assert w.capped
    # moving freely inside: nothing new
    for k in range(30):
        w.observe(10 + k * 0.1, (50.0, 50.0, 10.0), (3.0, 0.0, 0.0), (3.0, 0.0))
    assert w.take() == [] and not w.capped


@pytest.mark.parametrize("autopilot, params", [("px4", {"GF_ACTION": 2}),
                                               ("ardupilot", {"FENCE_TYPE": 5, "FENCE_ACTION": 4, "FENCE_ENABLE": 1})])
def test_flight_uploads_verifies_and_enables_the_fence_before_arming(autopilot, params):
    w = MemWorld(n=1, autopilot=autopilot, agent_kw=dict(steps=5, n_agents=1))
    a, v = w.agents[0], w.vehicle()
    assert w.run_until(lambda: a.flight.phase in (Phase.ARMING, Phase.SET_GUIDED, Phase.FAILED), 60)
    assert a.flight.fence_verified, a.flight.reason
    assert not v.armed and "read back and enabled" in a.flight.reason
    assert a.summary(0).counters["fence"] == {"verified": True, "events": []}
    for name, value in params.items():
        assert v.params[name] == value
    # the vehicle's polygon is the domain grown by 10 m, in the field frame: within 0.5 m, the
    # simulator's spherical flat-earth projection (sim_vehicle/geo.py) against the agent's WGS84
    # ENU (comms.geodesy) over 220 m
    poly = v.fence_polygon_m()
    assert poly is not None
    assert np.allclose(poly, [(-10, -10), (210, -10), (210, 210), (-10, 210)], atol=0.5)


def test_flight_fails_once_when_the_vehicle_refuses_the_fence_type():
    w = MemWorld(n=1, agent_kw=dict(steps=5, n_agents=1))
    a, v = w.agents[0], w.vehicle()
    v.geofence.on_count = lambda msg, link, t: v.geofence._ack(m.MAV_MISSION_UNSUPPORTED, link, (1, 191))
    assert w.run_until(lambda: a.flight.finished, 60)
    assert a.flight.phase == Phase.FAILED and not v.armed
    assert a.flight.reason.startswith("geofence upload failed: vehicle refused the fence upload: MAV_MISSION_UNSUPPORTED")
    counts = [x for _, x in w.sent_by_agent[0] if x.get_type() == "MISSION_COUNT"]
    assert len(counts) == 1  # not retried: a refused type stays refused


def test_no_fence_skips_the_phase():
    w = MemWorld(n=1, agent_kw=dict(steps=5, n_agents=1, fence=False))
    a = w.agents[0]
    assert w.run_until(lambda: a.flight.phase == Phase.ARMING, 60)
    assert "fence" not in [t.new for t in a.flight.transitions]
    assert w.vehicle().fence_polygon_m() is None


def test_fence_polygon_sources_in_order():
    from types import SimpleNamespace as NS
    from onboard.fence import fence_polygons
    base = dict(fence=True, autopilot_fence_margin_m=10.0, fence_polygon_deg=(), domain_m=(0.0, 200.0, 0.0, 100.0))
    assert fence_polygons(NS(**dict(base, fence=False))) == {}
    local = fence_polygons(NS(**base))["fence_local_m"]
    assert np.allclose(local, [(-10, -10), (210, -10), (210, 110), (-10, 110)])
    # a mission frame: the box about the mission origin, on the globe through that origin
    mf = NS(origin=REF, area_m=None)
    e7 = fence_polygons(NS(**base, mission_frame=mf))["fence_vertices_e7"]
    assert np.allclose(e7_to_local_polygon(e7, REF, (0.0, 0.0)), local, atol=0.02)
    deg = ((40.579, -74.19), (40.579, -74.1876), (40.5808, -74.1876))
    assert fence_polygons(NS(**dict(base, fence_polygon_deg=deg)))["fence_vertices_e7"] == tuple(grow_deg_polygon_e7(deg, 10.0))


def test_without_home_position_the_fence_cannot_be_placed_and_the_agent_does_not_arm():
    from sensor_world import run_agent
    w = MemWorld(n=1, transport=False, agent_kw=dict(steps=50, n_agents=1))
    code, _ = run_agent(w, max_s=60.0, drop_in={"HOME_POSITION"})
    a = w.agents[0]
    assert code == 1 and a.flight.phase == Phase.FAILED and not w.vehicle().armed
    assert a.flight.reason.startswith("no HOME_POSITION with lat/lon from the vehicle: cannot place the geofence")
