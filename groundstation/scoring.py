"""W2 of the live team map against a known ground truth (simulation only).

Uses ``sim_vehicle.world.metrics`` (exact W2 with POT) - the one import of the simulator's code
that DESIGN §3 allows the ground station, to score against a known truth. ``Scorer`` runs in a
thread: every ``eval_every_s`` of sim time it scores the latest maps (team, per agent) and the
team's coverage so far, and appends to the state's series. The team map is ``runfolder.team_map``
of the agents' sample sets, the rule the in-process harness and the report use; in a kernel
mission (no sample sets, kernel statistics instead) it is the ground station's fused kernel map
(``SwarmState.kernel_map``, recomputed fresh for each score), and there is no per-agent map.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass

import numpy as np

from runfolder import team_map

from .state import SwarmState

__all__ = ["ScorerConfig", "Scorer", "score_now"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScorerConfig:
    """When and how finely the live map is scored."""

    eval_every_s: float = 30.0
    """Sim seconds between W2 evaluations (the in-process harness: 150 steps = 30 s)."""
    cell_m: float = 4.0
    """Ground-truth grid for the time series (m); the final figure uses ``final_cell_m``."""
    final_cell_m: float = 2.0
    """Ground-truth grid for the final figures (m)."""
    poll_s: float = 0.2
    """Wall seconds between checks of the sim clock."""


def score_now(state: SwarmState, truth) -> tuple[float | None, float | None, dict[int, float]]:
    """(team W2, coverage W2, per-agent W2) of the current state against a GridMeasure; the team
    map is the fused kernel map when kernel statistics were heard, else the sample sets' team map."""
    from sim_vehicle.world.metrics import w2
    maps = state.maps()
    km = state.kernel_map(fresh=True)
    if km is not None:
        w_team = w2(km.points_m, km.weights, truth)
    else:
        w_team = w2(*team_map(maps), truth) if maps else None
    per = {s: w2(p, w, truth) for s, (p, w) in maps.items()}
    cov = state.coverage_points()
    w_cov = w2(cov, np.ones(len(cov)), truth) if len(cov) else None
    return w_team, w_cov, per


class Scorer:
    def __init__(self, state: SwarmState, field, cfg: ScorerConfig = ScorerConfig()) -> None:
        from sim_vehicle.world.metrics import grid_measure
        self.state = state
        self.field = field
        self.cfg = cfg
        self.truth = grid_measure(field, cfg.cell_m)
        self.next_t_s = 0.0
        self.stop_evt = threading.Event()
        self.thread = threading.Thread(target=self._loop, name="scorer", daemon=True)

    def start(self) -> "Scorer":
        self.thread.start()
        return self

    def _loop(self) -> None:
        import ot  # noqa: F401  POT (and the torch it loads, seconds): now, while the vehicles take
        #            off, not at the first score, in the middle of a fast (lockstep) mission
        while not self.stop_evt.wait(self.cfg.poll_s):
            self.step()

    def step(self, force: bool = False) -> bool:
        """Score once if the sim clock passed the next evaluation time (or ``force``)."""
        t = self.state.sim_time_s
        if not force and t < self.next_t_s:
            return False
        if not self.state.maps() and not self.state.kernel.heard:
            return False
        try:
            w_team, w_cov, per = score_now(self.state, self.truth)
        except Exception:
            log.exception("W2 evaluation failed")
            return False
        self.state.add_w2(t, w_team, w_cov, per)
        while self.next_t_s <= t:
            self.next_t_s += self.cfg.eval_every_s
        return True

    def close(self) -> None:
        self.stop_evt.set()
        if self.thread.is_alive():
            self.thread.join(5.0)
