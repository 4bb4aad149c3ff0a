"""The kernel estimator (onboard.core.kernel): its statistics, the prior blend, and no mass from noise."""
from __future__ import annotations

import numpy as np
import pytest

from onboard.core import D2ocConfig, ConfigError, Readings, derive, from_prior, renew
from onboard.core.kernel import (KernelConfig, empty_stats, estimate, fold, grid_for,
                                 prior_budget_scale, prior_density)

CFG = D2ocConfig()
KC = KernelConfig()
G = grid_for(CFG.domain_m, KC.cell_m)


def _truth(xy: np.ndarray) -> np.ndarray:
    """Relative density: zero everywhere but a compact source at (150, 50) (σ 4 m)."""
    d2 = ((xy - np.array([150.0, 50.0])) ** 2).sum(-1)
    peak = 1.0 / (2 * np.pi * 16.0) / CFG.uniform_density  # unit mass in relative units
    return peak * np.exp(-d2 / 32.0)


def _frames(rng: np.random.Generator, noise_rel: float = 0.15):
    """A lawnmower over the whole area, 16 readings per frame in a 10 m disc, additive noise
    noise_rel and 10 % multiplicative noise (the simulator's sensor model)."""
    for y in np.arange(10.0, 200.0, 20.0):
        xs = np.arange(0.0, 200.0, 2.0)
        for x in (xs if int(y) % 40 == 10 else xs[::-1]):
            ang = rng.uniform(0, 2 * np.pi, 16)
            rad = 10.0 * np.sqrt(rng.uniform(0, 1, 16))
            pts = np.column_stack([x + rad * np.cos(ang), y + rad * np.sin(ang)])
            t = _truth(pts)
            vals = t * (1 + 0.1 * rng.normal(size=16)) + noise_rel * rng.normal(size=16)
            yield np.array([x, y]), pts, vals


def test_config_is_validated():
    with pytest.raises(ConfigError):
        KernelConfig(kernel_m=0.0)
    with pytest.raises(ConfigError):
        KernelConfig(noise_z=-1.0)
    with pytest.raises(ConfigError):
        KernelConfig(sigma_omega=float("nan"))
    with pytest.raises(ConfigError):
        KernelConfig(prior_budget=1)


def test_weighted_mean_and_variance_per_cell():
    st = empty_stats(G)
    vals = np.array([1.0, 3.0, 5.0])
    pos = np.tile(G.centres[1234], (3, 1))  # all at one cell centre: weight 1 each there
    assert fold(st, G, KC, pos, vals) == 3
    m = estimate(st, np.zeros(G.n_cells), KC)
    assert st.omega[1234] == pytest.approx(3.0)
    assert m.raw_mean[1234] == pytest.approx(3.0)
    assert (st.s2[1234] / st.omega[1234] - 9.0) == pytest.approx(8.0 / 3.0)  # weighted variance
    # the neighbour one cell away got weight exp(-cell²/2σ²) per reading and the same mean
    w = np.exp(-KC.cell_m ** 2 / (2 * KC.kernel_m ** 2))
    assert st.omega[1235] == pytest.approx(3 * w)
    assert m.raw_mean[1235] == pytest.approx(3.0)
    # readings outside the domain or not finite are skipped
    assert fold(st, G, KC, np.array([[-5.0, 10.0], [10.0, 10.0]]), np.array([1.0, np.nan])) == 0


@pytest.mark.parametrize("cell_m, kernel_m, cutoff", [(4.0, 3.0, 3.0), (2.0, 1.5, 3.0), (5.0, 2.0, 2.5),
                                                    (3.0, 4.0, 1.0)])
def test_fold_gives_every_cell_within_the_cutoff_its_weight_and_no_other(cell_m, kernel_m, cutoff):
    """fold visits only the stencil offsets that can reach the cutoff; against a brute-force sum
    over every cell of the grid (readings on the domain's edges and corners included)."""
    kc = KernelConfig(cell_m=cell_m, kernel_m=kernel_m, cutoff_sigmas=cutoff)
    g = grid_for(CFG.domain_m, cell_m)
    rng = np.random.default_rng(int(cell_m * 10 + kernel_m))
    pos = np.vstack([rng.uniform(0.0, 200.0, (40, 2)), [[0.0, 0.0], [200.0, 200.0], [200.0, 0.0],
                                                      [0.0, 117.3], [99.999, 200.0]]])
    vals = rng.normal(0.0, 1.0, len(pos))
    st = empty_stats(g)
    assert fold(st, g, kc, pos, vals) == len(pos)
    d2 = ((g.centres[None, :, :] - pos[:, None, :]) ** 2).sum(-1)
    w = np.where(d2 <= (cutoff * kernel_m) ** 2, np.exp(-d2 / (2 * kernel_m ** 2)), 0.0)
    np.testing.assert_allclose(st.omega, w.sum(0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st.s1, (w * vals[:, None]).sum(0), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st.s2, (w * vals[:, None] ** 2).sum(0), rtol=1e-12, atol=1e-15)


def test_the_drives_percentile_is_numpys_to_the_last_bit():
    from onboard.core.kernel_drive import percentile_linear
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 3000))
        a = rng.random(n) * 10.0 ** float(rng.integers(-6, 6))
        a[rng.random(n) < rng.random()] = 0.0   # maps are mostly empty: many ties at zero
        for q in (0.0, 50.0, 99.0, 100.0, float(rng.uniform(0, 100))):
            assert percentile_linear(a, q) == float(np.percentile(a, q))


def test_unread_cells_keep_the_prior_and_read_cells_forget_it():
    prior = prior_density(np.array([[50.0, 50.0], [150.0, 150.0]]), np.array([0.5, 0.5]), G, KC,
                          CFG.uniform_density)
    assert prior.sum() * G.cell_area_m2 * CFG.uniform_density == pytest.approx(1.0)
    st = empty_stats(G)
    rng = np.random.default_rng(0)
    # read the area around (150, 150) many times: the truth there is zero
    pts = np.array([150.0, 150.0]) + rng.uniform(-12, 12, (4000, 2))
    fold(st, G, KC, pts, 0.15 * rng.normal(size=len(pts)))
    m = estimate(st, prior, KC)
    near_read = np.hypot(*(G.centres - [150.0, 150.0]).T) < 5.0
    near_unread = np.hypot(*(G.centres - [50.0, 50.0]).T) < 5.0
    assert m.alpha[near_read].min() > 0.99
    assert m.mean[near_read].max() < 0.05 * prior[near_read].max()  # forgotten
    assert np.all(m.alpha[near_unread] == 0)
    np.testing.assert_allclose(m.mean[near_unread], prior[near_unread])  # kept
    assert np.all(m.var[near_unread] == KC.prior_var_rel)


def test_the_prior_budget_gives_a_found_sources_mass_to_it_not_to_the_priors_displaced_copy():
    """The prior puts the source's whole mass 40 m off, at (110, 50), and half the prior's mass
    nowhere near it, at (50, 150); the agents read around the true source at (150, 50) only. Plain
    blend: the unread copy keeps its prior mass beside the found source, so the map holds about
    twice the field's mass. With the budget the readings' mass is taken out of what the unread
    prior may still claim: the copy fades, the map's mass is the field's, and a read area that
    found nothing leaves the plain blend as it was (the prior is never inflated)."""
    prior = prior_density(np.array([[110.0, 50.0], [50.0, 150.0]]), np.array([0.5, 0.5]), G, KC,
                          CFG.uniform_density)
    st = empty_stats(G)
    rng = np.random.default_rng(2)
    pts = np.array([150.0, 50.0]) + rng.uniform(-20, 20, (20000, 2))
    vals = _truth(pts) * (1 + 0.1 * rng.normal(size=len(pts))) + 0.15 * rng.normal(size=len(pts))
    fold(st, G, KC, pts, vals)
    plain = estimate(st, prior, KC)
    budget = estimate(st, prior, KernelConfig(prior_budget=True))
    near_copy = np.hypot(*(G.centres - [110.0, 50.0]).T) < 8.0
    near_src = np.hypot(*(G.centres - [150.0, 50.0]).T) < 12.0
    assert np.all(plain.alpha[near_copy] == 0) and plain.alpha[near_src].min() > 0.99
    found = float(np.mean(plain.mean[near_src]) * near_src.mean())
    assert found == pytest.approx(1.0, abs=0.25)          # the field's unit mass, found
    assert float(np.mean(plain.mean)) > 1.6                # plus the prior's untouched copies
    assert float(np.mean(budget.mean)) == pytest.approx(max(found, 1.0), rel=0.05)
    share = lambda m: float(m.mean[near_src].sum() / m.mean.sum())
    assert share(budget) > 0.9 > 0.7 > share(plain)
    np.testing.assert_array_equal(budget.mean[near_src], plain.mean[near_src])  # reads unchanged
    # s = min(1, (1 - M_read) / P_unread): never above 1, 1 when nothing of the prior is unread
    assert prior_budget_scale(np.zeros(10), np.full(10, 0.5)) == 1.0
    assert prior_budget_scale(np.full(10, 0.25), np.full(10, 0.5)) == pytest.approx(1.0)
    assert prior_budget_scale(np.full(10, 0.75), np.full(10, 0.5)) == pytest.approx(0.5)
    assert prior_budget_scale(np.full(10, 2.0), np.full(10, 0.5)) == 0.0
    assert prior_budget_scale(np.ones(10), np.zeros(10)) == 1.0
    # reading half the prior's mass away and finding nothing leaves the plain blend: the rest of
    # the prior is not inflated to make up the mass (uncapped, s would be 2)
    st0 = empty_stats(G)
    far = np.array([50.0, 150.0]) + rng.uniform(-20, 20, (8000, 2))
    fold(st0, G, KC, far, 0.15 * rng.normal(size=len(far)))
    empty = estimate(st0, prior, KC)
    assert float(np.mean((1 - empty.alpha) * prior)) < 0.55
    np.testing.assert_array_equal(estimate(st0, prior, KernelConfig(prior_budget=True)).mean, empty.mean)


def test_local_linear_takes_up_the_design_bias_of_readings_that_crowd_the_peak():
    """Readings crowd the source (as agents dwell there: density falling off as the gas does), so
    a shoulder cell's kernel holds mostly readings from its stronger side. Their weighted mean
    overstates the shoulder and the map's mass (Kernel DM+V's local constant); the local-linear
    intercept is within a few per cent of the field's mass and much nearer the truth on the
    shoulders."""
    rng = np.random.default_rng(4)
    src = np.array([150.0, 50.0])
    pts = src + rng.normal(0, 7.0, (30000, 2))                  # dwelling on the source
    pts = np.vstack([pts, rng.uniform([110, 10], [190, 90], (6000, 2))])   # and a sweep around it
    vals = _truth(pts) * (1 + 0.1 * rng.normal(size=len(pts))) + 0.15 * rng.normal(size=len(pts))
    st = empty_stats(G)
    fold(st, G, KC, pts, vals)
    ll = estimate(st, np.zeros(G.n_cells), KC)
    lc = estimate(st, np.zeros(G.n_cells), KernelConfig(local_linear=False))
    truth = _truth(G.centres)
    assert float(np.mean(truth)) == pytest.approx(1.0, rel=0.02)
    assert float(np.mean(lc.mean)) > 1.2                    # the local constant makes mass
    assert float(np.mean(ll.mean)) == pytest.approx(1.0, abs=0.08)
    d = np.hypot(*(G.centres - src).T)
    shoulder = (d > 6) & (d < 14)
    err = lambda m: float(np.abs(m.mean[shoulder] - truth[shoulder]).sum())
    assert err(ll) < 0.5 * err(lc), (err(ll), err(lc))
    # the drive reads its peak from the local-constant map: the fit narrows the source, so a
    # percentile of the cells would drop under its gas (and with it the pull of unread cells)
    from onboard.core.kernel_drive import map_peak, map_scale
    lc_kc = KernelConfig(local_linear=False)
    assert map_peak(ll, map_scale(ll, KC), KC) == map_peak(lc, map_scale(lc, lc_kc), lc_kc)
    np.testing.assert_array_equal(ll.lc_mean, lc.mean)
    # without the moments (a sum over origins without ``sl``) the estimate is the local constant
    from onboard.core.kernel import KernelStats
    bare = KernelStats(st.omega, st.s1, st.s2)
    np.testing.assert_array_equal(estimate(bare, np.zeros(G.n_cells), KC).mean, lc.mean)


def test_noise_creates_no_mass_unlike_the_running_mean():
    """On a field that is zero almost everywhere, the kernel map's mass away from the source stays
    at noise level, where today's running-mean sample map (max(μ̂, 0), births above threshold) puts
    a large share of its mass on noise."""
    rng = np.random.default_rng(1)
    st = empty_stats(G)
    # today's estimator, started from a uniform prior of grid points as the missions' uniform prior
    gx, gy = np.meshgrid(np.arange(6.0, 200.0, 12.0), np.arange(6.0, 200.0, 12.0))
    pts0 = np.column_stack([gx.ravel(), gy.ravel()])
    s = from_prior(pts0, np.ones(len(pts0)), CFG)
    for t, (agent, pts, vals) in enumerate(_frames(rng)):
        fold(st, G, KC, pts, vals)
        s, _ = renew(s, Readings(pts, vals * CFG.uniform_density), agent, 0.2 * t, 1, CFG)
    s = derive(s, CFG, positions_changed=True)
    m = estimate(st, np.zeros(G.n_cells), KC)
    kmass = m.mean / m.mean.sum()
    far_k = np.hypot(*(G.centres - [150.0, 50.0]).T) > 20.0
    far_s = np.hypot(*(s.pos_m - [150.0, 50.0]).T) > 20.0
    kernel_far = float(kmass[far_k].sum())
    samples_far = float(s.map_w[far_s].sum())
    truth_far = float((_truth(G.centres)[far_k]).sum() / _truth(G.centres).sum())
    assert truth_far < 1e-4
    assert kernel_far < 0.02, kernel_far       # noise level: under 2 % of the map
    assert samples_far > 5 * kernel_far, (samples_far, kernel_far)
    # and the mean of the noise is not biased upward: the unshrunk mean averages to ~0
    read = st.omega > 5
    assert abs(float(np.mean(m.raw_mean[read & far_k]))) < 0.01


def test_exploration_pulls_the_agent_to_unread_cells():
    """Half the area read (zero gas), the other half never read and the prior empty there: the
    drive's target puts the unread half's mass in front of the agent, and its command heads there."""
    from onboard.core import initial_agent
    from onboard.core.kernel_drive import kernel_step, target_density

    st = empty_stats(G)
    rng = np.random.default_rng(5)
    west = rng.uniform([0, 0], [100, 200], (20000, 2))
    fold(st, G, KC, west, 0.15 * rng.normal(size=len(west)))
    prior = prior_density(np.array([[50.0, 100.0]]), np.array([1.0]), G, KC, CFG.uniform_density)
    m = estimate(st, prior, KC)
    t = target_density(m, KC)
    east = G.centres[:, 0] > 95
    assert t[east].sum() > 0.95 * t.sum()   # the read, empty west holds almost no target mass
    pts = rng.uniform(0, 200, (300, 2))
    agent = initial_agent(1, [60.0, 100.0], CFG)
    cmd = None
    for _ in range(5):  # a few steps: the jerk limit ramps the command up
        r = kernel_step(agent, pts, m, np.zeros(G.n_cells), G, CFG, KC)
        agent, pts, cmd = r.agent, r.points_m, r.cmd_vel_m_s
        assert r.centroid_m[0] > 100.0
    assert cmd[0] > 0.5 and abs(cmd[1]) < cmd[0]


def test_a_cell_counts_as_gas_only_when_detected_and_then_keeps_its_mean():
    """detect_z: a cell whose mean is within detect_z standard errors of zero holds no mass; a
    detected one keeps its measured mean (noise_z = 0), so a source's mass is not shaved."""
    st = empty_stats(G)
    rng = np.random.default_rng(3)
    quiet, gas = G.centres[1000], G.centres[2000]
    fold(st, G, KC, np.tile(quiet, (400, 1)), 0.15 * rng.normal(size=400) + 0.01)  # 1.3 se: noise
    fold(st, G, KC, np.tile(gas, (400, 1)), 0.15 * rng.normal(size=400) + 0.2)     # 27 se: gas
    m = estimate(st, np.zeros(G.n_cells), KC)
    assert m.mean[1000] == 0.0
    assert m.mean[2000] == pytest.approx(m.raw_mean[2000] * m.alpha[2000])
    assert m.raw_mean[2000] == pytest.approx(0.2, abs=0.03)
    shaved = estimate(st, np.zeros(G.n_cells), KernelConfig(noise_z=1.0))
    assert shaved.mean[2000] < m.mean[2000]
    loose = estimate(st, np.zeros(G.n_cells), KernelConfig(detect_z=0.0))
    assert loose.mean[1000] > 0.0  # without the detection rule the noise cell would hold mass


def test_the_virtual_std_is_scaled_by_the_maps_peak_so_gas_ten_times_stronger_drives_the_same():
    """d2oc-ai-kernel's σ_v comes as a share of its bound σ_max = virtual_peak_ratio × the map's
    peak: the same shares on a map of gas ×10 (readings ×10, noise floor ×10) give the same drive
    set in the drive's units, φ and command alike."""
    from dataclasses import replace as dc_replace
    from onboard.core import initial_agent
    from onboard.core.kernel_drive import kernel_step, map_peak, map_scale
    rng = np.random.default_rng(8)
    pts = rng.uniform(0, 200, (300, 2))
    shares = rng.uniform(0, 1, 300)
    out = []
    for gain in (1.0, 10.0):
        kc = dc_replace(KC, sensor_noise_rel=KC.sensor_noise_rel * gain)
        st = empty_stats(G)
        for _, frame, vals in _frames(np.random.default_rng(2)):
            fold(st, G, kc, frame, gain * vals)
        m = estimate(st, gain * prior_density(pts[:20], np.ones(20), G, kc, CFG.uniform_density), kc)
        agent = initial_agent(1, [60.0, 100.0], CFG)
        r = kernel_step(agent, pts, m, np.zeros(G.n_cells), G, CFG, kc, sigma_v_rel=shares)
        peak = map_peak(m, map_scale(m, kc), kc)
        np.testing.assert_allclose(r.samples.sigma_v, shares * kc.virtual_peak_ratio * peak)
        out.append((r.samples.mu, r.samples.sigma_v, r.cmd_vel_m_s))
    for a, b in zip(*out):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)


def test_point_view_gives_each_drive_point_its_cells_reading_statistics():
    from onboard.core.kernel_drive import point_view
    st = empty_stats(G)
    where = np.array([[50.0, 50.0], [150.0, 150.0]])
    fold(st, G, KC, np.tile(where[0], (30, 1)), np.full(30, 2.0))
    m = estimate(st, np.full(G.n_cells, 0.5), KC)
    last = np.full(G.n_cells, -1.0)
    last[st.omega > 0] = 7.0
    v = point_view(where, m, st.omega, last, G, CFG, np.array([0.25, 0.75]))
    assert v.n_obs[0] >= 25 and v.n_obs[1] == 0           # read (Ω ≈ 30 at a reading's own cell)
    assert v.last_visit_s.tolist() == [7.0, -1.0]
    assert v.provenance.tolist() == [1, 0]                 # "prior" while the cell is unread
    assert v.mu[0] == pytest.approx(2.0) and v.mu[1] == pytest.approx(0.5)
    assert v.sigma_v.tolist() == [0.25, 0.75]
