"""Soak: N agents fly a long mission over the real stack; RSS of every process at start and end.

    python -m benchmarks soak [--agents 10] [--sim-minutes 60] [--speedup 2] [--no-ai]
                              [--out runs/soak] [--port-offset 500] [--zenoh-port 7947]
                              [--sample-every-s 5] [--no-groundstation]

Starts the processes a launched mission starts, with the launcher's own command lines
(``groundstation.launch.argv``): the Zenoh seed, ``sim_vehicle --n N``, N ``python -m onboard``
and a recording ground station (``python -m groundstation``). Every process's resident set size
(VmRSS from /proc/<pid>/status; psutil when installed) is sampled every ``--sample-every-s``:
"start" is the first sample once every vehicle is in OFFBOARD (the mission flying), "end" the last
sample taken while the process was alive (the agents exit when their steps are done). Printed: one
row per process (RSS start, end, delta, peak, exit code) and whether every run folder was written
(each agent's summary.json with all its steps, the ground station's team folder and report).
Not a test: it takes sim-minutes x 60 / speedup wall seconds and most of the machine.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from comms.netcheck import listen_port_arg, port_offset_arg

log = logging.getLogger("benchmarks.soak")


def rss_kib(pid: int) -> int | None:
    """Resident set size of ``pid`` in KiB (None if it is gone)."""
    try:
        import psutil
        try:
            return psutil.Process(pid).memory_info().rss // 1024
        except psutil.Error:
            return None
    except ImportError:
        pass
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    samples: list[tuple[float, int]] = field(default_factory=list)
    """(wall s since start, RSS KiB)"""

    def sample(self, t: float) -> None:
        if self.popen.poll() is None:
            r = rss_kib(self.popen.pid)
            if r is not None:
                self.samples.append((t, r))


def _all_offboard(control_port: int, n: int) -> bool:
    from sim_vehicle.control import control_request
    try:
        st = control_request(control_port, {"op": "status"}, timeout_s=1.0)
    except (TimeoutError, OSError):
        return False
    vs = st.get("vehicles", [])
    return len(vs) == n and all(v.get("mode") == "OFFBOARD" for v in vs)


def _start(name: str, argv: list[str], logs: Path) -> Proc:
    f = open(logs / f"{name}.log", "wb")
    return Proc(name, subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                                       env=dict(os.environ, PYTHONUNBUFFERED="1")))


def _stop(p: Proc, sig=signal.SIGTERM, wait_s: float = 20.0) -> None:
    if p.popen.poll() is None:
        p.popen.send_signal(sig)
        try:
            p.popen.wait(wait_s)
        except subprocess.TimeoutExpired:
            p.popen.kill()
            p.popen.wait(5)


def run(args) -> int:
    from groundstation.launch.argv import agent_argv, seed_argv, sim_argv
    from groundstation.launch.config import MissionConfig
    from sim_vehicle.world import default_scenario_path, prior_path_for

    out = Path(args.out).resolve()
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    steps = int(round(args.sim_minutes * 60.0 / 0.2))
    cfg = MissionConfig(out_dir=out, n=args.agents, speedup=args.speedup, steps=steps, ai=not args.no_ai,
                        port_offset=args.port_offset, zenoh_port=args.zenoh_port)
    fp = str(default_scenario_path())
    pp = str(prior_path_for(fp))
    py, ports = sys.executable, cfg.ports
    nominal_s = steps * 0.2 / args.speedup
    bound_s = 3.0 * nominal_s + 300.0
    print(f"soak: {args.agents} agents, {args.sim_minutes:g} sim minutes ({steps} steps), speedup {args.speedup:g} "
          f"(nominal {nominal_s:.0f} s wall, bound {bound_s:.0f} s), {'d2oc' if args.no_ai else 'd2oc-ai'}, "
          f"out {out}", flush=True)
    procs: list[Proc] = []
    t0 = time.monotonic()
    try:
        procs.append(_start("seed", seed_argv(py, cfg, []), logs))
        time.sleep(1.0)
        procs.append(_start("sim_vehicle", sim_argv(py, cfg, fp, []), logs))
        if not args.no_groundstation:
            procs.append(_start("groundstation", [
                py, "-m", "groundstation", "--mavlink-port", str(ports.gcs_out), "--gcs-in-base", str(ports.gcs_in),
                "--zenoh-connect", cfg.zenoh_endpoint, "--http-port", "0", "--out", str(out / "groundstation"),
                "--field", fp, "--prior", pp, "--log-level", "WARNING"], logs))
        agents = [_start(f"agent{i}", agent_argv(py, cfg, i, pp, out, [], []), logs)
                  for i in range(1, args.agents + 1)]
        procs += agents
        start_t = None
        next_sample = next_print = 0.0
        while True:
            now = time.monotonic() - t0
            if start_t is None and _all_offboard(ports.control, args.agents):
                start_t = now
                print(f"all {args.agents} vehicles in OFFBOARD after {now:.0f} s wall: start sample", flush=True)
                next_sample = now
            if now >= next_sample:
                for p in procs:
                    p.sample(now)
                next_sample = now + args.sample_every_s
            if start_t is not None and now >= next_print:
                alive = sum(a.popen.poll() is None for a in agents)
                rss = sum(p.samples[-1][1] for p in procs if p.samples) / 1024
                print(f"  t = {now:.0f} s wall, {alive} agents flying, total RSS {rss:.0f} MiB", flush=True)
                next_print = now + 60.0
            if all(a.popen.poll() is not None for a in agents):
                break
            if now > bound_s:
                print(f"wall bound {bound_s:.0f} s passed: stopping", flush=True)
                break
            time.sleep(0.5)
        mission_wall_s = time.monotonic() - t0 - (start_t or 0.0)
        for p in procs:
            if p.name == "groundstation":
                _stop(p, signal.SIGINT, 120.0)        # writes the team run folder and the report
        for p in reversed(procs):
            _stop(p)
    finally:
        for p in procs:
            if p.popen.poll() is None:
                p.popen.kill()
                p.popen.wait(5)
    return _print_table(procs, start_t, out, steps, args, mission_wall_s)


def _print_table(procs, start_t, out: Path, steps: int, args, mission_wall_s: float) -> int:
    print(f"\n{'process':>14} {'RSS start MiB':>13} {'RSS end MiB':>11} {'delta MiB':>9} {'delta %':>7} "
          f"{'peak MiB':>8} {'span s':>7} {'exit':>5}")
    ok = start_t is not None
    for p in procs:
        s = [x for x in p.samples if start_t is not None and x[0] >= start_t]
        if not s:
            print(f"{p.name:>14}  no samples in mission (exit {p.popen.returncode})")
            ok = False
            continue
        a, b = s[0], s[-1]
        d = (b[1] - a[1]) / 1024
        print(f"{p.name:>14} {a[1] / 1024:13.1f} {b[1] / 1024:11.1f} {d:+9.1f} {100 * d * 1024 / a[1]:+7.1f} "
              f"{max(r for _, r in s) / 1024:8.1f} {b[0] - a[0]:7.0f} {p.popen.returncode!s:>5}")
    folders = []
    for p in procs:
        if not p.name.startswith("agent"):
            continue
        sp = out / "agents" / p.name / "summary.json"
        try:
            done = json.loads(sp.read_text()).get("steps_done")
        except (OSError, ValueError):
            done = None
        good = done == steps and p.popen.returncode == 0 and (sp.parent / "maps.npz").is_file()
        folders.append((p.name, good, done))
    gs = out / "groundstation"
    gs_ok = args.no_groundstation or ((gs / "summary.json").is_file() and (gs / "report.md").is_file())
    bad = [f"{n} (steps {d})" for n, g, d in folders if not g]
    print(f"\nrun folders: {sum(g for _, g, _ in folders)}/{len(folders)} agent folders complete "
          f"(summary.json with {steps} steps, maps.npz, exit 0){'; missing/incomplete: ' + ', '.join(bad) if bad else ''}; "
          f"ground station team folder + report: {'yes' if gs_ok else 'NO'}")
    print(f"mission wall time (all OFFBOARD to the last agent's exit): {mission_wall_s:.0f} s for "
          f"{steps * 0.2:.0f} s of sim time: speedup held {steps * 0.2 / max(mission_wall_s, 1e-9):.2f} "
          f"(asked {args.speedup:g})")
    return 0 if ok and not bad and gs_ok else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks soak", description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=10, help="vehicles and agents (default 10)")
    p.add_argument("--sim-minutes", type=float, default=60.0, help="mission length in sim minutes (default 60)")
    p.add_argument("--speedup", type=float, default=2.0, help="sim time / wall time (default 2)")
    p.add_argument("--no-ai", action="store_true", help="fly D2OC without the MLPs")
    p.add_argument("--out", default="runs/soak")
    p.add_argument("--port-offset", type=port_offset_arg, default=500)
    p.add_argument("--zenoh-port", type=listen_port_arg, default=7947)
    p.add_argument("--sample-every-s", type=float, default=5.0, help="wall seconds between RSS samples")
    p.add_argument("--no-groundstation", action="store_true", help="no recording ground station")
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s")
    if not 1 <= args.agents <= 99:
        p.error(f"--agents must be in 1..99, got {args.agents}")
    if not args.sim_minutes > 0 or not args.sample_every_s > 0:
        p.error("--sim-minutes and --sample-every-s must be > 0")
    return run(args)
