"""``lloyd``: Lloyd / centroidal-Voronoi coverage (Cortés, Martínez, Karataş & Bullo 2004) on each
agent's current map estimate, decentralized and adaptive.

Each agent partitions its own map (the common estimator's weighted samples, refreshed by its
readings and Stage C merges) into Voronoi cells of itself and the peers it has heard of (their
last positions that reached it through the r_c gate, possibly stale), and moves toward the
density-weighted centroid of its own cell: u = k_p (C_i − p_i) (the continuous-time Lloyd
gradient flow), through the common airframe limiter. A cell without mass holds the agent still.
"""
from __future__ import annotations

import numpy as np

from ._common import Limiter, MapEstimator

__all__ = ["voronoi_centroid", "LloydPolicy"]


def voronoi_centroid(own_m: np.ndarray, others_m: np.ndarray, points_m: np.ndarray,
                     weights: np.ndarray) -> np.ndarray | None:
    """Weighted centroid of the points whose nearest generator is ``own`` (None if no mass)."""
    own = np.asarray(own_m, float)
    pts = np.asarray(points_m, float).reshape(-1, 2)
    w = np.asarray(weights, float).ravel()
    d_own = ((pts - own) ** 2).sum(1)
    mine = np.ones(len(pts), bool)
    for q in np.asarray(others_m, float).reshape(-1, 2):
        mine &= d_own <= ((pts - q) ** 2).sum(1)
    m = w[mine]
    if not m.sum() > 0:
        return None
    return (pts[mine] * m[:, None]).sum(0) / m.sum()


class LloydPolicy:
    """Decentralized Lloyd descent on the agents' own maps."""

    def __init__(self, ctx, gain_per_s: float | None = None):
        cfg = ctx.cfg
        n = len(ctx.start_positions_m)
        self.cfg = cfg
        self.gain = float(gain_per_s if gain_per_s is not None else ctx.options.get("lloyd_gain_per_s", 0.5))
        self.limit = Limiter(cfg, n)
        self.est = MapEstimator(cfg, ctx.prior_points_m, ctx.prior_weights, ctx.start_positions_m,
                                ctx.seed, ctx.comm_loss)
        self.centroids = np.array(ctx.start_positions_m, float)

    def command(self, k, t_s, pos_m, vel_m_s, frames):
        pos = np.asarray(pos_m, float)
        self.est.update(k, t_s, pos, frames)
        u = np.zeros_like(pos)
        for i, s in enumerate(self.est.samples):
            peers = self.est.exchange[i].known_peer_positions()
            others = np.array(list(peers.values())) if peers else np.zeros((0, 2))
            c = voronoi_centroid(pos[i], others, s.pos_m, s.map_w)
            if c is not None:
                self.centroids[i] = c
                u[i] = self.gain * (c - pos[i])
        return self.limit(u)

    def maps(self):
        return self.est.maps()

    def extras(self):
        return self.est.extras()
