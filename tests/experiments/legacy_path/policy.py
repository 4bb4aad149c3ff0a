"""The policy interface of the in-process harness and the D²OC policies.

A policy turns the team's state and footprint frames into velocity commands and exposes each
agent's map for scoring. D²OC variants run ``onboard.core.d2oc_step`` per agent and exchange
sample sets over ``comms.MemoryBus`` through ``onboard.wire.PeerExchange`` (the same gate,
codec and replay checks as the networked agent). Baselines (issue 8) register here too.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Protocol

import numpy as np

from comms import Keys, LossyTransport, MemoryBus, MemoryTransport
from onboard.core import (AgentState, D2ocConfig, EmpiricalEstimator, Readings, SampleSet,
                          Estimator, d2oc_step, from_prior, initial_agent)
from onboard.wire import PeerExchange

from experiments.errors import UnknownMethodError

__all__ = ["MissionContext", "Policy", "register", "make_policy", "method_names", "D2ocPolicy"]


@dataclass(frozen=True)
class MissionContext:
    """What a policy may know at the start of a mission (never the ground truth, except for
    methods that are defined by knowing it, e.g. ``d2oc-known``)."""

    cfg: D2ocConfig
    prior_points_m: np.ndarray
    prior_weights: np.ndarray
    start_positions_m: np.ndarray
    seed: int
    comm_loss: float = 0.0
    truth_points_m: np.ndarray | None = None
    truth_weights: np.ndarray | None = None
    options: dict = field(default_factory=dict)


class Policy(Protocol):
    def command(self, k: int, t_s: float, pos_m: np.ndarray, vel_m_s: np.ndarray,
                frames: list[Readings | None]) -> np.ndarray:
        """(N, 2) velocity commands for step k given (N, 2) positions/velocities."""

    def maps(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per-agent map (points (n, 2), weights (n,))."""

    def extras(self) -> dict:
        """Method-specific series for the summary (e.g. MLP losses)."""


_REGISTRY: dict[str, Callable[[MissionContext], Policy]] = {}


def register(name: str, factory: Callable[[MissionContext], Policy]) -> None:
    _REGISTRY[name] = factory


def method_names() -> list[str]:
    _load_optional()
    return sorted(_REGISTRY)


def make_policy(name: str, ctx: MissionContext) -> Policy:
    _load_optional()
    if name not in _REGISTRY:
        raise UnknownMethodError(f"unknown method {name!r}; choose one of {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name](ctx)


def _load_optional() -> None:
    """Import modules that register more methods (AI scoring, baselines) if they are present."""
    import importlib
    for mod in ("legacy_path.ai_methods", "legacy_path.baselines"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


class D2ocPolicy:
    """N agents running the D²OC core with range-gated exchange over the in-memory bus."""

    def __init__(self, ctx: MissionContext, scoring_factory: Callable[[int], Estimator],
                 renewal: bool = True, prior_points=None, prior_weights=None):
        self.cfg = cfg = ctx.cfg
        n = len(ctx.start_positions_m)
        pts = ctx.prior_points_m if prior_points is None else prior_points
        w = ctx.prior_weights if prior_weights is None else prior_weights
        base = from_prior(pts, w, cfg)
        self.samples: list[SampleSet] = [base] * n
        self.agents: list[AgentState] = [initial_agent(i + 1, ctx.start_positions_m[i], cfg)
                                         for i in range(n)]
        self.scoring = [scoring_factory(i + 1) for i in range(n)]
        self.renewal = renewal
        bus = MemoryBus()
        keys = Keys("sim")
        self._pos = np.array(ctx.start_positions_m, float)
        self.exchange = []
        for i in range(n):
            tr = MemoryTransport(bus)
            if ctx.comm_loss > 0:
                tr = LossyTransport(tr, ctx.comm_loss, np.random.default_rng([ctx.seed, 3, i]))
            self.exchange.append(PeerExchange(tr, i + 1, cfg, keys, self._own_pos(i)))
        self.mlp_loss: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        self.counters = {"births": 0, "deaths": 0, "merges": 0, "peer_sets": 0}

    def _own_pos(self, i: int):
        return lambda: self._pos[i]

    def command(self, k, t_s, pos_m, vel_m_s, frames):
        self._pos[:] = pos_m
        cfg = self.cfg
        n = len(self.agents)
        merge_now = k % cfg.merge_period_steps == 0
        if merge_now:
            for i in range(n):
                self.exchange[i].publish(self.samples[i], t_s, pos_m[i])
        cmds = np.zeros((n, 2))
        for i in range(n):
            a = replace(self.agents[i], pos_m=np.asarray(pos_m[i], float).copy(),
                        vel_m_s=np.asarray(vel_m_s[i], float).copy(), t_s=t_s)
            peers = [p.samples for p in self.exchange[i].take_fresh()] if merge_now else []
            r = d2oc_step(a, self.samples[i], cfg, self.scoring[i], frames[i], peers,
                          renewal=self.renewal)
            self.agents[i], self.samples[i] = r.agent, r.samples
            cmds[i] = r.cmd_vel_m_s
            rs = r.diag.renewal
            self.counters["births"] += rs.births
            self.counters["deaths"] += rs.deaths
            if peers:
                self.counters["merges"] += 1
                self.counters["peer_sets"] += len(peers)
            if r.diag.mlp_loss is not None:
                self.mlp_loss[i].append((k, float(r.diag.mlp_loss)))
        return cmds

    def maps(self):
        return [(s.pos_m, s.map_w) for s in self.samples]

    def extras(self):
        out = {"counters": dict(self.counters)}
        if any(self.mlp_loss):
            out["mlp_loss"] = {f"agent{i + 1}": v for i, v in enumerate(self.mlp_loss)}
        out["provenance"] = {f"agent{i + 1}": {int(k): int(v) for k, v in zip(*np.unique(
            s.provenance, return_counts=True))} for i, s in enumerate(self.samples)}
        out["consumed_by"] = {f"agent{i + 1}": s.consumed.sum(axis=0).tolist()
                              for i, s in enumerate(self.samples)}
        drops = sum(e.inbox.drops.total for e in self.exchange)
        out["counters"]["dropped_payloads"] = drops
        out["counters"]["gated_out"] = sum(e.gate.gated_out for e in self.exchange)
        return out


def _empirical(_sysid: int) -> Estimator:
    return EmpiricalEstimator()


register("d2oc", lambda ctx: D2ocPolicy(ctx, _empirical, renewal=True))
register("static", lambda ctx: D2ocPolicy(ctx, _empirical, renewal=False))
