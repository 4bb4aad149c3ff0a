"""The estimator interface: where the MLPs plug into D²OC.

The core asks an :class:`Estimator` for the statistics it scores samples with:
``estimate`` returns (μ_j, σ_j²) per sample (MLP-MeanVar, or the empirical statistics), and
``update_virtual`` returns the new virtual std σ_v per sample (MLP-AdaptiveStd, or zeros) plus the
online loss when it trained this step. Implementations are numpy in / numpy out; torch stays in
``onboard.mlp``. The default :class:`EmpiricalEstimator` is the paper's "D²OC without MLP".
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .config import D2ocConfig
from .samples import SampleSet

__all__ = ["Estimator", "Estimates", "VirtualUpdate", "EmpiricalEstimator", "AgentView"]


@dataclass(frozen=True)
class AgentView:
    """What an estimator may know about the agent at this step."""

    sysid: int
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    t_s: float
    step: int


@dataclass(frozen=True)
class Estimates:
    mu: np.ndarray
    """(N,) estimated mean intensity (relative units)."""
    var: np.ndarray
    """(N,) variance of that estimate (relative units², ≥ 0)."""


@dataclass(frozen=True)
class VirtualUpdate:
    sigma_v: np.ndarray
    """(N,) new virtual standard deviation (≥ 0)."""
    loss: float | None = None
    """Online training loss when the model trained this step, else None."""


class Estimator(Protocol):
    def estimate(self, s: SampleSet, agent: AgentView, cfg: D2ocConfig) -> Estimates: ...

    def update_virtual(self, s: SampleSet, agent: AgentView, cfg: D2ocConfig) -> VirtualUpdate: ...


class EmpiricalEstimator:
    """Measured statistics, no virtual variance (σ_v = 0): the paper's D²OC without MLP."""

    def estimate(self, s: SampleSet, agent: AgentView, cfg: D2ocConfig) -> Estimates:
        return Estimates(mu=s.mu, var=s.belief_var(cfg))

    def update_virtual(self, s: SampleSet, agent: AgentView, cfg: D2ocConfig) -> VirtualUpdate:
        return VirtualUpdate(sigma_v=np.zeros(s.n))
