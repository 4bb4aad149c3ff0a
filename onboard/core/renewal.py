"""Dynamic sample generation and removal (the paper's birth–death renewal, §3.1).

From one footprint frame (reading positions in the agent's frame estimate and values):
1. every reading within ``assoc_radius_m`` of a sample updates that sample's running mean and
   variance (Welford); a prior sample's belief is replaced by its first measurement;
2. readings above the create threshold with no sample within ``assoc_radius_m`` give birth to new
   samples (strongest first, spaced at least ``assoc_radius_m`` apart);
3. samples inside the footprint with at least ``min_obs_for_death`` readings whose mean lies below
   the distance-dependent drop threshold τ(d) = τ_drop · (1 − ½ (d / r_s)²) die (the threshold is
   laxer toward the footprint's rim, where a real sensor's reading is least trustworthy);
4. every sample inside the footprint is marked visited (``last_visit_s``);
5. if births push the set past N_s·(1 + birth_buffer), it is thinned back to N_s by removing
   the less-observed sample of the closest pairs (``samples.thin_idx``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from . import cells as _cells
from .config import D2ocConfig
from .samples import SampleSet, concat, drop_to, thin_idx

__all__ = ["Readings", "RenewalStats", "renew"]


@dataclass(frozen=True)
class Readings:
    """One footprint frame in the agent's own frame estimate."""

    positions_m: np.ndarray
    """(K, 2) reading locations = own position estimate + sensor offsets (m)."""
    values: np.ndarray
    """(K,) readings in density per m² (as the sensor reports them)."""


@dataclass(frozen=True)
class RenewalStats:
    births: int = 0
    deaths: int = 0
    updates: int = 0
    thinned: int = 0

    @property
    def positions_changed(self) -> bool:
        return bool(self.births or self.deaths or self.thinned)


def renew(s: SampleSet, frame: Readings, agent_pos_m: np.ndarray, t_s: float, sysid: int,
          cfg: D2ocConfig) -> tuple[SampleSet, RenewalStats]:
    """Fold one frame into the sample set. Returns the new set (derived fields NOT refreshed)."""
    pts = np.asarray(frame.positions_m, float).reshape(-1, 2)
    vals = np.asarray(frame.values, float).ravel() / cfg.uniform_density
    ok = np.all(np.isfinite(pts), axis=1) & np.isfinite(vals)
    x0, x1, y0, y1 = cfg.domain_m
    ok &= (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
    pts, vals = pts[ok], vals[ok]
    agent = np.asarray(agent_pos_m, float)[:2]
    mu, var, n_obs = s.mu.copy(), s.var.copy(), s.n_obs.copy()
    n = s.n
    updates = 0
    born_mask = np.zeros(len(vals), bool)
    if len(vals):
        if n:
            d2 = ((pts[:, None, :] - s.pos_m[None, :, :]) ** 2).sum(-1)
            nearest = np.argmin(d2, axis=1)
            near_d2 = d2[np.arange(len(pts)), nearest]
            assoc = near_d2 <= cfg.assoc_radius_m ** 2
        else:
            nearest = np.zeros(len(pts), np.intp)
            assoc = np.zeros(len(pts), bool)
        # batch update of running mean / M2 (Chan et al.'s parallel combination): readings that
        # hit one sample are folded in together; a prior sample's belief is replaced
        m2 = np.where(n_obs > 1, var * (n_obs - 1), 0.0)
        ar = np.flatnonzero(assoc)
        if len(ar):
            j = nearest[ar]
            v = vals[ar]
            cnt = np.bincount(j, minlength=n).astype(float)
            hit = np.flatnonzero(cnt)
            sm = np.bincount(j, weights=v, minlength=n)
            bmean = sm[hit] / cnt[hit]
            dev = v - (sm / np.maximum(cnt, 1))[j]
            bm2 = np.bincount(j, weights=dev * dev, minlength=n)[hit]
            na = n_obs[hit].astype(float)
            nb = cnt[hit]
            nt = na + nb
            delta = bmean - mu[hit]
            mu[hit] = np.where(na > 0, mu[hit] + delta * nb / nt, bmean)
            m2[hit] = np.where(na > 0, m2[hit] + bm2 + delta * delta * na * nb / nt, bm2)
            n_obs[hit] = nt.astype(np.int64)
            updates = len(ar)
        noise_var = cfg.sensor_noise_rel ** 2
        var = np.where(n_obs > 1, m2 / np.maximum(n_obs - 1, 1), np.where(n_obs == 1, noise_var, var))
        # births: strongest unassociated readings above the create threshold, spaced apart
        cand = np.flatnonzero(~assoc & (vals > cfg.create_rel))
        cand = cand[np.argsort(-vals[cand])]
        accepted: list[int] = []
        for r in cand:
            if all(((pts[r] - pts[a]) ** 2).sum() > cfg.assoc_radius_m ** 2 for a in accepted):
                accepted.append(r)
        born_mask[accepted] = True
    # deaths inside the footprint
    d_agent = np.sqrt(((s.pos_m - agent) ** 2).sum(axis=1)) if n else np.zeros(0)
    inside = d_agent <= cfg.sense_radius_m
    tau = cfg.drop_rel * (1.0 - 0.5 * (d_agent / cfg.sense_radius_m) ** 2)
    die = inside & (n_obs >= max(cfg.min_obs_for_death, 1)) & (mu < tau)
    last_visit = np.where(inside, t_s, s.last_visit_s)
    new = replace(s, mu=mu, var=var, n_obs=n_obs, last_visit_s=last_visit)
    keep_idx = np.arange(n)
    if die.any():
        # a dead sample's consumed coverage is kept by its nearest survivor (team mass is conserved)
        new, keep_idx = _drop(new, ~die)
    nb = int(born_mask.sum())
    if nb:
        bp = pts[born_mask]
        a = cfg.n_agents
        born = SampleSet(pos_m=bp, mu=vals[born_mask], var=np.full(nb, cfg.sensor_noise_rel ** 2),
                         n_obs=np.ones(nb, np.int64), sigma_v=np.zeros(nb),
                         last_visit_s=np.full(nb, float(t_s)),
                         provenance=np.full(nb, int(sysid), np.int64), consumed=np.zeros((nb, a)),
                         area_m2=np.zeros(nb), map_w=np.zeros(nb), ledger=np.zeros(nb))
        new = concat([new, born])
    if s.cells is not None and (nb or die.any()):
        new = replace(new, cells=_cells.update_after_renewal(s.cells, keep_idx, n, new.pos_m, nb, cfg))
    thinned = 0
    cap = int(cfg.n_samples * (1.0 + cfg.birth_buffer))
    if new.n > cap:
        before = new.n
        cells = new.cells
        new, kept = thin_idx(new, cfg.n_samples)
        thinned = before - new.n
        if cells is not None:
            remap = np.full(before, -1, np.intp)
            remap[kept] = np.arange(len(kept))
            new = replace(new, cells=_cells.update(cells, remap, new.pos_m, np.zeros(0, np.intp), cfg))
    return new, RenewalStats(births=nb, deaths=int(die.sum()), updates=updates, thinned=thinned)


def _drop(s: SampleSet, keep: np.ndarray) -> tuple[SampleSet, np.ndarray]:
    """Remove samples (returns the survivors and their indices in ``s``)."""
    if keep.all():
        return s, np.arange(s.n)
    if not keep.any():
        # nothing survives: keep the single least-bad sample so the map stays a measure
        keep = keep.copy()
        keep[int(np.argmax(s.mu))] = True
    keep_idx = np.flatnonzero(keep)
    return drop_to(s, keep_idx), keep_idx
