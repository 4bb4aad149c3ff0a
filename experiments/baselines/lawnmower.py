"""``lawnmower``: the boustrophedon survey split across the agents.

The domain is cut into one north-south strip per agent (agents take strips in the west-to-east
order of their start positions); each strip is mown with north-south tracks no farther apart than
``spacing_m`` (default 2 r_s: adjacent footprints touch, so the survey leaves no gap), the first
and last track half a spacing inside the strip, the turns half a spacing inside the domain. When
the pattern is done it is flown again in reverse (a repeated survey), until the mission ends.
The map comes from the common estimator (``_common.EstimatorPolicy``). The strips are the team's
plan, fixed at launch from the start positions; each agent then flies its own.
"""
from __future__ import annotations

import math

import numpy as np

from ..team import TeamPlan
from ._common import EstimatorPolicy, waypoint_velocity

__all__ = ["strip_tracks", "track_xs", "LawnmowerMotion", "LawnmowerPolicy", "lawnmower_plan"]


def track_xs(x0: float, x1: float, spacing_m: float) -> np.ndarray:
    """East coordinates of the tracks of a strip [x0, x1]: ceil(width / spacing) tracks, evenly
    spread, so the gap between tracks is ≤ spacing and each edge is ≤ spacing / 2 from a track."""
    if spacing_m <= 0:
        raise ValueError(f"track spacing must be positive, got {spacing_m}")
    n = max(1, math.ceil((x1 - x0) / spacing_m - 1e-9))
    return x0 + (x1 - x0) * (np.arange(n) + 0.5) / n


def strip_tracks(domain_m, n_agents: int, rank: int, spacing_m: float) -> np.ndarray:
    """Waypoints (M, 2) of agent ``rank``'s boustrophedon over its strip (one pass)."""
    x0, x1, y0, y1 = domain_m
    w = (x1 - x0) / n_agents
    xs = track_xs(x0 + rank * w, x0 + (rank + 1) * w, spacing_m)
    inset = min(spacing_m / 2.0, (y1 - y0) / 2.0)
    lo, hi = y0 + inset, y1 - inset
    wps = []
    for j, x in enumerate(xs):
        ends = (lo, hi) if j % 2 == 0 else (hi, lo)
        wps += [(x, ends[0]), (x, ends[1])]
    return np.array(wps, float)


class LawnmowerMotion:
    """The team's strip patterns and each agent's waypoint following, repeated back and forth."""

    def __init__(self, cfg, start_positions_m: np.ndarray, spacing_m: float | None = None,
                 reach_m: float = 2.0, slow_radius_m: float = 8.0):
        self.cfg = cfg
        n = len(start_positions_m)
        self.spacing_m = float(spacing_m if spacing_m is not None else 2.0 * cfg.sense_radius_m)
        order = np.argsort(np.asarray(start_positions_m, float)[:, 0], kind="stable")
        rank = np.empty(n, int)
        rank[order] = np.arange(n)
        self.patterns = [strip_tracks(cfg.domain_m, n, int(rank[i]), self.spacing_m) for i in range(n)]
        self.idx = np.zeros(n, int)
        self.forward = np.ones(n, bool)
        self.passes = np.zeros(n, int)
        self.reach_m = reach_m
        self.slow_radius_m = slow_radius_m

    def target(self, i: int) -> np.ndarray:
        return self.patterns[i][self.idx[i]]

    def velocity(self, i: int, pos_m: np.ndarray) -> np.ndarray:
        """Agent i's waypoint-following velocity at ``pos_m`` (advancing its waypoint)."""
        pat = self.patterns[i]
        if np.hypot(*(pat[self.idx[i]] - pos_m)) < self.reach_m:
            nxt = self.idx[i] + (1 if self.forward[i] else -1)
            if not 0 <= nxt < len(pat):  # pattern done: fly it again in reverse
                self.forward[i] = not self.forward[i]
                self.passes[i] += 1
                nxt = self.idx[i] + (1 if self.forward[i] else -1)
                nxt = min(max(nxt, 0), len(pat) - 1)
            self.idx[i] = nxt
        return waypoint_velocity(pos_m, pat[self.idx[i]], self.cfg.max_speed_m_s, self.slow_radius_m)


class LawnmowerPolicy(EstimatorPolicy):
    """Agent i's strip of the team's lawnmower plan, on the common map estimator."""

    def __init__(self, motion: LawnmowerMotion, i: int):
        self.motion = motion
        self.i = i

    def velocity(self, agent, samples, cfg):
        return self.motion.velocity(self.i, agent.pos_m)


def lawnmower_plan(ctx) -> TeamPlan:
    motion = LawnmowerMotion(ctx.cfg, ctx.start_positions_m, ctx.options.get("track_spacing_m"))
    return TeamPlan([LawnmowerPolicy(motion, i) for i in range(len(ctx.start_positions_m))],
                    extras=lambda: {"passes": motion.passes.tolist()})
