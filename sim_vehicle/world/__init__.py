"""The simulated world: ground truth, plume generators, footprint sensor, quadrotor physics,
scenarios and metrics against the truth. Pure (numpy/scipy), reused by both harnesses."""
from .errors import FieldFileError, ScenarioError, WorldError
from .field import Field, load_field, make_field, save_field
from .plume import (PlumeConfig, PlumeSource, generate_gmm_field, generate_plume_field,
                    generate_ring_field, random_plume_field)
from .quadrotor import QuadParams, QuadState, initial_state, step_quad
from .scenario import (Prior, Scenario, biased_prior, build_landfill_scenario,
                       default_scenario_path, default_start_positions, load_prior, load_scenario,
                       make_prior, prior_path_for, save_prior, save_scenario)
from .sensor import FootprintSensor, SensorConfig, SensorFrame

__all__ = [
    "WorldError", "FieldFileError", "ScenarioError", "Field", "load_field", "make_field",
    "save_field", "PlumeConfig", "PlumeSource", "generate_gmm_field", "generate_plume_field",
    "generate_ring_field", "random_plume_field", "QuadParams", "QuadState", "initial_state",
    "step_quad", "Prior", "Scenario", "biased_prior", "build_landfill_scenario",
    "default_scenario_path", "default_start_positions", "load_prior", "load_scenario",
    "make_prior", "prior_path_for", "save_prior", "save_scenario", "FootprintSensor",
    "SensorConfig", "SensorFrame",
]
