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


def _final_metrics_share(steps: int, seeds: tuple[int, ...] = (0, 1)) -> list[tuple[float, float]]:
    """(metrics s, mission wall s) of d2oc missions with only the final 2 m-grid metrics, as
    ``experiments compare`` runs them (team map, coverage, prior and Lloyd floor; no per-agent
    W2). The first mission in the process solves the floor and the prior's W2 (cold); later ones
    on the same field reuse them, as a sweep's workers do (warm)."""
    from experiments.harness import MissionConfig, run_mission
    from sim_vehicle.world import load_scenario
    out = []
    for seed in seeds:
        r = run_mission(MissionConfig(method="d2oc", steps=steps, seed=seed, eval_every_steps=0,
                                      final_cell_m=2.0, agent_w2=False), load_scenario())
        out.append((r.metrics_wall_s, r.wall_s))
    return out


def _step_times(steps: int, seed: int) -> tuple[dict[str, list[float]], dict[str, float]]:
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
        r = run_mission(MissionConfig(method="d2oc", steps=steps, seed=seed, evaluate=False), load_scenario())
    finally:
        policy.d2oc_step = orig
    return times, r.bytes_per_agent_s()


def _kernel_step_times(steps: int, seed: int) -> tuple[dict[str, list[float]], dict[str, float]]:
    """Time the kernel policy's step per agent inside a ``d2oc-kernel`` mission: ``sense`` (fold
    the frame; every 5th step also quantize and encode the message) + ``act`` (join the received
    blocks, estimate, Lloyd move, Stages B and A). "with_merge": steps that joined peer blocks.
    Those are also the steps that publish and make the drive's Lloyd move (all three every 5th
    step), and in-process the peers' messages are decoded inside the publisher's ``sense`` (the
    bus delivers synchronously), so "join" times the merge itself: taking the blocks through the
    gate into the CRDT state and re-summing the origins (``_take`` + the first ``team_stats``)."""
    from onboard.kernel_policy import KernelD2ocPolicy
    from experiments.harness import MissionConfig, run_mission
    from sim_vehicle.world import load_scenario
    times: dict[str, list[float]] = {"all": [], "with_merge": [], "no_merge": [], "join": []}
    o_sense, o_act = KernelD2ocPolicy.sense, KernelD2ocPolicy.act
    o_take, o_stats = KernelD2ocPolicy._take, KernelD2ocPolicy.team_stats
    pending: dict[int, float] = {}
    joining: dict[int, float] = {}

    def take(self, *a, **kw):
        t0 = time.perf_counter()
        n = o_take(self, *a, **kw)
        if n:
            joining[id(self)] = time.perf_counter() - t0
        return n

    def team_stats(self, *a, **kw):
        t0 = time.perf_counter()
        r = o_stats(self, *a, **kw)
        if id(self) in joining:
            times["join"].append(joining.pop(id(self)) + time.perf_counter() - t0)
        return r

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
    KernelD2ocPolicy._take, KernelD2ocPolicy.team_stats = take, team_stats
    try:
        r = run_mission(MissionConfig(method="d2oc-kernel", steps=steps, seed=seed, evaluate=False), load_scenario())
    finally:
        KernelD2ocPolicy.sense, KernelD2ocPolicy.act = o_sense, o_act
        KernelD2ocPolicy._take, KernelD2ocPolicy.team_stats = o_take, o_stats
    return times, r.bytes_per_agent_s()


def _pieces(repeats: int) -> dict[str, float]:
    from onboard.core import (D2ocConfig, Readings, coverage_update, derive, from_prior, merge,
                              renew, select_samples, support_areas)
    cfg = D2ocConfig()
    fps_cfg = replace(cfg, merge_thin_excess=False)
    rng = np.random.default_rng(0)
    s = from_prior(rng.uniform(0, 200, (300, 2)), rng.random(300), cfg)
    peer = from_prior(rng.uniform(0, 200, (300, 2)), rng.random(300), cfg)
    pos = np.array([100.0, 100.0])
    fr = Readings(pos + rng.uniform(-7, 7, (16, 2)), rng.random(16) * 1e-4)
    phi = s.mu + s.belief_var(cfg)
    # what a peer sends inside a mission: mostly our own samples back (bit-identical positions,
    # newer statistics) and a few of its own
    from onboard.core.samples import concat, take
    echo = concat([take(s, np.arange(294)), take(peer, np.arange(12))])
    echo = replace(echo, n_obs=echo.n_obs + 1)
    cases = {
        "renewal (16 readings)": lambda: renew(s, fr, pos, 1.0, 1, cfg),
        "support areas": lambda: support_areas(s.pos_m, cfg),
        "derive (no area)": lambda: derive(s, cfg),
        "stage A selection": lambda: select_samples(s.pos_m, pos, phi, s.ledger, cfg.mass_budget, cfg),
        "stage B": lambda: coverage_update(s, pos, s.var, 1, cfg),
        "stage C merge (1 peer)": lambda: merge(s, [peer], cfg),
        "stage C merge (1 echoing peer)": lambda: merge(s, [echo], cfg),
        "  the same, farthest-point": lambda: merge(s, [echo], fps_cfg),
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


def _median(times: dict[str, list[float]], key: str) -> float:
    return statistics.median(times[key]) if times.get(key) else float("nan")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks step", description=__doc__)
    p.add_argument("--steps", type=int, default=3000, help="mission steps (default 3000)")
    p.add_argument("--repeats", type=int, default=3, help="mission repeats for the wall time")
    p.add_argument("--rounds", type=int, default=2,
                   help="alternating rounds of the d2oc and d2oc-kernel step missions (default 2)")
    a = p.parse_args(argv)
    if a.rounds < 1 or a.steps < 1 or a.repeats < 1:
        p.error("--steps, --repeats and --rounds must be >= 1")
    pieces = _pieces(200)
    print("isolated pieces (median of 200):")
    for k, v in pieces.items():
        print(f"  {k:32s} {v * 1e3:8.3f} ms")
    # the two missions alternate, round by round: a shared VM's speed drifts by 1.5x within
    # minutes, and alternating keeps that drift out of the ratio between them
    t: dict[str, list[float]] = {}
    k: dict[str, list[float]] = {}
    per_round = []
    for _ in range(a.rounds):
        tr, t_bytes = _step_times(min(a.steps, 1500), 0)
        kr, k_bytes = _kernel_step_times(min(a.steps, 1500), 0)
        for src_, dst in ((tr, t), (kr, k)):
            for name, v in src_.items():
                dst.setdefault(name, []).extend(v)
        per_round.append((_median(tr, "with_merge") / _median(tr, "no_merge"), _median(kr, "all") / _median(tr, "all")))
    print(f"full agent step inside a mission (median of {len(t['all'])}, {a.rounds} round(s)):")
    for name in ("all", "no_merge", "with_merge"):
        if t[name]:
            print(f"  {name:28s} {statistics.median(t[name]) * 1e3:8.3f} ms   (mean {statistics.mean(t[name]) * 1e3:.3f} ms, n={len(t[name])})")
    print(f"kernel estimator's agent step inside a d2oc-kernel mission (median of {len(k['all'])}):")
    for name in ("all", "no_merge", "with_merge", "join"):
        if k[name]:
            print(f"  {name:28s} {statistics.median(k[name]) * 1e3:8.3f} ms   (mean {statistics.mean(k[name]) * 1e3:.3f} ms, n={len(k[name])})")
    for label, b in (("d2oc (sample sets)", t_bytes), ("d2oc-kernel", k_bytes)):
        print(f"  exchanged, {label:18s} " + ", ".join(f"{topic} {v:,.0f}" for topic, v in b.items())
              + f" B per agent per s (total {sum(b.values()):,.0f})")
    med = {n: statistics.median(v) for src in (("d2oc", t), ("kernel", k)) for n, v in
           ((f"{src[0]}:{x}", src[1][x]) for x in src[1]) if v}
    print("per round: today's step with merge / without " + " ".join(f"{r[0]:.2f}x" for r in per_round)
          + "; kernel step / today's " + " ".join(f"{r[1]:.2f}x" for r in per_round))
    print("ratios (same run, same machine, rounds pooled):")
    print(f"  kernel step / today's step (median)        {med['kernel:all'] / med['d2oc:all']:6.2f}x")
    if "d2oc:with_merge" in med and "d2oc:no_merge" in med:
        print(f"  today: step with merge / without           {med['d2oc:with_merge'] / med['d2oc:no_merge']:6.2f}x")
    if "kernel:with_merge" in med and "kernel:no_merge" in med:
        print(f"  kernel: step with merge / without          {med['kernel:with_merge'] / med['kernel:no_merge']:6.2f}x"
              "   (those steps also publish and make the Lloyd move)")
    if "kernel:join" in med and "kernel:no_merge" in med:
        print(f"  kernel: (step + its join) / step           {(med['kernel:no_merge'] + med['kernel:join']) / med['kernel:no_merge']:6.2f}x")
    t_imp = time.perf_counter()
    import ot  # noqa: F401  (POT, the metrics' solver: its import is once per process, not metrics)
    print(f"  POT's import (once per process; not in the shares below) {time.perf_counter() - t_imp:8.2f} s")
    for label, (m_s, w_s) in zip(("cold (floor and prior solved)", "warm (as in a sweep)"),
                                 _final_metrics_share(a.steps)):
        print(f"  2 m final metrics / mission wall, {label:30s} {m_s / w_s:6.1%}   ({m_s:.2f} of {w_s:.2f} s)")
    walls, steps_s = [], []
    for rep in range(a.repeats):
        w, s = _mission_wall("d2oc", a.steps, rep)
        walls.append(w)
        steps_s.append(s)
    print(f"5 x {a.steps}-step in-process mission, no metrics (median of {a.repeats}): "
          f"wall {statistics.median(walls):.2f} s, of which agent steps {statistics.median(steps_s):.2f} s "
          f"(= {statistics.median(steps_s) / (5 * a.steps) * 1e3:.3f} ms per agent step amortized)")
    return 0
