"""The field contract, generators, sensor and quadrotor limits."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim_vehicle.world import (FieldFileError, FootprintSensor, QuadParams, SensorConfig,
                               generate_gmm_field, initial_state, load_field, load_prior,
                               load_scenario, make_field, save_field, step_quad)
from sim_vehicle.world.metrics import grid_measure, lloyd_floor, w2, w2_points


def test_loader_errors_name_the_problem(tmp_path):
    p = tmp_path / "f.npz"
    np.savez(p, density=np.ones((4, 4)))
    with pytest.raises(FieldFileError, match="missing key.*extent"):
        load_field(p)
    np.savez(p, density=np.ones(4), extent=[0, 1, 0, 1])
    with pytest.raises(FieldFileError, match="2-D"):
        load_field(p)
    np.savez(p, density=-np.ones((4, 4)), extent=[0, 1, 0, 1])
    with pytest.raises(FieldFileError, match="negative"):
        load_field(p)
    d = np.ones((4, 4)); d[0, 0] = np.nan
    np.savez(p, density=d, extent=[0, 1, 0, 1])
    with pytest.raises(FieldFileError, match="non-finite"):
        load_field(p)
    np.savez(p, density=np.zeros((4, 4)), extent=[0, 1, 0, 1])
    with pytest.raises(FieldFileError, match="zero total mass"):
        load_field(p)
    p.write_bytes(b"not a zip")
    with pytest.raises(FieldFileError, match="not a readable"):
        load_field(p)
    with pytest.raises(FieldFileError, match="not found"):
        load_field(tmp_path / "missing.npz")


def test_field_normalized_and_round_trip(tmp_path):
    f = make_field(np.arange(1.0, 17.0).reshape(4, 4), [0, 40, 0, 40])
    assert f.density.sum() * f.cell_area_m2 == pytest.approx(1.0)
    save_field(tmp_path / "g.npz", f)
    g = load_field(tmp_path / "g.npz")
    assert np.allclose(g.density, f.density)
    # bilinear at a cell centre equals the cell value (row r = y, column c = x)
    assert f.value_at(np.array([[15.0, 5.0]]))[0] == pytest.approx(f.density[0, 1])
    assert f.value_at(np.array([[-1.0, 5.0]]))[0] == 0.0


def test_prior_mismatch_is_reported(tmp_path):
    sc = load_scenario()
    np.savez(tmp_path / "p.npz", points=np.array([[500.0, 0.0]]), weights=np.array([1.0]))
    with pytest.raises(ValueError, match="outside the field"):
        load_prior(tmp_path / "p.npz", sc.field)
    np.savez(tmp_path / "q.npz", points=np.zeros((3, 2)), weights=np.ones(2))
    with pytest.raises(FieldFileError, match="weights must have shape"):
        load_prior(tmp_path / "q.npz", sc.field)


def test_sensor_readings_inside_radius_from_true_state():
    sc = load_scenario()
    sen = FootprintSensor(SensorConfig(radius_m=10.0, points_per_frame=200, noise_rel=0.0, noise_mult=0.0))
    fr = sen.read(np.array([62.0, 118.0]), sc.field, np.random.default_rng(0))
    assert np.all(np.hypot(*fr.offsets_m.T) <= 10.0)
    assert np.allclose(fr.values, sc.field.value_at(np.array([62.0, 118.0]) + fr.offsets_m))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 1000), mag=st.floats(0.5, 100))
def test_quadrotor_respects_speed_tilt_and_tilt_rate(seed, mag):
    rng = np.random.default_rng(seed)
    p = QuadParams()
    s = initial_state(np.zeros((3, 3)) + [100, 100, 10])
    for _ in range(40):
        cmd = rng.normal(0, mag, (3, 3))
        prev = s
        s = step_quad(s, cmd, p, 0.2)
        tilt = np.degrees(np.hypot(*s.tilt_rad.T))
        assert np.all(tilt <= p.max_tilt_deg + 1e-6)
        rate = np.degrees(np.hypot(*(s.tilt_rad - prev.tilt_rad).T)) / 0.2
        assert np.all(rate <= p.max_tilt_rate_deg_s + 1e-6)
        assert np.all(np.hypot(*s.vel_m_s[:, :2].T) <= p.max_speed_m_s + 0.6)  # drag/tilt: small overshoot
        assert np.all(s.pos_m[:, 2] >= 0)


def test_quadrotor_reaches_commanded_velocity():
    s = initial_state(np.array([[0.0, 0.0, 10.0]]))
    for _ in range(50):
        s = step_quad(s, np.array([[3.0, -1.0, 0.0]]), QuadParams(), 0.2)
    assert np.allclose(s.vel_m_s[0, :2], [3.0, -1.0], atol=0.05)


def test_w2_zero_on_itself_and_closed_form_two_points():
    a = np.array([[0.0, 0.0], [4.0, 0.0]])
    assert w2_points(a, [0.5, 0.5], a, [0.5, 0.5]) == pytest.approx(0.0, abs=1e-9)
    b = a + [0.0, 3.0]  # translate by 3 m: W2 = 3
    assert w2_points(a, [0.5, 0.5], b, [0.5, 0.5]) == pytest.approx(3.0)
    # two masses 0.5/0.5 vs one point at the midpoint: W2² = 0.5·4 + 0.5·4
    assert w2_points(a, [0.5, 0.5], np.array([[2.0, 0.0]]), [1.0]) == pytest.approx(2.0)


def test_lloyd_floor_beats_random_samples():
    f = generate_gmm_field([[60, 60], [140, 120]], [np.eye(2) * 150, np.eye(2) * 300], [0.6, 0.4])
    g = grid_measure(f, 4.0)
    floor = lloyd_floor(f, 100, 4.0).w2_m
    rng = np.random.default_rng(0)
    idx = rng.choice(len(g.masses), 100, p=g.masses)
    assert floor < w2(g.points_m[idx], np.ones(100), g)


def test_w2_merges_coincident_points_without_changing_the_distance():
    import ot
    rng = np.random.default_rng(5)
    base = rng.uniform(0, 50, (40, 2))
    pts = np.vstack([base, base[:25], base[:10]])  # 75 points, 40 distinct (a team map's repeats)
    w = rng.random(75)
    b = rng.uniform(0, 50, (60, 2))
    bw = rng.random(60)
    # the problem as given, solved without merging
    direct = float(np.sqrt(ot.emd2(w / w.sum(), bw / bw.sum(), ot.dist(pts, b), numItermax=10**7)))
    assert w2_points(pts, w, b, bw) == pytest.approx(direct, rel=1e-9, abs=1e-9)
    from sim_vehicle.world.metrics import _merge_coincident
    u, uw = _merge_coincident(pts, w)
    assert len(u) == 40 and uw.sum() == pytest.approx(w.sum())


def test_sensor_gain_scales_the_gas_not_the_noise():
    sc = load_scenario()
    at = np.array([62.0, 118.0])
    quiet = SensorConfig(points_per_frame=400, noise_rel=0.0, noise_mult=0.0, field_scale=10.0)
    fr = FootprintSensor(quiet).read(at, sc.field, np.random.default_rng(0))
    assert np.allclose(fr.values, 10.0 * sc.field.value_at(at + fr.offsets_m))
    # far from every vent the readings are noise only, of the same std at any gain
    far = np.array([195.0, 5.0])
    stds = [np.std(FootprintSensor(SensorConfig(points_per_frame=4000, noise_mult=0.0, field_scale=k))
                   .read(far, sc.field, np.random.default_rng(1)).values) for k in (0.1, 10.0)]
    assert stds[0] == pytest.approx(0.15 * sc.field.uniform_density, rel=0.1)
    assert stds[1] == pytest.approx(stds[0], rel=0.2)
    with pytest.raises(ValueError, match="field_scale"):
        SensorConfig(field_scale=0.0)
