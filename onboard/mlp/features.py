"""The per-sample feature vector shared by MLP-MeanVar and MLP-AdaptiveStd (numpy only).

Column j of the (N, F) matrix describes sample j of an agent's set as the agent sees it at time t
(relative intensity units throughout; docs/ALGORITHM_AI.md lists the same table):

 0  x_n        sample east coordinate, (x − x_centre) / half-width            ∈ [−1, 1]
 1  y_n        sample north coordinate, (y − y_centre) / half-height          ∈ [−1, 1]
 2  ax_n       agent east coordinate, same scaling                            ∈ [−1, 1]
 3  ay_n       agent north coordinate, same scaling                           ∈ [−1, 1]
 4  d_agent    distance sample–agent / r_s / 10, clipped to 3                 ∈ [0, 3]
 5  log_n      log1p(n_obs) / 5                                               ≥ 0
 6  measured   1 if n_obs > 0 else 0
 7  mu_s       asinh(μ_emp) / 4 (μ_emp: running mean of readings, or the prior belief)
 8  lv_read    log10(var_emp + 1e-3) / 3 (variance of the readings; prior variance if unmeasured)
 9  lv_belief  log10(σ²_belief + 1e-3) / 3 (belief variance = var_emp / n_obs, prior if unmeasured)
10  age        min(t − last_visit, 600 s) / 120 s (never visited: t − 0)    ∈ [0, 5]
11  nb_mean    mean of asinh(μ_emp)/4 over the k = 8 nearest other samples
12  nb_std     std of the same
13  nb_meas    fraction of those k samples that are measured
14  d_k        distance to the k-th nearest other sample / r_s, clipped to 5   ∈ [0, 5]
15  area_n     support area A_j / (π · support_radius²)                       ∈ (0, ~1.3]
16  prior      1 if the sample came from the prior (provenance 0) else 0

Sets with fewer than k + 1 samples use the neighbours they have (missing ones repeat the last).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from onboard.core import D2ocConfig, SampleSet

from .errors import FeatureError

__all__ = ["FEATURE_NAMES", "N_FEATURES", "K_NEIGHBOURS", "sample_features", "neighbours"]

FEATURE_NAMES = ("x_n", "y_n", "ax_n", "ay_n", "d_agent", "log_n", "measured", "mu_s", "lv_read",
                 "lv_belief", "age", "nb_mean", "nb_std", "nb_meas", "d_k", "area_n", "prior")
N_FEATURES = len(FEATURE_NAMES)
K_NEIGHBOURS = 8
AGE_CLIP_S = 600.0
AGE_SCALE_S = 120.0


def neighbours(pos_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dist, idx), each (N, k): the k = min(K_NEIGHBOURS, N − 1) nearest other samples."""
    n = len(pos_m)
    k = min(K_NEIGHBOURS, n - 1)
    if k < 1:
        return np.zeros((n, 0)), np.zeros((n, 0), np.intp)
    dist, idx = cKDTree(pos_m).query(pos_m, k=k + 1)
    return dist[:, 1:], idx[:, 1:]   # drop self


def sample_features(s: SampleSet, agent_pos_m: np.ndarray, t_s: float, cfg: D2ocConfig,
                    nbrs: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(N, N_FEATURES) float32 feature matrix of a sample set (see the module docstring).

    ``nbrs`` = :func:`neighbours` of ``s.pos_m`` when the caller caches it (positions change
    only on births, deaths and merges)."""
    n = s.n
    out = np.zeros((n, N_FEATURES), np.float32)
    if n == 0:
        return out
    p = np.asarray(agent_pos_m, float).ravel()[:2]
    if p.shape != (2,) or not np.all(np.isfinite(p)) or not np.isfinite(t_s):
        raise FeatureError(f"agent position {agent_pos_m!r} / time {t_s!r} must be finite (2,) / scalar")
    x0, x1, y0, y1 = cfg.domain_m
    cx, cy, hx, hy = 0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (x1 - x0), 0.5 * (y1 - y0)
    pos = s.pos_m
    out[:, 0] = (pos[:, 0] - cx) / hx
    out[:, 1] = (pos[:, 1] - cy) / hy
    out[:, 2] = (p[0] - cx) / hx
    out[:, 3] = (p[1] - cy) / hy
    d = np.sqrt(((pos - p) ** 2).sum(axis=1))
    out[:, 4] = np.minimum(d / cfg.sense_radius_m / 10.0, 3.0)
    nobs = s.n_obs.astype(float)
    measured = nobs > 0
    out[:, 5] = np.log1p(nobs) / 5.0
    out[:, 6] = measured
    mu_s = np.arcsinh(s.mu) / 4.0
    out[:, 7] = mu_s
    out[:, 8] = np.log10(np.maximum(s.var, 0.0) + 1e-3) / 3.0
    out[:, 9] = np.log10(s.belief_var(cfg) + 1e-3) / 3.0
    last = np.where(s.last_visit_s >= 0, s.last_visit_s, 0.0)
    out[:, 10] = np.clip(t_s - last, 0.0, AGE_CLIP_S) / AGE_SCALE_S
    if n > 1:
        dist, idx = neighbours(pos) if nbrs is None else nbrs
        if idx.shape[0] != n:
            raise FeatureError(f"neighbour table has {idx.shape[0]} rows for {n} samples")
        nb = mu_s[idx]
        out[:, 11] = nb.mean(axis=1)
        out[:, 12] = nb.std(axis=1)
        out[:, 13] = measured[idx].mean(axis=1)
        out[:, 14] = np.minimum(dist[:, -1] / cfg.sense_radius_m, 5.0)
    else:
        out[:, 11] = mu_s
        out[:, 14] = 5.0
    out[:, 15] = s.area_m2 / (np.pi * cfg.support_radius_m ** 2) if len(s.area_m2) == n else 0.0
    out[:, 16] = s.provenance == 0
    if not np.all(np.isfinite(out)):
        bad = np.flatnonzero(~np.all(np.isfinite(out), axis=1))[:5]
        raise FeatureError(f"non-finite features for samples {bad.tolist()} (check mu/var/positions)")
    return out
