"""``d2oc-known``: D²OC given the ground truth as its reference map (renewal off) — the setting
of the original D²OC papers and an upper bound on what mapping could reach.

The harness passes the truth on the 4 m grid; it is quantized to N_s weighted points (weighted
Lloyd, the same size as every other method's map) and flown by D²OC as the agents' prior.
"""
from __future__ import annotations

import numpy as np

from ..errors import ExperimentError
from ..team import TeamPlan, d2oc_plan
from ._quantize import quantize

__all__ = ["d2oc_known_plan"]


def d2oc_known_plan(ctx) -> TeamPlan:
    if ctx.truth_points_m is None or ctx.truth_weights is None:
        raise ExperimentError("d2oc-known needs the ground truth (truth_points_m / truth_weights) in its context")
    pts, w = quantize(ctx.truth_points_m, ctx.truth_weights, ctx.cfg.n_samples,
                      np.random.default_rng([ctx.seed, 41]))
    return d2oc_plan(ctx, renewal=False, prior=(pts, w))
