"""Stage C's merge and the cell map's incremental update as numpy code, the way they were before
their loops were compiled (session 14): the reference ``tests/core/test_stage_c_loops.py`` holds
the compiled versions to, bit for bit. Kept verbatim apart from the imports."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from onboard.core.cells import CellMap, Grid, grid_for
from onboard.core.config import D2ocConfig
from onboard.core.samples import SampleSet, concat, derive, drop_to, take, thin_idx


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


def cells_update(cm: CellMap, remap: np.ndarray, pos_new: np.ndarray, new_idx: np.ndarray,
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



_FULL_MATRIX_MAX_POINTS = 800
"""Up to this many points the squared distances are computed all at once (one C pass, then two
numpy calls per pick); above it row by row (the n × n matrix would cost more than it saves)."""


def farthest_point_indices(pos_m: np.ndarray, k: int, seed_index: int = 0) -> np.ndarray:
    """Indices of k points chosen by greedy farthest-point selection starting at ``seed_index``.

    Both code paths compute each squared distance as (x_i − x_j)² + (y_i − y_j)² in float64, so
    they choose the same points (ties go to the lowest index, ``argmax``'s rule)."""
    n = len(pos_m)
    if k >= n:
        return np.arange(n)
    chosen = np.empty(k, np.intp)
    chosen[0] = seed_index
    if n <= _FULL_MATRIX_MAX_POINTS:
        p = np.ascontiguousarray(pos_m, dtype=float)
        dmat = cdist(p, p, "sqeuclidean")
        d = dmat[seed_index].copy()
        for i in range(1, k):
            j = int(d.argmax())
            chosen[i] = j
            np.minimum(d, dmat[j], out=d)
        return np.sort(chosen)
    x = np.ascontiguousarray(pos_m[:, 0], dtype=float)
    y = np.ascontiguousarray(pos_m[:, 1], dtype=float)
    d = (x - x[seed_index]) ** 2 + (y - y[seed_index]) ** 2
    tx, ty = np.empty_like(d), np.empty_like(d)
    for i in range(1, k):
        j = int(d.argmax())
        chosen[i] = j
        np.subtract(x, x[j], out=tx)
        np.multiply(tx, tx, out=tx)
        np.subtract(y, y[j], out=ty)
        np.multiply(ty, ty, out=ty)
        tx += ty
        np.minimum(d, tx, out=d)
    return np.sort(chosen)


def downsample(s: SampleSet, k: int) -> SampleSet:
    """Farthest-point downsampling to k samples; consumed coverage of the dropped samples moves to
    their nearest kept sample. Derived fields must be refreshed by the caller."""
    return downsample_idx(s, k)[0]


def downsample_idx(s: SampleSet, k: int) -> tuple[SampleSet, np.ndarray]:
    """:func:`downsample` that also returns the kept indices (sorted)."""
    if s.n <= k:
        return s, np.arange(s.n)
    mass = np.maximum(s.mu, 0.0)
    keep_idx = farthest_point_indices(s.pos_m, k, int(np.argmax(mass)))
    return drop_to(s, keep_idx), keep_idx


def merge(own: SampleSet, peers: list[SampleSet], cfg: D2ocConfig) -> SampleSet:
    """Merge gated peer sets into ``own`` and return a valid, derived set of at most N_s samples.

    Peer sets are folded in one after another: a peer sample within ``dedupe_radius_m`` of a
    sample already in the accumulated set is unified with it; any other peer sample is appended.
    Samples of one set are never unified with each other (their own renewal keeps them apart).
    """
    peers = [p for p in peers if p.n > 0]
    if not peers:
        return own
    # the best-known coverage total of each agent's column: counters only grow, so the largest
    # report is the freshest one
    col_target = np.max(np.stack([own.consumed.sum(axis=0)] + [p.consumed.sum(axis=0) for p in peers]), axis=0)
    n_own = own.n
    acc = own
    for peer in peers:
        if acc.n == 0:
            acc = peer
            continue
        hit, near = nearest_within(acc.pos_m, peer.pos_m, cfg.dedupe_radius_m)
        if hit.any():
            acc = _unify(acc, peer, np.flatnonzero(hit), near[hit])
        if (~hit).any():
            acc = concat([acc, take(peer, np.flatnonzero(~hit))])
    keep_idx = np.arange(acc.n)
    excess = acc.n - cfg.n_samples
    if cfg.merge_thin_excess and 0 < excess <= int(cfg.n_samples * cfg.birth_buffer):
        # a few over (peers mostly send back what we hold): thin as renewal does after births
        acc, keep_idx = thin_idx(acc, cfg.n_samples)
    elif excess > 0:
        acc, keep_idx = downsample_idx(acc, cfg.n_samples)
    acc = _rescale_columns(acc, col_target)
    if own.cells is not None and n_own and (keep_idx >= n_own).sum() <= 64:
        # own samples keep their cells; a few appended peer samples claim theirs incrementally
        # (for many, the rebuild in derive is cheaper)
        remap = np.full(n_own, -1, np.intp)
        is_own = keep_idx < n_own
        remap[keep_idx[is_own]] = np.flatnonzero(is_own)
        acc = replace(acc, cells=cells_update(own.cells, remap, acc.pos_m, np.flatnonzero(~is_own), cfg))
    return derive(acc, cfg)


_BRUTE_FORCE_MAX_PAIRS = 40_000
"""Up to this many (query, reference) pairs the distances are computed directly, not through a tree."""


def nearest_within(ref_m: np.ndarray, query_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """For each query point: whether a reference point lies closer than ``radius_m``, and the
    index of the nearest one (meaningless where there is none). The same answer as
    ``cKDTree(ref_m).query(query_m, distance_upper_bound=radius_m)`` up to exact ties.

    Peers mostly send back samples we hold, at bit-identical positions (they travel as float64),
    so those are matched on their exact coordinates by one sort and a binary search; only the rest
    are measured, directly when they are few, else through a k-d tree."""
    n, m = len(ref_m), len(query_m)
    hit = np.zeros(m, bool)
    near = np.zeros(m, np.intp)
    if n == 0 or m == 0:
        return hit, near
    kr = np.ascontiguousarray(ref_m, dtype=np.float64).view(np.complex128).ravel()
    kq = np.ascontiguousarray(query_m, dtype=np.float64).view(np.complex128).ravel()
    order = np.argsort(kr, kind="stable")
    j = np.minimum(np.searchsorted(kr[order], kq), n - 1)
    same = (kr[order[j]] == kq) & (radius_m > 0)
    hit[same] = True
    near[same] = order[j[same]]
    rest = np.flatnonzero(~same)
    if len(rest) == 0:
        return hit, near
    if len(rest) * n <= _BRUTE_FORCE_MAX_PAIRS:
        d2 = cdist(np.asarray(query_m, float)[rest], np.asarray(ref_m, float), "sqeuclidean")
        best = d2.argmin(axis=1)
        dist = np.sqrt(d2[np.arange(len(rest)), best])
    else:
        dist, best = cKDTree(ref_m).query(np.asarray(query_m, float)[rest])
    ok = dist < radius_m  # strict, as the tree's distance_upper_bound
    hit[rest[ok]] = True
    near[rest[ok]] = best[ok]
    return hit, near


def _rescale_columns(s: SampleSet, target: np.ndarray) -> SampleSet:
    """Scale each agent's column of ``consumed`` to its best-known total. Appending a peer's
    sample next to one that already absorbed the peer's coverage (after a downsample) would
    otherwise count that coverage twice; unifying different lineages by max would lose some."""
    cur = s.consumed.sum(axis=0)
    scale = np.where(cur > 0, target / np.where(cur > 0, cur, 1.0), 1.0)
    return replace(s, consumed=s.consumed * scale[None, :])


def _unify(acc: SampleSet, peer: SampleSet, pi: np.ndarray, ai: np.ndarray) -> SampleSet:
    """Unify peer samples ``pi`` with accumulated samples ``ai`` (several may map to one)."""
    consumed = acc.consumed.copy()
    last_visit = acc.last_visit_s.copy()
    newer = peer.last_visit_s[pi] > last_visit[ai]
    sigma_v = acc.sigma_v.copy()
    sigma_v[ai[newer]] = peer.sigma_v[pi[newer]]
    mu, var, n_obs = acc.mu.copy(), acc.var.copy(), acc.n_obs.copy()
    better = peer.n_obs[pi] > n_obs[ai]  # most-observed wins (idempotent under re-exchange)
    one_to_one = len(ai) < 2 or bool(np.all(np.diff(np.sort(ai)) > 0))
    if one_to_one:  # the usual case: plain gathers and scatters
        consumed[ai] = np.maximum(consumed[ai], peer.consumed[pi])
        last_visit[ai] = np.maximum(last_visit[ai], peer.last_visit_s[pi])
        aj, pk = ai[better], pi[better]
        mu[aj], var[aj], n_obs[aj] = peer.mu[pk], peer.var[pk], peer.n_obs[pk]
        return replace(acc, consumed=consumed, last_visit_s=last_visit, sigma_v=sigma_v, mu=mu,
                       var=var, n_obs=n_obs)
    np.maximum.at(consumed, ai, peer.consumed[pi])
    np.maximum.at(last_visit, ai, peer.last_visit_s[pi])
    if better.any():
        aj, pk = ai[better], pi[better]
        order = np.lexsort((-peer.n_obs[pk], aj))  # per target, the most-observed peer first
        aj, pk = aj[order], pk[order]
        first = np.ones(len(aj), bool)
        first[1:] = aj[1:] != aj[:-1]
        aj, pk = aj[first], pk[first]
        mu[aj], var[aj], n_obs[aj] = peer.mu[pk], peer.var[pk], peer.n_obs[pk]
    return replace(acc, consumed=consumed, last_visit_s=last_visit, sigma_v=sigma_v, mu=mu,
                   var=var, n_obs=n_obs)
