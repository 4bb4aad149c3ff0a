"""Small scenarios shared by the mission tests (importable as ``scenarios``: pytest puts tests/ on
the path)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def plume_the_prior_misses(tmp_path: Path, name: str = "ls") -> Path:
    """A compact plume at (70, 70) that the prior misses (its mass sits south-east, at (100, 45));
    two vehicles start 12 m apart at (45, 45), (57, 45): in range of each other at the start, and
    a short mission finds the plume (the scenario of tests/onboard/test_e2e.py)."""
    from sim_vehicle.world import Scenario, generate_gmm_field, make_prior, save_scenario
    field = generate_gmm_field([[70, 70]], [np.eye(2) * 144], [1.0])
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.normal([100, 45], 8, (225, 2)), rng.uniform(0, 200, (75, 2))])
    prior = make_prior(np.clip(pts, 0, 200), np.full(300, 1 / 300), field)
    path = tmp_path / f"{name}.npz"   # its prior: <name>_prior.npz beside it
    save_scenario(path, Scenario(name, field, prior, np.array([[45.0, 45.0], [57.0, 45.0]])))
    return path
