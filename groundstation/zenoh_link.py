"""Zenoh ingest: every payload under the swarm prefix and every presence token change.

``ZenohIngest.handle(key, payload, now)`` is the pure part (decode with ``comms.Inbox``, update the
``SwarmState``); live, ``ZenohMonitor`` feeds it from a ``comms.ZenohTransport`` subscription and
records each raw payload; in replay the recorded payloads are fed to the same ``handle``.
Presence changes are recorded as records with key ``@alive:<token key>`` and payload 1 / 0.

Topics taken: ``agent/<i>/status``, ``agent/<i>/samples`` and ``agent/<i>/kernel`` (the kernel
estimator's statistics, joined into ``SwarmState.kernel``). Each goes through the one ``Inbox``
(decode, validation, key/sender match, newer-sequence check): a payload it refuses changes
nothing and is counted (``zenoh_dropped``, and ``kernel_dropped`` for the kernel topic).
"""
from __future__ import annotations

import logging
import time
from typing import Callable

from comms import (AgentStatusMsg, CommandCode, DecodeLimits, Inbox, Keys, OperatorCommandMsg,
                   SampleSetMsg, encode_command)
from comms.schema import KernelStatsMsg

from .state import SwarmState

__all__ = ["ZenohIngest", "ZenohMonitor", "ALIVE_PREFIX", "ACTION_CODES", "TOPICS"]

log = logging.getLogger(__name__)
ALIVE_PREFIX = "@alive:"
TOPICS = ("samples", "status", "kernel")
"""The agents' topics the ground station takes (``cmd`` is its own)."""
ACTION_CODES = {"hold": CommandCode.HOLD, "land": CommandCode.LAND, "rtl": CommandCode.RTL,
                "resume": CommandCode.RESUME, "stop": CommandCode.STOP_MISSION}


class ZenohIngest:
    """Decode and apply one Zenoh payload (or presence change) to the state; never raises."""

    def __init__(self, state: SwarmState, keys: Keys, limits: DecodeLimits) -> None:
        self.state = state
        self.keys = keys
        self.inbox = Inbox(limits, keys)

    def handle(self, key: str, payload: bytes, now_s: float) -> None:
        if key.startswith(ALIVE_PREFIX):
            self.presence(key[len(ALIVE_PREFIX):], payload[:1] == b"\x01", now_s)
            return
        try:
            parsed = self.keys.parse(key)
        except ValueError:
            return
        if parsed.kind != "agent" or parsed.topic not in TOPICS:
            return
        msg = self.inbox.receive(key, payload)
        if msg is None:
            self.state.on_zenoh_drop(parsed.topic)
        elif isinstance(msg, SampleSetMsg):
            self.state.on_samples(msg, now_s)
        elif isinstance(msg, AgentStatusMsg):
            self.state.on_status(msg, now_s)
        elif isinstance(msg, KernelStatsMsg):
            self.state.on_kernel(msg, now_s)

    def presence(self, token_key: str, alive: bool, now_s: float) -> None:
        try:
            parsed = self.keys.parse(token_key)
        except ValueError:
            return
        if parsed.kind != "alive" or parsed.topic != "agent" or parsed.sysid is None:
            return
        if not alive:
            self.inbox.tracker.forget(parsed.sysid)
        self.state.on_presence(parsed.sysid, alive, now_s)


class ZenohMonitor:
    """Live: subscribe to ``d2oc/<swarm>/**`` and to every liveliness token; publish commands."""

    def __init__(self, transport, ingest: ZenohIngest,
                 on_raw: Callable[[str, bytes, float], None] | None = None,
                 clock: Callable[[], float] = time.time, gcs_sysid: int = 255) -> None:
        self.net = transport
        self.ingest = ingest
        self.on_raw = on_raw
        self.clock = clock
        self.gcs_sysid = gcs_sysid
        self._seq = 0
        keys = ingest.keys
        self._subs = [transport.subscribe(keys.everything(), self._on_payload),
                      transport.subscribe_liveliness(keys.all_alive(), self._on_alive, history=True)]
        self._token = transport.declare_token(keys.alive(gcs_sysid, "gcs"))

    def _on_payload(self, key: str, payload: bytes) -> None:
        now = self.clock()
        if self.on_raw is not None:
            self.on_raw(key, payload, now)
        self.ingest.handle(key, payload, now)

    def _on_alive(self, key: str, alive: bool) -> None:
        now = self.clock()
        if self.on_raw is not None:
            self.on_raw(ALIVE_PREFIX + key, b"\x01" if alive else b"\x00", now)
        self.ingest.presence(key, alive, now)

    def send_command(self, action: str, sysid: int = 0) -> None:
        """Publish an OperatorCommandMsg on ``cmd(sysid)`` (0 = broadcast) so agents stop commanding."""
        code = ACTION_CODES[action]
        self._seq += 1
        msg = OperatorCommandMsg(self.gcs_sysid, self._seq, max(0.0, self.ingest.state.sim_time_s),
                                 code, int(sysid), "groundstation")
        self.net.put(self.ingest.keys.cmd(int(sysid)), encode_command(msg))

    def close(self) -> None:
        for s in self._subs:
            try:
                s.close()
            except Exception:
                log.debug("subscription close failed", exc_info=True)
        try:
            self._token.close()
        except Exception:
            log.debug("token close failed", exc_info=True)
