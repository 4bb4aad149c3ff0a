"""Stage B: coverage-tracking update of the ledger (eq. priority r_j and eq. weight_update).

The paper writes the priority as r_j = d_ij / (1 + β (σ_j² + σ_v,j²)) drained in ascending order,
but states twice that uncertain and long-unvisited samples should *retain* their mass longer
("reduced removal priority"); with that formula they would be drained first. We follow the stated
intent: r_j = d_ij · (1 + β (σ_j² + σ_v,j²)), drained in ascending r_j, until exactly the agent's
budget α (or what remains) has been removed from the ledger (docs/ALGORITHM.md). The removed mass
is added to this agent's column of ``consumed`` so Σ ledger + Σ consumed stays 1 exactly.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .config import D2ocConfig
from .samples import SampleSet

__all__ = ["coverage_update"]


def coverage_update(s: SampleSet, agent_pos_m: np.ndarray, var: np.ndarray, sysid: int,
                    cfg: D2ocConfig, budget: float | None = None) -> tuple[SampleSet, float]:
    """Drain the budget from the ledger; returns (new set, mass actually removed)."""
    alpha = cfg.mass_budget if budget is None else budget
    if s.n == 0:
        return s, 0.0
    avail = np.flatnonzero(s.ledger > 0)
    if len(avail) == 0:
        return s, 0.0
    d = np.sqrt(((s.pos_m[avail] - np.asarray(agent_pos_m)[:2]) ** 2).sum(axis=1))
    r = d * (1.0 + cfg.beta * (var[avail] + s.sigma_v[avail] ** 2))
    l_av = s.ledger[avail]
    k = min(len(avail), 8)
    while True:
        top = np.argpartition(r, k - 1)[:k] if k < len(avail) else np.arange(len(avail))
        top = top[np.argsort(r[top], kind="stable")]
        cum = np.cumsum(l_av[top])
        if cum[-1] >= alpha or k >= len(avail):
            break
        k = min(len(avail), k * 4)
    take_amt = np.minimum(l_av[top], np.maximum(alpha - (cum - l_av[top]), 0.0))
    removed = float(take_amt.sum())
    idx = avail[top]
    ledger = s.ledger.copy()
    ledger[idx] -= take_amt
    ledger[idx] = np.maximum(ledger[idx], 0.0)
    consumed = s.consumed.copy()
    consumed[idx, sysid - 1] += take_amt
    return replace(s, ledger=ledger, consumed=consumed), removed
