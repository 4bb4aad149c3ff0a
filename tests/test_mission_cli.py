"""``--mission FILE`` in every program (comms.missionargs): the file and the equivalent flags give
the same frozen configuration objects; a flag given on the command line overrides its key; the
WGS84 polygon lands in each program's domain in the mission ENU frame; the mission launcher passes
the file on to the simulator and every agent it starts. (Broken and contradictory files: rows of
tests/test_cli_bad_input.py.)"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from comms.geodesy import Geodetic, enu_to_geodetic, geodetic_to_enu
from comms.missionargs import EXPERIMENTS, ONBOARD, SIM_VEHICLE, GROUNDSTATION_MISSION, parse_with_mission
from comms.missionfile import default_mission_path, load_mission, uniform_prior_file

LANDFILL = str(default_mission_path())
LANDFILL_PRIOR = str((default_mission_path().parent / "../../sim_vehicle/world/data/landfill_prior.npz").resolve())
ORIGIN = Geodetic(47.3971, 8.5462, 512.0)
AREA_ENU_M = np.array([[20.0, 30.0], [170.0, 20.0], [185.0, 120.0], [100.0, 190.0], [15.0, 150.0]])


@pytest.fixture(scope="module")
def north(tmp_path_factory) -> Path:
    """A mission unlike every default: a WGS84 pentagon, a uniform prior, 3 agents, rtl."""
    lat, lon, _ = enu_to_geodetic(np.column_stack([AREA_ENU_M, np.zeros(len(AREA_ENU_M))]), ORIGIN)
    poly = ", ".join(f"[{a:.10f}, {o:.10f}]" for a, o in zip(lat, lon))
    p = tmp_path_factory.mktemp("mission") / "north.toml"
    p.write_text(f"""
[mission]
name = "north"
n_samples = 120
steps = 450
dt_s = 0.1
end_action = "rtl"
prior = "uniform"

[origin]
lat = {ORIGIN.lat_deg}
lon = {ORIGIN.lon_deg}
alt_amsl_m = {ORIGIN.alt_m}

[area]
polygon = [{poly}]
fence_margin_m = 8.0

[altitude]
above_home_m = 15.0
min_above_ground_m = 6.0

[team]
sysids = [2, 1, 3]
""")
    return p


def _domain_from_file(path: Path) -> list[float]:
    """The bounding box of the file's own lat/lon vertices in the ENU frame of its origin,
    computed here from comms.geodesy (not through the mission loader)."""
    import tomllib
    raw = tomllib.loads(path.read_text())
    v = np.array(raw["area"]["polygon"], float)
    o = raw["origin"]
    enu = geodetic_to_enu(v[:, 0], v[:, 1], np.full(len(v), o["alt_amsl_m"]),
                          Geodetic(o["lat"], o["lon"], o["alt_amsl_m"]))
    return [float(enu[:, 0].min()), float(enu[:, 0].max()), float(enu[:, 1].min()), float(enu[:, 1].max())]


def _num(v: float) -> str:
    return repr(float(v))


# ------------------------------------------------------------------ onboard
def _agent(argv):
    from onboard.cli import config_from_args, parse_args
    return config_from_args(parse_args(argv))


def test_onboard_landfill_file_equals_flags():
    flags = ["--sysid", "3", "--agents", "5", "--domain", "0", "200", "0", "200", "--fence-margin-m", "5",
             "--n-samples", "300", "--steps", "3000", "--dt", "0.2", "--end-action", "land",
             "--prior", LANDFILL_PRIOR, "--takeoff-alt", "10"]
    from_file = _agent(["--sysid", "3", "--mission", LANDFILL])
    # the file also gives the mission frame (its origin and survey polygon; no flag gives the polygon)
    m = load_mission(Path(LANDFILL))
    assert from_file.mission_frame.origin == m.origin
    np.testing.assert_allclose(from_file.mission_frame.area_m, m.area.vertices_m, atol=1e-9)
    assert replace(from_file, mission_frame=None) == _agent(flags)


def test_onboard_polygon_file_equals_flags(north):
    dom = _domain_from_file(north)
    assert dom == pytest.approx([15.0, 185.0, 20.0, 190.0], abs=1e-3)   # the polygon's ENU vertices, back
    prior = uniform_prior_file(load_mission(north))
    flags = ["--sysid", "2", "--agents", "3", "--domain", *map(_num, dom), "--fence-margin-m", "8",
             "--n-samples", "120", "--steps", "450", "--dt", "0.1", "--end-action", "rtl",
             "--prior", str(prior), "--takeoff-alt", "15"]
    from_file = _agent(["--sysid", "2", "--mission", str(north)])
    assert from_file.domain_m == pytest.approx(tuple(dom), abs=1e-9)
    assert from_file.mission_frame.origin == load_mission(north).origin
    assert replace(from_file, mission_frame=None) == replace(_agent(flags), domain_m=from_file.domain_m)
    with np.load(prior) as z:      # "uniform": N_s equal weights over the polygon
        pts, w = z["points"], z["weights"]
    from comms.polygon import contains
    assert len(pts) == 120 and np.allclose(w, 1 / 120) and contains(AREA_ENU_M, pts).all()


def test_onboard_flags_override_keys(north, tmp_path):
    cfg = _agent(["--sysid", "2", "--mission", str(north), "--steps=77", "--dt", "0.3", "--end-act", "hold"])
    assert (cfg.steps, cfg.dt_s, cfg.end_action) == (77, 0.3, "hold")   # given (abbreviated too): the flag
    assert (cfg.n_agents, cfg.n_samples, cfg.takeoff_alt_m, cfg.geofence_margin_m) == (3, 120, 15.0, 8.0)
    scen = tmp_path / "other.npz"
    prior = tmp_path / "other_prior.npz"
    prior.write_bytes(Path(LANDFILL_PRIOR).read_bytes())
    assert _agent(["--sysid", "1", "--mission", str(north), "--scenario", str(scen)]).prior_path == prior
    assert _agent(["--sysid", "6", "--agents", "6", "--mission", str(north)]).n_agents == 6   # team overridden


# ------------------------------------------------------------------ sim_vehicle
def _sim(argv):
    from sim_vehicle.cli import config_from_args, parse_args
    return config_from_args(parse_args(argv))[0]


def test_sim_landfill_file_equals_flags():
    flags = ["--n", "5", "--home-lat-deg", "40.579", "--home-lon-deg", "-74.19", "--home-alt-m", "25"]
    assert _sim(["--mission", LANDFILL]) == _sim(flags)
    assert _sim(["--mission", LANDFILL, "--n", "2"]) == _sim(flags[:1] + ["2"] + flags[2:])


def test_sim_polygon_file_equals_flags(north):
    cfg = _sim(["--mission", str(north)])
    assert cfg == _sim(["--n", "3", "--home-lat-deg", _num(ORIGIN.lat_deg), "--home-lon-deg", _num(ORIGIN.lon_deg),
                        "--home-alt-m", _num(ORIGIN.alt_m)])
    assert [v.sysid for v in cfg.vehicles] == [1, 2, 3]


# ------------------------------------------------------------------ groundstation mission
def _gs(argv):
    from groundstation.cli import mission_config
    return mission_config(argv)[0]


def test_groundstation_landfill_file_equals_flags():
    cfg = _gs(["--mission", LANDFILL])
    flags = _gs(["--n", "5", "--steps", "3000", "--dt", "0.2", "--prior", LANDFILL_PRIOR, "--takeoff-alt", "10"])
    assert cfg.mission_path == Path(LANDFILL).resolve()
    assert replace(cfg, mission_path=None) == flags


def test_groundstation_passes_the_file_to_the_sim_and_agents(north):
    from groundstation.launch import agent_argv, sim_argv
    cfg = _gs(["--mission", str(north), "--seed", "4"])
    prior = str(uniform_prior_file(load_mission(north)))
    assert replace(cfg, mission_path=None) == _gs(["--n", "3", "--steps", "450", "--dt", "0.1", "--prior", prior,
                                                    "--takeoff-alt", "15", "--seed", "4"])
    from sim_vehicle.world import default_scenario_path
    sim = sim_argv("py", cfg, str(default_scenario_path()), [])
    assert sim[sim.index("--mission") + 1] == str(north.resolve())
    assert _sim(sim[3:]).vehicles[0].origin.lat_deg == ORIGIN.lat_deg
    for sysid in (1, 3):
        argv = agent_argv("py", cfg, sysid, cfg.prior_path, Path("/tmp/o"), [], [])
        assert argv[argv.index("--mission") + 1] == str(north.resolve())
        agent = _agent(argv[3:])
        # the launcher's own values, and from the file what only the file gives
        assert (agent.sysid, agent.n_agents, agent.steps, agent.dt_s, agent.takeoff_alt_m) == (sysid, 3, 450, 0.1, 15.0)
        assert (agent.end_action, agent.n_samples, agent.geofence_margin_m) == ("rtl", 120, 8.0)
        assert agent.domain_m == pytest.approx(tuple(_domain_from_file(north)), abs=1e-9)
    assert "--mission" not in sim_argv("py", _gs([]), "field.npz", [])


# ------------------------------------------------------------------ experiments
def _exp(argv):
    from experiments.cli import mission_config, run_parser
    a = parse_with_mission(run_parser(), argv, EXPERIMENTS)
    return mission_config(a, a.method), a.field, a.prior


def test_experiments_landfill_file_equals_flags():
    flags = ["--agents", "5", "--domain", "0", "200", "0", "200", "--n-samples", "300", "--steps", "3000",
             "--dt", "0.2", "--prior", LANDFILL_PRIOR]
    assert _exp(["--mission", LANDFILL]) == _exp(flags)


def test_experiments_polygon_file_equals_flags(north):
    dom = _domain_from_file(north)
    prior = str(uniform_prior_file(load_mission(north)))
    (mc, field, pr) = _exp(["--mission", str(north), "--seed", "2"])
    (mf, field_f, pr_f) = _exp(["--agents", "3", "--domain", *map(_num, dom), "--n-samples", "120", "--steps", "450",
                                "--dt", "0.1", "--prior", prior, "--seed", "2"])
    assert mc.d2oc.domain_m == pytest.approx(tuple(dom), abs=1e-9)
    assert replace(mc, d2oc=replace(mc.d2oc, domain_m=mf.d2oc.domain_m)) == mf and (field, pr) == (field_f, pr_f)
    assert (mc.n_agents, mc.d2oc.n_samples, mc.d2oc.dt_s, mc.d2oc.t_op_s) == (3, 120, 0.1, pytest.approx(45.0))


def test_every_binding_names_a_real_flag():
    """Each key's flag exists in its program's parser with that dest (the --help table is true)."""
    from experiments.cli import run_parser
    from groundstation.cli import mission_parser
    from onboard.cli import build_parser as onboard_parser
    from sim_vehicle.cli import build_parser as sim_parser
    for spec, parser in ((ONBOARD, onboard_parser()), (SIM_VEHICLE, sim_parser()),
                         (GROUNDSTATION_MISSION, mission_parser()), (EXPERIMENTS, run_parser())):
        opts = parser._option_string_actions
        for b in spec.bindings:
            assert b.flag in opts and opts[b.flag].dest == b.dest, (spec.prog, b.flag)
            assert b.flag in opts["--mission"].help
