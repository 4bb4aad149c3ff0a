"""onboard.framing: where the mission frame comes from (flag, mission file) and its conversions."""
from __future__ import annotations

import numpy as np
import pytest

from comms.geodesy import Geodetic, enu_to_geodetic
from comms.missionfile import load_mission
from onboard.errors import AgentConfigError
from onboard.framing import (FrameSettings, Framing, frame_settings, frame_settings_from_mission,
                             parse_mission_origin)
from onboard.link import LinkConfig, VehicleLink


def test_parse_mission_origin():
    assert parse_mission_origin("47.397742, 8.545594, 488") == Geodetic(47.397742, 8.545594, 488.0)
    for bad in ("47.4,8.5", "95,8.5,488", "north,8.5,488", "1,2,3,4"):
        with pytest.raises(AgentConfigError, match="--mission-origin"):
            parse_mission_origin(bad)


def test_settings_from_flag_file_or_neither():
    assert frame_settings(None, None) is None
    fs = frame_settings(None, "47.4,8.5,500")
    assert fs.origin == Geodetic(47.4, 8.5, 500.0) and fs.area_m is None
    m = load_mission()
    fm = frame_settings(m, None)
    assert fm.origin == m.origin and fm.area_m == tuple(tuple(v) for v in m.area.vertices_m)
    # an overriding origin: the polygon stays where it is on the ground, re-expressed about it
    o = m.origin
    moved = Geodetic(*(float(v) for v in enu_to_geodetic(np.array([30.0, -40.0, 0.0]), o)))
    fo = frame_settings_from_mission(m, moved)
    np.testing.assert_allclose(np.array(fo.area_m), np.array(m.area.vertices_m) - [30.0, -40.0], atol=1e-3)
    with pytest.raises(AgentConfigError):
        FrameSettings(origin=o, position_tolerance_m=0.0)


def test_without_a_frame_positions_and_setpoints_pass_through(caplog):
    caplog.set_level("WARNING")
    f = Framing(None, 1, (0, 200, 0, 200), VehicleLink(LinkConfig(sysid=1)))
    assert not f.active and f.arm_block() is None
    assert "only consistent if every vehicle shares one EKF origin" in caplog.text
    p = np.array([1.0, 2.0, 3.0])
    q = f.position(p)
    assert q is not p and np.array_equal(q, p)
    assert np.array_equal(f.setpoint(np.array([1.0, -1.0, 0.5]), p), [1.0, -1.0, 0.5])
    assert f.summary()["mode"] == "vehicle_local"


def test_with_a_frame_nothing_is_placed_before_the_origin():
    link = VehicleLink(LinkConfig(sysid=1))
    f = Framing(FrameSettings(origin=Geodetic(47.4, 8.5, 500.0)), 1, (0, 200, 0, 200), link)
    assert f.active and f.frame.feed in link.listeners
    q = f.position(np.array([1.0, 2.0, 3.0]))
    assert np.isnan(q[:2]).all() and q[2] == 3.0
    assert "GPS_GLOBAL_ORIGIN" in f.arm_block()
