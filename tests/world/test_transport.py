"""The multiscale transport solver against POT's dense network simplex: the same optimum."""
from __future__ import annotations

import logging
from unittest import mock

import numpy as np
import ot
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim_vehicle.world import transport
from sim_vehicle.world.transport import transport_cost


def _dense(a, aw, b, bw):
    return float(ot.emd2(aw, bw, ot.dist(a, b), numItermax=10**8))


def _unit(w):
    w = np.asarray(w, float)
    return w / w.sum()


def _grid(n_side, cell_m, origin=(0.0, 0.0)):
    xs = origin[0] + cell_m * (np.arange(n_side) + 0.5)
    ys = origin[1] + cell_m * (np.arange(n_side) + 0.5)
    return np.array([(x, y) for y in ys for x in xs])


def _plume_masses(pts, centres, widths):
    d = sum(np.exp(-np.sum((pts - c) ** 2, axis=1) / (2 * s * s)) for c, s in zip(centres, widths))
    return _unit(d + 1e-6)


def _spy_restricted(calls):
    real = transport._restricted

    def spy(*a, **kw):
        calls.append(a[2].shape)
        return real(*a, **kw)
    return spy


def test_map_against_a_plume_grid_through_the_sparse_levels():
    """A 300-point map against a 70 x 70 grid (1.5 M arcs): the certificate path, same value."""
    rng = np.random.default_rng(0)
    g = _grid(70, 2.0)
    gm = _plume_masses(g, [(40, 50), (100, 90)], [8.0, 15.0])
    pts = np.vstack([rng.normal((40, 50), 10, (150, 2)), rng.normal((110, 80), 20, (150, 2))])
    w = _unit(rng.random(300))
    calls = []
    with mock.patch.object(transport, "_restricted", _spy_restricted(calls)):
        got = transport_cost(pts, w, g, gm)
    assert (300, 4900) in calls  # the full problem went through pricing, not one dense solve
    assert got == pytest.approx(_dense(pts, w, g, gm), rel=1e-9)


def test_more_points_than_cells_and_transport_far_across_the_domain():
    """2 000 equal-weight trajectory points in one corner against mass in the other corner."""
    rng = np.random.default_rng(1)
    g = _grid(25, 4.0)
    gm = _plume_masses(g, [(85, 85)], [6.0])
    pts = rng.uniform(0, 30, (2000, 2))
    w = np.full(2000, 1 / 2000)
    calls = []
    with mock.patch.object(transport, "_restricted", _spy_restricted(calls)):
        got = transport_cost(pts, w, g, gm)
    assert (2000, 625) in calls
    assert got == pytest.approx(_dense(pts, w, g, gm), rel=1e-9)


def test_degenerate_lattices_with_ties():
    """A grid against itself shifted by half a cell: every point has tied nearest cells."""
    g = _grid(40, 2.0)
    h = _grid(40, 2.0, origin=(1.0, 1.0))[:900]
    gw, hw = _unit(np.ones(len(g))), _unit(np.ones(len(h)))
    with mock.patch.object(transport, "DENSE_MAX_ARCS", 10_000):
        got = transport_cost(h, hw, g, gw)
    assert got == pytest.approx(_dense(h, hw, g, gw), rel=1e-9)
    # and against itself the optimum is exactly zero cost
    with mock.patch.object(transport, "DENSE_MAX_ARCS", 10_000):
        assert transport_cost(g, gw, g, gw) == pytest.approx(0.0, abs=1e-9)


def test_the_potentials_certify_the_optimum():
    """The returned potentials are dual feasible on every arc and their dual value equals the
    primal cost: the LP certificate the solver stops on."""
    rng = np.random.default_rng(2)
    g = _grid(50, 2.0)
    gm = _plume_masses(g, [(30, 60)], [12.0])
    pts = rng.normal((60, 40), 15, (400, 2))
    w = _unit(rng.random(400))
    val, u, v = transport._solve(pts, w, g, gm)
    red = ot.dist(pts, g) - u[:, None] - v[None, :]
    assert red.min() >= -1e-9 * ot.dist(pts, g).max()
    assert float(w @ u + gm @ v) == pytest.approx(val, rel=1e-9)


def test_a_stalled_pricing_loop_finishes_densely_with_the_exact_value(caplog):
    rng = np.random.default_rng(3)
    g = _grid(60, 2.0)
    gm = _plume_masses(g, [(60, 60)], [10.0])
    pts = rng.uniform(0, 120, (300, 2))
    w = _unit(rng.random(300))
    with mock.patch.object(transport, "MAX_ROUNDS", 1), caplog.at_level(logging.WARNING):
        got = transport_cost(pts, w, g, gm)
    assert "finishing densely" in caplog.text
    assert got == pytest.approx(_dense(pts, w, g, gm), rel=1e-9)


def test_points_that_do_not_bin_go_to_the_dense_solve():
    rng = np.random.default_rng(4)
    a, b = rng.uniform(0, 100, (200, 2)), rng.uniform(0, 100, (300, 2))
    aw, bw = _unit(rng.random(200)), _unit(rng.random(300))
    calls = []
    with mock.patch.object(transport, "DENSE_MAX_ARCS", 1000), \
            mock.patch.object(transport, "_coarsen", lambda p, w: (p, w)), \
            mock.patch.object(transport, "_restricted", _spy_restricted(calls)):
        got = transport_cost(a, aw, b, bw)
    assert calls == []
    assert got == pytest.approx(_dense(a, aw, b, bw), rel=1e-12)


def test_feasible_coupling_moves_all_mass_along_its_arcs():
    rng = np.random.default_rng(5)
    aw, bw = _unit(rng.random(37)), _unit(rng.random(53))
    i, j = transport._feasible_coupling(aw, bw, rng.integers(0, 37, 53))
    assert len(i) <= 37 + 53 - 1
    # its arcs admit a plan: the sparse solver finds one on exactly these arcs
    from ot.lp.emd_wrap import emd_c_sparse
    cost = rng.random((37, 53))
    *_, code = emd_c_sparse(aw, bw, i.astype(np.uint64), j.astype(np.uint64), cost[i, j], 10**6)
    assert code == 1


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(8, 120), m=st.integers(8, 160),
       spread=st.sampled_from([1.0, 10.0, 100.0]), lattice=st.booleans())
def test_same_optimum_as_the_dense_simplex(seed, n, m, spread, lattice):
    """Small problems forced through every level (dense threshold lowered to 64 arcs)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(0, spread, (n, 2))
    b = rng.uniform(-spread, spread, (m, 2))
    if lattice:  # ties: points on a coarse lattice, some repeated
        a = np.round(a / spread * 3) * spread / 3
        b = np.round(b / spread * 3) * spread / 3
    aw, bw = _unit(rng.random(n) + 0.01), _unit(rng.random(m) + 0.01)
    with mock.patch.object(transport, "DENSE_MAX_ARCS", 64):
        got = transport_cost(a, aw, b, bw)
    want = _dense(a, aw, b, bw)
    assert got == pytest.approx(want, rel=1e-9, abs=1e-12 * spread * spread)


def test_a_solver_answer_that_fails_its_own_pricing_is_not_taken(caplog):
    """If the sparse solver returned potentials that violate arcs of its own set, the loop must not
    take its value: the dense simplex finishes (here the solver is made to lie: wrong value, and
    potentials shifted so some arcs price negative)."""
    from ot.lp import emd_wrap
    real = emd_wrap.emd_c_sparse

    def lying(*a):
        fs, ft, fv, val, u, v, code = real(*a)
        return fs, ft, fv, val + 1.0, u + 0.5 * np.ptp(u), v, code

    rng = np.random.default_rng(6)
    g = _grid(60, 2.0)
    gm = _plume_masses(g, [(50, 70)], [9.0])
    pts = rng.normal((70, 50), 12, (300, 2))
    w = _unit(rng.random(300))
    with mock.patch.object(emd_wrap, "emd_c_sparse", lying), caplog.at_level(logging.WARNING):
        got = transport_cost(pts, w, g, gm)
    assert "finishing densely" in caplog.text
    assert got == pytest.approx(_dense(pts, w, g, gm), rel=1e-9)
