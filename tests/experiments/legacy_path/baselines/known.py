"""``d2oc-known``: D²OC given the ground truth as its reference map (renewal off) — the setting
of the original D²OC papers and an upper bound on what mapping could reach.

The harness passes the truth on the 4 m grid; it is quantized to N_s weighted points (weighted
Lloyd, the same size as every other method's map) and handed to ``D2ocPolicy`` as the prior.
"""
from __future__ import annotations

import numpy as np

from onboard.core import EmpiricalEstimator

from experiments.errors import ExperimentError
from ..policy import D2ocPolicy
from ._quantize import quantize

__all__ = ["make_d2oc_known"]


def make_d2oc_known(ctx) -> D2ocPolicy:
    if ctx.truth_points_m is None or ctx.truth_weights is None:
        raise ExperimentError("d2oc-known needs the ground truth (truth_points_m / truth_weights) in its context")
    pts, w = quantize(ctx.truth_points_m, ctx.truth_weights, ctx.cfg.n_samples,
                      np.random.default_rng([ctx.seed, 41]))
    return D2ocPolicy(ctx, lambda _sysid: EmpiricalEstimator(), renewal=False, prior_points=pts,
                      prior_weights=w)
