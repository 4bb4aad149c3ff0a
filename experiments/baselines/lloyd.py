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

from ..team import TeamPlan
from ._common import EstimatorPolicy

__all__ = ["voronoi_centroid", "LloydPolicy", "lloyd_plan"]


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


class LloydPolicy(EstimatorPolicy):
    """One agent's decentralized Lloyd descent on its own map."""

    def __init__(self, start_m: np.ndarray, gain_per_s: float = 0.5):
        self.gain = float(gain_per_s)
        self.centroid = np.array(start_m, float)
        self.exchange = None

    def attach(self, exchange) -> None:
        self.exchange = exchange

    def velocity(self, agent, samples, cfg):
        peers = self.exchange.known_peer_positions() if self.exchange is not None else {}
        others = np.array(list(peers.values())) if peers else np.zeros((0, 2))
        c = voronoi_centroid(agent.pos_m, others, samples.pos_m, samples.map_w)
        if c is None:
            return np.zeros(2)
        self.centroid = c
        return self.gain * (c - agent.pos_m)


def lloyd_plan(ctx, gain_per_s: float | None = None) -> TeamPlan:
    gain = float(gain_per_s if gain_per_s is not None else ctx.options.get("lloyd_gain_per_s", 0.5))
    return TeamPlan([LloydPolicy(p, gain) for p in ctx.start_positions_m])
