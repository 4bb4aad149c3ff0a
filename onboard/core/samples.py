"""The per-agent sample state: the map and the coverage ledger, kept apart (DESIGN.md §4).

Per sample j:
- ``pos_m`` q_j, ``mu`` / ``var`` / ``n_obs``: measured mean, variance of readings and count
  (relative intensity units: density / uniform density); ``n_obs == 0`` marks a prior sample whose
  ``mu`` is the prior's belief and ``var`` the prior variance;
- ``sigma_v``: virtual standard deviation (MLP-AdaptiveStd; 0 without the AI module);
- ``last_visit_s``: sim time the sample was last inside the footprint (−1 = never);
- ``provenance``: sysid of the agent that created it (0 = prior);
- ``consumed`` (N, A): coverage mass the team has consumed at this sample, one column per agent
  (a grow-only counter: merges take the per-agent maximum, so exchanges are idempotent);
- derived and cached: ``area_m2`` (support area estimate), ``map_w`` (map weights m_j ∝ μ_j A_j,
  sum 1) and ``ledger`` (remaining coverage mass ℓ_j ≥ 0, Σℓ = 1 − Σ consumed).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from . import cells as _cells
from .cells import CellMap
from .config import D2ocConfig
from .errors import SampleSetError

__all__ = ["SampleSet", "from_prior", "derive", "support_areas", "check_invariants",
           "empty_like", "take", "concat", "drop_to", "thin_idx"]

_ARRAYS = ("pos_m", "mu", "var", "n_obs", "sigma_v", "last_visit_s", "provenance", "consumed",
           "area_m2", "map_w", "ledger")


@dataclass(frozen=True)
class SampleSet:
    pos_m: np.ndarray
    mu: np.ndarray
    var: np.ndarray
    n_obs: np.ndarray
    sigma_v: np.ndarray
    last_visit_s: np.ndarray
    provenance: np.ndarray
    consumed: np.ndarray
    area_m2: np.ndarray
    map_w: np.ndarray
    ledger: np.ndarray
    cells: CellMap | None = None
    """Support-area cell map valid for ``pos_m`` (None: rebuild on the next ``derive``)."""

    @property
    def n(self) -> int:
        return int(self.pos_m.shape[0])

    @property
    def remaining(self) -> float:
        """Team coverage mass not yet consumed, as this agent knows it."""
        return float(max(0.0, 1.0 - self.consumed.sum()))

    def belief_var(self, cfg: D2ocConfig) -> np.ndarray:
        """Variance of the estimate of μ_j: reading variance / count, prior variance if unmeasured."""
        return np.where(self.n_obs > 0, self.var / np.maximum(self.n_obs, 1), cfg.prior_var_rel)


def take(s: SampleSet, idx: np.ndarray) -> SampleSet:
    """Sub-select samples (derived fields are carried along and must be re-derived by the caller)."""
    return SampleSet(**{k: getattr(s, k)[idx] for k in _ARRAYS})


def concat(sets: list[SampleSet]) -> SampleSet:
    """The samples of several sets in one (derived fields carried along; re-derive after)."""
    return SampleSet(**{k: np.concatenate([getattr(x, k) for x in sets], axis=0) for k in _ARRAYS})


_THIN_PAIR_RADIUS_M = 6.0
""":func:`thin_idx` first looks for close pairs within this distance (one pair query, cheaper than
a nearest-neighbour query of every sample); only if those run out does it measure every sample."""


def _nearest_other(pos: np.ndarray, radius_m: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Each point's distance to and index of its nearest other point: all of them
    (``radius_m`` None), or only where that neighbour lies within ``radius_m`` (inf and −1 beyond).
    Distances are sqrt(dx² + dy²), as the k-d tree computes them."""
    n = len(pos)
    if radius_m is None:
        d, nb = cKDTree(pos).query(pos, k=2)
        return d[:, 1], nb[:, 1]
    d = np.full(n, np.inf)
    nb = np.full(n, -1, np.intp)
    pairs = cKDTree(pos).query_pairs(radius_m, output_type="ndarray")
    if len(pairs):
        i = np.concatenate([pairs[:, 0], pairs[:, 1]])
        j = np.concatenate([pairs[:, 1], pairs[:, 0]])
        dx, dy = (pos[i] - pos[j]).T
        dd = np.sqrt(dx * dx + dy * dy)
        o = np.lexsort((j, dd, i))  # per point its nearest, the lower index on a tie
        i, j, dd = i[o], j[o], dd[o]
        first = np.ones(len(i), bool)
        first[1:] = i[1:] != i[:-1]
        d[i[first]] = dd[first]
        nb[i[first]] = j[first]
    return d, nb


def thin_idx(s: SampleSet, k: int) -> tuple[SampleSet, np.ndarray]:
    """Thin a set that is a little over k back to k by removing, pair by pair from the closest,
    the less-observed sample of the closest pairs (cheap when few must go; used after births and
    by Stage C merges a few samples over N_s)."""
    if s.n <= k:
        return s, np.arange(s.n)
    alive = np.ones(s.n, bool)
    excess = s.n - k
    while excess > 0:
        idx = np.flatnonzero(alive)
        # a round visits the samples by their nearest-neighbour distance; the close pairs found
        # within the pair radius are the start of that order, and usually all a round needs
        for radius in (_THIN_PAIR_RADIUS_M, None):
            d, nb = _nearest_other(s.pos_m[idx], radius)
            order = np.argsort(d, kind="stable")
            trial, left, removed_any, complete = alive.copy(), excess, False, True
            for o in order:
                if nb[o] < 0:  # past the pairs found: this round needs every sample measured
                    complete = False
                    break
                a, b = idx[o], idx[nb[o]]
                if not (trial[a] and trial[b]):
                    continue
                loser = a if (s.n_obs[a], s.mu[a]) < (s.n_obs[b], s.mu[b]) else b
                trial[loser] = False
                left -= 1
                removed_any = True
                if left == 0:
                    break
            if complete or left == 0:
                break
        alive, excess = trial, left
        if not removed_any:
            break
    keep_idx = np.flatnonzero(alive)
    return drop_to(s, keep_idx), keep_idx


def drop_to(s: SampleSet, keep_idx: np.ndarray) -> SampleSet:
    """Keep ``keep_idx``; the consumed coverage of the others moves to their nearest kept sample."""
    keep = np.zeros(s.n, bool)
    keep[keep_idx] = True
    kept = take(s, keep_idx)
    gone = np.flatnonzero(~keep)
    if len(gone) and s.consumed[gone].sum() > 0:
        if len(gone) * kept.n <= 40_000:  # a few dropped: measure directly, no tree
            tgt = cdist(s.pos_m[gone], kept.pos_m, "sqeuclidean").argmin(axis=1)
        else:
            _, tgt = cKDTree(kept.pos_m).query(s.pos_m[gone])
        consumed = kept.consumed.copy()
        np.add.at(consumed, tgt, s.consumed[gone])
        kept = replace(kept, consumed=consumed)
    return kept


def empty_like(cfg: D2ocConfig) -> SampleSet:
    z = np.zeros(0)
    return SampleSet(np.zeros((0, 2)), z, z, np.zeros(0, np.int64), z, z, np.zeros(0, np.int64),
                     np.zeros((0, cfg.n_agents)), z, z, z)


def support_areas(pos_m: np.ndarray, cfg: D2ocConfig) -> np.ndarray:
    """Area (m²) each sample represents: the grid cells whose nearest sample it is, counting only
    cells within ``support_radius_m`` (a Voronoi area clipped to the domain and to the radius)."""
    if len(pos_m) == 0:
        return np.zeros(0)
    return _cells.areas(_cells.build(pos_m, cfg), len(pos_m), cfg)


def derive(s: SampleSet, cfg: D2ocConfig, mu_est: np.ndarray | None = None,
           positions_changed: bool = False) -> SampleSet:
    """Recompute areas (from the cell map; rebuilt when missing or when the caller says the
    positions changed behind the map's back), map weights and ledger.

    map_w ∝ max(μ, 0)·A (normalized to 1; uniform if no sample holds positive mass);
    ledger ℓ = R · normalize(max(map_w − c, 0)), R = 1 − Σc, with c_j = Σ_a consumed[j, a]
    (ℓ = R · map_w when every sample is already covered beyond its share).
    """
    n = s.n
    if n == 0:
        return s
    valid = s.cells is not None and not positions_changed
    cm = s.cells if valid else _cells.build(s.pos_m, cfg)
    area = _cells.areas(cm, n, cfg)
    mu = s.mu if mu_est is None else mu_est
    mass = np.maximum(mu, 0.0) * area
    tot = mass.sum()
    map_w = mass / tot if tot > 0 else np.full(n, 1.0 / n)
    c = s.consumed.sum(axis=1)
    rem = max(0.0, 1.0 - float(c.sum()))
    deficit = np.maximum(map_w - c, 0.0)
    dsum = deficit.sum()
    ledger = rem * (deficit / dsum if dsum > 0 else map_w)
    return replace(s, area_m2=area, map_w=map_w, ledger=ledger, cells=cm)


def from_prior(points_m: np.ndarray, weights: np.ndarray, cfg: D2ocConfig) -> SampleSet:
    """Initial sample set from a prior map: μ_j = w_j / (A_j · ρ_uniform), so map_w = w."""
    pts = np.asarray(points_m, float).reshape(-1, 2)
    w = np.asarray(weights, float).ravel()
    if len(w) != len(pts) or len(w) == 0:
        raise SampleSetError(f"prior needs matching non-empty points and weights, got {len(pts)} and {len(w)}")
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(w))) or np.any(w < 0) or not w.sum() > 0:
        raise SampleSetError("prior weights must be finite, non-negative and sum to a positive value")
    x0, x1, y0, y1 = cfg.domain_m
    pts = np.column_stack([np.clip(pts[:, 0], x0, x1), np.clip(pts[:, 1], y0, y1)])
    w = w / w.sum()
    cm = _cells.build(pts, cfg)
    area = _cells.areas(cm, len(pts), cfg)
    mu = w / (area * cfg.uniform_density)
    n = len(pts)
    s = SampleSet(pos_m=pts, mu=mu, var=np.full(n, cfg.prior_var_rel), n_obs=np.zeros(n, np.int64),
                  sigma_v=np.zeros(n), last_visit_s=np.full(n, -1.0),
                  provenance=np.zeros(n, np.int64), consumed=np.zeros((n, cfg.n_agents)),
                  area_m2=area, map_w=w.copy(), ledger=w.copy(), cells=cm)
    return derive(s, cfg)


def check_invariants(s: SampleSet, cfg: D2ocConfig, tol: float = 1e-9) -> None:
    """Raise SampleSetError unless the set is a valid map + ledger."""
    n = s.n
    for k in _ARRAYS:
        a = getattr(s, k)
        want = (n, 2) if k == "pos_m" else (n, cfg.n_agents) if k == "consumed" else (n,)
        if a.shape != want:
            raise SampleSetError(f"{k} has shape {a.shape}, expected {want}")
        if not np.all(np.isfinite(a)):
            raise SampleSetError(f"{k} holds non-finite values")
    if n == 0:
        return
    for k in ("map_w", "ledger", "consumed", "var", "sigma_v", "area_m2"):
        if np.any(getattr(s, k) < 0):
            raise SampleSetError(f"{k} holds negative values (min {getattr(s, k).min():.3g})")
    if abs(s.map_w.sum() - 1.0) > tol:
        raise SampleSetError(f"map weights sum to {s.map_w.sum():.12f}, not 1")
    total = s.ledger.sum() + s.consumed.sum()
    if abs(total - 1.0) > tol and s.consumed.sum() <= 1.0:
        raise SampleSetError(f"ledger + consumed = {total:.12f}, not 1")
