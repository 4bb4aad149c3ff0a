"""Baseline methods for ``python -m experiments compare`` (issue 8), registered with
``experiments.team.register`` on import: lawnmower, lawnmower-gp, lloyd, ergodic, random and
d2oc-known. Each is a per-agent ``onboard.policy.Policy`` inside the same ``onboard.mission.Mission``
as D²OC; all fly the same airframe limits (``onboard.core.limit_command``); the ones without a
mapper of their own use the D²OC renewal + Stage C as the common map estimator."""
from __future__ import annotations

from ..team import register
from ._common import EstimatorPolicy, MotionPolicy, fly, waypoint_velocity
from ._quantize import quantize
from .ergodic import ErgodicPolicy, SmcBasis, SmcState, SmcTeam, ergodic_plan
from .gp import GpMapper, LawnmowerGpPolicy, lawnmower_gp_plan
from .known import d2oc_known_plan
from .lawnmower import LawnmowerMotion, LawnmowerPolicy, lawnmower_plan, strip_tracks, track_xs
from .lloyd import LloydPolicy, lloyd_plan, voronoi_centroid
from .random_walk import RandomWalkPolicy, random_walk_plan

__all__ = ["BASELINES", "EstimatorPolicy", "MotionPolicy", "fly", "waypoint_velocity", "quantize",
           "ErgodicPolicy", "SmcBasis", "SmcState", "SmcTeam", "ergodic_plan", "GpMapper",
           "LawnmowerGpPolicy", "lawnmower_gp_plan", "d2oc_known_plan", "LawnmowerMotion",
           "LawnmowerPolicy", "lawnmower_plan", "strip_tracks", "track_xs", "LloydPolicy",
           "lloyd_plan", "voronoi_centroid", "RandomWalkPolicy", "random_walk_plan"]

BASELINES = {
    "lawnmower": lawnmower_plan,
    "lawnmower-gp": lawnmower_gp_plan,
    "lloyd": lloyd_plan,
    "ergodic": ergodic_plan,
    "random": random_walk_plan,
    "d2oc-known": d2oc_known_plan,
}
for _name, _factory in BASELINES.items():
    register(_name, _factory)
