"""The pure D²OC core: numpy/scipy only; time and randomness are passed in."""
from .config import D2ocConfig
from .errors import ConfigError, CoreError, SampleSetError
from .renewal import Readings, RenewalStats, renew
from .samples import SampleSet, check_invariants, derive, empty_like, from_prior, support_areas
from .estimator import AgentView, EmpiricalEstimator, Estimates, Estimator, VirtualUpdate
from .stage_a import Selection, control_input, limit_command, rollout, select_samples
from .stage_b import coverage_update
from .stage_c import downsample, farthest_point_indices, merge
from .step import AgentState, StepDiagnostics, StepResult, d2oc_step, initial_agent

__all__ = [
    "D2ocConfig", "ConfigError", "CoreError", "SampleSetError", "Readings", "RenewalStats",
    "renew", "SampleSet", "check_invariants", "derive", "empty_like", "from_prior",
    "support_areas", "AgentView", "EmpiricalEstimator", "Estimates", "Estimator",
    "VirtualUpdate", "Selection", "control_input", "limit_command", "rollout", "select_samples",
    "coverage_update", "downsample", "farthest_point_indices", "merge", "AgentState",
    "StepDiagnostics", "StepResult", "d2oc_step", "initial_agent",
]
