"""Shared parts of the baselines: the common map estimator, the airframe limiter, peer positions.

"Mapping from each method's own readings through the same map estimator": a baseline without a
mapper of its own keeps, per agent, the D²OC sample set started from the prior, folds every
footprint frame into it with ``onboard.core.renew`` (births, deaths, running statistics), derives
the map weights with ``onboard.core.derive`` and merges with peers (Stage C) over the same
range-gated in-memory exchange as ``experiments.policy.D2ocPolicy``. Only the motion differs.
"""
from __future__ import annotations

import time

import numpy as np

from comms import Keys, LossyTransport, MemoryBus, MemoryTransport
from onboard.core import D2ocConfig, Readings, SampleSet, derive, from_prior, limit_command, merge, renew
from onboard.wire import PeerExchange

__all__ = ["MapEstimator", "Limiter", "waypoint_velocity"]


class MapEstimator:
    """Per-agent D²OC sample sets driven by the agents' own frames, merged over the gated bus."""

    def __init__(self, cfg: D2ocConfig, prior_points_m: np.ndarray, prior_weights: np.ndarray,
                 start_positions_m: np.ndarray, seed: int, comm_loss: float = 0.0):
        self.cfg = cfg
        n = len(start_positions_m)
        base = from_prior(prior_points_m, prior_weights, cfg)
        self.samples: list[SampleSet] = [base] * n
        self._pos = np.array(start_positions_m, float)
        bus = MemoryBus()
        keys = Keys("sim")
        self.exchange: list[PeerExchange] = []
        for i in range(n):
            tr = MemoryTransport(bus)
            if comm_loss > 0:
                tr = LossyTransport(tr, comm_loss, np.random.default_rng([seed, 3, i]))
            self.exchange.append(PeerExchange(tr, i + 1, cfg, keys, self._own_pos(i)))
        self.counters = {"births": 0, "deaths": 0, "merges": 0, "peer_sets": 0}
        self.wall_s = 0.0

    def _own_pos(self, i: int):
        return lambda: self._pos[i]

    def update(self, k: int, t_s: float, pos_m: np.ndarray, frames: list[Readings | None]) -> None:
        """Renewal from this step's frames, then Stage C every ``merge_period_steps``."""
        t0 = time.perf_counter()
        cfg = self.cfg
        self._pos[:] = pos_m
        for i, fr in enumerate(frames):
            s = self.samples[i]
            changed = False
            if fr is not None and len(fr.values):
                s, st = renew(s, fr, pos_m[i], t_s, i + 1, cfg)
                self.counters["births"] += st.births
                self.counters["deaths"] += st.deaths
                changed = st.positions_changed
            self.samples[i] = derive(s, cfg, positions_changed=changed or len(s.area_m2) != s.n)
        if k % cfg.merge_period_steps == 0:
            for i, ex in enumerate(self.exchange):
                ex.publish(self.samples[i], t_s, pos_m[i])
            for i, ex in enumerate(self.exchange):
                peers = [p.samples for p in ex.take_fresh()]
                if peers:
                    self.samples[i] = merge(self.samples[i], peers, cfg)
                    self.counters["merges"] += 1
                    self.counters["peer_sets"] += len(peers)
        self.wall_s += time.perf_counter() - t0

    def maps(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(s.pos_m, s.map_w) for s in self.samples]

    def extras(self) -> dict:
        c = dict(self.counters)
        c["dropped_payloads"] = sum(e.inbox.drops.total for e in self.exchange)
        c["gated_out"] = sum(e.gate.gated_out for e in self.exchange)
        return {"counters": c}


class Limiter:
    """The airframe every method flies: ``onboard.core.limit_command`` per agent (speed, tilt ⇒
    acceleration, tilt rate ⇒ jerk), carrying each agent's last command and acceleration."""

    def __init__(self, cfg: D2ocConfig, n: int):
        self.cfg = cfg
        self.cmd = np.zeros((n, 2))
        self.acc = np.zeros((n, 2))

    def __call__(self, u: np.ndarray) -> np.ndarray:
        out = np.zeros_like(self.cmd)
        for i in range(len(out)):
            self.cmd[i], self.acc[i] = limit_command(np.asarray(u[i], float), self.cmd[i], self.acc[i], self.cfg)
            out[i] = self.cmd[i]
        return out


def waypoint_velocity(pos_m: np.ndarray, target_m: np.ndarray, speed_m_s: float,
                      slow_radius_m: float) -> np.ndarray:
    """Velocity toward a target at ``speed_m_s``, proportionally slower inside ``slow_radius_m``."""
    d = np.asarray(target_m, float) - np.asarray(pos_m, float)
    dist = float(np.hypot(*d))
    if dist < 1e-9:
        return np.zeros(2)
    return d / dist * speed_m_s * min(1.0, dist / max(slow_radius_m, 1e-9))
