"""The AI-augmented D²OC methods and the generated test/training scenarios.

Methods (registered with :mod:`experiments.team`):
- ``d2oc-ai``: MLP-MeanVar (shipped weights) + online MLP-AdaptiveStd in every agent;
- ``d2oc-meanvar``: MLP-MeanVar only (σ_v = 0) — ablation;
- ``d2oc-adaptive``: MLP-AdaptiveStd only (empirical μ, σ²) — ablation.
One estimator per agent (``onboard.mlp.AiEstimator``), its torch generator seeded from
(mission seed, 7, sysid), exactly as the networked agent builds it (``onboard.estimators``).
Options (``MissionConfig.options``): ``mlp_weights`` (path), ``adaptive`` (dict of
:class:`onboard.mlp.AdaptiveStdConfig` fields).

:func:`generated_scenario` builds a landfill-like scenario from a seed with the world's generators:
2–4 random vents, a random wind; the prior is :func:`sim_vehicle.world.biased_prior` of a wrong
field that misses one vent, displaces the others and turns the wind.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from onboard.mlp import AdaptiveStdConfig, AiEstimator, load_weights, default_weights_path
from sim_vehicle.world import (PlumeConfig, PlumeSource, Scenario, biased_prior,
                               default_start_positions, generate_plume_field)

from .team import MissionContext, TeamPlan, d2oc_plan, register, typed_options

__all__ = ["generated_scenario", "ai_plan"]


def _adaptive_cfg(ctx: MissionContext) -> AdaptiveStdConfig:
    return typed_options(AdaptiveStdConfig, ctx.options.get("adaptive"), "adaptive")


def ai_plan(ctx: MissionContext, meanvar: bool = True, adaptive: bool = True) -> TeamPlan:
    acfg = _adaptive_cfg(ctx)
    if not adaptive:
        acfg = replace(acfg, enabled=False)
    weights = load_weights(ctx.options.get("mlp_weights") or default_weights_path()) if meanvar else None

    def estimator(sysid: int) -> AiEstimator:
        return AiEstimator([int(ctx.seed), 7, int(sysid)], weights, acfg, meanvar=meanvar)

    return d2oc_plan(ctx, estimator, renewal=True)


register("d2oc-ai", lambda ctx: ai_plan(ctx, True, True))
register("d2oc-meanvar", lambda ctx: ai_plan(ctx, True, False))
register("d2oc-adaptive", lambda ctx: ai_plan(ctx, False, True))


def generated_scenario(seed: int, n_sources: tuple[int, int] = (3, 4), name: str | None = None) -> Scenario:
    """A random vent field and a biased prior that misses one vent (deterministic in ``seed``)."""
    rng = np.random.default_rng([int(seed), 424242])
    k = int(rng.integers(n_sources[0], n_sources[1] + 1))
    srcs = []
    while len(srcs) < k:  # vents at least 35 m apart, 25 m inside the domain
        x, y = rng.uniform(25.0, 175.0, 2)
        if all(np.hypot(x - s.x_m, y - s.y_m) > 35.0 for s in srcs):
            srcs.append(PlumeSource(float(x), float(y), float(rng.uniform(0.5, 1.2))))
    wind = float(rng.uniform(0.0, 360.0))
    cfg = PlumeConfig(wind_from_deg=wind, spread_y=float(rng.uniform(0.15, 0.3)),
                      meander_m=float(rng.uniform(2.0, 4.0)))
    field = generate_plume_field(srcs, cfg)
    miss = int(rng.integers(k))
    wrong = [PlumeSource(s.x_m + float(rng.normal(0, 12.0)), s.y_m + float(rng.normal(0, 12.0)), s.rate)
             for i, s in enumerate(srcs) if i != miss]
    wrong_field = generate_plume_field(wrong, PlumeConfig(wind_from_deg=wind + float(rng.choice([-20.0, 20.0])),
                                                          spread_y=cfg.spread_y, meander_m=cfg.meander_m))
    prior = biased_prior(wrong_field, rng)
    return Scenario(name or f"gen{seed}", field, prior, default_start_positions(field, 16))
