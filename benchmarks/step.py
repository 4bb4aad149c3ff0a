"""D2OC step time (all stages, N_s = 300) and the 5 x 3000-step in-process mission wall time.

Prints the median time of one full agent step measured inside real missions (steady state with
births, deaths and merges happening), the median of the isolated pieces, and the whole mission's
wall time without metric evaluation. Median of repeats; figures, not assertions.
"""
from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import replace

import numpy as np


def _mission_wall(method: str, steps: int, seed: int) -> tuple[float, float]:
    from experiments.harness import MissionConfig, run_mission
    from sim_vehicle.world import load_scenario
    r = run_mission(MissionConfig(method=method, steps=steps, seed=seed, evaluate=False), load_scenario())
    return r.wall_s, r.step_wall_s


def _step_times(steps: int, seed: int) -> dict[str, list[float]]:
    """Time d2oc_step per agent inside a mission (the D²OC policy's call, instrumented)."""
    import onboard.core.step as stepmod
    from onboard import policy
    from experiments.harness import MissionConfig, run_mission
    from sim_vehicle.world import load_scenario
    times: dict[str, list[float]] = {"all": [], "with_merge": [], "no_merge": []}
    orig = stepmod.d2oc_step

    def timed(*a, **kw):
        t0 = time.perf_counter()
        r = orig(*a, **kw)
        dt = time.perf_counter() - t0
        times["all"].append(dt)
        times["with_merge" if r.diag.merged_peers else "no_merge"].append(dt)
        return r

    policy.d2oc_step = timed
    try:
        run_mission(MissionConfig(method="d2oc", steps=steps, seed=seed, evaluate=False), load_scenario())
    finally:
        policy.d2oc_step = orig
    return times


def _kernel_step_times(steps: int, seed: int) -> dict[str, list[float]]:
    """Time the kernel policy's step per agent inside a ``d2oc-kernel`` mission: ``sense`` (fold
    the frame; every 5th step also quantize and encode the message) + ``act`` (join the received
    blocks, estimate, Lloyd move, Stages B and A). "with_merge": steps that joined peer blocks."""
    from onboard.kernel_policy import KernelD2ocPolicy
    from experiments.harness import MissionConfig, run_mission
    from sim_vehicle.world import load_scenario
    times: dict[str, list[float]] = {"all": [], "with_merge": [], "no_merge": []}
    o_sense, o_act = KernelD2ocPolicy.sense, KernelD2ocPolicy.act
    pending: dict[int, float] = {}

    def sense(self, *a, **kw):
        t0 = time.perf_counter()
        r = o_sense(self, *a, **kw)
        pending[id(self)] = time.perf_counter() - t0
        return r

    def act(self, *a, **kw):
        t0 = time.perf_counter()
        mv = o_act(self, *a, **kw)
        dt = time.perf_counter() - t0 + pending.pop(id(self), 0.0)
        times["all"].append(dt)
        times["with_merge" if mv.merged_peers else "no_merge"].append(dt)
        return mv

    KernelD2ocPolicy.sense, KernelD2ocPolicy.act = sense, act
    try:
        run_mission(MissionConfig(method="d2oc-kernel", steps=steps, seed=seed, evaluate=False), load_scenario())
    finally:
        KernelD2ocPolicy.sense, KernelD2ocPolicy.act = o_sense, o_act
    return times


def _pieces(repeats: int) -> dict[str, float]:
    from onboard.core import (D2ocConfig, Readings, coverage_update, derive, from_prior, merge,
                              renew, select_samples, support_areas)
    cfg = D2ocConfig()
    rng = np.random.default_rng(0)
    s = from_prior(rng.uniform(0, 200, (300, 2)), rng.random(300), cfg)
    peer = from_prior(rng.uniform(0, 200, (300, 2)), rng.random(300), cfg)
    pos = np.array([100.0, 100.0])
    fr = Readings(pos + rng.uniform(-7, 7, (16, 2)), rng.random(16) * 1e-4)
    phi = s.mu + s.belief_var(cfg)
    cases = {
        "renewal (16 readings)": lambda: renew(s, fr, pos, 1.0, 1, cfg),
        "support areas": lambda: support_areas(s.pos_m, cfg),
        "derive (no area)": lambda: derive(s, cfg),
        "stage A selection": lambda: select_samples(s.pos_m, pos, phi, s.ledger, cfg.mass_budget, cfg),
        "stage B": lambda: coverage_update(s, pos, s.var, 1, cfg),
        "stage C merge (1 peer)": lambda: merge(s, [peer], cfg),
    }
    out = {}
    for name, f in cases.items():
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        out[name] = statistics.median(ts)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks step", description=__doc__)
    p.add_argument("--steps", type=int, default=3000, help="mission steps (default 3000)")
    p.add_argument("--repeats", type=int, default=3, help="mission repeats for the wall time")
    a = p.parse_args(argv)
    pieces = _pieces(200)
    print("isolated pieces (median of 200):")
    for k, v in pieces.items():
        print(f"  {k:28s} {v * 1e3:8.3f} ms")
    t = _step_times(min(a.steps, 1500), 0)
    print(f"full agent step inside a mission (median of {len(t['all'])}):")
    for k in ("all", "no_merge", "with_merge"):
        if t[k]:
            print(f"  {k:28s} {statistics.median(t[k]) * 1e3:8.3f} ms   (mean {statistics.mean(t[k]) * 1e3:.3f} ms, n={len(t[k])})")
    k = _kernel_step_times(min(a.steps, 1500), 0)
    print(f"kernel estimator's agent step inside a d2oc-kernel mission (median of {len(k['all'])}):")
    for name in ("all", "no_merge", "with_merge"):
        if k[name]:
            print(f"  {name:28s} {statistics.median(k[name]) * 1e3:8.3f} ms   (mean {statistics.mean(k[name]) * 1e3:.3f} ms, n={len(k[name])})")
    med = {n: statistics.median(v) for src in (("d2oc", t), ("kernel", k)) for n, v in
           ((f"{src[0]}:{x}", src[1][x]) for x in src[1]) if v}
    print("ratios (same run, same machine):")
    print(f"  kernel step / today's step (median)        {med['kernel:all'] / med['d2oc:all']:6.2f}x")
    if "d2oc:with_merge" in med and "d2oc:no_merge" in med:
        print(f"  today: step with merge / without           {med['d2oc:with_merge'] / med['d2oc:no_merge']:6.2f}x")
    if "kernel:with_merge" in med and "kernel:no_merge" in med:
        print(f"  kernel: step with merge / without          {med['kernel:with_merge'] / med['kernel:no_merge']:6.2f}x")
    walls, steps_s = [], []
    for rep in range(a.repeats):
        w, s = _mission_wall("d2oc", a.steps, rep)
        walls.append(w)
        steps_s.append(s)
    print(f"5 x {a.steps}-step in-process mission, no metrics (median of {a.repeats}): "
          f"wall {statistics.median(walls):.2f} s, of which agent steps {statistics.median(steps_s):.2f} s "
          f"(= {statistics.median(steps_s) / (5 * a.steps) * 1e3:.3f} ms per agent step amortized)")
    return 0
