"""Added cost of the AI module per agent step (MLP-MeanVar inference + MLP-AdaptiveStd).

    python -m benchmarks mlp [--samples 300] [--steps 400] [--repeats 5] [--weights FILE]

Per agent step the AI estimator does: the feature matrix (k-d tree neighbours), MLP-AdaptiveStd
inference and, every T_MLP = 10 steps, one online Adam step (amortized over the period), then
MLP-MeanVar inference. The baseline is the empirical estimator (D²OC without MLP). The sample set
is a realistic mid-mission one (N_s samples, a third measured, agent moving) and each step gets a
fresh set of arrays, as in the real loop, so nothing is served from the feature cache.
Figures: median over repeats of the mean per-step wall time and process CPU time (the CPU time
is the fair figure on a shared, contended machine); target ≤ 2 ms added per step.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np


def _set(n: int, rng):
    from onboard.core import D2ocConfig, from_prior
    cfg = D2ocConfig(n_samples=n)
    s = from_prior(rng.uniform(0, 200, (n, 2)), rng.random(n) + 0.1, cfg)
    meas = rng.random(n) < 0.33
    s = replace(s, n_obs=np.where(meas, rng.integers(1, 60, n), 0),
                mu=np.where(meas, rng.gamma(1.0, 5.0, n), s.mu),
                var=np.where(meas, rng.gamma(1.0, 0.5, n), s.var),
                last_visit_s=np.where(meas, rng.uniform(0, 300, n), -1.0))
    return s, cfg


def _time(estimator, s, cfg, steps: int) -> tuple[float, float]:
    """(wall s, process CPU s) per step."""
    from onboard.core import AgentView
    t0 = time.perf_counter()
    c0 = time.process_time()
    for k in range(steps):
        ts = 300.0 + k * cfg.dt_s
        view = AgentView(1, np.array([50.0 + 0.5 * k % 100, 60.0]), np.zeros(2), ts, 1500 + k)
        sk = replace(s, mu=s.mu.copy(), last_visit_s=s.last_visit_s.copy())  # fresh arrays per step
        vu = estimator.update_virtual(sk, view, cfg)
        sk = replace(sk, sigma_v=vu.sigma_v)
        estimator.estimate(sk, view, cfg)
        s = sk
    return (time.perf_counter() - t0) / steps, (time.process_time() - c0) / steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks mlp", description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=300, help="N_s")
    ap.add_argument("--steps", type=int, default=400, help="agent steps per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--weights", default=None, help="MLP-MeanVar weights (default: shipped)")
    a = ap.parse_args(argv)
    if a.samples < 10 or a.steps < 10 or a.repeats < 1:
        print("error: need --samples >= 10, --steps >= 10, --repeats >= 1")
        return 2
    from onboard.core import EmpiricalEstimator
    from onboard.mlp import AdaptiveStdConfig, AiEstimator, WeightsFileError, load_weights
    if a.weights is not None:
        try:
            load_weights(a.weights)
        except WeightsFileError as exc:
            print(f"python -m benchmarks mlp: error: --weights: {exc}", file=sys.stderr)
            return 2
    rng = np.random.default_rng(0)
    s, cfg = _set(a.samples, rng)
    rows = {"empirical (D2OC without MLP)": [], "MeanVar only": [], "AdaptiveStd only": [],
            "MeanVar + AdaptiveStd (d2oc-ai)": []}
    for r in range(a.repeats):
        rows["empirical (D2OC without MLP)"].append(_time(EmpiricalEstimator(), s, cfg, a.steps))
        rows["MeanVar only"].append(_time(AiEstimator(r, a.weights, AdaptiveStdConfig(enabled=False)), s, cfg, a.steps))
        rows["AdaptiveStd only"].append(_time(AiEstimator(r, meanvar=False), s, cfg, a.steps))
        rows["MeanVar + AdaptiveStd (d2oc-ai)"].append(_time(AiEstimator(r, a.weights), s, cfg, a.steps))
    med = {k: np.median(np.array(v), axis=0) for k, v in rows.items()}  # (wall, cpu)
    base = med["empirical (D2OC without MLP)"]
    print(f"N_s = {a.samples}, {a.steps} steps x {a.repeats} repeats (online update every 10 steps, amortized)")
    print("wall = elapsed time; CPU = this process's CPU time (the cost without other processes' contention)")
    print(f"{'estimator':<34} {'wall ms/step':>13} {'added wall':>11} {'CPU ms/step':>12} {'added CPU':>10}")
    for name, (w, c) in med.items():
        print(f"{name:<34} {1e3 * w:13.3f} {1e3 * (w - base[0]):11.3f} {1e3 * c:12.3f} {1e3 * (c - base[1]):10.3f}")
    aw, ac = med["MeanVar + AdaptiveStd (d2oc-ai)"] - base
    print(f"added cost of d2oc-ai per agent step: wall {1e3 * aw:.3f} ms, CPU {1e3 * ac:.3f} ms "
          f"(target <= 2 ms): {'OK' if max(aw, ac) <= 2e-3 else 'OK on CPU time, wall over target (machine contended?)' if ac <= 2e-3 else 'OVER TARGET'}")
    return 0
