"""CLI pieces: ``python -m comms keys init`` and the ``--field`` flags other programs share.

    python -m comms keys init --out DIR --agents 1-5 [--days 365] [--force] [--host IP ...]

Programs add ``add_field_args(parser)`` (``--field``/``--field-profile``, ``--keys-dir``, ``--field-agents``) and call
``field_zenoh_config(args, base_config, node_cn)``: without ``--field`` it returns ``base_config``
unchanged; with it, the tls/ + access-control profile, checked by ``check_field_profile`` (a
FieldProfileError names the open setting).
"""

from __future__ import annotations

import argparse
import sys

from .errors import SecurityError
from .field import FieldSecurity, check_field_profile, field_config
from .keygen import init_keys, node_names, parse_sysids

__all__ = ["add_field_args", "add_keys_parser", "field_zenoh_config", "run_keys"]


def add_keys_parser(sub) -> None:
    k = sub.add_parser("keys", help="field-mode key material (MAVLink signing key, CA, node certificates)")
    ks = k.add_subparsers(dest="keys_cmd", required=True)
    i = ks.add_parser("init", help="write a signing key, a CA and one certificate per node")
    i.add_argument("--out", required=True, metavar="DIR", help="key directory to create (mode 0700)")
    i.add_argument("--agents", required=True, metavar="RANGE", help="agent sysids, e.g. 1-5 or 1,3,7-9")
    i.add_argument("--days", type=int, default=365, help="certificate validity in days (default 365)")
    i.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                   help="extra SAN for every certificate (repeatable; localhost and 127.0.0.1 always)")
    i.add_argument("--no-vehicles", action="store_true", help="skip the vehicle<i> certificates")
    i.add_argument("--force", action="store_true", help="replace an existing key set")


def run_keys(args) -> int:
    sysids = parse_sysids(args.agents)
    lay = init_keys(args.out, sysids, days=args.days, force=args.force, vehicles=not args.no_vehicles,
                    extra_hosts=tuple(args.host))
    names = node_names(sysids, vehicles=not args.no_vehicles)
    print(f"wrote {lay.signing_key} (32-byte MAVLink signing key, mode 600)")
    print(f"wrote {lay.ca_cert} and {lay.ca_key} (swarm CA; keep ca.key off the vehicles)")
    print(f"wrote certificate + key for {len(names)} nodes: {', '.join(names)}")
    return 0


def add_field_args(parser: argparse.ArgumentParser, flags: tuple[str, ...] = ("--field", "--field-profile")) -> None:
    """``flags`` name the switch (programs whose ``--field`` means something else pass ``("--field-profile",)``)."""
    g = parser.add_argument_group("field mode (docs/SECURITY.md)")
    g.add_argument(*flags, dest="field_profile", action="store_true",
                   help="field profile: tls/ endpoints, mutual TLS, CN-keyed access control; refuses open settings")
    g.add_argument("--keys-dir", default=None, metavar="DIR", help="key directory from `python -m comms keys init`")
    g.add_argument("--field-agents", default="1-5", metavar="RANGE",
                   help="agent sysids allowed to publish (default 1-5)")


def field_zenoh_config(args, base, node_cn: str):
    """``base`` unchanged without the field switch; else the checked field profile for ``node_cn``."""
    if not getattr(args, "field_profile", False):
        return base
    if not getattr(args, "keys_dir", None):
        raise SecurityError("the field profile needs --keys-dir DIR (from `python -m comms keys init`)")
    sec = FieldSecurity.from_key_dir(args.keys_dir, node_cn, getattr(args, "field_agents", "1-5"))
    cfg = field_config(base, sec)
    check_field_profile(cfg)
    return cfg


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m comms")
    add_keys_parser(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(argv)
    try:
        return run_keys(args)
    except (SecurityError, ValueError, OSError) as exc:
        print(f"python -m comms keys: error: {exc}", file=sys.stderr)
        return 2
