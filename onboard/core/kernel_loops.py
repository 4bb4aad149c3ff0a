"""The kernel map's fold of a frame, compiled (numba): :func:`fold_into` adds the readings'
kernel-weighted sums to an origin's statistics in one call.

Why compiled: a frame of ~16 readings over a 25-cell stencil is ~400 (reading, cell) pairs, and the
numpy fold spent its 0.14 ms in ~35 calls of a few µs each, not in arithmetic (docs/COMPARISON.md,
"Session 15"). This computes what that numpy code computed, to the bit
(``tests/core/test_kernel_loops.py`` holds it to that code, kept as
``tests/core/kernel_fold_reference.py``): the same float64 expressions in the same order, each
cell's sums added up in the numpy code's order (reading by reading, stencil offset by offset, as
``bincount`` adds), and ``exp`` from the C library, which numpy's ``exp`` matches on the machines
this was checked on (10⁷ arguments in the kernel's range, bit for bit; a numpy built with
AVX-512 ``exp`` may differ in the last bit, and the test would say so).

Compiled on first use and cached beside this file (``cache=True``); ``scripts/install.sh``
compiles it once with Stage C's loops.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["fold_into"]


@njit(cache=True)
def fold_into(p, v, ox, oy, x0, y0, dx, dy, nx, ny, cut2, two_k2, omega, s1, s2, mom, with_mom):
    """Add readings ``p`` (K, 2) with values ``v`` (K,) (finite, inside the domain) to the
    statistics in place; each reading reaches the stencil cells (``ox``, ``oy`` offsets) inside
    the grid whose centre lies within sqrt(``cut2``), with weight exp(−d² / ``two_k2``). Returns
    (lo, hi): the window of cells it may have changed (lo = hi = 0 when it reached none)."""
    k_rd = p.shape[0]
    s_n = ox.shape[0]
    cell = np.empty(k_rd * s_n, np.int64)
    w = np.empty(k_rd * s_n)
    ddx = np.empty(k_rd * s_n)
    ddy = np.empty(k_rd * s_n)
    vv = np.empty(k_rd * s_n)
    m = 0
    lo = nx * ny
    hi = -1
    for r in range(k_rd):
        cx = min(int(np.floor((p[r, 0] - x0) / dx)), nx - 1)
        cy = min(int(np.floor((p[r, 1] - y0) / dy)), ny - 1)
        for s in range(s_n):
            ix = cx + ox[s]
            iy = cy + oy[s]
            if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
                continue
            px = x0 + (ix + 0.5) * dx - p[r, 0]
            py = y0 + (iy + 0.5) * dy - p[r, 1]
            d2 = px * px + py * py
            if not d2 <= cut2:
                continue
            c = iy * nx + ix
            cell[m] = c
            w[m] = np.exp(-d2 / two_k2)
            ddx[m] = -px
            ddy[m] = -py
            vv[m] = v[r]
            lo = min(lo, c)
            hi = max(hi, c)
            m += 1
    if m == 0:
        return 0, 0
    hi += 1
    n = hi - lo
    k = 10 if with_mom else 3
    sums = np.zeros((k, n))
    for t in range(m):
        b = cell[t] - lo
        wt = w[t]
        wv = wt * vv[t]
        sums[0, b] += wt
        sums[1, b] += wv
        sums[2, b] += wv * vv[t]
        if with_mom:
            wx = wt * ddx[t]
            wy = wt * ddy[t]
            sums[3, b] += wx
            sums[4, b] += wy
            sums[5, b] += wx * ddx[t]
            sums[6, b] += wx * ddy[t]
            sums[7, b] += wy * ddy[t]
            sums[8, b] += wx * vv[t]
            sums[9, b] += wy * vv[t]
    for j in range(n):
        omega[lo + j] += sums[0, j]
        s1[lo + j] += sums[1, j]
        s2[lo + j] += sums[2, j]
    if with_mom:
        for q in range(7):
            for j in range(n):
                mom[q, lo + j] += sums[3 + q, j]
    return lo, hi
