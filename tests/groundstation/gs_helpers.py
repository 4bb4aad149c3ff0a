"""Fixtures: a live short simulated mission on loopback (sim_vehicle process, Zenoh seed, fake
agents, the monitor), every part bounded in time and cleaned up.

Ports (this package's ranges): MAVLink API out 44540+, API in 44580+, GCS 44550, GCS in 48570+,
sim control 44599; Zenoh 17600-17699; HTTP 18080-18099.
"""
from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fakeagent import FakeAgent  # noqa: E402
from polling import wait_for  # noqa: E402,F401 (re-exported)

API_OUT, API_IN, GCS_OUT, GCS_IN, CONTROL = 44540, 44580, 44550, 48570, 44599


@dataclass
class LiveMission:
    sim: subprocess.Popen
    monitor: object
    agents: list
    net: object
    seed: object
    n: int
    control_port: int
    out: Path


def start_sim(n: int, speedup: float, offset: int = 0) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle", "--n", str(n), "--speedup", str(speedup),
         "--api-out-base", str(API_OUT + offset), "--api-in-base", str(API_IN + offset),
         "--gcs-out", str(GCS_OUT + offset), "--gcs-in-base", str(GCS_IN + offset),
         "--control-port", str(CONTROL + offset), "--log-level", "WARNING"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def stop_proc(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


@pytest.fixture
def live_mission(tmp_path):
    """3 vehicles at 4x, fake agents over Zenoh, the monitor with the shipped ground truth."""
    from comms import ZenohConfig, ZenohTransport, open_seed
    from groundstation.gcs_link import GcsLinkConfig
    from groundstation.monitor import Monitor, MonitorConfig
    from groundstation.scoring import ScorerConfig
    from groundstation.web import WebConfig
    from sim_vehicle.world import default_scenario_path, load_scenario, prior_path_for

    n, zport = 3, 17601
    fp = str(default_scenario_path())
    sc = load_scenario(fp)
    sim = start_sim(n, 4.0)
    seed = net = mon = None
    agents: list = []
    try:
        seed = open_seed(f"tcp/127.0.0.1:{zport}")
        mon = Monitor(MonitorConfig(
            out_dir=tmp_path / "run", gcs=GcsLinkConfig(port=GCS_OUT, gcs_in_base=GCS_IN),
            web=WebConfig(port=18081), zenoh_connect=(f"tcp/127.0.0.1:{zport}",), field_path=fp,
            prior_path=str(prior_path_for(fp)), scorer=ScorerConfig(eval_every_s=5.0), lockstep=False)).start()
        net = ZenohTransport(ZenohConfig(connect_endpoints=(f"tcp/127.0.0.1:{zport}",)), name="fake")
        agents = [FakeAgent(i + 1, API_OUT + i, API_IN + i, net, net.config.keys, sc.prior, sc.field).start()
                  for i in range(n)]
        yield LiveMission(sim, mon, agents, net, seed, n, CONTROL, tmp_path / "run")
    finally:
        for a in agents:
            a.close()
        stop_proc(sim)
        if mon is not None:
            mon.close_links()
        if net is not None:
            net.close()
        if seed is not None:
            seed.close()


