"""The team-map rule, once: ρ̂ = (1/N_a) Σ ρ̂_i as one weighted point set.

Every agent's map counts equally whatever its total mass (each is normalized first), so the team
map is the average of the agents' probability measures. The in-process harness, the ground
station's live scorer and final run folder, and the report all use this function.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["team_map"]

MapSet = Mapping[int, tuple[np.ndarray, np.ndarray]] | Sequence[tuple[np.ndarray, np.ndarray]]


def team_map(maps: MapSet) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 2), weights (N,) summing to 1) of the team map; ``maps`` is either
    ``{sysid: (points, weights)}`` or a list of ``(points, weights)``, one per agent."""
    items = list(maps.values()) if isinstance(maps, Mapping) else list(maps)
    if not items:
        raise ValueError("team_map: no agent maps")
    pts = np.vstack([m[0] for m in items])
    w = np.concatenate([np.asarray(m[1], float) / max(float(np.sum(m[1])), 1e-300) for m in items])
    total = float(w.sum())
    if not total > 0:
        raise ValueError("team_map: the agents' maps carry no mass")
    return pts, w / w.sum()
