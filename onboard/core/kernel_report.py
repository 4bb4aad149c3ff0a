"""The kernel estimator's reported map as cells and masses, from summed statistics: one pure
function for every place that reports it.

The agent (``onboard.kernel_policy.KernelD2ocPolicy.map``) and the ground station
(``groundstation.kernel_map``) both call :func:`report_cells` and then quantize its cells to N_s
points with the weighted Lloyd of the drive (``kernel_drive.lloyd``). The steps, in order
(docs/ALGORITHM.md, "D²OC on the kernel map"):

1. the prior, optionally blended with the wide kernel's reading (``KernelConfig.wide_kernel_m``,
   ``kernel.wide_prior``);
2. the reported estimate of the coarse statistics on it (``kernel.estimate(..., report=True)``:
   the prior cap applies);
3. with the fine layer (``KernelConfig.fine_cells``), the region of highest detected mean takes the
   fine layer's shape and keeps the coarse mass (:func:`refine_cells`, ``kernel.refined_map``);
4. a map without any mass falls back on equal masses (Lloyd then spreads the points evenly).

Team statistics are sums over origins, each counted once (``onboard.core.fusion``):
:func:`sum_blocks` sums the per-origin blocks of one layer. Numpy and scipy only.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from .fusion import Block, block_stats
from .kernel import (KernelConfig, KernelGrid, KernelMap, KernelStats, estimate, fine_config, fine_parent,
                     fine_region, refined_map, wide_prior)

__all__ = ["sum_blocks", "report_cells", "refine_cells"]


def sum_blocks(blocks: Iterable[Block], g: KernelGrid) -> KernelStats:
    """The statistics of ``blocks`` (one per origin) summed on grid ``g``; ``sl`` sums each
    origin's Ω · intercept (a block without intercepts stands in with its weighted mean)."""
    o = KernelStats(np.zeros(g.n_cells), np.zeros(g.n_cells), np.zeros(g.n_cells), sl=np.zeros(g.n_cells))
    for b in blocks:
        bs = block_stats(b, g)
        o.omega += bs.omega
        o.s1 += bs.s1
        o.s2 += bs.s2
        o.sl += bs.s1 if bs.sl is None else bs.sl
    return o


def refine_cells(st: KernelStats, km: KernelMap, fine_st: KernelStats, g: KernelGrid,
                 kcfg: KernelConfig) -> tuple[np.ndarray, np.ndarray]:
    """The map ``km`` of the coarse statistics ``st`` as cells (m) and masses with the fine layer
    ``fine_st`` (statistics on ``kernel.fine_grid(g)``) in the region it refines
    (``kernel.fine_region``, ``kernel.refined_map``): the fine layer's prior is the coarse map."""
    region = fine_region(st, km, kcfg)
    kmf = estimate(fine_st, km.mean[fine_parent(g)], fine_config(kcfg), report=True)
    return refined_map(g, km, region, kmf.mean)


def report_cells(st: KernelStats, fine_st: KernelStats | None, prior_rel: np.ndarray, g: KernelGrid,
                 kcfg: KernelConfig) -> tuple[np.ndarray, np.ndarray]:
    """The reported map's cells (K, 2) in metres and their masses (K,) ≥ 0, not normalized.

    ``st``: the team's coarse statistics on ``g`` (summed over origins); ``fine_st``: the fine
    layer's on ``kernel.fine_grid(g)``, or None without a fine layer (then ``KernelConfig.fine_cells``
    is not used); ``prior_rel``: the prior density per cell (relative units, ``kernel.prior_density``,
    or the blend prior of MLP-MeanVar). Without the fine layer the cells are the grid's centres
    and the masses the map's mean per cell; with it, masses are in relative units · m²
    (``kernel.refined_map``). Where no cell holds mass, every cell gets mass 1."""
    prior = prior_rel
    if kcfg.wide_kernel_m > 0:
        prior = wide_prior(st, prior, g, kcfg)
    km = estimate(st, prior, kcfg, report=True)
    cells, mass = g.centres, km.mean
    if fine_st is not None:
        cells, mass = refine_cells(st, km, fine_st, g, kcfg)
    if not mass.sum() > 0:
        mass = np.ones_like(mass)
    return cells, mass
