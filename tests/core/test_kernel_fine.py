"""The reported map's fine layer (``KernelConfig.fine_cells``), its prior cap
(``KernelConfig.prior_cap_z``) and its wide kernel (``KernelConfig.wide_kernel_m``) in
onboard.core.kernel."""
from __future__ import annotations

import numpy as np
import pytest

from onboard.core import ConfigError, D2ocConfig
from onboard.core.kernel import (KernelConfig, empty_stats, estimate, fine_children, fine_config, fine_grid,
                                 fine_parent, fine_region, fold, grid_for, ll_intercept, refined_map,
                                 wide_prior)
from sim_vehicle.world.metrics import w2_points

CFG = D2ocConfig()
KC = KernelConfig(fine_cells=64)
G = grid_for(CFG.domain_m, KC.cell_m)
SRC = np.array([101.0, 99.0])


def _truth(xy: np.ndarray, sigma_m: float = 2.5) -> np.ndarray:
    """Relative density of unit mass in one narrow source (σ 2.5 m) at SRC, zero elsewhere."""
    d2 = ((xy - SRC) ** 2).sum(-1)
    return np.exp(-d2 / (2 * sigma_m ** 2)) / (2 * np.pi * sigma_m ** 2) / CFG.uniform_density


def _readings(rng, n: int = 60000, noise_rel: float = 0.15):
    """Readings scattered over the whole area and dense within 30 m of the source."""
    far = rng.uniform(0, 200, (n // 3, 2))
    near = SRC + rng.uniform(-30, 30, (n - n // 3, 2))
    p = np.vstack([far, near])
    return p, _truth(p) + noise_rel * rng.normal(size=len(p))


def test_config_is_validated():
    for bad in (-1, 4097, 1.5, True):
        with pytest.raises(ConfigError):
            KernelConfig(fine_cells=bad)
    with pytest.raises(ConfigError):
        KernelConfig(fine_kernel_m=0.0)
    with pytest.raises(ConfigError):
        KernelConfig(prior_cap_z=-1.0)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError):
            KernelConfig(wide_kernel_m=bad)


def test_the_fine_grid_splits_each_cell_in_four():
    fg = fine_grid(G)
    assert (fg.nx, fg.ny) == (2 * G.nx, 2 * G.ny) and fg.domain_m == G.domain_m
    parent = fine_parent(G)
    assert np.bincount(parent, minlength=G.n_cells).tolist() == [4] * G.n_cells
    cells = np.array([0, 7, G.nx, G.n_cells - 1, 1234])
    kids = fine_children(G, cells)
    assert np.all(np.diff(kids) > 0) and sorted(parent[kids].tolist()) == sorted(np.repeat(cells, 4).tolist())
    # each child's centre lies in its parent, a quarter cell from the parent's centre
    off = np.abs(fg.centres[kids] - G.centres[parent[kids]])
    np.testing.assert_allclose(off, np.tile([G.dx / 4, G.dy / 4], (len(kids), 1)))
    fc = fine_config(KC)
    assert fc.cell_m == KC.cell_m / 2 and fc.kernel_m == KC.fine_kernel_m and fc.fine_cells == 0
    assert fc.sigma_omega == pytest.approx(KC.sigma_omega * (KC.fine_kernel_m / KC.kernel_m) ** 2)


def test_the_refined_map_keeps_the_coarse_mass_and_cells_outside_its_region():
    rng = np.random.default_rng(0)
    p, v = _readings(rng, 20000)
    st = empty_stats(G)
    fold(st, G, KC, p, v)
    km = estimate(st, np.zeros(G.n_cells), KC)
    region = fine_region(st, km, KC)
    assert 0 < len(region) <= KC.fine_cells
    # the region is the detected cells with the highest mean
    assert km.mean[region].min() >= np.sort(km.mean)[-len(region)]
    fine_mean = rng.uniform(0, 1, 4 * G.n_cells)
    cells, mass = refined_map(G, km, region, fine_mean)
    assert mass.sum() == pytest.approx(km.mean.sum() * G.cell_area_m2)
    out = np.setdiff1d(np.arange(G.n_cells), region)
    assert len(cells) == len(out) + 4 * len(region)
    np.testing.assert_array_equal(cells[: len(out)], G.centres[out])
    np.testing.assert_allclose(mass[: len(out)], km.mean[out] * G.cell_area_m2)
    # inside the region the fine cells hold the region's coarse mass in the fine layer's shape
    kids = fine_children(G, region)
    np.testing.assert_allclose(mass[len(out):] / mass[len(out):].sum(), fine_mean[kids] / fine_mean[kids].sum())
    # nothing to refine, or a fine layer that holds nothing there: the coarse map
    for reg, fm in ((region[:0], fine_mean), (region, np.zeros(4 * G.n_cells))):
        c2, m2 = refined_map(G, km, reg, fm)
        assert c2 is G.centres and np.array_equal(m2, km.mean * G.cell_area_m2)


def test_mass_never_moves_between_separate_patches_of_the_region():
    km = estimate(empty_stats(G), np.zeros(G.n_cells), KC)
    mean = np.zeros(G.n_cells)
    a = np.array([10 * G.nx + 10, 10 * G.nx + 11])      # two touching cells
    b = np.array([30 * G.nx + 30])                       # one cell far away
    mean[a], mean[b] = 5.0, 1.0
    km = type(km)(mean, km.var, km.alpha, km.raw_mean)
    region = np.sort(np.concatenate([a, b]))
    fine_mean = np.zeros(4 * G.n_cells)
    fine_mean[fine_children(G, a[:1])] = 1.0            # the fine layer sees all of patch a's gas in one cell
    fine_mean[fine_children(G, b)] = 100.0              # and patch b far stronger than the coarse map
    cells, mass = refined_map(G, km, region, fine_mean)
    near_a = np.linalg.norm(cells - G.centres[a].mean(0), axis=1) < 8
    near_b = np.linalg.norm(cells - G.centres[b[0]], axis=1) < 4
    assert mass[near_a].sum() == pytest.approx(10.0 * G.cell_area_m2)
    assert mass[near_b].sum() == pytest.approx(1.0 * G.cell_area_m2)
    # within patch a the fine layer moved the mass into the cell it saw the gas in
    at_a1 = np.zeros(len(cells), bool)
    for k in fine_children(G, a[1:]):
        at_a1 |= np.all(cells == fine_grid(G).centres[k], axis=1)
    assert at_a1.sum() == 4 and mass[at_a1].sum() == 0.0


def test_the_fine_layer_maps_a_narrow_source_closer_to_the_truth():
    """On 4 m cells with a 3 m kernel a σ = 2.5 m source is spread out; refined on 2 m cells with a
    1 m kernel the map is at least a third closer to the truth (measured: 2.35 m against 0.84 m)."""
    rng = np.random.default_rng(1)
    p, v = _readings(rng)
    st = empty_stats(G)
    fold(st, G, KC, p, v)
    km = estimate(st, np.zeros(G.n_cells), KC)
    fc = fine_config(KC)
    fg = fine_grid(G)
    sf = empty_stats(fg)
    fold(sf, fg, fc, p, v)
    sf.sl = sf.omega * ll_intercept(sf, fc)
    sf.mom = None
    kmf = estimate(sf, km.mean[fine_parent(G)], fc)
    cells, mass = refined_map(G, km, fine_region(st, km, KC), kmf.mean)
    tg = grid_for(CFG.domain_m, 1.0)
    truth = _truth(tg.centres)
    coarse = w2_points(G.centres, km.mean, tg.centres, truth)
    fine = w2_points(cells, mass, tg.centres, truth)
    assert fine < 0.67 * coarse, (fine, coarse)


def test_the_prior_cap_takes_out_a_prior_the_readings_contradict_and_only_in_the_report():
    cfg = KernelConfig(prior_cap_z=3.0)
    prior = np.zeros(G.n_cells)
    prior[:400] = 8.0                  # the prior claims gas in the first rows
    st = empty_stats(G)
    rng = np.random.default_rng(2)
    # a few readings of nothing far from the cells' centres (low Ω, α still small) on rows 0-9,
    # none at all on the cells from 300 on
    xy = np.column_stack([rng.uniform(0, 200, 60), rng.uniform(0, 20, 60)])
    fold(st, G, cfg, xy, 0.15 * rng.normal(size=60))
    plain = estimate(st, prior, cfg)
    capped = estimate(st, prior, cfg, report=True)
    np.testing.assert_array_equal(plain.mean, estimate(st, prior, KernelConfig()).mean)  # the drive's map
    assert np.all(capped.mean <= plain.mean + 1e-12)      # it never adds mass
    read = st.omega > 0
    low = read & (plain.alpha < 0.5) & (np.arange(G.n_cells) < 400)
    assert low.sum() > 20
    assert capped.mean[low].sum() < 0.2 * plain.mean[low].sum()
    unread = ~read
    np.testing.assert_array_equal(capped.mean[unread], plain.mean[unread])  # never read: prior kept
    # readings that agree with the prior leave it alone
    st2 = empty_stats(G)
    fold(st2, G, cfg, xy, 8.0 + 0.15 * rng.normal(size=60))
    np.testing.assert_allclose(estimate(st2, prior, cfg, report=True).mean, estimate(st2, prior, cfg).mean)


def test_the_wide_kernel_replaces_the_prior_where_readings_are_near_and_keeps_it_beyond():
    """Readings of nothing over x < 100 m, a uniform prior: the cells just past the readings (their
    own kernel hardly reached them) take the wide kernel's zero instead of the prior; cells out of
    the wide kernel's reach keep the prior exactly; a cell its own kernel is sure of keeps its
    own reading."""
    cfg = KernelConfig(wide_kernel_m=16.0)
    rng = np.random.default_rng(3)
    xy = np.column_stack([rng.uniform(0, 100, 30000), rng.uniform(0, 200, 30000)])
    st = empty_stats(G)
    fold(st, G, cfg, xy, 0.15 * rng.normal(size=len(xy)))
    prior = np.ones(G.n_cells)
    wp = wide_prior(st, prior, G, cfg)
    x = G.centres[:, 0]
    assert np.all((wp >= 0) & (wp <= 1 + 1e-12))         # no gas read: it only takes the prior away
    edge = (x > 106) & (x < 114)                          # 6-14 m past the last reading
    plain = estimate(st, prior, cfg, report=True)
    assert plain.mean[edge].mean() > 0.5                  # their own kernel leaves most of the prior
    wide = estimate(st, wp, cfg, report=True)
    assert wide.mean[edge].mean() < 0.2 * plain.mean[edge].mean()
    beyond = x > 100 + 3 * 16.0 + 3 * cfg.kernel_m * cfg.cutoff_sigmas
    assert beyond.sum() > 100
    np.testing.assert_array_equal(wp[beyond], prior[beyond])
    np.testing.assert_array_equal(wide.mean[beyond], plain.mean[beyond])
    # gas at a source: where a cell's own kernel is sure, the wide kernel changes nothing
    p, v = _readings(rng, 20000)
    inner = np.linalg.norm(p - SRC, axis=1) < 12       # only the source's core was read
    st2 = empty_stats(G)
    fold(st2, G, cfg, p[inner], v[inner])
    zero = np.zeros(G.n_cells)
    wp2 = wide_prior(st2, zero, G, cfg)
    np.testing.assert_array_equal(wp2, zero)             # it never adds mass, gas read or not
    assert np.all(wide_prior(st2, prior, G, cfg) <= prior)
    sure = estimate(st2, zero, cfg).alpha > 0.999
    np.testing.assert_allclose(estimate(st2, wp2, cfg, report=True).mean[sure],
                               estimate(st2, zero, cfg, report=True).mean[sure], atol=1e-3 * v.max())
