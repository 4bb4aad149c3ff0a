"""Baseline methods for ``python -m experiments compare`` (issue 8), registered with
``experiments.policy.register`` on import: lawnmower, lawnmower-gp, lloyd, ergodic, random and
d2oc-known. All fly the same airframe limits (``onboard.core.limit_command``); the ones without a
mapper of their own use the D²OC renewal + Stage C as the common map estimator."""
from __future__ import annotations

from ..policy import register
from .ergodic import ErgodicPolicy, SmcBasis, SmcState
from .gp import GpMapper, LawnmowerGpPolicy
from .known import make_d2oc_known
from .lawnmower import LawnmowerMotion, LawnmowerPolicy, strip_tracks, track_xs
from .lloyd import LloydPolicy, voronoi_centroid
from .random_walk import RandomWalkPolicy
from ._common import Limiter, MapEstimator
from ._quantize import quantize

__all__ = ["BASELINES", "ErgodicPolicy", "SmcBasis", "SmcState", "GpMapper", "LawnmowerGpPolicy",
           "make_d2oc_known", "LawnmowerMotion", "LawnmowerPolicy", "strip_tracks", "track_xs",
           "LloydPolicy", "voronoi_centroid", "RandomWalkPolicy", "Limiter", "MapEstimator",
           "quantize"]

BASELINES = {
    "lawnmower": LawnmowerPolicy,
    "lawnmower-gp": LawnmowerGpPolicy,
    "lloyd": LloydPolicy,
    "ergodic": ErgodicPolicy,
    "random": RandomWalkPolicy,
    "d2oc-known": make_d2oc_known,
}
for _name, _factory in BASELINES.items():
    register(_name, _factory)
