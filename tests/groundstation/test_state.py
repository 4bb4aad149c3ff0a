"""The pure parts: mode names, the swarm state model fed with real pymavlink / comms messages,
stale flagging on an injected clock, links, command acks, snapshots, replay of a recording."""
from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from comms import (AgentStatusMsg, FlightState, Keys, SampleSetMsg, encode_sample_set, encode_status)
from comms.dialect import load_mavlink
from groundstation.modes import is_offboard, landed_state_name, mode_name
from groundstation.state import StateConfig, SwarmState

mav = load_mavlink()
pytestmark = pytest.mark.timeout(60)


def _msg(m, sysid=1, comp=1):
    """A message as the parser hands it over (packed and parsed back, so src ids are set)."""
    enc = mav.MAVLink(None, srcSystem=sysid, srcComponent=comp)
    buf = m.pack(enc)
    return mav.MAVLink(None).parse_buffer(buf)[0]


def hb(sysid, custom_mode, armed=True, comp=1, autopilot=12):
    return _msg(mav.MAVLink_heartbeat_message(2, autopilot, 1 | (128 if armed else 0), custom_mode, 4, 3), sysid, comp)


def lpos(sysid, north, east, up, t_ms):
    return _msg(mav.MAVLink_local_position_ned_message(t_ms, north, east, -up, 1.0, 2.0, 0.0), sysid)


def test_mode_names():
    assert mode_name(12, 129, 6 << 16) == "OFFBOARD"
    assert mode_name(12, 129, (4 << 16) | (3 << 24)) == "AUTO.LOITER"
    assert mode_name(12, 129, (4 << 16) | (6 << 24)) == "AUTO.LAND"
    assert mode_name(3, 129, 4) == "GUIDED" and mode_name(3, 1, 9) == "LAND"
    assert mode_name(12, 0, 0) == "BASE_00"
    assert is_offboard(12, 6 << 16) and not is_offboard(12, 4 << 16) and is_offboard(3, 4)
    assert landed_state_name(1) == "ON_GROUND" and landed_state_name(4) == "LANDING"


def test_vehicle_state_from_mavlink_and_stale_flag():
    st = SwarmState(StateConfig(stale_after_s=3.0, r_c_m=20.0))
    st.on_mavlink(hb(1, 6 << 16), 100.0)
    st.on_mavlink(hb(2, (4 << 16) | (3 << 24), armed=False), 100.0)
    st.on_mavlink(hb(1, 0, comp=191, autopilot=8), 100.0)         # the agent's heartbeat: ignored
    st.on_mavlink(lpos(1, 10.0, 20.0, 5.0, 1000), 100.1)
    st.on_mavlink(lpos(2, 25.0, 20.0, 5.0, 1000), 100.1)          # 15 m away: within r_c
    st.on_mavlink(_msg(mav.MAVLink_sys_status_message(0, 0, 0, 0, 16100, 1000, 87, 0, 0, 0, 0, 0, 0), 1), 100.2)
    st.on_mavlink(_msg(mav.MAVLink_extended_sys_state_message(0, 2), 1), 100.2)
    st.on_mavlink(_msg(mav.MAVLink_statustext_message(4, b"Offboard lost, failsafe"), 2), 100.3)
    v1, v2 = st.vehicles[1], st.vehicles[2]
    assert v1.mode == "OFFBOARD" and v1.armed and not v2.armed and v2.mode == "AUTO.LOITER"
    assert v1.pos_m == (20.0, 10.0, 5.0) and v1.vel_m_s == (2.0, 1.0, 0.0)   # NED -> east/north/up
    assert v1.battery_pct == 87 and v1.voltage_v == pytest.approx(16.1) and v1.landed_state == 2
    assert v1.counts["HEARTBEAT"] == 1 and len(v1.traj) == 1 and len(v2.traj) == 0   # traj only in OFFBOARD
    assert st.links() == [(1, 2)]
    assert any(a.level == "warning" and "Offboard lost" in a.text for a in st.alerts)
    st.tick(102.0)
    assert not v1.stale
    st.on_mavlink(hb(2, (4 << 16) | (3 << 24), armed=False), 102.0)
    st.tick(103.5)                                  # vehicle 1 silent for 3.5 s, vehicle 2 for 1.5 s
    assert v1.stale and not v2.stale
    assert st.links() == []                         # a stale vehicle has no links
    snap = st.snapshot(103.5)
    rows = {v["sysid"]: v for v in snap["vehicles"]}
    assert rows[1]["stale"] and rows[1]["hb_age_s"] == 3.5 and not rows[2]["stale"]
    assert rows[2]["statustext"][-1]["name"] == "WARNING"
    json.dumps(snap, allow_nan=False)               # strict JSON, what the page gets
    st.on_mavlink(hb(1, 6 << 16), 104.0)
    assert not v1.stale and any("heartbeat back" in a.text for a in st.alerts)


def test_command_ack_matches_pending_command():
    st = SwarmState()
    st.on_mavlink(hb(3, 6 << 16), 1.0)
    st.on_command_sent("land", 3, 21, 1.1)
    st.on_mavlink(_msg(mav.MAVLink_command_ack_message(21, 0), 3), 1.2)
    assert st.commands[0]["ack"] == "ACCEPTED" and st.vehicles[3].last_ack == "LAND: ACCEPTED"
    assert any(e["source"] == "operator" for e in st.events) is False   # sending is logged by GcsLink
    assert st.pending_cmds == {}


def _sample_set(sysid, t, pts, w):
    n = len(pts)
    return SampleSetMsg(sysid, int(t) + 1, t, (50.0, 50.0), pts, np.ones(n), np.ones(n), np.zeros(n),
                        np.ones(n, np.uint32), np.full(n, -1.0), np.zeros(n, np.uint16), w, np.zeros((n, 1)))


def test_zenoh_ingest_status_samples_presence_and_hostile_payloads():
    from comms import DecodeLimits
    from groundstation.zenoh_link import ALIVE_PREFIX, ZenohIngest
    keys = Keys("sim")
    st = SwarmState()
    ing = ZenohIngest(st, keys, DecodeLimits())
    ing.handle(ALIVE_PREFIX + keys.alive(2, "agent"), b"\x01", 1.0)
    status = AgentStatusMsg(2, 1, 30.0, (40.0, 60.0), 10.0, (1.0, 0.0), FlightState.OFFBOARD, 150, 3000,
                            300, 2, 0, 4, 0.25)
    ing.handle(keys.status(2), encode_status(status), 1.1)
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 200, (300, 2))
    ing.handle(keys.samples(2), encode_sample_set(_sample_set(2, 30.0, pts, np.full(300, 1 / 300))), 1.2)
    ing.handle(keys.samples(2), b"D2garbage", 1.3)                         # dropped, counted
    ing.handle(keys.status(3), encode_status(status), 1.4)                 # key/sender mismatch: dropped
    assert st.agents[2].alive and st.agents[2].status.mission_step == 150
    assert st.agents[2].points_m.shape == (300, 2) and st.counters["zenoh_dropped"] == 2
    assert 3 not in st.agents or st.agents[3].status is None
    assert st.coverage_progress() == pytest.approx(0.05)
    assert st.agents[2].mlp_loss == [(150, 0.25)]
    ing.handle(ALIVE_PREFIX + keys.alive(2, "agent"), b"\x00", 2.0)
    assert not st.agents[2].alive and st.events[-1]["text"].startswith("agent down")


def test_scorer_on_known_truth():
    from groundstation.scoring import Scorer, ScorerConfig
    from sim_vehicle.world import load_scenario
    sc = load_scenario()
    st = SwarmState()
    st.on_samples(_sample_set(1, 10.0, sc.prior.points_m, sc.prior.weights), 1.0)
    st.sim_time_s = 10.0
    scorer = Scorer(st, sc.field, ScorerConfig(eval_every_s=30.0))
    assert scorer.step() and not scorer.step()          # t=10 scored; next due at 30 s
    st.sim_time_s = 31.0
    assert scorer.step()
    assert st.series["t_s"] == [10.0, 31.0]
    w = st.series["w2_map"][0]
    # the map heard is the prior itself: its W2 is the prior's exact W2 on the scorer's 4 m grid
    from sim_vehicle.world.metrics import grid_measure, w2
    prior_w2 = w2(sc.prior.points_m, sc.prior.weights, grid_measure(sc.field, ScorerConfig().cell_m))
    assert w == pytest.approx(prior_w2, abs=0.005) and st.w2_agents[1][0][1] == pytest.approx(w, rel=1e-6)  # kept in cm


def test_replay_of_a_recording_rebuilds_the_state(tmp_path):
    from groundstation.recorder import TlogWriter, ZenohLogWriter
    from groundstation.replay import ReplayConfig, Replayer
    enc = mav.MAVLink(None, srcSystem=4, srcComponent=1)
    t0 = time.time() - 100
    tl = TlogWriter(tmp_path / "mavlink.tlog")
    for k in range(20):
        tl.write(mav.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3).pack(enc), t0 + 0.05 * k)
        tl.write(mav.MAVLink_local_position_ned_message(1000 * k, float(k), 0.0, -10.0, 0, 0, 0).pack(enc),
                 t0 + 0.05 * k + 0.01)
    tl.close()
    zl = ZenohLogWriter(tmp_path / "zenoh.log")
    keys = Keys("sim")
    zl.write("@alive:" + keys.alive(4, "agent"), b"\x01", t0 + 0.2)
    st_msg = AgentStatusMsg(4, 1, 5.0, (0.0, 5.0), 10.0, (0.0, 1.0), FlightState.OFFBOARD, 25, 3000)
    zl.write(keys.status(4), encode_status(st_msg), t0 + 0.5)
    zl.close()
    rep = Replayer(ReplayConfig(tmp_path, speed=10.0)).start()
    assert rep.done.wait(10)
    rep.close()
    assert rep.fed == {"mav": 40, "zenoh": 2}
    v = rep.state.vehicles[4]
    assert v.counts == {"HEARTBEAT": 20, "LOCAL_POSITION_NED": 20} and v.pos_m[1] == 19.0
    assert rep.state.agents[4].alive and rep.state.agents[4].status.mission_step == 25
    assert not math.isinf(v.last_hb_wall_s) and rep.state.sim_time_s == 19.0
