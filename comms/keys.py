"""Zenoh key expressions of one swarm: ``d2oc/<swarm>/...``.

Layout (sysid is the MAVLink system id of the vehicle the agent flies, 1..65535):

    d2oc/<swarm>/agent/<sysid>/samples    sample sets (SampleSetMsg), Stage C exchange
    d2oc/<swarm>/agent/<sysid>/kernel     kernel-estimator statistics (KernelStatsMsg)
    d2oc/<swarm>/agent/<sysid>/status     agent status (AgentStatusMsg), for the ground station
    d2oc/<swarm>/agent/<sysid>/cmd        operator commands to one agent (OperatorCommandMsg)
    d2oc/<swarm>/agent/0/cmd              operator commands to every agent (target 0 = all)
    d2oc/<swarm>/alive/<kind>/<sysid>     liveliness tokens, kind in {agent, vehicle, gcs}
    d2oc/<swarm>/sim/<topic>              simulator side channels
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import NamedTuple

from .errors import KeyExprError

__all__ = ["Keys", "ParsedKey", "PRESENCE_KINDS", "ROOT", "key_matches"]

ROOT = "d2oc"
PRESENCE_KINDS = ("agent", "vehicle", "gcs")
_NAME_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
_TOPICS = ("samples", "status", "cmd", "kernel")


class ParsedKey(NamedTuple):
    """A key split into its parts; ``kind`` is 'agent', 'alive' or 'sim'."""

    swarm: str
    kind: str
    sysid: int | None
    topic: str  # samples/status/cmd for agent keys; presence kind for alive keys; topic for sim


def _check_sysid(sysid: int, allow_zero: bool = False) -> int:
    if isinstance(sysid, bool) or not isinstance(sysid, int):
        raise KeyExprError(f"sysid must be an int, got {type(sysid).__name__}")
    low = 0 if allow_zero else 1
    if not low <= sysid <= 65535:
        raise KeyExprError(f"sysid {sysid} out of range {low}..65535")
    return sysid


@dataclass(frozen=True)
class Keys:
    """Key expressions of one swarm namespace."""

    swarm: str = "sim"  # swarm / mission name: letters, digits, '_' and '-' only

    def __post_init__(self) -> None:
        if not isinstance(self.swarm, str) or not _NAME_RE.match(self.swarm):
            raise KeyExprError(f"bad swarm name {self.swarm!r}: use 1-64 of [A-Za-z0-9_-]")

    @property
    def prefix(self) -> str:
        """``d2oc/<swarm>/`` (with the trailing slash)."""
        return f"{ROOT}/{self.swarm}/"

    def samples(self, sysid: int) -> str:
        return f"{self.prefix}agent/{_check_sysid(sysid)}/samples"

    def status(self, sysid: int) -> str:
        return f"{self.prefix}agent/{_check_sysid(sysid)}/status"

    def kernel(self, sysid: int) -> str:
        return f"{self.prefix}agent/{_check_sysid(sysid)}/kernel"

    def cmd(self, sysid: int) -> str:
        """Command key of one agent; ``cmd(0)`` is the broadcast key every agent also subscribes."""
        return f"{self.prefix}agent/{_check_sysid(sysid, allow_zero=True)}/cmd"

    def alive(self, sysid: int, kind: str = "agent") -> str:
        if kind not in PRESENCE_KINDS:
            raise KeyExprError(f"presence kind {kind!r} not one of {PRESENCE_KINDS}")
        return f"{self.prefix}alive/{kind}/{_check_sysid(sysid)}"

    def sim(self, topic: str) -> str:
        if not _NAME_RE.match(topic):
            raise KeyExprError(f"bad sim topic {topic!r}")
        return f"{self.prefix}sim/{topic}"

    # wildcard expressions (subscribe side)
    def all_samples(self) -> str:
        return f"{self.prefix}agent/*/samples"

    def all_kernel(self) -> str:
        return f"{self.prefix}agent/*/kernel"

    def all_status(self) -> str:
        return f"{self.prefix}agent/*/status"

    def all_cmd(self) -> str:
        return f"{self.prefix}agent/*/cmd"

    def all_alive(self, kind: str | None = None) -> str:
        if kind is None:
            return f"{self.prefix}alive/**"
        if kind not in PRESENCE_KINDS:
            raise KeyExprError(f"presence kind {kind!r} not one of {PRESENCE_KINDS}")
        return f"{self.prefix}alive/{kind}/*"

    def everything(self) -> str:
        return f"{self.prefix}**"

    def parse(self, key: str) -> ParsedKey:
        """Split a concrete key of this swarm; raises KeyExprError when it is not one of ours."""
        if not key.startswith(self.prefix):
            raise KeyExprError(f"key {key!r} not under {self.prefix!r}")
        parts = key[len(self.prefix):].split("/")
        try:
            if parts[0] == "agent" and len(parts) == 3 and parts[2] in _TOPICS:
                sysid = int(parts[1])
                _check_sysid(sysid, allow_zero=parts[2] == "cmd")
                return ParsedKey(self.swarm, "agent", sysid, parts[2])
            if parts[0] == "alive" and len(parts) == 3 and parts[1] in PRESENCE_KINDS:
                sysid = int(parts[2])
                _check_sysid(sysid)
                return ParsedKey(self.swarm, "alive", sysid, parts[1])
            if parts[0] == "sim" and len(parts) >= 2:
                return ParsedKey(self.swarm, "sim", None, "/".join(parts[1:]))
        except ValueError as exc:  # int() failure
            raise KeyExprError(f"bad sysid in key {key!r}") from exc
        raise KeyExprError(f"unknown key layout {key!r}")


def key_matches(key_expr: str, key: str) -> bool:
    """Zenoh-style match of a concrete key against an expression with ``*`` and ``**`` chunks.

    ``*`` matches exactly one non-empty chunk, ``**`` matches zero or more chunks. (Partial-chunk
    wildcards such as ``a*b`` are not supported and match literally.)
    """
    return _match(key_expr.split("/"), key.split("/"))


def _match(expr: list[str], key: list[str]) -> bool:
    if not expr:
        return not key
    head = expr[0]
    if head == "**":
        return any(_match(expr[1:], key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    if head == "*" or head == key[0]:
        return _match(expr[1:], key[1:])
    return False
