"""Real Zenoh sessions in separate processes on loopback (ports 17430-17469).

Five agent peers meet through one seed endpoint, mesh and exchange; a late ground station gets
every agent's latest sample set; a killed peer's presence drops at once, a frozen one (SIGSTOP)
within the link lease and comes back when thawed; thousands of hostile payloads (mutations of valid sets that break a documented rule, made
without asking the decoder) are all dropped while valid traffic flows.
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
    """A seed in this process and 5 agent processes that publish for 4 s, then linger (until this
    fixture's teardown kills them: their linger outlasts every test of the module, which a 30 s
    linger did not when the suite ran beside other tests; a thawed peer then found its time up
    and left)."""
    ctx = mp.get_context("spawn")
    seed_port = free_port(17430, 17469)
    seed = open_seed(f"tcp/127.0.0.1:{seed_port}")
    out_q = ctx.Queue()
    procs = {}
    try:
        for sysid in range(1, N_PEERS + 1):
            p = ctx.Process(target=agent_peer, daemon=True,
                            args=(sysid, seed_port, free_port(17430, 17469), SWARM, 4.0, 240.0, out_q))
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
        # (its session reconnects on Zenoh's retry schedule: 20 s allows for a loaded machine; it
        # once missed 10 s with the suite on two workers)
        assert wait_for(lambda: set(mon.sysids()) == {2, 3, 4, 5}, 20.0), mon.sysids()
        mon.close()


# The wire layout as documented in comms/schema.py (not taken from the decoder): 38-byte header
# (magic 0:2, version 2, type 3, sender 4:6, seq 6:10, sim time 10:18, sender x, y 18:34, body
# length 34:38), then the sample-set body: counts N, A (2 x uint32), one float64 block of
# positions (2N), mu, var, sigma_v, last_visit_s, map_weights (N each) and consumed (N*A), then
# n_obs (uint32) and provenance (uint16).
HDR, COUNTS = 38, 8
WIRE_VERSION = 1
F8 = {"positions": 0, "mu": 2, "var": 3, "sigma_v": 4, "last_visit": 5, "weights": 6, "consumed": 7}
# kind -> the drop reasons (DropReason values) that name the broken rule
EXPECTED = {"truncated": {"truncated", "bad_length"}, "extended": {"bad_length"}, "magic": {"bad_magic"},
            "version": {"bad_version"}, "type": {"bad_type"}, "body_len": {"truncated", "bad_length"},
            "count": {"bad_length"}, "nonfinite": {"not_finite"}, "huge": {"not_finite"},
            "negative": {"negative"}, "weights_sum": {"weights_sum"}, "last_visit": {"negative"},
            "sender0": {"bad_sender"}, "sender_far": {"out_of_domain"}, "sample_far": {"out_of_domain"},
            "time_nan": {"not_finite"}}
MUTATIONS = (*EXPECTED, "replay")


def _f8_offset(n: int, field: str, j: int) -> int:
    return HDR + COUNTS + 8 * (F8[field] * n + j)


def mutate(rng: np.random.Generator, good: bytes, kind: str) -> bytes:
    """One payload that breaks a documented rule of the format, by construction."""
    import struct
    b = bytearray(good)
    n, a = struct.unpack_from("<II", b, HDR)
    j = int(rng.integers(n))
    put = lambda off, v: struct.pack_into("<d", b, off, v)  # noqa: E731
    if kind == "truncated":                  # shorter than the header says
        return bytes(b[: int(rng.integers(0, len(b)))])
    if kind == "extended":                   # longer than the header says
        return bytes(b) + rng.bytes(int(rng.integers(1, 64)))
    if kind == "magic":
        b[0:2] = bytes([b"D2"[0] ^ int(rng.integers(1, 256)), int(rng.integers(256))])
    elif kind == "version":
        b[2] = int(rng.choice([v for v in range(256) if v != WIRE_VERSION]))
    elif kind == "type":                     # types are 1..3
        b[3] = int(rng.choice([0] + list(range(4, 256))))
    elif kind == "body_len":
        struct.pack_into("<I", b, 34, len(b) - HDR + int(rng.choice([-1, 1])) * int(rng.integers(1, 40)))
    elif kind == "count":                    # N no longer matches the body's size (or is 0)
        struct.pack_into("<I", b, HDR, int(rng.choice([0, n + int(rng.integers(1, 9)), max(0, n - 1 - int(rng.integers(3)))]))
                         if n > 1 else int(rng.choice([0, n + 1])))
    elif kind == "nonfinite":                # any float64 of the body
        put(HDR + COUNTS + 8 * int(rng.integers(n * (7 + a))), float(rng.choice([np.nan, np.inf, -np.inf])))
    elif kind == "huge":                     # beyond the 1e12 bound on every float
        put(HDR + COUNTS + 8 * int(rng.integers(n * (7 + a))), float(rng.choice([-1e300, 1e300, 5e12])))
    elif kind == "negative":                 # var, sigma_v, weights, consumed are >= 0
        field = str(rng.choice(["var", "sigma_v", "weights", "consumed"]))
        off = _f8_offset(n, field, int(rng.integers(n * a)) if field == "consumed" else j)
        put(off, -float(rng.uniform(0.01, 10.0)))
    elif kind == "weights_sum":              # map weights sum to 1
        off = _f8_offset(n, "weights", j)
        put(off, struct.unpack_from("<d", b, off)[0] + 0.25)
    elif kind == "last_visit":               # -1 = never; below that is invalid
        put(_f8_offset(n, "last_visit", j), -float(rng.uniform(1.5, 100.0)))
    elif kind == "sender0":                  # sysid 0 is reserved
        struct.pack_into("<H", b, 4, 0)
    elif kind == "sender_far":               # extent 0..200 m + 50 m margin
        struct.pack_into("<d", b, 18 + 8 * int(rng.integers(2)), float(rng.choice([-1e4, 1e4, 251.0, -51.0])))
    elif kind == "sample_far":
        put(_f8_offset(n, "positions", 2 * j + int(rng.integers(2))), float(rng.choice([-1e4, 1e4, 251.0, -51.0])))
    elif kind == "time_nan":
        struct.pack_into("<d", b, 10, float(rng.choice([np.nan, np.inf, -1.0])))
    else:
        raise ValueError(kind)
    return bytes(b)


def hostile_payloads(rng: np.random.Generator, valid: list[bytes], n: int) -> list[tuple[str, bytes]]:
    """``n`` (kind, payload): every mutation kind in turn on a random valid set; "replay" resends
    the first valid set, delivered already. No decoder is consulted."""
    out: list[tuple[str, bytes]] = []
    for i in range(n):
        kind = MUTATIONS[i % len(MUTATIONS)]
        out.append((kind, bytes(valid[0]) if kind == "replay"
                    else mutate(rng, valid[int(rng.integers(len(valid)))], kind)))
    return out


def test_every_mutation_is_rejected_by_the_decoder_and_the_originals_pass():
    """Offline: the decoder refuses each mutation (replays aside, which the inbox catches) and
    accepts every unmutated set, so the stream test below can account for both."""
    from comms.errors import DecodeError
    from comms.schema import decode

    rng = np.random.default_rng(11)
    lim = DecodeLimits()
    valid = [encode_sample_set(make_sample_set(n=int(rng.integers(1, 120)), a=5, sender=2, seq=i + 1, seed=i))
             for i in range(40)]
    for p in valid:
        decode(p, lim)
    missed, wrong = [], set()
    for kind, p in hostile_payloads(rng, valid, 3400):
        if kind == "replay":
            continue
        try:
            decode(p, lim)
        except DecodeError as exc:
            if exc.reason.value not in EXPECTED[kind]:
                wrong.add((kind, exc.reason.value))
            continue
        missed.append(kind)
    assert missed == [], f"accepted invalid payloads: {sorted(set(missed))}"
    assert wrong == set(), f"dropped for another rule than the one broken: {sorted(wrong)}"


@pytest.mark.timeout(60)
def test_hostile_payloads_are_all_dropped_and_valid_traffic_flows():
    seed_port = free_port(17430, 17469)
    keys = Keys("hostile")
    rng = np.random.default_rng(7)
    valid = [encode_sample_set(make_sample_set(n=int(rng.integers(1, 120)), a=5, sender=2, seq=i + 1, seed=i))
             for i in range(40)]
    hostile = [p for _, p in hostile_payloads(rng, valid, 3000)]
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
