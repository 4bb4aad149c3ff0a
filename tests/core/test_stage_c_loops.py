"""Stage C's compiled loops give what the numpy code before them gave, bit for bit.

The reference (``stage_c_reference``) is the session-13 numpy merge and cell-map update, kept
verbatim. Bit-identical merges mean identical flights: the paper's figures and every sweep are
unchanged by the speed-up.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import stage_c_reference as ref
from onboard.core import D2ocConfig, derive, from_prior, merge
from onboard.core import cells as C
from onboard.core import stage_c_loops as L
from onboard.core.samples import concat, take
from onboard.core.stage_c import farthest_point_indices, nearest_within

CFG = D2ocConfig(n_agents=3)
FIELDS = ("pos_m", "mu", "var", "n_obs", "sigma_v", "last_visit_s", "provenance", "consumed",
          "area_m2", "map_w", "ledger")


def _assert_same_set(got, want):
    for k in FIELDS:
        a, b = getattr(got, k), getattr(want, k)
        assert a.shape == b.shape, k
        assert np.array_equal(a, b), k
        if a.dtype.kind == "f":  # −0.0 and 0.0 compare equal; their bits must agree too
            assert np.array_equal(np.signbit(a), np.signbit(b)), k
    assert (got.cells is None) == (want.cells is None)
    if got.cells is not None:
        assert np.array_equal(got.cells.owner, want.cells.owner)
        assert np.array_equal(got.cells.dist, want.cells.dist)


def _measured(s, rng, n_agents=3):
    """A prior set given readings, visits, virtual std and consumed coverage, as in a mission."""
    n = s.n
    s = replace(s, n_obs=rng.integers(0, 6, n), mu=s.mu * rng.uniform(0.2, 3.0, n),
                var=rng.uniform(0, 2, n), last_visit_s=rng.uniform(-1, 80, n),
                sigma_v=rng.uniform(0, 3, n), provenance=rng.integers(0, n_agents + 1, n),
                consumed=rng.uniform(0, 2e-4, (n, n_agents)))
    return derive(s, CFG)


def _case(name: str, rng):
    own = _measured(from_prior(rng.uniform(0, 200, (300, 2)), rng.random(300), CFG), rng)
    other = _measured(from_prior(rng.uniform(0, 200, (300, 2)), rng.random(300), CFG), rng)
    newer = lambda s: replace(s, n_obs=s.n_obs + rng.integers(0, 2, s.n),  # noqa: E731
                              consumed=s.consumed + rng.uniform(0, 1e-5, s.consumed.shape),
                              last_visit_s=s.last_visit_s + rng.uniform(-2, 2, s.n))
    echo = newer(concat([take(own, rng.permutation(300)[:290]), take(other, np.arange(8))]))
    if name == "echo":  # the usual case: our samples back, a few of the peer's, union a few over
        return own, [echo]
    if name == "two echoes":
        return own, [echo, newer(concat([take(own, np.arange(295)), take(other, np.arange(5, 15))]))]
    if name == "disjoint":  # a peer that holds nothing of ours: union 600, many dropped
        return own, [other]
    if name == "near misses":  # peer samples 1.99 / 2.0 / 2.01 m from ours, and jittered copies
        q = own.pos_m[:60] + np.array([[1.99, 0.0], [2.0, 0.0], [0.0, 2.01]])[np.arange(60) % 3]
        jit = own.pos_m[60:120] + rng.normal(0, 0.5, (60, 2))
        return own, [newer(replace(take(other, np.arange(120)), pos_m=np.vstack([q, jit])))]
    if name == "lattice ties":  # exact ties everywhere: lattice sets, duplicated points
        g = np.stack(np.meshgrid(np.arange(17) * 12.0 + 4, np.arange(17) * 12.0 + 4), -1).reshape(-1, 2)
        a = _measured(from_prior(g[:289], np.ones(289), CFG), rng)
        b = _measured(from_prior(np.vstack([g[100:200] + 6.0, g[:20]]), np.ones(120), CFG), rng)
        return a, [b]
    if name == "empty own":
        return take(own, np.arange(0)), [echo, other]
    if name == "no cells":  # a set whose cell map is gone: the merge rebuilds it
        return replace(own, cells=None), [echo]
    if name == "four peers":
        return own, [echo, other, newer(take(own, np.arange(150))), newer(take(other, np.arange(50, 250)))]
    raise AssertionError(name)


CASES = ["echo", "two echoes", "disjoint", "near misses", "lattice ties", "empty own", "no cells",
         "four peers"]


@pytest.mark.parametrize("thin", [False, True])
@pytest.mark.parametrize("name", CASES)
def test_merge_equals_the_numpy_merge_bit_for_bit(name, thin):
    rng = np.random.default_rng(CASES.index(name))
    cfg = replace(CFG, merge_thin_excess=thin)
    own, peers = _case(name, rng)
    _assert_same_set(merge(own, peers, cfg), ref.merge(own, peers, cfg))


def test_merges_inside_a_mission_equal_the_numpy_merges():
    """Sets as a mission makes them (plume readings, births, deaths, exchanged copies): every
    agent's set merged with the others', both ways."""
    from experiments.harness import MissionConfig, run_mission
    from sim_vehicle.world import load_scenario
    snaps = []

    def watch(k, frames, team):
        if k in (60, 200, 340):
            snaps.append(list(team.samples))

    run_mission(MissionConfig(method="d2oc", n_agents=3, steps=341, seed=4, evaluate=False),
                load_scenario(), observer=watch)
    assert len(snaps) == 3
    cfg = D2ocConfig(n_agents=3)
    n_compared = 0
    for sets in snaps:
        for i, own in enumerate(sets):
            peers = [s for j, s in enumerate(sets) if j != i]
            for thin in (False, True):
                c = replace(cfg, merge_thin_excess=thin)
                _assert_same_set(merge(own, peers, c), ref.merge(own, peers, c))
                n_compared += 1
    assert n_compared == 18


@pytest.mark.parametrize("kind", ["uniform", "lattice", "clusters", "duplicates", "one point"])
def test_farthest_point_selection_equals_the_numpy_loop(kind):
    rng = np.random.default_rng(7)
    for trial in range(40):
        n = int(rng.integers(2, 700))
        if kind == "uniform":
            p = rng.uniform(0, 200, (n, 2))
        elif kind == "lattice":
            p = np.round(rng.uniform(0, 40, (n, 2)))
        elif kind == "clusters":
            p = np.vstack([rng.normal(60, 2, (n // 2, 2)), rng.uniform(0, 200, (n - n // 2, 2))])
        elif kind == "duplicates":  # fewer distinct points than picks: the loop repeats its argmax
            p = np.round(rng.uniform(0, 2, (n, 2)))
        else:
            p = np.zeros((n, 2)) + [3.0, 4.0]
        k = int(rng.integers(1, n + 2))
        seed = int(rng.integers(0, n))
        assert np.array_equal(farthest_point_indices(p, k, seed), ref.farthest_point_indices(p, k, seed))


def test_nearest_within_equals_the_numpy_search_on_both_paths():
    rng = np.random.default_rng(5)
    base = rng.uniform(0, 200, (300, 2))
    for n_query in (10, 400):  # measured against every point; through the x band
        q = np.vstack([base[rng.permutation(300)[:150]],
                       base[rng.integers(0, 300, n_query)] + rng.uniform(-2.5, 2.5, (n_query, 2)),
                       -0.0 * base[:3]])
        r = np.vstack([base, np.zeros((3, 2))])
        hit, near = nearest_within(r, q, 2.0)
        h0, n0 = ref.nearest_within(r, q, 2.0)
        assert np.array_equal(hit, h0) and np.array_equal(near[hit], n0[h0])


def test_the_incremental_cell_map_equals_the_numpy_update():
    cfg = D2ocConfig()
    rng = np.random.default_rng(3)
    lattice = np.stack(np.meshgrid(np.arange(20) * 10.0 + 1, np.arange(20) * 10.0 + 1), -1).reshape(-1, 2)
    for pts in (rng.uniform(0, 200, (300, 2)), lattice):
        s = from_prior(pts, rng.random(len(pts)), cfg)
        for trial in range(30):
            n_old = s.n
            gone = rng.random(n_old) < 0.05
            keep = np.flatnonzero(~gone)
            new = rng.uniform(0, 200, (int(rng.integers(0, 12)), 2))
            if trial % 3 == 0:  # new samples on the lattice's cell-centre diagonals: exact ties
                new = lattice[rng.integers(0, len(lattice), len(new))] + 5.0
            pos_new = np.vstack([s.pos_m[keep], new])
            remap = np.full(n_old, -1, np.intp)
            remap[keep] = np.arange(len(keep))
            new_idx = np.arange(len(keep), len(pos_new))
            got = C.update(s.cells, remap, pos_new, new_idx, cfg)
            want = ref.cells_update(s.cells, remap, pos_new, new_idx, cfg)
            assert np.array_equal(got.owner, want.owner) and np.array_equal(got.dist, want.dist)
            kept = take(s, keep)
            nxt = concat([kept, from_prior(new, np.ones(len(new)), cfg)]) if len(new) else kept
            s = derive(replace(nxt, cells=got), cfg)  # the next round starts from this map


def test_pairwise_sum_is_numpys_sum():
    rng = np.random.default_rng(1)
    for n in list(range(0, 300)) + [511, 1024, 4099, 20000]:
        a = rng.random(n) * 10.0 ** rng.uniform(-6, 6, n)
        assert L.pairwise_sum(a, 0, n) == a.sum()


def test_column_sums_are_numpys_axis_0_sums():
    rng = np.random.default_rng(2)
    for n in (0, 1, 7, 300, 1000):
        c = rng.random((n, 5)) * 10.0 ** rng.uniform(-6, 0, (n, 5))
        assert np.array_equal(L.column_sums(c), c.sum(axis=0))


def test_the_compiled_map_derivation_is_derives():
    rng = np.random.default_rng(9)
    for trial in range(20):
        s = _measured(from_prior(rng.uniform(0, 200, (300, 2)), rng.random(300), CFG), rng)
        if trial % 4 == 0:
            s = replace(s, mu=np.zeros(s.n))  # no mass: uniform weights
        if trial % 4 == 1:
            s = replace(s, consumed=s.consumed * 2e3)  # over-consumed: R = 0
        want = derive(s, CFG)
        area, w, led = np.empty(s.n), np.empty(s.n), np.empty(s.n)
        L.derive_map(s.cells.owner, s.n, C.grid_for(CFG).cell_area_m2, s.mu, s.consumed, area, w, led)
        assert np.array_equal(area, want.area_m2)
        assert np.array_equal(w, want.map_w) and np.array_equal(led, want.ledger)


def test_a_set_with_disagreeing_shapes_is_refused_before_the_compiled_loops():
    from onboard.core import SampleSetError
    rng = np.random.default_rng(0)
    own = _measured(from_prior(rng.uniform(0, 200, (50, 2)), rng.random(50), CFG), rng)
    bad = replace(own, consumed=own.consumed[:, :2])  # two ledger columns, three agents
    with pytest.raises(SampleSetError, match="disagree in shape"):
        merge(own, [bad], CFG)
    with pytest.raises(SampleSetError, match="disagree in shape"):
        merge(own, [replace(own, mu=own.mu[:-1])], CFG)
    merge(own, [own], CFG)  # and the set itself still merges
