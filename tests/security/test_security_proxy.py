"""The signing proxy lets MAVSDK 4.x (no signing support) fly a signed vehicle; without it, it cannot.

Ports: vehicle API out 54542 (the proxy listens there), API in 54582, GCS 54552 / 58572, MAVSDK app
side 54546.
"""

from __future__ import annotations


import pytest

from comms.security.proxy import ProxyCore, SigningProxy
from polling import wait_for
from security_fixtures import keydir, start_keyed_sim  # noqa: F401 (keydir: a pytest fixture)

from testdeps import require_module  # noqa: E402
mavsdk = require_module("mavsdk", "MAVSDK conformance")  # a test dependency: missing = fail, not skip
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402


pytestmark = pytest.mark.timeout(60)
API_OUT, API_IN, GCS_OUT, GCS_IN, APP = 54542, 54582, 54552, 58572, 54546




@pytest.fixture
def keyed_sim(keydir):
    st = start_keyed_sim(keydir, API_OUT, API_IN, GCS_OUT, GCS_IN, 4)
    try:
        yield st
    finally:
        st.stop()


def _mavsdk(port: int):
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    assert int(m.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0
    return m


def test_mavsdk_arms_a_signed_vehicle_only_through_the_proxy(keyed_sim, keydir):
    key = (keydir / "mavlink.key").read_bytes()
    # 1) MAVSDK straight on the vehicle's port: it sees the vehicle but its (unsigned) arm is dropped
    m = _mavsdk(API_OUT)
    try:
        system = m.first_autopilot(10.0)
        assert system is not None
        action = Action(system)
        with pytest.raises(Exception):
            action.arm()
        assert not keyed_sim.call(lambda s: s.core.vehicles[0].armed)
        rejected = keyed_sim.call(lambda s: s.signing[0].counts().get("unsigned", 0))
        assert rejected > 0
    finally:
        m.destroy()
    # 2) through the signing proxy: telemetry verified on the way in, commands signed on the way out
    core = ProxyCore(key, link_id=7)
    proxy = SigningProxy(core, ("127.0.0.1", API_OUT), ("127.0.0.1", API_IN), ("127.0.0.1", APP)).start()
    m = _mavsdk(APP)
    try:
        system = m.first_autopilot(10.0)
        assert system is not None and system.get_system_id() == 1
        tel, action = Telemetry(system), Action(system)
        assert wait_for(lambda: (p := tel.position()) and p.latitude_deg == p.latitude_deg, 5.0)
        action.arm()
        assert wait_for(tel.armed, 3.0) and keyed_sim.call(lambda s: s.core.vehicles[0].armed)
        action.disarm()
        assert wait_for(lambda: not tel.armed(), 3.0)
        assert core.stats["to_vehicle"] > 0 and core.verifier.counts.get("signed_ok", 0) > 0
    finally:
        m.destroy()
        proxy.close()
