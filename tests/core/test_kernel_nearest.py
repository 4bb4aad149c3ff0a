"""The drive's nearest-point search (``kernel_loops.nearest_index`` behind
``kernel_drive.nearest_point``): the nearest point by brute force, the lowest index and a tie flag
on exact ties, and the k-d tree's answer everywhere (what the drive asked before)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from onboard.core.kernel import _loops, grid_for
from onboard.core.kernel_drive import lloyd, nearest_point


def _layout(kind: str, n: int, rng) -> np.ndarray:
    if kind == "uniform":
        return rng.uniform(0, 200, (n, 2))
    if kind == "lattice":          # points on cell centres: many exact ties
        return (np.floor(rng.uniform(0, 50, (n, 2))) + 0.5) * 4.0
    if kind == "clustered":
        return np.vstack([rng.normal(60, 3, (n // 2 + 1, 2)), rng.uniform(0, 200, (n // 2, 2))])[:n]
    if kind == "duplicates":
        return np.repeat(rng.uniform(0, 200, (max(1, n // 3), 2)), 3, axis=0)[:max(n, 1)]
    if kind == "line":             # zero extent in y
        return np.column_stack([rng.uniform(0, 200, n), np.full(n, 50.0)])
    if kind == "one":
        return rng.uniform(0, 200, (1, 2))
    raise AssertionError(kind)


KINDS = ["uniform", "lattice", "clustered", "duplicates", "line", "one"]


def _queries(rng) -> np.ndarray:
    cells = grid_for((0.0, 200.0, 0.0, 200.0), 4.0).centres
    return np.vstack([cells, rng.uniform(-80, 280, (300, 2))])  # and some far outside the points


@pytest.mark.parametrize("kind", KINDS)
def test_nearest_index_is_the_brute_force_nearest_with_ties_flagged(kind):
    rng = np.random.default_rng(KINDS.index(kind))
    for _ in range(6):
        pts = _layout(kind, int(rng.integers(2, 320)), rng)
        q = _queries(rng)
        idx, tie = _loops().nearest_index(pts, q)
        dx = q[:, None, 0] - pts[None, :, 0]
        dy = q[:, None, 1] - pts[None, :, 1]
        d2 = dx * dx + dy * dy
        best = d2.min(axis=1)
        assert np.array_equal(idx, d2.argmin(axis=1))  # argmin: the lowest index on a tie
        assert np.array_equal(tie, (d2 == best[:, None]).sum(axis=1) > 1)


@pytest.mark.parametrize("kind", KINDS)
def test_nearest_point_gives_the_k_d_tree_answer(kind):
    rng = np.random.default_rng(10 + KINDS.index(kind))
    for _ in range(6):
        pts = _layout(kind, int(rng.integers(2, 320)), rng)
        q = _queries(rng)
        assert np.array_equal(nearest_point(pts, q), cKDTree(pts).query(q)[1])


def test_lloyd_on_a_lattice_is_what_the_k_d_tree_gave():
    """Points reseeded on cell centres tie often; the partition is still the k-d tree's."""
    rng = np.random.default_rng(7)
    g = grid_for((0.0, 200.0, 0.0, 200.0), 4.0)
    pts = _layout("lattice", 300, rng)
    mass = rng.random(g.n_cells)
    p, w = lloyd(pts, g.centres, mass, 3)
    ref = pts.copy()
    for _ in range(3):  # the same iterations with the k-d tree's partition
        prev = ref.copy()
        lab = cKDTree(prev).query(g.centres)[1]
        m = np.bincount(lab, weights=mass, minlength=len(ref))
        ok = m > 0
        for d in range(2):
            s = np.bincount(lab, weights=mass * g.centres[:, d], minlength=len(ref))
            ref[ok, d] = s[ok] / m[ok]
        empty = np.flatnonzero(~ok)
        if len(empty):
            worst = np.argsort(-(((g.centres - prev[lab]) ** 2).sum(axis=1) * mass), kind="stable")
            ref[empty] = g.centres[worst[: len(empty)]]
    assert np.array_equal(p, ref)


def test_nearest_point_needs_a_point():
    with pytest.raises(ValueError, match="at least one point"):
        nearest_point(np.zeros((0, 2)), np.zeros((3, 2)))
