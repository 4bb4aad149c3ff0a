"""Train MLP-MeanVar offline from synthetic missions: ``python -m experiments.train_meanvar --out FILE``.

Data: missions of the in-process harness (5 agents, D²OC; every other mission with
MLP-AdaptiveStd so the data also holds the states of exploring agents) on generated vent fields
(``experiments.ai_methods.generated_scenario`` with seeds ``--seed0 ...``, the world's plume
generator and footprint sensor noise model, never the shipped landfill field). Every
``--snap-every`` steps each agent's sample set is turned into feature rows
(:mod:`onboard.mlp.features`) with the target = true field value at the sample position
(relative units); the missions are ``experiments.harness.run_mission`` with an observer. Training: Gaussian NLL of [μ, log σ²], Adam, seeded. Held-out fields
(``--eval-seed0 ...``) give the RMSE of μ_MLP and of the empirical mean against the truth and the
calibration of σ², written into the weights file.

An offline developer tool of the experiments: it writes the weights file the agent loads
(``onboard.mlp.default_weights_path``, format ``onboard.mlp.weights``).
"""
from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch
from torch import nn

from onboard.core import D2ocConfig
from onboard.mlp import MeanVarWeights, MlpError, sample_features, save_weights
from onboard.mlp.torch_models import MeanVarNet, configure_torch, mlp_body, numpy_init

from .ai_methods import generated_scenario
from .harness import MissionConfig, run_mission

log = logging.getLogger(__name__)


class _Snapshots:
    """Harness observer: every ``snap_every`` steps, each agent's sample set as feature rows."""

    def __init__(self, sc, cfg: D2ocConfig, seed: int, snap_every: int, row_frac: float):
        self.sc, self.cfg, self.snap_every, self.row_frac = sc, cfg, snap_every, row_frac
        self.sub = np.random.default_rng([seed, 99])
        self.rows: dict[str, list] = {k: [] for k in ("x", "y", "mu_emp", "var_emp", "n_obs")}

    def __call__(self, k: int, frames: list, team) -> None:
        if (k + 1) % self.snap_every:
            return
        cfg, r = self.cfg, self.rows
        for m in team.missions:
            a = m.agent
            # the kernel drive's points as its MLPs read them, else the agent's sample set
            s = m.policy.drive_view(cfg) if hasattr(m.policy, "drive_view") else m.samples
            if s is None:
                continue
            keep = self.sub.random(s.n) < self.row_frac
            r["x"].append(sample_features(s, a.pos_m, a.t_s, cfg)[keep])
            r["y"].append(self.sc.field.value_at(s.pos_m[keep]) / cfg.uniform_density)
            r["mu_emp"].append(s.mu[keep])
            # the kernel view's var is already the variance of its mean
            r["var_emp"].append((s.var if s is not m.samples else s.belief_var(cfg))[keep])
            r["n_obs"].append(s.n_obs[keep])

    def data(self) -> dict:
        return {k: (np.vstack(v) if k == "x" else np.concatenate(v)) for k, v in self.rows.items()}


VIEWS = {"samples": ("d2oc", "d2oc-adaptive"), "kernel": ("d2oc-kernel", "d2oc-ai-kernel")}
"""The map MeanVar learns to read → (method without, with MLP-AdaptiveStd) of the missions that
give the rows. ``kernel``: the kernel drive's points (``KernelD2ocPolicy.drive_view``); its
``d2oc-ai-kernel`` flies AdaptiveStd only here (``kernel_meanvar`` off: the rows must not
depend on the weights being trained)."""


def collect(seed: int, steps: int, snap_every: int, adaptive: bool, row_frac: float,
            view: str = "samples") -> dict:
    """One synthetic mission of the in-process harness → feature rows, targets and the empirical
    baselines. ``adaptive``: the agents fly with MLP-AdaptiveStd only (``d2oc-adaptive``, or
    ``d2oc-ai-kernel`` for the kernel view)."""
    configure_torch()
    sc = generated_scenario(seed)
    cfg = D2ocConfig()
    snaps = _Snapshots(sc, cfg, seed, snap_every, row_frac)
    mc = MissionConfig(method=VIEWS[view][int(adaptive)], n_agents=cfg.n_agents,
                       steps=steps, seed=seed, evaluate=False, d2oc=cfg,
                       options={"kernel_meanvar": False} if view == "kernel" else {})
    run_mission(mc, sc, observer=snaps)
    return snaps.data()


def _collect_args(a):
    return collect(*a)


def gather(seeds: list[int], steps: int, snap_every: int, row_frac: float, workers: int,
           view: str = "samples") -> dict:
    jobs = [(s, steps, snap_every, bool(i % 2), row_frac, view) for i, s in enumerate(seeds)]
    parts = []
    t0 = time.perf_counter()
    if workers > 1:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
            for i, p in enumerate(ex.map(_collect_args, jobs)):
                parts.append(p)
                print(f"  mission {i + 1}/{len(jobs)} (seed {jobs[i][0]}): {len(p['y'])} rows, "
                      f"{time.perf_counter() - t0:.0f} s", flush=True)
    else:
        for i, j in enumerate(jobs):
            parts.append(collect(*j))
            print(f"  mission {i + 1}/{len(jobs)} (seed {j[0]}): {len(parts[-1]['y'])} rows, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def fit(x: np.ndarray, y: np.ndarray, seed: int, epochs: int, out_scale: float = 10.0,
        batch: int = 512, lr: float = 1e-3) -> dict:
    """Gaussian-NLL training of the 2×64 body; returns the numpy layer dict."""
    configure_torch()
    torch.manual_seed(seed)
    net = mlp_body(x.shape[1], 2)
    numpy_init(net, np.random.default_rng(seed))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, epochs)
    xt = torch.from_numpy(x.astype(np.float32))
    yt = torch.from_numpy((y / out_scale).astype(np.float32))
    g = torch.Generator().manual_seed(seed)
    for ep in range(epochs):
        perm = torch.randperm(len(xt), generator=g)
        tot = 0.0
        for b in range(0, len(perm), batch):
            idx = perm[b:b + batch]
            o = net(xt[idx])
            lv = o[:, 1].clamp(-20, 20)
            loss = 0.5 * (lv + (yt[idx] - o[:, 0]) ** 2 * torch.exp(-lv)).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(idx)
        sched.step()
        print(f"  epoch {ep + 1}/{epochs}: NLL {tot / len(perm):.4f}", flush=True)
    lins = [m for m in net if isinstance(m, nn.Linear)]
    layers = {}
    for i, lin in enumerate(lins):
        layers[f"w{i}"] = lin.weight.detach().numpy().copy()
        layers[f"b{i}"] = lin.bias.detach().numpy().copy()
    return layers


def evaluate(w: MeanVarWeights, data: dict) -> dict:
    """Held-out comparison of MLP-MeanVar with the empirical statistics (relative units)."""
    mu, var = MeanVarNet(w).predict(data["x"])
    y, me, ve = data["y"], data["mu_emp"], data["var_emp"]
    meas = data["n_obs"] > 0
    out = {"rows": int(len(y)), "measured_fraction": float(meas.mean())}
    for name, m in (("all", np.ones_like(meas)), ("measured", meas), ("unmeasured", ~meas)):
        if not m.any():
            continue
        e_mlp, e_emp = (mu[m] - y[m]) ** 2, (me[m] - y[m]) ** 2
        out[name] = {
            "rmse_mu_mlp": float(np.sqrt(e_mlp.mean())), "rmse_mu_emp": float(np.sqrt(e_emp.mean())),
            # calibration: how far the predicted variance is from the realized squared error
            "mae_var_mlp": float(np.abs(var[m] - e_mlp).mean()), "mae_var_emp": float(np.abs(ve[m] - e_emp).mean()),
            "mean_z2_mlp": float((e_mlp / var[m]).mean()), "mean_z2_emp": float((e_emp / np.maximum(ve[m], 1e-9)).mean()),
            "nll_mlp": float(0.5 * (np.log(2 * np.pi * var[m]) + e_mlp / var[m]).mean()),
            "nll_emp": float(0.5 * (np.log(2 * np.pi * np.maximum(ve[m], 1e-9)) + e_emp / np.maximum(ve[m], 1e-9)).mean()),
        }
    return out


def print_eval(ev: dict) -> None:
    print(f"held-out: {ev['rows']} rows, {100 * ev['measured_fraction']:.0f} % measured")
    print(f"{'subset':<11} {'RMSE mu MLP':>12} {'RMSE mu emp':>12} {'MAE var MLP':>12} {'MAE var emp':>12} {'NLL MLP':>9} {'NLL emp':>9}")
    for k in ("all", "measured", "unmeasured"):
        if k in ev:
            e = ev[k]
            print(f"{k:<11} {e['rmse_mu_mlp']:12.3f} {e['rmse_mu_emp']:12.3f} {e['mae_var_mlp']:12.3f} "
                  f"{e['mae_var_emp']:12.3f} {e['nll_mlp']:9.3f} {e['nll_emp']:9.3g}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.train_meanvar", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="weights file to write (.npz)")
    ap.add_argument("--missions", type=int, default=16, help="training missions (one generated field each)")
    ap.add_argument("--seed0", type=int, default=1000, help="first training field seed")
    ap.add_argument("--eval-missions", type=int, default=4, help="held-out missions")
    ap.add_argument("--eval-seed0", type=int, default=5000, help="first held-out field seed")
    ap.add_argument("--steps", type=int, default=3000, help="steps per mission")
    ap.add_argument("--snap-every", type=int, default=100, help="steps between data snapshots")
    ap.add_argument("--row-frac", type=float, default=0.5, help="fraction of sample rows kept per snapshot")
    ap.add_argument("--epochs", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--view", choices=sorted(VIEWS), default="samples",
                    help="the map MeanVar reads: the paper's sample set (default) or the kernel "
                         "drive's points (for d2oc-ai-kernel's kernel_meanvar option)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if a.missions < 1 or a.eval_missions < 1 or a.steps < a.snap_every or a.snap_every < 1:
        print("error: need --missions >= 1, --eval-missions >= 1, --steps >= --snap-every >= 1", file=sys.stderr)
        return 2
    train_seeds = list(range(a.seed0, a.seed0 + a.missions))
    eval_seeds = list(range(a.eval_seed0, a.eval_seed0 + a.eval_missions))
    if set(train_seeds) & set(eval_seeds):
        print("error: training and held-out seeds overlap", file=sys.stderr)
        return 2
    try:
        t0 = time.perf_counter()
        print(f"collecting {a.missions} training missions ...", flush=True)
        tr = gather(train_seeds, a.steps, a.snap_every, a.row_frac, a.workers, a.view)
        print(f"collecting {a.eval_missions} held-out missions ...", flush=True)
        ho = gather(eval_seeds, a.steps, a.snap_every, a.row_frac, a.workers, a.view)
        print(f"training on {len(tr['y'])} rows ...", flush=True)
        layers = fit(tr["x"], tr["y"], a.seed, a.epochs)
        cmd = "python -m experiments.train_meanvar " + " ".join(argv if argv is not None else sys.argv[1:])
        w = MeanVarWeights(layers=layers, out_scale=10.0, meta={})
        ev = evaluate(w, ho)
        meta = {"train_command": cmd, "train_field_seeds": train_seeds, "heldout_field_seeds": eval_seeds,
                "steps": a.steps, "snap_every": a.snap_every, "train_rows": int(len(tr["y"])),
                "view": a.view, "methods": list(VIEWS[a.view]),
                "epochs": a.epochs, "training_seed": a.seed, "heldout": ev,
                "generator": "experiments.ai_methods.generated_scenario",
                "train_s": round(time.perf_counter() - t0, 1)}
        save_weights(a.out, MeanVarWeights(layers=layers, out_scale=10.0, meta=meta))
    except (MlpError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print_eval(ev)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
