"""Replay a recording (``mavlink.tlog`` + ``zenoh.log`` of a run folder) into the same dashboard.

Records of both logs are merged by timestamp and fed, at ``speed`` x the recorded pace, to a fresh
``SwarmState`` whose clock is the recording's clock, so heartbeat ages, stale flags, the W2 series
and the alert log come out as they were live. Commands are disabled in replay.

Every Zenoh record goes through the same ``ZenohIngest.handle`` as live, kernel statistics
included: given the prior the agents flew with (``ReplayConfig.prior_path``), the replayed state
fuses the same blocks into the same kernel map (a function of the blocks heard alone).
"""
from __future__ import annotations

import heapq
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from comms import DecodeLimits, Keys

from .errors import RecordingError
from .kernel_map import KernelMapConfig, KernelTeamMap
from .monitor import TLOG_NAME, ZLOG_NAME
from .recorder import read_tlog_segments, read_zenoh_segments, segment_paths
from .state import StateConfig, SwarmState
from .zenoh_link import ZenohIngest

__all__ = ["ReplayConfig", "Replayer", "merged_records"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayConfig:
    """How a recording is replayed."""

    run_dir: Path
    """Run folder holding mavlink.tlog and/or zenoh.log."""
    speed: float = 1.0
    """Replay this many times faster than recorded (wall time)."""
    swarm: str = "sim"
    """Swarm name the Zenoh keys were recorded under."""
    extent_m: tuple[float, float, float, float] = (0.0, 200.0, 0.0, 200.0)
    """Mission area (m)."""
    prior_path: str | None = None
    """The agents' prior .npz, for the fused kernel map of a kernel mission (None: a uniform prior)."""
    kernel_map: KernelMapConfig = KernelMapConfig()
    """How the kernel map is formed (as the live ground station did)."""
    keys_dir: str | None = None
    """Key directory of a field mission (``python -m comms keys init``): kernel blocks are joined
    only with a valid signature of their origin, as the live field-mode monitor joined them
    (``comms.security.blocksign``). None: every recorded block is taken as its origin's."""
    field_agents: str = "1-5"
    """The roster whose certificates verify the blocks (with ``keys_dir``)."""


def merged_records(run_dir: Path):
    """Yield ``(t_wall_s, kind, item)`` from both logs in time order (kind 'mav' or 'zenoh');
    every segment of each (a restarted ground station writes one more) is joined in."""
    has_tl, has_zl = bool(segment_paths(run_dir, TLOG_NAME)), bool(segment_paths(run_dir, ZLOG_NAME))
    if not has_tl and not has_zl:
        raise RecordingError(f"{run_dir}: no {TLOG_NAME} or {ZLOG_NAME} to replay")
    streams = []
    if has_tl:
        streams.append(((t, 0, "mav", m) for t, m in read_tlog_segments(run_dir, TLOG_NAME)))
    if has_zl:
        streams.append(((r.t_wall_s, 1, "zenoh", r) for r in read_zenoh_segments(run_dir, ZLOG_NAME)))
    for t, _, kind, item in heapq.merge(*streams, key=lambda r: (r[0], r[1])):
        yield t, kind, item


class ReplayClock:
    """Maps wall time to recording time: ``now()`` = t0_rec + speed * (wall - wall0)."""

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self.t0_rec: float | None = None
        self.wall0 = 0.0
        self.frozen: float | None = None

    def start(self, t0_rec: float) -> None:
        self.t0_rec, self.wall0 = t0_rec, time.monotonic()

    def now(self) -> float:
        if self.frozen is not None:
            return self.frozen
        if self.t0_rec is None:
            return 0.0
        return self.t0_rec + self.speed * (time.monotonic() - self.wall0)


class Replayer:
    def __init__(self, cfg: ReplayConfig, state_cfg: StateConfig = StateConfig()) -> None:
        if not cfg.speed > 0:
            raise RecordingError(f"replay speed must be > 0, got {cfg.speed}")
        self.cfg = cfg
        prior = ()
        if cfg.prior_path:
            from sim_vehicle.world import load_prior
            p = load_prior(cfg.prior_path)
            prior = (p.points_m, p.weights)
        verify = None
        if cfg.keys_dir is not None:
            from comms.security import SecurityError
            from comms.security.blocksign import BlockSigning
            try:
                verify = BlockSigning.from_key_dir(cfg.keys_dir, cfg.swarm, "gcs", cfg.field_agents).verify
            except SecurityError as exc:
                raise RecordingError(f"replay --keys-dir: {exc}") from exc
        self.state = SwarmState(state_cfg, cfg.extent_m, KernelTeamMap(cfg.extent_m, cfg.kernel_map,
                                                                       *(prior or (None, None)), verify=verify))
        self.clock = ReplayClock(cfg.speed)
        keys = Keys(cfg.swarm)
        self.ingest = ZenohIngest(self.state, keys, DecodeLimits(extent_m=cfg.extent_m))
        self.done = threading.Event()
        self.fed = {"mav": 0, "zenoh": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="replay", daemon=True)

    def start(self) -> "Replayer":
        self._thread.start()
        return self

    def feed(self, kind: str, item, t: float) -> None:
        self.fed[kind] += 1
        if kind == "mav":
            self.state.on_mavlink(item, t)
        else:
            self.ingest.handle(item.key, item.payload, t)

    def _run(self) -> None:
        try:
            for t, kind, item in merged_records(Path(self.cfg.run_dir)):
                if self._stop.is_set():
                    return
                if self.clock.t0_rec is None:
                    self.clock.start(t)
                while not self._stop.is_set():
                    ahead = t - self.clock.now()
                    if ahead <= 0:
                        break
                    time.sleep(min(ahead / self.cfg.speed, 0.05))
                self.feed(kind, item, t)
        except RecordingError:
            log.exception("replay failed")
        finally:
            self.clock.frozen = self.clock.now() if self.clock.t0_rec is not None else 0.0
            self.done.set()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(3.0)
