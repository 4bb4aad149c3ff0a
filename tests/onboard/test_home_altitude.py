"""Altitude is held above home (HOME_POSITION), not above the vehicle's local origin; without a
HOME_POSITION the origin is used with one warning."""
from __future__ import annotations

import logging

import numpy as np
import pytest

from memsim import MemWorld
from sensor_world import run_agent

pytestmark = pytest.mark.timeout(120)


def _fly(caplog, fence: bool = True, **run_kw):
    caplog.set_level(logging.WARNING, logger="onboard.flight")
    w = MemWorld(n=1, transport=False, agent_kw=dict(steps=2000, n_agents=1, fence=fence))
    alts, above_home = [], []

    def hook(conn):
        a = conn.w.agents[0]
        if a.mission.k >= 60:
            alts.append(conn.w.vehicle().truth_pos[2])
            above_home.append(a.flight.altitude_above_home_m)
            if len(alts) > 200:
                conn.stop.set()
    run_agent(w, max_s=150.0, hook=hook, **run_kw)
    warnings = [r.getMessage() for r in caplog.records if "HOME_POSITION" in r.getMessage()]
    return np.array(alts), np.array(above_home), warnings


def test_mission_altitude_is_above_home(caplog):
    def home_3m_up(m):  # home 3 m above the local (EKF) origin, e.g. an origin set down the valley
        m.z = -3.0
    alts, above_home, warnings = _fly(caplog, rewrite={"HOME_POSITION": home_3m_up})
    assert len(alts) > 100 and warnings == []
    assert np.all(np.abs(alts - 13.0) < 0.5), (alts.min(), alts.max())  # 10 m above home in the local frame
    assert np.all(np.abs(above_home - 10.0) < 0.5)


def test_without_home_position_the_origin_is_used_with_one_warning(caplog):
    # without HOME_POSITION the geofence cannot be placed on the globe (the agent refuses to arm,
    # tests/onboard/test_fence_upload.py): this flight is a --no-fence bench flight
    alts, _, warnings = _fly(caplog, fence=False, drop_in={"HOME_POSITION"})
    assert len(alts) > 100 and np.all(np.abs(alts - 10.0) < 0.5)
    assert len(warnings) == 1 and "holding altitude above its local origin" in warnings[0]
