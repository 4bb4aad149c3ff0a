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

from .cells_loops import bucket_points

__all__ = ["fold_into", "nearest_index"]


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


@njit(cache=True)
def nearest_index(pts, q):
    """For each query row of ``q`` (M, 2), the index of the nearest row of ``pts`` (N, 2), N >= 1,
    by squared distance (qx − px)² + (qy − py)² in float64, and whether another point lies at
    exactly that distance (the index is then the lowest of them). Returns (index, tie).

    The drive's Lloyd partition (2 500 cells onto 300 points) asked a k-d tree this in ~0.9 ms;
    this grid search takes a tenth of that. The points sit in square buckets (about two per
    bucket); a query searches rings of buckets around its own until the nearest point found is
    nearer than any bucket outside the rings can be (with a relative slack of 1e-9, so rounding
    never stops the search early)."""
    n = pts.shape[0]
    m = q.shape[0]
    out = np.empty(m, np.int64)
    tie = np.zeros(m, np.bool_)
    x0, x1, y0, y1 = pts[0, 0], pts[0, 0], pts[0, 1], pts[0, 1]
    for i in range(n):
        x0, x1 = min(x0, pts[i, 0]), max(x1, pts[i, 0])
        y0, y1 = min(y0, pts[i, 1]), max(y1, pts[i, 1])
    g = max(1, int(np.ceil(np.sqrt(0.5 * n))))
    cw = max(max(x1 - x0, y1 - y0) / g, 1e-9)
    start, members = bucket_points(pts, x0, y0, cw, g, g)
    bx = np.empty(n)
    by = np.empty(n)
    for t in range(n):
        bx[t], by[t] = pts[members[t], 0], pts[members[t], 1]
    for j in range(m):
        qx, qy = q[j, 0], q[j, 1]
        cx = min(g - 1, max(0, int(np.floor((qx - x0) / cw))))
        cy = min(g - 1, max(0, int(np.floor((qy - y0) / cw))))
        best = np.inf
        bi = -1
        tied = False
        r = 0
        while True:
            for iy in range(max(0, cy - r), min(g - 1, cy + r) + 1):
                edge = iy == cy - r or iy == cy + r
                step = 1 if edge else 2 * r
                ix = cx - r
                while ix <= cx + r:
                    if 0 <= ix < g:
                        b = iy * g + ix
                        for t in range(start[b], start[b + 1]):
                            dx = qx - bx[t]
                            dy = qy - by[t]
                            d2 = dx * dx + dy * dy
                            if d2 < best:
                                best = d2
                                bi = members[t]
                                tied = False
                            elif d2 == best:
                                tied = True
                                if members[t] < bi:
                                    bi = members[t]
                    ix += step
            left, right, down, up = cx - r > 0, cx + r < g - 1, cy - r > 0, cy + r < g - 1
            if not (left or right or down or up):
                break  # every bucket searched
            if bi >= 0:
                gap = np.inf
                if left:
                    gap = min(gap, qx - (x0 + (cx - r) * cw))
                if right:
                    gap = min(gap, x0 + (cx + r + 1) * cw - qx)
                if down:
                    gap = min(gap, qy - (y0 + (cy - r) * cw))
                if up:
                    gap = min(gap, y0 + (cy + r + 1) * cw - qy)
                gap -= 1e-9 * (abs(qx) + abs(qy) + cw * (r + 1))
                if gap > 0.0 and gap * gap > best:
                    break  # a point outside is farther: neither nearer nor tied
            r += 1
        out[j] = bi
        tie[j] = tied
    return out, tie
