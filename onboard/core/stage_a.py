"""Stage A: sample selection, the analytic transport plan, the weighted centroid and the analytic
receding-horizon control law (Theorem 1), followed by the physical post-processing limits.

- Importance φ_j = μ_j + c1 σ_j² + c2 σ_v,j² (eq. phi); score s_j = φ_j / ‖p − q_j‖.
- Selection: samples with remaining ledger, in descending score, until their ledger mass reaches
  the agent's budget α; the last one contributes fractionally. This is the analytic OT plan of a
  single Dirac of mass α against the selected samples: π_j = ℓ_j (last: the remainder).
- Centroid q_c = Σ π_j q_j / Σ π_j (eq. centroid).
- Control: u = (R + γ BᵀB)⁻¹ γ Bᵀ (q_c − A x) (eq. opt_con) on the LTI model x = p,
  A = I, B = Δt·I (the vehicle tracks velocity commands), with γ = Σπ / α the *normalized*
  transported mass (γ = 1 while budget remains; the raw Σπ = α ≈ 7e-5 would make R dominate and
  the agent would not move — see docs/ALGORITHM.md).
- Receding horizon: the law is applied at every step with the centroid re-selected; the H-step
  rollout of the same law with the current plan held gives the predicted path (``plan_m``).
- Limits (post-processing, as in the paper's simulations): speed ≤ v_max, change of velocity per
  step ≤ a_max Δt with a_max = g tan(tilt_max), change of acceleration per step ≤ j_max Δt with
  j_max = g · tilt_rate_max (small-angle).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import D2ocConfig

__all__ = ["Selection", "select_samples", "control_input", "limit_command", "rollout"]


@dataclass(frozen=True)
class Selection:
    idx: np.ndarray
    """Indices of the selected samples S_loc."""
    pi: np.ndarray
    """Transport masses π_j of the selected samples."""
    centroid_m: np.ndarray | None
    """Weighted centroid q_c, or None when no ledger mass remains."""
    gamma: float
    """Normalized transported mass Σπ / α ∈ [0, 1]."""


def select_samples(pos_m: np.ndarray, agent_pos_m: np.ndarray, phi: np.ndarray,
                   ledger: np.ndarray, budget: float, cfg: D2ocConfig) -> Selection:
    avail = np.flatnonzero(ledger > 0)
    if len(avail) == 0 or budget <= 0:
        return Selection(np.zeros(0, np.intp), np.zeros(0), None, 0.0)
    d = np.sqrt(((pos_m[avail] - agent_pos_m) ** 2).sum(axis=1))
    score = phi[avail] / np.maximum(d, cfg.min_distance_m)
    # only the top few can be needed: take enough candidates by partial sort
    l_av = ledger[avail]
    k = min(len(avail), 16)
    while True:
        top = np.argpartition(-score, k - 1)[:k] if k < len(avail) else np.arange(len(avail))
        top = top[np.argsort(-score[top], kind="stable")]
        cum = np.cumsum(l_av[top])
        if cum[-1] >= budget or k >= len(avail):
            break
        k = min(len(avail), k * 4)
    last = int(np.searchsorted(cum, budget))  # first index where cum >= budget
    last = min(last, len(top) - 1)
    chosen = top[: last + 1]
    pi = l_av[chosen].copy()
    pi[-1] = max(0.0, min(pi[-1], budget - (cum[last] - l_av[chosen[-1]])))
    idx = avail[chosen]
    tot = pi.sum()
    if tot <= 0:
        return Selection(idx, pi, None, 0.0)
    centroid = (pi[:, None] * pos_m[idx]).sum(axis=0) / tot
    return Selection(idx, pi, centroid, float(min(1.0, tot / budget)))


def control_input(agent_pos_m: np.ndarray, centroid_m: np.ndarray, gamma: float,
                  cfg: D2ocConfig) -> np.ndarray:
    """Theorem 1 on A = I, B = Δt I, R = r I: u = γΔt / (r + γΔt²) · (q_c − p)."""
    dt = cfg.dt_s
    gain = gamma * dt / (cfg.input_weight + gamma * dt * dt)
    return gain * (np.asarray(centroid_m) - np.asarray(agent_pos_m))


def _clip_norm(v: np.ndarray, lim: float) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v * (lim / n) if n > lim else v


def limit_command(u: np.ndarray, last_cmd_m_s: np.ndarray, last_acc_m_s2: np.ndarray,
                  cfg: D2ocConfig) -> tuple[np.ndarray, np.ndarray]:
    """Apply speed, acceleration (tilt) and jerk (tilt-rate) limits; returns (cmd, implied acc)."""
    dt = cfg.dt_s
    u = np.where(np.isfinite(u), u, 0.0)
    v = _clip_norm(np.asarray(u, float), cfg.max_speed_m_s)
    acc = (v - last_cmd_m_s) / dt
    acc = _clip_norm(acc, cfg.max_accel_m_s2)
    dacc = _clip_norm(acc - last_acc_m_s2, cfg.max_jerk_m_s3 * dt)
    acc = _clip_norm(last_acc_m_s2 + dacc, cfg.max_accel_m_s2)
    v = _clip_norm(last_cmd_m_s + acc * dt, cfg.max_speed_m_s)
    acc = (v - last_cmd_m_s) / dt
    return v, acc


def rollout(agent_pos_m: np.ndarray, centroid_m: np.ndarray, gamma: float, cfg: D2ocConfig,
            last_cmd_m_s: np.ndarray, last_acc_m_s2: np.ndarray) -> np.ndarray:
    """Predicted positions over the horizon H under the stepwise law with the plan held."""
    p = np.asarray(agent_pos_m, float).copy()
    v, a = last_cmd_m_s.copy(), last_acc_m_s2.copy()
    out = np.empty((cfg.horizon, 2))
    for l in range(cfg.horizon):
        v, a = limit_command(control_input(p, centroid_m, gamma, cfg), v, a, cfg)
        p = p + v * cfg.dt_s
        out[l] = p
    return out
