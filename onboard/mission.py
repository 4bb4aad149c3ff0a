"""One agent's mission: its policy step per Δt, the Stage C exchange, the records.

The one place where an agent's step, exchange and records are wired, for every harness: the
networked agent (``onboard.agent``) calls :meth:`Mission.step` once per Δt of vehicle time; the
in-process harness (``experiments.team``) runs N Missions in lockstep through the three phases
of a step, :meth:`Mission.sense` → :meth:`Mission.share` → :meth:`Mission.act`, so that every
agent shares before any agent merges, as radios in the same instant would. A networked agent in
lockstep gets the same between ``share`` and ``act`` from :meth:`Mission.wait_peers`: it waits
(bounded) until every live peer's set of this exchange step is in.

No I/O of its own: the exchange is an ``onboard.wire.PeerExchange`` over any transport (Zenoh or
``comms.MemoryBus``; ``put`` never blocks). Time is the vehicle's, passed in. What the agent does
with its map is the injected :class:`onboard.policy.Policy` (D²OC, or a baseline's motion rule).
"""
from __future__ import annotations

import logging
import time
from dataclasses import replace

import numpy as np

from .core import AgentState, D2ocConfig, Readings, SampleSet, from_prior, initial_agent
from .policy import Policy
from .wire import PeerExchange, PeerSet

__all__ = ["Mission"]

log = logging.getLogger(__name__)


class Mission:
    """One agent's map, coverage ledger and policy state, stepped on vehicle time."""

    def __init__(self, cfg: D2ocConfig, sysid: int, prior_points_m: np.ndarray,
                 prior_weights: np.ndarray, policy: Policy, steps: int,
                 exchange: PeerExchange | None = None):
        self.cfg = cfg
        self.sysid = sysid
        self.steps = steps
        self.policy = policy
        self.exchange = exchange
        self.prior = from_prior(prior_points_m, prior_weights, cfg)
        self.samples: SampleSet = self.prior
        self.agent: AgentState | None = None
        self.k = 0
        self.trajectory: list[tuple[float, float]] = []
        self.times_s: list[float] = []
        self.merges: list[dict] = []
        self.step_wall_s: list[float] = []
        self.mlp_loss: list[tuple[int, float]] = []
        self.counters = {"births": 0, "deaths": 0, "merged_sets": 0, "merge_steps": 0,
                         "published": 0, "stale_out_of_range": 0, "frames_used": 0,
                         "step_errors": 0}
        self.last_cmd_m_s = np.zeros(2)
        self.last_peer_wall_s: dict[int, float] = {}
        self._now: tuple | None = None  # (t_s, pos, vel, frame) of the step begun, until act
        self._shared = False
        self._wall0 = 0.0
        self._shares_sample_sets = getattr(policy, "shares_sample_sets", True)
        policy.attach(exchange)

    @property
    def done(self) -> bool:
        return self.k >= self.steps

    @property
    def step_errors(self) -> int:
        """Steps whose policy raised (each held with a zero command)."""
        return self.counters["step_errors"]

    @property
    def merge_now(self) -> bool:
        return self.k % self.cfg.merge_period_steps == 0

    # ------------------------------------------------------------------ one step
    def step(self, t_s: float, pos_m: np.ndarray, vel_m_s: np.ndarray, frame: Readings | None) -> np.ndarray:
        """One whole step at vehicle time ``t_s``; returns the velocity command (east, north)."""
        self.sense(t_s, pos_m, vel_m_s, frame)
        self.share()
        return self.act()

    def sense(self, t_s: float, pos_m: np.ndarray, vel_m_s: np.ndarray, frame: Readings | None) -> None:
        """Phase 1: begin step k at vehicle time ``t_s`` from our own position estimate and the
        newest footprint frame; the policy may fold the frame into the map now."""
        self._wall0 = time.perf_counter()
        pos = np.asarray(pos_m, float)[:2].copy()
        vel = np.asarray(vel_m_s, float)[:2].copy()
        if self.agent is None:
            self.agent = initial_agent(self.sysid, pos, self.cfg, t_s)
        self.agent = replace(self.agent, pos_m=pos, vel_m_s=vel, t_s=float(t_s))
        self._now = (float(t_s), pos, frame)
        self._shared = False
        try:
            self.samples, st = self.policy.sense(self.agent, self.samples, frame, self.cfg)
        except Exception:
            self._failed("sense")
        else:
            self.counters["births"] += st.births
            self.counters["deaths"] += st.deaths

    def share(self) -> None:
        """Phase 2: every ``merge_period_steps``, publish our set tagged with our position (a
        policy that exchanges its own message instead published it in ``sense``)."""
        if self._shared or self._now is None:
            return
        self._shared = True
        if self.merge_now and self.exchange is not None and self._shares_sample_sets:
            t_s, pos, _ = self._now
            self.exchange.publish(self.samples, t_s, pos)
            self.counters["published"] += 1

    def wait_peers(self, grace_s: float, clock=time.monotonic) -> list[int]:
        """Between share and act at an exchange step: wait up to ``grace_s`` of wall time for the
        message (sample set, or the policy's own) every live team peer (sysids 1..n_agents)
        stamped with this step's vehicle time; returns the peers that missed it
        (``onboard.wire.PeerExchange.wait_round``)."""
        if self._now is None or self.exchange is None or not self.merge_now:
            return []
        self.share()
        period_s = self.cfg.merge_period_steps * self.cfg.dt_s
        missed = self.exchange.wait_round(self._now[0], list(range(1, self.cfg.n_agents + 1)),
                                          grace_s, period_s, clock)
        for p in missed:
            log.info("agent %d: no set from peer %d for t=%.2f s within %.2f s: not waiting for it "
                     "again until it is heard", self.sysid, p, self._now[0], grace_s)
        return missed

    def act(self) -> np.ndarray:
        """Phase 3: take the peers' sets that are still in range, run the policy, record."""
        if self._now is None:
            raise RuntimeError("Mission.act before Mission.sense")
        self.share()
        t_s, pos, frame = self._now
        peers = self._gated_peers(t_s, pos) if self.merge_now and self.exchange is not None else []
        a = self.agent
        try:
            mv = self.policy.act(a, self.samples, frame, [p.samples for p in peers], self.cfg)
        except Exception:  # a core failure must not take the vehicle with it: hold this step
            self._failed("act")
            self.agent = replace(a, cmd_m_s=np.zeros(2), acc_m_s2=np.zeros(2), step=a.step + 1)
            self.last_cmd_m_s = np.zeros(2)
        else:
            self.agent, self.samples = mv.agent, mv.samples
            self.last_cmd_m_s = mv.cmd_vel_m_s
            self.counters["births"] += mv.renewal.births
            self.counters["deaths"] += mv.renewal.deaths
            if not self._shares_sample_sets:
                self._took(t_s, pos, mv.peers_taken)
            if peers or mv.peers_taken:
                self.counters["merge_steps"] += 1
            if mv.mlp_loss is not None:
                self.mlp_loss.append((self.k, mv.mlp_loss))
        if frame is not None:
            self.counters["frames_used"] += 1
        self.trajectory.append((float(pos[0]), float(pos[1])))
        self.times_s.append(t_s)
        self.k += 1
        self._now = None
        self.step_wall_s.append(time.perf_counter() - self._wall0)
        return self.last_cmd_m_s

    def _failed(self, phase: str) -> None:
        self.counters["step_errors"] += 1
        n = self.counters["step_errors"]
        if n == 1 or n % 100 == 0:  # the first with its traceback, then a count now and then
            log.exception("agent %d: %s of step %d failed (%d so far); commanding zero velocity",
                          self.sysid, phase, self.k, n)

    def _gated_peers(self, t_s: float, pos: np.ndarray) -> list[PeerSet]:
        """Fresh peer sets, judged again by the range gate against our position now."""
        before = self.exchange.out_of_range
        taken = self.exchange.take_fresh(pos)
        self.counters["stale_out_of_range"] += self.exchange.out_of_range - before
        self._took(t_s, pos, [(p.sender, p.t_s, p.pos_m) for p in taken])
        return taken

    def _took(self, t_s: float, pos: np.ndarray, taken) -> None:
        """Record the peer messages (sender, its vehicle time, its tagged position) merged now."""
        now = time.monotonic()
        for sender, peer_t_s, peer_pos in taken:
            self.counters["merged_sets"] += 1
            self.last_peer_wall_s[sender] = now
            d = self.exchange.gate.distance_m(peer_pos, pos)
            self.merges.append({"t_s": t_s, "step": self.k, "peer": int(sender), "peer_t_s": float(peer_t_s),
                                "own_pos_m": [float(pos[0]), float(pos[1])],
                                "peer_pos_m": [float(peer_pos[0]), float(peer_pos[1])], "distance_m": d})

    # ------------------------------------------------------------------ records
    def peers_in_range(self, window_s: float = 3.0) -> int:
        now = time.monotonic()
        return sum(1 for t in self.last_peer_wall_s.values() if now - t <= window_s)

    def map(self) -> tuple[np.ndarray, np.ndarray]:
        """The agent's map as weighted points (the policy's: a baseline may report its own)."""
        return self.policy.map(self.samples)
