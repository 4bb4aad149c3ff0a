"""The support-area cell map's incremental update, compiled (numba). See ``cells.update``.

It gives what the numpy code before it gave, to the bit: a lost cell's new owner is its nearest
sample closer than the support radius, as ``cKDTree.query(..., distance_upper_bound=r)`` finds
it, with the distance sqrt(dx² + dy²) the tree returns; a new sample claims the cells whose
centre lies within r by ``hypot`` (≤ r), the nearest new sample first and the earlier one on a
tie, and wins a cell only when nearer than its owner. Where the tree's choice is not determined
by the distances (two samples exactly equally near) or the radius test sits within rounding of
the radius, the cell is flagged and ``cells.update`` asks the tree itself.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["update", "claim", "bucket_points"]


@njit(cache=True)
def bucket_points(pos, x0, y0, w, bx, by):
    """The points on a bx × by grid of w-wide buckets from (x0, y0), those outside clamped into the
    edge buckets: bucket b (= row · bx + column) holds ``members[start[b]:start[b + 1]]``, in index
    order."""
    n = pos.shape[0]
    bucket = np.empty(n, np.int64)
    start = np.zeros(bx * by + 1, np.int64)
    for i in range(n):
        ix = min(bx - 1, max(0, int(np.floor((pos[i, 0] - x0) / w))))
        iy = min(by - 1, max(0, int(np.floor((pos[i, 1] - y0) / w))))
        bucket[i] = iy * bx + ix
        start[bucket[i] + 1] += 1
    for b in range(bx * by):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    members = np.empty(n, np.int64)
    for i in range(n):
        members[fill[bucket[i]]] = i
        fill[bucket[i]] += 1
    return start, members


@njit(cache=True)
def update(owner_old, dist_old, remap, pos_new, new_idx, centres, x0, y0, dx, dy, nx, ny, r):
    """Returns (owner, dist, ask_tree): the cells' owners and distances after the remap, the
    lost cells re-assigned and the new samples' claims; ``ask_tree`` lists the lost cells to
    settle with the k-d tree (rare: exact ties or radius rounding). When it is not empty the
    claims are not made yet: settle those cells, then call :func:`claim`."""
    g = owner_old.shape[0]
    n = pos_new.shape[0]
    owner = np.empty(g, np.intp)
    dist = dist_old.copy()
    n_lost = 0
    for c in range(g):
        o = owner_old[c]
        owner[c] = remap[o] if o >= 0 else -1
        if o >= 0 and owner[c] < 0:
            n_lost += 1
    ask = np.empty(n_lost, np.intp)
    n_ask = 0
    if n_lost and n == 0:
        for c in range(g):
            if owner_old[c] >= 0 and owner[c] < 0:
                dist[c] = np.inf
    elif n_lost:
        # the samples bucketed by r: every sample within r of a point lies in its 3 x 3 buckets
        bx = max(1, int(np.ceil(nx * dx / r)))
        by = max(1, int(np.ceil(ny * dy / r)))
        start, members = bucket_points(pos_new, x0, y0, r, bx, by)
        r2 = r * r
        for c in range(g):
            if not (owner_old[c] >= 0 and owner[c] < 0):
                continue
            cx, cy = centres[c, 0], centres[c, 1]
            ix = int(np.floor((cx - x0) / r))
            iy = int(np.floor((cy - y0) / r))
            best, second, best_i = np.inf, np.inf, -1
            for yy in range(max(0, iy - 1), min(by, iy + 2)):
                for xx in range(max(0, ix - 1), min(bx, ix + 2)):
                    b = yy * bx + xx
                    for t in range(start[b], start[b + 1]):
                        i = members[t]
                        ddx = cx - pos_new[i, 0]
                        ddy = cy - pos_new[i, 1]
                        d2 = ddx * ddx + ddy * ddy
                        if d2 < best:
                            second = best
                            best, best_i = d2, i
                        elif d2 < second:
                            second = d2
            if abs(best - r2) <= 1e-9 * r2 or (best == second and best < r2 * (1.0 + 1e-9)):
                ask[n_ask] = c
                n_ask += 1
            elif best < r2:
                owner[c] = best_i
                dist[c] = np.sqrt(best)
            else:
                owner[c] = -1
                dist[c] = np.inf
    if n_ask == 0:
        claim(owner, dist, pos_new, new_idx, centres, x0, y0, dx, dy, nx, ny, r)
    return owner, dist, ask[:n_ask]


@njit(cache=True)
def claim(owner, dist, pos_new, new_idx, centres, x0, y0, dx, dy, nx, ny, r) -> None:
    """The new samples ``new_idx`` claim, in place, the cells within r they are nearer to than
    the cells' owners."""
    g = owner.shape[0]
    m = new_idx.shape[0]
    if m:
        kx = int(np.ceil(r / dx)) + 1
        ky = int(np.ceil(r / dy)) + 1
        claim_d = np.full(g, np.inf)
        claim_p = np.full(g, -1, np.int64)
        for p in range(m):
            bx0, by0 = pos_new[new_idx[p], 0], pos_new[new_idx[p], 1]
            cx = int(np.floor((bx0 - x0) / dx))
            cy = int(np.floor((by0 - y0) / dy))
            for iy in range(max(0, cy - ky), min(ny, cy + ky + 1)):
                for ix in range(max(0, cx - kx), min(nx, cx + kx + 1)):
                    c = iy * nx + ix
                    d = np.hypot(centres[c, 0] - bx0, centres[c, 1] - by0)
                    if d <= r and d < claim_d[c]:
                        claim_d[c] = d
                        claim_p[c] = p
        for c in range(g):
            if claim_p[c] >= 0 and claim_d[c] < dist[c]:
                owner[c] = new_idx[claim_p[c]]
                dist[c] = claim_d[c]
