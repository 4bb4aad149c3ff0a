"""``onboard.core.kernel_report``: the reported kernel map from summed statistics, the one function
the agent and the ground station share. On short in-process missions it gives the agent's map to
the bit (both branches: the fine layer, and the wide prior without it), and it is the steps of
``kernel.py`` composed as documented; block sums and the empty map's fallback; numpy/scipy only."""
from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from experiments.fields import build_field
from experiments.harness import MissionConfig, run_mission
from onboard.core.fusion import block_stats, make_block
from onboard.core.kernel import (KernelConfig, KernelStats, empty_stats, estimate, fine_config, fine_parent,
                                 fine_region, fold, grid_for, refined_map, wide_prior)
from onboard.core.kernel_drive import lloyd
from onboard.core.kernel_report import report_cells, sum_blocks

pytestmark = pytest.mark.timeout(300)


def _reference(st, fine, prior, g, kcfg):
    """The reported map's steps written out from kernel.py's functions (the agent's map() before
    the extraction): wide prior, the reported estimate, the fine layer, the fallback."""
    if kcfg.wide_kernel_m > 0:
        prior = wide_prior(st, prior, g, kcfg)
    km = estimate(st, prior, kcfg, report=True)
    cells, mass = g.centres, km.mean
    if fine is not None:
        region = fine_region(st, km, kcfg)
        kmf = estimate(fine, km.mean[fine_parent(g)], fine_config(kcfg), report=True)
        cells, mass = refined_map(g, km, region, kmf.mean)
    if not mass.sum() > 0:
        mass = np.ones_like(mass)
    return cells, mass


def _fly_and_check(method: str, options: dict, steps: int, check_at: set[int], scenario) -> dict:
    """Fly a short mission; at the steps ``check_at`` check every agent's map against the pure
    function; returns what the checks saw (to assert the branches were really taken)."""
    seen = {"checks": 0, "refined": 0, "wide_moved": 0}

    def observer(k, frames, team):
        if k not in check_at:
            return
        for p in team.plan.policies:
            got_pts, got_w = p.map(None)
            st, _ = p.team_stats()
            prior = p._prior if p._blend_prior is None else p._blend_prior
            fine = p.fine_stats() if p._fine is not None else None
            cells, mass = report_cells(st, fine, prior, p._g, p.kcfg)
            ref_cells, ref_mass = _reference(st, fine, prior, p._g, p.kcfg)
            np.testing.assert_array_equal(cells, ref_cells)
            np.testing.assert_array_equal(mass, ref_mass)
            pts, w = lloyd(p._points, cells, mass, p.xcfg.map_lloyd_iters)
            np.testing.assert_array_equal(pts, got_pts)     # the agent's map, to the bit
            np.testing.assert_array_equal(w, got_w)
            seen["checks"] += 1
            seen["refined"] += int(len(cells) != p._g.n_cells)
            if p.kcfg.wide_kernel_m > 0:
                seen["wide_moved"] += int(not np.array_equal(wide_prior(st, prior, p._g, p.kcfg), prior))

    mc = MissionConfig(method=method, n_agents=3, steps=steps, seed=7, eval_every_steps=0, evaluate=False,
                       options=options)
    r = run_mission(mc, scenario, observer=observer)
    assert r.step_errors == 0
    return seen


def test_the_pure_function_is_the_agents_reported_map_with_the_fine_layer():
    """d2oc-ai-kernel with its defaults (fine layer on, prior cap on), on the landfill (agent 3
    finds gas there by step 150 with seed 7)."""
    from sim_vehicle.world import load_scenario
    seen = _fly_and_check("d2oc-ai-kernel", {}, 250, {0, 150, 249}, load_scenario())
    assert seen["checks"] == 9
    assert seen["refined"] > 0, "the fine layer never refined a cell: its branch went untested"


def test_the_pure_function_is_the_agents_reported_map_with_the_wide_prior_and_no_fine_layer():
    seen = _fly_and_check("d2oc-kernel", {"kernel": {"wide_kernel_m": 6.0, "fine_cells": 0}}, 150, {10, 149},
                          build_field("compact").scenario)
    assert seen["checks"] == 6 and seen["refined"] == 0
    assert seen["wide_moved"] > 0, "the wide prior never changed the prior: its branch went untested"


def _stats(g, kcfg, seed: int, centre) -> KernelStats:
    rng = np.random.default_rng(seed)
    st = empty_stats(g)
    pos = np.asarray(centre) + rng.normal(0, 6.0, (400, 2))
    fold(st, g, kcfg, pos, 3.0 * np.exp(-((pos - centre) ** 2).sum(1) / 200.0) + rng.normal(0, 0.15, 400))
    return st


def test_sum_blocks_adds_each_origins_quantized_statistics_and_stands_in_for_missing_intercepts():
    kcfg = KernelConfig()
    g = grid_for((0.0, 200.0, 0.0, 200.0), kcfg.cell_m)
    a, b = _stats(g, kcfg, 1, (60.0, 60.0)), _stats(g, kcfg, 2, (70.0, 64.0))
    ba = make_block(1, 3, 10.0, a, np.zeros(g.n_cells), np.full(g.n_cells, 0.5))
    bb = make_block(2, 1, 11.0, b, np.zeros(g.n_cells))              # no intercepts
    s = sum_blocks([ba, bb], g)
    sa, sb = block_stats(ba, g), block_stats(bb, g)
    np.testing.assert_array_equal(s.omega, sa.omega + sb.omega)
    np.testing.assert_array_equal(s.s1, sa.s1 + sb.s1)
    np.testing.assert_array_equal(s.sl, sa.sl + sb.s1)                 # b's weighted mean stands in
    assert np.allclose(s.omega, a.omega + b.omega, rtol=2e-3)          # float16 on the wire
    empty = sum_blocks([], g)
    assert empty.omega.sum() == 0 and empty.sl is not None


def test_a_map_without_mass_falls_back_on_equal_masses_and_readings_move_mass():
    kcfg = KernelConfig(fine_cells=0)
    g = grid_for((0.0, 100.0, 0.0, 100.0), kcfg.cell_m)
    cells, mass = report_cells(empty_stats(g), None, np.zeros(g.n_cells), g, kcfg)
    np.testing.assert_array_equal(cells, g.centres)
    np.testing.assert_array_equal(mass, np.ones(g.n_cells))
    st = _stats(g, kcfg, 3, (30.0, 70.0))
    _, mass = report_cells(st, None, np.ones(g.n_cells), g, kcfg)
    near = np.linalg.norm(g.centres - (30.0, 70.0), axis=1) < 8.0
    assert mass[near].mean() > 2.0 * mass[~near].mean()


def test_the_module_imports_only_numpy_scipy_and_the_core():
    import onboard.core.kernel_report as kr
    mods = set()
    for node in ast.walk(ast.parse(Path(kr.__file__).read_text())):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level:
            mods.add(node.module.split(".")[0])
    assert mods <= {"__future__", "typing", "numpy", "scipy"}, mods
