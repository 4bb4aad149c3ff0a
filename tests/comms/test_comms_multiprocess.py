"""Real Zenoh sessions in separate processes on loopback (ports 17430-17469).

Five agent peers meet through one seed endpoint, mesh and exchange; a late ground station gets
every agent's latest sample set; a killed peer's presence drops at once, a frozen one (SIGSTOP)
within the link lease and comes back when thawed; thousands of hostile payloads are all dropped while valid traffic flows.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import time

import numpy as np
import pytest

from comms.inbox import Inbox
from comms.keys import Keys
from comms.presence import PresenceMonitor
from comms.schema import DecodeLimits, SampleSetMsg, encode_sample_set
from comms.session import ZenohConfig, ZenohTransport, open_seed
from comms_helpers import make_sample_set
from comms_netutil import free_port, wait_for
from comms_peers import agent_peer

pytestmark = pytest.mark.timeout(90)
N_PEERS = 5
SWARM = "mp"


def gs_transport(seed_port: int, swarm: str = SWARM, congestion: str = "drop") -> ZenohTransport:
    cfg = ZenohConfig(swarm=swarm, listen_endpoints=(f"tcp/127.0.0.1:{free_port(17430, 17469)}",),
                      connect_endpoints=(f"tcp/127.0.0.1:{seed_port}",), publish_queue_len=8192,
                      congestion_control=congestion)
    return ZenohTransport(cfg, name="gs")


@pytest.fixture(scope="module")
def swarm():
    """A seed in this process and 5 agent processes that publish for 4 s, then linger."""
    ctx = mp.get_context("spawn")
    seed_port = free_port(17430, 17469)
    seed = open_seed(f"tcp/127.0.0.1:{seed_port}")
    out_q = ctx.Queue()
    procs = {}
    try:
        for sysid in range(1, N_PEERS + 1):
            p = ctx.Process(target=agent_peer, daemon=True,
                            args=(sysid, seed_port, free_port(17430, 17469), SWARM, 4.0, 30.0, out_q))
            p.start()
            procs[sysid] = p
        reports = {}
        deadline = time.monotonic() + 40.0
        while len(reports) < N_PEERS and time.monotonic() < deadline:
            try:
                r = out_q.get(timeout=1.0)
                reports[r["sysid"]] = r
            except queue.Empty:
                pass
        yield {"seed_port": seed_port, "procs": procs, "reports": reports}
    finally:
        for p in procs.values():
            if p.is_alive():
                try:
                    os.kill(p.pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
                p.kill()
            p.join(5)
        seed.close()


def test_five_peers_mesh_through_one_seed_and_exchange(swarm):
    reports = swarm["reports"]
    assert sorted(reports) == list(range(1, N_PEERS + 1)), "some peers never reported"
    for sysid, r in reports.items():
        others = set(range(1, N_PEERS + 1)) - {sysid}
        assert set(r["heard"]) == others, f"agent {sysid} heard only {sorted(r['heard'])}"
        # 4 s at 10 Hz = ~40 sets each; meshing takes ~1 s, allow slack for 2-core contention
        assert min(r["heard"].values()) >= 15, r["heard"]
        assert r["drops"] == {}, r["drops"]


def test_late_ground_station_gets_every_agents_latest_sample_set(swarm):
    last = {s: r["last_seq"] for s, r in swarm["reports"].items()}
    assert len(last) == N_PEERS
    keys = Keys(SWARM)
    inbox = Inbox(DecodeLimits(), keys)
    latest: dict[int, int] = {}

    def on(key, payload):
        msg = inbox.receive(key, payload)
        if isinstance(msg, SampleSetMsg):
            latest[msg.sender_sysid] = max(msg.seq, latest.get(msg.sender_sysid, 0))

    with gs_transport(swarm["seed_port"]) as gs:
        gs.subscribe(keys.all_samples(), on)
        assert wait_for(lambda: len(latest) == N_PEERS, 10.0), f"history from {sorted(latest)} only"
        assert latest == last  # the *latest* set of each agent, not an older one
        assert inbox.drops.total == 0


def test_presence_drops_for_killed_and_frozen_peers(swarm):
    procs = swarm["procs"]
    keys = Keys(SWARM)
    with gs_transport(swarm["seed_port"]) as gs:
        mon = PresenceMonitor(gs, keys)
        assert wait_for(lambda: mon.sysids() == list(range(1, N_PEERS + 1)), 10.0), mon.sysids()
        procs[1].kill()  # the OS closes its sockets: leave is seen almost at once
        t0 = time.monotonic()
        assert wait_for(lambda: 1 not in mon.sysids(), 5.0)
        dt_kill = time.monotonic() - t0
        os.kill(procs[2].pid, signal.SIGSTOP)  # frozen: only the 2 s link lease can tell
        t0 = time.monotonic()
        assert wait_for(lambda: 2 not in mon.sysids(), 8.0)
        dt_freeze = time.monotonic() - t0
        print(f"presence drop: killed {dt_kill:.2f} s, frozen {dt_freeze:.2f} s")
        assert dt_kill <= 3.0
        assert dt_freeze <= 4.0  # lease 2000 ms; allow routing stalls on a loaded 2-core box
        assert set(mon.sysids()) == {3, 4, 5}
        os.kill(procs[2].pid, signal.SIGCONT)  # it thaws: links re-form, its token comes back
        assert wait_for(lambda: set(mon.sysids()) == {2, 3, 4, 5}, 10.0), mon.sysids()
        mon.close()


def hostile_payloads(rng: np.random.Generator, valid: list[bytes], n: int) -> list[bytes]:
    """Random and mutated payloads, each certain to fail validation or the replay check."""
    from comms.errors import DecodeError
    from comms.schema import decode

    lim = DecodeLimits()
    out: list[bytes] = []
    while len(out) < n:
        base = bytearray(valid[int(rng.integers(len(valid)))])
        kind = int(rng.integers(6))
        if kind == 0:
            p = rng.bytes(int(rng.integers(0, 2000)))
        elif kind == 1:
            p = bytes(base[: int(rng.integers(0, len(base)))])
        elif kind == 2:
            p = bytes(base) + rng.bytes(int(rng.integers(1, 64)))
        elif kind == 3:  # flip random header bytes
            for _ in range(int(rng.integers(1, 4))):
                base[int(rng.integers(0, 38))] ^= int(rng.integers(1, 256))
            p = bytes(base)
        elif kind == 4:  # poison one float of the body with NaN/inf/huge/negative
            off = 38 + 8 + 8 * int(rng.integers(0, (len(base) - 46) // 8))
            base[off:off + 8] = np.array([rng.choice([np.nan, np.inf, -np.inf, -1e300, 1e300])]).tobytes()
            p = bytes(base)
        else:  # replay of an already delivered valid payload
            out.append(bytes(valid[0]))
            continue
        try:
            decode(p, lim)
        except DecodeError:
            out.append(p)
    return out


@pytest.mark.timeout(60)
def test_hostile_payloads_are_all_dropped_and_valid_traffic_flows():
    seed_port = free_port(17430, 17469)
    keys = Keys("hostile")
    rng = np.random.default_rng(7)
    valid = [encode_sample_set(make_sample_set(n=int(rng.integers(1, 120)), a=5, sender=2, seq=i + 1, seed=i))
             for i in range(40)]
    hostile = hostile_payloads(rng, valid, 3000)
    with open_seed(f"tcp/127.0.0.1:{seed_port}"):
        # "block" congestion control: a burst of thousands must not be shed by zenoh's tx queue,
        # or we could not account for every payload
        with gs_transport(seed_port, "hostile") as rx, gs_transport(seed_port, "hostile", "block") as tx:
            inbox = Inbox(DecodeLimits(), keys)
            accepted = []
            handled = [0]

            def on(key, payload):
                handled[0] += 1
                msg = inbox.receive(key, payload)
                if msg is not None:
                    accepted.append(msg.seq)

            rx.subscribe(keys.all_samples(), on, history=False)
            # wait for the route: the first valid set comes through
            probes = [0]

            def probe() -> bool:
                probes[0] += 1
                tx.put(keys.samples(2), valid[0])
                return bool(accepted)

            assert wait_for(probe, 10.0, poll_s=0.2)
            tx.flush(2.0)
            time.sleep(0.5)  # probes sent before the route existed are lost; the rest are in by now
            handled_before = handled[0]
            sent_replays = handled_before - 1  # copies of valid[0] after the first are replays
            # hostile payloads in random order, the valid sets interleaved in their seq order
            stream = [(int(rng.integers(1, 6)), p) for p in hostile]
            slots = np.sort(rng.choice(len(stream) + len(valid) - 1, len(valid) - 1, replace=False))
            for slot, p in zip(slots, valid[1:]):
                stream.insert(int(slot), (2, p))
            for i, (sysid, p) in enumerate(stream):
                tx.put(keys.samples(sysid), p)
                if i % 200 == 199:
                    tx.flush(5.0)
            tx.flush(5.0)
            total = handled_before + len(stream)
            assert wait_for(lambda: handled[0] >= total, 20.0), (handled[0], total)
            time.sleep(0.2)
            assert handled[0] == total
    assert accepted == list(range(1, len(valid) + 1))  # every valid set, in order
    assert inbox.drops.total == len(hostile) + sent_replays  # every hostile one counted as dropped
    assert inbox.drops.total + inbox.accepted == total
