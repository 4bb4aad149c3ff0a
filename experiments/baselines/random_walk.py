"""``random``: a bounded correlated random walk at full speed, the floor of effort.

Each agent flies at v_max along a heading that diffuses (θ ← θ + N(0, σ² Δt)); within
``margin_m`` of the domain edge the outward heading component is reflected. Seeded per mission
(one stream, drawn by the agents in sysid order each step).
The map comes from the common estimator.
"""
from __future__ import annotations

import numpy as np

from ..team import TeamPlan
from ._common import EstimatorPolicy

__all__ = ["RandomWalkPolicy", "random_walk_plan"]


class RandomWalkPolicy(EstimatorPolicy):
    """One agent's walk; the team's agents draw in turn from one seeded stream."""

    def __init__(self, heading_rad: float, rng: np.random.Generator, sigma_rad: float, margin_m: float):
        self.heading = float(heading_rad)
        self.rng = rng
        self.sigma = sigma_rad
        self.margin = margin_m

    def velocity(self, agent, samples, cfg):
        h = self.heading + self.rng.normal(0.0, self.sigma)
        d = np.array([np.cos(h), np.sin(h)])
        x0, x1, y0, y1 = cfg.domain_m
        lo = np.array([x0, y0]) + self.margin
        hi = np.array([x1, y1]) - self.margin
        pos = agent.pos_m
        d = np.where((pos < lo) & (d < 0), -d, d)
        d = np.where((pos > hi) & (d > 0), -d, d)
        self.heading = float(np.arctan2(d[1], d[0]))
        return d * cfg.max_speed_m_s


def random_walk_plan(ctx, heading_diffusion_rad2_s: float = 0.5, margin_m: float = 8.0) -> TeamPlan:
    n = len(ctx.start_positions_m)
    rng = np.random.default_rng([ctx.seed, 31])
    heading = rng.uniform(0, 2 * np.pi, n)
    sigma = float(np.sqrt(heading_diffusion_rad2_s * ctx.cfg.dt_s))
    return TeamPlan([RandomWalkPolicy(heading[i], rng, sigma, margin_m) for i in range(n)])
