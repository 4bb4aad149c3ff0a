"""experiments.vehicles: the networked stack (SimCore vehicles + onboard Agents, MAVLink packed and
decoded, the exchange over a MemoryBus) in one process in lockstep: deterministic, and it maps."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.vehicles import VehiclesConfig, run_vehicles
from scenarios import plume_the_prior_misses

pytestmark = pytest.mark.timeout(600)

STEPS = 120
MARGIN = 0.6
"""The team map must end below MARGIN x the prior's exact W2 (measured: 48.07 m -> 15.5 m at 150 steps)."""


def lockstep_scenario(tmp_path: Path) -> Path:
    return plume_the_prior_misses(tmp_path)


def test_config_is_validated():
    for bad in (dict(n=0), dict(steps=0), dict(dt_s=0.0), dict(comm_loss=1.0), dict(max_vehicle_s=-1.0)):
        with pytest.raises(ValueError):
            VehiclesConfig(**bad)


def test_in_memory_lockstep_mission_is_byte_identical_twice_and_improves_the_map(tmp_path):
    field = lockstep_scenario(tmp_path)
    cfg = VehiclesConfig(n=2, steps=STEPS, seed=0, field_path=str(field), estimator="samples")  # d2oc-ai, shipped weights
    a = run_vehicles(cfg, tmp_path / "a")
    b = run_vehicles(cfg, tmp_path / "b")
    for r in (a, b):
        assert r.exits == {1: (0, "done: disarmed"), 2: (0, "done: disarmed")}, r.exits
    # the same run folders, byte for byte: the team's maps.npz and each agent's
    assert (tmp_path / "a" / "maps.npz").read_bytes() == (tmp_path / "b" / "maps.npz").read_bytes()
    for s in (1, 2):
        rel = f"agents/agent{s}/maps.npz"
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes()
        rel = f"agents/agent{s}/trajectories.npz"
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes()
    assert a.w2_map_final == b.w2_map_final
    # a real mission: every step flown, the MLPs used, sets exchanged, the map far better than the prior
    summ = {s: json.loads((tmp_path / "a" / f"agents/agent{s}/summary.json").read_text()) for s in (1, 2)}
    for s, sm in summ.items():
        assert sm["method"] == "d2oc-ai" and sm["steps_done"] == STEPS and sm["exit"]["code"] == 0
        assert sm["parameters"]["agent"]["lockstep"] is True
        assert sm["counters"]["mission"]["step_errors"] == 0 and sm["mlp_loss"]
        assert sm["counters"]["lockstep"]["ticks"] > STEPS
    assert sum(len(sm["merges"]) for sm in summ.values()) > 0
    print(f"W2 prior {a.w2_prior:.2f} m -> team map {a.w2_map_final:.2f} m after {STEPS} steps")
    assert a.w2_map_final < MARGIN * a.w2_prior, (a.w2_map_final, a.w2_prior)
    team = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert team["harness"] == "in-process" and team["w2_map_final"] == a.w2_map_final
