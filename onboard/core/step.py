"""One D²OC step of one agent: renewal → estimator (MLPs) → Stage B → Stage C → Stage A.

A pure function of (agent state, sample set, config, estimator, readings, gated peer sets):
no clock, socket, logging setup or global. The same function runs inside the in-process harness
(``experiments``) and the networked agent (``onboard.agent``).

Order within step k (agent at p^k, the position its previous command reached):
1. renewal from the footprint frame sensed at p^k (birth, death, statistics);
2. the estimator updates σ_v (MLP-AdaptiveStd trains here, "prior to Stage B") and estimates
   (μ, σ²) (MLP-MeanVar); map weights and the ledger are re-derived from them;
3. Stage B consumes the budget α at p^k (the trajectory point p^k enters the coverage measure);
4. Stage C merges the peer sets gated to r_c (every ``merge_period_steps``);
5. Stage A selects samples, forms the centroid and computes the command for the next Δt.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from .config import D2ocConfig
from .renewal import Readings, RenewalStats, renew
from .samples import SampleSet, derive
from .estimator import AgentView, EmpiricalEstimator, Estimates, Estimator
from .stage_a import control_input, limit_command, rollout, select_samples
from .stage_b import coverage_update
from .stage_c import merge

__all__ = ["AgentState", "StepDiagnostics", "StepResult", "d2oc_step", "initial_agent"]


@dataclass(frozen=True)
class AgentState:
    sysid: int
    """1-based agent id (its ledger column is sysid − 1)."""
    pos_m: np.ndarray
    """(2,) own position estimate (m), set by the caller before each step."""
    vel_m_s: np.ndarray
    """(2,) own velocity estimate (m/s)."""
    cmd_m_s: np.ndarray
    """(2,) last commanded velocity (m/s)."""
    acc_m_s2: np.ndarray
    """(2,) acceleration implied by the last two commands (m/s²)."""
    step: int = 0
    t_s: float = 0.0


def initial_agent(sysid: int, pos_m, cfg: D2ocConfig, t_s: float = 0.0) -> AgentState:
    if not 1 <= sysid <= cfg.n_agents:
        raise ValueError(f"sysid {sysid} outside 1..{cfg.n_agents} (n_agents)")
    z = np.zeros(2)
    return AgentState(sysid, np.asarray(pos_m, float)[:2].copy(), z, z, z, 0, t_s)


@dataclass(frozen=True)
class StepDiagnostics:
    renewal: RenewalStats = RenewalStats()
    merged_peers: int = 0
    n_selected: int = 0
    centroid_m: np.ndarray | None = None
    gamma: float = 0.0
    removed_mass: float = 0.0
    mlp_loss: float | None = None
    plan_m: np.ndarray | None = None


@dataclass(frozen=True)
class StepResult:
    cmd_vel_m_s: np.ndarray
    """(2,) velocity setpoint east/north (m/s), within all limits."""
    agent: AgentState
    samples: SampleSet
    estimates: Estimates
    diag: StepDiagnostics = field(default_factory=StepDiagnostics)


def d2oc_step(agent: AgentState, samples: SampleSet, cfg: D2ocConfig,
              estimator: Estimator | None = None, frame: Readings | None = None,
              peers: Sequence[SampleSet] = (), renewal: bool = True,
              with_plan: bool = False) -> StepResult:
    """Advance one agent by one step. ``renewal=False`` keeps the map fixed (method ``static``)."""
    estimator = estimator or _EMPIRICAL
    pos = agent.pos_m
    rstats = RenewalStats()
    if renewal and frame is not None and len(frame.values):
        samples, rstats = renew(samples, frame, pos, agent.t_s, agent.sysid, cfg)
    view = AgentView(agent.sysid, pos, agent.vel_m_s, agent.t_s, agent.step)
    vu = estimator.update_virtual(samples, view, cfg)
    samples = replace(samples, sigma_v=np.maximum(np.asarray(vu.sigma_v, float), 0.0))
    est = estimator.estimate(samples, view, cfg)
    samples = derive(samples, cfg, mu_est=est.mu)
    samples, removed = coverage_update(samples, pos, est.var, agent.sysid, cfg)
    n_peers = 0
    if peers:
        before = samples
        samples = merge(samples, list(peers), cfg)
        n_peers = len(peers)
        if samples is not before:
            est = estimator.estimate(samples, view, cfg)
            if est.mu is not samples.mu:  # the merge derived the map from samples.mu already
                samples = derive(samples, cfg, mu_est=est.mu)
    phi = est.mu + cfg.c1 * est.var + cfg.c2 * samples.sigma_v ** 2
    sel = select_samples(samples.pos_m, pos, phi, samples.ledger, cfg.mass_budget, cfg)
    if sel.centroid_m is None:
        u = np.zeros(2)
    else:
        u = control_input(pos, sel.centroid_m, sel.gamma, cfg)
    cmd, acc = limit_command(u, agent.cmd_m_s, agent.acc_m_s2, cfg)
    plan = None
    if with_plan and sel.centroid_m is not None:
        plan = rollout(pos, sel.centroid_m, sel.gamma, cfg, agent.cmd_m_s, agent.acc_m_s2)
    new_agent = replace(agent, cmd_m_s=cmd, acc_m_s2=acc, step=agent.step + 1,
                        t_s=agent.t_s + cfg.dt_s)
    diag = StepDiagnostics(renewal=rstats, merged_peers=n_peers, n_selected=len(sel.idx),
                           centroid_m=sel.centroid_m, gamma=sel.gamma, removed_mass=removed,
                           mlp_loss=vu.loss, plan_m=plan)
    return StepResult(cmd, new_agent, samples, est, diag)


_EMPIRICAL = EmpiricalEstimator()
