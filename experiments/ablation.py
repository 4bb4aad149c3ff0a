"""``python -m experiments ablation``: static / D²OC / AI-augmented D²OC over seeds and fields.

    python -m experiments ablation [--seeds 10] [--fields landfill,gen1,gen2]
        [--methods static,d2oc,d2oc-ai] [--steps 3000] [--workers 2] [--out runs/ablation]

Fields: ``landfill`` (the shipped scenario), ``genN`` (``experiments.ai_methods.generated_scenario``
with seed N: random vents, a biased prior that misses one of them; the MLP was trained on seeds
≥ 1000 and evaluated on ≥ 5000, so gen1/gen2 are unseen), or a path to a field .npz (its prior
beside it). Every (field, seed, method) is one full mission (seeds 0..N−1). Writes to ``--out``:
``ablation.csv`` (one row per mission), ``ablation.md`` (mean ± sd of the final team-map W2,
W2/floor, AI wins per field), ``ablation.png`` (W2 vs time, mean ± sd, per field; final W2 per
seed) and ``ablation_loss.png`` (the online MLP-AdaptiveStd loss, the paper's Fig. 2(d)).
"""
from __future__ import annotations

import argparse
import csv
import json
import logging
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from comms.argtypes import nonneg_int, pos_int
from onboard.mlp import AdaptiveStdConfig, load_weights
from sim_vehicle.world import load_scenario
from sim_vehicle.world.metrics import grid_measure, lloyd_floor, w2

from runfolder import team_map

from .ai_methods import generated_scenario
from .harness import MissionConfig, run_mission
from .team import method_names

log = logging.getLogger(__name__)

DEFAULT_FIELDS = "landfill,gen1,gen2"
DEFAULT_METHODS = "static,d2oc,d2oc-ai"


def load_named_scenario(name: str):
    if name == "landfill":
        return load_scenario()
    if name.startswith("gen") and name[3:].isdigit():
        return generated_scenario(int(name[3:]))
    p = Path(name)
    if p.suffix == ".npz":
        return load_scenario(p)
    raise ValueError(f"unknown field {name!r}: use landfill, genN or a field .npz path")


_TRUTH_CACHE: dict = {}


def _truth(field_name: str, sc):
    """(2 m grid truth, prior W2 on it, Lloyd floor on it), once per field and process."""
    if field_name not in _TRUTH_CACHE:
        g = grid_measure(sc.field, 2.0)
        _TRUTH_CACHE[field_name] = (g, w2(sc.prior.points_m, sc.prior.weights, g),
                                    lloyd_floor(sc.field, 300, 2.0).w2_m)
    return _TRUTH_CACHE[field_name]


_CORE_HASH: list[str] = []


def core_source_hash() -> str:
    """Hash of the D²OC core's source files as this process first imported them, recorded with
    every mission (runs are comparable only when they used the same core)."""
    if not _CORE_HASH:
        import hashlib
        import onboard.core
        h = hashlib.sha256()
        for f in sorted(Path(onboard.core.__file__).parent.glob("*.py")):
            h.update(f.read_bytes())
        _CORE_HASH.append(h.hexdigest()[:12])
    return _CORE_HASH[0]


_CODE_HASH: list[str] = []
REPO_ROOT = Path(__file__).resolve().parent.parent
# what decides a mission's result: the agent (core, MLPs, weights shipped beside them), the world
# (field, plume, sensor, quadrotor, metrics, shipped scenarios), the in-process exchange (comms
# codec, gate, inbox), the team-map rule and this harness (team, methods, baselines, fields, the final W2 here)
RESULT_SOURCES = ("onboard/**/*.py", "onboard/**/*.npz", "sim_vehicle/world/**/*.py",
                  "sim_vehicle/world/**/*.npz", "comms/*.py", "experiments/harness.py",
                  "experiments/team.py", "experiments/ai_methods.py", "experiments/fields.py", "runfolder/teammap.py",
                  "experiments/baselines/*.py", "experiments/ablation.py")


def code_source_hash() -> str:
    """SHA-256 (16 hex) over the path and bytes of every file in ``RESULT_SOURCES``, computed once
    per process: part of every cache key, so a code change re-runs the missions it affects."""
    if not _CODE_HASH:
        import hashlib
        h = hashlib.sha256()
        files = sorted({f for pat in RESULT_SOURCES for f in REPO_ROOT.glob(pat) if f.is_file()})
        if not files:
            raise FileNotFoundError(f"no source files under {REPO_ROOT} to hash for the ablation cache")
        for f in files:
            h.update(f.relative_to(REPO_ROOT).as_posix().encode() + b"\0")
            h.update(f.read_bytes())
        _CODE_HASH.append(h.hexdigest()[:16])
    return _CODE_HASH[0]


def run_one(job: dict) -> dict:
    """One mission (runs in a worker process). The harness evaluates on the 4 m grid (time
    series); the final team-map W2, the prior's and the floor are computed here on the 2 m grid.
    ``static`` keeps the prior map by definition, so unless ``job["run_static"]`` its final map
    W2 is the prior's, computed directly without flying the mission."""
    sc = load_named_scenario(job["field"])
    truth2, w2_prior, floor = _truth(job["field"], sc)
    t0 = time.perf_counter()
    if job["method"] == "static" and not job.get("run_static"):
        return {**job, "w2_map_final": w2_prior, "w2_coverage_final": None, "w2_prior": w2_prior,
                "w2_floor": floor, "wall_s": time.perf_counter() - t0, "times_s": [],
                "w2_map_series": [], "mlp_loss": {}, "direct": True}
    from onboard.mlp.torch_models import configure_torch  # torch loads in the worker only (start-up time)
    configure_torch()
    core_hash = core_source_hash()
    opts = {"mlp_weights": job["weights"]} if job.get("weights") else {}
    if job.get("adaptive"):
        opts["adaptive"] = job["adaptive"]
    mc = MissionConfig(method=job["method"], seed=job["seed"], steps=job["steps"],
                       eval_every_steps=job["eval_every"], final_cell_m=4.0, options=opts)
    r = run_mission(mc, sc)
    p, w = team_map(r.maps)
    loss = r.extras.get("mlp_loss", {})
    return {**job, "w2_map_final": w2(p, w, truth2), "w2_coverage_final": r.w2_coverage_final,
            "w2_prior": w2_prior, "w2_floor": floor, "wall_s": time.perf_counter() - t0,
            "times_s": r.times_s, "w2_map_series": r.w2_map_series,
            "mlp_loss": {k: [list(x) for x in v] for k, v in loss.items()}, "direct": False,
            "core_hash": core_hash, "code_hash": code_source_hash()}


def _job_key(job: dict) -> str:
    import hashlib
    h = dict(job)
    if job["method"] in ("d2oc-ai", "d2oc-meanvar"):
        from onboard.mlp import default_weights_path
        wp = Path(job.get("weights") or default_weights_path())
        h["weights_sha"] = hashlib.sha256(wp.read_bytes()).hexdigest() if wp.is_file() else "missing"
    if job["method"] in ("d2oc-ai", "d2oc-adaptive"):  # the effective target rule, defaults included
        from dataclasses import asdict
        from onboard.mlp import AdaptiveStdConfig
        h["adaptive_effective"] = asdict(AdaptiveStdConfig(**(job.get("adaptive") or {})))
    h.pop("weights", None)
    h["code_hash"] = code_source_hash()     # a result is valid only for the code that produced it
    blob = json.dumps(h, sort_keys=True).encode()
    return f"{job['field']}_s{job['seed']}_{job['method']}_{job['steps']}_{hashlib.sha256(blob).hexdigest()[:10]}"


def run_cached(job: dict) -> dict:
    """``run_one`` with a per-mission result file in ``job["cache_dir"]`` (reused on re-runs)."""
    d = Path(job.pop("cache_dir"))
    f = d / (_job_key(job) + ".json")
    if f.is_file():
        try:
            r = json.loads(f.read_text())
            r["cached"] = True
            return r
        except (OSError, json.JSONDecodeError):
            pass
    r = run_one(job)
    d.mkdir(parents=True, exist_ok=True)
    tmp = f.with_suffix(".tmp")
    tmp.write_text(json.dumps(r))
    tmp.replace(f)
    return r


def summarize(rows: list[dict], fields: list[str], methods: list[str]) -> tuple[list[dict], str]:
    """Per (field, method) statistics and the Markdown report."""
    stats = []
    md = ["| field | method | final W2 (m) mean ± sd | W2 / floor | prior W2 (m) | floor (m) | wins vs d2oc (same seed) | median gain vs d2oc |",
          "|---|---|---|---|---|---|---|---|"]
    for f in fields:
        by = {m: {r["seed"]: r for r in rows if r["field"] == f and r["method"] == m} for m in methods}
        for m in methods:
            v = np.array([r["w2_map_final"] for r in by[m].values()])
            if len(v) == 0:
                continue
            floor = float(np.mean([r["w2_floor"] for r in by[m].values()]))
            prior = float(np.mean([r["w2_prior"] for r in by[m].values()]))
            st = {"field": f, "method": m, "n": len(v), "mean": float(v.mean()),
                  "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "floor": floor, "prior": prior,
                  "ratio": float(v.mean() / floor)}
            wins = gain = ""
            if m != "d2oc" and "d2oc" in by:
                common = sorted(set(by[m]) & set(by["d2oc"]))
                if common:
                    a = np.array([by[m][s]["w2_map_final"] for s in common])
                    b = np.array([by["d2oc"][s]["w2_map_final"] for s in common])
                    st["wins"] = int((a < b).sum())
                    st["n_common"] = len(common)
                    st["median_gain"] = float(np.median(1.0 - a / b))
                    wins = f"{st['wins']}/{len(common)}"
                    gain = f"{100 * st['median_gain']:+.1f} %"
            stats.append(st)
            md.append(f"| {f} | {m} | {st['mean']:.2f} ± {st['sd']:.2f} | {st['ratio']:.2f} | "
                      f"{prior:.2f} | {floor:.2f} | {wins} | {gain} |")
    return stats, "\n".join(md)


def plot(rows: list[dict], fields: list[str], methods: list[str], out: Path) -> None:
    import matplotlib  # matplotlib loads only for the figures (start-up time)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    colours = {"static": "tab:gray", "d2oc": "tab:blue", "d2oc-ai": "tab:red",
               "d2oc-meanvar": "tab:green", "d2oc-adaptive": "tab:orange"}
    fig, axes = plt.subplots(2, len(fields), figsize=(5 * len(fields), 8), squeeze=False)
    for c, f in enumerate(fields):
        ax = axes[0, c]
        for m in methods:
            rs = [r for r in rows if r["field"] == f and r["method"] == m and r["w2_map_series"]]
            if not rs:
                direct = [r for r in rows if r["field"] == f and r["method"] == m and r.get("direct")]
                if direct:
                    ax.axhline(direct[0]["w2_map_final"], color=colours.get(m), ls="--",
                               label=f"{m} (= prior map, 2 m grid)")
                continue
            t = np.array(rs[0]["times_s"])
            y = np.array([r["w2_map_series"] for r in rs])
            mu, sd = y.mean(0), y.std(0)
            ax.plot(t, mu, color=colours.get(m), label=m)
            ax.fill_between(t, mu - sd, mu + sd, color=colours.get(m), alpha=0.2)
        fl = [r["w2_floor"] for r in rows if r["field"] == f]
        if fl:
            ax.axhline(np.mean(fl), color="k", ls=":", label="Lloyd floor")
        ax.set_title(f"{f}: team-map W2 vs time (mean ± sd)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("W2 (m, 4 m grid)")
        ax.legend(fontsize=8)
        ax = axes[1, c]
        for i, m in enumerate(methods):
            rs = sorted([r for r in rows if r["field"] == f and r["method"] == m], key=lambda r: r["seed"])
            ax.plot([r["seed"] for r in rs], [r["w2_map_final"] for r in rs], "o-",
                    color=colours.get(m), label=m)
        ax.set_title(f"{f}: final W2 per seed (2 m grid)")
        ax.set_xlabel("seed")
        ax.set_ylabel("W2 (m)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ablation.png", dpi=110)
    plt.close(fig)
    ai = [r for r in rows if r["mlp_loss"]]
    if ai:
        fig, ax = plt.subplots(figsize=(6, 4))
        for f in fields:
            curves = []
            for r in ai:
                if r["field"] == f and r["method"] == "d2oc-ai":
                    for v in r["mlp_loss"].values():
                        curves.append([x[1] for x in v])
            if curves:
                n = min(len(c) for c in curves)
                y = np.array([c[:n] for c in curves])
                t = np.arange(1, n + 1) * 10 * 0.2
                ax.semilogy(t, y.mean(0), label=f"{f} (mean of {len(curves)} agents)")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("MLP-AdaptiveStd loss mean (Δσ_v − Δσ_target)²")
        ax.set_title("Online MLP-AdaptiveStd loss per update (Fig. 2(d))")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "ablation_loss.png", dpi=110)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments ablation", description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=pos_int, default=10, help="seeds per field (0..N-1)")
    ap.add_argument("--seed0", type=nonneg_int, default=0, help="first seed")
    ap.add_argument("--fields", default=DEFAULT_FIELDS, help="comma list: landfill, genN or field .npz paths")
    ap.add_argument("--methods", default=DEFAULT_METHODS, help="comma list of method names")
    ap.add_argument("--steps", type=pos_int, default=3000, help="steps per mission")
    ap.add_argument("--eval-every", type=nonneg_int, default=300, help="steps between W2 time-series points (4 m grid)")
    ap.add_argument("--run-static", action="store_true",
                    help="fly the static missions too (their map is the prior, so by default its W2 is computed directly)")
    ap.add_argument("--adaptive", default=None, help="JSON dict of AdaptiveStdConfig overrides (AI methods)")
    ap.add_argument("--fresh", action="store_true", help="ignore cached per-mission results in OUT/missions")
    ap.add_argument("--cached-only", action="store_true",
                    help="run nothing: tabulate the missions already cached in OUT/missions")
    ap.add_argument("--workers", type=pos_int, default=2, help="worker processes")
    ap.add_argument("--mlp-weights", default=None, help="MLP-MeanVar weights (default: shipped)")
    ap.add_argument("--out", default="runs/ablation", help="output folder")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    fields = [f.strip() for f in a.fields.split(",") if f.strip()]
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in method_names()]
    if bad or not methods:
        print(f"error: unknown method(s) {bad}; choose from {', '.join(method_names())}", file=sys.stderr)
        return 2
    if a.seeds < 1 or a.steps < 1 or a.workers < 1 or a.eval_every < 0:
        print("error: --seeds, --steps and --workers must be >= 1, --eval-every >= 0", file=sys.stderr)
        return 2
    try:
        for f in fields:
            load_named_scenario(f)
        if a.mlp_weights:
            load_weights(a.mlp_weights)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        adaptive = json.loads(a.adaptive) if a.adaptive else None
        if adaptive is not None:
            AdaptiveStdConfig(**adaptive)
    except (json.JSONDecodeError, TypeError, ValueError) as exc:
        print(f"error: --adaptive: {exc}", file=sys.stderr)
        return 2
    cache = out / "missions"
    if a.fresh and cache.is_dir():
        for f in cache.glob("*.json"):
            f.unlink()
    jobs = [{"field": f, "seed": s, "method": m, "steps": a.steps, "eval_every": a.eval_every,
             "weights": a.mlp_weights, "run_static": a.run_static, "cache_dir": str(cache),
             **({"adaptive": adaptive} if adaptive and m in ("d2oc-ai", "d2oc-adaptive") else {})}
            for s in range(a.seed0, a.seed0 + a.seeds) for f in fields for m in methods]
    # cheap jobs first is useless for the ETA; run the slow AI missions first so stragglers are short
    jobs.sort(key=lambda j: ({"d2oc-ai": 0, "d2oc-adaptive": 1, "d2oc-meanvar": 1}.get(j["method"], 2), j["seed"]))
    if a.cached_only:
        jobs = [j for j in jobs if (cache / (_job_key({k: v for k, v in j.items() if k != "cache_dir"}) + ".json")).is_file()
                or (j["method"] == "static" and not j["run_static"])]
        if not jobs:
            print(f"error: no cached missions in {cache}", file=sys.stderr)
            return 1
    print(f"ablation: {len(fields)} fields x {a.seeds} seeds x {len(methods)} methods = {len(jobs)} "
          f"missions of {a.steps} steps on {a.workers} processes", flush=True)
    rows: list[dict] = []
    t0 = time.perf_counter()
    try:
        if a.workers == 1:
            results = (run_cached(j) for j in jobs)
            for r in results:
                rows.append(r)
                _progress(r, len(rows), len(jobs), t0)
        else:
            with ProcessPoolExecutor(a.workers, mp_context=mp.get_context("spawn")) as ex:
                futs = [ex.submit(run_cached, j) for j in jobs]
                for fu in as_completed(futs):
                    rows.append(fu.result())
                    _progress(rows[-1], len(rows), len(jobs), t0)
    except KeyboardInterrupt:
        print(f"interrupted after {len(rows)} missions; writing what is done", file=sys.stderr)
    # tabulate only (field, seed) pairs on which every method finished (like-for-like)
    done = {(r["field"], r["seed"], r["method"]) for r in rows}
    complete = {(f, s) for (f, s, _) in done if all((f, s, m) in done for m in methods)}
    dropped = len(rows) - sum((r["field"], r["seed"]) in complete for r in rows)
    if dropped:
        print(f"note: {dropped} mission(s) left out of the table: their seed lacks another method's result")
    rows = [r for r in rows if (r["field"], r["seed"]) in complete]
    if not rows:
        print("error: no seed has results for every method", file=sys.stderr)
        return 1
    rows.sort(key=lambda r: (fields.index(r["field"]), r["seed"], methods.index(r["method"])))
    cols = ["field", "seed", "method", "steps", "w2_map_final", "w2_coverage_final", "w2_prior",
            "w2_floor", "wall_s"]
    with open(out / "ablation.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([r[c] if not isinstance(r[c], float) else f"{r[c]:.4f}" for c in cols])
    stats, md = summarize(rows, fields, methods)
    cmd = "python -m experiments ablation " + " ".join(argv if argv is not None else sys.argv[2:])
    seeds_by_field = {f: sorted({r["seed"] for r in rows if r["field"] == f}) for f in fields}
    text = (f"# Ablation: final team-map W2 (2 m grid), {a.steps} steps\n\n"
            f"Seeds per field: {', '.join(f'{f}: {s}' for f, s in seeds_by_field.items())}\n\n"
            f"Command: `{cmd.strip()}`\n\n{md}\n\n"
            "AI wins = seeds on which the method's final W2 is lower than d2oc's on the same seed; "
            "gain = median over seeds of 1 − W2(method)/W2(d2oc).\n")
    (out / "ablation.md").write_text(text)
    (out / "ablation.json").write_text(json.dumps({"stats": stats, "rows": rows}, indent=1))
    plot(rows, fields, methods, out)
    hashes = sorted({r["core_hash"] for r in rows if r.get("core_hash")})
    if len(hashes) > 1:
        print(f"warning: missions ran on {len(hashes)} different versions of onboard/core ({', '.join(hashes)}); "
              "re-run with --fresh for a like-for-like table", file=sys.stderr)
    print(md)
    print(f"wrote {out / 'ablation.md'}, ablation.csv, ablation.png ({time.perf_counter() - t0:.0f} s)")
    return 0


def _progress(r: dict, k: int, n: int, t0: float) -> None:
    el = time.perf_counter() - t0
    tag = " (cached)" if r.get("cached") else " (direct: map = prior)" if r.get("direct") else ""
    print(f"  [{k}/{n}] {r['field']} seed {r['seed']} {r['method']}{tag}: W2 {r['w2_map_final']:.2f} m "
          f"(prior {r['w2_prior']:.2f}, floor {r['w2_floor']:.2f}) {r['wall_s']:.0f} s; "
          f"elapsed {el / 60:.1f} min, ETA {el / k * (n - k) / 60:.1f} min", flush=True)


if __name__ == "__main__":
    sys.exit(main())
