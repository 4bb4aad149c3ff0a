"""``AiEstimator``: MLP-MeanVar + MLP-AdaptiveStd behind the core's Estimator interface.

- ``estimate``: (μ, σ²) of every sample from MLP-MeanVar on the feature vector
  (:mod:`onboard.mlp.features`); with ``meanvar=False`` the empirical statistics (ablation).
- ``update_virtual``: MLP-AdaptiveStd. Every step each sample's virtual std moves by the network's
  increment, σ_v ← clip(σ_v + g·o_j, 0, σ_max), and samples sensed this step are reset to 0.
  Every ``T_MLP`` steps the network takes an online Adam step (lr 1e-3) on
  mean_j (o_j − Δ̃_j)², the paper's loss mean_j (Δσ_v,j − Δσ_target,j)² divided by g², with the target
  Δ̃_j = 0 if the sample was sensed within τ_visit, else (1 − σ_v,j / σ_max)
  (so the target increment is Δσ_target = g (1 − σ_v/σ_max): a bounded growth toward σ_max).
  The loss of every update is returned in the paper's units (the paper's Fig. 2(d)).

Torch is imported only when an object is built (``onboard.mlp.torch_models``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from onboard.core import AgentView, D2ocConfig, Estimates, SampleSet, VirtualUpdate

from .features import N_FEATURES, neighbours, sample_features
from .weights import MeanVarWeights, default_weights_path, load_weights

__all__ = ["AdaptiveStdConfig", "AiEstimator", "adaptive_target"]


@dataclass(frozen=True)
class AdaptiveStdConfig:
    """MLP-AdaptiveStd and its target rule (docs/ALGORITHM_AI.md)."""

    enabled: bool = True
    """False: σ_v stays 0 (the MeanVar-only ablation)."""
    update_period_steps: int = 10
    """T_MLP: an online training step every this many agent steps (paper: 10)."""
    lr: float = 1e-3
    """Adam learning rate (paper: 1e-3)."""
    iters_per_update: int = 1
    """Adam steps per online update (on the same batch)."""
    tau_visit_s: float = 40.0
    """τ_visit: a sample sensed within this time gets a zero target increment."""
    growth_per_step: float = 0.4
    """g: σ_v growth per step of a long-unvisited sample at σ_v = 0 (relative units)."""
    sigma_max: float = 80.0
    """σ_max: the bound the growth saturates at (relative units); σ_v is also clipped to it.
    c2·σ_max² must beat the pull of the plume an agent sits on, scaled by distance: a plume
    sample 1 m away with φ ≈ 50–100 scores 50–100, a sample 40 m away needs c2·σ_v² ≈ 2000–4000
    to score as high (docs/ALGORITHM_AI.md, "Tuning")."""

    def __post_init__(self) -> None:
        for name in ("update_period_steps", "lr", "iters_per_update", "growth_per_step", "sigma_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"AdaptiveStdConfig.{name} must be positive, got {getattr(self, name)!r}")
        if self.tau_visit_s < 0:
            raise ValueError(f"AdaptiveStdConfig.tau_visit_s must be >= 0, got {self.tau_visit_s!r}")


def sample_age_s(s: SampleSet, t_s: float) -> np.ndarray:
    """Time since each sample was last sensed (never sensed: since the mission start, t = 0)."""
    return t_s - np.where(s.last_visit_s >= 0, s.last_visit_s, 0.0)


def adaptive_target(s: SampleSet, t_s: float, sigma_v: np.ndarray, cfg: AdaptiveStdConfig) -> np.ndarray:
    """Δσ_target / g per sample: 0 if sensed within τ_visit, else 1 − σ_v/σ_max (≥ 0)."""
    age = sample_age_s(s, t_s)
    grow = np.maximum(0.0, 1.0 - sigma_v / cfg.sigma_max)
    return np.where(age > cfg.tau_visit_s, grow, 0.0)


class AiEstimator:
    """One agent's AI estimator (one object per agent; not shared)."""

    def __init__(self, seed, weights: MeanVarWeights | str | Path | None = None,
                 adaptive: AdaptiveStdConfig = AdaptiveStdConfig(), meanvar: bool = True):
        from .torch_models import AdaptiveStdNet, MeanVarNet  # torch loads here, not at import (start-up time)
        self.adaptive = adaptive
        self.meanvar = None
        if meanvar:
            w = weights if isinstance(weights, MeanVarWeights) else load_weights(weights or default_weights_path())
            self.meanvar = MeanVarNet(w)
        self.std_net = AdaptiveStdNet(N_FEATURES + 1, seed, adaptive.lr) if adaptive.enabled else None
        self.losses: list[tuple[int, float]] = []
        self._cache_key: tuple | None = None
        self._cache_feats: np.ndarray | None = None
        self._cache_refs: tuple = ()
        self._nbr_pos: np.ndarray | None = None
        self._nbrs: tuple | None = None

    def features(self, s: SampleSet, agent: AgentView, cfg: D2ocConfig) -> np.ndarray:
        key = (id(s.pos_m), id(s.mu), id(s.n_obs), id(s.var), id(s.last_visit_s), id(s.area_m2),
               float(agent.t_s), float(agent.pos_m[0]), float(agent.pos_m[1]))
        if key != self._cache_key:
            if self._nbr_pos is not s.pos_m:  # positions change only on birth/death/merge
                self._nbrs = neighbours(s.pos_m) if s.n > 1 else None
                self._nbr_pos = s.pos_m
            self._cache_feats = sample_features(s, agent.pos_m, agent.t_s, cfg, self._nbrs)
            self._cache_key = key
            self._cache_refs = (s.pos_m, s.mu, s.n_obs, s.var, s.last_visit_s, s.area_m2)  # keep ids alive
        return self._cache_feats

    def estimate(self, s: SampleSet, agent: AgentView, cfg: D2ocConfig) -> Estimates:
        if self.meanvar is None or s.n == 0:
            return Estimates(mu=s.mu, var=s.belief_var(cfg))
        mu, var = self.meanvar.predict(self.features(s, agent, cfg))
        return Estimates(mu=mu, var=var)

    def update_virtual(self, s: SampleSet, agent: AgentView, cfg: D2ocConfig) -> VirtualUpdate:
        a = self.adaptive
        if self.std_net is None or s.n == 0:
            return VirtualUpdate(sigma_v=np.zeros(s.n))
        sig = np.clip(np.asarray(s.sigma_v, float), 0.0, a.sigma_max)
        x = np.column_stack([self.features(s, agent, cfg), (sig / a.sigma_max).astype(np.float32)])
        loss = None
        if agent.step > 0 and agent.step % a.update_period_steps == 0:
            target = adaptive_target(s, agent.t_s, sig, a)
            # the network is fitted in units of g; the loss is reported in the paper's units
            # (σ_v per step)²: L = mean (Δσ_v − Δσ_target)² = g² · mean (o − Δ̃)²
            loss = a.growth_per_step ** 2 * self.std_net.train_step(x, target, a.iters_per_update)
            self.losses.append((agent.step, loss))
        out = self.std_net.predict(x)
        new = np.clip(sig + a.growth_per_step * out, 0.0, a.sigma_max)
        sensed_now = s.last_visit_s >= agent.t_s - 1e-9
        new[sensed_now] = 0.0
        return VirtualUpdate(sigma_v=new, loss=loss)
