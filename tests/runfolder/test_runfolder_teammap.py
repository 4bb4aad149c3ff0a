"""The team-map rule: every agent's map counts equally, whatever its mass."""
from __future__ import annotations

import numpy as np
import pytest

from runfolder import team_map


def test_each_agent_counts_equally_and_the_weights_sum_to_one():
    a = (np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([1.0, 3.0]))
    b = (np.array([[5.0, 5.0]]), np.array([40.0]))          # ten times the mass: still half the team
    pts, w = team_map([a, b])
    assert pts.shape == (3, 2) and np.isclose(w.sum(), 1.0)
    np.testing.assert_allclose(w, [0.125, 0.375, 0.5])
    np.testing.assert_array_equal(pts, np.vstack([a[0], b[0]]))


def test_dict_and_list_inputs_give_the_same_map():
    rng = np.random.default_rng(0)
    maps = {s: (rng.normal(size=(20, 2)), rng.random(20)) for s in (3, 1, 7)}
    p1, w1 = team_map(maps)
    p2, w2 = team_map(list(maps.values()))
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(w1, w2)


def test_an_empty_or_massless_team_is_an_error():
    with pytest.raises(ValueError, match="no agent maps"):
        team_map({})
    with pytest.raises(ValueError, match="no mass"):
        team_map([(np.zeros((2, 2)), np.zeros(2))])


def test_every_room_uses_this_one_rule():
    import experiments.harness as h
    import groundstation.monitor as mon
    import groundstation.scoring as sc
    import runfolder.figures as fig
    for mod in (h, mon, sc, fig):
        assert mod.team_map is team_map, mod.__name__
