"""Field-mode costs: the secured (mTLS + CN ACL) 5-agent Zenoh exchange, and MAVLink signing per message.

    python -m benchmarks security [--peers 5] [--duration-s 20] [--rate-hz 5] [--samples 300]
                                  [--port 17760] [--no-acl] [--plain] [--signing-only | --no-signing]

The exchange reuses benchmarks/comms.py (same peer processes, seed, latency and delivered-ratio
accounting); only the Zenoh configuration differs: every peer runs the field profile
(``tls/`` endpoints, mutual TLS, access control keyed on the certificate CN, default deny) from
a fresh key directory, and the seed too. ``--plain`` adds the plain-TCP run for comparison.
Signing: median time of pymavlink ``pack`` of a SET_POSITION_TARGET_LOCAL_NED with and without
signing, and of our verifier on a signed frame; and the kernel blocks' origin signatures
(``comms.security.blocksign``) against encoding one kernel message in the same run.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import tempfile
import timeit

from . import comms as bcomms
from comms.netcheck import listen_port_arg


def secured_peer_main(keydir: str, agents: str, acl: bool, sysid: int, *args) -> None:
    """benchmarks.comms.peer_main with ZenohConfig replaced by the field profile of agent<sysid>."""
    import dataclasses

    import comms.session as session
    from comms.security import FieldSecurity, check_field_profile, field_config

    real = session.ZenohConfig
    sec = dataclasses.replace(FieldSecurity.from_key_dir(keydir, f"agent{sysid}", agents), access_control=acl)

    def make(**kw):
        cfg = field_config(real(**kw), sec)
        if acl:
            check_field_profile(cfg)
        return cfg

    session.ZenohConfig = make
    try:
        bcomms.peer_main(sysid, *args)
    finally:
        session.ZenohConfig = real


def _tls_seed(keydir: str, agents: str, acl: bool):
    import dataclasses

    from comms.security import FieldSecurity, field_config
    from comms.session import SeedSession, ZenohConfig, open_session

    sec = dataclasses.replace(FieldSecurity.from_key_dir(keydir, "sim", agents), access_control=acl)

    def open_seed(endpoint: str, mode: str = "peer", **_kw):
        cfg = field_config(ZenohConfig(mode=mode, listen_endpoints=(endpoint,), connect_endpoints=()), sec)
        return SeedSession(endpoint=endpoint, mode=mode, session=open_session(cfg))

    return open_seed


def run_secured(n_peers: int, duration_s: float, rate_hz: float, n_samples: int, port: int, acl: bool = True) -> dict:
    import comms.session as session
    from comms.security import init_keys

    with tempfile.TemporaryDirectory(prefix="d2oc-keys-") as keydir:
        agents = f"1-{n_peers}"
        init_keys(keydir, tuple(range(1, n_peers + 1)))
        real_peer, real_seed = bcomms.peer_main, session.open_seed
        bcomms.peer_main = functools.partial(secured_peer_main, keydir, agents, acl)
        session.open_seed = _tls_seed(keydir, agents, acl)
        try:
            return bcomms.run_swarm(n_peers, duration_s, rate_hz, n_samples, port)
        finally:
            bcomms.peer_main, session.open_seed = real_peer, real_seed


def signing_times(repeats: int = 15, number: int = 20000) -> dict[str, float]:
    import time

    from comms.dialect import load_mavlink
    from comms.security import SignatureVerifier, setup_signing

    m = load_mavlink()
    key = bytes(range(32))
    msg = m.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x0DC7, 0, 0, 0, 1.0, 2.0, 0, 0, 0, 0, 0, 0)
    plain = m.MAVLink(None, srcSystem=1, srcComponent=191)
    signed = m.MAVLink(None, srcSystem=1, srcComponent=191)
    setup_signing(signed, key, 1, time.time())
    runs: dict[str, list[float]] = {"pack unsigned": [], "pack signed": []}
    diffs = []
    for _ in range(repeats):  # interleaved, so a busy neighbour slows both alike
        a = timeit.timeit(lambda: msg.pack(plain), number=number) / number * 1e6
        b = timeit.timeit(lambda: msg.pack(signed), number=number) / number * 1e6
        runs["pack unsigned"].append(a)
        runs["pack signed"].append(b)
        diffs.append(b - a)
    out = {k: statistics.median(v) for k, v in runs.items()}
    out["signing overhead"] = statistics.median(diffs)
    frames = [msg.pack(signed) for _ in range(number)]
    now = time.time()
    runs = []
    for _ in range(repeats):
        v = SignatureVerifier(key)
        t0 = time.perf_counter()
        for f in frames:
            v.verify(f, now)
        runs.append((time.perf_counter() - t0) / number * 1e6)
        assert v.counts.get("signed_ok") == number
    out["verify signed"] = statistics.median(runs)
    return out


def kernel_block_times(repeats: int = 15, number: int = 50) -> dict[str, float]:
    """Field mode's kernel-block signatures (comms.security.blocksign), ms, median of ``repeats``:
    signing our own block, verifying one, and, in the same run, encoding one kernel message of
    five such blocks (an agent's own and four relayed, each sent once per second)."""
    import dataclasses

    import numpy as np

    from comms.schema import KernelStatsMsg, encode_kernel_stats
    from comms.security.blocksign import BlockSigning
    from comms.security.keygen import init_keys
    from onboard.core.fusion import make_block
    from onboard.core.kernel import KernelConfig, empty_stats, fold, grid_for, ll_intercept
    from onboard.kernel_policy import block_to_msg

    kc = KernelConfig()
    g = grid_for((0.0, 200.0, 0.0, 200.0), kc.cell_m)
    rng = np.random.default_rng(0)
    st = empty_stats(g)
    fold(st, g, kc, rng.uniform(0, 200, (3000, 2)), rng.normal(1.0, 0.5, 3000))  # about 600 s of one agent
    with tempfile.TemporaryDirectory() as d:
        init_keys(d, (1, 2, 3, 4, 5), vehicles=False)
        signers = [BlockSigning.from_key_dir(d, "bench", f"agent{i}", "1-5") for i in range(1, 6)]
    blocks = []
    for i, sg in enumerate(signers, start=1):
        b = make_block(i, 7, 60.0, st, rng.uniform(0, 1e-4, g.n_cells), ll_intercept(st, kc))
        blocks.append(dataclasses.replace(b, sig=sg.sign(g.nx, g.ny, b)))
    msg = KernelStatsMsg(1, 1, 60.0, (100.0, 100.0), g.nx, g.ny, tuple(block_to_msg(b) for b in blocks))
    own, other = signers[0], blocks[1]
    runs: dict[str, list[float]] = {"sign own block": [], "verify one block": [], "encode a 5-block message": []}
    for _ in range(repeats):  # interleaved, so a busy neighbour slows all alike
        runs["sign own block"].append(timeit.timeit(lambda: own.sign(g.nx, g.ny, blocks[0]), number=number) / number * 1e3)
        runs["verify one block"].append(timeit.timeit(lambda: own.verify(g.nx, g.ny, other), number=number) / number * 1e3)
        runs["encode a 5-block message"].append(timeit.timeit(lambda: encode_kernel_stats(msg), number=number)
                                                / number * 1e3)
    out = {k: statistics.median(v) for k, v in runs.items()}
    out["cells per block"] = float(len(blocks[0].idx))
    return out


def _row(label: str, r: dict) -> str:
    return (f"{label:22s} peers {r['peers']} reported {r['reported']} meshed {r['meshed_min']} sent {r['sent']} "
            f"delivered {r['delivered']:.4f} p50 {r['p50_ms']:.2f} ms p99 {r['p99_ms']:.2f} ms "
            f"max {r['max_ms']:.1f} ms cpu {r['cpu_mean'] * 100:.0f}% drops {r['drops']} queue_drops {r['queue_drops']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks security", description=__doc__.splitlines()[0])
    ap.add_argument("--peers", type=int, default=5, help="agent processes (default 5)")
    ap.add_argument("--duration-s", type=float, default=20.0, help="publishing time per run (default 20)")
    ap.add_argument("--rate-hz", type=float, default=5.0, help="sample sets per second per agent (default 5)")
    ap.add_argument("--samples", type=int, default=300, help="samples per set (default 300)")
    ap.add_argument("--port", type=listen_port_arg, default=17760, help="seed port; peers use the next ports (default 17760)")
    ap.add_argument("--no-acl", action="store_true", help="mTLS without the access-control rules")
    ap.add_argument("--plain", action="store_true", help="also run the plain-TCP exchange for comparison")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--signing-only", action="store_true", help="only time MAVLink signing")
    g.add_argument("--no-signing", action="store_true", help="skip the signing timing")
    args = ap.parse_args(argv)
    if args.peers < 2 or args.duration_s <= 0 or args.rate_hz <= 0 or args.samples < 1:
        print("python -m benchmarks security: error: need peers >= 2, duration, rate and samples > 0", file=sys.stderr)
        return 2
    if not args.no_signing:
        print("MAVLink 2 signing (us per message, median of 15):")
        for k, v in signing_times().items():
            print(f"  {k:18s} {v:7.2f} us")
        k = kernel_block_times()
        print(f"kernel-block signatures (ms, median of 15; blocks of {k['cells per block']:.0f} cells):")
        for name in ("sign own block", "verify one block", "encode a 5-block message"):
            print(f"  {name:26s} {k[name]:7.3f} ms")
        print(f"  one message's signatures (1 sign + 4 verifies) / encoding it: "
              f"{(k['sign own block'] + 4 * k['verify one block']) / k['encode a 5-block message']:.1f}x (same run)")
    if args.signing_only:
        return 0
    label = "mTLS" if args.no_acl else "mTLS + CN ACL"
    r = run_secured(args.peers, args.duration_s, args.rate_hz, args.samples, args.port, acl=not args.no_acl)
    print(_row(label, r))
    if args.plain:
        print(_row("plain tcp", bcomms.run_swarm(args.peers, args.duration_s, args.rate_hz, args.samples,
                                                 args.port + 20)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
