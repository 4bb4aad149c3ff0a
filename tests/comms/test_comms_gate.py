"""MemoryBus delivery, keys, Inbox (replay + counting), and the gate / loss / latency wrappers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from comms.errors import DropReason, KeyExprError, TransportError
from comms.gate import LatencyTransport, LossyTransport, ManualClock, RangeGate
from comms.inbox import DropCounter, Inbox, SequenceTracker
from comms.keys import Keys, key_matches
from comms.schema import AgentStatusMsg, CommandCode, DecodeLimits, OperatorCommandMsg, encode
from comms.transport import MemoryBus, MemoryTransport, Transport
from comms_helpers import make_sample_set

K = Keys("sim")


def status(sender=1, seq=1, pos=(100.0, 100.0)):
    return encode(AgentStatusMsg(sender, seq, float(seq), pos))


def test_keys_layout_and_validation():
    assert K.samples(3) == "d2oc/sim/agent/3/samples"
    assert K.status(3) == "d2oc/sim/agent/3/status"
    assert K.cmd(0) == "d2oc/sim/agent/0/cmd"
    assert K.alive(4) == "d2oc/sim/alive/agent/4"
    assert K.alive(4, "vehicle") == "d2oc/sim/alive/vehicle/4"
    assert K.parse("d2oc/sim/agent/12/status") == ("sim", "agent", 12, "status")
    assert K.parse("d2oc/sim/alive/vehicle/2").topic == "vehicle"
    for bad in ("d2oc/other/agent/1/status", "d2oc/sim/agent/x/status", "d2oc/sim/agent/0/samples",
                "d2oc/sim/agent/1/foo", "d2oc/sim/alive/robot/1"):
        with pytest.raises(KeyExprError):
            K.parse(bad)
    for bad in ("", "a/b", "a*", "x" * 65):
        with pytest.raises(KeyExprError):
            Keys(bad)
    with pytest.raises(KeyExprError):
        K.samples(0)
    assert key_matches(K.all_samples(), K.samples(7))
    assert not key_matches(K.all_samples(), K.status(7))
    assert key_matches(K.everything(), K.alive(1))
    assert key_matches("a/**/c", "a/c") and key_matches("a/**/c", "a/b/b/c")
    assert not key_matches("a/*", "a/b/c")


def test_memory_bus_is_synchronous_and_isolates_handler_errors():
    bus = MemoryBus()
    a, b = MemoryTransport(bus), MemoryTransport(bus)
    assert isinstance(a, Transport)
    got = []

    def boom(key, payload):
        raise RuntimeError("subscriber bug")

    b.subscribe("d2oc/sim/**", boom)
    sub = b.subscribe(K.all_status(), lambda k, p: got.append((k, p)))
    a.put(K.status(1), b"x")
    assert got == [(K.status(1), b"x")]  # delivered before put returned
    assert bus.handler_errors == 1
    sub.close()
    a.put(K.status(1), b"y")
    assert len(got) == 1
    b.close()
    with pytest.raises(TransportError):
        b.put(K.status(1), b"z")
    with pytest.raises(TransportError):
        a.put("d2oc/sim/*", b"z")


def test_sequence_tracker_rejects_stale_and_replayed():
    t = SequenceTracker()
    assert t.check(1, 1, 5)
    assert not t.check(1, 1, 5)  # replay
    assert not t.check(1, 1, 4)  # stale
    assert t.check(1, 2, 0)      # other stream of the same sender
    assert t.check(2, 1, 0)      # other sender
    assert t.check(1, 1, 9)
    t.forget(1)
    assert t.check(1, 1, 0)      # restarted sender heard again after forget


def test_inbox_counts_every_drop_and_never_raises():
    inbox = Inbox(DecodeLimits(), K)
    assert inbox.receive(K.status(1), status(1, 1)) is not None
    assert inbox.receive(K.status(1), status(1, 1)) is None            # replay
    assert inbox.receive(K.status(2), status(1, 2)) is None            # key/header mismatch
    assert inbox.receive(K.samples(1), status(1, 3)) is None           # wrong topic
    assert inbox.receive(K.status(1), b"garbage" * 10) is None
    assert inbox.receive(K.status(1), None) is None                    # type: ignore[arg-type]
    assert inbox.receive("not/our/key", status(1, 4)) is None
    cmd = encode(OperatorCommandMsg(255, 1, 0.0, CommandCode.HOLD, 0, "op"))
    assert inbox.receive(K.cmd(0), cmd) is not None
    assert inbox.receive(K.cmd(3), encode(OperatorCommandMsg(255, 2, 0.0, CommandCode.HOLD, 0))) is None
    d = inbox.drops.as_dict()
    assert d[DropReason.STALE_SEQ.value] == 1
    assert d[DropReason.BAD_SENDER.value] == 3
    assert d[DropReason.BAD_TYPE.value] == 1
    assert inbox.drops.total == 7 and inbox.accepted == 2


@pytest.mark.parametrize("own,delivered", [
    ((100.0, 100.0), True),
    ((120.0, 100.0), True),     # exactly r_c: inclusive
    ((112.0, 116.0), True),     # 3-4-5 triangle, exactly 20 m
    ((120.0001, 100.0), False),
    ((150.0, 150.0), False),
    (None, False),              # own position unknown
])
def test_range_gate_semantics(own, delivered):
    bus = MemoryBus()
    tx = MemoryTransport(bus)
    rx = RangeGate(MemoryTransport(bus), lambda: own, r_c_m=20.0)
    got = []
    rx.subscribe(K.all_samples(), lambda k, p: got.append(p))
    tx.put(K.samples(1), encode(make_sample_set(n=4, pos=(100.0, 100.0))))
    assert (len(got) == 1) is delivered
    assert rx.passed + rx.gated_out == 1


def test_range_gate_reads_position_at_delivery_time_and_drops_bad_headers():
    bus = MemoryBus()
    tx = MemoryTransport(bus)
    own = [np.array([0.0, 0.0])]
    rx = RangeGate(MemoryTransport(bus), lambda: own[0], r_c_m=20.0)
    got = []
    rx.subscribe(K.all_samples(), lambda k, p: got.append(p))
    payload = encode(make_sample_set(n=4, pos=(30.0, 0.0)))
    tx.put(K.samples(1), payload)
    own[0] = np.array([15.0, 0.0])
    tx.put(K.samples(1), payload)
    tx.put(K.samples(1), b"\x00" * 50)
    assert len(got) == 1
    assert rx.drops.count(DropReason.BAD_MAGIC) == 1
    with pytest.raises(ValueError):
        RangeGate(tx, lambda: (0, 0), -1.0)


def test_lossy_statistics_for_a_fixed_seed():
    bus = MemoryBus()
    tx = MemoryTransport(bus)
    rx = LossyTransport(MemoryTransport(bus), 0.3, np.random.default_rng(42))
    got = []
    rx.subscribe(K.all_status(), lambda k, p: got.append(p))
    n = 4000
    for i in range(n):
        tx.put(K.status(1), status(1, i + 1))
    # binomial(4000, 0.7): sd ~ 29, allow 5 sd
    assert abs(len(got) - 0.7 * n) < 5 * math.sqrt(n * 0.3 * 0.7)
    assert rx.dropped + rx.passed == n and rx.passed == len(got)
    # same seed -> same pattern
    rx2 = LossyTransport(MemoryTransport(bus), 0.3, np.random.default_rng(42))
    got2 = []
    rx2.subscribe(K.all_status(), lambda k, p: got2.append(p))
    rx3 = LossyTransport(MemoryTransport(bus), 0.3, np.random.default_rng(42))
    got3 = []
    rx3.subscribe(K.all_status(), lambda k, p: got3.append(p))
    for i in range(200):
        tx.put(K.status(1), status(1, n + i + 1))
    assert got2 == got3


def test_latency_is_pumped_on_the_injected_clock():
    clock = ManualClock()
    bus = MemoryBus()
    tx = MemoryTransport(bus)
    rx = LatencyTransport(MemoryTransport(bus), 0.5, clock)
    got = []
    sub = rx.subscribe(K.all_status(), lambda k, p: got.append(p))
    tx.put(K.status(1), b"a")
    clock.advance(0.2)
    tx.put(K.status(1), b"b")
    assert rx.pump() == 0 and rx.pending == 2
    clock.advance(0.3)   # t = 0.5: a due
    assert rx.pump() == 1 and got == [b"a"]
    clock.advance(0.2)   # t = 0.7: b due
    assert rx.pump() == 1 and got == [b"a", b"b"]
    tx.put(K.status(1), b"c")
    sub.close()
    clock.advance(1.0)
    assert rx.pump() == 0 and got == [b"a", b"b"]


def test_wrappers_compose():
    clock = ManualClock()
    bus = MemoryBus()
    tx = MemoryTransport(bus)
    lat = LatencyTransport(MemoryTransport(bus), 0.1, clock)
    rx = RangeGate(LossyTransport(lat, 0.0, np.random.default_rng(0)), lambda: (0.0, 0.0), 20.0)
    got = []
    rx.subscribe(K.all_samples(), lambda k, p: got.append(p))
    tx.put(K.samples(1), encode(make_sample_set(n=3, pos=(10.0, 0.0))))
    tx.put(K.samples(2), encode(make_sample_set(n=3, sender=2, pos=(40.0, 0.0))))
    clock.advance(0.1)
    lat.pump()
    assert len(got) == 1


def test_inbox_hears_a_restarted_sender_after_presence_leave():
    from comms.presence import PresenceMonitor, Presence

    bus = MemoryBus()
    rx, tx = MemoryTransport(bus), MemoryTransport(bus)
    inbox = Inbox(DecodeLimits(), K)
    mon = PresenceMonitor(rx, K, inbox.on_presence)
    pres = Presence(tx, K)
    pres.announce(1)
    assert inbox.receive(K.status(1), status(1, 50)) is not None
    assert inbox.receive(K.status(1), status(1, 1)) is None  # looks like a replay
    pres.withdraw(1)                                          # the agent process ended
    pres.announce(1)                                          # ... and restarted
    assert inbox.receive(K.status(1), status(1, 1)) is not None
    assert mon.sysids() == [1]


def test_memory_bus_counts_the_bytes_published_per_topic_whoever_receives_them():
    bus = MemoryBus()
    tx = MemoryTransport(bus)
    payload = encode(make_sample_set(n=4, pos=(100.0, 100.0)))
    tx.put(K.samples(1), payload)  # nobody subscribed: still published, still counted
    tx.put(K.samples(2), payload)
    tx.put(K.status(1), b"x" * 7)
    assert bus.bytes_put == {"samples": 2 * len(payload), "status": 7}
