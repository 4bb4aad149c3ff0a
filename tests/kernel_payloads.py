"""Real kernel-statistics payloads for the ground-station tests: readings of the shipped landfill's
ground truth folded into an origin's exact statistics, quantized into its blocks by
``onboard.core.fusion.make_block`` (coarse with intercepts, fine on the children of its detected
cells of highest mean), converted as the agent converts them and encoded with
``comms.schema.encode_kernel_stats``: the bytes an agent puts on ``agent/<sysid>/kernel``."""
from __future__ import annotations

import numpy as np

from comms.schema import KernelStatsMsg, encode_kernel_stats
from onboard.core import D2ocConfig, from_prior
from onboard.core.fusion import Block, make_block
from onboard.core.kernel import (KernelConfig, empty_stats, estimate, fine_children, fine_config, fine_grid,
                                 fine_region, fold, grid_for, ll_intercept, prior_density)
from onboard.kernel_policy import block_to_msg

KCFG = KernelConfig()
EXTENT = (0.0, 200.0, 0.0, 200.0)
GRID = grid_for(EXTENT, KCFG.cell_m)


def readings(field, x_range_m: tuple[float, float], seed: int, step: int = 2, noise_rel: float = 0.15):
    """(positions (K, 2) m, values in relative units) of the ground truth at every ``step``-th of its
    cells with ``x_range_m[0] <= x < x_range_m[1]``, with Gaussian noise."""
    pts = field.cell_centers()
    ny, nx = field.density.shape
    keep = np.zeros((ny, nx), bool)
    keep[::step, ::step] = True
    keep = keep.ravel() & (pts[:, 0] >= x_range_m[0]) & (pts[:, 0] < x_range_m[1])
    rng = np.random.default_rng(seed)
    v = field.density.ravel()[keep] / field.uniform_density
    return pts[keep], v + rng.normal(0.0, noise_rel, len(v))


def origin_blocks(origin: int, version: int, t_s: float, pos_m, values_rel, prior) -> tuple[Block, Block]:
    """(coarse block, fine block) of one origin that read ``values_rel`` at ``pos_m``, as the agent
    makes them (``KernelD2ocPolicy.own_block`` / ``own_fine_block``, on its own statistics)."""
    st = empty_stats(GRID)
    fold(st, GRID, KCFG, pos_m, values_rel)
    coarse = make_block(origin, version, t_s, st, np.zeros(GRID.n_cells), ll_intercept(st, KCFG))
    fcfg, fg = fine_config(KCFG), fine_grid(GRID)
    stf = empty_stats(fg)
    fold(stf, fg, fcfg, pos_m, values_rel)
    kids = fine_children(GRID, fine_region(st, estimate(st, prior_rel(prior), KCFG), KCFG))
    ll = np.zeros(fg.n_cells)
    ll[kids] = ll_intercept(stf, fcfg, kids)
    fine = make_block(origin, version, t_s, stf, None, ll, cells=kids, fine=True)
    return coarse, fine


def prior_rel(prior) -> np.ndarray:
    """The prior density per cell as an agent computes it (``KernelD2ocPolicy._init``)."""
    cfg = D2ocConfig(domain_m=EXTENT)
    s = from_prior(prior.points_m, prior.weights, cfg)
    return prior_density(s.pos_m, s.map_w, GRID, KCFG, cfg.uniform_density)


def payload(sender: int, seq: int, t_s: float, blocks, pos_m=(100.0, 100.0), nx: int | None = None,
            ny: int | None = None) -> bytes:
    """The encoded ``KernelStatsMsg`` of ``sender`` carrying ``blocks``."""
    msg = KernelStatsMsg(sender, seq, t_s, pos_m, GRID.nx if nx is None else nx, GRID.ny if ny is None else ny,
                         tuple(block_to_msg(b) for b in blocks))
    return encode_kernel_stats(msg)
