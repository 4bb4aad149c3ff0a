"""Zenoh swarm exchange (N peer processes, 300-sample sets at 5 Hz) and codec speed.

    python -m benchmarks comms [--peers 5,10] [--duration-s 30] [--rate-hz 5] [--samples 300]
                               [--port 17495] [--codec-only | --no-codec]

Each peer is a separate process (spawn) with its own ZenohTransport meeting the others through
one seed on 127.0.0.1; it publishes its sample set at the rate, decodes and validates every set it
receives (Inbox), and records latency = receive wall time - send wall time (the sender puts
time.time() in the header's sim-time field; all peers share one host clock). Delivered ratio =
valid sets received from others / (sets sent x (N - 1)). CPU = process CPU time / wall time
during the publishing window (100 % = one core).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import queue
import statistics
import sys
import time
import timeit

import numpy as np

from comms.netcheck import listen_port_arg

N_AGENT_SLOTS = 5


def make_set(n: int, sysid: int, seq: int, t: float, seed: int = 0):
    from comms.schema import SampleSetMsg

    rng = np.random.default_rng(seed)
    w = rng.random(n) + 0.01
    return SampleSetMsg(
        sender_sysid=sysid, seq=seq, sim_time_s=t, sender_pos_m=(100.0, 100.0),
        positions_m=rng.random((n, 2)) * 200.0, mu=rng.normal(1, 0.3, n), var=rng.random(n),
        sigma_v=rng.random(n), n_obs=rng.integers(0, 20, n), last_visit_s=rng.random(n) * 100,
        provenance=rng.integers(0, 6, n), map_weights=w / w.sum(), consumed=rng.random((n, N_AGENT_SLOTS)) * 1e-3)


def peer_main(sysid: int, n_peers: int, seed_port: int, listen_port: int, swarm: str, n_samples: int,
              rate_hz: float, duration_s: float, start_q, out_q, gossip: bool = True) -> None:
    import dataclasses

    from comms.inbox import Inbox
    from comms.keys import Keys
    from comms.presence import Presence, PresenceMonitor
    from comms.schema import DecodeLimits, SampleSetMsg, encode_sample_set
    from comms.session import ZenohConfig, ZenohTransport

    keys = Keys(swarm)
    cfg = ZenohConfig(swarm=swarm, listen_endpoints=(f"tcp/127.0.0.1:{listen_port}",),
                      connect_endpoints=(f"tcp/127.0.0.1:{seed_port}",), history=False, gossip_scouting=gossip)
    tr = ZenohTransport(cfg, name=f"bench{sysid}")
    inbox = Inbox(DecodeLimits(), keys)
    latencies: list[float] = []
    received: dict[int, int] = {}

    def on_samples(key: str, payload: bytes) -> None:
        now = time.time()
        msg = inbox.receive(key, payload)
        if isinstance(msg, SampleSetMsg) and msg.sender_sysid != sysid:
            received[msg.sender_sysid] = received.get(msg.sender_sysid, 0) + 1
            latencies.append(now - msg.sim_time_s)

    tr.subscribe(keys.all_samples(), on_samples)
    Presence(tr, keys).announce(sysid)
    mon = PresenceMonitor(tr, keys)
    t_wait = time.monotonic() + 30.0
    while len(mon.sysids()) < n_peers and time.monotonic() < t_wait:
        time.sleep(0.05)
    out_q.put(("ready", sysid, len(mon.sysids())))
    t_start = start_q.get(timeout=120.0)  # a common wall-clock start time
    base = make_set(n_samples, sysid, 0, 0.0, seed=sysid)
    period = 1.0 / rate_hz
    while time.time() < t_start:
        time.sleep(0.001)
    cpu0, wall0 = time.process_time(), time.monotonic()
    sent = 0
    k = 0
    while True:
        target = t_start + k * period + (sysid - 1) * period / n_peers  # stagger the peers
        if target >= t_start + duration_s:
            break
        delay = target - time.time()
        if delay > 0:
            time.sleep(delay)
        k += 1
        msg = dataclasses.replace(base, seq=k, sim_time_s=time.time())
        tr.put(keys.samples(sysid), encode_sample_set(msg, validate=False))
        sent += 1
    cpu1, wall1 = time.process_time(), time.monotonic()
    time.sleep(1.5)  # stragglers
    out_q.put(("done", sysid, {"sent": sent, "received": received, "latencies": latencies,
                               "cpu_frac": (cpu1 - cpu0) / max(wall1 - wall0, 1e-9),
                               "drops": inbox.drops.total, "queue_drops": tr.stats()["dropped_queue"]}))
    tr.close()


def run_swarm(n_peers: int, duration_s: float, rate_hz: float, n_samples: int, seed_port: int,
              seed_mode: str = "peer", gossip: bool = True) -> dict:
    from comms.session import open_seed

    ctx = mp.get_context("spawn")
    swarm = f"bench{n_peers}"
    out_q = ctx.Queue()
    start_qs = [ctx.Queue() for _ in range(n_peers)]
    procs = []
    with open_seed(f"tcp/127.0.0.1:{seed_port}", mode=seed_mode):
        try:
            for i in range(n_peers):
                p = ctx.Process(target=peer_main, daemon=True,
                                args=(i + 1, n_peers, seed_port, seed_port + 1 + i, swarm, n_samples, rate_hz,
                                      duration_s, start_qs[i], out_q, gossip))
                p.start()
                procs.append(p)
            ready = {}
            while len(ready) < n_peers:
                kind, sysid, seen = out_q.get(timeout=90.0)
                ready[sysid] = seen
            meshed = min(ready.values())
            t_start = time.time() + 1.0
            for q in start_qs:
                q.put(t_start)
            results = {}
            deadline = time.monotonic() + duration_s + 60.0
            while len(results) < n_peers and time.monotonic() < deadline:
                try:
                    kind, sysid, res = out_q.get(timeout=1.0)
                    results[sysid] = res
                except queue.Empty:
                    if not any(p.is_alive() for p in procs):
                        break
        finally:
            for p in procs:
                p.join(10.0)
                if p.is_alive():
                    p.kill()
                    p.join(5.0)
    sent = sum(r["sent"] for r in results.values())
    expected = sum(r["sent"] for r in results.values()) * (n_peers - 1)
    got = sum(sum(r["received"].values()) for r in results.values())
    lat = np.concatenate([np.asarray(r["latencies"]) for r in results.values()]) if results else np.array([])
    cpu = [r["cpu_frac"] for r in results.values()]
    return {
        "peers": n_peers, "reported": len(results), "meshed_min": meshed, "sent": sent,
        "delivered": got / expected if expected else float("nan"),
        "p50_ms": float(np.percentile(lat, 50) * 1e3) if lat.size else float("nan"),
        "p99_ms": float(np.percentile(lat, 99) * 1e3) if lat.size else float("nan"),
        "max_ms": float(lat.max() * 1e3) if lat.size else float("nan"),
        "cpu_mean": float(np.mean(cpu)) if cpu else float("nan"),
        "cpu_max": float(np.max(cpu)) if cpu else float("nan"),
        "drops": sum(r["drops"] for r in results.values()),
        "queue_drops": sum(r["queue_drops"] for r in results.values()),
    }


def codec_times(n_samples: int, repeats: int = 7, number: int = 2000) -> dict[str, float]:
    from comms.schema import DecodeLimits, decode_sample_set, encode_sample_set, peek_header

    msg = make_set(n_samples, 1, 1, 1.0)
    payload = encode_sample_set(msg)
    lim = DecodeLimits()
    cases = {
        "encode (no validation)": lambda: encode_sample_set(msg, validate=False),
        "encode (validated)": lambda: encode_sample_set(msg),
        "decode + validate": lambda: decode_sample_set(payload, lim),
        "peek_header": lambda: peek_header(payload),
    }
    out = {}
    for name, fn in cases.items():
        runs = timeit.repeat(fn, repeat=repeats, number=number)
        out[name] = statistics.median(runs) / number * 1e6
    out["payload bytes"] = float(len(payload))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks comms", description=__doc__.splitlines()[0])
    ap.add_argument("--peers", default="5,10", help="comma-separated peer counts (default 5,10)")
    ap.add_argument("--duration-s", type=float, default=30.0, help="publishing time per run (default 30)")
    ap.add_argument("--rate-hz", type=float, default=5.0, help="sample sets per second per peer (default 5)")
    ap.add_argument("--samples", type=int, default=300, help="samples per set (default 300)")
    ap.add_argument("--seed-mode", default="peer", choices=("peer", "router"), help="zenoh mode of the seed (default peer)")
    ap.add_argument("--no-gossip", action="store_true", help="turn gossip scouting off on the peers (star through the seed)")
    ap.add_argument("--port", type=listen_port_arg, default=17480, help="seed port; peers use the next N ports (default 17480)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--codec-only", action="store_true", help="only time encode/decode")
    g.add_argument("--no-codec", action="store_true", help="skip the codec timing")
    args = ap.parse_args(argv)
    try:
        peer_counts = [int(x) for x in args.peers.split(",") if x.strip()]
    except ValueError:
        print(f"python -m benchmarks comms: error: --peers must be integers, got {args.peers!r}", file=sys.stderr)
        return 2
    if any(n < 2 for n in peer_counts) or args.duration_s <= 0 or args.rate_hz <= 0 or args.samples < 1:
        print("python -m benchmarks comms: error: need peers >= 2, duration, rate and samples > 0", file=sys.stderr)
        return 2

    if not args.no_codec:
        print(f"codec, {args.samples}-sample set with {N_AGENT_SLOTS} ledger slots (median of 7 x 2000 calls):")
        for name, v in codec_times(args.samples).items():
            print(f"  {name:24s} {v:10.1f} {'bytes' if name == 'payload bytes' else 'us'}")
    if args.codec_only:
        return 0
    print(f"\nzenoh exchange: {args.samples}-sample sets at {args.rate_hz:g} Hz for {args.duration_s:g} s, "
          f"loopback, one {args.seed_mode} seed, multicast off, gossip {'off' if args.no_gossip else 'on'}")
    header = (f"{'peers':>5} {'sent':>6} {'delivered':>9} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} "
              f"{'cpu/proc':>8} {'cpu max':>7} {'drops':>5} {'q drops':>7}")
    rows = []
    for n in peer_counts:
        r = run_swarm(n, args.duration_s, args.rate_hz, args.samples, args.port, args.seed_mode, not args.no_gossip)
        rows.append(r)
        if r["reported"] < n or r["meshed_min"] < n:
            print(f"  note: {n} peers: {r['reported']} reported, smallest mesh seen before start {r['meshed_min']}")
    print(header)
    for r in rows:
        print(f"{r['peers']:>5} {r['sent']:>6} {100 * r['delivered']:>8.2f}% {r['p50_ms']:>7.2f} {r['p99_ms']:>7.2f} "
              f"{r['max_ms']:>7.1f} {100 * r['cpu_mean']:>7.1f}% {100 * r['cpu_max']:>6.1f}% {r['drops']:>5} "
              f"{r['queue_drops']:>7}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
