"""Kernel statistics in field mode (mTLS + CN access control), real Zenoh sessions on loopback
(ports 17750-17756): the ground station's monitor joins an honest agent's kernel blocks; a node
without the swarm's certificate, a certified agent putting on another agent's kernel key, and one
claiming another sender on its own key change nothing (the last is a counted drop). With the
origins' signatures (``comms.security.blocksign``, as a field-mode monitor builds it), a certified
agent relaying made-up blocks of another origin on its own key changes nothing either, while its
relay of that origin's genuine block is joined.

Before the kernel topic was in the access-control rules (``comms.security.field.AGENT_TOPICS``), a
field-mode node denied every agent's kernel message: the honest flow below is what fails then.
"""
from __future__ import annotations

import dataclasses
import time

import pytest

from comms import DecodeLimits, Keys
from comms.security import FieldSecurity
from comms.security.blocksign import BlockSigning
from comms.security.field import access_control_dict
from comms.session import ZenohConfig, ZenohTransport
from groundstation.kernel_map import KernelTeamMap
from groundstation.state import SwarmState
from groundstation.zenoh_link import ZenohIngest, ZenohMonitor
from kernel_payloads import EXTENT, GRID, origin_blocks, payload, readings
from polling import wait_for
from security_fixtures import keydir, open_agent1_and_gcs, zenoh_cfg  # noqa: F401 (keydir: a pytest fixture)
from sim_vehicle.world import load_scenario

pytestmark = pytest.mark.timeout(90)
SWARM = "seck"


def _cfg(port: int, connect: tuple[int, ...], sec: FieldSecurity | None) -> ZenohConfig:
    return zenoh_cfg(SWARM, port, connect, sec)


def _meshed(a: ZenohTransport, b: ZenohTransport) -> bool:
    """Whether ``b``'s session has ``a``'s as a peer."""
    return str(a.session.info.zid()) in {str(z) for z in b.session.info.peers_zid()}


def _monitor_hears_agent1(keydir, state, keys, a1_port: int, gcs_port: int, made: list, blocks):
    """agent1 and a field-mode gcs whose monitor feeds ``state`` (each appended to ``made``), once
    agent 1's kernel message of ``blocks`` has reached the state; returns (agent1, gcs, the
    sequence numbers left for agent 1's messages)."""
    a1, gcs = open_agent1_and_gcs(keydir, SWARM, a1_port, gcs_port, made)
    made.append(ZenohMonitor(gcs, ZenohIngest(state, keys, DecodeLimits())))
    assert wait_for(lambda: _meshed(gcs, a1), 5.0)
    seq = iter(range(1, 1000))
    assert wait_for(lambda: (a1.put(keys.kernel(1), payload(1, next(seq), 10.0, blocks)) or
                             1 in state.kernel.known), 10.0, 0.2), "the honest agent's kernel blocks never arrived"
    return a1, gcs, seq


def test_the_rules_let_an_agent_put_its_kernel_statistics_on_its_own_key_only(keydir):
    acl = access_control_dict(FieldSecurity.from_key_dir(keydir, "gcs", "1-3"), SWARM)
    own = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["id"].startswith("own")}
    for i in (1, 2, 3):
        assert f"d2oc/{SWARM}/agent/{i}/kernel" in own[f"own{i}"]
        assert not any("/kernel" in k and f"/agent/{i}/" not in k for k in own[f"own{i}"])


def test_field_mode_ground_station_joins_honest_kernel_blocks_and_nothing_forged(keydir):
    sc = load_scenario()
    keys = Keys(SWARM)
    pos, val = readings(sc.field, (0.0, 100.0), seed=1, step=4)
    b1v1 = origin_blocks(1, 1, 10.0, pos, val, sc.prior)
    pos2, val2 = readings(sc.field, (0.0, 100.0), seed=2, step=2)
    b1v2 = origin_blocks(1, 2, 20.0, pos2, val2, sc.prior)
    forged = origin_blocks(1, 99, 30.0, pos2, val2 * 5.0 + 3.0, sc.prior)    # origin 1's, made up
    state = SwarmState(kernel=KernelTeamMap(EXTENT, prior_points_m=sc.prior.points_m,
                                            prior_weights=sc.prior.weights))
    made = []
    try:
        a1, gcs, seq = _monitor_hears_agent1(keydir, state, keys, 17750, 17751, made, b1v1)
        genuine = state.kernel.known[1].order_key()
        # intruders: a plain-TCP node (no certificate: no session), and agent2 compromised (its own
        # rules off) putting on agent 1's key and claiming to be agent 1 on its own key
        plain = ZenohTransport(_cfg(17752, (17750, 17751), None), "plain")
        made.append(plain)
        sec2 = dataclasses.replace(FieldSecurity.from_key_dir(keydir, "agent2", "1-5"), access_control=False)
        agent2 = ZenohTransport(_cfg(17753, (17750, 17751), sec2), "agent2")
        made.append(agent2)
        assert agent2.wait_open(5)
        assert wait_for(lambda: _meshed(agent2, gcs), 5.0)
        dropped0 = state.counters["kernel_dropped"]
        for k in range(5):
            plain.put(keys.kernel(1), payload(1, 500 + k, 30.0, forged))
            agent2.put(keys.kernel(1), payload(1, 600 + k, 30.0, forged))      # not its key: denied
            agent2.put(keys.kernel(2), payload(1, 700 + k, 30.0, forged))      # its key, another sender
            time.sleep(0.1)
        # the honest flow goes on and its next version arrives after the forgeries
        assert wait_for(lambda: (a1.put(keys.kernel(1), payload(1, next(seq), 20.0, b1v2)) or
                                 state.kernel.known[1].version == 2), 10.0, 0.2)
        assert state.kernel.known[1].same(b1v2[0]) and state.kernel.known_fine[1].same(b1v2[1])
        assert state.kernel.known[1].order_key() != genuine
        assert set(state.kernel.known) == {1} and max(b.version for b in state.kernel.known.values()) == 2
        # what agent2 put on its own key reached the ground station and was refused by the Inbox
        assert state.counters["kernel_dropped"] - dropped0 == 5, state.counters
        assert 2 not in state.kernel.known
    finally:
        for t in reversed(made):
            t.close()


def test_field_mode_ground_station_joins_only_blocks_their_origin_signed_whoever_relays_them(keydir):
    sc = load_scenario()
    keys = Keys(SWARM)
    sign1 = BlockSigning.from_key_dir(keydir, SWARM, "agent1", "1-5")
    sign2 = BlockSigning.from_key_dir(keydir, SWARM, "agent2", "1-5")
    nxy = (GRID.nx, GRID.ny)

    def signed(signer, bs):
        return [dataclasses.replace(b, sig=signer.sign(*nxy, b)) for b in bs]

    pos, val = readings(sc.field, (0.0, 100.0), seed=1, step=4)
    b1v1 = signed(sign1, origin_blocks(1, 1, 10.0, pos, val, sc.prior))
    pos2, val2 = readings(sc.field, (0.0, 100.0), seed=2, step=2)
    b1v2 = signed(sign1, origin_blocks(1, 2, 20.0, pos2, val2, sc.prior))
    made_up = list(origin_blocks(1, 99, 30.0, pos2, val2 * 5.0 + 3.0, sc.prior))   # origin 1's, made up
    copied = [dataclasses.replace(b, sig=g.sig) for b, g in zip(made_up, b1v1)]  # with genuine signatures
    own2 = signed(sign2, origin_blocks(2, 1, 30.0, *readings(sc.field, (100.0, 200.0), seed=3, step=4), sc.prior))
    verify = BlockSigning.from_key_dir(keydir, SWARM, "gcs", "1-5").verify
    state = SwarmState(kernel=KernelTeamMap(EXTENT, prior_points_m=sc.prior.points_m,
                                            prior_weights=sc.prior.weights, verify=verify))
    made = []
    try:
        _, gcs, _ = _monitor_hears_agent1(keydir, state, keys, 17754, 17755, made, b1v1)
        agent2 = ZenohTransport(_cfg(17756, (17754, 17755), FieldSecurity.from_key_dir(keydir, "agent2", "1-5")),
                                "agent2")
        made.append(agent2)
        assert agent2.wait_open(5)
        assert wait_for(lambda: _meshed(agent2, gcs), 5.0)
        # agent 2 is certified and puts on its own key as itself: its own block with made-up
        # relays of origin 1 (unsigned, or with origin 1's genuine signatures of another version)
        seq2 = iter(range(1, 1000))
        assert wait_for(lambda: (agent2.put(keys.kernel(2), payload(2, next(seq2), 30.0, own2 + made_up)) or
                                 2 in state.kernel.known), 10.0, 0.2), "agent 2's own block never arrived"
        for _ in range(3):
            agent2.put(keys.kernel(2), payload(2, next(seq2), 31.0, own2 + copied))
            agent2.put(keys.kernel(2), payload(2, next(seq2), 31.0, made_up))
        assert wait_for(lambda: state.kernel.unverified >= 2 * 3 + 2, 10.0), state.kernel.summary()
        assert state.kernel.known[1].same(b1v1[0]) and state.kernel.known_fine[1].same(b1v1[1])
        assert state.kernel.known[2].same(own2[0])
        # agent 2 relays origin 1's genuine newer version: joined
        assert wait_for(lambda: (agent2.put(keys.kernel(2), payload(2, next(seq2), 32.0, own2 + b1v2)) or
                                 state.kernel.known[1].version == 2), 10.0, 0.2)
        assert state.kernel.known[1].same(b1v2[0]) and state.kernel.known_fine[1].same(b1v2[1])
        assert state.kernel.summary()["unverified"] == state.kernel.unverified
        assert state.counters["kernel_dropped"] == 0
    finally:
        for t in reversed(made):
            t.close()


def test_a_field_mode_monitor_verifies_kernel_blocks_and_refuses_an_incomplete_key_directory(keydir, tmp_path):
    import shutil

    from groundstation.errors import GroundStationError
    from groundstation.monitor import Monitor, MonitorConfig
    sec = FieldSecurity.from_key_dir(keydir, "gcs", "1-5")
    km = Monitor(MonitorConfig(out_dir=str(tmp_path / "run"), swarm=SWARM, zenoh_security=sec)).state.kernel
    assert km.verify is not None
    sc = load_scenario()
    coarse, _ = origin_blocks(1, 1, 10.0, *readings(sc.field, (0.0, 100.0), seed=1, step=4), sc.prior)
    sign1 = BlockSigning.from_key_dir(keydir, SWARM, "agent1", "1-5")
    assert km.verify(GRID.nx, GRID.ny, dataclasses.replace(coarse, sig=sign1.sign(GRID.nx, GRID.ny, coarse)))
    assert not km.verify(GRID.nx, GRID.ny, coarse)
    assert Monitor(MonitorConfig(out_dir=str(tmp_path / "open"), swarm=SWARM)).state.kernel.verify is None
    d = tmp_path / "keys"
    shutil.copytree(keydir, d)
    (d / "agent5.pem").unlink()
    with pytest.raises(GroundStationError, match="field profile: .*agent5.pem: no such file"):
        Monitor(MonitorConfig(out_dir=str(tmp_path / "x"), swarm=SWARM,
                              zenoh_security=FieldSecurity.from_key_dir(d, "gcs", "1-5")))


def test_a_replay_with_the_key_directory_joins_what_the_field_monitor_joined(keydir, tmp_path):
    import time

    from groundstation.errors import RecordingError
    from groundstation.recorder import ZenohLogWriter
    from groundstation.replay import ReplayConfig, Replayer
    sc = load_scenario()
    keys = Keys("sim")
    sign1 = BlockSigning.from_key_dir(keydir, "sim", "agent1", "1-5")
    pos, val = readings(sc.field, (0.0, 100.0), seed=1, step=4)
    genuine = [dataclasses.replace(b, sig=sign1.sign(GRID.nx, GRID.ny, b))
               for b in origin_blocks(1, 1, 10.0, pos, val, sc.prior)]
    made_up = list(origin_blocks(1, 99, 20.0, pos, val * 5.0 + 3.0, sc.prior))
    zl = ZenohLogWriter(tmp_path / "zenoh.log")
    t0 = time.time() - 50
    zl.write(keys.kernel(1), payload(1, 1, 10.0, genuine), t0)
    zl.write(keys.kernel(2), payload(2, 1, 20.0, made_up), t0 + 0.1)    # agent 2 relays a forgery
    zl.close()
    got = {}
    for name, kd in (("plain", None), ("field", str(keydir))):
        rep = Replayer(ReplayConfig(tmp_path, speed=50.0, keys_dir=kd)).start()
        assert rep.done.wait(20)
        rep.close()
        got[name] = rep.state.kernel
    assert got["field"].known[1].same(genuine[0]) and got["field"].unverified == 2   # coarse and fine
    assert got["plain"].known[1].version == 99 and got["plain"].unverified == 0
    (tmp_path / "k").mkdir()
    with pytest.raises(RecordingError, match="replay --keys-dir: .*ca.pem: no such file"):
        Replayer(ReplayConfig(tmp_path, keys_dir=str(tmp_path / "k")))
