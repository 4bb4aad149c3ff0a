"""The kernel map's fold as it was before it was compiled (session 14, verbatim), so that
``tests/core/test_kernel_loops.py`` can hold ``onboard.core.kernel_loops`` to it, to the bit. The
readings it folds come from ``kernel.usable_readings``, which the compiled path uses too (that
part was not compiled)."""
from __future__ import annotations

import numpy as np

from onboard.core.kernel import KernelConfig, KernelGrid, KernelStats, _stencil, usable_readings


def fold_window(st: KernelStats, g: KernelGrid, cfg: KernelConfig, positions_m: np.ndarray,
                values_rel: np.ndarray) -> tuple[int, slice]:
    """:func:`fold`, also returning the slice of cells it may have changed (every cell outside it
    is untouched; empty when no reading was used)."""
    p, v = usable_readings(g, positions_m, values_rel)
    x0, _, y0, _ = g.domain_m
    if len(v) == 0:
        return 0, slice(0, 0)
    ox, oy = _stencil(g, cfg)
    # inside the domain the cell index is >= 0; only a reading on the far edge needs the clip
    cx = np.minimum(np.floor((p[:, 0] - x0) / g.dx).astype(int), g.nx - 1)
    cy = np.minimum(np.floor((p[:, 1] - y0) / g.dy).astype(int), g.ny - 1)
    ix = cx[:, None] + ox[None, :]
    iy = cy[:, None] + oy[None, :]
    inside = (ix >= 0) & (ix < g.nx) & (iy >= 0) & (iy < g.ny)
    px = x0 + (ix + 0.5) * g.dx - p[:, :1]
    py = y0 + (iy + 0.5) * g.dy - p[:, 1:]
    d2 = px * px + py * py
    inside &= d2 <= (cfg.cutoff_sigmas * cfg.kernel_m) ** 2
    w = np.exp(-d2[inside] / (2.0 * cfg.kernel_m ** 2))
    cell = (iy * g.nx + ix)[inside]
    vv = np.broadcast_to(v[:, None], ix.shape)[inside]
    if len(cell) == 0:
        return int(len(v)), slice(0, 0)
    # the sums go to the window of cells the readings reach (a few grid rows), not the whole grid
    lo, hi = int(cell.min()), int(cell.max()) + 1
    cell = cell - lo
    n = hi - lo
    wv = w * vv
    rows = [w, wv, wv * vv]
    if st.mom is not None:
        # the reading's offset from the cell centre is minus (px, py)
        ddx, ddy = -px[inside], -py[inside]
        wx, wy = w * ddx, w * ddy
        rows += [wx, wy, wx * ddx, wx * ddy, wy * ddy, wx * vv, wy * vv]
    # one bincount over all the sums (each bin adds its readings in the same order as one call per sum)
    k = len(rows)
    sums = np.bincount((cell[None, :] + n * np.arange(k)[:, None]).ravel(),
                       weights=np.concatenate(rows), minlength=k * n).reshape(k, n)
    st.omega[lo:hi] += sums[0]
    st.s1[lo:hi] += sums[1]
    st.s2[lo:hi] += sums[2]
    if st.mom is not None:
        st.mom[:, lo:hi] += sums[3:]
    return int(len(v)), slice(lo, hi)
