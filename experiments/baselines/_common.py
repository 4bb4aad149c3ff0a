"""Shared parts of the baselines: the policy on the common map estimator, and waypoint following.

"Mapping from each method's own readings through the same map estimator": a baseline without a
mapper of its own is an :class:`EstimatorPolicy` inside each agent's ``onboard.mission.Mission``.
Its map is the D²OC sample set started from the prior; ``sense`` folds the agent's footprint
frame into it with ``onboard.core.renew`` (births, deaths, running statistics) and derives the
map weights (``onboard.core.derive``) before the agent shares it; ``act`` merges the range-gated
peer sets (Stage C, the same ``Mission`` exchange as D²OC) and flies the method's motion rule
through the airframe every method flies (``onboard.core.limit_command``: speed, tilt ⇒
acceleration, tilt rate ⇒ jerk). Only the motion rule differs.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from onboard.core import AgentState, D2ocConfig, RenewalStats, SampleSet, derive, limit_command, merge, renew
from onboard.policy import Move, Policy

__all__ = ["EstimatorPolicy", "MotionPolicy", "fly", "waypoint_velocity"]


def fly(agent: AgentState, u_m_s: np.ndarray, samples: SampleSet, cfg: D2ocConfig,
        merged_peers: int = 0) -> Move:
    """The airframe limiter applied to a desired velocity: the Move of one step."""
    cmd, acc = limit_command(np.asarray(u_m_s, float), agent.cmd_m_s, agent.acc_m_s2, cfg)
    new = replace(agent, cmd_m_s=cmd, acc_m_s2=acc, step=agent.step + 1, t_s=agent.t_s + cfg.dt_s)
    return Move(cmd, new, samples, merged_peers=merged_peers)


class MotionPolicy(Policy):
    """A baseline's motion rule: ``velocity(agent, samples, cfg)`` → desired (2,) velocity."""

    def velocity(self, agent: AgentState, samples: SampleSet, cfg: D2ocConfig) -> np.ndarray:
        raise NotImplementedError

    def act(self, agent, samples, frame, peers, cfg) -> Move:
        return fly(agent, self.velocity(agent, samples, cfg), samples, cfg)


class EstimatorPolicy(MotionPolicy):
    """A motion rule on the common map estimator: renewal before sharing, Stage C after."""

    def sense(self, agent, samples, frame, cfg):
        st = RenewalStats()
        changed = False
        if frame is not None and len(frame.values):
            samples, st = renew(samples, frame, agent.pos_m, agent.t_s, agent.sysid, cfg)
            changed = st.positions_changed
        return derive(samples, cfg, positions_changed=changed or len(samples.area_m2) != samples.n), st

    def act(self, agent, samples, frame, peers, cfg) -> Move:
        if peers:
            samples = merge(samples, list(peers), cfg)
        return fly(agent, self.velocity(agent, samples, cfg), samples, cfg, len(peers))


def waypoint_velocity(pos_m: np.ndarray, target_m: np.ndarray, speed_m_s: float,
                      slow_radius_m: float) -> np.ndarray:
    """Velocity toward a target at ``speed_m_s``, proportionally slower inside ``slow_radius_m``."""
    d = np.asarray(target_m, float) - np.asarray(pos_m, float)
    dist = float(np.hypot(*d))
    if dist < 1e-9:
        return np.zeros(2)
    return d / dist * speed_m_s * min(1.0, dist / max(slow_radius_m, 1e-9))
