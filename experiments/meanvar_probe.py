"""Does MLP-MeanVar predict a sample's density better than the prior belief, where there is no
reading yet? (The measurement behind keeping MeanVar on the kernel map, docs/ALGORITHM.md.)

``python -m experiments.meanvar_probe --fields plumes ring weak compact landfill hidden --seeds 100 101``

Flies ``d2oc-ai`` missions (5 agents, the benchmark fields' biased priors). At the given steps,
agent 1's samples with no reading (n_obs = 0) are scored three ways against the truth (field
density at the sample over the uniform density, relative units): the prior belief they carry (μ
of an unmeasured sample), and MLP-MeanVar's μ. Prints one table row per (field, seed, step) and
the mean absolute errors per field. Tune-only: use tuning seeds (100-109), not report seeds.
"""
from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

__all__ = ["Snapshot", "probe"]


@dataclass(frozen=True)
class Snapshot:
    field: str
    seed: int
    step: int
    n_unread: int
    mae_prior: float
    mae_meanvar: float


def probe(field: str, seed: int, steps: tuple[int, ...] = (300, 900, 1500)) -> list[Snapshot]:
    """One d2oc-ai mission of max(steps) + 1 steps on ``field``; a snapshot at each of ``steps``."""
    from experiments.fields import build_field
    from experiments.harness import MissionConfig, run_mission
    from onboard.mlp import ai_estimator as AE

    bf = build_field(field)
    fld = bf.scenario.field
    out: dict[int, Snapshot] = {}
    orig = AE.AiEstimator.estimate

    def estimate(self, s, agent, cfg):
        e = orig(self, s, agent, cfg)
        if agent.sysid == 1 and agent.step in steps and agent.step not in out:
            un = s.n_obs == 0
            if un.any():
                truth = fld.value_at(s.pos_m[un]) / fld.uniform_density
                out[agent.step] = Snapshot(field, seed, agent.step, int(un.sum()),
                                           float(np.abs(s.mu[un] - truth).mean()),
                                           float(np.abs(e.mu[un] - truth).mean()))
        return e

    AE.AiEstimator.estimate = estimate
    try:
        run_mission(MissionConfig(method="d2oc-ai", steps=max(steps) + 1, seed=seed, evaluate=False), bf.scenario)
    finally:
        AE.AiEstimator.estimate = orig
    return [out[k] for k in sorted(out)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.meanvar_probe", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fields", nargs="+", default=["plumes", "ring", "weak", "compact", "landfill", "hidden"])
    p.add_argument("--seeds", nargs="+", type=int, default=[100, 101])
    p.add_argument("--steps", nargs="+", type=int, default=[300, 900, 1500])
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    rows: list[Snapshot] = []
    for f in a.fields:
        for seed in a.seeds:
            log.info("flying d2oc-ai on %s, seed %d", f, seed)
            rows += probe(f, seed, tuple(a.steps))
    print("| field | seed | step | unread samples | MAE prior belief | MAE MeanVar |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r.field} | {r.seed} | {r.step} | {r.n_unread} | {r.mae_prior:.3f} | {r.mae_meanvar:.3f} |")
    print()
    print("| field | snapshots | MeanVar closer | mean MAE prior | mean MAE MeanVar |")
    print("|---|---|---|---|---|")
    for f in a.fields:
        rs = [r for r in rows if r.field == f]
        if rs:
            print(f"| {f} | {len(rs)} | {sum(r.mae_meanvar < r.mae_prior for r in rs)} | "
                  f"{np.mean([r.mae_prior for r in rs]):.3f} | {np.mean([r.mae_meanvar for r in rs]):.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
