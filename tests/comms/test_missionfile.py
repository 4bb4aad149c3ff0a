"""The mission file: the shipped landfill mission, the schema's one-line errors, conversions."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from comms import polygon as poly
from comms.errors import ConfigError
from comms.geodesy import enu_to_geodetic
from comms.missionfile import (MissionFileError, _TABLES, bounding_domain_m, default_mission_path, describe,
                               load_mission, main, parse_mission, polygon_to_enu_m, prior_points)

REPO = Path(__file__).resolve().parents[2]
SCENARIO_DIR = REPO / "sim_vehicle" / "world" / "data"

BASE = """\
[mission]
name = "t"
steps = 100
dt_s = 0.2
end_action = "land"
prior = "uniform"

[origin]
lat = 40.579
lon = -74.19
alt_amsl_m = 25.0

[area]
box_m = { x_min_m = 0.0, x_max_m = 200.0, y_min_m = 0.0, y_max_m = 200.0 }

[altitude]
above_home_m = 10.0
min_above_ground_m = 5.0

[team]
sysids = [1, 2, 3]
"""

POLY = "polygon = [[40.5790, -74.1900], [40.5790, -74.1876], [40.5808, -74.1876], [40.5808, -74.1900]]"


def _box_line(new: str) -> str:
    return BASE.replace("box_m = { x_min_m = 0.0, x_max_m = 200.0, y_min_m = 0.0, y_max_m = 200.0 }", new)


def test_shipped_landfill_mission_matches_the_default_domain_and_scenario():
    m = load_mission()
    assert m.path == default_mission_path() and m.name == "landfill"
    assert m.domain_m == (0.0, 200.0, 0.0, 200.0) == bounding_domain_m(m)
    with np.load(SCENARIO_DIR / "landfill.npz") as z:
        assert tuple(z["extent"]) == m.domain_m
    assert m.prior_path == (SCENARIO_DIR / "landfill_prior.npz").resolve()
    assert (m.n_samples, m.steps, m.dt_s, m.end_action) == (300, 3000, 0.2, "land")
    assert m.team.sysids == (1, 2, 3, 4, 5) and m.team.n_agents == 5
    assert (m.altitude.above_home_m, m.altitude.min_above_ground_m, m.area.fence_margin_m) == (10.0, 5.0, 5.0)
    pts, w = prior_points(m)
    assert pts.shape == (300, 2) and w.sum() == pytest.approx(1.0)


def test_shipped_file_is_package_data():
    text = (REPO / "pyproject.toml").read_text()
    assert '"comms" = ["missions/*.toml"]' in text
    assert default_mission_path().is_file()


def test_the_commented_polygon_in_the_shipped_file_is_the_same_area():
    text = default_mission_path().read_text()
    block = re.search(r"#   (polygon = \[\[.*?\]\])\n", text.replace("\n#              ", " "), re.S).group(1)
    m_box = load_mission()
    text2 = text.replace("box_m = { x_min_m = 0.0, x_max_m = 200.0, y_min_m = 0.0, y_max_m = 200.0 }", block)
    m_poly = parse_mission(text2, default_mission_path())
    assert m_poly.area.kind == "polygon"
    assert np.abs(m_poly.area.polygon_m - m_box.area.polygon_m).max() < 1.5e-3  # 8 decimals ≈ 1 mm
    assert np.allclose(m_poly.area.vertices_deg, m_box.area.vertices_deg, atol=1e-8)


def test_box_m_keeps_exact_metres_and_gives_geodetic_vertices():
    m = parse_mission(BASE, "mission.toml")
    assert m.area.vertices_m == ((0.0, 0.0), (200.0, 0.0), (200.0, 200.0), (0.0, 200.0))
    back = polygon_to_enu_m(m.area.vertices_deg, m.origin)
    assert np.abs(back - m.area.polygon_m).max() < 1e-6


def test_lat_lon_box_and_polygon_orientation():
    m = parse_mission(_box_line("box = { lat_min = 40.579, lat_max = 40.5808, lon_min = -74.19, lon_max = -74.1876 }"))
    x0, x1, y0, y1 = m.domain_m
    assert x0 == pytest.approx(0.0, abs=1e-6) and y0 == pytest.approx(0.0, abs=1e-6)
    assert x1 == pytest.approx(203.2, abs=0.5) and y1 == pytest.approx(199.9, abs=0.5)
    cw = "polygon = [[40.5790, -74.1900], [40.5808, -74.1900], [40.5808, -74.1876], [40.5790, -74.1876], [40.5790, -74.1900]]"
    m2 = parse_mission(_box_line(cw))  # clockwise and closed like KML: reordered, ring opened
    assert len(m2.area.vertices_deg) == 4 and poly.signed_area_m2(m2.area.polygon_m) > 0
    assert np.allclose(sorted(m2.area.vertices_m), sorted(m.area.vertices_m), atol=1e-6)


def test_relative_prior_resolves_against_the_file(tmp_path):
    rng = np.random.default_rng(0)
    np.savez(tmp_path / "p.npz", points=rng.uniform(0, 200, (50, 2)), weights=np.ones(50))
    (tmp_path / "sub").mkdir()
    f = tmp_path / "sub" / "m.toml"
    f.write_text(BASE.replace('prior = "uniform"', 'prior = "../p.npz"'))
    m = load_mission(f)
    assert m.prior_path == (tmp_path / "p.npz").resolve() and not m.prior_uniform
    pts, w = prior_points(m)
    assert pts.shape == (50, 2) and w == pytest.approx(np.full(50, 0.02))


@pytest.mark.parametrize("n", [1, 7, 300, 1000])
def test_uniform_prior_fills_the_polygon_with_n_samples(n):
    m = parse_mission(_box_line(POLY).replace("steps = 100", f"steps = 100\nn_samples = {n}"))
    assert m.prior_uniform
    pts, w = prior_points(m)
    assert pts.shape == (n, 2) and np.all(poly.contains(m.area.polygon_m, pts))
    assert w == pytest.approx(np.full(n, 1.0 / n))


def test_missing_file_and_syntax_error():
    with pytest.raises(MissionFileError, match="nope.toml: no such file"):
        load_mission("/nonexistent/nope.toml")
    with pytest.raises(MissionFileError, match=r"^mission.toml:3: not valid TOML"):
        parse_mission("[mission]\nsteps = 1\nname = \n", "mission.toml")


def _bad_prior(tmp_path, name, **arrays):
    np.savez(tmp_path / name, **arrays)
    return BASE.replace('prior = "uniform"', f'prior = "{name}"')


# (mutation of BASE, expected one-line error: a regex on the full message)
ERRORS = [
    ("unknown key", lambda t: t.replace("dt_s = 0.2", "dt_s = 0.2\nspeed = 3"),
     r"^mission\.toml:5: \[mission\] speed: unknown key \(allowed in \[mission\]: name, n_samples"),
    ("unknown table", lambda t: t + "\n[wind]\nspeed = 3\n", r"^mission\.toml:23: \[wind\]: unknown table"),
    ("unknown top-level key", lambda t: "version = 2\n" + t, r"^mission\.toml: unknown top-level key 'version'"),
    ("missing table", lambda t: t.replace("[team]\nsysids = [1, 2, 3]\n", ""), r"^mission\.toml: missing table \[team\]"),
    ("missing key", lambda t: t.replace("lat = 40.579\n", ""), r"^mission\.toml:8: \[origin\]: missing key 'lat'"),
    ("origin lat out of range", lambda t: t.replace("lat = 40.579", "lat = 140.579"),
     r"^mission\.toml:9: \[origin\] lat: must be in -90\.\.90 deg, got 140\.579"),
    ("origin lon not a number", lambda t: t.replace("lon = -74.19", 'lon = "74W"'),
     r"^mission\.toml:10: \[origin\] lon: must be a finite number"),
    ("polygon of two vertices", lambda t: _box_line("polygon = [[40.579, -74.19], [40.58, -74.19]]"),
     r"^mission\.toml:14: \[area\] polygon: needs >= 3 vertices, got 2"),
    ("polygon vertex latitude", lambda t: _box_line("polygon = [[40.579, -74.19], [95.0, -74.19], [40.58, -74.18]]"),
     r"^mission\.toml:14: \[area\] polygon\[1\] lat: must be in -90\.\.90 deg"),
    ("polygon not pairs", lambda t: _box_line("polygon = [[40.579, -74.19, 3.0], [40.58, -74.19], [40.58, -74.18]]"),
     r"\[area\] polygon: must be a list of \[lat, lon\] pairs"),
    ("self-intersecting polygon", lambda t: _box_line(
        "polygon = [[40.5790, -74.1900], [40.5808, -74.1876], [40.5790, -74.1876], [40.5808, -74.1900]]"),
     r"^mission\.toml:14: \[area\] polygon: polygon intersects itself \(edges 0 and 2\)"),
    ("repeated vertex", lambda t: _box_line(
        "polygon = [[40.5790, -74.1900], [40.5790, -74.1876], [40.5790, -74.1876], [40.5808, -74.1900]]"),
     r"\[area\] polygon: vertices 1 and 2 coincide"),
    ("degenerate polygon", lambda t: _box_line("polygon = [[40.5790, -74.1900], [40.5800, -74.1890], [40.5810, -74.1880]]"),
     r"\[area\] polygon: polygon (has no area|intersects itself)"),
    ("lat lon swapped", lambda t: _box_line("polygon = [[-74.1900, 40.5790], [-74.1876, 40.5790], [-74.1876, 40.5808]]"),
     r"\[area\] polygon: vertex 0 is \d+\.\d km from the origin \(limit 10 km; lat and lon swapped\?\)"),
    ("one vertex swapped, its index as in the file (a clockwise polygon is reordered)", lambda t: _box_line(
        "polygon = [[40.5790, -74.1876], [-74.1876, 40.5808], [40.5808, -74.1900], [40.5790, -74.1900]]"),
     r"\[area\] polygon: vertex 1 is \d+\.\d km from the origin"),
    ("two shapes", lambda t: t.replace("[area]\n", "[area]\n" + POLY + "\n"),
     r"^mission\.toml:13: \[area\]: set exactly one of polygon, box, box_m \(got polygon, box_m\)"),
    ("no shape", lambda t: _box_line("fence_margin_m = 3.0"), r"\[area\]: set exactly one of polygon, box, box_m \(got none\)"),
    ("inverted box_m", lambda t: _box_line("box_m = { x_min_m = 200.0, x_max_m = 0.0, y_min_m = 0.0, y_max_m = 200.0 }"),
     r"^mission\.toml:14: \[area\] box_m: needs x_max_m > x_min_m"),
    ("box_m unknown key", lambda t: _box_line("box_m = { x_min_m = 0.0, x_max_m = 1.0, y_min_m = 0.0, y_max = 1.0 }"),
     r"\[area\] box_m: unknown key 'y_max'"),
    ("box missing key", lambda t: _box_line("box = { lat_min = 40.579, lat_max = 40.5808, lon_min = -74.19 }"),
     r"\[area\] box: missing lon_max"),
    ("fence margin too large", lambda t: t.replace("[area]\n", "[area]\nfence_margin_m = 80.0\n"),
     r"^mission\.toml:14: \[area\] fence_margin_m: must be in 0\.\.50 m, got 80\.0"),
    ("altitude too high", lambda t: t.replace("above_home_m = 10.0", "above_home_m = 500.0"),
     r"^mission\.toml:17: \[altitude\] above_home_m: must be in 0\.5\.\.120 m"),
    ("ground floor above mission altitude", lambda t: t.replace("min_above_ground_m = 5.0", "min_above_ground_m = 12.0"),
     r"^mission\.toml:18: \[altitude\] min_above_ground_m: 12 m exceeds above_home_m 10 m"),
    ("duplicate sysids", lambda t: t.replace("sysids = [1, 2, 3]", "sysids = [1, 2, 2]"),
     r"^mission\.toml:21: \[team\] sysids: repeats \[2\]"),
    ("sysids not 1..N", lambda t: t.replace("sysids = [1, 2, 3]", "sysids = [1, 2, 7]"),
     r"\[team\] sysids: must be exactly 1\.\.3 \(one ledger slot per agent\), got \[1, 2, 7\]"),
    ("sysid a bool", lambda t: t.replace("sysids = [1, 2, 3]", "sysids = [true]"), r"\[team\] sysids: must be an integer"),
    ("empty team", lambda t: t.replace("sysids = [1, 2, 3]", "sysids = []"), r"\[team\] sysids: needs a non-empty list"),
    ("steps a float", lambda t: t.replace("steps = 100", "steps = 100.0"), r"^mission\.toml:3: \[mission\] steps: must be an integer"),
    ("dt out of range", lambda t: t.replace("dt_s = 0.2", "dt_s = 0.0"), r"^mission\.toml:4: \[mission\] dt_s: must be in 0\.01\.\.10 s"),
    ("end action", lambda t: t.replace('end_action = "land"', 'end_action = "crash"'),
     r"^mission\.toml:5: \[mission\] end_action: must be one of land, rtl, hold, got 'crash'"),
    ("missing prior file", lambda t: t.replace('prior = "uniform"', 'prior = "old_survey.npz"'),
     r"^mission\.toml:6: \[mission\] prior: .*old_survey\.npz: no such file"),
    ("prior not a string", lambda t: t.replace('prior = "uniform"', "prior = 3"), r"\[mission\] prior: must be a \.npz path"),
]


@pytest.mark.parametrize("case, mutate, expected", ERRORS, ids=[e[0] for e in ERRORS])
def test_schema_errors_are_one_line_and_name_the_key(case, mutate, expected):
    with pytest.raises(MissionFileError) as exc:
        parse_mission(mutate(BASE), "mission.toml")
    msg = str(exc.value)
    assert "\n" not in msg
    assert re.search(expected, msg), msg
    assert isinstance(exc.value, ConfigError) and isinstance(exc.value, ValueError)


def test_the_base_text_is_valid():
    m = parse_mission(BASE, "mission.toml")  # the error table above mutates a valid file
    assert m.steps == 100 and m.team.sysids == (1, 2, 3) and m.prior_uniform


@pytest.mark.parametrize("arrays, expected", [
    (dict(points=np.zeros((5, 2))), r"needs arrays points and weights"),
    (dict(points=np.zeros((5, 3)), weights=np.ones(5)), r"points \(5, 3\) and weights \(5,\) do not match"),
    (dict(points=np.full((5, 2), 50.0), weights=-np.ones(5)), r"weights not >= 0"),
    (dict(points=np.full((5, 2), 500.0), weights=np.ones(5)), r"5 of 5 points lie outside the area's domain"),
])
def test_prior_contents_are_checked(tmp_path, arrays, expected):
    f = tmp_path / "m.toml"
    f.write_text(_bad_prior(tmp_path, "p.npz", **arrays))
    with pytest.raises(MissionFileError, match=r"^m\.toml:6: \[mission\] prior: .*" + expected):
        load_mission(f)


def test_validation_lives_in_the_dataclasses():
    m = parse_mission(BASE)
    with pytest.raises(MissionFileError, match=r"\[mission\] steps: must be in 1\.\."):
        dataclasses.replace(m, steps=0)
    with pytest.raises(MissionFileError, match=r"\[team\] sysids: repeats"):
        dataclasses.replace(m.team, sysids=(1, 1))
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.steps = 5  # type: ignore[misc]


def test_every_key_is_documented():
    doc = (REPO / "docs" / "ONBOARD.md").read_text()
    section = doc[doc.index("## Mission file"):]
    for table, keys in _TABLES.items():
        assert f"[{table}]" in section
        for k in keys:
            assert f"`{k}`" in section, f"[{table}] {k} missing from docs/ONBOARD.md"


def test_geodetic_vertices_of_box_m_round_trip_through_the_origin():
    m = load_mission()
    lat, lon = np.array(m.area.vertices_deg).T
    enu = np.column_stack([m.area.polygon_m, np.zeros(4)])
    la, lo, _ = enu_to_geodetic(enu, m.origin)
    assert np.allclose(la, lat, atol=1e-12) and np.allclose(lo, lon, atol=1e-12)


def test_check_command_describes_or_names_the_error(tmp_path, capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert out == describe(load_mission()) + "\n"
    assert "origin: lat 40.5790000 lon -74.1900000 alt 25.0 m AMSL" in out
    assert "area: box_m, 4 vertices, 4.00 ha, domain x 0.0..200.0 m, y 0.0..200.0 m, fence margin 5 m" in out
    assert "team: sysids [1, 2, 3, 4, 5]; N_s 300, M 3000 steps of 0.2 s (600 s), then land" in out
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace("sysids = [1, 2, 3]", "sysids = [1, 2, 3]\nleader = 1"))
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert err == "mission file: error: bad.toml:22: [team] leader: unknown key (allowed in [team]: sysids)\n"
