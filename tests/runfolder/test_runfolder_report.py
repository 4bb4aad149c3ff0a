"""The report draws its PNGs and report.md from a small synthetic run folder, with W2 taken from
the summary (no truth needed to draw it)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from runfolder import RunSummary, w2_curves, write_report, write_run

PNG = b"\x89PNG\r\n\x1a\n"


def _synthetic(tmp_path):
    rng = np.random.default_rng(5)
    maps = {i: (rng.uniform(0, 100, (40, 2)), rng.random(40)) for i in (1, 2)}
    traj = {i: np.cumsum(rng.normal(0, 1, (60, 2)), axis=0) + 50 for i in (1, 2)}
    s = RunSummary(harness="networked", method="d2oc-ai", seed=7, w2_map_final=14.0, w2_coverage_final=25.0,
                   w2_prior=33.0, w2_floor=3.5, w2_agents_final={"agent1": 15.0, "agent2": 16.0},
                   series={"t_s": [0.0, 30.0, 60.0], "w2_map": [33.0, 20.0, 14.0],
                           "w2_coverage": [50.0, 30.0, 25.0]},
                   timings={"wall_s": 12.0, "speedup_held": None},
                   extras={"mlp_loss": {"agent1": [[10, 1.0], [20, 0.4]]},
                           "w2_agents_series": {"agent1": [[0, 34.0], [60, 15.0]]},
                           "agents": {"agent1": {"exit_code": 0, "steps_done": 300, "merges": 4}}},
                   faults={"kill_agent 2": "at mission time 40 s"},
                   events=[{"sim_time_s": 40.0, "level": "warning", "source": "launcher",
                            "text": "fault: agent 2 killed (SIGKILL)"},
                           {"sim_time_s": 41.0, "level": "info", "source": "vehicle 1", "text": "hold"},
                           {"sim_time_s": 42.0, "level": "info", "source": "vehicle 2", "text": "hold"}])
    return write_run(tmp_path / "run", s, maps, traj), s


def test_report_writes_its_figures_and_markdown(tmp_path):
    d, s = _synthetic(tmp_path)
    field = SimpleNamespace(density=np.outer(np.hanning(20), np.hanning(20)), extent=(0.0, 100.0, 0.0, 100.0))
    prior = SimpleNamespace(points_m=np.random.default_rng(1).uniform(0, 100, (30, 2)), weights=np.full(30, 1 / 30))
    rp = write_report(d, field, prior)
    for name in ("panels.png", "w2.png", "mlp_loss.png"):
        png = (d / "figures" / name).read_bytes()
        assert png[:8] == PNG and len(png) > 10_000, name
    md = rp.read_text()
    assert md.startswith("# Mission report: d2oc-ai · seed 7 · 2 agents")
    assert "| team-map W2 (final, 2 m grid) | 14.00 m |" in md and "| W2 / floor | 4.00 |" in md
    assert "| speedup_held | None |" in md and "| agent1 | 0 | 300 | 4 |" in md
    assert "- kill_agent 2: at mission time 40 s" in md
    assert "agent 2: [launcher] fault: agent killed (SIGKILL) (warning)" in md
    assert "vehicles 1, 2: hold" in md        # one text from two vehicles, grouped
    assert "![w2](figures/w2.png)" in md and "![mlp_loss](figures/mlp_loss.png)" in md


def test_report_without_truth_prior_or_losses_still_draws(tmp_path):
    rng = np.random.default_rng(2)
    d = write_run(tmp_path / "r", RunSummary(harness="in-process"), {1: (rng.random((5, 2)), np.ones(5))},
                  {1: rng.random((4, 2))})
    md = write_report(d).read_text()
    assert (d / "figures" / "panels.png").read_bytes()[:8] == PNG
    assert (d / "figures" / "w2.png").read_bytes()[:8] == PNG
    assert not (d / "figures" / "mlp_loss.png").exists() and "mlp_loss" not in md
    assert "| team-map W2 (final, 2 m grid) | n/a |" in md and "seed ?" in md


def test_w2_curves_are_the_summary_series():
    s = RunSummary(harness="in-process", series={"t_s": [0, 1], "w2_map": [3.0, 2.0]},
                   extras={"w2_agents_series": {"agent3": [[0, 5.0], [1, 4.0]], "agent4": []}})
    c = w2_curves(s)
    assert c == {"team map": ([0, 1], [3.0, 2.0]), "agent3": ([0.0, 1.0], [5.0, 4.0])}
