"""The CSV replay adapter: rows released on vehicle time (or aligned at start), placed by the
position history or at their logged positions, bad rows counted; and an agent flying on it."""
from __future__ import annotations

import numpy as np
import pytest

from memsim import MemWorld
from onboard.errors import AgentConfigError
from onboard.sensors import ReplayAdapter, SensorConfig, SensorFeed
from sensor_world import run_agent, stream_requests

pytestmark = pytest.mark.timeout(120)


def _feed(path, **kw):
    cfg = SensorConfig(url=f"replay:{path}", **kw)
    return SensorFeed(ReplayAdapter(cfg, 1), cfg, 1)


def test_rows_are_released_on_vehicle_time_and_placed_on_the_history(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("# methane, ppm\nt_s,ppm\n10.0,2.0\n10.5,3.0\nbad,row\n11.0,4.0,9\n11.0,5.0\n10.9,6.0\n12.0,nan\n")
    feed = _feed(log, latency_s=0.5, background=1.0)
    for k in range(0, 31):  # the vehicle flies east at 2 m/s from x = 0 at t = 9
        t = 9.0 + 0.1 * k
        feed.observe_position(t, np.array([2.0 * (t - 9.0), 5.0, 10.0]))
    feed.poll(10.2)
    r = feed.take(np.zeros(3))
    assert r is not None and np.allclose(r.values, [1.0])
    assert np.allclose(r.positions_m, [[2.0 * (10.0 - 0.5 - 9.0), 5.0]])  # where it was at t - latency
    assert feed.take(np.zeros(3)) is None
    feed.poll(12.0)
    r = feed.take(np.zeros(3))
    assert np.allclose(r.values, [2.0, 4.0]) and np.allclose(r.positions_m[:, 0], [2.0, 3.0])
    assert feed.bad_lines == {"number": 1, "fields": 1, "time_not_increasing": 1, "not_finite": 1}


def test_logged_positions_are_kept_and_a_sensor_clock_log_is_aligned_at_start(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("t_s,x_m,y_m,value\n5000.0,10,20,1.5\n5001.0,11,21,2.5\n")
    feed = _feed(log, time_base="sensor")
    feed.poll(40.0)            # the first row comes out at the first vehicle time seen
    r = feed.take(np.zeros(3))
    assert np.allclose(r.positions_m, [[10, 20]]) and np.allclose(r.values, [1.5])
    feed.poll(40.9)
    assert feed.take(np.zeros(3)) is None
    feed.poll(41.0)
    assert np.allclose(feed.take(np.zeros(3)).positions_m, [[11, 21]])
    assert feed.adapter.finished


@pytest.mark.parametrize("text,needle", [("", "no header"), ("time,ppm\n1,2\n", "needs t_s and value"),
                                          ("t_s,ppm\nx,y\n", "no valid rows")])
def test_unusable_logs_are_one_line_config_errors(tmp_path, text, needle):
    log = tmp_path / "log.csv"
    log.write_text(text)
    with pytest.raises(AgentConfigError, match=needle):
        _feed(log)
    with pytest.raises(AgentConfigError, match="no such file"):
        SensorConfig(url=f"replay:{tmp_path / 'missing.csv'}")


def test_an_agent_flies_on_a_replayed_log(tmp_path):
    rng = np.random.default_rng(3)
    log = tmp_path / "log.csv"
    rows = ["t_s,x_m,y_m,ppm"] + [f"{1000 + 0.2 * i:.1f},{rng.uniform(20, 180):.2f},{rng.uniform(20, 180):.2f},"
                                  f"{rng.uniform(0, 5e-4):.6f}" for i in range(600)]
    log.write_text("\n".join(rows) + "\n")
    out = tmp_path / "run"
    w = MemWorld(n=1, transport=False, agent_kw=dict(
        steps=40, n_agents=1, out_dir=out, sensor=SensorConfig(url=f"replay:{log}", time_base="sensor")))
    code, _ = run_agent(w, max_s=200.0)
    a = w.agents[0]
    assert code == 0 and a.mission.k == 40
    assert stream_requests(w, 0, 44100) == []          # nothing asked of the vehicle for the sensor
    assert a.mission.counters["births"] > 0             # the replayed readings reached the map
    s = a.summary(code).sensor
    # one reading per replayed row (footprint frames, which the simulator streams by default, are
    # 16 readings each and not used); released up to the vehicle time at the end
    assert s["kind"] == "replay" and s["readings"] == s["frames"] >= 40
    assert s["frames"] == int((a.link.state.vehicle_time_s - a.sensor._t_first) / 0.2 + 1e-6) + 1
