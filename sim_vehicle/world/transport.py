"""Exact squared-Euclidean optimal-transport cost between two weighted point sets in the plane.

The metrics' W2 solves transport problems of 1 500 points against ~4 000 grid cells: a dense
network simplex (``ot.emd2``) on all 6 M arcs takes seconds. This solver gets the same optimum
from a few restricted problems:

1. Coarsen the larger side (points binned to a grid twice their spacing, each bin one point at
   its centre of mass) and solve that smaller problem the same way, down to a size the dense
   simplex solves at once.
2. Carry the coarse problem's dual potential of the side that was not coarsened up, and give the
   coarsened side's fine points theirs by the c-transform ``v_j = min_i (C_ij - u_i)``.
3. Solve the fine problem on a sparse arc set (POT's sparse network simplex, warm-started from
   those potentials): for each point its arcs of least reduced cost, plus one feasible coupling
   so the restricted problem always has a solution.
4. Price every arc with the new potentials. Arcs of negative reduced cost join the set and the
   problem is solved again; when none is left the potentials are feasible for the full problem,
   so by LP duality the restricted optimum is the full optimum (the certificate).

The pricing tolerance is ``PRICE_TOL_REL`` of the largest arc cost, so the value's gap to the
optimum is at most that (with unit total mass): 1e-11 of the largest squared distance, about the
precision of the network simplex itself (POT's dense solution leaves reduced costs of -4e-7 m² on
a 200 m domain; the tests hold the two to 1e-9 relative, missions' W2s agree to 1e-14-1e-10 m). If the loop ever stalls, the dense simplex
finishes from the current potentials (also if the solver left a violated arc of its own set):
never a heuristic value.
"""
from __future__ import annotations

import logging

import numpy as np

__all__ = ["transport_cost"]

log = logging.getLogger(__name__)

DENSE_MAX_ARCS = 300_000
"""Problems with at most this many arcs go to the dense network simplex directly."""
ROW_ARCS = 24
"""Arcs of least reduced cost each point of a starts with."""
COL_ARCS = 2
"""Arcs of least reduced cost each point of b starts with."""
ADD_PER_ROW = 4
"""Most negative arcs a violating point adds per pricing round."""
MAX_ROUNDS = 40
"""Pricing rounds before the dense simplex finishes the job (3-10 were needed on missions)."""
PRICE_TOL_REL = 1e-11
"""Reduced costs above -PRICE_TOL_REL * max cost count as non-negative."""
_MAX_ITER = 20_000_000


def transport_cost(a_pts: np.ndarray, a_w: np.ndarray, b_pts: np.ndarray, b_w: np.ndarray) -> float:
    """The optimal transport cost (sum of mass x squared distance) between two weighted point
    sets. Weights must be positive and each sum to 1 (``metrics.w2_points`` prepares them)."""
    a_pts = np.ascontiguousarray(a_pts, float)
    b_pts = np.ascontiguousarray(b_pts, float)
    a_w = np.ascontiguousarray(a_w, float)
    b_w = np.ascontiguousarray(b_w, float)
    return _solve(a_pts, a_w, b_pts, b_w)[0]


def _dense(a_w, b_w, cost, potentials=None):
    import ot  # POT loads torch through its backends (~3 s): only when a W2 is computed

    kw = {} if potentials is None else {"potentials_init": potentials}
    val, lg = ot.emd2(a_w, b_w, cost, numItermax=_MAX_ITER, log=True, center_dual=False, **kw)
    if lg["warning"] is not None:
        raise ArithmeticError(f"network simplex: {lg['warning']}")
    return float(val), lg["u"], lg["v"]


def _solve(a_pts, a_w, b_pts, b_w):
    """(cost, u, v): the optimum and dual potentials of both sides."""
    import ot

    n, m = len(a_w), len(b_w)
    cost = ot.dist(a_pts, b_pts, metric="sqeuclidean")
    if n * m <= DENSE_MAX_ARCS or min(n, m) < 8:
        return _dense(a_w, b_w, cost)
    if m >= n:
        bc_pts, bc_w = _coarsen(b_pts, b_w)
        if len(bc_w) > 0.8 * m:  # the points do not bin (spread out): no gain from a level
            return _dense(a_w, b_w, cost)
        _, u, _ = _solve(a_pts, a_w, bc_pts, bc_w)
        v = (cost - u[:, None]).min(axis=0)
    else:
        ac_pts, ac_w = _coarsen(a_pts, a_w)
        if len(ac_w) > 0.8 * n:
            return _dense(a_w, b_w, cost)
        _, _, v = _solve(ac_pts, ac_w, b_pts, b_w)
        u = (cost - v[None, :]).min(axis=1)
    return _restricted(a_w, b_w, cost, u, v)


def _coarsen(pts: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bin the points to a grid twice their mean spacing; one point per bin at its centre of mass."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    area = max(float(np.prod(np.maximum(hi - lo, 1e-9))), 1e-18)
    h = 2.0 * np.sqrt(area / len(pts))
    key = np.floor((pts - lo) / h).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    mass = np.bincount(inv, weights=w)
    centre = np.column_stack([np.bincount(inv, weights=w * pts[:, 0]),
                              np.bincount(inv, weights=w * pts[:, 1])]) / mass[:, None]
    return centre, mass


def _restricted(a_w, b_w, cost, u, v):
    """Column generation from potentials (u, v): solve on a sparse arc set, price all arcs, add
    the violated ones, until the potentials are feasible everywhere (then the value is optimal)."""
    from ot.lp.emd_wrap import emd_c_sparse

    n, m = cost.shape
    tol = PRICE_TOL_REL * float(cost.max())
    red = cost - u[:, None] - v[None, :]
    mask = np.zeros((n, m), bool)
    k = min(ROW_ARCS, m - 1)
    mask[np.repeat(np.arange(n), k), np.argpartition(red, k, axis=1)[:, :k].ravel()] = True
    kc = min(COL_ARCS, n - 1)
    near = np.argpartition(red, kc, axis=0)[:kc, :]
    mask[near.ravel(), np.tile(np.arange(m), kc)] = True
    ci, cj = _feasible_coupling(a_w, b_w, red.argmin(axis=0))
    mask[ci, cj] = True
    r, c = np.nonzero(mask)
    r, c = r.astype(np.uint64), c.astype(np.uint64)
    for rnd in range(MAX_ROUNDS):
        _, _, _, val, u, v, code = emd_c_sparse(a_w, b_w, r, c, cost[r, c], _MAX_ITER, u, v)
        if code != 1:  # 1 = OPTIMAL; the coupling's arcs make the problem feasible
            raise ArithmeticError(f"sparse network simplex ended with code {code}")
        red = np.subtract(cost, u[:, None], out=red)
        red -= v[None, :]
        bad = red < -tol
        rows = np.flatnonzero(bad.any(axis=1))
        log.debug("transport %dx%d round %d: %d arcs, %d rows violated", n, m, rnd, len(r), rows.size)
        if rows.size == 0:
            return float(val), u, v
        sub = np.where(bad[rows], red[rows], 0.0)
        ka = min(ADD_PER_ROW, m - 1)
        cols = np.argpartition(sub, ka, axis=1)[:, :ka]
        take = np.take_along_axis(sub, cols, axis=1) < -tol
        ar, ac = np.repeat(rows, ka)[take.ravel()], cols[take]
        new = ~mask[ar, ac]
        if not new.any():  # violated arcs the solver already had: not a certificate, go dense
            break
        mask[ar[new], ac[new]] = True
        r = np.concatenate([r, ar[new].astype(np.uint64)])
        c = np.concatenate([c, ac[new].astype(np.uint64)])
    log.warning("transport %dx%d: no certificate after %d pricing rounds; finishing densely", n, m, rnd + 1)
    return _dense(a_w, b_w, cost, (u, v))


def _feasible_coupling(a_w, b_w, b_order_key):
    """Arcs of the monotone coupling of a (in index order) and b (in ``b_order_key`` order): a
    feasible plan with at most n + m - 1 arcs, so the restricted problem always has a solution."""
    ib = np.argsort(b_order_key, kind="stable")
    ca = np.cumsum(a_w)
    cb = np.cumsum(b_w[ib])
    top = max(ca[-1], cb[-1])
    ca[-1] = cb[-1] = top
    edges = np.union1d(ca, cb)
    mid = 0.5 * (np.concatenate([[0.0], edges[:-1]]) + edges)
    i = np.minimum(np.searchsorted(ca, mid), len(ca) - 1)
    j = np.minimum(np.searchsorted(cb, mid), len(cb) - 1)
    return i, ib[j]
