"""D²OC driven by the kernel map: the N_s-point sample set quantized from the fused map, the
coverage ledger kept on the cells, Stage B and Stage A on the points.

Per step (docs/ALGORITHM.md, "D²OC on the kernel map"):

1. the drive's target density on the cells, in the map's own scale:
   t_c = mean_c / mean(mean) + κ · (1 − α_c)   (κ = ``explore_weight``: unread cells pull;
   mean(mean) is floored at a tenth of the sensor's noise std, so an empty map's noise stays small);
2. the N_s points follow t by one weighted Lloyd iteration warm-started from the previous points
   (each cell belongs to its nearest point; a point moves to the t-weighted centroid of its cells;
   a point left without mass is re-seeded at the cell of largest distortion t·d²);
3. the ledger lives on the cells, not on the points: point j's map weight is the target mass of
   its cells, its consumed coverage the coverage of its cells (summed over origins), and its ledger
   ℓ_j = R · normalize(max(w_j − c_j, 0)) as in ``core.samples.derive``. Stage B drains the budget
   from the points; what it takes from point j is written back onto j's cells in proportion to
   their target mass, so when the points move the consumed coverage stays where it was flown;
4. φ_j = μ_j + c1 σ_j² + c2 σ_v,j² with μ_j the mean target density of j's cells and σ_j² their mean
   variance in the target's units (``drive_variance``: an unread cell scores prior_var_rel times
   the map's peak², a read one its standard error²); Stage A as in the core.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from .config import D2ocConfig
from .kernel import KernelConfig, KernelGrid, KernelMap
from .samples import SampleSet
from .stage_a import control_input, limit_command, select_samples
from .stage_b import coverage_update
from .step import AgentState

__all__ = ["DriveResult", "target_density", "drive_variance", "lloyd_step", "lloyd", "drive_set", "kernel_step",
           "map_scale", "map_peak", "percentile_linear", "point_view", "nearest_point"]


def map_scale(km: KernelMap, kcfg: KernelConfig) -> float:
    """The map's own scale: its mean density over the area (relative units), never below a tenth
    of one reading's noise std (a map that weak holds no gas: its noise must not be blown up)."""
    return max(float(km.mean.mean()), 0.1 * kcfg.sensor_noise_rel)


def percentile_linear(a: np.ndarray, q: float) -> float:
    """``np.percentile(a, q)`` (its default "linear" rule, to the last bit; tested) from one
    partition of a copy: the drive asks for one percentile of 2 500 cells every step."""
    x = np.asarray(a, float).ravel()
    n = len(x)
    qq = q / 100.0
    vi = (n - 1) * qq
    lo = int(np.floor(vi))
    lo = min(max(lo, 0), n - 1)
    hi = min(lo + 1, n - 1)
    gamma = vi - np.floor(vi)
    part = np.partition(x, [lo, hi]) if hi > lo else np.partition(x, lo)
    a_lo, a_hi = float(part[lo]), float(part[hi])
    diff = a_hi - a_lo
    return a_hi - diff * (1.0 - gamma) if gamma >= 0.5 else a_lo + diff * gamma


def map_peak(km: KernelMap, scale: float, kcfg: KernelConfig | None = None) -> float:
    """The map's peak in the drive's units: the 99th percentile of mean / scale, at least 1. With
    the local-linear estimator (``km.lc_mean``, then ``kcfg`` is needed) it is read from the
    local-constant map in that map's own scale: the fit narrows a source's shoulders, so a
    compact source fills fewer cells and a percentile of the cells would drop under its gas
    (on a compact source, by half), and with it the pull of unread cells."""
    if km.lc_mean is None:
        return max(percentile_linear(km.mean, 99.0) / scale, 1.0)
    lc_scale = max(float(km.lc_mean.mean()), 0.1 * kcfg.sensor_noise_rel)
    return max(percentile_linear(km.lc_mean, 99.0) / lc_scale, 1.0)


def drive_variance(km: KernelMap, kcfg: KernelConfig, scale: float | None = None,
                   peak: float | None = None) -> np.ndarray:
    """σ_c² in the target's units: a read cell's standard error² over the map's scale², an unread
    cell's prior_var_rel times the map's peak² (:func:`map_peak`), so an unread point scores as
    high as the strongest gas the agent knows of, whatever the field's strength (the rule that
    replaces an absolute σ_max). ``scale`` / ``peak``: as the caller has them."""
    scale = map_scale(km, kcfg) if scale is None else scale
    peak = map_peak(km, scale, kcfg) if peak is None else peak
    read_part = np.maximum(km.var - (1.0 - km.alpha) * kcfg.prior_var_rel, 0.0) / (scale * scale)
    return read_part + (1.0 - km.alpha) * kcfg.prior_var_rel * peak * peak


def target_density(km: KernelMap, kcfg: KernelConfig, scale: float | None = None) -> np.ndarray:
    """t_c = mean_c / mean(mean) + κ (1 − α_c)."""
    scale = map_scale(km, kcfg) if scale is None else scale
    return km.mean / scale + kcfg.explore_weight * (1.0 - km.alpha)


def nearest_point(points_m: np.ndarray, query_m: np.ndarray) -> np.ndarray:
    """For each query point, the index of the nearest of ``points_m``: the cells' partition among
    the drive points. Compiled (``kernel_loops.nearest_index``, ~5x faster than the k-d tree it
    replaced). Where two points lie at exactly the same distance (common: Lloyd reseeds points on
    cell centres) the answer is the k-d tree's, as before, so missions stay the same to the bit."""
    from .kernel import _loops
    pts = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        raise ValueError("nearest_point needs at least one point")
    q = np.ascontiguousarray(query_m, dtype=np.float64).reshape(-1, 2)
    idx, tie = _loops().nearest_index(pts, q)
    if tie.any():
        idx[tie] = cKDTree(pts).query(q[tie])[1]
    return idx


def lloyd_step(points_m: np.ndarray, cells_m: np.ndarray, mass: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One weighted Lloyd iteration of ``points_m`` on the cells; returns (points, labels of the
    cells under the points *before* the move: the partition the step used)."""
    n = len(points_m)
    lab = nearest_point(points_m, cells_m)
    m = np.bincount(lab, weights=mass, minlength=n)
    out = points_m.copy()
    ok = m > 0
    for d in range(2):
        s = np.bincount(lab, weights=mass * cells_m[:, d], minlength=n)
        out[ok, d] = s[ok] / m[ok]
    empty = np.flatnonzero(~ok)
    if len(empty):
        d2 = ((cells_m - points_m[lab]) ** 2).sum(axis=1) * mass
        worst = np.argsort(-d2, kind="stable")[: len(empty)]
        out[empty[: len(worst)]] = cells_m[worst]
    return out, lab


def lloyd(points_m: np.ndarray, cells_m: np.ndarray, mass: np.ndarray, iters: int) -> tuple[np.ndarray, np.ndarray]:
    """``iters`` Lloyd iterations, then the partition and the cell masses of the final points:
    returns (points, weights summing to 1)."""
    p = np.asarray(points_m, float).copy()
    for _ in range(iters):
        p, _ = lloyd_step(p, cells_m, mass)
    lab = nearest_point(p, cells_m)
    w = np.bincount(lab, weights=mass, minlength=len(p))
    tot = w.sum()
    return p, (w / tot if tot > 0 else np.full(len(p), 1.0 / len(p)))


@dataclass(frozen=True)
class DriveResult:
    cmd_vel_m_s: np.ndarray
    agent: AgentState
    samples: SampleSet
    """The drive's sample set after Stage B (points, μ, σ², map weights, ledger)."""
    points_m: np.ndarray
    """The points for the next step (after this step's Lloyd move)."""
    coverage_added: np.ndarray
    """(G,) coverage mass this agent consumed this step, per cell."""
    centroid_m: np.ndarray | None
    removed_mass: float
    labels: np.ndarray
    """(G,) the partition (cell → point) this step used."""


def drive_set(points_m: np.ndarray, labels: np.ndarray, target: np.ndarray, var_rel: np.ndarray,
              coverage: np.ndarray, g: KernelGrid, cfg: D2ocConfig, sigma_v: np.ndarray | None = None,
              cnt: np.ndarray | None = None, tm: np.ndarray | None = None) -> SampleSet:
    """The N_s-point sample set of the partition ``labels`` (cell → point): map weights, ledger,
    consumed (this agent's knowledge of the team's coverage, all in column 0) and statistics.
    ``cnt`` / ``tm``: each point's cell count and target mass, when the caller has them."""
    n = len(points_m)
    cnt = np.bincount(labels, minlength=n).astype(float) if cnt is None else cnt
    tm = np.bincount(labels, weights=target, minlength=n) if tm is None else tm
    tot = tm.sum()
    map_w = tm / tot if tot > 0 else np.full(n, 1.0 / n)
    area = np.maximum(cnt, 0.25) * g.cell_area_m2
    mu = np.where(cnt > 0, tm / np.maximum(cnt, 1.0), 0.0)
    var = np.where(cnt > 0, np.bincount(labels, weights=var_rel, minlength=n) / np.maximum(cnt, 1.0),
                   0.0)
    c = np.bincount(labels, weights=coverage, minlength=n)
    rem = max(0.0, 1.0 - float(c.sum()))
    deficit = np.maximum(map_w - c, 0.0)
    dsum = deficit.sum()
    ledger = rem * (deficit / dsum if dsum > 0 else map_w)
    consumed = np.zeros((n, cfg.n_agents))
    consumed[:, 0] = c
    z = np.zeros(n)
    return SampleSet(pos_m=points_m.copy(), mu=mu, var=var, n_obs=cnt.astype(np.int64),
                     sigma_v=z.copy() if sigma_v is None else np.asarray(sigma_v, float),
                     last_visit_s=np.full(n, -1.0), provenance=np.zeros(n, np.int64),
                     consumed=consumed, area_m2=area, map_w=map_w, ledger=ledger)


def point_view(points_m: np.ndarray, km: KernelMap, omega: np.ndarray, last_read_s: np.ndarray,
               g: KernelGrid, cfg: D2ocConfig, sigma_v_rel: np.ndarray,
               area_m2: np.ndarray | None = None) -> SampleSet:
    """The drive's points as the sample set the MLPs read their features from: each point takes
    the statistics of the cell it lies in (kernel mean and variance in relative units, Ω rounded
    as its reading count, the cell's last read as its last visit, "prior" while the cell is
    unread), ``area_m2`` as its support (its cells' area; default one cell), and ``sigma_v_rel``
    as its virtual std."""
    n = len(points_m)
    x0, _, y0, _ = g.domain_m
    cx = np.clip(np.floor((points_m[:, 0] - x0) / g.dx).astype(int), 0, g.nx - 1)
    cy = np.clip(np.floor((points_m[:, 1] - y0) / g.dy).astype(int), 0, g.ny - 1)
    c = cy * g.nx + cx
    om = omega[c]
    read = om > 0
    return SampleSet(pos_m=points_m, mu=km.mean[c], var=km.var[c],
                     n_obs=np.where(read, np.maximum(np.rint(om), 1.0), 0.0).astype(np.int64),
                     sigma_v=np.asarray(sigma_v_rel, float), last_visit_s=last_read_s[c],
                     provenance=read.astype(np.int64), consumed=np.zeros((n, cfg.n_agents)),
                     area_m2=np.full(n, g.cell_area_m2) if area_m2 is None else np.asarray(area_m2, float),
                     map_w=np.full(n, 1.0 / max(n, 1)),
                     ledger=np.zeros(n))


def kernel_step(agent: AgentState, points_m: np.ndarray, km: KernelMap, coverage: np.ndarray,
                g: KernelGrid, cfg: D2ocConfig, kcfg: KernelConfig,
                sigma_v_rel: np.ndarray | None = None, labels: np.ndarray | None = None) -> DriveResult:
    """One D²OC step on the kernel map: Lloyd move, Stage B on the cells' ledger, Stage A.
    With ``labels`` (the partition of ``points_m`` from an earlier step) the points stay put this
    step (the Lloyd move runs every few steps; ``DriveResult.labels`` is then ``labels``).
    ``sigma_v_rel``: each point's virtual std as a share of its bound σ_max =
    ``virtual_peak_ratio`` × :func:`map_peak` (MLP-AdaptiveStd; None: no virtual std)."""
    scale = map_scale(km, kcfg)
    peak = map_peak(km, scale, kcfg)
    target = target_density(km, kcfg, scale)
    var_rel = drive_variance(km, kcfg, scale, peak)
    sigma_v = None if sigma_v_rel is None else np.asarray(sigma_v_rel, float) * (kcfg.virtual_peak_ratio * peak)
    if labels is None:
        new_pts, lab = lloyd_step(points_m, g.centres, target)
    else:
        new_pts, lab = points_m, labels
    n = len(points_m)
    cnt = np.bincount(lab, minlength=n).astype(float)
    tm = np.bincount(lab, weights=target, minlength=n)
    s = drive_set(points_m, lab, target, var_rel, coverage, g, cfg, sigma_v, cnt, tm)
    # Stage B with this agent as column 0 of the drive set's ledger
    before = s.consumed[:, 0].copy()
    s_b, removed = coverage_update(s, agent.pos_m, s.var, 1, cfg)
    took = s_b.consumed[:, 0] - before
    add = np.zeros(g.n_cells)
    hit = np.flatnonzero(took > 0)
    if len(hit):
        share = np.where(tm[lab] > 0, target / np.where(tm[lab] > 0, tm[lab], 1.0),
                         1.0 / np.maximum(cnt[lab], 1.0))
        add = took[lab] * share
    phi = s_b.mu + cfg.c1 * s_b.var + cfg.c2 * s_b.sigma_v ** 2
    sel = select_samples(s_b.pos_m, agent.pos_m, phi, s_b.ledger, cfg.mass_budget, cfg)
    u = np.zeros(2) if sel.centroid_m is None else control_input(agent.pos_m, sel.centroid_m, sel.gamma, cfg)
    cmd, acc = limit_command(u, agent.cmd_m_s, agent.acc_m_s2, cfg)
    new_agent = replace(agent, cmd_m_s=cmd, acc_m_s2=acc, step=agent.step + 1, t_s=agent.t_s + cfg.dt_s)
    return DriveResult(cmd, new_agent, s_b, new_pts, add, sel.centroid_m, removed, lab)
