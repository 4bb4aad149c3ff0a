"""Networked mission speed: the whole mission in lockstep and in real time, idle and loaded, side by side.

    python -m benchmarks mission [--clocks lockstep,realtime] [--speedups 6] [--load none,busy]
                                 [--load-procs N] [--n 5] [--steps 3000] [--seed 0] [--no-ai]
                                 [--out runs/bench_mission] [--repeats 1]

Each run is ``python -m groundstation mission`` (seed, sim_vehicle, N onboard processes, the
monitor, the report) on its own ports, with ``--lockstep`` or ``--realtime --speedup K``. Printed
per run: wall time of the whole command (what ``time`` says of it), mission wall time (first OFFBOARD to the last agent's exit), the
speedup held over the mission (sim seconds / wall seconds), D2OC steps done (fewest of the
agents), the offboard-loss failsafes and the launcher's auto-RESUMEs (each is an agent that fell
behind its vehicle), the final team W2, and the 1-minute load average just before the run.

The "busy" load: ``--load-procs`` processes (default: one per CPU core) each running the pure
Python busy loop ``python -c "while True: pass"`` at normal priority, started 1 s before the
mission and SIGKILLed after it: a CPU-heavy neighbour that takes a whole core each.
"holds" (real time) = held >= 90 % of K with no failsafe and every step done; lockstep has no
requested speed: "holds" = no failsafe and every step done.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from comms.netcheck import listen_port_arg, port_arg, port_offset_arg

BUSY_LOOP = "while True: pass"
"""The CPU-heavy neighbour of the "busy" load (one process per ``--load-procs``)."""


def start_load(kind: str, procs: int) -> list[subprocess.Popen]:
    """The neighbours of one run: none, or ``procs`` busy loops."""
    if kind == "none":
        return []
    return [subprocess.Popen([sys.executable, "-c", BUSY_LOOP], stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(procs)]


def stop_load(load: list[subprocess.Popen]) -> None:
    for p in load:
        p.kill()
    for p in load:
        p.wait(10)


def load_text(kind: str, procs: int) -> str:
    return "idle" if kind == "none" else f"{procs} x `python -c \"{BUSY_LOOP}\"`"


def run_one(clock: str, k: float, load: str, args, rep: int) -> dict:
    tag = f"{clock}{'' if clock == 'lockstep' else f'_k{k:g}'}_{load}_r{rep}"
    out = Path(args.out) / tag
    argv = [sys.executable, "-m", "groundstation", "mission", "--n", str(args.n),
            "--steps", str(args.steps), "--seed", str(args.seed), "--out", str(out),
            "--port-offset", str(args.port_offset), "--zenoh-port", str(args.zenoh_port),
            "--http-port", str(args.http_port)]
    argv += ["--lockstep"] if clock == "lockstep" else ["--realtime", "--speedup", str(k)]
    if args.no_ai:
        argv.append("--no-ai")
    loadavg = os.getloadavg()[0]
    neighbours = start_load(load, args.load_procs)
    try:
        if neighbours:
            time.sleep(1.0)
        t0 = time.perf_counter()
        r = subprocess.run(argv, capture_output=True, text=True, timeout=args.timeout_s)
        wall = time.perf_counter() - t0
    finally:
        stop_load(neighbours)
    base = {"clock": clock, "k": k, "load": load, "loadavg": loadavg, "wall_s": wall}
    if r.returncode != 0:
        return {**base, "ok": False, "error": (r.stderr or r.stdout)[-400:]}
    s = json.loads((out / "summary.json").read_text())
    tm = s.get("timings", {})
    steps = [a.get("steps_done") for a in s.get("extras", {}).get("agents", {}).values()]
    texts = [str(e.get("text", "")) for e in s.get("events", [])]
    return {**base, "ok": True, "mission_wall_s": tm.get("mission_wall_s"), "held": tm.get("speedup_held"),
            "steps": steps, "resumes": sum("auto-resume" in t for t in texts),
            "failsafes": sum("Offboard lost" in t for t in texts),
            "w2": s.get("w2_map_final"), "w2_prior": s.get("w2_prior"), "out": str(out)}


def _row(runs: list[dict], steps_total: int) -> str:
    r0 = runs[0]
    name = "lockstep" if r0["clock"] == "lockstep" else f"real {r0['k']:g}x"
    ok = [r for r in runs if r["ok"]]
    if not ok:
        return f"{name:>10} {r0['load']:>5}  FAILED: {r0.get('error')}"

    def med(key):
        vals = [r[key] for r in ok if r.get(key) is not None]
        return statistics.median(vals) if vals else float("nan")
    steps_min = min((min((s for s in r["steps"] if s is not None), default=0) for r in ok), default=0)
    fs = max(r["failsafes"] for r in ok)
    held = med("held")
    holds = fs == 0 and steps_min >= steps_total and (r0["clock"] == "lockstep" or held >= 0.9 * r0["k"])
    return (f"{name:>10} {r0['load']:>5} {med('loadavg'):7.1f} {med('wall_s'):8.1f} {med('mission_wall_s'):9.1f} "
            f"{held:6.1f}x {steps_min:9d} {fs:9d} {max(r['resumes'] for r in ok):7d} {med('w2'):7.2f} "
            f"{ok[0]['w2_prior']:6.2f}  {'yes' if holds else 'no'}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks mission", description=__doc__.splitlines()[0])
    p.add_argument("--clocks", default="lockstep,realtime", help="comma-separated: lockstep, realtime")
    p.add_argument("--speedups", default="6", help="real time: comma-separated K list (default 6, the README's)")
    p.add_argument("--load", default="none,busy", help="comma-separated: none (idle), busy (see --load-procs)")
    p.add_argument("--load-procs", type=int, default=os.cpu_count() or 1,
                   help="busy-loop processes of the busy load (default: one per CPU core)")
    p.add_argument("--n", type=int, default=5)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-ai", action="store_true")
    p.add_argument("--repeats", type=int, default=1, help="runs per row (median reported)")
    p.add_argument("--out", default="runs/bench_mission")
    p.add_argument("--port-offset", type=port_offset_arg, default=0)
    p.add_argument("--zenoh-port", type=listen_port_arg, default=7447)
    p.add_argument("--http-port", type=port_arg, default=8080)
    p.add_argument("--timeout-s", type=float, default=1800.0)
    args = p.parse_args(argv)
    clocks = [c.strip() for c in args.clocks.split(",") if c.strip()]
    loads = [x.strip() for x in args.load.split(",") if x.strip()]
    bad = [c for c in clocks if c not in ("lockstep", "realtime")] + [x for x in loads if x not in ("none", "busy")]
    if bad or not clocks or not loads or args.load_procs < 1:
        p.error(f"bad --clocks/--load/--load-procs: {bad or 'empty'}")
    ks = [float(x) for x in args.speedups.split(",") if x.strip()]
    print(f"mission benchmark: N={args.n}, M={args.steps} steps ({args.steps * 0.2:.0f} s), seed {args.seed}, "
          f"{'d2oc' if args.no_ai else 'd2oc-ai'}, repeats {args.repeats}, {os.cpu_count()} CPU cores")
    for x in loads:
        print(f"  load {x}: {load_text(x, args.load_procs)}")
    print(f"{'clock':>10} {'load':>5} {'loadavg':>7} {'wall s':>8} {'mission s':>9} {'held':>7} {'steps min':>9} "
          f"{'failsafes':>9} {'resumes':>7} {'W2 m':>7} {'prior':>6}  holds")
    plan = [(c, k) for c in clocks for k in (ks if c == "realtime" else [0.0])]
    for load in loads:
        for clock, k in plan:
            runs = [run_one(clock, k, load, args, r) for r in range(args.repeats)]
            print(_row(runs, args.steps), flush=True)
    print("loadavg: the 1-minute load average just before the run (other work on the machine shows there)")
    return 0
