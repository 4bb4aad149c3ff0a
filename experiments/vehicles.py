"""The networked stack in one process and one thread: the in-process reference of a lockstep mission.

``python -m experiments vehicles`` (``run_vehicles``) flies what ``groundstation mission`` flies,
built from the launcher's own command lines (``groundstation.launch.argv``: the simulator's and
every agent's flags parsed by their own CLIs), in lockstep, without sockets and threads:

- the simulator's pure core (``sim_vehicle.simcore.SimCore``) is stepped period by period
  (``step_period``); its end-of-period markers end each vehicle's batch, as on UDP;
- the real ``onboard.agent.Agent`` objects (d2oc-ai with the shipped MLP weights by default, the
  launcher's prior and scenario) take every batch through their lockstep gate
  (``onboard.lockstep.MarkerGate``) and tick on vehicle time: all sense and share, then all act
  (``begin_tick`` / ``end_tick``), which is what the networked exchange wait gives;
- every MAVLink message is packed to bytes and decoded again (the float32 rounding of the wire);
  the agents' sets go over ``comms.MemoryBus`` with the same codec and gate as over Zenoh;
- what the agents answer is handled by the vehicles at the period end (``SimCore.handle_inbox``),
  as the lockstep simulator does.

It writes what the networked mission writes: the agents' own run folders (``agents/agent<i>``) and
the team folder (``maps.npz`` joined from them, as ``groundstation.mission`` joins them; W2 against
the truth on the final grid). A networked lockstep mission with the same flags is meant to give the
same maps bit for bit (docs/ONBOARD.md, "Lockstep").
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from comms import MemoryBus, MemoryTransport
from comms.argtypes import DEFAULT_ESTIMATOR
from comms.dialect import load_mavlink
from comms.mavlink import MavDecoder
from onboard.lockstep import answer_message

__all__ = ["VehiclesConfig", "VehiclesResult", "Vehicles", "run_vehicles", "main"]

log = logging.getLogger(__name__)
mavlink = load_mavlink()


@dataclass(frozen=True)
class VehiclesConfig:
    """One in-memory lockstep mission (the ``groundstation mission`` flags it mirrors)."""

    n: int = 5
    """Vehicles and agents."""
    steps: int = 3000
    """D²OC steps M."""
    seed: int = 0
    """Seed of the simulator's noise streams and of every agent."""
    field_path: str | None = None
    """Ground-truth field .npz (default: the shipped landfill scenario)."""
    prior_path: str | None = None
    """Prior .npz (default: <field>_prior.npz)."""
    ai: bool = True
    """d2oc-ai (the MLPs) or d2oc (``--no-ai``)."""
    estimator: str = DEFAULT_ESTIMATOR
    """The agents' map: kernel (the default: d2oc-ai-kernel; d2oc-kernel without ``ai``), or samples
    (the paper's: d2oc-ai; d2oc without ``ai``)."""
    comm_loss: float = 0.0
    """Emulated loss on the agents' received sets (lockstep: drawn per sender and vehicle time)."""
    dt_s: float = 0.2
    """Δt = the lockstep period (s)."""
    takeoff_alt_m: float = 10.0
    """Mission altitude (m)."""
    max_vehicle_s: float = 0.0
    """Bound on vehicle time (0 = steps x dt + 600 s): the run ends there even if an agent has not."""
    sim_extra: tuple[str, ...] = ()
    """More ``python -m sim_vehicle`` flags (e.g. ``--gps-noise-m 1``), appended to the launcher's."""
    agent_extra: tuple[str, ...] = ()
    """More ``python -m onboard`` flags, appended to the launcher's."""

    def __post_init__(self) -> None:
        if self.n < 1 or self.steps < 1:
            raise ValueError(f"n and steps must be >= 1, got {self.n}, {self.steps}")
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"dt_s must be > 0, got {self.dt_s}")
        if not 0.0 <= self.comm_loss < 1.0:
            raise ValueError(f"comm_loss must be in [0, 1), got {self.comm_loss}")
        if not (math.isfinite(self.max_vehicle_s) and self.max_vehicle_s >= 0):
            raise ValueError(f"max_vehicle_s must be >= 0, got {self.max_vehicle_s}")

    @property
    def vehicle_bound_s(self) -> float:
        return self.max_vehicle_s or self.steps * self.dt_s + 600.0


@dataclass
class VehiclesResult:
    out_dir: Path | None
    maps: dict[int, tuple[np.ndarray, np.ndarray]]
    exits: dict[int, tuple[int, str]]
    """sysid -> (exit code, reason) as the agent process would have exited."""
    vehicle_time_s: float
    wall_s: float
    periods: int
    w2_map_final: float | None = None
    w2_prior: float | None = None
    w2_agents_final: dict = field(default_factory=dict)


def launcher_config(cfg: VehiclesConfig):
    """The ``groundstation mission`` configuration these flags stand for."""
    from groundstation.launch.config import MissionConfig
    return MissionConfig(n=cfg.n, steps=cfg.steps, seed=cfg.seed, field_path=cfg.field_path,
                         prior_path=cfg.prior_path, ai=cfg.ai, estimator=cfg.estimator,
                         comm_loss=cfg.comm_loss,
                         dt_s=cfg.dt_s, takeoff_alt_m=cfg.takeoff_alt_m)


def mission_inputs(cfg: VehiclesConfig) -> tuple[str, str]:
    """(field path, prior path) resolved as the launcher resolves them."""
    from sim_vehicle.world import default_scenario_path, prior_path_for
    field_path = str(Path(cfg.field_path).resolve()) if cfg.field_path else str(default_scenario_path())
    prior_path = str(Path(cfg.prior_path).resolve()) if cfg.prior_path else str(prior_path_for(field_path))
    for label, p in (("field", field_path), ("prior", prior_path)):
        if not Path(p).is_file():
            raise FileNotFoundError(f"{label} {p}: no such file")
    return field_path, prior_path


class Vehicles:
    """The simulator core and N agents of one lockstep mission, in memory."""

    def __init__(self, cfg: VehiclesConfig, out_dir: Path | None = None):
        from groundstation.launch.argv import agent_argv, sim_argv
        from onboard.agent import Agent
        from onboard.cli import build_parser as agent_parser, config_from_args as agent_config
        from onboard.estimators import make_estimator
        from onboard.lockstep import MarkerGate
        from sim_vehicle.cli import build_parser as sim_parser, config_from_args as sim_config
        from sim_vehicle.simcore import SimCore

        self.cfg = cfg
        self.out_dir = None if out_dir is None else Path(out_dir)
        mc = launcher_config(cfg)
        self.field_path, self.prior_path = mission_inputs(cfg)
        sim_flags = sim_argv(sys.executable, mc, self.field_path, [])[3:] + list(cfg.sim_extra)
        scfg, self.field = sim_config(sim_parser().parse_args(sim_flags))
        self.core = SimCore(scfg.sim, self.field, list(scfg.vehicles))
        self.bus = MemoryBus()
        self.agents = []
        for i in range(1, cfg.n + 1):
            flags = agent_argv(sys.executable, mc, i, self.prior_path, self.out_dir or Path("."), [], [])[3:]
            acfg = agent_config(agent_parser().parse_args(flags + list(cfg.agent_extra)))
            acfg = dataclasses.replace(acfg, lockstep=True,
                                       out_dir=None if self.out_dir is None else acfg.out_dir)
            est, method = make_estimator(acfg.no_ai, acfg.mlp_weights, acfg.seed, acfg.sysid, acfg.estimator)
            self.agents.append(Agent(acfg, est, method, MemoryTransport(self.bus)))
        self.method = self.agents[0].method
        self.period_s = self.agents[0].cfg.lockstep_period_ms / 1000.0
        self.gates = [MarkerGate(a.cfg.sysid, a.cfg.lockstep_period_ms) for a in self.agents]
        for a, g in zip(self.agents, self.gates):
            a.lockstep_gate = g
        self._venc = [mavlink.MAVLink(None, srcSystem=v.sysid, srcComponent=1) for v in self.core.vehicles]
        self._aenc = [mavlink.MAVLink(None, srcSystem=a.cfg.sysid, srcComponent=191) for a in self.agents]
        self._to_agent = [MavDecoder(mavlink) for _ in self.agents]
        self._to_vehicle = [MavDecoder(mavlink) for _ in self.agents]
        self.periods = 0
        self.exits: dict[int, tuple[int, str]] = {}

    # ------------------------------------------------------------------ one period
    def _deliver(self) -> list[list]:
        """The vehicles' outgoing API-link messages as bytes and back, cut into ticks per agent."""
        batches: list[list] = [[] for _ in self.agents]
        for i, out in self.core.take_outgoing():
            if out.link in (None, "api") and i < len(self.agents):
                batches[i].extend(self._to_agent[i].decode(out.msg.pack(self._venc[i])))
        return [self.gates[i].push(b)[0] for i, b in enumerate(batches)]

    def _tick_all(self) -> None:
        ticks = self._deliver()
        live = [i for i, a in enumerate(self.agents) if a.cfg.sysid not in self.exits]
        for tk_round in range(max((len(ticks[i]) for i in live), default=0)):
            acting = [i for i in live if tk_round < len(ticks[i]) and self.agents[i].cfg.sysid not in self.exits]
            # a vehicle's messages are handled after every agent has acted, as the lockstep
            # simulator handles its inboxes once every attached vehicle has answered
            for i in acting:      # all sense and share ...
                tk = ticks[i][tk_round]
                self.agents[i].begin_tick(tk.t_s, tk.msgs)
            for i in acting:      # ... then all act, send, answer
                tk = ticks[i][tk_round]
                out = self.agents[i].end_tick(0.0) + [answer_message(tk.ms)]
                items = []
                for m in out:
                    items += [("api", d) for d in self._to_vehicle[i].decode(m.pack(self._aenc[i]))]
                self.core.handle_inbox(i, items)
                a = self.agents[i]
                if a.flight.finished:
                    self.exits[a.cfg.sysid] = a.outcome()
                    a.exit_reason = self.exits[a.cfg.sysid][1]

    def run(self) -> VehiclesResult:
        t0 = time.perf_counter()
        core = self.core
        core.queue_markers()       # T = 0
        self._tick_all()
        bound = self.cfg.vehicle_bound_s
        while len(self.exits) < len(self.agents) and core.now_s < bound - 1e-9:
            core.step_period(self.period_s)
            self.periods += 1
            self._tick_all()
        for a in self.agents:
            s = a.cfg.sysid
            if s not in self.exits:
                a.exit_reason = f"stopped: vehicle-time bound {bound:.0f} s in {a.flight.phase.value}"
                self.exits[s] = (1, a.exit_reason)
            a.save(self.exits[s][0])
            a.close()
        maps = {a.cfg.sysid: a.mission.map() for a in self.agents}
        res = VehiclesResult(self.out_dir, maps, dict(self.exits), core.now_s, time.perf_counter() - t0,
                             self.periods)
        if self.out_dir is not None:
            self._write_team(res)
        return res

    # ------------------------------------------------------------------ the team folder
    def _write_team(self, res: VehiclesResult) -> None:
        """The team folder as ``groundstation.mission`` joins it: the agents' own maps.npz."""
        from runfolder import RunSummary, read_run, team_map, write_run
        from sim_vehicle.world import load_scenario
        from sim_vehicle.world.metrics import grid_measure, lloyd_floor, w2
        agent_maps, traj, agents_info = {}, {}, {}
        for a in self.agents:
            s = a.cfg.sysid
            r = read_run(self.out_dir / "agents" / f"agent{s}")
            if s in r.maps and len(r.maps[s][0]):
                agent_maps[s] = r.maps[s]
            traj[s] = r.trajectories.get(s, np.zeros((0, 2)))
            agents_info[f"agent{s}"] = {"run_folder": str(self.out_dir / "agents" / f"agent{s}"),
                                        "exit_code": self.exits[s][0], "exit": r.summary.exit,
                                        "steps_done": r.summary.steps_done, "merges": len(r.summary.merges)}
        res.maps = agent_maps
        sc = load_scenario(self.field_path, self.prior_path)
        final_cell_m = 2.0
        truth2 = grid_measure(sc.field, final_cell_m)
        if agent_maps:
            res.w2_map_final = w2(*team_map(agent_maps), truth2)
            res.w2_agents_final = {f"agent{s}": w2(p, w, truth2) for s, (p, w) in agent_maps.items()}
        res.w2_prior = w2(sc.prior.points_m, sc.prior.weights, truth2)
        n_s = int(np.median([len(p) for p, _ in agent_maps.values()])) if agent_maps else 0
        summary = RunSummary(
            harness="in-process", method=self.method, seed=self.cfg.seed, scenario=Path(self.field_path).stem,
            field=self.field_path, prior=self.prior_path, n_agents=self.cfg.n,
            parameters={"vehicles": dataclasses.asdict(self.cfg),
                        "agent": {k: str(v) if isinstance(v, Path) else v
                                  for k, v in dataclasses.asdict(self.agents[0].cfg).items()}},
            w2_map_final=res.w2_map_final, w2_agents_final=res.w2_agents_final, w2_prior=res.w2_prior,
            w2_floor=lloyd_floor(sc.field, n_s, final_cell_m).w2_m if n_s else None,
            timings={"wall_s": res.wall_s, "sim_time_s": res.vehicle_time_s, "periods": res.periods},
            extras={"agents": agents_info},
            note="experiments.vehicles: SimCore + onboard Agents in lockstep in one process "
                 "(MAVLink packed and decoded, exchange over MemoryBus)")
        write_run(self.out_dir, summary, agent_maps, traj)


def run_vehicles(cfg: VehiclesConfig, out_dir: str | Path | None = None) -> VehiclesResult:
    """Fly one in-memory lockstep mission; write its run folders under ``out_dir`` when given."""
    return Vehicles(cfg, None if out_dir is None else Path(out_dir)).run()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments vehicles",
                                description="The networked mission (groundstation mission's simulator and agents) "
                                            "in one process, in lockstep: SimCore vehicles, onboard Agents, MAVLink "
                                            "packed and decoded, the exchange over an in-memory bus. The in-process "
                                            "reference a networked lockstep mission matches bit for bit.")
    from comms.argtypes import DEFAULT_ESTIMATOR, ESTIMATORS, nonneg_int, pos_int, prob
    p.add_argument("--n", type=pos_int, default=5, help="vehicles and agents (default 5)")
    p.add_argument("--steps", type=pos_int, default=3000, help="D2OC steps (default 3000 = 600 s)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the simulator and the agents (default 0)")
    p.add_argument("--field", default=None, help="ground-truth field .npz (default: the shipped landfill scenario)")
    p.add_argument("--prior", default=None, help="prior .npz (default: <field>_prior.npz)")
    p.add_argument("--no-ai", action="store_true", help="fly d2oc without the MLPs")
    p.add_argument("--estimator", choices=ESTIMATORS, default=DEFAULT_ESTIMATOR,
                   help="the agents' map: kernel (default: d2oc-ai-kernel; d2oc-kernel with --no-ai) or samples "
                        "(the paper's: d2oc-ai; d2oc with --no-ai)")
    p.add_argument("--comm-loss", type=prob, default=0.0, help="emulated loss on received sets (default 0)")
    p.add_argument("--out", default="runs/vehicles", help="run folder to write (default runs/vehicles)")
    return p


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    cfg = VehiclesConfig(n=a.n, steps=a.steps, seed=a.seed, field_path=a.field, prior_path=a.prior,
                         ai=not a.no_ai, estimator=a.estimator, comm_loss=a.comm_loss)
    logging.getLogger("onboard").setLevel(logging.WARNING)
    logging.getLogger("sim_vehicle").setLevel(logging.WARNING)
    r = run_vehicles(cfg, a.out)
    print(json.dumps({"out": str(r.out_dir), "w2_map_final": r.w2_map_final, "w2_prior": r.w2_prior,
                      "vehicle_time_s": round(r.vehicle_time_s, 1), "wall_s": round(r.wall_s, 1),
                      "exits": {str(k): v[0] for k, v in r.exits.items()}}, indent=1))
    return 0 if all(c == 0 for c, _ in r.exits.values()) else 1
