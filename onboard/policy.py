"""What an agent does with its map each step: the part of a ``Mission`` that differs by method.

A :class:`Policy` is called twice per step by ``onboard.mission.Mission``:

1. ``sense`` before the exchange: fold this step's footprint frame into the map, or leave that to
   ``act`` (D²OC renews inside the core step, after it has shared the set of the previous step);
2. ``act`` after the exchange, with the range-gated peer sets: the velocity command for the next
   Δt, the agent's new state and its new map.

:class:`D2ocPolicy` is the D²OC core step with an estimator (``onboard.core.Estimator``: the
empirical statistics or the MLPs); the networked agent flies it. The baselines of the in-process
harness (``experiments.baselines``) are other policies behind the same two calls.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .core import AgentState, D2ocConfig, Estimator, Readings, RenewalStats, SampleSet, d2oc_step
from .core.stage_c import warm as warm_stage_c

__all__ = ["Move", "Policy", "D2ocPolicy"]


@dataclass(frozen=True)
class Move:
    """What ``Policy.act`` decided for one step."""

    cmd_vel_m_s: np.ndarray
    """(2,) velocity setpoint east/north (m/s), within the airframe limits."""
    agent: AgentState
    """The agent's state after the step (last command and acceleration, step count)."""
    samples: SampleSet
    """The agent's map after the step."""
    renewal: RenewalStats = field(default_factory=RenewalStats)
    """Births and deaths done inside ``act`` (D²OC renews there)."""
    mlp_loss: float | None = None
    """Online MLP loss when the estimator trained this step."""
    merged_peers: int = 0
    """Peer sets merged this step (Stage C)."""
    peers_taken: tuple = ()
    """(sender, its vehicle time, its tagged position) of each peer message the policy took this
    step, for a policy that exchanges its own messages instead of sample sets."""


class Policy:
    """Base class: no renewal in ``sense``; the map reported is the sample set."""

    shares_sample_sets = True
    """The Mission publishes the sample set every exchange step and hands the peers' sets to
    ``act``. False: the policy exchanges its own messages (one per exchange step) and records
    each one it hears with ``PeerExchange.heard``, so lockstep waits for those."""

    def sense(self, agent: AgentState, samples: SampleSet, frame: Readings | None,
              cfg: D2ocConfig) -> tuple[SampleSet, RenewalStats]:
        """Before the exchange; returns the map to share and the renewal done."""
        return samples, RenewalStats()

    def act(self, agent: AgentState, samples: SampleSet, frame: Readings | None,
            peers: Sequence[SampleSet], cfg: D2ocConfig) -> Move:
        """After the exchange: the command for the next Δt."""
        raise NotImplementedError

    def map(self, samples: SampleSet) -> tuple[np.ndarray, np.ndarray]:
        """The agent's map as weighted points (points (n, 2), weights (n,))."""
        return samples.pos_m.copy(), samples.map_w.copy()

    def attach(self, exchange) -> None:
        """Called once by the Mission with its ``PeerExchange`` (None without one)."""

    def counters(self) -> dict:
        """The policy's own counters for the run folder (the kernel policy's exchange); none here."""
        return {}


class D2ocPolicy(Policy):
    """The D²OC core step (``onboard.core.d2oc_step``): renewal → estimator → Stage B → Stage C
    → Stage A. ``renewal=False`` keeps the map fixed (method ``static``, ``d2oc-known``)."""

    def __init__(self, estimator: Estimator | None = None, renewal: bool = True):
        self.estimator = estimator
        self.renewal = renewal
        warm_stage_c()  # compile or load Stage C's loops now, not inside the first merge

    def act(self, agent, samples, frame, peers, cfg) -> Move:
        r = d2oc_step(agent, samples, cfg, self.estimator, frame, peers, renewal=self.renewal)
        loss = None if r.diag.mlp_loss is None else float(r.diag.mlp_loss)
        return Move(np.asarray(r.cmd_vel_m_s, float), r.agent, r.samples, r.diag.renewal, loss,
                    r.diag.merged_peers)
