"""Kernel statistics in field mode (mTLS + CN access control), real Zenoh sessions on loopback
(ports 17750-17753): the ground station's monitor joins an honest agent's kernel blocks; a node
without the swarm's certificate, a certified agent putting on another agent's kernel key, and one
claiming another sender on its own key change nothing (the last is a counted drop).

Before the kernel topic was in the access-control rules (``comms.security.field.AGENT_TOPICS``), a
field-mode node denied every agent's kernel message: the honest flow below is what fails then.
"""
from __future__ import annotations

import dataclasses
import time

import pytest

from comms import DecodeLimits, Keys
from comms.security import FieldSecurity
from comms.security.field import access_control_dict
from comms.session import ZenohConfig, ZenohTransport
from groundstation.kernel_map import KernelTeamMap
from groundstation.state import SwarmState
from groundstation.zenoh_link import ZenohIngest, ZenohMonitor
from kernel_payloads import EXTENT, origin_blocks, payload, readings
from polling import wait_for
from security_fixtures import keydir, open_agent1_and_gcs, zenoh_cfg  # noqa: F401 (keydir: a pytest fixture)
from sim_vehicle.world import load_scenario

pytestmark = pytest.mark.timeout(90)
SWARM = "seck"


def _cfg(port: int, connect: tuple[int, ...], sec: FieldSecurity | None) -> ZenohConfig:
    return zenoh_cfg(SWARM, port, connect, sec)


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
        a1, gcs = open_agent1_and_gcs(keydir, SWARM, 17750, 17751, made)
        mon = ZenohMonitor(gcs, ZenohIngest(state, keys, DecodeLimits()))
        made.append(mon)
        assert wait_for(lambda: str(gcs.session.info.zid()) in {str(z) for z in a1.session.info.peers_zid()}, 5.0)
        seq = iter(range(1, 1000))
        assert wait_for(lambda: (a1.put(keys.kernel(1), payload(1, next(seq), 10.0, b1v1)) or
                                 1 in state.kernel.known), 10.0, 0.2), "the honest agent's kernel blocks never arrived"
        genuine = state.kernel.known[1].order_key()
        # intruders: a plain-TCP node (no certificate: no session), and agent2 compromised (its own
        # rules off) putting on agent 1's key and claiming to be agent 1 on its own key
        plain = ZenohTransport(_cfg(17752, (17750, 17751), None), "plain")
        made.append(plain)
        sec2 = dataclasses.replace(FieldSecurity.from_key_dir(keydir, "agent2", "1-5"), access_control=False)
        agent2 = ZenohTransport(_cfg(17753, (17750, 17751), sec2), "agent2")
        made.append(agent2)
        assert agent2.wait_open(5)
        assert wait_for(lambda: str(agent2.session.info.zid()) in {str(z) for z in gcs.session.info.peers_zid()}, 5.0)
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
