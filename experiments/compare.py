"""``python -m experiments compare``: every method × field × seed on the in-process harness.

Same world, sensor, airframe and metrics for every method (``experiments.harness.run_mission``);
runs go over a local process pool (spawn) by default or a Ray cluster with ``--ray``. Writes
``results.csv`` (one row per run, appended as runs finish, so an interrupted sweep keeps what it
finished), ``series.json`` (W2 time series), ``table.md`` and the figures ``w2_vs_time.png`` and
``final_maps_<field>.png``.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import json
import logging
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from comms.argtypes import nonneg_int, pos_float, pos_int
from onboard.core import ConfigError, D2ocConfig

from .errors import ExperimentError
from .fields import parse_case, resolve_field, robustness_specs, sources_found
from runfolder import team_map

from .harness import MissionConfig, run_mission
from .team import method_names

__all__ = ["main", "run_one", "make_tasks", "summarize", "win_counts", "CSV_FIELDS"]

log = logging.getLogger(__name__)

CSV_FIELDS = ["field", "method", "seed", "steps", "agents", "w2_map_final", "w2_floor", "w2_over_floor",
              "w2_coverage_final", "w2_prior", "sources_found", "n_sources", "ms_per_agent_step",
              "bytes_per_agent_s", "wall_s", "error"]
DEFAULT_FIELDS = ["plumes", "ring", "weak", "compact"]
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class CompareError(ExperimentError, ValueError):
    """A bad compare argument."""


def default_methods() -> list[str]:
    names = method_names()
    want = ["d2oc-ai-kernel", "d2oc", "d2oc-ai", "d2oc-known", "lawnmower", "lawnmower-gp", "lloyd", "ergodic",
            "random"]
    return [m for m in want if m in names]


def make_tasks(fields: list[str], methods: list[str], seeds: list[int], steps: int, agents: int,
               eval_every: int, final_cell_m: float, options: dict | None = None,
               d2oc: dict | None = None) -> list[dict]:
    """Seed-major order, so a sweep cut short still holds every method and field for the first
    seeds; the final maps are kept for the first seed only (figures). ``options``: every
    mission's ``MissionConfig.options`` (e.g. ``{"kernel": {"virtual_peak_ratio": 0.25}}``);
    ``d2oc``: ``D2ocConfig`` fields for every mission (e.g. ``{"merge_thin_excess": true}``)."""
    return [dict(field=f, method=m, seed=s, steps=steps, agents=agents, eval_every=eval_every,
                 final_cell_m=final_cell_m, keep_map=(s == seeds[0]), options=dict(options or {}),
                 d2oc=dict(d2oc or {}))
            for s in seeds for f in fields for m in methods]


def d2oc_overrides(fields: dict) -> D2ocConfig:
    """``D2ocConfig()`` with ``fields`` replaced; an unknown name or a bad value is a one-line
    CompareError."""
    unknown = sorted(set(fields) - set(D2ocConfig.field_names()))
    if unknown:
        raise CompareError(f"--d2oc: no D2ocConfig field {', '.join(unknown)}")
    base = D2ocConfig()
    for k, v in fields.items():
        want = type(getattr(base, k))
        ok = (isinstance(v, bool) if want is bool else isinstance(v, list) if want is tuple
              else not isinstance(v, bool) and isinstance(v, int if want is int else (int, float)))
        if not ok:
            raise CompareError(f"--d2oc: {k} must be of type {want.__name__}, got {v!r}")
    try:
        return replace(base, **{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    except (ConfigError, TypeError) as exc:
        raise CompareError(f"--d2oc: {exc}") from None


def _limit_threads() -> None:
    for v in _THREAD_VARS:
        os.environ.setdefault(v, "1")
    try:
        from threadpoolctl import threadpool_limits  # an optional dependency
        threadpool_limits(1)
    except Exception:  # threadpoolctl missing or unusable: env vars are the fallback
        pass


@contextlib.contextmanager
def _quiet(names: tuple[str, ...] = ("onboard", "comms"), level: int = logging.ERROR):
    """Quiet the agent's loggers for one mission and restore their levels after it (a sweep run in
    the caller's process must not leave the caller's logging changed)."""
    saved = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(level)
    try:
        yield
    finally:
        for n, lv in saved.items():
            logging.getLogger(n).setLevel(lv)


def run_one(task: dict) -> dict:
    """One mission, returned as a plain dict (picklable; a failure is reported, not raised)."""
    _limit_threads()
    with _quiet():
        return _run_one(task)


def _run_one(task: dict) -> dict:
    row = {k: task[k] for k in ("field", "method", "seed", "steps", "agents")}
    row["field_spec"] = task["field"]
    t0 = time.perf_counter()
    try:
        bf = resolve_field(task["field"])
        row["field"] = bf.name
        steps, n = task["steps"], task["agents"]
        base = d2oc_overrides(task.get("d2oc") or {})
        d = replace(base, n_agents=n, t_op_s=max(steps, 1) * base.dt_s)
        mc = MissionConfig(method=task["method"], n_agents=n, steps=steps, seed=task["seed"],
                           eval_every_steps=task["eval_every"], final_cell_m=task["final_cell_m"],
                           d2oc=d, agent_w2=False, sensor=bf.sensor, options=task.get("options") or {})
        r = run_mission(mc, bf.scenario)
        pts, w = team_map(r.maps)
        off = float(r.extras.get("offstep_wall_s", 0.0)) if isinstance(r.extras, dict) else 0.0
        floor = r.w2_floor
        row.update(bytes_per_agent_s=sum(r.bytes_per_agent_s().values()), w2_map_final=r.w2_map_final,
                   w2_floor=floor,
                   w2_over_floor=(r.w2_map_final / floor) if floor and floor > 0.5 else None,
                   w2_coverage_final=r.w2_coverage_final, w2_prior=r.w2_prior,
                   sources_found=sources_found(pts, w, bf), n_sources=len(bf.sources_m),
                   ms_per_agent_step=1e3 * (r.step_wall_s + off) / max(1, steps * n),
                   wall_s=time.perf_counter() - t0, error="",
                   times_s=list(r.times_s), w2_map_series=list(r.w2_map_series),
                   w2_coverage_series=list(r.w2_coverage_series))
        if task.get("keep_map"):
            row["map_points"] = pts.tolist()
            row["map_weights"] = w.tolist()
    except Exception as exc:  # one failing run must not kill the sweep
        log.exception("run %s failed", row)
        row.update(error=f"{exc.__class__.__name__}: {exc}", wall_s=time.perf_counter() - t0)
    return row


def _iter_pool(tasks: list[dict], workers: int):
    if workers <= 1:
        for t in tasks:
            yield run_one(t)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                             initializer=_limit_threads) as ex:
        futs = [ex.submit(run_one, t) for t in tasks]
        try:
            for f in as_completed(futs):
                yield f.result()
        except BaseException:
            for f in futs:
                f.cancel()
            raise


def _iter_ray(tasks: list[dict], address: str, workers: int):
    try:
        import ray  # an optional extra
    except ModuleNotFoundError:
        raise CompareError("--ray needs Ray: pip install ray (optional extra)") from None
    started = False
    if not ray.is_initialized():
        env = {"env_vars": {v: "1" for v in _THREAD_VARS}}
        if address == "local":  # always a fresh private instance (never joins another one)
            ray.init(address="local", num_cpus=max(1, workers), runtime_env=env, log_to_driver=False,
                     include_dashboard=False)
        elif address == "auto":
            try:
                ray.init(address="auto", runtime_env=env, log_to_driver=False)
            except ConnectionError:
                log.info("no running Ray instance found: starting a local one")
                ray.init(num_cpus=max(1, workers), runtime_env=env, log_to_driver=False,
                         include_dashboard=False)
        else:
            ray.init(address=address, runtime_env=env, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_one)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()


def _fmt_pm(vals: list[float]) -> str:
    v = np.asarray([x for x in vals if x is not None and np.isfinite(x)], float)
    if not len(v):
        return "–"
    return f"{v.mean():.2f} ± {v.std(ddof=1):.2f}" if len(v) > 1 else f"{v[0]:.2f}"


def summarize(rows: list[dict], fields: list[str], methods: list[str]) -> str:
    """The Markdown table: per field, one line per method over its seeds."""
    out = ["| field | method | runs | team-map W2 (m) | W2 / floor | coverage W2 (m) | sources found | ms / agent-step | exchange B / agent / s |",
           "|---|---|---|---|---|---|---|---|---|"]
    for f in fields:
        fr = [r for r in rows if r["field"] == f and not r.get("error")]
        for m in methods:
            mr = [r for r in fr if r["method"] == m]
            if not mr:
                continue
            ratio = [r["w2_over_floor"] for r in mr if r.get("w2_over_floor") is not None]
            ns = mr[0]["n_sources"]
            found = f"{np.mean([r['sources_found'] for r in mr]):.1f} / {ns}" if ns else "–"
            ms = f"{np.median([r['ms_per_agent_step'] for r in mr]):.2f}"
            xb = [r.get("bytes_per_agent_s") for r in mr if r.get("bytes_per_agent_s") is not None]
            bps = f"{np.mean(xb):.0f}" if xb else "–"
            out.append(f"| {f} | {m} | {len(mr)} | {_fmt_pm([r['w2_map_final'] for r in mr])} | "
                       f"{_fmt_pm(ratio)} | {_fmt_pm([r['w2_coverage_final'] for r in mr])} | {found} | {ms} | {bps} |")
        if fr:
            fl = fr[0]["w2_floor"]
            ratio_p = f"{fr[0]['w2_prior'] / fl:.2f}" if fl > 0.5 else "–"
            out.append(f"| {f} | (prior) | | {fr[0]['w2_prior']:.2f} | {ratio_p} | | | | |")
            out.append(f"| {f} | (Lloyd floor, N_s points) | | {fl:.2f} | {'1.00' if fl > 0.5 else '–'} | | | | |")
    out += win_counts(rows, fields, methods)
    out += case_table(rows, fields, methods)
    failed = [r for r in rows if r.get("error")]
    if failed:
        out.append("")
        out.append(f"{len(failed)} run(s) failed: " + "; ".join(
            f"{r['field']}/{r['method']}/seed {r['seed']}: {r['error']}" for r in failed[:10]))
    return "\n".join(out) + "\n"


def case_table(rows: list[dict], fields: list[str], methods: list[str]) -> list[str]:
    """Robustness: mean W2 / floor (W2 − floor where the floor is near zero) per case (rows) and
    base field × method (columns). Empty unless some field is a case ``NAME@KEY=VALUE``."""
    split = {f: parse_case(f) for f in fields}
    if not any(k for _, k, _ in split.values()):
        return []
    bases = list(dict.fromkeys(b for b, _, _ in split.values()))
    cases = list(dict.fromkeys("as is" if k is None else f"{k}={v}" for _, k, v in split.values()))
    cols = [(b, m) for b in bases for m in methods]
    ok = [r for r in rows if not r.get("error") and r.get("w2_map_final") is not None]
    out = ["", "Robustness: mean W2 / floor per case (where the floor is below 0.5 m: W2 − floor, in m); "
           "the agents' configuration is the same in every case:", "",
           "| case | " + " | ".join(f"{b} {m}" for b, m in cols) + " |", "|---|" + "---|" * len(cols)]
    for c in cases:
        cells = []
        for b, m in cols:
            name = b if c == "as is" else f"{b}@{c}"
            rs = [r for r in ok if r["field"] == name and r["method"] == m]
            if not rs:
                cells.append("–")
                continue
            fl = rs[0]["w2_floor"]
            vals = [r["w2_map_final"] / fl if fl > 0.5 else r["w2_map_final"] - fl for r in rs]
            cells.append(f"{np.mean(vals):.2f}" + ("" if fl > 0.5 else " m") + f" ({len(rs)})")
        out.append(f"| {c} | " + " | ".join(cells) + " |")
    return out


def win_counts(rows: list[dict], fields: list[str], methods: list[str]) -> list[str]:
    """Per-seed win counts of each D²OC variant (``d2oc*`` but ``d2oc-known``, which is given
    the truth) against every other method: "w/n" = lower final team-map W2 on w of the n seeds
    both ran. Empty when fewer than two methods ran."""
    focus = [m for m in methods if m.startswith("d2oc") and m != "d2oc-known"]
    if len(methods) < 2 or not focus:
        return []
    ok = {(r["field"], r["method"], r["seed"]): r["w2_map_final"] for r in rows
          if not r.get("error") and r.get("w2_map_final") is not None}
    out = ["", "Per-seed wins (lower final team-map W2 on the same seed; w/n over the seeds both ran):", "",
           "| field | method | " + " | ".join(f"vs {m}" for m in methods) + " |",
           "|---|---|" + "---|" * len(methods)]
    for f in fields:
        for a in focus:
            cells = []
            for b in methods:
                if b == a:
                    cells.append("")
                    continue
                seeds = sorted({s for (ff, m, s) in ok if ff == f and m == a} &
                               {s for (ff, m, s) in ok if ff == f and m == b})
                w = sum(ok[(f, a, s)] < ok[(f, b, s)] for s in seeds)
                cells.append(f"{w}/{len(seeds)}" if seeds else "–")
            if any(cells):
                out.append(f"| {f} | {a} | " + " | ".join(cells) + " |")
    return out


def _final_w2_figure(plt, out: Path, rows: list[dict], fields: list[str], methods: list[str]) -> Path:
    """``final_w2.png``: per field, each method's final team-map W2, a bar at the mean over its
    seeds and a dot per seed (log scale: the methods span two decades), the Lloyd floor dotted."""
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter
    ok = [r for r in rows if not r.get("error") and r.get("w2_map_final") is not None]
    ncols = min(3, len(fields))
    nrows = -(-len(fields) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(max(3.0, 0.45 * len(methods) + 1.2) * ncols, 3.9 * nrows),
                             squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax in axes.ravel()[len(fields):]:
        ax.set_visible(False)
    for ax, f in zip(axes.ravel(), fields):
        for i, m in enumerate(methods):
            v = np.array([r["w2_map_final"] for r in ok if r["field"] == f and r["method"] == m], float)
            if not len(v):
                continue
            c = colors[i % len(colors)]
            ax.bar(i, v.mean(), color=c, alpha=0.55, width=0.7)
            ax.plot(np.full(len(v), i) + np.linspace(-0.18, 0.18, len(v)), v, ".", color=c, ms=3)
        fr = [r for r in ok if r["field"] == f and r.get("w2_floor")]
        if fr:
            ax.axhline(fr[0]["w2_floor"], color="k", ls=":", lw=1)
        ax.set_yscale("log")
        lo, hi = ax.get_ylim()
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0) if hi < 300 * lo else (1.0,)))
        ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.tick_params(axis="y", which="both", labelsize=7)
        ax.set_xticks(range(len(methods)))
        ax.set_xticklabels(methods, rotation=60, ha="right", fontsize=7)
        ax.set_title(f)
        ax.set_ylabel("final team-map W2 (m)")
        ax.grid(alpha=0.3, axis="y", which="both")
    fig.tight_layout()
    p = out / "final_w2.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _figures(out: Path, rows: list[dict], fields: list[str], methods: list[str]) -> list[Path]:
    import matplotlib  # matplotlib loads only for the figures (start-up time of the workers)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = []
    ok = [r for r in rows if not r.get("error") and r.get("times_s")]
    fig, axes = plt.subplots(1, len(fields), figsize=(4.2 * len(fields), 3.6), squeeze=False)
    for ax, f in zip(axes[0], fields):
        for m in methods:
            rs = [r for r in ok if r["field"] == f and r["method"] == m]
            if not rs:
                continue
            # joined sweeps may mix series resolutions: plot the finest one available
            longest = max(len(r["w2_map_series"]) for r in rs)
            rs = [r for r in rs if len(r["w2_map_series"]) == longest]
            n = min(len(r["w2_map_series"]) for r in rs)
            t = np.asarray(rs[0]["times_s"][:n])
            y = np.array([r["w2_map_series"][:n] for r in rs])
            mu = y.mean(0)
            (line,) = ax.plot(t, mu, label=m, lw=1.6 if m.startswith("d2oc") else 1.1)
            if len(rs) > 1:
                ax.fill_between(t, mu - y.std(0), mu + y.std(0), color=line.get_color(), alpha=0.15)
        fr = [r for r in ok if r["field"] == f]
        if fr:
            ax.axhline(fr[0]["w2_floor"], color="k", ls=":", lw=1, label="Lloyd floor")
        ax.set_title(f)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("team-map W2 (m)")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    p = out / "w2_vs_time.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    paths.append(_final_w2_figure(plt, out, rows, fields, methods))
    for f in fields:
        rs = {r["method"]: r for r in rows if r["field"] == f and "map_points" in r}
        if not rs:
            continue
        spec = next((r.get("field_spec") for r in rows if r["field"] == f and r.get("field_spec")), None)
        bf = resolve_field(_FIELD_SPECS.get(f) or spec or f)
        fld = bf.scenario.field
        panels = ["truth"] + [m for m in methods if m in rs]
        fig, axes = plt.subplots(1, len(panels), figsize=(2.6 * len(panels), 2.9), squeeze=False)
        for ax, name in zip(axes[0], panels):
            ax.imshow(fld.density, origin="lower", extent=fld.extent, cmap="Greys", alpha=0.9)
            if name == "truth":
                if len(bf.sources_m):
                    ax.plot(bf.sources_m[:, 0], bf.sources_m[:, 1], "r+", ms=7)
                ax.set_title(f"{f}: truth", fontsize=8)
            else:
                pts = np.asarray(rs[name]["map_points"])
                w = np.asarray(rs[name]["map_weights"])
                ax.scatter(pts[:, 0], pts[:, 1], s=4 + 600 * w, c="tab:orange", alpha=0.6, lw=0)
                ax.set_title(f"{name}: W2 {rs[name]['w2_map_final']:.1f} m", fontsize=8)
            ax.set_xlim(fld.extent[0], fld.extent[1])
            ax.set_ylim(fld.extent[2], fld.extent[3])
            ax.set_xticks([])
            ax.set_yticks([])
        fig.tight_layout()
        p = out / f"final_maps_{f}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments compare",
                                description="Run every method x field x seed and tabulate team-map W2, "
                                            "W2/floor, coverage W2, sources found and compute time.")
    p.add_argument("--fields", nargs="+", default=DEFAULT_FIELDS,
                   help="benchmark names (plumes ring weak compact landfill) or paths X.npz "
                        "(prior X_prior.npz beside it when present)")
    p.add_argument("--robustness", action="store_true",
                   help="run each --fields entry as it is and under every robustness case "
                        "(noise 0.5, 1.0; uniform, near and empty priors; gas x0.1, x10: "
                        "experiments.fields) and add the table of W2 / floor per case")
    p.add_argument("--methods", nargs="+", default=None, help="methods (default: d2oc-ai-kernel, d2oc, "
                   "d2oc-ai if available, d2oc-known and every baseline)")
    p.add_argument("--seeds", type=pos_int, default=3, help="seeds 0..K-1 per method and field")
    p.add_argument("--seed-offset", type=nonneg_int, default=0, help="first seed")
    p.add_argument("--out", default="runs/compare", help="output folder")
    p.add_argument("--steps", type=nonneg_int, default=3000, help="control steps per mission (3000 = 600 s)")
    p.add_argument("--agents", type=pos_int, default=5, help="agents per mission")
    p.add_argument("--eval-every", type=pos_int, default=150, help="steps between W2 time-series points")
    p.add_argument("--final-cell", type=pos_float, default=2.0, help="grid cell (m) of the final W2 figures")
    p.add_argument("--workers", type=pos_int, default=os.cpu_count() or 1, help="local worker processes")
    p.add_argument("--ray", default=None, metavar="auto|local|ADDRESS",
                   help="run on Ray: 'auto' joins a running instance or starts a local one, "
                        "'local' always starts a private local one, else a cluster address")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--options", type=_json_object, default={}, metavar="JSON",
                   help="options for every mission, as experiments.harness.MissionConfig.options, e.g. "
                        "'{\"kernel\": {\"virtual_peak_ratio\": 0.25}}' (a method ignores the keys it does not read)")
    p.add_argument("--d2oc", type=_json_object, default={}, metavar="JSON",
                   help="onboard.core.D2ocConfig fields for every mission, e.g. "
                        "'{\"merge_thin_excess\": true}' (Stage C thins a small excess)")
    return p


def _json_object(text: str) -> dict:
    try:
        v = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON: {exc}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {type(v).__name__}")
    return v


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--tabulate" in argv:
        return tabulate_main(argv)
    a = _parser().parse_args(argv)
    methods = a.methods or default_methods()
    known = method_names()
    for m in methods:
        if m not in known:
            raise CompareError(f"unknown method {m!r}; choose from {', '.join(known)}")
    field_list = robustness_specs(list(a.fields)) if a.robustness else list(a.fields)
    specs = {}
    for f in field_list:  # fail before any run with a one-line error naming the entry
        name = resolve_field(f).name
        if name in specs and specs[name] != f:
            raise CompareError(f"--fields: two entries are both named {name!r} ({specs[name]}, {f})")
        specs[name] = f
    _FIELD_SPECS.update(specs)
    if not a.final_cell > 0:
        raise CompareError(f"--final-cell must be positive, got {a.final_cell}")
    d2oc_overrides(a.d2oc)  # fail before any run
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(a.seed_offset, a.seed_offset + a.seeds))
    tasks = make_tasks(field_list, methods, seeds, a.steps, a.agents, a.eval_every, a.final_cell, a.options,
                       a.d2oc)
    for v in _THREAD_VARS:
        os.environ.setdefault(v, "1")
    it = _iter_ray(tasks, a.ray, a.workers) if a.ray else _iter_pool(tasks, a.workers)
    bar = tqdm(total=len(tasks), desc="runs", unit="run", disable=a.no_progress)
    rows: list[dict] = []
    t0 = time.perf_counter()
    with open(out / "results.csv", "w", newline="") as fh, open(out / "series.jsonl", "w") as fs:
        wr = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        wr.writeheader()
        for row in it:
            rows.append(row)
            wr.writerow({k: row.get(k, "") for k in CSV_FIELDS})
            fh.flush()
            if not row.get("error"):
                fs.write(json.dumps({k: row.get(k) for k in _SERIES_KEYS if k in row}) + "\n")
                fs.flush()
            bar.update(1)
            if row.get("error"):
                bar.write(f"failed: {row['field']}/{row['method']}/seed {row['seed']}: {row['error']}")
    bar.close()
    head = (f"Compare: {len(seeds)} seed(s) ({seeds[0]}..{seeds[-1]}), {a.steps} steps "
            f"({a.steps * 0.2:.0f} s), {a.agents} agents, final W2 on a {a.final_cell:g} m grid; "
            f"wall {time.perf_counter() - t0:.0f} s."
            + (f" Options: `{json.dumps(a.options, sort_keys=True)}`." if a.options else "")
            + (f" D2ocConfig: `{json.dumps(a.d2oc, sort_keys=True)}`." if a.d2oc else "") + "\n\n")
    _report(out, rows, list(specs), methods, head)
    return 1 if rows and all(r.get("error") for r in rows) else 0


_FIELD_SPECS: dict[str, str] = {}
"""Field name → the --fields entry it came from (figures rebuild the field from it)."""

_SERIES_KEYS = ("field_spec", "field", "method", "seed", "times_s", "w2_map_series", "w2_coverage_series",
                "map_points", "map_weights")


def _report(out: Path, rows: list[dict], fields: list[str], methods: list[str], head: str) -> None:
    rows.sort(key=lambda r: (r["field"], r["method"], r["seed"]))
    table = summarize(rows, fields, methods)
    (out / "table.md").write_text(head + table)
    figs = _figures(out, rows, fields, methods)
    print(head + table)
    print("wrote " + ", ".join(str(p) for p in [out / "results.csv", out / "table.md", *figs]))


def load_rows(dirs: list[str]) -> list[dict]:
    """Rows of earlier compare folders (results.csv joined with series.jsonl)."""
    rows = []
    for d in dirs:
        p = Path(d)
        if not (p / "results.csv").is_file():
            raise CompareError(f"{p}: no results.csv (not a compare output folder)")
        extra = {}
        if (p / "series.jsonl").is_file():
            for line in (p / "series.jsonl").read_text().splitlines():
                if line.strip():
                    e = json.loads(line)
                    extra[(e["field"], e["method"], int(e["seed"]))] = e
        with open(p / "results.csv", newline="") as fh:
            for r in csv.DictReader(fh):
                row = dict(r)
                for k in ("seed", "steps", "agents", "sources_found", "n_sources"):
                    row[k] = int(row[k]) if row.get(k) not in (None, "") else 0
                for k in ("w2_map_final", "w2_floor", "w2_over_floor", "w2_coverage_final", "w2_prior",
                          "ms_per_agent_step", "bytes_per_agent_s", "wall_s"):
                    row[k] = float(row[k]) if row.get(k) not in (None, "") else None
                row.update(extra.get((row["field"], row["method"], row["seed"]), {}))
                rows.append(row)
    return rows


def tabulate_main(argv: list[str]) -> int:
    """``compare --tabulate DIR... --out OUT``: one table and the figures from earlier folders."""
    p = argparse.ArgumentParser(prog="python -m experiments compare --tabulate")
    p.add_argument("--tabulate", nargs="+", required=True, help="compare output folders to join")
    p.add_argument("--out", required=True, help="folder for the joined table and figures")
    p.add_argument("--fields", nargs="+", default=None)
    p.add_argument("--methods", nargs="+", default=None)
    a = p.parse_args(argv)
    rows = load_rows(a.tabulate)
    seen = {(r["field"], r["method"], r["seed"]): r for r in rows}  # later folders win
    rows = list(seen.values())
    fields = a.fields or list(dict.fromkeys(r["field"] for r in rows))
    methods = a.methods or list(dict.fromkeys(r["method"] for r in rows))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = sorted({r["seed"] for r in rows})
    steps = sorted({r["steps"] for r in rows})
    head = (f"Compare (joined from {', '.join(a.tabulate)}): seeds {seeds[0]}..{seeds[-1]} "
            f"({len(seeds)}), steps {', '.join(map(str, steps))}.\n\n") if rows else ""
    with open(out / "results.csv", "w", newline="") as fh:
        wr = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        wr.writeheader()
        for r in sorted(rows, key=lambda r: (r["field"], r["method"], r["seed"])):
            wr.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_FIELDS})
    _report(out, rows, fields, methods, head)
    return 0


if __name__ == "__main__":
    sys.exit(main())
