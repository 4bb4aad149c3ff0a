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

__all__ = ["CellMap", "Grid", "grid_for", "build", "update", "update_after_renewal", "areas"]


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


def _cells_near(points: np.ndarray, r: float, g: Grid) -> tuple[np.ndarray, np.ndarray]:
    """(cell indices, point indices) of the cells whose centre may lie within r of each point."""
    kx = int(np.ceil(r / g.dx)) + 1
    ky = int(np.ceil(r / g.dy)) + 1
    cx = np.floor((points[:, 0] - g.x0) / g.dx).astype(int)
    cy = np.floor((points[:, 1] - g.y0) / g.dy).astype(int)
    ox, oy = np.meshgrid(np.arange(-kx, kx + 1), np.arange(-ky, ky + 1))
    ix = cx[:, None] + ox.ravel()[None, :]
    iy = cy[:, None] + oy.ravel()[None, :]
    ok = (ix >= 0) & (ix < g.nx) & (iy >= 0) & (iy < g.ny)
    pidx = np.broadcast_to(np.arange(len(points))[:, None], ix.shape)[ok]
    return (iy[ok] * g.nx + ix[ok]), pidx


def update(cm: CellMap, remap: np.ndarray, pos_new: np.ndarray, new_idx: np.ndarray,
           cfg: D2ocConfig) -> CellMap:
    """Cell map for ``pos_new`` from the map of an older set: ``remap[i]`` is the new index of old
    sample i (−1 when it is gone); ``new_idx`` lists the samples of ``pos_new`` that did not exist
    in the old set. Gives the same assignment as :func:`build` (up to ties)."""
    g = grid_for(cfg)
    r = cfg.support_radius_m
    remap = np.append(np.asarray(remap, np.intp), -1)  # owner −1 stays −1
    owner = remap[cm.owner]
    dist = cm.dist.copy()
    lost = (cm.owner >= 0) & (owner < 0)
    n = len(pos_new)
    if lost.any() and n:
        d, idx = cKDTree(pos_new).query(g.centres[lost], distance_upper_bound=r)
        owner[lost] = np.where(idx < n, idx, -1)
        dist[lost] = d
    elif lost.any():
        dist[lost] = np.inf
    new_idx = np.asarray(new_idx, np.intp)
    if len(new_idx):
        born = pos_new[new_idx]
        cells, p = _cells_near(born, r, g)
        d = np.hypot(*(g.centres[cells] - born[p]).T)
        ok = d <= r
        cells, p, d = cells[ok], p[ok], d[ok]
        # several new samples may reach one cell: keep the nearest of them
        order = np.lexsort((d, cells))
        cells, p, d = cells[order], p[order], d[order]
        first = np.ones(len(cells), bool)
        first[1:] = cells[1:] != cells[:-1]
        cells, p, d = cells[first], p[first], d[first]
        win = d < dist[cells]
        owner[cells[win]] = new_idx[p[win]]
        dist[cells[win]] = d[win]
    return CellMap(owner, dist)


def update_after_renewal(cm: CellMap, keep_idx: np.ndarray, n_old: int, pos_new: np.ndarray,
                         n_births: int, cfg: D2ocConfig) -> CellMap:
    """Cell map for ``pos_new`` = old samples ``keep_idx`` (in order) followed by ``n_births`` new
    samples."""
    remap = np.full(n_old, -1, np.intp)
    remap[keep_idx] = np.arange(len(keep_idx))
    n = len(pos_new)
    return update(cm, remap, pos_new, np.arange(n - n_births, n), cfg)
