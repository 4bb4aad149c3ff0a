"""The compiled fold (``onboard.core.kernel_loops``, behind ``kernel.fold_window``) against the
numpy fold it replaced (``kernel_fold_reference``), to the bit: the statistics of every cell,
sign bits included, and the window it reports."""
from __future__ import annotations

import numpy as np
import pytest

from kernel_fold_reference import fold_window as reference_fold
from onboard.core.kernel import KernelConfig, KernelStats, fold_window, grid_for


def _stats(n_cells: int, mom: bool, rng) -> KernelStats:
    base = rng.uniform(0, 3, (3, n_cells))
    return KernelStats(base[0].copy(), base[1].copy(), base[2].copy(),
                       rng.normal(0, 2, (7, n_cells)) if mom else None)


def _same(a: KernelStats, b: KernelStats) -> None:
    for name in ("omega", "s1", "s2", "mom"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert np.array_equal(x.view(np.uint64), y.view(np.uint64)), name


CASES = ["mission", "edges", "outside", "nan", "empty", "one", "lattice", "wide"]


@pytest.mark.parametrize("mom", [True, False])
@pytest.mark.parametrize("case", CASES)
def test_the_compiled_fold_gives_the_numpy_fold_to_the_bit(case, mom):
    rng = np.random.default_rng(CASES.index(case) * 2 + int(mom))
    domain = (0.0, 200.0, 0.0, 200.0)
    kcfg = KernelConfig(kernel_m=11.0 if case == "wide" else KernelConfig().kernel_m)
    g = grid_for(domain, kcfg.cell_m)
    for _ in range(40):
        k = int(rng.integers(1, 40))
        if case == "mission":         # a footprint frame: readings around the vehicle
            c = rng.uniform(0, 200, 2)
            p, v = c + rng.uniform(-7, 7, (k, 2)), rng.gamma(0.5, 1.0, k) - 0.1
        elif case == "edges":          # on the domain's edges and corners, and on cell borders
            p = rng.choice([0.0, 200.0, g.dx, 4 * g.dx, 100.0], (k, 2))
            v = rng.normal(1, 1, k)
        elif case == "outside":        # some outside the domain: skipped
            p, v = rng.uniform(-30, 230, (k, 2)), rng.normal(0, 1, k)
        elif case == "nan":
            p, v = rng.uniform(0, 200, (k, 2)), rng.normal(0, 1, k)
            v[rng.random(k) < 0.3] = np.nan
            v[rng.random(k) < 0.1] = np.inf
        elif case == "empty":
            p, v = np.zeros((0, 2)), np.zeros(0)
        elif case == "one":
            p, v = rng.uniform(0, 200, (1, 2)), rng.normal(0, 1, 1)
        elif case == "lattice":        # readings at cell centres: exact distances
            p = (rng.integers(0, g.nx, (k, 2)) + 0.5) * g.dx
            v = rng.normal(0, 1, k)
        else:                          # a wide kernel: a large stencil
            p, v = rng.uniform(0, 200, (k, 2)), rng.normal(0, 1, k)
        a = _stats(g.nx * g.ny, mom, rng)
        b = a.copy()
        ra = fold_window(a, g, kcfg, p, v)
        rb = reference_fold(b, g, kcfg, p, v)
        assert ra == rb
        _same(a, b)


def test_the_compiled_fold_gives_the_numpy_fold_on_a_missions_frames():
    """The frames of a short `d2oc-kernel` mission, folded one after another into one origin's
    statistics by both, stay equal to the bit."""
    from experiments.harness import MissionConfig, run_mission
    from onboard.core import kernel as K
    from sim_vehicle.world import load_scenario
    frames = []
    orig = K.fold_window

    def capture(st, g, cfg, p, v):
        frames.append((g, cfg, np.array(p, float), np.array(v, float), st.mom is not None))
        return orig(st, g, cfg, p, v)
    import onboard.kernel_policy as KP
    KP.fold_window = capture
    try:
        run_mission(MissionConfig(method="d2oc-kernel", n_agents=3, steps=60, seed=4, evaluate=False),
                    load_scenario())
    finally:
        KP.fold_window = orig
    assert len(frames) > 100
    g, cfg = frames[0][0], frames[0][1]
    rng = np.random.default_rng(0)
    a = _stats(g.nx * g.ny, True, rng)
    a.omega[:] = a.s1[:] = a.s2[:] = a.mom[:] = 0.0
    b = a.copy()
    for g, cfg, p, v, _ in frames:
        assert fold_window(a, g, cfg, p, v) == reference_fold(b, g, cfg, p, v)
    _same(a, b)
    assert a.omega.sum() > 0
