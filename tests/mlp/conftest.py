import numpy as np
import pytest

from onboard.core import D2ocConfig, from_prior


@pytest.fixture
def cfg():
    return D2ocConfig()


@pytest.fixture
def prior_set(cfg):
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 200, (300, 2))
    return from_prior(pts, np.full(300, 1 / 300), cfg)
