"""Each baseline tested for what makes it that method, plus the shared airframe and map estimator."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from onboard.core import D2ocConfig, Readings
from experiments.baselines import (GpMapper, SmcBasis, SmcState, quantize, strip_tracks, track_xs,
                                   voronoi_centroid)
from experiments.harness import MissionConfig, run_mission
from experiments.team import MissionContext, make_team, method_names
from sim_vehicle.world import FootprintSensor, SensorConfig
from sim_vehicle.world.metrics import grid_measure, lloyd_floor, w2

pytestmark = pytest.mark.timeout(120)

BASELINES = ["lawnmower", "lawnmower-gp", "lloyd", "ergodic", "random", "d2oc-known"]


def _ctx(cfg, prior_pts, prior_w, starts, seed=0, truth=None, options=None):
    return MissionContext(cfg=cfg, prior_points_m=prior_pts, prior_weights=prior_w,
                          start_positions_m=np.asarray(starts, float), seed=seed,
                          truth_points_m=None if truth is None else truth[0],
                          truth_weights=None if truth is None else truth[1], options=options or {})


def test_all_registered():
    assert set(BASELINES) <= set(method_names())


# ---------------------------------------------------------------- lawnmower

@pytest.mark.parametrize("width,spacing", [(40.0, 20.0), (40.0, 15.0), (33.3, 7.0), (10.0, 25.0)])
def test_track_spacing_covers_the_strip(width, spacing):
    xs = track_xs(5.0, 5.0 + width, spacing)
    gaps = np.diff(np.concatenate([[5.0], xs, [5.0 + width]]))
    assert np.all(np.diff(xs) <= spacing + 1e-9)          # no gap wider than the spacing
    assert gaps[0] <= spacing / 2 + 1e-9 and gaps[-1] <= spacing / 2 + 1e-9
    assert len(xs) == max(1, int(np.ceil(width / spacing - 1e-9)))  # and no more tracks than needed


def test_team_pattern_covers_domain_at_spacing():
    cfg = D2ocConfig()
    n, spacing = 5, 2 * cfg.sense_radius_m
    xs = np.concatenate([np.unique(strip_tracks(cfg.domain_m, n, r, spacing)[:, 0]) for r in range(n)])
    probe = np.linspace(0, 200, 401)
    assert np.max(np.min(np.abs(probe[:, None] - xs[None, :]), axis=1)) <= spacing / 2 + 1e-9
    pat = strip_tracks(cfg.domain_m, n, 0, spacing)
    assert pat[:, 1].min() == pytest.approx(spacing / 2) and pat[:, 1].max() == pytest.approx(200 - spacing / 2)
    # boustrophedon: consecutive tracks alternate direction
    assert pat[1, 1] > pat[0, 1] and pat[3, 1] < pat[2, 1]


def test_lawnmower_flight_covers_area_with_footprint():
    """One survey pass on the real airframe (limiter + quadrotor physics): the footprints (r_s)
    cover the domain but for the corners outside the turns; every waypoint is reached."""
    from scipy.spatial import cKDTree
    from sim_vehicle.world import QuadParams, initial_state, step_quad
    cfg = D2ocConfig()
    starts = np.column_stack([15.0 + 12.0 * np.arange(5), np.full(5, 15.0)])
    team = make_team("lawnmower", _ctx(cfg, starts, np.ones(5), starts), 700)
    motion = team.plan.policies[0].motion
    state = initial_state(starts)
    traj = [starts.copy()]
    for k in range(700):
        cmd = team.command(k, k * cfg.dt_s, state.pos_m[:, :2], state.vel_m_s[:, :2], [None] * 5)
        state = step_quad(state, np.column_stack([cmd, np.zeros(5)]), QuadParams(), cfg.dt_s, np.zeros(2))
        traj.append(state.pos_m[:, :2].copy())
    traj = np.stack(traj, 1)
    assert np.all(motion.passes >= 1)  # one full pass flown in 140 s
    g = np.stack(np.meshgrid(np.arange(2, 200, 4.0), np.arange(2, 200, 4.0)), -1).reshape(-1, 2)
    d, _ = cKDTree(traj.reshape(-1, 2)).query(g)
    assert np.mean(d <= cfg.sense_radius_m + 0.5) > 0.97
    for i, pat in enumerate(motion.patterns):
        dd, _ = cKDTree(traj[i]).query(pat)
        assert dd.max() < 2.5, f"agent {i + 1} missed a waypoint by {dd.max():.1f} m"
    assert np.all(traj >= -1.0) and np.all(traj <= 201.0)


# ---------------------------------------------------------------- lloyd

def test_voronoi_centroid_of_uniform_square():
    g = np.stack(np.meshgrid(np.arange(0.5, 100), np.arange(0.5, 100)), -1).reshape(-1, 2)
    c = voronoi_centroid(np.array([25.0, 50.0]), np.array([[75.0, 50.0]]), g, np.ones(len(g)))
    assert c == pytest.approx([25.0, 50.0], abs=0.6)
    assert voronoi_centroid(np.array([0.0, 0.0]), np.zeros((0, 2)), g, np.zeros(len(g))) is None


def test_lloyd_converges_to_centroidal_voronoi():
    """Known density (uniform on [50,150]², no readings): 4 agents reach the CVT, a 2x2 grid."""
    cfg = replace(D2ocConfig(), n_agents=4, comm_radius_m=400.0)
    g = np.stack(np.meshgrid(np.arange(53.125, 150, 6.25), np.arange(53.125, 150, 6.25)), -1).reshape(-1, 2)
    starts = np.array([[60.0, 60.0], [70.0, 62.0], [64.0, 74.0], [80.0, 80.0]])
    pol = make_team("lloyd", _ctx(cfg, g, np.ones(len(g)), starts), 900)
    pos, vel = starts.copy(), np.zeros((4, 2))

    def energy(p):
        d = ((g[:, None, :] - p[None]) ** 2).sum(-1)
        return d.min(1).mean()

    e0 = energy(pos)
    for k in range(900):
        cmd = pol.command(k, k * cfg.dt_s, pos, vel, [None] * 4)
        assert np.all(np.linalg.norm(cmd, axis=1) <= cfg.max_speed_m_s + 1e-9)
        vel = cmd
        pos = pos + cmd * cfg.dt_s
    want = np.array([[75.0, 75.0], [125.0, 75.0], [75.0, 125.0], [125.0, 125.0]])
    d = np.linalg.norm(pos[:, None] - want[None], axis=-1)
    assert np.all(d.min(1) < 3.0) and len(set(d.argmin(1))) == 4, pos
    centroids = np.array([p.centroid for p in pol.plan.policies])
    assert np.all(np.linalg.norm(centroids - pos, axis=1) < 1.0)
    assert energy(pos) < 0.5 * e0


# ---------------------------------------------------------------- ergodic (SMC)

def test_smc_coefficients_and_basis_orthonormal():
    b = SmcBasis((0, 200, 0, 200), 6)
    g = np.stack(np.meshgrid(np.arange(0.5, 200), np.arange(0.5, 200)), -1).reshape(-1, 2)
    F = b.f(g)
    gram = F.T @ F  # ∫ f_k f_l ≈ Σ over 1 m² cells
    assert np.allclose(gram, np.eye(len(b.k)), atol=2e-3)
    w = np.random.default_rng(0).random(len(g))
    assert np.allclose(b.coefficients(g, w), (F * (w / w.sum())[:, None]).sum(0))
    gr = b.grad(np.array([[37.0, 81.0]]))[0]
    e = 1e-5
    num = (b.f(np.array([[37.0 + e, 81.0]])) - b.f(np.array([[37.0 - e, 81.0]])))[0] / (2 * e)
    assert np.allclose(gr[:, 0], num, atol=1e-6)


def _blob(n=400, seed=0):
    rng = np.random.default_rng(seed)
    pts = np.clip(np.vstack([rng.normal([60, 140], 12, (n // 2, 2)), rng.normal([140, 60], 18, (n // 2, 2))]), 0, 200)
    return pts, np.ones(len(pts))


def test_smc_ergodic_metric_decreases_on_known_density():
    pts, w = _blob()
    b = SmcBasis((0, 200, 0, 200), 16)
    mu = b.coefficients(pts, w)
    st = SmcState(b, 3)
    pos = np.array([[10.0, 10.0], [20.0, 10.0], [30.0, 10.0]])
    phis = {}
    for k in range(1, 3001):
        st.record(pos, 0.2)
        pos = np.clip(pos + st.control(pos, mu, 5.0) * 0.2, 0, 200)
        if k in (100, 500, 1500, 3000):
            phis[k] = st.metric(mu)
    assert phis[100] > phis[500] > phis[1500] > phis[3000]
    assert phis[3000] < 0.1 * phis[100]
    # the time-averaged statistics match the target better than a uniform sweep would
    uni = b.coefficients(np.stack(np.meshgrid(np.arange(2, 200, 4.0), np.arange(2, 200, 4.0)), -1).reshape(-1, 2), np.ones(2500))
    assert phis[3000] < 0.2 * float((b.lam * (uni - mu) ** 2).sum())


def test_ergodic_policy_on_airframe_decreases_metric_and_stays_inside():
    cfg = replace(D2ocConfig(), n_agents=3)
    pts, w = _blob()
    starts = np.array([[10.0, 10.0], [20.0, 10.0], [30.0, 10.0]])
    pol = make_team("ergodic", _ctx(cfg, pts, w, starts), 1000)
    pos, vel = starts.copy(), np.zeros((3, 2))
    for k in range(1000):
        cmd = pol.command(k, k * cfg.dt_s, pos, vel, [None] * 3)
        vel, pos = cmd, pos + cmd * cfg.dt_s
        assert np.all(pos > -3.0) and np.all(pos < 203.0)
    phi = [v for _, v in pol.extras()["ergodic_metric"]]
    assert phi[-1] < 0.3 * phi[2]


# ---------------------------------------------------------------- lawnmower-gp

def test_gp_map_interpolates_its_training_readings():
    unif = 1 / 40000
    g = GpMapper((0, 200, 0, 200), unif, np.random.default_rng(0), n_points=300, bin_m=4.0)
    xy = np.stack(np.meshgrid(np.arange(2, 200, 4.0), np.arange(2, 200, 4.0)), -1).reshape(-1, 2)
    xy = xy[::3]  # 834 bins, fewer than max_train=800? no: subsampled to 800 by the mapper
    truth = lambda p: unif * (5 * np.exp(-((p - [70, 120]) ** 2).sum(1) / (2 * 15 ** 2)) + 2 * np.exp(-((p - [140, 60]) ** 2).sum(1) / (2 * 10 ** 2)))
    g.add(xy, truth(xy))
    X, y = g.training_set()
    g.fit()
    pred = g.predict(X)
    assert np.max(np.abs(pred - y)) < 0.05 * (y.max() - y.min())
    # and between the training points it regresses the field, not noise
    probe = np.random.default_rng(1).uniform(20, 180, (200, 2))
    assert np.max(np.abs(g.predict(probe) - truth(probe) / unif)) < 0.15 * (y.max() - y.min())
    pts, w = g.density_map()
    assert pts.shape == (300, 2) and np.all(w >= 0) and w.sum() == pytest.approx(1.0)


def test_gp_ignores_bad_readings_and_reports_prior_before_data():
    from sim_vehicle.world import build_landfill_scenario
    sc = build_landfill_scenario()
    cfg = D2ocConfig()
    team = make_team("lawnmower-gp", _ctx(cfg, sc.prior.points_m, sc.prior.weights, sc.start_positions_m[:5]), 10)
    m = team.maps()
    assert len(m) == 5 and np.array_equal(m[0][0], sc.prior.points_m)
    mapper = team.plan.policies[0].mapper
    assert all(p.mapper is mapper for p in team.plan.policies)  # one pooled mapper for the team
    mapper.add(np.array([[np.nan, 3.0], [500.0, 5.0], [10.0, 10.0]]), np.array([1.0, 1.0, np.inf]))
    assert mapper.cnt.sum() == 0 and not mapper.dirty


# ---------------------------------------------------------------- d2oc-known, quantizer

def test_quantize_is_near_the_lloyd_floor():
    from sim_vehicle.world import build_landfill_scenario
    f = build_landfill_scenario().field
    g = grid_measure(f, 4.0)
    pts, w = quantize(g.points_m, g.masses, 300, np.random.default_rng(0))
    assert len(pts) == 300 and w.sum() == pytest.approx(1.0)
    assert w2(pts, w, g) < 1.3 * lloyd_floor(f, 300, 4.0).w2_m


def test_d2oc_known_uses_the_truth_and_needs_it():
    from sim_vehicle.world import build_landfill_scenario
    from experiments.errors import ExperimentError
    sc = build_landfill_scenario()
    cfg = D2ocConfig()
    with pytest.raises(ExperimentError):
        make_team("d2oc-known", _ctx(cfg, sc.prior.points_m, sc.prior.weights, sc.start_positions_m[:5]), 30)
    r = run_mission(MissionConfig(method="d2oc-known", steps=30, eval_every_steps=0, final_cell_m=4.0), sc)
    assert r.w2_map_final < 1.5 * r.w2_floor < r.w2_prior


# ---------------------------------------------------------------- common: airframe and map estimator

@pytest.mark.parametrize("method", ["lawnmower", "lawnmower-gp", "lloyd", "ergodic", "random"])
def test_commands_respect_airframe_limits_and_maps_learn(method):
    from sim_vehicle.world import build_landfill_scenario
    sc = build_landfill_scenario()
    cfg = D2ocConfig()
    n = 5
    pol = make_team(method, _ctx(cfg, sc.prior.points_m, sc.prior.weights, sc.start_positions_m[:n], seed=3), 80)
    sensor = FootprintSensor(SensorConfig())
    rng = np.random.default_rng(0)
    pos, vel = sc.start_positions_m[:n].copy(), np.zeros((n, 2))
    last = np.zeros((n, 2))
    for k in range(80):
        frames = []
        for i in range(n):
            fr = sensor.read(pos[i], sc.field, rng)
            frames.append(Readings(pos[i] + fr.offsets_m, fr.values))
        cmd = pol.command(k, k * cfg.dt_s, pos, vel, frames)
        acc = (cmd - last) / cfg.dt_s
        assert np.all(np.linalg.norm(cmd, axis=1) <= cfg.max_speed_m_s + 1e-9)
        assert np.all(np.linalg.norm(acc, axis=1) <= cfg.max_accel_m_s2 + 1e-9)
        last = cmd
        vel, pos = cmd, pos + cmd * cfg.dt_s
    maps = pol.maps()
    assert len(maps) == n
    for p, w in maps:
        assert np.all(w >= 0) and w.sum() == pytest.approx(1.0) and np.all(np.isfinite(p))
    if method != "lawnmower-gp":
        c = pol.extras()["counters"]
        assert c["merges"] > 0  # agents start 12 m apart: Stage C ran over the gated bus
        # the common estimator folded the readings in: the map moved away from the prior
        assert any(s.n_obs.sum() > 0 for s in pol.samples)
    assert pol.step_errors == 0
