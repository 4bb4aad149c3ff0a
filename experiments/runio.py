"""Write an in-process MissionResult as a run folder (DESIGN §7) with its figures."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from runfolder import RunSummary, write_report, write_run

from .harness import MissionResult

__all__ = ["summary_of", "write_result"]


def summary_of(r: MissionResult, scenario_name: str, field_path: str | None,
               prior_path: str | None) -> RunSummary:
    """The typed summary of one in-process mission (W2 values as the harness scored them)."""
    mc = r.config
    params = {k: v for k, v in dataclasses.asdict(mc).items() if k not in ("d2oc", "sensor", "quad")}
    return RunSummary(
        harness="in-process", method=mc.method, seed=mc.seed, scenario=scenario_name,
        field=field_path, prior=prior_path,
        parameters={"mission": params, "d2oc": dataclasses.asdict(mc.d2oc),
                    "sensor": dataclasses.asdict(mc.sensor), "quad": dataclasses.asdict(mc.quad)},
        w2_map_final=r.w2_map_final, w2_coverage_final=r.w2_coverage_final,
        w2_agents_final={f"agent{i + 1}": v for i, v in enumerate(r.w2_agents_final)},
        w2_prior=r.w2_prior, w2_floor=r.w2_floor,
        series={"t_s": r.times_s, "w2_map": r.w2_map_series, "w2_coverage": r.w2_coverage_series},
        timings={"wall_s": r.wall_s, "step_wall_s": r.step_wall_s,
                 "metrics_wall_s": r.metrics_wall_s,
                 "ms_per_agent_step": 1e3 * r.step_wall_s / max(1, mc.steps * mc.n_agents)},
        extras=r.extras)


def write_result(out_dir, r: MissionResult, scenario, field_path=None, prior_path=None) -> Path:
    maps = {i + 1: m for i, m in enumerate(r.maps)}
    traj = {i + 1: r.trajectories_m[i] for i in range(len(r.maps))}
    d = write_run(out_dir, summary_of(r, scenario.name, field_path, prior_path), maps, traj)
    write_report(d, scenario.field, scenario.prior)
    return d
