"""The D²OC mission of one agent: the core step per Δt, the Stage C exchange, the records.

No I/O of its own: the exchange is an ``onboard.wire.PeerExchange`` over any transport (whose
``put`` never blocks). ``step`` is called by the agent loop once per Δt of vehicle time with the
agent's own position estimate and the newest footprint frame.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import replace

import numpy as np

from .core import (AgentState, D2ocConfig, Readings, SampleSet, ScoringModel, d2oc_step, from_prior,
                   initial_agent)
from .wire import PeerExchange

__all__ = ["Mission"]

log = logging.getLogger(__name__)


class Mission:
    """One agent's map, coverage ledger and D²OC state, stepped by the agent loop."""

    def __init__(self, cfg: D2ocConfig, sysid: int, prior_points_m: np.ndarray,
                 prior_weights: np.ndarray, scoring: ScoringModel, steps: int,
                 exchange: PeerExchange | None = None):
        self.cfg = cfg
        self.sysid = sysid
        self.steps = steps
        self.scoring = scoring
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
        self.counters = {"births": 0, "deaths": 0, "merged_sets": 0, "published": 0,
                         "stale_out_of_range": 0, "frames_used": 0, "step_errors": 0}
        self.last_cmd_m_s = np.zeros(2)
        self.last_peer_wall_s: dict[int, float] = {}

    @property
    def done(self) -> bool:
        return self.k >= self.steps

    def step(self, t_s: float, pos_m: np.ndarray, vel_m_s: np.ndarray, frame: Readings | None) -> np.ndarray:
        """One D²OC step at vehicle time ``t_s``; returns the velocity command (east, north)."""
        w0 = time.perf_counter()
        pos = np.asarray(pos_m, float)[:2].copy()
        vel = np.asarray(vel_m_s, float)[:2].copy()
        cfg = self.cfg
        if self.agent is None:
            self.agent = initial_agent(self.sysid, pos, cfg, t_s)
        merge_now = self.k % cfg.merge_period_steps == 0
        peers: list[SampleSet] = []
        if merge_now and self.exchange is not None:
            self.exchange.publish(self.samples, t_s, pos)
            self.counters["published"] += 1
            peers = self._gated_peers(t_s, pos)
        a = replace(self.agent, pos_m=pos, vel_m_s=vel, t_s=float(t_s))
        try:
            r = d2oc_step(a, self.samples, cfg, self.scoring, frame, peers)
        except Exception:  # a core failure must not take the vehicle with it: hold this step
            self.counters["step_errors"] += 1
            n = self.counters["step_errors"]
            if n == 1 or n % 100 == 0:  # the first with its traceback, then a count now and then
                log.exception("agent %d: D2OC step %d failed (%d so far); commanding zero velocity",
                              self.sysid, self.k, n)
            self.agent = replace(a, cmd_m_s=np.zeros(2), acc_m_s2=np.zeros(2), step=a.step + 1)
            self.last_cmd_m_s = np.zeros(2)
        else:
            self.agent, self.samples = r.agent, r.samples
            self.last_cmd_m_s = np.asarray(r.cmd_vel_m_s, float)
            self.counters["births"] += r.diag.renewal.births
            self.counters["deaths"] += r.diag.renewal.deaths
            if r.diag.mlp_loss is not None:
                self.mlp_loss.append((self.k, float(r.diag.mlp_loss)))
        if frame is not None:
            self.counters["frames_used"] += 1
        self.trajectory.append((float(pos[0]), float(pos[1])))
        self.times_s.append(float(t_s))
        self.k += 1
        self.step_wall_s.append(time.perf_counter() - w0)
        return self.last_cmd_m_s

    def _gated_peers(self, t_s: float, pos: np.ndarray) -> list[SampleSet]:
        """Fresh peer sets, re-checked against our position now (the gate judged at delivery)."""
        sets = self.exchange.take_fresh()
        out = []
        for s, (sender, t_peer, ppos) in zip(sets, self.exchange.last_taken):
            d = math.hypot(ppos[0] - pos[0], ppos[1] - pos[1])
            if d > self.cfg.comm_radius_m:
                self.counters["stale_out_of_range"] += 1
                continue
            out.append(s)
            self.counters["merged_sets"] += 1
            self.last_peer_wall_s[sender] = time.monotonic()
            self.merges.append({"t_s": float(t_s), "step": self.k, "peer": int(sender),
                                "peer_t_s": float(t_peer), "own_pos_m": [float(pos[0]), float(pos[1])],
                                "peer_pos_m": [float(ppos[0]), float(ppos[1])], "distance_m": d})
        return out

    def peers_in_range(self, window_s: float = 3.0) -> int:
        now = time.monotonic()
        return sum(1 for t in self.last_peer_wall_s.values() if now - t <= window_s)

    def map(self) -> tuple[np.ndarray, np.ndarray]:
        return self.samples.pos_m.copy(), self.samples.map_w.copy()
