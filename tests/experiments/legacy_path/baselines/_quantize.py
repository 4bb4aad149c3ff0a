"""Weighted Lloyd quantization of a discrete measure to n weighted points (the map form every
method reports: n points with Voronoi-cell masses as weights)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["quantize"]


def quantize(points_m: np.ndarray, masses: np.ndarray, n: int, rng: np.random.Generator,
             iters: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """n centres and their cell masses (sum 1) minimizing the transport distortion of the measure
    (points, masses); fewer support points than n are returned as they are."""
    pts = np.asarray(points_m, float).reshape(-1, 2)
    m = np.clip(np.asarray(masses, float).ravel(), 0.0, None)
    keep = m > 0
    pts, m = pts[keep], m[keep]
    if len(m) == 0:
        raise ValueError("quantize needs a measure with positive mass")
    m = m / m.sum()
    if len(m) <= n:
        return pts.copy(), m.copy()
    centres = pts[rng.choice(len(pts), size=n, replace=False, p=m)].copy()
    for _ in range(iters):
        _, lab = cKDTree(centres).query(pts)
        mass = np.bincount(lab, weights=m, minlength=n)
        ok = mass > 0
        for d in range(2):
            s = np.bincount(lab, weights=m * pts[:, d], minlength=n)
            centres[ok, d] = s[ok] / mass[ok]
        if (~ok).any():  # re-seed empty cells where the distortion is largest
            dist, _ = cKDTree(centres).query(pts)
            worst = np.argsort(-(m * dist * dist))[: int((~ok).sum())]
            centres[~ok] = pts[worst]
    _, lab = cKDTree(centres).query(pts)
    mass = np.bincount(lab, weights=m, minlength=n)
    return centres, mass / mass.sum()
