"""Onboard agent loop time per D²OC step (MAVLink I/O + D²OC + MLPs + comms) at N_s = 300.

    python -m benchmarks agent [--agents 2] [--steps 300] [--comms memory|zenoh] [--no-ai]
                               [--autopilot px4|ardupilot] [--zenoh-port 17590]

The agents fly against the simulator's pure core in virtual time (no sockets between agent and
vehicle), but every MAVLink message is packed to bytes and parsed again exactly as the network
agent does (pymavlink, the project dialect). Timed per agent, per Δt of vehicle time: parsing of
every message the vehicle sent it, all ``Agent.tick`` calls (link and flight state machines,
the D²OC step with the estimator, the sample-set publish/take and the status publish over
the chosen transport) and packing of what it sends. The vehicle's own work is not counted.
Printed: median / p95 / max ms per step during the mission, the D²OC-step share, and the margin
against Δt (the speedup the loop keeps up with on this machine: Δt / median).
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from comms.netcheck import listen_port_arg


def _build(args):
    from comms import MemoryBus, MemoryTransport
    from comms.dialect import load_mavlink
    from onboard.agent import Agent
    from onboard.config import AgentConfig, default_prior_path
    from onboard.estimators import make_estimator
    from sim_vehicle.cli import build_parser, config_from_args
    from sim_vehicle.simcore import SimCore

    sargs = build_parser().parse_args(["--n", str(args.agents), "--autopilot", args.autopilot])
    scfg, field = config_from_args(sargs)
    core = SimCore(scfg.sim, field, list(scfg.vehicles))
    bus = MemoryBus()
    transports = []
    agents = []
    methods = []
    for i in range(args.agents):
        if args.comms == "zenoh":
            from comms import ZenohConfig, ZenohTransport
            port = args.zenoh_port + i
            connect = tuple(f"tcp/127.0.0.1:{args.zenoh_port + j}" for j in range(i))
            tr = ZenohTransport(ZenohConfig(listen_endpoints=(f"tcp/127.0.0.1:{port}",),
                                            connect_endpoints=connect), name=f"bench{i + 1}")
        else:
            tr = MemoryTransport(bus)
        transports.append(tr)
        cfg = AgentConfig(sysid=i + 1, connect_url="udpin://127.0.0.1:1", prior_path=default_prior_path(),
                          n_agents=args.agents, steps=args.steps, no_ai=args.no_ai)
        estimator, method = make_estimator(cfg.no_ai, None, 0, i + 1)
        if not cfg.no_ai and method != "d2oc-ai":
            # no MLP-MeanVar weights shipped yet: time MLP-AdaptiveStd alone (the online one)
            from onboard.mlp import AdaptiveStdConfig, AiEstimator
            estimator, method = AiEstimator([0, 7, i + 1], None, AdaptiveStdConfig(), meanvar=False), "d2oc-adaptive"
        methods.append(method)
        agents.append(Agent(cfg, estimator, method, tr))
    mavlink = load_mavlink()
    return core, agents, transports, methods, mavlink


def run(args) -> dict:
    core, agents, transports, methods, mavlink = _build(args)
    n = len(agents)
    venc = [mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=1) for i in range(n)]
    aenc = [mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=191) for i in range(n)]
    parsers = [mavlink.MAVLink(None) for _ in range(n)]
    vparser = mavlink.MAVLink(None)
    raw_in: list[list[bytes]] = [[] for _ in range(n)]
    per_step: list[list[float]] = [[] for _ in range(n)]
    acc = [0.0] * n
    last_k = [0] * n
    t_end = 3600.0
    while core.now_s < t_end and not all(a.flight.finished for a in agents):
        core.step()
        for i, out in core.take_outgoing():
            if out.link in (None, "api"):
                raw_in[i].append(out.msg.pack(venc[i]))
        now = core.now_s
        for i, ag in enumerate(agents):
            w0 = time.perf_counter()
            msgs = []
            for buf in raw_in[i]:
                msgs.extend(parsers[i].parse_buffer(buf) or [])
            raw_in[i] = []
            sent = [m.pack(aenc[i]) for m in ag.tick(now, msgs)]
            acc[i] += time.perf_counter() - w0
            for buf in sent:
                for m in vparser.parse_buffer(buf) or []:
                    core.vehicles[i].handle(m, "api", now)
            k = ag.mission.k
            if k != last_k[i]:
                if ag.flight.phase.value == "mission" and last_k[i] > 0:
                    per_step[i].append(acc[i])
                acc[i] = 0.0
                last_k[i] = k
            elif ag.flight.phase.value != "mission":
                acc[i] = 0.0
    for ag in agents:
        ag.close()
    for tr in transports:
        tr.close()
    loop = np.array([x for s in per_step for x in s]) * 1e3
    d2oc = np.array([x for a in agents for x in a.mission.step_wall_s[1:]]) * 1e3
    return {"methods": methods, "loop_ms": loop, "d2oc_ms": d2oc, "steps": [a.mission.k for a in agents],
            "n_samples": [a.mission.samples.n for a in agents], "vehicle_time_s": core.now_s}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks agent", description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=2, help="agents (and vehicles) in the run (default 2)")
    p.add_argument("--steps", type=int, default=300, help="mission steps per agent (default 300)")
    p.add_argument("--comms", choices=("memory", "zenoh"), default="memory",
                   help="transport of the exchange and status (default memory)")
    p.add_argument("--no-ai", action="store_true", help="EmpiricalEstimator instead of the MLPs")
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--zenoh-port", type=listen_port_arg, default=17590, help="first zenoh listen port (default 17590)")
    args = p.parse_args(argv)
    if args.agents < 1 or args.steps < 10:
        p.error("--agents >= 1 and --steps >= 10")
    t0 = time.perf_counter()
    r = run(args)
    loop, d2oc = r["loop_ms"], r["d2oc_ms"]
    dt_ms = 200.0
    med = float(np.median(loop))
    print(f"agent loop benchmark: {args.agents} agents x {args.steps} steps, method {','.join(sorted(set(r['methods'])))}, "
          f"comms {args.comms}, {args.autopilot}, N_s now {r['n_samples']}")
    print(f"  loop per step (MAVLink parse+pack, state machines, D2OC, estimator, comms): "
          f"median {med:.2f} ms, p95 {np.percentile(loop, 95):.2f} ms, max {loop.max():.2f} ms over {len(loop)} steps")
    print(f"  of which the D2OC step (core + estimator + exchange): median {np.median(d2oc):.2f} ms, "
          f"p95 {np.percentile(d2oc, 95):.2f} ms")
    print(f"  margin vs dt = {dt_ms:.0f} ms: {dt_ms - med:.1f} ms free; keeps up to speedup ~{dt_ms / med:.0f}x "
          f"(p95: {dt_ms / np.percentile(loop, 95):.0f}x); target median <= 5 ms: {'met' if med <= 5.0 else 'NOT met'}")
    print(f"  (wall {time.perf_counter() - t0:.1f} s for {r['vehicle_time_s']:.0f} s of vehicle time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
