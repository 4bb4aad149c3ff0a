"""Zenoh field profile: mutual TLS plus access control keyed on the certificate common name.

``FieldSecurity`` holds the paths of one node's TLS material and the swarm's agent sysids;
``ZenohConfig(security=FieldSecurity(...))`` then emits ``tls/`` listen/connect settings with
client authentication required and an ``access_control`` block with default deny:

- ingress, from any node whose CN is known (gcs, sim, agent<i>, vehicle<i>): subscriber and
  liveliness declarations, liveliness queries and queries under ``d2oc/<swarm>/**``;
- ingress put/delete, queryable and reply (the late-joiner cache of zenoh's advanced publisher)
  only on the sender's own keys: ``agent<i>`` on ``agent/<i>/samples|status|kernel`` (and their
  ``/**`` cache sub-keys), ``gcs`` on ``agent/*/cmd``, ``sim`` on ``sim/**``;
- egress: everything (a node only sends what it means to; the receivers' ingress rules judge).

A peer whose certificate is not signed by our CA (or that has none, or speaks plain TCP) never
gets a session; a peer with an unknown CN gets a session but no message passes the default deny.

``check_field_profile(config)`` refuses an open configuration with a FieldProfileError naming the
setting (plain tcp endpoints, no certificates, multicast on, default-allow rules, wildcard
listeners without TLS).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Mapping

from .errors import FieldProfileError
from .keygen import KeyLayout, parse_sysids

__all__ = ["FieldSecurity", "access_control_dict", "check_field_profile", "field_config", "tls_dict"]

_ALL_MSGS = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
             "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
_READ_MSGS = ["declare_subscriber", "query", "liveliness_token", "liveliness_query",
              "declare_liveliness_subscriber"]
_OWN_MSGS = ["put", "delete", "declare_queryable", "reply"]
AGENT_TOPICS = ("samples", "status", "kernel")
"""The topics an agent publishes on its own keys (``comms.keys``: sample sets, status, kernel statistics)."""


@dataclass(frozen=True)
class FieldSecurity:
    """One node's TLS material and the access-control roster of its swarm."""

    root_ca_path: str = ""  # PEM of the swarm CA (every peer's certificate must chain to it)
    cert_path: str = ""  # PEM certificate of this node (CN gcs / agent<i> / sim ...)
    key_path: str = ""  # PEM private key of this node (mode 0600)
    agent_sysids: tuple[int, ...] = ()  # agents allowed in the swarm (each gets CN agent<i>)
    access_control: bool = True  # emit CN-keyed rules with default deny (False only for tests/benchmarks)
    default_permission: str = "deny"  # zenoh ACL default; the field profile requires "deny"
    verify_name_on_connect: bool = False  # also check the peer's SAN against the dialled host name
    extra_cns: tuple[str, ...] = ()  # more CNs allowed to read (e.g. a recorder); they may put nothing

    def __post_init__(self) -> None:
        object.__setattr__(self, "agent_sysids", tuple(int(s) for s in self.agent_sysids))
        object.__setattr__(self, "extra_cns", tuple(self.extra_cns))
        if self.default_permission not in ("deny", "allow"):
            raise FieldProfileError(f"default_permission {self.default_permission!r} not 'deny' or 'allow'")
        for s in self.agent_sysids:
            if not 1 <= s <= 254:
                raise FieldProfileError(f"agent sysid {s} not in 1..254")

    @classmethod
    def from_key_dir(cls, key_dir: str | os.PathLike, node_cn: str, agents: str | tuple[int, ...],
                     **kw: Any) -> "FieldSecurity":
        """The profile for node ``node_cn`` from a directory written by ``python -m comms keys init``."""
        lay = KeyLayout(Path(key_dir))
        sysids = parse_sysids(agents) if isinstance(agents, str) else tuple(agents)
        return cls(root_ca_path=str(lay.ca_cert), cert_path=str(lay.cert(node_cn)),
                   key_path=str(lay.key(node_cn)), agent_sysids=sysids, **kw)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "FieldSecurity":
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise FieldProfileError(f"unknown security config keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def tls_dict(sec: FieldSecurity) -> dict[str, Any]:
    """``transport/link/tls`` for mutual TLS (the same cert serves listening and connecting)."""
    return {
        "root_ca_certificate": sec.root_ca_path,
        "listen_private_key": sec.key_path,
        "listen_certificate": sec.cert_path,
        "enable_mtls": True,
        "connect_private_key": sec.key_path,
        "connect_certificate": sec.cert_path,
        "verify_name_on_connect": bool(sec.verify_name_on_connect),
    }


def access_control_dict(sec: FieldSecurity, swarm: str) -> dict[str, Any]:
    """The CN-keyed zenoh ``access_control`` block (see the module docstring)."""
    p = f"d2oc/{swarm}"
    agents = [f"agent{i}" for i in sec.agent_sysids]
    vehicles = [f"vehicle{i}" for i in sec.agent_sysids]
    everyone = ["gcs", "sim"] + agents + vehicles + list(sec.extra_cns)
    rules: list[dict[str, Any]] = [
        {"id": "egress_all", "messages": list(_ALL_MSGS), "flows": ["egress"], "permission": "allow",
         "key_exprs": ["**", "**/@adv/**"]},
        {"id": "read_all", "messages": list(_READ_MSGS), "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{p}/**", f"{p}/**/@adv/**"]},
        {"id": "gcs_cmd", "messages": list(_OWN_MSGS), "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{p}/agent/*/cmd", f"{p}/agent/*/cmd/**", f"{p}/agent/*/cmd/@adv/**"]},
        {"id": "sim_side", "messages": list(_OWN_MSGS), "flows": ["ingress"], "permission": "allow",
         "key_exprs": [f"{p}/sim/**", f"{p}/sim/**/@adv/**"]},
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "egress_any", "cert_common_names": everyone},
        {"id": "known", "cert_common_names": everyone},
        {"id": "gcs", "cert_common_names": ["gcs"]},
        {"id": "sim", "cert_common_names": ["sim"]},
    ]
    policies: list[dict[str, Any]] = [
        {"id": "p_egress", "rules": ["egress_all"], "subjects": ["egress_any"]},
        {"id": "p_read", "rules": ["read_all"], "subjects": ["known"]},
        {"id": "p_gcs", "rules": ["gcs_cmd"], "subjects": ["gcs"]},
        {"id": "p_sim", "rules": ["sim_side"], "subjects": ["sim"]},
    ]
    for i in sec.agent_sysids:
        keys = []
        for topic in AGENT_TOPICS:
            keys += [f"{p}/agent/{i}/{topic}", f"{p}/agent/{i}/{topic}/**", f"{p}/agent/{i}/{topic}/@adv/**"]
        rules.append({"id": f"own{i}", "messages": list(_OWN_MSGS), "flows": ["ingress"],
                      "permission": "allow", "key_exprs": keys})
        subjects.append({"id": f"agent{i}", "cert_common_names": [f"agent{i}"]})
        policies.append({"id": f"p_agent{i}", "rules": [f"own{i}"], "subjects": [f"agent{i}"]})
    return {"enabled": True, "default_permission": sec.default_permission, "rules": rules,
            "subjects": subjects, "policies": policies}


def field_config(base, security: FieldSecurity):
    """``base`` (a ZenohConfig) with ``tcp/`` endpoints turned into ``tls/`` and ``security`` set."""
    def tls(ep: str) -> str:
        return "tls/" + ep[4:] if ep.startswith("tcp/") else ep

    return replace(base, security=security,
                               listen_endpoints=tuple(tls(e) for e in base.listen_endpoints),
                               connect_endpoints=tuple(tls(e) for e in base.connect_endpoints))


_WILDCARD = re.compile(r"^[a-z\-]+/(0\.0\.0\.0|\[::\]|::)(:|$)")


def check_field_profile(config, check_files: bool = True) -> None:
    """Raise FieldProfileError naming the first setting that makes ``config`` open, else return.

    ``config`` is a ZenohConfig. Open = any non-``tls/`` endpoint, no certificate material (or
    unreadable / world-readable key files), multicast scouting on, access control off or
    default-allow, a wildcard listener without TLS.
    """
    sec = getattr(config, "security", None)
    for name in ("listen_endpoints", "connect_endpoints"):
        for ep in getattr(config, name):
            if _WILDCARD.match(ep) and not ep.startswith("tls/"):
                raise FieldProfileError(f"{name}: {ep} listens on every interface without TLS")
            if not ep.startswith("tls/"):
                raise FieldProfileError(f"{name}: {ep} is not a tls/ endpoint (plain links are open to anyone on the network)")
    if config.multicast_scouting:
        raise FieldProfileError("multicast_scouting is on: field mode meets peers through listed tls/ endpoints only")
    if sec is None:
        raise FieldProfileError("security: no certificates configured (need root CA, node certificate and key)")
    for label, path in (("root_ca_path", sec.root_ca_path), ("cert_path", sec.cert_path), ("key_path", sec.key_path)):
        if not path:
            raise FieldProfileError(f"security.{label} is empty")
        if check_files:
            try:
                st = os.stat(path)
            except OSError as exc:
                raise FieldProfileError(f"security.{label}: cannot read {path} ({exc.strerror})") from exc
            if label == "key_path" and st.st_mode & 0o077:
                raise FieldProfileError(f"security.key_path: {path} has mode {st.st_mode & 0o777:o}; chmod 600 it")
    if not sec.access_control:
        raise FieldProfileError("security.access_control is off: every certified peer could put on any key")
    if sec.default_permission != "deny":
        raise FieldProfileError(f"security.default_permission is {sec.default_permission!r}; field mode needs 'deny'")
    if not sec.agent_sysids:
        raise FieldProfileError("security.agent_sysids is empty: no agent could publish")
