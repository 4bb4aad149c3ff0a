"""Networked mission speed: wall time of the whole 600 s mission at --speedup K for each K.

    python -m benchmarks mission [--speedups 10,20,40] [--n 5] [--steps 3000] [--seed 0]
                                 [--no-ai] [--out runs/bench_mission] [--repeats 1]

Each run is ``python -m groundstation mission`` (seed, sim_vehicle, N onboard processes, the
monitor), on its own ports. Printed per K: wall time of the whole run, mission wall time (first
OFFBOARD to the last agent's exit), the speedup held over the mission (sim seconds / wall seconds),
D2OC steps done per agent, the auto-RESUMEs needed (each is an OFFBOARD failsafe of an agent that
fell behind its vehicle), and the final team W2. "holds" = held >= 90 % of K with no failsafe.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from comms.netcheck import listen_port_arg, port_arg, port_offset_arg


def run_one(k: float, args, rep: int) -> dict:
    out = Path(args.out) / f"k{k:g}_r{rep}"
    argv = [sys.executable, "-m", "groundstation", "mission", "--n", str(args.n), "--speedup", str(k),
            "--steps", str(args.steps), "--seed", str(args.seed), "--out", str(out),
            "--port-offset", str(args.port_offset), "--zenoh-port", str(args.zenoh_port),
            "--http-port", str(args.http_port)]
    if args.no_ai:
        argv.append("--no-ai")
    t0 = time.perf_counter()
    r = subprocess.run(argv, capture_output=True, text=True, timeout=args.timeout_s)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        return {"k": k, "ok": False, "wall_s": wall, "error": (r.stderr or r.stdout)[-400:]}
    s = json.loads((out / "summary.json").read_text())
    tm = s.get("timings", {})
    steps = [a.get("steps_done") for a in s.get("extras", {}).get("agents", {}).values()]
    resumes = sum(1 for e in s.get("events", []) if "auto-resume" in str(e.get("text", "")))
    failsafes = sum(1 for e in s.get("events", []) if "Offboard lost" in str(e.get("text", "")))
    return {"k": k, "ok": True, "wall_s": wall, "mission_wall_s": tm.get("mission_wall_s"),
            "held": tm.get("speedup_held"), "steps": steps, "resumes": resumes, "failsafes": failsafes,
            "w2": s.get("w2_map_final"), "w2_prior": s.get("w2_prior"), "out": str(out)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks mission", description=__doc__.splitlines()[0])
    p.add_argument("--speedups", default="10,20,40", help="comma-separated K list")
    p.add_argument("--n", type=int, default=5)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-ai", action="store_true")
    p.add_argument("--repeats", type=int, default=1, help="runs per K (median reported)")
    p.add_argument("--out", default="runs/bench_mission")
    p.add_argument("--port-offset", type=port_offset_arg, default=0)
    p.add_argument("--zenoh-port", type=listen_port_arg, default=7447)
    p.add_argument("--http-port", type=port_arg, default=8080)
    p.add_argument("--timeout-s", type=float, default=1800.0)
    args = p.parse_args(argv)
    ks = [float(x) for x in args.speedups.split(",") if x.strip()]
    print(f"mission benchmark: N={args.n}, M={args.steps} steps ({args.steps * 0.2:.0f} s), seed {args.seed}, "
          f"{'d2oc' if args.no_ai else 'd2oc-ai'}, repeats {args.repeats}")
    print(f"{'K':>5} {'wall s':>8} {'mission s':>9} {'held':>7} {'steps min':>9} {'failsafes':>9} "
          f"{'resumes':>7} {'W2 m':>7} {'prior':>6}  holds")
    best = None
    for k in ks:
        runs = [run_one(k, args, r) for r in range(args.repeats)]
        ok = [r for r in runs if r["ok"]]
        if not ok:
            print(f"{k:5g}  FAILED: {runs[0].get('error')}")
            continue
        med = lambda key: statistics.median([r[key] for r in ok if r.get(key) is not None] or [float("nan")])  # noqa: E731
        held = med("held")
        steps_min = min(min(s for s in r["steps"] if s is not None) for r in ok if r["steps"])
        fs = max(r["failsafes"] for r in ok)
        holds = held >= 0.9 * k and fs == 0 and steps_min >= args.steps
        if holds:
            best = k
        print(f"{k:5g} {med('wall_s'):8.1f} {med('mission_wall_s'):9.1f} {held:7.1f} {steps_min:9d} {fs:9d} "
              f"{max(r['resumes'] for r in ok):7d} {med('w2'):7.2f} {ok[0]['w2_prior']:6.2f}  "
              f"{'yes' if holds else 'no'}")
    print(f"highest speedup that holds: {best if best is not None else 'none of ' + args.speedups}")
    return 0
