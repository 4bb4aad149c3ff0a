"""One conformance suite that every Transport implementation must pass (memory and Zenoh).

The Zenoh variant uses real sessions on loopback: a seed on an explicit 127.0.0.1 port from
17400-17429, multicast scouting off, gossip on. Each test uses its own swarm namespace.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest

from comms.gate import LossyTransport, RangeGate
from comms.inbox import Inbox
from comms.keys import Keys
from comms.presence import Presence, PresenceMonitor
from comms.schema import (AgentStatusMsg, CommandCode, DecodeLimits, FlightState, OperatorCommandMsg,
                          SampleSetMsg, encode, peek_header)
from comms.transport import MemoryBus, MemoryTransport, Transport
from comms_helpers import make_sample_set
from comms_netutil import free_port, wait_for

pytestmark = pytest.mark.timeout(60)
_swarms = itertools.count()


class MemoryNet:
    name = "memory"
    timeout_s = 0.0

    def __init__(self) -> None:
        self.bus = MemoryBus()
        self.nodes = [MemoryTransport(self.bus) for _ in range(3)]

    def new_node(self) -> MemoryTransport:
        return MemoryTransport(self.bus)

    def settle(self, tx: Transport, rx: Transport, keys: Keys) -> None:
        pass

    def close(self) -> None:
        for n in self.nodes:
            n.close()


class ZenohNet:
    name = "zenoh"
    timeout_s = 5.0

    def __init__(self) -> None:
        from comms.session import open_seed

        self.seed_port = free_port(17400, 17429)
        self.seed = open_seed(f"tcp/127.0.0.1:{self.seed_port}")
        self.nodes = [self.new_node() for _ in range(3)]

    def new_node(self):
        from comms.session import ZenohConfig, ZenohTransport

        cfg = ZenohConfig(listen_endpoints=(f"tcp/127.0.0.1:{free_port(17400, 17429)}",),
                          connect_endpoints=(f"tcp/127.0.0.1:{self.seed_port}",), publish_queue_len=4096)
        return ZenohTransport(cfg, name="conformance")

    def settle(self, tx, rx, keys: Keys) -> None:
        """Wait until a probe from tx reaches rx (routes and declarations in place)."""
        seen = []
        probe = f"probe/{keys.swarm}"  # outside the swarm prefix, so tests' wildcards never see it
        sub = rx.subscribe(probe, lambda k, p: seen.append(p))
        try:
            ok = wait_for(lambda: (tx.put(probe, b"p"), bool(seen))[1], 8.0, poll_s=0.1)
            assert ok, "zenoh peers did not connect through the seed within 8 s"
        finally:
            sub.close()

    def close(self) -> None:
        for n in self.nodes:
            n.close()
        self.seed.close()


@pytest.fixture(scope="module", params=["memory", "zenoh"])
def net(request):
    n = MemoryNet() if request.param == "memory" else ZenohNet()
    try:
        yield n
    finally:
        n.close()


@pytest.fixture
def keys():
    return Keys(f"conf{next(_swarms)}")


def collect(rx, key_expr):
    got = []
    sub = rx.subscribe(key_expr, lambda k, p: got.append((k, p)))
    return got, sub


def test_round_trip_of_every_message_type(net, keys):
    tx, rx = net.nodes[0], net.nodes[1]
    inbox = Inbox(DecodeLimits(), keys)
    got = []
    sub = rx.subscribe(keys.everything(), lambda k, p: got.append(inbox.receive(k, p)))
    net.settle(tx, rx, keys)
    ss = make_sample_set(n=300, a=5, sender=4, seq=10, t=12.5, pos=(50.0, 60.0))
    st = AgentStatusMsg(4, 11, 12.5, (50.0, 60.0), 20.0, (1.0, -2.0), FlightState.OFFBOARD, 62, 3000, 300, 2,
                        5, 7, 0.125, (("w2_team_m", 9.5),))
    cmd = OperatorCommandMsg(255, 1, 12.5, CommandCode.LAND, 4, "operator")
    tx.put(keys.samples(4), encode(ss))
    tx.put(keys.status(4), encode(st))
    tx.put(keys.cmd(4), encode(cmd))
    try:
        assert wait_for(lambda: len(got) >= 3, net.timeout_s)
        assert len(got) == 3 and None not in got, inbox.drops.as_dict()
        by_type = {type(m): m for m in got}
        out = by_type[SampleSetMsg]
        assert out.seq == 10 and out.sender_pos_m == (50.0, 60.0)
        for f in ("positions_m", "mu", "var", "sigma_v", "n_obs", "last_visit_s", "provenance", "map_weights", "consumed"):
            assert np.array_equal(getattr(out, f), getattr(ss, f)), f
        assert by_type[AgentStatusMsg] == st
        assert by_type[OperatorCommandMsg] == cmd
    finally:
        sub.close()


def test_ordering_per_sender(net, keys):
    a, b, rx = net.nodes
    got, sub = collect(rx, keys.all_status())
    net.settle(a, rx, keys)
    net.settle(b, rx, keys)
    n = 200
    for i in range(1, n + 1):
        a.put(keys.status(1), encode(AgentStatusMsg(1, i, 0.1 * i, (10.0, 10.0))))
        b.put(keys.status(2), encode(AgentStatusMsg(2, i, 0.1 * i, (20.0, 20.0))))
    try:
        assert wait_for(lambda: len(got) >= 2 * n, net.timeout_s + 5)
        assert len(got) == 2 * n
        for sender in (1, 2):
            seqs = [peek_header(p).seq for k, p in got if k == keys.status(sender)]
            assert seqs == list(range(1, n + 1))
    finally:
        sub.close()


def test_range_gate_over_transport(net, keys):
    tx, raw_rx = net.nodes[0], net.nodes[1]
    gate = RangeGate(raw_rx, lambda: (100.0, 100.0), r_c_m=20.0)
    got, sub = collect(gate, keys.all_samples())
    net.settle(tx, raw_rx, keys)
    offsets = [20.000001, 10.0, 50.0, 20.0, 0.0]  # the last (in range) is the end marker
    for seq, dx in enumerate(offsets, start=1):
        tx.put(keys.samples(3), encode(make_sample_set(n=5, sender=3, seq=seq, pos=(100.0 + dx, 100.0))))
    try:
        assert wait_for(lambda: any(peek_header(p).seq == 5 for _, p in got), net.timeout_s)
        xs = sorted(peek_header(p).sender_pos_m[0] - 100.0 for _, p in got)
        assert xs == [0.0, 10.0, 20.0]
        assert gate.gated_out == 2 and gate.passed == 3
    finally:
        sub.close()


def test_loss_wrapper_statistics_for_fixed_seed(net, keys):
    tx, raw_rx = net.nodes[0], net.nodes[2]
    p, n, seed = 0.25, 600, 1234
    lossy = LossyTransport(raw_rx, p, np.random.default_rng(seed))
    got, sub = collect(lossy, keys.all_status())
    net.settle(tx, raw_rx, keys)
    for i in range(1, n + 1):
        tx.put(keys.status(1), encode(AgentStatusMsg(1, i, 0.0, (0.0, 0.0))))
    try:
        assert wait_for(lambda: lossy.passed + lossy.dropped >= n, net.timeout_s + 5)
        assert lossy.passed + lossy.dropped == n and lossy.passed == len(got)
        # statistics: within 5 sd of the binomial mean ...
        assert abs(lossy.dropped - p * n) < 5 * math.sqrt(n * p * (1 - p))
        # ... and exactly the pattern of the seeded generator (delivery is reliable and ordered)
        keep = np.random.default_rng(seed).random(n) >= p
        assert [peek_header(pl).seq for _, pl in got] == [i + 1 for i in np.flatnonzero(keep)]
    finally:
        sub.close()


def test_presence_join_and_leave(net, keys):
    rx = net.nodes[0]
    events = []
    mon = PresenceMonitor(rx, keys, events.append)
    node = net.new_node()
    try:
        pres = Presence(node, keys)
        pres.announce(7)
        pres.announce(7, "vehicle")
        assert wait_for(lambda: mon.alive() == [("agent", 7), ("vehicle", 7)], net.timeout_s)
        pres.withdraw(7, "vehicle")
        assert wait_for(lambda: mon.alive() == [("agent", 7)], net.timeout_s)
        node.close()  # closing the transport ends its tokens
        assert wait_for(lambda: mon.alive() == [], net.timeout_s)
        assert len(events) == 4
        assert sorted((e.kind, e.sysid, e.alive) for e in events[:2]) == [("agent", 7, True), ("vehicle", 7, True)]
        assert [(e.kind, e.alive) for e in events[2:]] == [("vehicle", False), ("agent", False)]
    finally:
        node.close()
        mon.close()


def test_late_subscriber_gets_latest_of_each_key(net, keys):
    tx = net.nodes[0]
    for seq in (1, 2, 3):
        tx.put(keys.samples(5), encode(make_sample_set(n=5, sender=5, seq=seq)))
        tx.put(keys.status(5), encode(AgentStatusMsg(5, seq, 0.0, (0.0, 0.0))))
    if hasattr(tx, "flush"):
        tx.flush()
    late = net.new_node()
    try:
        got, sub = collect(late, keys.everything())
        assert wait_for(lambda: len(got) >= 2, net.timeout_s)
        assert sorted((k, peek_header(p).seq) for k, p in got) == [(keys.samples(5), 3), (keys.status(5), 3)]
        tx.put(keys.cmd(5), encode(OperatorCommandMsg(255, 1, 0.0, CommandCode.LAND, 5)))  # never cached
        assert wait_for(lambda: len(got) == 3, net.timeout_s)
        again, sub2 = collect(late, keys.everything())
        assert wait_for(lambda: len(again) >= 2, net.timeout_s)
        time.sleep(0.3 if net.name == "zenoh" else 0.0)
        assert sorted(k for k, _ in again) == [keys.samples(5), keys.status(5)]  # no command replayed
        sub.close()
        sub2.close()
    finally:
        late.close()
