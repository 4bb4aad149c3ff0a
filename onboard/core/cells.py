"""The support-area grid behind the map weights, kept up to date incrementally.

Each grid cell (``area_cell_m``) within ``support_radius_m`` of a sample belongs to its nearest
sample; a sample's area A_j is its cell count × cell area (a Voronoi area clipped to the domain and
to the radius). A full rebuild costs ~0.5 ms for 2 500 cells; renewal changes only a few samples
per step and a merge appends or drops a few, so :func:`update` re-assigns just the cells of
removed samples and the cells near new ones (same result as a rebuild, tested).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .config import D2ocConfig

__all__ = ["CellMap", "Grid", "grid_for", "loop_grid", "build", "update", "update_after_renewal", "areas"]


@dataclass(frozen=True)
class Grid:
    centres: np.ndarray
    nx: int
    ny: int
    x0: float
    y0: float
    dx: float
    dy: float
    cell_area_m2: float


@dataclass(frozen=True)
class CellMap:
    owner: np.ndarray
    """(G,) index of the owning sample, −1 when no sample is within the support radius."""
    dist: np.ndarray
    """(G,) distance to the owner (inf when none)."""


_GRIDS: dict[tuple, Grid] = {}


def grid_for(cfg: D2ocConfig) -> Grid:
    key = (cfg.domain_m, cfg.area_cell_m)
    g = _GRIDS.get(key)
    if g is None:
        x0, x1, y0, y1 = cfg.domain_m
        c = cfg.area_cell_m
        nx, ny = max(1, int(round((x1 - x0) / c))), max(1, int(round((y1 - y0) / c)))
        dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
        xs = x0 + (np.arange(nx) + 0.5) * dx
        ys = y0 + (np.arange(ny) + 0.5) * dy
        gx, gy = np.meshgrid(xs, ys)
        g = Grid(np.column_stack([gx.ravel(), gy.ravel()]), nx, ny, x0, y0, dx, dy, dx * dy)
        _GRIDS[key] = g
    return g


_LOOP_GRIDS: dict[tuple, tuple] = {}


def loop_grid(cfg: D2ocConfig) -> tuple:
    """The grid as the compiled loops take it (centres, x0, y0, dx, dy, nx, ny, support radius,
    cell area), built once per grid."""
    key = (cfg.domain_m, cfg.area_cell_m, cfg.support_radius_m)
    a = _LOOP_GRIDS.get(key)
    if a is None:
        g = grid_for(cfg)
        a = (g.centres, float(g.x0), float(g.y0), float(g.dx), float(g.dy), g.nx, g.ny,
             float(cfg.support_radius_m), float(g.cell_area_m2))
        _LOOP_GRIDS[key] = a
    return a


def build(pos_m: np.ndarray, cfg: D2ocConfig) -> CellMap:
    g = grid_for(cfg)
    n = len(pos_m)
    if n == 0:
        return CellMap(np.full(len(g.centres), -1, np.intp), np.full(len(g.centres), np.inf))
    d, idx = cKDTree(pos_m).query(g.centres, distance_upper_bound=cfg.support_radius_m)
    owner = np.where(idx < n, idx, -1)
    return CellMap(owner.astype(np.intp), d)


def areas(cm: CellMap, n: int, cfg: D2ocConfig) -> np.ndarray:
    g = grid_for(cfg)
    o = cm.owner[cm.owner >= 0]
    a = np.bincount(o, minlength=n).astype(float)[:n] * g.cell_area_m2
    # a sample squeezed between others still represents at least a quarter cell
    return np.maximum(a, 0.25 * g.cell_area_m2)


def update(cm: CellMap, remap: np.ndarray, pos_new: np.ndarray, new_idx: np.ndarray,
           cfg: D2ocConfig) -> CellMap:
    """Cell map for ``pos_new`` from the map of an older set: ``remap[i]`` is the new index of old
    sample i (−1 when it is gone); ``new_idx`` lists the samples of ``pos_new`` that did not exist
    in the old set. A cell whose owner is gone goes to its nearest sample within the support
    radius; a new sample takes the cells within the radius it is nearer to than their owners.
    Gives the same assignment as :func:`build` (up to ties). The loops are compiled
    (``cells_loops``)."""
    from . import cells_loops  # numba, imported on first use (only the sample map needs it)
    grid = loop_grid(cfg)
    centres, r = grid[0], grid[7]
    pos = np.ascontiguousarray(pos_new, dtype=np.float64).reshape(-1, 2)
    new_idx = np.ascontiguousarray(new_idx, dtype=np.intp)
    args = (pos, new_idx) + grid[:8]
    owner, dist, ask = cells_loops.update(np.ascontiguousarray(cm.owner, dtype=np.intp),
                                          np.ascontiguousarray(cm.dist, dtype=np.float64),
                                          np.ascontiguousarray(remap, dtype=np.intp), *args)
    if len(ask):  # exact ties or the radius within rounding: the tree decides, as a rebuild does
        d, idx = cKDTree(pos).query(centres[ask], distance_upper_bound=r)
        owner[ask] = np.where(idx < len(pos), idx, -1)
        dist[ask] = d
        cells_loops.claim(owner, dist, *args)
    return CellMap(owner, dist)


def update_after_renewal(cm: CellMap, keep_idx: np.ndarray, n_old: int, pos_new: np.ndarray,
                         n_births: int, cfg: D2ocConfig) -> CellMap:
    """Cell map for ``pos_new`` = old samples ``keep_idx`` (in order) followed by ``n_births`` new
    samples."""
    remap = np.full(n_old, -1, np.intp)
    remap[keep_idx] = np.arange(len(keep_idx))
    n = len(pos_new)
    return update(cm, remap, pos_new, np.arange(n - n_births, n), cfg)
