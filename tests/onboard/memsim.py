"""Two sides in memory: the agent (``onboard.agent.Agent``) against the simulator's pure core
(``sim_vehicle.simcore.SimCore``) in virtual time, every message packed and parsed as on the wire."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from comms import MemoryBus, MemoryTransport
from comms.dialect import load_mavlink
from onboard.agent import Agent
from onboard.config import AgentConfig
from onboard.core import EmpiricalEstimator
from sim_vehicle.cli import build_parser, config_from_args
from sim_vehicle.simcore import SimCore

mavlink = load_mavlink()
PRIOR = Path(__file__).resolve().parents[2] / "sim_vehicle" / "world" / "data" / "landfill_prior.npz"


class MemWorld:
    """N vehicles of one SimCore and N agents, stepped together in virtual time."""

    def __init__(self, n: int = 1, autopilot: str = "px4", agent_kw: dict | None = None,
                 sim_args: tuple[str, ...] = (), transport: bool = True,
                 vehicle_kw: list[dict] | None = None, agent_kws: list[dict] | None = None):
        """``vehicle_kw[i]`` / ``agent_kws[i]``: fields replaced in vehicle i's VehicleConfig /
        added to agent i's AgentConfig (e.g. its EKF origin, its mission frame)."""
        args = build_parser().parse_args(["--n", str(n), "--autopilot", autopilot, *sim_args])
        scfg, field = config_from_args(args)
        vcfgs = [replace(vc, **(vehicle_kw[i] if vehicle_kw else {})) for i, vc in enumerate(scfg.vehicles)]
        self._make_core = lambda: SimCore(scfg.sim, field, vcfgs)
        self.core = self._make_core()
        self.wall_offset_s = 0.0
        """The agents' wall clock minus the simulator's time (grows when the simulator restarts)."""
        self.field = field
        self.bus = MemoryBus()
        self.agents: list[Agent] = []
        self.link_down = [False] * n
        kw = dict(n_agents=max(n, 2), steps=50, prior_path=PRIOR, estimator="samples")
        kw.update(agent_kw or {})
        for i in range(n):
            cfg = AgentConfig(sysid=i + 1, connect_url="udpin://127.0.0.1:1", **kw,
                              **(agent_kws[i] if agent_kws else {}))
            tr = MemoryTransport(self.bus) if transport else None
            self.agents.append(Agent(cfg, EmpiricalEstimator(), "d2oc", tr))
        self._venc = [mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=1) for i in range(n)]
        self._aenc = [mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=191) for i in range(n)]
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.inbox: list[list] = [[] for _ in range(n)]
        self.sent_by_agent: list[list] = [[] for _ in range(n)]
        self.drop_types: set[str] = set()
        """Agent -> vehicle message types the link loses (a vehicle that never gets them)."""

    def _wire(self, msg, enc):
        return self._parser.parse_buffer(msg.pack(enc)) or []

    def step(self) -> None:
        core = self.core
        core.step()
        for i, out in core.take_outgoing():
            if out.link in (None, "api") and not self.link_down[i]:
                self.inbox[i].extend(self._wire(out.msg, self._venc[i]))
        now = core.now_s + self.wall_offset_s
        for i, ag in enumerate(self.agents):
            msgs, self.inbox[i] = self.inbox[i], []
            for m in ag.tick(now, msgs):
                self.sent_by_agent[i].append((now, m))
                if self.link_down[i] or m.get_type() in self.drop_types:
                    continue
                for parsed in self._wire(m, self._aenc[i]):
                    core.vehicles[i].handle(parsed, "api", core.now_s)

    def restart_simulator(self) -> None:
        """The simulator crashed and came back: fresh vehicles on the ground, disarmed, their
        clocks from 0; the agents' wall clock runs on."""
        self.wall_offset_s += self.core.now_s
        self.core = self._make_core()
        self.inbox = [[] for _ in self.agents]

    def run_until(self, cond, max_s: float) -> bool:
        end = self.core.now_s + max_s       # simulator time
        while self.core.now_s < end:
            self.step()
            if cond():
                return True
        return False

    def vehicle(self, i: int = 0):
        return self.core.vehicles[i]
