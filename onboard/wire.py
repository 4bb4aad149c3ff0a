"""Adapter between the core's SampleSet and the wire's SampleSetMsg, and the peer exchange that
both harnesses use for Stage C: publish own set, receive gated peer sets, hand them to the core.

The range gate itself is ``comms.RangeGate`` (the sender's tagged position vs. our own), so the
in-process harness (over ``comms.MemoryBus``) and the networked agent (over Zenoh) run the same
gate, decoder and replay checks.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np

from comms import DecodeLimits, Inbox, Keys, RangeGate, SampleSetMsg, Transport, encode_sample_set

from .core import D2ocConfig, SampleSet

__all__ = ["to_msg", "from_msg", "PeerSet", "PeerExchange"]

log = logging.getLogger(__name__)


def to_msg(s: SampleSet, sysid: int, seq: int, t_s: float, pos_m) -> SampleSetMsg:
    return SampleSetMsg(
        sender_sysid=int(sysid), seq=int(seq), sim_time_s=float(t_s),
        sender_pos_m=(float(pos_m[0]), float(pos_m[1])),
        positions_m=np.ascontiguousarray(s.pos_m, dtype=np.float64),
        mu=s.mu.astype(np.float64), var=s.var.astype(np.float64),
        sigma_v=s.sigma_v.astype(np.float64), n_obs=s.n_obs.astype(np.uint32),
        last_visit_s=s.last_visit_s.astype(np.float64),
        provenance=s.provenance.astype(np.uint16), map_weights=s.map_w.astype(np.float64),
        consumed=np.ascontiguousarray(s.consumed, dtype=np.float64))


def from_msg(m: SampleSetMsg, cfg: D2ocConfig) -> SampleSet:
    """A received set as a core SampleSet for Stage C (ledger columns padded/cut to this team's
    size). Its derived fields (areas, ledger) are left empty: ``merge`` derives the merged set,
    and deriving every received set first would cost a support-area rebuild each."""
    n = m.n_samples
    a = cfg.n_agents
    consumed = np.zeros((n, a))
    k = min(a, m.consumed.shape[1]) if m.consumed.ndim == 2 else 0
    if k:
        consumed[:, :k] = m.consumed[:, :k]
    s = SampleSet(pos_m=np.array(m.positions_m, float), mu=np.array(m.mu, float),
                  var=np.array(m.var, float), n_obs=m.n_obs.astype(np.int64),
                  sigma_v=np.array(m.sigma_v, float), last_visit_s=np.array(m.last_visit_s, float),
                  provenance=m.provenance.astype(np.int64), consumed=consumed,
                  area_m2=np.zeros(n), map_w=np.array(m.map_weights, float), ledger=np.zeros(n))
    return s


@dataclass(frozen=True)
class PeerSet:
    """A peer's sample set as taken for Stage C, with what its header said."""

    samples: SampleSet
    sender: int
    """The peer's sysid."""
    t_s: float
    """The peer's vehicle time when it published."""
    pos_m: tuple[float, float]
    """The position the peer tagged the set with."""
    distance_m: float | None
    """Its distance from us when taken (None when taken without a position)."""


class PeerExchange:
    """Publishes this agent's sample set and keeps the latest gated set of each peer.

    ``publish`` encodes and puts (the transport never blocks); ``take_fresh`` returns the sets
    received since the last call, newest per peer, as core SampleSets (in ``PeerSet``). Bad payloads are dropped and
    counted by the Inbox, never raised.
    """

    def __init__(self, transport: Transport, sysid: int, cfg: D2ocConfig, keys: Keys,
                 own_pos_fn: Callable[[], np.ndarray | None], limits: DecodeLimits | None = None):
        self.sysid = sysid
        self.cfg = cfg
        self.keys = keys
        self.limits = limits or DecodeLimits(extent_m=cfg.domain_m, max_agents=max(64, cfg.n_agents))
        self.gate = RangeGate(transport, own_pos_fn, cfg.comm_radius_m)
        self.inbox = Inbox(self.limits, keys)
        self._transport = transport
        self._fresh: dict[int, SampleSetMsg] = {}
        self._lock = threading.Lock()
        self.seq = 0
        self.received = 0
        self.out_of_range = 0
        """Sets that passed the gate on arrival but were out of range when taken."""
        self._peer_pos: dict[int, tuple[float, np.ndarray]] = {}
        self._sub = self.gate.subscribe(keys.all_samples(), self._on_payload)

    def _on_payload(self, key: str, payload: bytes) -> None:
        msg = self.inbox.receive(key, payload)
        if not isinstance(msg, SampleSetMsg) or msg.sender_sysid == self.sysid:
            return
        with self._lock:
            self._fresh[msg.sender_sysid] = msg
            self.received += 1
            self._peer_pos[msg.sender_sysid] = (float(msg.sim_time_s), np.array(msg.sender_pos_m, float))

    def known_peer_positions(self) -> dict[int, np.ndarray]:
        """Last tagged position of every peer heard through the gate (all a decentralized agent
        knows about its neighbours)."""
        with self._lock:
            return {k: v[1].copy() for k, v in self._peer_pos.items()}

    def publish(self, s: SampleSet, t_s: float, pos_m) -> None:
        self.seq += 1
        payload = encode_sample_set(to_msg(s, self.sysid, self.seq, t_s, pos_m), validate=False)
        self._transport.put(self.keys.samples(self.sysid), payload)

    def take_fresh(self, own_pos_m=None) -> list[PeerSet]:
        """The sets received since the last call, newest per peer. With ``own_pos_m`` each is
        judged again by the gate's rule (``RangeGate.in_range``) against where we are now: a set
        that was in range when it arrived may have gone stale since (counted in
        ``out_of_range``). The in-process harness and the networked agent both merge only these."""
        with self._lock:
            msgs, self._fresh = list(self._fresh.values()), {}
        out = []
        for m in msgs:
            if own_pos_m is not None and not self.gate.in_range(m.sender_pos_m, own_pos_m):
                self.out_of_range += 1
                continue
            try:
                s = from_msg(m, self.cfg)
            except Exception:  # a validated message that still cannot be used: count, never raise
                log.exception("agent %d: unusable sample set from %d", self.sysid, m.sender_sysid)
                continue
            d = None if own_pos_m is None else self.gate.distance_m(m.sender_pos_m, own_pos_m)
            out.append(PeerSet(s, int(m.sender_sysid), float(m.sim_time_s),
                               (float(m.sender_pos_m[0]), float(m.sender_pos_m[1])), d))
        return out

    def close(self) -> None:
        self._sub.close()
