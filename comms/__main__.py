"""Command line: ``python -m comms listen`` (traffic monitor) and ``python -m comms seed``.

    python -m comms listen [--connect ENDPOINT ...] [--swarm NAME] [--summary-s 5] [--quiet]
    python -m comms seed [--listen tcp/127.0.0.1:7447] [--mode peer|router] [--multicast]
                         [--field --keys-dir DIR --field-agents 1-5]   (tls/ + CN access control)
    python -m comms keys init --out DIR --agents 1-5   (field-mode key material, docs/SECURITY.md)
    python -m comms sign-proxy --key FILE [--vehicle-listen H:P --vehicle H:P --app H:P]
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from .errors import CommsError
from .listen import run_listener
from .schema import DecodeLimits
from .security import FieldSecurity, SecurityError
from .security.cli import add_field_args, add_keys_parser, run_keys
from .security.proxy import add_proxy_parser, run_proxy
from .session import ZenohTransport, add_zenoh_args, config_from_args, open_seed

DEFAULT_SEED = "tcp/127.0.0.1:7447"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m comms", description="d2oc swarm comms tools (Zenoh)")
    sub = p.add_subparsers(dest="cmd", required=True)

    li = sub.add_parser("listen", help="print every payload of a swarm and periodic summaries")
    add_zenoh_args(li, prefix="")
    li.add_argument("--summary-s", type=float, default=5.0, help="seconds between summaries (default 5)")
    li.add_argument("--quiet", action="store_true", help="summaries and presence only")
    li.add_argument("--key-expr", default=None, help="subscribe to this key expression instead of d2oc/<swarm>/**")
    li.add_argument("--extent", type=float, nargs=4, default=(0.0, 200.0, 0.0, 200.0),
                    metavar=("XMIN", "XMAX", "YMIN", "YMAX"), help="domain used to validate positions (m)")
    li.add_argument("--margin-m", type=float, default=50.0, help="slack around the domain (m, default 50)")
    li.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds")

    se = sub.add_parser("seed", help="open the seed zenoh peer/router the swarm connects to")
    se.add_argument("--listen", default=DEFAULT_SEED, metavar="ENDPOINT", help=f"default {DEFAULT_SEED}")
    se.add_argument("--mode", default="peer", choices=("peer", "router"), help="zenoh mode (default peer)")
    se.add_argument("--multicast", action="store_true", help="enable multicast scouting (field LAN)")
    se.add_argument("--lease-ms", type=int, default=2000, help="link lease (ms, default 2000)")
    se.add_argument("--duration-s", type=float, default=None, help="stop after this many seconds")
    add_field_args(se)
    add_keys_parser(sub)
    add_proxy_parser(sub)
    p.add_argument("-v", "--verbose", action="store_true", help="log comms internals to stderr")
    return p


def _stop_event(duration_s: float | None) -> threading.Event:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if duration_s is not None:
        t = threading.Timer(duration_s, stop.set)
        t.daemon = True
        t.start()
    return stop


def _listen(args) -> int:
    cfg = config_from_args(args, prefix="")
    if not args.summary_s > 0:
        raise CommsError(f"--summary-s must be > 0, got {args.summary_s}")
    limits = DecodeLimits(extent_m=tuple(args.extent), margin_m=args.margin_m)
    stop = _stop_event(args.duration_s)
    with ZenohTransport(cfg, name="listen") as tr:
        if not tr.is_open:
            print("python -m comms listen: warning: zenoh session not open yet (listen endpoint busy?); "
                  "retrying in the background", file=sys.stderr, flush=True)
        run_listener(tr, cfg.keys, limits, sys.stdout, args.summary_s, stop, quiet=args.quiet,
                     key_expr=args.key_expr)
    return 0


def _seed(args) -> int:
    security = None
    if args.field_profile:
        if not args.keys_dir:
            raise SecurityError("--field needs --keys-dir DIR (from `python -m comms keys init`)")
        security = FieldSecurity.from_key_dir(args.keys_dir, "sim", args.field_agents)
    stop = _stop_event(args.duration_s)
    with open_seed(args.listen, mode=args.mode, multicast_scouting=args.multicast, link_lease_ms=args.lease_ms,
                   security=security):
        listen = args.listen.replace("tcp/", "tls/", 1) if security is not None else args.listen
        print(f"seed listening on {listen} (mode {args.mode}, multicast "
              f"{'on' if args.multicast else 'off'}); Ctrl-C to stop", flush=True)
        stop.wait()
    print("seed closed", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.ERROR, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        if args.cmd == "keys":
            return run_keys(args)
        if args.cmd == "sign-proxy":
            return run_proxy(args)
        return _listen(args) if args.cmd == "listen" else _seed(args)
    except (CommsError, ValueError, OSError) as exc:
        print(f"python -m comms {args.cmd}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
