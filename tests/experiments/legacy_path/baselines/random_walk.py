"""``random``: a bounded correlated random walk at full speed, the floor of effort.

Each agent flies at v_max along a heading that diffuses (θ ← θ + N(0, σ² Δt)); within
``margin_m`` of the domain edge the outward heading component is reflected. Seeded per agent.
The map comes from the common estimator.
"""
from __future__ import annotations

import numpy as np

from ._common import Limiter, MapEstimator

__all__ = ["RandomWalkPolicy"]


class RandomWalkPolicy:
    def __init__(self, ctx, heading_diffusion_rad2_s: float = 0.5, margin_m: float = 8.0):
        cfg = ctx.cfg
        n = len(ctx.start_positions_m)
        self.cfg = cfg
        self.rng = np.random.default_rng([ctx.seed, 31])
        self.heading = self.rng.uniform(0, 2 * np.pi, n)
        self.sigma = float(np.sqrt(heading_diffusion_rad2_s * cfg.dt_s))
        self.margin = margin_m
        self.limit = Limiter(cfg, n)
        self.est = MapEstimator(cfg, ctx.prior_points_m, ctx.prior_weights, ctx.start_positions_m,
                                ctx.seed, ctx.comm_loss)

    def command(self, k, t_s, pos_m, vel_m_s, frames):
        pos = np.asarray(pos_m, float)
        self.est.update(k, t_s, pos, frames)
        self.heading = self.heading + self.rng.normal(0.0, self.sigma, len(self.heading))
        d = np.column_stack([np.cos(self.heading), np.sin(self.heading)])
        x0, x1, y0, y1 = self.cfg.domain_m
        lo = np.array([x0, y0]) + self.margin
        hi = np.array([x1, y1]) - self.margin
        d = np.where((pos < lo) & (d < 0), -d, d)
        d = np.where((pos > hi) & (d > 0), -d, d)
        self.heading = np.arctan2(d[:, 1], d[:, 0])
        return self.limit(d * self.cfg.max_speed_m_s)

    def maps(self):
        return self.est.maps()

    def extras(self):
        return self.est.extras()
