"""The team of the in-process harness: N ``onboard.mission.Mission`` objects over one in-memory bus.

Every method is a :class:`TeamPlan`: one ``onboard.policy.Policy`` per agent (D²OC with an
estimator, or a baseline's motion rule), the map the agents start from, whether they exchange.
The :class:`Team` wires each agent exactly as the networked agent is wired (``Mission`` +
``onboard.wire.PeerExchange`` with its range gate, codec and replay checks), only over
``comms.MemoryBus`` instead of Zenoh, and steps them in lockstep: all sense, all share, all act.

Methods register here by name (``register``); ``experiments.ai_methods`` and
``experiments.baselines`` add theirs on import.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from comms import Keys, LossyTransport, MemoryBus, MemoryTransport
from onboard.core import D2ocConfig, EmpiricalEstimator, Readings
from onboard.mission import Mission
from onboard.policy import D2ocPolicy, Policy
from onboard.wire import PeerExchange

from .errors import UnknownMethodError

__all__ = ["MissionContext", "TeamPlan", "Team", "register", "make_team", "method_names"]



def typed_options(cls, opts: dict | None, what: str):
    """``cls(**opts)`` for a method's options dict, with a one-line error naming the unknown keys."""
    from dataclasses import fields
    opts = dict(opts or {})
    names = {f.name for f in fields(cls)}
    unknown = set(opts) - names
    if unknown:
        raise ValueError(f"unknown {what} option(s) {sorted(unknown)}; known: {sorted(names)}")
    return cls(**opts)

@dataclass(frozen=True)
class MissionContext:
    """What a method may know at the start of a mission (never the ground truth, except for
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


@dataclass
class TeamPlan:
    """What a method builds for one mission."""

    policies: list[Policy]
    """One per agent (sysid i + 1)."""
    prior: tuple[np.ndarray, np.ndarray] | None = None
    """The map the agents start from (points, weights); None: the mission's prior."""
    exchange: bool = True
    """Stage C over the in-memory bus (off for methods that pool their map elsewhere)."""
    sample_maps: bool = True
    """The agents' maps are their D²OC sample sets (False: the policy reports its own map)."""
    extras: Callable[[], dict] | None = None
    """Method-level series for the summary."""


class Team:
    """N Missions, their exchanges over one ``MemoryBus``, stepped in lockstep."""

    def __init__(self, ctx: MissionContext, plan: TeamPlan, steps: int):
        cfg = ctx.cfg
        n = len(ctx.start_positions_m)
        if len(plan.policies) != n:
            raise ValueError(f"{len(plan.policies)} policies for {n} agents")
        self.cfg = cfg
        self.plan = plan
        pts, w = plan.prior if plan.prior is not None else (ctx.prior_points_m, ctx.prior_weights)
        self._pos = np.array(ctx.start_positions_m, float)
        bus = MemoryBus()
        self.bus = bus
        keys = Keys("sim")
        self.missions: list[Mission] = []
        for i in range(n):
            ex = None
            if plan.exchange:
                tr = MemoryTransport(bus)
                if ctx.comm_loss > 0:  # receive-side loss, as the networked agent emulates it
                    tr = LossyTransport(tr, ctx.comm_loss, np.random.default_rng([ctx.seed, 3, i]))
                ex = PeerExchange(tr, i + 1, cfg, keys, self._own_pos(i))
            self.missions.append(Mission(cfg, i + 1, pts, w, plan.policies[i], steps, ex))

    def _own_pos(self, i: int):
        return lambda: self._pos[i]

    def command(self, k: int, t_s: float, pos_m: np.ndarray, vel_m_s: np.ndarray,
                frames: list[Readings | None]) -> np.ndarray:
        """(N, 2) velocity commands for step k from the agents' (N, 2) position estimates."""
        self._pos[:] = pos_m  # what each agent knows of its own position, for its range gate
        for i, m in enumerate(self.missions):
            m.sense(t_s, pos_m[i], vel_m_s[i], frames[i])
        for m in self.missions:
            m.share()
        cmds = np.zeros((len(self.missions), 2))
        for i, m in enumerate(self.missions):
            cmds[i] = m.act()
        return cmds

    def maps(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [m.map() for m in self.missions]

    @property
    def samples(self) -> list:
        return [m.samples for m in self.missions]

    @property
    def step_errors(self) -> int:
        return sum(m.step_errors for m in self.missions)

    def sample_sets(self) -> list | None:
        """The agents' final D²OC sample sets, when they are the agents' maps."""
        return list(self.samples) if self.plan.sample_maps else None

    def extras(self) -> dict:
        ms = self.missions
        c = {k: sum(m.counters[k] for m in ms) for k in ("births", "deaths", "step_errors",
                                                         "stale_out_of_range")}
        c["merges"] = sum(m.counters["merge_steps"] for m in ms)
        c["peer_sets"] = sum(m.counters["merged_sets"] for m in ms)
        out: dict = {}
        if self.plan.exchange:
            c["dropped_payloads"] = sum(m.exchange.inbox.drops.total for m in ms)
            c["gated_out"] = sum(m.exchange.gate.gated_out for m in ms)
            out["counters"] = c
            out["exchange_bytes"] = dict(sorted(self.bus.bytes_put.items()))
        elif c["step_errors"]:
            out["counters"] = {"step_errors": c["step_errors"]}
        if any(m.mlp_loss for m in ms):
            out["mlp_loss"] = {f"agent{m.sysid}": list(m.mlp_loss) for m in ms}
        if self.plan.sample_maps:
            out["provenance"] = {f"agent{m.sysid}": {int(k): int(v) for k, v in zip(*np.unique(
                m.samples.provenance, return_counts=True))} for m in ms}
            out["consumed_by"] = {f"agent{m.sysid}": m.samples.consumed.sum(axis=0).tolist() for m in ms}
        if self.plan.extras is not None:
            out.update(self.plan.extras())
        return out


_REGISTRY: dict[str, Callable[[MissionContext], TeamPlan]] = {}


def register(name: str, factory: Callable[[MissionContext], TeamPlan]) -> None:
    _REGISTRY[name] = factory


def method_names() -> list[str]:
    _load_optional()
    return sorted(_REGISTRY)


def make_team(name: str, ctx: MissionContext, steps: int) -> Team:
    _load_optional()
    if name not in _REGISTRY:
        raise UnknownMethodError(f"unknown method {name!r}; choose one of {', '.join(sorted(_REGISTRY))}")
    return Team(ctx, _REGISTRY[name](ctx), steps)


def _load_optional() -> None:
    """Import the modules that register more methods (AI estimator, baselines) if present."""
    for mod in ("experiments.ai_methods", "experiments.baselines", "experiments.kernel_methods"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


def d2oc_plan(ctx: MissionContext, estimator: Callable[[int], object] | None = None,
              renewal: bool = True, prior=None) -> TeamPlan:
    """D²OC in every agent, one estimator per agent (``estimator(sysid)``; default empirical)."""
    make = estimator or (lambda _sysid: EmpiricalEstimator())
    n = len(ctx.start_positions_m)
    return TeamPlan([D2ocPolicy(make(i + 1), renewal=renewal) for i in range(n)], prior=prior)


register("d2oc", lambda ctx: d2oc_plan(ctx, renewal=True))
register("static", lambda ctx: d2oc_plan(ctx, renewal=False))
