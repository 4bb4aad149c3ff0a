"""Stage C's merge, compiled (numba): fold peer sets into one's own, farthest-point selection,
the coverage of dropped samples moved, each agent's coverage column rescaled, the cell map updated
and the map re-derived, in one call (:func:`merge_all`).

Why compiled: a merge runs a few hundred tiny steps (one farthest-point pick, one sample matched),
and in numpy each costs two or three calls of ~1-2 µs whatever the array size, so a step with a
merge cost 2.95x a step without one (docs/COMPARISON.md, "Session 14"). Each function here
computes what the numpy code before it computed, to the bit (``tests/core/test_stage_c_loops.py``
holds it to that code, kept as ``tests/core/stage_c_reference.py``):

- distances are (x_i − x_j)² + (y_i − y_j)² in float64, as ``cdist(..., "sqeuclidean")``;
- ties go to the lowest index, as ``argmin`` / ``argmax``;
- sums run in numpy's order: pairwise for ``sum`` (:func:`pairwise_sum`), row by row for an
  axis-0 sum and for ``add.at``.

The loops trust their inputs' shapes (``stage_c.merge`` checks them first). Compiled on first use
and cached on disk beside this file (``cache=True``; numba falls back to a user cache directory
when that is read-only). ``warm()`` compiles or loads everything up front, so a flying agent never
pays for it inside its control loop. ``NUMBA_DISABLE_JIT=1`` runs the same functions as plain
Python (slow; for debugging).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .cells_loops import bucket_points, update as _cells_update

__all__ = ["merge_all", "fold", "nearest_within", "unify", "farthest_point", "downsample",
           "column_sums", "rescale_columns", "pairwise_sum", "derive_map", "warm"]


@njit(cache=True)
def _band(radius: float, x: float) -> float:
    """Half-width of the x band searched for points within ``radius`` of x: a hair wider than the
    radius, so rounding in x ± band never loses a candidate (extra candidates are measured and
    rejected exactly)."""
    return radius + 1e-9 * (radius + abs(x))


_H1 = np.uint64(0x9E3779B97F4A7C15)
_H2 = np.uint64(0xC2B2AE3D27D4EB4F)


@njit(cache=True)
def _slot(bits: np.ndarray, i: int, mask: int) -> int:
    return int(((bits[i, 0] * _H1) ^ (bits[i, 1] * _H2)) >> np.uint64(32)) & mask


@njit(cache=True)
def _insert(table, bits, i, mask) -> None:
    """Put point i in the table unless a point with the same coordinates is there (that one has
    the lower index: points go in in index order)."""
    s = _slot(bits, i, mask)
    while table[s] >= 0:
        t = table[s]
        if bits[t, 0] == bits[i, 0] and bits[t, 1] == bits[i, 1]:
            return
        s = (s + 1) & mask
    table[s] = i


@njit(cache=True)
def _find(table, bits, qbits, r, mask) -> int:
    """The lowest-index point at exactly query r's coordinates, or −1."""
    s = _slot(qbits, r, mask)
    while table[s] >= 0:
        t = table[s]
        if bits[t, 0] == qbits[r, 0] and bits[t, 1] == qbits[r, 1]:
            return t
        s = (s + 1) & mask
    return -1


@njit(cache=True)
def _lookup(table, bits, qbits, q0, q1, mask, hit, near, miss) -> int:
    """Queries q0..q1−1 found at exact coordinates go into hit/near (offset by q0); the others
    into ``miss``, whose length this returns."""
    n_miss = 0
    for r in range(q0, q1):
        t = _find(table, bits, qbits, r, mask)
        if t >= 0:
            hit[r - q0] = True
            near[r - q0] = t
        else:
            miss[n_miss] = r
            n_miss += 1
    return n_miss


_BRUTE_FORCE_MAX_PAIRS = 32768
"""Up to this many (query, reference) pairs the queries without an exact match are measured
against every reference point; beyond, against the points in an x band (after a sort)."""


@njit(cache=True)
def _nearest_measured(ref, m, q, miss, n_miss, radius, hit, near, q0) -> None:
    """Nearest of the first m reference points (lowest index on a tie) for the queries
    ``miss[:n_miss]`` (rows of q, offset by q0 in hit/near), kept when sqrt(d²) < radius."""
    if n_miss * m <= _BRUTE_FORCE_MAX_PAIRS:
        for u in range(n_miss):
            r = miss[u]
            qx, qy = q[r, 0], q[r, 1]
            best_d = np.inf
            best_i = -1
            for i in range(m):
                dx = ref[i, 0] - qx
                dy = ref[i, 1] - qy
                d2 = dx * dx + dy * dy
                if d2 < best_d:
                    best_d = d2
                    best_i = i
            if best_i >= 0 and np.sqrt(best_d) < radius:
                hit[r - q0] = True
                near[r - q0] = best_i
        return
    xs_all = ref[:m, 0] + 0.0
    order = np.argsort(xs_all, kind="mergesort")
    xs = xs_all[order]
    for u in range(n_miss):
        r = miss[u]
        qx, qy = q[r, 0], q[r, 1]
        b = _band(radius, qx)
        lo = np.searchsorted(xs, qx - b, side="left")
        hi = np.searchsorted(xs, qx + b, side="right")
        best_d = np.inf
        best_i = -1
        for t in range(lo, hi):
            i = order[t]
            dx = ref[i, 0] - qx
            dy = ref[i, 1] - qy
            d2 = dx * dx + dy * dy
            if d2 < best_d or (d2 == best_d and i < best_i):
                best_d = d2
                best_i = i
        if best_i >= 0 and np.sqrt(best_d) < radius:
            hit[r - q0] = True
            near[r - q0] = best_i


@njit(cache=True)
def _table_size(cap) -> int:
    size = 64
    while size < 2 * cap:
        size *= 2
    return size


@njit(cache=True)
def nearest_within(ref: np.ndarray, q: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """See ``stage_c.nearest_within``. Points at bit-identical coordinates (peers mostly send
    back the samples we hold) are found in a hash table of the exact coordinates (distance 0 is
    the nearest; adding 0.0 makes −0.0 and 0.0 one key); the rest are measured."""
    n, m = ref.shape[0], q.shape[0]
    hit = np.zeros(m, np.bool_)
    near = np.zeros(m, np.intp)
    if n == 0 or not radius > 0:
        return hit, near
    rbits = (ref + 0.0).view(np.uint64)
    qbits = (q + 0.0).view(np.uint64)
    size = _table_size(n)
    table = np.full(size, -1, np.int64)
    for i in range(n):
        _insert(table, rbits, i, size - 1)
    miss = np.empty(m, np.int64)
    n_miss = _lookup(table, rbits, qbits, 0, m, size - 1, hit, near, miss)
    _nearest_measured(ref, n, q, miss, n_miss, radius, hit, near, 0)
    return hit, near


@njit(cache=True)
def unify(consumed, last_visit, sigma_v, mu, var, n_obs, orig_last, orig_n_obs,
          p_consumed, p_last, p_sigma, p_mu, p_var, p_n_obs, pi, ai) -> None:
    """Unify peer samples ``pi`` with accumulated samples ``ai`` in place (several peer samples
    may map to one). Comparisons are against the accumulated set as it was before this peer
    (``orig_*``): σ_v comes from the last peer sample in order that was visited later; consumed
    coverage and the last visit take the maximum; (μ, var, n) come from the most-observed peer
    sample with more readings than ours, the first in order on a tie."""
    best = orig_n_obs.copy()
    n_agents = consumed.shape[1]
    for t in range(pi.shape[0]):
        p, a = pi[t], ai[t]
        if p_last[p] > orig_last[a]:
            sigma_v[a] = p_sigma[p]
        for c in range(n_agents):
            if p_consumed[p, c] > consumed[a, c]:
                consumed[a, c] = p_consumed[p, c]
        if p_last[p] > last_visit[a]:
            last_visit[a] = p_last[p]
        if p_n_obs[p] > best[a]:
            best[a] = p_n_obs[p]
            mu[a], var[a], n_obs[a] = p_mu[p], p_var[p], p_n_obs[p]


@njit(cache=True)
def column_sums(c: np.ndarray) -> np.ndarray:
    """Σ_j c[j, a] per column, row by row (numpy's axis-0 sum of a C-ordered array)."""
    out = np.zeros(c.shape[1])
    for j in range(c.shape[0]):
        for a in range(c.shape[1]):
            out[a] += c[j, a]
    return out


@njit(cache=True, inline="always")
def _better(d, idx, a, b) -> bool:
    """Slot a before slot b: the larger distance, the lower point index on a tie (−1: none)."""
    if b < 0:
        return a >= 0
    if a < 0:
        return False
    return d[a] > d[b] or (d[a] == d[b] and idx[a] < idx[b])


@njit(cache=True, inline="always")
def _cell_best(d, idx, start, cell) -> int:
    best = -1
    for t in range(start[cell], start[cell + 1]):
        if _better(d, idx, t, best):
            best = t
    return best


@njit(cache=True, inline="always")
def _row_best(d, idx, cell_best, g, row) -> int:
    best = -1
    for c in range(row * g, (row + 1) * g):
        if _better(d, idx, cell_best[c], best):
            best = cell_best[c]
    return best


@njit(cache=True)
def farthest_point(pos: np.ndarray, k: int, seed_index: int) -> np.ndarray:
    """Indices (sorted) of k points chosen by greedy farthest-point selection from
    ``seed_index``; a tie goes to the lowest index (``argmax`` over all points, chosen ones
    included, as the plain loop does).

    Exact, with less work than the plain loop, which measures every point after every pick. The
    points sit on a grid of a few points per cell, copied in cell order (a cell's points are
    contiguous); each cell knows its farthest point and each row of cells its farthest, so a pick
    reads one value per row and then per cell of one row. A pick at squared distance r² can only
    bring nearer the points within r of it (every other is within r² of the chosen set already):
    only the cells within r are measured and only their rows re-read."""
    n = pos.shape[0]
    if k >= n:
        return np.arange(n)
    x0, x1, y0, y1 = pos[0, 0], pos[0, 0], pos[0, 1], pos[0, 1]
    for i in range(n):
        x0, x1 = min(x0, pos[i, 0]), max(x1, pos[i, 0])
        y0, y1 = min(y0, pos[i, 1]), max(y1, pos[i, 1])
    # about four points per cell (measured on mission sets: finer grids cost more in cells and
    # rows re-read than they save in points measured)
    g = max(1, int(np.ceil(0.5 * np.sqrt(n))))
    cw = max(max(x1 - x0, y1 - y0) / g, 1e-9)
    start, idx = bucket_points(pos, x0, y0, cw, g, g)  # slot t (cell order) holds point idx[t]
    px = np.empty(n)
    py = np.empty(n)
    d = np.empty(n)  # by slot: squared distance to the chosen set
    qx, qy = pos[seed_index, 0], pos[seed_index, 1]
    for t in range(n):
        px[t], py[t] = pos[idx[t], 0], pos[idx[t], 1]
        dx = px[t] - qx
        dy = py[t] - qy
        d[t] = dx * dx + dy * dy
    cell_best = np.empty(g * g, np.int64)  # slots
    for c in range(g * g):
        cell_best[c] = _cell_best(d, idx, start, c)
    row_best = np.empty(g, np.int64)
    for r in range(g):
        row_best[r] = _row_best(d, idx, cell_best, g, r)
    chosen = np.empty(k, np.int64)
    chosen[0] = seed_index
    for c in range(1, k):
        j = -1
        for r in range(g):
            if _better(d, idx, row_best[r], j):
                j = row_best[r]
        chosen[c] = idx[j]
        xj, yj = px[j], py[j]
        w = _band(np.sqrt(d[j]), max(abs(xj), abs(yj)))
        ax = max(0, int(np.floor((xj - w - x0) / cw)))
        bx = min(g - 1, int(np.floor((xj + w - x0) / cw)))
        ay = max(0, int(np.floor((yj - w - y0) / cw)))
        by = min(g - 1, int(np.floor((yj + w - y0) / cw)))
        slack = 1e-9 * (abs(xj) + abs(yj) + cw)
        for yy in range(ay, by + 1):
            row_changed = False
            gy = max(0.0, y0 + yy * cw - yj, yj - (y0 + (yy + 1) * cw)) - slack
            gy = gy * gy if gy > 0.0 else 0.0
            for xx in range(ax, bx + 1):
                cell = yy * g + xx
                b = cell_best[cell]
                if b < 0:
                    continue
                # no point of this cell can come nearer when even the cell's nearest corner is
                # farther from the pick than the cell's farthest point is from the chosen set
                gx = max(0.0, x0 + xx * cw - xj, xj - (x0 + (xx + 1) * cw)) - slack
                if (gx * gx if gx > 0.0 else 0.0) + gy > d[b] * (1.0 + 1e-9):
                    continue
                changed = False
                for t in range(start[cell], start[cell + 1]):
                    dx = px[t] - xj
                    dy = py[t] - yj
                    q = dx * dx + dy * dy
                    if q < d[t]:
                        d[t] = q
                        changed = True
                if changed:
                    cell_best[cell] = _cell_best(d, idx, start, cell)
                    row_changed = True
            if row_changed:
                row_best[yy] = _row_best(d, idx, cell_best, g, yy)
    return np.sort(chosen)


@njit(cache=True)
def downsample(pos: np.ndarray, mu: np.ndarray, consumed: np.ndarray, k: int):
    """Farthest-point selection of k samples seeded at the largest max(μ, 0), and the kept
    samples' consumed coverage with each dropped sample's added to its nearest kept one (in the
    order of the dropped samples, lowest kept index on a tie). Returns (kept indices, consumed)."""
    n = pos.shape[0]
    seed = 0
    for i in range(1, n):
        if max(mu[i], 0.0) > max(mu[seed], 0.0):
            seed = i
    keep = farthest_point(pos, k, seed)
    kept = np.zeros(n, np.bool_)
    kept[keep] = True
    out = consumed[keep].copy()
    moves = False
    for g in range(n):
        if not kept[g]:
            for c in range(consumed.shape[1]):
                if consumed[g, c] > 0:
                    moves = True
    if not moves:
        return keep, out
    for g in range(n):
        if kept[g]:
            continue
        best_d = np.inf
        best_t = 0
        for t in range(keep.shape[0]):
            dx = pos[g, 0] - pos[keep[t], 0]
            dy = pos[g, 1] - pos[keep[t], 1]
            d2 = dx * dx + dy * dy
            if d2 < best_d:
                best_d = d2
                best_t = t
        for c in range(consumed.shape[1]):
            out[best_t, c] += consumed[g, c]
    return keep, out


@njit(cache=True)
def rescale_columns(consumed: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Each agent's column of ``consumed`` scaled to ``target`` (a column summing to 0 stays)."""
    cur = column_sums(consumed)
    out = np.empty_like(consumed)
    for a in range(consumed.shape[1]):
        scale = target[a] / cur[a] if cur[a] > 0 else 1.0
        for j in range(consumed.shape[0]):
            out[j, a] = consumed[j, a] * scale
    return out


def warm() -> None:
    """Compile (or load from the cache) every function with the types Stage C calls them with."""
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 10, (6, 2))
    f, i = np.zeros(6), np.zeros(6, np.int64)
    cons = np.zeros((6, 2))
    from . import cells as _cells
    from .config import D2ocConfig
    cfg = D2ocConfig(n_agents=2)
    g = _cells.grid_for(cfg)
    cm = _cells.build(pos, cfg)
    for k in (0, 3):
        for has_cells in (False, True):
            merge_all(pos, f, f, i, f, f, i, cons, cm.owner, cm.dist, has_cells, pos, f, f, i, f, f,
                      i, cons, np.array([0, 6]), 1.0, k, g.centres, float(g.x0), float(g.y0),
                      float(g.dx), float(g.dy), g.nx, g.ny, float(cfg.support_radius_m),
                      float(g.cell_area_m2))
    downsample(pos, f, cons, 3)
    unify(cons.copy(), f.copy(), f.copy(), f.copy(), f.copy(), i.copy(), f, i, cons, f, f, f, f, i,
          np.arange(6), np.arange(6))
    rescale_columns(cons, np.ones(2))
    nearest_within(pos, pos, 1.0)


@njit(cache=True)
def fold(pos, mu, var, n_obs, sigma_v, last_visit, provenance, consumed,
         p_pos, p_mu, p_var, p_n_obs, p_sigma, p_last, p_prov, p_consumed, offsets, radius):
    """Fold peer sets (concatenated; peer k is rows offsets[k]..offsets[k+1]−1) into one's own
    set, one peer after another: a peer sample closer than ``radius`` to a sample already in the
    accumulated set is unified with it (:func:`unify`), any other is appended. Samples of one
    set are never unified with each other. Returns the accumulated arrays and, per agent, the
    largest coverage total any of the sets reports (counters only grow, so that is the freshest)."""
    n = pos.shape[0]
    cap = n + p_pos.shape[0]
    n_agents = consumed.shape[1]
    a_pos = np.empty((cap, 2))
    a_mu, a_var, a_sig, a_last = np.empty(cap), np.empty(cap), np.empty(cap), np.empty(cap)
    a_n = np.empty(cap, np.int64)
    a_prov = np.empty(cap, np.int64)
    a_cons = np.empty((cap, n_agents))
    a_pos[:n], a_mu[:n], a_var[:n], a_n[:n] = pos, mu, var, n_obs
    a_sig[:n], a_last[:n], a_prov[:n], a_cons[:n] = sigma_v, last_visit, provenance, consumed
    target = column_sums(consumed)
    # exact coordinates of the accumulated set in a hash table (normalized: −0.0 as 0.0), kept
    # up to date as peer samples are appended
    a_norm = np.empty((cap, 2))
    a_norm[:n] = pos + 0.0
    a_bits = a_norm.view(np.uint64)
    p_bits = (p_pos + 0.0).view(np.uint64)
    size = _table_size(cap)
    mask = size - 1
    table = np.full(size, -1, np.int64)
    for i in range(n):
        _insert(table, a_bits, i, mask)
    match = radius > 0
    miss = np.empty(p_pos.shape[0], np.int64)
    m = n
    for k in range(offsets.shape[0] - 1):
        lo, hi = offsets[k], offsets[k + 1]
        s = column_sums(p_consumed[lo:hi])
        for c in range(n_agents):
            if s[c] > target[c]:
                target[c] = s[c]
        hit = np.zeros(hi - lo, np.bool_)
        near = np.zeros(hi - lo, np.intp)
        if m > 0 and match:
            n_miss = _lookup(table, a_bits, p_bits, lo, hi, mask, hit, near, miss)
            _nearest_measured(a_pos, m, p_pos, miss, n_miss, radius, hit, near, lo)
            pi = np.flatnonzero(hit)
            if pi.shape[0]:
                unify(a_cons, a_last, a_sig, a_mu, a_var, a_n, a_last[:m].copy(), a_n[:m].copy(),
                      p_consumed[lo:hi], p_last[lo:hi], p_sigma[lo:hi], p_mu[lo:hi], p_var[lo:hi],
                      p_n_obs[lo:hi], pi, near[pi])
        for r in range(hi - lo):
            if not hit[r]:
                i = lo + r
                a_pos[m] = p_pos[i]
                a_norm[m] = p_pos[i] + 0.0
                a_mu[m], a_var[m], a_n[m], a_sig[m] = p_mu[i], p_var[i], p_n_obs[i], p_sigma[i]
                a_last[m], a_prov[m] = p_last[i], p_prov[i]
                a_cons[m] = p_consumed[i]
                _insert(table, a_bits, m, mask)
                m += 1
    return (a_pos[:m], a_mu[:m], a_var[:m], a_n[:m], a_sig[:m], a_last[:m], a_prov[:m],
            a_cons[:m], target)


@njit(cache=True)
def _block_sum(a, lo, n) -> float:
    """numpy's sum of at most 128 contiguous values: eight accumulators, then the rest."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def pairwise_sum(a, lo, n) -> float:
    """Σ a[lo:lo+n] in the order numpy's ``sum`` of a contiguous float64 array adds: blocks of at
    most 128 by :func:`_block_sum`, halves (cut at a multiple of 8) added pairwise, so the result
    is numpy's to the bit (tested). Iterative: numba's cache does not reload recursive functions
    safely."""
    if n <= 128:
        return _block_sum(a, lo, n)
    # post-order walk of the halving tree with explicit stacks
    seg_lo = np.empty(64, np.int64)
    seg_n = np.empty(64, np.int64)
    seg_state = np.zeros(64, np.int64)  # 0: split pending, 1: left done
    vals = np.empty(64)
    top = 0
    seg_lo[0], seg_n[0], seg_state[0] = lo, n, 0
    nv = 0
    while top >= 0:
        s_lo, s_n = seg_lo[top], seg_n[top]
        if s_n <= 128:
            vals[nv] = _block_sum(a, s_lo, s_n)
            nv += 1
            top -= 1
            continue
        n2 = s_n // 2
        n2 -= n2 % 8
        if seg_state[top] == 0:
            seg_state[top] = 1
            top += 1
            seg_lo[top], seg_n[top], seg_state[top] = s_lo, n2, 0
        elif seg_state[top] == 1:
            seg_state[top] = 2
            top += 1
            seg_lo[top], seg_n[top], seg_state[top] = s_lo + n2, s_n - n2, 0
        else:
            right = vals[nv - 1]
            left = vals[nv - 2]
            nv -= 2
            vals[nv] = left + right
            nv += 1
            top -= 1
    return vals[0]


@njit(cache=True, inline="always")
def _max0(v: float) -> float:
    """numpy's ``maximum(v, 0.0)`` (v itself when v >= 0)."""
    return v if v >= 0.0 else 0.0


@njit(cache=True)
def derive_map(owner, n, cell_area_m2, mu, consumed, area, map_w, ledger) -> None:
    """``samples.derive``'s areas, map weights and ledger, into the given arrays, to the bit:
    A_j = max(cells owned · cell area, cell area / 4); map_w ∝ max(μ, 0)·A (uniform if no mass);
    ledger = R · normalize(max(map_w − c, 0)) with R = max(0, 1 − Σc), or R · map_w when no
    sample has a deficit."""
    cnt = np.zeros(n)
    for c in range(owner.shape[0]):
        if owner[c] >= 0:
            cnt[owner[c]] += 1.0
    q = 0.25 * cell_area_m2
    mass = np.empty(n)
    for j in range(n):
        a = cnt[j] * cell_area_m2
        area[j] = a if a >= q else q
        mass[j] = _max0(mu[j]) * area[j]
    tot = pairwise_sum(mass, 0, n)
    for j in range(n):
        map_w[j] = mass[j] / tot if tot > 0 else 1.0 / n
    c = np.empty(n)
    for j in range(n):
        c[j] = pairwise_sum(consumed[j], 0, consumed.shape[1])
    rem = 1.0 - pairwise_sum(c, 0, n)
    if not rem > 0.0:
        rem = 0.0
    deficit = np.empty(n)
    for j in range(n):
        deficit[j] = _max0(map_w[j] - c[j])
    dsum = pairwise_sum(deficit, 0, n)
    for j in range(n):
        ledger[j] = rem * (deficit[j] / dsum if dsum > 0 else map_w[j])


MERGED = 0
"""``merge_all`` status: the set is complete (cells updated, map derived)."""
REBUILD = 1
"""Too many new samples for an incremental cell update, or no cell map: derive rebuilds it."""
ASK_TREE = 2
"""A lost cell needs the k-d tree (``cells_loops``): update the cells and derive in Python."""
FOLDED = 3
"""Only folded (k = 0, the caller thins the set itself)."""

MAX_INCREMENTAL_NEW = 64
"""Up to this many appended peer samples the cell map is updated incrementally (for more, the
rebuild in ``derive`` is cheaper)."""


@njit(cache=True)
def merge_all(pos, mu, var, n_obs, sigma_v, last_visit, provenance, consumed, owner, dist,
              has_cells, p_pos, p_mu, p_var, p_n_obs, p_sigma, p_last, p_prov, p_consumed,
              offsets, radius, k, centres, x0, y0, dx, dy, nx, ny, support_m, cell_area_m2):
    """The whole merge in one call: :func:`fold`; then (k > 0) farthest-point downsampling to k
    (:func:`downsample`) and each agent's column of consumed coverage rescaled to its best-known
    total (:func:`rescale_columns`); then the cell map (own samples keep their cells, appended
    ones claim theirs: ``cells_loops.update``) and the derived map (:func:`derive_map`).

    Returns (pos, floats, ints, consumed, owner, dist, keep, target, status): ``floats`` rows are
    μ, var, σ_v, last visit, area, map weights, ledger; ``ints`` rows are n_obs and provenance;
    ``keep`` indexes the folded set; ``status`` says how far it got (MERGED, REBUILD, ASK_TREE,
    FOLDED: the rows from area on are filled only for MERGED)."""
    n_own = pos.shape[0]
    (pos, mu, var, n_obs, sigma_v, last_visit, provenance, consumed, target) = fold(
        pos, mu, var, n_obs, sigma_v, last_visit, provenance, consumed,
        p_pos, p_mu, p_var, p_n_obs, p_sigma, p_last, p_prov, p_consumed, offsets, radius)
    m = mu.shape[0]
    status = FOLDED
    if k <= 0:
        keep = np.arange(m)
    else:
        if m > k:
            keep, consumed = downsample(pos, mu, consumed, k)
        else:
            keep = np.arange(m)
        consumed = rescale_columns(consumed, target)
        status = REBUILD
    m = keep.shape[0]
    fl = np.zeros((7, m))
    ints = np.empty((2, m), np.int64)
    p_out = np.empty((m, 2))
    for t in range(m):
        j = keep[t]
        p_out[t, 0], p_out[t, 1] = pos[j, 0], pos[j, 1]
        fl[0, t], fl[1, t], fl[2, t], fl[3, t] = mu[j], var[j], sigma_v[j], last_visit[j]
        ints[0, t], ints[1, t] = n_obs[j], provenance[j]
    g_owner = owner
    g_dist = dist
    n_new = 0
    for t in range(m):
        if keep[t] >= n_own:
            n_new += 1
    if status == REBUILD and has_cells and n_own > 0 and n_new <= MAX_INCREMENTAL_NEW:
        remap = np.full(n_own, -1, np.intp)
        new_idx = np.empty(n_new, np.intp)
        q = 0
        for t in range(m):
            if keep[t] < n_own:
                remap[keep[t]] = t
            else:
                new_idx[q] = t
                q += 1
        g_owner, g_dist, ask = _cells_update(owner, dist, remap, p_out, new_idx, centres, x0, y0,
                                             dx, dy, nx, ny, support_m)
        if ask.shape[0]:
            status = ASK_TREE
        else:
            derive_map(g_owner, m, cell_area_m2, fl[0], consumed, fl[4], fl[5], fl[6])
            status = MERGED
    return p_out, fl, ints, consumed, g_owner, g_dist, keep, target, status
