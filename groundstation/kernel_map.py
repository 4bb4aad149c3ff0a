"""The team's kernel map at the ground station (missions flown with ``--estimator kernel``).

A kernel agent publishes no sample set: every exchange step it sends one ``comms.KernelStatsMsg``
on ``agent/<sysid>/kernel``, its own block of kernel statistics plus relayed blocks of other
origins. :class:`KernelTeamMap` joins every block heard, from any sender, into two per-origin
CRDT states, the coarse layer and the fine layer (``onboard.core.fusion.join``: per origin the
newest version, whatever path it came by; an older or repeated block changes nothing), converting
each block as the agent does (``onboard.kernel_policy``). From them it computes the team's map
with the agents' own function: the blocks summed per layer (``onboard.core.kernel_report.sum_blocks``),
``kernel_report.report_cells`` on the mission's prior with the agents' ``KernelConfig``, and the
weighted Lloyd of the drive (``kernel_drive.lloyd``) to N_s points, as the agents report theirs.

This map is the fusion of everything the ground station heard, so it can differ from any single
agent's map: the ground station has no range gate (an agent joins only what reached it in
range, and relays), it reads every origin as quantized on the wire (an agent its own statistics
exactly), it blends with the plain prior (a ``d2oc-ai-kernel`` agent flying MLP-MeanVar blends
with MeanVar's values on unread cells; the ground station has no MLP), and its Lloyd starts from
the prior's points every time (the agents' drive points are not on the wire), so the map is a
function of the blocks heard alone and a replay of the recording gives the same map.

Recomputing costs tens of milliseconds (sums, estimate, fine layer, ``lloyd_iters`` Lloyd
iterations), so :meth:`KernelTeamMap.map` recomputes only when a block changed the state and, unless
asked for a fresh map (the scorer), at most every ``recompute_every_s`` of the swarm's time (the
newest kernel message's). Thread-safe; no I/O, no clock.
"""
from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np

from comms.schema import KernelStatsMsg
from onboard.core import D2ocConfig, from_prior
from onboard.core.fusion import Block, admit, join
from onboard.core.kernel import KernelConfig, fine_grid, grid_for, prior_density
from onboard.core.kernel_drive import lloyd
from onboard.core.kernel_report import report_cells, sum_blocks
from onboard.kernel_policy import block_from_msg   # the agent's own conversion

from .errors import ConfigError, KernelGridError

__all__ = ["KernelMapConfig", "KernelTeamMap", "TeamKernelMap"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class KernelMapConfig:
    """How the ground station forms the team's kernel map from the blocks it hears."""

    estimator: KernelConfig = KernelConfig()
    """The agents' estimator settings: ``onboard --estimator kernel`` flies ``KernelConfig()``."""
    lloyd_iters: int = 40
    """Weighted Lloyd iterations from the prior's points to the map's N_s points (an agent warm-starts
    from its drive points and makes ``KernelExchangeConfig.map_lloyd_iters`` = 10)."""
    recompute_every_s: float = 5.0
    """Swarm seconds (the newest kernel message's vehicle time) between two recomputations for the
    dashboard; a fresh map (the scorer's) is recomputed whenever a block changed the state."""

    def __post_init__(self) -> None:
        if not isinstance(self.estimator, KernelConfig):
            raise ConfigError(f"kernel map estimator must be a KernelConfig, got {type(self.estimator).__name__}")
        if isinstance(self.lloyd_iters, bool) or not isinstance(self.lloyd_iters, int) or self.lloyd_iters < 0:
            raise ConfigError(f"kernel map lloyd_iters must be an integer >= 0, got {self.lloyd_iters!r}")
        if not (isinstance(self.recompute_every_s, (int, float)) and math.isfinite(self.recompute_every_s)
                and self.recompute_every_s >= 0):
            raise ConfigError(f"kernel map recompute_every_s must be a finite number >= 0, got {self.recompute_every_s!r}")


@dataclass(frozen=True)
class TeamKernelMap:
    """One computation of the team's kernel map."""

    points_m: np.ndarray
    """(N_s, 2) the map's points (m)."""
    weights: np.ndarray
    """(N_s,) their weights, summing to 1."""
    t_s: float
    """Vehicle time of the newest kernel message heard when it was computed (s)."""
    version: int
    """The state version it was computed from (counts the changes to either layer)."""
    origins: tuple[int, ...]
    """The origins of the coarse blocks in it."""
    fine_origins: tuple[int, ...]
    """The origins of the fine-layer blocks in it."""


class KernelTeamMap:
    """The per-origin CRDT states of the kernel blocks heard and the team map they give."""

    def __init__(self, extent_m, cfg: KernelMapConfig = KernelMapConfig(),
                 prior_points_m: np.ndarray | None = None, prior_weights: np.ndarray | None = None,
                 verify: Callable[[int, int, Block], bool] | None = None) -> None:
        """``prior_points_m`` / ``prior_weights``: the mission's prior, the one the agents were given
        (``onboard --prior``); None: a uniform prior (a monitor that was not told the prior).
        ``verify`` (field mode: ``comms.security.blocksign.BlockSigning.verify``): a block that
        would change a state is joined only if ``verify(nx, ny, block)``; one that fails changes
        nothing and counts in ``unverified``. None: every block is taken as its origin's."""
        self.cfg = cfg
        self.verify = verify
        self.unverified = 0
        kcfg = cfg.estimator
        d2 = D2ocConfig(domain_m=tuple(float(v) for v in extent_m))
        self.grid = grid_for(d2.domain_m, kcfg.cell_m)
        self.fine_grid = fine_grid(self.grid) if kcfg.fine_cells else None
        if prior_points_m is not None:
            # as the agent: its sample set from the prior (``Mission``), then the prior's density
            s = from_prior(prior_points_m, prior_weights, d2)
            self.prior_rel = prior_density(s.pos_m, s.map_w, self.grid, kcfg, d2.uniform_density)
            self.start_points_m = s.pos_m.copy()
            self.prior_source = "mission prior"
        else:
            self.prior_rel = np.ones(self.grid.n_cells)
            idx = np.linspace(0, self.grid.n_cells - 1, d2.n_samples).round().astype(int)
            self.start_points_m = self.grid.centres[idx].copy()
            self.prior_source = "uniform (no prior given)"
        self.known: dict[int, Block] = {}
        self.known_fine: dict[int, Block] = {}
        self.version = 0
        self.newest_t_s = 0.0
        self.computes = 0
        self.compute_errors = 0
        self._lock = threading.Lock()
        self._compute = threading.Lock()
        self._cache: TeamKernelMap | None = None

    # ------------------------------------------------------------------ ingest
    def take(self, msg: KernelStatsMsg) -> int:
        """Join the blocks of one decoded message; returns how many origins' blocks it advanced
        (0: an older or repeated state, or in field mode one without its origin's valid signature:
        nothing changed). KernelGridError when the message's grid is not ours (nothing changes)."""
        g = self.grid
        if (int(msg.nx), int(msg.ny)) != (g.nx, g.ny):
            raise KernelGridError(f"kernel grid {msg.nx}x{msg.ny} from agent {msg.sender_sysid} is not the ground "
                                  f"station's {g.nx}x{g.ny} (area {list(g.domain_m)}, {self.cfg.estimator.cell_m:g} m cells)")
        coarse = [block_from_msg(b) for b in msg.blocks if not b.fine]
        fine = [block_from_msg(b) for b in msg.blocks if b.fine] if self.fine_grid is not None else []
        check = None if self.verify is None else (lambda b: self.verify(g.nx, g.ny, b))
        with self._lock:
            self.newest_t_s = max(self.newest_t_s, float(msg.sim_time_s))
            advanced = 0
            for name, blocks in (("known", coarse), ("known_fine", fine)):
                if not blocks:
                    continue
                cur = getattr(self, name)
                incoming, refused = admit(blocks, (cur,), check)
                self.unverified += refused
                if not incoming:
                    continue
                new = join(cur, incoming)
                moved = sum(1 for o in incoming if o not in cur or not new[o].same(cur[o]))
                if moved:
                    setattr(self, name, new)
                    advanced += moved
            if advanced:
                self.version += 1
            return advanced

    @property
    def heard(self) -> bool:
        """Whether any coarse block was heard (there is a map to compute)."""
        with self._lock:
            return bool(self.known)

    # ------------------------------------------------------------------ the map
    def compute(self, known: dict[int, Block], known_fine: dict[int, Block]) -> tuple[np.ndarray, np.ndarray]:
        """The map (points (N_s, 2) m, weights summing to 1) of the given states (pure). The origins
        are summed in ascending order, so the bits do not depend on the order the blocks came in."""
        st = sum_blocks([known[o] for o in sorted(known)], self.grid)
        fine = (sum_blocks([known_fine[o] for o in sorted(known_fine)], self.fine_grid)
                if self.fine_grid is not None else None)
        cells, mass = report_cells(st, fine, self.prior_rel, self.grid, self.cfg.estimator)
        return lloyd(self.start_points_m, cells, mass, self.cfg.lloyd_iters)

    def map(self, fresh: bool = False) -> TeamKernelMap | None:
        """The team's map (None before the first coarse block): recomputed when a block changed the
        state since the last computation and, unless ``fresh``, ``recompute_every_s`` of swarm time
        passed; else the last one. A failed computation is logged and counted, and the last map
        stays (never raises)."""
        with self._lock:
            if not self.known:
                return None
            cache = self._cache
            due = cache is None or (self.version != cache.version and (
                fresh or self.newest_t_s - cache.t_s >= self.cfg.recompute_every_s))
            if not due:
                return cache
            known, known_fine, version, t_s = self.known, self.known_fine, self.version, self.newest_t_s
        # one computation at a time, outside the state lock (ingest goes on meanwhile); a caller
        # that does not need a fresh map takes the last one instead of waiting
        wait = fresh or cache is None
        if not (self._compute.acquire(timeout=10.0) if wait else self._compute.acquire(blocking=False)):
            return cache
        try:
            with self._lock:
                if self._cache is not None and self._cache.version >= version:
                    return self._cache           # another caller computed it meanwhile
            try:
                pts, w = self.compute(known, known_fine)
            except Exception:
                with self._lock:
                    self.compute_errors += 1
                log.exception("ground station: the kernel map of state %d could not be computed", version)
                return cache
            out = TeamKernelMap(pts, w, t_s, version, tuple(sorted(known)), tuple(sorted(known_fine)))
            with self._lock:
                self.computes += 1
                if self._cache is None or self._cache.version < version:
                    self._cache = out
                return self._cache
        finally:
            self._compute.release()

    def summary(self) -> dict:
        """JSON-friendly counts for the snapshot (no map computed here)."""
        with self._lock:
            return {"origins": sorted(self.known), "fine_origins": sorted(self.known_fine),
                    "versions": {str(o): int(b.version) for o, b in sorted(self.known.items())},
                    "state_version": self.version, "t_s": round(self.newest_t_s, 2), "computes": self.computes,
                    "compute_errors": self.compute_errors, "prior": self.prior_source,
                    "unverified": self.unverified,
                    "grid": [self.grid.nx, self.grid.ny]}
