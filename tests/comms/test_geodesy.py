"""WGS84 geodesy: reference values, round trips, vehicle projections and the frame transform."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comms.errors import ConfigError
from comms.geodesy import (ARDUPILOT_PROJECTION, PX4_PROJECTION, TANGENT_PLANE, WGS84_A_M, WGS84_F,
                           Geodetic, GeodesyError, LocalFrameTransform, LocalProjection,
                           ecef_to_geodetic, enu_to_geodetic, geodetic_to_ecef, geodetic_to_enu,
                           horizontal_distance_m)

B_M = WGS84_A_M * (1 - WGS84_F)


@pytest.mark.parametrize("lla, xyz", [
    ((0.0, 0.0, 0.0), (WGS84_A_M, 0.0, 0.0)),
    ((0.0, 90.0, 0.0), (0.0, WGS84_A_M, 0.0)),
    ((90.0, 0.0, 0.0), (0.0, 0.0, B_M)),
    ((-90.0, 0.0, -1.0), (0.0, 0.0, -B_M + 1.0)),
    # published reference (pymap3d's test vector, WGS84)
    ((42.0, -82.0, 200.0), (660675.2518247, -4700948.68316, 4245737.66222)),
])
def test_geodetic_to_ecef_reference_values(lla, xyz):
    assert np.allclose(geodetic_to_ecef(*lla), xyz, atol=1e-5)
    lat, lon, alt = ecef_to_geodetic(np.array(xyz))
    assert float(lat) == pytest.approx(lla[0], abs=1e-10)
    assert float(alt) == pytest.approx(lla[2], abs=1e-5)
    if abs(lla[0]) < 90:
        assert float(lon) == pytest.approx(lla[1], abs=1e-10)


def test_enu_reference_point():
    # pymap3d's vector: azimuth 33°, elevation 70°, range 1000 m from (42, -82, 200) lands at
    # (42.002582, -81.997752, 1139.7018) (6 decimals, i.e. to ~0.1 m)
    o = Geodetic(42.0, -82.0, 200.0)
    e, n, u = geodetic_to_enu(42.002582, -81.997752, 1139.7018, o)
    el, az = math.radians(70), math.radians(33)
    assert e == pytest.approx(1000 * math.cos(el) * math.sin(az), abs=0.02)
    assert n == pytest.approx(1000 * math.cos(el) * math.cos(az), abs=0.02)
    assert u == pytest.approx(1000 * math.sin(el), abs=0.02)


def test_enu_is_not_flat_earth():
    # 10 km north on the ellipsoid surface lies 7.8 m below the origin's tangent plane
    o = Geodetic(45.0, 7.0, 0.0)
    lat, lon, alt = enu_to_geodetic(np.array([0.0, 10_000.0, 0.0]), o)
    assert float(alt) == pytest.approx(10_000.0 ** 2 / (2 * 6.37e6), rel=0.01)
    _, n, u = geodetic_to_enu(float(lat), 7.0, 0.0, o)
    assert u == pytest.approx(-7.85, abs=0.05) and n == pytest.approx(10_000.0, abs=0.02)


def test_round_trip_ecef_everywhere_below_a_micrometre():
    rng = np.random.default_rng(4)
    lat, lon = rng.uniform(-90, 90, 20000), rng.uniform(-180, 180, 20000)
    alt = rng.uniform(-500, 50_000, 20000)
    la, lo, h = ecef_to_geodetic(geodetic_to_ecef(lat, lon, alt))
    back = geodetic_to_ecef(la, lo, h)
    assert np.abs(back - geodetic_to_ecef(lat, lon, alt)).max() < 1e-6
    assert np.abs(h - alt).max() < 1e-6


@settings(max_examples=200, deadline=None)
@given(lat=st.floats(-89.9, 89.9), lon=st.floats(-180, 180), alt=st.floats(-100, 3000),
       e=st.floats(-5000, 5000), n=st.floats(-5000, 5000), u=st.floats(-100, 500))
def test_round_trip_enu_below_a_millimetre(lat, lon, alt, e, n, u):
    o = Geodetic(lat, lon, alt)
    la, lo, h = enu_to_geodetic(np.array([e, n, u]), o)
    back = geodetic_to_enu(la, lo, h, o)
    assert np.abs(back - [e, n, u]).max() < 1e-3


@pytest.mark.parametrize("bad", [dict(lat_deg=91.0, lon_deg=0.0), dict(lat_deg=0.0, lon_deg=-181.0),
                                 dict(lat_deg=math.nan, lon_deg=0.0), dict(lat_deg=True, lon_deg=0.0),
                                 dict(lat_deg=0.0, lon_deg=0.0, alt_m=1e6)])
def test_geodetic_rejects_out_of_domain_values(bad):
    with pytest.raises(GeodesyError) as exc:
        Geodetic(**bad)
    assert isinstance(exc.value, (ValueError, ConfigError))


def test_mavlink_integers():
    g = Geodetic.from_mavlink_int(405790000, -741900000, 25_000)
    assert (g.lat_deg, g.lon_deg, g.alt_m) == pytest.approx((40.579, -74.19, 25.0))


def test_projection_kind_is_checked():
    with pytest.raises(GeodesyError):
        LocalProjection("mercator")


@pytest.mark.parametrize("proj", [TANGENT_PLANE, PX4_PROJECTION, ARDUPILOT_PROJECTION])
def test_projections_round_trip(proj):
    o = Geodetic(40.579, -74.19, 25.0)
    for ned in ([0, 0, 0], [200.0, -150.0, -10.0], [-900.0, 700.0, 3.0]):
        lat, lon, alt = proj.to_geodetic(o, ned)
        assert np.allclose(proj.to_local(o, lat, lon, alt), ned, atol=1e-6)


@pytest.mark.parametrize("proj, bound", [(PX4_PROJECTION, 0.006), (ARDUPILOT_PROJECTION, 0.006)])
def test_autopilot_projections_stay_close_to_the_exact_frame(proj, bound):
    # within 1 km of the EKF origin the stacks' projections differ from the exact ENU by
    # < 0.6 % of the distance horizontally (both hold altitude as origin altitude − down)
    o = Geodetic(-33.9, 151.2, 40.0)
    for ned in ([1000.0, 0, 0], [0, 1000.0, 0], [-700.0, 700.0, -20.0]):
        g = proj.to_geodetic(o, ned)
        exact = TANGENT_PLANE.to_local(o, *g)
        d = math.hypot(ned[0], ned[1])
        assert math.hypot(exact[0] - ned[0], exact[1] - ned[1]) < bound * d
        assert g[2] == pytest.approx(o.alt_m - ned[2])


def test_px4_projection_matches_its_sphere():
    # PX4 MapProjection is azimuthal equidistant on 6371 km: 1 km north is 1000/6371000 rad
    o = Geodetic(10.0, 20.0, 0.0)
    lat, lon, _ = PX4_PROJECTION.to_geodetic(o, [1000.0, 0.0, 0.0])
    assert lat - 10.0 == pytest.approx(math.degrees(1000.0 / 6371000.0), rel=1e-9)
    assert lon == pytest.approx(20.0, abs=1e-12)


def test_ardupilot_projection_matches_its_scaling():
    # ArduPilot: 1e-7 deg = 0.011131884502145034 m, longitude scaled by cos(latitude)
    o = Geodetic(60.0, 10.0, 0.0)
    lat, lon, _ = ARDUPILOT_PROJECTION.to_geodetic(o, [0.0, 100.0, 0.0])
    assert lat == 60.0
    assert (lon - 10.0) * 1e7 * 0.011131884502145034 * math.cos(math.radians(60.0)) == pytest.approx(100.0, rel=1e-12)


@pytest.mark.parametrize("proj", [TANGENT_PLANE, PX4_PROJECTION, ARDUPILOT_PROJECTION])
def test_frame_transform_round_trips(proj):
    mission = Geodetic(40.579, -74.19, 25.0)
    ekf = Geodetic(40.5794, -74.1893, 27.5)
    t = LocalFrameTransform(mission, ekf, proj)
    rng = np.random.default_rng(1)
    for _ in range(50):
        ned = rng.uniform([-300, -300, -60], [300, 300, 2])
        assert np.allclose(t.position_to_vehicle(t.position_to_mission(ned)), ned, atol=1e-6)
        v = rng.uniform(-6, 6, 3)
        assert np.allclose(t.velocity_to_vehicle(t.velocity_to_mission(v, ned), ned), v, atol=1e-12)
        assert np.linalg.norm(t.velocity_to_mission(v, ned)) == pytest.approx(np.linalg.norm(v), rel=1e-12)


def test_frame_transform_axes_and_offset():
    mission = Geodetic(40.579, -74.19, 25.0)
    t = LocalFrameTransform(mission, mission)  # same origin: NED north -> y, east -> x, down -> -z
    assert np.allclose(t.position_to_mission([3.0, 4.0, -5.0]), [4.0, 3.0, 5.0], atol=1e-6)
    assert np.allclose(t.velocity_to_mission([1.0, 2.0, 0.5]), [2.0, 1.0, -0.5], atol=1e-12)
    # an EKF origin 30 m east, 40 m north of the mission origin
    lat, lon, alt = enu_to_geodetic(np.array([30.0, 40.0, 0.0]), mission)
    t2 = LocalFrameTransform(mission, Geodetic(float(lat), float(lon), float(alt)))
    assert np.allclose(t2.position_to_mission([0.0, 0.0, 0.0]), [30.0, 40.0, 0.0], atol=1e-6)
    assert np.allclose(t2.position_to_mission([10.0, 0.0, 0.0]), [30.0, 50.0, 0.0], atol=1e-4)


def test_velocity_rotation_between_tangent_planes_is_exact_and_tiny():
    # 5 km apart the verticals differ by ~7.8e-4 rad: a 5 m/s east velocity picks up ~4 mm/s up
    mission = Geodetic(40.0, -74.0, 0.0)
    lat, lon, alt = enu_to_geodetic(np.array([5000.0, 0.0, 0.0]), mission)
    t = LocalFrameTransform(mission, Geodetic(float(lat), float(lon), float(alt)))
    v = t.velocity_to_mission([0.0, 5.0, 0.0])  # 5 m/s east in the vehicle's NED
    assert v[0] == pytest.approx(5.0, abs=1e-5)
    assert v[2] == pytest.approx(-5.0 * 5000.0 / 6.38e6, rel=0.01)  # the vehicle's east tilts down
    assert np.linalg.norm(v) == pytest.approx(5.0, rel=1e-12)


def test_horizontal_distance():
    a = Geodetic(40.579, -74.19, 25.0)
    lat, lon, _ = enu_to_geodetic(np.array([300.0, -400.0, 0.0]), a)
    assert horizontal_distance_m(a, Geodetic(float(lat), float(lon), 25.0)) == pytest.approx(500.0, abs=1e-3)
