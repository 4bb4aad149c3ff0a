"""Adapter between the core's SampleSet and the wire's SampleSetMsg, and the peer exchange that
both harnesses use for Stage C: publish own set, receive gated peer sets, hand them to the core.

The range gate itself is ``comms.RangeGate`` (the sender's tagged position vs. our own), so the
in-process harness (over ``comms.MemoryBus``) and the networked agent (over Zenoh) run the same
gate, decoder and replay checks.

Lockstep (docs/ONBOARD.md, "Lockstep"): ``PeerExchange.wait_round`` waits, bounded by a wall-clock
grace, until every live team peer's set stamped with the same vehicle time is in; the sets are
then taken in sysid order, so a merge never depends on arrival order. There the range gate judges
a set only when it is taken, against our position at that vehicle time (``gate_on_arrival=False``):
a set that arrives before our own tick of that time would otherwise be judged against where we
were one period earlier.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from comms import DecodeLimits, Inbox, Keys, RangeGate, SampleSetMsg, Transport, encode_sample_set

from .core import D2ocConfig, SampleSet

__all__ = ["to_msg", "from_msg", "PeerSet", "PeerExchange", "wait_heard"]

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
    received since the last call, newest per peer, in sysid order, as core SampleSets (in
    ``PeerSet``). Bad payloads are dropped and counted by the Inbox, never raised.

    ``gate_on_arrival=False`` (lockstep): every set is kept on arrival and judged by the gate only
    in ``take_fresh``. ``lost_fn(sender, t_s) -> bool`` (lockstep's emulated loss): a received set
    for which it says True is dropped (counted in ``lost``) but still counts as heard for
    ``wait_round``: the peer is alive, its set was lost on the way.
    """

    def __init__(self, transport: Transport, sysid: int, cfg: D2ocConfig, keys: Keys,
                 own_pos_fn: Callable[[], np.ndarray | None], limits: DecodeLimits | None = None,
                 gate_on_arrival: bool = True, lost_fn: Callable[[int, float], bool] | None = None):
        self.sysid = sysid
        self.cfg = cfg
        self.keys = keys
        self.limits = limits or DecodeLimits(extent_m=cfg.domain_m, max_agents=max(64, cfg.n_agents))
        self.gate = RangeGate(transport, own_pos_fn, cfg.comm_radius_m)
        self.inbox = Inbox(self.limits, keys)
        self._transport = transport
        self.gate_on_arrival = gate_on_arrival
        self._fresh: dict[int, SampleSetMsg] = {}
        self._lock = threading.Condition()
        self.seq = 0
        self.received = 0
        self.out_of_range = 0
        """Sets that passed the gate on arrival but were out of range when taken."""
        self.lost = 0
        """Sets dropped by ``lost_fn`` (emulated loss in lockstep)."""
        self._lost_fn = lost_fn
        self._peer_pos: dict[int, tuple[float, np.ndarray]] = {}
        self._heard_t: dict[int, float] = {}
        """Stamp of the newest set heard from each peer (kept or lost)."""
        self.waits = {"rounds": 0, "complete": 0, "timed_out": 0, "peers_missed": 0, "wall_s": 0.0}
        """``wait_round`` counters: rounds waited, rounds every live peer made, rounds that ended
        by the grace, peers that missed a round (then not waited for again), wall time waited."""
        self.missed: dict[int, float] = {}
        """Peers not waited for (sysid -> stamp of the round they missed)."""
        self._sub = self.subscribe(keys.all_samples(), self._on_payload)

    def subscribe(self, key_expr: str, handler):
        """Subscribe to peers' payloads the way this exchange takes its own: through the range gate
        on arrival, or (``gate_on_arrival=False``, lockstep) straight from the transport, judged
        only when taken. Other exchanged messages (the kernel policy's) follow the same rule."""
        return (self.gate if self.gate_on_arrival else self._transport).subscribe(key_expr, handler)

    def _on_payload(self, key: str, payload: bytes) -> None:
        msg = self.inbox.receive(key, payload)
        if not isinstance(msg, SampleSetMsg) or msg.sender_sysid == self.sysid:
            return
        self.heard(int(msg.sender_sysid), float(msg.sim_time_s), msg.sender_pos_m,
                   lambda: self._fresh.__setitem__(int(msg.sender_sysid), msg))

    def heard(self, sender: int, t_s: float, pos_m, keep: Callable[[], None]) -> bool:
        """A peer's exchange message stamped ``t_s``, tagged with ``pos_m``, was heard: a sample
        set, or the message of a policy that exchanges its own (``Policy.shares_sample_sets``
        False: the kernel statistics). Recorded for ``wait_round``; the emulated loss
        (``lost_fn``) drops it the same way whatever its topic. ``keep`` (store the message) runs
        under the exchange's lock before any waiter wakes, so a round never counts as complete
        before its messages are in. Returns whether it was kept."""
        lost = self._lost_fn is not None and self._lost_fn(sender, t_s)
        with self._lock:
            self._heard_t[sender] = max(t_s, self._heard_t.get(sender, -math.inf))
            if lost:
                self.lost += 1
            else:
                keep()
                self.received += 1
                self._peer_pos[sender] = (t_s, np.array(pos_m, float))
            self._lock.notify_all()
        return not lost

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
            msgs, self._fresh = [self._fresh[k] for k in sorted(self._fresh)], {}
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

    # ------------------------------------------------------------------ lockstep
    def wait_round(self, t_s: float, peers: list[int], grace_s: float, period_s: float,
                   clock: Callable[[], float] = time.monotonic) -> list[int]:
        """Wait until every live peer of ``peers`` has a set stamped ``t_s`` heard, or ``grace_s``
        of ``clock`` (wall) time has passed; returns the peers that missed the round.

        A peer that misses a round is not waited for again until a set from it is heard stamped
        on our exchange grid (``t_s`` + a whole number of ``period_s``), e.g. after a fault that
        shifted its steps: a peer off our grid would cost a grace every round. ``grace_s`` 0
        (the in-memory harness, where every set is in before anyone acts) never waits."""
        with self._lock:
            for p, t_missed in list(self.missed.items()):
                heard = self._heard_t.get(p, -math.inf)
                if heard > t_missed and _on_grid(heard, t_s, period_s):
                    del self.missed[p]
            live = [p for p in peers if p != self.sysid and p not in self.missed]
            if not live:
                return []
            self.waits["rounds"] += 1
            w0 = clock()
            missing = wait_heard(self._lock, self._heard_t, live, t_s, grace_s, clock)
            self.waits["wall_s"] += clock() - w0
            if missing:
                self.waits["timed_out"] += 1
                self.waits["peers_missed"] += len(missing)
                for p in missing:
                    self.missed[p] = t_s
            else:
                self.waits["complete"] += 1
            return missing

    def close(self) -> None:
        self._sub.close()


def wait_heard(cond: threading.Condition, heard_t: dict[int, float], peers: list[int], t_s: float,
               grace_s: float, clock: Callable[[], float]) -> list[int]:
    """With ``cond`` held: wait until ``heard_t`` (sender -> newest stamp heard, updated under
    ``cond`` with a notify) holds ``t_s`` for every one of ``peers``, or ``grace_s`` of ``clock``
    has passed; returns the peers still missing (``PeerExchange.wait_round``'s wait)."""
    w0 = clock()
    while True:
        missing = [p for p in peers if heard_t.get(p, -math.inf) < t_s - 1e-6]
        left = grace_s - (clock() - w0)
        if not missing or left <= 0:
            return missing
        cond.wait(min(left, 0.05))


def _on_grid(t_s: float, t0_s: float, period_s: float) -> bool:
    """``t_s`` = ``t0_s`` + a whole number of ``period_s`` (within 1 ms)."""
    if period_s <= 0:
        return True
    k = (t_s - t0_s) / period_s
    return abs(k - round(k)) * period_s < 1e-3
