"""``python -m experiments run`` and ``python -m experiments paper``."""
from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

from comms.argtypes import DEFAULT_ESTIMATOR, ESTIMATORS, nonneg_int, pos_int, prob
from comms.missionargs import EXPERIMENTS as MISSION_KEYS, add_mission_arg, area_outside, parse_with_mission
from onboard.core import D2ocConfig
from sim_vehicle.world import WorldError, load_scenario

from .errors import ExperimentError
from .harness import MissionConfig, run_mission
from .team import method_names

log = logging.getLogger("experiments")


class CliError(ValueError):
    """A bad command-line value."""


def add_mission_args(p: argparse.ArgumentParser) -> None:
    add_mission_arg(p, MISSION_KEYS)
    p.add_argument("--field", default=None, help="ground-truth field .npz (default: the shipped landfill scenario)")
    p.add_argument("--prior", default=None, help="prior .npz (default: <field>_prior.npz beside the field)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of every random stream")
    p.add_argument("--steps", type=nonneg_int, default=3000, help="control steps (M; 3000 = 600 s at 0.2 s)")
    p.add_argument("--agents", type=pos_int, default=5, help="number of agents N_a")
    p.add_argument("--n-samples", type=pos_int, default=D2ocConfig().n_samples, help="N_s: samples per agent map (default 300)")
    p.add_argument("--dt", type=float, default=D2ocConfig().dt_s, help="step of vehicle time in s (default 0.2)")
    p.add_argument("--domain", type=float, nargs=4, metavar=("X0", "X1", "Y0", "Y1"), default=list(D2ocConfig().domain_m),
                   help="mission area in metres, in the field's frame (default 0 200 0 200)")
    p.add_argument("--eval-every", type=nonneg_int, default=150, help="steps between W2 evaluations (0: none)")
    p.add_argument("--comm-loss", type=prob, default=0.0, help="random loss probability on the exchange")
    p.add_argument("--mlp-weights", default=None, help="MLP-MeanVar weights file (d2oc-ai)")


def scenario(a):
    """The field and prior of ``a``; the mission file's area must lie inside the field."""
    sc = load_scenario(a.field, a.prior)
    outside = area_outside(getattr(a, "mission", None), sc.field.extent, f"--field {a.field or sc.name}")
    if outside:
        raise CliError(outside)
    return sc


def mission_config(a, method: str) -> MissionConfig:
    if not 0.0 <= a.comm_loss < 1.0:
        raise CliError(f"--comm-loss must be in [0, 1), got {a.comm_loss}")
    opts = {"mlp_weights": a.mlp_weights} if a.mlp_weights else {}
    d = replace(D2ocConfig(), n_agents=a.agents, n_samples=a.n_samples, dt_s=a.dt, domain_m=tuple(a.domain),
                t_op_s=max(a.steps, 1) * a.dt)
    return MissionConfig(method=method, n_agents=a.agents, steps=a.steps, seed=a.seed,
                         eval_every_steps=a.eval_every, comm_loss=a.comm_loss, d2oc=d, options=opts)


def run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments run",
                                description="Run one in-process mission and write its run folder.")
    add_mission_args(p)
    p.add_argument("--method", default="d2oc", help=f"one of: {', '.join(method_names())}")
    p.add_argument("--out", default="runs/experiment", help="run folder to write")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--estimator", choices=ESTIMATORS, default=DEFAULT_ESTIMATOR,
                   help="the map estimator of a D2OC method: the kernel map with per-origin fusion "
                        "(default; docs/ALGORITHM.md) or the paper's sample map (samples)")
    return p


def cmd_run(argv: list[str]) -> int:
    a = parse_with_mission(run_parser(), argv, MISSION_KEYS)
    if a.method not in method_names():
        raise CliError(f"unknown method {a.method!r}; choose one of {', '.join(method_names())}")
    if a.estimator == "kernel":
        from .kernel_methods import KERNEL_METHODS
        if a.method not in KERNEL_METHODS:
            raise CliError(f"--estimator kernel: method {a.method!r} has no kernel variant "
                           f"(one of: {', '.join(sorted(KERNEL_METHODS))})")
        a.method = KERNEL_METHODS[a.method]
        from onboard.estimators import unused_kernel_weights
        unused = unused_kernel_weights(a.mlp_weights)
        if unused:
            raise CliError(unused)
    sc = scenario(a)
    mc = mission_config(a, a.method)
    r = run_mission(mc, sc, progress=not a.no_progress)
    from .runio import write_result  # the report's matplotlib loads only here (start-up time)
    d = write_result(a.out, r, sc, a.field, a.prior)
    log.info("run folder: %s", d)
    print(json.dumps({"out": str(d), "w2_map_final": r.w2_map_final,
                      "w2_coverage_final": r.w2_coverage_final, "w2_prior": r.w2_prior,
                      "w2_floor": r.w2_floor, "wall_s": round(r.wall_s, 2)}, indent=1))
    return 0


def cmd_paper(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments paper",
                                description="The paper's figures: Fig. 2(a-d) panels and Fig. 3 (W2 vs time, "
                                            "static prior / D2OC without MLP / AI-augmented).")
    add_mission_args(p)
    p.add_argument("--out", default="runs/paper", help="output folder")
    p.add_argument("--methods", nargs="+", default=None,
                   help="methods to compare (default: static d2oc d2oc-ai when available)")
    a = parse_with_mission(p, argv, MISSION_KEYS)
    methods = a.methods or [m for m in ("static", "d2oc", "d2oc-ai") if m in method_names()]
    for m in methods:
        if m not in method_names():
            raise CliError(f"unknown method {m!r}; choose from {', '.join(method_names())}")
    sc = scenario(a)
    out = Path(a.out)
    from runfolder import fig_w2  # matplotlib loads only for the figures (start-up time)
    from .runio import write_result
    series, results = {}, {}
    for m in methods:
        mc = mission_config(a, m)  # the paper's Stage C (farthest-point on every merge), whatever the default
        mc = replace(mc, d2oc=replace(mc.d2oc, merge_thin_excess=False))
        r = run_mission(mc, sc, progress=True)
        write_result(out / m, r, sc, a.field, a.prior)
        results[m] = r
        label = {"static": "static prior", "d2oc": "D2OC without MLP", "d2oc-ai": "AI-augmented D2OC"}.get(m, m)
        series[label] = (r.times_s, r.w2_map_series)
    any_r = next(iter(results.values()))
    fig_w2(out / "fig3_w2.png", series, prior_level=None, floor=any_r.w2_floor,
           title=f"W2 of the team map vs time ({sc.name}, seed {a.seed})")
    table = ["| method | final team-map W2 (m) | coverage W2 (m) | W2 / floor |", "|---|---|---|---|"]
    for m, r in results.items():
        table.append(f"| {m} | {r.w2_map_final:.2f} | {r.w2_coverage_final:.2f} | {r.w2_map_final / r.w2_floor:.2f} |")
    table.append(f"| (prior) | {any_r.w2_prior:.2f} | | {any_r.w2_prior / any_r.w2_floor:.2f} |")
    table.append(f"| (Lloyd floor) | {any_r.w2_floor:.2f} | | 1.00 |")
    (out / "paper.md").write_text("\n".join(table) + "\n")
    print("\n".join(table))
    print(f"figures in {out}")
    return 0


SUBCOMMANDS = {"run": cmd_run, "paper": cmd_paper}
EXTERNAL = {"ablation": "experiments.ablation", "compare": "experiments.compare",
            "diagnose": "experiments.diagnose", "vehicles": "experiments.vehicles"}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    names = sorted(set(SUBCOMMANDS) | set(EXTERNAL))
    if not argv or argv[0] in ("-h", "--help"):
        print(f"usage: python -m experiments {{{','.join(names)}}} [options]\n"
              "  run       one in-process mission -> run folder\n"
              "  paper     the paper's figures (Fig. 2 panels, Fig. 3 W2 vs time)\n"
              "  ablation  static / d2oc / d2oc-ai over seeds and fields\n"
              "  compare   D2OC against baseline methods\n"
              "  diagnose  one mission's motion / estimator breakdown\n"
              "  vehicles  the networked mission in one process, in lockstep (SimCore + onboard agents)")
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    try:
        if cmd in SUBCOMMANDS:
            return SUBCOMMANDS[cmd](rest)
        if cmd in EXTERNAL:
            try:
                mod = importlib.import_module(EXTERNAL[cmd])
            except ModuleNotFoundError as exc:
                if exc.name == EXTERNAL[cmd]:
                    raise CliError(f"subcommand {cmd!r} is not available in this install") from None
                raise
            return int(mod.main(rest) or 0)
        raise CliError(f"unknown subcommand {cmd!r}; choose one of {', '.join(names)}")
    except (CliError, ExperimentError, WorldError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
