"""``python -m experiments.diagnose``: why a decentralized team map is as good or as bad as it is.

One mission of the in-process harness, then the final map scored four ways against the truth
(exact W2 on the final grid):

- **team average**: the paper's ρ̂ = (1/N_a) Σ ρ̂_i, the figure every table reports;
- **Stage-C fusion**: all agents' final sets merged with ``onboard.core.merge`` as if every agent
  had met every other (what a ground station receiving every set could report);
- **measured only**: the union of the samples any agent has read (n_obs > 0), weights ∝ μ·A;
- per agent, the share of its map mass on samples it never read (n_obs = 0: prior beliefs);
- with ``--pooled-gp``: every reading of the same flights pooled into the ``lawnmower-gp`` map
  pipeline (``experiments.baselines.GpMapper``), which separates the motion from the estimator.

    python -m experiments.diagnose --field plumes --method d2oc-ai --seed 0 [--steps 3000] [--pooled-gp]
"""
from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace

import numpy as np

from comms.argtypes import nonneg_int, pos_float, pos_int
from onboard.core import D2ocConfig, merge
from runfolder import team_map
from sim_vehicle.world.metrics import grid_measure, w2

from .ablation import load_named_scenario
from .baselines import GpMapper
from .fields import resolve_field
from .harness import MissionConfig, run_mission
from .team import method_names

__all__ = ["map_views", "PooledGp", "main"]

log = logging.getLogger(__name__)


def map_views(sample_sets: list, cfg) -> dict:
    """Fused and measured-only team maps, and each agent's unmeasured mass share."""
    fused = merge(sample_sets[0], list(sample_sets[1:]), cfg) if len(sample_sets) > 1 else sample_sets[0]
    pts, w = [], []
    for s in sample_sets:
        m = s.n_obs > 0
        pts.append(s.pos_m[m])
        w.append(np.maximum(s.mu[m], 0.0) * s.area_m2[m])
    pts = np.vstack(pts) if pts else np.zeros((0, 2))
    w = np.concatenate(w) if w else np.zeros(0)
    unmeasured = [float(s.map_w[s.n_obs == 0].sum()) for s in sample_sets]
    return {"fused": (fused.pos_m, fused.map_w), "measured": (pts, w), "unmeasured_share": unmeasured}


class PooledGp:
    """A harness observer: every frame of the flights also goes into one GpMapper (the map
    pipeline of ``lawnmower-gp``); ``map()`` is its map of all the readings."""

    def __init__(self, cfg, seed: int):
        self.mapper = GpMapper(cfg.domain_m, cfg.uniform_density, np.random.default_rng([seed, 21]),
                               n_points=cfg.n_samples)

    def __call__(self, k: int, frames: list, team) -> None:
        for fr in frames:
            if fr is not None and len(fr.values):
                self.mapper.add(fr.positions_m, fr.values)

    def map(self):
        return self.mapper.density_map()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.diagnose", description=__doc__.split("\n\n")[0])
    p.add_argument("--field", default="plumes", help="benchmark name, landfill, genN or a field .npz")
    p.add_argument("--method", default="d2oc-ai")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--steps", type=pos_int, default=3000)
    p.add_argument("--final-cell", type=pos_float, default=4.0, help="grid cell (m) of the W2")
    p.add_argument("--pooled-gp", action="store_true",
                   help="also pool every reading of the same flights into the lawnmower-gp map pipeline")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if a.method not in method_names():
        p.error(f"unknown method {a.method!r}; choose from {', '.join(method_names())}")
    if a.field.startswith("gen") or a.field == "landfill":
        sc = load_named_scenario(a.field)
    else:
        sc = resolve_field(a.field).scenario
    d = replace(D2ocConfig(), t_op_s=a.steps * D2ocConfig().dt_s)
    pooled = PooledGp(d, a.seed) if a.pooled_gp else None
    r = run_mission(MissionConfig(method=a.method, seed=a.seed, steps=a.steps, eval_every_steps=0,
                                  final_cell_m=a.final_cell, d2oc=d), sc, observer=pooled)
    if r.sample_sets is None:
        p.error(f"method {a.method!r} keeps no D²OC sample sets (it brings its own map)")
    truth = grid_measure(sc.field, a.final_cell)
    v = map_views(r.sample_sets, d)
    avg = w2(*team_map(r.maps), truth)
    fused = w2(*v["fused"], truth)
    meas = w2(*v["measured"], truth) if v["measured"][1].sum() > 0 else float("nan")
    share = ", ".join(f"{x:.2f}" for x in v["unmeasured_share"])
    gp = ""
    if pooled is not None and pooled.map() is not None:
        gp = f" {w2(*pooled.map(), truth):.2f} |"
    print(f"{a.method} on {sc.name}, seed {a.seed}, {a.steps} steps, {a.final_cell:g} m grid")
    print("| team average W2 (m) | Stage-C fusion W2 (m) | measured samples only W2 (m) | unmeasured mass per agent |"
          + (" same flights, pooled GP map W2 (m) |" if a.pooled_gp else ""))
    print("|---|---|---|---|" + ("---|" if a.pooled_gp else ""))
    print(f"| {avg:.2f} | {fused:.2f} | {meas:.2f} | {share} |{gp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
