"""Metrics against the ground truth: exact 2-Wasserstein distance and the finite-sample floor.

W2 is computed exactly, by network simplex, between a weighted point set and the field
discretized on a regular grid (4 m for time series, 2 m for final figures): small problems in one
dense solve (POT's ``ot.emd2``), large ones multiscale with a dual certificate of optimality
(``transport.py``; the same optimum, a few times faster). Grid cells
holding less than ``prune_rel`` of the largest cell's mass are dropped before solving (their mass,
reported as ``pruned_mass``, is < 1e-3 of the total for plume fields); this keeps a 300-point map
against a 4 m grid near 0.1 s. Sinkhorn and sliced W2 are biased and are deliberately not offered.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .field import Field
from .transport import transport_cost

__all__ = ["GridMeasure", "grid_measure", "w2", "w2_points", "lloyd_floor", "LloydResult"]


@dataclass(frozen=True)
class GridMeasure:
    """The field as a discrete measure on grid-cell centres."""

    points_m: np.ndarray
    masses: np.ndarray
    cell_m: float
    pruned_mass: float


def grid_measure(field: Field, cell_m: float = 4.0, prune_rel: float = 1e-4) -> GridMeasure:
    """Discretize a field on a ``cell_m`` grid (mass-conserving), pruning negligible cells."""
    coarse = field if abs(field.dx_m - cell_m) < 1e-9 else field.resampled(cell_m)
    pts = coarse.cell_centers()
    m = coarse.cell_masses()
    keep = m >= prune_rel * m.max()
    pruned = float(m[~keep].sum())
    mk = m[keep]
    return GridMeasure(points_m=pts[keep], masses=mk / mk.sum(), cell_m=cell_m, pruned_mass=pruned)


def w2_points(a_pts: np.ndarray, a_w: np.ndarray, b_pts: np.ndarray, b_w: np.ndarray) -> float:
    """Exact W2 between two weighted point sets (weights are normalized here)."""
    a_w = np.asarray(a_w, float)
    b_w = np.asarray(b_w, float)
    if len(a_w) == 0 or len(b_w) == 0 or not a_w.sum() > 0 or not b_w.sum() > 0:
        raise ValueError("W2 needs two non-empty measures with positive mass")
    keep_a = a_w > 0
    keep_b = b_w > 0
    a_pts, a_w = _merge_coincident(np.asarray(a_pts, float)[keep_a], a_w[keep_a] / a_w[keep_a].sum())
    b_pts, b_w = _merge_coincident(np.asarray(b_pts, float)[keep_b], b_w[keep_b] / b_w[keep_b].sum())
    val = transport_cost(a_pts, a_w, b_pts, b_w)
    return float(np.sqrt(max(val, 0.0)))


def _merge_coincident(pts: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One point per distinct position, carrying the summed mass: the same transport problem
    (any plan of the split masses is a plan of the merged one at the same cost), smaller. A team
    map repeats every sample its agents share through Stage C (1 500 points, ~470 distinct)."""
    u, inv = np.unique(pts, axis=0, return_inverse=True)
    if len(u) == len(pts):
        return pts, w
    return u, np.bincount(inv.ravel(), weights=w, minlength=len(u))


def w2(points_m: np.ndarray, weights: np.ndarray, truth: GridMeasure) -> float:
    """Exact W2 between a weighted point map and the discretized ground truth (metres)."""
    return w2_points(points_m, weights, truth.points_m, truth.masses)


@dataclass(frozen=True)
class LloydResult:
    points_m: np.ndarray
    weights: np.ndarray
    w2_m: float


def lloyd_floor(field: Field, n_points: int = 300, cell_m: float = 2.0, seed: int = 0,
                iters: int = 60) -> LloydResult:
    """Weighted Lloyd quantization (optimal n-point quantizer) of the field: the finite-sample
    floor no n-point map can beat by much. With weights equal to the Voronoi cell masses the
    Voronoi assignment is the optimal transport plan, so W2 = sqrt(distortion)."""
    return _lloyd_cached(field.density.tobytes(), field.density.shape, field.extent,
                         n_points, cell_m, seed, iters)


@lru_cache(maxsize=8)
def _lloyd_cached(raw: bytes, shape, extent, n_points, cell_m, seed, iters) -> LloydResult:
    from scipy.spatial import cKDTree

    from .field import make_field
    field = make_field(np.frombuffer(raw, dtype=np.float64).reshape(shape), extent)
    g = grid_measure(field, cell_m, prune_rel=0.0)
    pts, m = g.points_m, g.masses
    rng = np.random.default_rng(seed)
    # k-means++ style seeding weighted by mass
    centres = pts[rng.choice(len(pts), size=n_points, replace=False, p=m / m.sum())].copy()
    for _ in range(iters):
        _, lab = cKDTree(centres).query(pts)
        mass = np.bincount(lab, weights=m, minlength=n_points)
        sx = np.bincount(lab, weights=m * pts[:, 0], minlength=n_points)
        sy = np.bincount(lab, weights=m * pts[:, 1], minlength=n_points)
        ok = mass > 0
        centres[ok, 0] = sx[ok] / mass[ok]
        centres[ok, 1] = sy[ok] / mass[ok]
        if (~ok).any():  # re-seed empty cells at the heaviest-distortion cells
            d, _ = cKDTree(centres).query(pts)
            worst = np.argsort(-(m * d * d))[: int((~ok).sum())]
            centres[~ok] = pts[worst]
    d, lab = cKDTree(centres).query(pts)
    mass = np.bincount(lab, weights=m, minlength=n_points)
    return LloydResult(points_m=centres, weights=mass / mass.sum(),
                       w2_m=float(np.sqrt(np.sum(m * d * d) / m.sum())))
