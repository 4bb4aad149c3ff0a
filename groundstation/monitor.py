"""The live monitor: GCS link + Zenoh ingest + recorder + scorer + dashboard, one object.

``Monitor(cfg).start()`` opens everything; ``command(action, sysid)`` sends an operator command
(MAVLink COMMAND_LONG to the vehicles and ``OperatorCommandMsg`` to the agents);
``finish(extra)`` closes the links and writes the team run folder (DESIGN §7) and the report.
In a kernel mission the state also fuses the agents' kernel statistics into the team's kernel map
(``groundstation.kernel_map``) on the prior of ``prior_path``, the one the agents fly with.
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from comms import DecodeLimits
from runfolder import RunSummary, team_map, write_report, write_run

from .errors import CommandError, GroundStationError
from .gcs_link import ACTIONS, GcsLink, GcsLinkConfig
from .kernel_map import KernelMapConfig, KernelTeamMap
from .recorder import TlogWriter, ZenohLogWriter, next_segment_path
from .scoring import Scorer, ScorerConfig
from .state import StateConfig, SwarmState
from .web import WebConfig, WebServer
from .zenoh_link import ZenohIngest, ZenohMonitor

__all__ = ["MonitorConfig", "Monitor", "TLOG_NAME", "ZLOG_NAME", "AGENT_ONLY_ACTIONS"]

log = logging.getLogger(__name__)
TLOG_NAME = "mavlink.tlog"
ZLOG_NAME = "zenoh.log"
AGENT_ONLY_ACTIONS = ("resume",)


@dataclass(frozen=True)
class MonitorConfig:
    """Root configuration of one ``python -m groundstation`` process."""

    out_dir: Path = Path("runs/groundstation")
    """Run folder: recordings (mavlink.tlog, zenoh.log), team run folder files, report."""
    gcs: GcsLinkConfig = GcsLinkConfig()
    """MAVLink GCS link."""
    web: WebConfig = WebConfig()
    """Dashboard server."""
    state: StateConfig = StateConfig()
    """Stale threshold, trail length, r_c."""
    scorer: ScorerConfig = ScorerConfig()
    """W2 evaluation (only with a known ground truth)."""
    zenoh_connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    """Zenoh seed(s) / router(s) to connect to; empty = no Zenoh ingest."""
    zenoh_listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    """Zenoh listen endpoints."""
    swarm: str = "sim"
    """Swarm name (key prefix d2oc/<swarm>/)."""
    extent_m: tuple[float, float, float, float] = (0.0, 200.0, 0.0, 200.0)
    """Mission area xmin, xmax, ymin, ymax (m)."""
    field_path: str | None = None
    """Ground-truth field .npz (simulation): enables the GT map layer and W2 scoring."""
    prior_path: str | None = None
    """Prior .npz (report panel a, the prior W2 level, and the prior of the fused kernel map: give
    the agents' ``--prior``); None: the kernel map blends with a uniform prior."""
    kernel_map: KernelMapConfig = KernelMapConfig()
    """How the team's kernel map is formed from the kernel statistics heard (kernel missions)."""
    title: str = "D2OC swarm"
    """Shown in the page header."""
    lockstep: bool | None = None
    """The simulator's clock, for the dashboard: True lockstep, False real time, None not known
    (a monitor attached to someone else's swarm)."""
    zenoh_enabled: bool = True
    """Open a Zenoh session (off for MAVLink-only monitoring)."""
    signing_key: bytes | None = field(default=None, repr=False)
    """32-byte MAVLink 2 signing key: commands are signed, unsigned vehicle frames dropped (docs/SECURITY.md)."""
    zenoh_security: object = None
    """comms.security.FieldSecurity: Zenoh field profile (mTLS + CN access control); None = off."""


def _block_verifier(cfg: MonitorConfig):
    """Field mode: the roster's verifier of kernel-block signatures, from the directory of the
    ground station's certificates (``comms.security.blocksign``); None otherwise."""
    sec = cfg.zenoh_security
    if sec is None or not cfg.zenoh_enabled:
        return None
    from comms.security.blocksign import BlockSigning
    from comms.security import SecurityError
    try:
        return BlockSigning.from_key_dir(Path(sec.root_ca_path).parent, cfg.swarm, "gcs", sec.agent_sysids).verify
    except SecurityError as exc:
        raise GroundStationError(f"field profile: {exc}") from exc


@dataclass
class _Parts:
    gcs: GcsLink | None = None
    zmon: ZenohMonitor | None = None
    net: object = None
    scorer: Scorer | None = None
    web: WebServer | None = None
    tlog: TlogWriter | None = None
    zlog: ZenohLogWriter | None = None
    extra: dict = field(default_factory=dict)


class Monitor:
    def __init__(self, cfg: MonitorConfig) -> None:
        self.cfg = cfg
        self.out = Path(cfg.out_dir)
        self.field = None
        self.prior = None
        if cfg.field_path:
            from sim_vehicle.world import load_field
            self.field = load_field(cfg.field_path)
        if cfg.prior_path:
            from sim_vehicle.world import load_prior
            self.prior = load_prior(cfg.prior_path)
        kernel = KernelTeamMap(cfg.extent_m, cfg.kernel_map,
                               *((self.prior.points_m, self.prior.weights) if self.prior is not None else (None, None)),
                               verify=_block_verifier(cfg))
        self.state = SwarmState(cfg.state, cfg.extent_m, kernel)
        self.state.lockstep = cfg.lockstep
        self.p = _Parts()
        self.started_wall_s = 0.0
        self._links_closed = False

    def start(self) -> "Monitor":
        """Open the recordings, the links, the scorer and the web server. If one fails, the ones
        already open are closed before the error goes on (an open Zenoh session's callback
        threads would keep the process alive after it)."""
        try:
            return self._start()
        except BaseException:
            self.close_links()
            raise

    def _start(self) -> "Monitor":
        self.out.mkdir(parents=True, exist_ok=True)
        self.started_wall_s = time.time()
        p = self.p
        p.tlog = TlogWriter(next_segment_path(self.out, TLOG_NAME))     # a restart: next segment
        p.zlog = ZenohLogWriter(next_segment_path(self.out, ZLOG_NAME))
        if p.tlog.path.name != TLOG_NAME:
            log.warning("run folder %s already has a recording: writing segments %s, %s",
                        self.out, p.tlog.path.name, p.zlog.path.name)
        signing = None
        if self.cfg.signing_key is not None:
            from comms.security import LinkSigning
            signing = LinkSigning(self.cfg.signing_key, "gcs")
        p.gcs = GcsLink(self.cfg.gcs, self.state, on_raw=p.tlog.write, signing=signing).start()
        if self.cfg.zenoh_enabled and self.cfg.zenoh_connect is not None:
            from comms import ZenohConfig, ZenohTransport
            zc = ZenohConfig(swarm=self.cfg.swarm, connect_endpoints=tuple(self.cfg.zenoh_connect),
                             listen_endpoints=tuple(self.cfg.zenoh_listen))
            if self.cfg.zenoh_security is not None:
                from comms.security import check_field_profile, field_config
                zc = field_config(zc, self.cfg.zenoh_security)
                check_field_profile(zc)
            p.net = ZenohTransport(zc, name="groundstation")
            ingest = ZenohIngest(self.state, zc.keys, DecodeLimits(extent_m=self.cfg.extent_m))
            p.zmon = ZenohMonitor(p.net, ingest, on_raw=lambda k, b, t: p.zlog.write(k, b, t),
                                  gcs_sysid=self.cfg.gcs.sysid)
        if self.field is not None:
            p.scorer = Scorer(self.state, self.field, self.cfg.scorer).start()
        p.web = WebServer(self.cfg.web, self.state, self.field, commander=self.command,
                          title=self.cfg.title).start()
        return self

    @property
    def url(self) -> str:
        return self.p.web.url if self.p.web else ""

    def command(self, action: str, sysid: int = 0) -> dict:
        """Operator command to every vehicle (0) or one: MAVLink to vehicles, Zenoh to agents."""
        if action not in ACTIONS + AGENT_ONLY_ACTIONS:
            raise CommandError(f"unknown action {action!r}; one of {', '.join(ACTIONS + AGENT_ONLY_ACTIONS)}")
        if action in AGENT_ONLY_ACTIONS:     # RESUME: the agent itself re-enters OFFBOARD
            if self.p.zmon is None:
                raise CommandError(f"{action} needs the Zenoh link to the agents")
            self.p.zmon.send_command(action, sysid)
            with self.state.lock:
                targets = sorted(self.state.agents) if sysid == 0 else [int(sysid)]
            self.state.alert(time.time(), "info", "operator",
                             f"{action.upper()} sent to {'all agents' if sysid == 0 else f'agent {sysid}'}")
            return {"action": action, "targets": targets}
        if self.p.zmon is not None:
            self.p.zmon.send_command(action, sysid)     # first: agents stop commanding
        targets = self.p.gcs.send_action(action, sysid) if self.p.gcs else []
        return {"action": action, "targets": targets}

    # ---------------------------------------------------------------- end
    def close_links(self) -> None:
        """Close the links, the scorer, the web server and the recordings (once; again is a no-op)."""
        if self._links_closed:
            return
        self._links_closed = True
        p = self.p
        for part in (p.scorer, p.web, p.zmon, p.gcs):
            if part is not None:
                try:
                    part.close()
                except Exception:
                    log.exception("closing %s failed", type(part).__name__)
        if p.net is not None:
            p.net.close()
        for w in (p.tlog, p.zlog):
            if w is not None:
                w.close()

    def finish(self, summary_extra: dict | None = None, agent_maps: dict | None = None,
               write_report: bool = True) -> Path:
        """Close everything and write the team run folder (+ report); returns the folder."""
        if self.p.scorer is not None:
            self.p.scorer.step(force=True)      # the final point of the W2 series
        self.close_links()
        return write_team_run(self.out, self.state, self.field, self.prior, self.cfg,
                              summary_extra or {}, agent_maps, write_report,
                              wall_s=time.time() - self.started_wall_s)


def write_team_run(out: Path, state: SwarmState, field, prior, cfg: MonitorConfig,
                   summary_extra: dict, agent_maps: dict | None, report: bool, wall_s: float) -> Path:
    """The team run folder: maps from the agents' own final run folders when given (else the last
    sample sets heard), trajectories from MAVLink positions, W2 computed here against the GT."""
    maps = dict(sorted((agent_maps if agent_maps else state.maps()).items()))
    traj = state.trajectories()
    summary = {"method": summary_extra.pop("method", "d2oc"), "seed": summary_extra.pop("seed", None),
               "harness": "networked", "field": cfg.field_path, "prior": cfg.prior_path,
               "w2_map_final": None, "w2_coverage_final": None, "w2_agents_final": {},
               "w2_prior": None, "w2_floor": None,
               "series": {"t_s": list(state.series["t_s"]), "w2_map": list(state.series["w2_map"]),
                          "w2_coverage": list(state.series["w2_coverage"]),
                          "coverage_progress": list(state.series["coverage_progress"])},
               "timings": {"wall_s": wall_s, "sim_time_s": state.sim_time_s},
               "extras": {"mlp_loss": {f"agent{s}": a.mlp_loss for s, a in sorted(state.agents.items())
                                       if a.mlp_loss},
                          "w2_agents_series": {f"agent{s}": v for s, v in state.w2_agents.items()},
                          "commands": [{k: c[k] for k in ("action", "sysid", "sim_time_s", "ack")}
                                       for c in state.commands],
                          "counters": dict(state.counters),
                          "vehicles": {str(s): {"msgs": dict(v.counts), "final_mode": v.mode,
                                                "landed": v.landed_state, "armed": v.armed}
                                       for s, v in sorted(state.vehicles.items())}},
               "events": list(state.events)}
    for k, v in summary_extra.items():
        if k in ("timings", "extras") and isinstance(v, dict):
            summary[k].update(v)
        elif k == "events":
            summary["events"] = list(v) + summary["events"]
        else:
            summary[k] = v
    summary["events"].sort(key=lambda e: (e.get("sim_time_s") is not None, e.get("sim_time_s") or 0.0)
                           if isinstance(e, dict) else (False, 0.0))
    t0 = summary.get("mission_start_sim_s")
    if t0 is not None:      # time axis: mission time (0 = first vehicle in OFFBOARD), as in-process
        _shift_times(summary, float(t0))
    truth2 = None
    if field is not None:
        from sim_vehicle.world.metrics import grid_measure, lloyd_floor, w2
        truth2 = grid_measure(field, cfg.scorer.final_cell_m)
        if prior is not None:
            summary["w2_prior"] = w2(prior.points_m, prior.weights, truth2)
    if truth2 is not None and maps:
        summary["w2_map_final"] = w2(*team_map(maps), truth2)
        summary["w2_agents_final"] = {f"agent{s}": w2(p, w, truth2) for s, (p, w) in maps.items()}
        cov = state.coverage_points()
        if len(cov):
            summary["w2_coverage_final"] = w2(cov, np.ones(len(cov)), truth2)
        n_s = int(np.median([len(p) for p, _ in maps.values()]))
        summary["w2_floor"] = lloyd_floor(field, n_s, cfg.scorer.final_cell_m).w2_m
    km = state.kernel_map(fresh=True)
    if km is not None:      # a kernel mission: what the ground station's own fusion showed at the end
        summary["extras"]["groundstation_kernel_map"] = {
            **state.kernel.summary(), "map_t_s": km.t_s,
            "w2_final": None if truth2 is None else w2(km.points_m, km.weights, truth2)}
    d = write_run(out, RunSummary(**summary), maps, traj)
    if report:
        write_report(d, field, prior)
    (d / "monitor_state.json").write_text(json.dumps(
        {"counters": state.counters, "events": state.events}, default=str))
    return d


def _shift_times(summary: dict, t0: float) -> None:
    ser = summary["series"]
    keep = [i for i, t in enumerate(ser["t_s"]) if t - t0 >= -1e-6]
    for k in list(ser):
        ser[k] = [ser[k][i] for i in keep] if k != "t_s" else [round(ser[k][i] - t0, 2) for i in keep]
    agents = summary["extras"].get("w2_agents_series", {})
    for k, pts in agents.items():
        agents[k] = [(round(t - t0, 2), v) for t, v in pts if t - t0 >= -1e-6]
    for ev in summary.get("events", []):
        if isinstance(ev, dict) and isinstance(ev.get("sim_time_s"), (int, float)):
            ev["sim_time_s"] = round(ev["sim_time_s"] - t0, 2)
    summary["time_base"] = f"mission time: vehicle time minus {t0:.2f} s (first vehicle in OFFBOARD)"
