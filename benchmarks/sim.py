"""sim_vehicle speed and scale: held speedup, highest N at 1x real time, CPU per vehicle.

    python -m benchmarks sim [--quick] [--speedup-n 5] [--speedup 20] [--speedup-sim-s 60]
                             [--ns 10,25,50,75,100,150] [--verify-s 20] [--no-listeners]
                             [--lockstep-sim-s 60]

1. ``--speedup-n`` vehicles at ``--speedup`` for ``--speedup-sim-s`` of sim time: overall and
   per-0.5 s sim/wall ratios (min / median), from the simulator's own log.
2. Capacity: for each N in ``--ns``, run as fast as it can (``--speedup 1000``, it re-anchors when
   behind) and record the achieved sim/wall ratio; the largest N with ratio >= 1.2 is then run at
   ``--speedup 1`` for ``--verify-s`` seconds to confirm it holds real time.
3. CPU per vehicle: the simulator's own process CPU time (user + sys, measured from the end of
   start-up to the end of the run, so imports are excluded) per vehicle per sim second.
4. Lockstep: ``--speedup-n`` vehicles with ``--lockstep`` for ``--lockstep-sim-s`` of sim time,
   every vehicle answered at once by an instant answerer process (each end-of-period SYSTEM_TIME
   marker echoed back), against the real-time clock at its maximum (``--speedup 1000``) in the same
   invocation: periods per wall second of each, and their ratio.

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
_HELD = re.compile(r"lockstep: held ([0-9.]+)x sim/wall since the clock started; ([0-9]+) periods")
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


def _answerer(n: int, stop_evt, counts, cpu, ready=None) -> None:
    """Like ``_listener``, and answer every SYSTEM_TIME on an API port at once (a lockstep agent
    that needs no time to think): ``SYSTEM_TIME{0, time_boot_ms}`` back to the vehicle."""
    from comms.dialect import load_mavlink
    from comms.mavlink import MavDecoder
    mavlink = load_mavlink()
    sel = selectors.DefaultSelector()
    socks = []
    for i, port in enumerate([API_OUT + i for i in range(n)] + [GCS_OUT]):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        api = i < n
        sel.register(s, selectors.EVENT_READ, (api, API_IN + i, MavDecoder(mavlink),
                                               mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=191)))
        socks.append(s)
    packets = 0
    if ready is not None:
        ready.set()
    while not stop_evt.is_set():
        for key, _ in sel.select(0.2):
            api, port, dec, enc = key.data
            while True:
                try:
                    data = key.fileobj.recv(65536)
                except BlockingIOError:
                    break
                packets += 1
                if not api:
                    continue
                for m in dec.decode(data):
                    if m.get_type() == "SYSTEM_TIME":
                        key.fileobj.sendto(enc.system_time_encode(0, m.time_boot_ms).pack(enc),
                                           ("127.0.0.1", port))
    counts.value = packets
    cpu.value = time.process_time()
    for s in socks:
        s.close()


def run_sim(n: int, speedup: float, sim_s: float, listeners: bool, stats_period_s: float = 0.5,
            lockstep: bool = False) -> dict:
    """Run one simulator process; return ratios and CPU figures. ``lockstep``: run it with
    ``--lockstep`` and an instant answerer on every API port (instead of a plain listener)."""
    ctx = mp.get_context("spawn")
    stop_evt, counts, lcpu, proc = ctx.Event(), ctx.Value("q", 0), ctx.Value("d", 0.0), None
    if lockstep:  # the answerer must be bound before the simulator announces T = 0
        ready = ctx.Event()
        proc = ctx.Process(target=_answerer, args=(n, stop_evt, counts, lcpu, ready), daemon=True)
        proc.start()
        if not ready.wait(60):
            raise RuntimeError("the lockstep answerer did not start")
    elif listeners:
        proc = ctx.Process(target=_listener, args=(n, stop_evt, counts, lcpu), daemon=True)
        proc.start()
        time.sleep(0.5)
    extra = ["--lockstep", "--lockstep-start-timeout-s", "30"] if lockstep else []
    cmd = [sys.executable, "-m", "sim_vehicle", *extra, "--n", str(n), "--speedup", str(speedup),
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
    held = _HELD.search(err)
    final = _FINAL.search(err)
    if final:
        sim_done, wall, cpu_s = float(final.group(1)), float(final.group(2)), float(final.group(3))
    else:
        sim_done, wall, cpu_s = float("nan"), wall_total, float("nan")
    if p.returncode != 0:
        raise RuntimeError(f"sim_vehicle --n {n} failed ({p.returncode}): {err.strip().splitlines()[-1:]}")
    return {"n": n, "speedup": speedup, "sim_s": sim_done, "wall_s": wall,
            "ratio": sim_done / wall if wall > 0 else float("nan"),
            "ratios": ratios, "cpu_s": cpu_s, "listener_cpu_s": lcpu.value, "packets": counts.value,
            "held_ratio": float(held.group(1)) if held else float("nan")}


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
    ap.add_argument("--lockstep-sim-s", type=float, default=60.0, help="sim seconds of the lockstep comparison (default 60; 0 = skip)")
    args = ap.parse_args(argv)
    if args.quick:
        args.speedup_sim_s, args.capacity_sim_s, args.verify_s, args.ns = 10.0, 5.0, 5.0, "10,50"
        args.lockstep_sim_s = min(args.lockstep_sim_s, 10.0)
    listeners = not args.no_listeners
    if args.lockstep_sim_s > 0:
        lockstep_figure(args.speedup_n, args.lockstep_sim_s, listeners)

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


def lockstep_figure(n: int, sim_s: float, listeners: bool, period_s: float = 0.2) -> dict:
    """Lockstep periods per wall second (instant answerer) vs the real-time clock at its maximum."""
    print(f"== lockstep: {n} vehicles, {sim_s:g} s of sim time, an instant answerer on every API port")
    ls = run_sim(n, 1.0, sim_s, listeners=True, stats_period_s=1.0, lockstep=True)
    rt = run_sim(n, 1000.0, sim_s, listeners, stats_period_s=1.0)
    # lockstep: from the clock's start (after every vehicle attached), as the simulator reports it
    ls_pps, rt_pps = ls["held_ratio"] / period_s, rt["ratio"] / period_s
    print(f"lockstep:  {ls_pps:8.1f} periods of {period_s:g} s per wall second (sim/wall {ls['held_ratio']:.1f}x), "
          f"CPU {ls['cpu_s']:.2f} s, answerer CPU {ls['listener_cpu_s']:.2f} s")
    print(f"real time: {rt_pps:8.1f} periods per wall second at --speedup 1000 (sim/wall {rt['ratio']:.1f}x), "
          f"CPU {rt['cpu_s']:.2f} s")
    print(f"lockstep / real-time max: {ls_pps / rt_pps:.2f}\n")
    return {"lockstep": ls, "realtime": rt}


if __name__ == "__main__":
    sys.exit(main())
