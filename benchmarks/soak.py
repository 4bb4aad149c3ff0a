"""Soak: N agents fly a long mission over the real stack; RSS of every process at start and end.

    python -m benchmarks soak [--agents 10] [--sim-minutes 60] [--speedup 2] [--no-ai]
                              [--out runs/soak] [--port-offset 500] [--zenoh-port 7947]
                              [--sample-every-s 5] [--no-groundstation]

Runs the mission launcher, ``python -m groundstation mission`` (the Zenoh seed, ``sim_vehicle --n
N``, N ``python -m onboard``, and the launcher itself, which is the recording ground station and
the operator's auto-RESUME after a failsafe), on its own ports, with a simulated battery sized
for the whole soak (the default 8000 mAh meets PX4's low-battery failsafe after ~25 min). Every process's resident set size
(VmRSS from /proc/<pid>/status; psutil when installed) is sampled every ``--sample-every-s``:
"start" is the first sample ``--warmup-s`` (60 s) after every vehicle is in OFFBOARD (the mission flying; at
OFFBOARD itself some agents are still loading), "end" the last
sample taken while the process was alive (the agents exit when their steps are done). Printed: one
row per process (RSS start, end, delta, peak, and the slope of a least-squares line through the
samples of the mission's second half, MiB per hour: warm-up growth is not a leak, a steady slope
is) and whether every run folder was written (each agent's summary.json with all its steps and
exit 0, maps.npz; the team folder and report). Written to ``--out``: ``rss.csv`` (every sample)
and ``rss.png`` (RSS over mission time per process).
A SIGINT or SIGTERM to this tool stops the mission early (the launcher writes every folder).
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
    pid: int
    samples: list[tuple[float, int]] = field(default_factory=list)
    """(wall s since start, RSS KiB)"""

    def sample(self, t: float) -> None:
        r = rss_kib(self.pid)
        if r is not None:
            self.samples.append((t, r))


def _children(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc/<pid>/task/*/children)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except (OSError, ValueError):
            pass
    return out


def _name(pid: int) -> str | None:
    """A short name for one of the launcher's processes, from its command line."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return None
    if "-m" not in argv:
        return None
    mod = argv[argv.index("-m") + 1] if argv.index("-m") + 1 < len(argv) else ""
    if mod == "onboard" and "--sysid" in argv:
        return f"agent{argv[argv.index('--sysid') + 1]}"
    return {"sim_vehicle": "sim_vehicle", "comms": "zenoh seed"}.get(mod)


def _all_offboard(control_port: int, n: int) -> bool:
    from sim_vehicle.control import control_request
    try:
        st = control_request(control_port, {"op": "status"}, timeout_s=1.0)
    except (TimeoutError, OSError):
        return False
    vs = st.get("vehicles", [])
    return len(vs) == n and all(v.get("mode") == "OFFBOARD" for v in vs)


def run(args) -> int:
    from groundstation.launch.config import MissionPorts

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    steps = int(round(args.sim_minutes * 60.0 / 0.2))
    nominal_s = steps * 0.2 / args.speedup
    bound_s = 4.0 * nominal_s + 300.0
    # a battery for the whole soak: 16 A hover (SIM_BAT_HOVER_A) for the mission + 10 min, with the
    # 15 % low-battery threshold never reached (the default 8000 mAh meets it after ~25 min)
    battery_mah = max(8000.0, 16000.0 * (args.sim_minutes + 10.0) / 60.0 / 0.8)
    argv = [sys.executable, "-m", "groundstation", "mission", "--n", str(args.agents), "--battery-mah", f"{battery_mah:.0f}",
            "--realtime", "--speedup", str(args.speedup),     # a real-time soak (lockstep is the default)
            "--steps", str(steps), "--out", str(out), "--port-offset", str(args.port_offset),
            "--zenoh-port", str(args.zenoh_port), "--http-port", "0", "--timeout-s", str(bound_s)]
    if args.no_ai:
        argv.append("--no-ai")
    print(f"soak: {args.agents} agents, {args.sim_minutes:g} sim minutes ({steps} steps), speedup {args.speedup:g} "
          f"(nominal {nominal_s:.0f} s wall, bound {bound_s:.0f} s), {'d2oc' if args.no_ai else 'd2oc-ai'}, "
          f"out {out}\n  {' '.join(argv[1:])}", flush=True)
    t0 = time.monotonic()
    launcher = subprocess.Popen(argv, stdout=open(out / "launcher.log", "wb"), stderr=subprocess.STDOUT,
                                start_new_session=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    procs: dict[int, Proc] = {launcher.pid: Proc("launcher+GS", launcher.pid)}
    control = MissionPorts(args.port_offset).control
    start_t = None
    next_sample = next_print = 0.0
    def _stop(signum, _frame):   # also when started in the background, where SIGINT is ignored
        raise KeyboardInterrupt
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    try:
        while launcher.poll() is None:
            now = time.monotonic() - t0
            for c in _children(launcher.pid):
                if c not in procs and (nm := _name(c)):
                    procs[c] = Proc(nm, c)
            if start_t is None and _all_offboard(control, args.agents):
                start_t = next_sample = now
                print(f"all {args.agents} vehicles in OFFBOARD after {now:.0f} s wall: start sample", flush=True)
            if now >= next_sample:
                for p in procs.values():
                    p.sample(now)
                next_sample = now + args.sample_every_s
            if start_t is not None and now >= next_print:
                alive = sum(1 for p in procs.values() if p.name.startswith("agent") and rss_kib(p.pid) is not None)
                rss = sum(p.samples[-1][1] for p in procs.values() if p.samples) / 1024
                print(f"  t = {now:.0f} s wall, {alive} agents up, total RSS {rss:.0f} MiB", flush=True)
                next_print = now + 60.0
            if now > bound_s + 120:
                print("launcher past its own bound: stopping it", flush=True)
                launcher.send_signal(signal.SIGINT)
            time.sleep(0.5)
    except KeyboardInterrupt:       # stop early: the launcher ends the mission and writes the folders
        print("interrupted: stopping the mission", flush=True)
        launcher.send_signal(signal.SIGINT)
    finally:
        try:
            launcher.wait(120)
        except subprocess.TimeoutExpired:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait(5)
    wall_s = time.monotonic() - t0
    order = sorted(procs.values(), key=lambda p: (not p.name.startswith("launcher"), not p.name.startswith("zenoh"),
                                                  not p.name.startswith("sim"), len(p.name), p.name))
    _write_samples(order, start_t, out)
    return _print_table(order, start_t, out, steps, args, wall_s, launcher.returncode)


def slope_mib_h(samples: list[tuple[float, int]]) -> float | None:
    """Least-squares slope (MiB per hour) of RSS over the second half of ``samples`` ((s, KiB))."""
    if len(samples) < 4:
        return None
    t0, t1 = samples[0][0], samples[-1][0]
    half = [(t, r) for t, r in samples if t >= 0.5 * (t0 + t1)]
    if len(half) < 2 or half[-1][0] <= half[0][0]:
        return None
    import numpy as np
    t = np.array([x[0] for x in half]) / 3600.0
    r = np.array([x[1] for x in half]) / 1024.0
    return float(np.polyfit(t, r, 1)[0])


def _write_samples(procs, start_t, out: Path) -> None:
    """rss.csv (process, wall s, mission s, RSS MiB) and rss.png."""
    with open(out / "rss.csv", "w") as f:
        f.write("process,wall_s,mission_s,rss_mib\n")
        for p in procs:
            for t, r in p.samples:
                ms = "" if start_t is None else f"{t - start_t:.1f}"
                f.write(f"{p.name},{t:.1f},{ms},{r / 1024:.1f}\n")
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("matplotlib not installed: no rss.png")
        return
    fig, ax = plt.subplots(figsize=(8, 4.5))
    t_ref = start_t or 0.0
    for p in procs:
        if p.samples:
            ax.plot([(t - t_ref) / 60.0 for t, _ in p.samples], [r / 1024 for _, r in p.samples],
                    label=p.name, lw=1)
    ax.set_xlabel("mission time (min, wall)")
    ax.set_ylabel("RSS (MiB)")
    ax.set_title("soak: resident set size per process")
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(out / "rss.png", dpi=110)
    plt.close(fig)


def _print_table(procs, start_t, out: Path, steps: int, args, wall_s: float, rc: int) -> int:
    print(f"\n{'process':>14} {'RSS start MiB':>13} {'RSS end MiB':>11} {'delta MiB':>9} {'delta %':>7} "
          f"{'peak MiB':>8} {'span s':>7} {'2nd-half MiB/h':>14}")
    ok = start_t is not None
    for p in procs:
        s = [x for x in p.samples if start_t is not None and x[0] >= start_t + args.warmup_s]
        if not s:
            print(f"{p.name:>14}  no samples in mission")
            ok = False
            continue
        a, b = s[0], s[-1]
        d = (b[1] - a[1]) / 1024
        sl = slope_mib_h(s)
        print(f"{p.name:>14} {a[1] / 1024:13.1f} {b[1] / 1024:11.1f} {d:+9.1f} {100 * d * 1024 / a[1]:+7.1f} "
              f"{max(r for _, r in s) / 1024:8.1f} {b[0] - a[0]:7.0f} {'-' if sl is None else f'{sl:+.1f}':>14}")
    folders = []
    for i in range(1, args.agents + 1):
        sp = out / "agents" / f"agent{i}" / "summary.json"
        try:
            sj = json.loads(sp.read_text())
            done, code = sj.get("steps_done"), (sj.get("exit") or {}).get("code")
        except (OSError, ValueError):
            done = code = None
        good = done == steps and code == 0 and (sp.parent / "maps.npz").is_file()
        folders.append((f"agent{i}", good, done, code))
    team_ok = (out / "summary.json").is_file() and (out / "report.md").is_file()
    resumes = 0
    if (out / "summary.json").is_file():
        ev = json.loads((out / "summary.json").read_text()).get("events", [])
        resumes = sum(1 for e in ev if "auto-resume" in str(e.get("text", "")))
    bad = [f"{n} (steps {d}, exit {c})" for n, g, d, c in folders if not g]
    print(f"\nrun folders: {sum(g for _, g, _, _ in folders)}/{len(folders)} agent folders complete "
          f"(summary.json with {steps} steps and exit 0, maps.npz){'; incomplete: ' + ', '.join(bad) if bad else ''}; "
          f"team folder + report: {'yes' if team_ok else 'NO'}; launcher exit {rc}; auto-resumes {resumes}")
    held = None
    if (out / "summary.json").is_file():
        held = json.loads((out / "summary.json").read_text()).get("timings", {}).get("speedup_held")
    print(f"wall time {wall_s:.0f} s for {steps * 0.2:.0f} s of sim time; speedup held over the mission "
          f"{held if held is None else round(held, 2)} (asked {args.speedup:g})")
    return 0 if ok and not bad and team_ok and rc == 0 else 1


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
    p.add_argument("--warmup-s", type=float, default=60.0,
                   help="the table's start sample: this many wall s after every vehicle is in OFFBOARD (default 60: "
                        "processes still loading at OFFBOARD are not counted as growth; rss.csv keeps every sample)")
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s")
    if not 1 <= args.agents <= 99:
        p.error(f"--agents must be in 1..99, got {args.agents}")
    if not args.sim_minutes > 0 or not args.sample_every_s > 0 or not args.warmup_s >= 0:
        p.error("--sim-minutes and --sample-every-s must be > 0, --warmup-s >= 0")
    return run(args)
