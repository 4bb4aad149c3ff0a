"""``ergodic``: Spectral Multiscale Coverage (Mathew & Mezić, Physica D 240, 2011) on each agent's
current map estimate.

On the rectangle [x0, x0+L1] × [y0, y0+L2] with the cosine basis
f_k(x) = Π_i cos(k_i π (x_i − x0_i) / L_i) / h_k (k_i = 0..K−1, h_k the L2 normalizer), Sobolev
weights Λ_k = (1 + |k|²)^−s with s = (n + 1)/2 = 1.5, the target coefficients μ_k = Σ_j w_j f_k(q_j)
of the agent's map, and the team's time-averaged trajectory statistics
c_k(t) = 1/(N t) Σ_a ∫_0^t f_k(x_a(τ)) dτ, the ergodic metric is φ(t) = Σ_k Λ_k |c_k − μ_k|² and the
first-order feedback law is u_a = −u_max B_a / |B_a|, B_a = Σ_k Λ_k S_k ∇f_k(x_a(t)),
S_k = N t (c_k − μ_k). As in the paper the trajectory statistics are the team's (all-to-all
sharing of N·K² numbers); the target μ_k is each agent's own map (common estimator), so the law
adapts as readings and merges change the map. Commands go through the common airframe limiter.
"""
from __future__ import annotations

import numpy as np

from ..team import TeamPlan
from ._common import EstimatorPolicy

__all__ = ["SmcBasis", "SmcState", "SmcTeam", "ErgodicPolicy", "ergodic_plan"]


class SmcBasis:
    """The cosine basis, its gradient and the Sobolev weights on a rectangle."""

    def __init__(self, domain_m, n_modes: int = 20):
        x0, x1, y0, y1 = domain_m
        self.origin = np.array([x0, y0], float)
        self.L = np.array([x1 - x0, y1 - y0], float)
        k1, k2 = np.meshgrid(np.arange(n_modes), np.arange(n_modes), indexing="ij")
        self.k = np.column_stack([k1.ravel(), k2.ravel()]).astype(float)
        a = np.where(self.k == 0, 1.0, 0.5)
        self.h = np.sqrt(self.L[0] * self.L[1] * a[:, 0] * a[:, 1])
        self.lam = (1.0 + (self.k ** 2).sum(1)) ** -1.5
        self.w = self.k * np.pi / self.L
        self.n_modes = n_modes

    def f(self, x_m: np.ndarray) -> np.ndarray:
        """(P, K²) basis values at (P, 2) points."""
        z = np.asarray(x_m, float).reshape(-1, 2) - self.origin
        return np.cos(z[:, None, 0] * self.w[None, :, 0]) * np.cos(z[:, None, 1] * self.w[None, :, 1]) / self.h

    def grad(self, x_m: np.ndarray) -> np.ndarray:
        """(P, K², 2) basis gradients at (P, 2) points."""
        z = np.asarray(x_m, float).reshape(-1, 2) - self.origin
        ax, ay = z[:, None, 0] * self.w[None, :, 0], z[:, None, 1] * self.w[None, :, 1]
        gx = -self.w[None, :, 0] * np.sin(ax) * np.cos(ay) / self.h
        gy = -self.w[None, :, 1] * np.cos(ax) * np.sin(ay) / self.h
        return np.stack([gx, gy], axis=-1)

    def coefficients(self, points_m: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """μ_k of a weighted point measure (weights normalized); separable: Σ_j w_j cx_j ⊗ cy_j."""
        w = np.asarray(weights, float).ravel()
        z = np.asarray(points_m, float).reshape(-1, 2) - self.origin
        n = self.n_modes
        cx = np.cos(z[:, :1] * (np.arange(n) * np.pi / self.L[0])[None, :])
        cy = np.cos(z[:, 1:] * (np.arange(n) * np.pi / self.L[1])[None, :])
        m = np.einsum("p,pi,pj->ij", w / w.sum(), cx, cy)
        return m.ravel() / self.h


class SmcState:
    """The team's accumulated trajectory statistics and the SMC feedback law."""

    def __init__(self, basis: SmcBasis, n_agents: int):
        self.basis = basis
        self.n = n_agents
        self.C = np.zeros(len(basis.k))
        self.t_s = 0.0

    def record(self, pos_m: np.ndarray, dt_s: float) -> None:
        """Fold the team's positions at this instant into Σ_a ∫ f_k(x_a) dτ."""
        self.C += self.basis.f(pos_m).sum(0) * dt_s
        self.t_s += dt_s

    def metric(self, mu_k: np.ndarray) -> float:
        """Ergodic metric φ(t) = Σ Λ_k |c_k − μ_k|²."""
        if self.t_s <= 0:
            raise ValueError("no trajectory recorded yet")
        c = self.C / (self.n * self.t_s)
        return float((self.basis.lam * (c - mu_k) ** 2).sum())

    def control(self, pos_m: np.ndarray, mu_k: np.ndarray, u_max_m_s: float) -> np.ndarray:
        """u = −u_max B/|B| for each row of pos_m, with target coefficients mu_k ((K²,) or
        (P, K²) one target per agent)."""
        S = self.C[None, :] - self.n * self.t_s * np.atleast_2d(mu_k)
        g = self.basis.grad(pos_m)
        B = ((self.basis.lam[None, :] * S)[:, :, None] * g).sum(1)
        nb = np.linalg.norm(B, axis=1, keepdims=True)
        return np.where(nb > 1e-12, -u_max_m_s * B / np.maximum(nb, 1e-12), 0.0)


def _keep_inside(pos_m: np.ndarray, u: np.ndarray, domain_m, margin_m: float) -> np.ndarray:
    """Reflect the outward component of u within ``margin_m`` of the domain edge (the basis has
    zero normal derivative at the edge, so the law alone does not stop an overshoot under the
    airframe's acceleration limit)."""
    x0, x1, y0, y1 = domain_m
    lo = np.array([x0, y0]) + margin_m
    hi = np.array([x1, y1]) - margin_m
    u = np.where((pos_m < lo) & (u < 0), -u, u)
    return np.where((pos_m > hi) & (u > 0), -u, u)


class SmcTeam:
    """The team's shared trajectory statistics (all-to-all, as in the paper): each agent reports
    its position when it senses; the first to act folds the step's positions in, in sysid order.
    Also keeps the team's ergodic metric every 50 steps (from all agents' targets)."""

    def __init__(self, basis: SmcBasis, n_agents: int, dt_s: float):
        self.smc = SmcState(basis, n_agents)
        self.dt_s = dt_s
        self.metric_series: list[tuple[int, float]] = []
        self._pos: dict[int, np.ndarray] = {}
        self._mu: dict[int, np.ndarray] = {}
        self._folded_step = -1

    def report(self, sysid: int, pos_m: np.ndarray) -> None:
        self._pos[sysid] = np.asarray(pos_m, float)

    def fold(self, step: int) -> None:
        if step != self._folded_step:
            self.smc.record(np.stack([self._pos[s] for s in sorted(self._pos)]), self.dt_s)
            self._folded_step = step

    def target(self, step: int, sysid: int, mu_k: np.ndarray) -> None:
        if step % 50:
            return
        self._mu[sysid] = mu_k
        if len(self._mu) == self.smc.n:
            mus = np.stack([self._mu[s] for s in sorted(self._mu)])
            self.metric_series.append((step, self.smc.metric(mus.mean(0))))
            self._mu = {}


class ErgodicPolicy(EstimatorPolicy):
    """One agent's SMC motion on its own map, with the team's trajectory statistics."""

    def __init__(self, team: SmcTeam, margin_m: float):
        self.team = team
        self.margin_m = margin_m

    def sense(self, agent, samples, frame, cfg):
        self.team.report(agent.sysid, agent.pos_m)
        return super().sense(agent, samples, frame, cfg)

    def velocity(self, agent, samples, cfg):
        t = self.team
        t.fold(agent.step)
        mu = t.smc.basis.coefficients(samples.pos_m, samples.map_w)
        t.target(agent.step, agent.sysid, mu)
        pos = agent.pos_m[None, :]
        u = t.smc.control(pos, mu[None, :], cfg.max_speed_m_s)
        return _keep_inside(pos, u, cfg.domain_m, self.margin_m)[0]


def ergodic_plan(ctx, n_modes: int | None = None) -> TeamPlan:
    cfg = ctx.cfg
    n = len(ctx.start_positions_m)
    basis = SmcBasis(cfg.domain_m, int(n_modes or ctx.options.get("smc_modes", 20)))
    team = SmcTeam(basis, n, cfg.dt_s)
    margin = float(ctx.options.get("smc_margin_m", 5.0))
    return TeamPlan([ErgodicPolicy(team, margin) for _ in range(n)],
                    extras=lambda: {"ergodic_metric": list(team.metric_series)})
