"""sim_vehicle speed and scale: held speedup, highest N at 1x real time, CPU per vehicle.

    python -m benchmarks sim [--quick] [--speedup-n 5] [--speedup 20] [--speedup-sim-s 60]
                             [--ns 10,25,50,75,100,150] [--verify-s 20] [--no-listeners]

1. ``--speedup-n`` vehicles at ``--speedup`` for ``--speedup-sim-s`` of sim time: overall and
   per-0.5 s sim/wall ratios (min / median), from the simulator's own log.
2. Capacity: for each N in ``--ns``, run as fast as it can (``--speedup 1000``, it re-anchors when
   behind) and record the achieved sim/wall ratio; the largest N with ratio >= 1.2 is then run at
   ``--speedup 1`` for ``--verify-s`` seconds to confirm it holds real time.
3. CPU per vehicle: the simulator's own process CPU time (user + sys, measured from the end of
   start-up to the end of the run, so imports are excluded) per vehicle per sim second.

Every simulator is a separate process (``python -m sim_vehicle``) on ports 25000+ (API out),
25500+ (API in), 25999 (GCS out), 26000+ (GCS in). With listeners on (default) one extra process
binds every API-out port and the GCS port and drains them, like N agents and a ground station.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import re
import selectors
import socket
import statistics
import subprocess
import sys
import time

API_OUT, API_IN, GCS_OUT, GCS_IN = 25000, 25500, 25999, 26000
_RATIO = re.compile(r"sim/wall ([0-9.]+)x")
_FINAL = re.compile(r"stopped at sim ([0-9.]+) s after ([0-9.]+) s wall \(.*?\), cpu ([0-9.]+) s")


def _listener(n: int, stop_evt, counts, cpu) -> None:
    sel = selectors.DefaultSelector()
    socks = []
    for port in [API_OUT + i for i in range(n)] + [GCS_OUT]:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
        socks.append(s)
    packets = 0
    while not stop_evt.is_set():
        for key, _ in sel.select(0.2):
            while True:
                try:
                    key.fileobj.recv(65536)
                    packets += 1
                except BlockingIOError:
                    break
    counts.value = packets
    cpu.value = time.process_time()
    for s in socks:
        s.close()


def run_sim(n: int, speedup: float, sim_s: float, listeners: bool, stats_period_s: float = 0.5) -> dict:
    """Run one simulator process; return ratios and CPU figures."""
    ctx = mp.get_context("spawn")
    stop_evt, counts, lcpu, proc = ctx.Event(), ctx.Value("q", 0), ctx.Value("d", 0.0), None
    if listeners:
        proc = ctx.Process(target=_listener, args=(n, stop_evt, counts, lcpu), daemon=True)
        proc.start()
        time.sleep(0.5)
    cmd = [sys.executable, "-m", "sim_vehicle", "--n", str(n), "--speedup", str(speedup),
           "--duration-s", str(sim_s), "--start", "grid", "--spacing-m", "6",
           "--api-out-base", str(API_OUT), "--api-in-base", str(API_IN), "--gcs-out", str(GCS_OUT),
           "--gcs-in-base", str(GCS_IN), "--stats-period-s", str(stats_period_s), "--log-level", "INFO"]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _, err = p.communicate(timeout=max(60.0, 3 * sim_s / max(speedup, 0.2) + 60))
    except subprocess.TimeoutExpired:
        p.kill()
        _, err = p.communicate()
    wall_total = time.monotonic() - t0
    if proc is not None:
        stop_evt.set()
        proc.join(5)
    ratios = [float(x) for x in _RATIO.findall(err)]
    final = _FINAL.search(err)
    if final:
        sim_done, wall, cpu_s = float(final.group(1)), float(final.group(2)), float(final.group(3))
    else:
        sim_done, wall, cpu_s = float("nan"), wall_total, float("nan")
    if p.returncode != 0:
        raise RuntimeError(f"sim_vehicle --n {n} failed ({p.returncode}): {err.strip().splitlines()[-1:]}")
    return {"n": n, "speedup": speedup, "sim_s": sim_done, "wall_s": wall,
            "ratio": sim_done / wall if wall > 0 else float("nan"),
            "ratios": ratios, "cpu_s": cpu_s, "listener_cpu_s": lcpu.value, "packets": counts.value}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks sim", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (smoke check of the benchmark)")
    ap.add_argument("--speedup-n", type=int, default=5, help="vehicles for the speedup run (default 5)")
    ap.add_argument("--speedup", type=float, default=20.0, help="speedup to hold (default 20)")
    ap.add_argument("--speedup-sim-s", type=float, default=60.0, help="sim seconds of the speedup run (default 60)")
    ap.add_argument("--ns", default="10,25,50,75,100,150", help="vehicle counts for the capacity search")
    ap.add_argument("--capacity-sim-s", type=float, default=20.0, help="sim seconds per capacity run (default 20)")
    ap.add_argument("--verify-s", type=float, default=20.0, help="seconds of the 1x verification run (default 20)")
    ap.add_argument("--verify-n", type=int, default=0, help="N for the 1x verification run (default: the largest N that reached 1.2x)")
    ap.add_argument("--no-listeners", action="store_true", help="send to closed ports (no receiving processes)")
    args = ap.parse_args(argv)
    if args.quick:
        args.speedup_sim_s, args.capacity_sim_s, args.verify_s, args.ns = 10.0, 5.0, 5.0, "10,50"
    listeners = not args.no_listeners

    print(f"== {args.speedup_n} vehicles at --speedup {args.speedup:g} for {args.speedup_sim_s:g} s of sim time")
    r = run_sim(args.speedup_n, args.speedup, args.speedup_sim_s, listeners)
    c = r["cpu_s"]
    rs = r["ratios"][1:] or r["ratios"]  # the first window includes start-up
    print(f"overall sim/wall {r['ratio']:.2f}x; per-0.5 s windows: min {min(rs):.2f}x, "
          f"median {statistics.median(rs):.2f}x ({len(rs)} windows)")
    print(f"CPU {c:.2f} s for {r['sim_s']:.0f} s sim = {1000 * c / r['sim_s'] / args.speedup_n:.2f} ms CPU "
          f"per vehicle per sim second; {c / r['wall_s'] * 100:.0f}% of one core")

    print("\n== capacity: run as fast as possible (--speedup 1000)")
    print(f"{'N':>5} {'sim/wall':>9} {'CPU s':>7} {'ms CPU/veh/sim s':>17} {'packets rx':>11}")
    rows = []
    for n in [int(x) for x in args.ns.split(",") if x.strip()]:
        r = run_sim(n, 1000.0, args.capacity_sim_s, listeners, stats_period_s=1.0)
        c = r["cpu_s"]
        per = 1000 * c / r["sim_s"] / n
        rows.append((n, r["ratio"], c, per))
        print(f"{n:>5} {r['ratio']:>8.2f}x {c:>7.2f} {per:>17.2f} {r['packets']:>11}")
        if r["ratio"] < 1.0:
            break
    ok = [row for row in rows if row[1] >= 1.2]
    if not ok and not args.verify_n:
        print("no N held 1.2x in the capacity search")
        return 1
    n_best = args.verify_n or max(ok)[0]
    print(f"\n== verify: {n_best} vehicles at --speedup 1 for {args.verify_s:g} s")
    r = run_sim(n_best, 1.0, args.verify_s, listeners, stats_period_s=1.0)
    c = r["cpu_s"]
    rs = r["ratios"][1:] or r["ratios"]
    print(f"{n_best} vehicles: sim/wall {r['ratio']:.3f}x overall, min window {min(rs):.3f}x; "
          f"CPU {100 * c / r['wall_s']:.0f}% of one core = {100 * c / r['wall_s'] / n_best:.2f}% per vehicle")
    return 0


if __name__ == "__main__":
    sys.exit(main())
