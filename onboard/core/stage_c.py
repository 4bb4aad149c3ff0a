"""Stage C: merge neighbours' sample sets, unify duplicates, farthest-point downsample, project.

- Only sets from peers within r_c reach this function (the range gate sits in ``comms``; the
  in-process harness and the networked agent both pass gated sets here).
- Unification: a peer's sample closer than ``dedupe_radius_m`` to one of ours is the same sample.
  Its statistics are those of the member with the most readings (a "most-observed wins" rule, so
  re-receiving one's own data through a peer never double counts it); its consumed coverage is
  the per-agent maximum (grow-only counters), and each agent's column is then rescaled to the
  largest total any of the merged sets reports for it (so no coverage is counted twice);
  ``last_visit_s`` is the latest; ``sigma_v`` comes
  from the most recently visited member.
- Downsampling: farthest-point selection (seeded at the sample of largest map mass) keeps N_s
  spatially diverse samples (the paper's rule). With ``merge_thin_excess`` (off by default) a set
  at most ``birth_buffer`` · N_s over N_s (the usual case: peers mostly send back what we hold)
  is thinned by its closest pairs instead, the less-observed member going (``samples.thin_idx``,
  as after births). A dropped sample's consumed coverage moves to its nearest kept one.
- Projection: map weights and ledger are re-derived (non-negative, Σ map = 1, Σ ledger = 1 − Σ c).
- The loops are compiled (``stage_c_loops.merge_all``, numba) and give what the numpy code they
  replaced gave, to the bit (docs/ALGORITHM.md, item 9).
"""
from __future__ import annotations

import logging
import time
from dataclasses import replace

import numpy as np

from . import cells as _cells
from .config import D2ocConfig
from .errors import SampleSetError
from .samples import SampleSet, derive, take, thin_idx

__all__ = ["merge", "downsample", "downsample_idx", "farthest_point_indices", "nearest_within", "warm"]

log = logging.getLogger(__name__)


def _loops():
    """The compiled loops (``stage_c_loops``), imported on first use: numba costs ~0.4 s to import,
    and only the sample map's agents merge."""
    from . import stage_c_loops
    return stage_c_loops


_WARM = False


def warm() -> None:
    """Compile (or load from numba's cache) Stage C's loops now, not inside the first merge: a
    compile takes ~40 s once per install (``scripts/install.sh`` does it), a load ~0.5 s per
    process."""
    global _WARM
    if _WARM:
        return
    t0 = time.perf_counter()
    _loops().warm()
    _WARM = True
    dt = time.perf_counter() - t0
    (log.info if dt > 5.0 else log.debug)("Stage C's compiled loops ready in %.1f s%s", dt,
                                           " (compiled; cached for later runs)" if dt > 5.0 else "")


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


def farthest_point_indices(pos_m: np.ndarray, k: int, seed_index: int = 0) -> np.ndarray:
    """Indices (sorted) of k points chosen by greedy farthest-point selection starting at
    ``seed_index``. Squared distances are (x_i − x_j)² + (y_i − y_j)² in float64; ties go to the
    lowest index (``argmax``'s rule)."""
    n = len(pos_m)
    if k >= n:
        return np.arange(n)
    return _loops().farthest_point(_f64(pos_m).reshape(n, 2), int(k), int(seed_index))


def downsample(s: SampleSet, k: int) -> SampleSet:
    """Farthest-point downsampling to k samples; consumed coverage of the dropped samples moves to
    their nearest kept sample. Derived fields must be refreshed by the caller."""
    return downsample_idx(s, k)[0]


def downsample_idx(s: SampleSet, k: int) -> tuple[SampleSet, np.ndarray]:
    """:func:`downsample` that also returns the kept indices (sorted). The selection is seeded at
    the sample of largest max(μ, 0)."""
    if s.n <= k:
        return s, np.arange(s.n)
    keep_idx, consumed = _loops().downsample(_f64(s.pos_m), _f64(s.mu), _f64(s.consumed), int(k))
    return replace(take(s, keep_idx), consumed=consumed), keep_idx


def merge(own: SampleSet, peers: list[SampleSet], cfg: D2ocConfig) -> SampleSet:
    """Merge gated peer sets into ``own`` and return a valid, derived set of at most N_s samples.

    Peer sets are folded in one after another: a peer sample within ``dedupe_radius_m`` of a
    sample already in the accumulated set is unified with it; any other peer sample is appended.
    Samples of one set are never unified with each other (their own renewal keeps them apart).
    """
    peers = [p for p in peers if p.n > 0]
    if not peers:
        return own
    L = _loops()
    n_own = own.n
    n_agents = own.consumed.shape[1] if own.consumed.ndim == 2 else -1
    for s in [own] + peers:  # the compiled loops trust shapes: a wrong one must not reach them
        _check_shapes(s, n_agents)
    if len(peers) == 1:
        p = peers[0]
        cat = [getattr(p, k) for k in _MERGED]
    else:
        cat = [np.concatenate([getattr(p, k) for p in peers]) for k in _MERGED]
    ends = [0]
    for p in peers:
        ends.append(ends[-1] + p.n)
    offsets = np.array(ends, np.int64)
    thin = cfg.merge_thin_excess
    grid = _cells.loop_grid(cfg)
    cm = own.cells
    has_cells = cm is not None and len(cm.owner) == len(grid[0])
    owner = np.ascontiguousarray(cm.owner, dtype=np.intp) if has_cells else _NO_CELLS
    dist = np.ascontiguousarray(cm.dist, dtype=np.float64) if has_cells else _NO_DIST
    # the best-known coverage total of each agent's column comes back as ``target``: counters only
    # grow, so the largest report is the freshest one
    pos, fl, ints, consumed, owner, dist, keep_idx, target, status = L.merge_all(
        *_typed([getattr(own, k) for k in _MERGED]), owner, dist, has_cells, *_typed(cat), offsets,
        float(cfg.dedupe_radius_m), 0 if thin else cfg.n_samples, *grid)
    mu, var, sigma_v, last, area, map_w, ledger = fl
    n_obs, prov = ints
    if status == L.MERGED:
        return SampleSet(pos, mu, var, n_obs, sigma_v, last, prov, consumed, area, map_w, ledger,
                         _cells.CellMap(owner, dist))
    acc = SampleSet(pos, mu, var, n_obs, sigma_v, last, prov, consumed, area, map_w, ledger)
    if status == L.FOLDED:  # merge_thin_excess: a union a few over is thinned, not downsampled
        excess = acc.n - cfg.n_samples
        if 0 < excess <= int(cfg.n_samples * cfg.birth_buffer):
            # a few over (peers mostly send back what we hold): thin as renewal does after births
            acc, keep_idx = thin_idx(acc, cfg.n_samples)
        elif excess > 0:
            acc, keep_idx = downsample_idx(acc, cfg.n_samples)
        acc = replace(acc, consumed=L.rescale_columns(_f64(acc.consumed), target))
    if has_cells and n_own and (keep_idx >= n_own).sum() <= L.MAX_INCREMENTAL_NEW:
        acc = replace(acc, cells=_cells_after(cm, n_own, keep_idx, acc.pos_m, cfg))
    return derive(acc, cfg)


def _check_shapes(s: SampleSet, n_agents: int) -> None:
    shape = s.pos_m.shape
    n1 = shape[:1]
    if not (len(shape) == 2 and shape[1] == 2 and s.consumed.shape == (shape[0], n_agents)
            and s.mu.shape == n1 and s.var.shape == n1 and s.n_obs.shape == n1
            and s.sigma_v.shape == n1 and s.last_visit_s.shape == n1 and s.provenance.shape == n1):
        raise SampleSetError(f"merge: a sample set's arrays disagree in shape (pos {s.pos_m.shape}, "
                             f"consumed {s.consumed.shape}, {n_agents} agents expected)")


_NO_CELLS = np.zeros(0, np.intp)
_NO_DIST = np.zeros(0)
_MERGED = ("pos_m", "mu", "var", "n_obs", "sigma_v", "last_visit_s", "provenance", "consumed")
"""The fields a merge folds, in ``stage_c_loops.fold``'s order (the rest are derived after)."""
_INT_FIELDS = (3, 6)


def _typed(arrays: list) -> list:
    """``_MERGED`` arrays as the compiled loops take them: C-ordered float64, int64 counts."""
    return [np.ascontiguousarray(a, dtype=np.int64 if i in _INT_FIELDS else np.float64)
            for i, a in enumerate(arrays)]


def _cells_after(cm, n_own: int, keep_idx: np.ndarray, pos_m: np.ndarray, cfg: D2ocConfig):
    """The merged set's cell map from one's own: own samples keep their cells and a few appended
    peer samples claim theirs incrementally (for many, the rebuild in ``derive`` is cheaper)."""
    remap = np.full(n_own, -1, np.intp)
    is_own = keep_idx < n_own
    remap[keep_idx[is_own]] = np.flatnonzero(is_own)
    return _cells.update(cm, remap, pos_m, np.flatnonzero(~is_own), cfg)


def nearest_within(ref_m: np.ndarray, query_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """For each query point: whether a reference point lies closer than ``radius_m``, and the
    index of the nearest one (lowest index on a tie; meaningless where there is none). The same
    answer as ``cKDTree(ref_m).query(query_m, distance_upper_bound=radius_m)`` up to exact ties.
    Peers mostly send back samples we hold, at bit-identical positions (distance 0)."""
    ref, q = _f64(ref_m).reshape(-1, 2), _f64(query_m).reshape(-1, 2)
    return _loops().nearest_within(ref, q, float(radius_m))
